//! Keys that apply on every screen: the emergency stop (first, always), acknowledging
//! the STOPPED banner, the help overlay and the quit confirmation.

use super::Action;
use crate::session::StopCause;
use crate::tui::app::{App, Output, Overlay, UiCommand};

/// Space/Esc/Ctrl-C: the stop handle has already been called by the terminal loop; here
/// the banner goes up (keeping a more serious cause already shown) and the core gets the
/// confirming command first.
pub(super) fn emergency(app: &mut App, action: Action, out: &mut Vec<UiCommand>) {
    out.push(UiCommand::EmergencyStop);
    let t = app
        .session
        .running()
        .then_some(app.session.session_time_s());
    let keep = app
        .stopped
        .as_ref()
        .is_some_and(|s| s.cause != StopCause::Operator);
    if !keep {
        app.note_stop(StopCause::Operator, t);
    } else {
        app.overlay = None;
        app.status.output = Output::Idle;
    }
    if action == Action::StopAndAskQuit {
        app.overlay = Some(Overlay::QuitConfirm);
    }
    if app.demo {
        app.demo = false;
        out.push(UiCommand::TakeControl);
    }
}

pub(super) fn action(app: &mut App, action: Action, out: &mut Vec<UiCommand>) {
    match action {
        Action::Acknowledge => {
            app.stopped = None;
            out.push(UiCommand::AcknowledgeStop);
        }
        Action::ToggleHelp => {
            app.overlay = match app.overlay {
                Some(Overlay::Help) => None,
                _ => Some(Overlay::Help),
            };
        }
        Action::AskQuit => app.overlay = Some(Overlay::QuitConfirm),
        Action::ConfirmNo => app.overlay = None,
        Action::ConfirmYes => {
            app.overlay = None;
            if app.stimulation_active() {
                // Never leave with output on: stop first.
                out.push(UiCommand::EmergencyStop);
                let t = app.session.running().then_some(app.session.t_s);
                if app.stopped.is_none() {
                    app.note_stop(StopCause::Operator, t);
                }
            }
            app.quit = true;
            out.push(UiCommand::Quit);
        }
        _ => {}
    }
}
