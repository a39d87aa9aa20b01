//! A RehaStim2 (ScienceMode 2) device with no I/O, as docs/STIMULATORS.md describes:
//! Init every 500 ms until acknowledged; acks echo the host's packet number; a
//! checksum or length error is acknowledged with −1; no valid packet for 1200 ms stops
//! stimulation, resets every mode and starts sending Init again; InitChannelListMode
//! only in start mode (else −3), main interval ≥ 8 ms (else −2); StartChannelListMode
//! only once initialised, pulse width ≤ 500 µs and current ≤ 130 mA (else −2); a
//! stimulation error stops, returns to start mode and sends StimulationError.

use std::time::Duration;

use super::emu::{DeviceCore, EmuStatus, Injection};
use super::sm2_codec::{
    ChannelListInit, Corrupt, Decoder, MIN_INTERVAL_MS, Packet, cmd, mode, parse_start_data,
};

pub const WATCHDOG: Duration = Duration::from_millis(1200);
pub const INIT_EVERY: Duration = Duration::from_millis(500);
/// The version byte the emulated device announces in Init.
pub const VERSION: u8 = 1;
/// Reply latency of the emulated device (the real one: 10–24 ms per command).
pub const DEFAULT_LATENCY: Duration = Duration::from_millis(10);

pub struct Sm2Device {
    decoder: Decoder,
    tx: u8,
    /// The host acknowledged Init.
    linked: bool,
    next_init: Duration,
    last_valid: Duration,
    mode: u8,
    init: Option<ChannelListInit>,
    pw_us: u16,
    current_ma: u8,
    frames: u64,
    stop_frames: u64,
    last_stop: String,
    watchdog_stops: u64,
    errors_sent: u64,
    /// An injected error waiting for stimulation to run.
    pending_error: Option<i8>,
    muted: bool,
    now: Duration,
    latency: Duration,
    /// Replies waiting for their latency to pass.
    outbox: std::collections::VecDeque<(Duration, Vec<u8>)>,
}

impl Default for Sm2Device {
    fn default() -> Self {
        Self::new()
    }
}

impl Sm2Device {
    pub fn new() -> Self {
        Self {
            decoder: Decoder::new(),
            tx: 0,
            linked: false,
            next_init: Duration::ZERO,
            last_valid: Duration::ZERO,
            mode: mode::START,
            init: None,
            pw_us: 0,
            current_ma: 0,
            frames: 0,
            stop_frames: 0,
            last_stop: "none".into(),
            watchdog_stops: 0,
            errors_sent: 0,
            pending_error: None,
            muted: false,
            now: Duration::ZERO,
            latency: DEFAULT_LATENCY,
            outbox: Default::default(),
        }
    }

    /// Reply after `latency` (0: at once, as the unit tests use).
    pub fn with_latency(mut self, latency: Duration) -> Self {
        self.latency = latency;
        self
    }

    fn flush_due(&mut self, out: &mut Vec<u8>) {
        while let Some((due, _)) = self.outbox.front() {
            if *due > self.now {
                break;
            }
            if let Some((_, bytes)) = self.outbox.pop_front() {
                out.extend(bytes);
            }
        }
    }

    fn send(&mut self, p: Packet, out: &mut Vec<u8>) {
        if self.muted {
            return;
        }
        if self.latency.is_zero() {
            out.extend(p.encode());
        } else if self.outbox.len() < 1024 {
            self.outbox.push_back((self.now + self.latency, p.encode()));
        }
    }

    fn own(&mut self, command: u8, data: Vec<u8>, out: &mut Vec<u8>) {
        let n = self.tx;
        self.tx = self.tx.wrapping_add(1);
        self.send(Packet::new(n, command, data), out);
    }

    fn stimulating(&self) -> bool {
        self.mode == mode::STARTED && self.current_ma > 0 && self.pw_us > 0
    }

    fn off(&mut self, why: &str) {
        if self.mode != mode::START || self.pw_us > 0 {
            self.last_stop = why.into();
        }
        self.mode = mode::START;
        self.init = None;
        self.pw_us = 0;
        self.current_ma = 0;
    }

