//! `fes-ilc pretrain`: build the pretraining set (docs/METHOD.md), identify, train NN2, save.

use crate::model::pretrain::{PretrainConfig, PretrainEvent, pretrain};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct PretrainArgs {
    /// Number of basis input signals per subject (with `--population`, in all).
    #[arg(long, default_value_t = 1500)]
    pub signals: usize,
    /// Seed of the signals, the simulation noise and the training.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Comma-separated subjects (built-in names or TOML files); default all four built-in.
    #[arg(long, value_delimiter = ',')]
    pub subjects: Option<Vec<String>>,
    /// Pretrain the population prior instead: this many arms drawn across the range of
    /// real arms, in reference pulse-width coordinates (docs/METHOD.md).
    #[arg(long, conflicts_with = "subjects")]
    pub population: Option<usize>,
    /// Length of each pretraining signal (s).
    #[arg(long, default_value_t = crate::signal::DEFAULT_TRIAL_SECONDS)]
    pub signal_seconds: f64,
    /// Where to save the model (JSON).
    #[arg(long, default_value = "pretrained-model.json")]
    pub out: PathBuf,
    /// Overwrite `--out` if it exists.
    #[arg(long)]
    pub force: bool,
    /// One JSON object per line; the last line is the summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: PretrainArgs) -> anyhow::Result<()> {
    super::overwrite::check_output(&args.out, &[], &[], args.force)?;
    let mut cfg = PretrainConfig {
        signals: args.signals,
        seed: args.seed,
        signal_seconds: args.signal_seconds,
        ..PretrainConfig::default()
    };
    if let Some(s) = args.subjects.clone() {
        cfg.subjects = s.into_iter().filter(|s| !s.trim().is_empty()).collect();
    }
    if let Some(arms) = args.population {
        if !(2..=1000).contains(&arms) {
            anyhow::bail!("--population takes 2–1000 arms");
        }
        cfg.subjects.clear();
        cfg.population = Some(crate::model::population::Population { arms });
    }
    let units = cfg
        .population
        .as_ref()
        .map_or(cfg.subjects.len(), |p| p.arms);
    if !(args.signal_seconds > 0.5 && args.signal_seconds <= 600.0) {
        anyhow::bail!("--signal-seconds must be in (0.5, 600]");
    }
    let bar = (!args.json).then(|| {
        let b = indicatif::ProgressBar::with_draw_target(
            Some(units as u64),
            indicatif::ProgressDrawTarget::stderr(),
        );
        b.set_style(
            indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.enable_steady_tick(std::time::Duration::from_millis(120));
        b.set_message("simulating subjects");
        b
    });
    let stdout = std::io::stdout();
    let mut on_event = |e: PretrainEvent| {
        if args.json {
            let mut out = stdout.lock();
            let _ = writeln!(out, "{}", serde_json::to_string(&e).unwrap_or_default());
            let _ = out.flush();
        } else if let Some(b) = &bar {
            match &e {
                PretrainEvent::Simulated { subject, .. } => {
                    b.inc(1);
                    b.set_message(format!("simulated {subject}"));
                }
                PretrainEvent::Recursion(r) => b.set_message(format!(
                    "{:?} recursion {}: e_MSE {:.3e} rad²",
                    r.irc, r.recursion, r.e_mse_rad2
                )),
                PretrainEvent::Nn2 { .. } => b.set_message("NN2 trained"),
                PretrainEvent::Progress { .. } => {}
            }
        }
    };
    let out = pretrain(&cfg, &mut on_event)?;
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    out.model.save(&args.out)?;
    let summary = json!({
        "event": "summary",
        "signals": out.signals,
        "subjects": cfg.subjects,
        "samples": out.samples,
        "recursions": out.nn.recursions(),
        "e_mse_rad2": out.nn.e_mse_rad2,
        "converged": out.nn.converged,
        "poly_recursions": out.poly.recursions(),
        "poly_e_mse_rad2": out.poly.e_mse_rad2,
        "lad_poles": out.nn.reports.last().map(|r| r.poles.clone()),
        "simulate_seconds": out.simulate_seconds,
        "seconds": out.seconds,
        "out": args.out.display().to_string(),
        "content_hash": out.model.content_hash(),
    });
    if args.json {
        println!("{summary}");
    } else {
        println!(
            "pretrained on {} signals ({} samples) from {}",
            out.signals,
            out.samples,
            cfg.subjects_label()
        );
        println!(
            "  NN IRC:   {} recursion(s), test e_MSE {:.3e} rad²",
            out.nn.recursions(),
            out.nn.e_mse_rad2
        );
        println!(
            "  poly IRC: {} recursion(s), test e_MSE {:.3e} rad²",
            out.poly.recursions(),
            out.poly.e_mse_rad2
        );
        println!(
            "  {:.1} s (simulation {:.1} s); saved {}",
            out.seconds,
            out.simulate_seconds,
            args.out.display()
        );
    }
    Ok(())
}
