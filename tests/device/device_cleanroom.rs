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

use fes_ilc::device::emulator::EmulatorPty;
use fes_ilc::device::fsp::FspStimulator;
use fes_ilc::device::sciencemode::StimParams;
use fes_ilc::device::sciencemode::sm2_driver::RehaStim2;
use fes_ilc::device::sciencemode::sm4_driver::RehaMove3;
use fes_ilc::device::{AngleSensor, ArmSettings, DeviceFault, OutputState, Stimulator};
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::common;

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

/// CRC-8 poly 0x07, init 0, MSB first (bitwise, written out).
fn sm2_crc(bytes: &[u8]) -> u8 {
    let mut r: u8 = 0;
    for &b in bytes {
        for bit in (0..8).rev() {
            let top = (r >> 7) & 1;
            let inb = (b >> bit) & 1;
            r <<= 1;
            if top ^ inb == 1 {
                r ^= 0x07;
            }
        }
    }
    r
}

/// CRC-16 poly 0x1021, init 0, MSB first (the shared bitwise one, not the crate's).
fn sm4_crc(bytes: &[u8]) -> u16 {
    common::fsp_wire::crc16_1021(0, bytes)
}

fn sm2_frame(number: u8, command: u8, data: &[u8]) -> Vec<u8> {
    let mut raw = vec![number, command];
    raw.extend_from_slice(data);
    let body = escape(&raw);
    let mut out = vec![F0, ESC, sm2_crc(&body) ^ XOR, ESC, (body.len() as u8) ^ XOR];
    out.extend(&body);
    out.push(F_STOP);
    out
}

