//! Footer: the emergency-stop hint first, then this screen's keys (from the key table),
//! or a notice (e.g. why Ctrl-Z was refused) in their place. The subject screen shows
//! its notices in its own body.

use crate::tui::app::{App, Screen, Step};
use crate::tui::keys;
use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;

pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let mut spans = vec![Span::raw(" ")];
    let notice = app
        .notice
        .as_deref()
        .filter(|_| app.screen != Screen::Step(Step::Subject));
    for (i, (label, text)) in keys::footer_hints(&app.scopes()).into_iter().enumerate() {
        if i > 0
            && let Some(n) = notice
        {
            spans.push(Span::styled(" · ", t.dim()));
            spans.push(Span::raw(n.to_string()));
            break;
        }
        if i > 0 {
            spans.push(Span::styled(" · ", t.dim()));
        }
        if i == 0 {
            spans.push(Span::styled(format!("{label} {text}"), t.estop_key()));
        } else {
            spans.push(Span::styled(label, t.key()));
            spans.push(Span::raw(format!(" {text}")));
        }
    }
    frame.render_widget(Paragraph::new(Line::from(spans)), area);
}
