//! The guided workflow without a UI (docs/DESIGN.md): a control thread that owns the
//! devices and the subject profile and runs one step at a time on command — sensor
//! zeroing ([`super::zeroing`]), electrode check ([`super::electrode_check`]),
//! model (pretrain or load), session ([`super::engine`] with a
//! [`super::record`] writer) — and reports [`WorkflowEvent`]s on a channel. It never waits
//! for a consumer.
//!
//! Profiles (docs/FORMATS.md): the thread works on one [`Profile`]. With a [`ProfileStore`] it
//! lists, creates, edits and selects profiles on command, and writes every result into
//! the selected profile as it happens: the zero offset after zeroing, an electrode-check
//! history entry after the check, the model reference (path + content hash) after the
//! model step, the last session after a session. Without a store (the demo) the profile
//! lives in memory only.
//!
//! Model step: an explicit `--model` file, else the profile's own model (used when its
//! file is there and its content hash matches; otherwise [`ModelEvent::Warning`] says why
//! and it is pretrained again), else the cache for the profile's pretraining
//! configuration: its simulated subject (`sim:NAME`), or all built-in subjects for a
//! serial device.
//!
//! Safety (docs/SAFETY.md): the emergency stop is the shared [`EmergencyStop`] (flag + device stop
//! handles). Front ends call [`EmergencyStop::trigger`] themselves, directly from their
//! key/signal handlers, so STOP reaches the stimulator without going through this
//! thread's queue; the running step sees the flag on its next tick and ends. After a stop
//! no step starts until [`WorkflowCommand::AcknowledgeStop`]. Pause after trial is the
//! shared flag [`Workflow::pause`], set directly by the front end as well.
//!
//! In `auto` mode (the demo) the thread runs the steps in order by itself until
//! [`WorkflowCommand::TakeControl`] arrives or a stop happens.

use super::electrode_check::{CheckConfig, ElectrodeCheckError, check_electrodes};
use super::engine::{Devices, SessionConfig, SessionEngine};
use super::events::{SessionEvent, StopCause};
use super::record::{MODEL_FILE, RecordConfig, RecordWriter};
use super::safety::EmergencyStop;
use super::zeroing::{ZeroingConfig, ZeroingError, rfc3339_utc, zero_sensor};
use crate::control::factory::{self, ControllerGains};
use crate::device::{AngleSample, AngleSensor, Clock, DeviceError, DeviceFault, Stimulator};
use crate::device::{DeviceSpec, open_devices};
use crate::model::cache;
use crate::model::hammerstein::HammersteinModel;
use crate::model::identify::IrcKind;
use crate::model::pretrain::{PretrainConfig, PretrainEvent};
use crate::plant::{SimConfig, SubjectParams};
use crate::profile::{
    ArmSide, LastSession, ModelRef, Profile, ProfileStore, RangeOfMotion, Verdict, ZeroOffset,
};
use crate::signal::{TS_S, Trajectory};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The steps this thread runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorkflowStep {
    Zeroing,
    Electrodes,
    Model,
    Session,
}

impl WorkflowStep {
    pub const ORDER: [WorkflowStep; 4] = [
        WorkflowStep::Zeroing,
        WorkflowStep::Electrodes,
        WorkflowStep::Model,
        WorkflowStep::Session,
    ];
}

/// Commands to the control thread.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkflowCommand {
    Start(WorkflowStep),
    /// Also a stop (the front end has normally triggered the shared stop already).
    EmergencyStop,
    /// Allow new starts after a stop.
    AcknowledgeStop,
    /// Auto mode ends: steps run only on `Start`.
    TakeControl,
    /// Hold the session after the running trial's rest (sets [`Workflow::pause`]).
    PauseAfterTrial,
    /// Continue a held session (clears [`Workflow::pause`]).
    Resume,
    /// Report the store's profiles ([`WorkflowEvent::Profiles`]).
    ListProfiles,
    /// Work on this profile (by id) from now on; opens its device.
    SelectProfile(String),
    /// Create and save a new profile; `device` is `sim:SUBJECT` or `serial:PATH`.
    CreateProfile {
        id: String,
        device: String,
    },
    /// Set one field of a stored profile (`stimulation.max_pw_us`, `device.stimulator` …).
    EditProfile {
        id: String,
        key: String,
        value: String,
    },
    Quit,
}

#[derive(Debug, Clone, PartialEq)]
pub enum ZeroingEvent {
    /// During the capture.
    Progress {
        /// Angle with the offset in force before this capture removed.
        live_angle_deg: f64,
        spread_deg: f64,
        rate_hz: f64,
        fraction: f64,
    },
    Accepted {
        offset_deg: f64,
        spread_deg: f64,
        rate_hz: f64,
        timestamp: String,
    },
    Rejected {
        reason: String,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub enum ElectrodeEvent {
    Started {
        ramp_us_per_s: f64,
        cap_us: f64,
    },
    /// One sample of the ramp (zeroed angle), every 50 ms.
    Sample {
        t_s: f64,
        angle_deg: f64,
        pw_us: f64,
        ramping_up: bool,
    },
    Done {
        threshold_us: Option<f64>,
        gain_deg_per_100us: Option<f64>,
        verdict: Verdict,
        advice: String,
        /// Comparison with the profile's previous check, if there was one.
        history: Option<String>,
    },
    /// The check was cut short (emergency stop, sensor silence, device fault).
    Stopped {
        cause: StopCause,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub enum ModelEvent {
    Started {
        source: String,
    },
    Progress {
        stage: String,
        fraction: Option<f64>,
        /// e_MSE of a finished NN identification recursion (rad²).
        e_mse_rad2: Option<f64>,
    },
    /// The profile's model could not be used (file missing, unreadable, or its content
    /// hash differs from the profile's): the workflow pretrains again.
    Warning {
        message: String,
    },
    Ready {
        source: String,
        nn_e_mse_rad2: Option<f64>,
        poly_e_mse_rad2: Option<f64>,
    },
}

/// One file of the profiles directory.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileEntry {
    pub id: String,
    pub path: Option<PathBuf>,
    /// The profile, or why the file is not valid.
    pub profile: Result<Profile, String>,
}

/// What the control thread reports.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkflowEvent {
    StepStarted(WorkflowStep),
    Zeroing(ZeroingEvent),
    Electrodes(ElectrodeEvent),
    Model(ModelEvent),
    /// A session begins: what runs and where its record goes.
    SessionStarted {
        controller: String,
        trajectory: String,
        record_dir: Option<PathBuf>,
    },
    Session(SessionEvent),
    /// The session's record is closed (after `Session(Finished)`).
    RecordSaved(PathBuf),
    StepFinished {
        step: WorkflowStep,
        ok: bool,
    },
    /// The profiles directory (with a store), sorted by id.
    Profiles {
        dir: Option<PathBuf>,
        profiles: Vec<ProfileEntry>,
    },
    /// The profile in use: after selection and after every change (`saved`: the file
    /// written, `None` when it lives in memory only).
    Profile {
        profile: Box<Profile>,
        saved: Option<PathBuf>,
    },
    /// The device of the profile in use: its name and whether it is connected.
    Device {
        name: String,
        connected: Result<String, String>,
    },
    /// Auto mode ran every step (or was taken over).
    AutoFinished,
    Error(String),
}

/// What the workflow runs on.
#[derive(Debug, Clone)]
pub struct WorkflowConfig {
    /// The simulated subject behind `sim` devices (and of the default profile).
    pub subject: SubjectParams,
    pub controller: String,
    pub trajectory: Trajectory,
    pub iterations: usize,
    pub trial_s: f64,
    pub rest_s: f64,
    pub seed: u64,
    /// x times real time for simulated devices; `None` = as fast as possible.
    pub speed: Option<f64>,
    pub pretrain: PretrainConfig,
    /// An explicit model file instead of the profile's model or the cache.
    pub model_path: Option<PathBuf>,
    /// Model cache directory; `None`: [`cache::cache_dir`].
    pub models_dir: Option<PathBuf>,
    /// Root of the session records; `None` writes none.
    pub records: Option<PathBuf>,
    pub max_pw_us: Option<f64>,
    /// Profiles directory: list/create/edit/select, results written back. `None`: the
    /// default profile in memory only.
    pub profiles: Option<ProfileStore>,
    /// Run every step by itself (demo).
    pub auto: bool,
}

impl WorkflowConfig {
    pub fn new(subject: SubjectParams) -> Self {
        Self {
            subject,
            controller: factory::DEFAULT_CONTROLLER.into(),
            trajectory: Trajectory::default(),
            iterations: 10,
            trial_s: 24.0,
            rest_s: 15.0,
            seed: 1,
            speed: Some(1.0),
            pretrain: PretrainConfig::default(),
            model_path: None,
            models_dir: None,
            records: None,
            max_pw_us: None,
            profiles: None,
            auto: false,
        }
    }

    pub fn max_pw_us(&self) -> f64 {
        self.max_pw_us
            .unwrap_or_else(|| crate::limits::default_max_pw_us(self.subject.u_sat_us))
            .clamp(0.0, crate::limits::hard_max_pw_us())
    }

    /// The in-memory profile of the simulated subject, with this configuration's
    /// controller, trajectory, session lengths and limits (id = subject name).
    pub fn default_profile(&self) -> Profile {
        let mut p = Profile::new_sim("SIM", "unimpaired-1", ArmSide::Left)
            .expect("the built-in subject makes a valid profile");
        let id: String = self
            .subject
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '_'
                }
            })
            .take(64)
            .collect();
        if crate::profile::check_id(&id).is_ok() {
            p.id = id;
        }
        // `sim`: the configured subject (which may come from a subject file).
        p.device.stimulator = "sim".into();
        p.stimulation.max_pw_us = self.max_pw_us().round() as u16;
        p.range_of_motion = RangeOfMotion {
            min_deg: -15.0,
            max_deg: self.subject.theta_max_rad.to_degrees() - 5.0,
        };
        p.controller.name = self.controller.clone();
        p.session.trajectory = self.trajectory.to_string();
        p.session.iterations = self.iterations;
        p.session.trial_s = self.trial_s;
        p.session.rest_s = self.rest_s;
        p
    }
}

