//! The emergency stop and the process-wide stop paths (docs/SAFETY.md).
//!
//! An [`EmergencyStop`] is a shared flag plus the devices' [`StopHandle`]s. Triggering
//! it calls every handle at once — from the key handler, a signal thread or the panic
//! hook — so STOP reaches the stimulator without waiting for the control loop, which
//! also sees the flag on its next tick and ends the trial.

use super::StopCause;
use crate::device::StopHandle;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

#[derive(Clone, Default)]
pub struct EmergencyStop {
    flag: Arc<AtomicBool>,
    cause: Arc<Mutex<Option<StopCause>>>,
    handles: Arc<Mutex<Vec<StopHandle>>>,
    /// Set while a step that may stimulate runs (see [`EmergencyStop::stimulating`]).
    stimulating: Arc<AtomicBool>,
}

/// Marks a stimulating step for as long as it lives (see [`EmergencyStop::stimulating`]).
pub struct Stimulating(Arc<AtomicBool>);
impl Drop for Stimulating {
    fn drop(&mut self) {
        self.0.store(false, Ordering::SeqCst);
    }
}

impl std::fmt::Debug for EmergencyStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmergencyStop")
            .field("triggered", &self.is_triggered())
            .finish()
    }
}

impl EmergencyStop {
    pub fn new() -> Self {
        Self::default()
    }

    /// Register a device's stop path.
    pub fn add_handle(&self, h: StopHandle) {
        self.handles
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(h);
    }

    /// Stop now: set the flag, remember the first cause, call every device stop handle.
    pub fn trigger(&self, cause: StopCause) {
        {
            let mut c = self.cause.lock().unwrap_or_else(|p| p.into_inner());
            if c.is_none() {
                *c = Some(cause);
            }
        }
        self.flag.store(true, Ordering::SeqCst);
        self.call_handles();
    }

    /// Call the device stop handles without changing the flag (drop guards, exit paths).
    pub fn call_handles(&self) {
        // try_lock: a panic while the list is being edited must not deadlock the hook.
        if let Ok(hs) = self.handles.try_lock() {
            for h in hs.iter() {
                h();
            }
        }
    }

    /// Mark a step that may stimulate (electrode check, session) until the guard drops.
    /// A signal outside such a step may end the process at once; inside it the step
    /// ends first, so its record says why (see [`install_stop_paths`]).
    pub fn stimulating(&self) -> Stimulating {
        self.stimulating.store(true, Ordering::SeqCst);
        Stimulating(self.stimulating.clone())
    }

    pub fn is_stimulating(&self) -> bool {
        self.stimulating.load(Ordering::SeqCst)
    }

    /// The shared stop flag itself (for steps that take an `&AtomicBool`, e.g. the
    /// electrode check).
    pub fn flag(&self) -> &AtomicBool {
        &self.flag
    }

    pub fn is_triggered(&self) -> bool {
        self.flag.load(Ordering::SeqCst)
    }

    pub fn cause(&self) -> Option<StopCause> {
        self.cause.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// The operator acknowledged the stop: allow a new start.
    pub fn acknowledge(&self) {
        *self.cause.lock().unwrap_or_else(|p| p.into_inner()) = None;
        self.flag.store(false, Ordering::SeqCst);
    }
}

/// The signals that stop stimulation: Ctrl-C, `kill`, and an SSH session that drops.
pub const STOP_SIGNALS: [i32; 3] = [
    signal_hook::consts::SIGINT,
    signal_hook::consts::SIGTERM,
    signal_hook::consts::SIGHUP,
];

fn signal_name(sig: i32) -> &'static str {
    match sig {
        signal_hook::consts::SIGINT => "SIGINT",
        signal_hook::consts::SIGTERM => "SIGTERM",
        signal_hook::consts::SIGHUP => "SIGHUP",
        _ => "signal",
    }
}

/// Closes the signal thread when dropped (the TUI on exit); headless front ends keep
/// theirs for the life of the process.
pub struct SignalGuard(signal_hook::iterator::Handle);
impl Drop for SignalGuard {
    fn drop(&mut self) {
        self.0.close();
    }
}

