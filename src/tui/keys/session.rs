//! The Session screen's keys: pause after the running trial / resume. Starting goes
//! through [`super::steps::start`] (the start screen, one deliberate Enter).

use crate::tui::app::{App, UiCommand};

/// `p`: finish the running trial, then hold; again: resume.
pub(super) fn pause(app: &mut App, out: &mut Vec<UiCommand>) {
    if app.stopped.is_some() || !app.session.running() {
        return;
    }
    if app.session.pause_requested {
        app.session.pause_requested = false;
        out.push(UiCommand::Resume);
    } else {
        app.session.pause_requested = true;
        out.push(UiCommand::PauseAfterTrial);
    }
}
