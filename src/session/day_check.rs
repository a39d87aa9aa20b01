//! The new-day check (docs/METHOD.md, "A new day"): electrodes are placed anew each day,
//! so the motor threshold and the response gain of yesterday's calibrated model may no
//! longer hold. Before the first trial of a session that starts from a saved calibrated
//! model, a short guarded ramp — a [`TrialInput`] of the session engine, so every stop
//! path, the range of motion and the overshoot guard are in force — stays below the
//! calibrated reach. The arm's response is compared with what the model predicts for the
//! same widths, and the session decides:
//!
//! * **reuse** — threshold and gain as predicted: the model is used as it is;
//! * **adapt** — a moderate shift: the person's recruitment warp is moved (an affine
//!   map of the pulse width, fitted to the check) and the session starts from that;
//! * **recalibrate** — a large shift, no response, or a shift the warp cannot explain:
//!   the full calibration runs again.
//!
//! The ramp shows the person no target, so it measures the arm's passive response. It is
//! compared with the model's passive reference ([`HammersteinModel::passive_model`]: the
//! networks as the calibration fitted them, or as the last check shifted them), not with
//! the networks the trials' online updates adapted while the person, seeing the target,
//! helped. A model calibrated or checked earlier the same calendar day (the electrodes
//! were not moved) is reused without a check ([`DayDecision::SameDay`]) unless the
//! session asks for one ([`DayCheckWhen::Always`]).

use super::engine::{Devices, SessionEngine, TrialInput};
use super::events::{SessionEvent, StopCause};
use crate::model::calibrate::{THRESHOLD_RISE_RAD, static_threshold_us};
use crate::model::{HammersteinModel, ReferenceSource};
use serde::{Deserialize, Serialize};

/// Settings of the check and of its decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DayCheckConfig {
    /// Time to bring the width from 0 to `start_fraction` of the predicted threshold (s).
    pub lead_in_s: f64,
    pub start_fraction: f64,
    /// Ramp speed above that (µs/s).
    pub ramp_us_per_s: f64,
    /// The ramp ends when the smoothed rise reaches this fraction of the desired peak …
    pub reach_fraction: f64,
    /// … or after this long (s), or at the calibrated top.
    pub max_ramp_s: f64,
    /// Rise that defines the threshold (°), as on the calibration ramp.
    pub rise_deg: f64,
    /// Reuse while threshold and gain are within these fractions of the prediction.
    pub reuse_threshold: f64,
    pub reuse_gain: f64,
    /// Calibrate again beyond these fractions …
    pub adapt_threshold: f64,
    pub adapt_gain: f64,
    /// … or when the adapted model still misses the check by more than this (° RMSE).
    pub adapt_rmse_deg: f64,
}

impl Default for DayCheckConfig {
    fn default() -> Self {
        Self {
            lead_in_s: 1.0,
            start_fraction: 0.5,
            ramp_us_per_s: 30.0,
            reach_fraction: 0.5,
            max_ramp_s: 12.0,
            rise_deg: 3.0,
            reuse_threshold: 0.04,
            reuse_gain: 0.10,
            adapt_threshold: 0.12,
            adapt_gain: 0.25,
            adapt_rmse_deg: 2.5,
        }
    }
}

/// When a session runs the check (on a model calibrated in an earlier session).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum DayCheckWhen {
    /// Unless the model was calibrated or checked earlier on the same calendar day.
    #[default]
    NewDay,
    /// Every time (the electrodes were moved since).
    Always,
    Never,
}

impl std::str::FromStr for DayCheckWhen {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "new_day" | "new-day" => Ok(DayCheckWhen::NewDay),
            "always" => Ok(DayCheckWhen::Always),
            "never" => Ok(DayCheckWhen::Never),
            _ => Err(format!(
                "day_check '{s}': expected new_day, always or never"
            )),
        }
    }
}

/// What the session does with the saved model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DayDecision {
    Reuse,
    Adapt,
    Recalibrate,
    /// Not checked: calibrated or checked earlier today, the electrodes not moved.
    SameDay,
}

impl std::fmt::Display for DayDecision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            DayDecision::Reuse => "reuse",
            DayDecision::Adapt => "adapt",
            DayDecision::Recalibrate => "recalibrate",
            DayDecision::SameDay => "same day",
        })
    }
}

