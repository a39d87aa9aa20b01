//! `fes-ilc compare`: every controller on every simulated subject for several
//! trajectories, fatigue and sensor noise on, in parallel; the paper's Tables 3–5 for
//! this simulation next to the paper's human figures.

use super::output::Reporter;
use super::run::{RunArgs, run_planned};
use crate::control::ControllerKind;
use crate::control::factory::{self, ControllerGains};
use crate::model::cache;
use crate::model::hammerstein::HammersteinModel;
use crate::plant::SubjectParams;
use crate::profile::Profile;
use crate::session::EmergencyStop;
use crate::signal::Trajectory;
use crate::workflow::calibrate::{CalibratePolicy, person_of};
use crate::workflow::session::SessionPlan;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::json;
use std::path::PathBuf;

/// The default `--subjects`, as it can be typed back (the built-in subjects).
pub const DEFAULT_SUBJECTS: &str = "unimpaired-1,unimpaired-2,stroke-1,stroke-2";
/// The default `--controllers`, as it can be typed back (every controller).
pub const DEFAULT_CONTROLLERS: &str = "npoilc,npoilc-paper,ppoilc,pdilc,noilc";

#[derive(Debug, Clone, clap::Args)]
pub struct CompareArgs {
    /// Subjects (comma-separated built-in names or subject files).
    #[arg(long, value_delimiter = ',', default_value = DEFAULT_SUBJECTS)]
    pub subjects: Vec<String>,
    /// Controllers (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',', default_value = DEFAULT_CONTROLLERS)]
    pub controllers: Vec<ControllerKind>,
    /// Desired trajectories (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "bell:50,bell:35,sine:50")]
    pub trajectories: Vec<Trajectory>,
    /// Iterations (trials) per session, 1–100.
    #[arg(long, default_value_t = 10)]
    pub iterations: usize,
    /// Trial length (s).
    #[arg(long, default_value_t = 24.0)]
    pub trial_s: f64,
    /// Seed of the simulated subjects' noise (the same for every controller).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// One pretrained model file for every subject. Default: each case uses the model
    /// `fes-ilc run --subject S` would (pretrained on that built-in subject, the
    /// population prior for a subject file; cached, pretrained on first use).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Signals per subject when a cached model has to be pretrained (as `run`).
    #[arg(long, default_value_t = 300)]
    pub pretrain_signals: usize,
    /// One JSON object per line (one per finished case); the last line is the summary.
    #[arg(long)]
    pub json: bool,
    /// Also print what each controller does and each model's hash (long lines).
    #[arg(long)]
    pub verbose: bool,
}

/// One controller × subject × trajectory session.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub controller: ControllerKind,
    pub subject: String,
    pub trajectory: String,
    pub iterations: usize,
    pub completed: bool,
    /// Why the session stopped early (range of motion, …) or failed to start.
    pub stopped: Option<String>,
    pub final_rmse_deg: Option<f64>,
    pub mean_rmse_deg: Option<f64>,
    pub best_rmse_deg: Option<f64>,
    pub convergence_iteration: Option<usize>,
    pub rmse_deg: Vec<f64>,
    pub update_ms_max: f64,
    pub seconds: f64,
}

/// The paper's human results (5 healthy subjects): final RMSE (°), convergence iteration.
pub fn paper_figures(controller: ControllerKind) -> Option<(f64, f64)> {
    use ControllerKind::*;
    match controller {
        Pdilc => Some((8.02, 5.0)),
        Ppoilc => Some((9.74, 4.3)),
        Npoilc | NpoilcPaper => Some((4.87, 3.4)),
        Noilc => None,
    }
}

/// The profile and plan of one case: the simulated subject's in-memory profile (as
/// `run --subject S` has it), the paper's protocol (fixed 15 s rests), a target out of
/// reach kept (compared, never stopped), fatigue and noise on.
pub fn case_plan(
    a: &CompareArgs,
    controller: ControllerKind,
    subject: &SubjectParams,
    trajectory: &Trajectory,
    gains: &ControllerGains,
) -> (Profile, SessionPlan) {
    let max_pw_us = crate::limits::default_max_pw_us(subject.u_sat_us);
    let mut profile = Profile::in_memory_sim(&format!("SIM-{}", subject.name), subject, max_pw_us);
    profile.controller.name = controller;
    profile.session.trajectory = trajectory.to_string();
    profile.session.iterations = a.iterations;
    profile.session.trial_s = a.trial_s;
    profile.session.rest_s = COMPARE_REST_S;
    profile.session.max_rest_s = Some(COMPARE_REST_S);
    let plan = SessionPlan {
        controller,
        trajectory: trajectory.clone(),
        iterations: a.iterations,
        trial_s: a.trial_s,
        rest_s: COMPARE_REST_S,
        max_rest_s: COMPARE_REST_S,
        gains: *gains,
        report: true,
        calibrate: CalibratePolicy::Auto,
        // A built-in subject is known to its own model; a subject file is a new person.
        person: person_of(&profile.device.stimulator, &subject.name),
        overshoot_margin_deg: crate::session::engine::DEFAULT_OVERSHOOT_MARGIN_DEG,
        unreachable: crate::session::events::UnreachableAction::Keep,
        day_check: crate::session::day_check::DayCheckWhen::NewDay,
        probes: crate::session::probe::ProbePolicy::None,
        protocol: None,
    };
    (profile, plan)
}