/// Default folder of session records: `$FES_ILC_RECORDS`, else the user's data
/// directory (`…/fes-ilc/records`, as `fes-ilc run` and `fes-ilc records`).
pub fn default_records_dir() -> PathBuf {
    super::record::records_dir(None)
        .unwrap_or_else(|_| std::env::temp_dir().join("fes-ilc").join("records"))
}

/// The handle of a running control thread.
pub struct Workflow {
    pub commands: Sender<WorkflowCommand>,
    pub events: Receiver<WorkflowEvent>,
    /// Pause after trial: set/cleared directly by the front end (a running session does
    /// not read `commands`).
    pub pause: Arc<AtomicBool>,
    /// Closed (disconnected) when the control thread has ended.
    pub done: Receiver<()>,
}

/// Start the control thread (devices of the default profile: the simulated subject).
pub fn spawn(cfg: WorkflowConfig, estop: EmergencyStop) -> anyhow::Result<Workflow> {
    let (ctx, crx) = mpsc::channel();
    let (etx, erx) = mpsc::channel();
    let (dtx, drx) = mpsc::channel::<()>();
    let pause = Arc::new(AtomicBool::new(false));
    let p2 = pause.clone();
    std::thread::Builder::new()
        .name("fes-ilc-control".into())
        .spawn(move || {
            let _done = dtx;
            let mut w = Control::new(cfg, estop.clone(), etx, p2);
            w.run(crx);
            // Whatever happened: no output when the control thread ends.
            estop.call_handles();
            if let Some(d) = w.devices.as_mut() {
                let _ = d.stimulator.stop();
            }
        })?;
    Ok(Workflow {
        commands: ctx,
        events: erx,
        pause,
        done: drx,
    })
}

/// Wall-clock anchor of a [`PacedClock`]; `None` re-anchors on the next wait.
type PaceAnchor = Arc<Mutex<Option<(Instant, Duration)>>>;

/// A simulated clock paced to the wall clock `speed` times real time from the moment it
/// is (re-)anchored at the start of each step (so time spent between steps, e.g.
/// pretraining, is not caught up in a burst). Hardware clocks run with `speed: None`.
struct PacedClock {
    inner: Box<dyn Clock>,
    speed: Option<f64>,
    anchor: PaceAnchor,
}

impl Clock for PacedClock {
    fn now(&self) -> Duration {
        self.inner.now()
    }
    fn wait_until(&mut self, t: Duration) {
        if let Some(speed) = self.speed {
            let (wall0, t0) = *self
                .anchor
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .get_or_insert_with(|| (Instant::now(), self.inner.now()));
            let wall = wall0 + t.saturating_sub(t0).div_f64(speed.max(1e-3));
            let now = Instant::now();
            if wall > now {
                std::thread::sleep(wall - now);
            }
        }
        self.inner.wait_until(t);
    }
    fn late_by(&self, deadline: Duration) -> Duration {
        let anchor = *self.anchor.lock().unwrap_or_else(|p| p.into_inner());
        match (self.speed, anchor) {
            // Session time the wall clock is past the deadline: a frozen TUI (Ctrl-Z,
            // SIGSTOP, a starved machine) shows up here, the engine then stops.
            (Some(speed), Some((wall0, t0))) => {
                let due = wall0 + deadline.saturating_sub(t0).div_f64(speed.max(1e-3));
                Instant::now()
                    .saturating_duration_since(due)
                    .mul_f64(speed.max(1e-3))
            }
            _ => self.inner.late_by(deadline),
        }
    }
}

/// Zeroing progress: passes the samples on to [`zero_sensor`] and reports the live angle,
/// spread and rate on the way (the first drain, stale samples, is not counted).
struct ZeroTap<'a> {
    inner: &'a mut dyn AngleSensor,
    tx: &'a Sender<WorkflowEvent>,
    prev_offset_deg: f64,
    duration_s: f64,
    drains: usize,
    samples: Vec<AngleSample>,
    next_report: usize,
}

impl AngleSensor for ZeroTap<'_> {
    fn drain(&mut self) -> Result<Vec<AngleSample>, DeviceError> {
        let batch = self.inner.drain()?;
        self.drains += 1;
        if self.drains == 1 {
            return Ok(batch);
        }
        self.samples.extend_from_slice(&batch);
        let n = self.samples.len();
        if n >= self.next_report && n > 1 {
            self.next_report = n + 10;
            let span = self.samples[n - 1].t_s - self.samples[0].t_s;
            let deg: Vec<f64> = self
                .samples
                .iter()
                .map(|s| s.angle_rad.to_degrees())
                .collect();
            let _ = self.tx.send(WorkflowEvent::Zeroing(ZeroingEvent::Progress {
                live_angle_deg: deg[n - 1] - self.prev_offset_deg,
                spread_deg: super::zeroing::moving_average_spread(&deg, 10),
                rate_hz: (n - 1) as f64 / span.max(1e-9),
                fraction: (span / self.duration_s).clamp(0.0, 1.0),
            }));
        }
        Ok(batch)
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

/// Electrode-check progress: the pulse width last commanded (shared with [`RampTap`]).
#[derive(Default)]
struct RampState {
    pw_us: f64,
    peak_us: f64,
    t0: Option<f64>,
    drains: usize,
}

struct StimTap<'a> {
    inner: &'a mut dyn Stimulator,
    state: Arc<Mutex<RampState>>,
}

