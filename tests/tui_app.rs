//! `App::apply` and `App::handle_key`: emergency stop from every screen and popup, quit
//! safety, acknowledgement, and a synthetic 3-iteration session.

use fes_ilc::session::{SessionEvent, StopCause};
use fes_ilc::tui::app::{Output, Overlay, Screen, SessionPhase, Step, UiCommand};
use fes_ilc::tui::fixtures::{self, session_events};
use fes_ilc::tui::{App, Theme};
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
    let mut r = fixtures::session_app(Theme::colour(), &session_events(3, 3, None, None, true));
    r.handle_key(ch('v'));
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
            let cmds = a.handle_key(k);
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
        let cmds = a.handle_key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL));
        assert_eq!(cmds.first(), Some(&UiCommand::EmergencyStop));
        assert_eq!(a.overlay, Some(Overlay::QuitConfirm));
    }
}

#[test]
fn key_release_does_nothing() {
    let mut a = fixtures::app(Theme::colour());
    let mut k = ch(' ');
    k.kind = KeyEventKind::Release;
    assert!(a.handle_key(k).is_empty());
}

#[test]
fn q_while_stimulating_asks_and_stops_before_quitting() {
    let mut a = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 2, Some(0.5), None, false),
    );
    assert!(matches!(a.status.output, Output::Stimulating { .. }));
    assert!(a.handle_key(ch('q')).is_empty(), "q alone never quits");
    assert_eq!(a.overlay, Some(Overlay::QuitConfirm));
    assert!(!a.quit);
    // n stays.
    assert!(a.handle_key(ch('n')).is_empty());
    assert_eq!(a.overlay, None);
    assert!(matches!(a.status.output, Output::Stimulating { .. }));
    // y: stop first, then quit.
    a.handle_key(ch('q'));
    let cmds = a.handle_key(ch('y'));
    assert_eq!(cmds, vec![UiCommand::EmergencyStop, UiCommand::Quit]);
    assert!(a.quit);
}

#[test]
fn q_when_idle_quits_after_confirmation_only() {
    let mut a = fixtures::app(Theme::colour());
    assert!(a.handle_key(ch('q')).is_empty());
    assert_eq!(a.handle_key(ch('y')), vec![UiCommand::Quit]);
}

#[test]
fn acknowledge_clears_the_banner_and_nothing_starts_before() {
    let mut a = fixtures::session_app(Theme::colour(), &[]);
    a.apply(&SessionEvent::Stopped {
        t_s: 3.0,
        cause: StopCause::SensorSilence { silent_ms: 60.0 },
    });
    assert!(a.stopped.is_some());
    // Enter while stopped acknowledges; it does not start the session.
    let cmds = a.handle_key(key(KeyCode::Enter));
    assert_eq!(cmds, vec![UiCommand::AcknowledgeStop]);
    assert!(a.stopped.is_none());
    // Now Enter starts.
    assert_eq!(
        a.handle_key(key(KeyCode::Enter)),
        vec![UiCommand::StartStep(Step::Session)]
    );
}

#[test]
fn start_and_redo_blocked_while_stopped() {
    let mut a = fixtures::session_app(Theme::colour(), &[]);
    a.handle_key(ch(' '));
    for k in [ch('r'), ch('p')] {
        assert!(a.handle_key(k).is_empty());
    }
    assert_eq!(a.handle_key(ch('a')), vec![UiCommand::AcknowledgeStop]);
}

#[test]
fn engine_stop_cause_replaces_operator_stop_and_keeps_wall_clock() {
    let mut a = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 1, Some(0.2), None, false),
    );
    a.handle_key(ch(' '));
    a.stopped.as_mut().unwrap().wall_clock = Some("10:00:00".into());
    a.apply(&SessionEvent::Stopped {
        t_s: 44.0,
        cause: StopCause::Operator,
    });
    let s = a.stopped.clone().unwrap();
    assert_eq!(s.t_s, Some(44.0));
    assert_eq!(s.wall_clock.as_deref(), Some("10:00:00"));
    // A second Space does not replace a device fault with "operator".
    a.apply(&SessionEvent::Stopped {
        t_s: 45.0,
        cause: StopCause::SensorSilence { silent_ms: 80.0 },
    });
    a.handle_key(ch(' '));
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
        a.apply(e);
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
    a.apply(&SessionEvent::Finished {
        t_s: 120.0,
        completed: true,
        summary: fes_ilc::signal::SessionSummary::from_iterations(&a.session.metrics),
    });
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
    assert_eq!(a.handle_key(ch('p')), vec![UiCommand::PauseAfterTrial]);
    assert!(a.session.pause_requested);
    assert_eq!(a.handle_key(ch('p')), vec![UiCommand::Resume]);
}

#[test]
fn demo_any_key_takes_control_but_space_stops_first() {
    let mut a = fixtures::app(Theme::colour());
    a.demo = true;
    assert_eq!(a.handle_key(ch('x')), vec![UiCommand::TakeControl]);
    assert!(!a.demo);
    a.demo = true;
    assert_eq!(
        a.handle_key(ch(' ')),
        vec![UiCommand::EmergencyStop, UiCommand::TakeControl]
    );
}

#[test]
fn workflow_navigation() {
    let mut a = fixtures::app(Theme::colour());
    fixtures::fill_subject(&mut a);
    a.handle_key(key(KeyCode::Down));
    assert_eq!(
        a.handle_key(key(KeyCode::Enter)),
        vec![UiCommand::SelectProfile("S-018".into())]
    );
    assert_eq!(a.screen, Screen::Step(Step::Zeroing));
    assert_eq!(
        a.handle_key(key(KeyCode::Enter)),
        vec![UiCommand::StartStep(Step::Zeroing)]
    );
    a.zeroing.result = Some(fes_ilc::tui::app::ZeroingResult::Accepted {
        offset_deg: 1.0,
        at: "now".into(),
    });
    assert!(a.handle_key(key(KeyCode::Enter)).is_empty());
    assert_eq!(a.screen, Screen::Step(Step::Electrodes));
    a.handle_key(key(KeyCode::Backspace));
    assert_eq!(a.screen, Screen::Step(Step::Zeroing));
    assert_eq!(
        a.handle_key(ch('r')),
        vec![UiCommand::StartStep(Step::Zeroing)]
    );
}
