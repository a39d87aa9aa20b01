//! Session records from synthetic SessionEvents: files, crash safety, reader, export, report.

use fes_ilc::profile::{ArmSide, Profile};
use fes_ilc::session::record::{
    RecordConfig, RecordStatus, RecordWriter, SAMPLES_HEADER, SessionRecord, writer_alive,
};
use fes_ilc::session::{SessionEvent, StopCause};
use fes_ilc::signal::{IterationMetrics, SessionSummary};
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common;
use common::run_ok;
use std::sync::Arc;

const N: usize = 300;

fn config() -> RecordConfig {
    let p = Profile::new_sim("SIM-U1", "unimpaired-1", ArmSide::Right).unwrap();
    let mut c = RecordConfig::from_profile(&p);
    c.seed = Some(7);
    c.iterations = 4;
    c.trial_s = N as f64 * 0.01;
    c.model_sha256 = Some("ab".repeat(32));
    c
}

fn desired() -> Vec<f64> {
    (1..=N)
        .map(|k| {
            let t = k as f64 * 0.01;
            50f64.to_radians() * (-(t - 1.5f64).powi(2) / (2.0 * 0.5f64.powi(2))).exp()
        })
        .collect()
}

/// Feed `iterations` trials (tracking improving each time) and return the metrics.
fn feed(w: &mut RecordWriter, iterations: usize, total: usize) -> Vec<IterationMetrics> {
    let yd = Arc::new(desired());
    let mut metrics = Vec::new();
    let mut t = 0.0;
    for it in 1..=iterations {
        w.on_event(&SessionEvent::TrialStarted {
            iteration: it,
            iterations: total,
            t_s: t,
            samples: N,
            desired_rad: yd.clone(),
        })
        .unwrap();
        let gain = 1.0 - 0.6f64.powi(it as i32);
        let mut y = Vec::new();
        for k in 1..=N {
            t += 0.01;
            let a = yd[k - 1] * gain;
            y.push(a);
            w.on_event(&SessionEvent::Sample {
                iteration: it,
                k,
                t_s: t,
                desired_rad: yd[k - 1],
                angle_rad: a,
                pulse_width_us: 150.0 + 300.0 * yd[k - 1] * gain,
                control_signal: yd[k - 1] * 0.5,
            })
            .unwrap();
        }
        let m = IterationMetrics::from_tracking(it, &yd, &y);
        w.on_event(&SessionEvent::TrialEnded {
            iteration: it,
            t_s: t,
            metrics: m,
        })
        .unwrap();
        w.on_event(&SessionEvent::ModelUpdated {
            iteration: it,
            t_s: t,
            update_ms: 12.5,
            beta: Some(0.4),
            note: "ok".into(),
        })
        .unwrap();
        w.on_event(&SessionEvent::Resting {
            iteration: it,
            t_s: t,
            remaining_s: 1.0,
        })
        .unwrap();
        metrics.push(m);
    }
    metrics
}

fn complete_record(root: &Path) -> PathBuf {
    let mut w = RecordWriter::create(root, &config()).unwrap();
    let m = feed(&mut w, 4, 4);
    w.on_event(&SessionEvent::Finished {
        t_s: 12.0,
        completed: true,
        summary: SessionSummary::from_iterations(&m),
    })
    .unwrap();
    w.finish().unwrap()
}

#[test]
fn records_complete_session_files() {
    let root = tempfile::tempdir().unwrap();
    let dir = complete_record(root.path());
    let name = dir.file_name().unwrap().to_str().unwrap();
    assert!(name.ends_with("Z_SIM-U1"), "{name}");
    assert_eq!(name.len(), "2026-12-13T01-23-45Z_SIM-U1".len());
    for f in [
        "config.toml",
        "samples.csv",
        "iterations.csv",
        "events.jsonl",
        "summary.json",
    ] {
        let p = dir.join(f);
        assert!(p.is_file(), "{f}");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            assert_eq!(
                std::fs::metadata(&p).unwrap().permissions().mode() & 0o777,
                0o600,
                "{f}"
            );
        }
    }
    let samples = std::fs::read_to_string(dir.join("samples.csv")).unwrap();
    assert_eq!(samples.lines().next().unwrap(), SAMPLES_HEADER);
    assert_eq!(samples.lines().count(), 1 + 4 * N);
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(cfg.contains(&format!(
        "software_version = \"{}\"",
        env!("CARGO_PKG_VERSION")
    )));
    assert!(
        cfg.contains("seed = 7") && cfg.contains("[profile]"),
        "{cfg}"
    );
    // events.jsonl: one JSON object per line, no 2400-number vectors.
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    for l in events.lines() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        assert!(v["event"].is_string());
        assert!(v.get("desired_rad").is_none());
    }
    assert!(events.contains("\"model_updated\""));
    assert!(!events.contains("\"resting\""));

    let r = SessionRecord::load(&dir).unwrap();
    assert_eq!(r.status, RecordStatus::Completed);
    assert_eq!(r.samples.len(), 4 * N);
    assert_eq!(r.iterations.len(), 4);
    assert_eq!(r.config.seed, Some(7));
    assert_eq!(r.config.profile.as_ref().unwrap().id, "SIM-U1");
    let s = r.session_summary().unwrap();
    assert_eq!(s.iterations, 4);
    assert!(s.final_rmse_deg < s.mean_rmse_deg);
    let last = r.samples.last().unwrap();
    assert_eq!((last.iteration, last.k), (4, N));
    assert!((r.iterations[0].mse_rad2 - r.metrics()[0].mse_rad2).abs() < 1e-15);
    assert!(!writer_alive(&dir));
}

