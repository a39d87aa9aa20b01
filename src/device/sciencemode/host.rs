//! The ScienceMode host state machine both HASOMED drivers share, behind the
//! [`Stimulator`] trait: connect once, arm (the dialect's init command, the armed
//! maximum clamped to [`MAX_PW_US`]), pulse-width updates while the output is on, stop
//! with retries, ack tracking (lost replies, transfer errors in a row), the fault queue
//! and the stop handle. What differs between ScienceMode 2 (RehaStim2) and ScienceMode
//! 4 (RehaMove3 / P24) — packet numbers and frames, how the device's replies read,
//! the connect dialogue, the init and update commands, the keep-alive — is the
//! [`Dialect`] (`sm2_driver.rs`, `sm4_driver.rs`).
//!
//! Everything runs on the control thread: a stalled control loop sends nothing, so the
//! device's own watchdog then stops the output.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::time::{Duration, Instant};

use super::link::{AckTracker, Incoming, Link, Pending};
use super::{MAX_PW_US, StimParams};
use crate::device::{
    ArmSettings, DeviceError, DeviceFault, DeviceInfo, OutputState, Stimulator, StopHandle,
};

/// The host's tunables both dialects share.
#[derive(Debug, Clone, Copy)]
pub(super) struct HostConfig {
    /// How long a request waits for its reply before it is sent again.
    pub ack_timeout: Duration,
    /// This many lost (or transfer-error) replies in a row raise a fault.
    pub max_lost_in_a_row: u32,
    /// A reply this late counts as lost.
    pub lost_after: Duration,
    /// How often a command that needs its reply is sent before giving up.
    pub attempts: u32,
}

/// How a reply to a request reads.
pub enum Reply {
    /// The answer (whatever it says).
    Answer,
    /// A transfer error: send again at once.
    TransferError,
    /// The device is busy: send again after a pause.
    Busy,
}

/// How a pulse-width update's ack reads.
pub enum UpdateAck {
    Applied,
    /// A transfer error (or busy): the next tick's update carries the value again.
    TransferError,
    /// Refused: the output is stopped with this reason.
    Refused(String),
}

/// What a ScienceMode dialect adds to the shared host.
pub trait Dialect: Send + Sized + 'static {
    /// The device named in messages ("RehaStim2").
    const DEVICE: &'static str;
    /// The protocol in descriptions and hints ("ScienceMode 2").
    const PROTOCOL: &'static str;
    /// The stop command, its ack and its name.
    const STOP: (u16, u16, &'static str);
    /// A changed pulse width goes out at most this often besides the pulse period; an
    /// unchanged one is repeated after `repeat` (None: not repeated).
    fn repeat(&self) -> Option<Duration>;
    fn next_number(seq: &AtomicU8) -> u8;
    fn encode(number: u8, command: u16, data: Vec<u8>) -> Vec<u8>;
    /// A packet the device sends unasked; true when it was one (and is handled).
    fn unsolicited(_d: &mut ScienceMode<Self>, _p: &Incoming) -> bool {
        false
    }
    /// A reply matched to the host command `pend` it answers.
    fn on_reply(d: &mut ScienceMode<Self>, p: &Incoming, pend: Pending);
    /// How a request's reply data reads; `last` when no attempt is left.
    fn reply(data: &[u8], last: bool) -> Reply;
    /// No reply to `command` in time: whether what it asked is in effect anyway (asked
    /// of the device), None when the dialect cannot tell.
    fn in_effect_without_reply(_d: &mut ScienceMode<Self>, _command: u16) -> Option<bool> {
        None
    }
    /// The connect dialogue; the host keeps its answer.
    fn connect(d: &mut ScienceMode<Self>) -> Result<DeviceInfo, DeviceError>;
    /// Start the output for a trial (the init command).
    fn start_output(d: &mut ScienceMode<Self>) -> Result<(), DeviceError>;
    /// Send the update for `pw_us` (clamped to the armed maximum, output on).
    fn send_update(d: &mut ScienceMode<Self>, pw_us: u16) -> Result<(), DeviceError>;
    /// After each tick's update decision while the output is on.
    fn after_update(_d: &mut ScienceMode<Self>) -> Result<(), DeviceError> {
        Ok(())
    }
    /// Keep the device linked while the control loop idles.
    fn keep_alive(d: &mut ScienceMode<Self>) -> Result<(), DeviceError>;
}

