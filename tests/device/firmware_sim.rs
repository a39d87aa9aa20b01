//! Firmware-in-the-loop tests for the stimulator firmware in `assets/firmware/`
//! (docs/SAFETY.md, docs/PROTOCOL.md).
//!
//! Each test builds the firmware and the simavr harness with `make`, starts the
//! harness (`assets/firmware/build/fes_sim`), talks FSP/1 to the simulated
//! ATmega328P over the pseudo-terminal it prints, and checks the replies and the
//! output-pin edges it records with cycle-accurate timestamps.
//!
//! Needs avr-gcc, avr-libc and libsimavr (`.ci/install-firmware-deps.sh`): those tests
//! are `#[ignore = "needs avr-gcc and simavr"]`, run with `--include-ignored` (as CI
//! does), and fail where the tools are missing.
//!
//! The framing (`tests/common/fsp_wire.rs`) is deliberately not the crate's: an
//! independent implementation of docs/PROTOCOL.md, checked against the golden frames.

use crate::common;

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const CYCLES_PER_US: f64 = 16.0;

/// Watchdog used by the tests that are not about the watchdog: on a loaded CI
/// machine the test thread itself can stall for more than 100 ms, which would be
/// a (correct) watchdog trip, not the behaviour under test.
const WD_RELAXED: u16 = 1000;

// ---------------------------------------------------------------------------
// FSP/1 frames (local implementation)

const HELLO: u8 = 0x01;
const ARM: u8 = 0x02;
const SET: u8 = 0x03;
const STOP: u8 = 0x04;
const PING: u8 = 0x05;
const INFO: u8 = 0x81;
const ACK: u8 = 0x82;
const FAULT: u8 = 0x83;
const ANGLE: u8 = 0x84;

use common::fsp_wire::{cobs_decode, crc16, frame as encode};

#[derive(Debug, Clone, PartialEq)]
struct Frame {
    ty: u8,
    seq: u8,
    body: Vec<u8>,
    /// The bytes on the wire, with the 0x00 delimiter.
    wire: Vec<u8>,
}

impl Frame {
    fn u16_at(&self, i: usize) -> u16 {
        u16::from_le_bytes([self.body[i], self.body[i + 1]])
    }
}

/// Decode one frame given its wire bytes without the delimiter.
fn decode(enc: &[u8]) -> Option<Frame> {
    let raw = cobs_decode(enc)?;
    if raw.len() < 4 {
        return None;
    }
    let (data, crc) = raw.split_at(raw.len() - 2);
    if crc16(data) != u16::from_le_bytes([crc[0], crc[1]]) {
        return None;
    }
    let mut wire = enc.to_vec();
    wire.push(0);
    Some(Frame {
        ty: data[0],
        seq: data[1],
        body: data[2..].to_vec(),
        wire,
    })
}

fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap())
        .collect()
}

fn ack_body(seq: u8, state: u8, pw: u16) -> Vec<u8> {
    let mut b = vec![seq, state];
    b.extend_from_slice(&pw.to_le_bytes());
    b
}

fn arm_body(max_us: u16, watchdog_ms: u16) -> Vec<u8> {
    let mut b = max_us.to_le_bytes().to_vec();
    b.extend_from_slice(&watchdog_ms.to_le_bytes());
    b
}

// Golden frames of docs/PROTOCOL.md.
const G_HELLO: &str = "02 01 04 01 8D EB 00";
const G_ARM: &str = "06 02 01 90 01 64 03 40 19 00";
const G_SET: &str = "07 03 02 2C 01 D6 22 00";
const G_STOP: &str = "05 04 03 A8 E1 00";
const G_PING: &str = "05 05 04 7E A2 00";
const G_ACK: &str = "09 82 02 02 01 2C 01 01 9C 00";
const G_FAULT: &str = "05 83 09 01 64 03 A7 DE 00";
const G_ANGLE: &str = "05 84 05 E8 03 01 05 D2 04 1C E1 00";
const G_INFO: &str = "02 81 0B 01 01 E8 03 28 31 2E 30 F0 AE 00";

// ---------------------------------------------------------------------------
// Building and running the simulated board

use crate::common::avr;
use avr::{build, firmware_dir};

#[derive(Debug, Clone)]
struct Edge {
    cycle: u64,
    pin: String,
    level: u8,
}

#[derive(Debug, Clone)]
struct UartByte {
    cycle: u64,
    rx: bool,
    byte: u8,
}

struct Sim {
    child: Child,
    port: Box<dyn serialport::SerialPort>,
    _dir: tempfile::TempDir,
    edges_path: PathBuf,
    uart_path: PathBuf,
    buf: Vec<u8>,
    /// Every non-ANGLE frame received so far.
    frames: Vec<Frame>,
    angles: Vec<Frame>,
    bad: usize,
}

impl Sim {
    fn start(extra: &[&str]) -> Sim {
        Sim::start_elf(&build().join("fes_stim.elf"), extra)
    }

    /// Start the harness on a given firmware ELF.
    fn start_elf(elf: &Path, extra: &[&str]) -> Sim {
        let build = firmware_dir().join("build");
        let dir = tempfile::tempdir().unwrap();
        let edges_path = dir.path().join("edges.csv");
        let uart_path = dir.path().join("uart.csv");
        let child = Command::new(build.join("fes_sim"))
            .arg("--edges")
            .arg(&edges_path)
            .arg("--uart-log")
            .arg(&uart_path)
            .args(extra)
            .arg(elf)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start fes_sim");
        let mut sim = Sim::attach(child, dir, edges_path, uart_path);
        // let the firmware boot (and its first 10 ms tick pass)
        sim.pump(Duration::from_millis(60));
        sim
    }

    /// `fes-ilc emulate` (the real binary) with `args`, driven like the simulated
    /// firmware (it has no pin or UART logs: do not call [`finish`](Self::finish)).
    fn start_emulator(args: &[&str]) -> Sim {
        let dir = tempfile::tempdir().unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
            .arg("emulate")
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start fes-ilc emulate");
        let (e, u) = (dir.path().join("none"), dir.path().join("none"));
        let mut sim = Sim::attach(child, dir, e, u);
        sim.pump(Duration::from_millis(60));
        sim
    }

