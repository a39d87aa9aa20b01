//! New-subject sweep: every subject file × trajectory × controller through `run`'s
//! session (calibration, first trial from below, overshoot guard), in parallel, as a
//! table. Usage:
//!
//! ```text
//! nice cargo run --release --example subject_sweep -- [DIR] [ITERATIONS] [CONTROLLERS] [SEED] [TRAJECTORIES]
//! ```
//! DIR defaults to assets/subjects, ITERATIONS to 10, CONTROLLERS to noilc,npoilc, SEED
//! (the subjects' noise) to `run`'s default 1, TRAJECTORIES to bell:50,sine:50.
//! Fatigue and noise are on (the `run` defaults, rests lengthened up to 3× when the
//! muscle tires); `SWEEP_REST_S=10` sets the rest (default 15 s). "above peak" is the
//! highest recorded angle (calibration included) minus the desired peak; "last rest"
//! the rest the session ended with; a session stopped before its first trial is a row
//! with its stop cause.

use clap::Parser;
use fes_ilc::headless::run::{RunArgs, run_session_with};
use fes_ilc::model::cache as model_cache;
use fes_ilc::plant::SubjectParams;
use fes_ilc::session::{EmergencyStop, EventSink, SessionEvent};
use fes_ilc::workflow::WorkflowEvent;
use rayon::prelude::*;

#[derive(Parser)]
struct Wrap {
    #[command(flatten)]
    run: RunArgs,
}

/// Highest angle per phase (calibration = iteration 0, trials ≥ 1).
#[derive(Default)]
struct Peaks {
    calibration_deg: f64,
    trials_deg: f64,
    desired_peak_deg: f64,
    /// Highest angle above the desired angle at the same sample (all phases).
    above_desired_deg: f64,
}

impl EventSink for Peaks {
    fn emit(&mut self, ev: SessionEvent) {
        if let SessionEvent::Sample {
            iteration,
            angle_rad,
            desired_rad,
            ..
        } = ev
        {
            let a = angle_rad.to_degrees();
            self.above_desired_deg = self.above_desired_deg.max(a - desired_rad.to_degrees());
            if iteration == 0 {
                self.calibration_deg = self.calibration_deg.max(a);
            } else {
                self.trials_deg = self.trials_deg.max(a);
                self.desired_peak_deg = self.desired_peak_deg.max(desired_rad.to_degrees());
            }
        }
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).cloned().unwrap_or("assets/subjects".into());
    let iterations: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    // A comma-separated argument, or its default.
    let list = |i: usize, default: &str| -> Vec<String> {
        let a = args.get(i).map_or(default, String::as_str);
        a.split(',').map(String::from).collect()
    };
    let controllers = list(3, "noilc,npoilc");
    let seed = args.get(4).cloned().unwrap_or("1".into());
    let trajectories = list(5, "bell:50,sine:50");
    let mut files: Vec<_> = std::fs::read_dir(&dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    let mut cases = vec![];
    for f in &files {
        for t in &trajectories {
            for c in &controllers {
                cases.push((f.display().to_string(), t.clone(), c.clone()));
            }
        }
    }
    let base = |subject: &str, traj: &str, ctl: &str| {
        let mut w = Wrap::parse_from([
            "x",
            "--subject",
            subject,
            "--trajectory",
            traj,
            "--seed",
            &seed,
        ]);
        w.run.controller = ctl.parse().expect("a controller");
        w.run.iterations = iterations;
        if let Some(r) = std::env::var("SWEEP_REST_S")
            .ok()
            .and_then(|s| s.parse().ok())
        {
            w.run.rest_s = r;
        }
        w.run
    };
    let first = base(&cases[0].0, &trajectories[0], "noilc");
    let model = model_cache::obtain(None, &first.pretrain_config(), &mut |s| eprintln!("{s}"))?;
    let rows: Vec<String> = cases
        .par_iter()
        .map(|(f, t, c)| {
            let a = base(f, t, c);
            let p = SubjectParams::resolve(f).expect("subject file");
            let mut peaks = Peaks {
                above_desired_deg: f64::NEG_INFINITY,
                ..Peaks::default()
            };
            let res = run_session_with(
                &a,
                &p,
                &model,
                &a.gains(),
                &mut |ev| {
                    if let WorkflowEvent::Session(e) = ev {
                        peaks.emit(e);
                    }
                },
                &EmergencyStop::new(),
            );
            match res {
                Ok(done) => {
                    let out = done.outcome;
                    let Some(s) = out.summary.clone() else {
                        return format!("| {} | {t} | {c} | stopped: {:?} |", p.name, out.stopped);
                    };
                    let cal = out.calibration.as_ref();
                    format!(
                        "| {} | {t} | {c} | {:.1} | {:+.1} | {:+.1} | {:+.1} | {:.2} | {:.2} | {} | {:.0} % | {} | {} | {} | {:.1e} | {} |",
                        p.name,
                        cal.map_or(0.0, |c| c.fit.stimulation_s),
                        peaks.calibration_deg - peaks.desired_peak_deg,
                        peaks.trials_deg - peaks.desired_peak_deg,
                        peaks.above_desired_deg,
                        out.iterations[0].rmse_deg,
                        s.final_rmse_deg,
                        s.convergence_iteration
                            .map_or("–".into(), |i| i.to_string()),
                        100.0 * (s.final_rmse_deg / s.best_rmse_deg - 1.0),
                        out.overshoot_guard_episodes,
                        out.guard_ended_trials.len(),
                        out.rest_changes.last().map_or(a.rest_s, |r| r.to_s),
                        cal.map_or(f64::NAN, |c| c.fit.e_mse_rad2),
                        if out.completed() { "yes" } else { "STOPPED" },
                    )
                }
                Err(e) => format!("| {} | {t} | {c} | error: {e} |", p.name),
            }
        })
        .collect();
    println!(
        "| subject | trajectory | controller | calib. stim (s) | calib. max − peak (°) | trials max − peak (°) | max above desired (°) | trial 1 RMSE (°) | final RMSE (°) | conv. | final vs best | guard | guard-ended trials | last rest (s) | calib. e_MSE (rad²) | completed |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
    Ok(())
}
