//! The session engine: N iterations of trial + rest against any device (docs/DESIGN.md).
//!
//! Each trial runs the 100 Hz loop: limiter → stimulator → wait for the tick → read the
//! goniometer → safety checks (docs/SAFETY.md) → event. Between trials the controller updates
//! (model update + next input) while the arm rests. The clock decides whether this runs
//! as fast as the CPU allows (simulation) or in real time (hardware, demo).

use super::events::{EventSink, SessionEvent, StopCause};
use super::output_chain::OutputChain;
use super::overshoot::OvershootGuard;
use super::safety::EmergencyStop;
use super::sensor_watch::{SampleCheck, SensorWatch};
use crate::control::{IterativeController, TrialData};
use crate::device::{AngleSensor, ArmSettings, Clock, DeviceError, DeviceFault, Stimulator};
use crate::signal::{IterationMetrics, SessionSummary};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

pub use super::config::SessionConfig;
pub use crate::limits::DEFAULT_OVERSHOOT_MARGIN_DEG;

pub use crate::device::Devices;

/// Why a session could not run at all (a stop during it is an outcome, not an error).
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("trajectory: {0}")]
    Trajectory(#[from] crate::signal::TrajectoryError),
    #[error("{0}")]
    Device(#[from] crate::device::DeviceError),
}

/// Result of a session: per-iteration metrics, the summary, how it ended.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionOutcome {
    pub iterations: Vec<IterationMetrics>,
    pub summary: Option<SessionSummary>,
    pub stopped: Option<StopCause>,
    /// Wall-clock time of each between-iteration update (ms).
    pub update_ms: Vec<f64>,
    /// How often the overshoot guard cut the pulse width (episodes, this engine,
    /// calibration included).
    pub overshoot_guard_episodes: usize,
    /// The calibration to the person that preceded the session, if any.
    pub calibration: Option<super::events::CalibrationReport>,
    /// The session's fatigue finding, if it showed one.
    pub fatigue: Option<super::fatigue::FatigueFinding>,
    /// Every lengthening of the rest, in order ([`super::rest::RestPlan`]).
    pub rest_changes: Vec<super::rest::RestChange>,
    /// Trials the overshoot guard ended (iteration numbers; the session went on).
    pub guard_ended_trials: Vec<usize>,
    /// The desired peak checked against the calibration, where one ran.
    pub target: Option<super::events::TargetCheck>,
    /// The new-day check before the first trial, where one ran.
    pub day_check: Option<super::day_check::DayCheck>,
    /// The unassisted probe trials that completed, in order.
    pub probes: Vec<super::probe::ProbeResult>,
}

/// The stop cause for a failed device call (a host stall keeps its own cause).
pub(crate) fn device_cause(e: DeviceError) -> StopCause {
    match e {
        DeviceError::Fault(DeviceFault::HostStalled {
            stalled_ms,
            watchdog_ms,
        }) => StopCause::Stalled {
            stalled_ms: f64::from(stalled_ms),
            limit_ms: f64::from(watchdog_ms),
        },
        e => StopCause::Device {
            fault: DeviceFault::Other(e.to_string()),
        },
    }
}

impl SessionOutcome {
    pub fn completed(&self) -> bool {
        self.stopped.is_none()
    }
}

/// Stops the stimulator however the engine's scope is left (error, panic, return).
struct OutputGuard<'a>(&'a mut dyn Stimulator);
impl Drop for OutputGuard<'_> {
    fn drop(&mut self) {
        let _ = self.0.stop();
    }
}

/// Where a trial's pulse widths come from: a precomputed input (the ILC's), or a
/// closed-loop excitation (calibration) that sees every measured angle.
pub trait TrialInput {
    /// Requested width (µs) for sample `k` (0-based), given the latest zeroed angle.
    fn request(&mut self, k: usize, last_angle_rad: f64) -> f64;
    /// The controller's own signal for sample `k` (recorded next to the width).
    fn control_signal(&self, _k: usize) -> f64 {
        0.0
    }
    /// An input that ends before `desired` does (the calibration) says so here; the
    /// trial then ramps down and ends.
    fn finished(&self) -> bool {
        false
    }
    /// What the input knows of the person's recruitment curve while it runs (the
    /// calibration ramp's threshold), for the overshoot guard where no calibration is set.
    fn recruitment_hint(&self) -> Option<super::overshoot::Recruitment> {
        None
    }
}

impl TrialInput for crate::control::ControlUpdate {
    fn request(&mut self, k: usize, _: f64) -> f64 {
        self.u_us.get(k).copied().unwrap_or(0.0)
    }
    fn control_signal(&self, k: usize) -> f64 {
        self.control_signal.get(k).copied().unwrap_or(0.0)
    }
}

/// What one guarded trial left: the applied input and the zeroed response.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrialRecord {
    pub applied_us: Vec<f64>,
    pub measured_rad: Vec<f64>,
    /// Samples the overshoot guard shaped (see [`TrialData::guarded`]).
    pub guarded: Vec<bool>,
}

