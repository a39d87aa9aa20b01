//! Wiring of the TUI to the UI-free workflow ([`crate::workflow`]):
//! [`apply_workflow`] folds [`WorkflowEvent`]s into the view models, [`to_workflow`]
//! maps [`UiCommand`]s to [`WorkflowCommand`]s, [`run`] starts both.
//!
//! Emergency stop path: the input thread of [`super::run`] calls the stop callback on
//! Space/Esc/Ctrl-C (and the signal thread on SIGINT/SIGTERM/SIGHUP, the panic hook on a
//! panic); the callback here is [`EmergencyStop::trigger`] on the workflow's shared stop,
//! which calls the stimulator's stop handle at once and sets the flag the control loop
//! checks every tick. The `EmergencyStop` command that follows through the channel is only
//! a confirmation.

use super::app::{
    App, Connection, ElectrodeResult, ModelCandidate, Output, ProfileItem, RampPhase, ReplayView,
    Step, TrialTrace, UiCommand, Verdict, ZeroingResult,
};
use super::run::{EStop, run_tui_with, wall_clock_now};
use super::theme::Theme;
use crate::profile::{Profile, ProfileStore};
use crate::session::electrode_check::CheckConfig;
use crate::session::record::{RecordSummary, SessionRecord, list_records};
use crate::session::zeroing::ZeroingConfig;
use crate::session::{EmergencyStop, SessionEvent};
use crate::workflow::{
    self, ElectrodeEvent, ModelEvent, ProfileEntry, WorkflowCommand, WorkflowConfig, WorkflowEvent,
    WorkflowStep, ZeroingEvent,
};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::Duration;

fn ui_step(s: WorkflowStep) -> Step {
    match s {
        WorkflowStep::Zeroing => Step::Zeroing,
        WorkflowStep::Electrodes => Step::Electrodes,
        WorkflowStep::Model => Step::Model,
        WorkflowStep::Session => Step::Session,
    }
}

/// A UI command → the workflow command it asks for (`None`: the UI handles it alone).
pub fn to_workflow(c: &UiCommand) -> Option<WorkflowCommand> {
    Some(match c {
        UiCommand::EmergencyStop | UiCommand::StopBySignal(_) => WorkflowCommand::EmergencyStop,
        UiCommand::AcknowledgeStop => WorkflowCommand::AcknowledgeStop,
        UiCommand::SelectProfile(id) => WorkflowCommand::SelectProfile(id.clone()),
        UiCommand::CreateProfile { id, device } => WorkflowCommand::CreateProfile {
            id: id.clone(),
            device: device.clone(),
        },
        UiCommand::EditProfile { id, key, value } => WorkflowCommand::EditProfile {
            id: id.clone(),
            key: key.clone(),
            value: value.clone(),
        },
        UiCommand::ListRecords | UiCommand::ListDevices | UiCommand::OpenRecord(_) => {
            return None;
        }
        UiCommand::StartStep(s) => WorkflowCommand::Start(match s {
            Step::Zeroing => WorkflowStep::Zeroing,
            Step::Electrodes => WorkflowStep::Electrodes,
            Step::Model => WorkflowStep::Model,
            Step::Session | Step::Summary => WorkflowStep::Session,
            Step::Subject => return None,
        }),
        UiCommand::PauseAfterTrial => WorkflowCommand::PauseAfterTrial,
        UiCommand::Resume => WorkflowCommand::Resume,
        UiCommand::TakeControl => WorkflowCommand::TakeControl,
        UiCommand::Quit => WorkflowCommand::Quit,
    })
}

/// The simulated subjects offered in the device list (before the serial ports).
pub fn sim_devices() -> Vec<String> {
    crate::plant::BUILTIN_SUBJECTS
        .iter()
        .map(|s| format!("sim:{s}"))
        .collect()
}

