//! Quit confirmation and the out-of-reach target question.

use super::centered;
use crate::tui::app::App;
use ratatui::Frame;
use ratatui::layout::{Alignment, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Clear, Paragraph, Wrap};

pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let mut lines = vec![Line::from(Span::styled("Quit fes-ilc?", t.bold()))];
    if let crate::tui::app::Output::Stimulating { pw_us } = app.status.output {
        lines.push(Line::from(Span::styled(
            format!("Stimulating ({pw_us:.0} µs): it will be STOPPED first."),
            t.bad(),
        )));
    } else if app.stimulation_active() {
        // Paused or resting: nothing is delivered now, but the session would go on.
        lines.push(Line::from(Span::styled(
            "Output 0 µs, session open: it will be STOPPED first.",
            t.warn(),
        )));
    } else {
        lines.push(Line::from("Stimulation is off."));
    }
    lines.push(Line::from(""));
    lines.push(Line::from(vec![
        Span::styled("y", t.key()),
        Span::raw(" quit   "),
        Span::styled("n/Enter", t.key()),
        Span::raw(" stay   "),
        Span::styled("Space/Esc", t.estop_key()),
        Span::raw(" stop"),
    ]));
    let r = centered(area, 52, lines.len() as u16 + 2);
    frame.render_widget(Clear, r);
    frame.render_widget(
        Paragraph::new(lines)
            .alignment(Alignment::Center)
            .wrap(Wrap { trim: true })
            .block(Block::bordered().title(" Quit ").border_style(t.bold())),
        r,
    );
}

/// The out-of-reach target: the numbers and the three choices. The session holds with
/// no output until the operator answers.
pub fn target(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let Some(q) = &app.session.target_question else {
        return;
    };
    let scaled = (q.reachable_deg - crate::session::events::TargetCheck::TOLERANCE_DEG).max(0.0);
    let mut lines = vec![
        Line::from(Span::styled("Target out of reach", t.bad())),
        Line::from(format!(
            "The {} reached {:.1}° at {:.0} µs; the target is {:.0}°.",
            if q.from_saved_model {
                "saved model's calibration"
            } else {
                "calibration"
            },
            q.reachable_deg,
            q.top_us,
            q.desired_peak_deg
        )),
        Line::from("Nothing is stimulated until you choose."),
        Line::from(""),
        Line::from(vec![
            Span::styled("s", t.key()),
            Span::raw(format!(" scale the trajectory to {scaled:.0}°")),
        ]),
        Line::from(vec![
            Span::styled("k", t.key()),
            Span::raw(format!(
                " keep {:.0}° (the trials will fall short)",
                q.desired_peak_deg
            )),
        ]),
        Line::from(vec![
            Span::styled("x", t.key()),
            Span::raw(" stop before trial 1 (the calibration is kept)"),
        ]),
    ];
    if q.from_saved_model {
        lines.push(Line::from(vec![
            Span::styled("c", t.key()),
            Span::raw(" calibrate again (the arm may reach further today)"),
        ]));
    }
    lines.push(Line::from(vec![
        Span::styled("Space/Esc", t.estop_key()),
        Span::raw(" emergency stop"),
    ]));
    let r = centered(area, 64, lines.len() as u16 + 2);
    frame.render_widget(Clear, r);
    frame.render_widget(
        Paragraph::new(lines)
            .alignment(Alignment::Center)
            .wrap(Wrap { trim: true })
            .block(Block::bordered().title(" Target ").border_style(t.bad())),
        r,
    );
}
