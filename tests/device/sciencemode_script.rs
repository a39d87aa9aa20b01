//! `fes-ilc script` with a profile on a HASOMED stimulator, against the ScienceMode
//! emulators (in this process, on two ptys: stimulator and goniometer stream): a
//! RehaStim2 profile zeroes, checks the electrodes and runs a recorded session, ending
//! with the device's stop command on the wire; a RehaMove3 profile below 15 mA warns
//! that the device cannot detect electrode errors.

use fes_ilc::device::sciencemode::emu::{EmulatedRig, ThreadedEmulator};
use fes_ilc::device::sciencemode::sm2_emulator::Sm2Device;
use fes_ilc::device::sciencemode::sm4_emulator::Sm4Device;
use fes_ilc::profile::{ArmSide, Profile, ProfileStore};
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use crate::common;
use common::*;

/// A profile on `stimulator` with the emulator's goniometer stream and `current_ma`.
fn profile(id: &str, stimulator: String, angle: &str, current_ma: f64) -> Profile {
    let mut p = Profile::new_sim(id, "stroke-1", ArmSide::Left).unwrap();
    p.device.stimulator = stimulator.parse().unwrap();
    p.device.angle = Some(format!("serial:{angle}").parse().unwrap());
    p.stimulation.current_ma = Some(current_ma);
    // The RehaStim2's pulse-width range ends at 500 µs: a profile above it is refused.
    p.stimulation.max_pw_us = p.stimulation.max_pw_us.min(500);
    p.validate().unwrap();
    p
}

/// Run `fes-ilc script` on `steps` for profile `id`; returns its exit and output.
fn script(dir: &Path, id: &str, steps: &str) -> Output {
    let file = dir.join("script.toml");
    std::fs::write(&file, format!("profile = \"{id}\"\n{steps}")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .arg("--profiles")
        .arg(dir.join("profiles"))
        .arg("--records")
        .arg(dir.join("records"))
        .arg("script")
        .arg(&file)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_exit(&mut child, Duration::from_secs(60)).expect("script ends in time");
    child.wait_with_output().unwrap()
}

#[test]
fn script_with_a_rehastim2_profile_zeroes_checks_runs_and_stops_the_device() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let core = Box::new(Sm2Device::new().with_latency(Duration::from_millis(24)));
    let emu = ThreadedEmulator::spawn(EmulatedRig::new(core, "stroke-1", 3).unwrap()).unwrap();
    let device = format!("rehastim2:{}", emu.stim_path);
    let p = profile("RS2-1", device.clone(), &emu.angle_path, 40.0);
    ProfileStore::new(tmp.path().join("profiles"))
        .create(&p)
        .unwrap();
    let out = script(
        tmp.path(),
        "RS2-1",
        &format!(
            "[[step]]\nkind = \"zero\"\n\
             [[step]]\nkind = \"electrode_check\"\nramp_us_per_s = 100\n\
             [[step]]\nkind = \"model\"\npath = {:?}\n\
             [[step]]\nkind = \"session\"\ntrajectory = \"bell:30:1:0.4\"\n\
             iterations = 3\ntrial_s = 2\nrest_s = 0.5\ncalibrate = \"never\"\n",
            small_model().display().to_string()
        ),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("cannot detect electrode errors"), "{err}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(summary["completed"], true, "{summary}");
    assert_eq!(summary["device"], device);

    let p = ProfileStore::new(tmp.path().join("profiles"))
        .load("RS2-1")
        .unwrap();
    assert!(p.zero.is_some());
    assert_eq!(p.electrode_checks.len(), 1);
    let rec = SessionRecord::load(Path::new(&p.last_session.as_ref().unwrap().path)).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed);
    assert_eq!(rec.config.device, device);
    assert_eq!(rec.samples.len(), 3 * 200);
    let stim = rec.config.extra["stimulation"].as_table().unwrap();
    assert_eq!(stim["current_ma"].as_float(), Some(40.0));
    let peak = rec
        .samples
        .iter()
        .map(|s| s.pulse_width_us)
        .fold(0.0, f64::max);
    assert!(peak > 50.0 && peak <= 500.0, "peak {peak} µs");
    assert!(rec.dir.join("report.svg").is_file());
    // The device's own stop ended the check and every trial, and the output is off.
    let st = emu.status();
    assert!(!st.stimulating, "{}", st.line());
    assert!(
        st.stop_frames >= 4,
        "StopChannelListMode after the check and each trial: {}",
        st.line()
    );
    assert_eq!(st.watchdog_stops, 0, "{}", st.line());
    eprintln!("rehastim2 script: peak {peak:.0} µs, {}", st.line());
}

#[test]
fn script_electrode_check_on_a_rehamove_below_15_ma_warns() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = ThreadedEmulator::spawn(
        EmulatedRig::new(Box::new(Sm4Device::new()), "stroke-1", 3).unwrap(),
    )
    .unwrap();
    let p = profile(
        "RM3-1",
        format!("rehamove:{}", emu.stim_path),
        &emu.angle_path,
        12.0,
    );
    ProfileStore::new(tmp.path().join("profiles"))
        .create(&p)
        .unwrap();
    let out = script(
        tmp.path(),
        "RM3-1",
        "[[step]]\nkind = \"zero\"\n\
         [[step]]\nkind = \"electrode_check\"\nramp_us_per_s = 100\nallow_no_response = true\n",
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("at 12 mA the RehaMove3 cannot detect electrode errors"),
        "{err}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let warned = stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .any(|v| {
            serde_json::to_string(&v)
                .unwrap()
                .contains("\"device_warning\":\"at 12 mA")
        });
    assert!(warned, "device_warning in the JSON: {stdout}");
    let st = emu.status();
    assert!(!st.stimulating, "{}", st.line());
}
