//! The FSP/1 host driver: a [`Stimulator`] over a serial port, and the board's
//! goniometer (ANGLE frames) as an [`AngleSensor`] sharing the same port.
//!
//! Threads: the caller's control loop writes frames (SET/PING/…); a reader thread
//! decodes replies (ACK tracking, FAULTs, ANGLE samples) and notices hang-ups. The
//! writer is a `try_clone`d port behind a mutex that only ever guards one short frame
//! write (bounded by a write timeout), so the [`StopHandle`] — the emergency-stop
//! path — never waits behind the control loop for more than one frame.

use std::io;
use std::sync::atomic::AtomicU8;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use serialport::SerialPort;

use super::codec::{Msg, PROTOCOL_VERSION, state_code};
use super::link::{self, LinkState, LinkStats, Shared, Writer};
use crate::device::ports::{PortSettings, ReaderThread, open_port, split_port};
use crate::device::{
    AngleSample, AngleSensor, ArmSettings, DeviceError, DeviceFault, DeviceInfo, OutputState,
    Stimulator, StopHandle,
};

/// Tunables of the host driver.
#[derive(Debug, Clone)]
pub struct FspConfig {
    pub baud: u32,
    /// An ACK not received within this time counts as lost.
    pub ack_timeout: Duration,
    /// This many lost ACKs in a row raise [`DeviceFault::LostAcks`].
    pub max_lost_acks_in_a_row: u32,
    /// How long `connect` waits for INFO per attempt.
    pub hello_timeout: Duration,
    pub hello_attempts: u32,
    /// How long `arm`/`stop` wait for their ACK.
    pub reply_timeout: Duration,
    /// Longest a single frame write may block (serial write timeout).
    pub write_timeout: Duration,
    /// Most ANGLE samples buffered for the angle sensor (oldest dropped beyond).
    pub max_buffered_samples: usize,
}

impl Default for FspConfig {
    fn default() -> Self {
        Self {
            baud: 115_200,
            ack_timeout: Duration::from_millis(50),
            max_lost_acks_in_a_row: 5,
            hello_timeout: Duration::from_millis(300),
            hello_attempts: 3,
            reply_timeout: Duration::from_millis(200),
            write_timeout: Duration::from_millis(20),
            max_buffered_samples: 10_000,
        }
    }
}

/// FSP/1 stimulator on a serial port.
pub struct FspStimulator {
    name: String,
    config: FspConfig,
    writer: Arc<Writer>,
    shared: Arc<Shared>,
    info: Option<DeviceInfo>,
    armed: Option<ArmSettings>,
    /// Dropped last (after `Drop` sent STOP): joins the reader thread.
    _reader: ReaderThread,
}

impl FspStimulator {
    /// Open `path` at 115200 8N1 with the default [`FspConfig`].
    pub fn open(path: &str) -> Result<Self, DeviceError> {
        Self::open_with(path, FspConfig::default())
    }

    pub fn open_with(path: &str, config: FspConfig) -> Result<Self, DeviceError> {
        let port = open_port(
            path,
            &PortSettings::eight_n_one(config.baud, config.write_timeout),
        )?;
        Self::from_port(port, format!("serial:{path}"), config)
    }

    /// Use an already open port (e.g. one end of `TTYPort::pair()`).
    pub fn from_port(
        port: Box<dyn SerialPort>,
        name: impl Into<String>,
        config: FspConfig,
    ) -> Result<Self, DeviceError> {
        let name = name.into();
        let (port, reader_port) = split_port(port, config.write_timeout)?;
        let shared = Arc::new(Shared {
            link: Mutex::new(LinkState::default()),
            cond: Condvar::new(),
        });
        let writer = Arc::new(Writer {
            port: Mutex::new(port),
            seq: AtomicU8::new(0),
        });
        let handler = link::reader(shared.clone(), writer.clone(), config.clone());
        let reader = ReaderThread::spawn("fsp-reader", reader_port, name.clone(), handler)?;
        Ok(Self {
            name,
            config,
            writer,
            shared,
            _reader: reader,
            info: None,
            armed: None,
        })
    }

