//! The Summary screen's keys and the replay: replay this session, open a saved record,
//! step through iterations, export the record as CSV.

use super::Action;
use crate::tui::app::{App, Picker, PickerKind, ReplayView, Screen, UiCommand};

pub(super) fn action(app: &mut App, action: Action, out: &mut Vec<UiCommand>) {
    match action {
        Action::OpenRecords if !app.step_busy() && !app.session.running() => {
            app.open_picker(Picker {
                kind: PickerKind::Record,
                title: " Open a session record ".into(),
                labels: vec![],
                values: vec![],
                selected: 0,
                empty: "loading records…".into(),
            });
            out.push(UiCommand::ListRecords);
        }
        Action::OpenReplay if !app.session.history.is_empty() => {
            app.open_replay(ReplayView {
                source: "this session".into(),
                trials: app.session.history.clone(),
                index: 0,
            });
        }
        Action::ReplayPrev => {
            if let Some(r) = &mut app.replay {
                r.index = r.index.saturating_sub(1);
            }
        }
        Action::ReplayNext => {
            if let Some(r) = &mut app.replay
                && r.index + 1 < r.trials.len()
            {
                r.index += 1;
            }
        }
        Action::CloseReplay => app.screen = Screen::Step(app.replay_back),
        Action::Export => match &app.session.record_path {
            Some(dir) if !app.session.running() => {
                app.notice = Some("exporting the record as CSV…".into());
                out.push(UiCommand::ExportCsv(dir.clone()));
            }
            Some(_) => {}
            None => app.notice = Some("nothing to export: this session has no record".into()),
        },
        _ => {}
    }
}
