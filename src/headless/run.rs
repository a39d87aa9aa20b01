//! `fes-ilc run`: one headless session (docs/FORMATS.md) on the simulated subject.

use super::events::{EventLines, finite, print_model_notes};
use super::output::Reporter;
use crate::control::factory::ControllerGains;
use crate::device::DeviceSpec;
use crate::model::hammerstein::HammersteinModel;
use crate::model::pretrain::PretrainConfig;
use crate::plant::SubjectParams;
use crate::profile::Profile;
use crate::session::zeroing::ZeroingConfig;
use crate::session::{EmergencyStop, SessionEvent};
use crate::workflow::calibrate::{CalibratePolicy, Person};
use crate::workflow::config::SessionArgs;
use crate::workflow::model::{ModelSource, obtain_model};
use crate::workflow::session::{SessionDone, SessionPlan, run_session};
use crate::workflow::zero::zero_sensor_step;
use crate::workflow::{Bench, BenchSettings, Sink, WorkflowEvent, open_profile_devices};
use serde_json::json;
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    // The options `run` shares with the app and `demo`.
    #[command(flatten)]
    pub session: SessionArgs,
    /// Signals when the cached model has to be pretrained: on the built-in subject
    /// itself, or (four times as many in all) the population prior for a person the
    /// model has never seen (a subject file, a serial device, `--new-subject`).
    #[arg(long, default_value_t = 300)]
    pub pretrain_signals: usize,
    /// Maximum pulse width (µs, above 0, ≤ 1000). Default: the simulated subject's
    /// saturation + 100 µs; on a real stimulator the new-person 400 µs (docs/SAFETY.md).
    #[arg(long)]
    pub max_pw_us: Option<f64>,
    /// Turn fatigue off in the simulated subject.
    #[arg(long)]
    pub no_fatigue: bool,
    /// Device: `sim[:SUBJECT]` (the simulated subject, default), `serial:PATH` (an
    /// FSP/1 stimulator, e.g. the fes-ilc firmware or `fes-ilc emulate`),
    /// `rehastim2:PATH` (a RehaStim2, ScienceMode 2) or `rehamove:PATH` (a RehaMove3,
    /// ScienceMode 4); the last two need --current-ma.
    #[arg(long, default_value = "sim")]
    pub device: DeviceSpec,
    /// Separate angle sensor: a goniometer stream `serial:PATH[,BAUD]` or a Lab Streaming
    /// Layer stream `lsl:STREAM_NAME[:CHANNEL]` (default: ANGLE frames of the device).
    #[arg(long)]
    pub angle: Option<String>,
    /// Write the session record (samples, metrics, events, summary) under this folder.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Pseudonymous subject id in the record (default: SIM-<subject>; on a real
    /// stimulator `new-person`).
    #[arg(long)]
    pub subject_id: Option<String>,
    /// Keep the pretrained model fixed (no online update of NN1/NN2 between trials).
    #[arg(long)]
    pub no_online_update: bool,
    /// After the session, save the model as the online updates left it (start the next
    /// session from it with `--model`). With `--record` it is also kept in the record.
    #[arg(long)]
    pub save_model: Option<PathBuf>,
    /// Calibration to the person before the first trial (docs/METHOD.md): `auto` runs it
    /// for a person the model was not pretrained on (subject files, serial devices,
    /// `--new-subject`) unless the model is already calibrated; `always`; `never`.
    #[arg(long, value_enum, default_value_t = CalibratePolicy::Auto)]
    pub calibrate: CalibratePolicy,
    /// Treat a built-in subject as a new person: start from the population prior and
    /// calibrate, instead of its own pretrained model.
    #[arg(long)]
    pub new_subject: bool,
    /// Overshoot guard: cut the pulse width when the angle is more than this above
    /// the desired angle (°, 2–30, docs/SAFETY.md).
    #[arg(long, default_value_t = crate::session::engine::DEFAULT_OVERSHOOT_MARGIN_DEG)]
    pub overshoot_margin_deg: f64,
    /// When the calibration finds the desired peak out of the arm's reach: `stop`
    /// before trial 1 (exit 2; the calibration is kept), `scale` the trajectory to what
    /// the arm reached, or `keep` the target (never reported as fatigue).
    #[arg(long, value_enum, default_value_t = crate::session::events::UnreachableAction::Stop)]
    pub unreachable: crate::session::events::UnreachableAction,
    /// The new-day check of a model calibrated in an earlier session (docs/METHOD.md,
    /// "A new day"): `new-day` unless it was calibrated or checked earlier today,
    /// `always` (the electrodes were moved), `never`.
    #[arg(long, value_enum, default_value_t)]
    pub day_check: crate::session::day_check::DayCheckWhen,
    /// The same as `--day-check never`.
    #[arg(long)]
    pub no_day_check: bool,
    /// Pulse current (mA) on a `rehastim2:` / `rehamove:` device (required there).
    #[arg(long)]
    pub current_ma: Option<f64>,
    /// Pulse frequency (Hz, 1–50) on those devices (default 40).
    #[arg(long)]
    pub frequency_hz: Option<f64>,
    /// Stimulator channel (1–8) on those devices (default 1).
    #[arg(long)]
    pub channel: Option<u8>,
    /// Publish the session on the Lab Streaming Layer: a 100 Hz stream named after the
    /// subject id (angles, pulse width, current, iteration) and its `-markers` stream
    /// (docs/FORMATS.md). Stimulation never waits for a consumer.
    #[arg(long)]
    pub lsl: bool,
    /// A protocol (docs/FORMATS.md, "Protocols"): `paper`, `southampton` or a protocol
    /// file. Its trajectory, repetitions, trial and rest lengths and probes replace
    /// --trajectory, --iterations, --trial-s, --rest-s and --probes.
    #[arg(long)]
    pub protocol: Option<String>,
    /// Unassisted probe trials (output off, the person follows the target alone):
    /// before the first trial, after the last, both, or none.
    #[arg(long, value_enum, default_value_t = crate::session::probe::ProbePolicy::None)]
    pub probes: crate::session::probe::ProbePolicy,
    /// One JSON object per line; the last line is the summary.
    #[arg(long)]
    pub json: bool,
}

