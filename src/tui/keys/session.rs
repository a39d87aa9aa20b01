//! The Session screen's keys: pause after the running trial / resume, the answer to an
//! out-of-reach target. Starting goes through [`super::steps::start`] (the start screen,
//! one deliberate Enter).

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

/// `s`/`k`/`x` in the out-of-reach question: the answer goes to the core, which holds
/// the session (no output) until it comes.
pub(super) fn answer_target(app: &mut App, action: super::Action, out: &mut Vec<UiCommand>) {
    use crate::session::events::UnreachableAction as U;
    let answer = match action {
        super::Action::TargetScale => U::Scale,
        super::Action::TargetKeep => U::Keep,
        _ => U::Stop,
    };
    app.overlay = None;
    app.session.target_question = None;
    out.push(UiCommand::AnswerTarget(answer));
}