    /// The board's goniometer: ANGLE frames from this port.
    pub fn angle_sensor(&self) -> FspAngleSensor {
        FspAngleSensor {
            shared: self.shared.clone(),
            name: format!("{}:angle", self.name),
        }
    }

    /// What the handshake returned.
    pub fn info(&self) -> Option<&DeviceInfo> {
        self.info.as_ref()
    }

    pub fn link_stats(&self) -> LinkStats {
        self.shared.lock().stats.clone()
    }

    /// Wait until the last ACK reports `state` and `applied_pw_us` (tests, benchmarks).
    pub fn wait_for_ack_state(
        &self,
        state: OutputState,
        applied_pw_us: u16,
        timeout: Duration,
    ) -> bool {
        let want = match state {
            OutputState::Idle => state_code::IDLE,
            OutputState::Armed => state_code::ARMED,
            OutputState::Faulted => state_code::FAULTED,
        };
        self.wait(timeout, |l| {
            (l.state == Some(want) && l.applied_pw_us == applied_pw_us).then_some(())
        })
        .is_some()
    }

    fn wait<T>(
        &self,
        timeout: Duration,
        mut f: impl FnMut(&mut LinkState) -> Option<T>,
    ) -> Option<T> {
        wait_on(&self.shared, timeout, |l| f(l))
    }

    fn check_link(&self) -> Result<(), DeviceError> {
        let l = self.shared.lock();
        match &l.disconnected {
            Some(why) => Err(DeviceError::Fault(DeviceFault::Disconnected(why.clone()))),
            None => Ok(()),
        }
    }

    /// Send a frame that expects an ACK and register it for tracking.
    fn send_tracked(&self, msg: Msg) -> Result<u8, DeviceError> {
        self.check_link()?;
        let shared = &self.shared;
        let registered = msg.clone();
        let r = self
            .writer
            .send_with(msg, |seq| shared.lock().register(seq, &registered));
        let seq = match r {
            Ok(s) => s,
            Err(e) => return Err(self.write_failed(e)),
        };
        Ok(seq)
    }

    fn write_failed(&self, e: io::Error) -> DeviceError {
        let why = if e.kind() == io::ErrorKind::TimedOut {
            format!("{}: write timed out (device not reading)", self.name)
        } else {
            format!("{}: write failed: {e}", self.name)
        };
        let mut l = self.shared.lock();
        if l.disconnected.is_none() {
            l.disconnected = Some(why.clone());
        }
        DeviceError::Fault(DeviceFault::Disconnected(why))
    }

    /// Wait for the ACK of `seq`; returns its state code.
    fn wait_ack(&self, seq: u8, what: &str) -> Result<u8, DeviceError> {
        let r = self.wait(self.config.reply_timeout, |l| {
            if l.disconnected.is_some() {
                return Some(None);
            }
            if l.stats.last_ack_seq == Some(seq) && !l.pending.iter().any(|p| p.seq == seq) {
                return Some(l.state);
            }
            None
        });
        match r {
            Some(Some(state)) => Ok(state),
            Some(None) => {
                self.check_link()?;
                Err(DeviceError::Protocol(format!("{what}: no state in ACK")))
            }
            None => {
                self.check_link()?;
                Err(DeviceError::Timeout(format!(
                    "{}: no ACK to {what} within {} ms",
                    self.name,
                    self.config.reply_timeout.as_millis()
                )))
            }
        }
    }
}

fn wait_on<T>(
    shared: &Shared,
    timeout: Duration,
    mut f: impl FnMut(&mut LinkState) -> Option<T>,
) -> Option<T> {
    let deadline = Instant::now() + timeout;
    let mut l = shared.lock();
    loop {
        if let Some(v) = f(&mut l) {
            return Some(v);
        }
        let now = Instant::now();
        if now >= deadline {
            return None;
        }
        l = match shared.cond.wait_timeout(l, deadline - now) {
            Ok((g, _)) => g,
            Err(p) => p.into_inner().0,
        };
    }
}

