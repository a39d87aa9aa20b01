//! Snapshots of every screen at 80×24 and 120×40 (TestBackend buffer → text), plus the
//! STOPPED banner, help, quit confirmation, demo banner and NO_COLOR rendering, and
//! resize safety down to tiny sizes.

use crate::common::fixtures;
use fes_ilc::session::{SessionEvent, StopCause};
use fes_ilc::tui::app::{Overlay, Step, ZeroingResult};
use fes_ilc::tui::glue::replay_from_record;
use fes_ilc::tui::render::{buffer_to_string, render_to_buffer};
use fes_ilc::tui::{App, Theme};
use fes_ilc::tui::{Msg, update};
use fixtures::session_events;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::style::Color;

const SIZES: [(u16, u16); 2] = [(80, 24), (120, 40)];

fn snap(name: &str, app: &App) {
    for (w, h) in SIZES {
        let text = buffer_to_string(&render_to_buffer(app, w, h));
        insta::assert_snapshot!(format!("{name}_{w}x{h}"), text);
    }
}

fn key(c: KeyCode) -> KeyEvent {
    KeyEvent::new(c, KeyModifiers::NONE)
}

fn ch(c: char) -> KeyEvent {
    key(KeyCode::Char(c))
}

/// Fixture events through the real record writer and back.
fn recorded_session() -> fes_ilc::session::record::SessionRecord {
    use fes_ilc::session::record::{RecordConfig, RecordWriter, SessionRecord};
    let root = tempfile::tempdir().unwrap();
    let rc = RecordConfig {
        subject_id: "S-018".into(),
        device: "sim:stroke-2".into(),
        controller: "npoilc".into(),
        trajectory: "bell:50".into(),
        iterations: 10,
        trial_s: 24.0,
        rest_s: 15.0,
        max_rest_s: None,
        seed: Some(1),
        model_sha256: None,
        software_version: String::new(),
        started: String::new(),
        extra: Default::default(),
        profile: None,
    };
    let mut w = RecordWriter::create(root.path(), &rc).unwrap();
    let mut evs = session_events(10, 2, Some(0.4), None, false);
    evs.push(SessionEvent::Stopped {
        t_s: 88.0,
        cause: StopCause::Operator,
    });
    for e in &evs {
        w.on_event(e).unwrap();
    }
    let dir = w.finish().unwrap();
    // Loaded into memory: the temp dir may go.
    SessionRecord::load(&dir).unwrap()
}

/// The stroke-1 sine finding: the input sat at the maximum while the arm fell short.
fn fatigue_event() -> SessionEvent {
    use fes_ilc::session::fatigue::{FatigueFinding, FatigueSign};
    SessionEvent::FatigueSuspected {
        t_s: 117.0,
        finding: FatigueFinding {
            iteration: 3,
            sign: FatigueSign::AtLimit {
                share: 0.24,
                shortfall_deg: 5.4,
            },
            peak_us: 599.0,
            max_pw_us: 600.0,
            longest_rest_s: Some(45.0),
        },
    }
}

/// A calibration like `run --subject assets/subjects/moderate-stroke.toml` reports.
fn calibration_report() -> fes_ilc::session::calibration::CalibrationReport {
    serde_json::from_value(serde_json::json!({
        "prior_e_mse_rad2": 1.67, "warped_e_mse_rad2": 2.1e-2, "e_mse_rad2": 1.67e-3,
        "warp_a": 1.3, "warp_b_us": 40.0, "dynamics_refit": true, "samples": 6200,
        "stimulation_s": 57.0, "threshold_us": 262.0, "top_us": 508.0,
        "peak_angle_deg": 48.9, "fit_ms": 800.0, "desired_peak_deg": 50.0,
        "margin_deg": 10.0, "guard_episodes": 0
    }))
    .unwrap()
}

