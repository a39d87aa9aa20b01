//! The FSP/1 board emulator: a stimulator + goniometer with a simulated subject behind
//! it, behaving like the firmware per docs/PROTOCOL.md.
//!
//! [`EmulatorCore`] is the board's logic with no I/O: feed it host bytes, advance its
//! clock, collect the bytes it would send. [`serve`] runs a core on a pseudo-terminal
//! master in real time (used by `fes-ilc emulate` and by [`PtyEmulator`], which runs one
//! in a thread for tests and benchmarks).
//!
//! Board rules implemented (docs/PROTOCOL.md):
//! * output is zero unless armed;
//! * ARM sets the limit (clamped to the hard max) and the watchdog (0 or above the
//!   board's limit → the board's limit, `--watchdog-ms`, default 100 ms); state 1;
//! * SET above the armed max is clamped to it, ACKed with the clamped value, then
//!   answered with FAULT 4 (detail = requested µs); SET while not armed applies nothing;
//! * no valid SET/PING for watchdog_ms while armed → output zero, FAULT 1 (detail =
//!   watchdog ms), state 2 until the next ARM;
//! * STOP is always obeyed: output zero, disarmed (state 0; stays 2 if faulted);
//! * corrupt frames are dropped and counted; when ≥ 5 arrive within one second a
//!   FAULT 2 (detail = total count, saturating) is sent, at most once a second;
//! * ACK and INFO echo the request's seq in their header; FAULT and ANGLE carry the
//!   board's own wrapping counter;
//! * ANGLE frames at 100 Hz once a host has sent its first valid frame.

use std::time::Duration;

mod pty;

pub use pty::{
    EmulatedDevice, EmulatorPty, PtyEmulator, ServeExit, ThreadedRunner, serve, set_cloexec,
};

use super::fsp::{Accept, Frame, FrameDecoder, Msg, PROTOCOL_VERSION, fault_code, state_code};
use crate::plant::arm::{SimConfig, SimulatedArm};
use crate::plant::subject::SubjectParams;

/// Fixed properties of the emulated board.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    pub n_channels: u8,
    pub hard_max_pw_us: u16,
    pub pulse_hz: u8,
    pub firmware: String,
    /// The board's watchdog limit and default (ms).
    pub watchdog_ms: u16,
    /// ANGLE period (ms); 0 = no ANGLE frames.
    pub angle_period_ms: u32,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            n_channels: 1,
            hard_max_pw_us: 1000,
            pulse_hz: 40,
            firmware: format!("emu-{}", env!("CARGO_PKG_VERSION")),
            watchdog_ms: 100,
            angle_period_ms: 10,
        }
    }
}

/// The board's output state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BoardState {
    Idle,
    Armed,
    /// Stopped by a fault until the next ARM.
    Faulted,
}

impl BoardState {
    pub fn code(self) -> u8 {
        match self {
            BoardState::Idle => state_code::IDLE,
            BoardState::Armed => state_code::ARMED,
            BoardState::Faulted => state_code::FAULTED,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            BoardState::Idle => "idle",
            BoardState::Armed => "armed",
            BoardState::Faulted => "faulted",
        }
    }
}

/// A snapshot of what the board is doing (what `--status-file` contains).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EmulatorStatus {
    pub t_ms: u64,
    pub applied_pw_us: u16,
    pub state: BoardState,
    pub max_pw_us: u16,
    pub watchdog_ms: u16,
    pub frames: u64,
    pub bad_frames: u64,
    pub faults_sent: u64,
    /// Name of the last fault sent ("watchdog", "bad_frames", "over_limit", "none").
    pub last_fault: &'static str,
    pub connected: bool,
    pub running: bool,
}

