//! Electrode placement check (docs/DESIGN.md).
//!
//! With the arm relaxed: arm the stimulator, hold 0 µs for a baseline, ramp the pulse
//! width slowly (default 20 µs/s, a SET every 10 ms) until the zeroed angle, averaged over
//! 200 ms, rises 3° above the baseline (the motor threshold) or the cap, the angle limit
//! or the stop flag is reached. A short probe above the threshold follows (until the rise
//! reaches 15° or the pulse width is 150 µs above threshold) to measure the response gain
//! over the final part of the ramp: a poorly placed electrode recruits the muscle near
//! threshold but its response saturates low. Then ramp down smoothly to 0 and stop. The
//! verdict and advice follow from the threshold and the gain; the profile's history tells
//! whether the electrodes moved since the last check.
//!
//! Safety: the stop flag is checked every tick and stops output at once (no ramp down);
//! sensor silence > 50 ms, device faults, a stalled loop and the session's sensor
//! checks ([`SensorWatch`]: finite samples, a clock that advances, no impossible jumps,
//! the frozen-angle rules) stop at once too.

use super::sensor_watch::{FrozenRule, SampleCheck, SensorFault, SensorWatch};
use crate::device::{AngleSensor, ArmSettings, Clock, DeviceError, DeviceFault, Stimulator};
use crate::profile::{ElectrodeCheckEntry, Verdict};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckConfig {
    /// Rising ramp (µs per second).
    pub ramp_us_per_s: f64,
    /// Ramp down at the end (µs per second).
    pub ramp_down_us_per_s: f64,
    /// SET period (ms).
    pub tick_ms: u64,
    /// Relaxed baseline at 0 µs before the ramp (s).
    pub baseline_s: f64,
    /// Angle rise over the baseline that defines the motor threshold (°).
    pub rise_deg: f64,
    /// After the threshold, keep ramping until the rise reaches this (°) …
    pub probe_rise_deg: f64,
    /// … or the pulse width is this far above the threshold (µs). Not reaching
    /// `probe_rise_deg` within it means a weak response.
    pub probe_above_us: f64,
    /// Moving average over this many samples (to beat the sensor noise).
    pub average_samples: usize,
    /// Ramp cap (µs): the profile's `max_pw_us`.
    pub cap_us: u16,
    /// Stop the ramp if the zeroed angle exceeds this (°).
    pub max_angle_deg: f64,
    /// The response gain is fitted over the last this-many µs of the ramp.
    pub gain_window_us: f64,
    /// A threshold above this is "weak" (µs).
    pub weak_threshold_us: f64,
    /// A response gain below this is "weak" (° per 100 µs).
    pub weak_gain_deg_per_100us: f64,
    /// Sensor silence that stops the check (ms).
    pub max_silence_ms: f64,
    /// Device watchdog to arm with (ms).
    pub watchdog_ms: u16,
    /// Earlier checks (the profile's history, oldest first) to compare against.
    pub history: Vec<ElectrodeCheckEntry>,
    /// A threshold change above this fraction … (0.25 = 25 %)
    pub moved_fraction: f64,
    /// … or above this many µs means the electrodes moved.
    pub moved_us: f64,
    /// When the angle counts as frozen ([`FrozenRule::for_electrode_check`]).
    #[serde(skip)]
    pub frozen: FrozenRule,
}

impl Default for CheckConfig {
    fn default() -> Self {
        Self {
            ramp_us_per_s: 20.0,
            ramp_down_us_per_s: 100.0,
            tick_ms: 10,
            baseline_s: 1.0,
            rise_deg: 3.0,
            probe_rise_deg: 15.0,
            probe_above_us: 150.0,
            average_samples: 20,
            cap_us: 600,
            max_angle_deg: 30.0,
            gain_window_us: 40.0,
            weak_threshold_us: 300.0,
            weak_gain_deg_per_100us: 5.0,
            max_silence_ms: 50.0,
            watchdog_ms: 100,
            history: Vec::new(),
            moved_fraction: 0.25,
            moved_us: 40.0,
            frozen: FrozenRule::default(),
        }
    }
}

