//! The new-day check against the true day-to-day change: every subject file has a first
//! session (calibrated from the population prior, `DAY1_ITERATIONS` trials, default 3);
//! its saved model then starts a second day's session on the same arm with the
//! electrodes "placed anew" — threshold and gain moved by known shifts — through `run`'s
//! session path. Printed: one row per case (the check's decision and numbers, the
//! first trial's RMSE with the check and without it), the confusion counts of the
//! decision against the size of the shift (none → reuse, small → adapt, large →
//! recalibrate) and the mean first-trial RMSE after each decision. Usage:
//!
//! ```text
//! nice cargo run --release --example day_check_study -- [DIR] [TRAJECTORY]
//! ```
//! DIR defaults to assets/subjects, TRAJECTORY to bell:50. Fatigue and noise on.

use clap::Parser;
use fes_ilc::headless::run::{RunArgs, run_session_with};
use fes_ilc::model::HammersteinModel;
use fes_ilc::model::cache as model_cache;
use fes_ilc::plant::{DayShift, SubjectParams};
use fes_ilc::session::EmergencyStop;
use fes_ilc::session::day_check::{DayCheck, DayDecision};
use rayon::prelude::*;

#[derive(Parser)]
struct Wrap {
    #[command(flatten)]
    run: RunArgs,
}

/// The shifts every arm is tried with: (class, threshold, gain).
const SHIFTS: [(DayDecision, f64, f64); 10] = [
    (DayDecision::Reuse, 0.0, 0.0),
    (DayDecision::Adapt, 0.06, 0.0),
    (DayDecision::Adapt, -0.06, 0.0),
    (DayDecision::Adapt, 0.10, 0.0),
    (DayDecision::Adapt, 0.0, -0.12),
    (DayDecision::Adapt, 0.0, 0.15),
    (DayDecision::Recalibrate, 0.20, 0.0),
    (DayDecision::Recalibrate, -0.20, 0.0),
    (DayDecision::Recalibrate, 0.20, -0.25),
    (DayDecision::Recalibrate, -0.20, 0.25),
];