/// The check's numbers and decision (event `day_checked`, `summary.json` `day_check`,
/// the history).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DayCheck {
    pub decision: DayDecision,
    /// Width where the angle rose `rise_deg` on the ramp, measured and as the saved
    /// model predicts for the same widths (µs).
    pub measured_threshold_us: Option<f64>,
    pub predicted_threshold_us: Option<f64>,
    /// Angle per 100 µs above the threshold on the ramp, measured and predicted (°).
    pub measured_gain_deg_per_100us: Option<f64>,
    pub predicted_gain_deg_per_100us: Option<f64>,
    /// Measured / predicted − 1 (fractions).
    pub threshold_shift: Option<f64>,
    pub gain_shift: Option<f64>,
    /// The shift of the recruitment warp fitted to the check: the arm's width
    /// u = a·u_model + b (applied when the decision is `adapt`).
    pub warp_a: f64,
    pub warp_b_us: f64,
    /// The saved model's prediction error on the check, and the shifted model's (°).
    pub rmse_deg: f64,
    pub adapted_rmse_deg: f64,
    /// Widest pulse, highest angle (°), stimulation time (s) and samples of the check.
    pub top_us: f64,
    pub peak_angle_deg: f64,
    pub stimulation_s: f64,
    pub samples: usize,
    /// Why, in words.
    pub reason: String,
    /// The passive reference the check compared with: what set it and when (RFC 3339).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_source: Option<ReferenceSource>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_at: Option<String>,
}

impl DayCheck {
    /// No check: the model's reference was set earlier today (`at`, RFC 3339, shown
    /// as the local `clock` time), so the electrodes were not moved.
    pub fn same_day(source: ReferenceSource, at: &str, clock: &str) -> Self {
        let what = match source {
            ReferenceSource::Calibrated => "calibrated",
            ReferenceSource::Checked | ReferenceSource::Adapted => "checked",
        };
        DayCheck {
            decision: DayDecision::SameDay,
            measured_threshold_us: None,
            predicted_threshold_us: None,
            measured_gain_deg_per_100us: None,
            predicted_gain_deg_per_100us: None,
            threshold_shift: None,
            gain_shift: None,
            warp_a: 1.0,
            warp_b_us: 0.0,
            rmse_deg: 0.0,
            adapted_rmse_deg: 0.0,
            top_us: 0.0,
            peak_angle_deg: 0.0,
            stimulation_s: 0.0,
            samples: 0,
            reason: format!("model {what} today at {clock} — electrodes not moved; reused"),
            reference_source: Some(source),
            reference_at: Some(at.to_string()),
        }
    }

    /// One line for the operator, with the numbers.
    pub fn message(&self) -> String {
        if self.decision == DayDecision::SameDay {
            return format!("new-day check skipped: {}", self.reason);
        }
        let us = |v: Option<f64>| v.map_or("–".into(), |v| format!("{v:.0}"));
        let g = |v: Option<f64>| v.map_or("–".into(), |v| format!("{v:.1}"));
        let pc = |v: Option<f64>| v.map_or(String::new(), |v| format!(" {:+.0} %", 100.0 * v));
        format!(
            "new-day check: threshold {} µs (model {}{}), gain {} °/100 µs (model {}{}): {} — {}",
            us(self.measured_threshold_us),
            us(self.predicted_threshold_us),
            pc(self.threshold_shift),
            g(self.measured_gain_deg_per_100us),
            g(self.predicted_gain_deg_per_100us),
            pc(self.gain_shift),
            self.decision,
            self.reason
        )
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    LeadIn,
    Ramp { start: usize },
    Descent { start: usize, from: f64 },
    Done,
}

/// Samples of the moving average of the angle.
const SMOOTH: usize = 10;
/// From the end of the ramp down to 0 (s), a half cosine.
const DESCENT_S: f64 = 1.5;

/// The check's slow ramp (a [`TrialInput`]).
pub struct DayRamp {
    cfg: DayCheckConfig,
    ts: f64,
    peak_rad: f64,
    start_us: f64,
    cap_us: f64,
    phase: Phase,
    u: f64,
    history: Vec<f64>,
    /// Sample where the ramp ended (the descent began).
    pub ramp_end: Option<usize>,
}

impl DayRamp {
    /// A ramp for a model whose predicted threshold is `threshold_us`, capped at the
    /// calibrated top `cap_us`, aimed at `reach_fraction` of `peak_rad`.
    pub fn new(
        cfg: DayCheckConfig,
        ts_s: f64,
        peak_rad: f64,
        threshold_us: f64,
        cap_us: f64,
    ) -> Self {
        let start_us = (cfg.start_fraction * threshold_us).clamp(0.0, cap_us);
        Self {
            cfg,
            ts: ts_s,
            peak_rad,
            start_us,
            cap_us,
            phase: Phase::LeadIn,
            u: 0.0,
            history: Vec::new(),
            ramp_end: None,
        }
    }

