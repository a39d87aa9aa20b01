//! RehaMove3 / P24 host driver: the ScienceMode 4 mid-level [`Dialect`] of the shared
//! ScienceMode host (`host.rs`).
//!
//! `connect` asks the general layer first: the stim status (a mid level an earlier
//! session left initialised or running is stopped before anything else), the device id
//! and the firmware / ScienceMode version. Each is asked once with a short bounded wait:
//! a device that does not answer them (or answers UnknownCommand) is still driven, its
//! id and firmware shown as unknown, with an Ml_Stop round trip proving the link; only
//! a device that reports a ScienceMode version other than 4 is refused. Each trial `arm`
//! sends Ml_Init (stop all channels on error), `set_pulse_width` an Ml_Update with a
//! charge-balanced biphasic pulse (+I, 100 µs gap, −I) whenever the pulse width
//! changes, and Ml_Get_Current_Data every 100 ms as the keep-alive and to read the
//! channel states: an electrode, timeout or low-current error stops the session with
//! the device's reason. The keep-alive goes out only from the control loop's own calls,
//! so a stalled host lets the device stop after 2 s. `stop` and every stop handle send
//! Ml_Stop.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::time::{Duration, Instant};

use super::host::{Dialect, HostConfig, Reply, ScienceMode, UpdateAck};
use super::link::{Incoming, Link, Pending, PortSettings, WireDecoder};
use super::sm4_codec::{
    self as codec, ChannelConfig, ChannelState, ChannelStates, Decoder, Packet, cmd, result,
};
use super::sm4_general::{ExtendedVersion, StimStatus, StimStatusReply, parse_device_id};
use super::{MAX_PW_US, Protocol, StimParams};
use crate::device::{DeviceError, DeviceInfo};

/// The zero-current gap between the two phases (µs).
pub const INTER_PHASE_US: u16 = 100;

#[derive(Debug, Clone)]
pub struct Sm4Config {
    pub ack_timeout: Duration,
    pub max_lost_in_a_row: u32,
    /// A reply this late counts as lost (longer than `ack_timeout`, the wait before a
    /// resend, so a late reply to a first attempt still counts).
    pub lost_after: Duration,
    pub attempts: u32,
    /// Channel-state read / keep-alive period while stimulating (device limit 2 s).
    pub current_data_every: Duration,
    pub write_timeout: Duration,
    /// How long connect waits for each general-layer answer (asked once: a device
    /// that does not answer is driven all the same).
    pub general_timeout: Duration,
}

impl Default for Sm4Config {
    fn default() -> Self {
        Self {
            ack_timeout: Duration::from_millis(100),
            max_lost_in_a_row: 5,
            lost_after: Duration::from_millis(250),
            attempts: 3,
            current_data_every: Duration::from_millis(100),
            write_timeout: Duration::from_millis(20),
            general_timeout: Duration::from_millis(150),
        }
    }
}

/// 3 000 000 baud, 8N2, RTS/CTS.
pub fn port_settings(write_timeout: Duration) -> PortSettings {
    PortSettings {
        baud: 3_000_000,
        parity: serialport::Parity::None,
        stop_bits: serialport::StopBits::Two,
        flow_control: serialport::FlowControl::Hardware,
        write_timeout,
    }
}

struct Sm4Wire(Decoder);
impl WireDecoder for Sm4Wire {
    fn feed(&mut self, bytes: &[u8], out: &mut Vec<Incoming>) {
        self.0.push(bytes, |r| {
            if let Ok(p) = r {
                out.push(Incoming {
                    number: p.number,
                    command: p.command,
                    data: p.payload,
                })
            }
        });
    }
    fn corrupt_frames(&self) -> u64 {
        self.0.corrupt_frames()
    }
}

/// Next host packet number 0–63, skipping 60 (its header byte would be 0xF0: every
/// other number needs no stuffing in the header, whichever way a receiver reads it).
fn next_number(seq: &AtomicU8) -> u8 {
    let mut n = 0;
    let _ = seq.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |cur| {
        n = cur % 64;
        let mut next = (n + 1) % 64;
        if next == 60 {
            next = 61;
        }
        Some(next)
    });
    n
}

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Sm4Stats {
    pub sent: u64,
    pub updates: u64,
    pub current_data: u64,
    pub transfer_errors: u64,
    pub retries: u64,
}

