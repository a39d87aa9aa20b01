//! Angle chart: desired, measured (this trial) and the previous trial (faded), in degrees
//! over trial time. Series differ by marker as well as colour (readable without colour).

use crate::tui::app::App;
use ratatui::Frame;
use ratatui::layout::{Constraint, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, LegendPosition};

pub struct ChartData<'a> {
    pub title: Line<'a>,
    pub desired: &'a [(f64, f64)],
    pub measured: &'a [(f64, f64)],
    pub previous: Option<&'a [(f64, f64)]>,
    pub previous_name: &'a str,
    /// Legend name of `desired` ("desired", "desired peak").
    pub desired_name: &'a str,
    /// The overshoot guard's ceiling (°): a line across the chart, if shown.
    pub guard: Option<f64>,
    /// Trial length (s): the x axis.
    pub x_max: f64,
    /// Where the legend goes (top right unless the data lies there).
    pub legend: LegendPosition,
}

fn y_range(d: &ChartData) -> (f64, f64) {
    let mut lo = 0.0f64;
    let mut hi = 10.0f64;
    // Room above the guard line, so it is not drawn on the chart's border.
    let guard_top = d.guard.map(|g| (0.0, g + 1.0));
    let all = d
        .desired
        .iter()
        .chain(d.measured)
        .chain(d.previous.unwrap_or(&[]))
        .chain(&guard_top);
    for &(_, y) in all {
        if y.is_finite() {
            lo = lo.min(y);
            hi = hi.max(y);
        }
    }
    // Sensor noise around full extension does not open a negative band.
    let lo = if lo > -2.0 {
        0.0
    } else {
        (lo / 10.0).floor() * 10.0
    };
    let hi = (hi / 10.0).ceil() * 10.0;
    (lo, if hi - lo < 10.0 { lo + 10.0 } else { hi })
}

/// Reduce a series to at most two points (min and max, in time order) per x bucket, so
/// drawing cost follows the screen width, not the trial length (2400 samples).
pub fn decimate(data: &[(f64, f64)], x_max: f64, buckets: usize) -> Vec<(f64, f64)> {
    if data.len() <= 2 * buckets || buckets == 0 {
        return data.to_vec();
    }
    let mut out = Vec::with_capacity(2 * buckets + 2);
    let scale = buckets as f64 / x_max;
    // (bucket, lowest point, highest point)
    type Bucket = (usize, (f64, f64), (f64, f64));
    let mut cur: Option<Bucket> = None;
    let flush = |out: &mut Vec<(f64, f64)>, lo: (f64, f64), hi: (f64, f64)| {
        if lo.0 <= hi.0 {
            out.push(lo);
            if hi != lo {
                out.push(hi);
            }
        } else {
            out.push(hi);
            out.push(lo);
        }
    };
    for &p in data {
        let b = (p.0 * scale).max(0.0) as usize;
        match &mut cur {
            Some((cb, lo, hi)) if *cb == b => {
                if p.1 < lo.1 {
                    *lo = p;
                }
                if p.1 > hi.1 {
                    *hi = p;
                }
            }
            _ => {
                if let Some((_, lo, hi)) = cur.take() {
                    flush(&mut out, lo, hi);
                }
                cur = Some((b, p, p));
            }
        }
    }
    if let Some((_, lo, hi)) = cur {
        flush(&mut out, lo, hi);
    }
    out
}

pub fn render(frame: &mut Frame, area: Rect, app: &App, d: ChartData) {
    let t = &app.theme;
    let (lo, hi) = y_range(&d);
    let x_max = if d.x_max > 0.0 { d.x_max } else { 1.0 };
    // Two sub-columns per cell (Braille); buckets per sub-column.
    let buckets = 2 * area.width as usize;
    let desired = decimate(d.desired, x_max, buckets);
    let measured = decimate(d.measured, x_max, buckets);
    let previous = d.previous.map(|p| decimate(p, x_max, buckets));
    let mut sets = Vec::with_capacity(4);
    if let Some(p) = &previous {
        sets.push(
            Dataset::default()
                .name(d.previous_name.to_string())
                .marker(t.previous_marker())
                .graph_type(GraphType::Scatter)
                .style(t.previous())
                .data(p),
        );
    }
    let guard = d.guard.map(|g| [(0.0, g), (x_max, g)]);
    if let Some(g) = &guard {
        sets.push(
            Dataset::default()
                .name("guard")
                .marker(t.guard_marker())
                .graph_type(GraphType::Line)
                .style(t.warn())
                .data(g),
        );
    }
    sets.push(
        Dataset::default()
            .name(d.desired_name.to_string())
            .marker(t.desired_marker())
            .graph_type(GraphType::Line)
            .style(t.desired())
            .data(&desired),
    );
    sets.push(
        Dataset::default()
            .name("measured")
            .marker(t.measured_marker())
            .graph_type(GraphType::Line)
            .style(t.measured())
            .data(&measured),
    );
    let mid = (lo + hi) / 2.0;
    let chart = Chart::new(sets)
        .block(Block::bordered().title(d.title))
        .x_axis(
            Axis::default()
                .bounds([0.0, x_max])
                .labels(vec![
                    Span::raw("0"),
                    Span::raw(format!("{:.0}", x_max / 2.0)),
                    Span::raw(format!("{x_max:.0} s")),
                ])
                .style(t.dim()),
        )
        .y_axis(
            Axis::default()
                .bounds([lo, hi])
                .labels(vec![
                    Span::raw(format!("{lo:.0}°")),
                    Span::raw(format!("{mid:.0}°")),
                    Span::raw(format!("{hi:.0}°")),
                ])
                .style(t.dim()),
        )
        .legend_position(Some(d.legend))
        .hidden_legend_constraints((Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)));
    frame.render_widget(chart, area);
}

#[cfg(test)]
mod tests {
    use super::decimate;

    #[test]
    fn decimate_keeps_extremes_and_order() {
        let data: Vec<(f64, f64)> = (0..2400)
            .map(|k| (k as f64 * 0.01, (k as f64 * 0.01).sin()))
            .collect();
        let d = decimate(&data, 24.0, 100);
        assert!(d.len() <= 200, "{}", d.len());
        assert!(d.windows(2).all(|w| w[0].0 <= w[1].0));
        let max = d.iter().fold(f64::MIN, |m, p| m.max(p.1));
        assert!((max - 1.0).abs() < 1e-4);
        assert_eq!(decimate(&data[..10], 24.0, 100).len(), 10);
    }
}
