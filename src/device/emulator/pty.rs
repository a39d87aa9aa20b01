//! The emulated board on a pseudo-terminal: [`serve`] runs an [`EmulatorCore`] on a pty
//! master in real time (`fes-ilc emulate`); [`PtyEmulator`] runs one in a thread for
//! tests and benchmarks.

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

/// Run `core` on a pty master in real time until the host closes the port (after it
/// connected) or `stop` is set. `on_status` is called whenever applied output, state
/// or fault count change (and once at the start and the end, with `running=false`).
/// Output that does not fit the pty buffer is dropped (a real UART does not wait for
/// the host either).
pub fn serve(
    core: &mut EmulatorCore,
    mut pty: EmulatorPty,
    stop: &AtomicBool,
    mut on_status: impl FnMut(&EmulatorStatus),
) -> io::Result<ServeExit> {
    let mut buf = [0u8; 512];
    let mut out = Vec::with_capacity(1024);
    let mut last_status = core.status();
    on_status(&last_status);
    let mut last_tick = Instant::now();
    let mut host_seen = false;
    let exit = loop {
        if stop.load(Ordering::SeqCst) {
            break ServeExit::Stopped;
        }
        out.clear();
        let read = pty.master.read(&mut buf);
        // The clock catches up before the bytes are fed, so a frame is stamped when it
        // arrived, not when the loop last ran: a late loop must not make the watchdog
        // fire earlier than the host's own silence.
        let now = Instant::now();
        let dt = now - last_tick;
        if dt >= Duration::from_micros(500) {
            last_tick = now;
            core.advance_into(dt, &mut out);
        }
        match read {
            Ok(0) => {
                if host_seen {
                    if !pty.stay_plugged {
                        break ServeExit::PeerClosed;
                    }
                    pty.hold_slave()?;
                    host_seen = false;
                }
            }
            Ok(n) => {
                core.feed_into(&buf[..n], &mut out);
                if !host_seen {
                    host_seen = true;
                    // The host has the slave open now: drop ours so its close is a hang-up.
                    pty.slave = None;
                    pty.held = None;
                }
            }
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {}
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => {
                if host_seen {
                    if !pty.stay_plugged {
                        break ServeExit::PeerClosed;
                    }
                    // The host has gone; the board waits for the next one.
                    pty.hold_slave()?;
                    host_seen = false;
                    continue;
                }
                if pty.slave.is_some() || pty.held.is_some() {
                    // Spurious before connection; back off.
                    std::thread::sleep(Duration::from_millis(1));
                } else {
                    return Err(e);
                }
            }
        }
        if !out.is_empty() {
            write_all_or_drop(&mut pty.master, &out);
        }
        let st = core.status();
        if st.applied_pw_us != last_status.applied_pw_us
            || st.state != last_status.state
            || st.faults_sent != last_status.faults_sent
            || st.connected != last_status.connected
        {
            on_status(&st);
            last_status = st;
        }
    };
    core.shutdown();
    let mut st = core.status();
    st.running = false;
    on_status(&st);
    Ok(exit)
}

fn write_all_or_drop(port: &mut TTYPort, mut data: &[u8]) {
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

/// An emulator served on a pty in a background thread (tests, benchmarks).
pub struct PtyEmulator {
    path: String,
    status: Arc<Mutex<EmulatorStatus>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<io::Result<ServeExit>>>,
}

impl PtyEmulator {
    /// Open a pty and serve `core` on it.
    pub fn spawn(mut core: EmulatorCore) -> io::Result<PtyEmulator> {
        let pty = EmulatorPty::open()?;
        let path = pty.path.clone();
        let status = Arc::new(Mutex::new(core.status()));
        let stop = Arc::new(AtomicBool::new(false));
        let (s2, st2) = (status.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("fsp-emulator".into())
            .spawn(move || {
                serve(&mut core, pty, &st2, |st| {
                    if let Ok(mut g) = s2.lock() {
                        *g = st.clone();
                    }
                })
            })?;
        Ok(PtyEmulator {
            path,
            status,
            stop,
            thread: Some(thread),
        })
    }

    /// The slave path the host opens.
    pub fn path(&self) -> &str {
        &self.path
    }

    pub fn status(&self) -> EmulatorStatus {
        self.status
            .lock()
            .map(|g| g.clone())
            .unwrap_or_else(|p| p.into_inner().clone())
    }

    /// Poll the status until `pred` holds or `timeout` passes.
    pub fn wait_for(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&EmulatorStatus) -> bool,
    ) -> Option<EmulatorStatus> {
        super::super::clock::poll_until(timeout, || self.status(), &mut pred)
    }

    /// Stop serving and close the pty master (the host sees a hang-up).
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

impl Drop for PtyEmulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
