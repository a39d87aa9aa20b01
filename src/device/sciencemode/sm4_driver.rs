//! RehaMove3 / P24 host driver (ScienceMode 4, mid level) behind the [`Stimulator`]
//! trait.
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

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::{Duration, Instant};

use super::link::{AckTracker, Incoming, Link, Pending, PortSettings, WireDecoder};
use super::sm4_codec::{
    self as codec, ChannelConfig, ChannelState, ChannelStates, Decoder, Packet, cmd, result,
};
use super::sm4_general::{ExtendedVersion, StimStatus, StimStatusReply, parse_device_id};
use super::{MAX_PW_US, Protocol, StimParams};
use crate::device::{
    ArmSettings, DeviceError, DeviceFault, DeviceInfo, OutputState, Stimulator, StopHandle,
};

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

fn stop_frame(seq: &AtomicU8) -> Vec<u8> {
    Packet::new(next_number(seq), cmd::ML_STOP, vec![]).encode()
}

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Sm4Stats {
    pub sent: u64,
    pub updates: u64,
    pub current_data: u64,
    pub transfer_errors: u64,
    pub retries: u64,
}

pub struct RehaMove3 {
    link: Link,
    name: String,
    cfg: Sm4Config,
    params: StimParams,
    seq: Arc<AtomicU8>,
    acks: AckTracker,
    info: Option<DeviceInfo>,
    initialised: bool,
    armed_max_us: u16,
    /// When the last Ml_Update went out and its pulse width (None: resend).
    last_update: Option<(Instant, u16)>,
    last_current_data: Instant,
    applied: u16,
    state: OutputState,
    faults: VecDeque<DeviceFault>,
    lost_reported: bool,
    disconnect_reported: bool,
    transfer_in_a_row: u32,
    stats: Sm4Stats,
}

impl RehaMove3 {
    pub fn open(path: &str, params: StimParams) -> Result<Self, DeviceError> {
        Self::open_with(path, params, Sm4Config::default())
    }

    pub fn open_with(path: &str, params: StimParams, cfg: Sm4Config) -> Result<Self, DeviceError> {
        params
            .validate(Protocol::ScienceMode4)
            .map_err(|(f, m)| DeviceError::Protocol(format!("{f}: {m}")))?;
        let name = format!("rehamove:{path}");
        let link = Link::open(
            path,
            port_settings(cfg.write_timeout),
            name.clone(),
            Sm4Wire(Decoder::new()),
        )?;
        Ok(Self {
            link,
            name,
            cfg,
            params,
            seq: Arc::new(AtomicU8::new(0)),
            acks: AckTracker::default(),
            info: None,
            initialised: false,
            armed_max_us: 0,
            last_update: None,
            last_current_data: Instant::now(),
            applied: 0,
            state: OutputState::Idle,
            faults: VecDeque::new(),
            lost_reported: false,
            disconnect_reported: false,
            transfer_in_a_row: 0,
            stats: Sm4Stats::default(),
        })
    }