    /// Open the pty whose path `child` prints as its first stdout line.
    fn attach(
        mut child: Child,
        dir: tempfile::TempDir,
        edges_path: PathBuf,
        uart_path: PathBuf,
    ) -> Sim {
        let mut stdout = child.stdout.take().unwrap();
        let mut line = Vec::new();
        let mut b = [0u8; 1];
        while stdout.read(&mut b).unwrap_or(0) == 1 && b[0] != b'\n' {
            line.push(b[0]);
        }
        let path = String::from_utf8(line).unwrap();
        assert!(path.starts_with("/dev/"), "the child printed {path:?}");
        let port = serialport::new(&path, 115_200)
            .timeout(Duration::from_millis(2))
            .open()
            .expect("open the pty");
        Sim {
            child,
            port,
            _dir: dir,
            edges_path,
            uart_path,
            buf: Vec::new(),
            frames: Vec::new(),
            angles: Vec::new(),
            bad: 0,
        }
    }

    fn send(&mut self, wire: &[u8]) {
        self.port.write_all(wire).unwrap();
        self.port.flush().unwrap();
    }

    fn send_frame(&mut self, ty: u8, seq: u8, body: &[u8]) {
        let w = encode(ty, seq, body);
        self.send(&w);
    }

    /// Read whatever arrives for `d`; returns the non-ANGLE frames received.
    fn pump(&mut self, d: Duration) -> Vec<Frame> {
        let end = Instant::now() + d;
        let start_len = self.frames.len();
        let mut tmp = [0u8; 512];
        loop {
            match self.port.read(&mut tmp) {
                Ok(n) => self.buf.extend_from_slice(&tmp[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => panic!("pty read: {e}"),
            }
            while let Some(pos) = self.buf.iter().position(|&b| b == 0) {
                let enc: Vec<u8> = self.buf.drain(..=pos).collect();
                let enc = &enc[..enc.len() - 1];
                if enc.is_empty() {
                    continue;
                }
                match decode(enc) {
                    Some(f) if f.ty == ANGLE => self.angles.push(f),
                    Some(f) => self.frames.push(f),
                    None => self.bad += 1,
                }
            }
            if Instant::now() >= end {
                break;
            }
        }
        self.frames[start_len..].to_vec()
    }

    /// Wait until a frame matching `pred` arrives (searching only frames
    /// received after this call started).
    fn wait_for(&mut self, what: &str, timeout: Duration, pred: impl Fn(&Frame) -> bool) -> Frame {
        let start = self.frames.len();
        self.wait_for_since(start, what, timeout, pred)
    }

    /// Wait until a frame matching `pred` is among the frames from index `start`.
    fn wait_for_since(
        &mut self,
        start: usize,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&Frame) -> bool,
    ) -> Frame {
        let end = Instant::now() + timeout;
        loop {
            if let Some(f) = self.frames[start..].iter().find(|f| pred(f)) {
                return f.clone();
            }
            assert!(
                Instant::now() < end,
                "timed out waiting for {what}; got {:?}",
                &self.frames[start..]
            );
            self.pump(Duration::from_millis(3));
        }
    }

    /// Send a request and wait for the ACK echoing `seq`.
    fn request_ack(&mut self, ty: u8, seq: u8, body: &[u8]) -> Frame {
        let start = self.frames.len();
        self.send_frame(ty, seq, body);
        let end = Instant::now() + Duration::from_secs(2);
        loop {
            if let Some(f) = self.frames[start..]
                .iter()
                .find(|f| f.ty == ACK && f.seq == seq)
            {
                return f.clone();
            }
            assert!(Instant::now() < end, "no ACK for seq {seq}");
            self.pump(Duration::from_millis(2));
        }
    }

    /// Send SET(pw) every 10 ms for `d` (as the host does while armed).
    fn stream_set(&mut self, pw: u16, d: Duration, seq: &mut u8) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            let next = Instant::now() + Duration::from_millis(10);
            self.send_frame(SET, *seq, &pw.to_le_bytes());
            *seq = seq.wrapping_add(1);
            let left = next.saturating_duration_since(Instant::now());
            self.pump(left);
        }
    }

    fn faults(&self) -> Vec<Frame> {
        self.frames
            .iter()
            .filter(|f| f.ty == FAULT)
            .cloned()
            .collect()
    }

    fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child process id.
        let r = unsafe { libc::kill(self.child.id() as i32, sig) };
        assert_eq!(r, 0, "kill failed");
    }

    /// Stop the harness and return the recorded pin edges and UART bytes.
    fn finish(mut self) -> (Vec<Edge>, Vec<UartByte>) {
        self.signal(libc::SIGTERM);
        let status = self.child.wait().unwrap();
        assert!(status.success(), "fes_sim exited with {status}");
        let edges = std::fs::read_to_string(&self.edges_path)
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| {
                let v: Vec<&str> = l.split(',').collect();
                Edge {
                    cycle: v[0].parse().unwrap(),
                    pin: v[2].to_string(),
                    level: v[3].parse().unwrap(),
                }
            })
            .collect();
        let uart = std::fs::read_to_string(&self.uart_path)
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| {
                let v: Vec<&str> = l.split(',').collect();
                UartByte {
                    cycle: v[0].parse().unwrap(),
                    rx: v[2] == "rx",
                    byte: v[3].parse().unwrap(),
                }
            })
            .collect();
        (edges, uart)
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One biphasic pulse: (rise, fall) cycles of the positive and negative phase.
#[derive(Debug, Clone, Copy)]
struct Pulse {
    pos: (u64, u64),
    neg: (u64, u64),
}

fn phases(edges: &[Edge], pin: &str) -> Vec<(u64, u64)> {
    let mut out = Vec::new();
    let mut rise = None;
    for e in edges.iter().filter(|e| e.pin == pin) {
        match (e.level, rise) {
            (1, None) => rise = Some(e.cycle),
            (0, Some(r)) => {
                out.push((r, e.cycle));
                rise = None;
            }
            _ => panic!("{pin}: unexpected edge {e:?}"),
        }
    }
    assert!(rise.is_none(), "{pin} left high at the end of the run");
    out
}

