//! `fes-ilc script FILE.toml`: a headless workflow for one subject profile (docs/DESIGN.md, docs/FORMATS.md)
//! — zeroing, electrode check, model, sessions — on the same engine the TUI uses.
//!
//! ```toml
//! profile = "SIM-U1"            # id in the profiles directory (--profiles DIR)
//! subject = "unimpaired-1"      # optional: create the profile for this simulated
//!                               # subject if it does not exist yet (else: an error)
//! arm = "right"                 # optional, only used when creating (default right)
//! seed = 1                      # optional: seed of the simulated subject's noise
//!
//! [[step]]
//! kind = "zero"                 # docs/DESIGN.md, no stimulation; duration_s = 2.0
//!
//! [[step]]
//! kind = "electrode_check"      # docs/DESIGN.md; ramp_us_per_s = 20, cap_us = profile max,
//!                               # allow_no_response = false
//!
//! [[step]]
//! kind = "model"                # path = "model.json" (relative to this file), or
//! signals = 60                  # pretrain (cached under $FES_ILC_MODELS), with
//! subjects = ["unimpaired-1"]   # subjects (default all four built-in) and seed
//!
//! [[step]]
//! kind = "session"              # docs/DESIGN.md; every field defaults from the profile:
//! controller = "npoilc"         # controller, trajectory, iterations, trial_s, rest_s;
//! iterations = 10               # also online_update = true, report = true (SVG),
//!                                # calibrate = "auto" | "always" | "never"
//! ```
//!
//! Rules:
//! * The whole script is checked before anything runs: an unknown field, an unknown step
//!   kind, a field that does not apply to its step, an unknown controller, a bad
//!   trajectory or a missing model/zero offset is one line `FILE:LINE: field 'F': …`,
//!   exit 2, and no file is touched.
//! * Steps run in order on one set of devices (the profile's `device`). Each result is
//!   written back to the profile at once, atomically (zero offset + timestamp,
//!   electrode-check entry appended, model reference, last session), so a later failure
//!   keeps what earlier steps measured.
//! * A session without a `model` step before it uses the profile's model (its sha256 is
//!   checked); a session needs a zero offset (a `zero` step or one in the profile).
//! * Every session writes a record under `--records DIR` and `report.svg` in it.
//! * A failed step (zeroing rejected, no response at the electrodes, a session stopped
//!   by a safety stop or a signal) ends the script with exit 2 after saving what it has.
//! * `--json`: one object per line (`step_started`, `step_done`, `iteration`, `stopped`,
//!   …); the last line is `{"event":"summary", …}`.

use super::output::Reporter;
use super::run::print_model_notes;
use crate::control::CONTROLLERS;
use crate::model::pretrain::PretrainConfig;
use crate::plant::SubjectParams;
use crate::profile::{ArmSide, Profile, ProfileError, ProfileStore};
use crate::session::SessionEvent;
use crate::session::record::records_dir;
use crate::session::zeroing::ZeroingConfig;
use crate::signal::Trajectory;
use crate::workflow::calibrate::CalibratePolicy;
use crate::workflow::electrodes::{CheckPlan, detection_warning, electrode_check_step};
use crate::workflow::model::{ModelSource, obtain_model, profile_pretrain_config};
use crate::workflow::session::{SessionPlan, run_session};
use crate::workflow::zero::zero_sensor_step;
use crate::workflow::{Bench, BenchSettings, Sink, WorkflowEvent, open_profile_devices};
use anyhow::Context;
use serde::Deserialize;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use toml::Spanned;

#[derive(Debug, Clone, clap::Args)]
pub struct ScriptArgs {
    /// The workflow script (TOML): `profile = "ID"` and `[[step]]` tables.
    pub file: PathBuf,
    /// Only check the script (fields, controllers, trajectories, files); run nothing.
    #[arg(long)]
    pub check: bool,
    /// One JSON object per line; the last line is the summary.
    #[arg(long)]
    pub json: bool,
}

