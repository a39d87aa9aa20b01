//! The command-driven workflow (the TUI's and the demo's driver, docs/DESIGN.md): a
//! control thread that owns a [`Bench`] — the devices and the subject profile — and runs
//! one step of the workflow engine at a time on command (the step functions of
//! [`super`], the same ones `run` and `script` call), reporting [`WorkflowEvent`]s on a
//! channel. It never waits for a consumer.
//!
//! Profiles (docs/FORMATS.md): the thread works on one [`Profile`]. With a [`ProfileStore`] it
//! lists, creates, edits and selects profiles on command, and writes every result into
//! the selected profile as it happens: the zero offset after zeroing, an electrode-check
//! history entry after the check, the model reference (path + content hash) after the
//! model step, the last session after a session. Without a store (the demo) the profile
//! lives in memory only.
//!
//! Model step: an explicit `--model` file, else [`ModelSource::Profile`] with the
//! profile's pretraining configuration (see [`super::model`]).
//!
//! Every run zeroes again: the electrode check and the session start only after this
//! run's zeroing (the profile's stored offset may be stale once the goniometer moved).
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

pub use super::config::{WorkflowConfig, default_records_dir};
use super::electrodes::{CheckPlan, electrode_check_step};
use super::model::{ModelSource, obtain_model, profile_pretrain_config};
use super::session::{SessionPlan, run_session};
use super::zero::zero_sensor_step;
use super::{
    Bench, BenchSettings, ProfileEntry, WorkflowError, WorkflowEvent, WorkflowStep,
    open_profile_devices,
};
use crate::device::Clock;
use crate::model::pretrain::PretrainConfig;
use crate::plant::SimConfig;
use crate::profile::{ArmSide, Profile, ProfileLock, ProfileStore, Verdict};
use crate::session::zeroing::ZeroingConfig;
use crate::session::{EmergencyStop, StopCause};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Commands to the control thread.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkflowCommand {
    Start(WorkflowStep),
    /// One unassisted probe on its own (output off, `probe.csv`), as a session step
    /// without trials ([`super::session::SessionPlan::probe_alone`]).
    Probe,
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

/// The handle of a running control thread.
pub struct Workflow {
    pub commands: Sender<WorkflowCommand>,
    pub events: Receiver<WorkflowEvent>,
    /// Pause after trial: set/cleared directly by the front end (a running session does
    /// not read `commands`).
    pub pause: Arc<AtomicBool>,
    /// Closed (disconnected) when the control thread has ended.
    pub done: Receiver<()>,
    /// The operator's answer to a [`crate::session::SessionEvent::TargetQuestion`]
    /// (not in auto mode: the demo takes the plan's action), set directly by the front
    /// end like [`Workflow::pause`].
    pub target_answer: crate::session::events::TargetAnswer,
}

/// Start the control thread (devices of the default profile: the simulated subject).
pub fn spawn(cfg: WorkflowConfig, estop: EmergencyStop) -> std::io::Result<Workflow> {
    let (ctx, crx) = mpsc::channel();
    let (etx, erx) = mpsc::channel();
    let (dtx, drx) = mpsc::channel::<()>();
    let pause = Arc::new(AtomicBool::new(false));
    let p2 = pause.clone();
    let target_answer = crate::session::events::TargetAnswer::default();
    let a2 = target_answer.clone();
    std::thread::Builder::new()
        .name("fes-ilc-control".into())
        .spawn(move || {
            let _done = dtx;
            let mut w = Control::new(cfg, estop.clone(), etx, p2);
            w.target_answer = a2;
            w.run(crx);
            // Whatever happened: no output when the control thread ends.
            estop.call_handles();
            w.bench.detach();
        })?;
    Ok(Workflow {
        commands: ctx,
        events: erx,
        pause,
        done: drx,
        target_answer,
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
            // How far the wall clock is past the deadline: a frozen TUI (Ctrl-Z,
            // SIGSTOP, a starved machine) shows up here, the engine then stops.
            (Some(speed), Some((wall0, t0))) => {
                let due = wall0 + deadline.saturating_sub(t0).div_f64(speed.max(1e-3));
                // In real time, as the trait says: the watchdog and a frozen host are
                // wall-clock matters whatever the simulation's speed.
                Instant::now().saturating_duration_since(due)
            }
            _ => self.inner.late_by(deadline),
        }
    }
}

struct Control {
    cfg: WorkflowConfig,
    bench: Bench,
    tx: Sender<WorkflowEvent>,
    anchor: PaceAnchor,
    auto: bool,
    /// Where the front end answers a target question (asked unless in auto mode).
    target_answer: crate::session::events::TargetAnswer,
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
        let mut settings = BenchSettings::new(if cfg.auto { "demo" } else { "tui" }, cfg.seed);
        settings.records = cfg.records.clone();
        if let Some(d) = &cfg.models_dir {
            settings.models_dir = d.clone();
        }
        let mut bench = Bench::new(profile.clone(), None, estop, settings);
        bench.pause = pause;
        let mut me = Self {
            cfg,
            bench,
            tx,
            anchor: Arc::new(Mutex::new(None)),
            auto,
            target_answer: Default::default(),
        };
        if me.cfg.profiles.is_some() {
            me.list_profiles();
        }
        me.use_profile(profile, None);
        me
    }

    fn emit(&self, ev: WorkflowEvent) {
        let _ = self.tx.send(ev);
    }

    /// The sink the steps report through: this thread's event channel.
    fn sink(&self) -> impl FnMut(WorkflowEvent) + Send + use<> {
        let tx = self.tx.clone();
        move |ev| {
            let _ = tx.send(ev);
        }
    }

    fn stored(&self) -> bool {
        self.bench.store.is_some()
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

    /// Make `profile` the one in use and open its device. A new profile (or device)
    /// starts the workflow over: zeroing and model too.
    ///
    /// A stored profile comes with its lock (held while it is in use; the previous
    /// profile's lock is released here).
    fn use_profile(&mut self, profile: Profile, lock: Option<ProfileLock>) {
        self.bench.detach();
        self.bench.start_over();
        self.bench.set_profile(profile);
        self.bench.store = if lock.is_some() {
            self.cfg.profiles.clone()
        } else {
            None
        };
        self.bench.lock = lock;
        let saved = self
            .bench
            .store
            .as_ref()
            .and_then(|s| s.find(&self.bench.profile.id).ok().flatten());
        self.emit(WorkflowEvent::Profile {
            profile: Box::new(self.bench.profile.clone()),
            saved,
        });
        let spec = self.bench.profile.device.stimulator.to_string();
        match self.open() {
            Ok(info) => self.emit(WorkflowEvent::Device {
                name: self.bench.device_name().to_string(),
                connected: Ok(info),
            }),
            Err(WorkflowError::NotReady(reason)) => {
                self.bench.set_device_problem(reason.clone());
                self.emit(WorkflowEvent::DeviceNotReady { name: spec, reason })
            }
            Err(e) => {
                self.bench.set_device_problem(e.to_string());
                self.emit(WorkflowEvent::Device {
                    name: spec,
                    connected: Err(e.to_string()),
                })
            }
        }
    }

    fn open(&mut self) -> Result<String, WorkflowError> {
        let mut opened = open_profile_devices(
            &self.bench.profile,
            &self.cfg.subject,
            self.cfg.seed,
            SimConfig::default().fatigue,
            &self.bench.estop,
            crate::workflow::sessions_before(
                self.bench.settings.records.as_deref(),
                &self.bench.profile.id,
            ),
        )?;
        let inner = std::mem::replace(
            &mut opened.devices.clock,
            Box::new(crate::device::clock::WallClock::new()),
        );
        opened.devices.clock = Box::new(PacedClock {
            inner,
            speed: if opened.simulated {
                self.cfg.speed
            } else {
                None
            },
            anchor: self.anchor.clone(),
        });
        let info = opened.info.clone();
        // A stimulator that allows less than the profile's maximum lowers it: said with
        // the device, before anything stimulates.
        Ok(match self.bench.attach(opened) {
            Some(note) => format!("{info} · {note}"),
            None => info,
        })
    }

    fn store(&self) -> Result<&ProfileStore, WorkflowError> {
        self.cfg.profiles.as_ref().ok_or(WorkflowError::Order(
            "no profiles directory (pass --profiles DIR)",
        ))
    }

    fn select_profile(&mut self, id: &str) -> Result<(), WorkflowError> {
        if !self.stored() && id == self.bench.profile.id && self.store()?.find(id)?.is_none() {
            let p = self.bench.profile.clone();
            self.use_profile(p, None);
            return Ok(());
        }
        // Not while another process works on it; read under the lock.
        let lock = self.lock_profile(id)?;
        let p = match self.store()?.load(id) {
            Ok(p) => p,
            Err(e) => {
                self.keep_lock(lock);
                return Err(e.into());
            }
        };
        if self.stored() && p == self.bench.profile && self.bench.attached() {
            // Already in use with its link up (e.g. just created): keep the link and
            // the steps done; the front end hears the profile again.
            self.bench.lock = Some(lock);
            self.emit(WorkflowEvent::Profile {
                profile: Box::new(p),
                saved: self.store()?.find(id)?,
            });
            return Ok(());
        }
        self.use_profile(p, Some(lock));
        Ok(())
    }

    /// The lock of stored profile `id`: the one this bench holds, else taken now
    /// ([`ProfileError::InUse`] names the process that holds it).
    fn lock_profile(&mut self, id: &str) -> Result<ProfileLock, WorkflowError> {
        if self.bench.lock.as_ref().is_some_and(|l| l.id() == id) {
            return Ok(self.bench.lock.take().expect("checked"));
        }
        Ok(self.store()?.lock(id)?)
    }

    /// Give back a lock [`Self::lock_profile`] took, if it is the bench's profile's.
    fn keep_lock(&mut self, lock: ProfileLock) {
        if self.stored() && lock.id() == self.bench.profile.id {
            self.bench.lock = Some(lock);
        }
    }

    /// A new stored profile on `device`, its limits from the device
    /// ([`Profile::for_device`]), selected at once (the header shows it).
    fn create_profile(&mut self, id: &str, device: &str) -> Result<(), WorkflowError> {
        let fallback = self.builtin_fallback();
        let p = Profile::for_device(id, device, ArmSide::Left, &fallback)?;
        let lock = self.lock_profile(id)?;
        if let Err(e) = self.store()?.create(&p) {
            self.keep_lock(lock);
            return Err(e.into());
        }
        self.list_profiles();
        self.use_profile(p, Some(lock));
        Ok(())
    }

    /// The built-in subject a bare `sim` stands for in a new profile.
    fn builtin_fallback(&self) -> String {
        let name = &self.cfg.subject.name;
        if crate::plant::BUILTIN_SUBJECTS.contains(&name.as_str()) {
            name.clone()
        } else {
            "unimpaired-1".to_string()
        }
    }

    fn edit_profile(&mut self, id: &str, key: &str, value: &str) -> Result<(), WorkflowError> {
        // The profile in use is this bench's (its lock held); another one only while
        // no other process works on it.
        let lock = self.lock_profile(id)?;
        let fallback = self.builtin_fallback();
        let store = self.store()?;
        let edited = store
            .load(id)
            .map_err(WorkflowError::from)
            .and_then(|mut p| {
                p.edit(&[(key, value)], &fallback)?;
                store.save(&p)?;
                Ok(p)
            });
        let p = match edited {
            Ok(p) => p,
            Err(e) => {
                self.keep_lock(lock);
                return Err(e);
            }
        };
        self.list_profiles();
        if self.stored() && self.bench.profile.id == id {
            // A new device, a device that could not open yet (a setting was missing), or
            // new pulse settings of a current-set stimulator: opened again with them.
            let old = &self.bench.profile;
            let pulse_changed = p.sciencemode_protocol().is_some()
                && (p.stimulation.current_ma != old.stimulation.current_ma
                    || p.stimulation.frequency_hz != old.stimulation.frequency_hz
                    || p.stimulation.channel != old.stimulation.channel);
            if p.device != old.device || pulse_changed || !self.bench.attached() {
                self.use_profile(p, Some(lock));
            } else {
                self.bench.lock = Some(lock);
                self.bench.profile = p;
                self.emit(WorkflowEvent::Profile {
                    profile: Box::new(self.bench.profile.clone()),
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
        let estop = &self.bench.estop;
        let r = match c {
            WorkflowCommand::Start(step) => {
                self.auto = false;
                self.start(step);
                Ok(())
            }
            WorkflowCommand::Probe => {
                self.auto = false;
                self.start_with(WorkflowStep::Session, true);
                Ok(())
            }
            WorkflowCommand::EmergencyStop => {
                estop.trigger(StopCause::Operator);
                Ok(())
            }
            WorkflowCommand::AcknowledgeStop => {
                estop.acknowledge();
                Ok(())
            }
            WorkflowCommand::TakeControl => {
                self.auto = false;
                Ok(())
            }
            WorkflowCommand::PauseAfterTrial => {
                self.bench.pause.store(true, Ordering::SeqCst);
                Ok(())
            }
            WorkflowCommand::Resume => {
                self.bench.pause.store(false, Ordering::SeqCst);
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
            self.emit(WorkflowEvent::Error(e.to_string()));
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
            if self.auto
                && !self.bench.estop.is_triggered()
                && next_auto < WorkflowStep::ORDER.len()
            {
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

    /// Run one step of the engine; true when it succeeded. A rejected zeroing or a
    /// stopped step has said so in its own events; anything else is an `Error` event.
    fn start(&mut self, step: WorkflowStep) -> bool {
        self.start_with(step, false)
    }

    /// [`Self::start`]; the session step as one probe on its own when `probe_alone`.
    fn start_with(&mut self, step: WorkflowStep, probe_alone: bool) -> bool {
        if self.bench.estop.is_triggered() {
            self.emit(WorkflowEvent::Error(
                "stimulation was stopped: acknowledge the stop first".into(),
            ));
            return false;
        }
        self.emit(WorkflowEvent::StepStarted(step));
        *self.anchor.lock().unwrap_or_else(|p| p.into_inner()) = None;
        let mut sink = self.sink();
        let needs_zero = matches!(step, WorkflowStep::Electrodes | WorkflowStep::Session);
        let r = if needs_zero && !self.bench.zeroed_in_this_run() {
            Err(WorkflowError::Order("zero the sensor first"))
        } else {
            match step {
                WorkflowStep::Zeroing => {
                    zero_sensor_step(&mut self.bench, &ZeroingConfig::default(), &mut sink)
                        .map(|_| true)
                }
                WorkflowStep::Electrodes => {
                    electrode_check_step(&mut self.bench, &CheckPlan::default(), &mut sink)
                        .map(|r| r.verdict != Verdict::NoResponse)
                }
                WorkflowStep::Model => {
                    let source = self.model_source();
                    obtain_model(&mut self.bench, &source, &mut sink).map(|_| true)
                }
                WorkflowStep::Session => {
                    // The operator is asked about an out-of-reach target, except in
                    // auto mode (an unattended demo takes the plan's action).
                    self.bench.target_answer = (!self.auto).then(|| self.target_answer.clone());
                    let dir = self.bench.store.as_ref().map(|s| s.dir().to_path_buf());
                    SessionPlan::from_profile_in(&self.bench.profile, dir.as_deref())
                        .and_then(|mut plan| {
                            if probe_alone {
                                plan.probe_alone();
                            }
                            run_session(&mut self.bench, &plan, &mut sink)
                        })
                        .map(|done| done.outcome.completed())
                }
            }
        };
        let ok = match r {
            Ok(ok) => ok,
            Err(WorkflowError::Rejected(_) | WorkflowError::Stopped(_)) => false,
            Err(e) => {
                self.emit(WorkflowEvent::Error(e.to_string()));
                false
            }
        };
        if self.stored() {
            self.list_profiles();
        }
        self.emit(WorkflowEvent::StepFinished { step, ok });
        ok
    }

    /// An explicit `--model` file, else the profile's model (with its pretraining
    /// configuration as the fallback).
    fn model_source(&self) -> ModelSource {
        match &self.cfg.model_path {
            Some(p) => ModelSource::File(p.clone()),
            None => ModelSource::Profile {
                fallback: self.profile_pretrain_config(),
            },
        }
    }

    fn profile_pretrain_config(&self) -> PretrainConfig {
        profile_pretrain_config(&self.bench.profile, &self.cfg.pretrain)
    }
}

#[cfg(test)]
#[path = "driver_tests.rs"]
mod tests;
