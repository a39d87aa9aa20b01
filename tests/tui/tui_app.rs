//! `update` with keys and events: emergency stop from every screen and popup, quit
//! safety, acknowledgement, and a synthetic 3-iteration session.

use crate::common::fixtures;
use fes_ilc::session::{SessionEvent, StopCause};
use fes_ilc::tui::app::{
    Output, Overlay, PickerKind, PromptKind, Screen, SessionPhase, Step, UiCommand,
};
use fes_ilc::tui::{App, Theme};
use fes_ilc::tui::{Msg, update};
use fixtures::session_events;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};

fn key(c: KeyCode) -> KeyEvent {
    KeyEvent::new(c, KeyModifiers::NONE)
}
fn ch(c: char) -> KeyEvent {
    key(KeyCode::Char(c))
}

fn every_state() -> Vec<App> {
    let mut out = Vec::new();
    let base = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 2, Some(0.5), None, false),
    );
    for step in Step::ALL {
        for overlay in [None, Some(Overlay::Help), Some(Overlay::QuitConfirm)] {
            for demo in [false, true] {
                for stopped in [false, true] {
                    let mut a = base.clone();
                    a.goto(step);
                    a.overlay = overlay;
                    a.demo = demo;
                    if stopped {
                        a.note_stop(StopCause::Operator, Some(1.0));
                        a.overlay = overlay;
                    }
                    out.push(a);
                }
            }
        }
    }
    // Subject popups: search, new-profile prompt, field and device lists, record list.
    for keys in [
        &['/'][..],
        &['n', 'S'],
        &['e'],
        &['e', '\n'],
        &['d'],
        &['o'],
    ] {
        let mut a = fixtures::app(Theme::colour());
        fixtures::fill_subject(&mut a);
        for &k in keys {
            update(
                &mut a,
                Msg::Key(if k == '\n' {
                    key(KeyCode::Enter)
                } else {
                    ch(k)
                }),
            );
        }
        assert!(a.overlay.is_some(), "{keys:?}");
        out.push(a);
    }
    let mut p = base.clone();
    update(
        &mut p,
        Msg::Session(SessionEvent::Paused {
            iteration: 2,
            t_s: 60.0,
        }),
    );
    out.push(p);
    let mut r = fixtures::session_app(Theme::colour(), &session_events(3, 3, None, None, true));
    update(&mut r, Msg::Key(ch('v')));
    assert_eq!(r.screen, Screen::Replay);
    out.push(r.clone());
    r.overlay = Some(Overlay::Help);
    out.push(r);
    out
}

#[test]
fn space_and_esc_stop_first_on_every_screen_and_popup() {
    for app in every_state() {
        for k in [ch(' '), key(KeyCode::Esc)] {
            let mut a = app.clone();
            let cmds = update(&mut a, Msg::Key(k));
            assert_eq!(
                cmds.first(),
                Some(&UiCommand::EmergencyStop),
                "{:?} {:?} demo={} stopped={}",
                app.screen,
                app.overlay,
                app.demo,
                app.stopped.is_some()
            );
            assert!(!cmds.contains(&UiCommand::Quit));
            assert!(a.stopped.is_some(), "banner shown");
            assert_eq!(a.status.output, Output::Idle);
            assert_eq!(a.session.pulse_width_us, 0.0);
            assert!(a.overlay.is_none(), "popups closed so the banner is seen");
        }
        let mut a = app.clone();
        let cmds = update(
            &mut a,
            Msg::Key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL)),
        );
        assert_eq!(cmds.first(), Some(&UiCommand::EmergencyStop));
        assert_eq!(a.overlay, Some(Overlay::QuitConfirm));
    }
}

#[test]
fn key_release_does_nothing() {
    let mut a = fixtures::app(Theme::colour());
    let mut k = ch(' ');
    k.kind = KeyEventKind::Release;
    assert!(update(&mut a, Msg::Key(k)).is_empty());
}

