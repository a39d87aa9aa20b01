//! `fes-ilc script` on hardware: a profile whose device is `serial:PATH`, run against
//! `fes-ilc emulate` in real time — zeroing, electrode check and a short session over
//! FSP/1, results written back to the profile.

#![allow(dead_code)] // helpers shared (by copy) with run_serial_session.rs

use fes_ilc::profile::{ArmSide, Profile, ProfileStore, Verdict};
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common;
use common::*;

#[test]
fn script_over_serial_zeroes_checks_and_runs_a_session() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let (profiles, records) = (tmp.path().join("profiles"), tmp.path().join("records"));
    let mut p = Profile::new_sim("S-017", "stroke-1", ArmSide::Left).unwrap();
    p.set("device.stimulator", &format!("serial:{}", emu.path))
        .unwrap();
    ProfileStore::new(&profiles).create(&p).unwrap();
    let file = tmp.path().join("bedside.toml");
    std::fs::write(
        &file,
        format!(
            "profile = \"S-017\"\n\
             [[step]]\nkind = \"zero\"\n\
             [[step]]\nkind = \"electrode_check\"\nramp_us_per_s = 100\n\
             [[step]]\nkind = \"model\"\npath = {:?}\n\
             [[step]]\nkind = \"session\"\ntrajectory = \"bell:30:1:0.4\"\n\
             iterations = 3\ntrial_s = 2\nrest_s = 0.5\ncalibrate = \"never\"\n",
            small_model().display().to_string()
        ),
    )
    .unwrap();
    let t0 = Instant::now();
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
    let st = wait_exit(&mut child, Duration::from_secs(55)).expect("script ends in time");
    let out = child.wait_with_output().unwrap();
    assert!(st.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let summary = lines.last().unwrap();
    assert_eq!(summary["completed"], true, "{summary}");
    assert_eq!(summary["device"], format!("serial:{}", emu.path));

    let p = ProfileStore::new(&profiles).load("S-017").unwrap();
    let z = p.zero.as_ref().unwrap();
    assert!(z.rate_hz.unwrap() >= 95.0, "{z:?}");
    assert_eq!(p.electrode_checks.len(), 1);
    let check = &p.electrode_checks[0];
    assert_ne!(check.verdict, Verdict::NoResponse, "{check:?}");
    let rec = SessionRecord::load(Path::new(&p.last_session.as_ref().unwrap().path)).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed);
    assert_eq!(rec.samples.len(), 3 * 200);
    assert_eq!(rec.config.device, format!("serial:{}", emu.path));
    assert!(rec.dir.join("report.svg").is_file());
    let (pw, state, line) = read_status(&emu.status).unwrap();
    assert_eq!((pw, state.as_str()), (0, "idle"), "{line}");
    eprintln!(
        "serial script in {:.1} s: offset {:.2}°, electrodes {} at {:?} µs, final RMSE {:.2}°",
        t0.elapsed().as_secs_f64(),
        z.offset_deg,
        check.verdict,
        check.threshold_us,
        rec.iterations[2].rmse_deg
    );
}

#[test]
fn sigterm_during_a_script_session_stops_on_the_wire_and_keeps_the_results() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    // Only STOP (idle) or the watchdog (faulted) may zero the board: hold the slave open.
    let _keep = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&emu.path)
        .unwrap();
    let (profiles, records) = (tmp.path().join("profiles"), tmp.path().join("records"));
    let mut p = Profile::new_sim("S-018", "stroke-1", ArmSide::Left).unwrap();
    p.set("device.stimulator", &format!("serial:{}", emu.path))
        .unwrap();
    ProfileStore::new(&profiles).create(&p).unwrap();
    let file = tmp.path().join("stop.toml");
    std::fs::write(
        &file,
        format!(
            "profile = \"S-018\"\n[[step]]\nkind = \"zero\"\n\
             [[step]]\nkind = \"model\"\npath = {:?}\n\
             [[step]]\nkind = \"session\"\ntrajectory = \"bell:30:1:0.4\"\n\
             iterations = 3\ntrial_s = 2\nrest_s = 0.5\n\
             [[step]]\nkind = \"zero\"\n",
            small_model().display().to_string()
        ),
    )
    .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .arg("--profiles")
        .arg(&profiles)
        .arg("--records")
        .arg(&records)
        .args(["script", file.to_str().unwrap(), "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_status(&emu.status, Duration::from_secs(20), |pw, st| {
        st == "armed" && pw > 20
    })
    .expect("the session stimulates");
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let t = Instant::now();
    let line = wait_status(&emu.status, Duration::from_secs(2), |pw, _| pw == 0).unwrap();
    let dt = t.elapsed();
    assert!(
        line.contains("state=idle") && line.contains("last_fault=none"),
        "{line}"
    );
    assert!(dt < Duration::from_millis(100), "{dt:?}");
    let st = wait_exit(&mut child, Duration::from_secs(10)).expect("script ends");
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(st.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("step 3 (session)"), "{err}");
    assert!(err.contains("stopped by signal SIGTERM"), "{err}");
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(summary["completed"], false);
    assert_eq!(
        summary["steps_completed"], 2,
        "the last zero step never ran"
    );
    let p = ProfileStore::new(&profiles).load("S-018").unwrap();
    assert!(p.zero.is_some() && p.model.is_some());
    let rec = SessionRecord::load(Path::new(&p.last_session.as_ref().unwrap().path)).unwrap();
    assert_eq!(rec.status, RecordStatus::Stopped);
    assert_eq!(
        rec.summary.stops[0].cause,
        fes_ilc::session::events::StopCause::Signal {
            name: "SIGTERM".into()
        }
    );
    eprintln!(
        "script SIGTERM: board idle at 0 µs after {dt:?}; {}",
        err.trim()
    );
}
