//! A frozen angle in every stimulating phase, over a pty proxy between the host and
//! `fes-ilc emulate` (FSP/1): the board's clock keeps running but the ANGLE frames carry
//! the value they had when the freeze began. The calibration, the electrode check and a
//! trial that stays near the motor threshold must each stop (docs/SAFETY.md, "Frozen
//! angle"). Each test prints the time from the freeze to the STOP on the wire and the
//! highest width sent after the freeze (`--nocapture`).

use fes_ilc::device::fsp::{Frame, Msg};
use fes_ilc::profile::{ArmSide, ElectrodeCheckEntry, Profile, ProfileStore, Verdict};
use fes_ilc::session::events::StopCause;
use fes_ilc::session::record::SessionRecord;
use fes_ilc::session::sensor_watch::SensorFault;
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::common;
use common::proxy::{Proxy, ProxyLog, Rewrite};
use common::*;

/// Freeze every ANGLE frame once the host has sent a width above `from_us`.
fn freeze_angles_above(from_us: u16) -> Rewrite {
    let mut frozen: Option<i16> = None;
    Box::new(move |frame: &mut Frame, log: &ProxyLog| {
        if let Msg::Angle { angle_cdeg, .. } = &mut frame.msg
            && (frozen.is_some() || log.widest_set_us > from_us)
        {
            *angle_cdeg = *frozen.get_or_insert(*angle_cdeg);
            return true;
        }
        false
    })
}

/// (freeze → first STOP, highest width sent after the freeze).
fn freeze_to_stop(proxy: &Proxy) -> (Duration, u16) {
    let log = proxy.log.lock().unwrap();
    let fault_at = log.fault_at.expect("the angle was frozen");
    let stop_at = log
        .first_stop_after(fault_at)
        .expect("a STOP after the freeze");
    let top = log.sets_after(fault_at).into_iter().max().unwrap_or(0);
    (stop_at.duration_since(fault_at), top)
}

fn assert_frozen_cause(cause: &StopCause) {
    assert!(
        matches!(
            cause,
            StopCause::Sensor {
                fault: SensorFault::Frozen { .. } | SensorFault::NoResponse { .. }
            }
        ),
        "{cause:?}"
    );
}

#[test]
fn a_frozen_angle_in_the_calibration_stops_the_ramp() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    // Frozen at 121 µs, as the ramp passes it (the arm needs ~320 µs for the peak).
    let proxy = Proxy::spawn(&emu.path, freeze_angles_above(121));
    let records = tmp.path().join("records");
    let mut run = spawn_run(&proxy.path, &records, "1", &["--calibrate", "always"]);
    let st = wait_exit(&mut run, Duration::from_secs(90)).expect("run ends");
    let (out, err) = output_of(run);
    assert_eq!(st.code(), Some(2), "stopped: {err}\n{out}");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_frozen_cause(&rec.summary.stops[0].cause);
    assert!(rec.summary.calibration.is_none(), "no calibrated model");
    let (dt, top) = freeze_to_stop(&proxy);
    // With no electrode check the threshold is assumed (200 µs): the rule counts from
    // 300 µs and needs 1 s there (the old rule let the ramp run to 550 µs).
    assert!(top <= 360, "{top} µs after the freeze");
    eprintln!(
        "FSP/1 calibration, angle frozen at 121 µs → STOP after {dt:.2?}, highest width after the freeze {top} µs: {}",
        rec.summary.stops[0].message
    );
}

/// A profile on the proxy's port, zeroed by the script, with `checks` as its history.
fn script_through(
    rewrite: Rewrite,
    checks: Vec<ElectrodeCheckEntry>,
    steps: &str,
) -> (
    std::process::ExitStatus,
    String,
    Profile,
    Proxy,
    tempfile::TempDir,
) {
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let proxy = Proxy::spawn(&emu.path, rewrite);
    let (profiles, records) = (tmp.path().join("profiles"), tmp.path().join("records"));
    let mut p = Profile::new_sim("S-031", "stroke-1", ArmSide::Left).unwrap();
    p.set("device.stimulator", &format!("serial:{}", proxy.path))
        .unwrap();
    p.electrode_checks = checks;
    ProfileStore::new(&profiles).create(&p).unwrap();
    let file = tmp.path().join("bedside.toml");
    std::fs::write(
        &file,
        format!("profile = \"S-031\"\n[[step]]\nkind = \"zero\"\n{steps}"),
    )
    .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .arg("--profiles")
        .arg(&profiles)
        .arg("--records")
        .arg(&records)
        .arg("script")
        .arg(&file)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let st = wait_exit(&mut child, Duration::from_secs(90)).expect("script ends in time");
    let (_out, err) = output_of(child);
    let p = ProfileStore::new(&profiles).load("S-031").unwrap();
    drop(emu);
    (st, err, p, proxy, tmp)
}

#[test]
fn a_frozen_angle_in_the_electrode_check_stops_it_and_saves_nothing() {
    let _g = serial_lock();
    let (st, err, p, proxy, _tmp) = script_through(
        freeze_angles_above(41),
        vec![],
        "[[step]]\nkind = \"electrode_check\"\nramp_us_per_s = 40\n",
    );
    assert!(!st.success(), "{err}");
    assert!(err.contains("angle sensor"), "{err}");
    assert!(
        p.electrode_checks.is_empty(),
        "nothing saved: {:?}",
        p.electrode_checks
    );
    let (dt, top) = freeze_to_stop(&proxy);
    // The old check ramped on to its 600 µs cap and saved "no response".
    assert!(top <= 360, "{top} µs after the freeze");
    eprintln!(
        "FSP/1 electrode check, angle frozen at 41 µs → STOP after {dt:.2?}, highest width after the freeze {top} µs"
    );
}

#[test]
fn a_frozen_angle_in_a_trial_near_the_measured_threshold_stops() {
    let _g = serial_lock();
    // stroke-1's electrode-check threshold (3° rise); a bell:30 trial peaks at ~292 µs,
    // within 100 µs of it, which the old rule could not see.
    let check = ElectrodeCheckEntry {
        timestamp: "2026-01-01T00:00:00Z".into(),
        verdict: Verdict::Good,
        threshold_us: Some(192.0),
        gain_deg_per_100us: Some(9.0),
        note: None,
    };
    let (st, err, p, proxy, _tmp) = script_through(
        freeze_angles_above(50),
        vec![check],
        &format!(
            "[[step]]\nkind = \"model\"\npath = {:?}\n\
             [[step]]\nkind = \"session\"\ntrajectory = \"bell:30:1:0.4\"\n\
             iterations = 2\ntrial_s = 2\nrest_s = 0.5\ncalibrate = \"never\"\n",
            small_model().display().to_string()
        ),
    );
    assert!(!st.success(), "{err}");
    let rec = SessionRecord::load(std::path::Path::new(
        &p.last_session.as_ref().expect("a session record").path,
    ))
    .unwrap();
    assert_frozen_cause(&rec.summary.stops[0].cause);
    let (dt, top) = freeze_to_stop(&proxy);
    assert!(dt < Duration::from_secs(2), "{dt:?}");
    eprintln!(
        "FSP/1 bell:30 trial, threshold 192 µs, angle frozen from 50 µs → STOP after {dt:.2?}, highest width after the freeze {top} µs: {}",
        rec.summary.stops[0].message
    );
}
