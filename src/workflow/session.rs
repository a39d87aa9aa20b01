//! The session step: the ILC session on the bench's devices and model, limited by the
//! profile, with its record (`zero_offset` entry, every sample, metrics, events,
//! summary), `report.svg`, and the adapted model kept for the next session.

use super::calibrate::{CalibratePolicy, Person, calibrates};
use super::{Bench, Sink, WorkflowError, WorkflowEvent};
use crate::control::Limiter;
use crate::control::factory::{self, ControllerGains};
use crate::control::from_below::FromBelow;
use crate::profile::protocol::Protocol;
use crate::profile::{LastSession, ModelRef, Profile};
use crate::session::calibration::{CalibrationConfig, calibrate};
use crate::session::day_check::{
    DayCheckConfig, DayCheckWhen, DayDecision, day_check, skipped_same_day,
};
use crate::session::events::{TargetCheck, UnreachableAction};
use crate::session::probe::{ProbePolicy, ProbeResult, ProbeWhen, run_probe};
use crate::session::record::{MODEL_FILE, RecordConfig, RecordWriter};
use crate::session::zeroing::rfc3339_utc;
use crate::session::{SessionConfig, SessionEngine, SessionEvent, SessionOutcome, StopCause};
use crate::signal::{TS_S, Trajectory};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

/// What to run; the limits (maximum pulse width, rate limit, range of motion) always
/// come from the profile.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionPlan {
    pub controller: crate::control::ControllerKind,
    pub trajectory: Trajectory,
    pub iterations: usize,
    pub trial_s: f64,
    pub rest_s: f64,
    /// The longest rest the session may lengthen to (docs/METHOD.md, "Rest
    /// adaptation"); `rest_s` keeps the rests fixed.
    pub max_rest_s: f64,
    pub gains: ControllerGains,
    /// Write `report.svg` into the record.
    pub report: bool,
    /// Calibration to the person before the first trial ([`super::calibrate`]).
    pub calibrate: CalibratePolicy,
    /// Who is behind the device (see [`super::calibrate::calibrates`]).
    pub person: Person,
    /// Overshoot guard margin above the desired angle (°, docs/SAFETY.md).
    pub overshoot_margin_deg: f64,
    /// What to do when the calibration finds the desired peak out of reach.
    pub unreachable: crate::session::events::UnreachableAction,
    /// When to check a model calibrated in an earlier session on the arm before the
    /// first trial ([`crate::session::day_check`]).
    pub day_check: DayCheckWhen,
    /// Unassisted probe trials before the first / after the last stimulated trial.
    pub probes: ProbePolicy,
    /// The protocol this plan follows (recorded with the session), if any.
    pub protocol: Option<String>,
}

impl SessionPlan {
    /// The profile's session defaults, controller and gains; a profile that names a
    /// protocol gets the protocol's shape (a user's protocol is looked up in the
    /// profiles folder `profiles_dir`).
    pub fn from_profile_in(
        p: &Profile,
        profiles_dir: Option<&Path>,
    ) -> Result<Self, WorkflowError> {
        let mut plan = Self::from_profile(p)?;
        if let Some(name) = &p.session.protocol {
            let proto = Protocol::resolve(name, profiles_dir).map_err(WorkflowError::Invalid)?;
            plan.apply_protocol(&proto)?;
        }
        Ok(plan)
    }

    /// Follow `proto`: its trajectory, repetitions, trial and rest lengths and probes.
    pub fn apply_protocol(&mut self, proto: &Protocol) -> Result<(), WorkflowError> {
        self.trajectory = proto.trajectory.parse()?;
        self.iterations = proto.repetitions;
        self.trial_s = proto.trial_s;
        self.rest_s = proto.rest_s;
        self.max_rest_s = proto.longest_rest_s();
        self.probes = proto.probes;
        self.protocol = Some(proto.name.clone());
        Ok(())
    }

