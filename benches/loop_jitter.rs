//! Jitter of the 100 Hz real-time loop's clock (issue 4): 2400 ticks (one 24 s trial)
//! with the absolute-deadline `WallClock`; lateness of each wake-up after its deadline.
//! Run: `cargo bench --bench loop_jitter` (takes 24 s; set FES_ILC_JITTER_TICKS to change).

use fes_ilc::device::Clock;
use fes_ilc::device::clock::WallClock;
use std::time::{Duration, Instant};

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let ticks: u32 = std::env::var("FES_ILC_JITTER_TICKS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2400);
    let mut clock = WallClock::new();
    let start = Instant::now();
    let mut late_us: Vec<f64> = Vec::with_capacity(ticks as usize);
    for k in 1..=ticks {
        let deadline = Duration::from_millis(10) * k;
        clock.wait_until(deadline);
        let woke = start.elapsed();
        late_us.push((woke.saturating_sub(deadline)).as_secs_f64() * 1e6);
    }
    late_us.sort_by(f64::total_cmp);
    let q = |p: f64| late_us[((late_us.len() - 1) as f64 * p).round() as usize];
    println!(
        "loop jitter over {ticks} ticks at 100 Hz: median {:.1} µs, p99 {:.1} µs, max {:.1} µs (target p99 ≤ 1000 µs)",
        q(0.5),
        q(0.99),
        late_us.last().copied().unwrap_or(0.0)
    );
}