/// A RehaMove3 / P24 on a serial port.
pub type RehaMove3 = ScienceMode<Sm4>;

/// ScienceMode 4 mid level: what the RehaMove3 adds to the shared host.
pub struct Sm4 {
    cfg: Sm4Config,
    last_current_data: Instant,
    updates: u64,
    current_data: u64,
}

impl RehaMove3 {
    pub fn open(path: &str, params: StimParams) -> Result<Self, DeviceError> {
        Self::open_with(path, params, Sm4Config::default())
    }

    pub fn open_with(path: &str, params: StimParams, cfg: Sm4Config) -> Result<Self, DeviceError> {
        params
            .validate(Protocol::ScienceMode4)
            .map_err(|(f, m)| DeviceError::Protocol(format!("{f}: {m}")))?;
        let link = Link::open(
            path,
            port_settings(cfg.write_timeout),
            format!("rehamove:{path}"),
            Sm4Wire(Decoder::new()),
        )?;
        let host = HostConfig {
            ack_timeout: cfg.ack_timeout,
            max_lost_in_a_row: cfg.max_lost_in_a_row,
            lost_after: cfg.lost_after,
            attempts: cfg.attempts,
        };
        let dialect = Sm4 {
            cfg,
            last_current_data: Instant::now(),
            updates: 0,
            current_data: 0,
        };
        let seq = Arc::new(AtomicU8::new(0));
        let on = Arc::new(AtomicBool::new(false));
        Ok(ScienceMode::new(link, params, host, seq, on, dialect))
    }

    pub fn stats(&self) -> Sm4Stats {
        Sm4Stats {
            sent: self.sent,
            updates: self.dialect.updates,
            current_data: self.dialect.current_data,
            transfer_errors: self.transfer_errors,
            retries: self.retries,
        }
    }

    /// The pulse for `pw_us` at the profile's current on the profile's channel.
    pub fn pulse(&self, pw_us: u16) -> ChannelConfig {
        let current = if pw_us == 0 {
            0.0
        } else {
            self.params.current_ma
        };
        ChannelConfig::biphasic(
            current,
            pw_us.max(10),
            INTER_PHASE_US,
            1000.0 / self.params.frequency_hz,
        )
    }

