//! The TUI on a serial profile against `fes-ilc emulate` (FSP/1 on a pty), in real time:
//! the operator's keys go through [`update`] and the glue's command mapping to
//! the real workflow thread, whose events come back through the glue into the view
//! models, exactly as in `fes-ilc` (only the terminal is left out). A profile whose
//! device is `serial:<pty>` is created with `n` (id, device, arm), chosen with Enter, zeroed over the
//! wire (nothing stimulated), then the electrode check ramps the board's output and
//! Space stops it.

use fes_ilc::plant::SubjectParams;
use fes_ilc::profile::ProfileStore;
use fes_ilc::session::EmergencyStop;
use fes_ilc::tui::app::{Connection, Output, ZeroingResult};
use fes_ilc::tui::glue::prepare_app;
use fes_ilc::tui::{App, Screen, Step, Theme};
use fes_ilc::workflow::{self, WorkflowConfig};
use ratatui::crossterm::event::KeyCode;
use std::time::{Duration, Instant};

use crate::common;
use common::tui_rig::Rig;
use common::*;

/// The workflow as the TUI runs it on hardware: profiles, records and models under
/// `dir`, in real time.
fn real_time_config(dir: &std::path::Path) -> WorkflowConfig {
    let mut cfg = WorkflowConfig::new(SubjectParams::resolve("unimpaired-1").unwrap());
    cfg.profiles = Some(ProfileStore::new(dir.join("profiles")));
    cfg.records = Some(dir.join("records"));
    cfg.models_dir = Some(dir.join("models"));
    cfg.speed = Some(1.0);
    cfg
}

#[test]
fn a_serial_profile_zeroes_and_stops_through_the_emulator() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let device = format!("serial:{}", emu.path);

    let cfg = real_time_config(tmp.path());
    let store = cfg.profiles.clone().unwrap();
    let estop = EmergencyStop::new();
    let wf = workflow::spawn(cfg.clone(), estop.clone()).unwrap();
    let mut app = App::new(Theme::monochrome(), false);
    prepare_app(&mut app, &cfg);
    // A pty is not a port the OS lists: put it where the device list shows a USB port.
    app.subject.device_choices.insert(0, device.clone());
    let mut r = Rig {
        app,
        wf,
        estop,
        events: Vec::new(),
    };
    r.pump_until("the profiles directory", Duration::from_secs(5), |a| {
        a.subject.store_dir.is_some()
    });

    // n, the id, Enter, then the device (the serial board, first) and the arm (left):
    // a profile on the serial device, saved.
    r.key(KeyCode::Char('n'));
    r.chars("SER-1");
    r.key(KeyCode::Enter);
    r.key(KeyCode::Enter);
    r.key(KeyCode::Enter);
    r.pump_until("the new profile in the list", Duration::from_secs(5), |a| {
        a.subject.profiles.iter().any(|p| p.id == "SER-1")
    });
    assert_eq!(store.load("SER-1").unwrap().device.stimulator, device);
    let idx = r
        .app
        .subject
        .visible()
        .iter()
        .position(|&i| r.app.subject.profiles[i].id == "SER-1")
        .unwrap();
    r.app.subject.selected = idx;

    // Enter: chosen; the workflow opens the board over the pty.
    r.key(KeyCode::Enter);
    assert_eq!(r.app.screen, Screen::Step(Step::Zeroing));
    r.pump_until("the board connected", Duration::from_secs(10), |a| {
        a.status.device.as_deref() == Some(device.as_str())
            && a.status.connection == Connection::Connected
    });
    assert_eq!(r.app.status.subject_id.as_deref(), Some("SER-1"));

    // Enter: zeroing over the wire, nothing stimulated.
    r.key(KeyCode::Enter);
    r.pump_until("the zeroing result", Duration::from_secs(15), |a| {
        a.zeroing.result.is_some()
    });
    assert!(
        matches!(r.app.zeroing.result, Some(ZeroingResult::Accepted { .. })),
        "{:?}\n{}",
        r.app.zeroing.result,
        r.screen()
    );
    assert!(
        r.app.zeroing.rate_hz.is_some_and(|hz| hz >= 95.0),
        "{:?}",
        r.app.zeroing.rate_hz
    );
    let (pw, _, line) = read_status(&emu.status).unwrap();
    assert_eq!(pw, 0, "zeroing stimulates nothing: {line}");
    let z = store.load("SER-1").unwrap().zero;
    assert!(z.is_some(), "zero offset written into the profile");
    assert!(r.screen().contains("SER-1"));

    // Enter, Enter: the electrode check ramps the board's output …
    r.key(KeyCode::Enter);
    assert_eq!(r.app.screen, Screen::Step(Step::Electrodes));
    r.key(KeyCode::Enter);
    wait_status(&emu.status, Duration::from_secs(20), |pw, st| {
        st == "armed" && pw >= 20
    })
    .expect("the electrode check stimulates through the board");
    r.pump_until(
        "STIMULATING in the status bar",
        Duration::from_secs(5),
        |a| matches!(a.status.output, Output::Stimulating { .. }),
    );

    // … and Space stops it at the board.
    let t = Instant::now();
    r.key(KeyCode::Char(' '));
    let line = wait_status(&emu.status, Duration::from_secs(1), |pw, _| pw == 0)
        .expect("output zero after Space");
    let dt = t.elapsed();
    assert!(dt < Duration::from_millis(500), "{dt:?}: {line}");
    r.pump_until("the check cut short", Duration::from_secs(5), |a| {
        a.stopped.is_some() && a.status.output == Output::Idle
    });
    let screen = r.screen();
    assert!(screen.contains("STOPPED"), "{screen}");
    eprintln!("serial profile: Space → board output 0 in {dt:?} ({line})");
    r.wf.commands
        .send(fes_ilc::workflow::WorkflowCommand::Quit)
        .unwrap();
    let _ = r.wf.done.recv_timeout(Duration::from_secs(3));
}