fn pulses(edges: &[Edge]) -> Vec<Pulse> {
    let pos = phases(edges, "PB1");
    let neg = phases(edges, "PB2");
    assert_eq!(
        pos.len(),
        neg.len(),
        "every positive phase needs a negative one"
    );
    pos.into_iter()
        .zip(neg)
        .map(|(p, n)| {
            assert!(
                n.0 > p.1,
                "negative phase overlaps the positive one: {p:?} {n:?}"
            );
            Pulse { pos: p, neg: n }
        })
        .collect()
}

fn us(cycles: u64) -> f64 {
    cycles as f64 / CYCLES_PER_US
}

/// Cycle of the last byte of the last occurrence of `seq` in the rx (host ->
/// firmware) stream.
fn rx_time_of(uart: &[UartByte], seq: &[u8]) -> u64 {
    let rx: Vec<&UartByte> = uart.iter().filter(|b| b.rx).collect();
    (0..=rx.len().saturating_sub(seq.len()))
        .rev()
        .find(|&i| {
            rx[i..i + seq.len()]
                .iter()
                .map(|b| b.byte)
                .eq(seq.iter().copied())
        })
        .map(|i| rx[i + seq.len() - 1].cycle)
        .expect("frame not found in the UART log")
}

/// Cycle of the first byte of the first occurrence of `seq` in the tx stream.
fn tx_time_of(uart: &[UartByte], seq: &[u8]) -> u64 {
    let tx: Vec<&UartByte> = uart.iter().filter(|b| !b.rx).collect();
    (0..=tx.len().saturating_sub(seq.len()))
        .find(|&i| {
            tx[i..i + seq.len()]
                .iter()
                .map(|b| b.byte)
                .eq(seq.iter().copied())
        })
        .map(|i| tx[i].cycle)
        .expect("frame not found in the UART log")
}

// ---------------------------------------------------------------------------
// Tests

#[test]
fn local_codec_reproduces_the_spec_golden_frames() {
    assert_eq!(encode(HELLO, 0, &[1]), hex(G_HELLO));
    assert_eq!(encode(ARM, 1, &arm_body(400, 100)), hex(G_ARM));
    assert_eq!(encode(SET, 2, &300u16.to_le_bytes()), hex(G_SET));
    assert_eq!(encode(STOP, 3, &[]), hex(G_STOP));
    assert_eq!(encode(PING, 4, &[]), hex(G_PING));
    assert_eq!(encode(ACK, 2, &ack_body(2, 1, 300)), hex(G_ACK));
    assert_eq!(encode(FAULT, 9, &[1, 100, 0]), hex(G_FAULT));
    let mut angle = 1000u32.to_le_bytes().to_vec();
    angle.extend_from_slice(&1234i16.to_le_bytes());
    assert_eq!(encode(ANGLE, 5, &angle), hex(G_ANGLE));
    let mut info = vec![1, 1];
    info.extend_from_slice(&1000u16.to_le_bytes());
    info.push(40);
    info.extend_from_slice(b"1.0");
    assert_eq!(encode(INFO, 0, &info), hex(G_INFO));
    assert_eq!(crc16(b"123456789"), 0x29B1);
    let g = hex(G_ACK);
    let f = decode(&g[..g.len() - 1]).unwrap();
    assert_eq!((f.ty, f.seq, f.body), (ACK, 2, ack_body(2, 1, 300)));
}

/// docs/PROTOCOL.md golden frames sent to the firmware give the golden replies, byte for
/// byte; corrupt frames are dropped (and reported as FAULT 2 when many); ANGLE
/// frames come at 100 Hz with the calibrated goniometer angle.
#[test]
#[ignore = "needs avr-gcc and simavr"]
fn firmware_answers_golden_frames_with_golden_replies() {
    let mut sim = Sim::start(&["--adc-mv", "2000"]);

    // HELLO seq 0 -> INFO golden bytes
    sim.send(&hex(G_HELLO));
    let info = sim.wait_for("INFO", Duration::from_millis(500), |f| f.ty == INFO);
    assert_eq!(info.wire, hex(G_INFO), "INFO reply to the golden HELLO");

    // ARM seq 1 (max 400 us, watchdog 100 ms), SET seq 2 (300 us), PING seq 4, a
    // corrupt SET and STOP seq 3, written back to back (one write, so that a
    // stalled test thread cannot trip the 100 ms watchdog between them).
    let mut bad = hex(G_SET);
    bad[3] ^= 0x01; // 300 -> 301 us (2C -> 2D), CRC no longer matches
    let mut burst = hex(G_ARM);
    burst.extend(hex(G_SET));
    burst.extend(hex(G_PING));
    burst.extend(&bad);
    burst.extend(hex(G_STOP));
    let since = sim.frames.len();
    sim.send(&burst);
    let end = Instant::now() + Duration::from_secs(2);
    while sim.frames[since..].iter().filter(|f| f.ty == ACK).count() < 4 && Instant::now() < end {
        sim.pump(Duration::from_millis(5));
    }
    sim.pump(Duration::from_millis(30));
    let acks: Vec<Vec<u8>> = sim.frames[since..]
        .iter()
        .filter(|f| f.ty == ACK)
        .map(|f| f.wire.clone())
        .collect();
    assert_eq!(
        acks,
        vec![
            encode(ACK, 1, &ack_body(1, 1, 0)),   // ARM: armed, 0 us
            hex(G_ACK),                           // SET 300: the golden ACK
            encode(ACK, 4, &ack_body(4, 1, 300)), // PING: still armed at 300 us
            encode(ACK, 3, &ack_body(3, 0, 0)),   // STOP: idle, 0 us (corrupt SET dropped)
        ]
    );
    assert!(
        sim.frames[since..].iter().all(|f| f.ty != FAULT),
        "unexpected FAULT: {:?}",
        &sim.frames[since..]
    );

    // many corrupt frames -> FAULT 2 with the count
    for _ in 0..6 {
        sim.send(&bad);
        sim.send(&[0x03, 0xFF, 0x00]); // too short
    }
    let f2 = sim.wait_for("FAULT 2", Duration::from_millis(500), |f| {
        f.ty == FAULT && f.body[0] == 2
    });
    assert!(f2.u16_at(1) >= 5, "FAULT 2 detail {}", f2.u16_at(1));

    // ANGLE: 2000 mV on ADC0 with a 5 V reference
    sim.pump(Duration::from_millis(100));
    let angles = sim.angles.clone();
    assert!(angles.len() >= 10, "only {} ANGLE frames", angles.len());
    let t: Vec<u32> = angles
        .iter()
        .map(|f| u32::from_le_bytes(f.body[0..4].try_into().unwrap()))
        .collect();
    for w in t.windows(2).skip(1) {
        assert_eq!(w[1] - w[0], 10, "ANGLE not at 100 Hz: {t:?}");
    }
    let cdeg = i16::from_le_bytes([angles[3].body[4], angles[3].body[5]]);
    let adc = 2000.0 * 1024.0 / 5000.0;
    let expect = (adc - 205.0) * 30000.0 / 1023.0;
    assert!(
        (f64::from(cdeg) - expect).abs() < 60.0,
        "angle {cdeg} cdeg, expected about {expect:.0}"
    );
    assert_eq!(sim.bad, 0, "the firmware sent corrupt frames");
    sim.finish();
}

