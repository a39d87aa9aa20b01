//! Wiring of the TUI to the UI-free workflow ([`crate::workflow`]): [`to_workflow`] maps
//! [`UiCommand`]s to [`WorkflowCommand`]s, [`run`] starts the workflow and the terminal
//! loop and puts everything the loop must see — workflow events and the command thread's
//! answers — into the loop's one [`Msg`] channel.
//!
//! Emergency stop path: the input thread of [`super::run`] calls the stop callback on
//! Space/Esc/Ctrl-C (and the signal thread on SIGINT/SIGTERM/SIGHUP, the panic hook on a
//! panic); the callback here is [`EmergencyStop::trigger`] on the workflow's shared stop,
//! which calls the stimulator's stop handle at once and sets the flag the control loop
//! checks every tick. The `EmergencyStop` command that follows through the channel is only
//! a confirmation.

mod args;
mod profiles;
mod records;

pub use args::{DemoArgs, TuiArgs, run_demo, run_interactive};
pub use profiles::{device_choices, prepare_app, sim_devices};
pub use records::{answer, export_path, export_record, record_label, replay_from_record};

use super::app::{App, Step, UiCommand};
use super::run::{EStop, run_tui};
use super::theme::Theme;
use super::update::Msg;
pub use super::update::profiles::profile_item;
use crate::session::EmergencyStop;
use crate::workflow::{self, WorkflowCommand, WorkflowConfig, WorkflowStep};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::Duration;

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
        UiCommand::ListRecords
        | UiCommand::ListDevices
        | UiCommand::OpenRecord(_)
        | UiCommand::OpenHistory(_)
        | UiCommand::AnswerTarget(_)
        | UiCommand::ExportCsv(_) => {
            return None;
        }
        UiCommand::StartStep(s) => WorkflowCommand::Start(match s {
            Step::Zeroing => WorkflowStep::Zeroing,
            Step::Electrodes => WorkflowStep::Electrodes,
            Step::Model => WorkflowStep::Model,
            Step::Session | Step::Summary => WorkflowStep::Session,
            Step::Subject => return None,
        }),
        UiCommand::RunProbe => WorkflowCommand::Probe,
        UiCommand::PauseAfterTrial => WorkflowCommand::PauseAfterTrial,
        UiCommand::Resume => WorkflowCommand::Resume,
        UiCommand::TakeControl => WorkflowCommand::TakeControl,
        UiCommand::Quit => WorkflowCommand::Quit,
    })
}

/// Run the TUI over the workflow until the operator quits (or a signal).
/// `typed_controller`: a `--controller` the operator typed, which applies to the built-in
/// simulated subject and is refused, on the start screen, for a saved profile with
/// another controller.
pub fn run(
    cfg: WorkflowConfig,
    demo: bool,
    typed_controller: Option<String>,
) -> anyhow::Result<()> {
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
    app.session.typed_controller = typed_controller;
    prepare_app(&mut app, &cfg);

    // The terminal loop's one channel: keys, ticks, signals (from run_tui's threads),
    // workflow events and the command thread's answers (from here).
    let (msg_tx, msg_rx) = mpsc::channel::<Msg>();
    let (ui_tx, ui_rx) = mpsc::channel::<UiCommand>();
    let wcmd = wf.commands.clone();
    let pause = wf.pause.clone();
    let target_answer = wf.target_answer.clone();
    let records = cfg.records.clone();
    let answers = msg_tx.clone();
    std::thread::Builder::new()
        .name("tui-commands".into())
        .spawn(move || {
            for c in ui_rx {
                // A running session does not read commands: pause is a shared flag.
                match c {
                    UiCommand::PauseAfterTrial => pause.store(true, Ordering::SeqCst),
                    UiCommand::Resume => pause.store(false, Ordering::SeqCst),
                    UiCommand::AnswerTarget(a) => {
                        *target_answer.lock().unwrap_or_else(|p| p.into_inner()) = Some(a)
                    }
                    _ => {}
                }
                if let Some(m) = answer(&c, records.as_deref()) {
                    let _ = answers.send(m);
                }
                if let Some(w) = to_workflow(&c) {
                    let _ = wcmd.send(w);
                }
            }
        })?;
    let events = wf.events;
    let forward = msg_tx.clone();
    std::thread::Builder::new()
        .name("tui-workflow-events".into())
        .spawn(move || {
            for ev in events {
                if forward.send(Msg::Workflow(ev)).is_err() {
                    return;
                }
            }
        })?;
    let es = estop.clone();
    // Keys stop as the operator, signals as themselves, a panic as a panic: the first
    // cause is the one recorded.
    let stop: EStop = Arc::new(move |cause| es.trigger(cause));
    // Whatever happens in the front end (quit, signal, error, panic), the control
    // thread gets to stop the output and close the record before the process ends.
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run_tui(msg_rx, msg_tx, ui_tx, stop, app)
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