    pub fn stats(&self) -> Sm4Stats {
        self.stats.clone()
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

    fn send(
        &mut self,
        command: u16,
        payload: Vec<u8>,
        ack: Option<(u16, Option<u16>)>,
    ) -> Result<u8, DeviceError> {
        let n = next_number(&self.seq);
        self.link.send(&Packet::new(n, command, payload).encode())?;
        self.stats.sent += 1;
        if let Some((a, pw)) = ack {
            self.acks.sent(Pending {
                number: n,
                ack: a,
                sent: Instant::now(),
                pw_us: pw,
            });
        }
        Ok(n)
    }

    fn fault(&mut self, f: DeviceFault) {
        if self.faults.len() < 64 {
            self.faults.push_back(f);
        }
    }

    fn stop_output(&mut self) {
        self.initialised = false;
        self.applied = 0;
        self.state = OutputState::Faulted;
    }

    fn device_error(&mut self, what: String) {
        self.stop_output();
        self.fault(DeviceFault::Other(format!("RehaMove3 {what}")));
    }

    fn process(&mut self, packets: Vec<Incoming>) -> Vec<(u8, u16, Vec<u8>)> {
        let mut matched = vec![];
        for p in packets {
            let Some(pend) = self.acks.matched(p.number, p.command) else {
                continue;
            };
            let res = p.data.first().copied();
            match p.command {
                cmd::ML_UPDATE_ACK => match res {
                    Some(result::OK) => {
                        self.transfer_in_a_row = 0;
                        if self.initialised {
                            self.applied = pend.pw_us.unwrap_or(0);
                        }
                    }
                    Some(result::TRANSFER) => {
                        self.stats.transfer_errors += 1;
                        self.transfer_in_a_row += 1;
                        self.last_update = None; // resent on the next tick
                        if self.transfer_in_a_row == self.cfg.max_lost_in_a_row {
                            let n = self.transfer_in_a_row;
                            self.fault(DeviceFault::Other(format!(
                                "RehaMove3: {n} transfer errors in a row"
                            )));
                        }
                    }
                    Some(r) if self.initialised => {
                        self.device_error(format!(
                            "rejected the pulse update: {}",
                            codec::result_reason(r)
                        ));
                    }
                    _ => {}
                },
                cmd::ML_GET_CURRENT_DATA_ACK => {
                    if let Some(s) = ChannelStates::parse(&p.data) {
                        let ch = (self.params.channel - 1) as usize;
                        let st = s.states[ch];
                        if s.result == result::TRANSFER {
                            self.stats.transfer_errors += 1;
                        } else if st != ChannelState::Ok && self.initialised {
                            self.device_error(format!(
                                "channel {}: {}",
                                self.params.channel,
                                st.reason()
                            ));
                        } else if s.result != result::OK && self.initialised {
                            self.device_error(format!(
                                "channel data: {}",
                                codec::result_reason(s.result)
                            ));
                        }
                    } else if let Some(r) = res
                        && r != result::OK
                        && r != result::TRANSFER
                        && self.initialised
                    {
                        self.device_error(format!("channel data: {}", codec::result_reason(r)));
                    }
                }
                _ => {}
            }
            matched.push((p.number, p.command, p.data));
        }
        self.acks.sweep(Instant::now(), self.cfg.lost_after);
        if self.acks.lost_in_a_row >= self.cfg.max_lost_in_a_row && !self.lost_reported {
            self.lost_reported = true;
            let n = self.acks.lost_in_a_row;
            self.fault(DeviceFault::LostAcks { in_a_row: n });
        }
        matched
    }

    fn poll(&mut self) {
        let got = self.link.take();
        self.process(got);
    }

    fn request(&mut self, command: u16, payload: Vec<u8>, what: &str) -> Result<u8, DeviceError> {
        let ack = command + 1;
        let mut sent = Vec::new();
        for attempt in 0..self.cfg.attempts.max(1) {
            if attempt > 0 {
                self.stats.retries += 1;
            }
            let n = self.send(command, payload.clone(), Some((ack, None)))?;
            sent.push(n);
            let deadline = Instant::now() + self.cfg.ack_timeout;
            let mut reply = None;
            while reply.is_none() && Instant::now() < deadline {
                let got = self
                    .link
                    .wait(deadline.saturating_duration_since(Instant::now()));
                self.link.check()?;
                reply = self
                    .process(got)
                    .into_iter()
                    .find(|(num, c, _)| sent.contains(num) && *c == ack)
                    .map(|(_, _, d)| d.first().copied().unwrap_or(result::OK));
            }
            match reply {
                Some(result::TRANSFER) => self.stats.transfer_errors += 1,
                Some(r) => {
                    self.acks.lost_in_a_row = 0;
                    self.lost_reported = false;
                    return Ok(r);
                }
                None => {}
            }
        }
        Err(DeviceError::Timeout(format!(
            "{}: no valid reply to {what} after {} attempts of {} ms; is it a RehaMove3/P24 (ScienceMode 4)?",
            self.name,
            self.cfg.attempts,
            self.cfg.ack_timeout.as_millis()
        )))
    }

    /// One general-layer request, asked once and waited for at most
    /// `general_timeout`: the payload of its ack, or None when the device stays silent,
    /// answers UnknownCommand or a GeneralError (the general layer is optional here; the
    /// mid level is what stimulates).
    fn general(&mut self, command: u16) -> Result<Option<Vec<u8>>, DeviceError> {
        let n = self.send(command, vec![], None)?;
        let ack = command + 1;
        let deadline = Instant::now() + self.cfg.general_timeout;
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
        self.request(stop, vec![], what)?;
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
        self.last_current_data = Instant::now();
        self.stats.current_data += 1;
        self.send(
            cmd::ML_GET_CURRENT_DATA,
            vec![codec::SELECT_CHANNEL_STATES],
            Some((cmd::ML_GET_CURRENT_DATA_ACK, None)),
        )
        .map(|_| ())
    }
}

impl Stimulator for RehaMove3 {
    fn connect(&mut self) -> Result<DeviceInfo, DeviceError> {
        if let Some(i) = &self.info {
            return Ok(i.clone());
        }
        self.poll();
        let mut notes = Vec::new();
        let status = self.clean_start(&mut notes)?;
        // clean_start notes only what it stopped.
        let stopped_left_over = !notes.is_empty();
        let id = self
            .general(cmd::GET_DEVICE_ID)?
            .and_then(|p| parse_device_id(&p))
            .filter(|(r, id)| *r == result::OK && !id.is_empty())
            .map(|(_, id)| id);
        let version = self
            .general(cmd::GET_EXTENDED_VERSION)?
            .and_then(|p| ExtendedVersion::parse(&p))
            .filter(|v| v.result == result::OK);
        if let Some(v) = version
            && v.sciencemode.major != 4
        {
            return Err(DeviceError::Protocol(format!(
                "{}: the device reports ScienceMode {} (firmware {}); fes-ilc drives ScienceMode 4 (RehaMove3, P24) only",
                self.name, v.sciencemode, v.firmware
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
            pulse_hz: self.params.frequency_hz.round() as u8,
            firmware: format!(
                "RehaMove3 id {} · firmware {} · ScienceMode {} mid level · {} mA · {} Hz · channel {}",
                id.unwrap_or_else(unknown),
                version
                    .map(|v| v.firmware.to_string())
                    .unwrap_or_else(unknown),
                version
                    .map(|v| v.sciencemode.to_string())
                    .unwrap_or_else(|| "4".into()),
                self.params.current_ma,
                self.params.frequency_hz,
                self.params.channel
            ),
            stopped_left_over,
            identity,
            notes,
        };
        self.info = Some(info.clone());
        Ok(info)
    }

    fn arm(&mut self, settings: ArmSettings) -> Result<(), DeviceError> {
        if self.info.is_none() {
            return Err(DeviceError::Protocol(format!(
                "{}: arm before connect",
                self.name
            )));
        }
        self.poll();
        self.acks.clear();
        self.lost_reported = false;
        self.transfer_in_a_row = 0;
        let r = self.request(cmd::ML_INIT, vec![1], "Ml_Init")?;
        if r != result::OK {
            return Err(DeviceError::Protocol(format!(
                "{}: Ml_Init refused: {}",
                self.name,
                codec::result_reason(r)
            )));
        }
        self.initialised = true;
        self.last_update = None;
        self.armed_max_us = settings.max_pw_us.min(MAX_PW_US);
        self.state = OutputState::Armed;
        Ok(())
    }

    fn set_pulse_width(&mut self, pw_us: u16) -> Result<(), DeviceError> {
        self.poll();
        self.link.check()?;
        if !self.initialised {
            return Ok(());
        }
        let pw = pw_us.min(self.armed_max_us);
        // A changed pulse width at most once per pulse period (≥ 25 ms), a drop to
        // zero at once; the channel-state reads keep the device alive meanwhile.
        let every = Duration::from_secs_f64((1.0 / self.params.frequency_hz).max(0.025));
        let due = match self.last_update {
            None => true,
            Some((t, sent)) => (pw == 0 && sent != 0) || (pw != sent && t.elapsed() >= every),
        };
        if due {
            let pulse = self.pulse(pw);
            debug_assert!(pulse.net_charge().abs() < 1e-9);
            let ch = self.params.channel - 1;
            self.send(
                cmd::ML_UPDATE,
                codec::ml_update_payload(&[(ch, pulse)]),
                Some((cmd::ML_UPDATE_ACK, Some(pw))),
            )?;
            self.stats.updates += 1;
            self.last_update = Some((Instant::now(), pw));
        }
        if self.last_current_data.elapsed() >= self.cfg.current_data_every {
            self.send_current_data()?;
        }
        Ok(())
    }

    fn keep_alive(&mut self) -> Result<(), DeviceError> {
        self.poll();
        self.link.check()?;
        if self.initialised && self.last_current_data.elapsed() >= self.cfg.current_data_every {
            self.send_current_data()?;
        }
        Ok(())
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        self.initialised = false;
        self.applied = 0;
        self.last_update = None;
        if self.state == OutputState::Armed {
            self.state = OutputState::Idle;
        }
        self.poll();
        self.request(cmd::ML_STOP, vec![], "Ml_Stop").map(|_| ())
    }

    fn applied_pw_us(&self) -> u16 {
        self.applied
    }

    fn output_state(&self) -> OutputState {
        self.state
    }

    fn take_fault(&mut self) -> Option<DeviceFault> {
        self.poll();
        if let Some(f) = self.faults.pop_front() {
            return Some(f);
        }
        if let Some(why) = self.link.disconnected()
            && !self.disconnect_reported
        {
            self.disconnect_reported = true;
            self.initialised = false;
            self.applied = 0;
            return Some(DeviceFault::Disconnected(why));
        }
        None
    }

    fn stop_handle(&self) -> StopHandle {
        super::link::stop_handle(self.link.writer(), self.seq.clone(), stop_frame)
    }

    fn describe(&self) -> String {
        format!(
            "{} (RehaMove3, ScienceMode 4, {} mA, {} Hz, channel {})",
            self.name, self.params.current_ma, self.params.frequency_hz, self.params.channel
        )
    }
}

impl Drop for RehaMove3 {
    fn drop(&mut self) {
        let _ = self.link.send(&stop_frame(&self.seq));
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
