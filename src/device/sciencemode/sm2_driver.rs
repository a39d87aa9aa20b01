//! RehaStim2 host driver: the ScienceMode 2 [`Dialect`] of the shared ScienceMode host
//! (`host.rs`).
//!
//! Session order: the device sends Init until acknowledged → InitAck (echoing its
//! packet number) → per trial InitChannelListMode (profile frequency and channel) →
//! StartChannelListMode on every tick (pulse width from the ILC, the profile's current)
//! → StopChannelListMode. While idle a Watchdog goes out every 500 ms — only from the
//! calls the control loop makes, so a stalled host lets the device's 1.2 s watchdog
//! stop stimulation. Acks are matched by packet number; transfer errors and missing
//! replies are retried a bounded number of times; a StimulationError (−1 kill switch,
//! −2 electrode, −3 module) stops the session with the device's reason.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::time::{Duration, Instant};

use super::host::{Dialect, HostConfig, Reply, ScienceMode, UpdateAck};
use super::link::{Incoming, Link, Pending, PortSettings, WireDecoder};
use super::sm2_codec::{
    self as codec, ChannelListInit, ChannelPulse, Decoder, Packet, cmd, stimulation_error_reason,
};
use super::sm2_idle::IdleKeepAlive;
use super::{MAX_PW_US, Protocol, StimParams};
use crate::device::{DeviceError, DeviceFault, DeviceInfo};

/// Driver tunables.
#[derive(Debug, Clone)]
pub struct Sm2Config {
    /// The device's maximum response time is 100 ms.
    pub ack_timeout: Duration,
    /// This many lost (or transfer-error) replies in a row raise a fault.
    pub max_lost_in_a_row: u32,
    /// A reply this late counts as lost (longer than `ack_timeout`, the wait before a
    /// resend, so a late reply to a first attempt still counts).
    pub lost_after: Duration,
    /// How often a command that needs its ack is sent before giving up.
    pub attempts: u32,
    /// How long `connect` waits for the device's Init (sent every 500 ms; a device
    /// that is already initialised sends it again after its 1.2 s watchdog).
    pub init_timeout: Duration,
    /// Watchdog period while idle (the device needs one at least every 1.2 s).
    pub watchdog_every: Duration,
    pub write_timeout: Duration,
}

impl Default for Sm2Config {
    fn default() -> Self {
        Self {
            ack_timeout: Duration::from_millis(100),
            max_lost_in_a_row: 5,
            lost_after: Duration::from_millis(250),
            attempts: 3,
            init_timeout: Duration::from_millis(2500),
            watchdog_every: Duration::from_millis(500),
            write_timeout: Duration::from_millis(20),
        }
    }
}

/// 460800 baud, 8E1, no flow control.
pub fn port_settings(write_timeout: Duration) -> PortSettings {
    PortSettings {
        baud: 460_800,
        parity: serialport::Parity::Even,
        stop_bits: serialport::StopBits::One,
        flow_control: serialport::FlowControl::None,
        write_timeout,
    }
}

struct Sm2Wire(Decoder);
impl WireDecoder for Sm2Wire {
    fn feed(&mut self, bytes: &[u8], out: &mut Vec<Incoming>) {
        self.0.push(bytes, |r| {
            if let Ok(p) = r {
                out.push(Incoming {
                    number: p.number,
                    command: p.command as u16,
                    data: p.data,
                })
            }
        });
    }
    fn corrupt_frames(&self) -> u64 {
        self.0.corrupt_frames()
    }
}

/// Link counters.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Sm2Stats {
    pub sent: u64,
    pub acked: u64,
    pub lost: u64,
    pub transfer_errors: u64,
    pub retries: u64,
    pub device_inits: u64,
    pub stimulation_errors: u64,
}

/// A RehaStim2 on a serial port.
pub type RehaStim2 = ScienceMode<Sm2>;

