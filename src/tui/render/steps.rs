//! Step indicator: Subject ✓ Zero ✓ Electrodes ✓ Model ✓ [Session 4/10] Summary, and the
//! DEMO banner.

use crate::tui::app::{App, Step};
use ratatui::Frame;
use ratatui::layout::{Alignment, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;

pub const DEMO_TEXT: &str = " DEMO — any key takes control ";
/// The banner where the full one would cover the step tabs (80 columns).
pub const DEMO_SHORT: &str = " DEMO ";

pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let mut spans = vec![Span::raw(" ")];
    for step in Step::ALL {
        let mut label = step.label().to_string();
        if step == Step::Session && app.session.iterations > 0 {
            label = format!(
                "{label} {}/{}",
                app.session.iteration, app.session.iterations
            );
        }
        let stopped = step == Step::Session
            && matches!(
                app.session.phase,
                crate::tui::app::SessionPhase::Finished { completed: false }
            );
        if step == app.step() {
            spans.push(Span::styled(format!("[{label}]"), t.current_step()));
        } else if stopped {
            // A stopped session is not a done step: never a ✓.
            spans.push(Span::styled(format!("{label} ■ stopped"), t.bad()));
        } else if app.step_done(step) {
            spans.push(Span::styled(format!("{label} ✓"), t.ok()));
        } else {
            spans.push(Span::styled(label, t.dim()));
        }
        spans.push(Span::raw("  "));
    }
    let tabs_w = Line::from(spans.clone()).width() as u16;
    frame.render_widget(Paragraph::new(Line::from(spans)), area);
    if app.demo {
        let full = DEMO_TEXT.chars().count() as u16;
        let text = if tabs_w + full <= area.width {
            DEMO_TEXT
        } else {
            DEMO_SHORT
        };
        let w = (text.chars().count() as u16).min(area.width);
        let r = Rect::new(area.x + area.width - w, area.y, w, area.height);
        frame.render_widget(
            Paragraph::new(Span::styled(text, t.demo())).alignment(Alignment::Right),
            r,
        );
    }
}
