//! Zeroing screen (docs/DESIGN.md): live zeroed angle, stillness, capture progress, result.

use super::{bigtext, hbar};
use crate::tui::app::{App, ZeroingResult};
use ratatui::Frame;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph, Wrap};

pub const LIVE_W: u16 = 30;

/// ```text
/// ┌ Live angle ┐┌ Capture ───────────────────────────┐
/// │   big °    ││ instructions, progress, spread,    │
/// │            ││ rate, result                       │
/// └────────────┘└────────────────────────────────────┘
/// ```
pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let z = &app.zeroing;
    let [live_a, cap_a] =
        Layout::horizontal([Constraint::Length(LIVE_W), Constraint::Fill(1)]).areas(area);
    let mut live = vec![Line::from("")];
    match z.live_angle_deg {
        Some(a) => {
            live.extend(
                bigtext::big(&format!("{a:.1}°"))
                    .into_iter()
                    .map(|r| Line::from(Span::styled(r, t.bold()))),
            );
            // Only a capture accepted in this step makes the angle "zeroed".
            let label = if matches!(z.result, Some(ZeroingResult::Accepted { .. })) {
                "zeroed"
            } else {
                "not zeroed yet"
            };
            live.push(Line::from(format!("{a:.1}° ({label})")));
        }
        None => live.push(Line::from(Span::styled("no sensor data", t.warn()))),
    }
    frame.render_widget(
        Paragraph::new(live)
            .alignment(Alignment::Center)
            .block(Block::bordered().title(Span::styled(" Live angle ", t.title()))),
        live_a,
    );

    let w = cap_a.width.saturating_sub(20) as usize;
    let mut lines = vec![
        Line::from("Fully extend the elbow and keep the arm still."),
        Line::from(Span::styled("Nothing is stimulated in this step.", t.dim())),
        Line::from(""),
    ];
    match z.progress {
        Some(p) => lines.push(Line::from(format!(
            "recording {} {:.1} / {:.1} s",
            hbar(p, w),
            p * z.capture_s,
            z.capture_s
        ))),
        None => lines.push(Line::from(format!(
            "Enter records {:.0} s · r redo",
            z.capture_s
        ))),
    }
    if let Some(sp) = z.spread_deg {
        let style = if sp > z.spread_limit_deg {
            t.bad()
        } else {
            t.ok()
        };
        lines.push(Line::from(vec![
            Span::raw("stillness: spread "),
            Span::styled(format!("{sp:.2}°"), style),
            Span::raw(format!(" (limit {:.2}°)", z.spread_limit_deg)),
        ]));
    }
    if let Some(r) = z.rate_hz {
        let style = if r < 95.0 { t.bad() } else { t.text() };
        lines.push(Line::from(Span::styled(
            format!("sensor rate {r:.1} Hz (≥ 95 Hz)"),
            style,
        )));
    }
    lines.push(Line::from(""));
    match &z.result {
        Some(ZeroingResult::Accepted { offset_deg, at }) => {
            lines.push(Line::from(Span::styled(
                format!("✓ zero set: offset {offset_deg:.2}° ({at})"),
                t.ok(),
            )));
            lines.push(Line::from("Enter continues to the electrode check."));
        }
        Some(ZeroingResult::Rejected { reason }) => {
            lines.push(Line::from(Span::styled(
                format!("✗ capture rejected: {reason}"),
                t.bad(),
            )));
            lines.push(Line::from("Enter records again."));
        }
        None => {}
    }
    frame.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(Block::bordered().title(Span::styled(" Sensor zeroing ", t.title()))),
        cap_a,
    );
}
