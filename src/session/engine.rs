//! The session engine: N iterations of trial + rest against any device (docs/DESIGN.md).
//!
//! Each trial runs the 100 Hz loop: limiter → stimulator → wait for the tick → read the
//! goniometer → safety checks (docs/SAFETY.md) → event. Between trials the controller updates
//! (model update + next input) while the arm rests. The clock decides whether this runs
//! as fast as the CPU allows (simulation) or in real time (hardware, demo).

use super::events::{EventSink, SessionEvent, StopCause};
use super::overshoot::OvershootGuard;
use super::safety::EmergencyStop;
use crate::control::{IterativeController, Limiter, TrialData};
use crate::device::{AngleSensor, ArmSettings, Clock, DeviceFault, Stimulator};
use crate::signal::{IterationMetrics, SessionSummary, Trajectory};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Default overshoot-guard margin (°) above the desired angle.
pub const DEFAULT_OVERSHOOT_MARGIN_DEG: f64 = 10.0;

/// Everything a session needs besides devices and the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionConfig {
    pub iterations: usize,
    pub trial_samples: usize,
    pub ts_s: f64,
    pub rest_s: f64,
    pub trajectory: Trajectory,
    pub limiter: Limiter,
    /// Range of motion (zeroed angle, degrees): outside it stimulation stops.
    pub rom_min_deg: f64,
    pub rom_max_deg: f64,
    /// Goniometer zero offset (rad), subtracted from every raw reading.
    pub zero_offset_rad: f64,
    /// Stop when no sample arrived for longer than this.
    pub sensor_silence_ms: f64,
    pub watchdog_ms: u16,
    /// Overshoot guard: when the measured angle is more than this above the desired
    /// angle (°), the pulse width is cut back from the next sample on (docs/SAFETY.md).
    pub overshoot_margin_deg: f64,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            iterations: 10,
            trial_samples: crate::signal::DEFAULT_TRIAL_SAMPLES,
            ts_s: crate::signal::TS_S,
            rest_s: 15.0,
            trajectory: Trajectory::default(),
            limiter: Limiter::new(600.0, crate::limits::DEFAULT_RATE_LIMIT_US_PER_SAMPLE),
            rom_min_deg: -15.0,
            rom_max_deg: 120.0,
            zero_offset_rad: 0.0,
            sensor_silence_ms: crate::limits::SENSOR_SILENCE_MS,
            watchdog_ms: crate::limits::WATCHDOG_MS,
            overshoot_margin_deg: DEFAULT_OVERSHOOT_MARGIN_DEG,
        }
    }
}

pub use crate::device::Devices;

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
    pub calibration: Option<super::calibration::CalibrationReport>,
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
    guard: OvershootGuard,
}

impl<'a> SessionEngine<'a> {
    pub fn new(cfg: SessionConfig, estop: EmergencyStop, sink: &'a mut dyn EventSink) -> Self {
        let guard = OvershootGuard::new(cfg.overshoot_margin_deg);
        Self {
            cfg,
            estop,
            sink,
            pause: None,
            guard,
        }
    }

    /// The session configuration.
    pub fn config(&self) -> &SessionConfig {
        &self.cfg
    }