    /// Most samples the check can take at `ts_s`.
    pub fn max_samples(cfg: &DayCheckConfig, ts_s: f64) -> usize {
        ((cfg.lead_in_s + cfg.max_ramp_s + DESCENT_S + 1.0) / ts_s).ceil() as usize
    }

    fn smoothed(&self) -> f64 {
        let n = self.history.len();
        let w = &self.history[n.saturating_sub(SMOOTH)..];
        w.iter().sum::<f64>() / w.len().max(1) as f64
    }
}

impl TrialInput for DayRamp {
    fn request(&mut self, k: usize, y: f64) -> f64 {
        self.history.push(y);
        let baseline = self.history.first().copied().unwrap_or(0.0);
        let rise = self.smoothed() - baseline;
        let over = y > self.peak_rad;
        match self.phase {
            Phase::LeadIn => {
                let x = (k as f64 * self.ts / self.cfg.lead_in_s.max(self.ts)).min(1.0);
                self.u = x * self.start_us;
                if x >= 1.0 {
                    self.phase = Phase::Ramp { start: k };
                }
            }
            Phase::Ramp { start } => {
                let ramp_over = (k - start) as f64 * self.ts >= self.cfg.max_ramp_s;
                if over
                    || rise >= self.cfg.reach_fraction * self.peak_rad
                    || self.u >= self.cap_us
                    || ramp_over
                {
                    self.ramp_end = Some(k);
                    self.phase = Phase::Descent {
                        start: k,
                        from: self.u,
                    };
                } else {
                    self.u = (self.u + self.cfg.ramp_us_per_s * self.ts).min(self.cap_us);
                }
            }
            Phase::Descent { start, from } => {
                let x = ((k - start) as f64 * self.ts / DESCENT_S).min(1.0);
                self.u = from * 0.5 * (1.0 + (std::f64::consts::PI * x).cos());
                if x >= 1.0 {
                    self.phase = Phase::Done;
                    self.u = 0.0;
                }
            }
            Phase::Done => self.u = 0.0,
        }
        self.u
    }

    fn finished(&self) -> bool {
        self.phase == Phase::Done
    }
}

/// The smoothed rise of a ramp response above its first samples (rad).
fn smoothed_rise(y: &[f64]) -> Vec<f64> {
    let n = y.len();
    let baseline = y[..SMOOTH.min(n)].iter().sum::<f64>() / SMOOTH.min(n).max(1) as f64;
    (0..n)
        .map(|k| {
            let w = &y[(k + 1).saturating_sub(SMOOTH)..=k];
            w.iter().sum::<f64>() / w.len() as f64 - baseline
        })
        .collect()
}

/// Width (µs) where the smoothed rise `s` first reaches `level` (rad) on the ramp `u`;
/// the moving average lags by half its window.
fn width_at(u: &[f64], s: &[f64], level: f64) -> Option<f64> {
    (SMOOTH..s.len().min(u.len()))
        .find(|&k| s[k] >= level)
        .map(|k| u[k.saturating_sub(SMOOTH / 2)])
}

/// Threshold (µs) and gain (° per 100 µs) of a ramp response: the width where the
/// smoothed rise first reaches `rise_rad`, and the rise from there to `band_top_rad`
/// over the widths it took. Measured and predicted responses are compared over the
/// same band of angles, so a curve shifted or stretched in width shows as such.
pub fn ramp_response(
    u: &[f64],
    y: &[f64],
    rise_rad: f64,
    band_top_rad: f64,
) -> (Option<f64>, Option<f64>) {
    let n = u.len().min(y.len());
    if n < 2 * SMOOTH {
        return (None, None);
    }
    let s = smoothed_rise(&y[..n]);
    let thr = width_at(u, &s, rise_rad);
    let gain = match (thr, width_at(u, &s, band_top_rad)) {
        (Some(a), Some(b)) if band_top_rad > rise_rad && b - a > 1.0 => {
            Some(100.0 * (band_top_rad - rise_rad).to_degrees() / (b - a))
        }
        _ => None,
    };
    (thr, gain)
}

/// Highest smoothed rise of a ramp response (rad).
fn max_rise(y: &[f64]) -> f64 {
    if y.is_empty() {
        return 0.0;
    }
    smoothed_rise(y).into_iter().fold(0.0, f64::max)
}

fn rmse_deg(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len()).max(1);
    (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / n as f64)
        .sqrt()
        .to_degrees()
}

