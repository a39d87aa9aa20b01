//! The History view's keys: open it for the highlighted profile (Subject screen), move
//! between its sessions, close it.

use super::Action;
use crate::tui::app::{App, Screen, Step, UiCommand};

pub(super) fn action(app: &mut App, action: Action, out: &mut Vec<UiCommand>) {
    match action {
        Action::OpenHistory => match app.subject.current() {
            Some(p) => {
                app.notice = Some(format!("reading the sessions of {}…", p.id));
                out.push(UiCommand::OpenHistory(p.id.clone()));
            }
            None => app.notice = Some("no profile highlighted".into()),
        },
        Action::Up => {
            if let Some(h) = &mut app.history {
                h.selected = h.selected.saturating_sub(1);
            }
        }
        Action::Down => {
            if let Some(h) = &mut app.history
                && h.selected + 1 < h.rows.len()
            {
                h.selected += 1;
            }
        }
        Action::CloseHistory => app.screen = Screen::Step(Step::Subject),
        _ => {}
    }
}