fn sm4_frame(number: u8, command: u16, payload: &[u8]) -> Vec<u8> {
    let mut raw = vec![(number << 2) | ((command >> 8) as u8 & 3), command as u8];
    raw.extend_from_slice(payload);
    let body = escape(&raw);
    let total = (body.len() + 10) as u16;
    let crc = sm4_crc(&body);
    let mut out = vec![F0];
    for b in [(total >> 8) as u8, total as u8, (crc >> 8) as u8, crc as u8] {
        out.extend([ESC, b ^ XOR]);
    }
    out.extend(&body);
    out.push(F_STOP);
    out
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

/// A received host frame, unstuffed: (packet number, command, data).
type Sm2Pkt = (u8, u8, Vec<u8>);
type Sm4Pkt = (u8, u16, Vec<u8>);

/// SM2 receiver: by position (F0 81 c 81 l, then l bytes, then 0F).
#[derive(Default)]
struct Sm2Rx {
    buf: Vec<u8>,
    bad: u32,
}

impl Sm2Rx {
    fn feed(&mut self, bytes: &[u8]) -> Vec<Sm2Pkt> {
        let mut out = vec![];
        self.buf.extend_from_slice(bytes);
        loop {
            if !at_start_byte(&mut self.buf, 5) {
                return out;
            }
            if self.buf[1] != ESC || self.buf[3] != ESC {
                self.bad += 1;
                self.buf.remove(0);
                continue;
            }
            let crc = self.buf[2] ^ XOR;
            let len = (self.buf[4] ^ XOR) as usize;
            if self.buf.len() < 5 + len + 1 {
                return out;
            }
            let body = self.buf[5..5 + len].to_vec();
            let stop = self.buf[5 + len];
            self.buf.drain(..5 + len + 1);
            match unescape(&body) {
                Some(raw) if stop == F_STOP && sm2_crc(&body) == crc && raw.len() >= 2 => {
                    out.push((raw[0], raw[1], raw[2..].to_vec()))
                }
                _ => self.bad += 1,
            }
        }
    }
}

/// SM4 receiver: by position (F0, 4 escaped length/CRC bytes, total length).
#[derive(Default)]
struct Sm4Rx {
    buf: Vec<u8>,
    bad: u32,
}

impl Sm4Rx {
    fn feed(&mut self, bytes: &[u8]) -> Vec<Sm4Pkt> {
        let mut out = vec![];
        self.buf.extend_from_slice(bytes);
        loop {
            if !at_start_byte(&mut self.buf, 9) {
                return out;
            }
            if [1, 3, 5, 7].iter().any(|&i| self.buf[i] != ESC) {
                self.bad += 1;
                self.buf.remove(0);
                continue;
            }
            let total = (((self.buf[2] ^ XOR) as usize) << 8) | (self.buf[4] ^ XOR) as usize;
            let crc = (((self.buf[6] ^ XOR) as u16) << 8) | (self.buf[8] ^ XOR) as u16;
            if !(12..=2048).contains(&total) {
                self.bad += 1;
                self.buf.remove(0);
                continue;
            }
            if self.buf.len() < total {
                return out;
            }
            let frame: Vec<u8> = self.buf.drain(..total).collect();
            let body = &frame[9..total - 1];
            match unescape(body) {
                Some(raw)
                    if frame[total - 1] == F_STOP && sm4_crc(body) == crc && raw.len() >= 2 =>
                {
                    out.push((
                        raw[0] >> 2,
                        (((raw[0] & 3) as u16) << 8) | raw[1] as u16,
                        raw[2..].to_vec(),
                    ))
                }
                _ => self.bad += 1,
            }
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

// ---------------------------------------------------------------------------------
// ScienceMode 2 device (RehaStim2), from the description
// ---------------------------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sm2Mode {
    Start = 0,
    Initialised = 1,
    Started = 2,
}

struct Sm2Options {
    /// The device's own packet counter for its first Init (e.g. 0x0F needs stuffing).
    first_number: u8,
    /// Init data (version).
    version: Vec<u8>,
    /// Already initialised by an earlier host: sends no Init until its watchdog expires.
    already_initialised: bool,
    /// Send each Init twice, back to back (a second one crossing the host's InitAck).
    double_init: bool,
    /// Send an unsolicited MOTOmed ActualValues packet (command 60) every 100 ms.
    motomed_values: bool,
    /// Answer the first InitChannelListMode with −8 (busy).
    busy_once: bool,
}

impl Default for Sm2Options {
    fn default() -> Self {
        Self {
            first_number: 0,
            version: vec![0x01],
            already_initialised: false,
            double_init: false,
            motomed_values: false,
            busy_once: false,
        }
    }
}

struct Sm2Dev {
    o: Sm2Options,
    rx: Sm2Rx,
    own: u8,
    linked: bool,
    last_init: Option<Instant>,
    last_valid: Instant,
    last_motomed: Instant,
    mode: Sm2Mode,
    active: u8,
    /// Output now: (pulse width µs, current mA) of the active channel, 0 when off.
    out: (u16, u8),
    /// Every pulse width of a StartChannelListMode while current > 0.
    widths: Vec<u16>,
    /// Everything received, by command.
    got: Vec<Sm2Pkt>,
    init_numbers: Vec<u8>,
    init_ack_numbers: Vec<u8>,
    watchdog_expired: u32,
    rejected: Vec<String>,
    /// Inject a StimulationError with this code at the next tick while started.
    inject_error: Option<i8>,
}

impl Sm2Dev {
    fn new(o: Sm2Options) -> Self {
        let now = Instant::now();
        Self {
            own: o.first_number,
            linked: o.already_initialised,
            mode: if o.already_initialised {
                Sm2Mode::Started
            } else {
                Sm2Mode::Start
            },
            active: if o.already_initialised { 1 } else { 0 },
            o,
            rx: Sm2Rx::default(),
            last_init: None,
            last_valid: now,
            last_motomed: now,
            out: (0, 0),
            widths: vec![],
            got: vec![],
            init_numbers: vec![],
            init_ack_numbers: vec![],
            watchdog_expired: 0,
            rejected: vec![],
            inject_error: None,
        }
    }

    fn count(&self, command: u8) -> usize {
        self.got.iter().filter(|p| p.1 == command).count()
    }

    fn own_frame(&mut self, command: u8, data: &[u8]) -> Vec<u8> {
        let f = sm2_frame(self.own, command, data);
        self.own = self.own.wrapping_add(1);
        f
    }

    fn reset_output(&mut self) {
        self.mode = Sm2Mode::Start;
        self.out = (0, 0);
    }

    fn handle(&mut self, (n, c, d): Sm2Pkt) -> Option<Vec<u8>> {
        self.got.push((n, c, d.clone()));
        let ack = |r: i8, extra: &[u8]| {
            let mut v = vec![r as u8];
            v.extend_from_slice(extra);
            Some(sm2_frame(n, c + 1, &v))
        };
        match c {
            2 => {
                self.init_ack_numbers.push(n);
                if self.init_numbers.contains(&n) && d.first() == Some(&0) {
                    self.linked = true;
                } else {
                    self.rejected.push(format!("InitAck {n} {d:?}"));
                }
                None
            }
            4 => None,
            10 => ack(0, &[self.mode as u8]),
            30 => {
                if d.len() != 7 {
                    return ack(-2, &[]);
                }
                let main = u16::from_be_bytes([d[4], d[5]]);
                let t1 = 1.0 + 0.5 * main as f64;
                let t2 = 1.5 + 0.5 * d[3] as f64;
                let ok = d[0] <= 7
                    && d[1] != 0
                    && d[2] & !d[1] == 0
                    && main <= 2048
                    && t1 >= 8.0
                    && t2 >= 8.0
                    && d[6] <= 1;
                if !ok {
                    self.rejected.push(format!("InitChannelListMode {d:?}"));
                    return ack(-2, &[]);
                }
                if self.mode == Sm2Mode::Started {
                    return ack(-3, &[]);
                }
                if self.o.busy_once {
                    self.o.busy_once = false;
                    return ack(-8, &[]);
                }
                self.active = d[1];
                self.mode = Sm2Mode::Initialised;
                ack(0, &[])
            }
            32 => {
                if self.mode == Sm2Mode::Start {
                    return ack(-3, &[]);
                }
                let n_ch = self.active.count_ones() as usize;
                if d.len() != 4 * n_ch {
                    self.rejected.push(format!("StartChannelListMode {d:?}"));
                    return ack(-2, &[]);
                }
                let pw = u16::from_be_bytes([d[1], d[2]]);
                if d[0] > 2 || pw > 500 || d[3] > 130 {
                    self.rejected.push(format!("StartChannelListMode {d:?}"));
                    return ack(-2, &[]);
                }
                let pw = pw.max(20);
                self.mode = Sm2Mode::Started;
                self.out = if d[3] == 0 { (0, 0) } else { (pw, d[3]) };
                if d[3] > 0 {
                    self.widths.push(pw);
                }
                ack(0, &[])
            }
            34 => {
                self.reset_output();
                ack(0, &[])
            }
            36 => ack(-3, &[]),
            _ => Some(sm2_frame(n, 3, &[c])),
        }
    }
}

impl Model for Sm2Dev {
    fn bytes_in(&mut self, bytes: &[u8], now: Instant) -> Vec<Vec<u8>> {
        let pkts = self.rx.feed(bytes);
        let mut out = vec![];
        for p in pkts {
            self.last_valid = now;
            if !self.linked && p.1 != 2 {
                continue; // before the handshake only InitAck counts
            }
            out.extend(self.handle(p));
        }
        out
    }

    fn tick(&mut self, now: Instant) -> Vec<Vec<u8>> {
        let mut out = vec![];
        if self.linked && now.duration_since(self.last_valid) > Duration::from_millis(1200) {
            // The device watchdog: stop, reset every mode, start over with Init.
            self.watchdog_expired += 1;
            self.reset_output();
            self.linked = false;
            self.last_init = None;
        }
        if !self.linked
            && self
                .last_init
                .is_none_or(|t| now.duration_since(t) >= Duration::from_millis(500))
        {
            self.last_init = Some(now);
            let v = self.o.version.clone();
            let times = if self.o.double_init { 2 } else { 1 };
            for _ in 0..times {
                self.init_numbers.push(self.own);
                out.push(self.own_frame(1, &v));
            }
        }
        if self.o.motomed_values
            && now.duration_since(self.last_motomed) >= Duration::from_millis(100)
        {
            self.last_motomed = now;
            // ActualValues: angle MSB/LSB, speed, torque (values chosen to need stuffing).
            out.push(self.own_frame(60, &[0x00, 0xF0, 0x0F, 0x81]));
        }
        if self.mode == Sm2Mode::Started
            && let Some(code) = self.inject_error.take()
        {
            self.reset_output();
            out.push(self.own_frame(38, &[code as u8]));
        }
        out
    }
}

fn sm2_params(channel: u8) -> StimParams {
    StimParams {
        current_ma: 24.0,
        frequency_hz: 40.0,
        channel,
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

fn sm2_session(o: Sm2Options, style: Style, channel: u8) -> Device<Sm2Dev> {
    let dev = Device::spawn(Sm2Dev::new(o), style);
    let mut stim = RehaStim2::open(&dev.path, sm2_params(channel)).unwrap();
    let info = stim.connect().unwrap();
    assert_eq!(info.protocol, 2);
    stim.arm(arm()).unwrap();
    let widths = RAMP;
    run_ramp(&mut stim, &widths, &|pw| dev.with(|d| d.out == (pw, 24)));
    // Output off, then stop.
    stim.set_pulse_width(0).unwrap();
    dev.wait_for("0 mA on the device", |d| d.out.1 == 0);
    stim.stop().unwrap();
    dev.wait_for("StopChannelListMode on the wire", |d| d.count(34) >= 1);
    dev.with(|d| {
        assert_eq!(d.mode, Sm2Mode::Start, "channel list stopped");
        assert_eq!(d.out, (0, 0), "output off");
        assert!(d.rejected.is_empty(), "device rejected: {:?}", d.rejected);
        assert_eq!(d.watchdog_expired, 0, "device watchdog expired");
        assert_eq!(d.rx.bad, 0, "corrupt frames from the host");
        assert_eq!(d.active, 1 << (channel - 1), "active channel mask");
        for w in widths {
            assert!(
                d.widths.contains(&w),
                "{w} µs never on the wire: {:?}",
                d.widths
            );
        }
        // No width on the wire that was not asked for.
        assert!(
            d.widths.iter().all(|w| widths.contains(w)),
            "{:?}",
            d.widths
        );
    });
    drop(stim);
    dev
}

#[test]
fn sm2_plain_session_completes_with_the_commanded_widths() {
    let dev = sm2_session(Sm2Options::default(), Style::default(), 1);
    dev.with(|d| {
        // InitAck echoed the device's packet number.
        assert_eq!(d.init_ack_numbers.first(), d.init_numbers.first());
        // InitChannelListMode: 40 Hz is main code 48, fixed interval.
        let init = d.got.iter().find(|p| p.1 == 30).unwrap();
        assert_eq!(u16::from_be_bytes([init.2[4], init.2[5]]), 48);
        assert_eq!(init.2[6], 0);
    });
}

#[test]
fn sm2_late_dribbled_replies_and_a_stuffed_device_packet_number() {
    // Init from device packet 0x0F (sent as 81 5A), every reply 70 ms late and one byte
    // at a time, version bytes that need stuffing.
    let o = Sm2Options {
        first_number: 0x0F,
        version: vec![0x02, 0x0F, 0x81],
        ..Sm2Options::default()
    };
    let style = Style {
        delay: Duration::from_millis(70),
        dribble: true,
    };
    let dev = sm2_session(o, style, 1);
    dev.with(|d| {
        assert_eq!(d.init_numbers.first(), Some(&0x0F));
        assert_eq!(
            d.init_ack_numbers.first(),
            Some(&0x0F),
            "InitAck echoes 0x0F"
        );
    });
}

#[test]
fn sm2_unsolicited_motomed_packets_and_a_double_init() {
    let o = Sm2Options {
        first_number: 0x80,
        double_init: true,
        motomed_values: true,
        ..Sm2Options::default()
    };
    sm2_session(o, Style::default(), 1);
}

#[test]
fn sm2_busy_answer_to_the_first_init_channel_list_mode_is_retried() {
    let o = Sm2Options {
        busy_once: true,
        ..Sm2Options::default()
    };
    let dev = sm2_session(o, Style::default(), 1);
    dev.with(|d| assert_eq!(d.count(30), 2, "InitChannelListMode asked again"));
}

#[test]
fn sm2_channel_five_on_the_second_current_source() {
    let dev = sm2_session(Sm2Options::default(), Style::default(), 5);
    dev.with(|d| assert_eq!(d.active, 0x10));
}

#[test]
fn sm2_device_initialised_by_an_earlier_host_and_still_running() {
    // No Init is coming (until the device watchdog would expire); GetStimulationMode
    // says a channel list is running, InitChannelListMode answers wrong mode.
    let o = Sm2Options {
        already_initialised: true,
        ..Sm2Options::default()
    };
    let dev = Device::spawn(Sm2Dev::new(o), Style::default());
    // Keep the device alive as the earlier host did, until ours opens the port.
    let mut stim = RehaStim2::open(&dev.path, sm2_params(1)).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[100, 300], &|pw| {
        dev.with(|d| d.out == (pw, 24))
    });
    stim.stop().unwrap();
    dev.wait_for("stopped", |d| d.mode == Sm2Mode::Start && d.count(34) >= 1);
    dev.with(|d| {
        assert!(d.rejected.is_empty(), "{:?}", d.rejected);
        assert_eq!(d.out, (0, 0));
    });
}

#[test]
fn sm2_stimulation_error_ends_with_the_reason_and_the_stop_still_goes_out() {
    let dev = Device::spawn(Sm2Dev::new(Sm2Options::default()), Style::default());
    let mut stim = RehaStim2::open(&dev.path, sm2_params(1)).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[200], &|pw| dev.with(|d| d.out == (pw, 24)));
    dev.with(|d| d.inject_error = Some(-2));
    assert_electrode_fault(&mut stim, 200);
    assert_eq!(stim.applied_pw_us(), 0);
    let updates_before = dev.with(|d| d.count(32));
    // Nothing is restarted behind the operator's back.
    for _ in 0..20 {
        stim.set_pulse_width(200).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(
        dev.with(|d| d.count(32)),
        updates_before,
        "updates after the error"
    );
    stim.stop().unwrap();
    dev.wait_for("StopChannelListMode", |d| d.count(34) >= 1);
    dev.with(|d| assert_eq!(d.out, (0, 0)));
}

#[test]
fn sm2_stop_handle_puts_the_stop_on_the_wire() {
    let dev = Device::spawn(Sm2Dev::new(Sm2Options::default()), Style::default());
    let mut stim = RehaStim2::open(&dev.path, sm2_params(1)).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[300], &|pw| dev.with(|d| d.out == (pw, 24)));
    let handle = stim.stop_handle();
    handle();
    dev.wait_for("StopChannelListMode from the stop handle", |d| {
        d.count(34) >= 1 && d.out == (0, 0)
    });
    drop(stim);
}

#[test]
fn sm2_a_stalled_host_lets_the_device_watchdog_stop_the_output() {
    let dev = Device::spawn(Sm2Dev::new(Sm2Options::default()), Style::default());
    let mut stim = RehaStim2::open(&dev.path, sm2_params(1)).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[300], &|pw| dev.with(|d| d.out == (pw, 24)));
    // The control loop stalls: no calls at all. Nothing may keep the device alive.
    dev.wait_for("device watchdog", |d| d.watchdog_expired >= 1);
    dev.with(|d| assert_eq!(d.out, (0, 0)));
    drop(stim);
}

// ---------------------------------------------------------------------------------
// ScienceMode 4 device (RehaMove3 mid level), from the description
// ---------------------------------------------------------------------------------

#[derive(Default)]
struct Sm4Options {
    /// Ml_Init's ack waits for the high voltage (2 × 40 ms).
    init_delay_ms: u64,
    /// Unsolicited packets between replies (a Get_Battery_Status_Ack-like 55, ignored).
    chatter: bool,
    /// A command it does not know gets no answer at all (instead of UnknownCommand).
    silent_on_unknown: bool,
}

struct Sm4Dev {
    o: Sm4Options,
    rx: Sm4Rx,
    initialised: bool,
    running: bool,
    /// (phase width µs, current mA) on the configured channel, 0 when off.
    out: (u16, f64),
    channel: Option<u8>,
    widths: Vec<u16>,
    got: Vec<Sm4Pkt>,
    last_keepalive: Instant,
    keepalive_expired: u32,
    rejected: Vec<String>,
    /// Channel-state nibble to report for the running channel (0 ok).
    channel_error: u8,
    /// Replies held back until the given time (Ml_Init delay).
    later: Vec<(Instant, Vec<u8>)>,
    last_chatter: Instant,
    /// The general layer, where this device answers it (None: UnknownCommand).
    general: Option<Sm4General>,
}

/// What a device answering the general layer reports (ScienceMode 4 description:
/// GetDeviceId 52/53, Reset 58/59, GetStimStatus 62/63, GetExtendedVersion 68/69).
struct Sm4General {
    /// Ten ASCII characters.
    id: &'static [u8; 10],
    firmware: [u8; 3],
    sciencemode: [u8; 3],
}

impl Sm4Dev {
    fn new(o: Sm4Options) -> Self {
        Self {
            o,
            rx: Sm4Rx::default(),
            initialised: false,
            running: false,
            out: (0, 0.0),
            channel: None,
            widths: vec![],
            got: vec![],
            last_keepalive: Instant::now(),
            keepalive_expired: 0,
            rejected: vec![],
            channel_error: 0,
            later: vec![],
            last_chatter: Instant::now(),
            general: None,
        }
    }

    /// The same device answering the general layer, `left_running`: with the mid level
    /// an earlier host initialised and left stimulating at 200 µs, 24 mA on channel 2.
    fn with_general(mut self, g: Sm4General, left_running: bool) -> Self {
        self.general = Some(g);
        if left_running {
            self.initialised = true;
            self.running = true;
            self.channel = Some(1);
            self.out = (200, 24.0);
        }
        self
    }

    fn count(&self, command: u16) -> usize {
        self.got.iter().filter(|p| p.1 == command).count()
    }

    /// Position of the first packet with `command` received.
    fn first(&self, command: u16) -> Option<usize> {
        self.got.iter().position(|p| p.1 == command)
    }

    fn general_reply(&mut self, n: u8, c: u16) -> Vec<u8> {
        let g = self.general.as_ref().unwrap();
        match c {
            52 => {
                let mut p = vec![0];
                p.extend(g.id);
                sm4_frame(n, 53, &p)
            }
            68 => {
                let mut p = vec![0];
                p.extend(g.firmware);
                p.extend(g.sciencemode);
                p.extend([0, 0, 0, 0, 0, 0]); // no firmware hash
                sm4_frame(n, 69, &p)
            }
            62 => {
                let status = match (self.initialised, self.running) {
                    (false, _) => 0,
                    (true, false) => 2,
                    (true, true) => 3,
                };
                // High voltage 150 V while the mid level is initialised, else off.
                let hv = if self.initialised { 6 } else { 1 };
                sm4_frame(n, 63, &[0, status, hv])
            }
            _ => {
                self.off();
                self.initialised = false;
                sm4_frame(n, 59, &[0])
            }
        }
    }

    fn off(&mut self) {
        self.running = false;
        self.out = (0, 0.0);
    }

    /// Parse one Ml_Update: the single enabled channel's biphasic pulse.
    fn update(&mut self, d: &[u8]) -> u8 {
        let Some((&mask, mut rest)) = d.split_first() else {
            return 2;
        };
        let mut firsts = vec![];
        for ch in 0..8u8 {
            if mask & (1 << ch) == 0 {
                continue;
            }
            if rest.len() < 3 {
                return 2;
            }
            let n = (rest[0] >> 4) as usize + 1;
            let period_half_ms = (((rest[1] as u16) << 8) | rest[2] as u16) >> 1;
            let period_ms = period_half_ms as f64 / 2.0;
            if rest[2] & 1 != 0 || !(0.5..=16383.0).contains(&period_ms) {
                self.rejected.push(format!("period {rest:?}"));
                return 2;
            }
            rest = &rest[3..];
            if rest.len() < 4 * n {
                return 2;
            }
            let mut charge = 0.0;
            let mut pts = vec![];
            for p in rest[..4 * n].chunks(4) {
                let t = ((p[0] as u16) << 4) | (p[1] >> 4) as u16;
                let c = (((p[1] & 0x0F) as u16) << 6) | (p[2] >> 2) as u16;
                let ma = (c as f64 - 300.0) / 2.0;
                if !(-150.0..=150.0).contains(&ma) || t > 4095 {
                    return 2;
                }
                charge += t.max(10) as f64 * ma;
                pts.push((t, ma));
            }
            rest = &rest[4 * n..];
            if charge.abs() > 1e-6 {
                self.rejected.push(format!("unbalanced pulse {pts:?}"));
            }
            firsts.push((ch, pts[0]));
            let _ = period_ms;
        }
        if !rest.is_empty() || firsts.len() != 1 {
            self.rejected.push(format!("Ml_Update {d:?}"));
            return 2;
        }
        let (ch, (t, ma)) = firsts[0];
        self.channel = Some(ch);
        self.running = true;
        self.last_keepalive = Instant::now();
        self.out = if ma == 0.0 { (0, 0.0) } else { (t, ma) };
        if ma != 0.0 {
            self.widths.push(t);
        }
        0
    }
}

impl Model for Sm4Dev {
    fn bytes_in(&mut self, bytes: &[u8], now: Instant) -> Vec<Vec<u8>> {
        let mut out = vec![];
        for (n, c, d) in self.rx.feed(bytes) {
            self.got.push((n, c, d.clone()));
            let reply = match c {
                30 => {
                    if d.len() != 1 {
                        sm4_frame(n, 31, &[2])
                    } else {
                        self.initialised = true;
                        let f = sm4_frame(n, 31, &[0]);
                        if self.o.init_delay_ms > 0 {
                            self.later
                                .push((now + Duration::from_millis(self.o.init_delay_ms), f));
                            continue;
                        }
                        f
                    }
                }
                32 => {
                    let r = if self.initialised { self.update(&d) } else { 7 };
                    sm4_frame(n, 33, &[r])
                }
                34 => {
                    self.off();
                    self.initialised = false;
                    sm4_frame(n, 35, &[0])
                }
                36 => {
                    self.last_keepalive = now;
                    if d.first() != Some(&4) {
                        sm4_frame(n, 37, &[2])
                    } else {
                        let ch = self.channel.unwrap_or(0);
                        let mut states = [0u8; 4];
                        if self.running {
                            states[(ch / 2) as usize] |= self.channel_error << (4 * (ch % 2));
                        }
                        let run = if self.running { 1u8 << ch } else { 0 };
                        let mut p = vec![0, 4, run];
                        p.extend(states);
                        if self.channel_error != 0 {
                            self.off();
                        }
                        sm4_frame(n, 37, &p)
                    }
                }
                52 | 58 | 62 | 68 if self.general.is_some() => self.general_reply(n, c),
                _ if self.o.silent_on_unknown => continue,
                _ => sm4_frame(n, 67, &[]),
            };
            out.push(reply);
        }
        out
    }

    fn tick(&mut self, now: Instant) -> Vec<Vec<u8>> {
        let mut out = vec![];
        if self.running && now.duration_since(self.last_keepalive) > Duration::from_secs(2) {
            self.keepalive_expired += 1;
            self.off();
        }
        let (due, keep): (Vec<_>, Vec<_>) = self.later.drain(..).partition(|(t, _)| *t <= now);
        self.later = keep;
        out.extend(due.into_iter().map(|(_, f)| f));
        if self.o.chatter && now.duration_since(self.last_chatter) >= Duration::from_millis(50) {
            self.last_chatter = now;
            // A battery-status ack nobody asked for, packet number 63.
            out.push(sm4_frame(63, 55, &[0, 0x0F, 0xF0]));
        }
        out
    }
}

fn sm4_params() -> StimParams {
    StimParams {
        current_ma: 24.0,
        frequency_hz: 40.0,
        channel: 2,
    }
}

fn sm4_session(o: Sm4Options, style: Style) -> Device<Sm4Dev> {
    let dev = Device::spawn(Sm4Dev::new(o), style);
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    assert_eq!(stim.connect().unwrap().protocol, 4);
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &RAMP, &|pw| dev.with(|d| d.out == (pw, 24.0)));
    stim.set_pulse_width(0).unwrap();
    dev.wait_for("0 mA on the device", |d| d.out.1 == 0.0);
    stim.stop().unwrap();
    dev.wait_for("Ml_Stop on the wire", |d| d.count(34) >= 2);
    dev.with(|d| {
        assert!(!d.running, "stimulation stopped");
        assert!(d.rejected.is_empty(), "device rejected: {:?}", d.rejected);
        assert_eq!(d.rx.bad, 0, "corrupt frames from the host");
        assert_eq!(d.keepalive_expired, 0);
        assert_eq!(d.channel, Some(1), "profile channel 2 is bit 1");
        for w in RAMP {
            assert!(
                d.widths.contains(&w),
                "{w} µs never on the wire: {:?}",
                d.widths
            );
        }
        assert!(d.widths.iter().all(|w| RAMP.contains(w)), "{:?}", d.widths);
    });
    drop(stim);
    dev
}

#[test]
fn sm4_plain_session_completes_with_the_commanded_widths() {
    sm4_session(Sm4Options::default(), Style::default());
}

#[test]
fn sm4_late_dribbled_replies_slow_high_voltage_and_chatter() {
    let o = Sm4Options {
        init_delay_ms: 80,
        chatter: true,
        ..Default::default()
    };
    let style = Style {
        delay: Duration::from_millis(60),
        dribble: true,
    };
    sm4_session(o, style);
}

#[test]
fn sm4_channel_error_ends_with_the_reason_and_the_stop_still_goes_out() {
    let dev = Device::spawn(Sm4Dev::new(Sm4Options::default()), Style::default());
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[200], &|pw| dev.with(|d| d.out == (pw, 24.0)));
    dev.with(|d| d.channel_error = 1);
    assert_electrode_fault(&mut stim, 200);
    assert_eq!(stim.applied_pw_us(), 0);
    let stops = dev.with(|d| d.count(34));
    stim.stop().unwrap();
    dev.wait_for("Ml_Stop after the error", |d| d.count(34) > stops);
    drop(stim);
}

