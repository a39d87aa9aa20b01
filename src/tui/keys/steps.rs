//! Enter / `r` / Backspace on the workflow screens: start or redo a step, continue to the
//! next one when it is done, go back when nothing runs.

use crate::tui::app::{App, ProfileItem, Screen, SessionPhase, Step, UiCommand};

/// Backspace: the previous step, only while no step runs.
pub(super) fn back(app: &mut App) {
    if !app.step_busy()
        && let Some(p) = app.step().prev()
    {
        app.screen = Screen::Step(p);
    }
}

/// Enter (`redo` false) or `r` (`redo` true).
pub(super) fn start(app: &mut App, redo: bool, out: &mut Vec<UiCommand>) {
    // Nothing starts while the STOPPED banner waits for acknowledgement.
    if app.stopped.is_some()
        || matches!(app.screen, Screen::Replay | Screen::History)
        || app.step_busy()
    {
        return;
    }
    let step = app.step();
    match step {
        Step::Subject => choose_profile(app, out),
        // A new session goes through the start screen: `r` only opens it, Enter on it
        // starts stimulating (one deliberate key).
        Step::Summary | Step::Session if redo => {
            if app.session.phase != SessionPhase::NotStarted {
                app.screen = Screen::Step(Step::Session);
                app.session.phase = SessionPhase::NotStarted;
            }
        }
        _ if app.step_done(step) && !redo => {
            if let Some(n) = step.next() {
                app.screen = Screen::Step(n);
            }
        }
        _ => out.push(UiCommand::StartStep(step)),
    }
}

/// Enter on the Subject screen: choose the highlighted profile (unless it is invalid).
fn choose_profile(app: &mut App, out: &mut Vec<UiCommand>) {
    match app.subject.current() {
        Some(ProfileItem {
            invalid: Some(e),
            id,
            ..
        }) => app.subject.error = Some(format!("{id}: {e}")),
        Some(p) => {
            let id = p.id.clone();
            let before = app.status.clone();
            // The header names the chosen profile at once (the workflow confirms it).
            app.status.subject_id = Some(id.clone());
            app.status.arm = Some(format!("{} arm", p.arm));
            if !p.device.is_empty() {
                app.status.device = Some(p.device.clone());
            }
            if let Some(max) = p
                .fields
                .iter()
                .find(|(k, _)| k == "stimulation.max_pw_us")
                .and_then(|(_, v)| v.parse::<f64>().ok())
            {
                app.status.max_pw_us = max;
            }
            app.subject.chosen = Some(id.clone());
            app.subject.pending = Some((id.clone(), before));
            app.subject.error = None;
            out.push(UiCommand::SelectProfile(id));
            app.screen = Screen::Step(Step::Zeroing);
        }
        None => {}
    }
}