struct Case {
    subject: String,
    class: DayDecision,
    shift: DayShift,
    check: Option<DayCheck>,
    first_rmse_deg: f64,
    unchecked_rmse_deg: f64,
    error: Option<String>,
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).cloned().unwrap_or("assets/subjects".into());
    let trajectory = args.get(2).cloned().unwrap_or("bell:50".into());
    let day1: usize = std::env::var("DAY1_ITERATIONS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let mut files: Vec<_> = std::fs::read_dir(&dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    let tmp = std::env::temp_dir().join(format!("day-check-study-{}", std::process::id()));
    let args_for = |subject: &str, seed: u64, iterations: usize, record: bool| {
        let mut w = Wrap::parse_from(["x", "--subject", subject, "--trajectory", &trajectory]);
        w.run.session.seed = seed;
        w.run.session.iterations = iterations;
        if record {
            w.run.record = Some(tmp.join(format!("{seed}-{}", subject.replace('/', "_"))));
        }
        w.run
    };
    let first = args_for(&files[0].display().to_string(), 1, 1, false);
    let prior = model_cache::obtain(None, &first.pretrain_config(), &mut |s| eprintln!("{s}"))?;
    // Day 1: each arm calibrated from the prior; its record keeps the adapted model.
    let saved: Vec<(String, SubjectParams, anyhow::Result<HammersteinModel>)> = files
        .par_iter()
        .map(|f| {
            let name = f.display().to_string();
            let p = SubjectParams::resolve(&name).expect("subject file");
            let a = args_for(&name, 1, day1, true);
            let m = run_session_with(
                &a,
                &p,
                &prior,
                &a.gains(),
                &mut |_| {},
                &EmergencyStop::new(),
            )
            .and_then(|d| {
                let dir = d.record_dir.ok_or_else(|| anyhow::anyhow!("no record"))?;
                Ok(HammersteinModel::load(dir.join("model.json"))?)
            });
            (name, p, m)
        })
        .collect();
    let cases: Vec<(usize, usize)> = (0..saved.len())
        .flat_map(|i| (0..SHIFTS.len()).map(move |j| (i, j)))
        .collect();
    let rows: Vec<Case> = cases
        .par_iter()
        .map(|&(i, j)| {
            let (name, p, model) = &saved[i];
            let (class, t, g) = SHIFTS[j];
            let shift = DayShift {
                threshold: t,
                gain: g,
                day: None,
            };
            let mut today = p.clone();
            shift.apply(&mut today);
            let mut case = Case {
                subject: p.name.clone(),
                class,
                shift,
                check: None,
                first_rmse_deg: f64::NAN,
                unchecked_rmse_deg: f64::NAN,
                error: None,
            };
            let model = match model {
                Ok(m) => m,
                Err(e) => {
                    case.error = Some(format!("day 1: {e}"));
                    return case;
                }
            };
            let run = |check: bool| {
                let mut a = args_for(name, 2, 1, false);
                // All of it runs today: the check is asked for (electrodes "moved").
                a.day_check = if check {
                    fes_ilc::session::day_check::DayCheckWhen::Always
                } else {
                    fes_ilc::session::day_check::DayCheckWhen::Never
                };
                run_session_with(
                    &a,
                    &today,
                    model,
                    &a.gains(),
                    &mut |_| {},
                    &EmergencyStop::new(),
                )
            };
            match run(true) {
                Ok(d) => {
                    case.check = d.outcome.day_check.clone();
                    case.first_rmse_deg = d
                        .outcome
                        .iterations
                        .first()
                        .map_or(f64::NAN, |m| m.rmse_deg);
                }
                Err(e) => case.error = Some(format!("{e:#}")),
            }
            if let Ok(d) = run(false) {
                case.unchecked_rmse_deg = d
                    .outcome
                    .iterations
                    .first()
                    .map_or(f64::NAN, |m| m.rmse_deg);
            }
            case
        })
        .collect();
    let _ = std::fs::remove_dir_all(&tmp);
    println!(
        "{:<26} {:>6} {:>6} {:<12} {:<12} {:>9} {:>9} {:>8} {:>8}  reason",
        "subject", "Δthr", "Δgain", "truth", "decision", "thr m/p", "gain m/p", "RMSE1°", "no chk°"
    );
    let opt = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.0}"));
    for c in &rows {
        let (dec, thr, gain, reason) = match &c.check {
            Some(k) => (
                k.decision.to_string(),
                format!(
                    "{}/{}",
                    opt(k.measured_threshold_us),
                    opt(k.predicted_threshold_us)
                ),
                format!(
                    "{}/{}",
                    k.measured_gain_deg_per_100us
                        .map_or("-".into(), |v| format!("{v:.1}")),
                    k.predicted_gain_deg_per_100us
                        .map_or("-".into(), |v| format!("{v:.1}"))
                ),
                k.reason.clone(),
            ),
            None => (
                "-".into(),
                "-".into(),
                "-".into(),
                c.error.clone().unwrap_or_default(),
            ),
        };
        println!(
            "{:<26} {:>+5.0}% {:>+5.0}% {:<12} {:<12} {:>9} {:>9} {:>8.2} {:>8.2}  {reason}",
            c.subject,
            100.0 * c.shift.threshold,
            100.0 * c.shift.gain,
            c.class.to_string(),
            dec,
            thr,
            gain,
            c.first_rmse_deg,
            c.unchecked_rmse_deg
        );
    }
    let classes = [
        DayDecision::Reuse,
        DayDecision::Adapt,
        DayDecision::Recalibrate,
    ];
    println!("\nconfusion (rows: the true shift, columns: the decision)");
    println!(
        "{:<14} {:>7} {:>7} {:>12}",
        "", "reuse", "adapt", "recalibrate"
    );
    let mut right = 0;
    for truth in classes {
        let n = |d: DayDecision| {
            rows.iter()
                .filter(|c| c.class == truth && c.check.as_ref().map(|k| k.decision) == Some(d))
                .count()
        };
        right += n(truth);
        let label = match truth {
            DayDecision::Reuse => "none",
            DayDecision::Adapt => "small",
            DayDecision::Recalibrate => "large",
            DayDecision::SameDay => unreachable!("the study asks for every check"),
        };
        println!(
            "{label:<14} {:>7} {:>7} {:>12}",
            n(DayDecision::Reuse),
            n(DayDecision::Adapt),
            n(DayDecision::Recalibrate)
        );
    }
    println!("right: {right}/{}", rows.len());
    println!("\nshifts read per true shift (mean, lowest–highest; %)");
    for &(_, t, g) in &SHIFTS {
        let read: Vec<(f64, f64)> = rows
            .iter()
            .filter(|c| c.shift.threshold == t && c.shift.gain == g)
            .filter_map(|c| c.check.as_ref())
            .filter_map(|k| Some((k.threshold_shift?, k.gain_shift?)))
            .collect();
        let stat = |f: &dyn Fn(&(f64, f64)) -> f64| {
            let v: Vec<f64> = read.iter().map(f).collect();
            let n = v.len().max(1) as f64;
            format!(
                "{:+5.1} ({:+.0}…{:+.0})",
                100.0 * v.iter().sum::<f64>() / n,
                100.0 * v.iter().cloned().fold(f64::INFINITY, f64::min),
                100.0 * v.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            )
        };
        println!(
            "thr {:+4.0} gain {:+4.0}: thr read {}  gain read {}  (n={})",
            100.0 * t,
            100.0 * g,
            stat(&|r| r.0),
            stat(&|r| r.1),
            read.len()
        );
    }
    println!("\nfirst-trial RMSE after each decision (mean °; the same case without the check)");
    for d in classes {
        let sel: Vec<&Case> = rows
            .iter()
            .filter(|c| c.check.as_ref().map(|k| k.decision) == Some(d))
            .filter(|c| c.first_rmse_deg.is_finite())
            .collect();
        let mean = |f: &dyn Fn(&Case) -> f64| {
            sel.iter().map(|c| f(c)).sum::<f64>() / sel.len().max(1) as f64
        };
        println!(
            "{:<12} n={:<3} with check {:>6.2}°  without {:>6.2}°",
            d.to_string(),
            sel.len(),
            mean(&|c| c.first_rmse_deg),
            mean(&|c| c.unchecked_rmse_deg)
        );
    }
    Ok(())
}