/// ScienceMode 2: what the RehaStim2 adds to the shared host.
pub struct Sm2 {
    cfg: Sm2Config,
    /// Dropped with the driver: stops the idle Watchdogs.
    _idle: IdleKeepAlive,
    device_version: Vec<u8>,
    /// GetStimulationMode's answer at connect (None: not answered).
    mode_at_connect: Option<u8>,
    /// What connect found and did (a channel list left running, stopped).
    connect_notes: Vec<String>,
    device_inits: u64,
    stimulation_errors: u64,
}

impl RehaStim2 {
    pub fn open(path: &str, params: StimParams) -> Result<Self, DeviceError> {
        Self::open_with(path, params, Sm2Config::default())
    }

    pub fn open_with(path: &str, params: StimParams, cfg: Sm2Config) -> Result<Self, DeviceError> {
        params
            .validate(Protocol::ScienceMode2)
            .map_err(|(f, m)| DeviceError::Protocol(format!("{f}: {m}")))?;
        let link = Link::open(
            path,
            port_settings(cfg.write_timeout),
            format!("rehastim2:{path}"),
            Sm2Wire(Decoder::new()),
        )?;
        let seq = Arc::new(AtomicU8::new(0));
        let on = Arc::new(AtomicBool::new(false));
        let idle = IdleKeepAlive::spawn(link.writer(), seq.clone(), on.clone(), cfg.watchdog_every);
        let host = HostConfig {
            ack_timeout: cfg.ack_timeout,
            max_lost_in_a_row: cfg.max_lost_in_a_row,
            lost_after: cfg.lost_after,
            attempts: cfg.attempts,
        };
        let dialect = Sm2 {
            cfg,
            _idle: idle,
            device_version: vec![],
            mode_at_connect: None,
            connect_notes: vec![],
            device_inits: 0,
            stimulation_errors: 0,
        };
        Ok(ScienceMode::new(link, params, host, seq, on, dialect))
    }

    pub fn stats(&self) -> Sm2Stats {
        Sm2Stats {
            sent: self.sent,
            acked: self.acks.acked,
            lost: self.acks.lost_total,
            transfer_errors: self.transfer_errors,
            retries: self.retries,
            device_inits: self.dialect.device_inits,
            stimulation_errors: self.dialect.stimulation_errors,
        }
    }

    /// A request with an 8-bit command and ack.
    fn request8(
        &mut self,
        command: u8,
        data: Vec<u8>,
        ack: u8,
        what: &str,
    ) -> Result<Vec<u8>, DeviceError> {
        self.request(command as u16, data, ack as u16, what)
    }

    /// GetStimulationMode, one attempt.
    fn mode(&mut self) -> Option<u8> {
        let ack = cmd::GET_STIMULATION_MODE_ACK as u16;
        let n = self
            .send(cmd::GET_STIMULATION_MODE as u16, vec![], Some((ack, None)))
            .ok()?;
        let deadline = Instant::now() + self.cfg.ack_timeout;
        let d = self.await_reply(&[n], ack, deadline)?;
        (d.first().map(|b| *b as i8) == Some(0))
            .then(|| d.get(1).copied())
            .flatten()
    }

    fn info_for(&self) -> DeviceInfo {
        let sm2 = &self.dialect;
        let mode = sm2
            .mode_at_connect
            .map(mode_name)
            .unwrap_or_else(|| "unknown".into());
        DeviceInfo {
            protocol: 2,
            n_channels: 8,
            hard_max_pw_us: MAX_PW_US,
            pulse_hz: self.params.frequency_hz.round() as u8,
            firmware: format!(
                "RehaStim2 ScienceMode 2 (version {:02X?}) · {} mA · {} Hz · channel {}",
                sm2.device_version,
                self.params.current_ma,
                self.params.frequency_hz,
                self.params.channel
            ),
            identity: vec![
                (
                    "sciencemode_version".into(),
                    format!("2 (Init version {:02X?})", sm2.device_version),
                ),
                ("stimulation_mode_at_connect".into(), mode),
            ],
            stopped_left_over: !sm2.connect_notes.is_empty(),
            notes: sm2.connect_notes.clone(),
        }
    }
}