/// `n` samples of the calibration trial (iteration 0): a ramp to 300 µs, its desired
/// angle the session's desired peak (50°) as the engine sends it.
fn calibration_samples(n: usize) -> Vec<SessionEvent> {
    (1..=n)
        .map(|k| {
            let pw = (k as f64 * 0.4).min(300.0);
            SessionEvent::Sample {
                iteration: 0,
                k,
                t_s: k as f64 * 0.01,
                desired_rad: 50f64.to_radians(),
                angle_rad: ((pw - 200.0).max(0.0) * 0.3).to_radians(),
                pulse_width_us: pw,
                control_signal: 0.0,
            }
        })
        .collect()
}

/// Every state the snapshots pin, by name.
fn states() -> Vec<(&'static str, App)> {
    let c = Theme::colour();
    let mut v = Vec::new();

    let mut a = fixtures::app(c);
    fixtures::fill_subject(&mut a);
    a.subject.selected = 1;
    v.push(("subject", a));

    // Search: typing filters the list (shown in the list's title).
    let mut a = fixtures::app(c);
    fixtures::fill_subject(&mut a);
    update(&mut a, Msg::Key(ch('/')));
    for c in "s-01".chars() {
        update(&mut a, Msg::Key(ch(c)));
    }
    v.push(("subject_search", a));

    let mut a = fixtures::app(c);
    fixtures::fill_subject(&mut a);
    update(&mut a, Msg::Key(ch('n')));
    for c in "S-019".chars() {
        update(&mut a, Msg::Key(ch(c)));
    }
    v.push(("subject_new_profile", a.clone()));
    // The subject or device next, each with the limits it brings; then
    // the arm; then the profile is being created (the header names it once the
    // profile store confirms it).
    update(&mut a, Msg::Key(key(KeyCode::Enter)));
    update(&mut a, Msg::Key(key(KeyCode::Down)));
    update(&mut a, Msg::Key(key(KeyCode::Down)));
    v.push(("subject_new_device", a.clone()));
    update(&mut a, Msg::Key(key(KeyCode::Enter)));
    update(&mut a, Msg::Key(key(KeyCode::Down)));
    v.push(("subject_new_arm", a.clone()));
    update(&mut a, Msg::Key(key(KeyCode::Enter)));
    v.push(("subject_new_created", a));

    let mut a = fixtures::app(c);
    fixtures::fill_subject(&mut a);
    update(&mut a, Msg::Key(ch('e')));
    v.push(("subject_edit_fields", a.clone()));
    update(&mut a, Msg::Key(key(KeyCode::Enter)));
    for _ in 0..3 {
        update(&mut a, Msg::Key(key(KeyCode::Backspace)));
    }
    for c in "550".chars() {
        update(&mut a, Msg::Key(ch(c)));
    }
    v.push(("subject_edit_value", a));

    let mut a = fixtures::app(c);
    fixtures::fill_subject(&mut a);
    update(&mut a, Msg::Key(ch('d')));
    update(&mut a, Msg::Key(key(KeyCode::Down)));
    v.push(("subject_device_picker", a));

    let mut a = fixtures::app(c);
    fixtures::fill_subject(&mut a);
    update(&mut a, Msg::Key(ch('o')));
    let (labels, values) = fixtures::record_list();
    a.show_records(labels, values);
    v.push(("record_picker", a));

    let mut a = fixtures::app(c);
    fixtures::fill_subject(&mut a);
    a.subject.chosen = Some("S-017".into());
    fixtures::fill_zeroing(&mut a, None);
    a.goto(Step::Zeroing);
    v.push(("zeroing_recording", a));

    let mut a = fixtures::app(c);
    fixtures::fill_zeroing(
        &mut a,
        Some(ZeroingResult::Rejected {
            reason: "arm moved (spread 1.30° > 0.50°)".into(),
        }),
    );
    a.zeroing.spread_deg = Some(1.3);
    a.goto(Step::Zeroing);
    v.push(("zeroing_rejected", a));

    let mut a = fixtures::app(c);
    fixtures::fill_electrodes(&mut a, false);
    a.status.output = fes_ilc::tui::app::Output::Stimulating { pw_us: 180.0 };
    a.goto(Step::Electrodes);
    v.push(("electrodes_ramp", a));

    let mut a = fixtures::app(c);
    fixtures::fill_electrodes(&mut a, true);
    a.goto(Step::Electrodes);
    v.push(("electrodes_done", a));

    let mut a = fixtures::app(c);
    fixtures::fill_model(&mut a, false);
    a.goto(Step::Model);
    v.push(("model_pretraining", a));

    let mut a = fixtures::app(c);
    fixtures::fill_model(&mut a, true);
    a.goto(Step::Model);
    v.push(("model_ready", a.clone()));

    // The Model step says the session calibrates first, then (after
    // the calibration) shows its fit and its cost in stimulation time.
    a.model.calibrates = true;
    v.push(("model_calibrates", a.clone()));
    a.model.calibrates = false;
    a.model.calibration = Some(calibration_report().fit);
    v.push(("model_calibrated", a));

    // The calibration trial live on the Session screen, then its result beside trial 1.
    let mut a = fixtures::session_app(c, &calibration_samples(1800));
    a.session.plan = Some(fes_ilc::tui::app::PlanSummary::of(
        &fes_ilc::profile::Profile::new_sim("S-017", "stroke-1", fes_ilc::profile::ArmSide::Left)
            .unwrap(),
        None,
    ));
    v.push(("session_calibrating", a.clone()));
    update(
        &mut a,
        Msg::Session(SessionEvent::Calibrated {
            t_s: 62.0,
            report: calibration_report(),
        }),
    );
    for e in session_events(10, 0, Some(0.3), None, false) {
        update(&mut a, Msg::Session(e));
    }
    v.push(("session_calibrated", a.clone()));
    let mut a = fixtures::session_app(c, &session_events(3, 3, None, None, true));
    update(
        &mut a,
        Msg::Session(SessionEvent::Calibrated {
            t_s: 62.0,
            report: calibration_report(),
        }),
    );
    a.goto(Step::Summary);
    v.push(("summary_calibrated", a));

    let a = fixtures::session_app(c, &session_events(10, 3, Some(0.55), None, false));
    v.push(("session_trial", a));

    let a = fixtures::session_app(c, &session_events(10, 3, None, Some(12.0), false));
    v.push(("session_rest", a));

    // "Pause after trial" requested mid-trial, its title whole at 80×24.
    let mut a = fixtures::session_app(c, &session_events(10, 3, Some(0.55), None, false));
    update(&mut a, Msg::Key(ch('p')));
    v.push(("session_pause_requested", a));

    // The fatigue finding with its advice, live and in the Summary.
    let mut evs = session_events(3, 3, None, None, false);
    evs.push(fatigue_event());
    let mut a = fixtures::session_app(c, &evs);
    v.push(("session_fatigue", a.clone()));
    let summary = fes_ilc::signal::SessionSummary::from_iterations(&a.session.metrics);
    update(
        &mut a,
        Msg::Session(SessionEvent::Finished {
            t_s: 120.0,
            completed: true,
            summary,
        }),
    );
    a.session.record_path = Some("~/.local/share/fes-ilc/sessions/S-017-2026-03-09-1052".into());
    v.push(("summary_fatigue", a));

    let mut evs = session_events(10, 3, None, Some(0.0), false);
    evs.push(SessionEvent::Paused {
        iteration: 3,
        t_s: 118.0,
    });
    let a = fixtures::session_app(c, &evs);
    v.push(("session_paused", a));

    let mut evs = session_events(10, 3, Some(0.55), None, false);
    evs.push(SessionEvent::Stopped {
        t_s: 136.2,
        cause: StopCause::RangeOfMotion {
            angle_deg: 124.0,
            min_deg: 0.0,
            max_deg: 120.0,
        },
    });
    let mut a = fixtures::session_app(c, &evs);
    a.stopped.as_mut().unwrap().wall_clock = Some("10:52:07".into());
    v.push(("session_stopped", a.clone()));

    // The same stop after acknowledging, on the Summary: shown as stopped, with why.
    update(
        &mut a,
        Msg::Session(SessionEvent::Finished {
            t_s: 136.3,
            completed: false,
            summary: None,
        }),
    );
    a.stopped = None;
    a.goto(Step::Summary);
    v.push(("summary_stopped", a));

    let mut a = fixtures::session_app(c, &session_events(3, 3, None, None, true));
    a.session.record_path = Some("~/.local/share/fes-ilc/sessions/S-017-2026-03-09-1052".into());
    v.push(("summary", a.clone()));
    // `r`: the start screen of the next session, with what it will run.
    let mut n = a.clone();
    n.session.plan = Some(fes_ilc::tui::app::PlanSummary::of(
        &fes_ilc::profile::Profile::new_sim("S-017", "stroke-1", fes_ilc::profile::ArmSide::Left)
            .unwrap(),
        Some("ppoilc"),
    ));
    update(&mut n, Msg::Key(key(KeyCode::Char('r'))));
    v.push(("session_start", n));
    let mut e = a.clone();
    update(
        &mut e,
        Msg::Exported(Ok(
            "~/.local/share/fes-ilc/sessions/S-017-2026-03-09-1052.csv".into(),
        )),
    );
    v.push(("summary_exported", e));

    update(&mut a, Msg::Key(key(KeyCode::Char('v'))));
    update(&mut a, Msg::Key(key(KeyCode::Right)));
    v.push(("replay", a));

    // A record written to disk and read back (stopped during iteration 3).
    let mut a = fixtures::app(c);
    fixtures::fill_subject(&mut a);
    let mut r = replay_from_record(&recorded_session());
    r.source = "2026-03-08T15-22-03Z_S-018 (stopped)".into();
    a.open_replay(r);
    update(&mut a, Msg::Key(key(KeyCode::Right)));
    update(&mut a, Msg::Key(key(KeyCode::Right)));
    v.push(("replay_record", a));

    let mut a = fixtures::session_app(c, &session_events(10, 3, Some(0.55), None, false));
    a.overlay = Some(Overlay::Help);
    v.push(("help", a));

    let mut a = fixtures::session_app(c, &session_events(10, 3, Some(0.55), None, false));
    update(&mut a, Msg::Key(key(KeyCode::Char('q'))));
    v.push(("quit_confirm_stimulating", a));

    let mut a = fixtures::session_app(c, &session_events(10, 1, Some(0.3), None, false));
    a.demo = true;
    v.push(("demo", a));

    let a = fixtures::session_app(
        Theme::monochrome(),
        &session_events(10, 3, Some(0.55), None, false),
    );
    v.push(("no_color_session", a));
    v
}