pub(crate) enum TrialEnd {
    Completed,
    Stopped(StopCause),
}

pub struct SessionEngine<'a> {
    cfg: SessionConfig,
    estop: EmergencyStop,
    sink: &'a mut dyn EventSink,
    pause: Option<Arc<AtomicBool>>,
    /// Guard → limiter → quantizer: the only way to the stimulator.
    output: OutputChain,
    /// Whether the stimulator has its own watchdog (sets the stall limit).
    device_watchdog: bool,
    /// The angle samples of the last [`crate::limits::RELAXED_WINDOW_S`] of the rest,
    /// so a trial after a rest knows at once whether the arm is at rest.
    rest_samples: std::collections::VecDeque<crate::device::AngleSample>,
    /// Factor on the desired trajectory (a target scaled to the arm's reach).
    trajectory_scale: f64,
    /// The target is known to be out of reach: falling short is no fatigue.
    target_unreachable: bool,
    /// The trial running now shows the person its target (ILC trials and probes; the
    /// calibration asks the person to relax).
    showing: bool,
    /// The trial running now is this probe (output off, its own events).
    probe: Option<super::probe::ProbeWhen>,
    /// Samples with a non-zero output this engine sent (the daily limit counts them).
    stimulated_samples: u64,
    /// The probe [`Self::run`] ends with once every trial completed, and its target.
    probe_after: Option<Vec<f64>>,
}

impl<'a> SessionEngine<'a> {
    pub fn new(cfg: SessionConfig, estop: EmergencyStop, sink: &'a mut dyn EventSink) -> Self {
        let output = OutputChain::new(OvershootGuard::new(cfg.overshoot_margin_deg), cfg.limiter);
        Self {
            cfg,
            estop,
            sink,
            pause: None,
            output,
            device_watchdog: true,
            rest_samples: Default::default(),
            trajectory_scale: 1.0,
            target_unreachable: false,
            showing: false,
            probe: None,
            stimulated_samples: 0,
            probe_after: None,
        }
    }

    /// End [`Self::run`] with an unassisted probe against `desired` (zeroed, rad) once
    /// its last trial completed, before the session's `Finished` event.
    pub fn probe_after(&mut self, desired: Vec<f64>) {
        self.probe_after = Some(desired);
    }

    /// The session configuration.
    pub fn config(&self) -> &SessionConfig {
        &self.cfg
    }

    /// The calibration found the arm's motor threshold today: the frozen-sensor rules
    /// of the following trials use it (docs/SAFETY.md, "Frozen angle") unless the
    /// profile's electrode check measured one.
    pub fn calibrated_motor_threshold(&mut self, threshold_us: Option<f64>) {
        if let Some(t) = threshold_us.filter(|t| t.is_finite() && *t > 0.0)
            && !self.cfg.frozen.threshold_measured
        {
            self.cfg.frozen.motor_threshold_us = t;
            self.cfg.frozen.threshold_measured = true;
        }
    }

    /// Overshoot-guard episodes so far (calibration and every trial of this engine).
    pub fn guard_episodes(&self) -> usize {
        self.output.guard().episodes
    }

    /// Scale the desired trajectory of [`Self::run`] by `f` (a target out of reach,
    /// scaled to what the calibration reached).
    pub fn scale_trajectory(&mut self, f: f64) {
        if f.is_finite() && f > 0.0 {
            self.trajectory_scale = f;
        }
    }

    /// The target is out of the arm's reach (and kept): the session never reports the
    /// shortfall as fatigue.
    pub fn target_unreachable(&mut self) {
        self.target_unreachable = true;
    }

    /// Give the overshoot guard what calibration found of the person's recruitment
    /// curve (threshold and span): it cuts and limits the rise in those coordinates.
    pub fn set_recruitment(&mut self, r: Option<super::overshoot::Recruitment>) {
        self.output.guard_mut().set_recruitment(r);
    }

    /// Run one guarded trial (every stop path of [`Self::run`] in force) with iteration
    /// number `it` (0 = calibration) against `desired`; stimulation is stopped after it
    /// however it ends. The caller has connected the stimulator.
    pub fn guarded_trial(
        &mut self,
        it: usize,
        devices: &mut Devices,
        desired: &[f64],
        input: &mut dyn TrialInput,
    ) -> Result<TrialRecord, StopCause> {
        let _stop_path = self.estop.register(devices.stimulator.stop_handle());
        self.device_watchdog = devices.stimulator.has_watchdog();
        let guard = OutputGuard(devices.stimulator.as_mut());
        let mut rec = TrialRecord::default();
        let end = self.trial(
            it,
            guard.0,
            devices.sensor.as_mut(),
            devices.clock.as_mut(),
            desired,
            input,
            &mut rec.applied_us,
            &mut rec.measured_rad,
            &mut rec.guarded,
        );
        match end {
            TrialEnd::Completed => Ok(rec),
            TrialEnd::Stopped(cause) => {
                let _ = guard.0.stop();
                self.sink.emit(SessionEvent::Stopped {
                    t_s: devices.clock.now().as_secs_f64(),
                    cause: cause.clone(),
                });
                Err(cause)
            }
        }
    }

