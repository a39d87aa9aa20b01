//! Electrode check (docs/DESIGN.md): angle and pulse width during the ramp, threshold,
//! response gain, verdict and advice.

use super::pulse;
use crate::session::electrode_check::CheckConfig;
use crate::tui::app::{App, RampPhase, Verdict};
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::Style;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, Paragraph, Wrap};

pub const SIDE_W: u16 = 34;

/// ```text
/// ┌ Angle during the ramp ──────┐┌ Check ───────────┐
/// │ angle (°)                   ││ phase, pw, cap   │
/// ├ Pulse width ────────────────┤│ threshold, gain  │
/// │ pw (µs)                     ││ verdict, advice  │
/// └─────────────────────────────┘└──────────────────┘
///  pulse width ▕███░░░░▏ 40 / 600 µs
/// ```
pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let e = &app.electrodes;
    let [left, side] =
        Layout::horizontal([Constraint::Min(20), Constraint::Length(SIDE_W)]).areas(area);
    let [angle_a, pw_a, gauge_a] = Layout::vertical([
        Constraint::Fill(3),
        Constraint::Fill(2),
        Constraint::Length(1),
    ])
    .areas(left);
    let t_max = e
        .angle_deg
        .last()
        .map(|p| p.0)
        .unwrap_or(0.0)
        .max(2.0 * e.cap_us / e.ramp_us_per_s.max(1.0));
    small_chart(
        frame,
        angle_a,
        " Angle during the ramp (°) ",
        &e.angle_deg,
        t_max,
        t.measured(),
        app,
    );
    small_chart(
        frame,
        pw_a,
        " Pulse width (µs) ",
        &e.pw_us,
        t_max,
        t.gauge(),
        app,
    );
    // The gauge shows what is delivered now: the ramp's width while it ramps, 0 once it
    // is done or stopped (the last sample must not outlive the output).
    let ramping = matches!(e.phase, RampPhase::RampUp | RampPhase::RampDown);
    let pw_now = if ramping && app.stopped.is_none() {
        e.pw_us.last().map(|p| p.1).unwrap_or(0.0)
    } else {
        0.0
    };
    pulse::render(frame, gauge_a, app, pw_now, " pulse width");

    let phase = match e.phase {
        RampPhase::Ready => "ready — Enter starts the ramp".into(),
        RampPhase::WaitingForRelax => crate::session::engine::relax_message(e.relax_deg),
        RampPhase::RampUp => "ramping up".into(),
        RampPhase::RampDown => "ramping down".into(),
        RampPhase::Done => "done".into(),
    };
    let mut lines = vec![
        Line::from("Arm relaxed, resting."),
        Line::from(format!("phase: {phase}")),
        Line::from(format!(
            "ramp {:.0} µs/s · cap {:.0} µs",
            e.ramp_us_per_s, e.cap_us
        )),
        Line::from(""),
    ];
    if let Some(w) = &e.device_warning {
        lines.push(Line::from(Span::styled(format!("⚠ {w}"), t.warn())));
        lines.push(Line::from(""));
    }
    if e.result.is_none() {
        // What the operator watches and when the ramp ends by itself.
        let c = CheckConfig::default();
        lines.push(Line::from(Span::styled("watch for", t.bold())));
        lines.push(Line::from(
            "a twitch under the electrodes, then the forearm lifting",
        ));
        lines.push(Line::from(format!(
            "the ramp stops by itself at a {:.0}° rise or {:.0} µs past the twitch, at {:.0}°, or at the cap",
            c.probe_rise_deg, c.probe_above_us, e.max_angle_deg
        )));
        lines.push(Line::from(Span::styled(
            "Space stops at once: pain, discomfort, the arm moving too far",
            t.warn(),
        )));
    }
    if let Some(r) = &e.result {
        lines.push(Line::from(match r.threshold_us {
            Some(th) => format!("motor threshold {th:.0} µs"),
            None => "no threshold below the cap".into(),
        }));
        if let Some(g) = r.gain_deg_per_100us {
            lines.push(Line::from(format!("gain {g:.1}° / 100 µs")));
        }
        let style = match r.verdict {
            Verdict::Good => t.ok(),
            Verdict::Weak => t.warn(),
            Verdict::NoResponse => t.bad(),
        };
        lines.push(Line::from(vec![
            Span::raw("verdict: "),
            Span::styled(r.verdict.label(), style),
        ]));
        for a in &r.advice {
            lines.push(Line::from(format!("• {a}")));
        }
        if let Some(h) = &r.history {
            lines.push(Line::from(Span::styled(h.clone(), t.warn())));
        }
        lines.push(Line::from(""));
        lines.push(Line::from(Span::styled(
            "Enter continues · r checks again",
            t.dim(),
        )));
    }
    frame.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(Block::bordered().title(Span::styled(" Electrode check ", t.title()))),
        side,
    );
}

fn small_chart(
    frame: &mut Frame,
    area: Rect,
    title: &str,
    data: &[(f64, f64)],
    t_max: f64,
    style: Style,
    app: &App,
) {
    let t = &app.theme;
    let hi = data.iter().fold(1.0f64, |m, p| m.max(p.1));
    let lo = data.iter().fold(0.0f64, |m, p| m.min(p.1));
    let chart = Chart::new(vec![
        Dataset::default()
            .marker(t.measured_marker())
            .graph_type(GraphType::Line)
            .style(style)
            .data(data),
    ])
    .block(Block::bordered().title(Span::styled(title.to_string(), t.title())))
    .x_axis(
        Axis::default()
            .bounds([0.0, t_max.max(1.0)])
            .labels(vec![Span::raw("0"), Span::raw(format!("{t_max:.0} s"))])
            .style(t.dim()),
    )
    .y_axis(
        Axis::default()
            .bounds([lo, hi * 1.1])
            .labels(vec![
                Span::raw(format!("{lo:.0}")),
                Span::raw(format!("{:.0}", hi * 1.1)),
            ])
            .style(t.dim()),
    );
    frame.render_widget(chart, area);
}
