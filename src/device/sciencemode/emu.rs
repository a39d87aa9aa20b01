//! What both ScienceMode emulators share: a simulated subject driven by pulse width ×
//! current, the goniometer served as `t_ms,angle_deg` text lines on a second pty, the
//! real-time serve loop and a threaded runner for tests.

use std::io;
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serialport::TTYPort;

use crate::device::emulator::EmulatorPty;
use crate::plant::arm::{SimConfig, SimulatedArm};
use crate::plant::subject::SubjectParams;

/// The current at which a subject's pulse-width parameters hold: the emulated subject
/// feels `pulse width × current / REFERENCE_CURRENT_MA`.
pub const REFERENCE_CURRENT_MA: f64 = 40.0;

/// Device errors an emulator can be told to raise.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Injection {
    /// SM2 StimulationError −1 (emergency switch pressed or not connected).
    KillSwitch,
    /// SM2 StimulationError −2 / SM4 channel electrode error (needs ≥ 15 mA on SM4).
    Electrode,
    /// SM2 StimulationError −3 (stimulation module).
    Module,
    /// SM4 channel timeout error.
    Timeout,
    /// SM4 channel low-current error.
    LowCurrent,
    /// The device stops answering (a half-dead cable): it still reads and obeys.
    Mute,
}

impl std::str::FromStr for Injection {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "kill-switch" => Injection::KillSwitch,
            "electrode" => Injection::Electrode,
            "module" => Injection::Module,
            "timeout" => Injection::Timeout,
            "low-current" => Injection::LowCurrent,
            "mute" => Injection::Mute,
            _ => {
                return Err(format!(
                    "unknown error '{s}' (kill-switch, electrode, module, timeout, low-current, mute)"
                ));
            }
        })
    }
}

/// A snapshot of an emulated device (the `--status-file` line).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EmuStatus {
    pub t_ms: u64,
    /// Pulse width and current applied now (0 when not stimulating).
    pub pw_us: u16,
    pub current_ma: f64,
    pub stimulating: bool,
    /// The protocol's mode name ("start", "initialised", "started" / "idle", "ready", "running").
    pub mode: &'static str,
    pub frames: u64,
    pub bad_frames: u64,
    /// Stop commands received (StopChannelListMode / Ml_Stop).
    pub stop_frames: u64,
    /// How stimulation last ended: "none", "host", "watchdog", "error:NAME".
    pub last_stop: String,
    pub watchdog_stops: u64,
    pub errors_sent: u64,
    pub connected: bool,
    pub running: bool,
    /// Wall time the last stop frame arrived (serve loop; not in the line).
    pub last_stop_frame_at: Option<Instant>,
    /// Wall time stimulation last ended for any reason (serve loop).
    pub last_output_off_at: Option<Instant>,
}

impl EmuStatus {
    pub fn line(&self) -> String {
        format!(
            "pw_us={} current_ma={} stimulating={} mode={} t_ms={} frames={} bad_frames={} stop_frames={} last_stop={} watchdog_stops={} errors_sent={} connected={} running={}",
            self.pw_us,
            self.current_ma,
            self.stimulating as u8,
            self.mode,
            self.t_ms,
            self.frames,
            self.bad_frames,
            self.stop_frames,
            self.last_stop,
            self.watchdog_stops,
            self.errors_sent,
            self.connected as u8,
            self.running as u8
        )
    }

    /// Value of `key` in a [`line`](Self::line).
    pub fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
        line.split_whitespace()
            .find_map(|kv| kv.strip_prefix(key)?.strip_prefix('='))
    }
}

/// A protocol's device logic with no I/O.
pub trait DeviceCore: Send {
    /// Host bytes arrive at emulator time `now`.
    fn feed(&mut self, now: Duration, bytes: &[u8], out: &mut Vec<u8>);
    /// Time passes (watchdogs, Init beacons, pending injections).
    fn tick(&mut self, now: Duration, out: &mut Vec<u8>);
    fn inject(&mut self, what: Injection, now: Duration, out: &mut Vec<u8>);
    fn status(&self) -> EmuStatus;
    /// Power down: output off.
    fn shutdown(&mut self);
}

/// A device core with a simulated subject behind it.
pub struct EmulatedRig {
    pub core: Box<dyn DeviceCore>,
    arm: SimulatedArm,
    now: Duration,
    next_angle: Duration,
    /// Injection due once stimulation has run this long (emulator time).
    scheduled: Option<(Injection, Duration)>,
    stimulated_for: Duration,
}

impl EmulatedRig {
    pub fn new(core: Box<dyn DeviceCore>, subject: &str, seed: u64) -> Result<Self, String> {
        let params = SubjectParams::builtin(subject).ok_or_else(|| {
            format!(
                "unknown subject '{subject}' (built-in: unimpaired-1, unimpaired-2, stroke-1, stroke-2)"
            )
        })?;
        Ok(Self {
            core,
            arm: SimulatedArm::new(params, SimConfig::default(), seed),
            now: Duration::ZERO,
            next_angle: Duration::ZERO,
            scheduled: None,
            stimulated_for: Duration::ZERO,
        })
    }

