//! `fes-ilc run --device serial:PATH` against `fes-ilc emulate` (FSP/1 on a pty), in real
//! time: a whole recorded session, SIGINT / SIGTERM / SIGHUP putting a STOP on the wire,
//! and the emulator going away mid-session.

use fes_ilc::session::events::StopCause;
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::time::{Duration, Instant};

use crate::common;
use common::*;

#[test]
fn ten_iterations_over_serial_complete_and_are_recorded() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let records = tmp.path().join("records");
    let t0 = Instant::now();
    let mut run = spawn_run(&emu.path, &records, "10", &[]);
    let st = wait_exit(&mut run, Duration::from_secs(55)).expect("session ends in time");
    let (out, err) = output_of(run);
    assert!(st.success(), "{err}");
    let secs = t0.elapsed().as_secs_f64();
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["completed"], true);
    assert_eq!(summary["iterations"], 10);
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed);
    assert_eq!(rec.config.device, format!("serial:{}", emu.path));
    assert_eq!(rec.iterations.len(), 10);
    assert_eq!(rec.samples.len(), 10 * 200);
    assert!(rec.summary.stops.is_empty());
    let peak = rec
        .samples
        .iter()
        .map(|s| s.pulse_width_us)
        .fold(0.0, f64::max);
    assert!(peak > 100.0, "the session stimulated: peak {peak} µs");
    // (Tracking quality is not the point here: the small model is of another subject.)
    let final_rmse = rec.iterations[9].rmse_deg;
    assert!(final_rmse.is_finite());
    // The board ends at zero output, disarmed.
    let (pw, state, line) = read_status(&emu.status).unwrap();
    assert_eq!((pw, state.as_str()), (0, "idle"), "{line}");
    eprintln!(
        "serial session: 10 × 200 samples in {secs:.1} s, peak {peak:.0} µs, RMSE {:.2}° → {final_rmse:.2}°",
        rec.iterations[0].rmse_deg
    );
}

#[test]
fn signals_put_a_stop_on_the_wire_and_leave_the_board_at_zero() {
    let _g = serial_lock();
    for (sig, name) in [
        (libc::SIGINT, "SIGINT"),
        (libc::SIGTERM, "SIGTERM"),
        (libc::SIGHUP, "SIGHUP"),
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let emu = spawn_emulator(tmp.path());
        // Hold the slave open: the host's exit must not look like a hang-up, so only a
        // STOP frame (state idle) or the watchdog (state faulted) can zero the output.
        let _keep = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&emu.path)
            .unwrap();
        let records = tmp.path().join("records");
        let mut run = spawn_run(&emu.path, &records, "3", &[]);
        wait_status(&emu.status, Duration::from_secs(20), |pw, st| {
            st == "armed" && pw > 20
        })
        .unwrap_or_else(|| panic!("{name}: the trial stimulates"));
        unsafe { libc::kill(run.id() as i32, sig) };
        let t_sig = Instant::now();
        let line = wait_status(&emu.status, Duration::from_secs(2), |pw, _| pw == 0)
            .unwrap_or_else(|| panic!("{name}: output zero"));
        let dt = t_sig.elapsed();
        assert!(line.contains("state=idle"), "{name}: STOP disarms: {line}");
        assert!(
            line.contains("last_fault=none"),
            "{name}: not the watchdog: {line}"
        );
        assert!(dt < Duration::from_millis(100), "{name}: zero after {dt:?}");
        let st = wait_exit(&mut run, Duration::from_secs(10)).expect("run exits");
        let (out, err) = output_of(run);
        assert_eq!(st.code(), Some(2), "{name}: {err}");
        assert!(err.contains(&format!("stopped by signal {name}")), "{err}");
        let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
        assert_eq!(summary["completed"], false);
        assert_eq!(summary["stopped"], format!("stopped by signal {name}"));
        let rec = SessionRecord::load(&only_record(&records)).unwrap();
        assert_eq!(rec.status, RecordStatus::Stopped, "{name}");
        assert_eq!(
            rec.summary.stops[0].cause,
            StopCause::Signal { name: name.into() }
        );
        let (pw, state, line) = read_status(&emu.status).unwrap();
        assert_eq!(pw, 0, "{line}");
        assert_ne!(state, "armed", "{line}");
        eprintln!("{name}: board at 0 µs, idle, {dt:?} after the signal");
    }
}

#[test]
fn closing_the_emulator_mid_session_stops_the_host() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let records = tmp.path().join("records");
    let mut run = spawn_run(&emu.path, &records, "3", &[]);
    wait_status(&emu.status, Duration::from_secs(20), |pw, st| {
        st == "armed" && pw > 20
    })
    .expect("the trial stimulates");
    unsafe { libc::kill(emu.child.id() as i32, libc::SIGTERM) };
    let t = Instant::now();
    let st = wait_exit(&mut run, Duration::from_secs(10)).expect("the host stops by itself");
    let dt = t.elapsed();
    let (out, err) = output_of(run);
    assert_eq!(st.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("session stopped:"), "{err}");
    assert!(
        err.contains("disconnected") || err.contains("silent"),
        "a clear cause: {err}"
    );
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["completed"], false);
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Stopped);
    assert_eq!(rec.summary.stops.len(), 1);
    let (pw, _, line) = read_status(&emu.status).unwrap();
    assert_eq!(pw, 0, "{line}");
    assert!(line.contains("running=0"), "{line}");
    eprintln!("emulator closed: host stopped after {dt:?}: {}", err.trim());
}

#[test]
fn a_signal_during_the_calibration_stops_it_and_the_record_says_so() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let records = tmp.path().join("records");
    let mut run = spawn_run(&emu.path, &records, "3", &["--calibrate", "always"]);
    // The calibration ramp starts from 0 µs; stop it once it stimulates.
    wait_status(&emu.status, Duration::from_secs(20), |pw, st| {
        st == "armed" && pw > 20
    })
    .expect("the calibration stimulates");
    unsafe { libc::kill(run.id() as i32, libc::SIGTERM) };
    let line =
        wait_status(&emu.status, Duration::from_secs(2), |pw, _| pw == 0).expect("output zero");
    assert!(line.contains("state=idle"), "STOP disarms: {line}");
    let st = wait_exit(&mut run, Duration::from_secs(10)).expect("run exits");
    let (out, err) = output_of(run);
    assert_eq!(st.code(), Some(2), "{err}");
    assert!(err.contains("stopped by signal SIGTERM"), "{err}");
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["completed"], false, "{out}");
    assert_eq!(summary["iterations"], 0);
    let dir = only_record(&records);
    let rec = SessionRecord::load(&dir).unwrap();
    assert_eq!(rec.status, RecordStatus::Stopped);
    assert_eq!(
        rec.summary.stops[0].cause,
        StopCause::Signal {
            name: "SIGTERM".into()
        }
    );
    assert!(rec.samples.is_empty(), "no ILC trial ran");
    let cal = std::fs::read_to_string(dir.join("calibration.csv")).unwrap();
    assert!(
        cal.lines().count() > 10,
        "the calibration's samples are kept"
    );
}