/// `run`'s shared options read as its own (`a.trajectory`, `a.iterations`).
impl RunArgs {
    /// Whether this session is for a person the model was not pretrained on.
    pub fn is_new_subject(&self) -> bool {
        self.new_subject
            || crate::workflow::calibrate::person_of(&self.device, &self.session.subject)
                == crate::workflow::calibrate::Person::New
    }

    pub fn gains(&self) -> ControllerGains {
        ControllerGains {
            online_update: !self.no_online_update,
            ..ControllerGains::default()
        }
    }

    pub fn pretrain_config(&self) -> PretrainConfig {
        if self.is_new_subject() {
            return Self::model_config_for("", self.pretrain_signals);
        }
        Self::model_config_for(&self.session.subject, self.pretrain_signals)
    }

    /// The pretraining `run --subject SUBJECT` uses when no `--model` is given: the
    /// built-in subject's own model, else (a person the model has not seen) the
    /// population prior, with as many signals in all as four subjects would have.
    pub fn model_config_for(subject: &str, pretrain_signals: usize) -> PretrainConfig {
        if SubjectParams::builtin(subject).is_some() {
            return PretrainConfig {
                signals: pretrain_signals,
                subjects: vec![subject.to_string()],
                ..PretrainConfig::default()
            };
        }
        PretrainConfig::population_prior(4 * pretrain_signals)
    }
}

/// Every argument check that needs no model: done before pretraining (which can take
/// a minute), so a typo is reported at once.
impl RunArgs {
    /// Take the protocol's session shape (`--protocol`) in place of the flags'.
    pub fn apply_protocol(&mut self) -> anyhow::Result<()> {
        let Some(spec) = &self.protocol else {
            return Ok(());
        };
        let p = crate::profile::protocol::Protocol::resolve(spec, None)
            .map_err(|m| anyhow::anyhow!("--protocol {m}"))?;
        self.session.follow(&p)?;
        self.probes = p.probes;
        Ok(())
    }

    pub fn validate(&self) -> anyhow::Result<(SubjectParams, DeviceSpec)> {
        let params = self.session.check()?;
        let spec = self.device.clone();
        if let Some(name) = spec.sim_subject() {
            SubjectParams::resolve(name)?;
        }
        if let Some(a) = &self.angle {
            crate::profile::check_angle_spec(&self.device, a)
                .map_err(|m| anyhow::anyhow!("--angle {m}"))?;
        }
        self.check_numbers(&params)?;
        // The limits the session will run within, so a trajectory beyond them is
        // refused now, not by a range stop.
        let prof = run_profile(self, &params)?;
        let r = &prof.range_of_motion;
        self.session
            .trajectory
            .check_within(r.min_deg, r.max_deg)
            .map_err(|m| anyhow::anyhow!("--{m}"))?;
        Ok((params, spec))
    }

