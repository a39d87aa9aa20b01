//! Keys: the table ([`table`]), its lookup, and what each screen does with an action —
//! one module per screen ([`profiles`] for the Subject screen and its popups, [`steps`]
//! for Zero/Electrodes/Model, [`session`], [`summary`] with the replay) plus [`stop`] for
//! the emergency stop, acknowledgement, help and quit, which apply on every screen.
//!
//! The emergency stop is resolved first in every state. The terminal loop has already
//! called the stop handle itself before the key reaches [`handle_key`]
//! (docs/SAFETY.md); what happens here is the state change and the confirming command.

mod history;
mod profiles;
mod session;
mod steps;
mod stop;
mod summary;
pub mod table;

pub use table::{Action, BINDINGS, Binding, Key, Scope};

use super::app::{App, Overlay, UiCommand};
use ratatui::crossterm::event::{KeyEvent, KeyEventKind};

impl App {
    /// Scopes in force, for the key table.
    pub fn scopes(&self) -> Vec<Scope> {
        if self.overlay == Some(Overlay::QuitConfirm) {
            return vec![Scope::Confirm];
        }
        if self.overlay == Some(Overlay::Help) {
            return vec![Scope::Help];
        }
        if self.overlay == Some(Overlay::TargetQuestion) && self.session.target_question.is_some() {
            return vec![Scope::Target];
        }
        if self.overlay == Some(Overlay::Prompt) && self.prompt.is_some() {
            return vec![Scope::Prompt];
        }
        if self.overlay == Some(Overlay::Picker) && self.picker.is_some() {
            return vec![Scope::Picker];
        }
        let mut v = Vec::new();
        if self.stopped.is_some() {
            v.push(Scope::Stopped);
        }
        use super::app::{Screen, Step};
        match self.screen {
            Screen::Replay => v.push(Scope::Replay),
            Screen::History => v.push(Scope::History),
            Screen::Step(Step::Subject) => v.push(Scope::Subject),
            Screen::Step(Step::Session) => v.push(Scope::Session),
            Screen::Step(Step::Summary) => v.push(Scope::Summary),
            Screen::Step(_) => {}
        }
        v.push(Scope::Screens);
        v
    }
}

/// One key press → state change + commands for the core. Emergency-stop keys are
/// resolved first in every state (see [`BINDINGS`]); in `demo` any other key only takes
/// control; text goes to an open prompt; every other action goes to the screen it
/// belongs to.
pub(crate) fn handle_key(app: &mut App, key: KeyEvent) -> Vec<UiCommand> {
    let action = lookup(&app.scopes(), &key);
    let mut out = Vec::new();
    if let Some(a @ (Action::EmergencyStop | Action::StopAndAskQuit)) = action {
        stop::emergency(app, a, &mut out);
        return out;
    }
    if action == Some(Action::RefuseSuspend) {
        // A stopped process cannot send STOP, run its checks or answer the board's
        // watchdog: suspending is refused, and the operator is told why and how to
        // leave. Output, if any, carries on under the running safety checks.
        app.notice = Some(super::app::SUSPEND_REFUSED.into());
        return out;
    }
    if app.demo && is_press(&key) {
        // Any key takes control; the key itself does nothing else.
        app.demo = false;
        out.push(UiCommand::TakeControl);
        return out;
    }
    let Some(action) = action else {
        profiles::type_char(app, &key);
        return out;
    };
    app.notice = None;
    use Action as A;
    match action {
        A::EmergencyStop | A::StopAndAskQuit | A::RefuseSuspend => {
            unreachable!("handled above")
        }
        A::Acknowledge | A::ToggleHelp | A::AskQuit | A::ConfirmNo | A::ConfirmYes => {
            stop::action(app, action, &mut out)
        }
        A::HistoryMove => {
            use ratatui::crossterm::event::KeyCode;
            let up = matches!(key.code, KeyCode::Up | KeyCode::Char('k'));
            history::action(app, if up { A::Up } else { A::Down }, &mut out)
        }
        A::OpenHistory | A::CloseHistory => history::action(app, action, &mut out),
        A::InputConfirm
        | A::InputBackspace
        | A::ClosePopup
        | A::Pick
        | A::RefreshList
        | A::Search
        | A::NewProfile
        | A::EditProfile
        | A::PickDevice
        | A::Up
        | A::Down => profiles::action(app, action, &mut out),
        A::PauseAfterTrial => session::pause(app, &mut out),
        A::RunProbe => session::probe(app, &mut out),
        A::TargetScale | A::TargetKeep | A::TargetStop | A::TargetRecalibrate => {
            session::answer_target(app, action, &mut out)
        }
        A::OpenRecords
        | A::OpenReplay
        | A::ReplayPrev
        | A::ReplayNext
        | A::CloseReplay
        | A::Export => summary::action(app, action, &mut out),
        A::Back => steps::back(app),
        A::Start | A::Redo => steps::start(app, action == A::Redo, &mut out),
    }
    out
}

