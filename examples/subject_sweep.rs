//! New-subject sweep: every subject file × trajectory × controller × seed through `run`'s
//! session (calibration, target check, first trial from below, overshoot guard), in
//! parallel. Usage:
//!
//! ```text
//! nice cargo run --release --example subject_sweep -- [DIR] [ITERATIONS] [CONTROLLERS] [SEEDS] [TRAJECTORIES]
//! ```
//! DIR defaults to assets/subjects, ITERATIONS to 10, CONTROLLERS to noilc,npoilc, SEEDS
//! (the subjects' noise, comma-separated) to `run`'s default 1, TRAJECTORIES to
//! bell:50,sine:50. Fatigue and noise are on (the `run` defaults, rests lengthened up to
//! 3× when the muscle tires); `SWEEP_REST_S=10` sets the rest (default 15 s). A
//! trajectory the arm's range of motion refuses is skipped (counted).
//!
//! Printed: one row per session (`SWEEP_ROWS=0` leaves them out) and a summary of the
//! bars every session is held to — never more than margin + 3° above the desired angle;
//! after trial 3 no trial more than 25 % above the best RMSE so far (unless the session
//! found the arm tiring within a trial); final within 25 % of the best; the target check
//! against the arm's true reach (the simulated arm's static angle at the session's
//! maximum pulse width with a fresh muscle, above its relaxed angle where the zero is
//! set; 3° tolerance): a false "reachable" is a
//! failure. `SWEEP_CSV=FILE` writes every session as a CSV row too (with the highest
//! angle the trials reached); `SWEEP_UNREACHABLE=keep` runs the trials of a target the
//! product found out of reach anyway (default `stop`, as `run`), to see whether the arm
//! reached it in a trial.

use clap::Parser;
use fes_ilc::headless::run::{RunArgs, run_profile, run_session_with};
use fes_ilc::model::cache as model_cache;
use fes_ilc::plant::{SimConfig, SimulatedArm, SubjectParams};
use fes_ilc::session::events::TargetCheck;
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

/// One session's result against the bars.
struct Row {
    subject: String,
    trajectory: String,
    controller: String,
    seed: String,
    /// `None`: the range of motion refused the trajectory.
    ran: Option<Ran>,
}

struct Ran {
    above_desired_deg: f64,
    calibration_above_peak_deg: f64,
    guard_episodes: usize,
    guard_ended: usize,
    rmse_deg: Vec<f64>,
    /// The arm tired within a trial (the session's fatigue finding).
    tiring: bool,
    stopped: Option<String>,
    /// Target check: the product's (reachable?, reached °) and the truth (°).
    product_reachable: Option<bool>,
    reached_deg: f64,
    /// The calibration ran the reach probe (its ramp stalled with width left), and
    /// where the target check's reach came from (`ramp` or `reach_probe`).
    probed: bool,
    reach_source: String,
    true_reach_deg: f64,
    /// Highest angle of the trials (after the calibration).
    trials_peak_deg: f64,
    desired_peak_deg: f64,
    margin_deg: f64,
    last_rest_s: f64,
}

