//! What an operator at the Subject screen needs to be true: a current-set stimulator
//! profile without a current is "not ready" (a setting to make, named in the profile's
//! words), never a lost link or a done step; the editor reaches every hand-set field;
//! the device list shows the highlighted profile's devices only. Keys go through
//! [`fes_ilc::tui::update`] into the real workflow thread (the terminal left out).

use fes_ilc::device::sciencemode::emu::{EmulatedRig, ThreadedEmulator};
use fes_ilc::device::sciencemode::sm2_emulator::Sm2Device;
use fes_ilc::plant::SubjectParams;
use fes_ilc::profile::{ArmSide, Profile, ProfileStore};
use fes_ilc::session::EmergencyStop;
use fes_ilc::tui::app::{Connection, Overlay};
use fes_ilc::tui::glue::prepare_app;
use fes_ilc::tui::{App, Screen, Step, Theme};
use fes_ilc::workflow::{self, WorkflowConfig, WorkflowEvent};
use ratatui::crossterm::event::KeyCode;
use std::time::Duration;

use crate::common;
use common::tui_rig::Rig;

fn rig(store: ProfileStore, tmp: &std::path::Path) -> Rig {
    let mut cfg = WorkflowConfig::new(SubjectParams::resolve("stroke-1").unwrap());
    cfg.profiles = Some(store);
    cfg.records = Some(tmp.join("records"));
    cfg.models_dir = Some(tmp.join("models"));
    cfg.speed = Some(1.0);
    let estop = EmergencyStop::new();
    let wf = workflow::spawn(cfg.clone(), estop.clone()).unwrap();
    let mut app = App::new(Theme::monochrome(), false);
    prepare_app(&mut app, &cfg);
    Rig {
        app,
        wf,
        estop,
        events: Vec::new(),
    }
}

fn highlight(r: &mut Rig, id: &str) {
    r.pump_until(&format!("{id} in the list"), Duration::from_secs(5), |a| {
        a.subject.profiles.iter().any(|p| p.id == id)
    });
    let idx = r
        .app
        .subject
        .visible()
        .iter()
        .position(|&i| r.app.subject.profiles[i].id == id)
        .unwrap();
    r.app.subject.selected = idx;
}

/// Open the editor, pick `key`, type `value`, save.
fn edit(r: &mut Rig, key: &str, value: &str) {
    r.key(KeyCode::Char('e'));
    assert_eq!(r.app.overlay, Some(Overlay::Picker), "{}", r.screen());
    let n = r
        .app
        .picker
        .as_ref()
        .unwrap()
        .values
        .iter()
        .position(|v| v == key);
    let n = n.unwrap_or_else(|| panic!("the editor has no {key}:\n{}", r.screen()));
    for _ in 0..n {
        r.key(KeyCode::Down);
    }
    r.key(KeyCode::Enter);
    assert_eq!(r.app.overlay, Some(Overlay::Prompt), "{}", r.screen());
    // Clear what is there, then type the new value.
    while !r.app.prompt.as_ref().unwrap().input.is_empty() {
        r.key(KeyCode::Backspace);
    }
    r.chars(value);
    r.key(KeyCode::Enter);
}