/// The one place signal handlers are installed: SIGINT, SIGTERM and SIGHUP call `stop`
/// with the signal's cause from a dedicated thread — STOP reaches the stimulator from
/// there, never through a UI or the control loop's queue — and then `after(name)` (the
/// TUI leaves its loop, a headless front end may exit).
pub fn install_stop_paths(
    stop: impl Fn(StopCause) + Send + 'static,
    after: impl Fn(&str) + Send + 'static,
) -> std::io::Result<SignalGuard> {
    let mut signals = signal_hook::iterator::Signals::new(STOP_SIGNALS)?;
    let handle = signals.handle();
    std::thread::Builder::new()
        .name("fes-ilc-signals".into())
        .spawn(move || {
            for sig in signals.forever() {
                let name = signal_name(sig);
                stop(StopCause::Signal { name: name.into() });
                after(name);
            }
        })?;
    Ok(SignalGuard(handle))
}

/// [`install_stop_paths`] for `run` and `script`: a signal always stops stimulation; one
/// outside a stimulating step (see [`EmergencyStop::stimulating`]) also ends the process
/// with status 130 at once — files are only ever replaced atomically — while inside one
/// the step ends by itself and its record names the signal.
pub fn install_headless_stop_paths(estop: &EmergencyStop) -> std::io::Result<()> {
    let (e, f) = (estop.clone(), estop.clone());
    let guard = install_stop_paths(
        move |c| e.trigger(c),
        move |_| {
            if !f.is_stimulating() {
                std::process::exit(130);
            }
        },
    )?;
    // For the life of the process.
    std::mem::forget(guard);
    Ok(())
}

/// Why the angle sensor's data cannot be trusted (docs/SAFETY.md, "Sensor checks").
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SensorFault {
    /// A reading (angle or time) that is NaN or infinite.
    NotFinite { what: String },
    /// A sample with the same timestamp as the one before (a stuck sensor clock).
    ClockStuck { t_s: f64 },
    /// A sample older than the one before (the sensor clock ran backwards or reset).
    ClockBackwards { previous_t_s: f64, t_s: f64 },
    /// The angle did not move while stimulation above the motor threshold changed.
    Frozen {
        range_deg: f64,
        pw_change_us: f64,
        window_s: f64,
    },
}

impl std::fmt::Display for SensorFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SensorFault::NotFinite { what } => write!(f, "{what} is not a finite number"),
            SensorFault::ClockStuck { t_s } => {
                write!(f, "sensor clock stuck (timestamp {t_s:.3} s repeated)")
            }
            SensorFault::ClockBackwards { previous_t_s, t_s } => write!(
                f,
                "sensor clock ran backwards ({previous_t_s:.3} s → {t_s:.3} s)"
            ),
            SensorFault::Frozen {
                range_deg,
                pw_change_us,
                window_s,
            } => write!(
                f,
                "angle frozen: moved {range_deg:.2}° in {window_s:.1} s while the pulse width changed by {pw_change_us:.0} µs above the motor threshold"
            ),
        }
    }
}

/// The frozen-sensor rule: within any `window_s`, if the commanded pulse width changed
/// by more than `min_pw_change_us` *above* `motor_threshold_us` and the measured angle
/// spanned less than `max_range_deg`, the sensor is not following the arm.
///
/// Only the part of the change above the threshold counts, so a healthy arm that does
/// not move while the pulse width rises to its threshold (trial start) never triggers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrozenRule {
    pub window_s: f64,
    pub max_range_deg: f64,
    pub min_pw_change_us: f64,
    pub motor_threshold_us: f64,
}

impl Default for FrozenRule {
    fn default() -> Self {
        use crate::limits::*;
        Self {
            window_s: FROZEN_WINDOW_S,
            max_range_deg: FROZEN_MAX_RANGE_DEG,
            min_pw_change_us: FROZEN_MIN_PW_CHANGE_US,
            motor_threshold_us: DEFAULT_MOTOR_THRESHOLD_US,
        }
    }
}

impl FrozenRule {
    /// The rule with the motor threshold of the profile's latest electrode check (the
    /// default threshold when it has none or found no response).
    pub fn for_profile(p: &crate::profile::Profile) -> Self {
        let threshold = p
            .electrode_checks
            .iter()
            .rev()
            .find_map(|c| c.threshold_us)
            .filter(|t| t.is_finite() && *t > 0.0);
        Self {
            motor_threshold_us: threshold.unwrap_or(crate::limits::DEFAULT_MOTOR_THRESHOLD_US),
            ..Self::default()
        }
    }
}

/// Checks every angle sample and every control tick of a trial (docs/SAFETY.md):
/// finite values, a strictly increasing sensor clock, and the [`FrozenRule`].
#[derive(Debug, Clone)]
pub struct SensorWatch {
    rule: FrozenRule,
    ts_s: f64,
    last_t_s: Option<f64>,
    /// (zeroed angle rad, commanded pulse width µs) of the last ticks, oldest first.
    ticks: std::collections::VecDeque<(f64, f64)>,
}