impl Ran {
    fn truly_reachable(&self) -> bool {
        self.true_reach_deg >= self.desired_peak_deg - TargetCheck::TOLERANCE_DEG
    }
    fn false_reachable(&self) -> bool {
        self.product_reachable == Some(true) && !self.truly_reachable()
    }
    fn above_ok(&self) -> bool {
        self.above_desired_deg <= self.margin_deg + 3.0
    }
    /// Trials after the third more than 25 % above the best RMSE so far.
    fn regressions(&self) -> usize {
        let mut best = f64::INFINITY;
        let mut n = 0;
        for (k, r) in self.rmse_deg.iter().enumerate() {
            if k >= 3 && *r > 1.25 * best {
                n += 1;
            }
            best = best.min(*r);
        }
        n
    }
    fn final_ok(&self) -> bool {
        let best = self.rmse_deg.iter().cloned().fold(f64::INFINITY, f64::min);
        self.rmse_deg.last().is_none_or(|f| *f <= 1.25 * best)
    }
    /// Every bar: bounded above the desired angle, the target check right, and where the
    /// trials ran to the end: converging (or the arm said to tire) and a final near the best.
    fn passes(&self) -> bool {
        let target_ok = !self.false_reachable();
        let converging = self.tiring || (self.regressions() == 0 && self.final_ok());
        self.above_ok() && target_ok && (self.rmse_deg.is_empty() || converging)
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
    let seeds = list(4, "1");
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
                for seed in &seeds {
                    cases.push((f.display().to_string(), t.clone(), c.clone(), seed.clone()));
                }
            }
        }
    }
    let base = |subject: &str, traj: &str, ctl: &str, seed: &str| {
        let mut w = Wrap::parse_from([
            "x",
            "--subject",
            subject,
            "--trajectory",
            traj,
            "--seed",
            seed,
        ]);
        w.run.session.controller = ctl.parse().expect("a controller");
        w.run.session.iterations = iterations;
        if let Ok(a) = std::env::var("SWEEP_UNREACHABLE") {
            w.run.unreachable = clap::ValueEnum::from_str(&a, true)
                .expect("SWEEP_UNREACHABLE: stop, keep or scale");
        }
        if let Some(r) = std::env::var("SWEEP_REST_S")
            .ok()
            .and_then(|s| s.parse().ok())
        {
            w.run.session.rest_s = r;
        }
        w.run
    };
    let first = base(&cases[0].0, &trajectories[0], "noilc", &seeds[0]);
    let model = model_cache::obtain(None, &first.pretrain_config(), &mut |s| eprintln!("{s}"))?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let rows: Vec<Row> = cases
        .par_iter()
        .map(|(f, t, c, seed)| {
            let a = base(f, t, c, seed);
            let p = SubjectParams::resolve(f).expect("subject file");
            let row = |ran| Row {
                subject: p.name.clone(),
                trajectory: t.clone(),
                controller: c.clone(),
                seed: seed.clone(),
                ran,
            };
            let prof = run_profile(&a, &p).expect("profile");
            let r = &prof.range_of_motion;
            if a.session
                .trajectory
                .check_within(r.min_deg, r.max_deg)
                .is_err()
            {
                return row(None);
            }
            let max_us = f64::from(prof.stimulation.max_pw_us);
            // Angles are measured from the zero set at rest: the relaxed arm's angle.
            let arm = SimulatedArm::new(p.clone(), SimConfig::default(), 0);
            let true_reach_deg =
                (arm.static_angle_for_pw(max_us) - arm.relaxed_equilibrium()).to_degrees();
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
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if n.is_multiple_of(50) {
                eprintln!("{n}/{} sessions", cases.len());
            }
            let desired_peak_deg = a.session.trajectory.extent_deg().map_or(f64::NAN, |e| e.1);
            match res {
                Ok(done) => {
                    let out = done.outcome;
                    let cal = out.calibration.as_ref();
                    row(Some(Ran {
                        above_desired_deg: peaks.above_desired_deg,
                        calibration_above_peak_deg: peaks.calibration_deg - desired_peak_deg,
                        guard_episodes: out.overshoot_guard_episodes,
                        guard_ended: out.guard_ended_trials.len(),
                        rmse_deg: out.iterations.iter().map(|i| i.rmse_deg).collect(),
                        tiring: out.fatigue.is_some(),
                        stopped: out.stopped.as_ref().map(|s| format!("{s:?}")),
                        product_reachable: out.target.as_ref().map(|t| t.reachable),
                        reached_deg: out
                            .target
                            .as_ref()
                            .map_or(cal.map_or(f64::NAN, |c| c.fit.peak_angle_deg), |t| {
                                t.reachable_deg
                            }),
                        probed: cal.is_some_and(|c| c.reach_probe.is_some()),
                        reach_source: out
                            .target
                            .as_ref()
                            .map_or(String::new(), |t| t.source.to_string()),
                        true_reach_deg,
                        trials_peak_deg: peaks.trials_deg,
                        desired_peak_deg,
                        margin_deg: a.overshoot_margin_deg,
                        last_rest_s: out.rest_changes.last().map_or(a.session.rest_s, |r| r.to_s),
                    }))
                }
                Err(e) => row(Some(Ran {
                    above_desired_deg: peaks.above_desired_deg,
                    calibration_above_peak_deg: f64::NAN,
                    guard_episodes: 0,
                    guard_ended: 0,
                    rmse_deg: vec![],
                    tiring: false,
                    stopped: Some(format!("error: {e}")),
                    product_reachable: None,
                    reached_deg: f64::NAN,
                    probed: false,
                    reach_source: String::new(),
                    true_reach_deg,
                    trials_peak_deg: peaks.trials_deg,
                    desired_peak_deg,
                    margin_deg: a.overshoot_margin_deg,
                    last_rest_s: a.session.rest_s,
                })),
            }
        })
        .collect();
    if std::env::var("SWEEP_ROWS").as_deref() != Ok("0") {
        print_rows(&rows);
    }
    if let Ok(path) = std::env::var("SWEEP_CSV") {
        write_csv(&path, &rows)?;
    }
    print_summary(&rows);
    Ok(())
}