#[test]
#[ignore = "needs avr-gcc and simavr"]
fn set_300us_gives_charge_balanced_biphasic_pulses_at_40hz() {
    let mut sim = Sim::start(&[]);
    let ack = sim.request_ack(ARM, 1, &arm_body(400, WD_RELAXED));
    assert_eq!(ack.body, ack_body(1, 1, 0));
    let mut seq = 2;
    sim.stream_set(300, Duration::from_millis(1100), &mut seq);
    assert!(sim.faults().is_empty(), "faults: {:?}", sim.faults());
    let ack = sim.request_ack(STOP, seq, &[]);
    assert_eq!(ack.body, ack_body(seq, 0, 0));
    sim.pump(Duration::from_millis(80));
    let (edges, _) = sim.finish();

    let p = pulses(&edges);
    // (fewer than 44 when the harness was descheduled: it pauses the simulation
    // rather than racing; the period check below proves no pulse went missing)
    assert!(p.len() >= 20, "only {} pulses in 1.1 s", p.len());
    // the first pulse after ARM may still have been latched at 0: skip none, all are 300
    let mut max_dev: f64 = 0.0;
    for q in &p {
        let wp = us(q.pos.1 - q.pos.0);
        let wn = us(q.neg.1 - q.neg.0);
        let gap = us(q.neg.0 - q.pos.1);
        assert!((wp - 300.0).abs() <= 2.0, "positive phase {wp} us");
        assert!((wn - 300.0).abs() <= 2.0, "negative phase {wn} us");
        assert!((gap - 100.0).abs() <= 2.0, "interphase gap {gap} us");
        // zero net charge: equal phase durations (same current magnitude)
        assert!((wp - wn).abs() <= 0.5, "unbalanced pulse {wp} vs {wn} us");
        max_dev = max_dev.max((wp - 300.0).abs()).max((wn - 300.0).abs());
    }
    let periods: Vec<f64> = p.windows(2).map(|w| us(w[1].pos.0 - w[0].pos.0)).collect();
    for &per in &periods {
        assert!(
            (per - 25_000.0).abs() <= 125.0,
            "pulse period {per} us (40 Hz +-0.5 %)"
        );
    }
    let mean_period = periods.iter().sum::<f64>() / periods.len() as f64;
    let net: f64 = p
        .iter()
        .map(|q| us(q.pos.1 - q.pos.0) - us(q.neg.1 - q.neg.0))
        .sum();
    // PD7 (output-stage enable) is high around all pulses and low at the end
    let en: Vec<&Edge> = edges.iter().filter(|e| e.pin == "PD7").collect();
    assert_eq!(
        en.last().map(|e| e.level),
        Some(0),
        "EN still high after STOP"
    );
    println!(
        "pulses: {} pulses, phase width 300 us max deviation {max_dev:.3} us, \
         mean period {mean_period:.3} us ({:.4} Hz), net charge {net:.3} us*I",
        p.len(),
        1e6 / mean_period
    );
}

#[test]
#[ignore = "needs avr-gcc and simavr"]
fn set_above_armed_max_is_clamped_with_fault_4() {
    let mut sim = Sim::start(&[]);
    sim.request_ack(ARM, 1, &arm_body(400, WD_RELAXED));
    let since = sim.frames.len();
    let ack = sim.request_ack(SET, 2, &600u16.to_le_bytes());
    assert_eq!(
        ack.body,
        ack_body(2, 1, 400),
        "applied pulse width is the armed max"
    );
    let f4 = sim.wait_for_since(since, "FAULT 4", Duration::from_secs(1), |f| f.ty == FAULT);
    assert_eq!(f4.body[0], 4);
    assert_eq!(f4.u16_at(1), 600, "FAULT 4 detail = requested pulse width");
    let mut seq = 3;
    sim.stream_set(600, Duration::from_millis(250), &mut seq);
    // above the hard limit (ARM max is clamped to 1000 us too)
    let ack = sim.request_ack(ARM, seq, &arm_body(5000, WD_RELAXED));
    assert_eq!(ack.body, ack_body(seq, 1, 0));
    seq += 1;
    let ack = sim.request_ack(SET, seq, &2000u16.to_le_bytes());
    assert_eq!(ack.body, ack_body(seq, 1, 1000));
    seq += 1;
    let ack = sim.request_ack(STOP, seq, &[]);
    assert_eq!(ack.body[1], 0);
    sim.pump(Duration::from_millis(60));
    let (edges, _) = sim.finish();
    let p = pulses(&edges);
    assert!(p.len() >= 4, "only {} pulses", p.len());
    for q in &p {
        let wp = us(q.pos.1 - q.pos.0);
        let wn = us(q.neg.1 - q.neg.0);
        assert!(
            wp <= 1002.0 && wn <= 1002.0,
            "pulse above 1000 us: {wp} {wn}"
        );
        let ok400 = (wp - 400.0).abs() <= 2.0 && (wn - 400.0).abs() <= 2.0;
        let ok1000 = (wp - 1000.0).abs() <= 2.0 && (wn - 1000.0).abs() <= 2.0;
        assert!(ok400 || ok1000, "pulse not clamped: {wp} / {wn} us");
    }
    assert!(
        p.iter()
            .filter(|q| (us(q.pos.1 - q.pos.0) - 400.0).abs() <= 2.0)
            .count()
            >= 4
    );
}

