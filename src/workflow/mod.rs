//! The workflow engine: the one implementation of every workflow step (docs/DESIGN.md).
//!
//! A [`Bench`] is what the steps work on — the subject's profile, the opened devices,
//! the emergency stop, the zero offset and model of this run. Each step is one function
//! over a bench and an event sink, writes its result into the profile (saved at once
//! when the profile lives in a store) and, for the session, into the record:
//!
//! 1. [`zero::zero_sensor_step`] — no stimulation; the offset goes into the profile.
//! 2. [`electrodes::electrode_check_step`] — threshold ramp, appended to the history.
//! 3. [`model::obtain_model`] — a named file, the profile's model, or the cache
//!    (pretrained on first use).
//! 4. *Calibration hook*: a step that adapts the model to a new subject runs here, as a
//!    function over the bench that replaces the model through [`Bench::use_model`]
//!    before the session (nothing else needs to change: the session uses whatever model
//!    the bench holds).
//! 5. [`session::run_session`] — the ILC session with its record, `report.svg` and the
//!    adapted model kept.
//!
//! The front ends choose the steps and show the events: the TUI through the
//! command-driven [`driver`] thread, `fes-ilc run` and `fes-ilc script` directly. None of
//! them runs a step by other means, so they keep the same record layout and the same
//! model rules.

pub mod calibrate;
pub mod config;
pub mod driver;
pub mod electrodes;
pub mod events;
pub mod model;
pub mod session;
pub mod zero;

pub use config::{Folder, Folders};
pub use driver::{Workflow, WorkflowCommand, WorkflowConfig, default_records_dir, spawn};
pub use events::{
    ElectrodeEvent, ModelEvent, ProfileEntry, WorkflowEvent, WorkflowStep, ZeroingEvent,
};

use crate::device::spec::BadDeviceSpec;
use crate::device::{DeviceError, DeviceSpec, Devices, open_devices};
use crate::model::ModelError;
use crate::model::hammerstein::HammersteinModel;
use crate::plant::SubjectParams;
use crate::profile::{Profile, ProfileError, ProfileStore};
use crate::session::{EmergencyStop, SessionError, StopCause};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// Where the engine's events go. `Send`, because the steps hand it to device wrappers.
pub type Sink<'a> = &'a mut (dyn FnMut(WorkflowEvent) + Send);

