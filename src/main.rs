use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "fes-ilc", version, about = "FES of the biceps with NPOILC")]
struct Cli {
    #[command(subcommand)]
    command: Option<Commands>,
}

#[derive(Subcommand)]
enum Commands {
    /// An FSP/1 stimulator + goniometer emulator on a pseudo-terminal; prints the port path.
    Emulate(fes_ilc::headless::emulate::EmulateArgs),
    /// List serial ports.
    Ports(fes_ilc::headless::ports::PortsArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Commands::Emulate(a)) => fes_ilc::headless::emulate::run(a),
        Some(Commands::Ports(a)) => fes_ilc::headless::ports::run(a),
        None => {
            println!("fes-ilc: under construction");
            Ok(())
        }
    };
    if let Err(e) = result {
        eprintln!("fes-ilc: {e:#}");
        std::process::exit(1);
    }
}
