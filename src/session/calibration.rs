//! Calibration to the person, before the first ILC trial (docs/METHOD.md, docs/SAFETY.md).
//!
//! One short guarded identification trial, run by the session engine (every stop path
//! and the overshoot guard in force), then a fit of the prior Hammerstein model to it
//! ([`crate::model::calibrate`]). The excitation is closed-loop and slow:
//!
//! 1. **Ramp** from 0 µs, fast below any visible response and slower as the predicted
//!    angle (smoothed angle + lead × its slope) nears the session's desired peak; the
//!    pulse width where the angle first rises 3° is the motor threshold. Where the
//!    predicted angle reaches the peak the ramp holds until the arm settles and then
//!    creeps on; the width where the angle comes within a few degrees of the peak is
//!    the top. An arm too weak for the peak ends the ramp where its angle stops rising.
//! 2. **Descent** to the base in 1.5 s (not a step: a lightly damped arm dropped from a
//!    high peak swings past full extension).
//! 3. **Bumps**: four raised-cosine pulses between a base below the threshold and
//!    fractions of the top, of different lengths, so the fit sees the recruitment curve
//!    and the dynamics across the range the session will use.
//!
//! 4. **Reach probe**, only after a ramp that stalled below the desired peak with width
//!    left (at least 20 µs below the session's maximum): the slow ramp tires the arm
//!    near its top, so it may stall below what the arm reaches. After a rest with no
//!    output (the arm recovers), a brief fast ramp toward the maximum that holds while
//!    the predicted angle is at the peak and ends as soon as the arm holds within the
//!    tolerance of the peak (then it is reachable), or after a short hold at the
//!    maximum. Its highest held angle is what the target check uses; the model is
//!    fitted to the samples before it.
//!
//! Every second of it stimulates and tires the arm before the first trial, so it is
//! kept short (about 20–40 s of stimulation, a few seconds more with a reach probe).
//!
//! Throughout, while the angle is above the desired peak (plus a small allowance) the
//! amplitude shrinks every sample, and the top is lowered to what was sent: the
//! excitation adapts to the arm and never aims past the peak. The engine's guard,
//! [`super::overshoot`], fires above the peak plus its margin and the range of motion
//! stops the trial as in every session.

use super::engine::{Devices, SessionEngine, TrialInput};
pub use super::events::{CalibrationReport, ReachProbe};
use super::events::{SessionEvent, StopCause, TargetCheck};
use crate::model::HammersteinModel;
use crate::model::calibrate::{CalibrationHint, fit_to_trial};
use serde::{Deserialize, Serialize};

/// Settings of the calibration trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Ramp speed below any visible response (µs/s).
    pub fast_ramp_us_per_s: f64,
    /// Ramp speed once the angle moves, and near the peak (µs/s).
    pub mid_ramp_us_per_s: f64,
    pub slow_ramp_us_per_s: f64,
    /// Lead (s) of the angle prediction that ends the ramp (the arm lags the input).
    pub lead_s: f64,
    /// Longest ramp (s): a weak arm that does not reach the peak ends here.
    pub max_ramp_s: f64,
    /// Allowance above the desired peak before the amplitude is cut (°).
    pub allowance_deg: f64,
    /// Rise that defines the motor threshold (°).
    pub threshold_rise_deg: f64,
    /// Bumps after the ramp: (length s, fraction of the range base → top).
    pub bumps: Vec<(f64, f64)>,
    /// The ramp also ends when the smoothed angle has not risen by `stall_rise_deg`
    /// for `stall_s` once the arm moved: a weak arm saturates (or fatigues) below the
    /// peak, and ramping on to the maximum pulse width only tires it.
    pub stall_s: f64,
    pub stall_rise_deg: f64,
    /// The predicted angle reaching the peak only pauses the ramp: it holds the width
    /// until the arm settles (smoothed slope below `settled_deg_per_s`) and then creeps
    /// on, until the smoothed angle is within `reach_deg` of the peak. A steep arm
    /// whose angle was still rising fast when the prediction crossed the peak would
    /// otherwise leave the fit without data near the peak (the first trial then
    /// extrapolates and overshoots).
    pub reach_deg: f64,
    pub settled_deg_per_s: f64,
    /// The reach probe after a ramp that stalled with width left: the rest before it
    /// (s), the time its ramp takes from below the threshold to the maximum (s) and how
    /// long it holds the maximum at most (s).
    pub probe_rest_s: f64,
    pub probe_ramp_s: f64,
    pub probe_hold_s: f64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            fast_ramp_us_per_s: 40.0,
            mid_ramp_us_per_s: 25.0,
            slow_ramp_us_per_s: 10.0,
            lead_s: 0.6,
            max_ramp_s: 40.0,
            allowance_deg: 2.0,
            threshold_rise_deg: 3.0,
            stall_s: 3.0,
            stall_rise_deg: 1.0,
            reach_deg: 3.0,
            settled_deg_per_s: 2.0,
            probe_rest_s: 30.0,
            probe_ramp_s: 1.5,
            probe_hold_s: 2.5,
            // Four bumps (14 s): the top, two levels between and one short one for the
            // fast dynamics. Six (25.5 s) fitted no better and tired the arm more.
            bumps: vec![(3.0, 0.55), (5.0, 1.0), (2.0, 0.4), (4.0, 0.8)],
        }
    }
}

