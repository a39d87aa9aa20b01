//! The red STOPPED banner: cause, time, output 0 µs, and how to acknowledge.

use crate::tui::app::{App, StopInfo};
use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::text::Line;
use ratatui::widgets::{Clear, Paragraph, Wrap};

/// Banner height (rows) when there is room.
pub const BANNER_H: u16 = 3;

pub fn stop_time(stop: &StopInfo) -> String {
    match (stop.t_s, &stop.wall_clock) {
        (Some(t), Some(w)) => format!("at {w} (session {t:.1} s)"),
        (None, Some(w)) => format!("at {w}"),
        (Some(t), None) => format!("at session time {t:.1} s"),
        (None, None) => String::new(),
    }
}

pub fn render(frame: &mut Frame, body: Rect, app: &App, stop: &StopInfo) {
    let t = &app.theme;
    let h = BANNER_H.min(body.height);
    if h == 0 {
        return;
    }
    let area = Rect::new(body.x, body.y, body.width, h);
    let lines = vec![
        Line::from(format!(
            " ■ STOPPED {} · stimulation off · output 0 µs",
            stop_time(stop)
        )),
        Line::from(format!(" Cause: {}", stop.cause)),
        Line::from(" Press a or Enter to acknowledge. Nothing restarts before."),
    ];
    frame.render_widget(Clear, area);
    frame.render_widget(
        Paragraph::new(lines)
            .style(t.stopped())
            .wrap(Wrap { trim: false }),
        area,
    );
}