    /// Run an unassisted probe trial ([`super::probe::run_probe`]): the target is shown,
    /// `input` must ask for nothing (the output chain sends 0 throughout), every stop
    /// path of a trial is in force, its samples go out as probe events.
    pub fn probe_trial(
        &mut self,
        when: super::probe::ProbeWhen,
        devices: &mut Devices,
        desired: &[f64],
        input: &mut dyn TrialInput,
    ) -> Result<TrialRecord, StopCause> {
        self.sink.emit(SessionEvent::ProbeStarted {
            when,
            t_s: devices.clock.now().as_secs_f64(),
            samples: desired.len(),
            desired_rad: Arc::new(desired.to_vec()),
        });
        self.showing = true;
        self.probe = Some(when);
        let r = self.guarded_trial(0, devices, desired, input);
        self.showing = false;
        self.probe = None;
        let rec = r?;
        let m = IterationMetrics::from_tracking(0, desired, &rec.measured_rad);
        self.sink.emit(SessionEvent::ProbeEnded {
            when,
            t_s: devices.clock.now().as_secs_f64(),
            metrics: m,
        });
        Ok(rec)
    }

    /// The rest between trials after a guarded trial (no stimulation, link kept alive,
    /// every stop path checked), so the calibration tires the arm no more before the
    /// first trial than a trial does before the next; a stop meanwhile is reported.
    pub fn guarded_rest(&mut self, it: usize, devices: &mut Devices) -> Result<(), StopCause> {
        let guard = OutputGuard(devices.stimulator.as_mut());
        let rest_s = self.cfg.rest_s;
        let Some(cause) = self.rest(
            it,
            rest_s,
            guard.0,
            devices.sensor.as_mut(),
            devices.clock.as_mut(),
        ) else {
            return Ok(());
        };
        let _ = guard.0.stop();
        self.sink.emit(SessionEvent::Stopped {
            t_s: devices.clock.now().as_secs_f64(),
            cause: cause.clone(),
        });
        Err(cause)
    }

    /// The outcome of a session stopped by `cause` before its first ILC trial (during
    /// the calibration): the stop was reported by [`Self::guarded_trial`]; this ends the
    /// session's events as [`Self::run`] does.
    pub fn stopped_before_trials(&mut self, devices: &Devices, cause: StopCause) -> SessionOutcome {
        let outcome = SessionOutcome {
            iterations: vec![],
            summary: None,
            stopped: Some(cause),
            update_ms: vec![],
            overshoot_guard_episodes: self.output.guard().episodes,
            calibration: None,
            fatigue: None,
            rest_changes: vec![],
            guard_ended_trials: vec![],
            target: None,
            day_check: None,
            probes: vec![],
        };
        self.sink.emit(SessionEvent::Finished {
            t_s: devices.clock.now().as_secs_f64(),
            completed: false,
            summary: None,
        });
        outcome
    }

    /// The event sink (the calibration step reports through it too).
    pub fn sink(&mut self) -> &mut dyn EventSink {
        self.sink
    }

    /// Pause after trial: while `flag` is set when a rest ends, the session holds (no
    /// stimulation, link kept alive, stop flag checked) until it is cleared. Front ends
    /// set it directly from their key handler; the engine never waits for them.
    pub fn with_pause(mut self, flag: Arc<AtomicBool>) -> Self {
        self.pause = Some(flag);
        self
    }

    fn pause_requested(&self) -> bool {
        self.pause
            .as_ref()
            .is_some_and(|p| p.load(Ordering::SeqCst))
    }

