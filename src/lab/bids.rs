//! Session records as a BIDS motion dataset (docs/FORMATS.md, "BIDS export"): one
//! `sub-` per subject, one `ses-` per session in the order they ran (the level BIDS
//! defines for visits with an intervention between them), one `run-` per trial.
//!
//! ```text
//! DIR/dataset_description.json  participants.tsv  participants.json  README
//! DIR/sub-<id>/ses-<n>/sub-<id>_ses-<n>_scans.tsv
//! DIR/sub-<id>/ses-<n>/motion/sub-<id>_ses-<n>_task-fesilc_tracksys-<sys>_run-<k>_motion.tsv
//!                                                              …_channels.tsv, …_motion.json
//! ```
//!
//! BIDS labels are letters and digits only: a profile id `SIM-S1` becomes `sub-SIMS1`
//! (participants.tsv keeps the id as fes-ilc knows it). Two ids that map to one label
//! are refused rather than merged.

use crate::files::atomic_write;
use crate::session::record::{SampleRow, SessionRecord};
use crate::signal::TS_S;
use serde_json::json;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The BIDS version the dataset follows (motion became part of BIDS in 1.9).
pub const BIDS_VERSION: &str = "1.9.0";
/// The task label of every trial.
pub const TASK: &str = "fesilc";
/// `(name, type, units, tracked point, description)` of the motion columns, in order.
pub const CHANNELS: [(&str, &str, &str, &str, &str); 4] = [
    (
        "measured_angle",
        "JNTANG",
        "deg",
        "elbow",
        "Elbow flexion angle measured by the angle sensor, zeroed at rest",
    ),
    (
        "desired_angle",
        "MISC",
        "deg",
        "elbow",
        "Elbow flexion angle the controller aimed at (the reference trajectory)",
    ),
    (
        "pulse_width",
        "MISC",
        "us",
        "n/a",
        "Stimulation pulse width sent to the biceps electrodes after the safety limiter",
    ),
    (
        "control_signal",
        "MISC",
        "n/a",
        "n/a",
        "The learning controller's own signal for this sample, before the recruitment model",
    ),
];

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BidsSummary {
    pub subjects: usize,
    pub sessions: usize,
    pub runs: usize,
}

/// A BIDS label from a profile id: its letters and digits.
pub fn label(id: &str) -> String {
    id.chars().filter(char::is_ascii_alphanumeric).collect()
}

/// The tracking system's label: the kind of angle sensor the session used.
fn tracksys(r: &SessionRecord) -> &'static str {
    let angle = r
        .config
        .profile
        .as_ref()
        .and_then(|p| p.device.angle.as_ref());
    match angle {
        Some(crate::device::AngleSpec::Lsl { .. }) => "lsl",
        Some(_) => "goniometer",
        None if r
            .config
            .device
            .parse::<crate::device::DeviceSpec>()
            .is_ok_and(|d| d.is_sim()) =>
        {
            "simulated"
        }
        None => "goniometer",
    }
}

