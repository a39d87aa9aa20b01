//! The History view: `H` on the Subject screen asks for the highlighted profile's
//! sessions, the front end reads them with the same function `records history` uses, and
//! the view shows one row per session newest first, the highlighted session in words,
//! the final error against the day and the stimulation per session. Snapshots at 80×24
//! and 120×40 over records written by the real record writer.

use fes_ilc::session::SessionEvent;
use fes_ilc::session::StopCause;
use fes_ilc::session::day_check::{DayCheck, DayDecision};
use fes_ilc::session::record::{RecordConfig, RecordWriter};
use fes_ilc::signal::IterationMetrics;
use fes_ilc::tui::app::{ProfileItem, Screen, UiCommand};
use fes_ilc::tui::glue::answer;
use fes_ilc::tui::render::{buffer_to_string, render_to_buffer};
use fes_ilc::tui::{App, Msg, Theme, update};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use std::path::Path;
use std::sync::Arc;

const ID: &str = "P-017";

fn check(decision: DayDecision, shift: f64) -> DayCheck {
    DayCheck {
        decision,
        measured_threshold_us: Some(150.0 * (1.0 + shift)),
        predicted_threshold_us: Some(150.0),
        measured_gain_deg_per_100us: Some(12.0),
        predicted_gain_deg_per_100us: Some(12.5),
        threshold_shift: Some(shift),
        gain_shift: Some(-0.04),
        warp_a: 1.0 + shift,
        warp_b_us: 0.0,
        rmse_deg: 2.0,
        adapted_rmse_deg: 0.8,
        top_us: 240.0,
        peak_angle_deg: 25.0,
        stimulation_s: 8.0,
        samples: 1100,
        reason: "test".into(),
        reference_source: None,
        reference_at: None,
    }
}

/// Session `i` on `day` of March: `trials` trials whose error falls with the day, an
/// optional new-day check, stopped by the operator when `stop`.
fn session(root: &Path, day: u32, trials: usize, check_: Option<DayCheck>, stop: bool) {
    let rc = RecordConfig {
        subject_id: ID.into(),
        device: "sim:stroke-1".into(),
        controller: "npoilc".into(),
        trajectory: "bell:50".into(),
        iterations: 3,
        trial_s: 1.0,
        rest_s: 15.0,
        max_rest_s: None,
        seed: Some(1),
        model_sha256: None,
        software_version: "test".into(),
        started: format!("2026-03-{day:02}T09:30:00Z"),
        extra: toml::Table::new(),
        profile: None,
    };
    let mut w = RecordWriter::create(root, &rc).unwrap();
    let mut t = 0.0;
    if let Some(c) = check_ {
        w.on_event(&SessionEvent::DayCheckStarted { t_s: t })
            .unwrap();
        for k in 1..=400 {
            t += 0.01;
            w.on_event(&SessionEvent::Sample {
                iteration: 0,
                k,
                t_s: t,
                desired_rad: 0.8,
                angle_rad: 0.0,
                pulse_width_us: 0.5 * k as f64,
                control_signal: 0.0,
            })
            .unwrap();
        }
        w.on_event(&SessionEvent::DayChecked { t_s: t, check: c })
            .unwrap();
    }
    for it in 1..=trials {
        w.on_event(&SessionEvent::TrialStarted {
            iteration: it,
            iterations: 3,
            t_s: t,
            samples: 100,
            desired_rad: Arc::new(vec![0.5; 100]),
        })
        .unwrap();
        for k in 1..=100 {
            t += 0.01;
            w.on_event(&SessionEvent::Sample {
                iteration: it,
                k,
                t_s: t,
                desired_rad: 0.5,
                angle_rad: 0.45,
                pulse_width_us: 100.0 + 10.0 * day as f64,
                control_signal: 0.0,
            })
            .unwrap();
        }
        let e = (4.0 / (day as f64 + it as f64)).to_radians();
        w.on_event(&SessionEvent::TrialEnded {
            iteration: it,
            t_s: t,
            metrics: IterationMetrics {
                iteration: it,
                mse_rad2: e * e,
                rmse_rad: e,
                rmse_deg: e.to_degrees(),
                max_abs_error_rad: 2.0 * e,
                max_abs_error_deg: 2.0 * e.to_degrees(),
                normalised_error: e / 0.5,
            },
        })
        .unwrap();
    }
    if stop {
        w.on_event(&SessionEvent::Stopped {
            t_s: t,
            cause: StopCause::Operator,
        })
        .unwrap();
    }
    w.on_event(&SessionEvent::Finished {
        t_s: t,
        completed: !stop && trials == 3,
        summary: None,
    })
    .unwrap();
    w.finish().unwrap();
}

fn programme(root: &Path) {
    session(root, 2, 3, None, false);
    session(root, 4, 3, Some(check(DayDecision::Reuse, 0.02)), false);
    session(root, 6, 1, Some(check(DayDecision::Adapt, 0.08)), true);
    session(
        root,
        9,
        3,
        Some(check(DayDecision::Recalibrate, 0.21)),
        false,
    );
}

fn key(c: KeyCode) -> Msg {
    Msg::Key(KeyEvent::new(c, KeyModifiers::NONE))
}

/// The app on the Subject screen with the profile highlighted, after `H` and the front
/// end's answer.
fn opened(root: &Path) -> App {
    let mut app = App::new(Theme::monochrome(), false);
    app.set_profiles(vec![ProfileItem {
        id: ID.into(),
        arm: "left".into(),
        device: "sim:stroke-1".into(),
        ..ProfileItem::default()
    }]);
    let cmds = update(&mut app, key(KeyCode::Char('H')));
    assert_eq!(cmds, vec![UiCommand::OpenHistory(ID.into())]);
    let msg = answer(&cmds[0], Some(root)).expect("the front end answers");
    update(&mut app, msg);
    assert_eq!(app.screen, Screen::History);
    app
}

#[test]
fn the_history_view_lists_sessions_newest_first_with_error_and_dose_charts() {
    let tmp = tempfile::tempdir().unwrap();
    programme(tmp.path());
    let mut app = opened(tmp.path());
    let h = app.history.as_ref().unwrap();
    let days: Vec<i64> = h.rows.iter().map(|r| r.programme_day).collect();
    assert_eq!(days, [8, 5, 3, 1], "newest first, days of the programme");
    for (w, hgt) in [(80, 24), (120, 40)] {
        let text = buffer_to_string(&render_to_buffer(&app, w, hgt));
        for want in [
            "History · P-017 · 4 sessions",
            "final error (°) by day",
            "stimulation (s) per session",
            "stopped (operator)",
            "adapted",
        ] {
            assert!(text.contains(want), "{w}x{hgt} lacks {want:?}:\n{text}");
        }
        insta::assert_snapshot!(format!("history_{w}x{hgt}"), text);
    }
    let wide = buffer_to_string(&render_to_buffer(&app, 120, 40));
    assert!(wide.contains("recalibrate +21/-4%"), "{wide}");
    // ↓ highlights an older session and its check in words; x goes back.
    update(&mut app, key(KeyCode::Down));
    let text = buffer_to_string(&render_to_buffer(&app, 120, 40));
    assert!(text.contains("threshold 162 µs (model 150 +8 %)"), "{text}");
    update(&mut app, key(KeyCode::Char('x')));
    assert_eq!(app.screen, Screen::Step(fes_ilc::tui::app::Step::Subject));
}
