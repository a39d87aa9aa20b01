//! A RehaMove3 (ScienceMode 4, mid level) device with no I/O, as docs/STIMULATORS.md
//! describes: acks are command + 1 echoing the packet number with a result byte;
//! Ml_Update before Ml_Init is refused (7); after an Ml_Update the host must send
//! Ml_Get_Current_Data at least every 2 s or the device stops; a channel error
//! (electrode — detectable only at ≥ 15 mA —, timeout, low current) stops pulse
//! generation and shows in the channel states; Ml_Stop is always obeyed.

use std::time::Duration;

use super::SM4_ELECTRODE_DETECT_MIN_MA;
use super::emu::{DeviceCore, EmuStatus, Injection};
use super::sm4_codec::{
    ChannelState, ChannelStates, Corrupt, Decoder, Packet, SELECT_CHANNEL_STATES, cmd,
    parse_ml_update, result,
};

pub const KEEP_ALIVE: Duration = Duration::from_secs(2);

pub struct Sm4Device {
    decoder: Decoder,
    initialised: bool,
    /// Channel → (phase width µs, current mA) being generated.
    pulses: [Option<(u16, f64)>; 8],
    states: [ChannelState; 8],
    last_keep_alive: Option<Duration>,
    frames: u64,
    stop_frames: u64,
    last_stop: String,
    watchdog_stops: u64,
    errors_sent: u64,
    pending: Option<ChannelState>,
    muted: bool,
    now: Duration,
    host_seen: bool,
}

impl Default for Sm4Device {
    fn default() -> Self {
        Self::new()
    }
}

impl Sm4Device {
    pub fn new() -> Self {
        Self {
            decoder: Decoder::new(),
            initialised: false,
            pulses: [None; 8],
            states: [ChannelState::Ok; 8],
            last_keep_alive: None,
            frames: 0,
            stop_frames: 0,
            last_stop: "none".into(),
            watchdog_stops: 0,
            errors_sent: 0,
            pending: None,
            muted: false,
            now: Duration::ZERO,
            host_seen: false,
        }
    }

    fn running(&self) -> Option<(u16, f64)> {
        self.pulses
            .iter()
            .flatten()
            .copied()
            .find(|(w, i)| *w > 0 && *i > 0.0)
    }

    fn off(&mut self, why: &str) {
        if self.pulses.iter().any(|p| p.is_some()) {
            self.last_stop = why.into();
        }
        self.pulses = [None; 8];
        self.last_keep_alive = None;
    }

    fn ack(&self, p: &Packet, payload: Vec<u8>, out: &mut Vec<u8>) {
        if !self.muted {
            out.extend(Packet::new(p.number, p.command + 1, payload).encode());
        }
    }