    /// One general-layer request, asked once and waited for at most
    /// `general_timeout`: the payload of its ack, or None when the device stays silent,
    /// answers UnknownCommand or a GeneralError (the general layer is optional here; the
    /// mid level is what stimulates).
    fn general(&mut self, command: u16) -> Result<Option<Vec<u8>>, DeviceError> {
        let n = self.send(command, vec![], None)?;
        let ack = command + 1;
        let deadline = Instant::now() + self.dialect.cfg.general_timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            let got = self.link.wait(left);
            self.link.check()?;
            let mut answer = None;
            let mut others = Vec::new();
            for p in got {
                if p.number == n && p.command == ack {
                    answer = Some(Some(p.data));
                } else if (p.number == n && p.command == cmd::UNKNOWN_COMMAND)
                    || p.command == cmd::GENERAL_ERROR
                {
                    answer = Some(None);
                } else {
                    others.push(p);
                }
            }
            self.process(others);
            if let Some(a) = answer {
                return Ok(a);
            }
        }
    }

    /// The stim status, stopping a level an earlier session left behind; an Ml_Stop
    /// round trip when the device will not say (it proves the link either way).
    fn clean_start(&mut self, notes: &mut Vec<String>) -> Result<Option<StimStatus>, DeviceError> {
        let status = self
            .general(cmd::GET_STIM_STATUS)?
            .and_then(|p| StimStatusReply::parse(&p))
            .filter(|s| s.result == result::OK);
        let (stop, what) = match status.map(|s| s.status) {
            Some(StimStatus::Uninitialised) => return Ok(Some(StimStatus::Uninitialised)),
            Some(StimStatus::LowLevelInitialised) => (cmd::LL_STOP, "Ll_Stop"),
            _ => (cmd::ML_STOP, "Ml_Stop"),
        };
        self.request(stop, vec![], stop + 1, what)?;
        if let Some(s) = status
            && matches!(
                s.status,
                StimStatus::LowLevelInitialised
                    | StimStatus::MidLevelInitialised
                    | StimStatus::MidLevelRunning
            )
        {
            let after = self
                .general(cmd::GET_STIM_STATUS)?
                .and_then(|p| StimStatusReply::parse(&p));
            if let Some(a) = after
                && a.status == StimStatus::MidLevelRunning
            {
                return Err(DeviceError::Protocol(format!(
                    "{}: found {} ({}) and sent {what}, but the device still reports {}; switch it off and on",
                    self.name,
                    s.status.describe(),
                    s.high_voltage.describe(),
                    a.status.describe()
                )));
            }
            notes.push(format!(
                "found {} ({}), left by an earlier session: stopped it ({what}) before starting",
                s.status.describe(),
                s.high_voltage.describe()
            ));
        }
        Ok(status.map(|s| s.status))
    }

    fn send_current_data(&mut self) -> Result<(), DeviceError> {
        self.dialect.last_current_data = Instant::now();
        self.dialect.current_data += 1;
        self.send(
            cmd::ML_GET_CURRENT_DATA,
            vec![codec::SELECT_CHANNEL_STATES],
            Some((cmd::ML_GET_CURRENT_DATA_ACK, None)),
        )
        .map(|_| ())
    }

    /// The channel states (Ml_Get_Current_Data's ack): an electrode, timeout or
    /// low-current error on the profile's channel stops the output.
    fn on_channel_states(&mut self, data: &[u8]) {
        let on = self.output_on();
        if let Some(s) = ChannelStates::parse(data) {
            let st = s.states[(self.params.channel - 1) as usize];
            if s.result == result::TRANSFER {
                self.transfer_errors += 1;
            } else if st != ChannelState::Ok && on {
                let ch = self.params.channel;
                self.device_error(format!("channel {ch}: {}", st.reason()));
            } else if s.result != result::OK && on {
                self.device_error(format!("channel data: {}", codec::result_reason(s.result)));
            }
        } else if let Some(r) = data.first().copied()
            && r != result::OK
            && r != result::TRANSFER
            && on
        {
            self.device_error(format!("channel data: {}", codec::result_reason(r)));
        }
    }
}

