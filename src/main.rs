//! `fes-ilc`: parse the command line, pick a front end, map errors to exit codes.

use fes_ilc::cli::Commands;
use fes_ilc::headless::{profile_cmd, records_cmd};

fn main() {
    fes_ilc::session::safety::install_panic_hook();
    let cli = fes_ilc::cli::parse();
    // The profiles, records and models folders, once: flags, environment, data directory.
    let folders = fes_ilc::workflow::Folders::resolve(
        cli.profiles.as_deref(),
        cli.records.as_deref(),
        cli.models.as_deref(),
    );
    let result = match cli.command {
        Some(Commands::Demo(a)) => fes_ilc::tui::glue::run_demo(a, &folders),
        Some(Commands::Pretrain(args)) => fes_ilc::headless::pretrain::run(args),
        Some(Commands::Identify(args)) => fes_ilc::headless::identify::run(args),
        Some(Commands::Run(args)) => fes_ilc::headless::run::run(*args, &folders),
        Some(Commands::Compare(args)) => fes_ilc::headless::compare::run(args, &folders),
        Some(Commands::Script(args)) => fes_ilc::headless::script::run(args, &folders),
        Some(Commands::Emulate(args)) => fes_ilc::headless::emulate::run(args),
        Some(Commands::Ports(args)) => fes_ilc::headless::ports::run(args),
        Some(Commands::Profile(a)) => profile_cmd::run(&a, &folders.profiles),
        Some(Commands::Records(a)) => records_cmd::run(&a, &folders.records),
        None => fes_ilc::tui::glue::run_interactive(cli.tui, &folders),
    };
    if fes_ilc::session::safety::panicked() {
        // A worker thread panicked (its message is above): stimulation was stopped by
        // the panic hook and the record names the panic; never report success.
        eprintln!("fes-ilc: stopped by an internal error (panic); stimulation was stopped first");
        std::process::exit(101);
    }
    if let Err(e) = result {
        // One line on stderr, no cause repeated.
        eprintln!("fes-ilc: {}", fes_ilc::headless::output::one_line(&e));
        std::process::exit(2);
    }
}
