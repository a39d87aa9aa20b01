//! Emulated devices on pseudo-terminals: [`serve`] runs any [`EmulatedDevice`] (the
//! FSP/1 board, a RehaStim2, a RehaMove3) on a pty master in real time (`fes-ilc
//! emulate`); [`ThreadedRunner`] runs one in a thread for tests and benchmarks.

use std::io::{self, Read};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};

use super::{EmulatorCore, EmulatorStatus};

/// Why [`serve`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServeExit {
    /// The host closed the port (after having connected).
    PeerClosed,
    /// The stop flag was set (SIGTERM, shutdown).
    Stopped,
}

/// Set `FD_CLOEXEC` on a descriptor (child processes must not keep a pty alive).
pub fn set_cloexec(fd: i32) {
    // SAFETY: fcntl on a descriptor we own; failure is harmless.
    unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFD);
        if flags >= 0 {
            libc::fcntl(fd, libc::F_SETFD, flags | libc::FD_CLOEXEC);
        }
    }
}

fn set_nonblocking(fd: i32) {
    // SAFETY: as above.
    unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        if flags >= 0 {
            libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK);
        }
    }
}

/// A pseudo-terminal for an emulator: the master side and the slave's path.
pub struct EmulatorPty {
    pub master: TTYPort,
    /// The slave end, kept open until the host connects (so the master does not see a
    /// hang-up before anyone has opened the path).
    pub slave: Option<TTYPort>,
    pub path: String,
    /// Serve on after the host closes the port, like a board that stays plugged in
    /// (`emulate --stay-plugged`): the next host that opens the path finds it again.
    pub stay_plugged: bool,
    /// The slave end as [`serve`] holds it between two hosts (see `stay_plugged`).
    held: Option<std::fs::File>,
}

impl EmulatorPty {
    pub fn open() -> io::Result<Self> {
        let (mut master, slave) = TTYPort::pair().map_err(io::Error::other)?;
        let path = slave
            .name()
            .ok_or_else(|| io::Error::other("pty has no slave path"))?;
        set_cloexec(master.as_raw_fd());
        set_cloexec(slave.as_raw_fd());
        set_nonblocking(master.as_raw_fd());
        master
            .set_timeout(Duration::from_millis(1))
            .map_err(io::Error::other)?;
        Ok(Self {
            master,
            slave: Some(slave),
            path,
            stay_plugged: false,
            held: None,
        })
    }

    /// A host has opened the path: drop our ends of the slave so its close is a hang-up.
    pub fn host_arrived(&mut self) {
        self.slave = None;
        self.held = None;
    }

    /// Whether the slave end is held open here (before the first host, or between two).
    pub fn slave_held(&self) -> bool {
        self.slave.is_some() || self.held.is_some()
    }

    /// Between two hosts: hold the slave end so the master sees no hang-up while the
    /// path waits for the next host.
    pub fn hold_slave(&mut self) -> io::Result<()> {
        use std::os::unix::fs::OpenOptionsExt;
        self.held = Some(
            std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .custom_flags(libc::O_NOCTTY)
                .open(&self.path)?,
        );
        Ok(())
    }
}

/// A device an emulator serves on a pty: its logic, with no I/O. [`serve`] feeds it the
/// host's bytes and the passing of real time and writes what it sends; FSP/1 boards
/// ([`EmulatorCore`]) and the ScienceMode devices (`sciencemode::emu::EmulatedRig`,
/// whose goniometer stream goes to a second pty) are served by the same loop.
pub trait EmulatedDevice: Send + 'static {
    type Status: Clone + Send + 'static;
    /// Real time has passed by `dt` (always called before the bytes that arrived meanwhile
    /// are fed): bytes for the host to `out`, bytes for the second pty to `side`.
    fn advance(&mut self, dt: Duration, out: &mut Vec<u8>, side: &mut Vec<u8>);
    /// Host bytes arrived now.
    fn feed(&mut self, bytes: &[u8], out: &mut Vec<u8>);
    /// A snapshot now (called once a loop turn, after the output went out).
    fn status(&mut self) -> Self::Status;
    /// Whether `now` differs from `before` in what the operator or a test watches.
    fn changed(before: &Self::Status, now: &Self::Status) -> bool;
    /// Power down (output off); the last status, marked not running.
    fn shutdown(&mut self) -> Self::Status;
}

impl EmulatedDevice for EmulatorCore {
    type Status = EmulatorStatus;
    fn advance(&mut self, dt: Duration, out: &mut Vec<u8>, _side: &mut Vec<u8>) {
        self.advance_into(dt, out);
    }
    fn feed(&mut self, bytes: &[u8], out: &mut Vec<u8>) {
        self.feed_into(bytes, out);
    }
    fn status(&mut self) -> EmulatorStatus {
        EmulatorCore::status(self)
    }
    fn changed(before: &EmulatorStatus, now: &EmulatorStatus) -> bool {
        now.applied_pw_us != before.applied_pw_us
            || now.state != before.state
            || now.faults_sent != before.faults_sent
            || now.connected != before.connected
    }
    fn shutdown(&mut self) -> EmulatorStatus {
        EmulatorCore::shutdown(self);
        let mut st = EmulatorCore::status(self);
        st.running = false;
        st
    }
}

