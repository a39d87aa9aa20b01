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
    /// Trial length (s): the x axis.
    pub x_max: f64,
}

fn y_range(d: &ChartData) -> (f64, f64) {
    let mut lo = 0.0f64;
    let mut hi = 10.0f64;
    let all = d
        .desired
        .iter()
        .chain(d.measured)
        .chain(d.previous.unwrap_or(&[]));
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

pub fn render(frame: &mut Frame, area: Rect, app: &App, d: ChartData) {
    let t = &app.theme;
    let (lo, hi) = y_range(&d);
    let x_max = if d.x_max > 0.0 { d.x_max } else { 1.0 };
    let mut sets = Vec::with_capacity(3);
    if let Some(p) = d.previous {
        sets.push(
            Dataset::default()
                .name(d.previous_name.to_string())
                .marker(t.previous_marker())
                .graph_type(GraphType::Scatter)
                .style(t.previous())
                .data(p),
        );
    }
    sets.push(
        Dataset::default()
            .name("desired")
            .marker(t.desired_marker())
            .graph_type(GraphType::Line)
            .style(t.desired())
            .data(d.desired),
    );
    sets.push(
        Dataset::default()
            .name("measured")
            .marker(t.measured_marker())
            .graph_type(GraphType::Line)
            .style(t.measured())
            .data(d.measured),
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
        .legend_position(Some(LegendPosition::TopRight))
        .hidden_legend_constraints((Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)));
    frame.render_widget(chart, area);
}