impl CalibrationConfig {
    /// Most samples the trial can take at `ts_s`.
    pub fn max_samples(&self, ts_s: f64) -> usize {
        let gaps = self.bumps.len() as f64 * BUMP_GAP_S + 2.0 * BUMP_GAP_S + DESCENT_S;
        let bumps: f64 = self.bumps.iter().map(|b| b.0).sum();
        let probe = self.probe_rest_s + PROBE_RELAX_S + self.probe_limit_s() + DESCENT_S;
        ((self.max_ramp_s + bumps + gaps + probe) / ts_s).ceil() as usize
    }

    /// Longest the reach probe's ramp and hold may take (s).
    fn probe_limit_s(&self) -> f64 {
        2.0 * self.probe_ramp_s + self.probe_hold_s + 1.0
    }
}

/// Longest wait after the probe's rest for the arm to be at rest (s); the probe is
/// left out when it is not.
const PROBE_RELAX_S: f64 = 10.0;
/// Shortest hold of the maximum before the probe may end because the arm settled (s).
const PROBE_MIN_HOLD_S: f64 = 0.5;

/// Time at the base between bumps (s).
const BUMP_GAP_S: f64 = 0.5;
/// Samples of the moving average of the angle.
const SMOOTH: usize = 10;

/// Time from the top of the ramp down to the base of the bumps (s): stepping down at
/// once drops a lightly damped arm from near the peak into extension (past the range
/// of motion on a high peak).
const DESCENT_S: f64 = 1.5;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Ramp,
    /// From the top down to the base, started at sample `start`.
    Descent {
        start: usize,
    },
    /// Bump `i` started at sample `start`.
    Bump {
        i: usize,
        start: usize,
    },
    /// The rest before the reach probe, from sample `start`.
    ProbeRest {
        start: usize,
    },
    /// The reach probe's fast ramp (and hold), from sample `start`.
    ProbeRamp {
        start: usize,
    },
    /// From the probe's width down to 0.
    ProbeDescent {
        start: usize,
        from_us: f64,
    },
    Done,
}

/// The closed-loop calibration excitation (a [`TrialInput`]).
pub struct Excitation {
    cfg: CalibrationConfig,
    ts: f64,
    peak_rad: f64,
    max_us: f64,
    phase: Phase,
    u: f64,
    history: Vec<f64>,
    /// Motor threshold seen on the ramp (µs).
    pub threshold_us: Option<f64>,
    /// Width where the ramp ended (µs).
    pub top_us: f64,
    base_us: f64,
    scale: f64,
    done_at: Option<usize>,
    /// Highest smoothed angle of the ramp so far and the sample it was reached.
    ramp_best: (f64, usize),
    /// Whether the ramp ended near the desired peak (or above it).
    pub reached_peak: bool,
    /// The ramp stalled below the peak with width left: the reach probe follows the bumps.
    probe_wanted: bool,
    /// Sample where the reach probe's rest began (the fit uses the samples before it).
    pub probe_from: Option<usize>,
    /// Smoothed angles of the probe's latest [`ReachProbe::HOLD_S`].
    probe_window: std::collections::VecDeque<f64>,
    /// Samples the probe has held the maximum.
    probe_at_max: usize,
    /// What the reach probe found, once it ran.
    pub probe: Option<ReachProbe>,
}

