//! The History view: a patient's sessions, newest first (the rows `records history`
//! prints, from the same function), the highlighted one in words, and the programme as
//! pictures — the final error of each session against its day, and the stimulation
//! each session delivered.

use crate::session::record::RecordStatus;
use crate::session::record::history::HistoryRow;
use crate::tui::app::App;
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::Modifier;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Bar, BarChart, BarGroup, Block, Chart, Dataset, GraphType, Paragraph, Row, Table,
};

/// ```text
/// ┌ History · P-001 · 6 sessions, newest first ───────────────────────┐
/// │ started      day trajectory trials status    model  final°  stim s│
/// │ 12-03 09:14   8  bell:50    10/10  completed adapted  0.61   180.2│
/// └───────────────────────────────────────────────────────────────────┘
///  the highlighted session: stop, fatigue, new-day check
/// ┌ final error (°) by day ─────────┐┌ stimulation (s) per session ──┐
/// └─────────────────────────────────┘└───────────────────────────────┘
/// ```
pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let Some(h) = &app.history else {
        frame.render_widget(
            Paragraph::new(Span::styled("no history loaded", t.dim())),
            area,
        );
        return;
    };
    let title = format!(
        " History · {} · {} session{}, newest first ",
        h.profile,
        h.rows.len(),
        if h.rows.len() == 1 { "" } else { "s" }
    );
    if h.rows.is_empty() {
        frame.render_widget(
            Paragraph::new(vec![
                Line::from(Span::styled(
                    "no sessions of this profile in the records yet",
                    t.dim(),
                )),
                Line::from(Span::styled("x closes", t.dim())),
            ])
            .block(Block::bordered().title(Span::styled(title, t.title()))),
            area,
        );
        return;
    }
    let charts_h = if area.height >= 30 { 12 } else { 8 };
    let table_h = (h.rows.len() as u16 + 3)
        .min(area.height.saturating_sub(charts_h + 2))
        .max(4);
    let [table_a, detail_a, charts_a] = Layout::vertical([
        Constraint::Length(table_h),
        Constraint::Length(2),
        Constraint::Fill(1),
    ])
    .areas(area);
    table(frame, table_a, app, &h.rows, h.selected, title);
    if let Some(r) = h.rows.get(h.selected) {
        frame.render_widget(
            Paragraph::new(detail(r))
                .style(t.dim())
                .wrap(ratatui::widgets::Wrap { trim: true }),
            detail_a,
        );
    }
    let [err_a, dose_a] =
        Layout::horizontal([Constraint::Percentage(55), Constraint::Percentage(45)])
            .areas(charts_a);
    error_chart(frame, err_a, app, &h.rows);
    dose_chart(frame, dose_a, app, &h.rows);
}

fn opt(x: Option<f64>, digits: usize) -> String {
    x.filter(|v| v.is_finite())
        .map_or("-".into(), |v| format!("{v:.digits$}"))
}

fn status(r: &HistoryRow) -> String {
    match &r.stop_cause {
        Some(c) if r.status != RecordStatus::Completed => format!("{} ({c})", r.status),
        _ => r.status.to_string(),
    }
}

/// The highlighted session in words: what stopped it, fatigue, the new-day check.
fn detail(r: &HistoryRow) -> String {
    let mut parts = vec![format!(
        "{} · {} · {} pulses, mean/max {:.0}/{:.0} µs{}",
        r.started,
        r.controller,
        r.dose.pulses,
        r.dose.mean_pulse_width_us,
        r.dose.max_pulse_width_us,
        r.dose
            .charge_uc
            .map_or(String::new(), |c| format!(", {c:.1} µC"))
    )];
    if let Some(m) = &r.stop_message {
        parts.push(m.clone());
    }
    if let Some(c) = &r.day_check {
        parts.push(c.message());
    }
    if let Some(f) = &r.fatigue {
        parts.push(f.clone());
    }
    parts.join(" · ")
}

