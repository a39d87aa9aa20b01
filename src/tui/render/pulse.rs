//! Pulse-width gauge: "pulse width ▕██████░░░░▏ 312 / 600 µs".

use crate::tui::app::App;
use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;

pub fn render(frame: &mut Frame, area: Rect, app: &App, pw_us: f64, label: &str) {
    let t = &app.theme;
    let max = app.status.max_pw_us.max(1.0);
    let value = format!(" {pw_us:.0} / {max:.0} µs");
    let head = format!("{label} ▕");
    let w = area.width as usize;
    let bar_w = w.saturating_sub(head.chars().count() + value.chars().count() + 2);
    let filled = super::hbar(pw_us / max, bar_w);
    let pad = "░".repeat(bar_w.saturating_sub(filled.chars().count()));
    let line = Line::from(vec![
        Span::raw(head),
        Span::styled(filled, t.gauge()),
        Span::styled(pad, t.dim()),
        Span::raw("▏"),
        Span::styled(value, t.bold()),
    ]);
    frame.render_widget(Paragraph::new(line), area);
}
