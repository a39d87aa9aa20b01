//! Running a checked script: one set of devices for all steps, each step's result
//! written back to the profile, progress as text or JSON lines, and a final summary.

use super::format::{Script, ScriptStep, SessionStep, invalid};
use crate::headless::events::{EventLines, finite};
use crate::headless::output::Reporter;
use crate::model::pretrain::PretrainConfig;
use crate::plant::SubjectParams;
use crate::profile::Profile;
use crate::session::SessionEvent;
use crate::session::zeroing::ZeroingConfig;
use crate::workflow::electrodes::{CheckPlan, detection_warning, electrode_check_step};
use crate::workflow::model::{ModelSource, obtain_model, profile_pretrain_config};
use crate::workflow::session::{SessionPlan, run_session};
use crate::workflow::zero::zero_sensor_step;
use crate::workflow::{Bench, BenchSettings, Sink, WorkflowEvent, open_profile_devices};
use anyhow::Context;
use serde_json::{Value, json};
use std::path::PathBuf;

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
    /// When a calibration finds a session's desired peak out of the arm's reach:
    /// `stop` before its trial 1 (exit 2; the calibration is kept), `scale` the
    /// trajectory to what the arm reached, or `keep` the target.
    #[arg(long, value_enum, default_value_t = crate::session::events::UnreachableAction::Stop)]
    pub unreachable: crate::session::events::UnreachableAction,
    /// Publish the sessions on the Lab Streaming Layer: a 100 Hz stream named after the
    /// profile id and its `-markers` stream (docs/FORMATS.md).
    #[arg(long)]
    pub lsl: bool,
}

/// What `script` shows of the engine's events: the lines `run` shows, each with the
/// step, and its own table of iterations in text.
fn script_sink(rep: Reporter, step: usize) -> impl FnMut(WorkflowEvent) + Send {
    let mut lines = EventLines::of_step(step);
    move |ev| {
        lines.show(rep, &ev);
        if !rep.json
            && let WorkflowEvent::Session(SessionEvent::TrialEnded { metrics: m, .. }) = &ev
        {
            println!(
                "  {:>9} {:>12.3e} {:>9.2} {:>11.2}",
                m.iteration, m.mse_rad2, m.rmse_deg, m.max_abs_error_deg
            );
        }
    }
}

struct Runner<'a> {
    script: &'a Script,
    rep: Reporter,
    bench: Bench,
    unreachable: crate::session::events::UnreachableAction,
}