/// The device list: the simulated subjects, then each serial port the OS lists now
/// as every stimulator that can sit behind it (FSP/1, RehaStim2, RehaMove3).
pub fn device_choices() -> Vec<String> {
    let mut choices = sim_devices();
    choices.extend(
        crate::device::ports::list()
            .unwrap_or_default()
            .into_iter()
            .flat_map(|p| crate::device::ports::device_specs(&p.name)),
    );
    choices
}

/// The Subject list entry of a profile.
pub fn profile_item(p: &Profile, unsaved: bool) -> ProfileItem {
    let checks = p
        .electrode_checks
        .iter()
        .rev()
        .map(|c| {
            let mut s = format!("{} {}", c.timestamp, c.verdict);
            if let Some(t) = c.threshold_us {
                s.push_str(&format!(" · {t:.0} µs"));
            }
            if let Some(g) = c.gain_deg_per_100us {
                s.push_str(&format!(" · {g:.1}°/100 µs"));
            }
            if let Some(n) = &c.note {
                s.push_str(&format!(" · {n}"));
            }
            s
        })
        .collect();
    ProfileItem {
        id: p.id.clone(),
        arm: p.arm.to_string(),
        detail: format!(
            "{} · max {} µs · ROM {:.0}…{:.0}° · {} · {} × {:.0} s",
            p.device.stimulator,
            p.stimulation.max_pw_us,
            p.range_of_motion.min_deg,
            p.range_of_motion.max_deg,
            p.controller.name,
            p.session.iterations,
            p.session.trial_s
        ),
        device: p.device.stimulator.clone(),
        fields: vec![
            (
                "stimulation.max_pw_us".into(),
                p.stimulation.max_pw_us.to_string(),
            ),
            ("arm".into(), p.arm.to_string()),
            (
                "range_of_motion.max_deg".into(),
                format!("{}", p.range_of_motion.max_deg),
            ),
            ("session.trajectory".into(), p.session.trajectory.clone()),
            (
                "session.iterations".into(),
                p.session.iterations.to_string(),
            ),
            ("session.rest_s".into(), format!("{}", p.session.rest_s)),
            ("controller.name".into(), p.controller.name.clone()),
            // Typed by hand: a port the listing does not show (a /dev/serial/by-id
            // link, an emulator's pseudo-terminal).
            ("device.stimulator".into(), p.device.stimulator.clone()),
        ],
        zero: p
            .zero
            .as_ref()
            .map(|z| format!("{:.2}° on {}", z.offset_deg, z.timestamp)),
        last_session: p.last_session.as_ref().map(|l| match &l.timestamp {
            Some(t) => format!("{t} · {}", l.path),
            None => l.path.clone(),
        }),
        checks,
        unsaved,
        invalid: None,
    }
}

fn entry_item(e: &ProfileEntry) -> ProfileItem {
    match &e.profile {
        Ok(p) => profile_item(p, false),
        Err(msg) => ProfileItem {
            id: e.id.clone(),
            arm: "?".into(),
            invalid: Some(msg.clone()),
            ..ProfileItem::default()
        },
    }
}

/// Fill the app from the workflow's configuration (status bar, subject, session names).
pub fn prepare_app(app: &mut App, cfg: &WorkflowConfig) {
    let p = cfg.default_profile();
    app.status.subject_id = Some(p.id.clone());
    app.status.arm = Some("simulated".into());
    app.status.device = Some(format!("sim:{}", cfg.subject.name));
    app.status.connection = Connection::Connecting;
    app.status.max_pw_us = cfg.max_pw_us();
    let mut item = profile_item(&p, true);
    item.detail = format!(
        "simulated subject {} · max {:.0} µs · {}",
        cfg.subject.name,
        cfg.max_pw_us(),
        cfg.controller
    );
    app.subject.profiles = vec![item];
    app.subject.store_dir = cfg.profiles.as_ref().map(|s| s.dir().display().to_string());
    app.subject.device_choices = device_choices();
    let z = ZeroingConfig::default();
    app.zeroing.spread_limit_deg = z.max_spread_deg;
    app.zeroing.capture_s = z.duration_s;
    app.electrodes.ramp_us_per_s = CheckConfig::default().ramp_us_per_s;
    app.session.controller = cfg.controller.to_uppercase();
    app.session.trajectory = cfg.trajectory.to_string();
    app.session.sample_period_s = crate::signal::TS_S;
    if app.demo {
        app.subject.chosen = Some(p.id);
        app.goto(Step::Zeroing);
    }
}