impl EmulatorStatus {
    /// One `key=value` line, e.g.
    /// `applied_pw_us=0 state=idle max_pw_us=0 watchdog_ms=100 … running=1`.
    pub fn line(&self) -> String {
        format!(
            "applied_pw_us={} state={} max_pw_us={} watchdog_ms={} t_ms={} frames={} bad_frames={} faults_sent={} last_fault={} connected={} running={}",
            self.applied_pw_us,
            self.state.name(),
            self.max_pw_us,
            self.watchdog_ms,
            self.t_ms,
            self.frames,
            self.bad_frames,
            self.faults_sent,
            self.last_fault,
            self.connected as u8,
            self.running as u8
        )
    }

    /// Parse the `applied_pw_us` and `state` fields of a [`line`](Self::line).
    pub fn parse_applied_state(line: &str) -> Option<(u16, String)> {
        let mut pw = None;
        let mut st = None;
        for kv in line.split_whitespace() {
            if let Some(v) = kv.strip_prefix("applied_pw_us=") {
                pw = v.parse().ok();
            } else if let Some(v) = kv.strip_prefix("state=") {
                st = Some(v.to_string());
            }
        }
        Some((pw?, st?))
    }
}

/// The board logic, with no I/O.
pub struct EmulatorCore {
    config: EmulatorConfig,
    arm: Option<SimulatedArm>,
    decoder: FrameDecoder,
    state: BoardState,
    applied: u16,
    max_pw_us: u16,
    watchdog_ms: u16,
    now: Duration,
    last_alive: Duration,
    next_angle: Duration,
    tx_seq: u8,
    connected: bool,
    faults_sent: u64,
    last_fault: &'static str,
    bad_window: Vec<Duration>,
    last_bad_fault: Option<Duration>,
    /// Frames the decoder accepted but the board rejects (a SET for another channel
    /// count): corrupt frames too, counted with the decoder's.
    rejected_frames: u64,
    board_t0_ms: u32,
}

impl EmulatorCore {
    /// A board with `arm` behind it (`None`: no goniometer fitted, no ANGLE frames).
    pub fn new(arm: Option<SimulatedArm>, config: EmulatorConfig) -> Self {
        let watchdog_ms = config.watchdog_ms;
        Self {
            config,
            arm,
            decoder: FrameDecoder::new(Accept::FromHost),
            state: BoardState::Idle,
            applied: 0,
            max_pw_us: 0,
            watchdog_ms,
            now: Duration::ZERO,
            last_alive: Duration::ZERO,
            next_angle: Duration::ZERO,
            tx_seq: 0,
            connected: false,
            faults_sent: 0,
            last_fault: "none",
            bad_window: Vec::new(),
            last_bad_fault: None,
            rejected_frames: 0,
            board_t0_ms: 0,
        }
    }

    /// A board with the built-in subject `name` (SimConfig::default(), `seed`).
    /// `name` is a built-in subject or a subject TOML file (docs/SUBJECT.md).
    pub fn with_subject(name: &str, seed: u64, config: EmulatorConfig) -> Result<Self, String> {
        let params = SubjectParams::resolve(name).map_err(|e| e.to_string())?;
        Ok(Self::new(
            Some(SimulatedArm::new(params, SimConfig::default(), seed)),
            config,
        ))
    }

    /// Start the board clock (ANGLE t_ms) at `t0_ms` instead of 0.
    pub fn set_board_clock_ms(&mut self, t0_ms: u32) {
        self.board_t0_ms = t0_ms;
    }

    pub fn applied_pw_us(&self) -> u16 {
        self.applied
    }
    pub fn state(&self) -> BoardState {
        self.state
    }
    pub fn now(&self) -> Duration {
        self.now
    }
    /// Corrupt frames since reset: dropped by the decoder or rejected by the board.
    pub fn bad_frames(&self) -> u64 {
        self.decoder.stats().bad_frames + self.rejected_frames
    }
    pub fn decoder_stats(&self) -> super::fsp::DecoderStats {
        self.decoder.stats()
    }
    pub fn connected(&self) -> bool {
        self.connected
    }
    pub fn arm(&self) -> Option<&SimulatedArm> {
        self.arm.as_ref()
    }