/// Host silent while armed: output stops within watchdog_ms + one pulse period,
/// FAULT 1 (detail = watchdog_ms), state 2 until the next ARM.
#[test]
#[ignore = "needs avr-gcc and simavr"]
fn silent_host_trips_the_watchdog_with_fault_1() {
    let mut sim = Sim::start(&[]);
    sim.request_ack(ARM, 1, &arm_body(400, 100));
    let since = sim.frames.len();
    let mut seq = 2;
    sim.stream_set(300, Duration::from_millis(300), &mut seq);
    // silence (a FAULT during the stream would mean this thread stalled > 100 ms;
    // the timing below is measured in simulated time either way)
    let f1 = sim.wait_for_since(since, "FAULT 1", Duration::from_secs(2), |f| f.ty == FAULT);
    assert_eq!(
        (f1.body[0], f1.u16_at(1)),
        (1, 100),
        "FAULT 1, detail 100 ms"
    );
    // same bytes as the golden FAULT apart from the device's own seq counter
    assert_eq!(encode(FAULT, 9, &f1.body), hex(G_FAULT));
    sim.pump(Duration::from_millis(100));
    let ack = sim.request_ack(PING, seq, &[]);
    assert_eq!(ack.body, ack_body(seq, 2, 0), "state 2 after the watchdog");
    seq += 1;
    let ack = sim.request_ack(SET, seq, &300u16.to_le_bytes());
    assert_eq!(
        ack.body,
        ack_body(seq, 2, 0),
        "SET ignored until the next ARM"
    );
    seq += 1;
    let fault_wire = f1.wire.clone();
    let ack = sim.request_ack(ARM, seq, &arm_body(400, 100));
    assert_eq!(
        ack.body,
        ack_body(seq, 1, 0),
        "ARM clears the watchdog fault"
    );
    seq += 1;
    sim.request_ack(STOP, seq, &[]);
    sim.pump(Duration::from_millis(30));
    let (edges, uart) = sim.finish();

    // last host byte before the silence: the last SET of the stream
    let fault_t = tx_time_of(&uart, &fault_wire);
    let last_host = uart
        .iter()
        .filter(|b| b.rx && b.cycle < fault_t)
        .map(|b| b.cycle)
        .max()
        .unwrap();
    let p = pulses(&edges);
    let last_pulse = p
        .iter()
        .rfind(|q| q.pos.0 < fault_t)
        .expect("pulses before the watchdog");
    assert!(
        p.iter()
            .all(|q| q.pos.0 < fault_t || q.pos.0 > fault_t + 50_000 * 16),
        "pulse after FAULT 1 before re-ARM"
    );
    let fault_latency_ms = us(fault_t - last_host) / 1000.0;
    let stop_latency_ms = us(last_pulse.neg.1.saturating_sub(last_host)) / 1000.0;
    println!(
        "watchdog: FAULT 1 {fault_latency_ms:.3} ms after the last host byte; \
         last pulse ends {stop_latency_ms:.3} ms after it (limit 100 + 25 ms)"
    );
    assert!(
        (100.0..=105.0).contains(&fault_latency_ms),
        "FAULT 1 after {fault_latency_ms} ms"
    );
    assert!(
        stop_latency_ms <= 125.0,
        "pulses went on for {stop_latency_ms} ms"
    );
}

/// STOP is obeyed at once: no pulse starts after it, output-stage enable drops.
#[test]
#[ignore = "needs avr-gcc and simavr"]
fn stop_command_ends_pulses_immediately() {
    let mut sim = Sim::start(&[]);
    sim.request_ack(ARM, 1, &arm_body(400, WD_RELAXED));
    let mut seq = 2;
    sim.stream_set(300, Duration::from_millis(300), &mut seq);
    let stop_seq = seq;
    let ack = sim.request_ack(STOP, stop_seq, &[]);
    assert_eq!(ack.body, ack_body(stop_seq, 0, 0));
    seq += 1;
    // an idle host keeps pinging; SET while idle does nothing
    for _ in 0..10 {
        let a = sim.request_ack(PING, seq, &[]);
        assert_eq!(a.body, ack_body(seq, 0, 0));
        seq += 1;
        let a = sim.request_ack(SET, seq, &300u16.to_le_bytes());
        assert_eq!(a.body, ack_body(seq, 0, 0), "SET while idle");
        seq += 1;
        sim.pump(Duration::from_millis(10));
    }
    assert!(sim.faults().is_empty(), "faults: {:?}", sim.faults());
    let (edges, uart) = sim.finish();
    let stop_t = rx_time_of(&uart, &encode(STOP, stop_seq, &[]));
    let p = pulses(&edges);
    assert!(p.len() >= 8, "only {} pulses before STOP", p.len());
    // the STOP frame's last byte is in the UART at stop_t; it is decoded one
    // character time (87 us) later. Allow 0.2 ms.
    let late: Vec<_> = p.iter().filter(|q| q.pos.0 > stop_t + 200 * 16).collect();
    assert!(late.is_empty(), "pulse started after STOP: {late:?}");
    let en_off = edges
        .iter()
        .find(|e| e.pin == "PD7" && e.level == 0 && e.cycle > stop_t)
        .expect("EN dropped");
    let last_end = p.last().unwrap().neg.1;
    println!(
        "STOP: output enable low {:.1} us after the STOP frame; last pulse ended {:.1} ms before",
        us(en_off.cycle - stop_t),
        (stop_t as f64 - last_end as f64) / 16_000.0
    );
}