#[test]
fn sm4_stop_handle_puts_the_stop_on_the_wire() {
    let dev = Device::spawn(Sm4Dev::new(Sm4Options::default()), Style::default());
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[300], &|pw| dev.with(|d| d.out == (pw, 24.0)));
    let stops = dev.with(|d| d.count(34));
    (stim.stop_handle())();
    dev.wait_for("Ml_Stop from the stop handle", |d| {
        d.count(34) > stops && !d.running
    });
    drop(stim);
}

#[test]
fn sm4_a_device_silent_on_the_general_layer_is_driven_with_its_id_unknown() {
    // One device answers GetStimStatus, GetDeviceId and GetExtendedVersion with
    // UnknownCommand, the other not at all: both are driven, their id shown as unknown.
    for silent in [false, true] {
        let o = Sm4Options {
            silent_on_unknown: silent,
            ..Default::default()
        };
        let style = Style {
            delay: Duration::from_millis(60),
            dribble: true,
        };
        let dev = Device::spawn(Sm4Dev::new(o), style);
        let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
        let info = stim.connect().unwrap();
        assert!(
            info.identity
                .contains(&("device_id".into(), "unknown".into())),
            "{:?}",
            info.identity
        );
        assert!(
            info.notes
                .iter()
                .any(|n| n.starts_with("device id unknown")),
            "{:?}",
            info.notes
        );
        assert!(!info.stopped_left_over);
        assert!(info.firmware.contains("id unknown"), "{}", info.firmware);
        stim.arm(arm()).unwrap();
        run_ramp(&mut stim, &[120, 300], &|pw| {
            dev.with(|d| d.out == (pw, 24.0))
        });
        stim.stop().unwrap();
        dev.wait_for("stopped", |d| !d.running && !d.initialised);
        dev.with(|d| {
            assert!(d.rejected.is_empty(), "{:?}", d.rejected);
            assert_eq!(d.rx.bad, 0);
        });
    }
}

