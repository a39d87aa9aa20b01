//! `records history` over a programme of 500 sessions (target ≤ 0.5 s): the records are
//! written once into a temporary directory by the real record writer (calibration
//! samples, two trials of samples, metrics, the end), then the history — the same
//! function `records history` and the TUI's History view use — is read from them.
//! `cargo bench --bench history`.

use criterion::{Criterion, criterion_group, criterion_main};
use fes_ilc::session::SessionEvent;
use fes_ilc::session::record::history::history;
use fes_ilc::session::record::{RecordConfig, RecordWriter};
use fes_ilc::signal::IterationMetrics;
use std::hint::black_box;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

const SESSIONS: usize = 500;
const ID: &str = "P-bench";

fn config() -> RecordConfig {
    RecordConfig {
        subject_id: ID.into(),
        device: "sim:stroke-1".into(),
        controller: "npoilc".into(),
        trajectory: "bell:50".into(),
        iterations: 2,
        trial_s: 2.0,
        rest_s: 15.0,
        max_rest_s: Some(45.0),
        seed: Some(1),
        model_sha256: None,
        software_version: String::new(),
        started: String::new(),
        extra: toml::Table::new(),
        profile: None,
    }
}

/// One session: 200 calibration samples, two trials of 200 samples, completed.
fn write_session(root: &Path, s: usize) {
    let mut w = RecordWriter::create(root, &config()).unwrap();
    let mut t = 0.0;
    let desired = Arc::new(vec![0.5; 200]);
    for it in 0..=2usize {
        if it > 0 {
            w.on_event(&SessionEvent::TrialStarted {
                iteration: it,
                iterations: 2,
                t_s: t,
                samples: 200,
                desired_rad: desired.clone(),
            })
            .unwrap();
        }
        for k in 1..=200 {
            t += 0.01;
            w.on_event(&SessionEvent::Sample {
                iteration: it,
                k,
                t_s: t,
                desired_rad: 0.5,
                angle_rad: 0.5 - 0.01 * (s % 7) as f64,
                pulse_width_us: 150.0 + k as f64,
                control_signal: 0.0,
            })
            .unwrap();
        }
        if it > 0 {
            let e = 0.02 / it as f64;
            w.on_event(&SessionEvent::TrialEnded {
                iteration: it,
                t_s: t,
                metrics: IterationMetrics {
                    iteration: it,
                    mse_rad2: e * e,
                    rmse_rad: e,
                    rmse_deg: e.to_degrees(),
                    max_abs_error_rad: 2.0 * e,
                    max_abs_error_deg: (2.0 * e).to_degrees(),
                    normalised_error: e / 0.5,
                },
            })
            .unwrap();
        }
    }
    w.on_event(&SessionEvent::Finished {
        t_s: t,
        completed: true,
        summary: None,
    })
    .unwrap();
    w.finish().unwrap();
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let t0 = Instant::now();
    for s in 0..SESSIONS {
        write_session(dir.path(), s);
    }
    eprintln!(
        "wrote {SESSIONS} session records in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    // A plain figure first, independent of criterion's report format.
    let runs = 5;
    let t0 = Instant::now();
    for _ in 0..runs {
        let rows = history(black_box(dir.path()), ID).unwrap();
        assert_eq!(rows.len(), SESSIONS);
    }
    let per = t0.elapsed().as_secs_f64() / runs as f64;
    println!("records history over {SESSIONS} sessions: {per:.3} s (target <= 0.5 s)");
    assert!(per <= 0.5, "history of {SESSIONS} sessions took {per:.3} s");

    let mut g = c.benchmark_group("history");
    g.sample_size(10);
    g.bench_function("records history 500 sessions", |b| {
        b.iter(|| history(black_box(dir.path()), ID).unwrap().len())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