// ------------------------------------------------------------------ parsing

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScript {
    profile: Spanned<String>,
    #[serde(default)]
    subject: Option<Spanned<String>>,
    #[serde(default)]
    arm: Option<Spanned<String>>,
    #[serde(default)]
    seed: Option<Spanned<u64>>,
    #[serde(default)]
    step: Vec<Spanned<RawStep>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStep {
    kind: Spanned<String>,
    // zero
    duration_s: Option<Spanned<f64>>,
    // electrode_check
    ramp_us_per_s: Option<Spanned<f64>>,
    cap_us: Option<Spanned<u16>>,
    allow_no_response: Option<Spanned<bool>>,
    // model
    path: Option<Spanned<String>>,
    signals: Option<Spanned<usize>>,
    subjects: Option<Spanned<Vec<String>>>,
    // model and session
    seed: Option<Spanned<u64>>,
    // session
    controller: Option<Spanned<String>>,
    trajectory: Option<Spanned<String>>,
    iterations: Option<Spanned<usize>>,
    trial_s: Option<Spanned<f64>>,
    rest_s: Option<Spanned<f64>>,
    online_update: Option<Spanned<bool>>,
    report: Option<Spanned<bool>>,
    calibrate: Option<Spanned<String>>,
}

/// Step kinds and the fields each accepts (besides `kind`).
const KINDS: [(&str, &[&str]); 4] = [
    ("zero", &["duration_s"]),
    (
        "electrode_check",
        &["ramp_us_per_s", "cap_us", "allow_no_response"],
    ),
    ("model", &["path", "signals", "subjects", "seed"]),
    (
        "session",
        &[
            "controller",
            "trajectory",
            "iterations",
            "trial_s",
            "rest_s",
            "seed",
            "online_update",
            "report",
            "calibrate",
        ],
    ),
];

/// A checked step.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    Zero {
        duration_s: f64,
    },
    ElectrodeCheck {
        ramp_us_per_s: f64,
        cap_us: Option<u16>,
        allow_no_response: bool,
    },
    ModelFile {
        path: PathBuf,
    },
    ModelPretrain {
        config: PretrainConfig,
    },
    Session(SessionStep),
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct SessionStep {
    pub controller: Option<String>,
    pub trajectory: Option<String>,
    pub iterations: Option<usize>,
    pub trial_s: Option<f64>,
    pub rest_s: Option<f64>,
    pub seed: Option<u64>,
    pub online_update: bool,
    pub report: bool,
    /// Calibration to the person first (`auto` unless the script says `always`/`never`).
    pub calibrate: CalibratePolicy,
    /// Line of `trajectory` in the script, for errors found against the profile.
    pub trajectory_line: Option<usize>,
}

impl Step {
    pub fn kind(&self) -> &'static str {
        match self {
            Step::Zero { .. } => "zero",
            Step::ElectrodeCheck { .. } => "electrode_check",
            Step::ModelFile { .. } | Step::ModelPretrain { .. } => "model",
            Step::Session(_) => "session",
        }
    }
}

/// A checked script.
#[derive(Debug, Clone, PartialEq)]
pub struct Script {
    pub origin: String,
    pub profile: String,
    /// Simulated subject to create the profile from when it is missing.
    pub create_subject: Option<String>,
    pub arm: ArmSide,
    pub seed: u64,
    /// Steps with the 1-based line of their `kind`.
    pub steps: Vec<(Step, usize)>,
    /// Lines of `profile`, for errors found against the profile.
    profile_line: usize,
}

fn line_of(text: &str, pos: usize) -> usize {
    text[..pos.min(text.len())].matches('\n').count() + 1
}

fn invalid(
    origin: &str,
    line: usize,
    field: Option<&str>,
    message: impl Into<String>,
) -> anyhow::Error {
    ProfileError::Invalid {
        path: origin.to_string(),
        line,
        field: field.map(str::to_string),
        message: message.into(),
    }
    .into()
}

/// The key of a `key = value` line (1-based), if it is one.
fn key_on_line(text: &str, line: usize) -> Option<String> {
    let l = text.lines().nth(line.checked_sub(1)?)?.trim();
    if l.starts_with('#') || l.starts_with('[') {
        return None;
    }
    let (k, _) = l.split_once('=')?;
    let k = k.trim().trim_matches('"');
    (!k.is_empty()).then(|| k.to_string())
}