    fn handle(&mut self, p: Packet, out: &mut Vec<u8>) {
        match p.command {
            cmd::ML_INIT => {
                let r = if p.payload.len() == 1 {
                    self.initialised = true;
                    self.states = [ChannelState::Ok; 8];
                    result::OK
                } else {
                    result::PARAMETER
                };
                self.ack(&p, vec![r], out);
            }
            cmd::ML_UPDATE => {
                let r = if !self.initialised {
                    result::NOT_INITIALISED
                } else if let Some(err) = self.states.iter().find(|s| **s != ChannelState::Ok) {
                    match err {
                        ChannelState::ElectrodeError => result::ELECTRODE,
                        ChannelState::TimeoutError => result::PULSE_TIMEOUT,
                        _ => result::PULSE_LOW_CURRENT,
                    }
                } else {
                    match parse_ml_update(&p.payload) {
                        Some(chs)
                            if chs.iter().all(|(_, c)| {
                                c.points.iter().all(|pt| pt.current_ma.abs() <= 150.0)
                                    && c.period_ms >= 0.5
                            }) =>
                        {
                            self.pulses = [None; 8];
                            for (ch, c) in chs {
                                let first = c.points.iter().find(|pt| pt.current_ma != 0.0);
                                self.pulses[ch as usize] = Some(match first {
                                    Some(pt) => (pt.time_us.max(10), pt.current_ma.abs()),
                                    None => (0, 0.0),
                                });
                            }
                            if self.last_keep_alive.is_none() {
                                self.last_keep_alive = Some(self.now);
                            }
                            result::OK
                        }
                        _ => result::PARAMETER,
                    }
                };
                self.ack(&p, vec![r], out);
                self.raise_pending();
            }
            cmd::ML_GET_CURRENT_DATA => {
                if self.last_keep_alive.is_some() {
                    self.last_keep_alive = Some(self.now);
                }
                if p.payload.first() == Some(&SELECT_CHANNEL_STATES) {
                    let running = self
                        .pulses
                        .iter()
                        .enumerate()
                        .filter(|(_, p)| p.is_some())
                        .fold(0u8, |m, (i, _)| m | (1 << i));
                    let s = ChannelStates {
                        result: if self.initialised {
                            result::OK
                        } else {
                            result::NOT_INITIALISED
                        },
                        running,
                        states: self.states,
                    };
                    self.ack(&p, s.payload(), out);
                } else {
                    self.ack(&p, vec![result::PARAMETER], out);
                }
            }
            cmd::ML_STOP => {
                self.stop_frames += 1;
                self.off("host");
                self.initialised = false;
                self.ack(&p, vec![result::OK], out);
            }
            cmd::GET_VERSION_MAIN => self.ack(&p, vec![result::OK, 1, 0, 0], out),
            _ => {}
        }
    }

    fn raise_pending(&mut self) {
        let Some(err) = self.pending else { return };
        let Some((_, current)) = self.running() else {
            return;
        };
        if err == ChannelState::ElectrodeError && current < SM4_ELECTRODE_DETECT_MIN_MA {
            return; // undetectable at this current
        }
        self.pending = None;
        for (ch, p) in self.pulses.iter().enumerate() {
            if p.is_some() {
                self.states[ch] = err;
            }
        }
        self.errors_sent += 1;
        self.off(match err {
            ChannelState::ElectrodeError => "error:electrode",
            ChannelState::TimeoutError => "error:timeout",
            _ => "error:low_current",
        });
    }
}

impl DeviceCore for Sm4Device {
    fn feed(&mut self, now: Duration, bytes: &[u8], out: &mut Vec<u8>) {
        self.now = now;
        let mut got = vec![];
        self.decoder.push(bytes, |r| got.push(r));
        for r in got {
            match r {
                Ok(p) => {
                    self.frames += 1;
                    self.host_seen = true;
                    self.handle(p, out);
                }
                Err(Corrupt::Checksum { number, command }) if command % 2 == 0 && !self.muted => {
                    out.extend(Packet::new(number, command + 1, vec![result::TRANSFER]).encode());
                }
                Err(_) => {}
            }
        }
    }

    fn tick(&mut self, now: Duration, _out: &mut Vec<u8>) {
        self.now = now;
        if let Some(t) = self.last_keep_alive
            && now.saturating_sub(t) >= KEEP_ALIVE
        {
            self.watchdog_stops += 1;
            self.off("watchdog");
        }
        self.raise_pending();
    }

    fn inject(&mut self, what: Injection, _now: Duration, _out: &mut Vec<u8>) {
        match what {
            Injection::Electrode => self.pending = Some(ChannelState::ElectrodeError),
            Injection::Timeout | Injection::Module => {
                self.pending = Some(ChannelState::TimeoutError)
            }
            Injection::LowCurrent => self.pending = Some(ChannelState::LowCurrentError),
            // No emergency switch on a RehaMove3: the operator's stop paths are the host's.
            Injection::KillSwitch => {}
            Injection::Mute => self.muted = true,
        }
        self.raise_pending();
    }