#[test]
fn screens() {
    for (name, app) in states() {
        snap(name, &app);
    }
}

#[test]
fn no_color_uses_no_colour() {
    for (_, mut app) in states() {
        app.theme = Theme::monochrome();
        for (w, h) in SIZES {
            let buf = render_to_buffer(&app, w, h);
            for c in buf.content() {
                assert_eq!(c.fg, Color::Reset, "fg colour in NO_COLOR at {w}x{h}");
                assert_eq!(c.bg, Color::Reset, "bg colour in NO_COLOR at {w}x{h}");
            }
        }
    }
    assert_eq!(
        Theme::from_no_color(Some("1".as_ref())),
        Theme::monochrome()
    );
    assert_eq!(Theme::from_no_color(Some("".as_ref())), Theme::colour());
    assert_eq!(Theme::from_no_color(None), Theme::colour());
}

#[test]
fn colour_theme_never_assumes_a_background() {
    // Light and dark terminals: no black/white/grey backgrounds anywhere (the banner is
    // white on red; half-block chart cells use the series colour as background).
    for (name, app) in states() {
        let buf = render_to_buffer(&app, 120, 40);
        for c in buf.content() {
            assert!(
                !matches!(
                    c.bg,
                    Color::Black | Color::White | Color::Gray | Color::DarkGray
                ),
                "{name}: background {:?}",
                c.bg
            );
        }
    }
}