impl Script {
    /// Parse and check a script text; `origin` names the file in errors and `base` is the
    /// directory relative model paths start from.
    pub fn parse(text: &str, origin: &str, base: &Path) -> anyhow::Result<Script> {
        let raw: RawScript = toml::from_str(text).map_err(|e| {
            let message = e.message().trim().to_string();
            let line = e.span().map_or(0, |s| line_of(text, s.start));
            let quoted = message
                .split('`')
                .nth(1)
                .filter(|_| message.contains("field `"))
                .map(str::to_string);
            let field = quoted.or_else(|| key_on_line(text, line));
            invalid(origin, line, field.as_deref(), message)
        })?;
        let at = |s: std::ops::Range<usize>| line_of(text, s.start);
        crate::profile::check_id(raw.profile.get_ref())
            .map_err(|m| invalid(origin, at(raw.profile.span()), Some("profile"), m))?;
        if let Some(s) = &raw.subject {
            SubjectParams::resolve(s.get_ref())
                .map_err(|e| invalid(origin, at(s.span()), Some("subject"), e.to_string()))?;
        }
        let arm = match &raw.arm {
            Some(a) => a
                .get_ref()
                .parse::<ArmSide>()
                .map_err(|m| invalid(origin, at(a.span()), Some("arm"), m))?,
            None => ArmSide::Right,
        };
        if raw.step.is_empty() {
            return Err(invalid(
                origin,
                0,
                Some("step"),
                "no steps: add [[step]] tables (kind = zero | electrode_check | model | session)",
            ));
        }
        let mut steps = Vec::new();
        for s in &raw.step {
            let line = at(s.get_ref().kind.span());
            steps.push((check_step(s.get_ref(), text, origin, base)?, line));
        }
        Ok(Script {
            origin: origin.to_string(),
            profile: raw.profile.get_ref().clone(),
            create_subject: raw.subject.map(|s| s.into_inner()),
            arm,
            seed: raw.seed.map_or(1, |s| s.into_inner()),
            steps,
            profile_line: at(raw.profile.span()),
        })
    }

    /// Read and check a script file.
    pub fn load(path: &Path) -> anyhow::Result<Script> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("{origin}: {}", io_message(&e)))?;
        let base = path.parent().unwrap_or(Path::new("."));
        Script::parse(&text, &origin, base)
    }

    /// Checks that need the profile: a session has a model and a zero offset.
    fn check_against(&self, profile: &Profile) -> anyhow::Result<()> {
        let mut have_model = profile.model.is_some();
        let mut have_zero = profile.zero.is_some();
        for (step, line) in &self.steps {
            match step {
                Step::Zero { .. } => have_zero = true,
                Step::ModelFile { .. } | Step::ModelPretrain { .. } => have_model = true,
                Step::Session(s) => {
                    if !have_model {
                        return Err(invalid(
                            &self.origin,
                            *line,
                            Some("kind"),
                            format!(
                                "this session needs a model: profile '{}' has none, add a model step before it",
                                profile.id
                            ),
                        ));
                    }
                    if !have_zero {
                        return Err(invalid(
                            &self.origin,
                            *line,
                            Some("kind"),
                            format!(
                                "this session needs a zero offset: profile '{}' was never zeroed, add a zero step before it",
                                profile.id
                            ),
                        ));
                    }
                    let traj = s
                        .trajectory
                        .clone()
                        .unwrap_or_else(|| profile.session.trajectory.clone());
                    if s.trajectory.is_some()
                        && let Ok(t) = traj.parse::<Trajectory>()
                        && let Err(e) = t.check_readable()
                    {
                        return Err(invalid(
                            &self.origin,
                            s.trajectory_line.unwrap_or(*line),
                            Some("trajectory"),
                            e.to_string(),
                        ));
                    }
                    if let Ok(
                        Trajectory::Bell { amplitude_deg, .. }
                        | Trajectory::RaisedSine { amplitude_deg },
                    ) = traj.parse::<Trajectory>()
                        && amplitude_deg > profile.range_of_motion.max_deg
                    {
                        return Err(invalid(
                            &self.origin,
                            s.trajectory_line.unwrap_or(*line),
                            Some("trajectory"),
                            format!(
                                "amplitude {amplitude_deg}° is above the profile's range_of_motion.max_deg ({}°)",
                                profile.range_of_motion.max_deg
                            ),
                        ));
                    }
                }
                Step::ElectrodeCheck { .. } => {}
            }
        }
        Ok(())
    }
}