#[test]
fn q_while_stimulating_asks_and_stops_before_quitting() {
    let mut a = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 2, Some(0.5), None, false),
    );
    assert!(matches!(a.status.output, Output::Stimulating { .. }));
    assert!(
        update(&mut a, Msg::Key(ch('q'))).is_empty(),
        "q alone never quits"
    );
    assert_eq!(a.overlay, Some(Overlay::QuitConfirm));
    assert!(!a.quit);
    // n stays.
    assert!(update(&mut a, Msg::Key(ch('n'))).is_empty());
    assert_eq!(a.overlay, None);
    assert!(matches!(a.status.output, Output::Stimulating { .. }));
    // y: stop first, then quit.
    update(&mut a, Msg::Key(ch('q')));
    let cmds = update(&mut a, Msg::Key(ch('y')));
    assert_eq!(cmds, vec![UiCommand::EmergencyStop, UiCommand::Quit]);
    assert!(a.quit);
}

#[test]
fn q_when_idle_quits_after_confirmation_only() {
    let mut a = fixtures::app(Theme::colour());
    assert!(update(&mut a, Msg::Key(ch('q'))).is_empty());
    assert_eq!(update(&mut a, Msg::Key(ch('y'))), vec![UiCommand::Quit]);
}

#[test]
fn acknowledge_clears_the_banner_and_nothing_starts_before() {
    let mut a = fixtures::session_app(Theme::colour(), &[]);
    update(
        &mut a,
        Msg::Session(SessionEvent::Stopped {
            t_s: 3.0,
            cause: StopCause::SensorSilence { silent_ms: 60.0 },
        }),
    );
    assert!(a.stopped.is_some());
    // Enter while stopped acknowledges; it does not start the session.
    let cmds = update(&mut a, Msg::Key(key(KeyCode::Enter)));
    assert_eq!(cmds, vec![UiCommand::AcknowledgeStop]);
    assert!(a.stopped.is_none());
    // Now Enter starts.
    assert_eq!(
        update(&mut a, Msg::Key(key(KeyCode::Enter))),
        vec![UiCommand::StartStep(Step::Session)]
    );
}

#[test]
fn start_and_redo_blocked_while_stopped() {
    let mut a = fixtures::session_app(Theme::colour(), &[]);
    update(&mut a, Msg::Key(ch(' ')));
    for k in [ch('r'), ch('p')] {
        assert!(update(&mut a, Msg::Key(k)).is_empty());
    }
    assert_eq!(
        update(&mut a, Msg::Key(ch('a'))),
        vec![UiCommand::AcknowledgeStop]
    );
}

#[test]
fn engine_stop_cause_replaces_operator_stop_and_keeps_wall_clock() {
    let mut a = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 1, Some(0.2), None, false),
    );
    update(&mut a, Msg::Key(ch(' ')));
    a.stopped.as_mut().unwrap().wall_clock = Some("10:00:00".into());
    update(
        &mut a,
        Msg::Session(SessionEvent::Stopped {
            t_s: 44.0,
            cause: StopCause::Operator,
        }),
    );
    let s = a.stopped.clone().unwrap();
    assert_eq!(s.t_s, Some(44.0));
    assert_eq!(s.wall_clock.as_deref(), Some("10:00:00"));
    // A second Space does not replace a device fault with "operator".
    update(
        &mut a,
        Msg::Session(SessionEvent::Stopped {
            t_s: 45.0,
            cause: StopCause::SensorSilence { silent_ms: 80.0 },
        }),
    );
    update(&mut a, Msg::Key(ch(' ')));
    assert!(matches!(
        a.stopped.unwrap().cause,
        StopCause::SensorSilence { .. }
    ));
}

#[test]
fn three_iteration_session_fills_the_view() {
    let mut a = fixtures::session_app(Theme::colour(), &[]);
    let evs = session_events(3, 3, None, None, false);
    let mut saw_rest = false;
    for e in &evs {
        update(&mut a, Msg::Session(e.clone()));
        if let SessionPhase::Rest { .. } = a.session.phase {
            saw_rest = true;
            assert!(a.session.previous.is_none() || a.session.iteration >= 2);
        }
    }
    assert!(saw_rest);
    let s = &a.session;
    assert_eq!(s.iteration, 3);
    assert_eq!(s.metrics.len(), 3);
    assert!(s.metrics[2].mse_rad2 < s.metrics[0].mse_rad2);
    assert_eq!(s.current.measured_deg.len(), fixtures::N);
    assert_eq!(s.previous.as_ref().unwrap().iteration, 2);
    assert_eq!(s.history.len(), 3);
    assert_eq!(s.beta, Some(0.41 - 0.06));
    assert_eq!(s.update_ms, Some(18.0));
    assert!((s.trial_len_s() - 24.0).abs() < 1e-9);
    // Finishing completed moves to the summary.
    let summary = fes_ilc::signal::SessionSummary::from_iterations(&a.session.metrics);
    update(
        &mut a,
        Msg::Session(SessionEvent::Finished {
            t_s: 120.0,
            completed: true,
            summary,
        }),
    );
    assert_eq!(a.screen, Screen::Step(Step::Summary));
    assert_eq!(a.status.output, Output::Idle);
    assert!(a.step_done(Step::Session));
}

