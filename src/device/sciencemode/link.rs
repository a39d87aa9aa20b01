//! The serial link both ScienceMode drivers share: a writer behind a mutex (the control
//! loop and every stop handle write through it, one short frame at a time, bounded by
//! the write timeout) and a reader thread that decodes replies into an inbox and
//! notices hang-ups. Protocol logic stays in the driver, on the control thread, so a
//! stalled control loop sends nothing (the device's own watchdog then stops output).

use std::collections::VecDeque;
use std::io::{self, Write};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serialport::SerialPort;

use crate::device::ports::{ReadEvent, ReaderThread, open_port, split_port};
use crate::device::{DeviceError, DeviceFault};

/// A decoded packet from the device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Incoming {
    pub number: u8,
    pub command: u16,
    pub data: Vec<u8>,
}

/// A protocol's streaming decoder as the reader thread uses it.
pub trait WireDecoder: Send + 'static {
    fn feed(&mut self, bytes: &[u8], out: &mut Vec<Incoming>);
    fn corrupt_frames(&self) -> u64;
}

pub use crate::device::ports::PortSettings;

#[derive(Default)]
struct Inbox {
    packets: VecDeque<Incoming>,
    disconnected: Option<String>,
    corrupt_frames: u64,
    received: u64,
}

struct Shared {
    inbox: Mutex<Inbox>,
    cond: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inbox> {
        self.inbox.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The write side, cloneable into stop handles.
pub type PortWriter = Arc<Mutex<Box<dyn SerialPort>>>;

/// A stop handle that writes the protocol's stop frame straight to the port, bypassing
/// the control loop (emergency stop, signals, panic hook); it never panics.
pub fn stop_handle(
    writer: PortWriter,
    seq: Arc<std::sync::atomic::AtomicU8>,
    stop_frame: fn(&std::sync::atomic::AtomicU8) -> Vec<u8>,
) -> crate::device::StopHandle {
    Arc::new(move || {
        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let _ = write_frame(&writer, &stop_frame(&seq));
        }));
    })
}

/// Write one frame; errors are returned, never panics.
pub fn write_frame(port: &PortWriter, bytes: &[u8]) -> io::Result<()> {
    let mut p = port.lock().unwrap_or_else(|e| e.into_inner());
    p.write_all(bytes)?;
    p.flush()
}

pub struct Link {
    name: String,
    writer: PortWriter,
    shared: Arc<Shared>,
    _reader: ReaderThread,
}

/// At most this many undelivered packets are kept (oldest dropped).
const MAX_INBOX: usize = 4096;

impl Link {
    pub fn open(
        path: &str,
        settings: PortSettings,
        name: String,
        decoder: impl WireDecoder,
    ) -> Result<Self, DeviceError> {
        let port = open_port(path, &settings)?;
        Self::from_port(port, name, settings.write_timeout, decoder)
    }

