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
//! Safety: the ramp is a [`TrialInput`] of the session engine, so it has every stop
//! path of a trial (docs/SAFETY.md): the emergency stop, a stalled loop, sensor silence,
//! device faults, the sensor checks (finite samples, a clock that advances, no
//! impossible jumps, the frozen-angle rules), the range of motion and the overshoot
//! guard, and its widths pass the engine's [`super::output_chain::OutputChain`].

use super::engine::{Devices, SessionEngine, TrialInput};
use super::events::StopCause;
use crate::profile::{ElectrodeCheckEntry, Verdict};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::time::SystemTime;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckConfig {
    /// Rising ramp (µs per second).
    pub ramp_us_per_s: f64,
    /// Ramp down at the end (µs per second).
    pub ramp_down_us_per_s: f64,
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
    /// Ramp cap (µs); the engine's ceiling caps it too.
    pub cap_us: u16,
    /// Stop the ramp if the zeroed angle exceeds this (°).
    pub max_angle_deg: f64,
    /// The response gain is fitted over the last this-many µs of the ramp.
    pub gain_window_us: f64,
    /// A threshold above this is "weak" (µs).
    pub weak_threshold_us: f64,
    /// A response gain below this is "weak" (° per 100 µs).
    pub weak_gain_deg_per_100us: f64,
    /// Earlier checks (the profile's history, oldest first) to compare against.
    pub history: Vec<ElectrodeCheckEntry>,
    /// A threshold change above this fraction … (0.25 = 25 %)
    pub moved_fraction: f64,
    /// … or above this many µs means the electrodes moved.
    pub moved_us: f64,
}

impl Default for CheckConfig {
    fn default() -> Self {
        Self {
            ramp_us_per_s: 20.0,
            ramp_down_us_per_s: 100.0,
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
            history: Vec::new(),
            moved_fraction: 0.25,
            moved_us: 40.0,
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
    /// A stop path of the engine ended the check; the output is 0.
    #[error("electrode check stopped: {0}; output is 0")]
    Stopped(StopCause),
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

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// At 0 µs, until this many readings of the relaxed arm were taken.
    Baseline,
    Rise,
    /// The smooth ramp down after the rise ended.
    Down,
    Done,
}

/// The threshold ramp as the engine's trial input: every width it asks for is answered
/// by the next zeroed angle.
struct ThresholdRamp<'a> {
    cfg: &'a CheckConfig,
    /// Rise and fall per sample (µs) and the cap.
    step_us: f64,
    down_us: f64,
    cap_us: f64,
    baseline_samples: usize,
    phase: Phase,
    pw_us: f64,
    base: Vec<f64>,
    baseline_deg: f64,
    window: VecDeque<f64>,
    /// Latest zeroed angle (°).
    last_deg: f64,
    /// (width, averaged rise) over the rise.
    trace: Vec<(f64, f64)>,
    max_rise_deg: f64,
    threshold_us: Option<f64>,
    end: Option<RampEnd>,
    peak_us: f64,
}

impl<'a> ThresholdRamp<'a> {
    fn new(cfg: &'a CheckConfig, cap_us: f64, ts_s: f64) -> Self {
        let step_us = cfg.ramp_us_per_s * ts_s;
        Self {
            cfg,
            step_us,
            down_us: cfg.ramp_down_us_per_s.max(cfg.ramp_us_per_s) * ts_s,
            cap_us,
            baseline_samples: (cfg.baseline_s.max(0.2) / ts_s).round() as usize,
            phase: Phase::Baseline,
            pw_us: 0.0,
            base: Vec::new(),
            baseline_deg: 0.0,
            window: VecDeque::new(),
            last_deg: 0.0,
            trace: Vec::new(),
            max_rise_deg: f64::NEG_INFINITY,
            threshold_us: None,
            end: None,
            peak_us: 0.0,
        }
    }

    /// Most samples the ramp can take: baseline, rise to the cap, fall from it.
    fn max_samples(&self) -> usize {
        let rise = (self.cap_us / self.step_us).ceil() as usize;
        let fall = (self.cap_us / self.down_us).ceil() as usize;
        self.baseline_samples + rise + fall + 2
    }

    /// The averaged angle (°), once the window is full.
    fn averaged_deg(&self) -> Option<f64> {
        (self.window.len() >= self.cfg.average_samples.max(1))
            .then(|| self.window.iter().sum::<f64>() / self.window.len() as f64)
    }