#[test]
fn running_trial_shows_running_mse_and_stimulating_output() {
    let a = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 2, Some(0.5), None, false),
    );
    assert!(a.session.running_mse().is_some());
    assert!(matches!(a.status.output, Output::Stimulating { pw_us } if pw_us > 0.0));
    assert!((a.session.trial_time_s() - 12.0).abs() < 1e-9);
}

#[test]
fn pause_after_trial_toggles() {
    let mut a = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 2, Some(0.5), None, false),
    );
    assert_eq!(
        update(&mut a, Msg::Key(ch('p'))),
        vec![UiCommand::PauseAfterTrial]
    );
    assert!(a.session.pause_requested);
    assert_eq!(update(&mut a, Msg::Key(ch('p'))), vec![UiCommand::Resume]);
}

#[test]
fn demo_any_key_takes_control_but_space_stops_first() {
    let mut a = fixtures::app(Theme::colour());
    a.demo = true;
    assert_eq!(
        update(&mut a, Msg::Key(ch('x'))),
        vec![UiCommand::TakeControl]
    );
    assert!(!a.demo);
    a.demo = true;
    assert_eq!(
        update(&mut a, Msg::Key(ch(' '))),
        vec![UiCommand::EmergencyStop, UiCommand::TakeControl]
    );
}

#[test]
fn workflow_navigation() {
    let mut a = fixtures::app(Theme::colour());
    fixtures::fill_subject(&mut a);
    update(&mut a, Msg::Key(key(KeyCode::Down)));
    assert_eq!(
        update(&mut a, Msg::Key(key(KeyCode::Enter))),
        vec![UiCommand::SelectProfile("S-018".into())]
    );
    assert_eq!(a.screen, Screen::Step(Step::Zeroing));
    assert_eq!(
        update(&mut a, Msg::Key(key(KeyCode::Enter))),
        vec![UiCommand::StartStep(Step::Zeroing)]
    );
    a.zeroing.result = Some(fes_ilc::tui::app::ZeroingResult::Accepted {
        offset_deg: 1.0,
        at: "now".into(),
    });
    assert!(update(&mut a, Msg::Key(key(KeyCode::Enter))).is_empty());
    assert_eq!(a.screen, Screen::Step(Step::Electrodes));
    update(&mut a, Msg::Key(key(KeyCode::Backspace)));
    assert_eq!(a.screen, Screen::Step(Step::Zeroing));
    assert_eq!(
        update(&mut a, Msg::Key(ch('r'))),
        vec![UiCommand::StartStep(Step::Zeroing)]
    );
}

fn subject_app() -> App {
    let mut a = fixtures::app(Theme::colour());
    fixtures::fill_subject(&mut a);
    a
}

#[test]
fn search_filters_as_you_type_and_enter_keeps_the_filter() {
    let mut a = subject_app();
    update(&mut a, Msg::Key(ch('/')));
    assert_eq!(a.overlay, Some(Overlay::Prompt));
    for c in "h-0".chars() {
        assert!(update(&mut a, Msg::Key(ch(c))).is_empty());
    }
    assert_eq!(a.subject.visible().len(), 1);
    assert_eq!(a.subject.current().unwrap().id, "H-001");
    update(&mut a, Msg::Key(key(KeyCode::Enter)));
    assert_eq!(a.overlay, None);
    assert_eq!(a.subject.filter, "h-0");
    // Enter now uses the filtered profile.
    assert_eq!(
        update(&mut a, Msg::Key(key(KeyCode::Enter))),
        vec![UiCommand::SelectProfile("H-001".into())]
    );
    // Backspace to empty clears the filter and closes the search.
    let mut a = subject_app();
    update(&mut a, Msg::Key(ch('/')));
    update(&mut a, Msg::Key(ch('x')));
    assert!(a.subject.visible().is_empty());
    update(&mut a, Msg::Key(key(KeyCode::Backspace)));
    assert_eq!(a.subject.visible().len(), 4);
    update(&mut a, Msg::Key(key(KeyCode::Backspace)));
    assert_eq!(a.overlay, None);
}