    fn check_numbers(&self, p: &SubjectParams) -> anyhow::Result<f64> {
        let max = self
            .max_pw_us
            .unwrap_or_else(|| crate::limits::default_max_pw_us(p.u_sat_us));
        // 0 µs would be a "completed" session without any stimulation.
        anyhow::ensure!(
            max >= 1.0 && max <= crate::limits::hard_max_pw_us(),
            "--max-pw-us {max} is outside 1–1000 µs"
        );
        self.session.check_numbers()?;
        crate::limits::check_overshoot_margin_deg(self.overshoot_margin_deg)
            .map_err(|m| anyhow::anyhow!("--overshoot-margin-deg: {m}"))?;
        anyhow::ensure!(
            self.pretrain_signals >= 1,
            "--pretrain-signals must be at least 1"
        );
        Ok(max)
    }
}

/// The subject id `run` records on real hardware without `--subject-id`: a person, not
/// a simulated subject (no `SIM-` prefix).
pub const HARDWARE_SUBJECT_ID: &str = "new-person";

/// The in-memory profile `run` works on. On the simulated subject: its default limits
/// (maximum pulse width u_sat + 100 µs unless `--max-pw-us`, range of motion −15° …
/// θ_max − 5°), subject id `SIM-<subject>`. On a real stimulator (`serial:`,
/// `rehastim2:`, `rehamove:`) a person is behind it, whom `--subject` does not describe:
/// the new-person limits (docs/SAFETY.md: 400 µs capped to the device's range unless
/// `--max-pw-us`, −10…90°), subject id [`HARDWARE_SUBJECT_ID`]. Then the device,
/// controller and session lengths of the flags.
pub fn run_profile(a: &RunArgs, p: &SubjectParams) -> anyhow::Result<Profile> {
    let hardware = !a.device.is_sim();
    let id = a.subject_id.clone().unwrap_or_else(|| {
        if hardware {
            HARDWARE_SUBJECT_ID.to_string()
        } else {
            format!("SIM-{}", p.name)
        }
    });
    let mut prof = Profile::in_memory_sim(&id, p, a.check_numbers(p)?);
    if hardware {
        let person = crate::profile::device_defaults::limits_for_spec(&a.device, &p.name)?;
        prof.range_of_motion = person.range_of_motion;
        if a.max_pw_us.is_none() {
            prof.stimulation.max_pw_us = person.max_pw_us;
        }
    }
    prof.device.stimulator = a.device.clone();
    prof.device.angle = a
        .angle
        .as_deref()
        .map(str::parse)
        .transpose()
        .map_err(|m: String| anyhow::anyhow!("--angle {m}"))?;
    let current_set = a.current_ma.is_some() || a.frequency_hz.is_some() || a.channel.is_some();
    match a.device {
        DeviceSpec::ScienceMode(_) => {
            prof.stimulation.current_ma = a.current_ma;
            prof.stimulation.frequency_hz = a.frequency_hz;
            prof.stimulation.channel = a.channel;
        }
        _ if current_set => anyhow::bail!(
            "--current-ma, --frequency-hz and --channel apply to rehastim2:/rehamove: devices only"
        ),
        _ => {}
    }
    a.session.apply_to(&mut prof);
    Ok(prof)
}

/// The session `run` asks for: the plan of its profile (which holds the shared
/// options, [`SessionArgs::apply_to`]) with `run`'s own options over it.
pub fn session_plan(
    a: &RunArgs,
    profile: &Profile,
    gains: &ControllerGains,
) -> anyhow::Result<SessionPlan> {
    let mut plan = SessionPlan::from_profile(profile)?;
    plan.gains = *gains;
    plan.calibrate = a.calibrate;
    // A built-in subject on the simulator is no new person (unless `--new-subject`):
    // `auto` leaves its own pretrained model as it is.
    plan.person = if a.is_new_subject() {
        Person::New
    } else {
        Person::Builtin(a.session.subject.clone())
    };
    plan.overshoot_margin_deg = a.overshoot_margin_deg;
    plan.unreachable = a.unreachable;
    plan.day_check = if a.no_day_check {
        crate::session::day_check::DayCheckWhen::Never
    } else {
        a.day_check
    };
    plan.probes = a.probes;
    plan.protocol = a.protocol.as_ref().map(|p| {
        crate::profile::protocol::Protocol::resolve(p, None).map_or(p.clone(), |p| p.name)
    });
    Ok(plan)
}