    /// One unassisted probe on its own (`probe.csv`): no trials, nothing stimulated,
    /// no calibration and no new-day check (a script's `probe` step, the TUI's key).
    pub fn probe_alone(&mut self) {
        self.iterations = 0;
        self.probes = ProbePolicy::Before;
        self.calibrate = CalibratePolicy::Never;
        self.report = false;
    }

    /// The profile's session defaults, controller and gains (without its protocol).
    pub fn from_profile(p: &Profile) -> Result<Self, WorkflowError> {
        Ok(Self {
            controller: p.controller.name,
            trajectory: p.session.trajectory.parse()?,
            iterations: p.session.iterations,
            trial_s: p.session.trial_s,
            rest_s: p.session.rest_s,
            max_rest_s: p.session.longest_rest_s(),
            gains: p
                .controller
                .controller_gains()
                .map_err(WorkflowError::Invalid)?,
            report: true,
            calibrate: CalibratePolicy::Auto,
            person: Person::of_stimulator(&p.device.stimulator),
            overshoot_margin_deg: crate::session::engine::DEFAULT_OVERSHOOT_MARGIN_DEG,
            unreachable: Default::default(),
            day_check: DayCheckWhen::NewDay,
            probes: p.session.probes.unwrap_or_default(),
            protocol: None,
        })
    }

    /// The engine's configuration for this plan on `profile`'s limits, with the
    /// pulse-width ceiling decided when the devices were attached ([`Bench::max_pw_us`]).
    pub fn session_config(
        &self,
        profile: &Profile,
        max_pw_us: u16,
        zero_offset_rad: f64,
    ) -> SessionConfig {
        SessionConfig {
            iterations: self.iterations,
            trial_samples: (self.trial_s / TS_S).round() as usize,
            ts_s: TS_S,
            rest_s: self.rest_s,
            max_rest_s: self.max_rest_s.max(self.rest_s),
            trajectory: self.trajectory.clone(),
            limiter: Limiter::new(
                f64::from(max_pw_us),
                profile.stimulation.rate_limit_us_per_sample,
            ),
            rom_min_deg: profile.range_of_motion.min_deg,
            rom_max_deg: profile.range_of_motion.max_deg,
            zero_offset_rad,
            frozen: crate::session::sensor_watch::FrozenRule::for_profile(profile),
            overshoot_margin_deg: self.overshoot_margin_deg,
            ..SessionConfig::default()
        }
    }
}

/// A finished (or stopped) session.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionDone {
    pub outcome: SessionOutcome,
    pub controller_description: String,
    pub record_dir: Option<PathBuf>,
    pub report: Option<PathBuf>,
    /// Whether the bench now holds the model as this session's online updates left it.
    pub adapted: bool,
    /// How late the angle samples arrived, for a network angle sensor (`lsl:`).
    pub angle_latency: Option<crate::device::lsl_angle::Latency>,
    /// Items the Lab Streaming Layer queue dropped, when the session was published.
    pub lsl_dropped: Option<u64>,
}

