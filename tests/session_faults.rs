//! Faults inside the host during a session (docs/SAFETY.md): a panic in any thread and
//! a record that can no longer be written both stop stimulation, are named as the stop
//! cause in the record (which stays parseable) and end the process non-zero. The panics
//! are raised here, in the session's own event sink: the shipped binary has no switch
//! that makes it panic.

use fes_ilc::session::events::StopCause;
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::path::Path;
use std::process::{Command, Output};

mod common;
use common::{only_record, small_model};

/// `fes-ilc run` on the simulated subject (as fast as the CPU allows), recorded.
fn run(records: &Path, iterations: &str, shell_prefix: &str) -> Output {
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
    c.output().unwrap()
}

/// Where the panic happens, at the 50th sample of the first trial.
#[derive(Clone, Copy, Debug)]
enum PanicIn {
    /// The control loop's own thread (the event sink runs on it).
    ControlLoop,
    /// A thread of its own, while the control loop goes on.
    OtherThread,
}

/// `run`'s session in this process, with the binary's panic hook (stop through the
/// process-wide stop first), and a panic where `at` says: the session stops, the record
/// names the panic, and the process knows it panicked (the binary then exits 101).
fn panic_stops_and_is_recorded(at: PanicIn) {
    use fes_ilc::session::SessionEvent;
    use fes_ilc::session::safety::{global, install_panic_hook_with, panicked};
    use fes_ilc::workflow::WorkflowEvent;
    // One panic at a time: the hook and the stop are the process's.
    static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let records = tmp.path().join("records");
    let model = small_model();
    let cli = <fes_ilc::cli::Cli as clap::Parser>::try_parse_from([
        "fes-ilc",
        "run",
        "--trial-s",
        "2",
        "--rest-s",
        "0",
        "--iterations",
        "3",
        "--json",
        "--model",
        model.to_str().unwrap(),
        "--record",
        records.to_str().unwrap(),
    ])
    .unwrap();
    let Some(fes_ilc::cli::Commands::Run(a)) = cli.command else {
        panic!("not a run");
    };
    let (params, _) = a.validate().unwrap();
    let m = fes_ilc::model::HammersteinModel::load(&model).unwrap();
    global().acknowledge();
    let hook = install_panic_hook_with(|c| global().trigger(c), || {});
    let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        fes_ilc::headless::run::run_session_with(
            &a,
            &params,
            &m,
            &a.gains(),
            &mut |ev| {
                if let WorkflowEvent::Session(SessionEvent::Sample {
                    iteration: 1,
                    k: 50,
                    ..
                }) = ev
                {
                    match at {
                        PanicIn::ControlLoop => panic!("test panic in the control loop"),
                        PanicIn::OtherThread => {
                            let _ = std::thread::spawn(|| panic!("test panic in a worker thread"))
                                .join();
                        }
                    }
                }
            },
            global(),
        )
    }));
    drop(hook);
    let stop = global().cause();
    global().acknowledge();
    assert!(
        panicked(),
        "{at:?}: the binary's exit status comes from here"
    );
    match at {
        PanicIn::ControlLoop => assert!(ran.is_err(), "the panic unwinds out of the session"),
        PanicIn::OtherThread => {
            let done = ran.expect("the control loop itself did not panic").unwrap();
            assert!(
                matches!(done.outcome.stopped, Some(StopCause::Panic { .. })),
                "{:?}",
                done.outcome.stopped
            );
        }
    }
    assert!(
        matches!(&stop, Some(StopCause::Panic { message }) if message.contains("test panic")),
        "the process-wide stop was triggered by the panic: {stop:?}"
    );
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Stopped, "{at:?}");
    match &rec.summary.stops[..] {
        [s] => match &s.cause {
            StopCause::Panic { message } => assert!(message.contains("test panic"), "{message}"),
            other => panic!("{at:?}: {other:?}"),
        },
        other => panic!("{at:?}: {other:?}"),
    }
    // Stopped in the first trial: nothing after the 50th sample's tick or two.
    assert!(
        rec.iterations.is_empty(),
        "{at:?}: {:?}",
        rec.iterations.len()
    );
    assert!(
        rec.samples.len() < 60,
        "{at:?}: {} samples",
        rec.samples.len()
    );
    assert!(rec.events.iter().any(|e| e["event"] == "stopped"));
}

#[test]
fn a_panic_in_the_control_loop_is_recorded_and_exits_non_zero() {
    panic_stops_and_is_recorded(PanicIn::ControlLoop);
}

#[test]
fn a_panic_in_another_thread_stops_the_session_and_exits_non_zero() {
    panic_stops_and_is_recorded(PanicIn::OtherThread);
}

/// The shipped binary has no switch that makes it panic: the variable an earlier
/// version obeyed does nothing now, the session completes.
#[test]
fn no_environment_variable_makes_the_binary_panic() {
    for where_ in ["engine", "thread"] {
        let tmp = tempfile::tempdir().unwrap();
        let records = tmp.path().join("records");
        let out = run(&records, "2", &format!("FES_ILC_TEST_PANIC={where_}"));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{where_}: {err}");
        assert!(!err.contains("panic"), "{where_}: {err}");
        let rec = SessionRecord::load(&only_record(&records)).unwrap();
        assert_eq!(rec.status, RecordStatus::Completed, "{where_}");
    }
}

/// The record's files may grow to 24 KiB (dash's `ulimit -f` counts 512-byte blocks):
/// a write past it fails (EFBIG) as on a full disk, also for root, who ignores a
/// read-only folder. SIGXFSZ is ignored so the write fails instead of killing.
#[test]
fn a_record_that_cannot_be_written_stops_the_session_at_once() {
    let tmp = tempfile::tempdir().unwrap();
    let records = tmp.path().join("records");
    let out = run(&records, "10", "trap '' XFSZ; ulimit -f 48;");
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