/// True for a key that must stop stimulation at once (Space, Esc, Ctrl-C), whatever
/// the state. The front end calls this before anything else and calls the stop
/// callback directly.
pub fn is_emergency_stop(ev: &KeyEvent) -> bool {
    is_press(ev)
        && BINDINGS.iter().any(|b| {
            matches!(b.action, Action::EmergencyStop | Action::StopAndAskQuit)
                && b.keys.iter().any(|k| k.matches(ev))
        })
}

/// Key presses and auto-repeats count; releases do not.
pub fn is_press(ev: &KeyEvent) -> bool {
    matches!(ev.kind, KeyEventKind::Press | KeyEventKind::Repeat)
}

/// The first binding whose scope is in `scopes` (searched in table order, so
/// [`Scope::Always`] is always tried first when present) and that matches `ev`.
pub fn lookup(scopes: &[Scope], ev: &KeyEvent) -> Option<Action> {
    if !is_press(ev) {
        return None;
    }
    BINDINGS
        .iter()
        .filter(|b| b.scope == Scope::Always || scopes.contains(&b.scope))
        .find(|b| b.keys.iter().any(|k| k.matches(ev)))
        .map(|b| b.action)
}

/// Footer hints for the scopes in force, emergency stop first.
pub fn footer_hints(scopes: &[Scope]) -> Vec<(&'static str, &'static str)> {
    let mut v = Vec::new();
    for b in BINDINGS {
        if (b.scope == Scope::Always || scopes.contains(&b.scope))
            && let Some(f) = b.footer
            && !v.iter().any(|(l, _)| *l == b.label)
        {
            v.push((b.label, f));
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::crossterm::event::{KeyCode, KeyModifiers};

    fn key(c: KeyCode) -> KeyEvent {
        KeyEvent::new(c, KeyModifiers::NONE)
    }

    #[test]
    fn emergency_stop_wins_in_every_scope() {
        for s in [
            Scope::Stopped,
            Scope::Confirm,
            Scope::Help,
            Scope::Screens,
            Scope::Subject,
            Scope::Session,
            Scope::Summary,
            Scope::Replay,
            Scope::Prompt,
            Scope::Picker,
        ] {
            for k in [KeyCode::Char(' '), KeyCode::Esc] {
                assert_eq!(lookup(&[s], &key(k)), Some(Action::EmergencyStop));
            }
        }
        assert!(is_emergency_stop(&key(KeyCode::Esc)));
        assert!(is_emergency_stop(&KeyEvent::new(
            KeyCode::Char('c'),
            KeyModifiers::CONTROL
        )));
        assert!(!is_emergency_stop(&key(KeyCode::Char('c'))));
    }

    #[test]
    fn releases_are_ignored() {
        let mut ev = key(KeyCode::Char('q'));
        ev.kind = KeyEventKind::Release;
        assert_eq!(lookup(&[Scope::Screens], &ev), None);
    }
}