#[test]
fn typing_q_or_h_in_a_prompt_is_text_and_space_still_stops() {
    let mut a = subject_app();
    update(&mut a, Msg::Key(ch('n')));
    for c in "qh?".chars() {
        assert!(update(&mut a, Msg::Key(ch(c))).is_empty());
    }
    assert_eq!(a.prompt.as_ref().unwrap().input, "qh?");
    assert!(!a.quit);
    let cmds = update(&mut a, Msg::Key(ch(' ')));
    assert_eq!(cmds, vec![UiCommand::EmergencyStop]);
    assert!(a.prompt.is_none() && a.overlay.is_none());
    assert!(a.stopped.is_some());
}

#[test]
fn new_profile_prompt_chooses_subject_and_arm_then_creates() {
    let mut a = subject_app();
    update(&mut a, Msg::Key(ch('n')));
    assert_eq!(a.prompt.as_ref().unwrap().kind, PromptKind::NewProfile);
    for c in "S-019".chars() {
        update(&mut a, Msg::Key(ch(c)));
    }
    // The subject or device next (with the limits it brings), then the arm.
    assert!(update(&mut a, Msg::Key(key(KeyCode::Enter))).is_empty());
    let p = a.picker.as_ref().unwrap();
    assert_eq!(p.kind, PickerKind::NewDevice { id: "S-019".into() });
    assert!(p.labels[0].contains("max 550 µs"), "{:?}", p.labels);
    assert!(update(&mut a, Msg::Key(key(KeyCode::Enter))).is_empty());
    assert!(matches!(
        a.picker.as_ref().unwrap().kind,
        PickerKind::NewArm { .. }
    ));
    assert_eq!(
        update(&mut a, Msg::Key(key(KeyCode::Enter))),
        vec![UiCommand::CreateProfile {
            id: "S-019".into(),
            device: "sim:unimpaired-1".into()
        }]
    );
    // The header names it once the workflow has created it (a refusal leaves the
    // header as it was).
    assert_eq!(a.status.subject_id.as_deref(), Some("S-017"));
    assert_eq!(
        a.subject.pending.as_ref().map(|p| p.0.as_str()),
        Some("S-019")
    );
    a.subject.pending = None;
    // A shipped subject file, right arm.
    update(&mut a, Msg::Key(ch('n')));
    for c in "S-020".chars() {
        update(&mut a, Msg::Key(ch(c)));
    }
    update(&mut a, Msg::Key(key(KeyCode::Enter)));
    for _ in 0..a.picker.as_ref().unwrap().values.len() {
        update(&mut a, Msg::Key(key(KeyCode::Down)));
    }
    update(&mut a, Msg::Key(key(KeyCode::Enter)));
    let first = a.picker.as_ref().unwrap().values[0].clone();
    assert!(first.starts_with("assets/subjects/"), "{first}");
    update(&mut a, Msg::Key(key(KeyCode::Enter)));
    update(&mut a, Msg::Key(key(KeyCode::Down)));
    assert_eq!(
        update(&mut a, Msg::Key(key(KeyCode::Enter))),
        vec![
            UiCommand::CreateProfile {
                id: "S-020".into(),
                device: format!("sim:{first}")
            },
            UiCommand::EditProfile {
                id: "S-020".into(),
                key: "arm".into(),
                value: "right".into()
            }
        ]
    );
    // Tab cancels; an empty Enter does nothing.
    update(&mut a, Msg::Key(ch('n')));
    update(&mut a, Msg::Key(key(KeyCode::Tab)));
    assert_eq!(a.overlay, None);
    update(&mut a, Msg::Key(ch('n')));
    assert!(update(&mut a, Msg::Key(key(KeyCode::Enter))).is_empty());
    // Without a profiles directory there is nothing to create.
    let mut a = subject_app();
    a.subject.store_dir = None;
    update(&mut a, Msg::Key(ch('n')));
    assert_eq!(a.overlay, None);
    assert!(a.subject.error.is_some());
}