    /// Run the whole session. Stimulation is stopped on every way out.
    pub fn run(
        &mut self,
        devices: &mut Devices,
        controller: &mut dyn IterativeController,
    ) -> Result<SessionOutcome, SessionError> {
        let n = self.cfg.trial_samples;
        let scale = self.trajectory_scale;
        let desired = std::sync::Arc::new(
            self.cfg
                .trajectory
                .sample(n, self.cfg.ts_s)?
                .into_iter()
                .map(|d| d * scale)
                .collect::<Vec<f64>>(),
        );
        // The stop reaches this stimulator for as long as the session runs.
        let _stop_path = self.estop.register(devices.stimulator.stop_handle());
        devices.stimulator.connect()?;
        self.device_watchdog = devices.stimulator.has_watchdog();
        let sensor = &mut devices.sensor;
        let clock = &mut devices.clock;
        let guard = OutputGuard(devices.stimulator.as_mut());
        let mut outcome = SessionOutcome {
            iterations: vec![],
            summary: None,
            stopped: None,
            update_ms: vec![],
            overshoot_guard_episodes: 0,
            calibration: None,
            fatigue: None,
            rest_changes: vec![],
            guard_ended_trials: vec![],
            target: None,
            day_check: None,
            probes: vec![],
        };
        let max_pw = self.cfg.limiter.max_pw_us;
        let mut fatigue = super::fatigue::FatigueWatch::new(max_pw).with_adaptive_rest(
            (self.cfg.max_rest_s > self.cfg.rest_s).then_some(self.cfg.max_rest_s),
        );
        let mut rests = super::rest::RestPlan::new(self.cfg.rest_s, self.cfg.max_rest_s);
        let mut update = controller.first(&desired);
        for it in 1..=self.cfg.iterations {
            let t0 = clock.now();
            self.sink.emit(SessionEvent::TrialStarted {
                iteration: it,
                iterations: self.cfg.iterations,
                t_s: t0.as_secs_f64(),
                samples: n,
                desired_rad: desired.clone(),
            });
            let mut applied = Vec::with_capacity(n);
            let mut measured = Vec::with_capacity(n);
            let mut guarded = Vec::with_capacity(n);
            let ended_before = self.output.guard().trials_ended;
            self.showing = true;
            let end = self.trial(
                it,
                guard.0,
                sensor.as_mut(),
                clock.as_mut(),
                &desired,
                &mut update,
                &mut applied,
                &mut measured,
                &mut guarded,
            );
            self.showing = false;
            if self.output.guard().trials_ended > ended_before {
                outcome.guard_ended_trials.push(it);
            }
            if let TrialEnd::Stopped(cause) = end {
                let _ = guard.0.stop();
                self.sink.emit(SessionEvent::Stopped {
                    t_s: clock.now().as_secs_f64(),
                    cause: cause.clone(),
                });
                outcome.stopped = Some(cause);
                break;
            }
            let m = IterationMetrics::from_tracking(it, &desired, &measured);
            self.sink.emit(SessionEvent::TrialEnded {
                iteration: it,
                t_s: clock.now().as_secs_f64(),
                metrics: m,
            });
            outcome.iterations.push(m);
            let load = super::fatigue::TrialLoad::of_trial(
                it, &desired, &applied, &measured, max_pw, m.rmse_deg,
            );
            if let Some(finding) = fatigue.observe(load).filter(|_| !self.target_unreachable) {
                let t_s = clock.now().as_secs_f64();
                self.sink
                    .emit(SessionEvent::FatigueSuspected { t_s, finding });
                outcome.fatigue = Some(finding);
            }
            if it == self.cfg.iterations {
                break;
            }
            // A longer rest before the last trials cannot be learned from: the rested
            // muscle meets an input learned on the tired one, overshoots, and the
            // controller needs [`RELEARN_TRIALS`] to follow it.
            let too_late = it + super::rest::RELEARN_TRIALS >= self.cfg.iterations;
            let change = if too_late {
                None
            } else {
                rests.after_trial(fatigue.loads(), max_pw)
            };
            if let Some(change) = change {
                self.sink.emit(SessionEvent::RestLengthened {
                    t_s: clock.now().as_secs_f64(),
                    change,
                });
                outcome.rest_changes.push(change);
            }
            // Between trials: update the model and the input during the rest.
            let started = Instant::now();
            update = controller.next(&TrialData {
                desired_rad: &desired,
                applied_us: &applied,
                measured_rad: &measured,
                guarded: &guarded,
            });
            let ms = started.elapsed().as_secs_f64() * 1e3;
            outcome.update_ms.push(ms);
            self.sink.emit(SessionEvent::ModelUpdated {
                iteration: it,
                t_s: clock.now().as_secs_f64(),
                update_ms: ms,
                beta: update.beta,
                note: update.note.clone(),
            });
            let rest_s = rests.current_s();
            if let Some(cause) = self.rest(it, rest_s, guard.0, sensor.as_mut(), clock.as_mut()) {
                let _ = guard.0.stop();
                self.sink.emit(SessionEvent::Stopped {
                    t_s: clock.now().as_secs_f64(),
                    cause: cause.clone(),
                });
                outcome.stopped = Some(cause);
                break;
            }
        }
        drop(guard);
        if outcome.stopped.is_none()
            && let Some(target) = self.probe_after.take()
        {
            use super::probe::{ProbeResult, ProbeWhen, run_probe};
            match run_probe(self, devices, &target, ProbeWhen::After) {
                Ok(m) => outcome.probes.push(ProbeResult::of(ProbeWhen::After, &m)),
                Err(cause) => outcome.stopped = Some(cause),
            }
        }
        outcome.overshoot_guard_episodes = self.output.guard().episodes;
        outcome.summary = SessionSummary::from_iterations(&outcome.iterations);
        self.sink.emit(SessionEvent::Finished {
            t_s: devices.clock.now().as_secs_f64(),
            completed: outcome.completed(),
            summary: outcome.summary.clone(),
        });
        Ok(outcome)
    }