/// Profile A on one board, B on another, then A again: the first board's port opens
/// again (its writer was released with its devices), the stop holds only the board in
/// use, and nothing of A's first visit (its live angle, its zeroing) is shown as B's.
#[test]
fn switching_serial_profiles_back_reopens_the_first_port() {
    use fes_ilc::workflow::WorkflowCommand;
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let (dir_a, dir_b) = (tmp.path().join("a"), tmp.path().join("b"));
    std::fs::create_dir_all(&dir_a).unwrap();
    std::fs::create_dir_all(&dir_b).unwrap();
    let plugged = ["--stay-plugged"];
    let (emu_a, emu_b) = (
        spawn_emulator_with(&dir_a, &plugged),
        spawn_emulator_with(&dir_b, &plugged),
    );
    let dev_a = format!("serial:{}", emu_a.path);
    let dev_b = format!("serial:{}", emu_b.path);

    let cfg = real_time_config(tmp.path());
    let estop = EmergencyStop::new();
    let wf = workflow::spawn(cfg.clone(), estop.clone()).unwrap();
    let mut app = App::new(Theme::monochrome(), false);
    prepare_app(&mut app, &cfg);
    let mut r = Rig {
        app,
        wf,
        estop: estop.clone(),
        events: Vec::new(),
    };
    let connected_to = |dev: String| {
        move |a: &App| {
            a.status.device.as_deref() == Some(dev.as_str())
                && a.status.connection == Connection::Connected
        }
    };
    let send = |r: &Rig, c: WorkflowCommand| r.wf.commands.send(c).unwrap();
    let create = |r: &Rig, id: &str, device: &str| {
        send(
            r,
            WorkflowCommand::CreateProfile {
                id: id.into(),
                device: device.into(),
            },
        )
    };

    create(&r, "A-1", &dev_a);
    r.pump_until(
        "board A",
        Duration::from_secs(10),
        connected_to(dev_a.clone()),
    );
    send(
        &r,
        WorkflowCommand::Start(fes_ilc::workflow::WorkflowStep::Zeroing),
    );
    r.pump_until("A zeroed", Duration::from_secs(15), |a| {
        matches!(a.zeroing.result, Some(ZeroingResult::Accepted { .. }))
    });
    assert_eq!(estop.registered(), 1, "the stop holds board A");

    create(&r, "B-1", &dev_b);
    r.pump_until(
        "board B",
        Duration::from_secs(10),
        connected_to(dev_b.clone()),
    );
    assert_eq!(r.app.status.subject_id.as_deref(), Some("B-1"));
    assert!(
        r.app.zeroing.result.is_none() && r.app.zeroing.live_angle_deg.is_none(),
        "nothing of A's zeroing shown for B: {:?}",
        r.app.zeroing
    );
    assert_eq!(
        estop.registered(),
        1,
        "only board B: A's stop path left with A"
    );

    send(&r, WorkflowCommand::SelectProfile("A-1".into()));
    r.pump_until(
        "board A again",
        Duration::from_secs(10),
        connected_to(dev_a.clone()),
    );
    assert_eq!(r.app.status.subject_id.as_deref(), Some("A-1"));
    assert!(
        !r.events
            .iter()
            .any(|e| matches!(e, fes_ilc::workflow::WorkflowEvent::Error(_))),
        "{:?}",
        r.events
    );
    assert_eq!(estop.registered(), 1);

    // The stop now reaches board A (it answers STOP: output 0, state stopped).
    estop.trigger(fes_ilc::session::StopCause::Operator);
    wait_status(&emu_a.status, Duration::from_secs(2), |pw, st| {
        pw == 0 && st != "armed"
    })
    .expect("board A stopped");
    send(&r, WorkflowCommand::Quit);
    let _ = r.wf.done.recv_timeout(Duration::from_secs(3));
}