/// A ScienceMode stimulator: the shared host state and its dialect.
pub struct ScienceMode<D: Dialect> {
    pub(super) link: Link,
    pub(super) name: String,
    pub(super) cfg: HostConfig,
    pub(super) params: StimParams,
    pub(super) seq: Arc<AtomicU8>,
    pub(super) acks: AckTracker,
    info: Option<DeviceInfo>,
    /// Output on (channel list / mid level initialised) as far as the host knows;
    /// shared with a dialect's idle keep-alive, which never sends while it is.
    output_on: Arc<AtomicBool>,
    armed_max_us: u16,
    /// When the last update went out and its pulse width (None: resend).
    pub(super) last_update: Option<(Instant, u16)>,
    pub(super) last_sent: Instant,
    applied: u16,
    state: OutputState,
    faults: VecDeque<DeviceFault>,
    lost_reported: bool,
    disconnect_reported: bool,
    transfer_in_a_row: u32,
    /// Replies matched while waiting for another one (a late stop ack arriving while
    /// the mode is asked), kept for the request they answer.
    replies: VecDeque<(u8, u16, Vec<u8>)>,
    pub(super) sent: u64,
    pub(super) transfer_errors: u64,
    pub(super) retries: u64,
    pub(super) dialect: D,
}

impl<D: Dialect> ScienceMode<D> {
    pub(super) fn new(
        link: Link,
        params: StimParams,
        cfg: HostConfig,
        seq: Arc<AtomicU8>,
        output_on: Arc<AtomicBool>,
        dialect: D,
    ) -> Self {
        Self {
            name: link.name().to_string(),
            link,
            cfg,
            params,
            seq,
            acks: AckTracker::default(),
            info: None,
            output_on,
            armed_max_us: 0,
            last_update: None,
            last_sent: Instant::now(),
            applied: 0,
            state: OutputState::Idle,
            faults: VecDeque::new(),
            lost_reported: false,
            disconnect_reported: false,
            transfer_in_a_row: 0,
            replies: VecDeque::new(),
            sent: 0,
            transfer_errors: 0,
            retries: 0,
            dialect,
        }
    }

    pub(super) fn output_on(&self) -> bool {
        self.output_on.load(Ordering::SeqCst)
    }

    fn set_output_on(&mut self, on: bool) {
        self.output_on.store(on, Ordering::SeqCst);
    }

    /// Send a host command; `ack` registers the reply to wait for (and the pulse width
    /// it confirms).
    pub(super) fn send(
        &mut self,
        command: u16,
        data: Vec<u8>,
        ack: Option<(u16, Option<u16>)>,
    ) -> Result<u8, DeviceError> {
        let n = D::next_number(&self.seq);
        self.link.send(&D::encode(n, command, data))?;
        self.sent += 1;
        self.last_sent = Instant::now();
        if let Some((a, pw)) = ack {
            self.acks.sent(Pending {
                number: n,
                ack: a,
                sent: self.last_sent,
                pw_us: pw,
            });
        }
        Ok(n)
    }

    pub(super) fn fault(&mut self, f: DeviceFault) {
        if self.faults.len() < 64 {
            self.faults.push_back(f);
        }
    }

    /// The device stopped the output on its own (an error, a reset): faulted until the
    /// next arm.
    pub(super) fn output_lost(&mut self, f: DeviceFault) {
        self.set_output_on(false);
        self.applied = 0;
        self.state = OutputState::Faulted;
        self.fault(f);
    }

    /// A device error that stopped the output, in the device's words.
    pub(super) fn device_error(&mut self, what: String) {
        self.output_lost(DeviceFault::Other(format!("{} {what}", D::DEVICE)));
    }

    /// An update's ack.
    pub(super) fn on_update_ack(&mut self, ack: UpdateAck, pend: Pending) {
        match ack {
            UpdateAck::Applied => {
                self.transfer_in_a_row = 0;
                if self.output_on() {
                    self.applied = pend.pw_us.unwrap_or(0);
                }
            }
            UpdateAck::TransferError => {
                self.last_update = None;
                self.transfer_errors += 1;
                self.transfer_in_a_row += 1;
                if self.transfer_in_a_row == self.cfg.max_lost_in_a_row {
                    let n = self.transfer_in_a_row;
                    self.fault(DeviceFault::Other(format!(
                        "{}: {n} transfer errors in a row",
                        D::DEVICE
                    )));
                }
            }
            UpdateAck::Refused(why) if self.output_on() => self.device_error(why),
            UpdateAck::Refused(_) => {}
        }
    }