    /// Overshoot-guard episodes so far (calibration and every trial of this engine).
    pub fn guard_episodes(&self) -> usize {
        self.guard.episodes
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
        self.estop.add_handle(devices.stimulator.stop_handle());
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
    ) -> anyhow::Result<SessionOutcome> {
        let n = self.cfg.trial_samples;
        let desired = std::sync::Arc::new(self.cfg.trajectory.sample(n, self.cfg.ts_s)?);
        self.estop.add_handle(devices.stimulator.stop_handle());
        devices.stimulator.connect()?;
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
        };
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
            let end = self.trial(
                it,
                guard.0,
                sensor.as_mut(),
                clock.as_mut(),
                &desired,
                &mut update,
                &mut applied,
                &mut measured,
            );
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
            if it == self.cfg.iterations {
                break;
            }
            // Between trials: update the model and the input during the rest.
            let started = Instant::now();
            update = controller.next(&TrialData {
                desired_rad: &desired,
                applied_us: &applied,
                measured_rad: &measured,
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
            if let Some(cause) = self.rest(it, guard.0, sensor.as_mut(), clock.as_mut()) {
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
        outcome.overshoot_guard_episodes = self.guard.episodes;
        outcome.summary = SessionSummary::from_iterations(&outcome.iterations);
        self.sink.emit(SessionEvent::Finished {
            t_s: clock.now().as_secs_f64(),
            completed: outcome.completed(),
            summary: outcome.summary.clone(),
        });
        Ok(outcome)
    }

    fn check_device(&self, stim: &mut dyn Stimulator) -> Option<StopCause> {
        stim.take_fault().map(|fault| StopCause::Device { fault })
    }

    /// One trial at 100 Hz. Fills `applied` (u(0..N−1)) and `measured` (zeroed y(1..N)).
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
    ) -> TrialEnd {
        let cfg = self.cfg.clone();
        let ts = Duration::from_secs_f64(cfg.ts_s);
        if self.estop.is_triggered() {
            return TrialEnd::Stopped(self.estop.cause().unwrap_or(StopCause::Operator));
        }
        if let Err(e) = stim.arm(ArmSettings {
            max_pw_us: cfg.limiter.max_pw_us as u16,
            watchdog_ms: cfg.watchdog_ms,
        }) {
            return TrialEnd::Stopped(StopCause::Device {
                fault: DeviceFault::Other(e.to_string()),
            });
        }
        // The latest reading before the trial starts the record (the relaxed arm).
        let mut last_y = match sensor.drain() {
            Ok(s) => s
                .last()
                .map(|s| s.angle_rad - cfg.zero_offset_rad)
                .unwrap_or(0.0),
            Err(e) => {
                return TrialEnd::Stopped(StopCause::Device {
                    fault: DeviceFault::Other(e.to_string()),
                });
            }
        };
        let t0 = clock.now();
        let mut last_sample_t = t0;
        let mut prev_pw = 0.0;
        let mut quantizer = crate::control::limiter::PulseQuantizer::default();
        self.guard.new_trial();
        let mut n = desired.len();
        #[allow(clippy::needless_range_loop)] // k runs past the trial into the ramp-down
        for k in 0..n + cfg.limiter.ramp_down(cfg.limiter.max_pw_us).len() {
            if k < n && input.finished() {
                n = k;
            }
            let in_trial = k < n;
            if self.estop.is_triggered() {
                return TrialEnd::Stopped(self.estop.cause().unwrap_or(StopCause::Operator));
            }
            let request = if in_trial {
                self.guard.limit(input.request(k, last_y))
            } else {
                0.0
            };
            let pw = cfg.limiter.next(prev_pw, request);
            if !in_trial && prev_pw == 0.0 {
                break; // ramped down
            }
            prev_pw = pw;
            let sent = quantizer.quantize(pw, &cfg.limiter);
            if let Err(e) = stim.set_pulse_width(sent) {
                return TrialEnd::Stopped(StopCause::Device {
                    fault: DeviceFault::Other(e.to_string()),
                });
            }
            let tick = t0 + ts * (k as u32 + 1);
            clock.wait_until(tick);
            match sensor.drain() {
                Ok(samples) => {
                    if let Some(s) = samples.last() {
                        last_y = s.angle_rad - cfg.zero_offset_rad;
                        last_sample_t = tick;
                    }
                }
                Err(e) => {
                    return TrialEnd::Stopped(StopCause::Device {
                        fault: DeviceFault::Other(e.to_string()),
                    });
                }
            }
            let silent_ms = (tick - last_sample_t).as_secs_f64() * 1e3;
            if silent_ms > cfg.sensor_silence_ms {
                return TrialEnd::Stopped(StopCause::SensorSilence { silent_ms });
            }
            if let Some(cause) = self.check_device(stim) {
                return TrialEnd::Stopped(cause);
            }
            let deg = last_y.to_degrees();
            if deg < cfg.rom_min_deg || deg > cfg.rom_max_deg {
                return TrialEnd::Stopped(StopCause::RangeOfMotion {
                    angle_deg: deg,
                    min_deg: cfg.rom_min_deg,
                    max_deg: cfg.rom_max_deg,
                });
            }
            if in_trial {
                self.guard.release_above(cfg.limiter.max_pw_us);
                if let Some(cap) = self.guard.observe(last_y, desired[k], f64::from(sent)) {
                    self.sink.emit(SessionEvent::OvershootGuard {
                        iteration: it,
                        k: k + 1,
                        t_s: tick.as_secs_f64(),
                        angle_rad: last_y,
                        desired_rad: desired[k],
                        cut_to_us: cap,
                    });
                }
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
        if let Err(e) = stim.stop() {
            return TrialEnd::Stopped(StopCause::Device {
                fault: DeviceFault::Other(e.to_string()),
            });
        }
        TrialEnd::Completed
    }

    /// Rest between trials: no stimulation, keep the link alive, count down.
    fn rest(
        &mut self,
        it: usize,
        stim: &mut dyn Stimulator,
        sensor: &mut dyn AngleSensor,
        clock: &mut dyn Clock,
    ) -> Option<StopCause> {
        let start = clock.now();
        let total = Duration::from_secs_f64(self.cfg.rest_s.max(0.0));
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
                return Some(StopCause::Device {
                    fault: DeviceFault::Other(e.to_string()),
                });
            }
            t = (t + step).min(total);
            clock.wait_until(start + t);
            let _ = sensor.drain();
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
            while self.pause_requested() {
                if self.estop.is_triggered() {
                    return Some(self.estop.cause().unwrap_or(StopCause::Operator));
                }
                if let Err(e) = stim.keep_alive() {
                    return Some(StopCause::Device {
                        fault: DeviceFault::Other(e.to_string()),
                    });
                }
                t += step;
                clock.wait_until(t);
                let _ = sensor.drain();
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ControlUpdate;
    use crate::device::SimRig;
    use crate::plant::{SimConfig, SubjectParams};

    /// A controller that doubles its input every iteration: diverges on purpose.
    struct Diverging;
    impl IterativeController for Diverging {
        fn name(&self) -> &str {
            "diverging"
        }
        fn describe(&self) -> String {
            "test".into()
        }
        fn first(&mut self, d: &[f64]) -> ControlUpdate {
            ControlUpdate {
                u_us: vec![300.0; d.len()],
                control_signal: vec![0.0; d.len()],
                beta: None,
                note: String::new(),
            }
        }
        fn next(&mut self, t: &TrialData<'_>) -> ControlUpdate {
            let u: Vec<f64> = t
                .applied_us
                .iter()
                .enumerate()
                .map(|(i, u)| if i % 2 == 0 { u * 4.0 + 1e4 } else { -1e4 })
                .collect();
            ControlUpdate {
                control_signal: u.clone(),
                u_us: u,
                beta: None,
                note: String::new(),
            }
        }
    }

    fn rig(seed: u64) -> (SimRig, Devices) {
        let rig = SimRig::new(
            SubjectParams::builtin("stroke-1").unwrap(),
            SimConfig {
                offset_deg: 0.0,
                ..SimConfig::default()
            },
            seed,
        );
        let d = Devices {
            stimulator: Box::new(rig.stimulator()),
            sensor: Box::new(rig.sensor()),
            clock: Box::new(rig.clock(None)),
        };
        (rig, d)
    }

    fn cfg() -> SessionConfig {
        SessionConfig {
            iterations: 3,
            trial_samples: 400,
            rest_s: 2.0,
            rom_max_deg: 170.0,
            ..SessionConfig::default()
        }
    }

    #[test]
    fn limiter_holds_under_a_diverging_controller() {
        let (_rig, mut dev) = rig(1);
        let mut events = Vec::new();
        let c = cfg();
        let out = SessionEngine::new(c.clone(), EmergencyStop::new(), &mut events)
            .run(&mut dev, &mut Diverging)
            .unwrap();
        assert_eq!(out.iterations.len(), 3);
        let mut prev: Option<(usize, f64)> = None;
        let mut samples = 0;
        for ev in &events {
            if let SessionEvent::Sample {
                iteration,
                pulse_width_us,
                ..
            } = ev
            {
                samples += 1;
                assert!(*pulse_width_us <= c.limiter.max_pw_us && *pulse_width_us >= 0.0);
                let p = match prev {
                    Some((i, p)) if i == *iteration => p,
                    _ => 0.0,
                };
                assert!((pulse_width_us - p).abs() <= c.limiter.max_step_us + 1e-9);
                prev = Some((*iteration, *pulse_width_us));
            }
        }
        assert_eq!(samples, 3 * 400);
    }

    #[test]
    fn emergency_stop_mid_trial_zeroes_output() {
        let (rig, mut dev) = rig(2);
        let estop = EmergencyStop::new();
        let e2 = estop.clone();
        let mut seen = 0usize;
        let mut sink = crate::session::events::FnSink(|ev: SessionEvent| {
            if let SessionEvent::Sample {
                iteration: 2,
                k: 150,
                ..
            } = ev
            {
                e2.trigger(StopCause::Operator);
            }
            seen += 1;
        });
        let out = SessionEngine::new(cfg(), estop, &mut sink)
            .run(&mut dev, &mut Diverging)
            .unwrap();
        assert_eq!(out.stopped, Some(StopCause::Operator));
        assert_eq!(out.iterations.len(), 1);
        assert_eq!(rig.applied_pw_us(), 0.0);
    }

    #[test]
    fn silent_sensor_stops_the_trial() {
        let (rig, mut dev) = rig(3);
        let r2 = rig.clone();
        let mut sink = crate::session::events::FnSink(move |ev: SessionEvent| {
            if let SessionEvent::Sample { k: 100, .. } = ev {
                r2.set_sensor_alive(false);
            }
        });
        let out = SessionEngine::new(cfg(), EmergencyStop::new(), &mut sink)
            .run(&mut dev, &mut Diverging)
            .unwrap();
        match out.stopped {
            Some(StopCause::SensorSilence { silent_ms }) => {
                assert!(silent_ms > 50.0 && silent_ms <= 70.0, "{silent_ms}")
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(rig.applied_pw_us(), 0.0);
    }

    #[test]
    fn range_of_motion_stops_the_trial() {
        let (rig, mut dev) = rig(4);
        // The guard would hold the arm below 20° here; this test is about the ROM stop.
        let c = SessionConfig {
            rom_max_deg: 20.0,
            overshoot_margin_deg: 45.0,
            ..cfg()
        };
        let out = SessionEngine::new(c, EmergencyStop::new(), &mut NullSinkForTest)
            .run(&mut dev, &mut Diverging)
            .unwrap();
        assert!(
            matches!(out.stopped, Some(StopCause::RangeOfMotion { .. })),
            "{:?}",
            out.stopped
        );
        assert_eq!(rig.applied_pw_us(), 0.0);
    }

    #[test]
    fn device_fault_stops_the_trial() {
        let (rig, mut dev) = rig(5);
        let r2 = rig.clone();
        let mut sink = crate::session::events::FnSink(move |ev: SessionEvent| {
            if let SessionEvent::Sample { k: 50, .. } = ev {
                r2.inject_fault(DeviceFault::StopButton);
            }
        });
        let out = SessionEngine::new(cfg(), EmergencyStop::new(), &mut sink)
            .run(&mut dev, &mut Diverging)
            .unwrap();
        assert_eq!(
            out.stopped,
            Some(StopCause::Device {
                fault: DeviceFault::StopButton
            })
        );
    }

    #[test]
    fn pause_holds_after_the_rest_until_cleared() {
        let (rig, mut dev) = rig(6);
        let pause = Arc::new(AtomicBool::new(true));
        let p2 = pause.clone();
        let mut kinds = Vec::new();
        let mut sink = crate::session::events::FnSink(|ev: SessionEvent| match ev {
            SessionEvent::Paused { iteration, .. } => {
                kinds.push(format!("paused {iteration}"));
                p2.store(false, Ordering::SeqCst);
            }
            SessionEvent::Resumed { iteration, .. } => kinds.push(format!("resumed {iteration}")),
            SessionEvent::TrialStarted { iteration, .. } => {
                kinds.push(format!("trial {iteration}"))
            }
            _ => {}
        });
        let out = SessionEngine::new(cfg(), EmergencyStop::new(), &mut sink)
            .with_pause(pause)
            .run(&mut dev, &mut Diverging)
            .unwrap();
        assert!(out.completed());
        assert_eq!(
            kinds,
            ["trial 1", "paused 1", "resumed 1", "trial 2", "trial 3"]
        );
        assert_eq!(rig.applied_pw_us(), 0.0);
    }

    struct NullSinkForTest;
    impl EventSink for NullSinkForTest {
        fn emit(&mut self, _: SessionEvent) {}
    }
}