    /// Raise `what` once stimulation has run for `after` in total.
    pub fn schedule(&mut self, what: Injection, after: Duration) {
        self.scheduled = Some((what, after));
    }

    pub fn feed(&mut self, bytes: &[u8], out: &mut Vec<u8>) {
        self.core.feed(self.now, bytes, out);
    }

    pub fn inject(&mut self, what: Injection, out: &mut Vec<u8>) {
        self.core.inject(what, self.now, out);
    }

    /// Advance by `dt` in ≤ 1 ms steps; device bytes to `out`, angle lines to `angle`.
    pub fn advance(&mut self, dt: Duration, out: &mut Vec<u8>, angle: &mut Vec<u8>) {
        let end = self.now + dt;
        while self.now < end {
            let step = (end - self.now).min(Duration::from_millis(1));
            self.now += step;
            self.core.tick(self.now, out);
            let st = self.core.status();
            if st.stimulating {
                self.stimulated_for += step;
            }
            if let Some((what, after)) = self.scheduled
                && self.stimulated_for >= after
            {
                self.scheduled = None;
                self.core.inject(what, self.now, out);
            }
            let st = self.core.status();
            let effective = if st.stimulating {
                st.pw_us as f64 * st.current_ma / REFERENCE_CURRENT_MA
            } else {
                0.0
            };
            self.arm.command(effective.min(1000.0));
            self.arm.advance(step.as_secs_f64());
            if self.now >= self.next_angle {
                let stamp = self.next_angle;
                while self.next_angle <= self.now {
                    self.next_angle += Duration::from_millis(10);
                }
                if let Some(rad) = self.arm.read_goniometer() {
                    angle.extend(
                        format!("{},{:.3}\n", stamp.as_millis(), rad.to_degrees()).as_bytes(),
                    );
                }
            }
        }
    }
}

fn write_or_drop(port: &TTYPort, mut data: &[u8]) {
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
            if n < 0 && io::Error::last_os_error().kind() != io::ErrorKind::Interrupted {
                return;
            }
        }
    }
}

/// Why [`serve`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServeExit {
    PeerClosed,
    Stopped,
}

/// Requests from other threads to a running emulator.
#[derive(Default)]
pub struct Control {
    pub stop: AtomicBool,
    pub inject: Mutex<Vec<Injection>>,
    /// The goniometer stream stops (a sensor unplugged); the device goes on.
    pub angle_silent: AtomicBool,
    /// The goniometer keeps sending with its clock running, but the angle stays at the
    /// value it had (a sensor no longer following the arm).
    pub angle_frozen: AtomicBool,
}

