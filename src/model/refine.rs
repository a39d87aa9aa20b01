//! What the model and its fitting to a person share (docs/METHOD.md): the refinement's
//! settings (the calibration's and the between-trial update's) and the calibration's
//! result that a calibrated model carries. Its own module so that the model
//! ([`super::hammerstein`]) and the calibration fit ([`super::calibrate`]) both use it
//! without using each other.

use super::lm::LmOptions;
use serde::{Deserialize, Serialize};

/// The fit's result, kept in the model, the record and the profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFit {
    /// Free-run prediction MSE on the calibration data (rad²): the prior as it came, after
    /// the input warp, and after the refinement (the model the session starts from).
    pub prior_e_mse_rad2: f64,
    pub warped_e_mse_rad2: f64,
    pub e_mse_rad2: f64,
    /// The input warp u_ref = (u − b)/a.
    pub warp_a: f64,
    pub warp_b_us: f64,
    /// Whether the LAD was refitted to this arm (step 2).
    #[serde(default)]
    pub dynamics_refit: bool,
    /// Samples of the calibration trial and its time with a non-zero pulse width (s).
    pub samples: usize,
    pub stimulation_s: f64,
    /// Motor threshold measured on the calibration ramp (µs).
    pub threshold_us: f64,
    /// Widest pulse of the calibration (µs) and the highest angle it reached (°).
    pub top_us: f64,
    pub peak_angle_deg: f64,
    /// The peak the calibration was asked for (°): its ramp stops there, so the arm's
    /// reach above it is unknown. `None` in model files from before it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub asked_peak_deg: Option<f64>,
    /// The arm's reach when the target the calibration was asked for was out of it: a
    /// later session's target is checked against it before trial 1, with nothing
    /// stimulated. `None` when the target was within reach (or in older files).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reach_limit: Option<ReachLimit>,
    /// Wall time of the fit (ms).
    pub fit_ms: f64,
}

/// The highest angle the arm reached in a calibration whose target was out of reach,
/// and the pulse width it took (the ramp's, or the reach probe's when that reached more).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReachLimit {
    pub reached_deg: f64,
    pub top_us: f64,
    /// Measured by the reach probe after a stalled ramp (else by the ramp).
    #[serde(default)]
    pub by_reach_probe: bool,
}

/// Refinement settings of the calibration: more epochs and a looser anchor than the
/// between-trial update (the calibration is the first data of this arm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineOptions {
    pub nn1_epochs: usize,
    pub nn2_epochs: usize,
    /// Anchor weights per sample: a parameter change of 1 costs as much as this MSE.
    pub nn1_rho_per_sample: f64,
    pub nn2_rho_per_sample: f64,
}

pub const CALIBRATION_REFINE: RefineOptions = RefineOptions {
    nn1_epochs: 12,
    nn2_epochs: 10,
    nn1_rho_per_sample: 1e-5,
    nn2_rho_per_sample: 1e-4,
};

/// The between-trial update: few epochs, anchored firmly to the session's start model.
pub const ONLINE_REFINE: RefineOptions = RefineOptions {
    nn1_epochs: 4,
    nn2_epochs: 3,
    nn1_rho_per_sample: 1e-4,
    nn2_rho_per_sample: 1e-3,
};

/// Default LM options with `epochs` epochs.
pub fn lm(epochs: usize) -> LmOptions {
    LmOptions {
        max_epochs: epochs,
        ..LmOptions::default()
    }
}