#[test]
fn edit_a_field_and_pick_a_device() {
    let mut a = subject_app();
    update(&mut a, Msg::Key(ch('e')));
    assert!(matches!(
        a.picker.as_ref().unwrap().kind,
        PickerKind::Field { .. }
    ));
    update(&mut a, Msg::Key(key(KeyCode::Enter)));
    assert_eq!(a.prompt.as_ref().unwrap().input, "600");
    for _ in 0..3 {
        update(&mut a, Msg::Key(key(KeyCode::Backspace)));
    }
    for c in "550".chars() {
        update(&mut a, Msg::Key(ch(c)));
    }
    assert_eq!(
        update(&mut a, Msg::Key(key(KeyCode::Enter))),
        vec![UiCommand::EditProfile {
            id: "S-017".into(),
            key: "stimulation.max_pw_us".into(),
            value: "550".into()
        }]
    );
    update(&mut a, Msg::Key(ch('d')));
    assert_eq!(
        a.picker.as_ref().unwrap().selected,
        2,
        "current device highlighted"
    );
    update(&mut a, Msg::Key(key(KeyCode::Down)));
    update(&mut a, Msg::Key(key(KeyCode::Down)));
    assert_eq!(
        update(&mut a, Msg::Key(key(KeyCode::Enter))),
        vec![UiCommand::EditProfile {
            id: "S-017".into(),
            key: "device.stimulator".into(),
            value: "serial:/dev/ttyUSB0".into()
        }]
    );
    // An invalid file cannot be edited or used.
    a.subject.selected = 3;
    update(&mut a, Msg::Key(ch('e')));
    assert_eq!(a.overlay, None);
    assert!(update(&mut a, Msg::Key(key(KeyCode::Enter))).is_empty());
    assert!(a.subject.error.as_deref().unwrap().contains("broken"));
}

#[test]
fn record_list_opens_a_record_and_the_replay_returns_to_its_screen() {
    let mut a = subject_app();
    assert_eq!(
        update(&mut a, Msg::Key(ch('o'))),
        vec![UiCommand::ListRecords]
    );
    let (labels, values) = fixtures::record_list();
    a.show_records(labels, values.clone());
    update(&mut a, Msg::Key(key(KeyCode::Down)));
    assert_eq!(
        update(&mut a, Msg::Key(key(KeyCode::Enter))),
        vec![UiCommand::OpenRecord(values[1].clone())]
    );
    let s = fixtures::session_app(Theme::colour(), &session_events(3, 3, None, None, true));
    a.open_replay(fes_ilc::tui::app::ReplayView {
        source: "x".into(),
        trials: s.session.history.clone(),
        index: 0,
    });
    assert_eq!(a.screen, Screen::Replay);
    update(&mut a, Msg::Key(ch('x')));
    assert_eq!(a.screen, Screen::Step(Step::Subject));
    // Not while a session runs.
    let mut b = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 2, Some(0.5), None, false),
    );
    assert!(update(&mut b, Msg::Key(ch('o'))).is_empty());
}

#[test]
fn pause_during_rest_holds_and_counts_as_running() {
    let mut a = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 2, None, Some(9.0), false),
    );
    assert!(matches!(a.session.phase, SessionPhase::Rest { .. }));
    assert_eq!(
        update(&mut a, Msg::Key(ch('p'))),
        vec![UiCommand::PauseAfterTrial]
    );
    update(
        &mut a,
        Msg::Session(SessionEvent::Paused {
            iteration: 2,
            t_s: 80.0,
        }),
    );
    assert_eq!(a.session.phase, SessionPhase::Paused);
    assert!(a.stimulation_active(), "q must ask and stop while paused");
    update(&mut a, Msg::Key(ch('q')));
    assert_eq!(
        update(&mut a, Msg::Key(ch('y'))),
        vec![UiCommand::EmergencyStop, UiCommand::Quit]
    );
    let mut a = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 2, None, Some(9.0), false),
    );
    update(&mut a, Msg::Key(ch('p')));
    update(
        &mut a,
        Msg::Session(SessionEvent::Paused {
            iteration: 2,
            t_s: 80.0,
        }),
    );
    assert_eq!(update(&mut a, Msg::Key(ch('p'))), vec![UiCommand::Resume]);
    update(
        &mut a,
        Msg::Session(SessionEvent::Resumed {
            iteration: 2,
            t_s: 90.0,
        }),
    );
    assert!(!a.session.pause_requested);
}