/// Write `records` (any order) as a BIDS dataset into `dir`.
pub fn export(records: &[SessionRecord], dir: &Path) -> anyhow::Result<BidsSummary> {
    let mut by_subject: BTreeMap<String, (String, Vec<&SessionRecord>)> = BTreeMap::new();
    for r in records {
        let id = &r.config.subject_id;
        let l = label(id);
        anyhow::ensure!(
            !l.is_empty(),
            "subject id '{id}' has no letter or digit for a BIDS label"
        );
        let e = by_subject
            .entry(l.clone())
            .or_insert_with(|| (id.clone(), Vec::new()));
        anyhow::ensure!(
            &e.0 == id,
            "subject ids '{}' and '{id}' both become sub-{l}: export them one profile at a time (--profile)",
            e.0
        );
        e.1.push(r);
    }
    std::fs::create_dir_all(dir)?;
    let write = |rel: PathBuf, text: String| -> anyhow::Result<()> {
        let p = dir.join(rel);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent)?;
        }
        atomic_write(&p, text.as_bytes(), false)
            .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
    };
    write(
        "dataset_description.json".into(),
        pretty(&json!({
            "Name": "fes-ilc sessions: FES of the biceps with iterative learning control",
            "BIDSVersion": BIDS_VERSION,
            "DatasetType": "raw",
            "GeneratedBy": [{
                "Name": "fes-ilc",
                "Version": env!("CARGO_PKG_VERSION"),
                "Description": "records export --bids",
            }],
        })),
    )?;
    write("README".into(), README.to_string())?;
    let mut participants = String::from("participant_id\tfes_ilc_id\tarm\tsessions\n");
    let mut summary = BidsSummary {
        subjects: by_subject.len(),
        sessions: 0,
        runs: 0,
    };
    for (l, (id, mut recs)) in by_subject {
        recs.sort_by(|a, b| a.config.started.cmp(&b.config.started));
        let arm = recs
            .iter()
            .find_map(|r| r.config.profile.as_ref().map(|p| p.arm.to_string()))
            .unwrap_or_else(|| "n/a".into());
        let _ = writeln!(participants, "sub-{l}\t{id}\t{arm}\t{}", recs.len());
        let mut sessions = String::from("session_id");
        for (name, _, _, _) in SESSION_COLUMNS {
            sessions.push('\t');
            sessions.push_str(name);
        }
        sessions.push('\n');
        for (n, r) in recs.iter().enumerate() {
            let ses = format!("ses-{}", n + 1);
            let base = PathBuf::from(format!("sub-{l}")).join(&ses);
            let mut scans = String::from("filename\tacq_time");
            for (name, _, _) in SCAN_COLUMNS {
                scans.push('\t');
                scans.push_str(name);
            }
            scans.push('\n');
            let _ = writeln!(
                sessions,
                "{ses}\t{}",
                SESSION_COLUMNS.map(|(_, _, _, f)| f(r)).join("\t")
            );
            let sys = tracksys(r);
            for (run, it) in trials(r) {
                let stem = format!("sub-{l}_{ses}_task-{TASK}_tracksys-{sys}_run-{run}");
                let rows: Vec<&SampleRow> =
                    r.samples.iter().filter(|s| s.iteration == it).collect();
                write(
                    base.join("motion").join(format!("{stem}_motion.tsv")),
                    motion_tsv(&rows),
                )?;
                write(
                    base.join("motion").join(format!("{stem}_channels.tsv")),
                    channels_tsv(),
                )?;
                write(
                    base.join("motion").join(format!("{stem}_motion.json")),
                    pretty(&sidecar(r, it, rows.len(), sys)),
                )?;
                let acq = acq_time(&r.config.started, rows.first().map_or(0.0, |s| s.t_s));
                let m = r.iterations.iter().find(|m| m.iteration == it);
                let metric = |f: fn(&crate::session::record::IterationRow) -> f64| opt(m.map(f));
                let _ = writeln!(
                    scans,
                    "motion/{stem}_motion.tsv\t{acq}\t{it}\t{}\t{}\t{}",
                    metric(|m| m.rmse_deg),
                    metric(|m| m.max_abs_error_deg),
                    metric(|m| m.normalised_error)
                );
                summary.runs += 1;
            }
            write(base.join(format!("sub-{l}_{ses}_scans.tsv")), scans)?;
            write(
                base.join(format!("sub-{l}_{ses}_scans.json")),
                pretty(&dictionary(SCAN_COLUMNS)),
            )?;
            summary.sessions += 1;
        }
        let sub = PathBuf::from(format!("sub-{l}"));
        write(sub.join(format!("sub-{l}_sessions.tsv")), sessions)?;
        write(
            sub.join(format!("sub-{l}_sessions.json")),
            pretty(&dictionary(SESSION_COLUMNS.map(|(n, d, u, _)| (n, d, u)))),
        )?;
    }
    write("participants.tsv".into(), participants)?;
    write(
        "participants.json".into(),
        pretty(&json!({
            "fes_ilc_id": {"Description": "The pseudonymous profile id in fes-ilc (never a name)"},
            "arm": {"Description": "The stimulated arm", "Levels": {"left": "left arm", "right": "right arm"}},
            "sessions": {"Description": "Sessions exported for this participant"},
        })),
    )?;
    Ok(summary)
}