/// The header follows what is sent now, on every screen: a real session on the
/// simulated arm (calibration, two trials, rests), its events folded into the app one by
/// one as the TUI does. Whenever nothing is being sent (the rest after the calibration,
/// every rest, waiting for the arm to relax) the header must not say STIMULATING.
#[test]
fn the_header_is_not_stimulating_while_the_output_is_off() {
    use fes_ilc::session::SessionEvent;
    use fes_ilc::tui::render::header::output_text;
    use fes_ilc::tui::{Msg, update};
    use fes_ilc::workflow::{WorkflowCommand, WorkflowEvent, WorkflowStep};
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = WorkflowConfig::new(SubjectParams::resolve("stroke-1").unwrap());
    cfg.speed = None;
    cfg.iterations = 2;
    cfg.trial_s = 10.0;
    cfg.rest_s = 2.0;
    cfg.model_path = Some(small_model());
    cfg.models_dir = Some(tmp.path().join("models"));
    cfg.records = Some(tmp.path().join("records"));
    cfg.profiles = Some(ProfileStore::new(tmp.path().join("profiles")));
    let wf = workflow::spawn(cfg.clone(), EmergencyStop::new()).unwrap();
    let mut app = App::new(Theme::monochrome(), false);
    prepare_app(&mut app, &cfg);
    // A stored profile on the simulated stroke-1 arm: a person the model (of another
    // arm) has not seen, so the session calibrates first.
    wf.commands
        .send(WorkflowCommand::CreateProfile {
            id: "CAL-1".into(),
            device: "sim:stroke-1".into(),
        })
        .unwrap();
    loop {
        let ev = wf.events.recv_timeout(Duration::from_secs(30)).unwrap();
        update(&mut app, Msg::Workflow(ev.clone()));
        if matches!(ev, WorkflowEvent::Device { .. }) {
            break;
        }
    }
    let (mut calibrated, mut rests, mut stimulating) = (false, 0, false);
    for step in [
        WorkflowStep::Zeroing,
        WorkflowStep::Model,
        WorkflowStep::Session,
    ] {
        wf.commands.send(WorkflowCommand::Start(step)).unwrap();
        loop {
            let ev = wf.events.recv_timeout(Duration::from_secs(120)).unwrap();
            update(&mut app, Msg::Workflow(ev.clone()));
            let header = output_text(&app);
            match &ev {
                WorkflowEvent::Session(SessionEvent::Sample { pulse_width_us, .. })
                    if *pulse_width_us > 0.0 =>
                {
                    stimulating = true;
                    assert!(header.contains("STIMULATING"), "{header}");
                }
                WorkflowEvent::Session(
                    e @ (SessionEvent::Calibrated { .. }
                    | SessionEvent::Resting { .. }
                    | SessionEvent::WaitingForRelax { .. }),
                ) => {
                    calibrated |= matches!(e, SessionEvent::Calibrated { .. });
                    rests += usize::from(matches!(e, SessionEvent::Resting { .. }));
                    assert!(!header.contains("STIMULATING"), "after {e:?}: {header}");
                    for screen in [Step::Subject, Step::Zeroing, Step::Model, Step::Session] {
                        app.goto(screen);
                        let s = common::tui_rig::screen_of(&app);
                        assert!(!s.contains("STIMULATING"), "{screen:?} after {e:?}:\n{s}");
                    }
                    app.goto(Step::Session);
                }
                WorkflowEvent::StepFinished { step: s, ok } if *s == step => {
                    assert!(ok, "{step:?} failed");
                    break;
                }
                WorkflowEvent::Error(e) => panic!("{step:?}: {e}"),
                _ => {}
            }
        }
    }
    assert!(
        calibrated && stimulating && rests >= 2,
        "{calibrated} {stimulating} {rests}"
    );
    wf.commands.send(WorkflowCommand::Quit).unwrap();
}