impl SensorWatch {
    pub fn new(rule: FrozenRule, ts_s: f64) -> Self {
        Self {
            rule,
            ts_s,
            last_t_s: None,
            ticks: std::collections::VecDeque::new(),
        }
    }

    /// Check one raw sample before anything uses it.
    pub fn sample(&mut self, s: &crate::device::AngleSample) -> Result<(), SensorFault> {
        check_sample(self.last_t_s, s)?;
        self.last_t_s = Some(s.t_s);
        Ok(())
    }

    /// Check one control tick: the angle the loop uses and the pulse width commanded.
    pub fn tick(&mut self, angle_rad: f64, pw_us: f64) -> Result<(), SensorFault> {
        if !angle_rad.is_finite() {
            return Err(SensorFault::NotFinite {
                what: "zeroed angle".into(),
            });
        }
        let n = ((self.rule.window_s / self.ts_s).round() as usize).max(2);
        self.ticks.push_back((angle_rad, pw_us));
        while self.ticks.len() > n {
            self.ticks.pop_front();
        }
        if self.ticks.len() < n {
            return Ok(());
        }
        let (mut amin, mut amax) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut pmin, mut pmax) = (f64::INFINITY, f64::NEG_INFINITY);
        for &(a, p) in &self.ticks {
            amin = amin.min(a);
            amax = amax.max(a);
            pmin = pmin.min(p);
            pmax = pmax.max(p);
        }
        let range_deg = (amax - amin).to_degrees();
        let change_above = pmax - pmin.max(self.rule.motor_threshold_us);
        if change_above > self.rule.min_pw_change_us && range_deg < self.rule.max_range_deg {
            return Err(SensorFault::Frozen {
                range_deg,
                pw_change_us: change_above,
                window_s: self.rule.window_s,
            });
        }
        Ok(())
    }
}

/// A sample is usable if its time and angle are finite and its time is later than the
/// previous sample's.
pub fn check_sample(
    previous_t_s: Option<f64>,
    s: &crate::device::AngleSample,
) -> Result<(), SensorFault> {
    if !s.angle_rad.is_finite() {
        return Err(SensorFault::NotFinite {
            what: format!("angle at t = {:.3} s", s.t_s),
        });
    }
    if !s.t_s.is_finite() {
        return Err(SensorFault::NotFinite {
            what: "sample time".into(),
        });
    }
    match previous_t_s {
        Some(p) if s.t_s == p => Err(SensorFault::ClockStuck { t_s: s.t_s }),
        Some(p) if s.t_s < p => Err(SensorFault::ClockBackwards {
            previous_t_s: p,
            t_s: s.t_s,
        }),
        _ => Ok(()),
    }
}

static GLOBAL: OnceLock<EmergencyStop> = OnceLock::new();

/// The process-wide emergency stop the panic hook uses.
pub fn global() -> &'static EmergencyStop {
    GLOBAL.get_or_init(EmergencyStop::new)
}