#[test]
fn record_round_trip_replays_every_iteration() {
    use fes_ilc::session::record::{RecordConfig, RecordWriter, SessionRecord};
    let root = tempfile::tempdir().unwrap();
    let rc = RecordConfig {
        subject_id: "S-017".into(),
        device: "sim:stroke-1".into(),
        controller: "npoilc".into(),
        trajectory: "bell:50".into(),
        iterations: 3,
        trial_s: 24.0,
        rest_s: 15.0,
        max_rest_s: None,
        seed: None,
        model_sha256: None,
        software_version: String::new(),
        started: String::new(),
        extra: Default::default(),
        profile: None,
    };
    let mut w = RecordWriter::create(root.path(), &rc).unwrap();
    for e in &session_events(3, 3, None, None, true) {
        w.on_event(e).unwrap();
    }
    let dir = w.finish().unwrap();
    let rec = SessionRecord::load(&dir).unwrap();
    let r = fes_ilc::tui::glue::replay_from_record(&rec);
    assert_eq!(r.trials.len(), 3);
    assert!(r.source.contains("completed"), "{}", r.source);
    for (i, t) in r.trials.iter().enumerate() {
        assert_eq!(t.iteration, i + 1);
        assert_eq!(t.measured_deg.len(), fixtures::N);
        assert_eq!(t.desired_deg.len(), fixtures::N);
        let m = t.metrics.expect("metrics from iterations.csv");
        assert_eq!(m.iteration, i + 1);
    }
    assert!(fes_ilc::tui::glue::record_label(&dir).contains("completed · 3/3 it."));

    // Export from the Summary: `c` asks for the CSV of this record; the command thread's
    // answer names the file, which the Summary then shows.
    let mut a = fixtures::session_app(Theme::monochrome(), &session_events(3, 3, None, None, true));
    assert_eq!(a.screen, Screen::Step(Step::Summary));
    a.session.record_path = Some(dir.display().to_string());
    let cmds = update(&mut a, Msg::Key(ch('c')));
    assert_eq!(cmds, vec![UiCommand::ExportCsv(dir.display().to_string())]);
    let answer = fes_ilc::tui::glue::answer(&cmds[0], None).expect("answered");
    update(&mut a, answer);
    // Beside the record, never inside it (records are never modified).
    let csv = dir.with_file_name(format!(
        "{}.csv",
        dir.file_name().unwrap().to_string_lossy()
    ));
    assert_eq!(a.session.export_path.as_deref(), csv.to_str());
    assert!(!dir.join("export.csv").exists());
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 1 + 3 * fixtures::N);
    assert!(text.starts_with("subject_id,controller,trajectory,iteration,k,t_s,trial_t_s"));
    let screen = fes_ilc::tui::render::buffer_to_string(&fes_ilc::tui::render::render_to_buffer(
        &a, 120, 40,
    ));
    assert!(
        screen.contains("CSV written beside the record: "),
        "{screen}"
    );
    // A second export keeps the first.
    let again = fes_ilc::tui::glue::answer(&cmds[0], None).expect("answered");
    update(&mut a, again);
    assert!(
        a.session
            .export_path
            .as_deref()
            .unwrap()
            .ends_with("-2.csv")
    );
    assert!(csv.exists());
    // Without a record there is nothing to export: a notice, no command.
    a.session.record_path = None;
    assert!(update(&mut a, Msg::Key(ch('c'))).is_empty());
    assert!(a.notice.as_deref().unwrap().contains("no record"));
}

