//! Unassisted probe trials (docs/METHOD.md, "Probe trials"): a trial of the session
//! engine with the output off throughout (pulse width 0, every stop rule on) in which
//! the person follows the target on their own. Its tracking error, before and after a
//! session's stimulated trials, is the kinematic outcome of a programme.

use super::engine::{SessionEngine, TrialInput};
use super::events::StopCause;
use crate::device::Devices;
use crate::signal::IterationMetrics;
use serde::{Deserialize, Serialize};

/// Which probe of a session (its file in the record).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProbeWhen {
    /// Before the session's first stimulated trial (`probe-before.csv`).
    Before,
    /// After its last trial (`probe-after.csv`).
    After,
    /// A probe on its own, without stimulated trials (`probe.csv`).
    Alone,
}

impl ProbeWhen {
    /// The record file of its samples (same columns as `samples.csv`).
    pub fn file(self) -> &'static str {
        match self {
            ProbeWhen::Before => "probe-before.csv",
            ProbeWhen::After => "probe-after.csv",
            ProbeWhen::Alone => "probe.csv",
        }
    }
}

impl std::fmt::Display for ProbeWhen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ProbeWhen::Before => "before",
            ProbeWhen::After => "after",
            ProbeWhen::Alone => "alone",
        })
    }
}

pub use crate::profile::protocol::ProbePolicy;

/// A probe's result, as `summary.json` keeps it (`probes`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeResult {
    pub when: ProbeWhen,
    /// Its samples in the record.
    pub file: String,
    pub rmse_deg: f64,
    pub max_abs_error_deg: f64,
    /// ‖e‖/‖y_d‖.
    pub normalised_error: f64,
}

impl ProbeResult {
    pub fn of(when: ProbeWhen, m: &IterationMetrics) -> Self {
        Self {
            when,
            file: when.file().to_string(),
            rmse_deg: m.rmse_deg,
            max_abs_error_deg: m.max_abs_error_deg,
            normalised_error: m.normalised_error,
        }
    }
}

/// The probe's input: nothing, ever.
struct NoOutput;

impl TrialInput for NoOutput {
    fn request(&mut self, _k: usize, _last_angle_rad: f64) -> f64 {
        0.0
    }
}

/// Run one probe on `engine` against `desired` (zeroed, rad): the target is shown, the
/// output stays 0 and every stop rule of a trial is on (the arm must be at rest first,
/// the sensor checks, the range of motion, the stall limit, the emergency stop). The
/// caller has connected the stimulator.
pub fn run_probe(
    engine: &mut SessionEngine<'_>,
    devices: &mut Devices,
    desired: &[f64],
    when: ProbeWhen,
) -> Result<IterationMetrics, StopCause> {
    let rec = engine.probe_trial(when, devices, desired, &mut NoOutput)?;
    Ok(IterationMetrics::from_tracking(
        0,
        desired,
        &rec.measured_rad,
    ))
}