type PanicHook = Box<dyn Fn(&std::panic::PanicHookInfo<'_>) + Sync + Send + 'static>;

static PANICKED: AtomicBool = AtomicBool::new(false);

/// Whether any thread of this process has panicked: a front end whose worker thread
/// died must not report success (the binary exits non-zero).
pub fn panicked() -> bool {
    PANICKED.load(Ordering::SeqCst)
}

/// The process-wide panic hook (the binary's `main` installs it first):
/// stops stimulation through [`global`], then runs the previous hook.
pub fn install_panic_hook() {
    // Kept for the life of the process.
    std::mem::forget(install_panic_hook_with(|c| global().trigger(c), || {}));
}

/// Puts the previous panic hook back when dropped.
pub struct PanicHookGuard(Arc<Mutex<Option<PanicHook>>>);
impl Drop for PanicHookGuard {
    fn drop(&mut self) {
        if let Ok(mut g) = self.0.lock()
            && let Some(h) = g.take()
        {
            std::panic::set_hook(h);
        }
    }
}

/// The one panic hook: a panic anywhere calls `stop` FIRST, then `restore` (the TUI
/// passes its terminal restore, so the message prints on a usable screen), then the
/// previous hook. A panic from a closed stdout pipe (`fes-ilc … --json | head`) ends the
/// process quietly with status 141, like any Unix filter, after the stop.
pub fn install_panic_hook_with(
    stop: impl Fn(StopCause) + Send + Sync + 'static,
    restore: impl Fn() + Send + Sync + 'static,
) -> PanicHookGuard {
    let prev: Arc<Mutex<Option<PanicHook>>> = Arc::new(Mutex::new(Some(std::panic::take_hook())));
    let p = prev.clone();
    std::panic::set_hook(Box::new(move |info| {
        PANICKED.store(true, Ordering::SeqCst);
        stop(StopCause::Panic {
            message: info.to_string(),
        });
        restore();
        if is_broken_stdout(&info.to_string()) {
            std::process::exit(141);
        }
        if let Ok(g) = p.try_lock()
            && let Some(h) = g.as_ref()
        {
            h(info);
        }
    }));
    PanicHookGuard(prev)
}

/// Whether a panic message is Rust's "failed printing to stdout: Broken pipe".
fn is_broken_stdout(message: &str) -> bool {
    message.contains("failed printing to stdout") && message.contains("Broken pipe")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    #[test]
    fn only_a_broken_stdout_pipe_counts_as_a_closed_reader() {
        assert!(is_broken_stdout(
            "panicked at library/std/src/io/stdio.rs:1165:9:\nfailed printing to stdout: Broken pipe (os error 32)"
        ));
        assert!(!is_broken_stdout("index out of bounds"));
        assert!(!is_broken_stdout(
            "failed printing to stdout: No space left on device"
        ));
    }

    use crate::device::AngleSample;

    fn sample(t_s: f64, angle_rad: f64) -> AngleSample {
        AngleSample { t_s, angle_rad }
    }

    #[test]
    fn samples_must_be_finite_and_strictly_later() {
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        w.sample(&sample(0.01, 0.1)).unwrap();
        w.sample(&sample(0.02, 0.1)).unwrap();
        assert!(matches!(
            w.sample(&sample(0.03, f64::NAN)),
            Err(SensorFault::NotFinite { .. })
        ));
        assert!(matches!(
            w.sample(&sample(f64::INFINITY, 0.0)),
            Err(SensorFault::NotFinite { .. })
        ));
        assert_eq!(
            w.sample(&sample(0.02, 0.1)),
            Err(SensorFault::ClockStuck { t_s: 0.02 })
        );
        assert_eq!(
            w.sample(&sample(0.015, 0.1)),
            Err(SensorFault::ClockBackwards {
                previous_t_s: 0.02,
                t_s: 0.015
            })
        );
        w.sample(&sample(0.03, 0.1)).unwrap();
    }

    #[test]
    fn frozen_angle_under_rising_stimulation_is_caught() {
        // Constant angle while the pulse width ramps 100 → 400 µs in 1.5 s.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        let first = (0..150).find(|&k| w.tick(0.2, 100.0 + 2.0 * k as f64).is_err());
        // Stops at the first tick whose 1 s window holds a change of more than 100 µs
        // above the 200 µs threshold: pw = 302 µs at k = 101.
        assert_eq!(first, Some(101), "{first:?}");
    }

    #[test]
    fn healthy_arm_below_threshold_is_not_frozen() {
        // Trial start: a still (noiseless) arm while the pulse width rises 0 → 199 µs,
        // then a steady stimulation above threshold with the arm at rest: no stop.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        for k in 0..200 {
            w.tick(0.0, (k as f64).min(199.0)).unwrap();
        }
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        for _ in 0..300 {
            w.tick(0.5, 450.0).unwrap();
        }
        // A moving arm under a large change is fine too.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        for k in 0..300 {
            let pw = 200.0 + (k % 100) as f64 * 3.0;
            w.tick(0.5 + 0.002 * k as f64, pw).unwrap();
        }
        // A profile threshold of 350 µs: a ramp 200 → 440 µs changes only 90 µs above it.
        let mut w = SensorWatch::new(
            FrozenRule {
                motor_threshold_us: 350.0,
                ..FrozenRule::default()
            },
            0.01,
        );
        for k in 0..120 {
            w.tick(0.0, 200.0 + 2.0 * k as f64).unwrap();
        }
    }

    #[test]
    fn trigger_calls_handles_and_keeps_first_cause() {
        let e = EmergencyStop::new();
        let n = Arc::new(AtomicUsize::new(0));
        let n2 = n.clone();
        e.add_handle(Arc::new(move || {
            n2.fetch_add(1, Ordering::SeqCst);
        }));
        e.trigger(StopCause::Operator);
        e.trigger(StopCause::Signal {
            name: "SIGTERM".into(),
        });
        assert!(e.is_triggered());
        assert_eq!(e.cause(), Some(StopCause::Operator));
        assert_eq!(n.load(Ordering::SeqCst), 2);
        e.acknowledge();
        assert!(!e.is_triggered());
    }
}