/// A record read back from disk as a replay: one trace per iteration (a trial cut short
/// by a stop included, without metrics).
pub fn replay_from_record(rec: &SessionRecord) -> ReplayView {
    let ts = crate::signal::TS_S;
    let mut trials: Vec<TrialTrace> = Vec::new();
    let mut desired: Vec<(f64, f64)> = Vec::new();
    for s in &rec.samples {
        if trials.last().map(|t| t.iteration) != Some(s.iteration) {
            if let Some(t) = trials.last_mut() {
                t.desired_deg = Arc::new(std::mem::take(&mut desired));
            }
            trials.push(TrialTrace {
                iteration: s.iteration,
                ..TrialTrace::default()
            });
        }
        let t = s.k as f64 * ts;
        let cur = trials.last_mut().expect("pushed above");
        desired.push((t, s.desired_deg));
        cur.measured_deg.push((t, s.angle_deg));
        cur.pw_us.push((t, s.pulse_width_us));
    }
    if let Some(t) = trials.last_mut() {
        t.desired_deg = Arc::new(desired);
    }
    for t in &mut trials {
        t.metrics = rec
            .iterations
            .iter()
            .find(|r| r.iteration == t.iteration)
            .map(|r| r.metrics());
    }
    let name = rec
        .dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| rec.dir.display().to_string());
    ReplayView {
        source: format!("{name} ({})", rec.status),
        trials,
        index: 0,
    }
}

/// One line per record folder for the record list: start, subject, status, iterations.
pub fn record_label(dir: &Path) -> String {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    match std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<RecordSummary>(&t).ok())
    {
        Some(s) => format!(
            "{} · {} · {} · {}/{} it.",
            s.started, s.subject_id, s.status, s.iterations_completed, s.iterations_planned
        ),
        None => format!("{name} (unreadable summary)"),
    }
}

fn error_text(app: &mut App, msg: &str) {
    match app.step() {
        Step::Zeroing => {
            app.zeroing.progress = None;
            app.zeroing.result = Some(ZeroingResult::Rejected { reason: msg.into() });
        }
        Step::Model => {
            app.model.progress = None;
            app.model.stage = format!("error: {msg}");
        }
        _ => app.subject.error = Some(msg.into()),
    }
}