/// Run the session. A safety or emergency stop is part of the outcome
/// (`outcome.stopped`), not an error; the record, report and adapted model are kept
/// either way.
pub fn run_session(
    bench: &mut Bench,
    plan: &SessionPlan,
    sink: Sink<'_>,
) -> Result<SessionDone, WorkflowError> {
    let Some(zero) = bench.zero() else {
        return Err(WorkflowError::Order("zero the sensor first"));
    };
    let Some(model) = bench.model() else {
        return Err(WorkflowError::Order("load or pretrain the model first"));
    };
    let model = model.clone();
    // A plan without trials is one probe on its own: nothing to calibrate for.
    let calibrating = plan.iterations > 0 && calibrates(plan.calibrate, &model, &plan.person);
    // A calibration skipped that `auto` would run: the model step said nothing of a
    // poor fit it expected this session to calibrate, and the overshoot guard knows no
    // recruitment curve of this person (docs/SAFETY.md, "The bound").
    if plan.iterations > 0
        && !calibrating
        && calibrates(CalibratePolicy::Auto, &model, &plan.person)
    {
        let poor = super::calibrate::poor_model_warning(Some(model.provenance.e_mse_rad2), false);
        for message in poor
            .into_iter()
            .chain([UNCALIBRATED_GUARD_WARNING.to_string()])
        {
            sink(WorkflowEvent::Model(super::events::ModelEvent::Warning {
                message,
            }));
        }
    }
    let before_when = if plan.iterations == 0 {
        ProbeWhen::Alone
    } else {
        ProbeWhen::Before
    };
    let model_sha256 = model.content_hash();
    crate::limits::check_overshoot_margin_deg(plan.overshoot_margin_deg)
        .map_err(WorkflowError::Invalid)?;
    if plan.max_rest_s.is_nan() || plan.max_rest_s < plan.rest_s {
        return Err(WorkflowError::Invalid(format!(
            "longest rest {} s is below the rest ({} s)",
            plan.max_rest_s, plan.rest_s
        )));
    }
    let zero = zero.clone();
    // The day's stimulation so far, from today's records (the source of truth): a
    // session that would start at the limit is refused before anything is opened.
    let daily_limit = match &bench.settings.records {
        Some(root) => {
            let limit_s = bench.profile.stimulation.daily_limit_s();
            let used_today_s = crate::session::record::history::stimulation_on_day_s(
                root,
                &bench.profile.id,
                jiff::Timestamp::now(),
            )
            .map_err(|e| WorkflowError::Invalid(format!("today's dose: {e}")))?;
            if used_today_s + 1e-9 >= limit_s {
                return Err(WorkflowError::DailyLimit {
                    used_s: used_today_s,
                    limit_s,
                });
            }
            Some(crate::session::config::DailyLimit {
                limit_s,
                used_today_s,
            })
        }
        None => None,
    };
    bench.ensure_lsl()?;
    // Session time: 0 at this session's start, whatever ran on the devices before.
    bench.restart_clock();
    let mut cfg = plan.session_config(&bench.profile, bench.max_pw_us(), zero.offset_rad);
    cfg.daily_limit = daily_limit;
    // A trajectory beyond the range of motion would only end in a range stop: refused
    // before anything stimulates (the front ends make the same check up front).
    plan.trajectory
        .check_within(cfg.rom_min_deg, cfg.rom_max_deg)
        .map_err(WorkflowError::Invalid)?;
    let limiter = cfg.limiter;
    // The probes' target: the session's trajectory as the protocol asks for it.
    let probe_target = cfg.trajectory.sample(cfg.trial_samples, cfg.ts_s)?;
    let peak_rad = probe_target.iter().cloned().fold(0.0f64, f64::max);
    let beyond = (plan.iterations > 0 && !calibrating)
        .then(|| beyond_calibrated_reach(plan.calibrate, &model, peak_rad.to_degrees()))
        .flatten();
    if let Some(message) = &beyond {
        sink(WorkflowEvent::Model(super::events::ModelEvent::Warning {
            message: message.clone(),
        }));
    }
    let calibrating = calibrating || beyond.is_some();
    // A model fitted to this person (now or in an earlier session) starts from below.
    let build = |m: &crate::model::HammersteinModel| -> Result<_, WorkflowError> {
        let inner = factory::build(plan.controller, m, &plan.gains, TS_S);
        Ok(if calibrating || m.calibration.is_some() {
            Box::new(FromBelow::new(inner, m.clone(), limiter))
                as Box<dyn crate::control::IterativeController>
        } else {
            inner
        })
    };
    let mut controller = build(&model)?;
    let mut record = match &bench.settings.records {
        Some(root) => {
            let mut rc = RecordConfig::from_profile(&bench.profile);
            rc.device = bench.device_name().to_string();
            rc.controller = plan.controller.to_string();
            rc.trajectory = plan.trajectory.to_string();
            rc.iterations = plan.iterations;
            rc.trial_s = plan.trial_s;
            rc.rest_s = plan.rest_s;
            rc.max_rest_s = Some(plan.max_rest_s);
            rc.seed = Some(bench.settings.seed);
            rc.model_sha256 = Some(model_sha256);
            if let Some(p) = &plan.protocol {
                rc.extra
                    .insert("protocol".into(), toml::Value::String(p.clone()));
            }
            if plan.probes != ProbePolicy::None {
                rc.extra.insert(
                    "probes".into(),
                    toml::Value::String(plan.probes.to_string()),
                );
            }
            if let Some(d) = daily_limit {
                rc.extra.insert("daily_limit_s".into(), d.limit_s.into());
                rc.extra
                    .insert("stimulation_today_before_s".into(), d.used_today_s.into());
            }
            rc.extra.insert(
                "front_end".into(),
                toml::Value::String(bench.settings.front_end.clone()),
            );
            rc.extra.insert(
                "controller_description".into(),
                toml::Value::String(controller.describe()),
            );
            for (k, v) in bench
                .device_record()
                .iter()
                .chain(&bench.settings.record_extra)
            {
                rc.extra.insert(k.clone(), v.clone());
            }
            let record_err = |source| WorkflowError::Record {
                path: root.clone(),
                source,
            };
            let mut w = RecordWriter::create(root, &rc).map_err(record_err)?;
            let z = &zero.entry;
            w.log(
                "zero_offset",
                0.0,
                serde_json::json!({
                    "offset_deg": zero.offset_rad.to_degrees(),
                    "timestamp": z.timestamp,
                    "spread_deg": z.spread_deg,
                    "rate_hz": z.rate_hz,
                }),
            )
            .map_err(record_err)?;
            Some(w)
        }
        None => None,
    };
    let mut lsl = bench.lsl.take();
    if let Some(p) = lsl.as_mut() {
        p.new_session(plan.controller.name());
    }
    sink(WorkflowEvent::SessionStarted {
        controller: controller.name().to_string(),
        trajectory: plan.trajectory.to_string(),
        record_dir: record.as_ref().map(|r| r.dir().to_path_buf()),
    });
    bench.pause.store(false, Ordering::SeqCst);
    let mut write_error: Option<std::io::Error> = None;
    let mut stopped_t: Option<f64> = None;
    let estop = bench.estop.clone();
    let pause = bench.pause.clone();
    let mut calibrated = None;
    // `--calibrate never` also means no check (it may decide to calibrate again).
    let day_checking = !calibrating
        && plan.day_check != DayCheckWhen::Never
        && plan.calibrate != CalibratePolicy::Never
        && model.calibration.is_some()
        && plan.iterations > 0;
    // Calibrated or checked earlier today: the electrodes were not moved.
    let same_day = (day_checking && plan.day_check == DayCheckWhen::NewDay)
        .then(|| skipped_same_day(&model, jiff::Timestamp::now()))
        .flatten();
    let mut day_checked = None;
    let mut start_model = model.clone();
    let mut check_ramp = None;
    let mut probe_before = None;
    let out = {
        let stop = estop.clone();
        let mut tee = crate::session::events::FnSink(|ev: SessionEvent| {
            if let SessionEvent::Stopped { t_s, .. } = &ev {
                stopped_t = Some(*t_s);
            }
            // Never waits: a full queue drops (and counts) the item.
            if let Some(p) = lsl.as_mut() {
                p.offer(&ev);
            }
            // A session that cannot be recorded stops at once, stimulation first (from
            // this thread, like any emergency stop); the engine ends the trial on its
            // next tick and its Stopped event names the cause.
            if let Some(r) = record.as_mut()
                && write_error.is_none()
                && let Err(e) = r.on_event(&ev)
            {
                stop.trigger(StopCause::RecordFailed {
                    message: format!("{}: {e}", r.dir().display()),
                });
                write_error = Some(e);
            }
            sink(WorkflowEvent::Session(ev));
        });
        let target_answer = bench.target_answer.clone();
        let d = bench.devices()?;
        let _stimulating = estop.stimulating();
        let mut engine = SessionEngine::new(cfg, estop.clone(), &mut tee).with_pause(pause);
        if plan.probes.after() && plan.iterations > 0 {
            engine.probe_after(probe_target.clone());
        }
        // The probe before: the arm unassisted, before anything stimulates today.
        let before_stop = if plan.probes.before() {
            match d
                .stimulator
                .connect()
                .map_err(crate::session::engine::device_cause)
                .and_then(|_| run_probe(&mut engine, d, &probe_target, before_when))
            {
                Ok(m) => {
                    probe_before = Some(ProbeResult::of(before_when, &m));
                    None
                }
                Err(cause) => Some(cause),
            }
        } else {
            None
        };
        // The calibration trial runs on the session's engine: every stop path, the
        // overshoot guard and the record are the session's own. A model calibrated in
        // an earlier session is checked on the arm first (the electrodes were placed
        // anew): used as it is, shifted, or calibrated again.
        let connect = |d: &mut crate::device::Devices| {
            d.stimulator
                .connect()
                .map(|_| ())
                .map_err(crate::session::engine::device_cause)
        };
        // The calibration trial toward this session's peak, from `m`.
        let calibrate_from = |engine: &mut SessionEngine<'_>,
                              d: &mut crate::device::Devices,
                              m: &crate::model::HammersteinModel| {
            calibrate(engine, d, m, peak_rad, &CalibrationConfig::default())
        };
        let cal = if let Some(cause) = before_stop {
            Some(Err(cause))
        } else if calibrating {
            Some(connect(d).and_then(|_| calibrate_from(&mut engine, d, &model)))
        } else if let Some(check) = same_day {
            engine.sink().emit(SessionEvent::DayChecked {
                t_s: d.clock.now().as_secs_f64(),
                check: check.clone(),
            });
            day_checked = Some(check);
            None
        } else if day_checking {
            let at = rfc3339_utc(std::time::SystemTime::now());
            match connect(d).and_then(|_| {
                day_check(
                    &mut engine,
                    d,
                    &model,
                    peak_rad,
                    &DayCheckConfig::default(),
                    &at,
                )
            }) {
                Err(cause) => Some(Err(cause)),
                Ok((check, start, ramp)) => {
                    day_checked = Some(check);
                    check_ramp = Some(ramp);
                    match start {
                        Some(m) => {
                            controller = build(&m)?;
                            start_model = m;
                            // The arm rests as between trials; a stop in it keeps the
                            // decision (and the model it confirmed or shifted).
                            engine.guarded_rest(0, d).err().map(Err)
                        }
                        // Calibrated again from the passive reference: the calibration
                        // ramp, like the check's, shows no target.
                        None => Some(calibrate_from(&mut engine, d, &model.passive_model())),
                    }
                }
            }
        } else {
            None
        };
        let mut cal = cal;
        // Once more only when the operator asks to calibrate again at a saved reach.
        let ran = loop {
            break match cal.take() {
                Some(Err(cause)) => Ok(engine.stopped_before_trials(d, cause)),
                Some(Ok((m, mut report))) => {
                    // The calibration's model is the arm's passive reference from now on;
                    // after today's check it is fitted to the check's ramp, which met the
                    // arm rested (the calibration after it met an arm the ramp had tired).
                    let mut m = match check_ramp.as_ref() {
                        Some(ramp) => crate::session::day_check::rested_reference(
                            &m,
                            ramp,
                            crate::model::ReferenceSource::Calibrated,
                            rfc3339_utc(std::time::SystemTime::now()),
                        ),
                        None => m.with_passive_reference(
                            crate::model::ReferenceSource::Calibrated,
                            rfc3339_utc(std::time::SystemTime::now()),
                        ),
                    };
                    // An out-of-reach verdict travels with the model: a later session asking
                    // as much is told before trial 1 without another calibration.
                    let limit = TargetCheck::of(&report, UnreachableAction::Stop).reach_limit();
                    for fit in [m.calibration.as_mut(), Some(&mut report.fit)]
                        .into_iter()
                        .flatten()
                    {
                        fit.reach_limit = limit;
                    }
                    controller = build(&m)?;
                    calibrated = Some((m, report.clone()));
                    // The desired peak against what the arm reached, before trial 1.
                    let (target, ended, _) = settle_target(
                        &mut engine,
                        d,
                        target_answer.as_ref(),
                        plan.unreachable,
                        |action| TargetCheck::of(&report, action),
                    );
                    let ran = match ended {
                        Some(o) => Ok(o),
                        None => engine.run(d, controller.as_mut()),
                    };
                    ran.map(|mut o| {
                        o.calibration = Some(report);
                        o.target = Some(target);
                        o
                    })
                }
                None => {
                    // A model calibrated in an earlier session (shifted by today's check):
                    // the guard uses its curve.
                    engine.set_recruitment(start_model.calibration.as_ref().and_then(|f| {
                        crate::session::overshoot::Recruitment::from_calibration(
                            f.threshold_us,
                            f.top_us,
                        )
                    }));
                    if let Some(c) = &day_checked {
                        engine.calibrated_motor_threshold(c.measured_threshold_us);
                    }
                    // Its calibration found its own target out of reach: this session's
                    // target is checked against that reach.
                    match start_model
                        .calibration
                        .as_ref()
                        .and_then(|f| f.reach_limit)
                        .filter(|_| plan.iterations > 0)
                    {
                        Some(limit) => {
                            let desired_deg = peak_rad.to_degrees();
                            let (target, ended, action) = settle_target(
                                &mut engine,
                                d,
                                target_answer.as_ref(),
                                plan.unreachable,
                                |action| {
                                    TargetCheck::of_saved(
                                        &limit,
                                        desired_deg,
                                        limiter.max_pw_us,
                                        action,
                                    )
                                },
                            );
                            if action == UnreachableAction::Recalibrate && ended.is_none() {
                                // The operator asked for today's reach: calibrate from the
                                // passive reference, as a new day's check that recalibrates.
                                cal = Some(connect(d).and_then(|_| {
                                    calibrate_from(&mut engine, d, &model.passive_model())
                                }));
                                continue;
                            }
                            match ended {
                                Some(o) => Ok(o),
                                None => engine.run(d, controller.as_mut()),
                            }
                            .map(|mut o| {
                                o.target = Some(target);
                                o
                            })
                        }
                        None => engine.run(d, controller.as_mut()),
                    }
                }
            };
        };
        ran.map(|mut o| {
            o.day_check = day_checked.clone();
            o
        })
    };
    bench.pause.store(false, Ordering::SeqCst);
    bench.lsl = lsl;
    let mut outcome = out?;
    if let Some(p) = probe_before {
        outcome.probes.insert(0, p);
    }
    let angle_latency = bench.devices().ok().and_then(|d| d.sensor.latency());
    let lsl_dropped = bench.lsl.as_ref().map(|p| p.counts().2);
    let record_dir = match record {
        Some(mut w) => {
            let end_t = w.last_t_s();
            if write_error.is_none()
                && let Some(l) = angle_latency
                && let Err(e) = w.log("angle_sensor_latency", end_t, serde_json::json!(l))
            {
                write_error = Some(e);
            }
            if write_error.is_none()
                && let Some(d) = lsl_dropped
                && let Err(e) = w.log(
                    "lsl_published",
                    end_t,
                    serde_json::json!({"dropped_items": d}),
                )
            {
                write_error = Some(e);
            }
            let path = w.dir().to_path_buf();
            if let Some(source) = write_error {
                // Stimulation is already off (the engine stopped on the trigger): leave
                // the record parseable with the reason, then fail the step.
                let cause = estop.cause().unwrap_or(StopCause::RecordFailed {
                    message: source.to_string(),
                });
                // Best effort: the file system may refuse this too (the data already
                // written stays readable, the record then reads as interrupted).
                let _ = w.close_failed(stopped_t.unwrap_or(0.0), cause);
                return Err(WorkflowError::Record { path, source });
            }
            let dir = w
                .finish()
                .map_err(|source| WorkflowError::Record { path, source })?;
            sink(WorkflowEvent::RecordSaved(dir.clone()));
            bench.profile.last_session = Some(LastSession {
                path: dir.display().to_string(),
                timestamp: Some(rfc3339_utc(std::time::SystemTime::now())),
            });
            Some(dir)
        }
        None => None,
    };
    let report = match (&record_dir, plan.report) {
        (Some(dir), true) => {
            let p = crate::report::write_svg_report(dir).map_err(|e| WorkflowError::Report {
                path: dir.clone(),
                message: format!("{e:#}"),
            })?;
            sink(WorkflowEvent::ReportSaved(p.clone()));
            Some(p)
        }
        _ => None,
    };
    // What the session learned, else (stopped before its first trial) the calibration
    // or the model as today's check shifted or confirmed it (its reference stamped
    // checked today, so a later session today is not checked again).
    let shifted = day_checked
        .as_ref()
        .filter(|c| matches!(c.decision, DayDecision::Adapt | DayDecision::Reuse))
        .map(|_| start_model);
    let adapted = match controller
        .adapted_model()
        .filter(|_| !outcome.iterations.is_empty())
        .or(calibrated.map(|c| c.0))
        .or(shifted)
    {
        Some(m) => {
            keep_adapted_model(bench, m, record_dir.as_deref())?;
            true
        }
        None => false,
    };
    if record_dir.is_some() || adapted {
        bench.save_profile(sink)?;
    }
    Ok(SessionDone {
        outcome,
        controller_description: controller.describe(),
        record_dir,
        report,
        adapted,
        angle_latency,
        lsl_dropped,
    })
}

