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
    /// Options of the TUI (no subcommand).
    #[command(flatten)]
    tui: fes_ilc::tui::glue::TuiArgs,
}

#[derive(Subcommand)]
enum Commands {
    /// Build the pretraining set (SPEC §4.3), identify the model, train NN2 and save it.
    Pretrain(fes_ilc::headless::pretrain::PretrainArgs),
    /// Repeat identification as in the paper's Table 2, or identify from a CSV data set.
    Identify(fes_ilc::headless::identify::IdentifyArgs),
    /// One headless session on the simulated subject.
    Run(fes_ilc::headless::run::RunArgs),
    /// The TUI running the whole workflow by itself on a simulated subject, X times
    /// faster than real time; any key except Space/Esc (emergency stop) takes control.
    Demo(fes_ilc::tui::glue::DemoArgs),
}

fn main() {
    fes_ilc::session::safety::install_panic_hook();
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Commands::Pretrain(args)) => fes_ilc::headless::pretrain::run(args),
        Some(Commands::Identify(args)) => fes_ilc::headless::identify::run(args),
        Some(Commands::Run(args)) => fes_ilc::headless::run::run(args),
        Some(Commands::Demo(args)) => fes_ilc::tui::glue::run_demo(args),
        None => fes_ilc::tui::glue::run_interactive(cli.tui),
    };
    if let Err(e) = result {
        eprintln!("fes-ilc: {}", format!("{e:#}").replace('\n', " "));
        std::process::exit(2);
    }
}