    /// Handle everything the device sent; returns the replies matched (number,
    /// command, data).
    pub(super) fn process(&mut self, packets: Vec<Incoming>) -> Vec<(u8, u16, Vec<u8>)> {
        let mut matched = vec![];
        for p in packets {
            if D::unsolicited(self, &p) {
                continue;
            }
            if let Some(pend) = self.acks.matched(p.number, p.command) {
                D::on_reply(self, &p, pend);
                matched.push((p.number, p.command, p.data));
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

    pub(super) fn poll(&mut self) {
        let got = self.link.take();
        self.process(got);
    }

    /// Wait until `deadline` for an ack `ack` to one of the packet numbers `sent`; acks
    /// matched meanwhile that answer something else are kept for their request.
    pub(super) fn await_reply(
        &mut self,
        sent: &[u8],
        ack: u16,
        deadline: Instant,
    ) -> Option<Vec<u8>> {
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

    /// Send `command` and wait for its ack `ack`; sent again on transfer errors, busy
    /// answers and missing replies. Returns the ack's data. A reply is the device's
    /// answer to any attempt, however late it arrives within the attempts.
    pub(super) fn request(
        &mut self,
        command: u16,
        data: Vec<u8>,
        ack: u16,
        what: &str,
    ) -> Result<Vec<u8>, DeviceError> {
        self.replies.clear();
        let attempts = self.cfg.attempts.max(1);
        let mut sent = Vec::new();
        for attempt in 0..attempts {
            if attempt > 0 {
                self.retries += 1;
            }
            let n = self.send(command, data.clone(), Some((ack, None)))?;
            sent.push(n);
            let deadline = Instant::now() + self.cfg.ack_timeout;
            let mut reply = self.await_reply(&sent, ack, deadline);
            self.link.check()?;
            if reply.is_none()
                && let Some(in_effect) = D::in_effect_without_reply(self, command)
            {
                // Its own ack may have arrived meanwhile (a device at its maximum
                // response time): it counts.
                reply = self.await_reply(&sent, ack, Instant::now());
                if reply.is_none() && in_effect {
                    return Ok(vec![0]);
                }
            }
            let Some(d) = reply else { continue };
            match D::reply(&d, attempt + 1 == attempts) {
                Reply::TransferError => self.transfer_errors += 1,
                Reply::Busy => {
                    // Transient; ask again after a command latency.
                    self.transfer_errors += 1;
                    std::thread::sleep(Duration::from_millis(25));
                }
                Reply::Answer => {
                    self.acks.lost_in_a_row = 0;
                    self.lost_reported = false;
                    return Ok(d);
                }
            }
        }
        Err(DeviceError::Timeout(format!(
            "{}: no valid reply to {what} after {} attempts of {} ms; is it a {} ({})?",
            self.name,
            self.cfg.attempts,
            self.cfg.ack_timeout.as_millis(),
            D::DEVICE,
            D::PROTOCOL
        )))
    }

    /// The stop request (with its retries).
    pub(super) fn request_stop(&mut self) -> Result<Vec<u8>, DeviceError> {
        let (command, ack, what) = D::STOP;
        self.request(command, vec![], ack, what)
    }

    fn stop_frame(seq: &AtomicU8) -> Vec<u8> {
        D::encode(D::next_number(seq), D::STOP.0, vec![])
    }

    /// Whether an update of `pw` is due now: a changed width once per pulse period (at
    /// least 25 ms: faster updates are skipped by the devices anyway), a drop to zero
    /// at once, an unchanged one after the dialect's repeat period.
    fn update_due(&self, pw: u16) -> bool {
        let every = Duration::from_secs_f64((1.0 / self.params.frequency_hz).max(0.025));
        match self.last_update {
            None => true,
            Some((t, sent)) => {
                (pw == 0 && sent != 0)
                    || (pw != sent && t.elapsed() >= every)
                    || self.dialect.repeat().is_some_and(|r| t.elapsed() >= r)
            }
        }
    }
}

impl<D: Dialect> Stimulator for ScienceMode<D> {
    fn connect(&mut self) -> Result<DeviceInfo, DeviceError> {
        if let Some(i) = &self.info {
            return Ok(i.clone());
        }
        let info = D::connect(self)?;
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
        D::start_output(self)?;
        self.set_output_on(true);
        self.last_update = None;
        self.armed_max_us = settings.max_pw_us.min(MAX_PW_US);
        self.state = OutputState::Armed;
        Ok(())
    }

    fn set_pulse_width(&mut self, pw_us: u16) -> Result<(), DeviceError> {
        self.poll();
        self.link.check()?;
        if !self.output_on() {
            // Faulted (error, device reset) or stopped: nothing goes out until re-armed.
            return Ok(());
        }
        let pw = pw_us.min(self.armed_max_us);
        if self.update_due(pw) {
            D::send_update(self, pw)?;
            self.last_update = Some((Instant::now(), pw));
        }
        D::after_update(self)
    }

    fn keep_alive(&mut self) -> Result<(), DeviceError> {
        self.poll();
        self.link.check()?;
        D::keep_alive(self)
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        self.set_output_on(false);
        self.last_update = None;
        self.applied = 0;
        if self.state == OutputState::Armed {
            self.state = OutputState::Idle;
        }
        self.poll();
        self.request_stop().map(|_| ())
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
            self.set_output_on(false);
            self.applied = 0;
            return Some(DeviceFault::Disconnected(why));
        }
        None
    }

    fn stop_handle(&self) -> StopHandle {
        super::link::stop_handle(self.link.writer(), self.seq.clone(), Self::stop_frame)
    }

    fn describe(&self) -> String {
        format!(
            "{} ({}, {}, {} mA, {} Hz, channel {})",
            self.name,
            D::DEVICE,
            D::PROTOCOL,
            self.params.current_ma,
            self.params.frequency_hz,
            self.params.channel
        )
    }
}

impl<D: Dialect> Drop for ScienceMode<D> {
    fn drop(&mut self) {
        let _ = self.link.send(&Self::stop_frame(&self.seq));
    }
}
