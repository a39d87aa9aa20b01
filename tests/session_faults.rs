//! Faults inside the host during a session (docs/SAFETY.md): a panic in any thread and
//! a record that can no longer be written both stop stimulation, are named as the stop
//! cause in the record (which stays parseable) and end the process non-zero.

use fes_ilc::session::events::StopCause;
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::path::Path;
use std::process::{Command, Output};

mod common;
use common::{only_record, small_model};

/// `fes-ilc run` on the simulated subject (as fast as the CPU allows), recorded.
fn run(records: &Path, iterations: &str, env: &[(&str, &str)], shell_prefix: &str) -> Output {
    let model = small_model();
    let args = [
        "run",
        "--trial-s",
        "2",
        "--rest-s",
        "0",
        "--iterations",
        iterations,
        "--json",
        "--model",
        model.to_str().unwrap(),
        "--record",
        records.to_str().unwrap(),
    ];
    let mut c = Command::new("sh");
    c.arg("-c")
        .arg(format!("{shell_prefix} exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_fes-ilc"))
        .args(args)
        .env("FES_ILC_MODELS", common::models_dir());
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

fn panic_stops_and_is_recorded(where_: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let records = tmp.path().join("records");
    let out = run(&records, "3", &[("FES_ILC_TEST_PANIC", where_)], "");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(101), "{where_}: {err}");
    assert!(err.contains("test panic"), "{err}");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Stopped, "{where_}");
    match &rec.summary.stops[..] {
        [s] => match &s.cause {
            StopCause::Panic { message } => assert!(message.contains("test panic"), "{message}"),
            other => panic!("{where_}: {other:?}"),
        },
        other => panic!("{where_}: {other:?}"),
    }
    // Stopped in the first trial: nothing after the 50th sample's tick or two.
    assert!(
        rec.iterations.is_empty(),
        "{where_}: {:?}",
        rec.iterations.len()
    );
    assert!(
        rec.samples.len() < 60,
        "{where_}: {} samples",
        rec.samples.len()
    );
    assert!(rec.events.iter().any(|e| e["event"] == "stopped"));
}

#[test]
fn a_panic_in_the_control_loop_is_recorded_and_exits_non_zero() {
    panic_stops_and_is_recorded("engine");
}

#[test]
fn a_panic_in_another_thread_stops_the_session_and_exits_non_zero() {
    panic_stops_and_is_recorded("thread");
}

/// The record's files may grow to 24 KiB (dash's `ulimit -f` counts 512-byte blocks):
/// a write past it fails (EFBIG) as on a full disk, also for root, who ignores a
/// read-only folder. SIGXFSZ is ignored so the write fails instead of killing.
#[test]
fn a_record_that_cannot_be_written_stops_the_session_at_once() {
    let tmp = tempfile::tempdir().unwrap();
    let records = tmp.path().join("records");
    let out = run(&records, "10", &[], "trap '' XFSZ; ulimit -f 48;");
    let (stdout, err) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert_eq!(out.status.code(), Some(2), "{err}\n{stdout}");
    // The JSON stream says why, as a stop event.
    let stop = stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["event"] == "stopped")
        .unwrap_or_else(|| panic!("no stopped event: {stdout}"));
    assert_eq!(stop["cause"]["cause"], "record_failed", "{stop}");
    assert!(err.contains("record"), "{err}");
    // The record parses and names the reason; the session did not go on.
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Stopped);
    assert!(
        matches!(
            rec.summary.stops.last().map(|s| &s.cause),
            Some(StopCause::RecordFailed { .. })
        ),
        "{:?}",
        rec.summary.stops
    );
    let size = std::fs::metadata(rec.dir.join("samples.csv"))
        .unwrap()
        .len();
    assert!(size <= 48 * 512, "{size}");
    // 10 trials of 200 samples would be ~80 KiB: stopped within the limit's trial.
    assert!(rec.iterations.len() < 10, "{}", rec.iterations.len());
    let samples_per_trial = 200;
    assert!(
        rec.samples.len() < (rec.iterations.len() + 1) * samples_per_trial,
        "{} samples after {} iterations",
        rec.samples.len(),
        rec.iterations.len()
    );
}