/// The name of a GetStimulationMode answer.
fn mode_name(m: u8) -> String {
    match m {
        codec::mode::START => "start".into(),
        codec::mode::INITIALISED => "initialised".into(),
        codec::mode::STARTED => "started".into(),
        x => format!("{x}"),
    }
}

impl Dialect for Sm2 {
    const DEVICE: &'static str = "RehaStim2";
    const PROTOCOL: &'static str = "ScienceMode 2";
    const STOP: (u16, u16, &'static str) = (
        cmd::STOP_CHANNEL_LIST_MODE as u16,
        cmd::STOP_CHANNEL_LIST_MODE_ACK as u16,
        "StopChannelListMode",
    );

    /// An unchanged pulse width is repeated at the Watchdog period.
    fn repeat(&self) -> Option<Duration> {
        Some(self.cfg.watchdog_every)
    }

    fn next_number(seq: &AtomicU8) -> u8 {
        seq.fetch_add(1, Ordering::SeqCst)
    }

    fn encode(number: u8, command: u16, data: Vec<u8>) -> Vec<u8> {
        Packet::new(number, command as u8, data).encode()
    }

    fn unsolicited(d: &mut RehaStim2, p: &Incoming) -> bool {
        match p.command as u8 {
            cmd::INIT => {
                d.dialect.device_inits += 1;
                d.dialect.device_version = p.data.clone();
                // Acknowledge with the device's packet number; Init while stimulating
                // means the device reset (its watchdog expired).
                let _ = d
                    .link
                    .send(&Packet::new(p.number, cmd::INIT_ACK, vec![0]).encode());
                if d.output_on() {
                    d.output_lost(DeviceFault::Watchdog { detail: 1200 });
                }
            }
            cmd::STIMULATION_ERROR => {
                d.dialect.stimulation_errors += 1;
                let code = p.data.first().map(|b| *b as i8).unwrap_or(0);
                d.device_error(format!(
                    "stimulation error {code}: {}",
                    stimulation_error_reason(code)
                ));
            }
            cmd::UNKNOWN_COMMAND => {
                d.fault(DeviceFault::Other(format!(
                    "RehaStim2 does not know command {}",
                    p.data.first().copied().unwrap_or(0)
                )));
            }
            _ => return false,
        }
        true
    }

    fn on_reply(d: &mut RehaStim2, p: &Incoming, pend: Pending) {
        if p.command as u8 != cmd::START_CHANNEL_LIST_MODE_ACK {
            return;
        }
        let ack = match p.data.first().map(|b| *b as i8) {
            Some(0) => UpdateAck::Applied,
            Some(-1) | Some(-8) => UpdateAck::TransferError,
            Some(r) => {
                let why = match r {
                    -2 => "parameter error",
                    -3 => "wrong mode (channel list mode not initialised)",
                    _ => "unexpected result",
                };
                UpdateAck::Refused(format!("rejected the pulse update ({r}: {why})"))
            }
            None => return,
        };
        d.on_update_ack(ack, pend);
    }

    fn reply(data: &[u8], last: bool) -> Reply {
        match data.first().map(|b| *b as i8) {
            Some(-1) => Reply::TransferError,
            // Busy (InitChannelListMode) to the last attempt is the answer (the caller
            // names it).
            Some(-8) if !last => Reply::Busy,
            _ => Reply::Answer,
        }
    }

    /// No reply to StopChannelListMode within 100 ms: ask the mode; a stop already in
    /// effect needs no resend.
    fn in_effect_without_reply(d: &mut RehaStim2, command: u16) -> Option<bool> {
        (command == cmd::STOP_CHANNEL_LIST_MODE as u16)
            .then(|| d.mode().is_some_and(|m| m != codec::mode::STARTED))
    }

