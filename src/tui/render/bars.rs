//! Tracking error per trial: hand-drawn horizontal bars of the finished trials' RMSE (°),
//! the running trial's value so far, then best / learning step / model update lines.

use crate::signal::IterationMetrics;
use crate::tui::app::App;
use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph, Wrap};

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
    let block = Block::bordered().title(Span::styled(" RMSE per trial (°) ", t.title()));
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let w = inner.width as usize;
    // Finished trials only set the scale: RMSE (square root of the MSE) keeps later,
    // smaller trials visible, and the live trial is a number "so far", not a bar.
    let max = data
        .metrics
        .iter()
        .fold(0.0f64, |m, r| m.max(r.rmse_deg))
        .max(1e-9);
    let extra_h = data.extra.len() + 1 + usize::from(data.running.is_some());
    let room = (inner.height as usize).saturating_sub(extra_h).max(1);
    let skip = data.metrics.len().saturating_sub(room);
    let mut lines = Vec::new();
    for m in &data.metrics[skip..] {
        let value = format!(" {:.1}", m.rmse_deg);
        let bar_w = w.saturating_sub(3 + value.chars().count());
        let style = if data.highlight == Some(m.iteration) {
            t.bar_current()
        } else {
            t.bar()
        };
        lines.push(Line::from(vec![
            Span::raw(format!("{:>2} ", m.iteration)),
            Span::styled(super::hbar(m.rmse_deg / max, bar_w), style),
            Span::raw(value),
        ]));
    }
    if let Some((it, mse)) = data.running {
        lines.push(Line::from(Span::styled(
            format!("{it:>2} so far {:.1}°", mse.sqrt().to_degrees()),
            t.bar_current(),
        )));
    } else if data.metrics.is_empty() {
        lines.push(Line::from(Span::styled("no trial yet", t.dim())));
    }
    lines.push(Line::from(Span::styled("° RMSE, lower = better", t.dim())));
    lines.extend(data.extra);
    frame.render_widget(Paragraph::new(lines).wrap(Wrap { trim: false }), inner);
}
