//! Synthetic data for the TUI tests, snapshots and the render benchmark: a fake session as
//! a [`SessionEvent`] stream and filled view models. Not part of the library: a module of
//! the tests' `common`, included by `#[path]` in the render benchmark.
#![allow(dead_code)]

use fes_ilc::session::SessionEvent;
use fes_ilc::signal::{IterationMetrics, SessionSummary};
use fes_ilc::tui::Theme;
use fes_ilc::tui::app::*;
use fes_ilc::tui::{Msg, update};
use std::sync::Arc;

/// Samples per trial in the fixtures (24 s at 100 Hz, as in docs/DESIGN.md).
pub const N: usize = 2400;
pub const TS: f64 = 0.01;

/// The bell trajectory of docs/METHOD.md (A = 50°, c = 12 s, σ = 3.5 s), radians.
pub fn desired(n: usize) -> Arc<Vec<f64>> {
    Arc::new(
        (1..=n)
            .map(|k| {
                let t = k as f64 * TS;
                50f64.to_radians() * (-(t - 12.0).powi(2) / (2.0 * 3.5f64.powi(2))).exp()
            })
            .collect(),
    )
}

/// Measured angle of iteration `it`: lags and undershoots less with every iteration.
fn measured(it: usize, k: usize, yd: &[f64]) -> f64 {
    let gain = 1.0 - 0.55f64.powi(it as i32);
    let lag = (40.0 * 0.5f64.powi(it as i32 - 1)) as usize;
    let y = yd[k.saturating_sub(lag).min(yd.len() - 1)] * gain;
    y + 0.004 * ((k as f64) * 0.07).sin()
}

/// Events of a session: `full` whole iterations of `iterations`, then `partial` (0…1)
/// of the next trial (or rest with `rest_s` seconds left when `partial` is None and
/// `rest_s` is Some), then `Finished` if `finish`.
pub fn session_events(
    iterations: usize,
    full: usize,
    partial: Option<f64>,
    rest_s: Option<f64>,
    finish: bool,
) -> Vec<SessionEvent> {
    let yd = desired(N);
    let mut ev = Vec::new();
    let mut t0 = 0.0;
    let mut its = Vec::new();
    let trial = |it: usize, upto: usize, ev: &mut Vec<SessionEvent>, t0: f64| {
        ev.push(SessionEvent::TrialStarted {
            iteration: it,
            iterations,
            t_s: t0,
            samples: N,
            desired_rad: yd.clone(),
        });
        let mut err = Vec::with_capacity(upto);
        for k in 1..=upto {
            let y = measured(it, k, &yd);
            let d = yd[k - 1];
            err.push(d - y);
            let pw =
                (d / 50f64.to_radians() * 420.0 + 60.0 * (d - y).max(0.0) * 10.0).clamp(0.0, 600.0);
            ev.push(SessionEvent::Sample {
                iteration: it,
                k,
                t_s: t0 + k as f64 * TS,
                desired_rad: d,
                angle_rad: y,
                pulse_width_us: pw.round(),
                control_signal: pw / 1000.0,
            });
        }
        err
    };
    for it in 1..=full {
        let err = trial(it, N, &mut ev, t0);
        let m = IterationMetrics::from_error(it, &err);
        its.push(m);
        t0 += N as f64 * TS;
        ev.push(SessionEvent::TrialEnded {
            iteration: it,
            t_s: t0,
            metrics: m,
        });
        if it < iterations {
            ev.push(SessionEvent::ModelUpdated {
                iteration: it,
                t_s: t0 + 0.02,
                update_ms: 18.0,
                beta: Some(0.41 - 0.03 * it as f64),
                note: String::new(),
            });
            ev.push(SessionEvent::Resting {
                iteration: it,
                t_s: t0 + 1.0,
                remaining_s: if it == full {
                    rest_s.unwrap_or(0.0)
                } else {
                    0.0
                },
            });
            t0 += 15.0;
        }
    }
    if let Some(p) = partial {
        let upto = ((N as f64) * p) as usize;
        trial(full + 1, upto, &mut ev, t0);
    }
    if finish {
        ev.push(SessionEvent::Finished {
            t_s: t0,
            completed: full == iterations,
            summary: SessionSummary::from_iterations(&its),
        });
    }
    ev
}