#[test]
fn tiny_and_odd_sizes_do_not_panic() {
    for (_, app) in states() {
        for (w, h) in [
            (20, 5),
            (1, 1),
            (0, 0),
            (2, 40),
            (200, 3),
            (40, 10),
            (79, 23),
        ] {
            let _ = render_to_buffer(&app, w, h);
        }
        for w in (1..=60).step_by(7) {
            for h in 1..=12 {
                let _ = render_to_buffer(&app, w, h);
            }
        }
    }
}

#[test]
fn stopped_banner_names_cause_and_time_and_zero_output() {
    let (_, app) = states()
        .into_iter()
        .find(|(n, _)| *n == "session_stopped")
        .unwrap();
    let text = buffer_to_string(&render_to_buffer(&app, 80, 24));
    assert!(text.contains("STOPPED"));
    assert!(text.contains("10:52:07"));
    assert!(text.contains("range of motion"));
    assert!(text.contains("0 µs"));
    assert!(!text.contains("STIMULATING"));
}

/// At 80×24 titles, tabs, the pulse strip and the Summary's record
/// and keys are whole on every screen that has them.
#[test]
fn the_80x24_screens_keep_what_an_operator_needs() {
    let at_80 = |name: &str| {
        let (_, app) = states().into_iter().find(|(n, _)| *n == name).unwrap();
        buffer_to_string(&render_to_buffer(&app, 80, 24))
    };
    let s = at_80("session_pause_requested");
    assert!(s.contains("PAUSE AFTER TRIAL ─"), "{s}");
    let s = at_80("demo");
    assert!(s.contains("[Session 2/10]") && s.contains("DEMO"), "{s}");
    for name in [
        "summary_fatigue",
        "summary_calibrated",
        "summary",
        "summary_stopped",
    ] {
        let s = at_80(name);
        assert!(s.contains("q quit"), "{name}:\n{s}");
    }
    let s = at_80("summary_fatigue");
    assert!(
        s.contains("record saved in") && s.contains("stop for today"),
        "{s}"
    );
    assert!(s.contains("conv best"), "{s}");
    for (name, app) in states() {
        if matches!(app.screen, fes_ilc::tui::app::Screen::Step(Step::Session))
            && app.overlay.is_none()
        {
            let s = buffer_to_string(&render_to_buffer(&app, 80, 24));
            assert!(s.contains("pulse width ▕"), "{name}: no pulse strip\n{s}");
            // Every Session key of the footer, the probe too (help lists the same);
            // after a stop the acknowledgement takes the room.
            let footer = s.lines().last().unwrap_or_default();
            if footer.contains("acknowledge stop") {
                continue;
            }
            for hint in [
                "EMERGENCY STOP",
                "p pause",
                "u probe",
                "Enter start/continue",
            ] {
                assert!(footer.contains(hint), "{name}: no '{hint}' in\n{footer}");
            }
        }
    }
}