    pub fn status(&self) -> EmulatorStatus {
        EmulatorStatus {
            t_ms: self.now.as_millis() as u64,
            applied_pw_us: self.applied,
            state: self.state,
            max_pw_us: self.max_pw_us,
            watchdog_ms: self.watchdog_ms,
            frames: self.decoder.stats().frames - self.rejected_frames,
            bad_frames: self.bad_frames(),
            faults_sent: self.faults_sent,
            last_fault: self.last_fault,
            connected: self.connected,
            running: true,
        }
    }

    fn next_tx_seq(&mut self) -> u8 {
        let s = self.tx_seq;
        self.tx_seq = self.tx_seq.wrapping_add(1);
        s
    }

    fn apply(&mut self, pw: u16) {
        self.applied = pw;
        if let Some(arm) = self.arm.as_mut() {
            arm.command(pw as f64);
        }
    }

    fn ack(&self, seq: u8, out: &mut Vec<u8>) {
        let n = self.config.n_channels.max(1) as usize;
        let mut applied = vec![0u16; n];
        applied[0] = self.applied;
        out.extend(
            Frame::new(
                seq,
                Msg::Ack {
                    seq_acked: seq,
                    state: self.state.code(),
                    applied_pw_us: applied,
                },
            )
            .encode(),
        );
    }

    fn fault(&mut self, code: u8, detail: u16, out: &mut Vec<u8>) {
        let seq = self.next_tx_seq();
        self.faults_sent += 1;
        self.last_fault = match code {
            fault_code::WATCHDOG => "watchdog",
            fault_code::BAD_FRAMES => "bad_frames",
            fault_code::STOP_BUTTON => "stop_button",
            fault_code::OVER_LIMIT => "over_limit",
            _ => "other",
        };
        out.extend(Frame::new(seq, Msg::Fault { code, detail }).encode());
    }

    /// Feed bytes from the host at the current time; returns the reply bytes.
    pub fn feed(&mut self, bytes: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        self.feed_into(bytes, &mut out);
        out
    }

    /// [`feed`](Self::feed) appending to `out`.
    pub fn feed_into(&mut self, bytes: &[u8], out: &mut Vec<u8>) {
        let bad_before = self.decoder.stats().bad_frames;
        let mut frames = Vec::new();
        self.decoder.push_with(bytes, |f| frames.push(f));
        for f in frames {
            self.handle(f, out);
        }
        let new_bad = self.decoder.stats().bad_frames - bad_before;
        if new_bad > 0 {
            self.note_bad_frames(new_bad, out);
        }
    }

    fn note_bad_frames(&mut self, n: u64, out: &mut Vec<u8>) {
        let now = self.now;
        for _ in 0..n.min(8) {
            self.bad_window.push(now);
        }
        self.bad_window
            .retain(|t| now.saturating_sub(*t) < Duration::from_secs(1));
        // Only "at least 5 in the last second" matters: keep the window short.
        if self.bad_window.len() > 8 {
            let excess = self.bad_window.len() - 8;
            self.bad_window.drain(..excess);
        }
        let recently = self
            .last_bad_fault
            .is_some_and(|t| now.saturating_sub(t) < Duration::from_secs(1));
        if self.bad_window.len() >= 5 && !recently {
            self.last_bad_fault = Some(now);
            let total = self.bad_frames().min(u16::MAX as u64) as u16;
            self.fault(fault_code::BAD_FRAMES, total, out);
        }
    }

