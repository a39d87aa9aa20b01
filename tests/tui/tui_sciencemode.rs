//! The TUI on a RehaStim2 and a RehaMove3 profile against the ScienceMode emulators, in
//! real time (as `tui_serial.rs` does for FSP/1: keys through [`update`],
//! the real workflow thread, only the terminal left out): during the electrode check's
//! ramp, Space and a panic each put the protocol's stop command on the wire. Each case
//! prints the time from the key (or the panic) to the stop frame (`--nocapture`).

use fes_ilc::device::sciencemode::emu::{DeviceCore, EmulatedRig, ThreadedEmulator};
use fes_ilc::device::sciencemode::sm2_emulator::Sm2Device;
use fes_ilc::device::sciencemode::sm4_emulator::Sm4Device;
use fes_ilc::plant::SubjectParams;
use fes_ilc::profile::{ArmSide, Profile, ProfileStore};
use fes_ilc::session::EmergencyStop;
use fes_ilc::tui::app::{Connection, Output, ZeroingResult};
use fes_ilc::tui::glue::prepare_app;
use fes_ilc::tui::{App, Screen, Step, Theme};
use fes_ilc::workflow::{self, WorkflowCommand, WorkflowConfig};
use ratatui::crossterm::event::KeyCode;
use std::time::{Duration, Instant};

use crate::common;
use common::tui_rig::Rig;
use common::*;

#[derive(Clone, Copy, Debug)]
enum Trigger {
    Space,
    Panic,
}

/// Select a ScienceMode profile in the TUI, zero, start the electrode ramp, stop it with
/// `trigger`; returns the time from the trigger to the stop frame on the wire.
fn stop_during_the_ramp(
    name: &str,
    core: Box<dyn DeviceCore>,
    scheme: &str,
    how: Trigger,
) -> Duration {
    let tmp = tempfile::tempdir().unwrap();
    let emu = ThreadedEmulator::spawn(EmulatedRig::new(core, "stroke-1", 3).unwrap()).unwrap();
    let device = format!("{scheme}:{}", emu.stim_path);
    let mut p = Profile::new_sim("SM-1", "stroke-1", ArmSide::Left).unwrap();
    p.device.stimulator = device.parse().unwrap();
    p.device.angle = Some(format!("serial:{}", emu.angle_path).parse().unwrap());
    p.stimulation.current_ma = Some(40.0);
    p.stimulation.max_pw_us = p.stimulation.max_pw_us.min(500);
    let store = ProfileStore::new(tmp.path().join("profiles"));
    store.create(&p).unwrap();

    let mut cfg = WorkflowConfig::new(SubjectParams::resolve("stroke-1").unwrap());
    cfg.profiles = Some(store);
    cfg.records = Some(tmp.path().join("records"));
    cfg.models_dir = Some(tmp.path().join("models"));
    cfg.speed = Some(1.0);
    let estop = EmergencyStop::new();
    let wf = workflow::spawn(cfg.clone(), estop.clone()).unwrap();
    let mut app = App::new(Theme::monochrome(), false);
    prepare_app(&mut app, &cfg);
    let mut r = Rig {
        app,
        wf,
        estop,
        events: Vec::new(),
    };
    r.pump_until("the profile in the list", Duration::from_secs(5), |a| {
        a.subject.profiles.iter().any(|p| p.id == "SM-1")
    });
    let idx = r
        .app
        .subject
        .visible()
        .iter()
        .position(|&i| r.app.subject.profiles[i].id == "SM-1")
        .unwrap();
    r.app.subject.selected = idx;
    r.key(KeyCode::Enter);
    assert_eq!(r.app.screen, Screen::Step(Step::Zeroing));
    r.pump_until(&format!("{name} connected"), Duration::from_secs(10), |a| {
        a.status.connection == Connection::Connected
    });
    if scheme == "rehamove" {
        // The device panel names the device and firmware it reported at connect.
        r.pump_until(
            "the RehaMove3's id and firmware",
            Duration::from_secs(10),
            |a| {
                a.subject.devices.first().is_some_and(|l| {
                    l.contains("RehaMove3 id FESILC-EMU · firmware 0.1.0 · ScienceMode 4.0.0")
                })
            },
        );
    }
    r.key(KeyCode::Enter);
    r.pump_until("the zeroing result", Duration::from_secs(15), |a| {
        a.zeroing.result.is_some()
    });
    assert!(
        matches!(r.app.zeroing.result, Some(ZeroingResult::Accepted { .. })),
        "{name}: {:?}",
        r.app.zeroing.result
    );
    r.key(KeyCode::Enter);
    assert_eq!(r.app.screen, Screen::Step(Step::Electrodes));
    r.key(KeyCode::Enter);
    let before = emu
        .wait_for(Duration::from_secs(20), |s| s.stimulating && s.pw_us >= 20)
        .unwrap_or_else(|| panic!("{name}: the ramp stimulates ({})", emu.status().line()));

    let t0 = Instant::now();
    match how {
        Trigger::Space => r.key(KeyCode::Char(' ')),
        Trigger::Panic => {
            // The TUI's hook: a panic anywhere stops stimulation first.
            let estop = r.estop.clone();
            let _hook =
                fes_ilc::session::safety::install_panic_hook_with(move |c| estop.trigger(c), || {});
            let joined = std::thread::spawn(|| panic!("injected panic (test)")).join();
            assert!(joined.is_err());
        }
    }
    let st = emu
        .wait_for(Duration::from_secs(2), |s| {
            s.stop_frames > before.stop_frames && !s.stimulating
        })
        .unwrap_or_else(|| panic!("{name} {how:?}: a stop frame ({})", emu.status().line()));
    let dt = st.last_stop_frame_at.unwrap().saturating_duration_since(t0);
    r.pump_until("the check cut short", Duration::from_secs(5), |a| {
        a.stopped.is_some() && a.status.output == Output::Idle
    });
    let screen = r.screen();
    assert!(screen.contains("STOPPED"), "{screen}");
    let want = match how {
        Trigger::Space => "emergency stop by the operator",
        Trigger::Panic => "injected panic (test)",
    };
    let cause = r
        .app
        .stopped
        .as_ref()
        .map(|s| format!("{s:?}"))
        .unwrap_or_default();
    let shown = screen.contains(want) || cause.contains(want);
    assert!(
        shown,
        "{name} {how:?}: the cause ({want}) in {cause}\n{screen}"
    );
    r.wf.commands.send(WorkflowCommand::Quit).unwrap();
    let _ = r.wf.done.recv_timeout(Duration::from_secs(3));
    eprintln!(
        "{name} TUI {how:?} → stop frame on the wire: {:.1} ms ({})",
        dt.as_secs_f64() * 1e3,
        st.line()
    );
    dt
}

#[test]
fn space_and_a_panic_put_the_sciencemode_stop_on_the_wire() {
    let _g = serial_lock();
    for how in [Trigger::Space, Trigger::Panic] {
        let sm2 = Box::new(Sm2Device::new().with_latency(Duration::from_millis(24)));
        let dt = stop_during_the_ramp("RehaStim2", sm2, "rehastim2", how);
        assert!(dt < Duration::from_millis(500), "RehaStim2 {how:?}: {dt:?}");
        let dt = stop_during_the_ramp("RehaMove3", Box::new(Sm4Device::new()), "rehamove", how);
        assert!(dt < Duration::from_millis(500), "RehaMove3 {how:?}: {dt:?}");
    }
}
