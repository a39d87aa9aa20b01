//! Fit a prior Hammerstein model to one person from a short calibration trial
//! (docs/METHOD.md, "Calibration to the person").
//!
//! 1. **Input warp.** Arms differ most in where their recruitment starts and how fast it
//!    rises. The prior is moved to this arm's pulse-width coordinates by an affine map
//!    u_ref = (u − b)/a (folded into NN1's input and NN2's output normalisation), with
//!    (a, b) chosen on a grid around the threshold the calibration measured, by the
//!    free-run prediction error on the calibration data.
//! 2. **Dynamics.** The LAD is refitted (least squares, then output error) on the
//!    warped NN1's output and the measured angle, and kept if plausible and better: arms
//!    differ in activation speed and damping as much as in recruitment.
//! 3. **Output-error refinement.** NN1 is refined by LM through the LAD on the
//!    calibration trial, anchored to the warped prior (the prior keeps the shape where
//!    the calibration did not go); NN2 is refitted on (NN1(u) → u) of the same trial.
//!
//! Deterministic; a few hundred milliseconds for a 40 s trial.

use super::hammerstein::HammersteinModel;
use super::mse;
pub use super::refine::{CALIBRATION_REFINE, CalibrationFit, ReachLimit, RefineOptions};
use rayon::prelude::*;
use std::time::Instant;

/// What the calibration trial measured, besides its samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationHint {
    /// Pulse width where the angle first rose clearly (µs); None if it never did.
    pub threshold_us: Option<f64>,
    pub ts_s: f64,
    /// The peak the calibration was asked for (°), kept with the fit.
    pub asked_peak_deg: Option<f64>,
}

/// Angle (rad) that defines the threshold on the prior's static curve, as on the ramp.
pub const THRESHOLD_RISE_RAD: f64 = 3.0 * std::f64::consts::PI / 180.0;

/// Lowest pulse width where the model's static curve rises `rise` above its value at 0.
pub fn static_threshold_us(model: &HammersteinModel, rise: f64, u_max: f64) -> Option<f64> {
    let w0 = model.static_angle(0.0);
    let steps = 400;
    (1..=steps)
        .map(|i| u_max * i as f64 / steps as f64)
        .find(|&u| model.static_angle(u) - w0 >= rise)
}

/// Fit `prior` to the calibration trial (u(0..N−1) µs, zeroed y(1..N) rad).
pub fn fit_to_trial(
    prior: &HammersteinModel,
    u: &[f64],
    y: &[f64],
    hint: CalibrationHint,
) -> (HammersteinModel, CalibrationFit) {
    let t0 = Instant::now();
    let n = u.len().min(y.len());
    let (u, y) = (&u[..n], &y[..n]);
    let err = |m: &HammersteinModel| {
        let e = mse(&m.predict(u), y);
        if e.is_finite() { e } else { f64::INFINITY }
    };
    let prior_e = err(prior);
    let top = u.iter().cloned().fold(0.0f64, f64::max);
    let ref_thr = static_threshold_us(prior, THRESHOLD_RISE_RAD, prior.u_max_us.max(1.0))
        .unwrap_or(0.5 * prior.u_max_us);
    let meas_thr = hint.threshold_us.unwrap_or(0.6 * top).max(1.0);
    // Coarse grid: threshold ±40 % around the measured one, gain a = 0.25 … 4 (log).
    let coarse: Vec<(f64, f64)> = (0..17)
        .flat_map(|i| {
            let thr = meas_thr * (0.6 + 0.8 * i as f64 / 16.0);
            (0..25).map(move |j| (thr, (0.25f64.ln() + (16f64.ln()) * j as f64 / 24.0).exp()))
        })
        .collect();
    let eval = |&(thr, a): &(f64, f64)| {
        let b = thr - a * ref_thr;
        (err(&prior.warped_input(a, b)), thr, a)
    };
    let best = |grid: &[(f64, f64)]| {
        grid.par_iter()
            .map(eval)
            .min_by(|x, y| x.0.total_cmp(&y.0))
            .expect("grid is not empty")
    };
    let (_, thr0, a0) = best(&coarse);
    let fine: Vec<(f64, f64)> = (0..9)
        .flat_map(|i| {
            let thr = thr0 * (0.95 + 0.1 * i as f64 / 8.0);
            (0..9).map(move |j| (thr, a0 * (0.85 + 0.3 * j as f64 / 8.0)))
        })
        .collect();
    let (mut warped_e, thr1, a1) = best(&fine);
    let (mut a, mut b) = (a1, thr1 - a1 * ref_thr);
    if warped_e >= prior_e {
        // The warp did not help (the prior already fits): keep the prior's coordinates.
        (a, b, warped_e) = (1.0, 0.0, prior_e);
    }
    let mut warped = prior.warped_input(a, b);
    let w = warped.irc(u);
    let refit = super::lad::Lad::fit(&[(&w, y)])
        .filter(|f| f.plausible)
        .and_then(|f| warped.with_dynamics(&f.lad))
        .map(|m| (err(&m), m))
        .filter(|(e, _)| *e < warped_e);
    let dynamics_refit = refit.is_some();
    if let Some((e, m)) = refit {
        (warped, warped_e) = (m, e);
    }
    let mut model = warped.clone();
    let _ = model.refine_on_trial(u, y, &warped, &CALIBRATION_REFINE);
    let mut e = err(&model);
    if e.is_nan() || e > warped_e {
        model = warped;
        e = warped_e;
    }
    let stimulation_s = u.iter().filter(|&&v| v > 0.0).count() as f64 * hint.ts_s;
    let peak = y.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let fit = CalibrationFit {
        prior_e_mse_rad2: prior_e,
        warped_e_mse_rad2: warped_e,
        e_mse_rad2: e,
        warp_a: a,
        warp_b_us: b,
        dynamics_refit,
        samples: n,
        stimulation_s,
        threshold_us: meas_thr,
        top_us: top,
        peak_angle_deg: peak.to_degrees(),
        asked_peak_deg: hint.asked_peak_deg,
        reach_limit: None,
        fit_ms: t0.elapsed().as_secs_f64() * 1e3,
    };
    model.calibration = Some(fit.clone());
    (model, fit)
}
