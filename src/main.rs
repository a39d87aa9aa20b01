use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "fes-ilc",
    version,
    about = "FES with a Hammerstein model and iterative learning control"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Commands>,
}

#[derive(Subcommand)]
enum Commands {
    /// Build the pretraining set (SPEC §4.3), identify the model, train NN2 and save it.
    Pretrain(fes_ilc::headless::pretrain::PretrainArgs),
    /// Repeat identification as in the paper's Table 2, or identify from a CSV data set.
    Identify(fes_ilc::headless::identify::IdentifyArgs),
    /// One headless session on the simulated subject.
    Run(fes_ilc::headless::run::RunArgs),
    /// An FSP/1 stimulator + goniometer emulator on a pseudo-terminal; prints the port path.
    Emulate(fes_ilc::headless::emulate::EmulateArgs),
    /// List serial ports.
    Ports(fes_ilc::headless::ports::PortsArgs),
}

fn main() {
    fes_ilc::session::safety::install_panic_hook();
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Commands::Pretrain(args)) => fes_ilc::headless::pretrain::run(args),
        Some(Commands::Identify(args)) => fes_ilc::headless::identify::run(args),
        Some(Commands::Run(args)) => fes_ilc::headless::run::run(args),
        Some(Commands::Emulate(args)) => fes_ilc::headless::emulate::run(args),
        Some(Commands::Ports(args)) => fes_ilc::headless::ports::run(args),
        None => {
            println!("fes-ilc: under construction");
            Ok(())
        }
    };
    if let Err(e) = result {
        eprintln!("fes-ilc: {}", format!("{e:#}").replace('\n', " "));
        std::process::exit(2);
    }
}