/// Why the ramp ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RampEnd {
    /// The angle rose by `rise_deg`: motor threshold found.
    Threshold,
    /// The probe above the threshold reached `probe_rise_deg`.
    Probed,
    /// The probe ended `probe_above_us` above threshold without reaching `probe_rise_deg`.
    ProbeLimit,
    /// The pulse width reached the cap (before the threshold: no response).
    Cap,
    /// The angle passed `max_angle_deg`.
    AngleLimit,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ElectrodeCheckResult {
    pub verdict: Verdict,
    /// Motor threshold (µs): pulse width when the rise reached `rise_deg`.
    pub threshold_us: Option<f64>,
    /// Angle change per 100 µs over the final part of the ramp (°).
    pub gain_deg_per_100us: Option<f64>,
    /// Highest pulse width commanded (µs).
    pub peak_pw_us: f64,
    /// Largest averaged rise above the baseline (°).
    pub max_rise_deg: f64,
    /// True when the probe reached `probe_rise_deg`.
    pub reached_probe_rise: bool,
    pub baseline_deg: f64,
    pub ramp_end: RampEnd,
    /// What to do: reposition, check contact …
    pub advice: String,
    /// Comparison with the last check in the history, if any.
    pub history: Option<HistoryComparison>,
    /// RFC 3339 UTC.
    pub timestamp: String,
}

