//! `fes-ilc pretrain`: build the pretraining set (docs/METHOD.md), identify, train NN2, save.

use crate::model::pretrain::{PretrainConfig, PretrainEvent, pretrain_tracked};
use serde_json::json;
use std::io::IsTerminal;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Mutex;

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
    if !(args.signal_seconds > 0.5 && args.signal_seconds <= 600.0) {
        anyhow::bail!("--signal-seconds must be in (0.5, 600]");
    }
    let shown = Progress::new(args.json);
    let stdout = std::io::stdout();
    let mut on_event = |e: PretrainEvent| {
        if args.json {
            let mut out = stdout.lock();
            let _ = writeln!(out, "{}", serde_json::to_string(&e).unwrap_or_default());
            let _ = out.flush();
        } else {
            shown.event(&e);
        }
    };
    let report = |e: PretrainEvent| shown.report(&e);
    let out = pretrain_tracked(&cfg, &mut on_event, &report);
    shown.finish();
    let out = out?;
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

/// How `pretrain` shows how far it is (stdout keeps the results): with `--json`, progress
/// lines like `run --json`'s on stdout; otherwise on stderr, one redrawn line on a
/// terminal, or a plain line at every tenth of the work when stderr is a pipe or a file.
enum Progress {
    Json,
    Bar {
        bar: indicatif::ProgressBar,
        /// What is being done (progress) and the last result (events).
        text: Mutex<(String, String)>,
    },
    Lines {
        next_tenth: Mutex<u32>,
    },
}

impl Progress {
    fn new(json: bool) -> Self {
        if json {
            return Self::Json;
        }
        if !std::io::stderr().is_terminal() {
            return Self::Lines {
                next_tenth: Mutex::new(0),
            };
        }
        let bar = indicatif::ProgressBar::with_draw_target(
            Some(100),
            indicatif::ProgressDrawTarget::stderr(),
        );
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos:>3} % {wide_msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.enable_steady_tick(std::time::Duration::from_millis(120));
        bar.set_message("simulating the signals");
        Self::Bar {
            bar,
            text: Mutex::new(("simulating the signals".into(), String::new())),
        }
    }

    /// A result of the pretraining (subject simulated, recursion, NN2).
    fn event(&self, e: &PretrainEvent) {
        let Self::Bar { bar, text } = self else {
            return;
        };
        let detail = match e {
            PretrainEvent::Simulated { subject, .. } => format!("simulated {subject}"),
            PretrainEvent::Recursion(r) => format!(
                "{:?} recursion {}: e_MSE {:.3e} rad²",
                r.irc, r.recursion, r.e_mse_rad2
            ),
            PretrainEvent::Nn2 { .. } => "NN2 trained".into(),
            PretrainEvent::Progress { .. } => return,
        };
        let mut t = text.lock().unwrap_or_else(|p| p.into_inner());
        t.1 = detail;
        bar.set_message(format!("{} · {}", t.0, t.1));
    }

    /// A progress report (from the pretraining's reporter thread).
    fn report(&self, e: &PretrainEvent) {
        let PretrainEvent::Progress { fraction, work } = e else {
            return;
        };
        match self {
            Self::Json => {
                let mut out = std::io::stdout().lock();
                let _ = writeln!(out, "{}", super::events::pretrain_progress(e));
                let _ = out.flush();
            }
            Self::Bar { bar, text } => {
                let mut t = text.lock().unwrap_or_else(|p| p.into_inner());
                t.0 = work.clone();
                bar.set_position(percent(*fraction));
                bar.set_message(if t.1.is_empty() {
                    t.0.clone()
                } else {
                    format!("{} · {}", t.0, t.1)
                });
            }
            Self::Lines { next_tenth } => {
                let mut next = next_tenth.lock().unwrap_or_else(|p| p.into_inner());
                if let Some(line) = plain_line(*fraction, work, &mut next) {
                    let mut err = std::io::stderr().lock();
                    let _ = writeln!(err, "{line}");
                }
            }
        }
    }

    /// The pretraining returned: the terminal line goes (the results follow on stdout).
    fn finish(&self) {
        if let Self::Bar { bar, .. } = self {
            bar.finish_and_clear();
        }
    }
}

/// Whole per cent done (0…100).
fn percent(fraction: f64) -> u64 {
    (fraction.clamp(0.0, 1.0) * 100.0).floor() as u64
}

/// "pretraining  40 % · identification, recursion 2": a line when the progress reaches
/// the tenth `next` (or passes it), then `next` moves past it; 100 % is always a line.
fn plain_line(fraction: f64, work: &str, next: &mut u32) -> Option<String> {
    let tenth = (percent(fraction) / 10) as u32;
    if tenth < *next {
        return None;
    }
    *next = tenth + 1;
    Some(format!("pretraining {:>3} % · {work}", percent(fraction)))
}

#[cfg(test)]
mod tests {
    use super::plain_line;

    #[test]
    fn plain_lines_come_once_a_tenth_and_at_the_end() {
        let mut next = 0;
        let lines: Vec<String> = [0.0, 0.01, 0.05, 0.1, 0.12, 0.35, 0.36, 0.99, 1.0]
            .iter()
            .filter_map(|&f| plain_line(f, "work", &mut next))
            .collect();
        assert_eq!(
            lines,
            [
                "pretraining   0 % · work",
                "pretraining  10 % · work",
                "pretraining  35 % · work",
                "pretraining  99 % · work",
                "pretraining 100 % · work",
            ]
        );
    }
}