fn io_message(e: &std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::NotFound => "no such file".into(),
        std::io::ErrorKind::PermissionDenied => "permission denied".into(),
        _ => e.to_string(),
    }
}

fn check_step(s: &RawStep, text: &str, origin: &str, base: &Path) -> anyhow::Result<Step> {
    let at = |sp: std::ops::Range<usize>| line_of(text, sp.start);
    let kind = s.kind.get_ref().as_str();
    let Some((_, allowed)) = KINDS.iter().find(|(k, _)| *k == kind) else {
        return Err(invalid(
            origin,
            at(s.kind.span()),
            Some("kind"),
            format!(
                "unknown step kind '{kind}' (choose from: {})",
                KINDS.map(|(k, _)| k).join(", ")
            ),
        ));
    };
    // Which fields are set, with their lines.
    let mut present: Vec<(&str, usize)> = Vec::new();
    macro_rules! seen {
        ($($f:ident),*) => {$(
            if let Some(v) = &s.$f { present.push((stringify!($f), at(v.span()))); }
        )*};
    }
    seen!(
        duration_s,
        ramp_us_per_s,
        cap_us,
        allow_no_response,
        path,
        signals,
        subjects,
        seed,
        controller,
        trajectory,
        iterations,
        trial_s,
        rest_s,
        online_update,
        report,
        calibrate
    );
    for (f, line) in &present {
        if !allowed.contains(f) {
            return Err(invalid(
                origin,
                *line,
                Some(f),
                format!(
                    "does not apply to a '{kind}' step (it takes: {})",
                    allowed.join(", ")
                ),
            ));
        }
    }
    let range =
        |v: &Option<Spanned<f64>>, f: &str, lo: f64, hi: f64| -> anyhow::Result<Option<f64>> {
            match v {
                Some(x) if !(x.get_ref().is_finite() && (lo..=hi).contains(x.get_ref())) => {
                    Err(invalid(
                        origin,
                        at(x.span()),
                        Some(f),
                        format!("{} must be {lo}…{hi}", x.get_ref()),
                    ))
                }
                Some(x) => Ok(Some(*x.get_ref())),
                None => Ok(None),
            }
        };
    Ok(match kind {
        "zero" => Step::Zero {
            duration_s: range(&s.duration_s, "duration_s", 2.0, 60.0)?.unwrap_or(2.0),
        },
        "electrode_check" => {
            if let Some(c) = &s.cap_us
                && !(1..=crate::limits::HARD_MAX_PW_US).contains(c.get_ref())
            {
                return Err(invalid(
                    origin,
                    at(c.span()),
                    Some("cap_us"),
                    format!("{} must be 1…1000 µs", c.get_ref()),
                ));
            }
            Step::ElectrodeCheck {
                ramp_us_per_s: range(&s.ramp_us_per_s, "ramp_us_per_s", 1.0, 200.0)?
                    .unwrap_or(20.0),
                cap_us: s.cap_us.as_ref().map(|c| *c.get_ref()),
                allow_no_response: s.allow_no_response.as_ref().is_some_and(|b| *b.get_ref()),
            }
        }
        "model" => match (&s.path, &s.signals) {
            (Some(p), None) => {
                if s.subjects.is_some() || s.seed.is_some() {
                    let (f, l) = present
                        .iter()
                        .find(|(f, _)| *f == "subjects" || *f == "seed")
                        .copied()
                        .unwrap_or(("subjects", 0));
                    return Err(invalid(
                        origin,
                        l,
                        Some(f),
                        "applies only when pretraining (signals = N), not with path",
                    ));
                }
                let path = base.join(p.get_ref());
                if !path.is_file() {
                    return Err(invalid(
                        origin,
                        at(p.span()),
                        Some("path"),
                        format!("model file {} not found", path.display()),
                    ));
                }
                Step::ModelFile { path }
            }
            (None, Some(n)) => {
                if !(1..=100_000).contains(n.get_ref()) {
                    return Err(invalid(
                        origin,
                        at(n.span()),
                        Some("signals"),
                        format!("{} must be 1…100000", n.get_ref()),
                    ));
                }
                let mut config = PretrainConfig {
                    signals: *n.get_ref(),
                    ..PretrainConfig::default()
                };
                if let Some(subj) = &s.subjects {
                    if subj.get_ref().is_empty() {
                        return Err(invalid(
                            origin,
                            at(subj.span()),
                            Some("subjects"),
                            "must name at least one subject",
                        ));
                    }
                    for name in subj.get_ref() {
                        SubjectParams::resolve(name).map_err(|e| {
                            invalid(origin, at(subj.span()), Some("subjects"), e.to_string())
                        })?;
                    }
                    config.subjects = subj.get_ref().clone();
                }
                if let Some(seed) = &s.seed {
                    config.seed = *seed.get_ref();
                }
                Step::ModelPretrain { config }
            }
            (Some(p), Some(_)) => {
                return Err(invalid(
                    origin,
                    at(p.span()),
                    Some("path"),
                    "give either path (load) or signals (pretrain), not both",
                ));
            }
            (None, None) => {
                return Err(invalid(
                    origin,
                    at(s.kind.span()),
                    Some("path"),
                    "a model step needs path = \"FILE\" (load) or signals = N (pretrain)",
                ));
            }
        },
        _ => {
            if let Some(c) = &s.controller
                && !CONTROLLERS.contains(&c.get_ref().as_str())
            {
                return Err(invalid(
                    origin,
                    at(c.span()),
                    Some("controller"),
                    format!(
                        "unknown controller '{}' (choose from: {})",
                        c.get_ref(),
                        CONTROLLERS.join(", ")
                    ),
                ));
            }
            if let Some(t) = &s.trajectory
                && let Err(e) = t.get_ref().parse::<Trajectory>()
            {
                return Err(invalid(
                    origin,
                    at(t.span()),
                    Some("trajectory"),
                    e.to_string(),
                ));
            }
            if let Some(n) = &s.iterations
                && !(1..=100).contains(n.get_ref())
            {
                return Err(invalid(
                    origin,
                    at(n.span()),
                    Some("iterations"),
                    format!("{} must be 1…100", n.get_ref()),
                ));
            }
            let calibrate = match s
                .calibrate
                .as_ref()
                .map(|c| (c.get_ref().as_str(), c.span()))
            {
                None | Some(("auto", _)) => CalibratePolicy::Auto,
                Some(("always", _)) => CalibratePolicy::Always,
                Some(("never", _)) => CalibratePolicy::Never,
                Some((other, span)) => {
                    return Err(invalid(
                        origin,
                        at(span),
                        Some("calibrate"),
                        format!("'{other}' is not auto, always or never"),
                    ));
                }
            };
            Step::Session(SessionStep {
                calibrate,
                controller: s.controller.as_ref().map(|c| c.get_ref().clone()),
                trajectory: s.trajectory.as_ref().map(|c| c.get_ref().clone()),
                iterations: s.iterations.as_ref().map(|c| *c.get_ref()),
                trial_s: range(&s.trial_s, "trial_s", 1.0, 600.0)?,
                rest_s: range(&s.rest_s, "rest_s", 0.0, 600.0)?,
                seed: s.seed.as_ref().map(|c| *c.get_ref()),
                online_update: s.online_update.as_ref().is_none_or(|b| *b.get_ref()),
                report: s.report.as_ref().is_none_or(|b| *b.get_ref()),
                trajectory_line: s.trajectory.as_ref().map(|t| at(t.span())),
            })
        }
    })
}

