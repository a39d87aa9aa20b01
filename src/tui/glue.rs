//! Wiring of the TUI to the UI-free workflow ([`crate::session::workflow`]):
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
    App, ElectrodeResult, ModelCandidate, Output, ProfileItem, RampPhase, Step, UiCommand, Verdict,
    ZeroingResult,
};
use super::run::{EStop, run_tui_with, wall_clock_now};
use super::theme::Theme;
use crate::session::workflow::{
    self, ElectrodeEvent, ElectrodeVerdict, ModelEvent, WorkflowCommand, WorkflowConfig,
    WorkflowEvent, WorkflowStep, ZeroingEvent,
};
use crate::session::{EmergencyStop, SessionEvent, StopCause};
use std::sync::Arc;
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
        UiCommand::SelectProfile(_) => return None,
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

/// Fill the app from the workflow's configuration (status bar, subject, session names).
pub fn prepare_app(app: &mut App, cfg: &WorkflowConfig) {
    let name = cfg.subject.name.clone();
    app.status.subject_id = Some(name.clone());
    app.status.arm = Some("simulated".into());
    app.status.device = Some(format!("sim:{name}"));
    app.status.connection = super::app::Connection::Connected;
    app.status.max_pw_us = cfg.max_pw_us();
    app.subject.profiles = vec![ProfileItem {
        id: name.clone(),
        arm: "sim".into(),
        detail: format!(
            "simulated subject · max {:.0} µs · {}",
            cfg.max_pw_us(),
            cfg.controller
        ),
    }];
    app.subject.devices = vec![
        format!("stimulator sim:{name} (1 ch, max 1000 µs, 40 Hz)"),
        format!("goniometer sim:{name} 100 Hz"),
    ];
    app.zeroing.spread_limit_deg = workflow::ZERO_SPREAD_LIMIT_DEG;
    app.zeroing.capture_s = workflow::ZERO_CAPTURE_S;
    app.electrodes.ramp_us_per_s = workflow::RAMP_US_PER_S;
    app.session.controller = cfg.controller.to_uppercase();
    app.session.trajectory = cfg.trajectory.to_string();
    app.session.sample_period_s = crate::signal::TS_S;
    if app.demo {
        app.subject.chosen = Some(name);
        app.goto(Step::Zeroing);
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
            } => {
                app.electrodes.phase = RampPhase::Done;
                app.electrodes.result = Some(ElectrodeResult {
                    threshold_us: *threshold_us,
                    gain_deg_per_100us: *gain_deg_per_100us,
                    verdict: match verdict {
                        ElectrodeVerdict::Good => Verdict::Good,
                        ElectrodeVerdict::Weak => Verdict::Weak,
                        ElectrodeVerdict::NoResponse => Verdict::NoResponse,
                    },
                    advice: advice.clone(),
                    history: None,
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
            }
        }
        WorkflowEvent::StepFinished { .. } => {}
        WorkflowEvent::AutoFinished => app.demo = false,
        WorkflowEvent::Error(msg) => error_text(app, msg),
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
    let wcmd = wf.commands.clone();
    std::thread::Builder::new()
        .name("tui-commands".into())
        .spawn(move || {
            for c in ui_rx {
                if let Some(w) = to_workflow(&c) {
                    let _ = wcmd.send(w);
                }
            }
        })?;
    // Session events arrive wrapped in workflow events (drained by the hook below).
    let (_session_tx, session_rx) = mpsc::channel::<SessionEvent>();
    let es = estop.clone();
    let stop: EStop = Arc::new(move || es.trigger(StopCause::Operator));
    let events = wf.events;
    let result = run_tui_with(session_rx, ui_tx, stop, app, move |app| {
        let mut changed = false;
        for ev in events.try_iter().take(50_000) {
            apply_workflow(app, &ev);
            changed = true;
        }
        changed
    });
    // Leaving: output off, then let the control thread close the record.
    estop.call_handles();
    let _ = wf.commands.send(WorkflowCommand::Quit);
    let _ = wf.done.recv_timeout(Duration::from_secs(3));
    result
}

/// `fes-ilc` (no subcommand): the TUI on the simulated subject.
#[derive(Debug, Clone, clap::Args)]
pub struct TuiArgs {
    /// Simulated subject: unimpaired-1, unimpaired-2, stroke-1, stroke-2 or a TOML file.
    #[arg(long, default_value = "unimpaired-1")]
    pub subject: String,
    /// Controller: npoilc (default), npoilc-paper, ppoilc, pdilc, noilc.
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
    /// Controller.
    #[arg(long, default_value = crate::control::factory::DEFAULT_CONTROLLER)]
    pub controller: String,
    /// Pretraining signals (one subject: the demo subject), cached after the first run.
    #[arg(long, default_value_t = 150)]
    pub pretrain_signals: usize,
    /// Pretrained model file instead of the cache.
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn base_config(subject: &str) -> anyhow::Result<WorkflowConfig> {
    Ok(WorkflowConfig::new(crate::plant::SubjectParams::resolve(
        subject,
    )?))
}

/// `fes-ilc`.
pub fn run_interactive(a: TuiArgs, records: Option<&std::path::Path>) -> anyhow::Result<()> {
    let mut cfg = base_config(&a.subject)?;
    cfg.controller = a.controller;
    cfg.trajectory = a.trajectory;
    cfg.model_path = a.model;
    cfg.pretrain.signals = a.pretrain_signals;
    cfg.pretrain.subjects = vec![a.subject.clone()];
    cfg.records = Some(
        records
            .map(std::path::PathBuf::from)
            .unwrap_or_else(workflow::default_records_dir),
    );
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
    cfg.records = Some(
        records
            .map(std::path::PathBuf::from)
            .unwrap_or_else(workflow::default_records_dir),
    );
    cfg.seed = a.seed;
    cfg.speed = Some(a.speed);
    run(cfg, true)
}