    fn handle(&mut self, p: Packet, out: &mut Vec<u8>) {
        let ack = |s: &mut Self, c: u8, data: Vec<u8>, out: &mut Vec<u8>| {
            s.send(Packet::new(p.number, c, data), out)
        };
        match p.command {
            cmd::INIT_ACK => {
                if p.result() == Some(0) {
                    self.linked = true;
                }
            }
            cmd::WATCHDOG => {}
            cmd::GET_STIMULATION_MODE => {
                ack(self, cmd::GET_STIMULATION_MODE_ACK, vec![0, self.mode], out)
            }
            cmd::INIT_CHANNEL_LIST_MODE => {
                let r: i8 = match ChannelListInit::parse(&p.data) {
                    _ if self.mode != mode::START => -3,
                    Some(i)
                        if i.active_channels != 0
                            && i.low_freq_factor <= 7
                            && i.main_code <= 2048
                            && i.main_interval_ms() >= MIN_INTERVAL_MS
                            && i.execution <= 1 =>
                    {
                        self.init = Some(i);
                        self.mode = mode::INITIALISED;
                        0
                    }
                    _ => -2,
                };
                ack(self, cmd::INIT_CHANNEL_LIST_MODE_ACK, vec![r as u8], out);
            }
            cmd::START_CHANNEL_LIST_MODE => {
                let n_active = self.init.map(|i| i.active_channels.count_ones() as usize);
                let r: i8 = match (n_active, parse_start_data(&p.data)) {
                    (None, _) => -3,
                    (Some(n), Some(ch))
                        if ch.len() == n
                            && ch.iter().all(|c| {
                                c.mode <= 2 && c.pulse_width_us <= 500 && c.current_ma <= 130
                            }) =>
                    {
                        // One stimulated channel is modelled: the first active one.
                        let c = ch[0];
                        self.pw_us = if c.pulse_width_us == 0 || c.current_ma == 0 {
                            c.pulse_width_us
                        } else {
                            c.pulse_width_us.max(20)
                        };
                        self.current_ma = c.current_ma;
                        self.mode = mode::STARTED;
                        0
                    }
                    _ => -2,
                };
                ack(self, cmd::START_CHANNEL_LIST_MODE_ACK, vec![r as u8], out);
                self.raise_pending(out);
            }
            cmd::STOP_CHANNEL_LIST_MODE => {
                self.stop_frames += 1;
                self.off("host");
                ack(self, cmd::STOP_CHANNEL_LIST_MODE_ACK, vec![0], out);
            }
            cmd::SINGLE_PULSE => {
                let r: i8 = if self.mode == mode::STARTED {
                    -3
                } else if p.data.len() == 4 {
                    0
                } else {
                    -2
                };
                ack(self, cmd::SINGLE_PULSE_ACK, vec![r as u8], out);
            }
            other => self.own(cmd::UNKNOWN_COMMAND, vec![other], out),
        }
    }

    fn raise_pending(&mut self, out: &mut Vec<u8>) {
        if let Some(code) = self.pending_error
            && self.stimulating()
        {
            self.pending_error = None;
            self.off(match code {
                -1 => "error:kill_switch",
                -2 => "error:electrode",
                _ => "error:module",
            });
            self.errors_sent += 1;
            self.own(cmd::STIMULATION_ERROR, vec![code as u8], out);
        }
    }
}

impl DeviceCore for Sm2Device {
    fn feed(&mut self, now: Duration, bytes: &[u8], out: &mut Vec<u8>) {
        self.now = now;
        let mut got = vec![];
        self.decoder.push(bytes, |r| got.push(r));
        for r in got {
            match r {
                Ok(p) => {
                    self.frames += 1;
                    self.last_valid = now;
                    self.handle(p, out);
                }
                Err(Corrupt::Checksum {
                    number: Some(n),
                    command: Some(c),
                }) if matches!(c, 10 | 30 | 32 | 34 | 36) => {
                    let e = (-1i8) as u8;
                    self.send(Packet::new(n, c + 1, vec![e]), out);
                }
                Err(_) => {}
            }
        }
        self.flush_due(out);
    }

    fn tick(&mut self, now: Duration, out: &mut Vec<u8>) {
        self.now = now;
        if (self.linked || self.mode != mode::START)
            && now.saturating_sub(self.last_valid) >= WATCHDOG
        {
            if self.mode != mode::START || self.pw_us > 0 {
                self.watchdog_stops += 1;
                self.off("watchdog");
            }
            self.linked = false;
            self.next_init = now;
        }
        if !self.linked && now >= self.next_init {
            self.next_init = now + INIT_EVERY;
            self.own(cmd::INIT, vec![VERSION], out);
        }
        self.raise_pending(out);
        self.flush_due(out);
    }

    fn inject(&mut self, what: Injection, _now: Duration, out: &mut Vec<u8>) {
        match what {
            Injection::KillSwitch => self.pending_error = Some(-1),
            Injection::Electrode => self.pending_error = Some(-2),
            Injection::Module | Injection::Timeout | Injection::LowCurrent => {
                self.pending_error = Some(-3)
            }
            Injection::Mute => self.muted = true,
        }
        self.raise_pending(out);
    }