const P24: Sm4General = Sm4General {
    id: b"P24-000123",
    firmware: [1, 3, 0],
    sciencemode: [4, 0, 2],
};

#[test]
fn sm4_general_layer_a_mid_level_left_running_is_stopped_before_init() {
    let dev = Device::spawn(
        Sm4Dev::new(Sm4Options::default()).with_general(P24, true),
        Style {
            delay: Duration::from_millis(60),
            dribble: true,
        },
    );
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    let info = stim.connect().unwrap();
    let id = |k: &str| {
        info.identity
            .iter()
            .find(|(key, _)| key == k)
            .map(|(_, v)| v.clone())
    };
    assert_eq!(id("device_id").as_deref(), Some("P24-000123"));
    assert_eq!(id("firmware").as_deref(), Some("1.3.0"));
    assert_eq!(id("sciencemode_version").as_deref(), Some("4.0.2"));
    assert_eq!(
        id("stim_status_at_connect").as_deref(),
        Some("mid level running")
    );
    assert!(info.firmware.contains("P24-000123"), "{}", info.firmware);
    assert!(
        info.notes
            .iter()
            .any(|n| n.contains("mid level running") && n.contains("stopped it (Ml_Stop)")),
        "{:?}",
        info.notes
    );
    dev.with(|d| {
        assert!(!d.running, "the earlier session's stimulation is off");
        assert!(d.first(34).is_some() && d.first(30).is_none());
        assert_eq!(d.first(62), Some(0), "the stim status is asked first");
    });
    stim.arm(arm()).unwrap();
    dev.with(|d| assert!(d.first(34) < d.first(30), "Ml_Stop before Ml_Init"));
    run_ramp(&mut stim, &[120, 300], &|pw| {
        dev.with(|d| d.out == (pw, 24.0))
    });
    stim.stop().unwrap();
    dev.wait_for("stopped", |d| !d.running && !d.initialised);
    dev.with(|d| assert!(d.rejected.is_empty(), "{:?}", d.rejected));
}