/// The hardware stop button (PD2, active low) stops at once and latches FAULT 3
/// until the next ARM.
#[test]
#[ignore = "needs avr-gcc and simavr"]
fn stop_button_stops_output_and_latches_fault_3() {
    let mut sim = Sim::start(&["--button-hold-ms", "40"]);
    sim.request_ack(ARM, 1, &arm_body(400, WD_RELAXED));
    let mut seq = 2;
    sim.stream_set(300, Duration::from_millis(250), &mut seq);
    sim.signal(libc::SIGUSR1); // press the button
    let start = sim.frames.len();
    sim.stream_set(300, Duration::from_millis(150), &mut seq);
    let f3: Vec<Frame> = sim.frames[start..]
        .iter()
        .filter(|f| f.ty == FAULT)
        .cloned()
        .collect();
    assert_eq!(f3.len(), 1, "exactly one FAULT 3: {f3:?}");
    assert_eq!(f3[0].body, vec![3, 0, 0]);
    let last_ack = sim.frames.iter().rev().find(|f| f.ty == ACK).unwrap();
    assert_eq!(
        &last_ack.body[1..],
        &[2, 0, 0],
        "state 2, 0 us after the button"
    );
    // released after 40 ms: ARM again resumes
    let ack = sim.request_ack(ARM, seq, &arm_body(400, WD_RELAXED));
    assert_eq!(ack.body, ack_body(seq, 1, 0));
    seq += 1;
    sim.stream_set(300, Duration::from_millis(150), &mut seq);
    sim.request_ack(STOP, seq, &[]);
    sim.pump(Duration::from_millis(30));
    let (edges, _) = sim.finish();
    let press = edges
        .iter()
        .find(|e| e.pin == "BTN" && e.level == 1)
        .expect("button pressed")
        .cycle;
    let p = pulses(&edges);
    // A pulse whose start is already due (within the firmware's 10 us cancel
    // margin plus interrupt latency) runs to its balanced end; anything later
    // must not start.
    let margin = 20 * 16;
    let before = p.iter().filter(|q| q.pos.0 < press).count();
    let after_press: Vec<&Pulse> = p.iter().filter(|q| q.pos.0 > press + margin).collect();
    assert!(before >= 6, "only {before} pulses before the button");
    assert!(!after_press.is_empty(), "no pulses after re-ARM");
    // no pulse in the 100 ms after the press (the host kept sending SET 300)
    assert!(
        after_press.iter().all(|q| q.pos.0 > press + 100_000 * 16),
        "pulse started {:?} ms after the stop button",
        after_press
            .iter()
            .map(|q| us(q.pos.0 - press) / 1000.0)
            .collect::<Vec<_>>()
    );
}

/// Power-up: no output until ARM (SET while idle is acknowledged with 0 us), and
/// ARM is refused while the stop button is held.
#[test]
#[ignore = "needs avr-gcc and simavr"]
fn no_output_before_arm_and_arm_refused_while_button_held() {
    let mut sim = Sim::start(&["--button-at-ms", "700", "--button-hold-ms", "400"]);
    let mut seq = 0;
    for _ in 0..10 {
        let a = sim.request_ack(SET, seq, &300u16.to_le_bytes());
        assert_eq!(a.body, ack_body(seq, 0, 0), "SET before ARM");
        seq += 1;
        sim.pump(Duration::from_millis(10));
    }
    // wait until the button is held (simulated 700..1100 ms)
    sim.wait_for("FAULT 3", Duration::from_secs(2), |f| {
        f.ty == FAULT && f.body[0] == 3
    });
    let since = sim.frames.len();
    let a = sim.request_ack(ARM, seq, &arm_body(400, WD_RELAXED));
    assert_eq!(
        a.body,
        ack_body(seq, 2, 0),
        "ARM must be refused while held"
    );
    sim.wait_for_since(since, "FAULT 3 again", Duration::from_secs(1), |f| {
        f.ty == FAULT && f.body[0] == 3
    });
    seq += 1;
    let a = sim.request_ack(SET, seq, &300u16.to_le_bytes());
    assert_eq!(a.body, ack_body(seq, 2, 0));
    let (edges, _) = sim.finish();
    let outputs: Vec<&Edge> = edges.iter().filter(|e| e.pin != "BTN").collect();
    assert!(
        outputs.is_empty(),
        "output activity without ARM: {outputs:?}"
    );
}

