//! `fes-ilc`: parse the command line, pick a front end, map errors to exit codes.

use clap::{Parser, Subcommand};
use fes_ilc::headless::{profile_cmd, records_cmd};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(
    name = "fes-ilc",
    version,
    about = "FES of the biceps with a Hammerstein model and iterative learning control (NPOILC)"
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
    /// Options of the TUI (no subcommand).
    #[command(flatten)]
    tui: fes_ilc::tui::glue::TuiArgs,
}

#[derive(Debug, Subcommand)]
enum Commands {
    /// The TUI running the whole workflow by itself on a simulated subject, X times
    /// faster than real time; any key except Space/Esc (emergency stop) takes control.
    Demo(fes_ilc::tui::glue::DemoArgs),
    /// Build the pretraining set (docs/METHOD.md), identify the model, train NN2 and save it.
    Pretrain(fes_ilc::headless::pretrain::PretrainArgs),
    /// Repeat identification as in the paper's Table 2, or identify from a CSV data set.
    Identify(fes_ilc::headless::identify::IdentifyArgs),
    /// One headless session on the simulated subject or a serial device.
    Run(fes_ilc::headless::run::RunArgs),
    /// Every controller on every simulated subject: the paper's Tables 3–5 in simulation.
    Compare(fes_ilc::headless::compare::CompareArgs),
    /// A headless workflow from a TOML script: zeroing, electrode check, model, sessions.
    Script(fes_ilc::headless::script::ScriptArgs),
    /// An FSP/1 stimulator + goniometer emulator on a pseudo-terminal; prints the port path.
    Emulate(fes_ilc::headless::emulate::EmulateArgs),
    /// List serial ports.
    Ports(fes_ilc::headless::ports::PortsArgs),
    /// Subject profiles: list | new | show | edit | delete.
    Profile(profile_cmd::ProfileArgs),
    /// Session records: list | show | export | report.
    Records(records_cmd::RecordsArgs),
}

fn main() {
    fes_ilc::session::safety::install_panic_hook();
    let cli = Cli::parse();
    let records = cli.records.as_deref();
    let result = match cli.command {
        Some(Commands::Demo(a)) => fes_ilc::tui::glue::run_demo(a, records),
        Some(Commands::Pretrain(args)) => fes_ilc::headless::pretrain::run(args),
        Some(Commands::Identify(args)) => fes_ilc::headless::identify::run(args),
        Some(Commands::Run(args)) => fes_ilc::headless::run::run(args, records),
        Some(Commands::Compare(args)) => fes_ilc::headless::compare::run(args),
        Some(Commands::Script(args)) => {
            fes_ilc::headless::script::run(args, cli.profiles.as_deref(), records)
        }
        Some(Commands::Emulate(args)) => fes_ilc::headless::emulate::run(args),
        Some(Commands::Ports(args)) => fes_ilc::headless::ports::run(args),
        Some(Commands::Profile(a)) => profile_cmd::run(&a, cli.profiles.as_deref()),
        Some(Commands::Records(a)) => records_cmd::run(&a, records),
        None => fes_ilc::tui::glue::run_interactive(cli.tui, cli.profiles.as_deref(), records),
    };
    if let Err(e) = result {
        // One line on stderr.
        let msg = format!("{e:#}").replace('\n', " ");
        eprintln!("fes-ilc: {msg}");
        std::process::exit(2);
    }
}
