//! What a record holds, shared by its writer and its reader: file names and headers,
//! `config.toml`, `summary.json` and the rows of the CSV files.

use crate::profile::Profile;
use crate::profile::store::resolve_dir;
use crate::session::events::StopCause;
use crate::signal::{IterationMetrics, SessionSummary};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Environment variable that overrides the default records directory.
pub const RECORDS_ENV: &str = "FES_ILC_RECORDS";
/// The model as the session's online updates left it, kept in the record.
pub const MODEL_FILE: &str = "model.json";
pub const SAMPLES_HEADER: &str =
    "iteration,k,t_s,desired_deg,angle_deg,pulse_width_us,control_signal";
pub const ITERATIONS_HEADER: &str =
    "iteration,t_s,mse_rad2,rmse_rad,rmse_deg,max_abs_error_rad,max_abs_error_deg,normalised_error";
/// The columns every version of `iterations.csv` starts with (older records lack
/// `normalised_error`; it reads as NaN).
pub(super) const ITERATIONS_HEADER_V1: &str =
    "iteration,t_s,mse_rad2,rmse_rad,rmse_deg,max_abs_error_rad,max_abs_error_deg";
/// The calibration trial's samples (iteration 0), same columns as `samples.csv`.
pub const CALIBRATION_FILE: &str = "calibration.csv";
/// Iteration number of the calibration trial in events and `calibration.csv`.
pub const CALIBRATION_ITERATION: usize = 0;
/// Samples are written at least this often (10 samples = 100 ms of session time).
pub const FLUSH_EVERY_SAMPLES: usize = 10;

/// `--records DIR` if given, else `$FES_ILC_RECORDS`, else `<data dir>/fes-ilc/records`.
pub fn records_dir(flag: Option<&Path>) -> Result<PathBuf, crate::profile::ProfileError> {
    resolve_dir(flag, RECORDS_ENV, "records")
}

/// What a session was run with: `config.toml` of the record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordConfig {
    /// Pseudonymous subject id (the folder name ends with it).
    pub subject_id: String,
    /// Device spec, e.g. `sim:stroke-1` or `serial:/dev/ttyUSB0`.
    pub device: String,
    pub controller: String,
    /// Trajectory spec (`bell:50` …).
    pub trajectory: String,
    pub iterations: usize,
    pub trial_s: f64,
    pub rest_s: f64,
    /// The longest rest the session could lengthen to (docs/METHOD.md, "Rest
    /// adaptation"); older records have none (fixed rests).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_rest_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// SHA-256 of the model the session started from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_sha256: Option<String>,
    /// Filled in by [`RecordWriter::create`] when empty.
    #[serde(default)]
    pub software_version: String,
    /// RFC 3339 UTC; filled in by [`RecordWriter::create`] when empty.
    #[serde(default)]
    pub started: String,
    /// Anything else worth keeping (controller gains, sim config …).
    #[serde(default, skip_serializing_if = "toml::Table::is_empty")]
    pub extra: toml::Table,
    /// Snapshot of the profile at session start (last: TOML tables go at the end).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub profile: Option<Profile>,
}

impl RecordConfig {
    /// A config from a profile's session defaults.
    pub fn from_profile(profile: &Profile) -> Self {
        Self {
            subject_id: profile.id.clone(),
            device: profile.device.stimulator.clone(),
            controller: profile.controller.name.clone(),
            trajectory: profile.session.trajectory.clone(),
            iterations: profile.session.iterations,
            trial_s: profile.session.trial_s,
            rest_s: profile.session.rest_s,
            max_rest_s: Some(profile.session.longest_rest_s()),
            seed: None,
            model_sha256: profile.model.as_ref().map(|m| m.sha256.clone()),
            software_version: String::new(),
            started: String::new(),
            extra: toml::Table::new(),
            profile: Some(profile.clone()),
        }
    }
}

/// Record status in `summary.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordStatus {
    /// A writer is (or, if none holds the lock, was) writing.
    Running,
    /// Every planned iteration ran.
    Completed,
    /// Stopped early: emergency stop, safety stop, operator quit.
    Stopped,
    /// The writer died without finishing (crash, kill -9, power loss).
    Interrupted,
}