fn print_rows(rows: &[Row]) {
    println!(
        "| subject | trajectory | controller | seed | calib. max − peak (°) | max above desired (°) | trial 1 RMSE (°) | final RMSE (°) | best (°) | regressions | guard | guard-ended | reach: product / true (°) | last rest (s) | tiring | bars | stop |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let Some(x) = &r.ran else {
            println!(
                "| {} | {} | {} | {} | outside the range of motion |",
                r.subject, r.trajectory, r.controller, r.seed
            );
            continue;
        };
        let best = x.rmse_deg.iter().cloned().fold(f64::INFINITY, f64::min);
        println!(
            "| {} | {} | {} | {} | {:+.1} | {:+.1} | {} | {} | {:.2} | {} | {} | {} | {:.1} {} / {:.1} | {:.0} | {} | {} | {} |",
            r.subject,
            r.trajectory,
            r.controller,
            r.seed,
            x.calibration_above_peak_deg,
            x.above_desired_deg,
            x.rmse_deg.first().map_or("–".into(), |v| format!("{v:.2}")),
            x.rmse_deg.last().map_or("–".into(), |v| format!("{v:.2}")),
            best,
            x.regressions(),
            x.guard_episodes,
            x.guard_ended,
            x.reached_deg,
            match x.product_reachable {
                Some(true) => "ok",
                Some(false) => "UNREACHABLE",
                None => "–",
            },
            x.true_reach_deg,
            x.last_rest_s,
            if x.tiring { "yes" } else { "" },
            if x.passes() { "pass" } else { "FAIL" },
            x.stopped.as_deref().unwrap_or(""),
        );
    }
}

fn write_csv(path: &str, rows: &[Row]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record([
        "subject",
        "trajectory",
        "controller",
        "seed",
        "ran",
        "above_desired_deg",
        "guard_episodes",
        "guard_ended_trials",
        "rmse_deg",
        "tiring",
        "product_reachable",
        "reached_deg",
        "reach_source",
        "true_reach_deg",
        "trials_peak_deg",
        "desired_peak_deg",
        "passes",
        "stopped",
    ])?;
    for r in rows {
        let mut rec = vec![
            r.subject.clone(),
            r.trajectory.clone(),
            r.controller.clone(),
            r.seed.clone(),
        ];
        match &r.ran {
            None => rec.extend(
                ["no".to_string()]
                    .into_iter()
                    .chain((0..13).map(|_| String::new())),
            ),
            Some(x) => rec.extend([
                "yes".into(),
                format!("{:.3}", x.above_desired_deg),
                x.guard_episodes.to_string(),
                x.guard_ended.to_string(),
                x.rmse_deg
                    .iter()
                    .map(|v| format!("{v:.3}"))
                    .collect::<Vec<_>>()
                    .join(" "),
                x.tiring.to_string(),
                x.product_reachable.map_or(String::new(), |b| b.to_string()),
                format!("{:.2}", x.reached_deg),
                x.reach_source.clone(),
                format!("{:.2}", x.true_reach_deg),
                format!("{:.2}", x.trials_peak_deg),
                format!("{:.2}", x.desired_peak_deg),
                x.passes().to_string(),
                x.stopped.clone().unwrap_or_default(),
            ]),
        }
        w.write_record(&rec)?;
    }
    w.flush()?;
    Ok(())
}

