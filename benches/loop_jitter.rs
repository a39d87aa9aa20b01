//! Jitter of the 100 Hz real-time loop's clock: 2400 ticks (one 24 s trial)
//! with the absolute-deadline `WallClock`; lateness of each wake-up after its deadline.
//! Run: `cargo bench --bench loop_jitter` (takes 24 s; set FES_ILC_JITTER_TICKS to change).
//!
//! `FES_ILC_JITTER_LSL=on` also offers every tick's sample to the Lab Streaming Layer
//! publisher, as a session with `--lsl` does, with a consumer in this process that reads
//! the stream; `=stalled` with a consumer that connects and never reads. The loop's
//! lateness and the time the offer itself takes are printed for each.

use fes_ilc::device::Clock;
use fes_ilc::device::clock::WallClock;
use fes_ilc::lab::lsl_out::{LslPublisher, StreamMeta};
use fes_ilc::session::SessionEvent;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A consumer of the publisher's sample stream: reads it (`reads`) or holds it open
/// without reading.
fn consumer(name: &str, reads: bool, quit: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    let name = name.to_string();
    std::thread::spawn(move || {
        let info = labstream::resolve_first(&labstream::Query::name(&name), Duration::from_secs(5))
            .expect("resolve")
            .expect("the stream answers");
        let mut inlet = labstream::Inlet::builder(&info)
            .open(Duration::from_secs(5))
            .expect("inlet");
        let mut n = 0;
        while !quit.load(Ordering::SeqCst) {
            if reads {
                if let Ok(Some(_)) = inlet.pull::<f64>(Duration::from_millis(20)) {
                    n += 1;
                }
            } else {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        n
    })
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let ticks: u32 = std::env::var("FES_ILC_JITTER_TICKS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2400);
    let mode = std::env::var("FES_ILC_JITTER_LSL").unwrap_or_else(|_| "off".into());
    let quit = Arc::new(AtomicBool::new(false));
    let name = format!("fes-ilc-jitter-{}", std::process::id());
    let (mut publisher, reader) = match mode.as_str() {
        "off" => (None, None),
        "on" | "stalled" => {
            let mut p = LslPublisher::open(StreamMeta {
                profile_id: name.clone(),
                device: "bench".into(),
                controller: "none".into(),
                current_ma: None,
            })
            .expect("LSL outlet");
            p.new_session("none");
            let c = consumer(&name, mode == "on", quit.clone());
            // Let the consumer connect before the loop starts.
            std::thread::sleep(Duration::from_millis(1500));
            (Some(p), Some(c))
        }
        other => panic!("FES_ILC_JITTER_LSL={other}: off, on or stalled"),
    };
    let mut clock = WallClock::new();
    let start = Instant::now();
    let mut late_us: Vec<f64> = Vec::with_capacity(ticks as usize);
    let mut offer_us: Vec<f64> = Vec::with_capacity(ticks as usize);
    for k in 1..=ticks {
        let deadline = Duration::from_millis(10) * k;
        clock.wait_until(deadline);
        let woke = start.elapsed();
        late_us.push((woke.saturating_sub(deadline)).as_secs_f64() * 1e6);
        if let Some(p) = publisher.as_mut() {
            let t = Instant::now();
            p.offer(&SessionEvent::Sample {
                iteration: 1,
                k: k as usize,
                t_s: f64::from(k) * 0.01,
                desired_rad: 0.5,
                angle_rad: 0.4,
                pulse_width_us: 200.0,
                control_signal: 0.0,
            });
            offer_us.push(t.elapsed().as_secs_f64() * 1e6);
        }
    }
    let q = |v: &mut Vec<f64>, p: f64| {
        v.sort_by(f64::total_cmp);
        v.get(((v.len().max(1) - 1) as f64 * p).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    println!(
        "loop jitter over {ticks} ticks at 100 Hz, LSL {mode}: median {:.1} µs, p99 {:.1} µs, max {:.1} µs (target p99 ≤ 1000 µs)",
        q(&mut late_us, 0.5),
        q(&mut late_us, 0.99),
        q(&mut late_us, 1.0)
    );
    if let Some(p) = publisher.take() {
        let dropped = p.counts().2;
        println!(
            "  offer to the LSL queue: median {:.1} µs, p99 {:.1} µs, max {:.1} µs; {dropped} dropped",
            q(&mut offer_us, 0.5),
            q(&mut offer_us, 0.99),
            q(&mut offer_us, 1.0)
        );
        quit.store(true, Ordering::SeqCst);
        drop(p);
        if let Some(c) = reader {
            println!("  the consumer read {} samples", c.join().unwrap_or(0));
        }
    }
}
