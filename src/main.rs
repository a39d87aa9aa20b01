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
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Commands::Pretrain(args)) => fes_ilc::headless::pretrain::run(args),
        Some(Commands::Identify(args)) => fes_ilc::headless::identify::run(args),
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