/// The shifted model: the arm's width u = a·u_model + b, with its calibration record
/// (threshold, top, warp from the prior) moved the same way.
pub fn shifted(model: &HammersteinModel, a: f64, b: f64) -> HammersteinModel {
    let mut m = model.warped_input(a, b);
    if let Some(f) = m.calibration.as_mut() {
        f.threshold_us = a * f.threshold_us + b;
        f.top_us = a * f.top_us + b;
        f.warp_b_us += f.warp_a * b;
        f.warp_a *= a;
    }
    m
}

/// The recruitment warp u = a·u_model + b that best predicts `y` from `u` (by RMSE,
/// on a grid: the threshold 0.65–1.35 × where the model has it — `thr` if known — and
/// a 0.6–1.7, then finer), with its RMSE; no warp (1, 0) unless one beats `rmse`, the
/// model's own error.
fn fit_warp(
    model: &HammersteinModel,
    u: &[f64],
    y: &[f64],
    thr: Option<f64>,
    rmse: f64,
) -> (f64, f64, f64) {
    let thr_p = thr.unwrap_or_else(|| {
        static_threshold_us(model, THRESHOLD_RISE_RAD, model.u_max_us.max(1.0))
            .unwrap_or(0.5 * model.u_max_us)
    });
    let err = |a: f64, r: f64| {
        let b = (r - a) * thr_p;
        let e = rmse_deg(&model.warped_input(a, b).predict(u), y);
        if e.is_finite() { e } else { f64::INFINITY }
    };
    let mut best = (rmse, 1.0, 1.0);
    for i in 0..=24 {
        let r = 0.65 + 0.7 * i as f64 / 24.0;
        for j in 0..=16 {
            let a = (0.6f64.ln() + (1.7f64 / 0.6).ln() * j as f64 / 16.0).exp();
            let e = err(a, r);
            if e < best.0 {
                best = (e, a, r);
            }
        }
    }
    let (_, a0, r0) = best;
    for i in 0..=8 {
        let r = r0 * (0.98 + 0.04 * i as f64 / 8.0);
        for j in 0..=8 {
            let a = a0 * (0.94 + 0.12 * j as f64 / 8.0);
            let e = err(a, r);
            if e < best.0 {
                best = (e, a, r);
            }
        }
    }
    let (e, a, r) = best;
    (e, a, (r - a) * thr_p)
}

/// The band of angles a ramp and its prediction both cover: 3° (`rise`) up to 80 % of
/// the smaller of their highest rises, at least 4° above `rise`.
fn band_top(measured: &[f64], predicted: &[f64], rise: f64) -> f64 {
    (0.8 * max_rise(measured).min(max_rise(predicted))).max(rise + 4f64.to_radians())
}

/// A ramp on the rested arm: applied widths (µs), zeroed angles (rad), and the sample
/// where the ramp ended (what follows it brings the width down).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RestedRamp {
    pub u: Vec<f64>,
    pub y: Vec<f64>,
    pub ramp_end: usize,
}