impl ElectrodeCheckResult {
    /// The entry to append to the profile's history.
    pub fn to_entry(&self) -> ElectrodeCheckEntry {
        ElectrodeCheckEntry {
            timestamp: self.timestamp.clone(),
            verdict: self.verdict,
            threshold_us: self.threshold_us.map(|t| (t * 10.0).round() / 10.0),
            gain_deg_per_100us: self.gain_deg_per_100us.map(|g| (g * 100.0).round() / 100.0),
            note: self.history.as_ref().and_then(|h| h.warning.clone()),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistoryComparison {
    pub previous_timestamp: String,
    pub previous_threshold_us: Option<f64>,
    pub change_us: Option<f64>,
    pub change_fraction: Option<f64>,
    /// "electrode moved?" when the threshold changed a lot (or the response appeared or
    /// disappeared).
    pub warning: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ElectrodeCheckError {
    #[error("electrode check: {0}")]
    Device(#[from] DeviceError),
    #[error("electrode check stopped by the operator at {pw_us:.0} µs; output is 0")]
    Stopped { pw_us: f64 },
    #[error("electrode check stopped: angle sensor silent for {silent_ms:.0} ms; output is 0")]
    SensorSilence { silent_ms: f64 },
    #[error("electrode check stopped: {0}; output is 0")]
    Fault(DeviceFault),
    #[error("electrode check stopped: angle sensor: {0}; output is 0")]
    Sensor(SensorFault),
    #[error(
        "electrode check stopped: control loop stalled for {stalled_ms:.0} ms (limit {limit_ms:.0} ms); output is 0"
    )]
    Stalled { stalled_ms: f64, limit_ms: f64 },
    #[error("electrode check: bad configuration: {0}")]
    Config(String),
}

/// Compare a result with the most recent history entry: a threshold change above
/// `moved_fraction` or `moved_us`, a response that appeared or vanished, or a verdict
/// that fell from good to weak means the electrodes probably moved.
pub fn compare_with_history(
    threshold_us: Option<f64>,
    verdict: Verdict,
    history: &[ElectrodeCheckEntry],
    moved_fraction: f64,
    moved_us: f64,
) -> Option<HistoryComparison> {
    let prev = history.last()?;
    let prev_t = prev.threshold_us;
    let mut cmp = HistoryComparison {
        previous_timestamp: prev.timestamp.clone(),
        previous_threshold_us: prev_t,
        change_us: None,
        change_fraction: None,
        warning: None,
    };
    match (prev_t, threshold_us) {
        (Some(p), Some(t)) => {
            let d = t - p;
            let frac = d / p.max(1.0);
            cmp.change_us = Some(d);
            cmp.change_fraction = Some(frac);
            if frac.abs() > moved_fraction || d.abs() > moved_us {
                cmp.warning = Some(format!(
                    "electrode moved? threshold {t:.0} µs vs {p:.0} µs on {} ({:+.0} %)",
                    prev.timestamp,
                    100.0 * frac
                ));
            }
        }
        (Some(p), None) => {
            cmp.warning = Some(format!(
                "electrode moved? no response now, threshold was {p:.0} µs on {}",
                prev.timestamp
            ));
        }
        (None, Some(t)) => {
            cmp.warning = Some(format!(
                "electrode moved? threshold {t:.0} µs now, no response on {}",
                prev.timestamp
            ));
        }
        (None, None) => {}
    }
    if cmp.warning.is_none() && prev.verdict == Verdict::Good && verdict == Verdict::Weak {
        cmp.warning = Some(format!(
            "electrode moved? response is weak now, was good on {}",
            prev.timestamp
        ));
    }
    Some(cmp)
}

struct Ramp<'a> {
    stim: &'a mut dyn Stimulator,
    sensor: &'a mut dyn AngleSensor,
    clock: &'a mut dyn Clock,
    stop_flag: &'a AtomicBool,
    cfg: &'a CheckConfig,
    zero: f64,
    t: Duration,
    last_sample: Duration,
    window: VecDeque<f64>,
    /// Averaged zeroed angle (°), once the window is full.
    avg_deg: Option<f64>,
    /// Latest zeroed angle (°).
    last_deg: Option<f64>,
    watch: SensorWatch,
    /// Lateness at the start (not a stall) and the longest the loop may fall behind.
    backlog: Duration,
    stall_limit: Duration,
}

impl Ramp<'_> {
    /// One tick: command `pw`, wait, read the sensor, run the safety checks.
    fn tick(&mut self, pw: f64) -> Result<(), ElectrodeCheckError> {
        if self.stop_flag.load(Ordering::SeqCst) {
            return Err(ElectrodeCheckError::Stopped { pw_us: pw });
        }
        let pw_cmd = pw.clamp(0.0, self.cfg.cap_us as f64).round() as u16;
        self.stim.set_pulse_width(pw_cmd)?;
        self.t += Duration::from_millis(self.cfg.tick_ms);
        self.clock.wait_until(self.t);
        let late = self.clock.late_by(self.t).saturating_sub(self.backlog);
        if late > self.stall_limit {
            return Err(ElectrodeCheckError::Stalled {
                stalled_ms: late.as_secs_f64() * 1e3,
                limit_ms: self.stall_limit.as_secs_f64() * 1e3,
            });
        }
        if let Some(f) = self.stim.take_fault() {
            return Err(ElectrodeCheckError::Fault(f));
        }
        let batch = self.sensor.drain()?;
        let now = self.clock.now();
        for s in batch {
            match self.watch.sample(&s, now) {
                Ok(SampleCheck::Accepted) => {}
                Ok(SampleCheck::Glitch { .. }) => continue,
                Err(f) => return Err(ElectrodeCheckError::Sensor(f)),
            }
            self.last_sample = now;
            let deg = (s.angle_rad - self.zero).to_degrees();
            self.last_deg = Some(deg);
            self.window.push_back(deg);
            if self.window.len() > self.cfg.average_samples.max(1) {
                self.window.pop_front();
            }
        }
        let silent_ms = (now.saturating_sub(self.last_sample)).as_secs_f64() * 1e3;
        if silent_ms > self.cfg.max_silence_ms {
            return Err(ElectrodeCheckError::SensorSilence { silent_ms });
        }
        if let Some(d) = self.last_deg {
            self.watch
                .tick(d.to_radians(), f64::from(pw_cmd))
                .map_err(ElectrodeCheckError::Sensor)?;
        }
        if self.window.len() >= self.cfg.average_samples.max(1) {
            self.avg_deg = Some(self.window.iter().sum::<f64>() / self.window.len() as f64);
        }
        if self.stop_flag.load(Ordering::SeqCst) {
            return Err(ElectrodeCheckError::Stopped { pw_us: pw });
        }
        Ok(())
    }
}

/// Run the electrode check. The stimulator must be connected; it is armed with
/// `config.cap_us` and left stopped (output 0) on every return path.
pub fn check_electrodes(
    stim: &mut dyn Stimulator,
    sensor: &mut dyn AngleSensor,
    clock: &mut dyn Clock,
    config: &CheckConfig,
    zero_offset_rad: f64,
    stop_flag: &AtomicBool,
) -> Result<ElectrodeCheckResult, ElectrodeCheckError> {
    if !(config.ramp_us_per_s > 0.0 && config.ramp_us_per_s <= 200.0) {
        return Err(ElectrodeCheckError::Config(format!(
            "ramp {} µs/s must be in (0, 200]",
            config.ramp_us_per_s
        )));
    }
    if config.cap_us == 0 || config.cap_us > crate::limits::HARD_MAX_PW_US {
        return Err(ElectrodeCheckError::Config(format!(
            "cap {} µs must be 1…1000",
            config.cap_us
        )));
    }
    if config.tick_ms == 0 || config.tick_ms > 20 {
        return Err(ElectrodeCheckError::Config("tick must be 1…20 ms".into()));
    }
    let stop_handle = stim.stop_handle();
    let result = run_check(stim, sensor, clock, config, zero_offset_rad, stop_flag);
    // Output reads 0 on every path: an error stops at once, success after the ramp down.
    (stop_handle)();
    let _ = stim.stop();
    result
}

fn run_check(
    stim: &mut dyn Stimulator,
    sensor: &mut dyn AngleSensor,
    clock: &mut dyn Clock,
    cfg: &CheckConfig,
    zero: f64,
    stop_flag: &AtomicBool,
) -> Result<ElectrodeCheckResult, ElectrodeCheckError> {
    if stop_flag.load(Ordering::SeqCst) {
        return Err(ElectrodeCheckError::Stopped { pw_us: 0.0 });
    }
    sensor.drain()?;
    stim.arm(ArmSettings {
        max_pw_us: cfg.cap_us,
        watchdog_ms: cfg.watchdog_ms,
    })?;
    let now = clock.now();
    let backlog = clock.late_by(now);
    let stall_limit = Duration::from_millis(u64::from(if stim.has_watchdog() {
        cfg.watchdog_ms
    } else {
        crate::limits::SIM_STALL_LIMIT_MS
    }));
    let mut r = Ramp {
        stim,
        sensor,
        clock,
        stop_flag,
        cfg,
        zero,
        t: now,
        last_sample: now,
        window: VecDeque::new(),
        avg_deg: None,
        last_deg: None,
        watch: SensorWatch::new(cfg.frozen, cfg.tick_ms as f64 / 1000.0),
        backlog,
        stall_limit,
    };
    let dt = cfg.tick_ms as f64 / 1000.0;
    // Baseline at 0 µs.
    let mut base = Vec::new();
    let n_base = (cfg.baseline_s.max(0.2) / dt).round() as usize;
    for _ in 0..n_base {
        r.tick(0.0)?;
        if let Some(d) = r.last_deg {
            base.push(d);
        }
    }
    let baseline = if base.is_empty() {
        0.0
    } else {
        base.iter().sum::<f64>() / base.len() as f64
    };
    // Rising ramp.
    let step = cfg.ramp_us_per_s * dt;
    let cap = cfg.cap_us as f64;
    let mut pw = 0.0f64;
    let mut trace: Vec<(f64, f64)> = Vec::new(); // (pw, averaged rise)
    let mut max_rise = f64::NEG_INFINITY;
    let mut threshold: Option<f64> = None;
    let end = loop {
        pw = (pw + step).min(cap);
        r.tick(pw)?;
        if let Some(a) = r.avg_deg {
            let rise = a - baseline;
            max_rise = max_rise.max(rise);
            trace.push((pw, rise));
            if threshold.is_none() && rise >= cfg.rise_deg {
                threshold = Some(pw);
            }
            if rise >= cfg.probe_rise_deg {
                break RampEnd::Probed;
            }
            if a >= cfg.max_angle_deg {
                break RampEnd::AngleLimit;
            }
        }
        if r.last_deg.is_some_and(|d| d >= cfg.max_angle_deg) {
            break RampEnd::AngleLimit;
        }
        if threshold.is_some_and(|t| pw >= t + cfg.probe_above_us) {
            break RampEnd::ProbeLimit;
        }
        if pw >= cap {
            break RampEnd::Cap;
        }
    };
    let peak = pw;
    // Smooth ramp down, then stop (in check_electrodes).
    let down = cfg.ramp_down_us_per_s.max(step) * dt;
    while pw > 0.0 {
        pw = (pw - down).max(0.0);
        r.tick(pw)?;
    }
    let max_rise = if max_rise.is_finite() { max_rise } else { 0.0 };
    let reached = max_rise >= cfg.probe_rise_deg;
    let gain = fit_gain(&trace, peak - cfg.gain_window_us).map(|g| g * 100.0);
    let verdict = match (threshold, gain) {
        (None, _) => Verdict::NoResponse,
        (Some(t), g)
            if t > cfg.weak_threshold_us
                || (!reached && end != RampEnd::AngleLimit)
                || g.is_some_and(|g| g < cfg.weak_gain_deg_per_100us) =>
        {
            Verdict::Weak
        }
        _ => Verdict::Good,
    };
    let advice = match verdict {
        Verdict::Good => format!(
            "Good placement: motor threshold {:.0} µs, response {:.1}°/100 µs.",
            threshold.unwrap_or(0.0),
            gain.unwrap_or(0.0)
        ),
        Verdict::Weak => format!(
            "Weak response (threshold {:.0} µs, {:.1}°/100 µs, at most {max_rise:.0}° at \
             {peak:.0} µs): move the electrodes toward the muscle belly of the biceps, check \
             skin contact and gel, then repeat.",
            threshold.unwrap_or(0.0),
            gain.unwrap_or(0.0)
        ),
        Verdict::NoResponse => format!(
            "No response up to {cap:.0} µs: check the leads and skin contact (gel, electrodes \
             pressed flat), reposition over the biceps muscle belly, then repeat."
        ),
    };
    let history = compare_with_history(
        threshold,
        verdict,
        &cfg.history,
        cfg.moved_fraction,
        cfg.moved_us,
    );
    Ok(ElectrodeCheckResult {
        verdict,
        threshold_us: threshold,
        gain_deg_per_100us: gain,
        peak_pw_us: peak,
        max_rise_deg: max_rise,
        reached_probe_rise: reached,
        baseline_deg: baseline,
        ramp_end: end,
        advice,
        history,
        timestamp: super::zeroing::rfc3339_utc(SystemTime::now()),
    })
}

/// Least-squares slope (° per µs) of rise over pulse width for points with pw ≥ `from_us`.
fn fit_gain(trace: &[(f64, f64)], from_us: f64) -> Option<f64> {
    let pts: Vec<&(f64, f64)> = trace.iter().filter(|(p, _)| *p >= from_us).collect();
    if pts.len() < 5 {
        return None;
    }
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(t: Option<f64>) -> ElectrodeCheckEntry {
        ElectrodeCheckEntry {
            timestamp: "2026-01-01T00:00:00Z".into(),
            verdict: Verdict::Good,
            threshold_us: t,
            gain_deg_per_100us: None,
            note: None,
        }
    }

    #[test]
    fn history_rules() {
        let h = [entry(Some(160.0))];
        assert!(
            compare_with_history(Some(170.0), Verdict::Good, &h, 0.25, 40.0)
                .unwrap()
                .warning
                .is_none()
        );
        assert!(
            compare_with_history(Some(210.0), Verdict::Good, &h, 0.25, 40.0)
                .unwrap()
                .warning
                .is_some()
        );
        assert!(
            compare_with_history(Some(115.0), Verdict::Good, &h, 0.25, 40.0)
                .unwrap()
                .warning
                .is_some()
        );
        assert!(
            compare_with_history(None, Verdict::NoResponse, &h, 0.25, 40.0)
                .unwrap()
                .warning
                .is_some()
        );
        assert!(compare_with_history(Some(170.0), Verdict::Good, &[], 0.25, 40.0).is_none());
        let w = compare_with_history(Some(165.0), Verdict::Weak, &h, 0.25, 40.0).unwrap();
        assert!(w.warning.unwrap().contains("weak"));
    }

    #[test]
    fn gain_fit() {
        let t: Vec<(f64, f64)> = (0..50).map(|i| (i as f64, 0.1 * i as f64)).collect();
        assert!((fit_gain(&t, 20.0).unwrap() - 0.1).abs() < 1e-12);
    }
}