/// The desired peak against the arm's reach, before trial 1 (`check` gives the verdict
/// for an action): out of reach, the operator is asked when a front end can answer;
/// then the trajectory is scaled, the target kept, or the session stopped with nothing
/// more stimulated. The verdict, the session's outcome when it ends here, and the
/// action taken ([`UnreachableAction::Recalibrate`]: the caller calibrates again).
fn settle_target(
    engine: &mut SessionEngine<'_>,
    d: &mut crate::device::Devices,
    answer: Option<&crate::session::events::TargetAnswer>,
    mut action: UnreachableAction,
    check: impl Fn(UnreachableAction) -> TargetCheck,
) -> (TargetCheck, Option<SessionOutcome>, UnreachableAction) {
    let question = check(UnreachableAction::Stop);
    let saved_reach = question.from_saved_model;
    let mut answered = Ok(());
    if let Some(slot) = answer.filter(|_| !question.reachable) {
        if let Ok(mut a) = slot.lock() {
            *a = None;
        }
        engine.sink().emit(SessionEvent::TargetQuestion {
            t_s: d.clock.now().as_secs_f64(),
            target: question,
        });
        match engine.hold_until(d, || slot.lock().ok().and_then(|mut a| a.take())) {
            Ok(a) => action = a,
            Err(cause) => answered = Err(cause),
        }
    }
    if action == UnreachableAction::Recalibrate && !saved_reach {
        // A fresh calibration's reach is today's: nothing to measure again.
        action = UnreachableAction::Stop;
    }
    let target = check(action);
    engine.sink().emit(SessionEvent::TargetChecked {
        t_s: d.clock.now().as_secs_f64(),
        target: target.clone(),
    });
    if !target.reachable {
        match action {
            UnreachableAction::Scale => engine.scale_trajectory(target.scale),
            UnreachableAction::Keep => engine.target_unreachable(),
            UnreachableAction::Stop | UnreachableAction::Recalibrate => {}
        }
    }
    let cause = match answered {
        // Stopped while the question was open (Space, a sensor or device fault).
        Err(cause) => {
            engine.sink().emit(SessionEvent::Stopped {
                t_s: d.clock.now().as_secs_f64(),
                cause: cause.clone(),
            });
            Some(cause)
        }
        Ok(()) if !target.reachable && action == UnreachableAction::Stop => {
            let cause = StopCause::TargetUnreachable {
                desired_peak_deg: target.desired_peak_deg,
                reachable_deg: target.reachable_deg,
                top_us: target.top_us,
            };
            engine.sink().emit(SessionEvent::Stopped {
                t_s: d.clock.now().as_secs_f64(),
                cause: cause.clone(),
            });
            Some(cause)
        }
        Ok(()) => None,
    };
    let ended = cause.map(|c| engine.stopped_before_trials(d, c));
    (target, ended, action)
}

