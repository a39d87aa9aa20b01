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

use super::electrodes::{CheckPlan, electrode_check_step};
use super::model::{ModelSource, obtain_model, profile_pretrain_config};
use super::session::{SessionPlan, run_session};
use super::zero::zero_sensor_step;
use super::{
    Bench, BenchSettings, ProfileEntry, WorkflowError, WorkflowEvent, WorkflowStep,
    open_profile_devices,
};
use crate::control::factory;
use crate::device::Clock;
use crate::model::pretrain::PretrainConfig;
use crate::plant::{SimConfig, SubjectParams};
use crate::profile::{ArmSide, Profile, ProfileStore, RangeOfMotion, Verdict};
use crate::session::zeroing::ZeroingConfig;
use crate::session::{EmergencyStop, StopCause};
use crate::signal::Trajectory;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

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
    crate::session::record::records_dir(None)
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
pub fn spawn(cfg: WorkflowConfig, estop: EmergencyStop) -> std::io::Result<Workflow> {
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
            w.bench.detach();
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
    fn use_profile(&mut self, profile: Profile, stored: bool) {
        self.bench.detach();
        self.bench.start_over();
        self.bench.profile = profile;
        self.bench.store = if stored {
            self.cfg.profiles.clone()
        } else {
            None
        };
        let saved = self
            .bench
            .store
            .as_ref()
            .and_then(|s| s.find(&self.bench.profile.id).ok().flatten());
        self.emit(WorkflowEvent::Profile {
            profile: Box::new(self.bench.profile.clone()),
            saved,
        });
        let spec = self.bench.profile.device.stimulator.clone();
        match self.open() {
            Ok(info) => self.emit(WorkflowEvent::Device {
                name: self.bench.device_name().to_string(),
                connected: Ok(info),
            }),
            Err(e) => self.emit(WorkflowEvent::Device {
                name: spec,
                connected: Err(e.to_string()),
            }),
        }
    }

    fn open(&mut self) -> Result<String, WorkflowError> {
        let mut opened = open_profile_devices(
            &self.bench.profile,
            &self.cfg.subject,
            self.cfg.seed,
            SimConfig::default().fatigue,
            &self.bench.estop,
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
        self.bench.attach(opened);
        Ok(info)
    }

    fn store(&self) -> Result<&ProfileStore, WorkflowError> {
        self.cfg.profiles.as_ref().ok_or(WorkflowError::Order(
            "no profiles directory (pass --profiles DIR)",
        ))
    }

    fn select_profile(&mut self, id: &str) -> Result<(), WorkflowError> {
        if !self.stored() && id == self.bench.profile.id && self.store()?.find(id)?.is_none() {
            let p = self.bench.profile.clone();
            self.use_profile(p, false);
            return Ok(());
        }
        let p = self.store()?.load(id)?;
        if self.stored() && p == self.bench.profile && self.bench.attached() {
            // Already in use with its link up (e.g. just created): keep the link and
            // the steps done; the front end hears the profile again.
            self.emit(WorkflowEvent::Profile {
                profile: Box::new(p),
                saved: self.store()?.find(id)?,
            });
            return Ok(());
        }
        self.use_profile(p, true);
        Ok(())
    }

    /// A new stored profile on `device`, its limits from the device
    /// ([`Profile::for_device`]), selected at once (the header shows it).
    fn create_profile(&mut self, id: &str, device: &str) -> Result<(), WorkflowError> {
        let fallback = self.builtin_fallback();
        let p = Profile::for_device(id, device, ArmSide::Left, &fallback)?;
        self.store()?.create(&p)?;
        self.list_profiles();
        self.use_profile(p, true);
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
        let store = self.store()?;
        let mut p = store.load(id)?;
        if key == "device.stimulator" {
            // The limits that were the old device's defaults follow the new device.
            p.change_device(value, &self.builtin_fallback())?;
        } else {
            p.set(key, value)?;
        }
        store.save(&p)?;
        self.list_profiles();
        if self.stored() && self.bench.profile.id == id {
            if p.device != self.bench.profile.device {
                self.use_profile(p, true);
            } else {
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
                WorkflowStep::Session => SessionPlan::from_profile(&self.bench.profile)
                    .and_then(|plan| run_session(&mut self.bench, &plan, &mut sink))
                    .map(|done| done.outcome.completed()),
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
mod tests {
    use super::*;
    use crate::model::hammerstein::HammersteinModel;
    use crate::workflow::{ElectrodeEvent, ModelEvent, ZeroingEvent};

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
        // A loaded model brings its fit quality and origin from its provenance.
        assert!(
            evs.iter().any(|e| matches!(e, WorkflowEvent::Model(ModelEvent::Ready {
                nn_e_mse_rad2: Some(nn), poly_e_mse_rad2: Some(_), provenance, ..
            }) if *nn == m.provenance.e_mse_rad2 && provenance.contains("pretrained on unimpaired-2"))),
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
    fn serial_profiles_pretrain_the_population_prior() {
        let mut c = cfg();
        c.pretrain = tiny_pretrain();
        let (tx, _rx) = mpsc::channel();
        let mut ctl = Control::new(c, EmergencyStop::new(), tx, Arc::default());
        ctl.bench.profile.device.stimulator = "serial:/dev/null-port".into();
        let pc = ctl.profile_pretrain_config();
        assert!(pc.population.is_some() && pc.subjects.is_empty(), "{pc:?}");
        assert_eq!(pc.signals, 4 * tiny_pretrain().signals);
        ctl.bench.profile.device.stimulator = "sim:stroke-1".into();
        assert_eq!(ctl.profile_pretrain_config().subjects, vec!["stroke-1"]);
        ctl.bench.profile.device.stimulator = "sim".into();
        assert_eq!(ctl.profile_pretrain_config().subjects, vec!["stroke-2"]);
    }
}
