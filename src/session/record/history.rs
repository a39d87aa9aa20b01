//! A patient's history: one row per session of a profile, found by reading the records
//! directory itself (no index that could drift from it). A row comes from the record's
//! `summary.json`; records written before it held every field fill the rest from
//! `config.toml` and their samples.

use super::dose::{Dose, dose_of_samples};
use super::format::{ModelSource, RecordStatus, RecordSummary, SAMPLES_HEADER};
use super::reader::{RecordError, SessionRecord, list_records, writer_alive};
use crate::session::probe::ProbeWhen;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// One session of a patient's history.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HistoryRow {
    /// The record folder's name (`records show NAME`).
    pub record: String,
    /// RFC 3339 UTC.
    pub started: String,
    /// 1 on the day of the first session listed, counted in calendar days (UTC); for
    /// a simulated programme's session the day it stands for.
    pub programme_day: i64,
    /// The programme day a simulated session stands for (it ran on another real day).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub simulated_day: Option<i64>,
    pub trajectory: String,
    pub controller: String,
    pub trials_completed: usize,
    pub trials_planned: usize,
    pub status: RecordStatus,
    /// Short cause of the first stop (`operator`, `range_of_motion` …).
    pub stop_cause: Option<String>,
    /// The first stop as the operator read it.
    pub stop_message: Option<String>,
    pub model: Option<ModelSource>,
    pub final_rmse_deg: Option<f64>,
    pub best_rmse_deg: Option<f64>,
    pub final_normalised_error: Option<f64>,
    pub convergence_iteration: Option<usize>,
    pub dose: Dose,
    /// The fatigue finding shown during the session.
    pub fatigue: Option<String>,
    pub guard_episodes: usize,
    /// The new-day check before the first trial, where one ran.
    pub day_check: Option<crate::session::day_check::DayCheck>,
    /// The protocol the session ran, if it ran one (`paper`, `southampton`, a file).
    pub protocol: Option<String>,
    /// RMSE of the unassisted probe before the trials (°); a probe run on its own
    /// counts here too.
    pub probe_before_rmse_deg: Option<f64>,
    /// RMSE of the unassisted probe after the trials (°).
    pub probe_after_rmse_deg: Option<f64>,
}

/// Every session of `subject_id` under `root`, newest first, with its programme day.
/// A record that cannot be read is an error naming it (a history must not silently
/// leave a session out).
pub fn history(root: &Path, subject_id: &str) -> Result<Vec<HistoryRow>, RecordError> {
    let dirs = list_records(root).map_err(|e| RecordError::Io {
        path: root.display().to_string(),
        message: e.to_string(),
    })?;
    let mut rows = Vec::new();
    for dir in subject_dirs(dirs, subject_id) {
        let summary: RecordSummary = read_summary(&dir)?;
        if summary.subject_id == subject_id {
            rows.push(row(&dir, summary)?);
        }
    }
    rows.sort_by(|a, b| b.started.cmp(&a.started).then(b.record.cmp(&a.record)));
    if let Some(first) = rows.iter().filter_map(|r| date(&r.started)).min() {
        for r in &mut rows {
            r.programme_day = r
                .simulated_day
                .unwrap_or_else(|| date(&r.started).map_or(0, |d| (d - first).whole_days() + 1));
        }
    }
    Ok(rows)
}

/// Day of the programme a session starting at `started` (RFC 3339) falls on, given the
/// subject's records under `root`: 1 without earlier ones.
pub fn programme_day(root: &Path, subject_id: &str, started: &str) -> Option<i64> {
    let today = date(started)?;
    let first = subject_dirs(list_records(root).ok()?, subject_id)
        .iter()
        .filter_map(|d| read_summary(d).ok())
        .filter(|s| s.subject_id == subject_id)
        .filter_map(|s| date(&s.started))
        .chain([today])
        .min()?;
    Some((today - first).whole_days() + 1)
}

