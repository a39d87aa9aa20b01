//! The `fes-ilc` command line: subcommands, global folders, help texts.
//!
//! Lives in the library (not `main.rs`) so tests can walk every argument's help.

use crate::headless::{profile_cmd, records_cmd};
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use std::path::PathBuf;

const EXAMPLES: &str = "\
Examples:
  fes-ilc                                   open the app (guided workflow, simulated subject)
  fes-ilc demo                              watch the whole workflow run by itself
  fes-ilc run --subject stroke-1 --iterations 5 --json
  fes-ilc run --device serial:/dev/ttyUSB0 --record ./records
  fes-ilc records list                      then: fes-ilc records show NAME
  fes-ilc profile new S-017 --subject stroke-1";

const RUN_EXAMPLES: &str = "\
Examples:
  fes-ilc run                                          10 trials on unimpaired-1, bell:50
  fes-ilc run --subject stroke-1 --trajectory sine:40 --iterations 5
  fes-ilc run --trial-s 12 --rest-s 5 --max-pw-us 400 --record ./records
  fes-ilc run --device serial:/dev/ttyUSB0 --model model.json --json";

#[derive(Debug, Parser)]
#[command(
    name = "fes-ilc",
    version,
    about = "FES of the biceps with a Hammerstein model and iterative learning control (NPOILC by default)",
    long_about = "FES of the biceps with a Hammerstein model and iterative learning control: \
NPOILC by default (the paper's method, made robust), norm-optimal ILC (NOILC) with `--controller noilc`.\n\n`fes-ilc` without a subcommand opens the app: the guided workflow (profile, \
zeroing, electrode check, model, sessions) in the terminal.",
    after_help = EXAMPLES
)]
pub struct Cli {
    /// Profiles directory (default: $FES_ILC_PROFILES, else the user data directory).
    #[arg(long, global = true, value_name = "DIR")]
    pub profiles: Option<PathBuf>,
    /// Session records directory (default: $FES_ILC_RECORDS, else the user data directory).
    #[arg(long, global = true, value_name = "DIR")]
    pub records: Option<PathBuf>,
    /// Pretrained-model folder (default: $FES_ILC_MODELS, else the user data directory);
    /// models are cached here so pretraining runs once per configuration.
    #[arg(long, global = true, value_name = "DIR")]
    pub models: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Option<Commands>,
    /// Options of the app (no subcommand).
    #[command(flatten)]
    pub tui: crate::tui::glue::TuiArgs,
}

#[derive(Debug, Subcommand)]
pub enum Commands {
    /// The app running the whole workflow by itself on a simulated subject, X times
    /// faster than real time; any key except Space/Esc (emergency stop) takes control.
    Demo(crate::tui::glue::DemoArgs),
    /// Build the pretraining set (docs/METHOD.md), identify the model, train NN2 and save it.
    Pretrain(crate::headless::pretrain::PretrainArgs),
    /// Repeat identification as in the paper's Table 2, or identify from a CSV data set.
    Identify(crate::headless::identify::IdentifyArgs),
    /// One headless session on the simulated subject or a serial device.
    #[command(after_help = RUN_EXAMPLES)]
    Run(Box<crate::headless::run::RunArgs>),
    /// Every controller on every simulated subject: the paper's Tables 3–5 in simulation.
    Compare(crate::headless::compare::CompareArgs),
    /// A headless workflow from a TOML script: zeroing, electrode check, model, sessions.
    Script(crate::headless::script::ScriptArgs),
    /// A stimulator + goniometer emulator on a pseudo-terminal (FSP/1, or a RehaStim2 /
    /// RehaMove3 with --protocol); prints the port path.
    Emulate(crate::headless::emulate::EmulateArgs),
    /// List serial ports.
    Ports(crate::headless::ports::PortsArgs),
    /// Subject profiles: list | new | show | edit | delete.
    Profile(profile_cmd::ProfileArgs),
    /// Session records: list | show | export | report.
    Records(records_cmd::RecordsArgs),
}

/// The command tree as parsed: every option that takes a value also takes a negative
/// number (`--rest-s -5` reaches the range check and its message instead of clap's
/// "unexpected argument '-5'").
pub fn command() -> clap::Command {
    negative_numbers(Cli::command())
}

fn negative_numbers(cmd: clap::Command) -> clap::Command {
    cmd.mut_args(|a| {
        if a.get_action().takes_values() && !a.is_positional() {
            a.allow_negative_numbers(true)
        } else {
            a
        }
    })
    .mut_subcommands(negative_numbers)
}

/// Parse the process's arguments (exits with clap's message on an error).
pub fn parse() -> Cli {
    let m = command().get_matches();
    let mut cli = Cli::from_arg_matches(&m).unwrap_or_else(|e| e.exit());
    // The app's start screen says whether a typed --controller applies (it does not
    // override a saved profile's own controller).
    cli.tui.controller_given =
        m.value_source("controller") == Some(clap::parser::ValueSource::CommandLine);
    cli
}
