//! A first trial that approaches from below (docs/METHOD.md): any controller's first
//! input is scaled above the arm's threshold until the model fitted to this arm
//! predicts a response at or below [`FIRST_TRIAL_FRACTION`] of the desired trajectory.
//! Later trials are the controller's own; it learns from what was applied.

use super::{ControlUpdate, IterativeController, Limiter, TrialData};
use crate::model::HammersteinModel;
use crate::model::calibrate::static_threshold_us;

/// The first trial aims at this fraction of the desired angle (model error hedge).
pub const FIRST_TRIAL_FRACTION: f64 = 0.9;
/// Tolerance of the "at or below" test: this fraction of the desired peak (the
/// calibrated model's error near rest is of this order), and at least the sensor noise.
const TOLERANCE_OF_PEAK: f64 = 0.05;
const MIN_TOLERANCE_RAD: f64 = 0.3 * std::f64::consts::PI / 180.0;

pub struct FromBelow {
    inner: Box<dyn IterativeController>,
    model: HammersteinModel,
    limiter: Limiter,
    /// Scale applied to the first input above the threshold (1 = unchanged).
    pub alpha: f64,
}

impl FromBelow {
    pub fn new(
        inner: Box<dyn IterativeController>,
        model: HammersteinModel,
        limiter: Limiter,
    ) -> Self {
        Self {
            inner,
            model,
            limiter,
            alpha: 1.0,
        }
    }
}

/// Half-width of the window (samples) over which the desired angle is enveloped: a
/// prediction that leads the trajectory by up to 0.5 s at 100 Hz is not an overshoot.
const ENVELOPE_SAMPLES: usize = 50;

/// max(x[k−h ..= k+h]) for every k.
fn running_max(x: &[f64], h: usize) -> Vec<f64> {
    (0..x.len())
        .map(|k| {
            x[k.saturating_sub(h)..(k + h + 1).min(x.len())]
                .iter()
                .cloned()
                .fold(f64::NEG_INFINITY, f64::max)
        })
        .collect()
}

/// Largest α ∈ [0, 1] for which u' = thr + α·(u − thr) (above thr) is predicted to stay
/// at or below `fraction`·desired; returns (u', α).
pub fn scale_from_below(
    model: &HammersteinModel,
    limiter: &Limiter,
    u: &[f64],
    desired: &[f64],
    fraction: f64,
) -> (Vec<f64>, f64) {
    let thr = static_threshold_us(model, 1f64.to_radians(), model.u_max_us.max(1.0)).unwrap_or(0.0);
    let scaled = |a: f64| -> Vec<f64> {
        u.iter()
            .map(|&v| if v > thr { thr + a * (v - thr) } else { v })
            .collect()
    };
    let envelope = running_max(desired, ENVELOPE_SAMPLES);
    let excess = |a: f64| {
        let y = model.predict(&limiter.limit_trial(&scaled(a)));
        y.iter()
            .zip(&envelope)
            .map(|(y, d)| y - fraction * d.max(0.0))
            .fold(f64::NEG_INFINITY, f64::max)
    };
    // What the model predicts with nothing above threshold is the floor of the test
    // (a model offset at rest is not an overshoot).
    let peak = desired.iter().cloned().fold(0.0f64, f64::max);
    let floor = excess(0.0).max(0.0) + (TOLERANCE_OF_PEAK * peak).max(MIN_TOLERANCE_RAD);
    let below = |a: f64| excess(a) <= floor;
    if below(1.0) {
        return (scaled(1.0), 1.0);
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..20 {
        let mid = 0.5 * (lo + hi);
        if below(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (scaled(lo), lo)
}

impl IterativeController for FromBelow {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn describe(&self) -> String {
        format!(
            "{}, first trial from below ({:.0} % of the desired angle predicted by the calibrated model)",
            self.inner.describe(),
            FIRST_TRIAL_FRACTION * 100.0
        )
    }
    fn first(&mut self, desired: &[f64]) -> ControlUpdate {
        let mut up = self.inner.first(desired);
        let (u, alpha) = scale_from_below(
            &self.model,
            &self.limiter,
            &up.u_us,
            desired,
            FIRST_TRIAL_FRACTION,
        );
        self.alpha = alpha;
        up.u_us = u;
        if alpha < 1.0 {
            up.note = format!("first trial scaled ×{alpha:.2} above threshold (from below)");
        }
        up
    }
    fn next(&mut self, t: &TrialData<'_>) -> ControlUpdate {
        self.inner.next(t)
    }
    fn adapted_model(&self) -> Option<HammersteinModel> {
        self.inner.adapted_model()
    }
}
