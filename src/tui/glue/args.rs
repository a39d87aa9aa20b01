//! The TUI's command lines: `fes-ilc` (the app) and `fes-ilc demo`.

use super::run;
use crate::profile::ProfileStore;
use crate::workflow::{self, WorkflowConfig};
use std::path::{Path, PathBuf};

/// `fes-ilc` (no subcommand): the TUI on the simulated subject.
#[derive(Debug, Clone, clap::Args)]
pub struct TuiArgs {
    /// Simulated subject: unimpaired-1, unimpaired-2, stroke-1, stroke-2 or a TOML file.
    #[arg(long, default_value = crate::plant::DEFAULT_SUBJECT)]
    pub subject: String,
    /// Controller (a profile's own controller, set in the profile, is what its
    /// sessions run).
    #[arg(long, value_enum, default_value_t = crate::control::factory::DEFAULT_CONTROLLER)]
    pub controller: crate::control::ControllerKind,
    /// Set by the parser: `--controller` was typed (not its default).
    #[arg(skip)]
    pub controller_given: bool,
    /// Desired trajectory: bell[:A_DEG[:C_S[:SIGMA_S]]], sine[:A_DEG],
    /// plateau[:A_DEG[:RISE_S[:HOLD_S]]], two-peaks[:A_DEG], csv:PATH.
    #[arg(long, default_value = "bell:50")]
    pub trajectory: crate::signal::Trajectory,
    /// Pretrained model file (default: the cached model, pretrained on first use).
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// Signals when the cached model has to be pretrained (on the chosen simulated
    /// subject, as `fes-ilc run`).
    #[arg(long, default_value_t = 300)]
    pub pretrain_signals: usize,
    /// Seed of the simulated subject.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// `fes-ilc demo`: the whole workflow by itself, faster than real time.
#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    /// Times real time (6.5: ten 24 s trials with 15 s rests in about a minute).
    #[arg(long, default_value_t = 6.5)]
    pub speed: f64,
    /// Simulated subject.
    #[arg(long, default_value = crate::plant::DEFAULT_SUBJECT)]
    pub subject: String,
    /// Controller.
    #[arg(long, value_enum, default_value_t = crate::control::factory::DEFAULT_CONTROLLER)]
    pub controller: crate::control::ControllerKind,
    /// Pretraining signals (one subject: the demo subject), cached after the first run.
    #[arg(long, default_value_t = 150)]
    pub pretrain_signals: usize,
    /// Pretrained model file instead of the cache.
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// Seed of the simulated subject (noise): the same seed, the same demo.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn base_config(subject: &str) -> anyhow::Result<WorkflowConfig> {
    Ok(WorkflowConfig::new(crate::plant::SubjectParams::resolve(
        subject,
    )?))
}

fn records_root(flag: Option<&Path>) -> PathBuf {
    flag.map(PathBuf::from)
        .unwrap_or_else(workflow::default_records_dir)
}

/// `fes-ilc`: profiles from `--profiles DIR` (else `$FES_ILC_PROFILES`, else the user
/// data directory); the simulated subject of `--subject` until a profile is chosen.
pub fn run_interactive(
    a: TuiArgs,
    profiles: Option<&Path>,
    records: Option<&Path>,
) -> anyhow::Result<()> {
    let mut cfg = base_config(&a.subject)?;
    let typed = a.controller_given.then(|| a.controller.to_string());
    cfg.controller = a.controller;
    cfg.trajectory = a.trajectory;
    cfg.model_path = a.model;
    cfg.pretrain.signals = a.pretrain_signals;
    cfg.pretrain.subjects = vec![a.subject.clone()];
    cfg.records = Some(records_root(records));
    cfg.profiles = Some(ProfileStore::resolve(profiles)?);
    cfg.seed = a.seed;
    cfg.speed = Some(1.0);
    run(cfg, false, typed)
}

/// `fes-ilc demo`.
pub fn run_demo(a: DemoArgs, records: Option<&std::path::Path>) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.speed > 0.0 && a.speed <= 1000.0,
        "--speed must be in (0, 1000]"
    );
    let mut cfg = base_config(&a.subject)?;
    cfg.controller = a.controller;
    cfg.model_path = a.model;
    cfg.pretrain.signals = a.pretrain_signals;
    cfg.pretrain.subjects = vec![a.subject.clone()];
    cfg.records = Some(records_root(records));
    cfg.seed = a.seed;
    cfg.speed = Some(a.speed);
    run(cfg, true, None)
}