#[test]
fn sm4_general_layer_a_device_idle_is_not_stopped_and_another_protocol_is_refused() {
    // Nothing initialised: no stop needed, the general answers prove the link.
    let dev = Device::spawn(
        Sm4Dev::new(Sm4Options::default()).with_general(P24, false),
        Style::default(),
    );
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    let info = stim.connect().unwrap();
    assert!(info.notes.is_empty(), "{:?}", info.notes);
    dev.with(|d| assert_eq!(d.count(34), 0));
    drop(stim);

    // A device that reports another ScienceMode version is not driven.
    let other = Sm4General {
        sciencemode: [3, 1, 0],
        ..P24
    };
    let dev = Device::spawn(
        Sm4Dev::new(Sm4Options::default()).with_general(other, false),
        Style::default(),
    );
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    let err = stim.connect().unwrap_err().to_string();
    assert!(err.contains("ScienceMode 3.1.0"), "{err}");
    assert!(stim.arm(arm()).is_err(), "no arm after a refused connect");
    dev.with(|d| assert_eq!(d.count(30), 0, "never initialised"));
}

#[test]
fn sm2_replies_at_the_edge_of_the_maximum_response_time() {
    // Every reply at the description's maximum response time, 100 ms: each reaches the
    // host just after its 100 ms resend point, so the host asks GetStimulationMode while
    // the StopChannelListModeAck is arriving. The stop must still count as acknowledged.
    let style = Style {
        delay: Duration::from_millis(100),
        dribble: false,
    };
    sm2_session(Sm2Options::default(), style, 1);
}

