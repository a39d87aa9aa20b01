//! Model screen: pretraining / loading progress, e_MSE per recursion, NN vs polynomial.

use super::hbar;
use crate::tui::app::App;
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph, Row, Table, Wrap};

pub const SIDE_W: u16 = 36;

/// ```text
/// ┌ Model ─────────────────────────┐┌ IRC: NN vs polynomial ┐
/// │ source, stage, progress        ││ name   e_MSE   chosen │
/// │ e_MSE per recursion (bars)     ││                       │
/// └────────────────────────────────┘└───────────────────────┘
/// ```
/// The calibration to the person (docs/METHOD.md): the fit and its cost in stimulation
/// time once done, else whether the session will run one.
fn calibration_lines(app: &App) -> Vec<Line<'static>> {
    let t = &app.theme;
    let m = &app.model;
    let mut v = Vec::new();
    if let Some(c) = &m.calibration {
        v.push(Line::from(""));
        v.push(Line::from(Span::styled(
            "calibrated to this person",
            t.bold(),
        )));
        // The fit on the calibration data: the prior as it came → the fitted model.
        v.push(Line::from(format!(
            "e_MSE {:.2e} → {:.2e} rad²",
            c.prior_e_mse_rad2, c.e_mse_rad2
        )));
        v.push(Line::from(format!(
            "cost {:.1} s of stimulation",
            c.stimulation_s
        )));
        v.push(Line::from(Span::styled(
            "next session skips calibration",
            t.ok(),
        )));
    } else if m.ready && m.calibrates {
        v.push(Line::from(""));
        v.push(Line::from(Span::styled(
            "the session calibrates first",
            t.bold(),
        )));
        v.push(Line::from(Span::styled(
            "(a slow guarded ramp fits the model to this arm)",
            t.dim(),
        )));
    }
    v
}

pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let m = &app.model;
    let [left, side] =
        Layout::horizontal([Constraint::Min(20), Constraint::Length(SIDE_W)]).areas(area);
    let w = left.width.saturating_sub(24) as usize;
    let mut lines = vec![
        Line::from(vec![
            Span::raw("source: "),
            Span::styled(
                if m.source.is_empty() {
                    "—".to_string()
                } else {
                    m.source.clone()
                },
                t.bold(),
            ),
        ]),
        Line::from(format!("stage: {}", m.stage)),
    ];
    if let Some(w) = &m.warning {
        lines.push(Line::from(Span::styled(format!("⚠ {w}"), t.warn())));
    }
    match m.progress {
        Some(p) => lines.push(Line::from(format!("{} {:.0} %", hbar(p, w), p * 100.0))),
        None if m.ready => lines.push(Line::from(Span::styled(
            "✓ model ready — Enter continues to the session",
            t.ok(),
        ))),
        None => lines.push(Line::from(
            "Enter loads the subject's model (pretrains if it has none)",
        )),
    }
    if m.ready && !m.provenance.is_empty() {
        lines.push(Line::from(Span::styled(m.provenance.clone(), t.dim())));
    }
    if let Some(c) = m.candidates.iter().find(|c| c.chosen) {
        // Fit quality of the model the session will use, in degrees as well.
        lines.push(Line::from(format!(
            "fit: test e_MSE {:.2e} rad² (RMSE {:.2}°) · {}",
            c.e_mse,
            c.e_mse.max(0.0).sqrt().to_degrees(),
            c.name
        )));
    }
    lines.extend(calibration_lines(app));
    lines.push(Line::from(""));
    lines.push(Line::from(Span::styled(
        "identification e_MSE per recursion",
        t.bold(),
    )));
    if m.ready && m.e_mse_per_recursion.is_empty() {
        lines.push(Line::from(Span::styled(
            "(shown while pretraining; a loaded model keeps its final test e_MSE)",
            t.dim(),
        )));
    }
    let max = m
        .e_mse_per_recursion
        .iter()
        .fold(1e-300f64, |a, b| a.max(*b));
    let room = (left.height as usize).saturating_sub(lines.len() + 2);
    let skip = m.e_mse_per_recursion.len().saturating_sub(room);
    for (i, e) in m.e_mse_per_recursion.iter().enumerate().skip(skip) {
        lines.push(Line::from(vec![
            Span::raw(format!("{:>3} ", i + 1)),
            Span::styled(format!("{:<w$}", hbar(e / max, w)), t.bar()),
            Span::raw(format!(" {e:.3e}")),
        ]));
    }
    frame.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: false })
            .block(Block::bordered().title(Span::styled(" Model ", t.title()))),
        left,
    );
    let rows = m.candidates.iter().map(|c| {
        let style = if c.chosen { t.ok() } else { t.text() };
        Row::new(vec![
            c.name.clone(),
            format!("{:.3e}", c.e_mse),
            if c.chosen {
                "✓".into()
            } else {
                String::new()
            },
        ])
        .style(style)
    });
    let table = Table::new(
        rows,
        [
            Constraint::Fill(1),
            Constraint::Length(10),
            Constraint::Length(2),
        ],
    )
    .header(Row::new(vec!["IRC model", "e_MSE", ""]).style(t.bold()))
    .block(Block::bordered().title(Span::styled(" NN vs polynomial ", t.title())));
    frame.render_widget(table, side);
}