/// `model` with its passive reference fitted to `ramp`, a ramp on the rested arm: its
/// networks shifted by the recruitment warp u = a·u_model + b until they give the
/// ramp's own threshold and gain as [`assess`] measures them (else by the warp that
/// predicts the ramp best), set by `source` at `at` (RFC 3339). A calibration fits its
/// model to a whole trial of 20–40 s of stimulation, in which the muscle tires; after a
/// new-day check its ramp met an arm the check had tired further, while the next day's
/// check meets a rested arm: this gives that check a reference for the rested arm.
pub fn rested_reference(
    model: &HammersteinModel,
    ramp: &RestedRamp,
    source: ReferenceSource,
    at: String,
) -> HammersteinModel {
    reference_fitted(model, &model.passive_free(), ramp, source, at)
}

/// `model` with the passive reference `base` (a model's networks) shifted to `ramp`,
/// as [`rested_reference`] does.
fn reference_fitted(
    model: &HammersteinModel,
    base: &HammersteinModel,
    ramp: &RestedRamp,
    source: ReferenceSource,
    at: String,
) -> HammersteinModel {
    let own = base.clone();
    let n = ramp.u.len().min(ramp.y.len());
    let (u, y) = (&ramp.u[..n], &ramp.y[..n]);
    if n < 2 * SMOOTH {
        return model.clone().with_passive_reference_of(&own, source, at);
    }
    let end = ramp.ramp_end.clamp(1, n);
    let rise = THRESHOLD_RISE_RAD;
    let pred = own.predict(u);
    let top = band_top(&y[..end], &pred[..end], rise);
    // The reference shifted to give the rested ramp its own threshold and gain, as the
    // check measures them: the warp u = a·u_model + b moves the threshold to a·thr + b
    // and the gain to gain / a; a few rounds, as the dynamics make that approximate.
    // Else (no threshold or gain on the ramp) the warp that predicts the ramp best.
    let mut rested = None;
    if let (Some(mt), Some(mg)) = ramp_response(&u[..end], &y[..end], rise, top) {
        let mut m = own.clone();
        for _ in 0..4 {
            let p = m.predict(&u[..end]);
            let (Some(pt), Some(pg)) = ramp_response(&u[..end], &p, rise, top) else {
                break;
            };
            rested = Some(m.clone());
            if (pt / mt - 1.0).abs() < 0.002 && (pg / mg - 1.0).abs() < 0.005 {
                break;
            }
            let a = (pg / mg).clamp(0.8, 1.25);
            let next = m.warped_input(a, mt - a * pt);
            if !next.predict(&u[..end]).iter().all(|v| v.is_finite()) {
                break;
            }
            m = next;
            rested = Some(m.clone());
        }
    }
    let rested = rested.unwrap_or_else(|| {
        let (pt, _) = ramp_response(&u[..end], &pred[..end], rise, top);
        let (_, a, b) = fit_warp(&own, u, y, pt, rmse_deg(&pred, y));
        own.warped_input(a, b)
    });
    model.clone().with_passive_reference_of(&rested, source, at)
}