#[test]
fn sm4_slow_high_voltage_switch_on() {
    let o = Sm4Options {
        init_delay_ms: 250,
        chatter: false,
        ..Default::default()
    };
    sm4_session(o, Style::default());
}

// ---------------------------------------------------------------------------------
// FSP/1 board, from docs/PROTOCOL.md
// ---------------------------------------------------------------------------------

use common::fsp_wire::{cobs_decode, crc16 as fsp_crc, frame as fsp_frame};

#[test]
fn cleanroom_fsp_framing_matches_the_published_vectors() {
    assert_eq!(fsp_crc(b"123456789"), 0x29B1);
    assert_eq!(fsp_frame(0x01, 0, &[1]), hex("02 01 04 01 8D EB 00"));
    assert_eq!(
        fsp_frame(0x02, 1, &[0x90, 0x01, 0x64, 0x00]),
        hex("06 02 01 90 01 64 03 40 19 00")
    );
    assert_eq!(
        fsp_frame(0x84, 5, &[0xE8, 0x03, 0, 0, 0xD2, 0x04]),
        hex("05 84 05 E8 03 01 05 D2 04 1C E1 00")
    );
    assert_eq!(
        fsp_frame(0x81, 0, &[1, 1, 0xE8, 0x03, 40, b'1', b'.', b'0']),
        hex("02 81 0B 01 01 E8 03 28 31 2E 30 F0 AE 00")
    );
    let d = cobs_decode(&hex("09 82 02 02 01 2C 01 01 9C")).unwrap();
    assert_eq!(d, hex("82 02 02 01 2C 01 01 9C"));
}