impl Stimulator for FspStimulator {
    fn connect(&mut self) -> Result<DeviceInfo, DeviceError> {
        for _ in 0..self.config.hello_attempts.max(1) {
            self.check_link()?;
            let seq = match self.writer.send(Msg::Hello {
                proto: PROTOCOL_VERSION,
            }) {
                Ok(s) => s,
                Err(e) => return Err(self.write_failed(e)),
            };
            let got = self.wait(self.config.hello_timeout, |l| {
                if l.disconnected.is_some() {
                    return Some(None);
                }
                match &l.info {
                    Some((s, info)) if *s == seq => Some(Some(info.clone())),
                    _ => None,
                }
            });
            match got {
                Some(Some(info)) => {
                    if info.protocol != PROTOCOL_VERSION {
                        return Err(DeviceError::Protocol(format!(
                            "{} speaks FSP/{} but this host speaks FSP/{} only; update the firmware or fes-ilc",
                            self.name, info.protocol, PROTOCOL_VERSION
                        )));
                    }
                    if info.n_channels == 0 {
                        return Err(DeviceError::Protocol(format!(
                            "{} reports 0 channels",
                            self.name
                        )));
                    }
                    self.info = Some(info.clone());
                    return Ok(info);
                }
                Some(None) => self.check_link()?,
                None => {}
            }
        }
        Err(DeviceError::Timeout(format!(
            "{}: no INFO reply to HELLO after {} attempts of {} ms; is it an fes-ilc stimulator (FSP/1, {} baud)?",
            self.name,
            self.config.hello_attempts.max(1),
            self.config.hello_timeout.as_millis(),
            self.config.baud
        )))
    }

    fn arm(&mut self, settings: ArmSettings) -> Result<(), DeviceError> {
        if self.info.is_none() {
            return Err(DeviceError::Protocol(format!(
                "{}: arm before connect (no handshake yet)",
                self.name
            )));
        }
        let hard_max = self.info.as_ref().map_or(0, |i| i.hard_max_pw_us);
        if settings.max_pw_us > hard_max {
            return Err(DeviceError::Protocol(format!(
                "{} allows at most {hard_max} µs; refusing to arm at {} µs",
                self.name, settings.max_pw_us
            )));
        }
        {
            // A new arm clears a previous fault streak.
            let mut l = self.shared.lock();
            l.stats.lost_in_a_row = 0;
            l.lost_acks_reported = false;
            l.board_fault_latched = false;
            l.armed_max = None;
        }
        let seq = self.send_tracked(Msg::Arm {
            max_pw_us: settings.max_pw_us,
            watchdog_ms: settings.watchdog_ms,
        })?;
        let state = self.wait_ack(seq, "ARM")?;
        if state != state_code::ARMED {
            return Err(DeviceError::Protocol(format!(
                "{}: ARM acknowledged but device state is {state} (not armed)",
                self.name
            )));
        }
        {
            let mut l = self.shared.lock();
            l.armed_max = Some(settings.max_pw_us.min(hard_max));
            l.last_alive_sent = Some(Instant::now());
        }
        self.armed = Some(settings);
        Ok(())
    }

    fn set_pulse_width(&mut self, pw_us: u16) -> Result<(), DeviceError> {
        let n = self.info.as_ref().map(|i| i.n_channels.max(1)).unwrap_or(1) as usize;
        let mut pw = vec![0u16; n];
        pw[0] = pw_us;
        self.check_link()?;
        if let Some(settings) = self.armed {
            // After a stall longer than the watchdog the command is stale and the board
            // has cut the output: send STOP instead, never the SET.
            let watchdog_ms = match settings.watchdog_ms {
                0 => crate::limits::WATCHDOG_MS,
                ms => ms,
            };
            let since = {
                let l = self.shared.lock();
                l.armed_max.and(l.last_alive_sent).map(|t| t.elapsed())
            };
            if let Some(since) = since
                && since > Duration::from_millis(u64::from(watchdog_ms))
            {
                self.armed = None;
                let _ = self.send_tracked(Msg::Stop);
                return Err(DeviceError::Fault(DeviceFault::HostStalled {
                    stalled_ms: since.as_millis().min(u32::MAX as u128) as u32,
                    watchdog_ms,
                }));
            }
        }
        self.send_tracked(Msg::Set { pw_us: pw }).map(|_| ())
    }

