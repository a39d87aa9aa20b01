//! The unassisted probe on the Session screen (docs/METHOD.md, "Probe trials"): the
//! output is off and the person follows the target on their own, so the target is what
//! the screen is for — the angle asked for and the arm's angle in big digits, both as
//! markers on one wide scale, and below them (when there is room) the trace so far.
//!
//! ```text
//! ┌ Probe (output off) · follow the target · 6.2 / 24.0 s ───────────────┐
//! │      TARGET                        ARM                               │
//! │      ▀▀█ ▀▀█ ▄▀▄                   █▀▀ ▀▀█ ▄▀▄                        │
//! │       big digits                    big digits                       │
//! │  0°  ▕·········██████····························▏ 60°                 │
//! │      ▕··················▲▲▲······················▏                    │
//! └──────────────────────────────────────────────────────────────────────┘
//! ┌ target and arm (°) ──────────────────────────────────────────────────┐
//! │ chart                                                                │
//! └──────────────────────────────────────────────────────────────────────┘
//! ```

use super::bigtext;
use super::chart::{self, ChartData};
use crate::tui::app::{App, ProbeView};
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, LegendPosition, Paragraph};

/// Rows of the big panel: title border, labels, three digit rows, gap, two scale rows,
/// the note, bottom border.
pub const BIG_H: u16 = 10;

/// Whether the Session screen shows the probe: while it runs, and after it until the
/// session moves on (a probe on its own, or before a calibration or trial starts).
pub fn showing(app: &App) -> bool {
    let s = &app.session;
    s.probe.as_ref().is_some_and(|p| {
        p.running()
            || (!s.running()
                && !s.calibration.running()
                && !s.day_check_running
                && (p.when == Some(crate::session::probe::ProbeWhen::Alone)
                    || (s.history.is_empty() && s.current.measured_deg.is_empty())))
    })
}

/// Marker row: `width` cells of a scale from 0 to `top` (°) with `mark` (3 cells)
/// centred on `deg`.
fn scale_row(width: usize, top: f64, deg: f64, mark: char, fill: char) -> String {
    let w = width.max(3);
    let x = ((deg.max(0.0) / top.max(1.0)) * (w - 1) as f64).round() as usize;
    let x = x.min(w - 1);
    (0..w)
        .map(|i| if i + 1 >= x && i <= x + 1 { mark } else { fill })
        .collect()
}

pub fn render(frame: &mut Frame, area: Rect, app: &App, p: &ProbeView) {
    let t = &app.theme;
    let s = &app.session;
    let ts = s.sample_period_s;
    let len_s = p.desired_deg.len() as f64 * ts;
    let now_s = p.k as f64 * ts;
    let title = match &p.metrics {
        None => format!(" Probe (output off) · follow the target · {now_s:.1} / {len_s:.1} s "),
        Some(_) => " Probe (output off) · done ".to_string(),
    };
    let big_h = BIG_H.min(area.height);
    let [big_a, chart_a] =
        Layout::vertical([Constraint::Length(big_h), Constraint::Min(0)]).areas(area);
    let block = Block::bordered()
        .title(Span::styled(title, t.title()))
        .border_style(t.border());
    let inner = block.inner(big_a);
    frame.render_widget(block, big_a);

    let top = p
        .desired_deg
        .iter()
        .cloned()
        .fold(10.0f64, f64::max)
        .max(p.angle_deg)
        + 5.0;
    let (target, arm) = if p.running() && p.k > 0 {
        (p.target_deg, p.angle_deg)
    } else if p.running() {
        (p.desired_deg.first().copied().unwrap_or(0.0), p.angle_deg)
    } else {
        (p.target_deg, p.angle_deg)
    };
    let num = |v: f64| format!("{:.0}°", v);
    let (bt, ba) = (bigtext::big(&num(target)), bigtext::big(&num(arm)));
    let half = (inner.width / 2) as usize;
    let left = |text: &str| {
        let text = format!("  {text}");
        let n = text.chars().count();
        format!("{text}{}", " ".repeat(half.saturating_sub(n).max(2)))
    };
    let mut lines = vec![Line::from(vec![
        Span::styled(left("TARGET"), t.desired()),
        Span::styled("YOUR ARM", t.measured()),
    ])];
    for r in 0..3 {
        lines.push(Line::from(vec![
            Span::styled(left(&bt[r]), t.desired()),
            Span::styled(ba[r].clone(), t.measured()),
        ]));
    }
    let lo = "  0° ▕";
    let hi = format!("▏ {top:.0}°");
    let w = (inner.width as usize).saturating_sub(lo.chars().count() + hi.chars().count());
    lines.push(Line::from(""));
    lines.push(Line::from(vec![
        Span::raw(lo),
        Span::styled(scale_row(w, top, target, '█', '·'), t.desired()),
        Span::raw(hi.clone()),
    ]));
    lines.push(Line::from(vec![
        Span::raw("     ▕"),
        Span::styled(scale_row(w, top, arm, '▲', ' '), t.measured()),
        Span::raw("▏"),
    ]));
    let note = match &p.metrics {
        Some(m) => Line::from(vec![
            Span::styled(
                format!(
                    "  RMSE {:.1}° · max |e| {:.1}° · {}",
                    m.rmse_deg,
                    m.max_abs_error_deg,
                    p.when.map_or("probe.csv", |w| w.file())
                ),
                t.bold(),
            ),
            Span::styled(
                if p.when == Some(crate::session::probe::ProbeWhen::Alone) {
                    " · u again"
                } else {
                    ""
                },
                t.dim(),
            ),
        ]),
        None => Line::from(Span::styled(
            "  no stimulation: move your arm to the target block",
            t.dim(),
        )),
    };
    lines.push(note);
    frame.render_widget(Paragraph::new(lines), inner);

    if chart_a.height >= 6 {
        let desired: Vec<(f64, f64)> = p
            .desired_deg
            .iter()
            .enumerate()
            .map(|(k, &d)| ((k + 1) as f64 * ts, d))
            .collect();
        let buckets = (chart_a.width as usize * 2).max(16);
        let desired = chart::decimate(&desired, len_s, buckets);
        let measured = chart::decimate(&p.measured_deg, len_s, buckets);
        chart::render(
            frame,
            chart_a,
            app,
            ChartData {
                title: Line::from(Span::styled(" target and arm (°) ", t.title())),
                desired: &desired,
                measured: &measured,
                previous: None,
                previous_name: "",
                desired_name: "target",
                guard: None,
                x_max: len_s.max(1.0),
                legend: LegendPosition::TopRight,
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::scale_row;

    #[test]
    fn the_marker_sits_where_the_angle_is_on_the_scale() {
        let r = scale_row(21, 40.0, 20.0, '█', '·');
        assert_eq!(r.chars().count(), 21);
        assert_eq!(r.chars().position(|c| c == '█'), Some(9));
        let end = scale_row(21, 40.0, 99.0, '█', '·');
        assert!(end.ends_with("██"));
    }
}