fn table(
    frame: &mut Frame,
    area: Rect,
    app: &App,
    rows: &[HistoryRow],
    selected: usize,
    title: String,
) {
    let t = &app.theme;
    let wide = area.width >= 110;
    let mut cols: Vec<(&str, u16)> = vec![
        ("started", 11),
        ("day", 3),
        ("trajectory", 10),
        ("trials", 6),
        ("status", if wide { 20 } else { 19 }),
        ("model", 9),
    ];
    if wide {
        cols.extend([("ctrl", 7), ("new-day check", 20)]);
    }
    cols.push(("final°", 6));
    if wide {
        cols.push(("best°", 6));
    }
    cols.push(("stim s", 6));
    // Keep the highlighted row in view.
    let visible = area.height.saturating_sub(3) as usize;
    let skip = selected.saturating_sub(visible.saturating_sub(1));
    let body = rows.iter().enumerate().skip(skip).map(|(i, r)| {
        let mut cells = vec![
            r.started.get(5..16).unwrap_or(&r.started).replace('T', " "),
            r.programme_day.to_string(),
            r.trajectory.clone(),
            format!("{}/{}", r.trials_completed, r.trials_planned),
            status(r),
            r.model.map_or("-".into(), |m| m.to_string()),
        ];
        if wide {
            cells.push(r.controller.clone());
            cells.push(crate::headless::records_cmd::day_check_cell(
                r.day_check.as_ref(),
            ));
        }
        cells.push(opt(r.final_rmse_deg, 2));
        if wide {
            cells.push(opt(r.best_rmse_deg, 2));
        }
        cells.push(format!("{:.1}", r.dose.stimulation_s));
        let row = Row::new(cells);
        if i == selected {
            row.style(t.selected().add_modifier(Modifier::BOLD))
        } else if r.status != RecordStatus::Completed {
            row.style(t.warn())
        } else {
            row
        }
    });
    let widths: Vec<Constraint> = cols.iter().map(|c| Constraint::Length(c.1)).collect();
    let table = Table::new(body, widths)
        .header(Row::new(cols.iter().map(|c| c.0)).style(t.bold()))
        .block(Block::bordered().title(Span::styled(title, t.title())));
    frame.render_widget(table, area);
}

/// Final RMSE of each session against its day of the programme (sessions that ran a
/// trial), oldest to newest.
fn error_chart(frame: &mut Frame, area: Rect, app: &App, rows: &[HistoryRow]) {
    let t = &app.theme;
    let pts: Vec<(f64, f64)> = rows
        .iter()
        .rev()
        .filter_map(|r| Some((r.programme_day as f64, r.final_rmse_deg?)))
        .filter(|p| p.1.is_finite())
        .collect();
    let block = Block::bordered().title(Span::styled(" final error (°) by day ", t.title()));
    if pts.is_empty() {
        frame.render_widget(
            Paragraph::new(Span::styled("no session ran a trial", t.dim())).block(block),
            area,
        );
        return;
    }
    let x0 = pts.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let x1 = pts.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let (x0, x1) = if x1 - x0 < 1.0 {
        (x0 - 0.5, x0 + 0.5)
    } else {
        (x0, x1)
    };
    let y1 = pts.iter().map(|p| p.1).fold(0.0f64, f64::max).max(0.5) * 1.15;
    let line = Dataset::default()
        .marker(t.measured_marker())
        .graph_type(GraphType::Line)
        .style(t.measured())
        .data(&pts);
    let dots = Dataset::default()
        .marker(ratatui::symbols::Marker::Dot)
        .graph_type(GraphType::Scatter)
        .style(t.desired())
        .data(&pts);
    let chart = Chart::new(vec![line, dots])
        .block(block)
        .x_axis(
            Axis::default()
                .title("day")
                .bounds([x0, x1])
                .labels([format!("{x0:.0}"), format!("{x1:.0}")]),
        )
        .y_axis(
            Axis::default()
                .bounds([0.0, y1])
                .labels(["0".to_string(), format!("{y1:.1}")]),
        );
    frame.render_widget(chart, area);
}

/// Stimulation time of each session (the dose), oldest to newest, labelled by day; as
/// many of the newest as fit.
fn dose_chart(frame: &mut Frame, area: Rect, app: &App, rows: &[HistoryRow]) {
    let t = &app.theme;
    let bar_w: u16 = 3;
    let fit = (area.width.saturating_sub(2) / (bar_w + 1)).max(1) as usize;
    let shown: Vec<&HistoryRow> = rows.iter().take(fit).rev().collect();
    let bars: Vec<Bar> = shown
        .iter()
        .map(|r| {
            Bar::default()
                .value(r.dose.stimulation_s.round().max(0.0) as u64)
                .label(Line::from(format!("d{}", r.programme_day)))
                .style(if r.status == RecordStatus::Completed {
                    t.bar()
                } else {
                    t.warn()
                })
        })
        .collect();
    let chart = BarChart::default()
        .block(Block::bordered().title(Span::styled(" stimulation (s) per session ", t.title())))
        .bar_width(bar_w)
        .bar_gap(1)
        .data(BarGroup::default().bars(&bars));
    frame.render_widget(chart, area);
}
