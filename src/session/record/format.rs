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
/// The new-day check's samples (iteration 0 too), same columns as `samples.csv`.
pub const DAY_CHECK_FILE: &str = "day_check.csv";
/// Iteration number of the calibration trial in events and `calibration.csv`.
pub const CALIBRATION_ITERATION: usize = 0;
/// Samples are written at least this often (10 samples = 100 ms of session time).
pub const FLUSH_EVERY_SAMPLES: usize = 10;

/// `--records DIR` if given, else `$FES_ILC_RECORDS`, else `<data dir>/fes-ilc/records`.
pub fn records_dir(flag: Option<&Path>) -> Result<PathBuf, crate::profile::ProfileError> {
    resolve_dir(flag, RECORDS_ENV, "records")
}

/// Key of `config.toml`'s `extra` table under which a simulated subject's electrode
/// placement of the day is kept (threshold and gain shift, and the programme day).
pub const SIMULATED_DAY_CHANGE_KEY: &str = "simulated_day_change";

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
            device: profile.device.stimulator.to_string(),
            controller: profile.controller.name.to_string(),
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
    /// The programme day a simulated session stands for (its subject file's
    /// `[day_change] day`, `extra.simulated_day_change.day` of `config.toml`): a
    /// simulated programme runs its days on one real day. Then `programme_day` is this.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulated_day: Option<i64>,
    /// Whether the session calibrated its model to the person or reused a saved one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelSource>,
    /// ‖e‖/‖y_d‖ of the last trial completed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_normalised_error: Option<f64>,
    /// The stimulation delivered so far (calibration trial included).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dose: Option<super::dose::Dose>,
    /// The new-day check before the first trial, where one ran (docs/METHOD.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub day_check: Option<crate::session::day_check::DayCheck>,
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
    /// A saved model with its recruitment warp shifted by the new-day check.
    Adapted,
}

impl std::fmt::Display for ModelSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ModelSource::Calibrated => "calibrated",
            ModelSource::Reused => "reused",
            ModelSource::Adapted => "adapted",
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
    #[serde(serialize_with = "csv_num")]
    pub t_s: f64,
    #[serde(serialize_with = "csv_num")]
    pub desired_deg: f64,
    #[serde(serialize_with = "csv_num")]
    pub angle_deg: f64,
    #[serde(serialize_with = "csv_num")]
    pub pulse_width_us: f64,
    #[serde(serialize_with = "csv_num")]
    pub control_signal: f64,
}

/// One row of `iterations.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IterationRow {
    pub iteration: usize,
    #[serde(serialize_with = "csv_num")]
    pub t_s: f64,
    #[serde(serialize_with = "csv_num")]
    pub mse_rad2: f64,
    #[serde(serialize_with = "csv_num")]
    pub rmse_rad: f64,
    #[serde(serialize_with = "csv_num")]
    pub rmse_deg: f64,
    #[serde(serialize_with = "csv_num")]
    pub max_abs_error_rad: f64,
    #[serde(serialize_with = "csv_num")]
    pub max_abs_error_deg: f64,
    /// ‖e‖/‖y_d‖; NaN (empty) in records written before the column existed.
    #[serde(
        default = "crate::signal::metrics::nan",
        deserialize_with = "crate::signal::metrics::nan_as_null::deserialize",
        serialize_with = "csv_num"
    )]
    pub normalised_error: f64,
}

impl IterationRow {
    /// The row of a finished trial that ended at session time `t_s`.
    pub fn new(t_s: f64, m: &IterationMetrics) -> Self {
        Self {
            iteration: m.iteration,
            t_s,
            mse_rad2: m.mse_rad2,
            rmse_rad: m.rmse_rad,
            rmse_deg: m.rmse_deg,
            max_abs_error_rad: m.max_abs_error_rad,
            max_abs_error_deg: m.max_abs_error_deg,
            normalised_error: m.normalised_error,
        }
    }
}

/// A number in a record's CSV files: the shortest decimal that reads back as the same
/// number, `-0` as `0`, and an empty (missing) field when it is not finite.
fn csv_num<S: serde::Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
    if x.is_finite() {
        // -0.0 == 0.0: written as 0.
        s.collect_str(&if *x == 0.0 { 0.0 } else { *x })
    } else {
        s.serialize_str("")
    }
}

/// One line of a record's CSV file (no header, `\n`-terminated).
pub(super) fn csv_line(row: &impl Serialize) -> std::io::Result<Vec<u8>> {
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(Vec::with_capacity(96));
    w.serialize(row).map_err(std::io::Error::other)?;
    w.into_inner()
        .map_err(|e| std::io::Error::other(e.to_string()))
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The record files' numbers as they were always written: `{x}` (the shortest
    /// decimal that reads back exactly), `-0` as `0`, empty when not finite.
    fn by_hand(x: f64) -> String {
        if x.is_finite() {
            let s = format!("{x}");
            if s == "-0" { "0".into() } else { s }
        } else {
            String::new()
        }
    }

    #[test]
    fn csv_rows_are_written_as_before_and_read_back_the_same() {
        let xs = [
            0.0,
            -0.0,
            1.0,
            -2.5,
            0.1 + 0.2,
            1e-7,
            123456789.125,
            f64::MIN_POSITIVE,
            1e300,
            f64::NAN,
            f64::INFINITY,
        ];
        for (i, &x) in xs.iter().enumerate() {
            let row = SampleRow {
                iteration: i,
                k: i + 1,
                t_s: x,
                desired_deg: -x,
                angle_deg: x * 3.0,
                pulse_width_us: x,
                control_signal: x / 7.0,
            };
            let line = String::from_utf8(csv_line(&row).unwrap()).unwrap();
            let want = format!(
                "{},{},{},{},{},{},{}\n",
                i,
                i + 1,
                by_hand(x),
                by_hand(-x),
                by_hand(x * 3.0),
                by_hand(x),
                by_hand(x / 7.0)
            );
            assert_eq!(line, want, "{x}");
            let m = IterationMetrics {
                iteration: i,
                mse_rad2: x,
                rmse_rad: x.abs().sqrt(),
                rmse_deg: -x,
                max_abs_error_rad: x,
                max_abs_error_deg: x * 2.0,
                normalised_error: x,
            };
            let line = String::from_utf8(csv_line(&IterationRow::new(x, &m)).unwrap()).unwrap();
            let want = format!(
                "{i},{},{},{},{},{},{},{}\n",
                by_hand(x),
                by_hand(x),
                by_hand(x.abs().sqrt()),
                by_hand(-x),
                by_hand(x),
                by_hand(x * 2.0),
                by_hand(x)
            );
            assert_eq!(line, want, "{x}");
        }
        // What was written reads back as the same numbers (missing ones as NaN).
        let text = format!(
            "{ITERATIONS_HEADER}\n{}",
            String::from_utf8(
                csv_line(&IterationRow::new(
                    2.5,
                    &IterationMetrics {
                        iteration: 3,
                        mse_rad2: 0.1 + 0.2,
                        rmse_rad: 1e-7,
                        rmse_deg: 2.0,
                        max_abs_error_rad: 0.5,
                        max_abs_error_deg: 28.6,
                        normalised_error: f64::NAN,
                    }
                ))
                .unwrap()
            )
            .unwrap()
        );
        let rows: Vec<IterationRow> = csv::Reader::from_reader(text.as_bytes())
            .deserialize()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].mse_rad2, 0.1 + 0.2);
        assert_eq!(rows[0].rmse_rad, 1e-7);
        assert!(rows[0].normalised_error.is_nan());
    }
}