/// An app with the status bar of a simulated subject.
pub fn app(theme: Theme) -> App {
    let mut a = App::new(theme, false);
    a.status = StatusBar {
        subject_id: Some("S-017".into()),
        arm: Some("left arm".into()),
        device: Some("sim:stroke-1".into()),
        connection: Connection::Connected,
        output: Output::Idle,
        max_pw_us: 600.0,
    };
    // The electrode check's cap is the profile's maximum.
    a.electrodes.cap_us = 600.0;
    a.session.controller = "NPOILC".into();
    a.session.trajectory = "bell 50° c=12 s σ=3.5 s".into();
    a
}

fn fields(max_pw: u16, arm: &str) -> Vec<(String, String)> {
    vec![
        ("stimulation.max_pw_us".into(), max_pw.to_string()),
        ("arm".into(), arm.into()),
        ("range_of_motion.max_deg".into(), "110".into()),
        ("session.trajectory".into(), "bell:50".into()),
        ("session.iterations".into(), "10".into()),
        ("session.rest_s".into(), "15".into()),
        ("controller.name".into(), "npoilc".into()),
        ("device.stimulator".into(), "sim:stroke-1".into()),
    ]
}

pub fn fill_subject(a: &mut App) {
    a.subject = SubjectView {
        pending: None,
        in_use: Some("S-017".into()),
        profiles: vec![
            ProfileItem {
                id: "S-017".into(),
                arm: "left".into(),
                detail: "sim:stroke-1 · max 600 µs · ROM -10…110° · npoilc · 10 × 24 s".into(),
                device: "sim:stroke-1".into(),
                fields: fields(600, "left"),
                zero: Some("3.21° on 2026-03-09T10:41:02Z".into()),
                last_session: Some(
                    "2026-03-09T10:58:40Z · records/2026-03-09T10-42-11Z_S-017".into(),
                ),
                checks: vec![
                    "2026-03-09T10:41:40Z good · 128 µs · 4.6°/100 µs".into(),
                    "2026-03-02T09:12:05Z good · 122 µs · 4.9°/100 µs".into(),
                ],
                ..ProfileItem::default()
            },
            ProfileItem {
                id: "S-018".into(),
                arm: "right".into(),
                detail: "sim:stroke-2 · max 500 µs · ROM -10…105° · npoilc · 10 × 24 s".into(),
                device: "sim:stroke-2".into(),
                fields: fields(500, "right"),
                zero: Some("-1.04° on 2026-03-08T15:20:44Z".into()),
                last_session: None,
                checks: vec![
                    "2026-03-08T15:21:30Z weak · 260 µs · 3.1°/100 µs · electrode moved? threshold 260 µs vs 180 µs on 2026-03-01T14:02:10Z (+44 %)".into(),
                    "2026-03-01T14:02:10Z good · 180 µs · 5.2°/100 µs".into(),
                ],
                ..ProfileItem::default()
            },
            ProfileItem {
                id: "H-001".into(),
                arm: "left".into(),
                detail: "serial:/dev/ttyUSB0 · max 400 µs · ROM -10…120° · pdilc · 10 × 24 s"
                    .into(),
                device: "serial:/dev/ttyUSB0".into(),
                fields: fields(400, "left"),
                ..ProfileItem::default()
            },
            ProfileItem {
                id: "broken".into(),
                arm: "?".into(),
                invalid: Some(
                    "profiles/broken.toml:7: field 'stimulation.max_pw_us': 1500 is above the 1000 µs hard limit"
                        .into(),
                ),
                ..ProfileItem::default()
            },
        ],
        selected: 0,
        filter: String::new(),
        store_dir: Some("~/.local/share/fes-ilc/profiles".into()),
        device_choices: vec![
            "sim:unimpaired-1".into(),
            "sim:unimpaired-2".into(),
            "sim:stroke-1".into(),
            "sim:stroke-2".into(),
            "serial:/dev/ttyUSB0".into(),
            "serial:/dev/ttyACM0".into(),
        ],
        devices: vec![
            "stimulator sim:stroke-1 (1 ch, max 1000 µs, 40 Hz, firmware sim)".into(),
            "goniometer of sim:stroke-1, 100 Hz".into(),
        ],
        error: None,
        chosen: None,
        created: None,
    };
}

