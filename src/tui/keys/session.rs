//! The Session screen's keys: pause after the running trial / resume, the answer to an
//! out-of-reach target. Starting goes through [`super::steps::start`] (the start screen,
//! one deliberate Enter).

use crate::tui::app::{App, ProbeReturn, SessionPhase, UiCommand};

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

/// `u`: one unassisted probe on its own (output off, `probe.csv`), before the first
/// trial or after the last — never while a trial, calibration, check or step runs.
pub(super) fn probe(app: &mut App, out: &mut Vec<UiCommand>) {
    let s = &app.session;
    if app.stopped.is_some()
        || app.step_busy()
        || s.calibration.running()
        || s.day_check_running
        || s.probe_return.is_some()
        || s.probe.as_ref().is_some_and(|p| p.running())
        || !matches!(
            s.phase,
            SessionPhase::NotStarted | SessionPhase::Finished { .. }
        )
    {
        return;
    }
    app.session.probe_return = Some(ProbeReturn {
        phase: s.phase,
        summary: s.summary.clone(),
        record_path: s.record_path.clone(),
    });
    out.push(UiCommand::RunProbe);
}

/// `s`/`k`/`x` in the out-of-reach question (and `c` where the reach is a saved
/// model's): the answer goes to the core, which holds the session (no output) until it
/// comes.
pub(super) fn answer_target(app: &mut App, action: super::Action, out: &mut Vec<UiCommand>) {
    use crate::session::events::UnreachableAction as U;
    let from_saved = app
        .session
        .target_question
        .as_ref()
        .is_some_and(|q| q.from_saved_model);
    let answer = match action {
        super::Action::TargetScale => U::Scale,
        super::Action::TargetKeep => U::Keep,
        super::Action::TargetRecalibrate if from_saved => U::Recalibrate,
        // Only a saved reach can be measured again: the question stays open.
        super::Action::TargetRecalibrate => return,
        _ => U::Stop,
    };
    app.overlay = None;
    app.session.target_question = None;
    out.push(UiCommand::AnswerTarget(answer));
}