impl Excitation {
    pub fn new(cfg: CalibrationConfig, ts_s: f64, peak_rad: f64, max_us: f64) -> Self {
        Self {
            cfg,
            ts: ts_s,
            peak_rad,
            max_us,
            phase: Phase::Ramp,
            u: 0.0,
            history: Vec::new(),
            threshold_us: None,
            top_us: 0.0,
            base_us: 0.0,
            scale: 1.0,
            done_at: None,
            ramp_best: (f64::NEG_INFINITY, 0),
            reached_peak: false,
            probe_wanted: false,
            probe_from: None,
            probe_window: Default::default(),
            probe_at_max: 0,
            probe: None,
        }
    }

    fn smoothed(&self, back: usize) -> Option<f64> {
        let n = self.history.len();
        if n < SMOOTH + back {
            return None;
        }
        let w = &self.history[n - SMOOTH - back..n - back];
        Some(w.iter().sum::<f64>() / SMOOTH as f64)
    }

    /// Sample at which the excitation finished, if it has.
    pub fn finished_at(&self) -> Option<usize> {
        self.done_at
    }

    fn start_bumps(&mut self, k: usize) {
        self.top_us = self.u.max(1.0);
        let thr = self.threshold_us.unwrap_or(0.6 * self.top_us);
        self.base_us = (0.7 * thr).min(0.7 * self.top_us);
        self.phase = Phase::Descent { start: k };
    }
}