    fn handle(&mut self, f: Frame, out: &mut Vec<u8>) {
        if !self.connected {
            self.connected = true;
            // ANGLE on a whole-millisecond grid starting at the next board ms.
            self.next_angle = Duration::from_millis(self.now.as_millis() as u64 + 1);
        }
        match f.msg {
            Msg::Hello { .. } => {
                out.extend(
                    Frame::new(
                        f.seq,
                        Msg::Info {
                            proto: PROTOCOL_VERSION,
                            n_channels: self.config.n_channels,
                            hard_max_pw_us: self.config.hard_max_pw_us,
                            pulse_hz: self.config.pulse_hz,
                            firmware: self.config.firmware.clone(),
                        },
                    )
                    .encode(),
                );
            }
            Msg::Arm {
                max_pw_us,
                watchdog_ms,
            } => {
                self.max_pw_us = max_pw_us.min(self.config.hard_max_pw_us);
                self.watchdog_ms = if watchdog_ms == 0 || watchdog_ms > self.config.watchdog_ms {
                    self.config.watchdog_ms
                } else {
                    watchdog_ms
                };
                self.state = BoardState::Armed;
                self.apply(0);
                self.last_alive = self.now;
                self.ack(f.seq, out);
            }
            Msg::Set { pw_us } => {
                if pw_us.len() != self.config.n_channels as usize {
                    // Valid CRC but the wrong channel count: corrupt, dropped and
                    // counted like the decoder's (FAULT 2 detail = all of them).
                    self.rejected_frames += 1;
                    self.note_bad_frames(1, out);
                    return;
                }
                let requested = pw_us[0];
                let mut over = false;
                if self.state == BoardState::Armed {
                    self.last_alive = self.now;
                    let pw = if requested > self.max_pw_us {
                        over = true;
                        self.max_pw_us
                    } else {
                        requested
                    };
                    self.apply(pw);
                }
                self.ack(f.seq, out);
                if over {
                    self.fault(fault_code::OVER_LIMIT, requested, out);
                }
            }
            Msg::Stop => {
                self.apply(0);
                if self.state == BoardState::Armed {
                    self.state = BoardState::Idle;
                }
                self.ack(f.seq, out);
            }
            Msg::Ping => {
                self.last_alive = self.now;
                self.ack(f.seq, out);
            }
            // Device → host frames are filtered by the decoder.
            _ => {}
        }
    }

    /// Advance the board clock (and the subject) by `dt`; returns what the board sends
    /// meanwhile (watchdog FAULT, ANGLE frames).
    pub fn advance(&mut self, dt: Duration) -> Vec<u8> {
        let mut out = Vec::new();
        self.advance_into(dt, &mut out);
        out
    }

    /// [`advance`](Self::advance) appending to `out`.
    pub fn advance_into(&mut self, dt: Duration, out: &mut Vec<u8>) {
        let end = self.now + dt;
        // Step in ≤ 1 ms pieces so the watchdog and ANGLE timing are exact to 1 ms.
        while self.now < end {
            let step = (end - self.now).min(Duration::from_millis(1));
            self.now += step;
            if let Some(arm) = self.arm.as_mut() {
                arm.advance(step.as_secs_f64());
            }
            self.check_watchdog(out);
            if self.connected && self.config.angle_period_ms > 0 && self.now >= self.next_angle {
                let period = Duration::from_millis(self.config.angle_period_ms as u64);
                let stamp = self.next_angle;
                while self.next_angle <= self.now {
                    self.next_angle += period;
                }
                self.send_angle(stamp, out);
            }
        }
    }

    fn check_watchdog(&mut self, out: &mut Vec<u8>) {
        if self.state == BoardState::Armed
            && self.now.saturating_sub(self.last_alive)
                >= Duration::from_millis(self.watchdog_ms as u64)
        {
            self.apply(0);
            self.state = BoardState::Faulted;
            let d = self.watchdog_ms;
            self.fault(fault_code::WATCHDOG, d, out);
        }
    }

    fn send_angle(&mut self, stamp: Duration, out: &mut Vec<u8>) {
        let Some(arm) = self.arm.as_mut() else {
            return;
        };
        let Some(rad) = arm.read_goniometer() else {
            return;
        };
        let cdeg = (rad.to_degrees() * 100.0)
            .round()
            .clamp(i16::MIN as f64, i16::MAX as f64) as i16;
        let t_ms = self.board_t0_ms.wrapping_add(stamp.as_millis() as u32);
        let seq = self.next_tx_seq();
        out.extend(
            Frame::new(
                seq,
                Msg::Angle {
                    t_ms,
                    angle_cdeg: cdeg,
                },
            )
            .encode(),
        );
    }

