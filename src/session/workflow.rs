//! The guided workflow without a UI (SPEC §1, §5): a control thread that owns the
//! devices and runs one step at a time on command — sensor zeroing (§5.1), electrode
//! check (§5.2), model (pretrain or load, §4.3), session (§5.3) — and reports
//! [`WorkflowEvent`]s on a channel. It never waits for a consumer.
//!
//! Safety (§5.4): the emergency stop is the shared [`EmergencyStop`] (flag + device stop
//! handles). Front ends call [`EmergencyStop::trigger`] themselves, directly from their
//! key/signal handlers, so STOP reaches the stimulator without going through this
//! thread's queue; the running step sees the flag on its next tick and ends. After a stop
//! no step starts until [`WorkflowCommand::AcknowledgeStop`].
//!
//! In `auto` mode (the demo) the thread runs the steps in order by itself until
//! [`WorkflowCommand::TakeControl`] arrives or a stop happens.

use super::engine::{Devices, SessionConfig, SessionEngine};
use super::events::{EventSink, SessionEvent, StopCause};
use super::safety::EmergencyStop;
use crate::control::factory::{self, ControllerGains};
use crate::device::{AngleSensor, ArmSettings, Clock, SimRig, Stimulator};
use crate::headless::model_cache;
use crate::model::hammerstein::HammersteinModel;
use crate::model::identify::IrcKind;
use crate::model::pretrain::{PretrainConfig, PretrainEvent};
use crate::plant::{SimConfig, SubjectParams};
use crate::signal::{TS_S, Trajectory};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

/// Zeroing: seconds recorded (≥ 2, SPEC §5.1).
pub const ZERO_CAPTURE_S: f64 = 2.0;
/// Zeroing: the capture is rejected when the (50 ms smoothed) angle spread exceeds this.
pub const ZERO_SPREAD_LIMIT_DEG: f64 = 1.5;
/// Zeroing: minimum sensor rate.
pub const ZERO_MIN_RATE_HZ: f64 = 95.0;
/// Electrode check ramp (µs/s) and the rise that ends it.
pub const RAMP_US_PER_S: f64 = 20.0;
pub const RAMP_DOWN_US_PER_S: f64 = 40.0;
pub const RAMP_STOP_RISE_DEG: f64 = 3.0;
/// The rise that marks the motor threshold.
pub const THRESHOLD_RISE_DEG: f64 = 1.0;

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
    /// Not supported by the engine yet: acknowledged with an `Error` event.
    PauseAfterTrial,
    Resume,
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
    },
    Rejected {
        reason: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ElectrodeVerdict {
    Good,
    Weak,
    NoResponse,
}

#[derive(Debug, Clone, PartialEq)]
pub enum ElectrodeEvent {
    Started {
        ramp_us_per_s: f64,
        cap_us: f64,
    },
    /// One sample of the ramp (zeroed angle).
    Sample {
        t_s: f64,
        angle_deg: f64,
        pw_us: f64,
        ramping_up: bool,
    },
    Done {
        threshold_us: Option<f64>,
        gain_deg_per_100us: Option<f64>,
        verdict: ElectrodeVerdict,
        advice: Vec<String>,
    },
    /// The check was cut short (emergency stop, range of motion).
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
    Ready {
        source: String,
        nn_e_mse_rad2: Option<f64>,
        poly_e_mse_rad2: Option<f64>,
    },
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
    StepFinished {
        step: WorkflowStep,
        ok: bool,
    },
    /// Auto mode ran every step (or was taken over).
    AutoFinished,
    Error(String),
}

/// What the workflow runs on.
#[derive(Debug, Clone)]
pub struct WorkflowConfig {
    pub subject: SubjectParams,
    pub controller: String,
    pub trajectory: Trajectory,
    pub iterations: usize,
    pub trial_s: f64,
    pub rest_s: f64,
    pub seed: u64,
    /// x times real time; `None` = as fast as possible.
    pub speed: Option<f64>,
    pub pretrain: PretrainConfig,
    /// An explicit model file instead of the cache.
    pub model_path: Option<PathBuf>,
    /// Root of the session records; `None` writes none.
    pub records: Option<PathBuf>,
    pub max_pw_us: Option<f64>,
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
            records: None,
            max_pw_us: None,
            auto: false,
        }
    }

    pub fn max_pw_us(&self) -> f64 {
        self.max_pw_us
            .unwrap_or(self.subject.u_sat_us + 100.0)
            .clamp(0.0, 1000.0)
    }

    fn session_config(&self, zero_offset_rad: f64) -> SessionConfig {
        SessionConfig {
            iterations: self.iterations,
            trial_samples: (self.trial_s / TS_S).round() as usize,
            ts_s: TS_S,
            rest_s: self.rest_s,
            trajectory: self.trajectory.clone(),
            limiter: crate::control::Limiter::new(self.max_pw_us(), 20.0),
            rom_min_deg: -15.0,
            rom_max_deg: self.subject.theta_max_rad.to_degrees() - 5.0,
            zero_offset_rad,
            ..SessionConfig::default()
        }
    }
}