/// At 80×24 the help shows every entry whole (no "…").
#[test]
fn help_fits_80x24_uncut() {
    let (_, app) = states().into_iter().find(|(n, _)| *n == "help").unwrap();
    let text = buffer_to_string(&render_to_buffer(&app, 80, 24));
    assert!(!text.contains('…'), "{text}");
    // The header (what is sent now) stays in view above it.
    assert!(
        text.lines()
            .next()
            .is_some_and(|l| l.contains("STIMULATING")),
        "{text}"
    );
    for b in fes_ilc::tui::keys::BINDINGS {
        if b.scope != fes_ilc::tui::keys::Scope::Help {
            assert!(text.contains(b.help), "help cuts {:?}:\n{text}", b.help);
        }
    }
}

#[test]
fn help_lists_every_key_of_the_table() {
    let (_, app) = states().into_iter().find(|(n, _)| *n == "help").unwrap();
    let text = buffer_to_string(&render_to_buffer(&app, 80, 24));
    for b in fes_ilc::tui::keys::BINDINGS {
        if b.scope != fes_ilc::tui::keys::Scope::Help {
            assert!(text.contains(b.label), "help lacks {}", b.label);
        }
    }
}

/// The calibration trial on the Session screen: its angle over time with the desired
/// peak and the guard's ceiling (peak + margin) on the chart, its text in the side
/// panel; the trace stays bounded over a long calibration and is kept for the rest
/// after it.
#[test]
fn calibration_shows_its_trace_the_peak_and_the_guard() {
    let (_, app) = states()
        .into_iter()
        .find(|(n, _)| *n == "session_calibrating")
        .unwrap();
    let c = &app.session.calibration;
    // 18 s at 100 Hz: every other sample (the trace halves past its cap).
    assert_eq!(c.trace.samples(), 1800);
    assert_eq!(c.trace.angle_deg.len(), 900);
    assert_eq!(c.trace.pw_us.last().map(|p| p.1), Some(300.0));
    assert!((c.desired_peak_deg.unwrap() - 50.0).abs() < 1e-9);
    for (w, h) in SIZES {
        let s = buffer_to_string(&render_to_buffer(&app, w, h));
        for want in [
            "desired peak",
            "guard",
            "measured",
            "guard cuts at 60°",
            "fits the model",
            "Space stops",
            "20 s",
            "70°",
        ] {
            assert!(s.contains(want), "{w}x{h} lacks {want:?}:\n{s}");
        }
        // The trace is drawn: the chart is not empty axes.
        assert!(s.matches('█').count() > 10, "{w}x{h}:\n{s}");
    }
    // Tall terminals: the pulse strip shows the calibration's pulse width.
    let s = buffer_to_string(&render_to_buffer(&app, 120, 40));
    assert!(s.contains("pulse width, calibration"), "{s}");

    // The rest after the calibration keeps its trace under the countdown.
    let mut a = app.clone();
    update(
        &mut a,
        Msg::Session(SessionEvent::Calibrated {
            t_s: 18.5,
            report: calibration_report(),
        }),
    );
    update(
        &mut a,
        Msg::Session(SessionEvent::Resting {
            iteration: 0,
            t_s: 19.0,
            remaining_s: 12.0,
        }),
    );
    let s = buffer_to_string(&render_to_buffer(&a, 80, 24));
    assert!(s.contains("REST") && s.contains("desired peak"), "{s}");

    // The rest between the calibration and trial 1 is named for what it is.
    let mut a = fixtures::session_app(Theme::colour(), &calibration_samples(1800));
    for e in [
        SessionEvent::Calibrated {
            t_s: 62.0,
            report: calibration_report(),
        },
        SessionEvent::Resting {
            iteration: 0,
            t_s: 63.0,
            remaining_s: 14.0,
        },
    ] {
        update(&mut a, Msg::Session(e));
    }
    for (w, h) in [(80, 24), (120, 40)] {
        let s = buffer_to_string(&render_to_buffer(&a, w, h));
        assert!(
            s.contains("Calibrated — trial 1 follows") && s.contains("rest 14 s"),
            "{w}×{h}:\n{s}"
        );
        assert!(!s.contains("0/0"), "{w}×{h}:\n{s}");
    }

    // A calibration longer than any (90 s at 100 Hz): the trace stays bounded.
    let a = fixtures::session_app(Theme::colour(), &calibration_samples(9000));
    let tr = &a.session.calibration.trace;
    assert_eq!(tr.samples(), 9000);
    assert!(tr.angle_deg.len() <= fes_ilc::tui::app::trace::CalibrationTrace::CAP);
    assert!(tr.angle_deg.last().unwrap().0 > 89.0);
    let s = buffer_to_string(&render_to_buffer(&a, 80, 24));
    assert!(s.contains("90 s"), "{s}");
}

