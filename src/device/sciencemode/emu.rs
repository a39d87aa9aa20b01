//! What both ScienceMode emulators share: a simulated subject driven by pulse width ×
//! current, the goniometer served as `t_ms,angle_deg` text lines on a second pty, the
//! rig the emulator runner serves (`device::emulator::serve`) and its threaded runner
//! for tests.

use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::device::emulator::{EmulatedDevice, ServeExit, ThreadedRunner};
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
    requests: Arc<Requests>,
    /// The goniometer's angle once frozen (`Requests::angle_frozen`).
    frozen_deg: Option<String>,
    /// Wall-clock marks the status carries (`last_stop_frame_at`, `last_output_off_at`).
    last_seen: (u64, bool),
    stop_at: Option<Instant>,
    off_at: Option<Instant>,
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
            requests: Arc::new(Requests::default()),
            frozen_deg: None,
            last_seen: (0, false),
            stop_at: None,
            off_at: None,
        })
    }

    /// Where other threads ask this rig for errors and sensor faults.
    pub fn requests(&self) -> Arc<Requests> {
        self.requests.clone()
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

/// Requests from other threads to a running rig (tests, the TUI demo).
#[derive(Default)]
pub struct Requests {
    pub inject: Mutex<Vec<Injection>>,
    /// The goniometer stream stops (a sensor unplugged); the device goes on.
    pub angle_silent: AtomicBool,
    /// The goniometer keeps sending with its clock running, but the angle stays at the
    /// value it had (a sensor no longer following the arm).
    pub angle_frozen: AtomicBool,
}

/// The rig as [`serve`](crate::device::emulator::serve) runs it: device bytes on the
/// first pty, the goniometer's `t_ms,angle_deg` lines on the second.
impl EmulatedDevice for EmulatedRig {
    type Status = EmuStatus;
    fn advance(&mut self, dt: Duration, out: &mut Vec<u8>, angle: &mut Vec<u8>) {
        let asked = self
            .requests
            .inject
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default();
        for what in asked {
            self.inject(what, out);
        }
        let from = angle.len();
        EmulatedRig::advance(self, dt, out, angle);
        if self.requests.angle_silent.load(Ordering::SeqCst) {
            angle.truncate(from);
        } else if self.requests.angle_frozen.load(Ordering::SeqCst) {
            let frozen = freeze_lines(&angle[from..], &mut self.frozen_deg);
            angle.truncate(from);
            angle.extend(frozen);
        }
    }
    fn feed(&mut self, bytes: &[u8], out: &mut Vec<u8>) {
        EmulatedRig::feed(self, bytes, out);
    }
    fn status(&mut self) -> EmuStatus {
        let mut st = self.core.status();
        let (stops, stimulating) = self.last_seen;
        if st.stop_frames != stops {
            self.stop_at = Some(Instant::now());
        }
        if stimulating && !st.stimulating {
            self.off_at = Some(Instant::now());
        }
        self.last_seen = (st.stop_frames, st.stimulating);
        st.last_stop_frame_at = self.stop_at;
        st.last_output_off_at = self.off_at;
        st
    }
    fn changed(before: &EmuStatus, now: &EmuStatus) -> bool {
        now.pw_us != before.pw_us
            || now.stimulating != before.stimulating
            || now.mode != before.mode
            || now.stop_frames != before.stop_frames
            || now.errors_sent != before.errors_sent
            || now.connected != before.connected
    }
    fn shutdown(&mut self) -> EmuStatus {
        self.core.shutdown();
        let mut st = EmulatedDevice::status(self);
        st.running = false;
        st
    }
}

/// A ScienceMode emulator served on two ptys in a background thread (tests): the
/// device's (`stim_path`) and the goniometer stream's (`angle_path`).
pub struct ThreadedEmulator {
    pub stim_path: String,
    pub angle_path: String,
    requests: Arc<Requests>,
    runner: ThreadedRunner<EmulatedRig>,
}

impl ThreadedEmulator {
    pub fn spawn(rig: EmulatedRig) -> io::Result<Self> {
        let requests = rig.requests();
        let runner = ThreadedRunner::start(rig, true, "sciencemode-emulator")?;
        Ok(Self {
            stim_path: runner.path().to_string(),
            angle_path: runner.side_path().unwrap_or_default().to_string(),
            requests,
            runner,
        })
    }

    pub fn status(&self) -> EmuStatus {
        self.runner.status()
    }

    pub fn inject(&self, what: Injection) {
        if let Ok(mut v) = self.requests.inject.lock() {
            v.push(what);
        }
    }

    /// The goniometer stops sending (the device keeps going).
    pub fn silence_angle(&self) {
        self.requests.angle_silent.store(true, Ordering::SeqCst);
    }

    /// The goniometer's angle freezes at its current value; its clock keeps running.
    pub fn freeze_angle(&self) {
        self.requests.angle_frozen.store(true, Ordering::SeqCst);
    }

    /// Poll until `pred` holds or `timeout` passes.
    pub fn wait_for(
        &self,
        timeout: Duration,
        pred: impl FnMut(&EmuStatus) -> bool,
    ) -> Option<EmuStatus> {
        self.runner.wait_for(timeout, pred)
    }

    /// Stop serving and close both ptys (the host sees the device unplugged).
    pub fn shutdown(self) -> io::Result<ServeExit> {
        self.runner.shutdown()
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