/// Fold one workflow event into the view models.
pub fn apply_workflow(app: &mut App, ev: &WorkflowEvent) {
    match ev {
        WorkflowEvent::StepStarted(s) => {
            if app.demo {
                app.goto(ui_step(*s));
            }
            match s {
                WorkflowStep::Zeroing => {
                    app.zeroing.result = None;
                    app.zeroing.progress = Some(0.0);
                }
                WorkflowStep::Electrodes => {
                    app.electrodes.phase = RampPhase::RampUp;
                    app.electrodes.angle_deg.clear();
                    app.electrodes.pw_us.clear();
                    app.electrodes.result = None;
                }
                WorkflowStep::Model => {
                    app.model.warning = None;
                    app.model.ready = false;
                    app.model.progress = Some(0.0);
                    app.model.e_mse_per_recursion.clear();
                    app.model.candidates.clear();
                }
                WorkflowStep::Session => {}
            }
        }
        WorkflowEvent::Zeroing(z) => match z {
            ZeroingEvent::Progress {
                live_angle_deg,
                spread_deg,
                rate_hz,
                fraction,
            } => {
                let v = &mut app.zeroing;
                v.live_angle_deg = Some(*live_angle_deg);
                v.spread_deg = Some(*spread_deg);
                v.rate_hz = Some(*rate_hz);
                v.progress = Some(*fraction);
            }
            ZeroingEvent::Accepted {
                offset_deg,
                spread_deg,
                rate_hz,
                ..
            } => {
                let v = &mut app.zeroing;
                let prev = match &v.result {
                    Some(ZeroingResult::Accepted { offset_deg, .. }) => *offset_deg,
                    _ => 0.0,
                };
                v.live_angle_deg = v.live_angle_deg.map(|a| a + prev - offset_deg);
                v.spread_deg = Some(*spread_deg);
                v.rate_hz = Some(*rate_hz);
                v.progress = None;
                v.result = Some(ZeroingResult::Accepted {
                    offset_deg: *offset_deg,
                    at: wall_clock_now(),
                });
            }
            ZeroingEvent::Rejected { reason } => {
                app.zeroing.progress = None;
                app.zeroing.result = Some(ZeroingResult::Rejected {
                    reason: reason.clone(),
                });
            }
        },
        WorkflowEvent::Electrodes(e) => match e {
            ElectrodeEvent::Started {
                ramp_us_per_s,
                cap_us,
            } => {
                app.electrodes.ramp_us_per_s = *ramp_us_per_s;
                app.electrodes.cap_us = *cap_us;
                app.electrodes.phase = RampPhase::RampUp;
            }
            ElectrodeEvent::Sample {
                t_s,
                angle_deg,
                pw_us,
                ramping_up,
            } => {
                let v = &mut app.electrodes;
                v.angle_deg.push((*t_s, *angle_deg));
                v.pw_us.push((*t_s, *pw_us));
                v.phase = if *ramping_up {
                    RampPhase::RampUp
                } else {
                    RampPhase::RampDown
                };
                if app.stopped.is_none() {
                    app.status.output = if *pw_us > 0.0 {
                        Output::Stimulating { pw_us: *pw_us }
                    } else {
                        Output::Armed
                    };
                }
            }
            ElectrodeEvent::Done {
                threshold_us,
                gain_deg_per_100us,
                verdict,
                advice,
                history,
            } => {
                app.electrodes.phase = RampPhase::Done;
                app.electrodes.result = Some(ElectrodeResult {
                    threshold_us: *threshold_us,
                    gain_deg_per_100us: *gain_deg_per_100us,
                    verdict: match verdict {
                        crate::profile::Verdict::Good => Verdict::Good,
                        crate::profile::Verdict::Weak => Verdict::Weak,
                        crate::profile::Verdict::NoResponse => Verdict::NoResponse,
                    },
                    advice: vec![advice.clone()],
                    history: history.clone(),
                });
                app.status.output = Output::Idle;
            }
            ElectrodeEvent::Stopped { cause } => {
                app.electrodes.phase = RampPhase::Ready;
                if app.stopped.is_none() {
                    app.note_stop(cause.clone(), None);
                }
                app.status.output = Output::Idle;
            }
        },
        WorkflowEvent::Model(m) => match m {
            ModelEvent::Started { source } => {
                app.model.source = source.clone();
                app.model.stage = "starting".into();
                app.model.progress = Some(0.0);
            }
            ModelEvent::Progress {
                stage,
                fraction,
                e_mse_rad2,
            } => {
                app.model.stage = stage.clone();
                if let Some(f) = fraction {
                    app.model.progress = Some(*f);
                }
                if let Some(e) = e_mse_rad2 {
                    app.model.e_mse_per_recursion.push(*e);
                }
            }
            ModelEvent::Warning { message } => {
                app.model.warning = Some(message.clone());
            }
            // The same stages arrive as `Progress` lines; the structured form is for `--json`.
            ModelEvent::Pretrain(_) => {}
            ModelEvent::Ready {
                source,
                nn_e_mse_rad2,
                poly_e_mse_rad2,
            } => {
                app.model.source = source.clone();
                app.model.stage = "ready".into();
                app.model.progress = None;
                app.model.ready = true;
                let poly_chosen = app.session.controller.to_lowercase().starts_with("ppoilc");
                app.model.candidates = [
                    ("NN (NPOILC)", nn_e_mse_rad2, !poly_chosen),
                    ("polynomial (PPOILC)", poly_e_mse_rad2, poly_chosen),
                ]
                .into_iter()
                .filter_map(|(n, e, c)| {
                    e.map(|e| ModelCandidate {
                        name: n.into(),
                        e_mse: e,
                        chosen: c,
                    })
                })
                .collect();
            }
        },
        WorkflowEvent::SessionStarted {
            controller,
            trajectory,
            record_dir,
        } => {
            app.session.controller = controller.clone();
            app.session.trajectory = trajectory.clone();
            app.session.record_path = record_dir.as_ref().map(|p| p.display().to_string());
            if app.demo {
                app.goto(Step::Session);
            }
        }
        WorkflowEvent::Session(ev) => {
            app.apply(ev);
            if let SessionEvent::Finished { .. } = ev
                && app.demo
                && app.stopped.is_none()
            {
                app.goto(Step::Summary);
                // The session is the demo's last step: from the summary on, keys act
                // as keys (no race with the AutoFinished that follows the record).
                app.demo = false;
            }
        }
        WorkflowEvent::RecordSaved(dir) => {
            app.session.record_path = Some(dir.display().to_string());
        }
        // The report lies in the record folder the summary already names.
        WorkflowEvent::ReportSaved(_) => {}
        WorkflowEvent::Profiles { dir, profiles } => {
            let mut items: Vec<ProfileItem> = profiles.iter().map(entry_item).collect();
            if !items.iter().any(|i| i.invalid.is_none()) {
                // Nothing usable on disk yet: keep the built-in simulated subject.
                items.extend(app.subject.profiles.iter().filter(|p| p.unsaved).cloned());
            }
            if let Some(d) = dir {
                app.subject.store_dir = Some(d.display().to_string());
            }
            app.set_profiles(items);
        }
        WorkflowEvent::Profile { profile, saved } => {
            app.status.subject_id = Some(profile.id.clone());
            app.status.arm = Some(format!("{} arm", profile.arm));
            app.status.max_pw_us = profile.stimulation.max_pw_us as f64;
            let unsaved = saved.is_none()
                && app
                    .subject
                    .profiles
                    .iter()
                    .find(|p| p.id == profile.id)
                    .is_none_or(|p| p.unsaved);
            let item = profile_item(profile, unsaved);
            let mut items = app.subject.profiles.clone();
            match items.iter_mut().find(|p| p.id == profile.id) {
                Some(p) => *p = item,
                None => items.push(item),
            }
            app.set_profiles(items);
        }
        WorkflowEvent::Device { name, connected } => {
            // The workflow starts over on a (re)opened device: zero, check and model
            // again (the control thread has dropped its zero offset and model).
            app.zeroing.result = None;
            app.zeroing.progress = None;
            app.electrodes.result = None;
            app.electrodes.phase = RampPhase::Ready;
            app.model = Default::default();
            app.status.device = Some(name.clone());
            match connected {
                Ok(info) => {
                    app.status.connection = Connection::Connected;
                    app.subject.devices = vec![
                        format!("stimulator {info}"),
                        format!("goniometer of {name}, 100 Hz"),
                    ];
                }
                Err(e) => {
                    app.status.connection = Connection::Lost(e.clone());
                    app.subject.devices = vec![format!("{name}: not connected ({e})")];
                }
            }
        }
        WorkflowEvent::StepFinished { .. } => {}
        WorkflowEvent::AutoFinished => app.demo = false,
        WorkflowEvent::Error(msg) => error_text(app, msg),
    }
}