    fn check_device(&self, stim: &mut dyn Stimulator) -> Option<StopCause> {
        stim.take_fault().map(|fault| StopCause::Device { fault })
    }

    /// The longest the loop may fall behind its schedule: the board's watchdog (after
    /// that the board has cut the output and anything but STOP would be stale).
    fn stall_limit(&self) -> Duration {
        if !self.device_watchdog {
            return Duration::from_millis(u64::from(crate::limits::SIM_STALL_LIMIT_MS));
        }
        Duration::from_millis(match self.cfg.watchdog_ms {
            0 => u64::from(crate::limits::WATCHDOG_MS),
            ms => u64::from(ms),
        })
    }

    /// A stall: the loop is more than the limit later for `deadline` than it was at the
    /// start of the step (`backlog`, e.g. a paced simulation catching up after a long
    /// model update, is not a stall).
    fn check_stall(
        &self,
        clock: &dyn Clock,
        deadline: Duration,
        backlog: Duration,
    ) -> Option<StopCause> {
        let late = clock.late_by(deadline).saturating_sub(backlog);
        let limit = self.stall_limit();
        (late > limit).then_some(StopCause::Stalled {
            stalled_ms: late.as_secs_f64() * 1e3,
            limit_ms: limit.as_secs_f64() * 1e3,
        })
    }

    /// One trial at 100 Hz. Fills `applied` (u(0..N−1)) and `measured` (zeroed y(1..N)).
    /// The person is shown `desired` while it runs if [`Self::showing`] says so.
    #[allow(clippy::too_many_arguments)]
    fn trial(
        &mut self,
        it: usize,
        stim: &mut dyn Stimulator,
        sensor: &mut dyn AngleSensor,
        clock: &mut dyn Clock,
        desired: &[f64],
        input: &mut dyn TrialInput,
        applied: &mut Vec<f64>,
        measured: &mut Vec<f64>,
        guarded: &mut Vec<bool>,
    ) -> TrialEnd {
        let end = self.trial_shown(
            it, stim, sensor, clock, desired, input, applied, measured, guarded,
        );
        if self.showing {
            stim.show_target(None);
        }
        end
    }

