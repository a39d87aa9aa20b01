//! Replay: step through the iterations of a record (or of the session just run).

use super::bars::{self, BarsData};
use super::chart::{self, ChartData};
use super::pulse;
use crate::tui::app::App;
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;

/// ```text
/// ┌ Replay · iteration i/n · source ───────┐┌ MSE per iteration ┐
/// │ chart: desired, measured, previous it. ││ bars, i highlighted│
/// └────────────────────────────────────────┘│ RMSE, max |e|      │
///  peak pulse width ▕███░░░▏ 412 / 600 µs    └───────────────────┘
/// ```
pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let Some(r) = &app.replay else {
        frame.render_widget(
            Paragraph::new(Span::styled("nothing to replay", t.dim())),
            area,
        );
        return;
    };
    let side_w = if area.width >= 100 {
        super::session::SIDE_W_WIDE
    } else {
        super::session::SIDE_W_NARROW
    };
    let [left, side] =
        Layout::horizontal([Constraint::Min(20), Constraint::Length(side_w)]).areas(area);
    let [chart_a, pulse_a] =
        Layout::vertical([Constraint::Min(3), Constraint::Length(1)]).areas(left);
    let Some(cur) = r.trials.get(r.index) else {
        return;
    };
    let prev = r.index.checked_sub(1).and_then(|i| r.trials.get(i));
    let x_max = cur
        .desired_deg
        .last()
        .or(cur.measured_deg.last())
        .map(|p| p.0)
        .unwrap_or(1.0);
    chart::render(
        frame,
        chart_a,
        app,
        ChartData {
            title: Line::from(vec![
                Span::styled(
                    format!(" Replay · iteration {}/{} ", cur.iteration, r.trials.len()),
                    t.title(),
                ),
                Span::raw(format!("· {} ", r.source)),
            ]),
            desired: &cur.desired_deg,
            measured: &cur.measured_deg,
            previous: prev.map(|p| p.measured_deg.as_slice()),
            previous_name: "it. before",
            desired_name: "desired",
            guard: None,
            x_max,
            legend: ratatui::widgets::LegendPosition::TopRight,
        },
    );
    let peak = cur.pw_us.iter().fold(0.0f64, |m, p| m.max(p.1));
    pulse::render(frame, pulse_a, app, peak, " peak pulse width");
    let metrics: Vec<_> = r.trials.iter().filter_map(|x| x.metrics).collect();
    let mut extra = Vec::new();
    if let Some(m) = cur.metrics {
        extra.push(Line::from(format!("RMSE {:.2}°", m.rmse_deg)));
        extra.push(Line::from(format!("max |e| {:.2}°", m.max_abs_error_deg)));
    } else {
        extra.push(Line::from(Span::styled("trial cut short", t.warn())));
    }
    extra.push(Line::from(Span::styled("←/→ iteration · x close", t.dim())));
    bars::render(
        frame,
        side,
        app,
        BarsData {
            metrics: &metrics,
            running: None,
            highlight: Some(cur.iteration),
            extra,
        },
    );
}
