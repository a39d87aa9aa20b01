//! The FSP/1 host driver: a [`Stimulator`] over a serial port, and the board's
//! goniometer (ANGLE frames) as an [`AngleSensor`] sharing the same port.
//!
//! Threads: the caller's control loop writes frames (SET/PING/…); a reader thread
//! decodes replies (ACK tracking, FAULTs, ANGLE samples) and notices hang-ups. The
//! writer is a `try_clone`d port behind a mutex that only ever guards one short frame
//! write (bounded by a write timeout), so the [`StopHandle`] — the emergency-stop
//! path — never waits behind the control loop for more than one frame.

use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::SerialPort;

use super::fsp::{Accept, Frame, FrameDecoder, Msg, PROTOCOL_VERSION, fault_code, state_code};
use super::{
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

/// Link counters (for the session log and the supervisor).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LinkStats {
    pub frames_sent: u64,
    pub acks_received: u64,
    /// ACKs that never came (timed out, or skipped by a later ACK).
    pub acks_lost: u64,
    /// ACKs that came after being counted lost.
    pub acks_late: u64,
    /// ACKs for a seq the host did not send (or sent by the stop handle unregistered).
    pub acks_unexpected: u64,
    pub lost_in_a_row: u32,
    pub faults_received: u64,
    pub angle_samples: u64,
    pub angle_samples_dropped: u64,
    /// Corrupt frames the host's decoder dropped.
    pub bad_frames: u64,
    /// Last ACKed seq and when (since open).
    pub last_ack_seq: Option<u8>,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    seq: u8,
    sent: Instant,
    expect: Expect,
}

/// What the ACK of a frame must report, fixed when the frame is sent (docs/SAFETY.md,
/// "ACK checks").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Expect {
    /// SET while armed: state armed, this width applied (latching rules below).
    Armed { expected_us: u16 },
    /// Any frame while not armed: nothing applied. `stopped`: a STOP, so not armed.
    Off { stopped: bool },
    /// ARM: nothing applied yet (its state is checked by `arm`).
    Arm,
    /// PING while armed (not sent by this host): not checked.
    Unchecked,
}

use crate::limits::MIN_PRODUCIBLE_PW_US;

/// Whether a board may report `applied` for an expected width `expected`.
pub fn applied_matches(expected: u16, applied: u16) -> bool {
    applied == expected || (expected < MIN_PRODUCIBLE_PW_US && applied == 0)
}

#[derive(Default)]
struct LinkState {
    pending: VecDeque<Pending>,
    recently_lost: VecDeque<u8>,
    applied_pw_us: u16,
    state: Option<u8>,
    faults: VecDeque<DeviceFault>,
    lost_acks_reported: bool,
    info: Option<(u8, DeviceInfo)>,
    disconnected: Option<String>,
    disconnect_reported: bool,
    samples: VecDeque<AngleSample>,
    angle_epoch: u64,
    last_angle_ms: Option<u32>,
    stats: LinkStats,
    /// The host's view: armed with this effective maximum (µs), or not armed.
    armed_max: Option<u16>,
    /// When the last SET or ARM went out while armed (host stall detection).
    last_alive_sent: Option<Instant>,
    /// The board reported a watchdog or stop-button fault since the last ARM.
    board_fault_latched: bool,
    /// An ACK check failed: the reader sends STOP as soon as it releases the lock.
    stop_requested: bool,
}

impl LinkState {
    /// Register a frame about to go out (under the writer lock, in wire order).
    fn register(&mut self, seq: u8, msg: &Msg) {
        let expect = match msg {
            Msg::Set { pw_us } => match self.armed_max {
                Some(max) => Expect::Armed {
                    expected_us: pw_us.first().copied().unwrap_or(0).min(max),
                },
                None => Expect::Off { stopped: false },
            },
            Msg::Stop => {
                self.armed_max = None;
                Expect::Off { stopped: true }
            }
            Msg::Arm { .. } => Expect::Arm,
            _ if self.armed_max.is_some() => Expect::Unchecked,
            _ => Expect::Off { stopped: false },
        };
        if matches!(msg, Msg::Set { .. } | Msg::Arm { .. }) && self.armed_max.is_some() {
            self.last_alive_sent = Some(Instant::now());
        }
        self.stats.frames_sent += 1;
        self.pending.push_back(Pending {
            seq,
            sent: Instant::now(),
            expect,
        });
    }