    #[allow(clippy::too_many_arguments)]
    fn trial_shown(
        &mut self,
        it: usize,
        stim: &mut dyn Stimulator,
        sensor: &mut dyn AngleSensor,
        clock: &mut dyn Clock,
        desired: &[f64],
        input: &mut dyn TrialInput,
        applied: &mut Vec<f64>,
        measured: &mut Vec<f64>,
        guarded: &mut Vec<bool>,
    ) -> TrialEnd {
        let cfg = self.cfg.clone();
        let ts = Duration::from_secs_f64(cfg.ts_s);
        if self.estop.is_triggered() {
            return TrialEnd::Stopped(self.estop.cause().unwrap_or(StopCause::Operator));
        }
        let mut watch = SensorWatch::new(cfg.frozen, cfg.ts_s);
        // The latest reading of the relaxed arm starts the record. The wait comes before
        // the stimulator is armed: nothing can be sent while the arm is still moving.
        let mut last_y = match self.wait_relaxed(it, stim, sensor, clock, &mut watch) {
            Ok(y) => y,
            Err(cause) => return TrialEnd::Stopped(cause),
        };
        if let Err(e) = stim.arm(ArmSettings {
            max_pw_us: cfg.limiter.max_pw_us as u16,
            watchdog_ms: cfg.watchdog_ms,
        }) {
            return TrialEnd::Stopped(device_cause(e));
        }
        if !last_y.is_finite() {
            return TrialEnd::Stopped(StopCause::Sensor {
                fault: super::sensor_watch::SensorFault::NotFinite {
                    what: "zeroed angle (check the zero offset)".into(),
                },
            });
        }
        let t0 = clock.now();
        let backlog = clock.late_by(t0);
        let mut last_sample_t = t0;
        self.output.start_trial();
        if self.showing {
            stim.show_target(Some(Arc::new(desired.to_vec())));
        }
        let budget = cfg.daily_limit.map(|d| d.remaining_samples(cfg.ts_s));
        let mut limit_reached = false;
        let mut n = desired.len();
        #[allow(clippy::needless_range_loop)] // k runs past the trial into the ramp-down
        for k in 0..n + cfg.limiter.ramp_down(cfg.limiter.max_pw_us).len() {
            if k < n && input.finished() {
                n = k;
            }
            // The day's stimulation is used up: the output ramps down as at a trial's
            // end, and the session stops after it.
            if k < n && budget.is_some_and(|b| self.stimulated_samples >= b) {
                n = k;
                limit_reached = true;
            }
            let in_trial = k < n;
            if self.estop.is_triggered() {
                return TrialEnd::Stopped(self.estop.cause().unwrap_or(StopCause::Operator));
            }
            // A loop that fell behind by more than the watchdog sends nothing but STOP.
            if let Some(cause) = self.check_stall(clock, t0 + ts * k as u32, backlog) {
                return TrialEnd::Stopped(cause);
            }
            let out = if in_trial {
                let asked = input.request(k, last_y);
                self.output.trial_sample(asked, input.recruitment_hint())
            } else {
                match self.output.ramp_down() {
                    Some(out) => out,
                    None => break, // ramped down
                }
            };
            let (sent, shaped) = (out.sent_us, out.guarded);
            if let Err(e) = stim.set_pulse_width(sent) {
                return TrialEnd::Stopped(device_cause(e));
            }
            if sent > 0 {
                self.stimulated_samples += 1;
            }
            let tick = t0 + ts * (k as u32 + 1);
            clock.wait_until(tick);
            if let Some(cause) = self.check_stall(clock, tick, backlog) {
                return TrialEnd::Stopped(cause);
            }
            match sensor.drain() {
                Ok(samples) => {
                    for x in &samples {
                        match watch.sample(x, tick) {
                            Ok(SampleCheck::Accepted) => {
                                last_y = zeroed(x, cfg.zero_offset_rad).angle_rad;
                                last_sample_t = tick;
                            }
                            Ok(SampleCheck::Glitch { jump_deg, dt_s }) => {
                                self.sink.emit(SessionEvent::SensorGlitch {
                                    iteration: it,
                                    t_s: tick.as_secs_f64(),
                                    jump_deg,
                                    dt_s,
                                    count: watch.glitches,
                                });
                            }
                            Err(fault) => return TrialEnd::Stopped(StopCause::Sensor { fault }),
                        }
                    }
                }
                Err(e) => return TrialEnd::Stopped(device_cause(e)),
            }
            let silent_ms = (tick - last_sample_t).as_secs_f64() * 1e3;
            if silent_ms > cfg.sensor_silence_ms {
                return TrialEnd::Stopped(StopCause::SensorSilence { silent_ms });
            }
            if let Some(cause) = self.check_device(stim) {
                return TrialEnd::Stopped(cause);
            }
            if let Err(fault) = watch.tick(last_y, f64::from(sent)) {
                return TrialEnd::Stopped(StopCause::Sensor { fault });
            }
            let deg = last_y.to_degrees();
            if deg < cfg.rom_min_deg || deg > cfg.rom_max_deg {
                return TrialEnd::Stopped(StopCause::RangeOfMotion {
                    angle_deg: deg,
                    min_deg: cfg.rom_min_deg,
                    max_deg: cfg.rom_max_deg,
                });
            }
            if in_trial && let Some(when) = self.probe {
                // No output to shape: the overshoot guard has nothing to cut.
                applied.push(f64::from(sent));
                measured.push(last_y);
                guarded.push(false);
                self.sink.emit(SessionEvent::ProbeSample {
                    when,
                    k: k + 1,
                    t_s: tick.as_secs_f64(),
                    desired_rad: desired[k],
                    angle_rad: last_y,
                    pulse_width_us: f64::from(sent),
                });
            } else if in_trial {
                let guard = self.output.guard_mut();
                guard.release_above(cfg.limiter.max_pw_us);
                let ahead = desired[(k + super::overshoot::LOOKAHEAD_SAMPLES).min(n - 1)];
                let was_ended = guard.ended();
                if let Some(cap) = guard.observe(last_y, desired[k], ahead, f64::from(sent)) {
                    self.sink.emit(SessionEvent::OvershootGuard {
                        iteration: it,
                        k: k + 1,
                        t_s: tick.as_secs_f64(),
                        angle_rad: last_y,
                        desired_rad: desired[k],
                        cut_to_us: cap,
                    });
                }
                if self.output.guard().ended() && !was_ended {
                    self.sink.emit(SessionEvent::GuardEndedTrial {
                        iteration: it,
                        k: k + 1,
                        t_s: tick.as_secs_f64(),
                        angle_rad: last_y,
                        desired_rad: desired[k],
                    });
                }
                guarded.push(shaped);
                // What the stimulator was told, so the ILC learns from the real input.
                applied.push(sent as f64);
                measured.push(last_y);
                self.sink.emit(SessionEvent::Sample {
                    iteration: it,
                    k: k + 1,
                    t_s: tick.as_secs_f64(),
                    desired_rad: desired[k],
                    angle_rad: last_y,
                    pulse_width_us: f64::from(sent),
                    control_signal: input.control_signal(k),
                });
            }
        }
        // The arm answers a cut only after its lag, and one dropped below the desired
        // angle takes longer to catch up: those samples are the guard's, not the input's.
        let shaped_n = guarded.len();
        super::overshoot::mark_recovery(guarded, &desired[..shaped_n], measured);
        if let Err(e) = stim.stop() {
            return TrialEnd::Stopped(device_cause(e));
        }
        if limit_reached && let Some(d) = cfg.daily_limit {
            return TrialEnd::Stopped(StopCause::DailyLimit {
                limit_s: d.limit_s,
                today_s: d.used_today_s + self.stimulated_samples as f64 * cfg.ts_s,
            });
        }
        TrialEnd::Completed
    }