// ------------------------------------------------------------------ running

/// What `script` shows of the engine's events: iteration lines (or JSON lines), stops,
/// and the model step's notes.
fn script_sink(rep: Reporter, step: usize) -> impl FnMut(WorkflowEvent) + Send {
    move |ev| match &ev {
        WorkflowEvent::Session(SessionEvent::TrialEnded { metrics: m, .. }) => {
            rep.progress(json!({
                "event": "iteration", "step": step, "iteration": m.iteration,
                "mse_rad2": m.mse_rad2, "rmse_rad": m.rmse_rad, "rmse_deg": m.rmse_deg,
                "max_abs_error_deg": m.max_abs_error_deg,
                "normalised_error": super::run::finite(m.normalised_error),
            }));
            if !rep.json {
                println!(
                    "  {:>9} {:>12.3e} {:>9.2} {:>11.2}",
                    m.iteration, m.mse_rad2, m.rmse_deg, m.max_abs_error_deg
                );
            }
        }
        WorkflowEvent::Session(SessionEvent::FatigueSuspected { finding, .. }) => {
            super::run::fatigue_line(rep, Some(step), finding)
        }
        WorkflowEvent::Session(SessionEvent::Stopped { t_s, cause }) => rep.progress(json!({
            "event": "stopped", "step": step, "t_s": t_s, "cause": cause,
            "message": cause.to_string(),
        })),
        other => print_model_notes(rep, other),
    }
}