    fn keep_alive(&mut self) -> Result<(), DeviceError> {
        self.send_tracked(Msg::Ping).map(|_| ())
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        self.armed = None;
        let seq = self.send_tracked(Msg::Stop)?;
        match self.wait_ack(seq, "STOP") {
            Ok(_) => Ok(()),
            Err(DeviceError::Timeout(_)) => {
                // Once more: STOP is idempotent.
                let seq = self.send_tracked(Msg::Stop)?;
                self.wait_ack(seq, "STOP").map(|_| ())
            }
            Err(e) => Err(e),
        }
    }

    fn applied_pw_us(&self) -> u16 {
        self.shared.lock().applied_pw_us
    }

    fn output_state(&self) -> OutputState {
        match self.shared.lock().state {
            Some(state_code::ARMED) => OutputState::Armed,
            Some(state_code::FAULTED) => OutputState::Faulted,
            _ => OutputState::Idle,
        }
    }

    fn take_fault(&mut self) -> Option<DeviceFault> {
        let mut l = self.shared.lock();
        if let Some(f) = l.faults.pop_front() {
            return Some(f);
        }
        if let Some(why) = &l.disconnected
            && !l.disconnect_reported
        {
            let f = DeviceFault::Disconnected(why.clone());
            l.disconnect_reported = true;
            return Some(f);
        }
        None
    }

    fn stop_handle(&self) -> StopHandle {
        let writer = self.writer.clone();
        let shared = self.shared.clone();
        Arc::new(move || {
            // Never panics: a poisoned lock is taken over, write errors are ignored
            // (the device watchdog is the backstop). Blocks at most one frame write of
            // another thread plus our own, each bounded by the write timeout.
            let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                // Track its ACK like any other frame (the reader holds this lock only
                // for the handling of one read's frames); from now on not armed.
                let _ = writer.send_with(Msg::Stop, |seq| shared.lock().register(seq, &Msg::Stop));
            }));
        })
    }

    fn describe(&self) -> String {
        match &self.info {
            Some(i) => format!("{} (FSP/{} fw {})", self.name, i.protocol, i.firmware),
            None => self.name.clone(),
        }
    }
}

impl Drop for FspStimulator {
    fn drop(&mut self) {
        let _ = self.writer.send(Msg::Stop);
    }
}

/// The board's goniometer: ANGLE frames from an [`FspStimulator`]'s port.
pub struct FspAngleSensor {
    shared: Arc<Shared>,
    name: String,
}

impl FspAngleSensor {
    /// Wait up to `timeout` for at least one sample to be buffered.
    pub fn wait_sample(&self, timeout: Duration) -> bool {
        wait_on(&self.shared, timeout, |l| {
            (!l.samples.is_empty() || l.disconnected.is_some()).then_some(())
        })
        .is_some()
            && !self.shared.lock().samples.is_empty()
    }
}

impl AngleSensor for FspAngleSensor {
    fn drain(&mut self) -> Result<Vec<AngleSample>, DeviceError> {
        let mut l = self.shared.lock();
        if l.samples.is_empty()
            && let Some(why) = &l.disconnected
        {
            return Err(DeviceError::Fault(DeviceFault::Disconnected(why.clone())));
        }
        Ok(l.samples.drain(..).collect())
    }

    fn describe(&self) -> String {
        self.name.clone()
    }
}