    fn status(&self) -> EmuStatus {
        let on = self.running();
        EmuStatus {
            t_ms: self.now.as_millis() as u64,
            pw_us: on.map(|p| p.0).unwrap_or(0),
            current_ma: on.map(|p| p.1).unwrap_or(0.0),
            stimulating: on.is_some(),
            mode: if !self.initialised {
                "idle"
            } else if self.pulses.iter().any(|p| p.is_some()) {
                "running"
            } else {
                "ready"
            },
            frames: self.frames,
            bad_frames: self.decoder.corrupt_frames(),
            stop_frames: self.stop_frames,
            last_stop: self.last_stop.clone(),
            watchdog_stops: self.watchdog_stops,
            errors_sent: self.errors_sent,
            connected: self.host_seen,
            running: true,
            ..EmuStatus::default()
        }
    }

    fn shutdown(&mut self) {
        self.off("power_off");
        self.initialised = false;
    }
}

#[cfg(test)]
mod tests {
    use super::super::sm4_codec::{ChannelConfig, ml_update_payload};
    use super::*;

    fn replies(bytes: &[u8]) -> Vec<Packet> {
        let mut d = Decoder::new();
        let mut v = vec![];
        d.push(bytes, |r| v.extend(r.ok()));
        v
    }

    fn update(dev: &mut Sm4Device, t: u64, n: u8, current: f64) -> Packet {
        let mut out = vec![];
        let pl = ml_update_payload(&[(0, ChannelConfig::biphasic(current, 200, 100, 25.0))]);
        dev.feed(
            Duration::from_millis(t),
            &Packet::new(n, cmd::ML_UPDATE, pl).encode(),
            &mut out,
        );
        replies(&out).remove(0)
    }

    #[test]
    fn init_update_keep_alive_watchdog() {
        let mut dev = Sm4Device::new();
        assert_eq!(
            update(&mut dev, 0, 1, 20.0).result(),
            Some(result::NOT_INITIALISED)
        );
        let mut out = vec![];
        dev.feed(
            Duration::ZERO,
            &Packet::new(2, cmd::ML_INIT, vec![1]).encode(),
            &mut out,
        );
        assert_eq!(replies(&out)[0].command, cmd::ML_INIT_ACK);
        let r = update(&mut dev, 0, 3, 20.0);
        assert_eq!(
            (r.number, r.command, r.result()),
            (3, cmd::ML_UPDATE_ACK, Some(0))
        );
        assert_eq!((dev.status().pw_us, dev.status().current_ma), (200, 20.0));
        dev.tick(Duration::from_millis(1999), &mut out);
        assert!(dev.status().stimulating);
        dev.tick(Duration::from_millis(2000), &mut out);
        assert!(!dev.status().stimulating);
        assert_eq!(dev.status().last_stop, "watchdog");
    }

    #[test]
    fn electrode_error_needs_15_ma() {
        let mut dev = Sm4Device::new();
        let mut out = vec![];
        dev.feed(
            Duration::ZERO,
            &Packet::new(0, cmd::ML_INIT, vec![1]).encode(),
            &mut out,
        );
        update(&mut dev, 0, 1, 10.0);
        dev.inject(Injection::Electrode, Duration::ZERO, &mut out);
        assert!(dev.status().stimulating, "not detectable at 10 mA");
        update(&mut dev, 1, 2, 20.0);
        assert!(!dev.status().stimulating);
        out.clear();
        dev.feed(
            Duration::from_millis(2),
            &Packet::new(3, cmd::ML_GET_CURRENT_DATA, vec![4]).encode(),
            &mut out,
        );
        let s = ChannelStates::parse(&replies(&out)[0].payload).unwrap();
        assert_eq!(s.states[0], ChannelState::ElectrodeError);
        assert_eq!(
            update(&mut dev, 3, 4, 20.0).result(),
            Some(result::ELECTRODE)
        );
    }
}