/// The Summary's per-trial bars are readable at 80 columns (the numbers take short
/// columns, each note follows its bar) and keep their wide layout at 120.
#[test]
fn summary_bars_are_readable_at_80_columns() {
    let (_, app) = states()
        .into_iter()
        .find(|(n, _)| *n == "summary_fatigue")
        .unwrap();
    let bar_cells = |s: &str, row: &str| {
        s.lines()
            .find(|l| l.starts_with(row))
            .map_or(0, |l| l.chars().filter(|c| *c == '█').count())
    };
    let s = buffer_to_string(&render_to_buffer(&app, 80, 24));
    assert!(bar_cells(&s, "│ 1 ") >= 15, "{s}");
    assert!(bar_cells(&s, "│ 2 ") >= 4, "{s}");
    assert!(s.contains("conv best") && s.contains("×10⁻⁴"), "{s}");
    assert!(s.contains("MSE  RMSE max|e|"), "{s}");
    let s = buffer_to_string(&render_to_buffer(&app, 120, 40));
    assert!(bar_cells(&s, "│ 1 ") >= 40, "{s}");
    assert!(s.contains("MSE×10⁻⁴  RMSE°   max|e|°"), "{s}");
    assert!(s.contains("conv best"), "{s}");
}

/// Rest adaptation (docs/METHOD.md): the rest the session lengthened to is shown beside
/// the bars while it runs and in the Summary, at both sizes.
#[test]
fn a_lengthened_rest_is_shown_live_and_in_the_summary() {
    use fes_ilc::session::rest::{RestChange, RestReason};
    let c = Theme::colour();
    let mut evs = session_events(10, 3, None, Some(12.0), false);
    evs.push(SessionEvent::RestLengthened {
        t_s: 117.0,
        change: RestChange {
            iteration: 3,
            from_s: 15.0,
            to_s: 23.0,
            reason: RestReason::AtLimit { share: 0.12 },
        },
    });
    let mut a = fixtures::session_app(c, &evs);
    for (w, h) in [(80, 24), (120, 40)] {
        let s = buffer_to_string(&render_to_buffer(&a, w, h));
        assert!(s.contains("rests now 23 s (tiring)"), "{w}×{h}:\n{s}");
    }
    let summary = fes_ilc::signal::SessionSummary::from_iterations(&a.session.metrics);
    update(
        &mut a,
        Msg::Session(SessionEvent::Finished {
            t_s: 300.0,
            completed: true,
            summary,
        }),
    );
    for (w, h) in [(80, 24), (120, 40)] {
        let s = buffer_to_string(&render_to_buffer(&a, w, h));
        assert!(s.contains("rests lengthened to 23 s"), "{w}×{h}:\n{s}");
    }
}