    fn connect(d: &mut RehaStim2) -> Result<DeviceInfo, DeviceError> {
        let init_timeout = d.dialect.cfg.init_timeout;
        let deadline = Instant::now() + init_timeout;
        let mut asked = false;
        let mut mode = None;
        loop {
            let got = d.link.wait(Duration::from_millis(50));
            d.link.check()?;
            let inits_before = d.dialect.device_inits;
            d.process(got);
            if d.dialect.device_inits > inits_before {
                break;
            }
            // An already initialised device (a previous host acked its Init) answers
            // GetStimulationMode instead.
            if !asked && Instant::now() + init_timeout / 2 > deadline {
                asked = true;
                mode = d.mode();
                if mode.is_some() {
                    break;
                }
            }
            if Instant::now() >= deadline {
                return Err(DeviceError::Timeout(format!(
                    "{}: no Init from the device within {} ms; is it a RehaStim2 (ScienceMode 2, 460800 baud 8E1) and switched on?",
                    d.name,
                    init_timeout.as_millis()
                )));
            }
        }
        // A device that sent Init is in start mode; one a previous host linked may still
        // run a channel list: ask (the protocol's GetStimulationMode) and stop it first.
        if mode.is_none() {
            mode = d.mode();
        }
        let mut notes = Vec::new();
        if let Some(m) = mode
            && m != codec::mode::START
        {
            d.request_stop()?;
            notes.push(format!(
                "found the channel list mode {}, left by an earlier session: stopped it (StopChannelListMode) before starting",
                mode_name(m)
            ));
        }
        d.dialect.connect_notes = notes;
        d.dialect.mode_at_connect = mode;
        Ok(d.info_for())
    }

    fn start_output(d: &mut RehaStim2) -> Result<(), DeviceError> {
        let init = ChannelListInit::single_channel(d.params.channel, d.params.frequency_hz);
        let (init_cmd, init_ack) = (cmd::INIT_CHANNEL_LIST_MODE, cmd::INIT_CHANNEL_LIST_MODE_ACK);
        let mut r = d.request8(init_cmd, init.data(), init_ack, "InitChannelListMode")?;
        if r.first().map(|b| *b as i8) == Some(-3) {
            // Wrong mode: a channel list is still running; stop it and initialise again.
            d.request_stop()?;
            r = d.request8(init_cmd, init.data(), init_ack, "InitChannelListMode")?;
        }
        match r.first().map(|b| *b as i8) {
            Some(0) => Ok(()),
            r => Err(DeviceError::Protocol(format!(
                "{}: InitChannelListMode at {} Hz, channel {} refused ({})",
                d.name,
                d.params.frequency_hz,
                d.params.channel,
                match r {
                    Some(-2) => "parameter error".to_string(),
                    Some(-8) => "busy".to_string(),
                    Some(x) => format!("result {x}"),
                    None => "empty ack".to_string(),
                }
            ))),
        }
    }

    /// StartChannelListMode; zero output is 0 mA (the device stretches short pulses
    /// to 20 µs).
    fn send_update(d: &mut RehaStim2, pw: u16) -> Result<(), DeviceError> {
        let pulse = if pw == 0 {
            ChannelPulse::single(0, 0)
        } else {
            ChannelPulse::single(pw.max(20), d.params.current_ma.round() as u8)
        };
        d.send(
            cmd::START_CHANNEL_LIST_MODE as u16,
            codec::start_data(&[pulse]),
            Some((
                cmd::START_CHANNEL_LIST_MODE_ACK as u16,
                Some(pulse.pulse_width_us),
            )),
        )
        .map(|_| ())
    }

    /// A Watchdog when nothing went out for its period.
    fn keep_alive(d: &mut RehaStim2) -> Result<(), DeviceError> {
        if d.last_sent.elapsed() >= d.dialect.cfg.watchdog_every {
            d.send(cmd::WATCHDOG as u16, vec![], None)?;
        }
        Ok(())
    }
}