struct Runner<'a> {
    script: &'a Script,
    rep: Reporter,
    bench: Bench,
}

impl Runner<'_> {
    fn check_stop(&self) -> anyhow::Result<()> {
        if let Some(c) = self.bench.estop.cause() {
            anyhow::bail!("script stopped: {c}");
        }
        Ok(())
    }

    fn run_step(&mut self, i: usize, step: &Step) -> anyhow::Result<Value> {
        let mut sink = script_sink(self.rep, i + 1);
        match step {
            Step::Zero { duration_s } => {
                let cfg = ZeroingConfig {
                    duration_s: *duration_s,
                    ..ZeroingConfig::default()
                };
                let z = zero_sensor_step(&mut self.bench, &cfg, &mut sink)?;
                if !self.rep.json {
                    println!(
                        "  offset {:.2}° · spread {:.2}° · {:.1} Hz",
                        z.offset_deg, z.spread_deg, z.rate_hz
                    );
                }
                Ok(
                    json!({"offset_deg": z.offset_deg, "spread_deg": z.spread_deg,
                    "rate_hz": z.rate_hz, "timestamp": z.timestamp}),
                )
            }
            Step::ElectrodeCheck {
                ramp_us_per_s,
                cap_us,
                allow_no_response,
            } => {
                let plan = CheckPlan {
                    ramp_us_per_s: *ramp_us_per_s,
                    cap_us: *cap_us,
                };
                let device_warning = detection_warning(&self.bench.profile);
                if let Some(w) = &device_warning {
                    eprintln!("fes-ilc: warning: {w}");
                }
                let r = electrode_check_step(&mut self.bench, &plan, &mut sink)?;
                let warning = r.history.as_ref().and_then(|h| h.warning.clone());
                if !self.rep.json {
                    println!(
                        "  {} · threshold {} · gain {} · {}",
                        r.verdict,
                        r.threshold_us.map_or("-".into(), |t| format!("{t:.0} µs")),
                        r.gain_deg_per_100us
                            .map_or("-".into(), |g| format!("{g:.1}°/100 µs")),
                        r.advice
                    );
                    if let Some(w) = &warning {
                        println!("  warning: {w}");
                    }
                }
                let v = json!({"verdict": r.verdict, "threshold_us": r.threshold_us,
                    "gain_deg_per_100us": r.gain_deg_per_100us, "advice": r.advice,
                    "warning": warning, "device_warning": device_warning,
                    "timestamp": r.timestamp});
                if r.verdict == crate::profile::Verdict::NoResponse && !allow_no_response {
                    anyhow::bail!("no response — {}", r.advice);
                }
                Ok(v)
            }
            Step::ModelFile { path } => self.model(&ModelSource::File(path.clone()), &mut sink),
            Step::ModelPretrain { config } => {
                self.model(&ModelSource::Pretrain(config.clone()), &mut sink)
            }
            Step::Session(s) => self.session(i, s, &mut sink),
        }
    }

    fn model(&mut self, source: &ModelSource, sink: Sink<'_>) -> anyhow::Result<Value> {
        let m = obtain_model(&mut self.bench, source, sink)?;
        if !self.rep.json {
            println!("  {} (sha256 {}…)", m.path.display(), &m.sha256[..12]);
        }
        Ok(json!({"path": m.path.display().to_string(), "sha256": m.sha256}))
    }

    fn session(&mut self, i: usize, s: &SessionStep, sink: Sink<'_>) -> anyhow::Result<Value> {
        if self.bench.model().is_none() {
            // No model step before: the profile's model, by the engine's rules.
            let fallback = profile_pretrain_config(&self.bench.profile, &PretrainConfig::default());
            obtain_model(
                &mut self.bench,
                &ModelSource::Profile { fallback },
                &mut *sink,
            )?;
        }
        let mut plan = SessionPlan::from_profile(&self.bench.profile)?;
        if let Some(c) = &s.controller {
            plan.controller = c.clone();
        }
        if let Some(t) = &s.trajectory {
            plan.trajectory = t.parse()?;
        }
        plan.iterations = s.iterations.unwrap_or(plan.iterations);
        plan.trial_s = s.trial_s.unwrap_or(plan.trial_s);
        plan.rest_s = s.rest_s.unwrap_or(plan.rest_s);
        plan.gains.online_update = s.online_update;
        plan.report = s.report;
        plan.calibrate = s.calibrate;
        self.bench.settings.seed = s.seed.unwrap_or(self.script.seed);
        let extra = &mut self.bench.settings.record_extra;
        extra.insert(
            "script".into(),
            toml::Value::String(self.script.origin.clone()),
        );
        extra.insert("script_step".into(), toml::Value::Integer(i as i64 + 1));
        let started = std::time::Instant::now();
        if !self.rep.json {
            println!(
                "  {} · {} · {} iterations × {:.1} s · rest {:.1} s",
                plan.controller, plan.trajectory, plan.iterations, plan.trial_s, plan.rest_s
            );
            println!("  iteration     MSE rad²  RMSE (°)  max |e| (°)");
        }
        let done = run_session(&mut self.bench, &plan, sink)?;
        let out = &done.outcome;
        let dir = done
            .record_dir
            .clone()
            .context("the session wrote no record")?;
        let sum = out.summary.clone();
        if !self.rep.json
            && let Some(s) = &sum
        {
            println!(
                "  mean RMSE {:.2}° · final RMSE {:.2}° · {} · record {}",
                s.mean_rmse_deg,
                s.final_rmse_deg,
                s.convergence_text(),
                dir.display()
            );
        }
        if let Some(c) = &out.stopped {
            anyhow::bail!("session stopped: {c}; record {}", dir.display());
        }
        Ok(json!({
            "controller": plan.controller,
            "controller_description": done.controller_description,
            "trajectory": plan.trajectory.to_string(),
            "iterations": out.iterations.len(),
            "completed": out.completed(),
            "final_rmse_deg": sum.as_ref().map(|s| s.final_rmse_deg),
            "mean_rmse_deg": sum.as_ref().map(|s| s.mean_rmse_deg),
            "convergence_iteration": sum.as_ref().and_then(|s| s.convergence_iteration),
            "mse_rad2": out.iterations.iter().map(|m| m.mse_rad2).collect::<Vec<_>>(),
            "normalised_error": out.iterations.iter().map(|m| super::run::finite(m.normalised_error)).collect::<Vec<_>>(),
            "record": dir.display().to_string(),
            "report": done.report.as_ref().map(|p| p.display().to_string()),
            "adapted_model": done.adapted,
            "fatigue": out.fatigue.map(crate::session::fatigue::FatigueNote::from),
            "seconds": started.elapsed().as_secs_f64(),
        }))
    }
}