/// A two-channel board with its own limits, an ANGLE stream, a lone 0x00 before every
/// frame (allowed for resynchronisation) and replies written in pieces.
struct FspDev {
    rx: Vec<u8>,
    bad: u32,
    own: u8,
    state: u8,
    max: u16,
    watchdog: Duration,
    last_alive: Instant,
    applied: [u16; 2],
    /// Pulse widths applied on channel 1 while armed.
    widths: Vec<u16>,
    got: Vec<(u8, u8, Vec<u8>)>,
    watchdog_fired: u32,
    last_angle: Instant,
    t0: Instant,
    rejected: Vec<String>,
}

const FSP_HARD_MAX: u16 = 600;

impl FspDev {
    fn new() -> Self {
        Self {
            rx: vec![],
            bad: 0,
            own: 200,
            state: 0,
            max: 0,
            watchdog: Duration::from_millis(100),
            last_alive: Instant::now(),
            applied: [0, 0],
            widths: vec![],
            got: vec![],
            watchdog_fired: 0,
            last_angle: Instant::now(),
            t0: Instant::now(),
            rejected: vec![],
        }
    }

    fn count(&self, kind: u8) -> usize {
        self.got.iter().filter(|f| f.0 == kind).count()
    }

    fn ack(&self, seq: u8) -> Vec<u8> {
        let mut b = vec![seq, self.state];
        for a in self.applied {
            b.extend(a.to_le_bytes());
        }
        let mut out = vec![0];
        out.extend(fsp_frame(0x82, seq, &b));
        out
    }

    fn unsolicited(&mut self, kind: u8, body: &[u8]) -> Vec<u8> {
        let mut out = vec![0];
        out.extend(fsp_frame(kind, self.own, body));
        self.own = self.own.wrapping_add(1);
        out
    }

    fn frame(&mut self, kind: u8, seq: u8, body: &[u8], now: Instant) -> Vec<Vec<u8>> {
        self.got.push((kind, seq, body.to_vec()));
        match (kind, body.len()) {
            (0x01, 1) => {
                let mut b = vec![1, 2];
                b.extend(FSP_HARD_MAX.to_le_bytes());
                b.push(50);
                b.extend("cleanroom 9.9.9-β".as_bytes());
                let mut out = vec![0];
                out.extend(fsp_frame(0x81, seq, &b));
                vec![out]
            }
            (0x02, 4) => {
                let max = u16::from_le_bytes([body[0], body[1]]);
                let wd = u16::from_le_bytes([body[2], body[3]]);
                self.max = max.min(FSP_HARD_MAX);
                self.watchdog = Duration::from_millis(if wd == 0 { 100 } else { wd as u64 });
                self.applied = [0, 0];
                self.state = 1;
                self.last_alive = now;
                vec![self.ack(seq)]
            }
            (0x03, 4) => {
                let req = [
                    u16::from_le_bytes([body[0], body[1]]),
                    u16::from_le_bytes([body[2], body[3]]),
                ];
                let mut out = vec![];
                if self.state == 1 {
                    self.last_alive = now;
                    self.applied = [req[0].min(self.max), req[1].min(self.max)];
                    if self.applied[0] > 0 {
                        self.widths.push(self.applied[0]);
                    }
                    out.push(self.ack(seq));
                    if req.iter().any(|&r| r > self.max) {
                        let over = req[0].max(req[1]);
                        let mut b = vec![4];
                        b.extend(over.to_le_bytes());
                        out.push(self.unsolicited(0x83, &b));
                    }
                } else {
                    out.push(self.ack(seq));
                }
                out
            }
            (0x04, 0) => {
                self.state = 0;
                self.applied = [0, 0];
                vec![self.ack(seq)]
            }
            (0x05, 0) => {
                if self.state == 1 {
                    self.last_alive = now;
                }
                vec![self.ack(seq)]
            }
            _ => {
                self.rejected.push(format!("type {kind:#x} body {body:?}"));
                self.bad += 1;
                vec![]
            }
        }
    }
}

impl Model for FspDev {
    fn bytes_in(&mut self, bytes: &[u8], now: Instant) -> Vec<Vec<u8>> {
        let mut out = vec![];
        for &b in bytes {
            if b != 0 {
                self.rx.push(b);
                continue;
            }
            let enc = std::mem::take(&mut self.rx);
            if enc.is_empty() {
                continue;
            }
            match cobs_decode(&enc) {
                Some(d) if d.len() >= 4 => {
                    let (head, crc) = d.split_at(d.len() - 2);
                    if fsp_crc(head) != u16::from_le_bytes([crc[0], crc[1]]) {
                        self.bad += 1;
                        continue;
                    }
                    out.extend(self.frame(head[0], head[1], &head[2..], now));
                }
                _ => self.bad += 1,
            }
        }
        out
    }

    fn tick(&mut self, now: Instant) -> Vec<Vec<u8>> {
        let mut out = vec![];
        if self.state == 1 && now.duration_since(self.last_alive) > self.watchdog {
            self.watchdog_fired += 1;
            self.state = 2;
            self.applied = [0, 0];
            let mut b = vec![1];
            b.extend((self.watchdog.as_millis() as u16).to_le_bytes());
            out.push(self.unsolicited(0x83, &b));
        }
        if now.duration_since(self.last_angle) >= Duration::from_millis(10) {
            self.last_angle = now;
            let t = now.duration_since(self.t0).as_millis() as u32;
            let mut b = t.to_le_bytes().to_vec();
            b.extend(1234i16.to_le_bytes());
            out.push(self.unsolicited(0x84, &b));
        }
        out
    }
}

