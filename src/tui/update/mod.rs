//! The one way the TUI's state changes: [`update`] folds a [`Msg`] — a key, a tick, a
//! workflow or session event, or an answer of the front end's command thread — into the
//! [`App`] and returns the [`UiCommand`]s for the core. The terminal loop
//! ([`super::run`]) reads every `Msg` from one channel and calls this; tests call it with
//! the same messages.
//!
//! The emergency stop does not wait for this: the input thread calls the stop handle
//! before it queues the key (docs/SAFETY.md); [`update`] then shows the stop and sends
//! the confirming command.

pub(crate) mod profiles;
mod session;
mod steps;
mod workflow;

use super::app::{App, ReplayView, UiCommand};
use crate::session::SessionEvent;
use crate::workflow::WorkflowEvent;
use ratatui::crossterm::event::KeyEvent;

/// Everything that can change the TUI's state, in the order it happened.
#[derive(Debug, Clone)]
pub enum Msg {
    /// A key (the stop handle has already been called for Space/Esc/Ctrl-C).
    Key(KeyEvent),
    /// Time passes (redraws the clocks).
    Tick,
    /// The terminal changed size.
    Resize,
    /// An event of the workflow engine.
    Workflow(WorkflowEvent),
    /// A session event on its own (a front end without the workflow, the fixtures).
    Session(SessionEvent),
    /// The saved session records: labels shown, folders returned.
    Records {
        labels: Vec<String>,
        values: Vec<String>,
    },
    /// A record read back for the replay.
    Replay(ReplayView),
    /// A profile's sessions for the History view.
    History(crate::tui::app::HistoryView),
    /// The device list after a refresh.
    Devices(Vec<String>),
    /// A CSV export finished: the file written, or why not.
    Exported(Result<String, String>),
    /// A failure of the front end's own work (record list, record loading).
    Error(String),
    /// SIGINT/SIGTERM/SIGHUP (the stop handle has already been called): leave.
    Signal(String),
}

/// Fold `msg` into `app`; the commands it asks the core for, in order.
pub fn update(app: &mut App, msg: Msg) -> Vec<UiCommand> {
    match msg {
        Msg::Key(k) => return super::keys::handle_key(app, k),
        Msg::Tick | Msg::Resize => {}
        Msg::Workflow(ev) => workflow::fold(app, &ev),
        Msg::Session(ev) => app.fold_session(&ev),
        Msg::Records { labels, values } => app.show_records(labels, values),
        Msg::Replay(r) => app.open_replay(r),
        Msg::History(h) => app.open_history(h),
        Msg::Devices(d) => {
            app.notice = None;
            app.show_devices(d);
        }
        Msg::Exported(r) => {
            app.notice = None;
            let s = &mut app.session;
            (s.export_path, s.export_error) = match r {
                Ok(path) => (Some(path), None),
                Err(e) => (None, Some(e)),
            };
        }
        Msg::Error(e) => {
            app.notice = None;
            app.subject.error = Some(e);
        }
        Msg::Signal(name) => {
            app.quit = true;
            return vec![UiCommand::StopBySignal(name)];
        }
    }
    Vec::new()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::StopCause;
    use crate::tui::Theme;
    use crate::tui::app::{Output, Overlay};
    use ratatui::crossterm::event::{KeyCode, KeyModifiers};

    #[test]
    fn space_stops_even_in_quit_confirmation() {
        let mut a = App::new(Theme::colour(), false);
        a.overlay = Some(Overlay::QuitConfirm);
        let c = update(
            &mut a,
            Msg::Key(KeyEvent::new(KeyCode::Char(' '), KeyModifiers::NONE)),
        );
        assert_eq!(c, vec![UiCommand::EmergencyStop]);
        assert!(a.stopped.is_some());
        assert_eq!(a.overlay, None);
        assert!(!a.quit);
    }

    #[test]
    fn samples_after_a_stop_do_not_show_stimulating() {
        let mut a = App::new(Theme::colour(), false);
        a.note_stop(StopCause::Operator, None);
        let ev = SessionEvent::Sample {
            iteration: 1,
            k: 1,
            t_s: 0.01,
            desired_rad: 0.1,
            angle_rad: 0.0,
            pulse_width_us: 200.0,
            control_signal: 0.0,
        };
        update(&mut a, Msg::Session(ev.clone()));
        assert_eq!(a.status.output, Output::Idle);
        // The same sample wrapped as a workflow event takes the same path.
        update(&mut a, Msg::Workflow(WorkflowEvent::Session(ev)));
        assert_eq!(a.status.output, Output::Idle);
    }

    /// The stop key zeroes the output at once; samples already queued were sent before
    /// it and must not raise a false "STOPPED but N µs reported!" alarm. After the core
    /// confirms the stop, a sample with output on is an anomaly and is shown.
    #[test]
    fn samples_queued_before_the_stop_do_not_raise_the_output_alarm() {
        let sample = |pw: f64| SessionEvent::Sample {
            iteration: 3,
            k: 40,
            t_s: 50.0,
            desired_rad: 0.5,
            angle_rad: 0.4,
            pulse_width_us: pw,
            control_signal: 0.0,
        };
        let mut a = App::new(Theme::colour(), false);
        update(&mut a, Msg::Session(sample(189.0)));
        assert_eq!(a.session.pulse_width_us, 189.0);
        update(
            &mut a,
            Msg::Key(KeyEvent::new(KeyCode::Char(' '), KeyModifiers::NONE)),
        );
        update(&mut a, Msg::Session(sample(189.0)));
        assert_eq!(
            crate::tui::render::header::output_text(&a),
            "■ STOPPED 0 µs"
        );
        // The queued sample is still drawn: it happened.
        assert_eq!(a.session.current.pw_us.last().map(|p| p.1), Some(189.0));
        update(
            &mut a,
            Msg::Session(SessionEvent::Stopped {
                t_s: 50.01,
                cause: StopCause::Operator,
            }),
        );
        assert_eq!(
            crate::tui::render::header::output_text(&a),
            "■ STOPPED 0 µs"
        );
        update(&mut a, Msg::Session(sample(120.0)));
        assert_eq!(
            crate::tui::render::header::output_text(&a),
            "■ STOPPED but 120 µs reported!"
        );
    }

    #[test]
    fn a_signal_leaves_with_its_name() {
        let mut a = App::new(Theme::colour(), false);
        let c = update(&mut a, Msg::Signal("SIGTERM".into()));
        assert_eq!(c, vec![UiCommand::StopBySignal("SIGTERM".into())]);
        assert!(a.quit);
    }
}