/// What the glue's own command thread answers (record list and replay loading).
enum GlueEvent {
    Records(Vec<String>, Vec<String>),
    Replay(ReplayView),
    Devices(Vec<String>),
    Error(String),
}

/// The record list and replay of [`UiCommand::ListRecords`] / [`UiCommand::OpenRecord`],
/// the device list of [`UiCommand::ListDevices`].
fn answer_records(c: &UiCommand, root: Option<&Path>) -> Option<GlueEvent> {
    match c {
        UiCommand::ListDevices => Some(GlueEvent::Devices(device_choices())),
        UiCommand::ListRecords => {
            let Some(root) = root else {
                return Some(GlueEvent::Records(vec![], vec![]));
            };
            Some(match list_records(root) {
                Ok(dirs) => {
                    let dirs: Vec<PathBuf> = dirs.into_iter().take(100).collect();
                    GlueEvent::Records(
                        dirs.iter().map(|d| record_label(d)).collect(),
                        dirs.iter().map(|d| d.display().to_string()).collect(),
                    )
                }
                Err(e) => GlueEvent::Error(format!("{}: {e}", root.display())),
            })
        }
        UiCommand::OpenRecord(path) => Some(match SessionRecord::load(Path::new(path)) {
            Ok(rec) => {
                let r = replay_from_record(&rec);
                if r.trials.is_empty() {
                    GlueEvent::Error(format!("{path}: no samples to replay"))
                } else {
                    GlueEvent::Replay(r)
                }
            }
            Err(e) => GlueEvent::Error(e.to_string()),
        }),
        _ => None,
    }
}