    /// The rest's samples of the last [`crate::limits::RELAXED_WINDOW_S`] (the rest only
    /// looks at them to know whether the arm is at rest when the next trial starts).
    fn keep_rest_samples(&mut self, sensor: &mut dyn AngleSensor) {
        let Ok(samples) = sensor.drain() else { return };
        let zero = self.cfg.zero_offset_rad;
        let usable = samples
            .iter()
            .filter(|s| s.angle_rad.is_finite() && s.t_s.is_finite())
            .map(|s| zeroed(s, zero));
        self.rest_samples.extend(usable);
        keep_window(&mut self.rest_samples);
    }

    /// Before anything stimulates, the arm must be at rest near its zero: a trial started
    /// with the arm in mid-air (after a stop, or a restless arm) would begin far above
    /// the desired angle and teach the controller an error the arm did not make. Waits
    /// with no stimulation, the link kept alive and every stop path checked, saying so
    /// about once a second, and stops after [`crate::limits::RELAX_TIMEOUT_S`]. Returns
    /// the latest zeroed angle. Every sample passes the sensor checks.
    fn wait_relaxed(
        &mut self,
        it: usize,
        stim: &mut dyn Stimulator,
        sensor: &mut dyn AngleSensor,
        clock: &mut dyn Clock,
        watch: &mut SensorWatch,
    ) -> Result<f64, StopCause> {
        use crate::limits::RELAX_TIMEOUT_S;
        let zero = self.cfg.zero_offset_rad;
        let mut recent = std::mem::take(&mut self.rest_samples);
        let step = Duration::from_millis(10);
        let start = clock.now();
        let backlog = clock.late_by(start);
        let (mut t, mut last_sample_t) = (start, start);
        let mut next_report = Duration::ZERO;
        loop {
            let samples = sensor.drain().map_err(device_cause)?;
            for x in samples {
                match watch.sample(&x, t) {
                    Ok(SampleCheck::Accepted) => {
                        last_sample_t = t;
                        recent.push_back(zeroed(&x, zero));
                    }
                    // An impossible jump is dropped (repeated ones are a fault).
                    Ok(SampleCheck::Glitch { .. }) => {}
                    Err(fault) => return Err(StopCause::Sensor { fault }),
                }
            }
            keep_window(&mut recent);
            let waited = t - start;
            if let Some(last) = recent.back() {
                let y = last.angle_rad;
                if at_rest(&recent) {
                    return Ok(y);
                }
                if waited.as_secs_f64() >= RELAX_TIMEOUT_S {
                    return Err(StopCause::NotRelaxed {
                        angle_deg: y.to_degrees(),
                        waited_s: waited.as_secs_f64(),
                    });
                }
                if waited >= next_report {
                    self.sink.emit(SessionEvent::WaitingForRelax {
                        iteration: it,
                        t_s: t.as_secs_f64(),
                        angle_rad: y,
                        waited_s: waited.as_secs_f64(),
                    });
                    next_report += Duration::from_secs(1);
                }
            }
            let silent_ms = (t - last_sample_t).as_secs_f64() * 1e3;
            if silent_ms > self.cfg.sensor_silence_ms {
                return Err(StopCause::SensorSilence { silent_ms });
            }
            if self.estop.is_triggered() {
                return Err(self.estop.cause().unwrap_or(StopCause::Operator));
            }
            stim.keep_alive().map_err(device_cause)?;
            t += step;
            clock.wait_until(t);
            if let Some(cause) = self.check_stall(clock, t, backlog) {
                return Err(cause);
            }
            if let Some(cause) = self.check_device(stim) {
                return Err(cause);
            }
        }
    }

    /// Hold before trial 1 with no output until `answer` gives the operator's decision
    /// (polled every 10 ms), keeping the link alive and every stop rule of a rest on.
    pub fn hold_until<T>(
        &mut self,
        devices: &mut Devices,
        mut answer: impl FnMut() -> Option<T>,
    ) -> Result<T, StopCause> {
        let (stim, sensor, clock) = (
            devices.stimulator.as_mut(),
            devices.sensor.as_mut(),
            devices.clock.as_mut(),
        );
        let step = Duration::from_millis(10);
        let mut t = clock.now();
        let backlog = clock.late_by(t);
        loop {
            if self.estop.is_triggered() {
                return Err(self.estop.cause().unwrap_or(StopCause::Operator));
            }
            if let Some(a) = answer() {
                return Ok(a);
            }
            stim.keep_alive().map_err(device_cause)?;
            t += step;
            clock.wait_until(t);
            if let Some(cause) = self.check_stall(clock, t, backlog) {
                return Err(cause);
            }
            self.keep_rest_samples(sensor);
            if let Some(cause) = self.check_device(stim) {
                return Err(cause);
            }
        }
    }

