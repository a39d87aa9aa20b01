//! The clean-room FSP/1 board, from docs/PROTOCOL.md, and the FSP/1 host against it.

use super::*;
use fes_ilc::device::fsp::FspStimulator;
use fes_ilc::device::{AngleSensor, OutputState};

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