    /// The board powers down: output zero.
    pub fn shutdown(&mut self) {
        self.apply(0);
        if self.state == BoardState::Armed {
            self.state = BoardState::Idle;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::fsp::golden_frames;

    fn core() -> EmulatorCore {
        EmulatorCore::with_subject("stroke-1", 1, EmulatorConfig::default()).unwrap()
    }

    fn frames(bytes: &[u8]) -> Vec<Frame> {
        FrameDecoder::new(Accept::FromDevice).push(bytes)
    }

    #[test]
    fn golden_session() {
        let g = golden_frames();
        let mut c = core();
        let r = frames(&c.feed(&g[0].2));
        assert!(matches!(r[0].msg, Msg::Info { proto: 1, .. }));
        let r = frames(&c.feed(&g[1].2));
        assert_eq!(
            r[0].msg,
            Msg::Ack {
                seq_acked: 1,
                state: 1,
                applied_pw_us: vec![0]
            }
        );
        // The golden ACK is exactly the reply to the golden SET.
        assert_eq!(c.feed(&g[2].2), g[5].2);
        assert_eq!(c.applied_pw_us(), 300);
        let r = frames(&c.feed(&g[3].2));
        assert_eq!(
            r[0].msg,
            Msg::Ack {
                seq_acked: 3,
                state: 0,
                applied_pw_us: vec![0]
            }
        );
        assert_eq!(c.applied_pw_us(), 0);
    }

    #[test]
    fn watchdog_and_over_limit() {
        let g = golden_frames();
        let mut c = core();
        c.feed(&g[1].2);
        c.feed(&g[2].2);
        let out = c.advance(Duration::from_millis(99));
        assert!(
            frames(&out)
                .iter()
                .all(|f| matches!(f.msg, Msg::Angle { .. }))
        );
        assert_eq!(c.applied_pw_us(), 300);
        let out = c.advance(Duration::from_millis(1));
        assert!(frames(&out).iter().any(|f| f.msg
            == Msg::Fault {
                code: 1,
                detail: 100
            }));
        assert_eq!(c.applied_pw_us(), 0);
        assert_eq!(c.state(), BoardState::Faulted);
        // SET does not re-arm.
        c.feed(&Frame::new(7, Msg::Set { pw_us: vec![200] }).encode());
        assert_eq!(c.applied_pw_us(), 0);
        c.feed(&g[1].2);
        let out = c.feed(&Frame::new(8, Msg::Set { pw_us: vec![900] }).encode());
        let f = frames(&out);
        assert_eq!(c.applied_pw_us(), 400);
        assert!(f.iter().any(|f| f.msg
            == Msg::Fault {
                code: 4,
                detail: 900
            }));
    }

    #[test]
    fn set_for_another_channel_count_is_counted_as_corrupt() {
        let g = golden_frames();
        let mut c = core();
        c.feed(&g[1].2);
        // Valid CRC, two channels on a one-channel board: no reply, counted.
        let two = Frame::new(
            5,
            Msg::Set {
                pw_us: vec![300, 300],
            },
        )
        .encode();
        assert!(c.feed(&two).is_empty());
        assert_eq!(c.applied_pw_us(), 0);
        assert_eq!(c.bad_frames(), 1);
        assert_eq!(c.status().bad_frames, 1);
        // FAULT 2 reports every corrupt frame, these included (as the firmware does).
        let mut bad = g[2].2.clone();
        bad[3] ^= 1;
        let mut out = Vec::new();
        for _ in 0..4 {
            out.extend(c.feed(&bad));
        }
        assert_eq!(
            frames(&out).last().map(|f| f.msg.clone()),
            Some(Msg::Fault { code: 2, detail: 5 })
        );
    }
}