/// The bench of `run`: its profile, records under `--record`, no devices yet.
pub fn run_bench(
    a: &RunArgs,
    params: &SubjectParams,
    estop: &EmergencyStop,
) -> anyhow::Result<Bench> {
    let mut settings = BenchSettings::new("run", a.session.seed);
    settings.records = a.record.clone();
    settings.lsl = a.lsl;
    Ok(Bench::new(
        run_profile(a, params)?,
        None,
        estop.clone(),
        settings,
    ))
}

/// How long `run` waits after connecting stopped a stimulation an earlier session left
/// on, before zeroing: the arm relaxes back to full extension.
pub const LEFT_OVER_SETTLE: std::time::Duration = std::time::Duration::from_secs(3);

/// Open and connect the profile's devices (the simulated subject behind `sim`, its
/// noise from `seed`, fatigue on or off).
pub fn attach_devices(
    bench: &mut Bench,
    params: &SubjectParams,
    seed: u64,
    fatigue: bool,
) -> anyhow::Result<()> {
    let before =
        crate::workflow::sessions_before(bench.settings.records.as_deref(), &bench.profile.id);
    let opened = open_profile_devices(&bench.profile, params, seed, fatigue, &bench.estop, before)?;
    for note in &opened.notes {
        eprintln!("fes-ilc: note: {}: {note}", opened.name);
    }
    if opened.stopped_left_over {
        // An arm that was being stimulated falls back after the stop: zeroing would
        // find it moving.
        eprintln!(
            "fes-ilc: note: waiting {} s for the arm to come to rest after that stop, then zeroing",
            LEFT_OVER_SETTLE.as_secs()
        );
        std::thread::sleep(LEFT_OVER_SETTLE);
    }
    // A stimulator that allows less than the limit lowers it, said up front.
    if let Some(note) = bench.attach(opened) {
        eprintln!("fes-ilc: note: {note}");
    }
    bench.ensure_lsl()?;
    Ok(())
}

/// Zeroing (no stimulation), then the ILC session on the bench's model; `sink` sees
/// every event. The adapted model stays in the bench (and the record).
pub fn zero_and_run(
    bench: &mut Bench,
    plan: &SessionPlan,
    sink: Sink<'_>,
) -> anyhow::Result<SessionDone> {
    zero_sensor_step(bench, &ZeroingConfig::default(), &mut *sink)
        .map_err(|e| anyhow::anyhow!("sensor zeroing failed: {e}"))?;
    Ok(run_session(bench, plan, sink)?)
}

/// One whole session of `plan` on `profile` with a model the caller already has
/// (`compare`, studies): the bench (no records), its devices (the simulated subject
/// `params` with noise `seed`), zeroing, then the session; `estop` can stop it from
/// any thread.
#[allow(clippy::too_many_arguments)]
pub fn run_planned(
    profile: Profile,
    plan: &SessionPlan,
    params: &SubjectParams,
    model: &HammersteinModel,
    seed: u64,
    fatigue: bool,
    sink: Sink<'_>,
    estop: &EmergencyStop,
) -> anyhow::Result<SessionDone> {
    let mut bench = Bench::new(
        profile,
        None,
        estop.clone(),
        BenchSettings::new("run", seed),
    );
    bench.use_model(model.clone());
    attach_devices(&mut bench, params, seed, fatigue)?;
    zero_and_run(&mut bench, plan, sink)
}

/// [`run_planned`] for `run`'s flags (their profile and plan; records under
/// `--record`).
pub fn run_session_with(
    a: &RunArgs,
    params: &SubjectParams,
    model: &HammersteinModel,
    gains: &ControllerGains,
    sink: Sink<'_>,
    estop: &EmergencyStop,
) -> anyhow::Result<SessionDone> {
    let mut bench = run_bench(a, params, estop)?;
    bench.use_model(model.clone());
    attach_devices(&mut bench, params, a.session.seed, !a.no_fatigue)?;
    let plan = session_plan(a, &bench.profile, gains)?;
    zero_and_run(&mut bench, &plan, sink)
}