impl TrialInput for Excitation {
    fn request(&mut self, k: usize, y: f64) -> f64 {
        self.history.push(y);
        let rise = self.cfg.threshold_rise_deg.to_radians();
        let baseline = self.history.first().copied().unwrap_or(0.0);
        let ys = self.smoothed(0).unwrap_or(y);
        let slope = match (self.smoothed(0), self.smoothed(SMOOTH)) {
            (Some(a), Some(b)) => (a - b) / (SMOOTH as f64 * self.ts),
            _ => 0.0,
        };
        let predicted = ys + self.cfg.lead_s * slope.max(0.0);
        let over = y - (self.peak_rad + self.cfg.allowance_deg.to_radians());
        if over > 0.0 {
            // Adapt: shrink the amplitude while the arm is above the peak.
            self.scale *= 0.97;
        }
        match self.phase {
            Phase::Ramp => {
                if self.threshold_us.is_none() && ys - baseline >= rise {
                    // The smoothed angle lags by half its window plus the arm's lag.
                    let lag_s = 0.5 * SMOOTH as f64 * self.ts + 0.2;
                    let rate = self.cfg.mid_ramp_us_per_s;
                    self.threshold_us = Some((self.u - rate * lag_s).max(1.0));
                }
                let frac = predicted / self.peak_rad.max(1e-3);
                let rate = if self.threshold_us.is_none() && frac < 0.3 {
                    self.cfg.fast_ramp_us_per_s
                } else if frac < 0.7 {
                    self.cfg.mid_ramp_us_per_s
                } else {
                    self.cfg.slow_ramp_us_per_s
                };
                if ys >= self.ramp_best.0 + self.cfg.stall_rise_deg.to_radians() {
                    self.ramp_best = (ys, k);
                }
                let stalled = self.threshold_us.is_some()
                    && (k - self.ramp_best.1) as f64 * self.ts >= self.cfg.stall_s;
                let ramp_over = k as f64 * self.ts >= self.cfg.max_ramp_s || stalled;
                let reached = ys >= self.peak_rad - self.cfg.reach_deg.to_radians();
                let settled = slope < self.cfg.settled_deg_per_s.to_radians();
                if over > 0.0 || self.u >= self.max_us || ramp_over || reached {
                    self.reached_peak = over > 0.0 || reached;
                    self.probe_wanted = !self.reached_peak
                        && self.threshold_us.is_some()
                        && self.u <= self.max_us - TargetCheck::HEADROOM_US;
                    self.start_bumps(k);
                } else if predicted >= self.peak_rad && !settled {
                    // Hold: the arm is still on its way to what this width gives; back
                    // off slowly where it is heading past the allowance.
                    if predicted > self.peak_rad + self.cfg.allowance_deg.to_radians() {
                        self.u = (self.u - self.cfg.mid_ramp_us_per_s * self.ts).max(0.0);
                    }
                } else {
                    self.u = (self.u + rate * self.ts).min(self.max_us);
                }
                if over > 0.0 {
                    self.u *= self.scale;
                }
                self.u
            }
            Phase::Descent { start } => {
                if over > 0.0 {
                    self.top_us = self.top_us.min(self.u);
                }
                let x = ((k - start) as f64 * self.ts / DESCENT_S).min(1.0);
                let shape = 0.5 * (1.0 + (std::f64::consts::PI * x).cos());
                let u = self.base_us + shape * (self.top_us - self.base_us).max(0.0);
                if x >= 1.0 {
                    self.phase = Phase::Bump { i: 0, start: k };
                }
                // Never above what was sent: a cut while over holds.
                self.u = u.min(self.u).min(self.max_us);
                self.u
            }
            Phase::Bump { i, start } => {
                if over > 0.0 {
                    self.top_us = self.top_us.min(self.u);
                }
                let Some(&(len_s, frac)) = self.cfg.bumps.get(i) else {
                    if self.probe_wanted {
                        self.probe_from = Some(k);
                        self.phase = Phase::ProbeRest { start: k };
                    } else {
                        self.phase = Phase::Done;
                        self.done_at = Some(k);
                    }
                    self.u = 0.0;
                    return 0.0;
                };
                let t = (k - start) as f64 * self.ts;
                let u = if t < BUMP_GAP_S {
                    self.base_us
                } else if t < BUMP_GAP_S + len_s {
                    let x = (t - BUMP_GAP_S) / len_s;
                    let shape = 0.5 * (1.0 - (2.0 * std::f64::consts::PI * x).cos());
                    let amp = frac * self.scale * (self.top_us - self.base_us).max(0.0);
                    self.base_us + amp * shape
                } else {
                    self.phase = Phase::Bump { i: i + 1, start: k };
                    self.base_us
                };
                self.u = u.min(self.max_us);
                self.u
            }
            Phase::ProbeRest { start } => {
                self.u = 0.0;
                let waited = (k - start) as f64 * self.ts;
                if waited >= self.cfg.probe_rest_s {
                    // As before every trial: only from rest near the zero (the means of
                    // the latest 0.1 s within 5°, still).
                    let still = slope.abs() < 0.5f64.to_radians();
                    let near = (ys - baseline).abs() < crate::limits::RELAXED_MAX_DEG.to_radians();
                    if still && near {
                        self.phase = Phase::ProbeRamp { start: k };
                        self.u = self.base_us;
                    } else if waited >= self.cfg.probe_rest_s + PROBE_RELAX_S {
                        self.phase = Phase::Done;
                        self.done_at = Some(k);
                    }
                }
                self.u
            }
            Phase::ProbeRamp { start } => {
                let hold = (ReachProbe::HOLD_S / self.ts).round().max(1.0) as usize;
                self.probe_window.push_back(ys);
                while self.probe_window.len() > hold {
                    self.probe_window.pop_front();
                }
                let held = if self.probe_window.len() == hold {
                    self.probe_window
                        .iter()
                        .cloned()
                        .fold(f64::INFINITY, f64::min)
                } else {
                    f64::NEG_INFINITY
                };
                let p = self.probe.get_or_insert(ReachProbe {
                    reached_deg: f64::NEG_INFINITY,
                    top_us: 0.0,
                    reached_target: false,
                    rest_s: self.cfg.probe_rest_s,
                    stimulation_s: 0.0,
                });
                p.top_us = p.top_us.max(self.u);
                p.stimulation_s += self.ts;
                if held.to_degrees() > p.reached_deg {
                    p.reached_deg = held.to_degrees();
                }
                let tolerance = TargetCheck::TOLERANCE_DEG.to_radians();
                let reached = held >= self.peak_rad - tolerance;
                p.reached_target |= reached;
                if self.u >= self.max_us {
                    self.probe_at_max += 1;
                }
                // At the maximum the arm still climbs for a while (its lag, and a slow
                // arm's rise): held until it settles, at most `probe_hold_s`.
                let at_max_s = self.probe_at_max as f64 * self.ts;
                let settled_at_max =
                    at_max_s >= PROBE_MIN_HOLD_S && slope < self.cfg.settled_deg_per_s.to_radians();
                let elapsed = (k - start) as f64 * self.ts;
                if reached
                    || settled_at_max
                    || at_max_s >= self.cfg.probe_hold_s
                    || elapsed >= self.cfg.probe_limit_s()
                {
                    self.phase = Phase::ProbeDescent {
                        start: k,
                        from_us: self.u,
                    };
                } else if predicted >= self.peak_rad {
                    // Hold while the arm is heading for the peak; back off where it is
                    // heading past the allowance (never aims past the peak).
                    if predicted > self.peak_rad + self.cfg.allowance_deg.to_radians() {
                        self.u = (self.u - self.cfg.mid_ramp_us_per_s * self.ts).max(0.0);
                    }
                } else {
                    let rate =
                        (self.max_us - self.base_us).max(0.0) / self.cfg.probe_ramp_s.max(self.ts);
                    self.u = (self.u + rate * self.ts).min(self.max_us);
                }
                if over > 0.0 {
                    // Above the peak and its allowance: lower at once, as on the ramp.
                    self.u *= 0.97;
                }
                self.u
            }
            Phase::ProbeDescent { start, from_us } => {
                let x = ((k - start) as f64 * self.ts / DESCENT_S).min(1.0);
                let shape = 0.5 * (1.0 + (std::f64::consts::PI * x).cos());
                if x >= 1.0 {
                    self.phase = Phase::Done;
                    self.done_at = Some(k);
                }
                self.u = (shape * from_us).min(self.u).max(0.0);
                if let Some(p) = self.probe.as_mut().filter(|_| self.u > 0.0) {
                    p.stimulation_s += self.ts;
                }
                self.u
            }
            Phase::Done => {
                self.done_at.get_or_insert(k);
                0.0
            }
        }
    }