impl Stimulator for StimTap<'_> {
    fn connect(&mut self) -> Result<crate::device::DeviceInfo, DeviceError> {
        self.inner.connect()
    }
    fn arm(&mut self, settings: crate::device::ArmSettings) -> Result<(), DeviceError> {
        self.inner.arm(settings)
    }
    fn set_pulse_width(&mut self, pw_us: u16) -> Result<(), DeviceError> {
        {
            let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
            s.pw_us = pw_us as f64;
            s.peak_us = s.peak_us.max(pw_us as f64);
        }
        self.inner.set_pulse_width(pw_us)
    }
    fn keep_alive(&mut self) -> Result<(), DeviceError> {
        self.inner.keep_alive()
    }
    fn stop(&mut self) -> Result<(), DeviceError> {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).pw_us = 0.0;
        self.inner.stop()
    }
    fn applied_pw_us(&self) -> u16 {
        self.inner.applied_pw_us()
    }
    fn output_state(&self) -> crate::device::OutputState {
        self.inner.output_state()
    }
    fn take_fault(&mut self) -> Option<DeviceFault> {
        self.inner.take_fault()
    }
    fn stop_handle(&self) -> crate::device::StopHandle {
        self.inner.stop_handle()
    }
    fn has_watchdog(&self) -> bool {
        self.inner.has_watchdog()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

struct RampTap<'a> {
    inner: &'a mut dyn AngleSensor,
    tx: &'a Sender<WorkflowEvent>,
    state: Arc<Mutex<RampState>>,
    zero_rad: f64,
}