/// An out-of-reach target after the calibration: the question with the numbers and
/// the three choices; `s` answers "scale", Space stops instead.
#[test]
fn an_out_of_reach_target_asks_scale_keep_or_stop() {
    use fes_ilc::session::events::{TargetCheck, UnreachableAction};
    use fes_ilc::tui::app::UiCommand;
    let c = Theme::colour();
    let mut a = fixtures::session_app(c, &session_events(10, 0, None, None, false));
    let target = TargetCheck {
        desired_peak_deg: 70.0,
        reachable_deg: 50.5,
        top_us: 532.0,
        max_pw_us: 660.0,
        reachable: false,
        action: "ask".into(),
        scale: 1.0,
        source: fes_ilc::session::events::ReachSource::Ramp,
        from_saved_model: false,
    };
    update(
        &mut a,
        Msg::Session(SessionEvent::TargetQuestion {
            t_s: 40.0,
            target: target.clone(),
        }),
    );
    assert_eq!(a.overlay, Some(Overlay::TargetQuestion));
    snap("target_question", &a);
    let text = buffer_to_string(&render_to_buffer(&a, 80, 24));
    assert!(
        text.contains("50.5° at 532 µs") && text.contains("70°"),
        "{text}"
    );
    assert!(text.contains("The calibration reached"), "{text}");
    // Today's calibration cannot be measured again: no `c`, and `c` answers nothing.
    assert!(!text.contains("calibrate again"), "{text}");
    assert!(update(&mut a.clone(), Msg::Key(ch('c'))).is_empty());
    // The same question from a saved model's reach names where the numbers come from.
    let mut saved = a.clone();
    update(
        &mut saved,
        Msg::Session(SessionEvent::TargetQuestion {
            t_s: 40.0,
            target: TargetCheck {
                from_saved_model: true,
                ..target.clone()
            },
        }),
    );
    let text = buffer_to_string(&render_to_buffer(&saved, 80, 24));
    assert!(
        text.contains("saved model's calibration") && text.contains("50.5°"),
        "{text}"
    );
    // ...and offers to measure the reach again.
    assert!(text.contains("c calibrate again"), "{text}");
    assert_eq!(
        update(&mut saved, Msg::Key(ch('c'))),
        vec![UiCommand::AnswerTarget(UnreachableAction::Recalibrate)]
    );
    assert_eq!(saved.overlay, None);
    let mut stop = a.clone();
    let cmds = update(&mut a, Msg::Key(ch('s')));
    assert_eq!(
        cmds,
        vec![UiCommand::AnswerTarget(UnreachableAction::Scale)]
    );
    assert_eq!(a.overlay, None);
    // The emergency stop stays the emergency stop while the question is open.
    let cmds = update(&mut stop, Msg::Key(ch(' ')));
    assert_eq!(cmds.first(), Some(&UiCommand::EmergencyStop));
}

