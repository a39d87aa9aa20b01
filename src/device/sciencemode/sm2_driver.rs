//! RehaStim2 host driver (ScienceMode 2) behind the [`Stimulator`] trait.
//!
//! Session order: the device sends Init until acknowledged → InitAck (echoing its
//! packet number) → per trial InitChannelListMode (profile frequency and channel) →
//! StartChannelListMode on every tick (pulse width from the ILC, the profile's current)
//! → StopChannelListMode. While idle a Watchdog goes out every 500 ms — only from the
//! calls the control loop makes, so a stalled host lets the device's 1.2 s watchdog
//! stop stimulation. Acks are matched by packet number; transfer errors and missing
//! replies are retried a bounded number of times; a StimulationError (−1 kill switch,
//! −2 electrode, −3 module) stops the session with the device's reason.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::{Duration, Instant};

use super::link::{AckTracker, Incoming, Link, Pending, PortSettings, WireDecoder};
use super::sm2_codec::{
    self as codec, ChannelListInit, ChannelPulse, Decoder, Packet, cmd, stimulation_error_reason,
};
use super::sm2_idle::IdleKeepAlive;
use super::{MAX_PW_US, Protocol, StimParams};
use crate::device::{
    ArmSettings, DeviceError, DeviceFault, DeviceInfo, OutputState, Stimulator, StopHandle,
};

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

pub struct RehaStim2 {
    link: Link,
    name: String,
    cfg: Sm2Config,
    params: StimParams,
    seq: Arc<AtomicU8>,
    acks: AckTracker,
    info: Option<DeviceInfo>,
    /// Channel list mode initialised or started on the device (as far as we know).
    stimulating: bool,
    armed_max_us: u16,
    applied: u16,
    state: OutputState,
    faults: VecDeque<DeviceFault>,
    last_sent: Instant,
    transfer_in_a_row: u32,
    lost_reported: bool,
    disconnect_reported: bool,
    device_version: Vec<u8>,
    /// GetStimulationMode's answer at connect (None: not answered).
    mode_at_connect: Option<u8>,
    /// What connect found and did (a channel list left running, stopped).
    connect_notes: Vec<String>,
    stats: Sm2Stats,
    idle: IdleKeepAlive,
    /// When the last StartChannelListMode went out and its pulse width (None: resend).
    last_update: Option<(Instant, u16)>,
    /// Acks matched while waiting for another reply (a late StopChannelListModeAck
    /// arriving while GetStimulationMode is asked), kept for the request they answer.
    replies: VecDeque<(u8, u8, Vec<u8>)>,
}

impl RehaStim2 {
    pub fn open(path: &str, params: StimParams) -> Result<Self, DeviceError> {
        Self::open_with(path, params, Sm2Config::default())
    }

    pub fn open_with(path: &str, params: StimParams, cfg: Sm2Config) -> Result<Self, DeviceError> {
        params
            .validate(Protocol::ScienceMode2)
            .map_err(|(f, m)| DeviceError::Protocol(format!("{f}: {m}")))?;
        let name = format!("rehastim2:{path}");
        let link = Link::open(
            path,
            port_settings(cfg.write_timeout),
            name.clone(),
            Sm2Wire(Decoder::new()),
        )?;
        let seq = Arc::new(AtomicU8::new(0));
        let idle = IdleKeepAlive::spawn(link.writer(), seq.clone(), cfg.watchdog_every);
        Ok(Self {
            idle,
            link,
            name,
            cfg,
            params,
            seq,
            acks: AckTracker::default(),
            info: None,
            stimulating: false,
            armed_max_us: 0,
            applied: 0,
            state: OutputState::Idle,
            faults: VecDeque::new(),
            last_sent: Instant::now(),
            transfer_in_a_row: 0,
            lost_reported: false,
            disconnect_reported: false,
            device_version: vec![],
            mode_at_connect: None,
            connect_notes: vec![],
            stats: Sm2Stats::default(),
            last_update: None,
            replies: VecDeque::new(),
        })
    }

    pub fn stats(&self) -> Sm2Stats {
        let mut s = self.stats.clone();
        s.acked = self.acks.acked;
        s.lost = self.acks.lost_total;
        s
    }

    fn set_stimulating(&mut self, on: bool) {
        self.stimulating = on;
        self.idle.stimulating.store(on, Ordering::SeqCst);
    }

    fn next_number(&self) -> u8 {
        self.seq.fetch_add(1, Ordering::SeqCst)
    }