impl AngleSensor for RampTap<'_> {
    fn drain(&mut self) -> Result<Vec<AngleSample>, DeviceError> {
        let batch = self.inner.drain()?;
        let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
        s.drains += 1;
        if let Some(last) = batch.last()
            && s.drains > 1
        {
            let t0 = *s.t0.get_or_insert(last.t_s);
            if s.drains.is_multiple_of(5) {
                let _ = self
                    .tx
                    .send(WorkflowEvent::Electrodes(ElectrodeEvent::Sample {
                        t_s: last.t_s - t0,
                        angle_deg: (last.angle_rad - self.zero_rad).to_degrees(),
                        pw_us: s.pw_us,
                        ramping_up: s.pw_us >= s.peak_us,
                    }));
            }
        }
        Ok(batch)
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

/// Controller gains from a profile's `[controller] gains` table.
fn profile_gains(p: &Profile) -> anyhow::Result<ControllerGains> {
    p.controller.controller_gains().map_err(anyhow::Error::msg)
}

struct Control {
    cfg: WorkflowConfig,
    estop: EmergencyStop,
    tx: Sender<WorkflowEvent>,
    pause: Arc<AtomicBool>,
    /// The profile in use and whether it lives in the store.
    profile: Profile,
    stored: bool,
    devices: Option<Devices>,
    device_name: String,
    anchor: PaceAnchor,
    /// Zero offset of this run's accepted zeroing.
    zero_offset_rad: Option<f64>,
    model: Option<HammersteinModel>,
    auto: bool,
}

impl Control {
    fn new(
        cfg: WorkflowConfig,
        estop: EmergencyStop,
        tx: Sender<WorkflowEvent>,
        pause: Arc<AtomicBool>,
    ) -> Self {
        let auto = cfg.auto;
        let profile = cfg.default_profile();
        let mut me = Self {
            cfg,
            estop,
            tx,
            pause,
            profile: profile.clone(),
            stored: false,
            devices: None,
            device_name: String::new(),
            anchor: Arc::new(Mutex::new(None)),
            zero_offset_rad: None,
            model: None,
            auto,
        };
        if me.cfg.profiles.is_some() {
            me.list_profiles();
        }
        me.use_profile(profile, false);
        me
    }

    fn emit(&self, ev: WorkflowEvent) {
        let _ = self.tx.send(ev);
    }

    fn list_profiles(&self) {
        let Some(store) = &self.cfg.profiles else {
            return;
        };
        match store.list() {
            Ok(list) => self.emit(WorkflowEvent::Profiles {
                dir: Some(store.dir().to_path_buf()),
                profiles: list
                    .into_iter()
                    .map(|l| ProfileEntry {
                        id: l.id,
                        path: Some(l.path),
                        profile: l.profile.map_err(|e| e.to_string()),
                    })
                    .collect(),
            }),
            Err(e) => self.emit(WorkflowEvent::Error(e.to_string())),
        }
    }

    /// Make `profile` the one in use and open its device.
    fn use_profile(&mut self, profile: Profile, stored: bool) {
        if let Some(d) = self.devices.as_mut() {
            let _ = d.stimulator.stop();
        }
        self.devices = None;
        // A new profile (or device) starts the workflow over: zeroing and model too.
        self.zero_offset_rad = None;
        self.model = None;
        self.profile = profile;
        self.stored = stored;
        let saved = if stored {
            self.cfg
                .profiles
                .as_ref()
                .and_then(|s| s.find(&self.profile.id).ok().flatten())
        } else {
            None
        };
        self.emit(WorkflowEvent::Profile {
            profile: Box::new(self.profile.clone()),
            saved,
        });
        let spec = self.profile.device.stimulator.clone();
        match self.open(&spec) {
            Ok(info) => self.emit(WorkflowEvent::Device {
                name: self.device_name.clone(),
                connected: Ok(info),
            }),
            Err(e) => {
                self.device_name = spec.clone();
                self.emit(WorkflowEvent::Device {
                    name: spec,
                    connected: Err(format!("{e:#}")),
                });
            }
        }
    }

    fn open(&mut self, spec: &str) -> anyhow::Result<String> {
        let mut spec: DeviceSpec = spec.parse()?;
        if let DeviceSpec::ScienceMode(sm) = &mut spec {
            sm.stim = Some(
                crate::device::sciencemode::profile::resolve(
                    sm.protocol,
                    Some(&self.profile.stimulation),
                    None,
                    None,
                    None,
                )
                .map_err(anyhow::Error::msg)?,
            );
        }
        let (params, sim) = match &spec {
            DeviceSpec::Sim(Some(name)) => (SubjectParams::resolve(name)?, true),
            DeviceSpec::Sim(None) => (self.cfg.subject.clone(), true),
            DeviceSpec::Serial(_) | DeviceSpec::ScienceMode(_) => (self.cfg.subject.clone(), false),
        };
        let angle = self.profile.device.angle.clone();
        let (mut d, name) = open_devices(
            &spec,
            &params,
            angle.as_deref(),
            self.cfg.seed,
            SimConfig::default().fatigue,
        )?;
        let info = d.stimulator.connect()?;
        self.estop.add_handle(d.stimulator.stop_handle());
        d.clock = Box::new(PacedClock {
            inner: d.clock,
            speed: if sim { self.cfg.speed } else { None },
            anchor: self.anchor.clone(),
        });
        self.devices = Some(d);
        self.device_name = name;
        Ok(format!(
            "{} ({} ch, max {} µs, {} Hz, firmware {})",
            self.device_name, info.n_channels, info.hard_max_pw_us, info.pulse_hz, info.firmware
        ))
    }

    /// Write the profile in use back to the store (if it lives there) and report it.
    fn save_profile(&mut self) {
        let saved = if self.stored
            && let Some(store) = &self.cfg.profiles
        {
            match store.save(&self.profile) {
                Ok(p) => Some(p),
                Err(e) => {
                    self.emit(WorkflowEvent::Error(format!("profile not saved: {e}")));
                    None
                }
            }
        } else {
            None
        };
        self.emit(WorkflowEvent::Profile {
            profile: Box::new(self.profile.clone()),
            saved,
        });
        if self.stored {
            self.list_profiles();
        }
    }

    fn store(&self) -> anyhow::Result<&ProfileStore> {
        self.cfg
            .profiles
            .as_ref()
            .ok_or_else(|| anyhow::anyhow!("no profiles directory (pass --profiles DIR)"))
    }

    fn select_profile(&mut self, id: &str) -> anyhow::Result<()> {
        if !self.stored && id == self.profile.id && self.store()?.find(id)?.is_none() {
            let p = self.profile.clone();
            self.use_profile(p, false);
            return Ok(());
        }
        let p = self.store()?.load(id)?;
        self.use_profile(p, true);
        Ok(())
    }

    fn create_profile(&mut self, id: &str, device: &str) -> anyhow::Result<()> {
        let sim = match device.parse::<DeviceSpec>()? {
            DeviceSpec::Sim(Some(n)) => n,
            _ => self.cfg.subject.name.clone(),
        };
        let sim = if crate::plant::BUILTIN_SUBJECTS.contains(&sim.as_str()) {
            sim
        } else {
            "unimpaired-1".to_string()
        };
        let mut p = Profile::new_sim(id, &sim, ArmSide::Left)?;
        p.device.stimulator = device.to_string();
        self.store()?.create(&p)?;
        self.list_profiles();
        Ok(())
    }

    fn edit_profile(&mut self, id: &str, key: &str, value: &str) -> anyhow::Result<()> {
        let store = self.store()?;
        let mut p = store.load(id)?;
        p.set(key, value)?;
        store.save(&p)?;
        self.list_profiles();
        if self.stored && self.profile.id == id {
            let reopen = p.device != self.profile.device;
            if reopen {
                self.use_profile(p, true);
            } else {
                self.profile = p;
                self.emit(WorkflowEvent::Profile {
                    profile: Box::new(self.profile.clone()),
                    saved: self
                        .cfg
                        .profiles
                        .as_ref()
                        .and_then(|s| s.find(id).ok().flatten()),
                });
            }
        }
        Ok(())
    }

    /// Handle one command; false = quit.
    fn command(&mut self, c: WorkflowCommand) -> bool {
        let r = match c {
            WorkflowCommand::Start(step) => {
                self.auto = false;
                self.start(step);
                Ok(())
            }
            WorkflowCommand::EmergencyStop => {
                self.estop.trigger(StopCause::Operator);
                Ok(())
            }
            WorkflowCommand::AcknowledgeStop => {
                self.estop.acknowledge();
                Ok(())
            }
            WorkflowCommand::TakeControl => {
                self.auto = false;
                Ok(())
            }
            WorkflowCommand::PauseAfterTrial => {
                self.pause.store(true, Ordering::SeqCst);
                Ok(())
            }
            WorkflowCommand::Resume => {
                self.pause.store(false, Ordering::SeqCst);
                Ok(())
            }
            WorkflowCommand::ListProfiles => {
                self.list_profiles();
                Ok(())
            }
            WorkflowCommand::SelectProfile(id) => self.select_profile(&id),
            WorkflowCommand::CreateProfile { id, device } => self.create_profile(&id, &device),
            WorkflowCommand::EditProfile { id, key, value } => self.edit_profile(&id, &key, &value),
            WorkflowCommand::Quit => return false,
        };
        if let Err(e) = r {
            self.emit(WorkflowEvent::Error(format!("{e:#}")));
        }
        true
    }

    fn run(&mut self, rx: Receiver<WorkflowCommand>) {
        let mut next_auto = 0usize;
        let mut zero_attempts = 0;
        loop {
            // Commands first (TakeControl must win over the next automatic step).
            loop {
                match rx.try_recv() {
                    Ok(c) => {
                        if !self.command(c) {
                            return;
                        }
                    }
                    Err(mpsc::TryRecvError::Empty) => break,
                    Err(mpsc::TryRecvError::Disconnected) => return,
                }
            }
            if self.auto && !self.estop.is_triggered() && next_auto < WorkflowStep::ORDER.len() {
                let step = WorkflowStep::ORDER[next_auto];
                let ok = self.start(step);
                if ok {
                    next_auto += 1;
                } else if step == WorkflowStep::Zeroing && zero_attempts < 3 {
                    zero_attempts += 1;
                } else {
                    self.auto = false;
                }
                if next_auto == WorkflowStep::ORDER.len() {
                    self.auto = false;
                    self.emit(WorkflowEvent::AutoFinished);
                }
                continue;
            }
            match rx.recv_timeout(Duration::from_millis(50)) {
                Ok(c) => {
                    if !self.command(c) {
                        return;
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return,
            }
        }
    }

    /// Run one step; true when it succeeded.
    fn start(&mut self, step: WorkflowStep) -> bool {
        if self.estop.is_triggered() {
            self.emit(WorkflowEvent::Error(
                "stimulation was stopped: acknowledge the stop first".into(),
            ));
            return false;
        }
        self.emit(WorkflowEvent::StepStarted(step));
        *self.anchor.lock().unwrap_or_else(|p| p.into_inner()) = None;
        let r = match step {
            WorkflowStep::Zeroing => self.zeroing(),
            WorkflowStep::Electrodes => self.electrodes(),
            WorkflowStep::Model => self.obtain_model(),
            WorkflowStep::Session => self.session(),
        };
        let ok = match r {
            Ok(ok) => ok,
            Err(e) => {
                self.emit(WorkflowEvent::Error(format!("{e:#}")));
                false
            }
        };
        self.emit(WorkflowEvent::StepFinished { step, ok });
        ok
    }

    fn devices(&mut self) -> anyhow::Result<&mut Devices> {
        let name = self.device_name.clone();
        self.devices
            .as_mut()
            .ok_or_else(|| anyhow::anyhow!("device {name} is not connected"))
    }

    /// docs/DESIGN.md through [`zero_sensor`]: no stimulation; the offset is stored in the
    /// profile with its timestamp.
    fn zeroing(&mut self) -> anyhow::Result<bool> {
        let prev_offset_deg = self.zero_offset_rad.map(f64::to_degrees).unwrap_or(0.0);
        let tx = self.tx.clone();
        let zc = ZeroingConfig::default();
        let d = self.devices()?;
        let _ = d.stimulator.stop();
        let mut tap = ZeroTap {
            inner: d.sensor.as_mut(),
            tx: &tx,
            prev_offset_deg,
            duration_s: zc.duration_s,
            drains: 0,
            samples: Vec::new(),
            next_report: 0,
        };
        let z = match zero_sensor(&mut tap, d.clock.as_mut(), &zc) {
            Ok(z) => z,
            Err(ZeroingError::Device(e)) => return Err(e.into()),
            Err(e) => {
                self.emit(WorkflowEvent::Zeroing(ZeroingEvent::Rejected {
                    reason: e
                        .to_string()
                        .trim_start_matches("zeroing rejected: ")
                        .to_string(),
                }));
                return Ok(false);
            }
        };
        self.zero_offset_rad = Some(z.offset_rad);
        self.emit(WorkflowEvent::Zeroing(ZeroingEvent::Accepted {
            offset_deg: z.offset_deg,
            spread_deg: z.spread_deg,
            rate_hz: z.rate_hz,
            timestamp: z.timestamp.clone(),
        }));
        self.profile.zero = Some(ZeroOffset {
            offset_deg: (z.offset_deg * 1000.0).round() / 1000.0,
            timestamp: z.timestamp,
            spread_deg: Some((z.spread_deg * 1000.0).round() / 1000.0),
            rate_hz: Some((z.rate_hz * 10.0).round() / 10.0),
        });
        self.save_profile();
        Ok(true)
    }

    /// docs/DESIGN.md through [`check_electrodes`], compared with and appended to the
    /// profile's electrode-check history.
    fn electrodes(&mut self) -> anyhow::Result<bool> {
        let Some(zero) = self.zero_offset_rad else {
            anyhow::bail!("zero the sensor first");
        };
        let cc = CheckConfig {
            cap_us: self.profile.stimulation.max_pw_us,
            max_angle_deg: 30.0f64.min(self.profile.range_of_motion.max_deg),
            history: self.profile.electrode_checks.clone(),
            ..CheckConfig::default()
        };
        self.emit(WorkflowEvent::Electrodes(ElectrodeEvent::Started {
            ramp_us_per_s: cc.ramp_us_per_s,
            cap_us: cc.cap_us as f64,
        }));
        let tx = self.tx.clone();
        let estop = self.estop.clone();
        let state = Arc::new(Mutex::new(RampState::default()));
        let d = self.devices()?;
        let mut stim = StimTap {
            inner: d.stimulator.as_mut(),
            state: state.clone(),
        };
        let mut sensor = RampTap {
            inner: d.sensor.as_mut(),
            tx: &tx,
            state,
            zero_rad: zero,
        };
        let r = check_electrodes(
            &mut stim,
            &mut sensor,
            d.clock.as_mut(),
            &cc,
            zero,
            estop.flag(),
        );
        let _ = d.stimulator.stop();
        let r = match r {
            Ok(r) => r,
            Err(e) => {
                let cause = match e {
                    ElectrodeCheckError::Stopped { .. } => {
                        self.estop.cause().unwrap_or(StopCause::Operator)
                    }
                    ElectrodeCheckError::SensorSilence { silent_ms } => {
                        StopCause::SensorSilence { silent_ms }
                    }
                    ElectrodeCheckError::Fault(fault) => StopCause::Device { fault },
                    other => return Err(other.into()),
                };
                self.emit(WorkflowEvent::Electrodes(ElectrodeEvent::Stopped { cause }));
                return Ok(false);
            }
        };
        let history = r.history.as_ref().map(|h| {
            h.warning.clone().unwrap_or_else(|| match h.change_us {
                Some(c) => threshold_change_text(c, &h.previous_timestamp),
                None => format!("no response, as on {}", h.previous_timestamp),
            })
        });
        self.emit(WorkflowEvent::Electrodes(ElectrodeEvent::Done {
            threshold_us: r.threshold_us,
            gain_deg_per_100us: r.gain_deg_per_100us,
            verdict: r.verdict,
            advice: r.advice.clone(),
            history,
        }));
        self.profile.push_electrode_check(r.to_entry());
        self.save_profile();
        Ok(r.verdict != Verdict::NoResponse)
    }

    /// The pretraining configuration for the profile in use: its simulated subject
    /// (`sim:NAME`), the configured subject for a bare `sim`, and all built-in subjects
    /// for real hardware (whose subject the model has then never seen).
    fn profile_pretrain_config(&self) -> PretrainConfig {
        let mut pc = self.cfg.pretrain.clone();
        match self.profile.device.stimulator.parse::<DeviceSpec>() {
            Ok(DeviceSpec::Sim(Some(name))) => pc.subjects = vec![name],
            Ok(DeviceSpec::Sim(None)) => {}
            Ok(DeviceSpec::Serial(_) | DeviceSpec::ScienceMode(_)) | Err(_) => {
                pc.subjects = crate::plant::BUILTIN_SUBJECTS
                    .iter()
                    .map(|s| s.to_string())
                    .collect();
            }
        }
        pc
    }

    /// The profile's own model, if its file is there and its content hash matches;
    /// `Err(why)` otherwise, `Ok(None)` when the profile names none.
    fn profile_model(&self) -> Result<Option<(HammersteinModel, PathBuf)>, String> {
        let Some(r) = &self.profile.model else {
            return Ok(None);
        };
        let path = PathBuf::from(&r.path);
        if !path.exists() {
            return Err(format!("the profile's model {} is missing", r.path));
        }
        let m = HammersteinModel::load(&path)
            .map_err(|e| format!("the profile's model is unreadable ({e})"))?;
        let hash = m.content_hash();
        if hash != r.sha256 {
            return Err(format!(
                "the profile's model {} has changed (sha256 {}… ≠ {}… in the profile)",
                r.path,
                &hash[..12],
                &r.sha256[..12.min(r.sha256.len())]
            ));
        }
        Ok(Some((m, path)))
    }

    /// docs/FORMATS.md models: an explicit `--model` file, else the profile's model (path and
    /// content hash in the profile), else the cache for the profile's pretraining
    /// configuration, pretrained on first use. The model used is written into the
    /// profile as its model reference.
    fn obtain_model(&mut self) -> anyhow::Result<bool> {
        let pc = self.profile_pretrain_config();
        let cache = cache::cache_path_in(&self.models_dir(), &pc);
        let mut warning = None;
        let mut found: Option<(HammersteinModel, PathBuf, String)> = None;
        if let Some(p) = self.cfg.model_path.clone() {
            self.emit(WorkflowEvent::Model(ModelEvent::Started {
                source: format!("loading {}", p.display()),
            }));
            let m = HammersteinModel::load(&p)?;
            found = Some((m, p.clone(), format!("loaded {}", p.display())));
        } else {
            match self.profile_model() {
                Ok(Some((m, p))) => {
                    self.emit(WorkflowEvent::Model(ModelEvent::Started {
                        source: format!("loading the profile's model {}", p.display()),
                    }));
                    let src = format!("profile model {} (sha256 ok)", p.display());
                    found = Some((m, p, src));
                }
                Ok(None) => {}
                Err(why) => {
                    let message = format!("{why}: pretraining again");
                    self.emit(WorkflowEvent::Model(ModelEvent::Warning {
                        message: message.clone(),
                    }));
                    warning = Some(message);
                }
            }
        }
        // From the cache (unless the profile's model was unusable: then afresh).
        if found.is_none() && warning.is_none() && cache.exists() {
            self.emit(WorkflowEvent::Model(ModelEvent::Started {
                source: format!("loading {}", cache.display()),
            }));
            match HammersteinModel::load(&cache) {
                Ok(m) => {
                    let src = format!("loaded {}", cache.display());
                    found = Some((m, cache.clone(), src));
                }
                Err(e) => {
                    let message = format!("cached model unusable ({e}): pretraining again");
                    self.emit(WorkflowEvent::Model(ModelEvent::Warning {
                        message: message.clone(),
                    }));
                }
            }
        }
        let mut nn_e = None;
        let mut poly_e = None;
        let (model, path, source) = match found {
            Some(f) => f,
            None => {
                self.emit(WorkflowEvent::Model(ModelEvent::Started {
                    source: format!(
                        "pretraining {} signals on {}",
                        pc.signals,
                        pc.subjects.join(", ")
                    ),
                }));
                let tx = self.tx.clone();
                let max_r = pc.identify.max_recursions.max(1) as f64;
                let mut events = |e: &PretrainEvent| {
                    let (stage, fraction, e_mse) = match e {
                        PretrainEvent::Simulated {
                            subject, signals, ..
                        } => (
                            format!("simulated {signals} signals on {subject}"),
                            0.1,
                            None,
                        ),
                        PretrainEvent::Recursion(r) => {
                            let (base, name) = match r.irc {
                                IrcKind::Nn => {
                                    nn_e = Some(r.e_mse_rad2);
                                    (0.1, "NN1")
                                }
                                IrcKind::Poly => {
                                    poly_e = Some(r.e_mse_rad2);
                                    (0.5, "polynomial")
                                }
                            };
                            (
                                format!(
                                    "{name} identification, recursion {} (e_MSE {:.2e} rad²)",
                                    r.recursion, r.e_mse_rad2
                                ),
                                (base + 0.4 * r.recursion as f64 / max_r).min(0.9),
                                matches!(r.irc, IrcKind::Nn).then_some(r.e_mse_rad2),
                            )
                        }
                        PretrainEvent::Nn2 { epochs, .. } => {
                            (format!("NN2 inverse trained ({epochs} epochs)"), 1.0, None)
                        }
                    };
                    let _ = tx.send(WorkflowEvent::Model(ModelEvent::Progress {
                        stage,
                        fraction: Some(fraction),
                        e_mse_rad2: e_mse,
                    }));
                };
                let tx2 = self.tx.clone();
                let m = cache::pretrain_into(
                    &cache,
                    &pc,
                    &mut |line: String| {
                        let _ = tx2.send(WorkflowEvent::Model(ModelEvent::Progress {
                            stage: line.trim().to_string(),
                            fraction: None,
                            e_mse_rad2: None,
                        }));
                    },
                    &mut events,
                )?;
                let src = format!("pretrained, cached at {}", cache.display());
                (m, cache.clone(), src)
            }
        };
        // The profile remembers the model it used (path + content hash).
        let path = std::fs::canonicalize(&path).unwrap_or(path);
        let r = ModelRef {
            path: path.display().to_string(),
            sha256: model.content_hash(),
        };
        if self.profile.model.as_ref() != Some(&r) {
            self.profile.model = Some(r);
            self.save_profile();
        }
        self.model = Some(model);
        self.emit(WorkflowEvent::Model(ModelEvent::Ready {
            source,
            nn_e_mse_rad2: nn_e,
            poly_e_mse_rad2: poly_e,
        }));
        Ok(true)
    }

    /// The models folder: the configured one, else the shared model cache.
    fn models_dir(&self) -> PathBuf {
        self.cfg.models_dir.clone().unwrap_or_else(cache::cache_dir)
    }

    /// The model as this session's online updates left it becomes the profile's model
    /// (a file of its own in the models folder, and a copy in the record), so the next
    /// session starts from what this one learned (docs/METHOD.md). The caller saves the
    /// profile.
    fn keep_adapted_model(&mut self, m: HammersteinModel, record_dir: Option<&Path>) {
        if let Some(d) = record_dir
            && let Err(e) = m.save(d.join(MODEL_FILE))
        {
            self.emit(WorkflowEvent::Error(format!(
                "adapted model not kept in the record: {e}"
            )));
        }
        if self.stored {
            // Profile ids are file-name safe (profile::check_id).
            let hash = m.content_hash();
            let dir = self.models_dir();
            let path = dir.join(format!("profile-{}-{}.json", self.profile.id, &hash[..12]));
            let saved = std::fs::create_dir_all(&dir)
                .map_err(|e| e.to_string())
                .and_then(|_| m.save(&path).map_err(|e| e.to_string()));
            match saved {
                Ok(()) => {
                    let path = std::fs::canonicalize(&path).unwrap_or(path);
                    self.profile.model = Some(ModelRef {
                        path: path.display().to_string(),
                        sha256: hash,
                    });
                }
                Err(e) => {
                    self.emit(WorkflowEvent::Error(format!(
                        "adapted model not saved ({}): {e}",
                        path.display()
                    )));
                    return;
                }
            }
        }
        // An in-memory profile (the demo) keeps it for this run only, leaving no files.
        self.model = Some(m);
    }

    fn session(&mut self) -> anyhow::Result<bool> {
        let Some(zero) = self.zero_offset_rad else {
            anyhow::bail!("zero the sensor first");
        };
        let Some(model) = self.model.as_ref() else {
            anyhow::bail!("load or pretrain the model first");
        };
        let p = self.profile.clone();
        let trajectory: Trajectory = p.session.trajectory.parse()?;
        let mut controller = factory::build(&p.controller.name, model, &profile_gains(&p)?, TS_S)?;
        let scfg = SessionConfig {
            iterations: p.session.iterations,
            trial_samples: (p.session.trial_s / TS_S).round() as usize,
            ts_s: TS_S,
            rest_s: p.session.rest_s,
            trajectory: trajectory.clone(),
            limiter: crate::control::Limiter::new(
                p.stimulation.max_pw_us as f64,
                p.stimulation.rate_limit_us_per_sample,
            ),
            rom_min_deg: p.range_of_motion.min_deg,
            rom_max_deg: p.range_of_motion.max_deg,
            zero_offset_rad: zero,
            frozen: crate::session::safety::FrozenRule::for_profile(&p),
            ..SessionConfig::default()
        };
        let mut record = match &self.cfg.records {
            Some(root) => {
                let mut rc = RecordConfig::from_profile(&p);
                rc.device = self.device_name.clone();
                rc.trajectory = trajectory.to_string();
                rc.seed = Some(self.cfg.seed);
                rc.model_sha256 = Some(model.content_hash());
                rc.extra.insert(
                    "front_end".into(),
                    toml::Value::String(if self.cfg.auto { "demo" } else { "tui" }.into()),
                );
                rc.extra.insert(
                    "controller_description".into(),
                    toml::Value::String(controller.describe()),
                );
                match RecordWriter::create(root, &rc) {
                    Ok(mut w) => {
                        let _ = w.log(
                            "zero_offset",
                            0.0,
                            serde_json::json!({"offset_deg": zero.to_degrees()}),
                        );
                        Some(w)
                    }
                    Err(e) => {
                        self.emit(WorkflowEvent::Error(format!(
                            "record not written ({}): {e}",
                            root.display()
                        )));
                        None
                    }
                }
            }
            None => None,
        };
        self.emit(WorkflowEvent::SessionStarted {
            controller: controller.name().to_string(),
            trajectory: trajectory.to_string(),
            record_dir: record.as_ref().map(|r| r.dir().to_path_buf()),
        });
        self.pause.store(false, Ordering::SeqCst);
        let tx = self.tx.clone();
        let mut write_error: Option<std::io::Error> = None;
        let mut sink = super::events::FnSink(|ev: SessionEvent| {
            // A record that cannot be written must not stop the session (or its checks).
            if let Some(r) = record.as_mut()
                && write_error.is_none()
                && let Err(e) = r.on_event(&ev)
            {
                write_error = Some(e);
            }
            let _ = tx.send(WorkflowEvent::Session(ev));
        });
        let estop = self.estop.clone();
        let pause = self.pause.clone();
        let out = {
            let d = self.devices()?;
            SessionEngine::new(scfg, estop, &mut sink)
                .with_pause(pause)
                .run(d, controller.as_mut())
        };
        self.pause.store(false, Ordering::SeqCst);
        if let Some(e) = write_error {
            self.emit(WorkflowEvent::Error(format!(
                "writing the record failed: {e}"
            )));
        }
        let record_dir = match record.map(RecordWriter::finish) {
            Some(Ok(dir)) => {
                self.emit(WorkflowEvent::RecordSaved(dir.clone()));
                // Every session that leaves a record leaves its report beside it.
                if let Err(e) = crate::report::write_svg_report(&dir) {
                    self.emit(WorkflowEvent::Error(format!(
                        "report.svg not written: {e:#}"
                    )));
                }
                self.profile.last_session = Some(LastSession {
                    path: dir.display().to_string(),
                    timestamp: Some(rfc3339_utc(std::time::SystemTime::now())),
                });
                Some(dir)
            }
            Some(Err(e)) => {
                self.emit(WorkflowEvent::Error(format!("record not closed: {e}")));
                None
            }
            None => None,
        };
        let learned = out.as_ref().is_ok_and(|o| !o.iterations.is_empty());
        if let Some(m) = controller.adapted_model().filter(|_| learned) {
            self.keep_adapted_model(m, record_dir.as_deref());
        }
        if record_dir.is_some() || learned {
            self.save_profile();
        }
        Ok(out?.completed())
    }
}

/// "threshold +12 µs vs last check (…)"; rounded first, so a change of −0.3 µs reads
/// "unchanged", never "-0 µs".
pub fn threshold_change_text(change_us: f64, previous: &str) -> String {
    let c = change_us.round();
    if c == 0.0 {
        format!("threshold unchanged vs last check ({previous})")
    } else {
        format!("threshold {c:+.0} µs vs last check ({previous})")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threshold_change_never_reads_minus_zero() {
        assert_eq!(
            threshold_change_text(-0.3, "t"),
            "threshold unchanged vs last check (t)"
        );
        assert_eq!(
            threshold_change_text(11.6, "t"),
            "threshold +12 µs vs last check (t)"
        );
        assert_eq!(
            threshold_change_text(-8.0, "t"),
            "threshold -8 µs vs last check (t)"
        );
    }

    fn cfg() -> WorkflowConfig {
        let mut c = WorkflowConfig::new(SubjectParams::builtin("unimpaired-1").unwrap());
        c.speed = None;
        c
    }

    /// The next event that is not about the profile or the device.
    fn next_step_event(w: &Workflow) -> WorkflowEvent {
        loop {
            let ev = w.events.recv_timeout(Duration::from_secs(30)).unwrap();
            if !matches!(
                ev,
                WorkflowEvent::Profile { .. }
                    | WorkflowEvent::Device { .. }
                    | WorkflowEvent::Profiles { .. }
            ) {
                return ev;
            }
        }
    }

    fn collect_until(w: &Workflow, stop: impl Fn(&WorkflowEvent) -> bool) -> Vec<WorkflowEvent> {
        let mut v = Vec::new();
        loop {
            let ev = w
                .events
                .recv_timeout(Duration::from_secs(120))
                .expect("workflow event");
            let s = stop(&ev);
            v.push(ev);
            if s {
                return v;
            }
        }
    }

    #[test]
    fn zeroing_accepts_a_still_arm_and_stimulates_nothing() {
        let w = spawn(cfg(), EmergencyStop::new()).unwrap();
        w.commands
            .send(WorkflowCommand::Start(WorkflowStep::Zeroing))
            .unwrap();
        let evs = collect_until(&w, |e| matches!(e, WorkflowEvent::StepFinished { .. }));
        assert!(
            evs.iter().any(|e| matches!(
                e,
                WorkflowEvent::Zeroing(ZeroingEvent::Accepted { rate_hz, .. }) if *rate_hz >= 95.0
            )),
            "{evs:?}"
        );
        assert!(matches!(
            evs.last(),
            Some(WorkflowEvent::StepFinished { ok: true, .. })
        ));
        w.commands.send(WorkflowCommand::Quit).unwrap();
    }

    #[test]
    fn electrode_check_finds_a_threshold_and_ends_at_zero() {
        let w = spawn(cfg(), EmergencyStop::new()).unwrap();
        w.commands
            .send(WorkflowCommand::Start(WorkflowStep::Zeroing))
            .unwrap();
        w.commands
            .send(WorkflowCommand::Start(WorkflowStep::Electrodes))
            .unwrap();
        let evs = collect_until(&w, |e| {
            matches!(
                e,
                WorkflowEvent::StepFinished {
                    step: WorkflowStep::Electrodes,
                    ..
                }
            )
        });
        let done = evs.iter().find_map(|e| match e {
            WorkflowEvent::Electrodes(ElectrodeEvent::Done {
                threshold_us,
                verdict,
                ..
            }) => Some((*threshold_us, *verdict)),
            _ => None,
        });
        let (th, verdict) = done.expect("electrode result");
        assert!(th.is_some_and(|t| t > 0.0), "{th:?}");
        assert_ne!(verdict, Verdict::NoResponse);
        w.commands.send(WorkflowCommand::Quit).unwrap();
    }

    #[test]
    fn nothing_starts_after_a_stop_until_acknowledged() {
        let estop = EmergencyStop::new();
        let w = spawn(cfg(), estop.clone()).unwrap();
        estop.trigger(StopCause::Operator);
        w.commands
            .send(WorkflowCommand::Start(WorkflowStep::Zeroing))
            .unwrap();
        let ev = next_step_event(&w);
        assert!(matches!(ev, WorkflowEvent::Error(_)), "{ev:?}");
        w.commands.send(WorkflowCommand::AcknowledgeStop).unwrap();
        w.commands
            .send(WorkflowCommand::Start(WorkflowStep::Zeroing))
            .unwrap();
        let ev = next_step_event(&w);
        assert_eq!(ev, WorkflowEvent::StepStarted(WorkflowStep::Zeroing));
        w.commands.send(WorkflowCommand::Quit).unwrap();
    }

    #[test]
    fn zeroing_and_electrode_check_are_written_into_the_stored_profile() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = cfg();
        c.profiles = Some(ProfileStore::new(dir.path()));
        let w = spawn(c, EmergencyStop::new()).unwrap();
        w.commands
            .send(WorkflowCommand::CreateProfile {
                id: "T-001".into(),
                device: "sim:unimpaired-1".into(),
            })
            .unwrap();
        w.commands
            .send(WorkflowCommand::SelectProfile("T-001".into()))
            .unwrap();
        for step in [WorkflowStep::Zeroing, WorkflowStep::Electrodes] {
            w.commands.send(WorkflowCommand::Start(step)).unwrap();
        }
        let evs = collect_until(&w, |e| {
            matches!(
                e,
                WorkflowEvent::StepFinished {
                    step: WorkflowStep::Electrodes,
                    ..
                }
            )
        });
        assert!(
            evs.iter()
                .any(|e| matches!(e, WorkflowEvent::Profiles { profiles, .. }
                if profiles.iter().any(|p| p.id == "T-001"))),
            "{evs:?}"
        );
        // Saved before the step finished.
        assert!(
            evs.iter().any(
                |e| matches!(e, WorkflowEvent::Profile { saved: Some(_), profile }
                    if profile.electrode_checks.len() == 1)
            ),
            "{evs:?}"
        );
        let p = ProfileStore::new(dir.path()).load("T-001").unwrap();
        assert!(p.zero.is_some(), "{p:?}");
        assert_eq!(p.electrode_checks.len(), 1, "{p:?}");
        w.commands.send(WorkflowCommand::Quit).unwrap();
    }

    /// A model small enough to pretrain in a test (a few seconds).
    fn tiny_pretrain() -> PretrainConfig {
        let mut pc = PretrainConfig {
            signals: 8,
            signal_seconds: 6.0,
            test_seconds: 6.0,
            // The CLI's `--subject`: must not be what a profile's model is trained on.
            subjects: vec!["stroke-2".into()],
            ..PretrainConfig::default()
        };
        pc.identify.max_recursions = 1;
        pc.identify.max_train_samples = 2000;
        pc.identify.oe_trials = 0;
        pc.identify.max_fit_trials = 8;
        pc.identify.lm.max_epochs = 5;
        pc
    }

    /// Run the model step on profile `id` and return its events up to the step's end.
    fn model_step(w: &Workflow, id: &str) -> Vec<WorkflowEvent> {
        w.commands
            .send(WorkflowCommand::SelectProfile(id.into()))
            .unwrap();
        w.commands
            .send(WorkflowCommand::Start(WorkflowStep::Model))
            .unwrap();
        collect_until(w, |e| {
            matches!(
                e,
                WorkflowEvent::StepFinished {
                    step: WorkflowStep::Model,
                    ..
                }
            )
        })
    }

    fn pretrained(evs: &[WorkflowEvent]) -> bool {
        evs.iter().any(|e| {
            matches!(e, WorkflowEvent::Model(ModelEvent::Started { source })
                if source.starts_with("pretraining"))
        })
    }

    fn warning(evs: &[WorkflowEvent]) -> Option<String> {
        evs.iter().find_map(|e| match e {
            WorkflowEvent::Model(ModelEvent::Warning { message }) => Some(message.clone()),
            _ => None,
        })
    }

    #[test]
    fn the_model_step_writes_the_model_into_the_profile_and_prefers_it_next_time() {
        let dir = tempfile::tempdir().unwrap();
        let models = dir.path().join("models");
        let mut c = cfg();
        c.profiles = Some(ProfileStore::new(dir.path().join("profiles")));
        c.models_dir = Some(models.clone());
        c.pretrain = tiny_pretrain();
        let store = c.profiles.clone().unwrap();
        let w = spawn(c, EmergencyStop::new()).unwrap();
        w.commands
            .send(WorkflowCommand::CreateProfile {
                id: "M-001".into(),
                device: "sim:unimpaired-2".into(),
            })
            .unwrap();

        // 1. No model yet: pretrained on the profile's simulated subject, not --subject.
        let evs = model_step(&w, "M-001");
        assert!(pretrained(&evs), "{evs:?}");
        assert!(
            evs.iter().any(
                |e| matches!(e, WorkflowEvent::Model(ModelEvent::Started { source })
                if source.contains("unimpaired-2") && !source.contains("stroke-2"))
            ),
            "{evs:?}"
        );
        assert!(
            matches!(
                evs.last(),
                Some(WorkflowEvent::StepFinished { ok: true, .. })
            ),
            "{evs:?}"
        );
        let p = store.load("M-001").unwrap();
        let r = p
            .model
            .clone()
            .expect("model reference written into the profile");
        assert!(r.path.contains("unimpaired-2"), "{r:?}");
        assert!(!r.path.contains("stroke-2"), "{r:?}");
        let m = HammersteinModel::load(&r.path).unwrap();
        assert_eq!(m.content_hash(), r.sha256);

        // 2. Next time: the profile's model, loaded, not pretrained.
        let evs = model_step(&w, "M-001");
        assert!(!pretrained(&evs), "{evs:?}");
        assert_eq!(warning(&evs), None);
        assert!(
            evs.iter().any(
                |e| matches!(e, WorkflowEvent::Model(ModelEvent::Ready { source, .. })
                if source.starts_with("profile model"))
            ),
            "{evs:?}"
        );

        // 3. The file changed: said so, pretrained again, the reference follows.
        let mut changed = m.clone();
        changed.online_updates += 1;
        changed.save(&r.path).unwrap();
        let evs = model_step(&w, "M-001");
        let msg = warning(&evs).expect("warning about the changed model");
        assert!(
            msg.contains("changed") && msg.contains("pretraining again"),
            "{msg}"
        );
        assert!(pretrained(&evs), "{evs:?}");
        let r2 = store.load("M-001").unwrap().model.unwrap();
        assert_eq!(
            HammersteinModel::load(&r2.path).unwrap().content_hash(),
            r2.sha256
        );

        // 4. The file is gone: said so, pretrained again.
        std::fs::remove_file(&r2.path).unwrap();
        let evs = model_step(&w, "M-001");
        let msg = warning(&evs).expect("warning about the missing model");
        assert!(msg.contains("missing"), "{msg}");
        assert!(pretrained(&evs), "{evs:?}");
        assert!(std::path::Path::new(&r2.path).exists());
        w.commands.send(WorkflowCommand::Quit).unwrap();
    }

    #[test]
    fn a_session_leaves_its_adapted_model_in_the_profile_and_the_record() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = cfg();
        c.profiles = Some(ProfileStore::new(dir.path().join("profiles")));
        c.models_dir = Some(dir.path().join("models"));
        c.records = Some(dir.path().join("records"));
        c.pretrain = tiny_pretrain();
        let store = c.profiles.clone().unwrap();
        let w = spawn(c, EmergencyStop::new()).unwrap();
        w.commands
            .send(WorkflowCommand::CreateProfile {
                id: "A-001".into(),
                device: "sim:stroke-1".into(),
            })
            .unwrap();
        for (key, value) in [
            ("session.iterations", "2"),
            ("session.trial_s", "4"),
            ("session.rest_s", "0"),
            ("controller.name", "noilc"),
        ] {
            w.commands
                .send(WorkflowCommand::EditProfile {
                    id: "A-001".into(),
                    key: key.into(),
                    value: value.into(),
                })
                .unwrap();
        }
        model_step(&w, "A-001");
        let pretrained = store.load("A-001").unwrap().model.unwrap();
        for step in [WorkflowStep::Zeroing, WorkflowStep::Session] {
            w.commands.send(WorkflowCommand::Start(step)).unwrap();
            let evs = collect_until(
                &w,
                |e| matches!(e, WorkflowEvent::StepFinished { step: s, .. } if *s == step),
            );
            assert!(
                matches!(
                    evs.last(),
                    Some(WorkflowEvent::StepFinished { ok: true, .. })
                ),
                "{step:?}: {evs:?}"
            );
        }
        let p = store.load("A-001").unwrap();
        let r = p.model.clone().unwrap();
        assert_ne!(r, pretrained, "the profile now names the adapted model");
        assert!(r.path.contains("profile-A-001-"), "{r:?}");
        let adapted = HammersteinModel::load(&r.path).unwrap();
        assert_eq!(adapted.content_hash(), r.sha256);
        let before = HammersteinModel::load(&pretrained.path).unwrap();
        assert!(adapted.online_updates > before.online_updates);
        let rec = std::path::PathBuf::from(p.last_session.unwrap().path);
        let kept = HammersteinModel::load(rec.join("model.json")).unwrap();
        assert_eq!(kept.content_hash(), r.sha256);
    }

    #[test]
    fn serial_profiles_pretrain_on_every_builtin_subject() {
        let mut c = cfg();
        c.pretrain = tiny_pretrain();
        let (tx, _rx) = mpsc::channel();
        let mut ctl = Control::new(c, EmergencyStop::new(), tx, Arc::default());
        ctl.profile.device.stimulator = "serial:/dev/null-port".into();
        assert_eq!(
            ctl.profile_pretrain_config().subjects,
            crate::plant::BUILTIN_SUBJECTS.to_vec()
        );
        ctl.profile.device.stimulator = "sim:stroke-1".into();
        assert_eq!(ctl.profile_pretrain_config().subjects, vec!["stroke-1"]);
        ctl.profile.device.stimulator = "sim".into();
        assert_eq!(ctl.profile_pretrain_config().subjects, vec!["stroke-2"]);
    }
}