/// The angle sensor's latency in one line (`lsl:` angle streams).
pub(crate) fn latency_text(l: &crate::device::lsl_angle::Latency) -> String {
    format!(
        "angle stream latency: mean {:.1} ms · max {:.1} ms · last {:.1} ms ({} samples)",
        l.mean_ms, l.max_ms, l.last_ms, l.samples
    )
}

/// The rests of a session in one phrase, when it lengthened them.
pub(crate) fn rests_text(changes: &[crate::session::rest::RestChange]) -> Option<String> {
    let (first, last) = (changes.first()?, changes.last()?);
    let after: Vec<String> = changes.iter().map(|c| c.iteration.to_string()).collect();
    Some(format!(
        "rests lengthened {:.0} → {:.0} s (after trial {}): the pulse width neared its maximum",
        first.from_s,
        last.to_s,
        after.join(", ")
    ))
}

pub fn run(mut a: RunArgs, folders: &crate::workflow::Folders) -> anyhow::Result<()> {
    // A record only when asked for: `--record DIR`, else the global `--records DIR`.
    if a.record.is_none() {
        a.record = folders.records.flag.clone();
    }
    let rep = Reporter::new(a.json);
    a.apply_protocol()?;
    let (params, _) = a.validate()?;
    // SIGINT / SIGTERM / SIGHUP stop stimulation at once (the STOP goes to the device
    // from the signal thread); the engine then ends the session and the record says why.
    // The process-wide stop: the panic hook triggers it too, so a panic in any thread
    // reaches this session's devices and the engine records it as the stop cause.
    let estop = crate::session::safety::global().clone();
    crate::session::safety::install_headless_stop_paths(&estop)?;
    let mut bench = run_bench(&a, &params, &estop)?;
    bench.settings.models_dir = folders.models.clone();
    let source = match &a.session.model {
        Some(p) => ModelSource::File(p.clone()),
        None => {
            let cfg = a.pretrain_config();
            let cache = crate::model::cache::cache_path_in(&bench.settings.models_dir, &cfg);
            if !cache.exists() {
                rep.progress(json!({
                    "event": "pretrain", "stage": "started", "signals": cfg.signals,
                    "subjects": cfg.subjects, "cache": cache.display().to_string(),
                }));
            }
            ModelSource::Pretrain(cfg)
        }
    };
    // The model first: a stimulator is connected only when the session is about to run
    // (an idle link during a long pretraining would only trip the board's watchdog).
    obtain_model(&mut bench, &source, &mut |ev| print_model_notes(rep, &ev))?;
    attach_devices(&mut bench, &params, a.session.seed, !a.no_fatigue)?;
    let model_hash = bench.model().map(|m| m.content_hash());
    let started = std::time::Instant::now();
    if !a.json {
        // Behind a real device is a person: the new-person limits, not `--subject`'s.
        let who = match &a.device {
            DeviceSpec::Sim(None) => format!("subject {}", params.name),
            DeviceSpec::Sim(Some(name)) => format!("subject {name}"),
            d => format!(
                "device {d} (new-person limits: max {} µs, ROM {:.0}…{:.0}°)",
                bench.max_pw_us(),
                bench.profile.range_of_motion.min_deg,
                bench.profile.range_of_motion.max_deg
            ),
        };
        println!(
            "{who} · controller {} · trajectory {} · {} iterations · seed {}",
            a.session.controller, a.session.trajectory, a.session.iterations, a.session.seed
        );
        println!("iteration     MSE rad²  RMSE (°)  max |e| (°)  ‖e‖/‖y_d‖");
    }
    let mut lines = EventLines::default();
    let plan = session_plan(&a, &bench.profile, &a.gains())?;
    let done = zero_and_run(&mut bench, &plan, &mut |ev| {
        lines.show(rep, &ev);
        if !rep.json
            && let WorkflowEvent::Session(SessionEvent::TrialEnded { metrics: m, .. }) = &ev
        {
            println!(
                "{:>9} {:>12.3e} {:>9.2} {:>11.2} {:>9.3}",
                m.iteration, m.mse_rad2, m.rmse_deg, m.max_abs_error_deg, m.normalised_error
            );
        }
    })?;
    if let (Some(p), true) = (&a.save_model, done.adapted)
        && let Some(m) = bench.model()
    {
        m.save(p)
            .map_err(|e| anyhow::anyhow!("saving the adapted model: {e}"))?;
    }
    let (out, description, record_dir) =
        (done.outcome, done.controller_description, done.record_dir);
    let s = out.summary.clone();
    let summary = json!({
        "event": "summary",
        "subject": params.name,
        "controller": a.session.controller,
        "controller_description": description,
        "trajectory": a.session.trajectory.to_string(),
        "seed": a.session.seed,
        "iterations": out.iterations.len(),
        "completed": out.completed(),
        "stopped": out.stopped.as_ref().map(|c| c.to_string()),
        "final_rmse_deg": s.as_ref().map(|s| s.final_rmse_deg),
        "mean_rmse_deg": s.as_ref().map(|s| s.mean_rmse_deg),
        "best_rmse_deg": s.as_ref().map(|s| s.best_rmse_deg),
        "convergence_iteration": s.as_ref().and_then(|s| s.convergence_iteration),
        "mse_rad2": out.iterations.iter().map(|m| m.mse_rad2).collect::<Vec<_>>(),
        "rmse_deg": out.iterations.iter().map(|m| m.rmse_deg).collect::<Vec<_>>(),
        "normalised_error": out.iterations.iter().map(|m| finite(m.normalised_error)).collect::<Vec<_>>(),
        "update_ms_max": out.update_ms.iter().cloned().fold(0.0, f64::max),
        "overshoot_guard_episodes": out.overshoot_guard_episodes,
        "calibration": out.calibration,
        "day_check": out.day_check,
        "target": out.target,
        "fatigue": out.fatigue.map(crate::session::fatigue::FatigueNote::from),
        "rest_changes": out.rest_changes,
        "probes": out.probes,
        "model_hash": model_hash,
        "record": record_dir.as_ref().map(|d| d.display().to_string()),
        "report": done.report.as_ref().map(|d| d.display().to_string()),
        "angle_latency": done.angle_latency,
        "lsl_dropped": done.lsl_dropped,
        "seconds": started.elapsed().as_secs_f64(),
    });
    if !a.json {
        if let Some(l) = &done.angle_latency {
            println!("{}", latency_text(l));
        }
        if let Some(d) = done.lsl_dropped.filter(|d| *d > 0) {
            println!("Lab Streaming Layer: {d} item(s) dropped (the publisher fell behind)");
        }
    }
    if a.json {
        rep.summary(summary);
    } else if let Some(s) = s {
        println!("{description}");
        if let Some(c) = &out.calibration {
            println!(
                "calibration: {:.1} s of stimulation, threshold {:.0} µs, top {:.0} µs, peak {:.1}° · e_MSE {:.2e} → {:.2e} rad² (prior → fitted)",
                c.fit.stimulation_s,
                c.fit.threshold_us,
                c.fit.top_us,
                c.fit.peak_angle_deg,
                c.fit.prior_e_mse_rad2,
                c.fit.e_mse_rad2
            );
            if let Some(p) = &c.reach_probe {
                println!("{}", p.message());
            }
        }
        println!(
            "overshoot guard: {} episode(s)",
            out.overshoot_guard_episodes
        );
        if let Some(f) = &out.fatigue {
            println!("{} — {}", f.message(), f.advice());
        }
        if let Some(r) = rests_text(&out.rest_changes) {
            println!("{r}");
        }
        for p in &out.probes {
            println!(
                "probe {} (output off): RMSE {:.2}° · max |e| {:.2}° · {}",
                p.when, p.rmse_deg, p.max_abs_error_deg, p.file
            );
        }
        println!(
            "mean RMSE {:.2}° · final RMSE {:.2}° · best {:.2}° (iteration {}) · {}",
            s.mean_rmse_deg,
            s.final_rmse_deg,
            s.best_rmse_deg,
            s.best_iteration,
            s.convergence_text()
        );
    }
    if let (Some(d), Some(r)) = (
        record_dir.as_ref().filter(|_| !a.json),
        done.report.as_ref(),
    ) {
        println!("record {} · report {}", d.display(), r.display());
    }
    if let Some(c) = out.stopped {
        anyhow::bail!("session stopped: {c}");
    }
    Ok(())
}