    /// Send a host command; `ack` registers the reply to wait for.
    fn send(
        &mut self,
        command: u8,
        data: Vec<u8>,
        ack: Option<(u8, Option<u16>)>,
    ) -> Result<u8, DeviceError> {
        let n = self.next_number();
        self.link.send(&Packet::new(n, command, data).encode())?;
        self.stats.sent += 1;
        self.last_sent = Instant::now();
        if let Some((a, pw)) = ack {
            self.acks.sent(Pending {
                number: n,
                ack: a as u16,
                sent: self.last_sent,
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

    /// Handle everything the device sent; returns acks matched (number, command, result).
    fn process(&mut self, packets: Vec<Incoming>) -> Vec<(u8, u8, Vec<u8>)> {
        let mut matched = vec![];
        for p in packets {
            let command = p.command as u8;
            match command {
                cmd::INIT => {
                    self.stats.device_inits += 1;
                    self.device_version = p.data.clone();
                    // Acknowledge with the device's packet number; Init while
                    // stimulating means the device reset (its watchdog expired).
                    let _ = self
                        .link
                        .send(&Packet::new(p.number, cmd::INIT_ACK, vec![0]).encode());
                    if self.stimulating {
                        self.set_stimulating(false);
                        self.applied = 0;
                        self.state = OutputState::Faulted;
                        self.fault(DeviceFault::Watchdog { detail: 1200 });
                    }
                }
                cmd::STIMULATION_ERROR => {
                    self.stats.stimulation_errors += 1;
                    let code = p.data.first().map(|b| *b as i8).unwrap_or(0);
                    self.set_stimulating(false);
                    self.applied = 0;
                    self.state = OutputState::Faulted;
                    self.fault(DeviceFault::Other(format!(
                        "RehaStim2 stimulation error {code}: {}",
                        stimulation_error_reason(code)
                    )));
                }
                cmd::UNKNOWN_COMMAND => {
                    self.fault(DeviceFault::Other(format!(
                        "RehaStim2 does not know command {}",
                        p.data.first().copied().unwrap_or(0)
                    )));
                }
                _ => {
                    if let Some(pend) = self.acks.matched(p.number, p.command) {
                        if command == cmd::START_CHANNEL_LIST_MODE_ACK {
                            self.on_update_ack(&p, pend);
                        }
                        matched.push((p.number, command, p.data));
                    }
                }
            }
        }
        self.acks.sweep(Instant::now(), self.cfg.lost_after);
        if self.acks.lost_in_a_row >= self.cfg.max_lost_in_a_row && !self.lost_reported {
            self.lost_reported = true;
            let n = self.acks.lost_in_a_row;
            self.fault(DeviceFault::LostAcks { in_a_row: n });
        }
        matched
    }

    fn on_update_ack(&mut self, p: &Incoming, pend: Pending) {
        match p.data.first().map(|b| *b as i8) {
            Some(0) => {
                self.transfer_in_a_row = 0;
                if self.stimulating {
                    self.applied = pend.pw_us.unwrap_or(0);
                }
            }
            Some(-1) | Some(-8) => {
                // Transfer error or busy: the next tick's update carries the value again.
                self.last_update = None;
                self.stats.transfer_errors += 1;
                self.transfer_in_a_row += 1;
                if self.transfer_in_a_row == self.cfg.max_lost_in_a_row {
                    self.fault(DeviceFault::Other(format!(
                        "RehaStim2: {} transfer errors in a row",
                        self.transfer_in_a_row
                    )));
                }
            }
            Some(r) => {
                let why = match r {
                    -2 => "parameter error",
                    -3 => "wrong mode (channel list mode not initialised)",
                    _ => "unexpected result",
                };
                self.set_stimulating(false);
                self.applied = 0;
                self.state = OutputState::Faulted;
                self.fault(DeviceFault::Other(format!(
                    "RehaStim2 rejected the pulse update ({r}: {why})"
                )));
            }
            None => {}
        }
    }

    fn poll(&mut self) {
        let got = self.link.take();
        self.process(got);
    }

    /// Wait until `deadline` for an ack `ack` to one of the packet numbers `sent`; acks
    /// matched meanwhile that answer something else are kept in `replies`.
    fn await_reply(&mut self, sent: &[u8], ack: u8, deadline: Instant) -> Option<Vec<u8>> {
        loop {
            if let Some(i) = self
                .replies
                .iter()
                .position(|(num, c, _)| sent.contains(num) && *c == ack)
            {
                return self.replies.remove(i).map(|(_, _, d)| d);
            }
            let now = Instant::now();
            if now >= deadline || self.link.disconnected().is_some() {
                return None;
            }
            let got = self.link.wait(deadline - now);
            let matched = self.process(got);
            self.replies.extend(matched);
            while self.replies.len() > 32 {
                self.replies.pop_front();
            }
        }
    }

    /// Send `command` and wait for its ack `ack`; retried on transfer errors and
    /// missing replies. Returns the ack's data. A reply is the device's answer to any
    /// attempt, however late it arrives within the attempts.
    fn request(
        &mut self,
        command: u8,
        data: Vec<u8>,
        ack: u8,
        what: &str,
    ) -> Result<Vec<u8>, DeviceError> {
        self.replies.clear();
        let mut sent = Vec::new();
        for attempt in 0..self.cfg.attempts.max(1) {
            if attempt > 0 {
                self.stats.retries += 1;
            }
            let n = self.send(command, data.clone(), Some((ack, None)))?;
            sent.push(n);
            let deadline = Instant::now() + self.cfg.ack_timeout;
            let mut reply = self.await_reply(&sent, ack, deadline);
            self.link.check()?;
            if reply.is_none() && command == cmd::STOP_CHANNEL_LIST_MODE {
                // No reply within 100 ms: ask the mode; a stop already in effect needs no
                // resend. The stop's own ack may arrive meanwhile (a device at its
                // maximum response time): it counts.
                let mode = self.mode();
                reply = self.await_reply(&sent, ack, Instant::now());
                if reply.is_none() && mode.is_some_and(|m| m != codec::mode::STARTED) {
                    return Ok(vec![0]);
                }
            }
            match reply {
                Some(d) if d.first().map(|b| *b as i8) == Some(-1) => {
                    self.stats.transfer_errors += 1;
                }
                Some(d)
                    if d.first().map(|b| *b as i8) == Some(-8)
                        && attempt + 1 < self.cfg.attempts.max(1) =>
                {
                    // Busy (InitChannelListMode): transient; ask again after a command
                    // latency, like the transfer errors the updates already retry. Busy
                    // to the last attempt is the answer (the caller names it).
                    self.stats.transfer_errors += 1;
                    std::thread::sleep(Duration::from_millis(25));
                }
                Some(d) => {
                    self.acks.lost_in_a_row = 0;
                    self.lost_reported = false;
                    return Ok(d);
                }
                None => {}
            }
        }
        Err(DeviceError::Timeout(format!(
            "{}: no valid reply to {what} after {} attempts",
            self.name, self.cfg.attempts
        )))
    }

    /// GetStimulationMode, one attempt.
    fn mode(&mut self) -> Option<u8> {
        let n = self
            .send(
                cmd::GET_STIMULATION_MODE,
                vec![],
                Some((cmd::GET_STIMULATION_MODE_ACK, None)),
            )
            .ok()?;
        let deadline = Instant::now() + self.cfg.ack_timeout;
        let d = self.await_reply(&[n], cmd::GET_STIMULATION_MODE_ACK, deadline)?;
        (d.first().map(|b| *b as i8) == Some(0))
            .then(|| d.get(1).copied())
            .flatten()
    }

    fn info_for(&self) -> DeviceInfo {
        let mode = self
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
                self.device_version,
                self.params.current_ma,
                self.params.frequency_hz,
                self.params.channel
            ),
            identity: vec![
                (
                    "sciencemode_version".into(),
                    format!("2 (Init version {:02X?})", self.device_version),
                ),
                ("stimulation_mode_at_connect".into(), mode),
            ],
            stopped_left_over: !self.connect_notes.is_empty(),
            notes: self.connect_notes.clone(),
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

/// The StopChannelListMode frame a stop handle writes (its own packet number).
fn stop_frame(seq: &AtomicU8) -> Vec<u8> {
    Packet::new(
        seq.fetch_add(1, Ordering::SeqCst),
        cmd::STOP_CHANNEL_LIST_MODE,
        vec![],
    )
    .encode()
}

impl Stimulator for RehaStim2 {
    fn connect(&mut self) -> Result<DeviceInfo, DeviceError> {
        if let Some(i) = &self.info {
            return Ok(i.clone());
        }
        let deadline = Instant::now() + self.cfg.init_timeout;
        let mut asked = false;
        let mut mode = None;
        loop {
            let got = self.link.wait(Duration::from_millis(50));
            self.link.check()?;
            let inits_before = self.stats.device_inits;
            self.process(got);
            if self.stats.device_inits > inits_before {
                break;
            }
            // An already initialised device (a previous host acked its Init) answers
            // GetStimulationMode instead.
            if !asked && Instant::now() + self.cfg.init_timeout / 2 > deadline {
                asked = true;
                mode = self.mode();
                if mode.is_some() {
                    break;
                }
            }
            if Instant::now() >= deadline {
                return Err(DeviceError::Timeout(format!(
                    "{}: no Init from the device within {} ms; is it a RehaStim2 (ScienceMode 2, 460800 baud 8E1) and switched on?",
                    self.name,
                    self.cfg.init_timeout.as_millis()
                )));
            }
        }
        // A device that sent Init is in start mode; one a previous host linked may still
        // run a channel list: ask (the protocol's GetStimulationMode) and stop it first.
        if mode.is_none() {
            mode = self.mode();
        }
        let mut notes = Vec::new();
        if let Some(m) = mode
            && m != codec::mode::START
        {
            self.request(
                cmd::STOP_CHANNEL_LIST_MODE,
                vec![],
                cmd::STOP_CHANNEL_LIST_MODE_ACK,
                "StopChannelListMode",
            )?;
            notes.push(format!(
                "found the channel list mode {}, left by an earlier session: stopped it (StopChannelListMode) before starting",
                mode_name(m)
            ));
        }
        self.connect_notes = notes;
        self.mode_at_connect = mode;
        let info = self.info_for();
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
        let init = ChannelListInit::single_channel(self.params.channel, self.params.frequency_hz);
        let mut d = self.request(
            cmd::INIT_CHANNEL_LIST_MODE,
            init.data(),
            cmd::INIT_CHANNEL_LIST_MODE_ACK,
            "InitChannelListMode",
        )?;
        if d.first().map(|b| *b as i8) == Some(-3) {
            // Wrong mode: a channel list is still running; stop it and initialise again.
            self.request(
                cmd::STOP_CHANNEL_LIST_MODE,
                vec![],
                cmd::STOP_CHANNEL_LIST_MODE_ACK,
                "StopChannelListMode",
            )?;
            d = self.request(
                cmd::INIT_CHANNEL_LIST_MODE,
                init.data(),
                cmd::INIT_CHANNEL_LIST_MODE_ACK,
                "InitChannelListMode",
            )?;
        }
        match d.first().map(|b| *b as i8) {
            Some(0) => {}
            r => {
                return Err(DeviceError::Protocol(format!(
                    "{}: InitChannelListMode at {} Hz, channel {} refused ({})",
                    self.name,
                    self.params.frequency_hz,
                    self.params.channel,
                    match r {
                        Some(-2) => "parameter error".to_string(),
                        Some(-8) => "busy".to_string(),
                        Some(x) => format!("result {x}"),
                        None => "empty ack".to_string(),
                    }
                )));
            }
        }
        self.set_stimulating(true);
        self.last_update = None;
        self.armed_max_us = settings.max_pw_us.min(MAX_PW_US);
        self.state = OutputState::Armed;
        Ok(())
    }

    fn set_pulse_width(&mut self, pw_us: u16) -> Result<(), DeviceError> {
        self.poll();
        self.link.check()?;
        if !self.stimulating {
            // Faulted (error, device reset) or stopped: nothing goes out until re-armed.
            return Ok(());
        }
        let pw = pw_us.min(self.armed_max_us);
        // One update per main interval (at least 25 ms: the device's command latency is
        // up to 24 ms, and updates faster than t1 are skipped anyway) — except a drop to
        // zero, which goes out at once; an unchanged value is repeated every 500 ms.
        let every = Duration::from_secs_f64((1.0 / self.params.frequency_hz).max(0.025));
        let due = match self.last_update {
            None => true,
            Some((t, sent)) => {
                (pw == 0 && sent != 0)
                    || (pw != sent && t.elapsed() >= every)
                    || t.elapsed() >= self.cfg.watchdog_every
            }
        };
        if !due {
            return Ok(());
        }
        self.last_update = Some((Instant::now(), pw));
        // Zero output is 0 mA (the device stretches short pulses to 20 µs).
        let pulse = if pw == 0 {
            ChannelPulse::single(0, 0)
        } else {
            ChannelPulse::single(pw.max(20), self.params.current_ma.round() as u8)
        };
        self.send(
            cmd::START_CHANNEL_LIST_MODE,
            codec::start_data(&[pulse]),
            Some((cmd::START_CHANNEL_LIST_MODE_ACK, Some(pulse.pulse_width_us))),
        )?;
        Ok(())
    }

    fn keep_alive(&mut self) -> Result<(), DeviceError> {
        self.poll();
        self.link.check()?;
        if self.last_sent.elapsed() >= self.cfg.watchdog_every {
            self.send(cmd::WATCHDOG, vec![], None)?;
        }
        Ok(())
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        self.set_stimulating(false);
        self.last_update = None;
        self.applied = 0;
        if self.state == OutputState::Armed {
            self.state = OutputState::Idle;
        }
        self.poll();
        self.request(
            cmd::STOP_CHANNEL_LIST_MODE,
            vec![],
            cmd::STOP_CHANNEL_LIST_MODE_ACK,
            "StopChannelListMode",
        )
        .map(|_| ())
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
            self.set_stimulating(false);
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
            "{} (RehaStim2, ScienceMode 2, {} mA, {} Hz, channel {})",
            self.name, self.params.current_ma, self.params.frequency_hz, self.params.channel
        )
    }
}

impl Drop for RehaStim2 {
    fn drop(&mut self) {
        let _ = self.link.send(&stop_frame(&self.seq));
    }
}