#[test]
fn records_stopped_session() {
    let root = tempfile::tempdir().unwrap();
    let mut w = RecordWriter::create(root.path(), &config()).unwrap();
    feed(&mut w, 2, 4);
    w.on_event(&SessionEvent::Stopped {
        t_s: 6.5,
        cause: StopCause::RangeOfMotion {
            angle_deg: 125.0,
            min_deg: -10.0,
            max_deg: 120.0,
        },
    })
    .unwrap();
    // summary.json already says so before the session ends.
    let mid: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(w.dir().join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(mid["status"], "running");
    assert_eq!(mid["stops"].as_array().unwrap().len(), 1);
    w.on_event(&SessionEvent::Finished {
        t_s: 6.5,
        completed: false,
        summary: None,
    })
    .unwrap();
    let dir = w.finish().unwrap();
    let r = SessionRecord::load(&dir).unwrap();
    assert_eq!(r.status, RecordStatus::Stopped);
    assert_eq!(r.summary.iterations_completed, 2);
    assert!(r.summary.stops[0].message.contains("range of motion"));
    assert!(r.events.iter().any(|e| e["event"] == "stopped"));
    assert_eq!(r.session_summary().unwrap().iterations, 2);
}

#[test]
fn records_running_writer_and_crash() {
    let root = tempfile::tempdir().unwrap();
    let mut w = RecordWriter::create(root.path(), &config()).unwrap();
    let dir = w.dir().to_path_buf();
    feed(&mut w, 1, 4);
    // Mid-trial: 25 samples of iteration 2.
    for k in 1..=25 {
        w.on_event(&SessionEvent::Sample {
            iteration: 2,
            k,
            t_s: 3.0 + k as f64 * 0.01,
            desired_rad: 0.1,
            angle_rad: 0.05,
            pulse_width_us: 200.0,
            control_signal: 0.0,
        })
        .unwrap();
    }
    // While the writer lives the record reads as running, and every file parses;
    // at most the last 100 ms (< 10 samples) is still buffered.
    let r = SessionRecord::load(&dir).unwrap();
    assert_eq!(r.status, RecordStatus::Running);
    assert!(writer_alive(&dir));
    assert_eq!(r.samples.len(), N + 20);
    // A crash (kill -9): no destructor runs, the lock goes with the process. Simulate by
    // leaking the writer's buffers but releasing the lock: copy the files as they are
    // now to a folder no writer holds.
    let crashed = root.path().join("crashed");
    std::fs::create_dir(&crashed).unwrap();
    for f in [
        "config.toml",
        "samples.csv",
        "iterations.csv",
        "events.jsonl",
        "summary.json",
        ".writer.lock",
    ] {
        std::fs::copy(dir.join(f), crashed.join(f)).unwrap();
    }
    let r = SessionRecord::load(&crashed).unwrap();
    assert_eq!(r.summary.status, RecordStatus::Running);
    assert_eq!(r.status, RecordStatus::Interrupted);
    assert_eq!(r.samples.len(), N + 20);
    assert_eq!(r.iterations.len(), 1);
    // A writer dropped without finish marks its record interrupted.
    drop(w);
    let r = SessionRecord::load(&dir).unwrap();
    assert_eq!(r.summary.status, RecordStatus::Interrupted);
    assert_eq!(r.samples.len(), N + 25);
}

#[test]
fn records_tolerate_a_torn_last_line() {
    let root = tempfile::tempdir().unwrap();
    let dir = complete_record(root.path());
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(dir.join("samples.csv"))
        .unwrap();
    f.write_all(b"5,1,12.01,0.1").unwrap();
    let r = SessionRecord::load(&dir).unwrap();
    assert_eq!(r.samples.len(), 4 * N);
}

const BIN: &str = env!("CARGO_BIN_EXE_fes-ilc");

#[test]
fn records_cli_list_show_export_report() {
    let root = tempfile::tempdir().unwrap();
    let dir = complete_record(root.path());
    let out = Command::new(BIN)
        .args(["--records"])
        .arg(root.path())
        .args(["records", "list"])
        .output()
        .unwrap();
    let s = String::from_utf8(out.stdout).unwrap();
    assert!(out.status.success());
    assert!(
        s.contains("SIM-U1") && s.contains("completed") && s.contains("4/4"),
        "{s}"
    );

    let out = Command::new(BIN)
        .args(["records", "show"])
        .arg(&dir)
        .output()
        .unwrap();
    let s = String::from_utf8(out.stdout).unwrap();
    assert!(out.status.success());
    assert!(s.contains("final RMSE") && s.contains("converge"), "{s}");
    assert!(!s.contains("convergence not"), "reads as a sentence: {s}");

    let csv_path = root.path().join("export.csv");
    run_ok(
        Command::new(BIN)
            .args(["records", "export"])
            .arg(&dir)
            .arg("--out")
            .arg(&csv_path),
    );
    let mut rdr = csv::Reader::from_path(&csv_path).unwrap();
    let headers = rdr.headers().unwrap().clone();
    // 16 columns: trial_t_s and iteration_normalised_error joined later.
    assert_eq!(headers.len(), 16);
    assert_eq!(&headers[3], "iteration");
    let rows: Vec<csv::StringRecord> = rdr.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 4 * N);
    let r = SessionRecord::load(&dir).unwrap();
    let mse: f64 = rows[0][12].parse().unwrap();
    assert!((mse - r.iterations[0].mse_rad2).abs() < 1e-15);
    let e: f64 = rows[150][9].parse().unwrap();
    let want = r.samples[150].desired_deg - r.samples[150].angle_deg;
    assert!((e - want).abs() < 1e-9);

    run_ok(Command::new(BIN).args(["records", "report"]).arg(&dir));
    let svg = std::fs::read_to_string(dir.join("report.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("MSE per iteration"));
    assert!(svg.contains("final RMSE") && svg.contains("SIM-U1"));

    // Bad input: one line, exit 2.
    let out = Command::new(BIN)
        .args(["records", "show"])
        .arg(root.path().join("nope"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(
        String::from_utf8(out.stderr)
            .unwrap()
            .trim_end()
            .lines()
            .count(),
        1
    );
}

#[test]
fn records_report_for_a_partial_record() {
    if let Ok(d) = std::env::var("FES_ILC_KEEP_REPORT") {
        let dir = complete_record(Path::new(&d));
        fes_ilc::report::write_svg_report(&dir).unwrap();
    }
    let root = tempfile::tempdir().unwrap();
    let mut w = RecordWriter::create(root.path(), &config()).unwrap();
    feed(&mut w, 1, 4);
    let dir = w.finish().unwrap();
    let p = fes_ilc::report::write_svg_report(&dir).unwrap();
    assert!(p.ends_with("report.svg"));
}

/// A closed record has no lock file; a crashed writer's lock (its pid gone) and its
/// unfinished temporary files are taken over by the next reader, which says so and
/// marks the record interrupted.
#[test]
fn a_stale_writer_lock_is_taken_over_and_reported() {
    let root = tempfile::tempdir().unwrap();
    let done = complete_record(root.path());
    assert!(
        !done.join(".writer.lock").exists(),
        "a finished record keeps its lock file"
    );

    let mut w = RecordWriter::create(root.path(), &config()).unwrap();
    feed(&mut w, 1, 4);
    let dir = w.dir().to_path_buf();
    let crashed = root.path().join("crashed");
    std::fs::create_dir(&crashed).unwrap();
    for f in [
        "config.toml",
        "samples.csv",
        "iterations.csv",
        "events.jsonl",
        "summary.json",
        ".writer.lock",
    ] {
        std::fs::copy(dir.join(f), crashed.join(f)).unwrap();
    }
    std::fs::write(crashed.join(".fes-ilc-Ab12.tmp"), b"{\"sta").unwrap();
    // The writer's pid: a process that has exited.
    let mut child = Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let sp = crashed.join("summary.json");
    let mut s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&sp).unwrap()).unwrap();
    s["writer_pid"] = dead.into();
    std::fs::write(&sp, s.to_string()).unwrap();

    let out = run_ok(
        Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
            .args(["records", "show"])
            .arg(&crashed),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "its writer (pid {dead}) is gone: took over its stale lock"
        )) && err.contains("marked the record interrupted")
            && err.contains("removed 1 unfinished temporary file"),
        "{err}"
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("status      interrupted"));
    assert!(!crashed.join(".writer.lock").exists());
    assert!(!crashed.join(".fes-ilc-Ab12.tmp").exists());
    let r = SessionRecord::load(&crashed).unwrap();
    assert_eq!(r.summary.status, RecordStatus::Interrupted);
    // The live writer's own record is left alone.
    let out = run_ok(
        Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
            .args(["records", "show"])
            .arg(&dir),
    );
    assert!(String::from_utf8_lossy(&out.stderr).is_empty());
    assert!(dir.join(".writer.lock").exists());
    drop(w);
}