#[test]
fn workflow_profile_events_fill_the_subject_screen() {
    use fes_ilc::profile::{ArmSide, ElectrodeCheckEntry, Profile, Verdict};
    use fes_ilc::workflow::{ProfileEntry, WorkflowEvent};
    let mut a = fixtures::app(Theme::colour());
    let mut p = Profile::new_sim("T-1", "stroke-1", ArmSide::Right).unwrap();
    p.push_electrode_check(ElectrodeCheckEntry {
        timestamp: "2026-01-01T00:00:00Z".into(),
        verdict: Verdict::Good,
        threshold_us: Some(150.0),
        gain_deg_per_100us: Some(5.0),
        note: None,
    });
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Profiles {
            dir: Some("/tmp/p".into()),
            profiles: vec![
                ProfileEntry {
                    id: "T-1".into(),
                    path: None,
                    profile: Ok(p.clone()),
                },
                ProfileEntry {
                    id: "bad".into(),
                    path: None,
                    profile: Err("bad.toml:1: oops".into()),
                },
            ],
        }),
    );
    assert_eq!(a.subject.profiles.len(), 2);
    assert_eq!(a.subject.profiles[0].checks.len(), 1);
    assert!(a.subject.profiles[1].invalid.is_some());
    p.last_session = Some(fes_ilc::profile::LastSession {
        path: "/r/x".into(),
        timestamp: None,
    });
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Profile {
            profile: Box::new(p),
            saved: Some("/tmp/p/T-1.toml".into()),
        }),
    );
    assert_eq!(a.status.subject_id.as_deref(), Some("T-1"));
    assert_eq!(a.status.arm.as_deref(), Some("right arm"));
    assert_eq!(a.subject.profiles[0].last_session.as_deref(), Some("/r/x"));
    assert!(!a.subject.profiles[0].unsaved);
    // The UI commands reach the workflow.
    use fes_ilc::workflow::WorkflowCommand;
    assert_eq!(
        fes_ilc::tui::glue::to_workflow(&UiCommand::SelectProfile("T-1".into())),
        Some(WorkflowCommand::SelectProfile("T-1".into()))
    );
    assert_eq!(
        fes_ilc::tui::glue::to_workflow(&UiCommand::ListRecords),
        None
    );
}

/// A session that calibrates again because the target was raised says so where the
/// operator is looking: on the Session screen's footer.
#[test]
fn the_session_screen_says_why_a_saved_model_is_calibrated_again() {
    use fes_ilc::workflow::{ModelEvent, WorkflowEvent};
    let mut a = fixtures::app(Theme::monochrome());
    fixtures::fill_model(&mut a, true);
    a.goto(Step::Session);
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Model(ModelEvent::Warning {
            message: "the model was calibrated for a 50.0° peak (reached 48.8° at 380 µs); \
                      this session asks for 75.0°, so it calibrates again"
                .into(),
        })),
    );
    let screen = fes_ilc::tui::render::buffer_to_string(&fes_ilc::tui::render::render_to_buffer(
        &a, 120, 40,
    ));
    assert!(
        screen.contains("the model was calibrated for a 50.0° peak"),
        "why on the Session screen:\n{screen}"
    );
}

#[test]
fn the_model_screen_says_why_the_profile_model_was_not_used() {
    use fes_ilc::workflow::{ModelEvent, WorkflowEvent, WorkflowStep};
    let mut a = fixtures::app(Theme::monochrome());
    fixtures::fill_model(&mut a, true);
    a.goto(Step::Model);
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::StepStarted(WorkflowStep::Model)),
    );
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Model(ModelEvent::Warning {
            message: "the profile's model /m/x.json is missing: pretraining again".into(),
        })),
    );
    let screen = fes_ilc::tui::render::buffer_to_string(&fes_ilc::tui::render::render_to_buffer(
        &a, 120, 40,
    ));
    assert!(
        screen.contains("model /m/x.json is missing"),
        "warning on the Model screen:\n{screen}"
    );
    // A new run of the step clears it.
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::StepStarted(WorkflowStep::Model)),
    );
    assert_eq!(a.model.warning, None);
    // A (re)opened device starts the workflow over: the model must be obtained again.
    fixtures::fill_model(&mut a, true);
    fixtures::fill_zeroing(&mut a, None);
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Device {
            name: "sim:stroke-1".into(),
            connected: Ok("sim".into()),
        }),
    );
    assert!(!a.model.ready);
    assert!(a.zeroing.result.is_none());
}

