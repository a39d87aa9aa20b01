//! MSE per iteration: hand-drawn horizontal bars (×10⁻⁴ rad²), the running trial, then
//! RMSE now / best / β / model update time.

use crate::signal::IterationMetrics;
use crate::tui::app::App;
use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph};

/// MSE display scale: values shown ×10⁻⁴ rad².
pub const MSE_SCALE: f64 = 1e4;

/// What the bars panel shows.
pub struct BarsData<'a> {
    pub metrics: &'a [IterationMetrics],
    /// (iteration, MSE so far) of the running trial.
    pub running: Option<(usize, f64)>,
    /// Highlight this iteration (replay).
    pub highlight: Option<usize>,
    /// Extra lines under the bars.
    pub extra: Vec<Line<'a>>,
}

pub fn render(frame: &mut Frame, area: Rect, app: &App, data: BarsData) {
    let t = &app.theme;
    let block = Block::bordered().title(Span::styled(" MSE per iteration ", t.title()));
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let w = inner.width as usize;
    let mut rows: Vec<(usize, f64, bool)> = data
        .metrics
        .iter()
        .map(|m| (m.iteration, m.mse_rad2, false))
        .collect();
    if let Some((it, mse)) = data.running {
        rows.push((it, mse, true));
    }
    let max = rows.iter().fold(0.0f64, |m, r| m.max(r.1)).max(1e-12);
    let extra_h = data.extra.len() + 1;
    let room = (inner.height as usize).saturating_sub(extra_h).max(1);
    let skip = rows.len().saturating_sub(room);
    let mut lines = Vec::new();
    for &(it, mse, running) in &rows[skip..] {
        let value = format!(" {:.1}{}", mse * MSE_SCALE, if running { " …" } else { "" });
        let bar_w = w.saturating_sub(3 + value.chars().count());
        let style = if running || data.highlight == Some(it) {
            t.bar_current()
        } else {
            t.bar()
        };
        lines.push(Line::from(vec![
            Span::raw(format!("{it:>2} ")),
            Span::styled(super::hbar(mse / max, bar_w), style),
            Span::raw(value),
        ]));
    }
    if rows.is_empty() {
        lines.push(Line::from(Span::styled("no trial yet", t.dim())));
    }
    lines.push(Line::from(Span::styled("×10⁻⁴ rad²", t.dim())));
    lines.extend(data.extra);
    frame.render_widget(Paragraph::new(lines), inner);
}