    /// Check an ACK against what its frame expected; a failure stops stimulation.
    fn check_ack(&mut self, expect: Expect, state: u8, applied: &[u16]) {
        let first = applied.first().copied().unwrap_or(0);
        let others_on = applied.iter().skip(1).any(|&p| p != 0);
        let fault = match expect {
            Expect::Armed { expected_us } => {
                if state != state_code::ARMED {
                    // After a board fault (already reported) the board is not armed.
                    (!self.board_fault_latched).then(|| DeviceFault::StateMismatch {
                        state,
                        expected: "armed".into(),
                    })
                } else if !applied_matches(expected_us, first) || others_on {
                    Some(DeviceFault::AppliedMismatch {
                        commanded_us: expected_us,
                        applied_us: if others_on {
                            applied.iter().copied().max().unwrap_or(0)
                        } else {
                            first
                        },
                    })
                } else {
                    None
                }
            }
            Expect::Off { .. } | Expect::Arm if first != 0 || others_on => {
                Some(DeviceFault::AppliedMismatch {
                    commanded_us: 0,
                    applied_us: applied.iter().copied().max().unwrap_or(0),
                })
            }
            Expect::Off { stopped: true } if state == state_code::ARMED => {
                Some(DeviceFault::StateMismatch {
                    state,
                    expected: "stopped".into(),
                })
            }
            _ => None,
        };
        if let Some(f) = fault {
            self.armed_max = None;
            self.stop_requested = true;
            push_fault(self, f);
        }
    }
}