/// The paper's rest between trials (s), fixed.
pub const COMPARE_REST_S: f64 = 15.0;

/// Run one case (never panics the whole comparison: errors become a stopped case).
pub fn run_case(
    a: &CompareArgs,
    controller: ControllerKind,
    subject: &SubjectParams,
    trajectory: &Trajectory,
    model: &HammersteinModel,
    gains: &ControllerGains,
) -> CaseResult {
    let started = std::time::Instant::now();
    let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let (profile, plan) = case_plan(a, controller, subject, trajectory, gains);
        run_planned(
            profile,
            &plan,
            subject,
            model,
            a.seed,
            true,
            &mut |_| {},
            &EmergencyStop::new(),
        )
    }));
    let mut c = CaseResult {
        controller,
        subject: subject.name.clone(),
        trajectory: trajectory.to_string(),
        iterations: 0,
        completed: false,
        stopped: None,
        final_rmse_deg: None,
        mean_rmse_deg: None,
        best_rmse_deg: None,
        convergence_iteration: None,
        rmse_deg: vec![],
        update_ms_max: 0.0,
        seconds: 0.0,
    };
    match res {
        Ok(Ok(done)) => {
            let out = done.outcome;
            c.iterations = out.iterations.len();
            c.completed = out.completed();
            c.stopped = out.stopped.as_ref().map(|s| s.to_string());
            c.rmse_deg = out.iterations.iter().map(|m| m.rmse_deg).collect();
            c.update_ms_max = out.update_ms.iter().cloned().fold(0.0, f64::max);
            if let Some(s) = out.summary {
                c.final_rmse_deg = Some(s.final_rmse_deg);
                c.mean_rmse_deg = Some(s.mean_rmse_deg);
                c.best_rmse_deg = Some(s.best_rmse_deg);
                c.convergence_iteration = s.convergence_iteration;
            }
        }
        Ok(Err(e)) => c.stopped = Some(format!("error: {e:#}")),
        Err(_) => c.stopped = Some("error: panic in the session".into()),
    }
    c.seconds = started.elapsed().as_secs_f64();
    c
}