/// Run `fes-ilc script`. `profiles_flag` / `records_flag` are the global flags.
pub fn run(
    args: ScriptArgs,
    profiles_flag: Option<&Path>,
    records_flag: Option<&Path>,
) -> anyhow::Result<()> {
    let rep = Reporter::new(args.json);
    let script = Script::load(&args.file)?;
    let store = ProfileStore::resolve(profiles_flag)?;
    let (profile, existing) = match store.find(&script.profile)? {
        Some(path) => (Profile::load(&path)?, Some(path)),
        None => match &script.create_subject {
            Some(subj) => (Profile::new_sim(&script.profile, subj, script.arm)?, None),
            None => {
                return Err(invalid(
                    &script.origin,
                    script.profile_line,
                    Some("profile"),
                    format!(
                        "profile '{}' not found in {} (create it with `fes-ilc profile new`, or set subject = \"NAME\" in the script)",
                        script.profile,
                        store.dir().display()
                    ),
                ));
            }
        },
    };
    script.check_against(&profile)?;
    // Before `--check` says ok and before any step writes into the profile.
    if script
        .steps
        .iter()
        .any(|(s, _)| matches!(s, Step::Session(x) if x.trajectory.is_none()))
    {
        profile.check_files()?;
    }
    let records = records_dir(records_flag)?;
    if args.check {
        let v = json!({"event": "summary", "script": script.origin, "profile": profile.id,
            "steps": script.steps.iter().map(|(s, _)| s.kind()).collect::<Vec<_>>(),
            "ok": true});
        if args.json {
            rep.summary(v);
        } else {
            println!(
                "{}: ok ({} steps for profile {})",
                script.origin,
                script.steps.len(),
                profile.id
            );
        }
        return Ok(());
    }

    // Signals stop stimulation at once (from the signal thread); outside a stimulating
    // step they end the process (files are only ever replaced atomically).
    // The process-wide stop: the panic hook triggers it too, so a panic in any thread
    // reaches this session's devices and the engine records it as the stop cause.
    let estop = crate::session::safety::global().clone();
    crate::session::safety::install_headless_stop_paths(&estop)?;
    let fallback =
        SubjectParams::resolve(script.create_subject.as_deref().unwrap_or("unimpaired-1"))?;
    let opened = open_profile_devices(&profile, &fallback, script.seed, true, &estop)
        .with_context(|| format!("connecting {}", profile.device.stimulator))?;
    let device_name = opened.name.clone();
    let mut settings = BenchSettings::new("script", script.seed);
    settings.records = Some(records);
    let mut bench = Bench::new(profile, Some(store), estop, settings);
    bench.attach(opened);
    let started = std::time::Instant::now();
    if !args.json {
        println!(
            "script {} · profile {} · device {}",
            script.origin, bench.profile.id, device_name
        );
    }
    let mut runner = Runner {
        script: &script,
        rep,
        bench,
    };
    let mut results = Vec::new();
    let mut failure = None;
    for (i, (step, line)) in script.steps.iter().enumerate() {
        if let Err(e) = runner.check_stop() {
            failure = Some(e);
            break;
        }
        rep.progress(
            json!({"event": "step_started", "step": i + 1, "kind": step.kind(), "line": line}),
        );
        if !args.json {
            println!("step {} · {} (line {line})", i + 1, step.kind());
        }
        let t = std::time::Instant::now();
        match runner.run_step(i, step) {
            Ok(mut v) => {
                if let Value::Object(m) = &mut v {
                    m.insert("event".into(), "step_done".into());
                    m.insert("step".into(), (i + 1).into());
                    m.insert("kind".into(), step.kind().into());
                    m.insert("step_seconds".into(), t.elapsed().as_secs_f64().into());
                }
                rep.progress(v.clone());
                results.push(v);
            }
            Err(e) => {
                failure = Some(e.context(format!(
                    "{}:{line}: step {} ({})",
                    script.origin,
                    i + 1,
                    step.kind()
                )));
                break;
            }
        }
    }
    runner.bench.detach();
    let profile = &runner.bench.profile;
    let profile_path = runner
        .bench
        .store
        .as_ref()
        .and_then(|s| s.find(&profile.id).ok().flatten())
        .or(existing);
    let summary = json!({
        "event": "summary",
        "script": script.origin,
        "profile": profile.id,
        "profile_path": profile_path.as_ref().map(|p| p.display().to_string()),
        "device": device_name,
        "steps_planned": script.steps.len(),
        "steps_completed": results.len(),
        "completed": failure.is_none(),
        "error": failure.as_ref().map(|e| format!("{e:#}").replace('\n', " ")),
        "zero_offset_deg": profile.zero.as_ref().map(|z| z.offset_deg),
        "last_session": profile.last_session.as_ref().map(|l| l.path.clone()),
        "steps": results,
        "seconds": started.elapsed().as_secs_f64(),
    });
    if args.json {
        rep.summary(summary);
    } else {
        println!(
            "{} of {} steps done in {:.1} s; profile {}",
            results.len(),
            script.steps.len(),
            started.elapsed().as_secs_f64(),
            profile_path
                .as_ref()
                .map_or("(not saved)".into(), |p| p.display().to_string())
        );
    }
    match failure {
        Some(e) => Err(e),
        None => Ok(()),
    }
}