    fn finished(&self) -> bool {
        self.phase == Phase::Done
    }

    fn recruitment_hint(&self) -> Option<super::overshoot::Recruitment> {
        let thr = self.threshold_us?;
        let top = if self.top_us > 0.0 {
            self.top_us
        } else {
            self.u
        };
        super::overshoot::Recruitment::from_calibration(thr, top)
    }
}

/// Run the calibration trial on `devices`, fit `prior` to it and rest as between
/// trials (the session's `rest_s`). `desired_peak_rad` is the session's desired peak.
/// The stimulator must be connected; the trial is iteration 0 of the engine's events
/// (its samples go to `calibration.csv`).
pub fn calibrate(
    engine: &mut SessionEngine<'_>,
    devices: &mut Devices,
    prior: &HammersteinModel,
    desired_peak_rad: f64,
    cfg: &CalibrationConfig,
) -> Result<(HammersteinModel, CalibrationReport), StopCause> {
    let sc = engine.config().clone();
    let n = cfg.max_samples(sc.ts_s);
    let ceiling = vec![desired_peak_rad; n];
    let mut ex = Excitation::new(cfg.clone(), sc.ts_s, desired_peak_rad, sc.limiter.max_pw_us);
    let before = engine.guard_episodes();
    let rec = engine.guarded_trial(0, devices, &ceiling, &mut ex)?;
    engine.calibrated_motor_threshold(ex.threshold_us);
    let guard_episodes = engine.guard_episodes() - before;
    // The model is fitted to the ramp and the bumps (the reach probe only measures reach).
    let fitted = ex.probe_from.unwrap_or(rec.applied_us.len());
    let (model, fit) = fit_to_trial(
        prior,
        &rec.applied_us[..fitted.min(rec.applied_us.len())],
        &rec.measured_rad[..fitted.min(rec.measured_rad.len())],
        CalibrationHint {
            threshold_us: ex.threshold_us,
            ts_s: sc.ts_s,
            asked_peak_deg: Some(desired_peak_rad.to_degrees()),
        },
    );
    // From now on the guard cuts and limits the rise in this person's coordinates.
    engine.set_recruitment(super::overshoot::Recruitment::from_calibration(
        fit.threshold_us,
        fit.top_us,
    ));
    let report = CalibrationReport {
        fit,
        desired_peak_deg: desired_peak_rad.to_degrees(),
        margin_deg: sc.overshoot_margin_deg,
        guard_episodes,
        reached_peak: ex.reached_peak,
        max_pw_us: sc.limiter.max_pw_us,
        reach_probe: ex.probe,
    };
    engine.sink().emit(SessionEvent::Calibrated {
        t_s: devices.clock.now().as_secs_f64(),
        report: report.clone(),
    });
    engine.guarded_rest(0, devices)?;
    Ok((model, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Run the excitation on a toy arm: a first-order lag (τ 0.2 s) behind a static
    /// curve that rises from 100 µs and saturates at `sat_rad` from 300 µs on.
    fn run_toy(sat_rad: f64) -> (Excitation, Vec<f64>) {
        let (ex, us, _) = run_toy_lagging(sat_rad, 0.2, 1.0);
        (ex, us)
    }

    /// [`run_toy`] with the lag `tau_s` and the static curve raised to `power` (steep
    /// near the top); also returns the angles.
    fn run_toy_lagging(sat_rad: f64, tau_s: f64, power: f64) -> (Excitation, Vec<f64>, Vec<f64>) {
        let ts = 0.01;
        let cfg = CalibrationConfig::default();
        let n = cfg.max_samples(ts);
        let mut ex = Excitation::new(cfg, ts, 50f64.to_radians(), 800.0);
        let (mut y, mut us, mut ys) = (0.0, vec![], vec![]);
        for k in 0..n {
            let u = ex.request(k, y);
            us.push(u);
            let target = sat_rad * ((u - 100.0) / 200.0).clamp(0.0, 1.0).powf(power);
            y += (target - y) * ts / tau_s;
            ys.push(y);
            if ex.finished() {
                break;
            }
        }
        (ex, us, ys)
    }

    /// Run the whole excitation on a toy arm that tires: a first-order lag (τ 0.2 s)
    /// behind `sat_deg` × fitness × a recruitment rising linearly from 100 to 500 µs,
    /// the fitness falling while stimulated (time constant 10 s, to 0.3) and recovering
    /// at rest (20 s). The maximum is 800 µs, the peak 50°. Returns the excitation, the
    /// angles and the widths.
    fn run_tiring(sat_deg: f64) -> (Excitation, Vec<f64>, Vec<f64>) {
        let ts = 0.01;
        let cfg = CalibrationConfig::default();
        let n = cfg.max_samples(ts);
        let mut ex = Excitation::new(cfg, ts, 50f64.to_radians(), 800.0);
        let (mut y, mut phi, mut ys, mut us) = (0.0, 1.0f64, vec![], vec![]);
        for k in 0..n {
            let u = ex.request(k, y);
            us.push(u);
            let x = ((u - 100.0) / 400.0).clamp(0.0, 1.0);
            y += (sat_deg.to_radians() * phi * x - y) * ts / 0.2;
            phi += ((0.3 - phi) * x / 10.0 + (1.0 - phi) * (1.0 - x) / 20.0) * ts;
            ys.push(y);
            if ex.finished() {
                break;
            }
        }
        (ex, ys, us)
    }

    fn target_of(ex: &Excitation, ys: &[f64], us: &[f64]) -> TargetCheck {
        let n = ex.probe_from.unwrap_or(ys.len());
        let peak = ys[..n]
            .iter()
            .cloned()
            .fold(f64::MIN, f64::max)
            .to_degrees();
        let fit = crate::model::calibrate::CalibrationFit {
            prior_e_mse_rad2: 0.0,
            warped_e_mse_rad2: 0.0,
            e_mse_rad2: 0.0,
            warp_a: 1.0,
            warp_b_us: 0.0,
            dynamics_refit: false,
            samples: n,
            stimulation_s: 0.0,
            threshold_us: ex.threshold_us.unwrap_or(0.0),
            top_us: us[..n].iter().cloned().fold(0.0, f64::max),
            peak_angle_deg: peak,
            asked_peak_deg: Some(50.0),
            reach_limit: None,
            fit_ms: 0.0,
        };
        let report = CalibrationReport {
            fit,
            desired_peak_deg: 50.0,
            margin_deg: 10.0,
            guard_episodes: 0,
            reached_peak: ex.reached_peak,
            max_pw_us: 800.0,
            reach_probe: ex.probe,
        };
        TargetCheck::of(&report, super::super::events::UnreachableAction::Stop)
    }

    #[test]
    fn an_arm_that_tires_on_the_slow_ramp_reaches_the_peak_in_the_reach_probe() {
        // Fresh, this arm reaches 80° at the maximum; the slow ramp tires it near its
        // top until the angle stops rising near 38° at about 370 µs, far below the
        // maximum. After a rest, the short fast probe holds it within 3° of the peak:
        // the target is reachable, and the probe never aims past the peak.
        let (ex, ys, us) = run_tiring(80.0);
        assert!(ex.finished());
        assert!(!ex.reached_peak, "the slow ramp stalls below the peak");
        let from = ex.probe_from.expect("the reach probe ran");
        let ramp_top = us[..from].iter().cloned().fold(0.0, f64::max);
        assert!(ramp_top < 500.0, "ramp top {ramp_top} µs");
        let p = ex.probe.expect("the reach probe ran");
        assert!(p.reached_target && p.reached_deg >= 47.0, "{p:?}");
        // Rested first: nothing sent for the probe's rest.
        let rest = (CalibrationConfig::default().probe_rest_s / 0.01) as usize;
        assert!(us[from..from + rest].iter().all(|&u| u == 0.0));
        let probe_peak = ys[from..]
            .iter()
            .cloned()
            .fold(f64::MIN, f64::max)
            .to_degrees();
        assert!(probe_peak <= 53.0, "the probe went to {probe_peak:.1}°");
        let probe_stim = us[from..].iter().filter(|&&u| u > 0.0).count() as f64 * 0.01;
        assert!(
            probe_stim < 6.0,
            "{probe_stim} s of stimulation in the probe"
        );
        let t = target_of(&ex, &ys, &us);
        assert!(t.reachable, "{t:?}");
        assert_eq!(t.source, super::super::events::ReachSource::ReachProbe);
        assert!(
            t.message().contains("in the reach probe"),
            "{}",
            t.message()
        );
    }

    #[test]
    fn a_weak_arm_stays_out_of_reach_after_the_reach_probe() {
        // Fresh, at the maximum, this arm reaches 40°: the probe runs to the maximum,
        // holds it briefly and the 50° target stays out of reach.
        let (ex, ys, us) = run_tiring(40.0);
        let p = ex.probe.expect("the reach probe ran");
        assert!(!p.reached_target && p.reached_deg < 40.0, "{p:?}");
        assert!(p.top_us >= 799.0, "{p:?}");
        let t = target_of(&ex, &ys, &us);
        assert!(!t.reachable, "{t:?}");
        assert!(t.reachable_deg < 40.0, "{t:?}");
    }

    #[test]
    fn no_reach_probe_after_a_ramp_that_reached_the_peak() {
        let (ex, _) = run_toy(80f64.to_radians());
        assert!(ex.reached_peak);
        assert!(ex.probe_from.is_none() && ex.probe.is_none());
    }

    #[test]
    fn a_slow_arm_steep_near_the_peak_is_calibrated_up_to_it_without_passing_it() {
        // Lags 1 s behind a curve that steepens towards the top (120° at 300 µs, x⁴):
        // when the predicted angle crosses the 50° peak the arm is still 8° below it.
        // The ramp holds until the arm settles and creeps on, so the fit has data near
        // the peak (the first trial does not extrapolate), within the allowance.
        let (ex, _, ys) = run_toy_lagging(120f64.to_radians(), 1.0, 4.0);
        assert!(ex.finished());
        let highest = ys.iter().cloned().fold(f64::MIN, f64::max).to_degrees();
        assert!(
            highest >= 46.5,
            "highest angle {highest:.1}° for a 50° peak"
        );
        assert!(
            highest <= 52.0,
            "highest angle {highest:.1}° for a 50° peak"
        );
    }

    #[test]
    fn a_weak_arm_ends_the_ramp_where_it_stops_rising() {
        // Saturates at 30°, well below the 50° peak: the ramp must not go on to the
        // 800 µs maximum (it only tires the arm), but end soon after 300 µs.
        let (ex, us) = run_toy(30f64.to_radians());
        assert!(ex.finished());
        assert!(ex.threshold_us.is_some());
        assert!(
            ex.top_us > 300.0 && ex.top_us < 420.0,
            "top {} µs",
            ex.top_us
        );
        let stim_s = us.iter().filter(|&&u| u > 0.0).count() as f64 * 0.01;
        assert!(stim_s < 35.0, "{stim_s} s of stimulation");
    }

    #[test]
    fn an_arm_that_reaches_the_peak_ends_the_ramp_there() {
        // Saturates at 80°: the ramp ends where the predicted angle reaches 50°
        // (≈ 225 µs on the static curve), not at a stall.
        let (ex, us) = run_toy(80f64.to_radians());
        assert!(
            ex.top_us > 190.0 && ex.top_us < 240.0,
            "top {} µs",
            ex.top_us
        );
        let top = us.iter().cloned().fold(0.0, f64::max);
        assert!(top <= ex.top_us + 1e-9, "{top} µs sent above the top");
    }
}
