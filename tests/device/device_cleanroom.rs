//! Clean-room conformance: the RehaStim2 (ScienceMode 2) and RehaMove3 (ScienceMode 4
//! mid level) drivers, and the FSP/1 host, against small device emulators written here
//! from the protocol descriptions alone (docs/STIMULATORS.md, docs/PROTOCOL.md), sharing
//! no codec code with the crate. The
//! crate's own emulators reuse its codecs, so a misreading made the same way on both
//! sides would pass those tests; these would catch it.
//!
//! The devices here also do legal but unusual things another emulator author might
//! choose: replies late (within the 100 ms response time), replies dribbled out a byte
//! at a time, unsolicited packets, device packet numbers that need stuffing, an
//! already-initialised device that sends no Init, a second Init, channel 5 on the second
//! current source. Every test checks what a user cares about: the session completes,
//! the pulse widths on the wire are the commanded ones, the output ends off and the stop
//! command is on the wire.
//! One module per protocol: `sm2` (RehaStim2), `sm4` (RehaMove3 mid level) and `fsp`
//! (the FSP/1 board); this file holds what they share — the ScienceMode byte stuffing,
//! the pty device harness and the control loop's ramp.

use fes_ilc::device::emulator::EmulatorPty;
use fes_ilc::device::{ArmSettings, DeviceFault, Stimulator};
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::common;

mod fsp;
mod sm2;
mod sm4;

use sm2::{Sm2Rx, sm2_crc, sm2_frame};
use sm4::{Sm4Rx, sm4_crc, sm4_frame};

// ---------------------------------------------------------------------------------
// Hand-written framing (from the description only)
// ---------------------------------------------------------------------------------

const F0: u8 = 0xF0;
const F_STOP: u8 = 0x0F;
const ESC: u8 = 0x81;
const XOR: u8 = 0x55;

fn special(b: u8) -> bool {
    matches!(b, 0xF0 | 0x0F | 0x81)
}

fn escape(raw: &[u8]) -> Vec<u8> {
    let mut v = Vec::new();
    for &b in raw {
        if special(b) {
            v.extend([ESC, b ^ XOR]);
        } else {
            v.push(b);
        }
    }
    v
}

fn unescape(stuffed: &[u8]) -> Option<Vec<u8>> {
    let mut v = Vec::new();
    let mut i = 0;
    while i < stuffed.len() {
        if stuffed[i] == ESC {
            v.push(*stuffed.get(i + 1)? ^ XOR);
            i += 2;
        } else {
            v.push(stuffed[i]);
            i += 1;
        }
    }
    Some(v)
}

/// Drop everything before the next start byte; true when `header` bytes from it are in.
fn at_start_byte(buf: &mut Vec<u8>, header: usize) -> bool {
    match buf.iter().position(|&b| b == F0) {
        Some(s) => {
            buf.drain(..s);
            buf.len() >= header
        }
        None => {
            buf.clear();
            false
        }
    }
}

fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|h| u8::from_str_radix(h, 16).unwrap())
        .collect()
}

/// The clean-room framing reproduces the description's test vectors (so the devices
/// below are checked against the description, not against the crate).
#[test]
fn cleanroom_framing_matches_the_published_vectors() {
    assert_eq!(sm2_crc(b"123456789"), 0xF4);
    assert_eq!(sm4_crc(b"123456789"), 0x31C3);
    assert_eq!(sm2_frame(0, 4, &[]), hex("F0 81 49 81 57 00 04 0F"));
    assert_eq!(sm2_frame(15, 4, &[]), hex("F0 81 A7 81 56 81 5A 04 0F"));
    assert_eq!(
        sm2_frame(7, 32, &[0, 0, 240, 20]),
        hex("F0 81 28 81 52 07 20 00 00 81 A5 14 0F")
    );
    assert_eq!(
        sm2_frame(2, 30, &[0, 1, 0, 1, 0, 48, 0]),
        hex("F0 81 A4 81 5C 02 1E 00 01 00 01 00 30 00 0F")
    );
    assert_eq!(
        sm4_frame(4, 34, &[]),
        hex("F0 81 55 81 59 81 52 81 06 10 22 0F")
    );
    assert_eq!(
        sm4_frame(0, 30, &[1]),
        hex("F0 81 55 81 58 81 65 81 08 00 1E 01 0F")
    );
    let mut rx = Sm2Rx::default();
    let got = rx.feed(&hex("F0 81 28 81 52 07 20 00 00 81 A5 14 0F"));
    assert_eq!(got, vec![(7, 32, vec![0, 0, 240, 20])]);
    let mut rx = Sm4Rx::default();
    let f = hex("F0 81 55 81 4F 81 B0 81 C9 08 20 01 10 00 64 81 5A A5 50 00 81 5A A4 10 00 0F");
    let got = rx.feed(&f);
    assert_eq!(got.len(), 1, "{got:?}");
    assert_eq!((got[0].0, got[0].1), (2, 32));
    assert_eq!(
        got[0].2,
        hex("01 10 00 64 0F A5 50 00 0F A4 10 00"),
        "Ml_Update payload"
    );
}