#[test]
fn fsp_two_channel_board_with_angle_stream_and_resync_bytes() {
    let style = Style {
        delay: Duration::from_millis(3),
        dribble: true,
    };
    let dev = Device::spawn(FspDev::new(), style);
    let mut stim = FspStimulator::open(&dev.path).unwrap();
    let info = stim.connect().unwrap();
    assert_eq!(info.n_channels, 2);
    assert_eq!(info.hard_max_pw_us, FSP_HARD_MAX);
    assert_eq!(info.pulse_hz, 50);
    let mut angle = stim.angle_sensor();
    assert!(angle.wait_sample(Duration::from_secs(5)), "no ANGLE sample");
    let samples = angle.drain().unwrap();
    assert!(
        samples
            .iter()
            .all(|s| (s.angle_rad.to_degrees() - 12.34).abs() < 1e-6),
        "{samples:?}"
    );
    stim.arm(ArmSettings {
        max_pw_us: 400,
        watchdog_ms: 100,
    })
    .unwrap();
    let widths = [60u16, 120, 255, 256, 400];
    run_ramp(&mut stim, &widths, &|pw| dev.with(|d| d.applied == [pw, 0]));
    stim.set_pulse_width(0).unwrap();
    dev.wait_for("0 µs on the board", |d| d.applied == [0, 0]);
    stim.stop().unwrap();
    dev.with(|d| {
        assert_eq!(d.state, 0, "disarmed");
        assert_eq!(d.applied, [0, 0], "output off");
        assert!(d.count(0x04) >= 1, "STOP on the wire");
        assert_eq!(d.bad, 0, "corrupt frames from the host: {:?}", d.rejected);
        assert_eq!(d.watchdog_fired, 0, "board watchdog fired");
        // Every SET carried both channels; the second stayed at 0.
        assert!(d.got.iter().filter(|f| f.0 == 0x03).all(|f| f.2.len() == 4));
        for w in widths {
            assert!(
                d.widths.contains(&w),
                "{w} µs never applied: {:?}",
                d.widths
            );
        }
        assert!(
            d.widths.iter().all(|w| widths.contains(w)),
            "{:?}",
            d.widths
        );
    });
    assert_eq!(stim.output_state(), OutputState::Idle);
    drop(stim);
}

#[test]
fn fsp_stop_handle_puts_the_stop_on_the_wire() {
    let dev = Device::spawn(FspDev::new(), Style::default());
    let mut stim = FspStimulator::open(&dev.path).unwrap();
    stim.connect().unwrap();
    stim.arm(ArmSettings {
        max_pw_us: 400,
        watchdog_ms: 100,
    })
    .unwrap();
    run_ramp(&mut stim, &[300], &|pw| dev.with(|d| d.applied == [pw, 0]));
    let stops = dev.with(|d| d.count(0x04));
    (stim.stop_handle())();
    dev.wait_for("STOP from the stop handle", |d| {
        d.count(0x04) > stops && d.applied == [0, 0] && d.state == 0
    });
    drop(stim);
}

// ---------------------------------------------------------------------------------
// `fes-ilc run` end to end against the clean-room RehaStim2
// ---------------------------------------------------------------------------------

/// A goniometer stream on its own pty (`t_ms,angle_deg` lines at 100 Hz) whose angle
/// follows the clean-room device's output (pulse width × current / 40 mA, 0.1 °/µs).
fn spawn_angle(dev: Arc<Mutex<Sm2Dev>>, quit: Arc<AtomicBool>) -> (String, JoinHandle<()>) {
    let mut pty = EmulatorPty::open().unwrap();
    let path = pty.path.clone();
    let t = std::thread::spawn(move || {
        let _slave = pty.slave.take();
        let t0 = Instant::now();
        let mut angle = 0.0f64;
        let mut k = 0u64;
        while !quit.load(Ordering::SeqCst) {
            let (pw, ma) = dev.lock().unwrap().out;
            let target = pw as f64 * ma as f64 / 40.0 * 0.1;
            angle += (target - angle) * 0.1;
            let line = format!("{},{:.3}\n", t0.elapsed().as_millis(), angle);
            let _ = pty.master.write_all(line.as_bytes());
            let _ = pty.master.flush();
            k += 1;
            let next = t0 + Duration::from_millis(10 * k);
            if let Some(d) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
    });
    (path, t)
}

#[test]
fn run_against_the_cleanroom_rehastim2_completes_and_ends_off() {
    let _g = common::serial_lock();
    for attempt in 1..=3 {
        let dev = Device::spawn(Sm2Dev::new(Sm2Options::default()), Style::default());
        let quit = Arc::new(AtomicBool::new(false));
        let (angle_path, angle_thread) = spawn_angle(dev.model.clone(), quit.clone());
        let tmp = tempfile::tempdir().unwrap();
        let mut run = std::process::Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
            .args(["run", "--subject", "stroke-1", "--controller", "npoilc"])
            .args(["--trajectory", "bell:30:1:0.4", "--trial-s", "2"])
            .args(["--rest-s", "0.5", "--iterations", "2"])
            .arg("--device")
            .arg(format!("rehastim2:{}", dev.path))
            .arg("--angle")
            .arg(format!("serial:{angle_path}"))
            .args(["--current-ma", "24"])
            .arg("--model")
            .arg(common::small_model())
            .arg("--record")
            .arg(tmp.path().join("records"))
            .arg("--json")
            .args(["--calibrate", "never"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let st = common::wait_exit(&mut run, Duration::from_secs(60)).expect("run ends in time");
        let (out, err) = common::output_of(run);
        quit.store(true, Ordering::SeqCst);
        let _ = angle_thread.join();
        if !st.success() && attempt < 3 && err.contains("sensor zeroing failed") {
            eprintln!("attempt {attempt}: zeroing refused under load: {err}");
            continue;
        }
        assert!(st.success(), "fes-ilc run failed: {err}");
        let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
        assert_eq!(summary["completed"], true, "{out}");
        dev.with(|d| {
            assert!(d.count(30) >= 2, "InitChannelListMode per trial");
            assert!(d.count(34) >= 2, "StopChannelListMode per trial");
            assert!(!d.widths.is_empty(), "the trials stimulated");
            assert!(
                d.widths.iter().all(|&w| (20..=500).contains(&w)),
                "{:?}",
                d.widths
            );
            assert_eq!(d.mode, Sm2Mode::Start, "channel list stopped at the end");
            assert_eq!(d.out, (0, 0), "output off at the end");
            assert!(d.rejected.is_empty(), "device rejected: {:?}", d.rejected);
            assert_eq!(d.watchdog_expired, 0, "device watchdog expired");
            assert_eq!(d.rx.bad, 0, "corrupt frames from the host");
            // The profile's current on every stimulating update.
            assert!(
                d.got
                    .iter()
                    .filter(|p| p.1 == 32 && p.2.len() == 4 && p.2[3] != 0)
                    .all(|p| p.2[3] == 24)
            );
        });
        return;
    }
}