/// Run the TUI over the workflow until the operator quits (or a signal).
pub fn run(cfg: WorkflowConfig, demo: bool) -> anyhow::Result<()> {
    // The process-wide stop: the panic hook of `main` triggers it too.
    let estop: EmergencyStop = crate::session::safety::global().clone();
    let wf = workflow::spawn(
        WorkflowConfig {
            auto: demo,
            ..cfg.clone()
        },
        estop.clone(),
    )?;
    let mut app = App::new(Theme::from_env(), demo);
    prepare_app(&mut app, &cfg);

    let (ui_tx, ui_rx) = mpsc::channel::<UiCommand>();
    let (glue_tx, glue_rx) = mpsc::channel::<GlueEvent>();
    let wcmd = wf.commands.clone();
    let pause = wf.pause.clone();
    let records = cfg.records.clone();
    std::thread::Builder::new()
        .name("tui-commands".into())
        .spawn(move || {
            for c in ui_rx {
                // A running session does not read commands: pause is a shared flag.
                match c {
                    UiCommand::PauseAfterTrial => pause.store(true, Ordering::SeqCst),
                    UiCommand::Resume => pause.store(false, Ordering::SeqCst),
                    _ => {}
                }
                if let Some(ev) = answer_records(&c, records.as_deref()) {
                    let _ = glue_tx.send(ev);
                }
                if let Some(w) = to_workflow(&c) {
                    let _ = wcmd.send(w);
                }
            }
        })?;
    // Session events arrive wrapped in workflow events (drained by the hook below).
    let (_session_tx, session_rx) = mpsc::channel::<SessionEvent>();
    let es = estop.clone();
    // Keys stop as the operator, signals as themselves, a panic as a panic: the first
    // cause is the one recorded.
    let stop: EStop = Arc::new(move |cause| es.trigger(cause));
    let events = wf.events;
    let hook = move |app: &mut App| {
        let mut changed = false;
        for ev in events.try_iter().take(50_000) {
            apply_workflow(app, &ev);
            changed = true;
        }
        for ev in glue_rx.try_iter() {
            match ev {
                GlueEvent::Records(labels, values) => app.show_records(labels, values),
                GlueEvent::Replay(r) => app.open_replay(r),
                GlueEvent::Devices(d) => {
                    app.notice = None;
                    app.show_devices(d);
                }
                GlueEvent::Error(e) => {
                    app.notice = None;
                    app.subject.error = Some(e);
                }
            }
            changed = true;
        }
        changed
    };
    // Whatever happens in the front end (quit, signal, error, panic), the control
    // thread gets to stop the output and close the record before the process ends.
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run_tui_with(session_rx, ui_tx, stop, app, hook)
    }));
    // Leaving: output off, then let the control thread close the record.
    estop.call_handles();
    let _ = wf.commands.send(WorkflowCommand::Quit);
    let _ = wf.done.recv_timeout(Duration::from_secs(3));
    match result {
        Ok(r) => r,
        Err(p) => std::panic::resume_unwind(p),
    }
}