/// Why a step did not complete.
#[derive(Debug, thiserror::Error)]
pub enum WorkflowError {
    /// The step ran and said no (zeroing rejected); the reason was also an event.
    #[error("{0}")]
    Rejected(String),
    /// Stimulation was stopped during the step (emergency stop, safety stop).
    #[error("stopped: {0}")]
    Stopped(StopCause),
    /// A step that needs an earlier one ("zero the sensor first").
    #[error("{0}")]
    Order(&'static str),
    #[error("device {0} is not connected")]
    NotConnected(String),
    /// The profile cannot drive its device yet (a setting is missing): say which.
    #[error("{0}")]
    NotReady(String),
    #[error(transparent)]
    DeviceSpec(#[from] BadDeviceSpec),
    #[error("{0}")]
    Device(#[from] DeviceError),
    #[error("{0}")]
    Subject(#[from] crate::plant::SubjectError),
    #[error("{0}")]
    Profile(#[from] ProfileError),
    #[error("{0}")]
    Model(#[from] ModelError),
    #[error("{0}")]
    Controller(#[from] crate::control::factory::UnknownController),
    #[error("{0}")]
    Trajectory(#[from] crate::signal::TrajectoryError),
    #[error("{0}")]
    Session(#[from] SessionError),
    #[error("{0}")]
    Electrodes(#[from] crate::session::electrode_check::ElectrodeCheckError),
    #[error("{0}")]
    Zeroing(#[from] crate::session::zeroing::ZeroingError),
    #[error("record {path}: {source}")]
    Record {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("report {path}: {message}")]
    Report { path: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
    /// Today's records already hold the profile's daily stimulation limit: nothing
    /// was opened or stimulated.
    #[error(
        "daily stimulation limit reached: today's sessions stimulated for {used_s:.0} s of the {limit_s:.0} s allowed (profile stimulation.daily_limit_s); no session is started until tomorrow"
    )]
    DailyLimit { used_s: f64, limit_s: f64 },
}

/// Settings of a bench that come from the front end, not from the profile.
#[derive(Debug, Clone)]
pub struct BenchSettings {
    /// Root of the session records; `None` writes none (`compare`, tests).
    pub records: Option<PathBuf>,
    /// The model cache and the home of adapted per-profile models.
    pub models_dir: PathBuf,
    /// Seed of the simulated subject's noise (recorded with the session).
    pub seed: u64,
    /// `tui`, `demo`, `run`, `script`: recorded as `front_end` in `config.toml`.
    pub front_end: String,
    /// More entries for the record's `config.toml` (e.g. the script and its step).
    pub record_extra: toml::Table,
    /// Publish sessions on the Lab Streaming Layer (`--lsl`; a profile can ask too).
    pub lsl: bool,
}

impl BenchSettings {
    pub fn new(front_end: &str, seed: u64) -> Self {
        Self {
            records: None,
            models_dir: crate::model::cache::cache_dir(),
            seed,
            front_end: front_end.to_string(),
            record_extra: toml::Table::new(),
            lsl: false,
        }
    }
}

/// The zero offset a session uses: exact from this run's zeroing, else the profile's.
#[derive(Debug, Clone, PartialEq)]
pub struct Zero {
    pub offset_rad: f64,
    /// What the profile stores about it (rounded offset, timestamp, spread, rate).
    pub entry: crate::profile::ZeroOffset,
}

/// Everything the steps work on.
pub struct Bench {
    pub profile: Profile,
    /// `Some`: the profile lives in this store and every result is saved at once.
    pub store: Option<ProfileStore>,
    devices: Option<Devices>,
    /// The devices' stop path in the process-wide stop, dropped with them.
    stop_path: Option<crate::session::safety::StopRegistration>,
    device_name: String,
    /// Why the profile's device could not be opened (a missing setting, a failed
    /// link): what a step that needs the device says instead of stimulating.
    device_problem: Option<String>,
    /// The origin of the devices' clock: a session restarts it, so its times start at 0.
    clock_origin: crate::device::clock::ClockOrigin,
    /// The connected stimulator's own maximum (its INFO, a ScienceMode device's range).
    device_max_pw_us: Option<u16>,
    device_record: toml::Table,
    pub estop: EmergencyStop,
    /// The lock of the stored profile in use (held while this bench works on it, so no
    /// other process writes the same profile; docs/FORMATS.md, "Profiles").
    pub lock: Option<crate::profile::ProfileLock>,
    /// Pause after trial, set by the front end while a session runs.
    pub pause: Arc<AtomicBool>,
    /// `Some`: an unreachable target is asked of the operator (the front end answers
    /// here) instead of the plan's `unreachable` action.
    pub target_answer: Option<crate::session::events::TargetAnswer>,
    pub settings: BenchSettings,
    zero: Option<Zero>,
    model: Option<HammersteinModel>,
    /// The profile's streams on the Lab Streaming Layer, while asked for.
    lsl: Option<crate::lab::lsl_out::LslPublisher>,
}

impl Bench {
    /// A bench for `profile` without devices yet ([`Bench::attach`] adds them).
    pub fn new(
        profile: Profile,
        store: Option<ProfileStore>,
        estop: EmergencyStop,
        settings: BenchSettings,
    ) -> Self {
        Self {
            device_name: profile.device.stimulator.to_string(),
            profile,
            store,
            devices: None,
            device_problem: None,
            clock_origin: Default::default(),
            stop_path: None,
            device_max_pw_us: None,
            device_record: toml::Table::new(),
            estop,
            lock: None,
            pause: Arc::new(AtomicBool::new(false)),
            target_answer: None,
            settings,
            zero: None,
            model: None,
            lsl: None,
        }
    }

    /// Publish the profile's streams on the Lab Streaming Layer if the front end or the
    /// profile asks for them (once per profile: consumers stay connected across its
    /// sessions), so they are up before the first trial. Nothing stimulates meanwhile.
    pub fn ensure_lsl(&mut self) -> Result<(), WorkflowError> {
        if !(self.settings.lsl || self.profile.session.lsl) {
            self.lsl = None;
            return Ok(());
        }
        let meta = crate::lab::lsl_out::StreamMeta {
            profile_id: self.profile.id.clone(),
            device: self.device_name.clone(),
            controller: self.profile.controller.name.to_string(),
            current_ma: self
                .profile
                .stimulation
                .current_ma
                .filter(|_| self.profile.sciencemode_protocol().is_some()),
        };
        if self.lsl.as_ref().is_some_and(|p| {
            p.meta().profile_id == meta.profile_id && p.meta().device == meta.device
        }) {
            return Ok(());
        }
        self.lsl = None;
        let p = crate::lab::lsl_out::LslPublisher::open(meta).map_err(|e| {
            WorkflowError::Invalid(format!("the Lab Streaming Layer outlet cannot open: {e}"))
        })?;
        self.lsl = Some(p);
        Ok(())
    }

    /// The Lab Streaming Layer publisher, while one is open.
    pub fn lsl(&mut self) -> Option<&mut crate::lab::lsl_out::LslPublisher> {
        self.lsl.as_mut()
    }

    /// Use these (connected) devices from now on. Returns what the front end must say
    /// before anything stimulates: the stimulator lowers the ceiling
    /// ([`Bench::max_pw_us`]) below the profile's maximum.
    pub fn attach(&mut self, opened: Opened) -> Option<String> {
        let mut devices = opened.devices;
        // Session times count from each session's start (docs/FORMATS.md): the devices'
        // clock reads from an origin the session step restarts.
        self.clock_origin = Default::default();
        let inner = std::mem::replace(
            &mut devices.clock,
            Box::new(crate::device::clock::WallClock::new()),
        );
        devices.clock = Box::new(crate::device::clock::Rebased {
            inner,
            origin: self.clock_origin.clone(),
        });
        self.devices = Some(devices);
        self.device_problem = None;
        self.stop_path = Some(opened.stop_path);
        self.device_name = opened.name;
        self.device_max_pw_us = Some(opened.hard_max_pw_us);
        self.device_record = opened.record_extra;
        let (profile_max, ceiling) = (self.profile.stimulation.max_pw_us, self.max_pw_us());
        (ceiling < profile_max).then(|| {
            format!(
                "{} allows at most {ceiling} µs: the session's maximum pulse width is lowered from {profile_max} µs to {ceiling} µs",
                self.device_name
            )
        })
    }

    /// The pulse-width ceiling of every stimulating step (docs/SAFETY.md, "Board
    /// maximum"): the profile's maximum, lowered to what the attached stimulator allows.
    /// The one place it is decided; the limiter, the arming and the electrode check's
    /// cap all take it from here.
    pub fn max_pw_us(&self) -> u16 {
        let profile_max = self.profile.stimulation.max_pw_us;
        self.device_max_pw_us
            .map_or(profile_max, |d| profile_max.min(d))
    }

    /// What the record keeps about the connected device.
    pub fn device_record(&self) -> &toml::Table {
        &self.device_record
    }

    /// Stop and drop the devices (a new profile or device starts over).
    pub fn detach(&mut self) {
        if let Some(d) = self.devices.as_mut() {
            let _ = d.stimulator.stop();
        }
        self.devices = None;
        // The old devices leave the stop with their port (it can be opened again).
        self.stop_path = None;
        self.device_max_pw_us = None;
        self.device_record = toml::Table::new();
    }

    /// Whether devices are open (a profile in use with its link up).
    pub fn attached(&self) -> bool {
        self.devices.is_some()
    }

    pub fn devices(&mut self) -> Result<&mut Devices, WorkflowError> {
        let name = self.device_name.clone();
        let problem = self.device_problem.clone();
        self.devices.as_mut().ok_or(match problem {
            Some(why) => WorkflowError::NotReady(format!("{name} is not connected: {why}")),
            None => WorkflowError::NotConnected(name),
        })
    }

    /// Restart the devices' clock at 0 now (a session's start).
    pub fn restart_clock(&mut self) {
        if let Some(d) = &self.devices {
            self.clock_origin.restart(d.clock.now());
        }
    }

    /// The profile in use is now `profile` (its devices not opened yet): steps that
    /// need the device name this profile's device from here on.
    pub fn set_profile(&mut self, profile: Profile) {
        self.device_name = profile.device.stimulator.to_string();
        self.device_problem = None;
        self.profile = profile;
    }

    /// The profile's device could not be opened: why (named by every step that needs it).
    pub fn set_device_problem(&mut self, why: String) {
        self.device_problem = Some(why);
    }

    pub fn device_name(&self) -> &str {
        &self.device_name
    }

    /// The zero offset the next step uses: this run's zeroing, else the profile's.
    pub fn zero(&self) -> Option<Zero> {
        self.zero.clone().or_else(|| {
            self.profile.zero.clone().map(|entry| Zero {
                offset_rad: entry.offset_rad(),
                entry,
            })
        })
    }

    /// Whether this run zeroed the sensor (the TUI asks for zeroing in every run).
    pub fn zeroed_in_this_run(&self) -> bool {
        self.zero.is_some()
    }

    fn set_zero(&mut self, z: Zero) {
        self.zero = Some(z);
    }

    /// Forget this run's zeroing and model (a new profile or device).
    pub fn start_over(&mut self) {
        self.zero = None;
        self.model = None;
    }

    pub fn model(&self) -> Option<&HammersteinModel> {
        self.model.as_ref()
    }

    /// The model the next session starts from. The model step sets it; a calibration
    /// step replaces it here; the session leaves the adapted model here.
    pub fn use_model(&mut self, m: HammersteinModel) {
        self.model = Some(m);
    }

    /// Save the profile (when it lives in a store) and report it.
    pub fn save_profile(&mut self, sink: Sink<'_>) -> Result<(), WorkflowError> {
        let saved = match &self.store {
            Some(store) => Some(store.save(&self.profile)?),
            None => None,
        };
        sink(WorkflowEvent::Profile {
            profile: Box::new(self.profile.clone()),
            saved,
        });
        Ok(())
    }
}

/// Open and connect the devices a profile names: `sim:NAME` is that simulated subject,
/// a bare `sim` is `fallback`, `serial:PATH` the stimulator there (with the profile's
/// angle stream, if any). Registers the stimulator's stop path with `estop` before the
/// handshake.
///
/// A simulated subject with a slow recovery (docs/SUBJECT.md) is the person after
/// `sessions_before` earlier sessions ([`sessions_before`]).
pub fn open_profile_devices(
    profile: &Profile,
    fallback: &SubjectParams,
    seed: u64,
    fatigue: bool,
    estop: &EmergencyStop,
    sessions_before: usize,
) -> Result<Opened, WorkflowError> {
    let mut spec = profile.device.stimulator.clone();
    let mut record_extra = toml::Table::new();
    profile.check_ready().map_err(WorkflowError::NotReady)?;
    if let DeviceSpec::ScienceMode(sm) = &mut spec {
        // Current, frequency and channel come from the profile (docs/STIMULATORS.md).
        sm.stim = Some(
            crate::profile::stimulation::resolve(sm.protocol, &profile.stimulation)
                .map_err(WorkflowError::Invalid)?,
        );
        record_extra.insert("stimulation".into(), sm.record_table().into());
    }
    let (params, sim) = match &spec {
        DeviceSpec::Sim(Some(name)) => {
            let (p, day) = SubjectParams::resolve_day(name)?;
            if day != crate::plant::DayShift::default() {
                // The simulated electrode placement of the day (docs/SUBJECT.md), so a
                // new-day check can be read against the true change.
                let mut t = toml::Table::new();
                t.insert("threshold_shift".into(), day.threshold.into());
                t.insert("gain_shift".into(), day.gain.into());
                if let Some(d) = day.day {
                    // The programme day the simulated session stands for (its records
                    // keep the real date they ran on).
                    t.insert("day".into(), i64::from(d).into());
                }
                record_extra.insert(
                    crate::session::record::SIMULATED_DAY_CHANGE_KEY.into(),
                    t.into(),
                );
            }
            (p, true)
        }
        DeviceSpec::Sim(None) => (fallback.clone(), true),
        DeviceSpec::Serial(_) | DeviceSpec::ScienceMode(_) => (fallback.clone(), false),
    };
    let params = if sim {
        params.after_sessions(sessions_before)
    } else {
        params
    };
    if sim && params.voluntary() {
        // A simulation assumption, kept with the record so a history can be read with it.
        let mut t = toml::Table::new();
        t.insert("fraction".into(), params.voluntary_fraction.into());
        t.insert("delay_s".into(), params.voluntary_delay_s.into());
        t.insert("tremor_nm".into(), params.tremor_nm.into());
        t.insert("sessions_before".into(), (sessions_before as i64).into());
        record_extra.insert("simulated_voluntary_effort".into(), t.into());
    }
    let (mut d, name) = open_devices(&spec, &params, profile.device.angle.as_ref(), seed, fatigue)?;
    let stop_path = estop.register(d.stimulator.stop_handle());
    let info = d.stimulator.connect()?;
    // The dose counts pulses at the rate the stimulator reports.
    record_extra.insert("pulse_hz".into(), i64::from(info.pulse_hz).into());
    let mut line = format!(
        "{name} ({} ch, max {} µs, {} Hz, firmware {})",
        info.n_channels, info.hard_max_pw_us, info.pulse_hz, info.firmware
    );
    for note in &info.notes {
        line.push_str("; ");
        line.push_str(note);
    }
    // Who the device said it is, and what connecting found, go into the record.
    if let Some(toml::Value::Table(t)) = record_extra.get_mut("stimulation") {
        for (k, v) in &info.identity {
            t.insert(k.clone(), v.clone().into());
        }
        if !info.notes.is_empty() {
            t.insert("connect_notes".into(), info.notes.clone().into());
        }
    }
    Ok(Opened {
        devices: d,
        stop_path,
        name,
        info: line,
        simulated: sim,
        hard_max_pw_us: info.hard_max_pw_us,
        record_extra,
        notes: info.notes,
        stopped_left_over: info.stopped_left_over,
    })
}

/// How many sessions of profile `id` the records under `records` hold (0 without
/// records): the simulated subject's session index.
pub fn sessions_before(records: Option<&std::path::Path>, id: &str) -> usize {
    records
        .filter(|r| r.is_dir())
        .and_then(|r| crate::session::record::history::history(r, id).ok())
        .map_or(0, |rows| rows.len())
}

/// Devices [`open_profile_devices`] opened and connected.
pub struct Opened {
    pub devices: Devices,
    /// The devices' stop path in the process-wide stop (held as long as the devices).
    pub stop_path: crate::session::safety::StopRegistration,
    /// "sim:stroke-1", "serial:/dev/ttyUSB0" …
    pub name: String,
    /// The device's description line (channels, pulse-width range, firmware).
    pub info: String,
    pub simulated: bool,
    /// The stimulator's own maximum (FSP/1: its INFO; RehaStim2: 500 µs): it lowers the
    /// session's ceiling ([`Bench::max_pw_us`]).
    pub hard_max_pw_us: u16,
    /// What the record keeps about the device (current, frequency, channel, and what
    /// it said about itself at connect).
    pub record_extra: toml::Table,
    /// What connecting found and did that the operator should know.
    pub notes: Vec<String>,
    /// Connecting stopped a stimulation an earlier session left on (the arm may still
    /// be moving).
    pub stopped_left_over: bool,
}