const README: &str = "Sessions of functional electrical stimulation of the biceps, \
controlled by iterative learning control, exported by fes-ilc (records export --bids).\n\n\
Each ses- is one session in the order they ran; each run- is one trial of it, sampled \
at 100 Hz. The measured elbow angle is a joint-angle channel; the desired angle, the \
stimulation pulse width and the controller's signal are described in the channels files.\n";

/// Trial numbers with samples, as (run, iteration).
fn trials(r: &SessionRecord) -> Vec<(usize, usize)> {
    let mut its: Vec<usize> = r.samples.iter().map(|s| s.iteration).collect();
    its.dedup();
    its.sort_unstable();
    its.dedup();
    its.into_iter()
        .enumerate()
        .map(|(i, it)| (i + 1, it))
        .collect()
}

fn cell(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        "n/a".into()
    }
}

/// Motion data have no header: the columns are the channels file's rows, in order.
fn motion_tsv(rows: &[&SampleRow]) -> String {
    let mut out = String::new();
    for s in rows {
        let _ = writeln!(
            out,
            "{}\t{}\t{}\t{}",
            cell(s.angle_deg),
            cell(s.desired_deg),
            cell(s.pulse_width_us),
            cell(s.control_signal)
        );
    }
    out
}

fn channels_tsv() -> String {
    let mut out = String::from("name\tcomponent\ttype\ttracked_point\tunits\tdescription\n");
    for (name, kind, units, point, what) in CHANNELS {
        let _ = writeln!(out, "{name}\tn/a\t{kind}\t{point}\t{units}\t{what}");
    }
    out
}

fn sidecar(r: &SessionRecord, it: usize, n: usize, sys: &str) -> serde_json::Value {
    let c = &r.config;
    json!({
        "TaskName": TASK,
        "TaskDescription": format!(
            "Elbow flexion driven by electrical stimulation of the biceps brachii: trial {it} of {} with the {} controller, following the trajectory {}. The stimulation of the session is in the subject's sessions.tsv, the trial's tracking error in the session's scans.tsv.",
            c.iterations, c.controller, c.trajectory
        ),
        "SamplingFrequency": 1.0 / TS_S,
        "TrackingSystemName": sys,
        "Manufacturer": "fes-ilc",
        "ManufacturersModelName": c.device,
        "SoftwareVersions": c.software_version,
        "SoftwareFilters": "n/a",
        "MotionChannelCount": CHANNELS.len(),
        "JNTANGChannelCount": 1,
        "MISCChannelCount": 3,
        "RecordingDuration": n as f64 * TS_S,
        "RecordingType": "continuous",
        "TrackedPointsCount": 1,
        "SubjectArtefactDescription": "n/a",
        "MissingValues": "n/a",
    })
}

/// The columns of a subject's `sessions.tsv` after `session_id`: (name, description,
/// units), and how a record fills them.
type SessionColumn = (
    &'static str,
    &'static str,
    &'static str,
    fn(&SessionRecord) -> String,
);