/// Default folder of session records: the user's data directory.
pub fn default_records_dir() -> PathBuf {
    dirs::data_dir()
        .unwrap_or_else(std::env::temp_dir)
        .join("fes-ilc")
        .join("sessions")
}

/// The handle of a running control thread.
pub struct Workflow {
    pub commands: Sender<WorkflowCommand>,
    pub events: Receiver<WorkflowEvent>,
    /// Closed (disconnected) when the control thread has ended.
    pub done: Receiver<()>,
}

/// Start the control thread on the simulated subject.
pub fn spawn(cfg: WorkflowConfig, estop: EmergencyStop) -> anyhow::Result<Workflow> {
    let (ctx, crx) = mpsc::channel();
    let (etx, erx) = mpsc::channel();
    let (dtx, drx) = mpsc::channel::<()>();
    std::thread::Builder::new()
        .name("fes-ilc-control".into())
        .spawn(move || {
            let _done = dtx;
            let mut w = Control::new(cfg, estop.clone(), etx);
            w.run(crx);
            // Whatever happened: no output when the control thread ends.
            estop.call_handles();
            let _ = w.rig.stimulator().stop();
        })?;
    Ok(Workflow {
        commands: ctx,
        events: erx,
        done: drx,
    })
}

/// A simulated clock paced to the wall clock from the moment it is made (so time spent
/// between steps, e.g. pretraining, is not caught up in a burst).
struct PacedClock {
    inner: crate::device::SimClock,
    speed: Option<f64>,
    wall0: Instant,
    t0: Duration,
}

impl PacedClock {
    fn new(rig: &SimRig, speed: Option<f64>) -> Self {
        let inner = rig.clock(None);
        let t0 = inner.now();
        Self {
            inner,
            speed,
            wall0: Instant::now(),
            t0,
        }
    }
}

impl Clock for PacedClock {
    fn now(&self) -> Duration {
        self.inner.now()
    }
    fn wait_until(&mut self, t: Duration) {
        if let Some(speed) = self.speed {
            let wall = self.wall0 + t.saturating_sub(self.t0).div_f64(speed.max(1e-3));
            let now = Instant::now();
            if wall > now {
                std::thread::sleep(wall - now);
            }
        }
        self.inner.wait_until(t);
    }
}

struct Control {
    cfg: WorkflowConfig,
    estop: EmergencyStop,
    tx: Sender<WorkflowEvent>,
    rig: SimRig,
    zero_offset_rad: f64,
    zeroed: bool,
    model: Option<HammersteinModel>,
    auto: bool,
}

impl Control {
    fn new(cfg: WorkflowConfig, estop: EmergencyStop, tx: Sender<WorkflowEvent>) -> Self {
        let rig = SimRig::new(cfg.subject.clone(), SimConfig::default(), cfg.seed);
        estop.add_handle(rig.stimulator().stop_handle());
        let auto = cfg.auto;
        Self {
            cfg,
            estop,
            tx,
            rig,
            zero_offset_rad: 0.0,
            zeroed: false,
            model: None,
            auto,
        }
    }

    fn emit(&self, ev: WorkflowEvent) {
        let _ = self.tx.send(ev);
    }

