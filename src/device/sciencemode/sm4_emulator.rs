//! A RehaMove3 (ScienceMode 4, mid level) device with no I/O, as docs/STIMULATORS.md
//! describes: acks are command + 1 echoing the packet number with a result byte;
//! Ml_Update before Ml_Init is refused (7); after an Ml_Update the host must send
//! Ml_Get_Current_Data at least every 2 s or the device stops; a channel error
//! (electrode — detectable only at ≥ 15 mA —, timeout, low current) stops pulse
//! generation and shows in the channel states; Ml_Stop is always obeyed. The general
//! layer answers who it is (device id, firmware and ScienceMode version) and what it is
//! doing (stim status); Reset stops everything; a command it does not know gets
//! UnknownCommand with the packet number echoed.

use std::time::Duration;

use super::SM4_ELECTRODE_DETECT_MIN_MA;
use super::emu::{DeviceCore, EmuStatus, Injection};
use super::sm4_codec::{
    ChannelState, ChannelStates, Corrupt, Decoder, Packet, SELECT_CHANNEL_STATES, cmd,
    parse_ml_update, result,
};
use super::sm4_general::{
    ExtendedVersion, HighVoltage, StimStatus, StimStatusReply, Version, device_id_payload,
};

pub const KEEP_ALIVE: Duration = Duration::from_secs(2);
/// What the emulated device reports as its id (ten characters, so no host mistakes it
/// for a HASOMED serial number).
pub const DEVICE_ID: &str = "FESILC-EMU";
/// The firmware version it reports: fes-ilc's own.
pub const FIRMWARE: Version = Version::new(0, 1, 0);
/// The ScienceMode version it speaks.
pub const SCIENCEMODE: Version = Version::new(4, 0, 0);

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
        self.send(p.number, p.command + 1, payload, out);
    }

    fn send(&self, number: u8, command: u16, payload: Vec<u8>, out: &mut Vec<u8>) {
        if !self.muted {
            out.extend(Packet::new(number, command, payload).encode());
        }
    }

    fn stim_status(&self) -> StimStatusReply {
        let status = if !self.initialised {
            StimStatus::Uninitialised
        } else if self.pulses.iter().any(|p| p.is_some()) {
            StimStatus::MidLevelRunning
        } else {
            StimStatus::MidLevelInitialised
        };
        StimStatusReply {
            result: result::OK,
            status,
            // Ml_Init switches the high voltage on, Ml_Stop off.
            high_voltage: if self.initialised {
                HighVoltage::V150
            } else {
                HighVoltage::OFF
            },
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
            cmd::GET_VERSION_MAIN => {
                let (f, s) = (FIRMWARE, SCIENCEMODE);
                let v = vec![
                    0, f.major, f.minor, f.revision, s.major, s.minor, s.revision,
                ];
                self.ack(&p, v, out)
            }
            cmd::GET_DEVICE_ID => self.ack(&p, device_id_payload(result::OK, DEVICE_ID), out),
            cmd::GET_EXTENDED_VERSION => {
                let v = ExtendedVersion {
                    result: result::OK,
                    firmware: FIRMWARE,
                    sciencemode: SCIENCEMODE,
                    hash: 0,
                    hash_type: 0,
                    hash_valid: false,
                };
                self.ack(&p, v.payload(), out)
            }
            cmd::GET_STIM_STATUS => self.ack(&p, self.stim_status().payload(), out),
            cmd::RESET => {
                // Acknowledged, then the device restarts: output off, nothing initialised.
                self.ack(&p, vec![result::OK], out);
                self.off("reset");
                self.initialised = false;
                self.states = [ChannelState::Ok; 8];
                self.pending = None;
            }
            _ => self.send(
                p.number,
                cmd::UNKNOWN_COMMAND,
                vec![result::INVALID_COMMAND],
                out,
            ),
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

    fn ask(dev: &mut Sm4Device, n: u8, command: u16, payload: Vec<u8>) -> Packet {
        let mut out = vec![];
        dev.feed(
            Duration::ZERO,
            &Packet::new(n, command, payload).encode(),
            &mut out,
        );
        let mut r = replies(&out);
        assert_eq!(r.len(), 1, "{r:?}");
        r.remove(0)
    }

    #[test]
    fn general_layer_says_who_it_is_and_what_it_is_doing() {
        use super::super::sm4_general::{ExtendedVersion, StimStatusReply, parse_device_id};
        let mut dev = Sm4Device::new();
        let id = ask(&mut dev, 1, cmd::GET_DEVICE_ID, vec![]);
        assert_eq!((id.number, id.command), (1, cmd::GET_DEVICE_ID_ACK));
        assert_eq!(parse_device_id(&id.payload), Some((0, DEVICE_ID.into())));
        let v = ask(&mut dev, 2, cmd::GET_EXTENDED_VERSION, vec![]);
        let v = ExtendedVersion::parse(&v.payload).unwrap();
        assert_eq!((v.firmware, v.sciencemode), (FIRMWARE, SCIENCEMODE));

        let status = |dev: &mut Sm4Device| {
            let r = ask(dev, 3, cmd::GET_STIM_STATUS, vec![]);
            assert_eq!(r.command, cmd::GET_STIM_STATUS_ACK);
            StimStatusReply::parse(&r.payload).unwrap()
        };
        let s = status(&mut dev);
        assert_eq!(s.status, StimStatus::Uninitialised);
        assert!(!s.high_voltage.is_on());
        ask(&mut dev, 4, cmd::ML_INIT, vec![1]);
        let s = status(&mut dev);
        assert_eq!(s.status, StimStatus::MidLevelInitialised);
        assert!(s.high_voltage.is_on());
        update(&mut dev, 0, 5, 20.0);
        assert_eq!(status(&mut dev).status, StimStatus::MidLevelRunning);

        // Reset: acknowledged, then output off and nothing initialised.
        let r = ask(&mut dev, 6, cmd::RESET, vec![]);
        assert_eq!((r.command, r.result()), (cmd::RESET_ACK, Some(result::OK)));
        assert!(!dev.status().stimulating);
        assert_eq!(status(&mut dev).status, StimStatus::Uninitialised);

        // A command it does not know: UnknownCommand, packet number echoed.
        let r = ask(&mut dev, 7, 200, vec![]);
        assert_eq!(
            (r.number, r.command, r.result()),
            (7, cmd::UNKNOWN_COMMAND, Some(result::INVALID_COMMAND))
        );
    }
}