    /// Rest between trials: no stimulation, keep the link alive, count down.
    fn rest(
        &mut self,
        it: usize,
        rest_s: f64,
        stim: &mut dyn Stimulator,
        sensor: &mut dyn AngleSensor,
        clock: &mut dyn Clock,
    ) -> Option<StopCause> {
        let start = clock.now();
        let backlog = clock.late_by(start);
        let total = Duration::from_secs_f64(rest_s.max(0.0));
        let step = Duration::from_millis(10);
        let mut next_report = Duration::ZERO;
        let mut t = Duration::ZERO;
        while t < total {
            if self.estop.is_triggered() {
                return Some(self.estop.cause().unwrap_or(StopCause::Operator));
            }
            if t >= next_report {
                self.sink.emit(SessionEvent::Resting {
                    iteration: it,
                    t_s: (start + t).as_secs_f64(),
                    remaining_s: (total - t).as_secs_f64(),
                });
                next_report += Duration::from_secs(1);
            }
            if let Err(e) = stim.keep_alive() {
                return Some(device_cause(e));
            }
            t = (t + step).min(total);
            clock.wait_until(start + t);
            if let Some(cause) = self.check_stall(clock, start + t, backlog) {
                return Some(cause);
            }
            self.keep_rest_samples(sensor);
            if let Some(cause) = self.check_device(stim) {
                return Some(cause);
            }
        }
        if self.pause_requested() {
            self.sink.emit(SessionEvent::Paused {
                iteration: it,
                t_s: clock.now().as_secs_f64(),
            });
            let mut t = clock.now();
            let backlog = clock.late_by(t);
            while self.pause_requested() {
                if self.estop.is_triggered() {
                    return Some(self.estop.cause().unwrap_or(StopCause::Operator));
                }
                if let Err(e) = stim.keep_alive() {
                    return Some(device_cause(e));
                }
                t += step;
                clock.wait_until(t);
                if let Some(cause) = self.check_stall(clock, t, backlog) {
                    return Some(cause);
                }
                self.keep_rest_samples(sensor);
                if let Some(cause) = self.check_device(stim) {
                    return Some(cause);
                }
            }
            self.sink.emit(SessionEvent::Resumed {
                iteration: it,
                t_s: clock.now().as_secs_f64(),
            });
        }
        None
    }
}

/// What the operator is told while a trial waits for the arm (zeroed angle `deg`):
/// how far it still is from its zero, or that it is near it but still moving.
pub fn relax_message(deg: f64) -> String {
    if deg.abs() <= crate::limits::RELAXED_MAX_DEG {
        format!("waiting for the arm to be still (at {deg:.1}°)")
    } else {
        format!("waiting for the arm to relax: {deg:.0}°")
    }
}

/// Whether the zeroed samples of the last [`crate::limits::RELAXED_WINDOW_S`] show an
/// arm at rest: the mean of the latest 0.1 s within [`crate::limits::RELAXED_MAX_DEG`]
/// of the zero, and the means of the window's two halves less than
/// [`crate::limits::RELAXED_STILL_DEG`] apart (means, so a goniometer's noise is not
/// taken for movement). With less than 0.1 s of samples only the angle is judged.
fn at_rest(samples: &std::collections::VecDeque<crate::device::AngleSample>) -> bool {
    use crate::limits::{RELAXED_MAX_DEG, RELAXED_STILL_DEG};
    let mean = |xs: &[&crate::device::AngleSample]| {
        xs.iter().map(|s| s.angle_rad).sum::<f64>() / xs.len().max(1) as f64
    };
    let all: Vec<_> = samples.iter().collect();
    let Some(last_t) = all.last().map(|s| s.t_s) else {
        return false;
    };
    let latest: Vec<_> = all
        .iter()
        .copied()
        .filter(|s| last_t - s.t_s < 0.1)
        .collect();
    if mean(&latest).to_degrees().abs() > RELAXED_MAX_DEG {
        return false;
    }
    if all.len() < 2 * latest.len() {
        return true;
    }
    let (a, b) = all.split_at(all.len() / 2);
    (mean(b) - mean(a)).to_degrees().abs() <= RELAXED_STILL_DEG
}

/// The sample as the session sees it: the goniometer's zero offset removed (the one
/// place it is subtracted).
fn zeroed(s: &crate::device::AngleSample, zero_rad: f64) -> crate::device::AngleSample {
    crate::device::AngleSample {
        t_s: s.t_s,
        angle_rad: s.angle_rad - zero_rad,
    }
}

/// Keep only the samples of the last [`crate::limits::RELAXED_WINDOW_S`] (sensor time).
fn keep_window(samples: &mut std::collections::VecDeque<crate::device::AngleSample>) {
    let Some(last_t) = samples.back().map(|s| s.t_s) else {
        return;
    };
    while samples
        .front()
        .is_some_and(|s| last_t - s.t_s > crate::limits::RELAXED_WINDOW_S)
    {
        samples.pop_front();
    }
}

#[cfg(test)]
#[path = "engine_tests.rs"]
mod tests;
