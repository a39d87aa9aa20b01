//! The TUI's command lines: `fes-ilc` (the app) and `fes-ilc demo`.

use super::run;
use crate::workflow::Folders;
use crate::workflow::config::SessionArgs;

/// `fes-ilc` (no subcommand): the TUI on the simulated subject.
#[derive(Debug, Clone, clap::Args)]
pub struct TuiArgs {
    // The session options: the simulated subject's profile takes them, a saved
    // profile keeps its own.
    #[command(flatten)]
    pub session: SessionArgs,
    /// Set by the parser: `--controller` was typed (not its default).
    #[arg(skip)]
    pub controller_given: bool,
    /// Signals when the cached model has to be pretrained (on the chosen simulated
    /// subject, as `fes-ilc run`).
    #[arg(long, default_value_t = 300)]
    pub pretrain_signals: usize,
}

/// `fes-ilc demo`: the whole workflow by itself, faster than real time.
#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    /// Times real time (6.5: ten 24 s trials with 15 s rests in about a minute).
    #[arg(long, default_value_t = 6.5)]
    pub speed: f64,
    #[command(flatten)]
    pub session: SessionArgs,
    /// Pretraining signals (one subject: the demo subject), cached after the first run.
    #[arg(long, default_value_t = 150)]
    pub pretrain_signals: usize,
}

/// `fes-ilc`: the profiles, records and models of `folders`; the simulated subject of
/// `--subject` until a profile is chosen.
pub fn run_interactive(a: TuiArgs, folders: &Folders) -> anyhow::Result<()> {
    let mut cfg = a.session.workflow_config(a.pretrain_signals)?;
    let typed = a.controller_given.then(|| a.session.controller.to_string());
    cfg.records = Some(folders.records_or_temp());
    cfg.models_dir = Some(folders.models.clone());
    cfg.profiles = Some(folders.profile_store()?);
    cfg.speed = Some(1.0);
    run(cfg, false, typed)
}

/// `fes-ilc demo`.
pub fn run_demo(a: DemoArgs, folders: &Folders) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.speed > 0.0 && a.speed <= 1000.0,
        "--speed must be in (0, 1000]"
    );
    let mut cfg = a.session.workflow_config(a.pretrain_signals)?;
    cfg.records = Some(folders.records_or_temp());
    cfg.models_dir = Some(folders.models.clone());
    cfg.speed = Some(a.speed);
    run(cfg, true, None)
}