/// Run `rig` in real time on `stim` (the protocol) and `angle` (the goniometer text
/// stream) until the host closes the stimulator port after connecting (or, with
/// `stim.stay_plugged`, only until stop is set: the device stays on between hosts, as a
/// real one does when a host program exits).
/// `on_status` sees every change of output, mode, stop count or connection.
pub fn serve(
    rig: &mut EmulatedRig,
    mut stim: EmulatorPty,
    angle: EmulatorPty,
    control: &Control,
    mut on_status: impl FnMut(&EmuStatus),
) -> io::Result<ServeExit> {
    use std::io::Read;
    let mut buf = [0u8; 1024];
    let mut out = Vec::with_capacity(1024);
    let mut angle_out = Vec::with_capacity(256);
    let mut last = rig.core.status();
    on_status(&last);
    let mut last_tick = Instant::now();
    let mut host_seen = false;
    let mut stop_at = None;
    let mut frozen_deg: Option<String> = None;
    let mut off_at = None;
    // Keep the angle slave open: lines queue (up to the pty buffer) until a host reads.
    let _angle_slave = angle.slave;
    let exit = loop {
        if control.stop.load(Ordering::SeqCst) {
            break ServeExit::Stopped;
        }
        out.clear();
        angle_out.clear();
        for what in control
            .inject
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default()
        {
            rig.inject(what, &mut out);
        }
        let read = stim.master.read(&mut buf);
        // Catch the clock up before feeding: a frame is stamped when it arrived.
        let now = Instant::now();
        let dt = now - last_tick;
        if dt >= Duration::from_micros(500) {
            last_tick = now;
            rig.advance(dt, &mut out, &mut angle_out);
        }
        match read {
            Ok(0) => {
                if host_seen {
                    if !stim.stay_plugged {
                        break ServeExit::PeerClosed;
                    }
                    // The host has gone; the device stays on for the next one.
                    stim.hold_slave()?;
                    host_seen = false;
                }
            }
            Ok(n) => {
                rig.feed(&buf[..n], &mut out);
                if !host_seen {
                    host_seen = true;
                    stim.host_arrived();
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut
                        | io::ErrorKind::WouldBlock
                        | io::ErrorKind::Interrupted
                ) => {}
            Err(e) => {
                if host_seen {
                    if !stim.stay_plugged {
                        break ServeExit::PeerClosed;
                    }
                    stim.hold_slave()?;
                    host_seen = false;
                    continue;
                }
                if stim.slave_held() {
                    std::thread::sleep(Duration::from_millis(1));
                } else {
                    return Err(e);
                }
            }
        }
        if !out.is_empty() {
            write_or_drop(&stim.master, &out);
        }
        if !angle_out.is_empty() && !control.angle_silent.load(Ordering::SeqCst) {
            if control.angle_frozen.load(Ordering::SeqCst) {
                angle_out = freeze_lines(&angle_out, &mut frozen_deg);
            }
            write_or_drop(&angle.master, &angle_out);
        }
        let mut st = rig.core.status();
        if st.stop_frames != last.stop_frames {
            stop_at = Some(Instant::now());
        }
        if last.stimulating && !st.stimulating {
            off_at = Some(Instant::now());
        }
        st.last_stop_frame_at = stop_at;
        st.last_output_off_at = off_at;
        if st.pw_us != last.pw_us
            || st.stimulating != last.stimulating
            || st.mode != last.mode
            || st.stop_frames != last.stop_frames
            || st.errors_sent != last.errors_sent
            || st.connected != last.connected
        {
            on_status(&st);
        }
        last = st;
    };
    rig.core.shutdown();
    let mut st = rig.core.status();
    st.running = false;
    st.last_stop_frame_at = stop_at;
    st.last_output_off_at = off_at;
    on_status(&st);
    Ok(exit)
}

/// An emulator served on two ptys in a background thread (tests).
pub struct ThreadedEmulator {
    pub stim_path: String,
    pub angle_path: String,
    status: Arc<Mutex<EmuStatus>>,
    control: Arc<Control>,
    thread: Option<std::thread::JoinHandle<io::Result<ServeExit>>>,
}

impl ThreadedEmulator {
    pub fn spawn(mut rig: EmulatedRig) -> io::Result<Self> {
        let stim = EmulatorPty::open()?;
        let angle = EmulatorPty::open()?;
        let (stim_path, angle_path) = (stim.path.clone(), angle.path.clone());
        let status = Arc::new(Mutex::new(rig.core.status()));
        let control = Arc::new(Control::default());
        let (s2, c2) = (status.clone(), control.clone());
        let thread = std::thread::Builder::new()
            .name("sciencemode-emulator".into())
            .spawn(move || {
                serve(&mut rig, stim, angle, &c2, |st| {
                    if let Ok(mut g) = s2.lock() {
                        *g = st.clone();
                    }
                })
            })?;
        Ok(Self {
            stim_path,
            angle_path,
            status,
            control,
            thread: Some(thread),
        })
    }

    pub fn status(&self) -> EmuStatus {
        self.status
            .lock()
            .map(|g| g.clone())
            .unwrap_or_else(|p| p.into_inner().clone())
    }

    pub fn inject(&self, what: Injection) {
        if let Ok(mut v) = self.control.inject.lock() {
            v.push(what);
        }
    }

    /// The goniometer stops sending (the device keeps going).
    pub fn silence_angle(&self) {
        self.control.angle_silent.store(true, Ordering::SeqCst);
    }

    /// The goniometer's angle freezes at its current value; its clock keeps running.
    pub fn freeze_angle(&self) {
        self.control.angle_frozen.store(true, Ordering::SeqCst);
    }

    /// Poll until `pred` holds or `timeout` passes.
    pub fn wait_for(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&EmuStatus) -> bool,
    ) -> Option<EmuStatus> {
        crate::device::clock::poll_until(timeout, || self.status(), &mut pred)
    }

    /// Stop serving and close both ptys (the host sees the device unplugged).
    pub fn shutdown(mut self) -> io::Result<ServeExit> {
        self.control.stop.store(true, Ordering::SeqCst);
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| io::Error::other("emulator thread panicked"))?,
            None => Ok(ServeExit::Stopped),
        }
    }
}

impl Drop for ThreadedEmulator {
    fn drop(&mut self) {
        self.control.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// `t_ms,angle_deg` lines with every angle replaced by the first one seen frozen.
fn freeze_lines(lines: &[u8], frozen_deg: &mut Option<String>) -> Vec<u8> {
    let mut out = Vec::with_capacity(lines.len());
    for line in String::from_utf8_lossy(lines).lines() {
        if let Some((t, a)) = line.split_once(',') {
            let a = frozen_deg.get_or_insert_with(|| a.to_string());
            out.extend(format!("{t},{a}\n").as_bytes());
        }
    }
    out
}