/// Said before a session that skips the calibration of a person its model was not
/// fitted to: the guard's bound holds with a calibration only.
pub const UNCALIBRATED_GUARD_WARNING: &str = "calibration is off and the model was not fitted to this person: the overshoot guard knows no recruitment curve, so it cannot limit the rise in the person's coordinates, and a steep, strong arm can swing more than the margin + 3° above the desired angle (docs/SAFETY.md); leave calibration on for a new person";

/// Why a model calibrated in an earlier session must be calibrated again for a session
/// whose trial peaks at `peak_deg`: its calibration ramp stopped at the peak it was asked
/// for, so the arm's reach above that is unknown, and without the calibration's target
/// check a target out of reach would run its trials at the maximum and be reported as
/// fatigue. `None` for the other policies, or up to the earlier peak (+ the tolerance).
fn beyond_calibrated_reach(
    policy: CalibratePolicy,
    model: &crate::model::HammersteinModel,
    peak_deg: f64,
) -> Option<String> {
    let fit = model.calibration.as_ref()?;
    // A calibration that found its target out of reach knows the arm's reach: the
    // session's target is checked against it instead.
    if policy != CalibratePolicy::Auto || fit.reach_limit.is_some() {
        return None;
    }
    // Older model files do not say what their calibration was asked for: the highest
    // angle it reached stands in.
    let known_deg = fit.asked_peak_deg.unwrap_or(fit.peak_angle_deg);
    (peak_deg > known_deg + TargetCheck::TOLERANCE_DEG).then(|| {
        let asked = fit
            .asked_peak_deg
            .map(|d| format!("for a {d:.1}° peak "))
            .unwrap_or_default();
        format!(
            "the model was calibrated {asked}(reached {:.1}° at {:.0} µs); this session asks for {:.1}°, so it calibrates again to find the arm's reach",
            fit.peak_angle_deg, fit.top_us, peak_deg
        )
    })
}

/// The model as this session's online updates left it becomes the bench's model (the
/// next session of this run starts from it), is copied into the (already closed, so
/// never lost) record, and — for a stored profile — saved as a file of its own in the
/// models folder that the profile then refers to. An in-memory profile (the demo,
/// `run`) leaves no model file besides the record's.
fn keep_adapted_model(
    bench: &mut Bench,
    m: crate::model::HammersteinModel,
    record_dir: Option<&std::path::Path>,
) -> Result<(), WorkflowError> {
    if let Some(d) = record_dir {
        m.save(d.join(MODEL_FILE))?;
    }
    if bench.store.is_some() {
        // Profile ids are file-name safe (profile::check_id).
        let hash = m.content_hash();
        let dir = bench.settings.models_dir.clone();
        let path = dir.join(format!("profile-{}-{}.json", bench.profile.id, &hash[..12]));
        std::fs::create_dir_all(&dir).map_err(|source| WorkflowError::Record {
            path: dir.clone(),
            source,
        })?;
        m.save(&path)?;
        let path = std::fs::canonicalize(&path).unwrap_or(path);
        bench.profile.model = Some(ModelRef {
            path: path.display().to_string(),
            sha256: hash,
        });
    }
    bench.use_model(m);
    Ok(())
}