impl Runner<'_> {
    fn check_stop(&self) -> anyhow::Result<()> {
        if let Some(c) = self.bench.estop.cause() {
            anyhow::bail!("script stopped: {c}");
        }
        Ok(())
    }

    fn run_step(&mut self, i: usize, step: &ScriptStep) -> anyhow::Result<Value> {
        let mut sink = script_sink(self.rep, i + 1);
        match step {
            ScriptStep::Zero { duration_s } => {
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
            ScriptStep::ElectrodeCheck {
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
            ScriptStep::ModelFile { path } => {
                self.model(&ModelSource::File(path.clone()), &mut sink)
            }
            ScriptStep::ModelPretrain { config } => {
                let config = if config.subjects.is_empty() && config.population.is_none() {
                    let base = PretrainConfig {
                        subjects: PretrainConfig::default().subjects,
                        ..config.clone()
                    };
                    profile_pretrain_config(&self.bench.profile, &base)
                } else {
                    config.clone()
                };
                self.model(&ModelSource::Pretrain(config), &mut sink)
            }
            ScriptStep::Session(s) => self.session(i, s, &mut sink),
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
        let profiles_dir = self.bench.store.as_ref().map(|st| st.dir().to_path_buf());
        let mut plan = SessionPlan::from_profile_in(&self.bench.profile, profiles_dir.as_deref())?;
        if let Some(p) = &s.protocol {
            let proto = crate::profile::protocol::Protocol::resolve(p, profiles_dir.as_deref())
                .map_err(|m| anyhow::anyhow!("step {}: protocol {m}", i + 1))?;
            plan.apply_protocol(&proto)?;
        }
        if let Some(p) = s.probes {
            plan.probes = p;
        }
        if s.probe_only {
            plan.probe_alone();
        }
        if let Some(c) = &s.controller {
            plan.controller = *c;
        }
        if let Some(t) = &s.trajectory {
            plan.trajectory = t.parse()?;
        }
        plan.iterations = s.iterations.unwrap_or(plan.iterations);
        plan.trial_s = s.trial_s.unwrap_or(plan.trial_s);
        plan.rest_s = s.rest_s.unwrap_or(plan.rest_s);
        // A script's own rest brings its own longest rest unless the profile set one.
        plan.max_rest_s = match (s.max_rest_s, s.rest_s) {
            (Some(m), _) => m,
            (None, Some(r)) if self.bench.profile.session.max_rest_s.is_none() => {
                r * crate::session::rest::DEFAULT_MAX_FACTOR
            }
            _ => plan.max_rest_s,
        }
        .max(plan.rest_s);
        plan.gains.online_update = s.online_update;
        plan.report = s.report && !s.probe_only;
        if !s.probe_only {
            plan.calibrate = s.calibrate;
        }
        plan.day_check = s.day_check;
        plan.unreachable = self.unreachable;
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
            if let Some(r) = crate::headless::run::rests_text(&out.rest_changes) {
                println!("  {r}");
            }
            if let Some(l) = &done.angle_latency {
                println!("  {}", crate::headless::run::latency_text(l));
            }
        }
        if !self.rep.json {
            for p in &out.probes {
                println!(
                    "  probe {} (output off): RMSE {:.2}° · max |e| {:.2}° · {}",
                    p.when, p.rmse_deg, p.max_abs_error_deg, p.file
                );
            }
        }
        if let Some(c) = &out.stopped {
            anyhow::bail!("session stopped: {c}; record {}", dir.display());
        }
        let target = out.target.clone();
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
            "normalised_error": out.iterations.iter().map(|m| finite(m.normalised_error)).collect::<Vec<_>>(),
            "record": dir.display().to_string(),
            "report": done.report.as_ref().map(|p| p.display().to_string()),
            "adapted_model": done.adapted,
            "fatigue": out.fatigue.map(crate::session::fatigue::FatigueNote::from),
            "rest_changes": out.rest_changes,
            "target": target,
            "protocol": plan.protocol,
            "probes": out.probes,
            "angle_latency": done.angle_latency,
            "lsl_dropped": done.lsl_dropped,
            "seconds": started.elapsed().as_secs_f64(),
        }))
    }
}

/// Run `fes-ilc script` in `folders` (the global flags, resolved).
pub fn run(args: ScriptArgs, folders: &crate::workflow::Folders) -> anyhow::Result<()> {
    let rep = Reporter::new(args.json);
    let script = Script::load(&args.file)?;
    let store = folders.profile_store()?;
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
        .any(|(s, _)| matches!(s, ScriptStep::Session(x) if x.trajectory.is_none()))
    {
        profile.check_files()?;
    }
    let records = folders.records.dir()?.to_path_buf();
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
    // The profile is ours until the script ends: no other process (a TUI, another
    // script, `profile edit`) writes it meanwhile. Read again under the lock.
    let lock = store.lock(&script.profile)?;
    let profile = match &existing {
        Some(path) => {
            let p = Profile::load(path)?;
            script.check_against(&p)?;
            p
        }
        None => profile,
    };
    let estop = crate::session::safety::global().clone();
    crate::session::safety::install_headless_stop_paths(&estop)?;
    let fallback =
        SubjectParams::resolve(script.create_subject.as_deref().unwrap_or("unimpaired-1"))?;
    let before = crate::workflow::sessions_before(Some(&records), &profile.id);
    let opened = open_profile_devices(&profile, &fallback, script.seed, true, &estop, before)
        .with_context(|| format!("connecting {}", profile.device.stimulator))?;
    let device_name = opened.name.clone();
    let mut settings = BenchSettings::new("script", script.seed);
    settings.models_dir = folders.models.clone();
    settings.records = Some(records);
    settings.lsl = args.lsl;
    let mut bench = Bench::new(profile, Some(store), estop, settings);
    bench.lock = Some(lock);
    // A stimulator that allows less than the profile's maximum lowers it, said up front.
    if let Some(note) = bench.attach(opened) {
        eprintln!("fes-ilc: note: {note}");
    }
    bench.ensure_lsl()?;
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
        unreachable: args.unreachable,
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