    /// How the rise ends at the width just answered, if it does.
    fn judge(&mut self) -> Option<RampEnd> {
        let cfg = self.cfg;
        let pw = self.pw_us;
        if let Some(a) = self.averaged_deg() {
            let rise = a - self.baseline_deg;
            self.max_rise_deg = self.max_rise_deg.max(rise);
            self.trace.push((pw, rise));
            if self.threshold_us.is_none() && rise >= cfg.rise_deg {
                self.threshold_us = Some(pw);
            }
            if rise >= cfg.probe_rise_deg {
                return Some(RampEnd::Probed);
            }
            if a >= cfg.max_angle_deg {
                return Some(RampEnd::AngleLimit);
            }
        }
        if self.last_deg >= cfg.max_angle_deg {
            return Some(RampEnd::AngleLimit);
        }
        if self
            .threshold_us
            .is_some_and(|t| pw >= t + cfg.probe_above_us)
        {
            return Some(RampEnd::ProbeLimit);
        }
        (pw >= self.cap_us).then_some(RampEnd::Cap)
    }

    fn ramp_down(&mut self) -> f64 {
        self.pw_us = (self.pw_us - self.down_us).max(0.0);
        if self.pw_us == 0.0 {
            self.phase = Phase::Done;
        }
        self.pw_us
    }
}

impl TrialInput for ThresholdRamp<'_> {
    fn request(&mut self, k: usize, last_angle_rad: f64) -> f64 {
        if k > 0 {
            // The arm's answer to the width asked for at k − 1.
            self.last_deg = last_angle_rad.to_degrees();
            self.window.push_back(self.last_deg);
            if self.window.len() > self.cfg.average_samples.max(1) {
                self.window.pop_front();
            }
        }
        match self.phase {
            Phase::Baseline => {
                if k > 0 {
                    self.base.push(self.last_deg);
                }
                if self.base.len() < self.baseline_samples {
                    return 0.0;
                }
                self.baseline_deg = self.base.iter().sum::<f64>() / self.base.len() as f64;
                self.phase = Phase::Rise;
                self.pw_us = self.step_us.min(self.cap_us);
                self.pw_us
            }
            Phase::Rise => match self.judge() {
                Some(end) => {
                    self.end = Some(end);
                    self.peak_us = self.pw_us;
                    self.phase = Phase::Down;
                    self.ramp_down()
                }
                None => {
                    self.pw_us = (self.pw_us + self.step_us).min(self.cap_us);
                    self.pw_us
                }
            },
            Phase::Down => self.ramp_down(),
            Phase::Done => 0.0,
        }
    }

    fn finished(&self) -> bool {
        self.phase == Phase::Done
    }
}

/// Run the electrode check as a trial of `engine` (its configuration: the ceiling, the
/// range of motion, the zero, the frozen-angle rule for the check) on `devices`, whose
/// stimulator is connected. Stimulation is stopped however it ends.
pub fn check_electrodes(
    engine: &mut SessionEngine<'_>,
    devices: &mut Devices,
    config: &CheckConfig,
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
    let sc = engine.config();
    let cap = f64::from(config.cap_us).min(sc.limiter.max_pw_us);
    let mut ramp = ThresholdRamp::new(config, cap, sc.ts_s);
    // The guard's reference: the check never aims past its angle limit.
    let ceiling = vec![config.max_angle_deg.to_radians(); ramp.max_samples()];
    engine
        .guarded_trial(0, devices, &ceiling, &mut ramp)
        .map_err(ElectrodeCheckError::Stopped)?;
    Ok(verdict_of(&ramp))
}

/// The verdict, advice and history comparison of a finished ramp.
fn verdict_of(r: &ThresholdRamp<'_>) -> ElectrodeCheckResult {
    let cfg = r.cfg;
    let (threshold, peak, cap) = (r.threshold_us, r.peak_us, r.cap_us);
    let end = r.end.unwrap_or(RampEnd::Cap);
    let max_rise = if r.max_rise_deg.is_finite() {
        r.max_rise_deg
    } else {
        0.0
    };
    let reached = max_rise >= cfg.probe_rise_deg;
    let gain = fit_gain(&r.trace, peak - cfg.gain_window_us).map(|g| g * 100.0);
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
    ElectrodeCheckResult {
        verdict,
        threshold_us: threshold,
        gain_deg_per_100us: gain,
        peak_pw_us: peak,
        max_rise_deg: max_rise,
        reached_probe_rise: reached,
        baseline_deg: r.baseline_deg,
        ramp_end: end,
        advice,
        history,
        timestamp: super::zeroing::rfc3339_utc(SystemTime::now()),
    }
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