/// Labels and folders of saved records, as the record list shows them.
pub fn record_list() -> (Vec<String>, Vec<String>) {
    let rows = [
        (
            "2026-03-09T10:42:11Z · S-017 · completed · 10/10 it.",
            "2026-03-09T10-42-11Z_S-017",
        ),
        (
            "2026-03-08T15:22:03Z · S-018 · stopped · 3/10 it.",
            "2026-03-08T15-22-03Z_S-018",
        ),
        (
            "2026-03-02T09:13:40Z · S-017 · interrupted · 6/10 it.",
            "2026-03-02T09-13-40Z_S-017",
        ),
    ];
    (
        rows.iter().map(|r| r.0.to_string()).collect(),
        rows.iter()
            .map(|r| format!("~/.local/share/fes-ilc/records/{}", r.1))
            .collect(),
    )
}

pub fn fill_zeroing(a: &mut App, result: Option<ZeroingResult>) {
    a.zeroing.live_angle_deg = Some(0.3);
    a.zeroing.spread_deg = Some(0.12);
    a.zeroing.rate_hz = Some(100.0);
    a.zeroing.progress = if result.is_none() { Some(0.6) } else { None };
    a.zeroing.result = result;
}

pub fn fill_electrodes(a: &mut App, done: bool) {
    let e = &mut a.electrodes;
    let n = if done { 400 } else { 180 };
    e.angle_deg.clear();
    e.pw_us.clear();
    for i in 0..n {
        let t = i as f64 * 0.1;
        let pw = if t <= 20.0 {
            t * 20.0
        } else {
            (40.0 - t) * 20.0
        };
        e.pw_us.push((t, pw));
        e.angle_deg
            .push((t, ((pw - 120.0).max(0.0) * 0.05).min(8.0)));
    }
    e.phase = if done {
        RampPhase::Done
    } else {
        RampPhase::RampUp
    };
    e.result = done.then(|| ElectrodeResult {
        threshold_us: Some(128.0),
        gain_deg_per_100us: Some(4.6),
        verdict: Verdict::Good,
        advice: vec!["electrodes well placed".into()],
        history: Some("threshold +6 µs vs last session".into()),
    });
}

pub fn fill_model(a: &mut App, ready: bool) {
    let m = &mut a.model;
    m.source = "pretraining 1500 signals (seed 7)".into();
    m.stage = if ready {
        "done".into()
    } else {
        "identification, recursion 6".into()
    };
    m.progress = (!ready).then_some(0.55);
    m.e_mse_per_recursion = (0..if ready { 10 } else { 6 })
        .map(|i| 3.2e-3 * 0.5f64.powi(i))
        .collect();
    m.candidates = vec![
        ModelCandidate {
            name: "NN (MLP 1-10-1)".into(),
            e_mse: 4.1e-6,
            chosen: ready,
        },
        ModelCandidate {
            name: "polynomial deg 3".into(),
            e_mse: 2.7e-5,
            chosen: false,
        },
    ];
    m.ready = ready;
}

/// An app with every step before the session done, fed `events`, on the session screen.
pub fn session_app(theme: Theme, events: &[SessionEvent]) -> App {
    let mut a = app(theme);
    fill_subject(&mut a);
    a.subject.chosen = Some("S-017".into());
    fill_zeroing(
        &mut a,
        Some(ZeroingResult::Accepted {
            offset_deg: 3.21,
            at: "2026-03-09 10:41".into(),
        }),
    );
    fill_electrodes(&mut a, true);
    fill_model(&mut a, true);
    a.goto(Step::Session);
    for e in events {
        update(&mut a, Msg::Session(e.clone()));
    }
    a
}
