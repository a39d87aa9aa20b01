//! Emergency-stop latency over a real pty against the emulator core (docs/SAFETY.md).
//!
//! 1000 trials: arm, set 300 µs (wait for its ACK), then call the stop handle and time
//! (a) until the STOP frame has been written to the port (the handle returns after the
//! write), (b) until the device's ACK of the STOP (state idle, 0 µs) is received.
//! A control-loop thread keeps sending SETs every 10 ms meanwhile, so the stop handle
//! competes with it for the writer. Targets: p99 ≤ 5 ms to the wire, ≤ 20 ms to the ACK.
//!
//! `cargo bench --bench estop_latency`

use std::sync::atomic::{AtomicBool, AtomicU16, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fes_ilc::device::emulator::{EmulatorConfig, EmulatorCore, PtyEmulator};
use fes_ilc::device::fsp::FspStimulator;
use fes_ilc::device::{ArmSettings, OutputState, Stimulator};

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let i = ((v.len() as f64 - 1.0) * p).round() as usize;
    v[i]
}

fn main() {
    let trials: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(1000);
    let core = EmulatorCore::with_subject("stroke-1", 1, EmulatorConfig::default()).unwrap();
    let emu = PtyEmulator::spawn(core).unwrap();
    let mut stim = FspStimulator::open(emu.path()).unwrap();
    stim.connect().unwrap();
    let stop = stim.stop_handle();
    let stim = Arc::new(Mutex::new(stim));
    // Control loop: SET every 10 ms at the level `level` (0 = idle: PING).
    let level = Arc::new(AtomicU16::new(0));
    let quit = Arc::new(AtomicBool::new(false));
    let (s2, l2, q2) = (stim.clone(), level.clone(), quit.clone());
    let ctl = std::thread::spawn(move || {
        while !q2.load(Ordering::SeqCst) {
            {
                let mut s = s2.lock().unwrap();
                let l = l2.load(Ordering::SeqCst);
                let _ = if l > 0 {
                    s.set_pulse_width(l)
                } else {
                    s.keep_alive()
                };
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    });
    let arm = ArmSettings {
        max_pw_us: 400,
        watchdog_ms: 100,
    };
    let mut wire_ms = Vec::with_capacity(trials);
    let mut ack_ms = Vec::with_capacity(trials);
    let mut failures = 0;
    for _ in 0..trials {
        {
            let mut s = stim.lock().unwrap();
            s.arm(arm).unwrap();
            s.set_pulse_width(300).unwrap();
        }
        level.store(300, Ordering::SeqCst);
        {
            let s = stim.lock().unwrap();
            assert!(s.wait_for_ack_state(OutputState::Armed, 300, Duration::from_millis(500)));
        }
        // Random phase relative to the control loop.
        std::thread::sleep(Duration::from_micros(fastrand_us()));
        level.store(0, Ordering::SeqCst);
        let t0 = Instant::now();
        stop();
        let t_wire = t0.elapsed();
        let ok = {
            let s = stim.lock().unwrap();
            s.wait_for_ack_state(OutputState::Idle, 0, Duration::from_millis(200))
        };
        let t_ack = t0.elapsed();
        if !ok {
            failures += 1;
            continue;
        }
        wire_ms.push(t_wire.as_secs_f64() * 1e3);
        ack_ms.push(t_ack.as_secs_f64() * 1e3);
    }
    quit.store(true, Ordering::SeqCst);
    ctl.join().unwrap();
    let n = wire_ms.len();
    let (wm, w99, wmax) = (
        pct(&mut wire_ms, 0.5),
        pct(&mut wire_ms, 0.99),
        pct(&mut wire_ms, 1.0),
    );
    let (am, a99, amax) = (
        pct(&mut ack_ms, 0.5),
        pct(&mut ack_ms, 0.99),
        pct(&mut ack_ms, 1.0),
    );
    println!("estop latency over a pty, {n} trials ({failures} without ACK in 200 ms)");
    println!(
        "  stop request → STOP written: median {wm:.3} ms  p99 {w99:.3} ms  max {wmax:.3} ms  (target p99 ≤ 5 ms)"
    );
    println!(
        "  stop request → ACK received: median {am:.3} ms  p99 {a99:.3} ms  max {amax:.3} ms  (target p99 ≤ 20 ms)"
    );
    let ok = w99 <= 5.0 && a99 <= 20.0 && failures == 0;
    println!("  {}", if ok { "PASS" } else { "FAIL" });
    let st = emu.status();
    println!("  emulator: {}", st.line());
    drop(stim);
    if !ok {
        std::process::exit(1);
    }
}

fn fastrand_us() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u64(Instant::now().elapsed().as_nanos() as u64);
    h.finish() % 10_000
}