/// A probe on its own, `done` of the way through (0…1), with its end when `done` is 1.
fn probe_events(done: f64) -> Vec<SessionEvent> {
    use fes_ilc::session::probe::ProbeWhen;
    let yd = fixtures::desired(fixtures::N);
    let n = (done * fixtures::N as f64) as usize;
    // The person lags the target by 0.6 s and reaches 70 % of it on their own.
    let y = |k: usize| 0.7 * yd[k.saturating_sub(60)];
    let mut v = vec![SessionEvent::ProbeStarted {
        when: ProbeWhen::Alone,
        t_s: 0.0,
        samples: fixtures::N,
        desired_rad: yd.clone(),
    }];
    for k in 0..n {
        v.push(SessionEvent::ProbeSample {
            when: ProbeWhen::Alone,
            k: k + 1,
            t_s: (k + 1) as f64 * fixtures::TS,
            desired_rad: yd[k],
            angle_rad: y(k),
            pulse_width_us: 0.0,
        });
    }
    if n == fixtures::N {
        let measured: Vec<f64> = (0..n).map(y).collect();
        v.push(SessionEvent::ProbeEnded {
            when: ProbeWhen::Alone,
            t_s: n as f64 * fixtures::TS,
            metrics: fes_ilc::signal::IterationMetrics::from_tracking(0, &yd, &measured),
        });
    }
    v
}

#[test]
fn a_probe_shows_the_target_large_and_its_error_after() {
    let mut a = fixtures::session_app(Theme::colour(), &[]);
    // `u` on the Session screen before the first trial asks the core for one probe.
    let out = fes_ilc::tui::update(&mut a, Msg::Key(ch('u')));
    assert!(
        out.iter()
            .any(|c| matches!(c, fes_ilc::tui::app::UiCommand::RunProbe)),
        "{out:?}"
    );
    // A second `u` while it is asked for does not queue another.
    let again = fes_ilc::tui::update(&mut a, Msg::Key(ch('u')));
    assert!(
        !again
            .iter()
            .any(|c| matches!(c, fes_ilc::tui::app::UiCommand::RunProbe))
    );
    let mut running = a.clone();
    for e in probe_events(0.5) {
        update(&mut running, Msg::Session(e));
    }
    snap("session_probe_running", &running);
    let text = buffer_to_string(&render_to_buffer(&running, 80, 24));
    assert!(text.contains("Probe (output off)"), "{text}");
    assert!(
        text.contains("TARGET") && text.contains("YOUR ARM"),
        "{text}"
    );
    // The big digits of the target now (50° at 12 s).
    assert!(text.contains("▀▀█") || text.contains("█▀▀"), "{text}");
    for e in probe_events(1.0).into_iter().skip(1 + fixtures::N / 2) {
        update(&mut running, Msg::Session(e));
    }
    snap("session_probe_done", &running);
    let text = buffer_to_string(&render_to_buffer(&running, 80, 24));
    assert!(
        text.contains("RMSE") && text.contains("probe.csv"),
        "{text}"
    );
    // The session did not start: its phase is as before the probe.
    assert_eq!(
        running.session.phase,
        fes_ilc::tui::app::SessionPhase::NotStarted
    );
}
