//! Iterative learning controllers (docs/METHOD.md) and the safety limiter (docs/SAFETY.md).
//!
//! Every controller implements [`IterativeController`]: a first input, then "given the
//! last trial's applied input, measured output and the desired trajectory, the next
//! input". Model-based ones ([`poilc::Poilc`], [`noilc::Noilc`]) learn in the LAD-input
//! domain and map through an inverse recruitment curve ([`InputMap`]): with NN2 that is
//! NPOILC, with the 5th-order polynomial PPOILC. The session engine sends every output
//! through [`limiter::Limiter`].

pub mod factory;
pub mod from_below;
pub mod input_map;
pub mod kind;
pub mod lifted;
pub mod limiter;
pub mod noilc;
pub mod pdilc;
pub mod poilc;
#[cfg(test)]
pub(crate) mod test_support;

pub use input_map::{InputMap, ModelMap, Robust, RobustMap};
pub use kind::ControllerKind;
pub use lifted::ArxFilter;
pub use limiter::Limiter;
pub use noilc::Noilc;
pub use poilc::{Npoilc, Poilc};

/// What the controller learns from after a trial.
#[derive(Debug, Clone, Copy)]
pub struct TrialData<'a> {
    /// y_d(1) … y_d(N), rad.
    pub desired_rad: &'a [f64],
    /// u(0) … u(N−1) actually applied (after the limiter), µs.
    pub applied_us: &'a [f64],
    /// y(1) … y(N), zeroed, rad.
    pub measured_rad: &'a [f64],
    /// Samples the overshoot guard shaped (cut, switched off, or within the arm's lag
    /// after); empty when none was. There the input was not the controller's choice:
    /// a controller keeps its own input as the base and learns only the overshoot
    /// (y above desired), not the undershoot the cut caused ([`guarded_error`]).
    pub guarded: &'a [bool],
}

/// The tracking error d − y for an ILC update: on guarded samples only the overshoot
/// (d − y < 0) is kept, so a guard cut never teaches the controller to push harder.
pub fn guarded_error(t: &TrialData<'_>) -> Vec<f64> {
    t.desired_rad
        .iter()
        .zip(t.measured_rad)
        .enumerate()
        .map(|(i, (d, y))| {
            let e = d - y;
            if t.guarded.get(i).copied().unwrap_or(false) {
                e.min(0.0)
            } else {
                e
            }
        })
        .collect()
}

/// The anti-windup base: p from the applied input, except where the guard shaped the
/// input, where the controller's own previous `p` is kept.
pub fn guarded_base(t: &TrialData<'_>, from_applied: Vec<f64>, own: &[f64]) -> Vec<f64> {
    from_applied
        .into_iter()
        .enumerate()
        .map(|(i, b)| match (t.guarded.get(i), own.get(i)) {
            (Some(true), Some(p)) => *p,
            _ => b,
        })
        .collect()
}

/// The next trial's input and what the operator should see about it.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlUpdate {
    /// Requested pulse widths u(0) … u(N−1), µs (the limiter still applies).
    pub u_us: Vec<f64>,
    /// The controller's own signal (POILC's p(t) in LAD-input units, or u for PDILC).
    pub control_signal: Vec<f64>,
    /// Step size β of this update, where the controller has one.
    pub beta: Option<f64>,
    /// Short log line (model update, β, filter …).
    pub note: String,
}

pub trait IterativeController: Send {
    /// Name as on the command line (`npoilc`, `pdilc`, …).
    fn name(&self) -> &str;
    /// One-line description naming every robustification in use.
    fn describe(&self) -> String;
    /// Input of iteration 1.
    fn first(&mut self, desired_rad: &[f64]) -> ControlUpdate;
    /// Input of iteration k+1 from trial k.
    fn next(&mut self, trial: &TrialData<'_>) -> ControlUpdate;
    /// The model as the online updates have left it (model-based controllers only), so
    /// the next session can start from what this one learned.
    fn adapted_model(&self) -> Option<crate::model::HammersteinModel> {
        None
    }
}