/// Compare the check (applied u, zeroed y; the ramp ended at sample `ramp_end`) with
/// `model`'s prediction and decide. Deterministic.
pub fn assess(
    model: &HammersteinModel,
    u: &[f64],
    y: &[f64],
    ramp_end: usize,
    ts_s: f64,
    cfg: &DayCheckConfig,
) -> DayCheck {
    let n = u.len().min(y.len());
    let (u, y) = (&u[..n], &y[..n]);
    let end = ramp_end.clamp(1, n.max(1));
    let rise = cfg.rise_deg.to_radians();
    let pred = model.predict(u);
    let (um, ym, yp) = (
        &u[..end.min(n)],
        &y[..end.min(n)],
        &pred[..end.min(pred.len())],
    );
    // The band of angles both responses cover on the ramp.
    let top = band_top(ym, yp, rise);
    let (mt, mg) = ramp_response(um, ym, rise, top);
    let (pt, pg) = ramp_response(um, yp, rise, top);
    let ratio = |m: Option<f64>, p: Option<f64>| match (m, p) {
        (Some(m), Some(p)) if p.abs() > 1e-9 => Some(m / p - 1.0),
        _ => None,
    };
    let rmse = rmse_deg(&pred, y);
    let (ts, gs) = (ratio(mt, pt), ratio(mg, pg));
    // The warp: the threshold where the model has it (fixed point t·thr), slope a.
    let (adapted_rmse, a, b) = fit_warp(model, u, y, pt, rmse);
    let pct = |v: f64| format!("{:.0} %", 100.0 * v);
    let (decision, reason) = match (mt, pt, ts, gs) {
        (None, _, _, _) => (
            DayDecision::Recalibrate,
            "no response on the check ramp".to_string(),
        ),
        (Some(_), None, _, _) => (
            DayDecision::Recalibrate,
            "the arm responds where the model predicts none".to_string(),
        ),
        (_, _, Some(t), g) => {
            let g = g.unwrap_or(0.0);
            if t.abs() <= cfg.reuse_threshold && g.abs() <= cfg.reuse_gain {
                (
                    DayDecision::Reuse,
                    format!(
                        "within {} (threshold) and {} (gain) of the model",
                        pct(cfg.reuse_threshold),
                        pct(cfg.reuse_gain)
                    ),
                )
            } else if t.abs() > cfg.adapt_threshold || g.abs() > cfg.adapt_gain {
                (
                    DayDecision::Recalibrate,
                    format!(
                        "shift beyond {} (threshold) or {} (gain)",
                        pct(cfg.adapt_threshold),
                        pct(cfg.adapt_gain)
                    ),
                )
            } else if adapted_rmse > cfg.adapt_rmse_deg {
                (
                    DayDecision::Recalibrate,
                    format!("the shifted model still misses the check by {adapted_rmse:.1}°"),
                )
            } else {
                (
                    DayDecision::Adapt,
                    format!(
                        "recruitment warp shifted: u = {a:.2}·u + {b:+.0} µs (check error {rmse:.1}° → {adapted_rmse:.1}°)"
                    ),
                )
            }
        }
        _ => (
            DayDecision::Recalibrate,
            "the check measured no threshold".to_string(),
        ),
    };
    DayCheck {
        decision,
        measured_threshold_us: mt,
        predicted_threshold_us: pt,
        measured_gain_deg_per_100us: mg,
        predicted_gain_deg_per_100us: pg,
        threshold_shift: ts,
        gain_shift: gs,
        warp_a: a,
        warp_b_us: b,
        rmse_deg: rmse,
        adapted_rmse_deg: adapted_rmse,
        top_us: u.iter().cloned().fold(0.0, f64::max),
        peak_angle_deg: y
            .iter()
            .cloned()
            .fold(f64::NEG_INFINITY, f64::max)
            .to_degrees(),
        stimulation_s: u.iter().filter(|&&v| v > 0.0).count() as f64 * ts_s,
        samples: n,
        reason,
        reference_source: None,
        reference_at: None,
    }
}

/// The local clock time (HH:MM) of `at` (RFC 3339) when it falls on the same local
/// calendar day as `now`, else None.
pub fn earlier_today(at: &str, now: jiff::Timestamp) -> Option<String> {
    let tz = jiff::tz::TimeZone::try_system().unwrap_or(jiff::tz::TimeZone::UTC);
    let then = at.parse::<jiff::Timestamp>().ok()?.to_zoned(tz.clone());
    (then.date() == now.to_zoned(tz).date() && then.timestamp() <= now)
        .then(|| format!("{:02}:{:02}", then.hour(), then.minute()))
}

/// The check not run because `model`'s passive reference was set earlier on the same
/// calendar day as `now`, if it was.
pub fn skipped_same_day(model: &HammersteinModel, now: jiff::Timestamp) -> Option<DayCheck> {
    let r = model.passive.as_ref()?;
    let clock = earlier_today(&r.at, now)?;
    Some(DayCheck::same_day(r.source, &r.at, &clock))
}