impl std::fmt::Display for RecordStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RecordStatus::Running => "running",
            RecordStatus::Completed => "completed",
            RecordStatus::Stopped => "stopped",
            RecordStatus::Interrupted => "interrupted",
        })
    }
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordSummary {
    pub status: RecordStatus,
    pub subject_id: String,
    pub software_version: String,
    pub started: String,
    #[serde(default)]
    pub ended: Option<String>,
    pub iterations_planned: usize,
    pub iterations_completed: usize,
    /// Session time of the last event written (s).
    pub last_t_s: f64,
    pub samples: usize,
    /// Every stimulation stop, with its session time.
    #[serde(default)]
    pub stops: Vec<RecordedStop>,
    /// The session summary of docs/METHOD.md (so far, while running).
    #[serde(default)]
    pub summary: Option<SessionSummary>,
    /// Process id of the writer (informational; liveness uses the lock).
    #[serde(default)]
    pub writer_pid: u32,
    /// The calibration to the person, if the session ran one (docs/METHOD.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<crate::session::events::CalibrationReport>,
    /// How often the overshoot guard cut the pulse width (calibration included).
    #[serde(default)]
    pub overshoot_guard_episodes: usize,
    /// The desired peak checked against the calibration, where one ran.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<crate::session::events::TargetCheck>,
    /// Trials the overshoot guard ended (iteration numbers; the session went on).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub guard_ended_trials: Vec<usize>,
    /// The session's fatigue finding with its advice, if it showed one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fatigue: Option<crate::session::fatigue::FatigueNote>,
    /// Every lengthening of the rest (docs/METHOD.md, "Rest adaptation"), in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rest_changes: Vec<crate::session::rest::RestChange>,
    /// The session's controller and trajectory (as in `config.toml`), so that a
    /// patient's history reads from `summary.json` alone; empty in older records.
    #[serde(default)]
    pub controller: String,
    #[serde(default)]
    pub trajectory: String,
    /// Day of the programme the session started on: 1 on the day of the subject's
    /// first session in the same records directory (UTC dates).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub programme_day: Option<i64>,
    /// Whether the session calibrated its model to the person or reused a saved one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelSource>,
    /// ‖e‖/‖y_d‖ of the last trial completed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_normalised_error: Option<f64>,
    /// The stimulation delivered so far (calibration trial included).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dose: Option<super::dose::Dose>,
    /// The unassisted probe trials that completed (before / after the trials, or one
    /// on its own), each with its file and tracking error.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub probes: Vec<crate::session::probe::ProbeResult>,
    /// The protocol the session ran (`extra.protocol` of `config.toml`), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protocol: Option<String>,
}

impl RecordSummary {
    /// The RMSE of the probe `when` (°), if it completed.
    pub fn probe_rmse_deg(&self, when: crate::session::probe::ProbeWhen) -> Option<f64> {
        self.probes
            .iter()
            .find(|p| p.when == when)
            .map(|p| p.rmse_deg)
    }
}

/// Where a session's model came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelSource {
    /// Fitted to the person by the session's calibration trial.
    Calibrated,
    /// A saved or pretrained model, used as it was.
    Reused,
}

impl std::fmt::Display for ModelSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ModelSource::Calibrated => "calibrated",
            ModelSource::Reused => "reused",
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedStop {
    pub t_s: f64,
    pub cause: StopCause,
    pub message: String,
}

/// One row of `samples.csv` (degrees, as in the file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SampleRow {
    pub iteration: usize,
    pub k: usize,
    pub t_s: f64,
    pub desired_deg: f64,
    pub angle_deg: f64,
    pub pulse_width_us: f64,
    pub control_signal: f64,
}

/// One row of `iterations.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IterationRow {
    pub iteration: usize,
    pub t_s: f64,
    pub mse_rad2: f64,
    pub rmse_rad: f64,
    pub rmse_deg: f64,
    pub max_abs_error_rad: f64,
    pub max_abs_error_deg: f64,
    /// ‖e‖/‖y_d‖; NaN (empty) in records written before the column existed.
    #[serde(
        default = "crate::signal::metrics::nan",
        with = "crate::signal::metrics::nan_as_null"
    )]
    pub normalised_error: f64,
}

impl IterationRow {
    pub fn metrics(&self) -> IterationMetrics {
        IterationMetrics {
            iteration: self.iteration,
            mse_rad2: self.mse_rad2,
            rmse_rad: self.rmse_rad,
            rmse_deg: self.rmse_deg,
            max_abs_error_rad: self.max_abs_error_rad,
            max_abs_error_deg: self.max_abs_error_deg,
            normalised_error: self.normalised_error,
        }
    }
}