    /// Handle one command; false = quit.
    fn command(&mut self, c: WorkflowCommand) -> bool {
        match c {
            WorkflowCommand::Start(step) => {
                self.auto = false;
                self.start(step);
            }
            WorkflowCommand::EmergencyStop => self.estop.trigger(StopCause::Operator),
            WorkflowCommand::AcknowledgeStop => self.estop.acknowledge(),
            WorkflowCommand::TakeControl => self.auto = false,
            WorkflowCommand::PauseAfterTrial | WorkflowCommand::Resume => self.emit(
                WorkflowEvent::Error("pause after trial is not supported yet".into()),
            ),
            WorkflowCommand::Quit => return false,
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

    /// SPEC §5.1: no stimulation; ≥ 2 s at rest; mean = offset; reject on movement or rate.
    fn zeroing(&mut self) -> anyhow::Result<bool> {
        let _ = self.rig.stimulator().stop();
        let mut sensor = self.rig.sensor();
        let mut clock = PacedClock::new(&self.rig, self.cfg.speed);
        let _ = sensor.drain()?;
        let t0 = clock.now();
        let total = Duration::from_secs_f64(ZERO_CAPTURE_S);
        let step = Duration::from_millis(100);
        let mut samples: Vec<(f64, f64)> = Vec::new();
        let mut t = Duration::ZERO;
        while t < total {
            t = (t + step).min(total);
            clock.wait_until(t0 + t);
            samples.extend(
                sensor
                    .drain()?
                    .into_iter()
                    .map(|s| (s.t_s, s.angle_rad.to_degrees())),
            );
            let (spread, rate) = spread_and_rate(&samples, t.as_secs_f64());
            if let Some(&(_, last)) = samples.last() {
                self.emit(WorkflowEvent::Zeroing(ZeroingEvent::Progress {
                    live_angle_deg: last - self.zero_offset_rad.to_degrees(),
                    spread_deg: spread,
                    rate_hz: rate,
                    fraction: t.as_secs_f64() / total.as_secs_f64(),
                }));
            }
        }
        let (spread, rate) = spread_and_rate(&samples, total.as_secs_f64());
        let max_gap = samples
            .windows(2)
            .map(|w| w[1].0 - w[0].0)
            .fold(0.0, f64::max);
        let reason = if samples.is_empty() {
            Some("no samples from the angle sensor".to_string())
        } else if rate < ZERO_MIN_RATE_HZ {
            Some(format!(
                "sensor rate {rate:.0} Hz is below {ZERO_MIN_RATE_HZ:.0} Hz"
            ))
        } else if max_gap > 0.03 {
            Some(format!("sensor gap of {:.0} ms", max_gap * 1e3))
        } else if spread > ZERO_SPREAD_LIMIT_DEG {
            Some(format!(
                "the arm moved: spread {spread:.2}° > {ZERO_SPREAD_LIMIT_DEG}° — keep the elbow still, fully extended"
            ))
        } else {
            None
        };
        if let Some(reason) = reason {
            self.emit(WorkflowEvent::Zeroing(ZeroingEvent::Rejected { reason }));
            return Ok(false);
        }
        let mean = samples.iter().map(|s| s.1).sum::<f64>() / samples.len() as f64;
        self.zero_offset_rad = mean.to_radians();
        self.zeroed = true;
        self.emit(WorkflowEvent::Zeroing(ZeroingEvent::Accepted {
            offset_deg: mean,
            spread_deg: spread,
            rate_hz: rate,
        }));
        Ok(true)
    }

    /// SPEC §5.2: ramp slowly from 0 until the angle rises a few degrees or the cap, then
    /// ramp down; threshold, gain, verdict.
    fn electrodes(&mut self) -> anyhow::Result<bool> {
        if !self.zeroed {
            anyhow::bail!("zero the sensor first");
        }
        let cap = self.cfg.max_pw_us().min(self.cfg.subject.u_sat_us + 100.0);
        self.emit(WorkflowEvent::Electrodes(ElectrodeEvent::Started {
            ramp_us_per_s: RAMP_US_PER_S,
            cap_us: cap,
        }));
        let mut stim = self.rig.stimulator();
        let mut sensor = self.rig.sensor();
        let mut clock = PacedClock::new(&self.rig, self.cfg.speed);
        struct Guard(crate::device::StopHandle);
        impl Drop for Guard {
            fn drop(&mut self) {
                (self.0)();
            }
        }
        let _guard = Guard(stim.stop_handle());
        stim.connect()?;
        stim.arm(ArmSettings {
            max_pw_us: cap.round() as u16,
            watchdog_ms: 100,
        })?;
        let _ = sensor.drain()?;
        let off = self.zero_offset_rad.to_degrees();
        let rom_max = self.cfg.subject.theta_max_rad.to_degrees() - 5.0;
        let ts = Duration::from_secs_f64(TS_S);
        let t0 = clock.now();
        let mut k: u32 = 0;
        let mut pw = 0.0f64;
        let mut up = true;
        let mut window: std::collections::VecDeque<f64> = Default::default();
        let mut baseline: Option<f64> = None;
        let mut base_acc = Vec::new();
        let mut threshold: Option<f64> = None;
        let mut at_stop: Option<(f64, f64)> = None; // (pw, rise)
        let mut last = 0.0;
        loop {
            if self.estop.is_triggered() {
                let cause = self.estop.cause().unwrap_or(StopCause::Operator);
                let _ = stim.stop();
                self.emit(WorkflowEvent::Electrodes(ElectrodeEvent::Stopped { cause }));
                return Ok(false);
            }
            stim.set_pulse_width(pw.round() as u16)?;
            k += 1;
            clock.wait_until(t0 + ts * k);
            if let Some(s) = sensor.drain()?.last() {
                last = s.angle_rad.to_degrees() - off;
            }
            if last > rom_max || last < -15.0 {
                let _ = stim.stop();
                self.emit(WorkflowEvent::Electrodes(ElectrodeEvent::Stopped {
                    cause: StopCause::RangeOfMotion {
                        angle_deg: last,
                        min_deg: -15.0,
                        max_deg: rom_max,
                    },
                }));
                return Ok(false);
            }
            let t_s = k as f64 * TS_S;
            window.push_back(last);
            if window.len() > 10 {
                window.pop_front();
            }
            let smooth = window.iter().sum::<f64>() / window.len() as f64;
            if t_s <= 0.5 {
                base_acc.push(last);
            } else if baseline.is_none() {
                baseline = Some(base_acc.iter().sum::<f64>() / base_acc.len().max(1) as f64);
            }
            if k.is_multiple_of(5) {
                self.emit(WorkflowEvent::Electrodes(ElectrodeEvent::Sample {
                    t_s,
                    angle_deg: last,
                    pw_us: pw,
                    ramping_up: up,
                }));
            }
            if up {
                if let Some(b) = baseline {
                    let rise = smooth - b;
                    if threshold.is_none() && rise >= THRESHOLD_RISE_DEG {
                        threshold = Some(pw);
                    }
                    if rise >= RAMP_STOP_RISE_DEG || pw >= cap {
                        at_stop = Some((pw, rise));
                        up = false;
                    }
                    pw = (pw + RAMP_US_PER_S * TS_S).min(cap);
                }
            } else {
                pw -= RAMP_DOWN_US_PER_S * TS_S;
                if pw <= 0.0 {
                    break;
                }
            }
        }
        stim.set_pulse_width(0)?;
        stim.stop()?;
        let (pw_stop, rise) = at_stop.unwrap_or((cap, 0.0));
        let gain = threshold.and_then(|th| {
            (pw_stop > th + 1.0).then(|| (rise - THRESHOLD_RISE_DEG) / (pw_stop - th) * 100.0)
        });
        let (verdict, advice) = match threshold {
            None => (
                ElectrodeVerdict::NoResponse,
                vec![
                    "no visible response up to the cap".to_string(),
                    "check electrode contact and the cable".into(),
                    "reposition toward the muscle belly".into(),
                ],
            ),
            Some(th) if th > 0.75 * cap || gain.is_some_and(|g| g < 1.0) => (
                ElectrodeVerdict::Weak,
                vec![
                    "weak response: reposition toward the muscle belly".to_string(),
                    "check contact (gel, skin)".into(),
                ],
            ),
            Some(_) => (
                ElectrodeVerdict::Good,
                vec!["placement good: continue".to_string()],
            ),
        };
        self.emit(WorkflowEvent::Electrodes(ElectrodeEvent::Done {
            threshold_us: threshold,
            gain_deg_per_100us: gain,
            verdict,
            advice,
        }));
        Ok(verdict != ElectrodeVerdict::NoResponse)
    }

    fn obtain_model(&mut self) -> anyhow::Result<bool> {
        let pc = self.cfg.pretrain.clone();
        let path = self
            .cfg
            .model_path
            .clone()
            .unwrap_or_else(|| model_cache::cache_path(&pc));
        let cached = path.exists();
        let source = if cached {
            format!("loading {}", path.display())
        } else {
            format!(
                "pretraining {} signals × {} subject(s)",
                pc.signals,
                pc.subjects.len()
            )
        };
        self.emit(WorkflowEvent::Model(ModelEvent::Started {
            source: source.clone(),
        }));
        let tx = self.tx.clone();
        let max_r = pc.identify.max_recursions.max(1) as f64;
        let mut nn_e = None;
        let mut poly_e = None;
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
        let model = model_cache::obtain_with_events(
            self.cfg.model_path.as_deref(),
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
        self.model = Some(model);
        self.emit(WorkflowEvent::Model(ModelEvent::Ready {
            source: if cached {
                format!("loaded {}", path.display())
            } else {
                format!("pretrained, cached at {}", path.display())
            },
            nn_e_mse_rad2: nn_e,
            poly_e_mse_rad2: poly_e,
        }));
        Ok(true)
    }

    fn session(&mut self) -> anyhow::Result<bool> {
        if !self.zeroed {
            anyhow::bail!("zero the sensor first");
        }
        let Some(model) = self.model.as_ref() else {
            anyhow::bail!("load or pretrain the model first");
        };
        let mut controller = factory::build(
            &self.cfg.controller,
            model,
            &ControllerGains::default(),
            TS_S,
        )?;
        let scfg = self.cfg.session_config(self.zero_offset_rad);
        let mut record = match &self.cfg.records {
            Some(root) => {
                match RecordWriter::create(root, &self.cfg, &scfg, &controller.describe()) {
                    Ok(r) => Some(r),
                    Err(e) => {
                        self.emit(WorkflowEvent::Error(format!("record not written: {e:#}")));
                        None
                    }
                }
            }
            None => None,
        };
        self.emit(WorkflowEvent::SessionStarted {
            controller: controller.name().to_string(),
            trajectory: self.cfg.trajectory.to_string(),
            record_dir: record.as_ref().map(|r| r.dir.clone()),
        });
        let mut devices = Devices {
            stimulator: Box::new(self.rig.stimulator()),
            sensor: Box::new(self.rig.sensor()),
            clock: Box::new(PacedClock::new(&self.rig, self.cfg.speed)),
        };
        let tx = self.tx.clone();
        let mut sink = super::events::FnSink(|ev: SessionEvent| {
            if let Some(r) = record.as_mut() {
                r.on_event(&ev);
            }
            let _ = tx.send(WorkflowEvent::Session(ev));
        });
        let out = SessionEngine::new(scfg, self.estop.clone(), &mut sink)
            .run(&mut devices, controller.as_mut())?;
        Ok(out.completed())
    }
}

/// Spread (max − min of the 50 ms moving average, °) and rate (Hz) of a capture.
fn spread_and_rate(samples: &[(f64, f64)], seconds: f64) -> (f64, f64) {
    let rate = if seconds > 0.0 {
        samples.len() as f64 / seconds
    } else {
        0.0
    };
    let vals: Vec<f64> = samples.iter().map(|s| s.1).collect();
    if vals.len() < 5 {
        return (0.0, rate);
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for w in vals.windows(5) {
        let m = w.iter().sum::<f64>() / 5.0;
        lo = lo.min(m);
        hi = hi.max(m);
    }
    (hi - lo, rate)
}

/// A minimal session record (SPEC §7) until the full record module lands: one folder per
/// session with `config.json`, `samples.csv`, `events.jsonl` (everything but samples)
/// and `summary.json` (status `running` → `completed` / `stopped`, stop cause). Written
/// as the session runs; files are private to the user.
pub struct RecordWriter {
    pub dir: PathBuf,
    events: std::io::BufWriter<std::fs::File>,
    samples: std::io::BufWriter<std::fs::File>,
    stop: Option<StopCause>,
    stop_t_s: Option<f64>,
    iterations: Vec<crate::signal::IterationMetrics>,
}

fn private_file(path: &Path) -> std::io::Result<std::fs::File> {
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)
}

fn write_json_atomic(path: &Path, v: &serde_json::Value) -> std::io::Result<()> {
    let tmp = path.with_extension("json.tmp");
    {
        let mut f = private_file(&tmp)?;
        f.write_all(serde_json::to_string_pretty(v)?.as_bytes())?;
        f.write_all(b"\n")?;
        f.sync_all()?;
    }
    std::fs::rename(tmp, path)
}

impl RecordWriter {
    pub fn create(
        root: &Path,
        cfg: &WorkflowConfig,
        scfg: &SessionConfig,
        controller: &str,
    ) -> anyhow::Result<Self> {
        use anyhow::Context;
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or(0);
        let dir = root.join(format!("{}-{stamp}", cfg.subject.name));
        {
            use std::os::unix::fs::DirBuilderExt;
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(&dir)
                .with_context(|| format!("creating {}", dir.display()))?;
        }
        write_json_atomic(
            &dir.join("config.json"),
            &json!({
                "subject": cfg.subject.name,
                "controller": cfg.controller,
                "controller_description": controller,
                "trajectory": cfg.trajectory.to_string(),
                "iterations": scfg.iterations,
                "trial_samples": scfg.trial_samples,
                "ts_s": scfg.ts_s,
                "rest_s": scfg.rest_s,
                "max_pw_us": scfg.limiter.max_pw_us,
                "zero_offset_rad": scfg.zero_offset_rad,
                "seed": cfg.seed,
                "speed": cfg.speed,
            }),
        )?;
        let mut samples = std::io::BufWriter::new(private_file(&dir.join("samples.csv"))?);
        writeln!(
            samples,
            "iteration,k,t_s,desired_rad,angle_rad,pulse_width_us,control_signal"
        )?;
        let events = std::io::BufWriter::new(private_file(&dir.join("events.jsonl"))?);
        let me = Self {
            dir,
            events,
            samples,
            stop: None,
            stop_t_s: None,
            iterations: vec![],
        };
        me.write_summary("running", None)?;
        Ok(me)
    }

    fn write_summary(
        &self,
        status: &str,
        summary: Option<&crate::signal::SessionSummary>,
    ) -> std::io::Result<()> {
        write_json_atomic(
            &self.dir.join("summary.json"),
            &json!({
                "status": status,
                "stop_cause": self.stop,
                "stop_message": self.stop.as_ref().map(|c| c.to_string()),
                "stop_t_s": self.stop_t_s,
                "iterations": self.iterations,
                "summary": summary,
            }),
        )
    }

    pub fn on_event(&mut self, ev: &SessionEvent) {
        // A record that cannot be written must not stop the session (or its safety checks).
        let _ = self.try_event(ev);
    }

    fn try_event(&mut self, ev: &SessionEvent) -> std::io::Result<()> {
        match ev {
            SessionEvent::Sample {
                iteration,
                k,
                t_s,
                desired_rad,
                angle_rad,
                pulse_width_us,
                control_signal,
            } => {
                writeln!(
                    self.samples,
                    "{iteration},{k},{t_s:.3},{desired_rad:.6},{angle_rad:.6},{pulse_width_us:.1},{control_signal:.6}"
                )?;
                if k.is_multiple_of(25) {
                    self.samples.flush()?;
                }
                return Ok(());
            }
            SessionEvent::TrialStarted {
                iteration,
                iterations,
                t_s,
                samples,
                ..
            } => {
                // The desired trajectory is in the samples; keep the event line short.
                writeln!(
                    self.events,
                    "{}",
                    json!({"event": "trial_started", "iteration": iteration,
                           "iterations": iterations, "t_s": t_s, "samples": samples})
                )?;
            }
            other => {
                writeln!(self.events, "{}", serde_json::to_string(other)?)?;
            }
        }
        self.events.flush()?;
        match ev {
            SessionEvent::TrialEnded { metrics, .. } => {
                self.iterations.push(*metrics);
                self.write_summary("running", None)?;
            }
            SessionEvent::Stopped { t_s, cause } => {
                self.stop = Some(cause.clone());
                self.stop_t_s = Some(*t_s);
                self.samples.flush()?;
                self.write_summary("stopped", None)?;
            }
            SessionEvent::Finished {
                completed, summary, ..
            } => {
                self.samples.flush()?;
                let status = if *completed { "completed" } else { "stopped" };
                self.write_summary(status, summary.as_ref())?;
            }
            _ => {}
        }
        Ok(())
    }
}

impl EventSink for RecordWriter {
    fn emit(&mut self, ev: SessionEvent) {
        self.on_event(&ev);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> WorkflowConfig {
        let mut c = WorkflowConfig::new(SubjectParams::builtin("unimpaired-1").unwrap());
        c.speed = None;
        c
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
        assert_ne!(verdict, ElectrodeVerdict::NoResponse);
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
        let ev = w.events.recv_timeout(Duration::from_secs(30)).unwrap();
        assert!(matches!(ev, WorkflowEvent::Error(_)), "{ev:?}");
        w.commands.send(WorkflowCommand::AcknowledgeStop).unwrap();
        w.commands
            .send(WorkflowCommand::Start(WorkflowStep::Zeroing))
            .unwrap();
        let ev = w.events.recv_timeout(Duration::from_secs(30)).unwrap();
        assert_eq!(ev, WorkflowEvent::StepStarted(WorkflowStep::Zeroing));
        w.commands.send(WorkflowCommand::Quit).unwrap();
    }
}
