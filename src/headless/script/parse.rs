//! The script's TOML form and its parser: every field is checked against its step kind
//! and its range, and an error names the file, the line and the field.

use super::format::{Script, ScriptStep, SessionStep, invalid};
use crate::control::ControllerKind;
use crate::model::pretrain::PretrainConfig;
use crate::plant::SubjectParams;
use crate::profile::ArmSide;
use crate::signal::Trajectory;
use crate::workflow::calibrate::CalibratePolicy;
use serde::Deserialize;
use std::path::Path;
use toml::Spanned;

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
    max_rest_s: Option<Spanned<f64>>,
    online_update: Option<Spanned<bool>>,
    report: Option<Spanned<bool>>,
    calibrate: Option<Spanned<String>>,
    protocol: Option<Spanned<String>>,
    probes: Option<Spanned<String>>,
    day_check: Option<Spanned<String>>,
}

/// Step kinds and the fields each accepts (besides `kind`).
const KINDS: [(&str, &[&str]); 5] = [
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
            "max_rest_s",
            "seed",
            "online_update",
            "report",
            "calibrate",
            "protocol",
            "probes",
            "day_check",
        ],
    ),
    ("probe", &["trajectory", "trial_s", "seed"]),
];
fn line_of(text: &str, pos: usize) -> usize {
    text[..pos.min(text.len())].matches('\n').count() + 1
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
            // The one default arm of every command that creates a profile.
            None => ArmSide::Left,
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
}

fn io_message(e: &std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::NotFound => "no such file".into(),
        std::io::ErrorKind::PermissionDenied => "permission denied".into(),
        _ => e.to_string(),
    }
}

fn check_step(s: &RawStep, text: &str, origin: &str, base: &Path) -> anyhow::Result<ScriptStep> {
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
        max_rest_s,
        online_update,
        report,
        calibrate,
        protocol,
        probes,
        day_check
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
    let checked = |v: &Option<Spanned<f64>>,
                   f: &str,
                   check: fn(f64) -> Result<(), String>|
     -> anyhow::Result<Option<f64>> {
        match v {
            Some(x) => check(*x.get_ref())
                .map(|()| Some(*x.get_ref()))
                .map_err(|m| invalid(origin, at(x.span()), Some(f), m)),
            None => Ok(None),
        }
    };
    Ok(match kind {
        "zero" => ScriptStep::Zero {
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
            ScriptStep::ElectrodeCheck {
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
                ScriptStep::ModelFile { path }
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
                // Without `subjects` the profile's person decides (the one "new
                // person" rule): its built-in subject, else the population prior.
                let mut config = PretrainConfig {
                    signals: *n.get_ref(),
                    subjects: Vec::new(),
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
                ScriptStep::ModelPretrain { config }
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
            let controller = match &s.controller {
                Some(c) => match c.get_ref().parse::<ControllerKind>() {
                    Ok(k) => Some(k),
                    Err(e) => {
                        return Err(invalid(
                            origin,
                            at(c.span()),
                            Some("controller"),
                            e.to_string(),
                        ));
                    }
                },
                None => None,
            };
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
                && let Err(m) = crate::limits::check_iterations(*n.get_ref())
            {
                return Err(invalid(origin, at(n.span()), Some("iterations"), m));
            }
            let calibrate = match &s.calibrate {
                None => CalibratePolicy::Auto,
                Some(c) => c
                    .get_ref()
                    .parse::<CalibratePolicy>()
                    .map_err(|m| invalid(origin, at(c.span()), Some("calibrate"), m))?,
            };
            if let (Some(m), Some(r)) = (&s.max_rest_s, &s.rest_s)
                && m.get_ref() < r.get_ref()
            {
                return Err(invalid(
                    origin,
                    at(m.span()),
                    Some("max_rest_s"),
                    format!("{} must not be below rest_s ({})", m.get_ref(), r.get_ref()),
                ));
            }
            let probes = match &s.probes {
                Some(p) => Some(
                    p.get_ref()
                        .parse::<crate::session::probe::ProbePolicy>()
                        .map_err(|m| invalid(origin, at(p.span()), Some("probes"), m))?,
                ),
                None => None,
            };
            let day_check = match &s.day_check {
                Some(p) => p
                    .get_ref()
                    .parse::<crate::session::day_check::DayCheckWhen>()
                    .map_err(|m| invalid(origin, at(p.span()), Some("day_check"), m))?,
                None => Default::default(),
            };
            // A shipped protocol or a file is checked now; a name is looked up in the
            // profiles folder when the step runs.
            if let Some(p) = &s.protocol {
                let path = base.join(p.get_ref());
                let checked = if path.is_file() || p.get_ref().ends_with(".toml") {
                    crate::profile::protocol::Protocol::load(&path).map(|_| ())
                } else {
                    Ok(())
                };
                checked.map_err(|m| invalid(origin, at(p.span()), Some("protocol"), m))?;
            }
            ScriptStep::Session(SessionStep {
                probe_only: kind == "probe",
                protocol: s.protocol.as_ref().map(|p| {
                    let path = base.join(p.get_ref());
                    if path.is_file() {
                        path.display().to_string()
                    } else {
                        p.get_ref().clone()
                    }
                }),
                probes,
                day_check,
                calibrate,
                controller,
                trajectory: s.trajectory.as_ref().map(|c| c.get_ref().clone()),
                iterations: s.iterations.as_ref().map(|c| *c.get_ref()),
                trial_s: checked(&s.trial_s, "trial_s", crate::limits::check_trial_s)?,
                rest_s: checked(&s.rest_s, "rest_s", crate::limits::check_rest_s)?,
                max_rest_s: checked(&s.max_rest_s, "max_rest_s", crate::limits::check_rest_s)?,
                seed: s.seed.as_ref().map(|c| *c.get_ref()),
                online_update: s.online_update.as_ref().is_none_or(|b| *b.get_ref()),
                report: s.report.as_ref().is_none_or(|b| *b.get_ref()),
                trajectory_line: s.trajectory.as_ref().map(|t| at(t.span())),
                max_rest_line: s.max_rest_s.as_ref().map(|t| at(t.span())),
            })
        }
    })
}