/// Run every case in parallel; `on_case` sees each finished case (any order).
/// `models[i]` is the model of subject `a.subjects[i]`.
pub fn compare(
    a: &CompareArgs,
    models: &[HammersteinModel],
    gains: &ControllerGains,
    on_case: &(dyn Fn(&CaseResult) + Sync),
) -> anyhow::Result<Vec<CaseResult>> {
    let subjects: Vec<SubjectParams> = a
        .subjects
        .iter()
        .map(|s| SubjectParams::resolve(s))
        .collect::<Result<_, _>>()?;
    anyhow::ensure!(
        models.len() == subjects.len(),
        "one model per subject needed ({} for {})",
        models.len(),
        subjects.len()
    );
    let mut jobs = vec![];
    for c in &a.controllers {
        for (s, m) in subjects.iter().zip(models) {
            for t in &a.trajectories {
                jobs.push((*c, s, m, t));
            }
        }
    }
    let mut out: Vec<(usize, CaseResult)> = jobs
        .par_iter()
        .enumerate()
        .map(|(i, (c, s, m, t))| {
            let r = run_case(a, *c, s, t, m, gains);
            on_case(&r);
            (i, r)
        })
        .collect();
    out.sort_by_key(|(i, _)| *i);
    Ok(out.into_iter().map(|(_, r)| r).collect())
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

fn cell(v: Option<f64>, prec: usize) -> String {
    v.map(|x| format!("{x:.prec$}"))
        .unwrap_or_else(|| "—".into())
}

/// Width the text report keeps to (a terminal beside the app, a printed page).
pub const TEXT_WIDTH: usize = 100;

/// `text` wrapped at word boundaries to [`TEXT_WIDTH`], continuation lines indented.
fn wrap(text: &str, indent: &str) -> String {
    let mut out = String::new();
    let lead = &text[..text.len() - text.trim_start().len()];
    let mut line = lead.to_string();
    for w in text.split_whitespace() {
        if !line.trim().is_empty() && line.chars().count() + 1 + w.chars().count() > TEXT_WIDTH {
            out.push_str(&line);
            out.push('\n');
            line = indent.to_string();
        } else if !line.trim().is_empty() {
            line.push(' ');
        }
        line.push_str(w);
    }
    out.push_str(&line);
    out.push('\n');
    out
}

/// The three tables as text, [`TEXT_WIDTH`] columns wide: a row per controller and
/// trajectory, a column per subject, then the mean and the paper's human figure.
pub fn tables(a: &CompareArgs, cases: &[CaseResult]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let subjects: Vec<String> = {
        let mut v: Vec<String> = vec![];
        for c in cases {
            if !v.contains(&c.subject) {
                v.push(c.subject.clone());
            }
        }
        v
    };
    let traj: Vec<String> = a.trajectories.iter().map(|t| t.to_string()).collect();
    let short = |sub: &str| -> String {
        let s = sub.replace("unimpaired-", "u").replace("stroke-", "s");
        s.chars().take(8).collect()
    };
    type Pick = fn(&CaseResult) -> Option<f64>;
    // (title, value, decimals of a case, decimals of the mean, paper column)
    let tabs: [(&str, Pick, usize, usize, usize); 3] = [
        (
            "Table 3 — mean RMSE over all iterations (°)",
            |c| c.mean_rmse_deg,
            2,
            2,
            0,
        ),
        (
            "Table 4 — final-iteration RMSE (°)",
            |c| c.final_rmse_deg,
            2,
            2,
            1,
        ),
        (
            "Table 5 — convergence iteration (MSE ≤ 20 % of the peak, after it; — = not converged)",
            |c| c.convergence_iteration.map(|i| i as f64),
            0,
            1,
            2,
        ),
    ];
    for (title, pick, prec, mean_prec, paper_col) in tabs {
        let _ = write!(s, "\n{}", wrap(title, "  "));
        let _ = write!(s, "{:<13}{:<13}", "controller", "trajectory");
        for sub in &subjects {
            let _ = write!(s, " {:>8}", short(sub));
        }
        let _ = writeln!(s, " {:>8} {:>8}", "mean", "paper¹");
        for ctl in &a.controllers {
            for t in &traj {
                let _ = write!(s, "{ctl:<13}{t:<13}");
                let mut vals = vec![];
                for sub in &subjects {
                    let c = cases
                        .iter()
                        .find(|c| &c.controller == ctl && &c.subject == sub && &c.trajectory == t);
                    let v = c.and_then(pick);
                    let stopped = c.map(|c| !c.completed).unwrap_or(false);
                    if let Some(v) = v {
                        vals.push(v);
                    }
                    let txt = format!("{}{}", cell(v, prec), if stopped { "*" } else { "" });
                    let _ = write!(s, " {txt:>8}");
                }
                let paper = match (paper_col, paper_figures(*ctl)) {
                    (1, Some((f, _))) => format!("{f:.2}"),
                    (2, Some((_, k))) => format!("{k:.1}"),
                    _ => "—".into(),
                };
                let _ = writeln!(
                    s,
                    " {:>8} {:>8}",
                    cell(mean(vals.into_iter()), mean_prec),
                    paper
                );
            }
        }
    }
    let stopped: Vec<&CaseResult> = cases.iter().filter(|c| !c.completed).collect();
    if !stopped.is_empty() {
        let _ = writeln!(s, "\n* stopped early:");
        for c in stopped {
            let _ = write!(
                s,
                "{}",
                wrap(
                    &format!(
                        "  {} {} {} after {} iterations: {}",
                        c.controller,
                        c.subject,
                        c.trajectory,
                        c.iterations,
                        c.stopped.as_deref().unwrap_or("?")
                    ),
                    "      "
                )
            );
        }
    }
    let legend: Vec<String> = subjects
        .iter()
        .map(|sub| format!("{} = {sub}", short(sub)))
        .collect();
    let _ = write!(s, "\n{}", wrap(&legend.join(", "), ""));
    let _ = write!(
        s,
        "{}",
        wrap(
            &format!(
                "simulation: fatigue and 0.3° sensor noise on, {} iterations, seed {}. \
                 ¹ paper: 5 healthy humans (Tables 3–5).",
                a.iterations, a.seed
            ),
            ""
        )
    );
    s
}

pub fn run(a: CompareArgs, folders: &crate::workflow::Folders) -> anyhow::Result<()> {
    let rep = Reporter::new(a.json);
    anyhow::ensure!(
        (1..=100).contains(&a.iterations),
        "--iterations must be 1–100"
    );
    let models: Vec<HammersteinModel> = match a.model.as_deref() {
        Some(path) => vec![HammersteinModel::load(path)?; a.subjects.len()],
        None => a
            .subjects
            .iter()
            .map(|s| {
                let cfg = RunArgs::model_config_for(s, a.pretrain_signals);
                cache::obtain_in(
                    &folders.models,
                    None,
                    &cfg,
                    &mut |l| rep.note(&l),
                    &mut |_| {},
                )
            })
            .collect::<Result<_, _>>()?,
    };
    let model = &models[0];
    let gains = ControllerGains::default();
    let started = std::time::Instant::now();
    let total = a.controllers.len() * a.subjects.len() * a.trajectories.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let on_case = |c: &CaseResult| {
        let k = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
        if a.json {
            rep.progress(json!({
                "event": "case", "done": k, "total": total,
                "controller": c.controller, "subject": c.subject, "trajectory": c.trajectory,
                "final_rmse_deg": c.final_rmse_deg, "completed": c.completed, "stopped": c.stopped,
            }));
        } else {
            eprintln!(
                "[{k}/{total}] {} {} {}: final {}°{}",
                c.controller,
                c.subject,
                c.trajectory,
                cell(c.final_rmse_deg, 2),
                c.stopped
                    .as_ref()
                    .map(|s| format!(" (stopped: {s})"))
                    .unwrap_or_default()
            );
        }
    };
    let cases = compare(&a, &models, &gains, &on_case)?;
    let descriptions: serde_json::Map<String, serde_json::Value> = a
        .controllers
        .iter()
        .map(|c| {
            let b = factory::build(*c, model, &gains, crate::signal::TS_S);
            (c.to_string(), json!(b.describe()))
        })
        .collect();
    if a.json {
        let paper: serde_json::Map<String, serde_json::Value> = [
            ControllerKind::Pdilc,
            ControllerKind::Ppoilc,
            ControllerKind::Npoilc,
        ]
        .into_iter()
        .filter_map(|c| {
            paper_figures(c).map(|(f, k)| {
                (
                    c.to_string(),
                    json!({"final_rmse_deg": f, "convergence_iteration": k}),
                )
            })
        })
        .collect();
        rep.summary(json!({
            "event": "summary",
            "default_controller": factory::DEFAULT_CONTROLLER,
            "iterations": a.iterations,
            "seed": a.seed,
            "model_hash": model.content_hash(),
            "models": a.subjects.iter().zip(&models).map(|(s, m)| json!({
                "subject": s,
                "content_hash": m.content_hash(),
                "trained_on": m.provenance.subjects,
                "e_mse_rad2": m.provenance.e_mse_rad2,
            })).collect::<Vec<_>>(),
            "controllers": descriptions,
            "paper_5_healthy_humans": paper,
            "cases": cases,
            "seconds": started.elapsed().as_secs_f64(),
        }));
    } else {
        print!("{}", tables(&a, &cases));
        for (s, m) in a.subjects.iter().zip(&models) {
            let hash = if a.verbose {
                format!(", sha256 {}", m.content_hash())
            } else {
                String::new()
            };
            print!(
                "{}",
                wrap(
                    &format!(
                        "model for {s}: pretrained on {} (e_MSE {:.2e} rad²{hash})",
                        crate::workflow::model::trained_on(&m.provenance.subjects),
                        m.provenance.e_mse_rad2,
                    ),
                    "  "
                )
            );
        }
        println!("default controller: {}", factory::DEFAULT_CONTROLLER);
        if a.verbose {
            for (c, d) in &descriptions {
                print!(
                    "{}",
                    wrap(&format!("  {c}: {}", d.as_str().unwrap_or("")), "    ")
                );
            }
        } else {
            println!("what each controller does: --verbose (or the summary of --json)");
        }
    }
    Ok(())
}

#[cfg(test)]
mod default_list_tests {
    use super::*;
    use crate::plant::BUILTIN_SUBJECTS;

    #[test]
    fn the_default_lists_are_every_builtin_subject_and_controller() {
        assert_eq!(DEFAULT_SUBJECTS, BUILTIN_SUBJECTS.join(","));
        let all: Vec<&str> = ControllerKind::ALL.iter().map(|c| c.name()).collect();
        assert_eq!(DEFAULT_CONTROLLERS, all.join(","));
    }
}