#[test]
fn a_rehastim2_profile_without_a_current_is_not_ready_until_the_editor_sets_it() {
    let tmp = tempfile::tempdir().unwrap();
    let emu = ThreadedEmulator::spawn(
        EmulatedRig::new(Box::new(Sm2Device::new()), "stroke-1", 3).unwrap(),
    )
    .unwrap();
    let mut p = Profile::new_sim("RS-1", "stroke-1", ArmSide::Left).unwrap();
    p.device.stimulator = format!("rehastim2:{}", emu.stim_path).parse().unwrap();
    p.device.angle = Some(format!("serial:{}", emu.angle_path).parse().unwrap());
    p.stimulation.max_pw_us = 300;
    // No current: what a profile made by hand or moved to a RehaStim2 elsewhere has.
    let store = ProfileStore::new(tmp.path().join("profiles"));
    store.save(&p).unwrap();
    let mut r = rig(store.clone(), tmp.path());
    highlight(&mut r, "RS-1");
    r.key(KeyCode::Enter);
    r.pump_until(
        "the profile's device not ready",
        Duration::from_secs(10),
        |a| matches!(a.status.connection, Connection::NotReady(_)),
    );
    let s = r.screen();
    let header = s.lines().next().unwrap();
    assert!(header.contains("NOT READY"), "{s}");
    assert!(!s.contains("LINK LOST"), "not a lost link:\n{s}");
    assert!(
        !s.contains("--current-ma"),
        "the TUI has no such flag:\n{s}"
    );
    assert!(
        s.contains("stimulation.current_ma"),
        "the field to set:\n{s}"
    );
    assert!(
        !s.contains("Subject ✓"),
        "an incomplete device is not a done step:\n{s}"
    );
    assert_eq!(r.app.screen, Screen::Step(Step::Subject), "{s}");
    // Zeroing names this profile's device, not the built-in simulated one.
    r.app.goto(Step::Zeroing);
    r.key(KeyCode::Enter);
    r.pump_until("the zeroing refused", Duration::from_secs(5), |a| {
        a.zeroing.result.is_some() || a.subject.error.is_some()
    });
    let s = r.screen();
    assert!(
        !s.contains("sim:unimpaired-1") && !s.contains("sim:stroke-1"),
        "{s}"
    );
    r.app.goto(Step::Subject);

    // Every [stimulation] and [device] field is in the editor, with the profile's checks.
    r.key(KeyCode::Char('e'));
    let keys = r.app.picker.as_ref().unwrap().values.clone();
    r.key(KeyCode::Char('x'));
    for k in [
        "stimulation.max_pw_us",
        "stimulation.rate_limit_us_per_sample",
        "stimulation.current_ma",
        "stimulation.max_current_ma",
        "stimulation.frequency_hz",
        "stimulation.channel",
        "device.stimulator",
        "device.angle",
        "range_of_motion.min_deg",
        "range_of_motion.max_deg",
        "session.trial_s",
        "session.max_rest_s",
    ] {
        assert!(keys.iter().any(|v| v == k), "{k} missing from {keys:?}");
    }
    edit(&mut r, "stimulation.current_ma", "140");
    r.pump_until("the current refused", Duration::from_secs(5), |a| {
        a.subject
            .error
            .as_deref()
            .is_some_and(|e| e.contains("130"))
    });
    edit(&mut r, "stimulation.current_ma", "20");
    r.pump_until("the RehaStim2 connected", Duration::from_secs(10), |a| {
        a.status.connection == Connection::Connected
    });
    let s = r.screen();
    assert!(
        s.contains("20 mA"),
        "the device line shows the current:\n{s}"
    );
    assert_eq!(
        store.load("RS-1").unwrap().stimulation.current_ma,
        Some(20.0)
    );
    // Clearing the current again is refused: a RehaStim2 needs one.
    edit(&mut r, "stimulation.current_ma", "none");
    r.pump_until("clearing refused", Duration::from_secs(5), |a| {
        a.subject
            .error
            .as_deref()
            .is_some_and(|e| e.contains("needs a current"))
    });
    assert_eq!(
        store.load("RS-1").unwrap().stimulation.current_ma,
        Some(20.0)
    );
    let _ = r.wf.commands.send(workflow::WorkflowCommand::Quit);
    let _ = r
        .events
        .iter()
        .filter(|e| matches!(e, WorkflowEvent::Error(_)))
        .count();
}

