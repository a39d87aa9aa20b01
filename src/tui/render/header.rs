//! Status bar: program, subject, device, connection, and the stimulator output.

use crate::tui::app::{App, Connection, Output};
use ratatui::Frame;
use ratatui::layout::{Alignment, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;

/// The output state as text: "● STIMULATING 312 µs", "■ STOPPED 0 µs" …
pub fn output_text(app: &App) -> String {
    if app.stopped.is_some() {
        // The engine zeroes output on a stop; a sample saying otherwise is shown, not hidden.
        let pw = app.session.pulse_width_us;
        return if pw > 0.0 {
            format!("■ STOPPED but {pw:.0} µs reported!")
        } else {
            "■ STOPPED 0 µs".into()
        };
    }
    match app.status.output {
        Output::Idle => "○ idle".into(),
        Output::Armed => "◌ armed 0 µs".into(),
        Output::Stimulating { pw_us } => format!("● STIMULATING {pw_us:.0} µs"),
    }
}

pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let st = &app.status;
    let mut left = vec![Span::styled(" fes-ilc", t.header().patch(t.bold()))];
    let sep = || Span::styled(" │ ", t.header());
    // Before a choice, a profile the list does not show (the built-in simulated subject
    // behind a directory of profiles) is not named as if it were the subject.
    let unlisted = app.subject.chosen.is_none()
        && !app.subject.profiles.is_empty()
        && st
            .subject_id
            .as_ref()
            .is_some_and(|id| !app.subject.profiles.iter().any(|p| p.id == *id));
    if unlisted {
        left.push(sep());
        left.push(Span::styled("no profile chosen", t.header()));
        frame.render_widget(Paragraph::new(Line::from(left)).style(t.header()), area);
        render_output(frame, area, app);
        return;
    }
    if let Some(id) = &st.subject_id {
        left.push(sep());
        let arm = st
            .arm
            .as_deref()
            .map(|a| format!(" ({a})"))
            .unwrap_or_default();
        left.push(Span::styled(format!("{id}{arm}"), t.header()));
    }
    if let Some(d) = &st.device {
        left.push(sep());
        left.push(Span::styled(d.clone(), t.header()));
    }
    left.push(sep());
    let conn = match &st.connection {
        Connection::Disconnected => "not connected".to_string(),
        Connection::Connecting => "connecting…".to_string(),
        Connection::Connected => "connected".to_string(),
        Connection::Lost(why) => format!("LINK LOST: {why}"),
        Connection::NotReady(_) => "NOT READY: a setting is missing (Subject screen)".to_string(),
    };
    left.push(Span::styled(conn, t.header()));
    frame.render_widget(Paragraph::new(Line::from(left)).style(t.header()), area);
    render_output(frame, area, app);
}

/// The output state on the right of the status bar.
fn render_output(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let st = &app.status;
    let out = format!(" {} ", output_text(app));
    let style = if app.stopped.is_some() {
        t.stopped()
    } else if matches!(st.output, Output::Stimulating { .. }) {
        t.stimulating()
    } else {
        t.header()
    };
    let w = (out.chars().count() as u16).min(area.width);
    let r = Rect::new(area.x + area.width - w, area.y, w, area.height);
    frame.render_widget(
        Paragraph::new(Span::styled(out, style)).alignment(Alignment::Right),
        r,
    );
}