    pub fn from_port(
        port: Box<dyn SerialPort>,
        name: String,
        write_timeout: Duration,
        mut decoder: impl WireDecoder,
    ) -> Result<Self, DeviceError> {
        let (port, reader_port) = split_port(port, write_timeout)?;
        let shared = Arc::new(Shared {
            inbox: Mutex::new(Inbox::default()),
            cond: Condvar::new(),
        });
        let sh = shared.clone();
        let mut got = Vec::new();
        let reader =
            ReaderThread::spawn("sciencemode-reader", reader_port, name.clone(), move |ev| {
                let hangup = match ev {
                    ReadEvent::Bytes(b) => {
                        decoder.feed(b, &mut got);
                        None
                    }
                    ReadEvent::Quiet => None,
                    ReadEvent::Hangup(why) => Some(why),
                };
                if got.is_empty() && hangup.is_none() {
                    return;
                }
                let mut l = sh.lock();
                l.corrupt_frames = decoder.corrupt_frames();
                l.received += got.len() as u64;
                for p in got.drain(..) {
                    if l.packets.len() >= MAX_INBOX {
                        l.packets.pop_front();
                    }
                    l.packets.push_back(p);
                }
                if let Some(why) = hangup {
                    l.disconnected.get_or_insert(why);
                }
                drop(l);
                sh.cond.notify_all();
            })?;
        Ok(Self {
            name,
            writer: Arc::new(Mutex::new(port)),
            shared,
            _reader: reader,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn writer(&self) -> PortWriter {
        self.writer.clone()
    }

    /// Why the link is gone, if it is.
    pub fn disconnected(&self) -> Option<String> {
        self.shared.lock().disconnected.clone()
    }

    pub fn corrupt_frames(&self) -> u64 {
        self.shared.lock().corrupt_frames
    }

    pub fn check(&self) -> Result<(), DeviceError> {
        match self.disconnected() {
            Some(why) => Err(DeviceError::Fault(DeviceFault::Disconnected(why))),
            None => Ok(()),
        }
    }

    /// Write a frame; a failure marks the link disconnected.
    pub fn send(&self, bytes: &[u8]) -> Result<(), DeviceError> {
        self.check()?;
        write_frame(&self.writer, bytes).map_err(|e| {
            let why = if e.kind() == io::ErrorKind::TimedOut {
                format!("{}: write timed out (device not reading)", self.name)
            } else {
                format!("{}: write failed: {e}", self.name)
            };
            let mut l = self.shared.lock();
            l.disconnected.get_or_insert(why.clone());
            DeviceError::Fault(DeviceFault::Disconnected(why))
        })
    }

    /// Everything received since the last call.
    pub fn take(&self) -> Vec<Incoming> {
        self.shared.lock().packets.drain(..).collect()
    }

    /// Wait up to `timeout` for new packets (or a hang-up); returns what arrived.
    pub fn wait(&self, timeout: Duration) -> Vec<Incoming> {
        let deadline = Instant::now() + timeout;
        let mut l = self.shared.lock();
        while l.packets.is_empty() && l.disconnected.is_none() {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            l = match self.shared.cond.wait_timeout(l, deadline - now) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
        l.packets.drain(..).collect()
    }
}

/// An ack the driver is waiting for.
#[derive(Debug, Clone, Copy)]
pub struct Pending {
    pub number: u8,
    pub ack: u16,
    pub sent: Instant,
    /// The pulse width this packet commands (updates), to report once acknowledged.
    pub pw_us: Option<u16>,
}

/// Ack bookkeeping: matched by packet number and ack command, older unanswered ones
/// are lost, too many lost in a row is a fault.
#[derive(Debug, Default)]
pub struct AckTracker {
    pending: VecDeque<Pending>,
    pub lost_total: u64,
    pub lost_in_a_row: u32,
    pub acked: u64,
}

impl AckTracker {
    pub fn sent(&mut self, p: Pending) {
        if self.pending.len() >= 256 {
            self.pending.pop_front();
            self.note_lost();
        }
        self.pending.push_back(p);
    }

    fn note_lost(&mut self) {
        self.lost_total += 1;
        self.lost_in_a_row += 1;
    }

    /// Match a reply; everything sent before it and unanswered is lost.
    pub fn matched(&mut self, number: u8, command: u16) -> Option<Pending> {
        let pos = self
            .pending
            .iter()
            .position(|p| p.number == number && p.ack == command)?;
        for _ in 0..pos {
            self.pending.pop_front();
            self.note_lost();
        }
        self.acked += 1;
        self.lost_in_a_row = 0;
        self.pending.pop_front()
    }

    /// Count acks older than `timeout` as lost.
    pub fn sweep(&mut self, now: Instant, timeout: Duration) {
        while let Some(p) = self.pending.front() {
            if now.duration_since(p.sent) < timeout {
                break;
            }
            self.pending.pop_front();
            self.note_lost();
        }
    }

    pub fn clear(&mut self) {
        self.pending.clear();
        self.lost_in_a_row = 0;
    }

    pub fn is_pending(&self, number: u8, ack: u16) -> bool {
        self.pending
            .iter()
            .any(|p| p.number == number && p.ack == ack)
    }
}