// ---------------------------------------------------------------------------------
// A pty device harness
// ---------------------------------------------------------------------------------

/// How the device writes its replies.
#[derive(Clone, Copy, Debug)]
struct Style {
    /// Every reply leaves this long after the command arrived.
    delay: Duration,
    /// Replies are written three bytes at a time (0.2 ms apart) instead of in one write.
    dribble: bool,
}

impl Default for Style {
    fn default() -> Self {
        Self {
            delay: Duration::from_millis(2),
            dribble: false,
        }
    }
}

/// A device model: bytes in, replies out.
trait Model: Send + 'static {
    fn bytes_in(&mut self, bytes: &[u8], now: Instant) -> Vec<Vec<u8>>;
    /// Called every millisecond or so; unsolicited frames to send.
    fn tick(&mut self, now: Instant) -> Vec<Vec<u8>>;
}

struct Device<M> {
    model: Arc<Mutex<M>>,
    path: String,
    quit: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl<M: Model> Device<M> {
    fn spawn(model: M, style: Style) -> Self {
        let mut pty = EmulatorPty::open().unwrap();
        let path = pty.path.clone();
        let model = Arc::new(Mutex::new(model));
        let quit = Arc::new(AtomicBool::new(false));
        let (m, q) = (model.clone(), quit.clone());
        let thread = std::thread::spawn(move || {
            // The slave end stays open: no hang-up while the host (re)opens the port.
            let _slave = pty.slave.take();
            let mut queue: VecDeque<(Instant, Vec<u8>)> = VecDeque::new();
            let mut buf = [0u8; 512];
            while !q.load(Ordering::SeqCst) {
                let now = Instant::now();
                if let Ok(n) = pty.master.read(&mut buf)
                    && n > 0
                {
                    // The response time counts from the command's arrival; the reply
                    // reaches the host after its own time on the wire (460800 baud,
                    // 11 bits a byte) — a reply at the maximum response time is late.
                    let arrived = Instant::now();
                    let replies = m.lock().unwrap().bytes_in(&buf[..n], now);
                    for r in replies {
                        let wire = Duration::from_micros(
                            ((n + r.len()) * 11 * 1_000_000 / 460_800) as u64,
                        );
                        queue.push_back((arrived + style.delay + wire, r));
                    }
                }
                for r in m.lock().unwrap().tick(now) {
                    queue.push_back((now, r));
                }
                while queue.front().is_some_and(|(t, _)| *t <= Instant::now()) {
                    let (_, bytes) = queue.pop_front().unwrap();
                    if style.dribble {
                        for piece in bytes.chunks(3) {
                            let _ = pty.master.write_all(piece);
                            let _ = pty.master.flush();
                            std::thread::sleep(Duration::from_micros(200));
                        }
                    } else {
                        let _ = pty.master.write_all(&bytes);
                        let _ = pty.master.flush();
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        Self {
            model,
            path,
            quit,
            thread: Some(thread),
        }
    }

    fn with<R>(&self, f: impl FnOnce(&mut M) -> R) -> R {
        f(&mut self.model.lock().unwrap())
    }

    /// Wait (generously) until `f` holds.
    fn wait_for(&self, what: &str, f: impl Fn(&M) -> bool) {
        let t0 = Instant::now();
        while !f(&self.model.lock().unwrap()) {
            assert!(t0.elapsed() < Duration::from_secs(10), "timed out: {what}");
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl<M> Drop for Device<M> {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn arm() -> ArmSettings {
    ArmSettings {
        max_pw_us: 500,
        watchdog_ms: 1200,
    }
}

/// A trial as the control loop runs it: a ramp of pulse widths, one call every 10 ms,
/// each width held until the device has it (or the generous deadline).
fn run_ramp(stim: &mut dyn Stimulator, widths: &[u16], on_device: &dyn Fn(u16) -> bool) {
    for &pw in widths {
        let t0 = Instant::now();
        loop {
            stim.set_pulse_width(pw).unwrap();
            stim.keep_alive().unwrap();
            if let Some(f) = stim.take_fault() {
                panic!("fault during the trial at {pw} µs: {f:?}");
            }
            if on_device(pw) && stim.applied_pw_us() == pw {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "{pw} µs never reached the device (applied {})",
                stim.applied_pw_us()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// Go on sending `pw` (one call every 10 ms, as the control loop) until the driver
/// reports a fault; it must be the device's electrode error.
fn assert_electrode_fault(stim: &mut dyn Stimulator, pw: u16) {
    let t0 = Instant::now();
    let fault = loop {
        stim.set_pulse_width(pw).unwrap();
        stim.keep_alive().unwrap();
        if let Some(f) = stim.take_fault() {
            break f;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no fault reported");
        std::thread::sleep(Duration::from_millis(10));
    };
    match fault {
        DeviceFault::Other(s) => assert!(s.contains("electrode"), "{s}"),
        f => panic!("unexpected fault {f:?}"),
    }
}

const RAMP: [u16; 6] = [60, 120, 240, 255, 256, 500];
