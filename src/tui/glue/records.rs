//! Records for the TUI: a record as a replay, the record list, and the answers of the
//! front end's command thread (record list, replay loading, device list, CSV export).

use super::profiles::device_choices;
use crate::session::record::{RecordSummary, SessionRecord, list_records};
use crate::tui::app::{ReplayView, TrialTrace, UiCommand};
use crate::tui::update::Msg;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A record read back from disk as a replay: one trace per iteration (a trial cut short
/// by a stop included, without metrics).
pub fn replay_from_record(rec: &SessionRecord) -> ReplayView {
    let ts = crate::signal::TS_S;
    let mut trials: Vec<TrialTrace> = Vec::new();
    let mut desired: Vec<(f64, f64)> = Vec::new();
    for s in &rec.samples {
        if trials.last().map(|t| t.iteration) != Some(s.iteration) {
            if let Some(t) = trials.last_mut() {
                t.desired_deg = Arc::new(std::mem::take(&mut desired));
            }
            trials.push(TrialTrace {
                iteration: s.iteration,
                ..TrialTrace::default()
            });
        }
        let t = s.k as f64 * ts;
        let cur = trials.last_mut().expect("pushed above");
        desired.push((t, s.desired_deg));
        cur.measured_deg.push((t, s.angle_deg));
        cur.pw_us.push((t, s.pulse_width_us));
    }
    if let Some(t) = trials.last_mut() {
        t.desired_deg = Arc::new(desired);
    }
    for t in &mut trials {
        t.metrics = rec
            .iterations
            .iter()
            .find(|r| r.iteration == t.iteration)
            .map(|r| r.metrics());
    }
    let name = rec
        .dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| rec.dir.display().to_string());
    ReplayView {
        source: format!("{name} ({})", rec.status),
        trials,
        index: 0,
    }
}

/// One line per record folder for the record list: start, subject, status, iterations.
pub fn record_label(dir: &Path) -> String {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    match std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<RecordSummary>(&t).ok())
    {
        Some(s) => format!(
            "{} · {} · {} · {}/{} it.",
            s.started, s.subject_id, s.status, s.iterations_completed, s.iterations_planned
        ),
        None => format!("{name} (unreadable summary)"),
    }
}

/// Where the Summary's export writes the CSV of the record in `dir`: beside the record,
/// `NAME.csv` in the records folder (`NAME-2.csv` … when that exists) — records are
/// never modified and an earlier export is never overwritten, the rule of
/// `fes-ilc records export`, which writes to the `--out` chosen.
pub fn export_path(dir: &Path) -> PathBuf {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "record".into());
    let parent = dir.parent().unwrap_or(Path::new("."));
    let mut out = parent.join(format!("{name}.csv"));
    let mut n = 2;
    while out.exists() {
        out = parent.join(format!("{name}-{n}.csv"));
        n += 1;
    }
    out
}

/// Write the record in `dir` as one tidy CSV at [`export_path`], as
/// `fes-ilc records export RECORD --out FILE` does (the same refusal to write inside a
/// record). Returns the file written.
pub fn export_record(dir: &Path) -> Result<PathBuf, String> {
    let rec = SessionRecord::load(dir).map_err(|e| e.to_string())?;
    let out = export_path(dir);
    crate::headless::overwrite::check_output(&out, &[], &[dir], false)
        .map_err(|e| format!("{e:#}"))?;
    crate::headless::records_cmd::export_csv(&rec, &out).map_err(|e| format!("{e:#}"))?;
    Ok(out)
}

/// What the command thread answers itself: the record list and replay of
/// [`UiCommand::ListRecords`] / [`UiCommand::OpenRecord`], the device list of
/// [`UiCommand::ListDevices`], the file of [`UiCommand::ExportCsv`].
pub fn answer(c: &UiCommand, root: Option<&Path>) -> Option<Msg> {
    match c {
        UiCommand::ListDevices => Some(Msg::Devices(device_choices())),
        UiCommand::ListRecords => {
            let Some(root) = root else {
                return Some(Msg::Records {
                    labels: vec![],
                    values: vec![],
                });
            };
            Some(match list_records(root) {
                Ok(dirs) => {
                    let dirs: Vec<PathBuf> = dirs.into_iter().take(100).collect();
                    Msg::Records {
                        labels: dirs.iter().map(|d| record_label(d)).collect(),
                        values: dirs.iter().map(|d| d.display().to_string()).collect(),
                    }
                }
                Err(e) => Msg::Error(format!("{}: {e}", root.display())),
            })
        }
        UiCommand::OpenRecord(path) => Some(match SessionRecord::load(Path::new(path)) {
            Ok(rec) => {
                let r = replay_from_record(&rec);
                if r.trials.is_empty() {
                    Msg::Error(format!("{path}: no samples to replay"))
                } else {
                    Msg::Replay(r)
                }
            }
            Err(e) => Msg::Error(e.to_string()),
        }),
        UiCommand::OpenHistory(id) => Some(match root {
            None => Msg::Error("no records directory: no history to show".into()),
            Some(root) => match crate::session::record::history::history(root, id) {
                Ok(rows) => Msg::History(crate::tui::app::HistoryView {
                    profile: id.clone(),
                    rows,
                    selected: 0,
                }),
                Err(e) => Msg::Error(e.to_string()),
            },
        }),
        UiCommand::ExportCsv(dir) => Some(Msg::Exported(
            export_record(Path::new(dir)).map(|p| p.display().to_string()),
        )),
        _ => None,
    }
}