const SESSION_COLUMNS: [SessionColumn; 13] = [
    ("acq_time", "When the session started (UTC)", "", |r| {
        acq_time(&r.config.started, 0.0)
    }),
    (
        "fes_ilc_record",
        "The fes-ilc record folder of the session",
        "",
        |r| {
            r.dir
                .file_name()
                .map_or("n/a".into(), |n| n.to_string_lossy().into_owned())
        },
    ),
    (
        "status",
        "completed, stopped (a safety or emergency stop) or interrupted",
        "",
        |r| r.status.to_string(),
    ),
    (
        "device",
        "The stimulator (sim: the simulated subject)",
        "",
        |r| r.config.device.clone(),
    ),
    ("controller", "The iterative learning controller", "", |r| {
        r.config.controller.clone()
    }),
    (
        "trajectory",
        "The desired elbow angle trajectory",
        "",
        |r| r.config.trajectory.clone(),
    ),
    ("iterations", "Trials the session planned", "", |r| {
        r.config.iterations.to_string()
    }),
    ("max_pw_us", "Maximum stimulation pulse width", "us", |r| {
        opt(r
            .config
            .profile
            .as_ref()
            .map(|p| f64::from(p.stimulation.max_pw_us)))
    }),
    (
        "rate_limit_us_per_sample",
        "Largest pulse width change from one sample to the next",
        "us",
        |r| {
            opt(r
                .config
                .profile
                .as_ref()
                .map(|p| p.stimulation.rate_limit_us_per_sample))
        },
    ),
    (
        "current_ma",
        "Stimulation current, where the stimulator takes one",
        "mA",
        |r| {
            opt(r
                .config
                .profile
                .as_ref()
                .and_then(|p| p.stimulation.current_ma))
        },
    ),
    (
        "frequency_hz",
        "Stimulation pulse frequency, where the stimulator takes one",
        "Hz",
        |r| {
            opt(r
                .config
                .profile
                .as_ref()
                .and_then(|p| p.stimulation.frequency_hz))
        },
    ),
    (
        "rom_min_deg",
        "Lower end of the allowed range of motion",
        "deg",
        |r| opt(r.config.profile.as_ref().map(|p| p.range_of_motion.min_deg)),
    ),
    (
        "rom_max_deg",
        "Upper end of the allowed range of motion",
        "deg",
        |r| opt(r.config.profile.as_ref().map(|p| p.range_of_motion.max_deg)),
    ),
];

/// The columns of a session's `scans.tsv` after `filename` and `acq_time`.
const SCAN_COLUMNS: [(&str, &str, &str); 4] = [
    (
        "iteration",
        "The trial's number in the session (its run- label)",
        "",
    ),
    (
        "rmse_deg",
        "Root-mean-square tracking error of the trial",
        "deg",
    ),
    (
        "max_abs_error_deg",
        "Largest absolute tracking error of the trial",
        "deg",
    ),
    (
        "normalised_error",
        "Tracking error relative to the desired trajectory",
        "",
    ),
];

fn opt(x: Option<f64>) -> String {
    x.map_or_else(|| "n/a".into(), cell)
}

/// A data dictionary for a TSV file's columns.
fn dictionary<'a>(
    cols: impl IntoIterator<Item = (&'a str, &'a str, &'a str)>,
) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for (name, what, units) in cols {
        let mut d = serde_json::Map::new();
        d.insert("Description".into(), what.into());
        if !units.is_empty() {
            d.insert("Units".into(), units.into());
        }
        m.insert(name.to_string(), d.into());
    }
    m.into()
}

/// `acq_time` of a trial: the session's start (RFC 3339 UTC) plus the trial's first
/// sample time, as BIDS writes it (`YYYY-MM-DDThh:mm:ss`).
fn acq_time(started: &str, offset_s: f64) -> String {
    let offset = jiff::SignedDuration::from_millis((offset_s.max(0.0) * 1000.0) as i64);
    started
        .parse::<jiff::Timestamp>()
        .and_then(|t| t.checked_add(offset))
        .map(|t| {
            let t = t.to_zoned(jiff::tz::TimeZone::UTC);
            format!("{}.{:03}", t.strftime("%Y-%m-%dT%H:%M:%S"), t.millisecond())
        })
        .unwrap_or_else(|_| "n/a".into())
}

fn pretty(v: &serde_json::Value) -> String {
    let mut s = serde_json::to_string_pretty(v).unwrap_or_default();
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    #[test]
    fn acq_time_is_the_start_plus_the_offset_in_utc_to_the_millisecond() {
        assert_eq!(
            super::acq_time("2026-03-01T09:15:00Z", 12.345),
            "2026-03-01T09:15:12.345"
        );
        assert_eq!(
            super::acq_time("2026-03-01T23:59:59.5Z", 0.75),
            "2026-03-02T00:00:00.250"
        );
        assert_eq!(super::acq_time("not a time", 1.0), "n/a");
    }
}