/// `fes-ilc` (no subcommand): the TUI on the simulated subject.
#[derive(Debug, Clone, clap::Args)]
pub struct TuiArgs {
    /// Simulated subject: unimpaired-1, unimpaired-2, stroke-1, stroke-2 or a TOML file.
    #[arg(long, default_value = "unimpaired-1")]
    pub subject: String,
    /// Controller: noilc, npoilc, npoilc-paper, ppoilc or pdilc (a profile's own
    /// controller, set in the profile, is what its sessions run).
    #[arg(long, default_value = crate::control::factory::DEFAULT_CONTROLLER)]
    pub controller: String,
    /// Desired trajectory: bell[:A_DEG[:C_S[:SIGMA_S]]], sine[:A_DEG], csv:PATH.
    #[arg(long, default_value = "bell:50")]
    pub trajectory: crate::signal::Trajectory,
    /// Pretrained model file (default: the cached model, pretrained on first use).
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// Signals when the cached model has to be pretrained (on the chosen simulated
    /// subject, as `fes-ilc run`).
    #[arg(long, default_value_t = 300)]
    pub pretrain_signals: usize,
    /// Seed of the simulated subject.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// `fes-ilc demo`: the whole workflow by itself, faster than real time.
#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    /// Times real time (6.5: ten 24 s trials with 15 s rests in about a minute).
    #[arg(long, default_value_t = 6.5)]
    pub speed: f64,
    /// Simulated subject.
    #[arg(long, default_value = "unimpaired-1")]
    pub subject: String,
    /// Controller: noilc, npoilc, npoilc-paper, ppoilc or pdilc.
    #[arg(long, default_value = crate::control::factory::DEFAULT_CONTROLLER)]
    pub controller: String,
    /// Pretraining signals (one subject: the demo subject), cached after the first run.
    #[arg(long, default_value_t = 150)]
    pub pretrain_signals: usize,
    /// Pretrained model file instead of the cache.
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// Seed of the simulated subject (noise): the same seed, the same demo.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn base_config(subject: &str) -> anyhow::Result<WorkflowConfig> {
    Ok(WorkflowConfig::new(crate::plant::SubjectParams::resolve(
        subject,
    )?))
}

fn records_root(flag: Option<&Path>) -> PathBuf {
    flag.map(PathBuf::from)
        .unwrap_or_else(workflow::default_records_dir)
}

/// `fes-ilc`: profiles from `--profiles DIR` (else `$FES_ILC_PROFILES`, else the user
/// data directory); the simulated subject of `--subject` until a profile is chosen.
pub fn run_interactive(
    a: TuiArgs,
    profiles: Option<&Path>,
    records: Option<&Path>,
) -> anyhow::Result<()> {
    let mut cfg = base_config(&a.subject)?;
    cfg.controller = a.controller;
    cfg.trajectory = a.trajectory;
    cfg.model_path = a.model;
    cfg.pretrain.signals = a.pretrain_signals;
    cfg.pretrain.subjects = vec![a.subject.clone()];
    cfg.records = Some(records_root(records));
    cfg.profiles = Some(ProfileStore::resolve(profiles)?);
    cfg.seed = a.seed;
    cfg.speed = Some(1.0);
    run(cfg, false)
}

/// `fes-ilc demo`.
pub fn run_demo(a: DemoArgs, records: Option<&std::path::Path>) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.speed > 0.0 && a.speed <= 1000.0,
        "--speed must be in (0, 1000]"
    );
    let mut cfg = base_config(&a.subject)?;
    cfg.controller = a.controller;
    cfg.model_path = a.model;
    cfg.pretrain.signals = a.pretrain_signals;
    cfg.pretrain.subjects = vec![a.subject.clone()];
    cfg.records = Some(records_root(records));
    cfg.seed = a.seed;
    cfg.speed = Some(a.speed);
    run(cfg, true)
}