/// Folders named `<time>_<id>` or `<time>_<id>-N` (a second session in the same second).
fn subject_dirs(dirs: Vec<PathBuf>, subject_id: &str) -> Vec<PathBuf> {
    let suffix = format!("_{subject_id}");
    dirs.into_iter()
        .filter(|d| {
            let name = d.file_name().unwrap_or_default().to_string_lossy();
            let base = match name.rsplit_once('-') {
                Some((b, n)) if n.chars().all(|c| c.is_ascii_digit()) && b.ends_with(&suffix) => b,
                _ => &name,
            };
            base.ends_with(&suffix)
        })
        .collect()
}

fn read_summary(dir: &Path) -> Result<RecordSummary, RecordError> {
    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path).map_err(|e| RecordError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    serde_json::from_str(&text).map_err(|e| RecordError::Parse {
        path: path.display().to_string(),
        line: e.line(),
        message: e.to_string(),
    })
}

/// The UTC calendar date of an RFC 3339 time.
fn date(rfc3339: &str) -> Option<time::Date> {
    let mut p = rfc3339.get(..10)?.split('-');
    let y: i32 = p.next()?.parse().ok()?;
    let m: u8 = p.next()?.parse().ok()?;
    let d: u8 = p.next()?.parse().ok()?;
    time::Date::from_calendar_date(y, time::Month::try_from(m).ok()?, d).ok()
}

fn row(dir: &Path, s: RecordSummary) -> Result<HistoryRow, RecordError> {
    let status = if s.status == RecordStatus::Running && !writer_alive(dir) {
        RecordStatus::Interrupted
    } else {
        s.status
    };
    // A summary from before these fields, or one a crash left behind its samples.
    let complete = !s.controller.is_empty() && s.dose.is_some();
    let (controller, trajectory, dose, normalised, model) =
        if complete && status != RecordStatus::Interrupted {
            (
                s.controller.clone(),
                s.trajectory.clone(),
                s.dose.expect("checked"),
                s.final_normalised_error,
                s.model,
            )
        } else {
            let rec = SessionRecord::load(dir)?;
            let cal = read_calibration(dir, super::format::CALIBRATION_FILE)?;
            let check = read_calibration(dir, super::format::DAY_CHECK_FILE)?;
            let dose = dose_of_samples(&rec.config, check.iter().chain(&cal).chain(&rec.samples));
            let normalised = rec
                .iterations
                .last()
                .map(|i| i.normalised_error)
                .filter(|x| x.is_finite());
            let model = Some(if s.calibration.is_some() {
                ModelSource::Calibrated
            } else {
                ModelSource::Reused
            });
            (
                rec.config.controller,
                rec.config.trajectory,
                dose,
                normalised,
                model,
            )
        };
    let metrics = s.summary.as_ref();
    let first_stop = s.stops.first();
    Ok(HistoryRow {
        record: dir
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned(),
        started: s.started.clone(),
        programme_day: s.programme_day.unwrap_or(0),
        simulated_day: s.simulated_day,
        trajectory,
        controller,
        trials_completed: s.iterations_completed,
        trials_planned: s.iterations_planned,
        status,
        stop_cause: first_stop.and_then(|st| {
            serde_json::to_value(&st.cause)
                .ok()
                .and_then(|v| v.get("cause")?.as_str().map(str::to_string))
        }),
        stop_message: first_stop.map(|st| st.message.clone()),
        model,
        final_rmse_deg: metrics.map(|m| m.final_rmse_deg),
        best_rmse_deg: metrics.map(|m| m.best_rmse_deg),
        final_normalised_error: normalised,
        convergence_iteration: metrics.and_then(|m| m.convergence_iteration),
        dose,
        fatigue: s.fatigue.as_ref().map(|f| f.message.clone()),
        guard_episodes: s.overshoot_guard_episodes,
        day_check: s.day_check.clone(),
        protocol: s.protocol.clone(),
        probe_before_rmse_deg: s
            .probe_rmse_deg(ProbeWhen::Before)
            .or(s.probe_rmse_deg(ProbeWhen::Alone)),
        probe_after_rmse_deg: s.probe_rmse_deg(ProbeWhen::After),
    })
}