/// Build the firmware with the TEST_SLOW_ISR hook (the UART receive handler
/// hogs the CPU for `hog_us` per byte), run it with short pulses while the UART
/// is kept busy, and return the pulses.
fn pulses_with_slow_isr(hog_us: u32) -> Vec<Pulse> {
    build();
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new("make")
        .arg("-C")
        .arg(firmware_dir())
        .arg(format!("BUILD={}", dir.path().display()))
        .arg(format!("CFLAGS_EXTRA=-DTEST_SLOW_ISR={hog_us}"))
        .arg(dir.path().join("fes_stim.elf"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut sim = Sim::start_elf(&dir.path().join("fes_stim.elf"), &[]);
    sim.request_ack(ARM, 1, &arm_body(400, WD_RELAXED));
    let mut seq = 2;
    // keep the UART busy with empty frames (lone delimiters, ignored by the
    // firmware) so that pulse edges keep colliding with the slow handler
    let filler = [0u8; 40];
    for pw in [20u16, 25, 30, 40, 50, 20, 25, 30] {
        for _ in 0..8 {
            let next = Instant::now() + Duration::from_millis(10);
            sim.send_frame(SET, seq, &pw.to_le_bytes());
            sim.send(&filler);
            seq = seq.wrapping_add(1);
            sim.pump(next.saturating_duration_since(Instant::now()));
        }
    }
    sim.request_ack(STOP, seq, &[]);
    sim.pump(Duration::from_millis(30));
    let (edges, _) = sim.finish();
    let p = pulses(&edges);
    assert!(p.len() >= 8, "only {} pulses", p.len());
    p
}

const SHORT_WIDTHS: [f64; 5] = [20.0, 25.0, 30.0, 40.0, 50.0];

/// Interrupt latency inside the design envelope (below the 20 us minimum pulse
/// width): every phase is still exact and balanced, even the 20 us ones.
#[test]
#[ignore = "needs avr-gcc and simavr"]
fn interrupt_latency_below_min_width_keeps_pulses_exact() {
    let p = pulses_with_slow_isr(12);
    for q in &p {
        let wp = us(q.pos.1 - q.pos.0);
        let wn = us(q.neg.1 - q.neg.0);
        assert!(
            SHORT_WIDTHS.iter().any(|w| (wp - w).abs() <= 0.5),
            "positive phase {wp} us"
        );
        assert!((wp - wn).abs() <= 0.5, "unbalanced pulse: {wp} / {wn} us");
    }
}

/// Defence in depth, far outside the design envelope: a handler that hogs the
/// CPU for 60 us (longer than the phase) must never stretch a phase to a 32 ms
/// timer wrap; the late-edge guard ends it as soon as the timer handler runs, so
/// every phase lasts at most its width or the interrupt latency.
#[test]
#[ignore = "needs avr-gcc and simavr"]
fn late_interrupts_never_stretch_a_phase() {
    let p = pulses_with_slow_isr(60);
    let mut forced = 0;
    for q in &p {
        let wp = us(q.pos.1 - q.pos.0);
        let wn = us(q.neg.1 - q.neg.0);
        assert!(wp <= 75.0 && wn <= 75.0, "stretched phase: {wp} / {wn} us");
        if !SHORT_WIDTHS
            .iter()
            .any(|w| (wp - w).abs() <= 0.5 && (wn - w).abs() <= 0.5)
        {
            forced += 1;
        }
    }
    println!(
        "slow ISR: {} pulses, {forced} ended by the late-edge guard",
        p.len()
    );
}

// ---------------------------------------------------------------------------
// Firmware versus `fes-ilc emulate`

/// One step of the conversation: what the host writes (in one write) and how long it
/// then listens.
struct Step {
    what: &'static str,
    send: Vec<u8>,
    listen_ms: u64,
    /// The normalised replies docs/PROTOCOL.md asks for.
    expect: Vec<Reply>,
}

/// A reply with what legitimately differs between two boards taken out: the firmware
/// version string of INFO, and the header seq of FAULT (the board's own counter,
/// shared with the ANGLE frames, whose number depends on timing). Everything else —
/// the INFO fields, the seq, seq_acked, state and applied pulse width of every ACK,
/// the code and detail of every FAULT, the order of the frames and their count — is
/// compared.
#[derive(Debug, Clone, PartialEq)]
enum Reply {
    Info {
        seq: u8,
        proto: u8,
        n_channels: u8,
        hard_max_us: u16,
        pulse_hz: u8,
    },
    Ack {
        seq: u8,
        seq_acked: u8,
        state: u8,
        applied_us: Vec<u16>,
    },
    Fault {
        code: u8,
        detail: u16,
    },
    Other(Frame),
}

fn normalise(f: &Frame) -> Reply {
    match f.ty {
        INFO if f.body.len() >= 5 => Reply::Info {
            seq: f.seq,
            proto: f.body[0],
            n_channels: f.body[1],
            hard_max_us: f.u16_at(2),
            pulse_hz: f.body[4],
        },
        ACK if f.body.len() >= 2 && f.body.len().is_multiple_of(2) => Reply::Ack {
            seq: f.seq,
            seq_acked: f.body[0],
            state: f.body[1],
            applied_us: f.body[2..]
                .chunks(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect(),
        },
        FAULT if f.body.len() == 3 => Reply::Fault {
            code: f.body[0],
            detail: f.u16_at(1),
        },
        _ => Reply::Other(f.clone()),
    }
}

fn ack(seq: u8, state: u8, pw: u16) -> Reply {
    Reply::Ack {
        seq,
        seq_acked: seq,
        state,
        applied_us: vec![pw],
    }
}

fn info(seq: u8) -> Reply {
    Reply::Info {
        seq,
        proto: 1,
        n_channels: 1,
        hard_max_us: 1000,
        pulse_hz: 40,
    }
}

fn fault(code: u8, detail: u16) -> Reply {
    Reply::Fault { code, detail }
}

/// A frame with a correct CRC around any bytes (for wrong-length / unknown frames).
fn raw_frame(ty: u8, seq: u8, body: &[u8]) -> Vec<u8> {
    encode(ty, seq, body)
}

/// The conversation sent to both boards: every golden request, the states and their
/// transitions, clamping, the watchdog, and each kind of corrupt frame.
///
/// Kept inside what both boards define the same way: watchdog_ms in 20…5000 (the
/// emulator runs with `--watchdog-ms 5000`, the firmware's limit; they differ for
/// ARM watchdog 0 — firmware 100 ms, emulator its limit — and below 20 ms, where the
/// firmware raises it to 20) and no SET of 1…19 µs (the firmware applies those as
/// 0 µs and says so in the ACK: it cannot time such short phases; the emulator applies
/// them). The stop button (FAULT 3) exists only on the firmware.
fn comparison_script() -> Vec<Step> {
    let s = |what, send, listen_ms, expect| Step {
        what,
        send,
        listen_ms,
        expect,
    };
    let mut bad_crc = hex(G_SET);
    bad_crc[3] ^= 0x01; // 300 -> 301 us: CRC mismatch
    // golden ARM/SET/PING, a corrupt SET and the golden STOP in one write: the golden
    // ARM's 100 ms watchdog must not trip on a stalled test thread between them
    let mut golden_burst = hex(G_ARM);
    golden_burst.extend(hex(G_SET));
    golden_burst.extend(hex(G_PING));
    golden_burst.extend(&bad_crc);
    golden_burst.extend(hex(G_STOP));
    // five corrupt frames of five kinds, more than 1 s after the earlier ones
    let mut corrupt_burst = bad_crc.clone(); // CRC mismatch
    corrupt_burst.extend([0x03, 0xFF, 0x00]); // decodes to 2 bytes: too short
    corrupt_burst.extend([0x05, 0x03, 0x00]); // COBS code runs past the delimiter
    corrupt_burst.extend(raw_frame(STOP, 60, &[1])); // STOP with a body
    corrupt_burst.extend(std::iter::repeat_n(0x11u8, 80).chain([0])); // oversize
    vec![
        s("golden HELLO", hex(G_HELLO), 60, vec![info(0)]),
        s("HELLO seq 7", encode(HELLO, 7, &[1]), 60, vec![info(7)]),
        s("PING idle", encode(PING, 10, &[]), 60, vec![ack(10, 0, 0)]),
        s(
            "SET idle",
            encode(SET, 11, &300u16.to_le_bytes()),
            60,
            vec![ack(11, 0, 0)],
        ),
        s("STOP idle", encode(STOP, 12, &[]), 60, vec![ack(12, 0, 0)]),
        s(
            "golden ARM, SET, PING, corrupt SET, STOP",
            golden_burst,
            80,
            vec![ack(1, 1, 0), ack(2, 1, 300), ack(4, 1, 300), ack(3, 0, 0)],
        ),
        s(
            "ARM 400 us / 1000 ms",
            encode(ARM, 20, &arm_body(400, WD_RELAXED)),
            60,
            vec![ack(20, 1, 0)],
        ),
        s(
            "SET 250",
            encode(SET, 21, &250u16.to_le_bytes()),
            60,
            vec![ack(21, 1, 250)],
        ),
        s(
            "SET 600 above the armed max",
            encode(SET, 22, &600u16.to_le_bytes()),
            60,
            vec![ack(22, 1, 400), fault(4, 600)],
        ),
        s(
            "PING armed",
            encode(PING, 23, &[]),
            60,
            vec![ack(23, 1, 400)],
        ),
        s(
            "SET 0",
            encode(SET, 24, &0u16.to_le_bytes()),
            60,
            vec![ack(24, 1, 0)],
        ),
        s(
            "SET for two channels (wrong length)",
            raw_frame(SET, 25, &[0x2C, 0x01, 0x2C, 0x01]),
            60,
            vec![],
        ),
        s("unknown type 0x06", raw_frame(0x06, 26, &[]), 60, vec![]),
        s(
            "a device frame (ACK) sent to the device",
            hex(G_ACK),
            60,
            vec![],
        ),
        s(
            "SET 20 (the firmware's shortest pulse)",
            encode(SET, 27, &20u16.to_le_bytes()),
            60,
            vec![ack(27, 1, 20)],
        ),
        s(
            "ARM 5000 us (clamped to the hard max) / 1000 ms",
            encode(ARM, 28, &arm_body(5000, WD_RELAXED)),
            60,
            vec![ack(28, 1, 0)],
        ),
        s(
            "SET 2000",
            encode(SET, 29, &2000u16.to_le_bytes()),
            60,
            vec![ack(29, 1, 1000), fault(4, 2000)],
        ),
        s("STOP armed", encode(STOP, 30, &[]), 60, vec![ack(30, 0, 0)]),
        s(
            "ARM 400 us / 100 ms, then silence",
            encode(ARM, 31, &arm_body(400, 100)),
            300,
            vec![ack(31, 1, 0), fault(1, 100)],
        ),
        s(
            "PING faulted",
            encode(PING, 32, &[]),
            60,
            vec![ack(32, 2, 0)],
        ),
        s(
            "SET faulted",
            encode(SET, 33, &300u16.to_le_bytes()),
            60,
            vec![ack(33, 2, 0)],
        ),
        s(
            "STOP faulted (stays 2)",
            encode(STOP, 34, &[]),
            60,
            vec![ack(34, 2, 0)],
        ),
        s(
            "ARM clears the fault",
            encode(ARM, 35, &arm_body(400, WD_RELAXED)),
            60,
            vec![ack(35, 1, 0)],
        ),
        s("STOP", encode(STOP, 36, &[]), 1100, vec![ack(36, 0, 0)]),
        // 4 corrupt frames so far (one in the golden burst, three above) + these 5
        s("five corrupt frames", corrupt_burst, 150, vec![fault(2, 9)]),
        s(
            "PING after all",
            encode(PING, 37, &[]),
            60,
            vec![ack(37, 0, 0)],
        ),
    ]
}

/// Run the script on a board; the normalised non-ANGLE replies of every step.
fn run_script(board: &mut Sim, script: &[Step]) -> Vec<Vec<Reply>> {
    script
        .iter()
        .map(|st| {
            board.send(&st.send);
            board
                .pump(Duration::from_millis(st.listen_ms))
                .iter()
                .map(normalise)
                .collect()
        })
        .collect()
}

/// The same requests — the golden frames of docs/PROTOCOL.md and more — give the same
/// replies from the firmware in simavr as from `fes-ilc emulate`, and both are the
/// replies docs/PROTOCOL.md asks for (see [`Reply`] for what is compared).
#[test]
#[ignore = "needs avr-gcc and simavr"]
fn firmware_and_emulator_give_the_same_replies() {
    let mut fw = Sim::start(&[]);
    let script = comparison_script();
    let t0 = Instant::now();
    let fw_replies = run_script(&mut fw, &script);
    assert_eq!(fw.bad, 0, "the firmware sent corrupt frames");
    let fw_angles = fw.angles.len();
    fw.finish();
    let mut emu = Sim::start_emulator(&[
        "--subject",
        "stroke-1",
        "--seed",
        "3",
        "-q",
        "--watchdog-ms",
        "5000",
    ]);
    let emu_replies = run_script(&mut emu, &script);
    assert_eq!(emu.bad, 0, "the emulator sent corrupt frames");
    let secs = t0.elapsed().as_secs_f64();
    let mut report = String::new();
    for ((st, f), e) in script.iter().zip(&fw_replies).zip(&emu_replies) {
        let mark = match (f == e, *f == st.expect) {
            (true, true) => "ok",
            (true, false) => "BOTH DEVIATE FROM THE PROTOCOL",
            (false, true) => "EMULATOR DEVIATES",
            (false, false) => "FIRMWARE DEVIATES",
        };
        report.push_str(&format!(
            "{mark:>22}  {}\n{:>24}firmware {f:?}\n{:>24}emulator {e:?}\n",
            st.what, "", ""
        ));
    }
    let n_replies: usize = fw_replies.iter().map(Vec::len).sum();
    eprintln!(
        "firmware vs emulator: {} steps, {n_replies} replies compared ({fw_angles} firmware \
         ANGLE frames, {} emulator ANGLE frames ignored), {secs:.1} s",
        script.len(),
        emu.angles.len()
    );
    assert!(
        fw_replies == emu_replies && script.iter().zip(&fw_replies).all(|(s, f)| *f == s.expect),
        "firmware and emulator replies differ:\n{report}"
    );
}
