use clap::{Parser, Subcommand};
use fes_ilc::headless::{profile_cmd, records_cmd};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(
    name = "fes-ilc",
    version,
    about = "FES of the biceps with iterative learning control"
)]
struct Cli {
    /// Profiles directory (default: $FES_ILC_PROFILES, else the user data directory).
    #[arg(long, global = true, value_name = "DIR")]
    profiles: Option<PathBuf>,
    /// Session records directory (default: $FES_ILC_RECORDS, else the user data directory).
    #[arg(long, global = true, value_name = "DIR")]
    records: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Commands>,
}

#[derive(Debug, Subcommand)]
enum Commands {
    /// Subject profiles: list | new | show | edit | delete.
    Profile(profile_cmd::ProfileArgs),
    /// Session records: list | show | export | report.
    Records(records_cmd::RecordsArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match &cli.command {
        Some(Commands::Profile(a)) => profile_cmd::run(a, cli.profiles.as_deref()),
        Some(Commands::Records(a)) => records_cmd::run(a, cli.records.as_deref()),
        None => {
            println!("fes-ilc: under construction");
            Ok(())
        }
    };
    if let Err(e) = result {
        // One line on stderr.
        let msg = format!("{e:#}").replace('\n', " ");
        eprintln!("fes-ilc: {msg}");
        std::process::exit(2);
    }
}
