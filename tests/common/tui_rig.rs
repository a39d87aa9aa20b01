//! The TUI without its terminal, for tests that drive the real workflow thread: keys go
//! through the emergency-stop callback first (as the terminal loop does), then
//! [`update`], then the glue's command mapping to the workflow; workflow events come
//! back through [`update`] into the view models.

use fes_ilc::session::{EmergencyStop, StopCause};
use fes_ilc::tui::app::UiCommand;
use fes_ilc::tui::glue::to_workflow;
use fes_ilc::tui::{App, Msg, update};
use fes_ilc::workflow::{self, WorkflowEvent};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use std::time::{Duration, Instant};

pub struct Rig {
    pub app: App,
    pub wf: workflow::Workflow,
    pub estop: EmergencyStop,
    pub events: Vec<WorkflowEvent>,
}

impl Rig {
    /// A key as the terminal loop handles it: the stop callback first for the
    /// emergency-stop keys, then the app, then its commands to the workflow.
    pub fn key(&mut self, code: KeyCode) {
        let ev = KeyEvent::new(code, KeyModifiers::NONE);
        if fes_ilc::tui::keys::is_emergency_stop(&ev) {
            self.estop.trigger(StopCause::Operator);
        }
        for c in update(&mut self.app, Msg::Key(ev)) {
            if let Some(w) = to_workflow(&c) {
                self.wf.commands.send(w).unwrap();
            }
            assert_ne!(c, UiCommand::Quit);
        }
    }

    pub fn chars(&mut self, s: &str) {
        for c in s.chars() {
            self.key(KeyCode::Char(c));
        }
    }

    /// Fold workflow events into the app until `pred` holds.
    pub fn pump_until(&mut self, what: &str, timeout: Duration, pred: impl Fn(&App) -> bool) {
        let t0 = Instant::now();
        loop {
            while let Ok(ev) = self.wf.events.try_recv() {
                update(&mut self.app, Msg::Workflow(ev.clone()));
                self.events.push(ev);
            }
            if pred(&self.app) {
                return;
            }
            assert!(
                t0.elapsed() < timeout,
                "timed out waiting for {what}; last events: {:?}\nscreen:\n{}",
                &self.events[self.events.len().saturating_sub(8)..],
                self.screen()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The screen at 120×40, as text.
    pub fn screen(&self) -> String {
        use fes_ilc::tui::render::{buffer_to_string, render_to_buffer};
        buffer_to_string(&render_to_buffer(&self.app, 120, 40))
    }
}

/// An app's screen at 120×40, as text.
pub fn screen_of(app: &App) -> String {
    use fes_ilc::tui::render::{buffer_to_string, render_to_buffer};
    buffer_to_string(&render_to_buffer(app, 120, 40))
}