#[test]
fn a_new_profile_from_a_subject_file_is_checked_on_enter_and_stores_a_portable_path() {
    let tmp = tempfile::tempdir().unwrap();
    let store = ProfileStore::new(tmp.path().join("profiles"));
    store
        .save(&Profile::new_sim("OLD-1", "stroke-1", ArmSide::Left).unwrap())
        .unwrap();
    let mut r = rig(store.clone(), tmp.path());
    highlight(&mut r, "OLD-1");
    let header_before = r.screen().lines().next().unwrap().to_string();
    r.key(KeyCode::Char('n'));
    r.chars("NEW-1");
    r.key(KeyCode::Enter);
    // The subject-or-device list ends with the subject files.
    let n = r.app.picker.as_ref().unwrap().values.len();
    for _ in 0..n {
        r.key(KeyCode::Down);
    }
    r.key(KeyCode::Enter);
    // A picker of the shipped subject files, then "another file…".
    let p = r.app.picker.clone().expect("a picker of subject files");
    assert!(
        p.values
            .iter()
            .any(|v| v == "assets/subjects/moderate-stroke.toml"),
        "{:?}",
        p.values
    );
    for _ in 0..p.values.len() {
        r.key(KeyCode::Down);
    }
    r.key(KeyCode::Enter);
    assert_eq!(r.app.overlay, Some(Overlay::Prompt));
    r.chars("/no/such/subjct.toml");
    r.key(KeyCode::Enter);
    // Refused on Enter, once, in the prompt; no arm asked; no profile named.
    assert_eq!(r.app.overlay, Some(Overlay::Prompt), "{}", r.screen());
    let s = r.screen();
    assert_eq!(
        s.matches("subjct.toml").count(),
        2,
        "input and one error:\n{s}"
    );
    assert!(r.app.prompt.as_ref().unwrap().error.is_some());
    assert_eq!(s.lines().next().unwrap(), header_before, "{s}");
    assert!(!s.lines().next().unwrap().contains("NEW-1"), "{s}");
    while !r.app.prompt.as_ref().unwrap().input.is_empty() {
        r.key(KeyCode::Backspace);
    }
    r.chars("assets/subjects/moderate-stroke.toml");
    r.key(KeyCode::Enter);
    assert!(
        r.app
            .picker
            .as_ref()
            .is_some_and(|p| p.values == ["left", "right"]),
        "the arm next:\n{}",
        r.screen()
    );
    r.key(KeyCode::Enter);
    r.pump_until("NEW-1 created and in use", Duration::from_secs(10), |a| {
        a.status.subject_id.as_deref() == Some("NEW-1")
            && a.status.connection == Connection::Connected
    });
    let s = r.screen();
    assert!(!s.contains("subjct"), "the old error is gone:\n{s}");
    assert!(r.app.subject.error.is_none(), "{s}");
    let p = store.load("NEW-1").unwrap();
    assert_eq!(
        p.device.stimulator,
        "sim:assets/subjects/moderate-stroke.toml"
    );
}

#[test]
fn the_subject_screen_shows_the_highlighted_profiles_device_and_no_phantom_profile() {
    let tmp = tempfile::tempdir().unwrap();
    let store = ProfileStore::new(tmp.path().join("profiles"));
    for (id, subject) in [("A-1", "stroke-1"), ("B-1", "unimpaired-2")] {
        store
            .save(&Profile::new_sim(id, subject, ArmSide::Left).unwrap())
            .unwrap();
    }
    let mut r = rig(store, tmp.path());
    highlight(&mut r, "A-1");
    r.pump_until(
        "the built-in subject's device open",
        Duration::from_secs(5),
        |a| a.status.connection == Connection::Connected,
    );
    let s = r.screen();
    // The built-in subject behind the directory is neither listed nor named.
    assert_eq!(r.app.subject.profiles.len(), 2, "{s}");
    assert!(!s.contains(" *"), "{s}");
    assert!(
        s.lines().next().unwrap().contains("no profile chosen"),
        "{s}"
    );
    r.key(KeyCode::Enter);
    r.pump_until("A-1 in use", Duration::from_secs(10), |a| {
        a.subject.in_use.as_deref() == Some("A-1") && a.status.connection == Connection::Connected
    });
    r.key(KeyCode::Backspace);
    highlight(&mut r, "B-1");
    let s = r.screen();
    assert!(s.contains("sim:unimpaired-2 · opens on Enter"), "{s}");
    assert!(
        !s.contains("stimulator sim:stroke-1"),
        "A-1's devices under B-1:\n{s}"
    );
    assert_eq!(r.app.subject.profiles.len(), 2, "{s}");
}

#[test]
fn zeroing_a_profile_that_has_a_zero_subtracts_the_new_offset_once() {
    use fes_ilc::tui::{Msg, update};
    use fes_ilc::workflow::ZeroingEvent;
    let mut a = App::new(Theme::monochrome(), false);
    a.goto(Step::Zeroing);
    // The arm lies straight: the sensor reads 17.6°, the profile's zero is 17.8°.
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Zeroing(ZeroingEvent::Progress {
            live_angle_deg: 17.6 - 17.8,
            offset_in_force_deg: 17.8,
            spread_deg: 0.05,
            rate_hz: 100.0,
            fraction: 1.0,
        })),
    );
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Zeroing(ZeroingEvent::Accepted {
            offset_deg: 17.6,
            spread_deg: 0.05,
            rate_hz: 100.0,
            timestamp: "2026-12-24T00:00:00Z".into(),
        })),
    );
    let live = a.zeroing.live_angle_deg.unwrap();
    assert!(
        live.abs() < 0.05,
        "the straight arm reads 0° after zeroing, got {live}"
    );
    let s = common::tui_rig::screen_of(&a);
    assert!(!s.contains("-17.6"), "{s}");
}