#[test]
fn r_in_the_device_list_looks_for_serial_ports_again() {
    let mut a = subject_app();
    update(&mut a, Msg::Key(ch('d')));
    let before = a.picker.clone().unwrap();
    let current = before.values[before.selected].clone();
    assert_eq!(
        update(&mut a, Msg::Key(ch('r'))),
        vec![UiCommand::ListDevices]
    );
    assert_eq!(a.overlay, Some(Overlay::Picker), "the list stays open");
    // A port plugged in since startup appears; the highlighted device stays highlighted.
    let mut now = vec!["serial:/dev/ttyACM0".to_string()];
    now.extend(before.values.iter().cloned());
    a.show_devices(now.clone());
    let p = a.picker.as_ref().unwrap();
    assert_eq!(p.values, now);
    assert_eq!(p.values[p.selected], current);
    assert_eq!(a.subject.device_choices, now);
    // Space still stops first in the refreshed list.
    assert_eq!(
        update(&mut a, Msg::Key(ch(' '))).first(),
        Some(&UiCommand::EmergencyStop)
    );
    // In the record list r lists the records again; in a field list it does nothing.
    let mut a = subject_app();
    update(&mut a, Msg::Key(ch('o')));
    assert_eq!(
        update(&mut a, Msg::Key(ch('r'))),
        vec![UiCommand::ListRecords]
    );
    let mut a = subject_app();
    update(&mut a, Msg::Key(ch('e')));
    assert!(update(&mut a, Msg::Key(ch('r'))).is_empty());
    assert_eq!(a.overlay, Some(Overlay::Picker));
    // The help overlay lists the key, at both sizes.
    for (w, h) in [(80, 24), (120, 40)] {
        let mut a = subject_app();
        a.overlay = Some(Overlay::Help);
        let s = fes_ilc::tui::render::buffer_to_string(&fes_ilc::tui::render::render_to_buffer(
            &a, w, h,
        ));
        assert!(s.contains("refresh the list"), "{w}x{h}:\n{s}");
    }
}

/// Ctrl-Z does not suspend (a stopped process could not stop stimulation): on every
/// screen and popup it is refused with the reason on screen, nothing else happens —
/// output carries on under the running checks, no command reaches the core.
#[test]
fn ctrl_z_is_refused_with_the_reason_on_screen() {
    use fes_ilc::tui::app::SUSPEND_REFUSED;
    use fes_ilc::tui::render::{buffer_to_string, render_to_buffer};
    for app in every_state() {
        let mut a = app.clone();
        let cmds = update(
            &mut a,
            Msg::Key(KeyEvent::new(KeyCode::Char('z'), KeyModifiers::CONTROL)),
        );
        assert!(cmds.is_empty(), "{:?}: {cmds:?}", app.screen);
        assert_eq!(a.notice.as_deref(), Some(SUSPEND_REFUSED));
        assert_eq!(a.overlay, app.overlay, "popups stay");
        assert_eq!(a.demo, app.demo);
        assert!(!a.quit);
    }
    let mut a = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 2, Some(0.5), None, false),
    );
    update(
        &mut a,
        Msg::Key(KeyEvent::new(KeyCode::Char('z'), KeyModifiers::CONTROL)),
    );
    for (w, h) in [(80, 24), (120, 40)] {
        let text = buffer_to_string(&render_to_buffer(&a, w, h));
        assert!(text.contains("Ctrl-Z refused"), "{w}x{h}:\n{text}");
    }
}

#[test]
fn the_electrode_screen_shows_what_the_device_cannot_detect() {
    use fes_ilc::workflow::{ElectrodeEvent, WorkflowEvent};
    let mut a = fixtures::app(Theme::monochrome());
    a.goto(Step::Electrodes);
    let warning = "at 12 mA the RehaMove3 cannot detect electrode errors (it needs at least 15 mA)";
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Electrodes(ElectrodeEvent::Started {
            ramp_us_per_s: 20.0,
            cap_us: 300.0,
            warning: Some(warning.into()),
        })),
    );
    let screen = fes_ilc::tui::render::buffer_to_string(&fes_ilc::tui::render::render_to_buffer(
        &a, 160, 50,
    ));
    assert!(
        screen.contains("⚠ at 12 mA the RehaMove3 cannot")
            && screen.contains("detect electrode errors"),
        "warning on the electrode screen:\n{screen}"
    );
}