    fn status(&self) -> EmuStatus {
        let on = self.stimulating();
        EmuStatus {
            t_ms: self.now.as_millis() as u64,
            pw_us: if on { self.pw_us } else { 0 },
            current_ma: if on { self.current_ma as f64 } else { 0.0 },
            stimulating: on,
            mode: match self.mode {
                mode::START => "start",
                mode::INITIALISED => "initialised",
                _ => "started",
            },
            frames: self.frames,
            bad_frames: self.decoder.corrupt_frames(),
            stop_frames: self.stop_frames,
            last_stop: self.last_stop.clone(),
            watchdog_stops: self.watchdog_stops,
            errors_sent: self.errors_sent,
            connected: self.linked,
            running: true,
            ..EmuStatus::default()
        }
    }

    fn shutdown(&mut self) {
        self.off("power_off");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn replies(bytes: &[u8]) -> Vec<Packet> {
        let mut d = Decoder::new();
        let mut v = vec![];
        d.push(bytes, |r| v.extend(r.ok()));
        v
    }

    fn session_start(dev: &mut Sm2Device) {
        let mut out = vec![];
        dev.tick(Duration::from_millis(1), &mut out);
        let init = replies(&out);
        assert_eq!(init[0].command, cmd::INIT);
        out.clear();
        dev.feed(
            Duration::from_millis(2),
            &Packet::new(init[0].number, cmd::INIT_ACK, vec![0]).encode(),
            &mut out,
        );
        let i = ChannelListInit::single_channel(1, 40.0);
        dev.feed(
            Duration::from_millis(3),
            &Packet::new(7, cmd::INIT_CHANNEL_LIST_MODE, i.data()).encode(),
            &mut out,
        );
        let r = replies(&out);
        assert_eq!((r[0].number, r[0].command, r[0].result()), (7, 31, Some(0)));
    }

    #[test]
    fn handshake_update_watchdog_and_reinit() {
        let mut dev = Sm2Device::new().with_latency(Duration::ZERO);
        session_start(&mut dev);
        let mut out = vec![];
        let data =
            super::super::sm2_codec::start_data(&[super::super::sm2_codec::ChannelPulse::single(
                250, 20,
            )]);
        dev.feed(
            Duration::from_millis(10),
            &Packet::new(8, cmd::START_CHANNEL_LIST_MODE, data).encode(),
            &mut out,
        );
        assert_eq!(replies(&out)[0].result(), Some(0));
        assert!(dev.status().stimulating);
        out.clear();
        dev.tick(Duration::from_millis(1209), &mut out);
        assert!(dev.status().stimulating, "watchdog too early");
        dev.tick(Duration::from_millis(1210), &mut out);
        let st = dev.status();
        assert!(!st.stimulating);
        assert_eq!(st.last_stop, "watchdog");
        assert_eq!(replies(&out)[0].command, cmd::INIT, "sends Init again");
    }

    #[test]
    fn corrupt_frame_is_acked_with_transfer_error_and_wrong_mode_refused() {
        let mut dev = Sm2Device::new().with_latency(Duration::ZERO);
        let mut out = vec![];
        let mut f = Packet::new(3, cmd::STOP_CHANNEL_LIST_MODE, vec![]).encode();
        f[2] ^= 1;
        dev.feed(Duration::ZERO, &f, &mut out);
        let r = replies(&out);
        assert_eq!(
            (r[0].number, r[0].command, r[0].result()),
            (3, 35, Some(-1))
        );
        out.clear();
        let data =
            super::super::sm2_codec::start_data(&[super::super::sm2_codec::ChannelPulse::single(
                250, 20,
            )]);
        dev.feed(
            Duration::ZERO,
            &Packet::new(4, cmd::START_CHANNEL_LIST_MODE, data).encode(),
            &mut out,
        );
        assert_eq!(replies(&out)[0].result(), Some(-3));
    }

    #[test]
    fn injected_electrode_error_stops_and_reports() {
        let mut dev = Sm2Device::new().with_latency(Duration::ZERO);
        session_start(&mut dev);
        let mut out = vec![];
        let data =
            super::super::sm2_codec::start_data(&[super::super::sm2_codec::ChannelPulse::single(
                200, 30,
            )]);
        dev.feed(
            Duration::from_millis(10),
            &Packet::new(9, cmd::START_CHANNEL_LIST_MODE, data).encode(),
            &mut out,
        );
        out.clear();
        dev.inject(Injection::Electrode, Duration::from_millis(11), &mut out);
        let r = replies(&out);
        assert_eq!(
            (r[0].command, r[0].result()),
            (cmd::STIMULATION_ERROR, Some(-2))
        );
        assert!(!dev.status().stimulating);
        assert_eq!(dev.status().mode, "start");
    }
}