/// The samples of the calibration trial or the new-day check (`file`), if the session
/// ran one.
fn read_calibration(dir: &Path, file: &str) -> Result<Vec<super::format::SampleRow>, RecordError> {
    let path = dir.join(file);
    if !path.is_file() {
        return Ok(Vec::new());
    }
    super::reader::read_csv(&path, SAMPLES_HEADER)
}

/// Columns of the session-level CSV (`records export --profile`), one row per session.
pub const HISTORY_CSV_HEADER: &str = "subject_id,record,started,programme_day,trajectory,controller,trials_completed,trials_planned,status,stop_cause,model,final_rmse_deg,best_rmse_deg,final_normalised_error,convergence_iteration,pulses,stimulation_s,mean_pulse_width_us,max_pulse_width_us,pulse_hz,current_ma,phases,charge_uc,fatigue,guard_episodes,day_check,day_threshold_shift,day_gain_shift,protocol,probe_before_rmse_deg,probe_after_rmse_deg";

/// Write `rows` (any order) oldest first as one tidy CSV: a missing value is an empty
/// field, numbers are plain decimals, so pandas, R and MATLAB read it as it is.
pub fn write_csv(subject_id: &str, rows: &[HistoryRow], out: &Path) -> std::io::Result<()> {
    let num = |x: Option<f64>| {
        x.filter(|v| v.is_finite())
            .map_or(String::new(), |v| v.to_string())
    };
    let text = |x: Option<String>| x.unwrap_or_default();
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(HISTORY_CSV_HEADER.split(','))?;
    let mut sorted: Vec<&HistoryRow> = rows.iter().collect();
    sorted.sort_by(|a, b| a.started.cmp(&b.started).then(a.record.cmp(&b.record)));
    for r in sorted {
        let d = &r.dose;
        w.write_record([
            subject_id.to_string(),
            r.record.clone(),
            r.started.clone(),
            r.programme_day.to_string(),
            r.trajectory.clone(),
            r.controller.clone(),
            r.trials_completed.to_string(),
            r.trials_planned.to_string(),
            r.status.to_string(),
            text(r.stop_cause.clone()),
            text(r.model.map(|m| m.to_string())),
            num(r.final_rmse_deg),
            num(r.best_rmse_deg),
            num(r.final_normalised_error),
            text(r.convergence_iteration.map(|i| i.to_string())),
            d.pulses.to_string(),
            num(Some(d.stimulation_s)),
            num(Some(d.mean_pulse_width_us)),
            num(Some(d.max_pulse_width_us)),
            num(Some(d.pulse_hz)),
            num(d.current_ma),
            d.phases.to_string(),
            num(d.charge_uc),
            text(r.fatigue.clone()),
            r.guard_episodes.to_string(),
            text(r.day_check.as_ref().map(|c| c.decision.to_string())),
            num(r.day_check.as_ref().and_then(|c| c.threshold_shift)),
            num(r.day_check.as_ref().and_then(|c| c.gain_shift)),
            text(r.protocol.clone()),
            num(r.probe_before_rmse_deg),
            num(r.probe_after_rmse_deg),
        ])?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| std::io::Error::other(e.to_string()))?;
    crate::files::atomic_write(out, &bytes, false)
}

/// Stimulation time (s of non-zero output) the records of `subject_id` under `root`
/// hold for the local calendar day of `now`: every session that started that day,
/// completed, stopped or interrupted (its samples count where its summary lags).
pub fn stimulation_on_day_s(
    root: &Path,
    subject_id: &str,
    now: jiff::Timestamp,
) -> Result<f64, RecordError> {
    let tz = jiff::tz::TimeZone::try_system().unwrap_or(jiff::tz::TimeZone::UTC);
    let day = now.to_zoned(tz.clone()).date();
    if !root.is_dir() {
        return Ok(0.0);
    }
    Ok(history(root, subject_id)?
        .iter()
        .filter(|r| {
            r.started
                .parse::<jiff::Timestamp>()
                .is_ok_and(|t| t.to_zoned(tz.clone()).date() == day)
        })
        .map(|r| r.dose.stimulation_s)
        .sum())
}