struct Shared {
    link: Mutex<LinkState>,
    cond: Condvar,
    quit: AtomicBool,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, LinkState> {
        self.link.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The write side, shared by the control loop and every stop handle.
struct Writer {
    port: Mutex<Box<dyn SerialPort>>,
    seq: AtomicU8,
}

impl Writer {
    /// Assign the next seq and write the frame; returns the seq used.
    fn send(&self, msg: Msg) -> io::Result<u8> {
        self.send_with(msg, |_| {})
    }

    /// As `send`, calling `before_write(seq)` (under the writer lock, so seqs reach the
    /// wire in order) before the bytes go out.
    fn send_with(&self, msg: Msg, before_write: impl FnOnce(u8)) -> io::Result<u8> {
        let mut port = self.port.lock().unwrap_or_else(|p| p.into_inner());
        let seq = self.seq.fetch_add(1, Ordering::SeqCst);
        let bytes = Frame::new(seq, msg).encode();
        before_write(seq);
        port.write_all(&bytes)?;
        port.flush()?;
        Ok(seq)
    }
}

/// FSP/1 stimulator on a serial port.
pub struct FspStimulator {
    name: String,
    config: FspConfig,
    writer: Arc<Writer>,
    shared: Arc<Shared>,
    reader: Option<JoinHandle<()>>,
    info: Option<DeviceInfo>,
    armed: Option<ArmSettings>,
}

impl FspStimulator {
    /// Open `path` at 115200 8N1 with the default [`FspConfig`].
    pub fn open(path: &str) -> Result<Self, DeviceError> {
        Self::open_with(path, FspConfig::default())
    }

    pub fn open_with(path: &str, config: FspConfig) -> Result<Self, DeviceError> {
        let port = open_port(path, config.baud)?;
        Self::from_port(port, format!("serial:{path}"), config)
    }

    /// Use an already open port (e.g. one end of `TTYPort::pair()`).
    pub fn from_port(
        port: Box<dyn SerialPort>,
        name: impl Into<String>,
        config: FspConfig,
    ) -> Result<Self, DeviceError> {
        let name = name.into();
        let _ = port.clear(serialport::ClearBuffer::Input);
        let mut reader_port = port.try_clone().map_err(to_io)?;
        reader_port
            .set_timeout(Duration::from_millis(5))
            .map_err(to_io)?;
        let mut port = port;
        port.set_timeout(config.write_timeout).map_err(to_io)?;
        let shared = Arc::new(Shared {
            link: Mutex::new(LinkState::default()),
            cond: Condvar::new(),
            quit: AtomicBool::new(false),
        });
        let writer = Arc::new(Writer {
            port: Mutex::new(port),
            seq: AtomicU8::new(0),
        });
        let sh = shared.clone();
        let cfg = config.clone();
        let pname = name.clone();
        let w2 = writer.clone();
        let reader = std::thread::Builder::new()
            .name("fsp-reader".into())
            .spawn(move || reader_loop(reader_port, sh, w2, cfg, pname))
            .map_err(DeviceError::Io)?;
        Ok(Self {
            name,
            config,
            writer,
            shared,
            reader: Some(reader),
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

fn to_io(e: serialport::Error) -> DeviceError {
    DeviceError::Io(io::Error::other(e))
}

/// Open a serial port 8N1, no flow control, close-on-exec.
pub fn open_port(path: &str, baud: u32) -> Result<Box<dyn SerialPort>, DeviceError> {
    let builder = serialport::new(path, baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(Duration::from_millis(20));
    #[cfg(unix)]
    {
        use std::os::fd::AsRawFd;
        let port = builder.open_native().map_err(|e| {
            DeviceError::Io(io::Error::other(format!(
                "cannot open serial port {path}: {e}"
            )))
        })?;
        super::emulator::set_cloexec(port.as_raw_fd());
        Ok(Box::new(port))
    }
    #[cfg(not(unix))]
    {
        builder.open().map_err(|e| {
            DeviceError::Io(io::Error::other(format!(
                "cannot open serial port {path}: {e}"
            )))
        })
    }
}

fn reader_loop(
    mut port: Box<dyn SerialPort>,
    shared: Arc<Shared>,
    writer: Arc<Writer>,
    cfg: FspConfig,
    name: String,
) {
    let mut dec = FrameDecoder::new(Accept::FromDevice);
    let mut buf = [0u8; 512];
    let mut frames = Vec::new();
    while !shared.quit.load(Ordering::SeqCst) {
        let r = port.read(&mut buf);
        frames.clear();
        let mut hangup = None;
        match r {
            Ok(0) => {
                hangup = Some(format!(
                    "{name}: the device closed the connection (end of file)"
                ))
            }
            Ok(n) => dec.push_with(&buf[..n], |f| frames.push(f)),
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {}
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
            Err(e) => {
                hangup = Some(format!(
                    "{name}: the device closed the connection or was unplugged ({e})"
                ))
            }
        }
        let now = Instant::now();
        let mut l = shared.lock();
        l.stats.bad_frames = dec.stats().bad_frames;
        for f in frames.drain(..) {
            handle_frame(&mut l, f, &cfg);
        }
        sweep_lost(&mut l, now, &cfg);
        if let Some(why) = hangup {
            if l.disconnected.is_none() {
                l.disconnected = Some(why);
            }
            drop(l);
            shared.cond.notify_all();
            return;
        }
        let stop_now = std::mem::take(&mut l.stop_requested);
        drop(l);
        shared.cond.notify_all();
        if stop_now {
            // A failed ACK check: STOP from here, without waiting for the control loop.
            let _ = writer.send_with(Msg::Stop, |seq| shared.lock().register(seq, &Msg::Stop));
        }
    }
}

fn handle_frame(l: &mut LinkState, f: Frame, cfg: &FspConfig) {
    match f.msg {
        Msg::Info {
            proto,
            n_channels,
            hard_max_pw_us,
            pulse_hz,
            firmware,
        } => {
            l.info = Some((
                f.seq,
                DeviceInfo {
                    protocol: proto,
                    n_channels,
                    hard_max_pw_us,
                    pulse_hz,
                    firmware,
                },
            ));
        }
        Msg::Ack {
            seq_acked,
            state,
            applied_pw_us,
        } => {
            l.stats.acks_received += 1;
            let applied = applied_pw_us.first().copied().unwrap_or(0);
            if let Some(pos) = l.pending.iter().position(|p| p.seq == seq_acked) {
                // Everything sent before it and still unanswered was lost.
                for _ in 0..pos {
                    if let Some(p) = l.pending.pop_front() {
                        note_lost(l, p.seq, cfg);
                    }
                }
                let p = l.pending.pop_front();
                l.stats.last_ack_seq = Some(seq_acked);
                l.state = Some(state);
                l.applied_pw_us = applied;
                l.stats.lost_in_a_row = 0;
                l.lost_acks_reported = false;
                if let Some(p) = p {
                    l.check_ack(p.expect, state, &applied_pw_us);
                }
            } else if let Some(pos) = l.recently_lost.iter().position(|s| *s == seq_acked) {
                l.recently_lost.remove(pos);
                l.stats.acks_late += 1;
                // Stale: the state it reports is older than what we know.
            } else {
                // Not ours to match (e.g. after a seq wrap); trust the device's state.
                l.stats.acks_unexpected += 1;
                l.stats.last_ack_seq = Some(seq_acked);
                l.state = Some(state);
                l.applied_pw_us = applied;
            }
        }
        Msg::Fault { code, detail } => {
            l.stats.faults_received += 1;
            let fault = match code {
                fault_code::WATCHDOG => {
                    l.applied_pw_us = 0;
                    l.state = Some(state_code::FAULTED);
                    l.board_fault_latched = true;
                    DeviceFault::Watchdog { detail }
                }
                fault_code::BAD_FRAMES => DeviceFault::BadFrames { count: detail },
                fault_code::STOP_BUTTON => {
                    l.applied_pw_us = 0;
                    l.state = Some(state_code::FAULTED);
                    l.board_fault_latched = true;
                    DeviceFault::StopButton
                }
                fault_code::OVER_LIMIT => DeviceFault::OverLimit {
                    requested_us: detail,
                },
                other => {
                    DeviceFault::Other(format!("unknown FAULT code {other} (detail {detail})"))
                }
            };
            push_fault(l, fault);
        }
        Msg::Angle { t_ms, angle_cdeg } => {
            if let Some(prev) = l.last_angle_ms
                && t_ms < prev
                && prev - t_ms > u32::MAX / 2
            {
                l.angle_epoch += 1;
            }
            l.last_angle_ms = Some(t_ms);
            let t = (l.angle_epoch << 32) + t_ms as u64;
            let sample = AngleSample {
                t_s: t as f64 / 1000.0,
                angle_rad: (angle_cdeg as f64 / 100.0).to_radians(),
            };
            l.stats.angle_samples += 1;
            if l.samples.len() >= cfg.max_buffered_samples.max(1) {
                l.samples.pop_front();
                l.stats.angle_samples_dropped += 1;
            }
            l.samples.push_back(sample);
        }
        // Host → device frames are filtered by the decoder.
        _ => {}
    }
}

fn push_fault(l: &mut LinkState, f: DeviceFault) {
    if l.faults.len() >= 64 {
        l.faults.pop_front();
    }
    l.faults.push_back(f);
}

fn note_lost(l: &mut LinkState, seq: u8, cfg: &FspConfig) {
    l.stats.acks_lost += 1;
    l.stats.lost_in_a_row += 1;
    if l.recently_lost.len() >= 32 {
        l.recently_lost.pop_front();
    }
    l.recently_lost.push_back(seq);
    if l.stats.lost_in_a_row >= cfg.max_lost_acks_in_a_row && !l.lost_acks_reported {
        l.lost_acks_reported = true;
        let n = l.stats.lost_in_a_row;
        push_fault(l, DeviceFault::LostAcks { in_a_row: n });
    }
}

fn sweep_lost(l: &mut LinkState, now: Instant, cfg: &FspConfig) {
    while let Some(p) = l.pending.front().copied() {
        if now.duration_since(p.sent) < cfg.ack_timeout {
            break;
        }
        l.pending.pop_front();
        note_lost(l, p.seq, cfg);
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
        self.shared.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.reader.take() {
            let _ = t.join();
        }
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