/// Run `device` on a pty master in real time until the host closes the port (after it
/// connected; with `pty.stay_plugged` only when `stop` is set: the device stays on
/// between hosts) or `stop` is set. `side`, if given, is the second pty the device's
/// side stream goes to (its slave end stays open, so lines queue until a host reads).
/// `on_status` is called whenever [`EmulatedDevice::changed`] says so (and once at the
/// start and the end, with `running=false`). Output that does not fit a pty's buffer is
/// dropped (a real UART does not wait for the host either).
pub fn serve<D: EmulatedDevice>(
    device: &mut D,
    mut pty: EmulatorPty,
    side: Option<EmulatorPty>,
    stop: &AtomicBool,
    mut on_status: impl FnMut(&D::Status),
) -> io::Result<ServeExit> {
    let mut buf = [0u8; 1024];
    let mut out = Vec::with_capacity(1024);
    let mut side_out = Vec::with_capacity(256);
    let mut last_status = device.status();
    on_status(&last_status);
    let mut last_tick = Instant::now();
    let mut host_seen = false;
    let exit = loop {
        if stop.load(Ordering::SeqCst) {
            break ServeExit::Stopped;
        }
        out.clear();
        side_out.clear();
        let read = pty.master.read(&mut buf);
        // The clock catches up before the bytes are fed, so a frame is stamped when it
        // arrived, not when the loop last ran: a late loop must not make the watchdog
        // fire earlier than the host's own silence.
        let now = Instant::now();
        let dt = now - last_tick;
        if dt >= Duration::from_micros(500) {
            last_tick = now;
            device.advance(dt, &mut out, &mut side_out);
        }
        let hung_up = match read {
            Ok(0) => true,
            Ok(n) => {
                device.feed(&buf[..n], &mut out);
                if !host_seen {
                    host_seen = true;
                    // The host has the slave open now: drop ours so its close is a hang-up.
                    pty.host_arrived();
                }
                false
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut
                        | io::ErrorKind::WouldBlock
                        | io::ErrorKind::Interrupted
                ) =>
            {
                false
            }
            Err(e) if !host_seen => {
                if !pty.slave_held() {
                    return Err(e);
                }
                // Spurious before connection; back off.
                std::thread::sleep(Duration::from_millis(1));
                false
            }
            Err(_) => true,
        };
        if hung_up && host_seen {
            if !pty.stay_plugged {
                break ServeExit::PeerClosed;
            }
            // The host has gone; the device stays on for the next one.
            pty.hold_slave()?;
            host_seen = false;
        }
        if !out.is_empty() {
            write_all_or_drop(&pty.master, &out);
        }
        if let Some(side) = &side
            && !side_out.is_empty()
        {
            write_all_or_drop(&side.master, &side_out);
        }
        let st = device.status();
        if D::changed(&last_status, &st) {
            on_status(&st);
            last_status = st;
        }
    };
    on_status(&device.shutdown());
    Ok(exit)
}

fn write_all_or_drop(port: &TTYPort, mut data: &[u8]) {
    let mut tries = 0;
    while !data.is_empty() && tries < 3 {
        // SAFETY: write(2) on our own descriptor with a valid buffer.
        let n = unsafe {
            libc::write(
                port.as_raw_fd(),
                data.as_ptr() as *const libc::c_void,
                data.len(),
            )
        };
        if n > 0 {
            data = &data[n as usize..];
        } else {
            tries += 1;
            if n < 0 {
                let e = io::Error::last_os_error();
                if e.kind() != io::ErrorKind::Interrupted {
                    return; // full (EAGAIN) or hung up: drop, like a UART would
                }
            }
        }
    }
}

/// An emulated device served on a pty (and a second one for its side stream) in a
/// background thread: tests, benchmarks, the TUI demo.
pub struct ThreadedRunner<D: EmulatedDevice> {
    path: String,
    side_path: Option<String>,
    status: Arc<Mutex<D::Status>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<io::Result<ServeExit>>>,
}

/// The FSP/1 board emulator in a thread.
pub type PtyEmulator = ThreadedRunner<EmulatorCore>;

impl PtyEmulator {
    /// Open a pty and serve `core` on it.
    pub fn spawn(core: EmulatorCore) -> io::Result<PtyEmulator> {
        ThreadedRunner::start(core, false, "fsp-emulator")
    }
}

impl<D: EmulatedDevice> ThreadedRunner<D> {
    /// Open a pty (and, with `side`, a second one) and serve `device` on it.
    pub fn start(mut device: D, side: bool, thread_name: &str) -> io::Result<Self> {
        let pty = EmulatorPty::open()?;
        let side = if side {
            Some(EmulatorPty::open()?)
        } else {
            None
        };
        let path = pty.path.clone();
        let side_path = side.as_ref().map(|s| s.path.clone());
        let status = Arc::new(Mutex::new(device.status()));
        let stop = Arc::new(AtomicBool::new(false));
        let (s2, st2) = (status.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name(thread_name.into())
            .spawn(move || {
                serve(&mut device, pty, side, &st2, |st| {
                    if let Ok(mut g) = s2.lock() {
                        *g = st.clone();
                    }
                })
            })?;
        Ok(Self {
            path,
            side_path,
            status,
            stop,
            thread: Some(thread),
        })
    }

    /// The slave path the host opens.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The second pty's slave path (the side stream), if there is one.
    pub fn side_path(&self) -> Option<&str> {
        self.side_path.as_deref()
    }

    pub fn status(&self) -> D::Status {
        self.status
            .lock()
            .map(|g| g.clone())
            .unwrap_or_else(|p| p.into_inner().clone())
    }

    /// Poll the status until `pred` holds or `timeout` passes.
    pub fn wait_for(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&D::Status) -> bool,
    ) -> Option<D::Status> {
        super::super::clock::poll_until(timeout, || self.status(), &mut pred)
    }

    /// Stop serving and close the ptys (the host sees the device unplugged).
    pub fn shutdown(mut self) -> io::Result<ServeExit> {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| io::Error::other("emulator thread panicked"))?,
            None => Ok(ServeExit::Stopped),
        }
    }
}

impl<D: EmulatedDevice> Drop for ThreadedRunner<D> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