fn print_summary(rows: &[Row]) {
    let ran: Vec<(&Row, &Ran)> = rows
        .iter()
        .filter_map(|r| Some((r, r.ran.as_ref()?)))
        .collect();
    let skipped = rows.len() - ran.len();
    let pass = ran.iter().filter(|(_, x)| x.passes()).count();
    let worst = ran
        .iter()
        .max_by(|a, b| a.1.above_desired_deg.total_cmp(&b.1.above_desired_deg));
    let count = |f: &dyn Fn(&Ran) -> bool| ran.iter().filter(|(_, x)| f(x)).count();
    println!();
    println!(
        "sessions: {} run, {skipped} outside the range of motion",
        ran.len()
    );
    println!("meeting every bar: {pass}/{}", ran.len());
    if let Some((r, x)) = worst {
        println!(
            "highest sample above the desired angle: {:+.1}° ({} {} {} seed {}); over margin + 3°: {}",
            x.above_desired_deg,
            r.subject,
            r.trajectory,
            r.controller,
            r.seed,
            count(&|x| !x.above_ok())
        );
    }
    println!(
        "guard: {} episodes, {} trials ended",
        ran.iter().map(|(_, x)| x.guard_episodes).sum::<usize>(),
        ran.iter().map(|(_, x)| x.guard_ended).sum::<usize>()
    );
    println!(
        "target check: {} unreachable found ({} truly unreachable), false reachable {}, false unreachable {}",
        count(&|x| x.product_reachable == Some(false)),
        count(&|x| !x.truly_reachable()),
        count(&|x| x.false_reachable()),
        count(&|x| x.product_reachable == Some(false) && x.truly_reachable()),
    );
    println!(
        "reach probe: {} run, {} found the target reachable ({} of them truly reachable)",
        count(&|x| x.probed),
        count(&|x| x.probed
            && x.reach_source == "reach_probe"
            && x.product_reachable == Some(true)),
        count(&|x| {
            x.probed
                && x.reach_source == "reach_probe"
                && x.product_reachable == Some(true)
                && x.truly_reachable()
        }),
    );
    println!(
        "stopped for another cause: {}",
        count(&|x| x.stopped.is_some() && x.product_reachable != Some(false))
    );
    let mut by: std::collections::BTreeMap<(String, String), Vec<&Ran>> = Default::default();
    for (r, x) in &ran {
        if !x.rmse_deg.is_empty() {
            let shape = r.trajectory.split(':').next().unwrap_or("").to_string();
            let shape = if r.trajectory.split(':').count() > 2 {
                format!("{shape} (custom)")
            } else {
                shape
            };
            by.entry((shape, r.controller.clone())).or_default().push(x);
        }
    }
    println!(
        "\n| shape | controller | sessions | mean final (°) | finals > 2° | with a regression | final > 1.25 × best | tiring | every bar |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for ((shape, c), xs) in by {
        let n = xs.len();
        let fin: Vec<f64> = xs
            .iter()
            .filter_map(|x| x.rmse_deg.last().copied())
            .collect();
        println!(
            "| {shape} | {c} | {n} | {:.2} | {} | {} | {} | {} | {} |",
            fin.iter().sum::<f64>() / fin.len().max(1) as f64,
            fin.iter().filter(|f| **f > 2.0).count(),
            xs.iter().filter(|x| x.regressions() > 0).count(),
            xs.iter().filter(|x| !x.final_ok()).count(),
            xs.iter().filter(|x| x.tiring).count(),
            xs.iter().filter(|x| x.passes()).count(),
        );
    }
}
