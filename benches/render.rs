//! Time per frame of the session screen at 120×40 into a TestBackend (target ≤ 2 ms).
//! Three full 2400-sample trials plus a running one: desired, measured and previous
//! series of 2400 points each, MSE bars, pulse-width trace.

use criterion::{Criterion, criterion_group, criterion_main};
#[path = "../tests/common/fixtures.rs"]
mod fixtures;
use fes_ilc::tui::{Theme, render};
use fixtures::session_events;
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use std::hint::black_box;
use std::time::Instant;

fn bench(c: &mut Criterion) {
    let app = fixtures::session_app(
        Theme::colour(),
        &session_events(10, 3, Some(0.55), None, false),
    );
    let mut term = Terminal::new(TestBackend::new(120, 40)).unwrap();

    // A plain figure first, independent of criterion's report format.
    let frames = 300;
    let t0 = Instant::now();
    for _ in 0..frames {
        term.draw(|f| render::render(f, black_box(&app))).unwrap();
    }
    let per = t0.elapsed().as_secs_f64() * 1e3 / frames as f64;
    println!("session screen 120x40: {per:.3} ms per frame (target <= 2 ms)");

    c.bench_function("render session 120x40", |b| {
        b.iter(|| {
            term.draw(|f| render::render(f, black_box(&app)))
                .unwrap()
                .area
        })
    });
    let mut small = Terminal::new(TestBackend::new(80, 24)).unwrap();
    c.bench_function("render session 80x24", |b| {
        b.iter(|| {
            small
                .draw(|f| render::render(f, black_box(&app)))
                .unwrap()
                .area
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