impl Dialect for Sm4 {
    const DEVICE: &'static str = "RehaMove3";
    const PROTOCOL: &'static str = "ScienceMode 4";
    const STOP: (u16, u16, &'static str) = (cmd::ML_STOP, cmd::ML_STOP + 1, "Ml_Stop");

    /// The channel-state reads keep the device alive; an unchanged width is not resent.
    fn repeat(&self) -> Option<Duration> {
        None
    }

    fn next_number(seq: &AtomicU8) -> u8 {
        next_number(seq)
    }

    fn encode(number: u8, command: u16, data: Vec<u8>) -> Vec<u8> {
        Packet::new(number, command, data).encode()
    }

    fn on_reply(d: &mut RehaMove3, p: &Incoming, pend: Pending) {
        match p.command {
            cmd::ML_UPDATE_ACK => {
                let ack = match p.data.first().copied() {
                    Some(result::OK) => UpdateAck::Applied,
                    Some(result::TRANSFER) => UpdateAck::TransferError,
                    Some(r) => UpdateAck::Refused(format!(
                        "rejected the pulse update: {}",
                        codec::result_reason(r)
                    )),
                    None => return,
                };
                d.on_update_ack(ack, pend);
            }
            cmd::ML_GET_CURRENT_DATA_ACK => d.on_channel_states(&p.data),
            _ => {}
        }
    }

    fn reply(data: &[u8], _last: bool) -> Reply {
        match data.first().copied() {
            Some(result::TRANSFER) => Reply::TransferError,
            _ => Reply::Answer,
        }
    }

    fn connect(d: &mut RehaMove3) -> Result<DeviceInfo, DeviceError> {
        d.poll();
        let mut notes = Vec::new();
        let status = d.clean_start(&mut notes)?;
        // clean_start notes only what it stopped.
        let stopped_left_over = !notes.is_empty();
        let id = d
            .general(cmd::GET_DEVICE_ID)?
            .and_then(|p| parse_device_id(&p))
            .filter(|(r, id)| *r == result::OK && !id.is_empty())
            .map(|(_, id)| id);
        let version = d
            .general(cmd::GET_EXTENDED_VERSION)?
            .and_then(|p| ExtendedVersion::parse(&p))
            .filter(|v| v.result == result::OK);
        if let Some(v) = version
            && v.sciencemode.major != 4
        {
            return Err(DeviceError::Protocol(format!(
                "{}: the device reports ScienceMode {} (firmware {}); fes-ilc drives ScienceMode 4 (RehaMove3, P24) only",
                d.name, v.sciencemode, v.firmware
            )));
        }
        let unknown = || "unknown".to_string();
        if id.is_none() {
            notes.push("device id unknown (the device did not answer GetDeviceId)".into());
        }
        if version.is_none() {
            notes.push("firmware unknown (the device did not answer GetExtendedVersion)".into());
        }
        let mut identity = vec![
            ("device_id".to_string(), id.clone().unwrap_or_else(unknown)),
            (
                "firmware".to_string(),
                version
                    .map(|v| v.firmware.to_string())
                    .unwrap_or_else(unknown),
            ),
            (
                "sciencemode_version".to_string(),
                version
                    .map(|v| v.sciencemode.to_string())
                    .unwrap_or_else(unknown),
            ),
            (
                "stim_status_at_connect".to_string(),
                status.map(|s| s.describe()).unwrap_or_else(unknown),
            ),
        ];
        if let Some(v) = version
            && v.hash_valid
        {
            identity.push(("firmware_hash".into(), format!("{:08x}", v.hash)));
        }
        let info = DeviceInfo {
            protocol: 4,
            n_channels: 8,
            hard_max_pw_us: MAX_PW_US,
            pulse_hz: d.params.frequency_hz.round() as u8,
            firmware: format!(
                "RehaMove3 id {} · firmware {} · ScienceMode {} mid level · {} mA · {} Hz · channel {}",
                id.unwrap_or_else(unknown),
                version
                    .map(|v| v.firmware.to_string())
                    .unwrap_or_else(unknown),
                version
                    .map(|v| v.sciencemode.to_string())
                    .unwrap_or_else(|| "4".into()),
                d.params.current_ma,
                d.params.frequency_hz,
                d.params.channel
            ),
            stopped_left_over,
            identity,
            notes,
        };
        Ok(info)
    }

    /// Ml_Init (stop all channels on error).
    fn start_output(d: &mut RehaMove3) -> Result<(), DeviceError> {
        let r = d.request(cmd::ML_INIT, vec![1], cmd::ML_INIT + 1, "Ml_Init")?;
        let r = r.first().copied().unwrap_or(result::OK);
        if r != result::OK {
            return Err(DeviceError::Protocol(format!(
                "{}: Ml_Init refused: {}",
                d.name,
                codec::result_reason(r)
            )));
        }
        Ok(())
    }

    /// Ml_Update with a charge-balanced biphasic pulse.
    fn send_update(d: &mut RehaMove3, pw: u16) -> Result<(), DeviceError> {
        let pulse = d.pulse(pw);
        debug_assert!(pulse.net_charge().abs() < 1e-9);
        let ch = d.params.channel - 1;
        d.send(
            cmd::ML_UPDATE,
            codec::ml_update_payload(&[(ch, pulse)]),
            Some((cmd::ML_UPDATE_ACK, Some(pw))),
        )?;
        d.dialect.updates += 1;
        Ok(())
    }

    fn after_update(d: &mut RehaMove3) -> Result<(), DeviceError> {
        if d.dialect.last_current_data.elapsed() >= d.dialect.cfg.current_data_every {
            d.send_current_data()?;
        }
        Ok(())
    }

    /// Ml_Get_Current_Data every 100 ms while the mid level runs.
    fn keep_alive(d: &mut RehaMove3) -> Result<(), DeviceError> {
        if d.output_on() {
            Self::after_update(d)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packet_numbers_skip_60_and_wrap() {
        let seq = AtomicU8::new(58);
        let got: Vec<u8> = (0..5).map(|_| next_number(&seq)).collect();
        assert_eq!(got, vec![58, 59, 61, 62, 63]);
        assert_eq!(next_number(&seq), 0);
    }
}