/// Run the check on `devices` before the first trial of a session on the calibrated
/// `model` (iteration 0 of the engine's events; its samples go to `day_check.csv`),
/// against the model's passive reference. Returns the check and, unless it asks for a
/// calibration, the model to start from: the saved one with its reference confirmed at
/// `at` (RFC 3339), or — adapt — both shifted by the fitted warp; and the check's
/// samples (a ramp on the rested arm). The caller lets the arm rest as between trials
/// before trial 1 (a calibration waits for the arm at rest itself), so a stop in that
/// rest keeps the decision. The stimulator must be connected.
pub fn day_check(
    engine: &mut SessionEngine<'_>,
    devices: &mut Devices,
    model: &HammersteinModel,
    desired_peak_rad: f64,
    cfg: &DayCheckConfig,
    at: &str,
) -> Result<(DayCheck, Option<HammersteinModel>, RestedRamp), StopCause> {
    let sc = engine.config().clone();
    let passive = model.passive_model();
    let fit = model.calibration.as_ref();
    let thr = fit.map(|f| f.threshold_us).unwrap_or_else(|| {
        static_threshold_us(&passive, THRESHOLD_RISE_RAD, passive.u_max_us.max(1.0))
            .unwrap_or(0.5 * passive.u_max_us)
    });
    // Below the calibrated reach: never past the calibration's top.
    let cap = fit
        .map(|f| f.top_us)
        .unwrap_or(model.u_max_us)
        .min(sc.limiter.max_pw_us);
    engine.set_recruitment(
        fit.and_then(|f| super::overshoot::Recruitment::from_calibration(f.threshold_us, f.top_us)),
    );
    engine.sink().emit(SessionEvent::DayCheckStarted {
        t_s: devices.clock.now().as_secs_f64(),
    });
    let n = DayRamp::max_samples(cfg, sc.ts_s);
    let ceiling = vec![desired_peak_rad; n];
    let mut ramp = DayRamp::new(cfg.clone(), sc.ts_s, desired_peak_rad, thr, cap);
    let rec = engine.guarded_trial(0, devices, &ceiling, &mut ramp)?;
    let end = ramp.ramp_end.unwrap_or(rec.applied_us.len());
    let mut check = assess(
        &passive,
        &rec.applied_us,
        &rec.measured_rad,
        end,
        sc.ts_s,
        cfg,
    );
    if let Some(r) = &model.passive {
        check.reference_source = Some(r.source);
        check.reference_at = Some(r.at.clone());
    }
    engine.sink().emit(SessionEvent::DayChecked {
        t_s: devices.clock.now().as_secs_f64(),
        check: check.clone(),
    });
    let ramp = RestedRamp {
        u: rec.applied_us,
        y: rec.measured_rad,
        ramp_end: end,
    };
    let start = match check.decision {
        // The networks shifted by the warp; the reference too, then matched to the
        // ramp's own threshold and gain (so the next check compares like with like).
        DayDecision::Adapt => {
            let m = shifted(model, check.warp_a, check.warp_b_us);
            let base = m.passive_model();
            Some(reference_fitted(
                &m,
                &base,
                &ramp,
                ReferenceSource::Adapted,
                at.to_string(),
            ))
        }
        DayDecision::Reuse | DayDecision::SameDay => Some(
            model
                .clone()
                .reference_checked(ReferenceSource::Checked, at.to_string()),
        ),
        DayDecision::Recalibrate => None,
    };
    Ok((check, start, ramp))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ramp_response_gives_its_threshold_and_slope() {
        // Static: 0 below 150 µs, then 0.2°/µs (20° per 100 µs).
        let u: Vec<f64> = (0..1000).map(|k| k as f64 * 0.3).collect();
        let y: Vec<f64> = u
            .iter()
            .map(|&u| (0.2 * (u - 150.0).max(0.0)).to_radians())
            .collect();
        let (t, g) = ramp_response(&u, &y, 3f64.to_radians(), 20f64.to_radians());
        let (t, g) = (t.unwrap(), g.unwrap());
        assert!((t - 165.0).abs() < 3.0, "threshold {t}");
        assert!((g - 20.0).abs() < 0.5, "gain {g}");
    }

    #[test]
    fn the_ramp_stays_below_the_cap_and_ends_at_the_reach() {
        let cfg = DayCheckConfig::default();
        let mut r = DayRamp::new(cfg.clone(), 0.01, 50f64.to_radians(), 150.0, 300.0);
        let mut y = 0.0f64;
        let mut top = 0.0f64;
        for k in 0..DayRamp::max_samples(&cfg, 0.01) {
            let u = r.request(k, y);
            top = top.max(u);
            y = (0.25 * (u - 150.0).max(0.0)).to_radians();
            if r.finished() {
                break;
            }
        }
        assert!(r.finished());
        assert!(top <= 300.0);
        // 25° (half the peak) at 250 µs.
        assert!((top - 250.0).abs() < 8.0, "top {top}");
    }
}
