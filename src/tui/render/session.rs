//! Session screen (docs/DESIGN.md): live angle vs desired, pulse width, MSE bars, rest
//! countdown, controller and model update; before trial 1 the calibration trial's angle
//! against its desired peak and the guard's ceiling, its text in the side panel.

use super::bars::{self, BarsData};
use super::chart::{self, ChartData};
use super::{bigtext, centered, pulse};
use crate::session::fatigue::{FatigueFinding, FatigueSign};
use crate::tui::app::{App, PlanSummary, SessionPhase};
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Clear, LegendPosition, Paragraph, Sparkline};

/// Side panel (MSE bars) width below / from 100 columns.
pub const SIDE_W_NARROW: u16 = 26;
pub const SIDE_W_WIDE: u16 = 34;
/// Pulse gauge rows; the pulse-width trace is added from this body height on.
pub const PULSE_H: u16 = 1;
pub const TRACE_H: u16 = 5;
pub const TRACE_FROM_BODY_H: u16 = 30;
/// Most rows the fatigue note under the chart takes (finding and advice).
pub const FATIGUE_MAX_H: u16 = 4;

/// ```text
/// ┌ Iteration k/N · trial t / T s · controller ────┐┌ RMSE per trial (°) ┐
/// │ chart: desired, measured, previous (faded)      ││ 1 ██████ 14.0      │
/// │            (rest: big countdown over it)        ││ 2 ██ 7.7           │
/// └─────────────────────────────────────────────────┘│ 3 so far 2.7°      │
///  pulse width ▕█████░░░░░▏ 312 / 600 µs             │ session, best, β,  │
///                                                    │ model update       │
/// ┌ pulse width this trial (tall terminals) ────────┐│                   │
/// └─────────────────────────────────────────────────┘└───────────────────┘
/// ```
pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let s = &app.session;
    // An unassisted probe: the target, large, is what the person needs to see.
    if let Some(p) = s.probe.as_ref().filter(|_| super::probe::showing(app)) {
        super::probe::render(frame, area, app, p);
        return;
    }
    let side_w = if area.width >= 100 {
        SIDE_W_WIDE
    } else {
        SIDE_W_NARROW
    };
    let [left, side] =
        Layout::horizontal([Constraint::Min(20), Constraint::Length(side_w)]).areas(area);
    let trace_h = if area.height >= TRACE_FROM_BODY_H {
        TRACE_H
    } else {
        0
    };
    let note_h = s
        .fatigue
        .as_ref()
        .map_or(0, |f| fatigue_rows(f, left.width));
    let [chart_a, note_a, pulse_a, trace_a] = Layout::vertical([
        Constraint::Min(3),
        Constraint::Length(note_h),
        Constraint::Length(PULSE_H),
        Constraint::Length(trace_h),
    ])
    .areas(left);
    if let Some(f) = &s.fatigue {
        fatigue_note(frame, note_a, app, f);
    }

    let narrow = area.width < 100;
    let it = if narrow { "It." } else { "Iteration" };
    let mut title = vec![Span::styled(
        format!(" {it} {}/{} ", s.iteration, s.iterations),
        t.title(),
    )];
    match s.phase {
        SessionPhase::NotStarted if s.calibration.running() && s.day_check_running => {
            title = vec![Span::styled(" New-day check — trial 1 follows ", t.title())]
        }
        SessionPhase::NotStarted if s.calibration.running() => {
            title = vec![Span::styled(" Calibration — trial 1 follows ", t.title())]
        }
        SessionPhase::NotStarted => {
            title = vec![Span::styled(" Session — Enter starts ", t.title())]
        }
        SessionPhase::Trial => title.push(Span::raw(format!(
            "· {}{:.1} / {:.1} s ",
            if narrow { "" } else { "trial " },
            s.trial_time_s(),
            s.trial_len_s()
        ))),
        // The rest after the calibration: no trial has run yet (no "It. 0/0").
        SessionPhase::Rest { remaining_s } if s.iteration == 0 => {
            let head = match (&s.calibration.report, &s.day_check) {
                (None, Some(c)) => format!(" New-day check: {} — trial 1 follows ", c.decision),
                _ => " Calibrated — trial 1 follows ".to_string(),
            };
            title = vec![
                Span::styled(head, t.title()),
                Span::raw(format!("· rest {remaining_s:.0} s ")),
            ]
        }
        SessionPhase::Rest { remaining_s } => {
            title.push(Span::raw(format!("· rest {remaining_s:.0} s ")))
        }
        SessionPhase::Paused => title.push(Span::styled("· PAUSED, p resumes ", t.warn())),
        SessionPhase::Finished { completed } => title.push(Span::raw(if completed {
            "· finished "
        } else {
            "· ended early "
        })),
    }
    if let Some(deg) = s.waiting_for_relax_deg {
        title.push(Span::styled(
            format!("· {} ", crate::session::engine::relax_message(deg)),
            t.warn(),
        ));
    }
    // Before the start the panel names the controller (the profile's); after it, the
    // title names what runs.
    let panel_names_it = s.phase == SessionPhase::NotStarted && s.plan.is_some();
    let pausing = s.pause_requested && s.phase != SessionPhase::Paused;
    // At 80 columns the pause note takes the controller's place (the start screen and
    // the Summary name it): the title is never cut.
    if !(s.controller.is_empty() || panel_names_it || pausing && narrow) {
        title.push(Span::raw(format!("· {} ", s.controller)));
    }
    if pausing {
        title.push(Span::styled("· PAUSE AFTER TRIAL ", t.warn()));
    }
    let cal = calibration_chart(s);
    chart::render(
        frame,
        chart_a,
        app,
        match &cal {
            Some(c) => ChartData {
                title: Line::from(title),
                desired: &c.peak,
                measured: &s.calibration.trace.angle_deg,
                previous: None,
                previous_name: "",
                desired_name: "desired peak",
                guard: c.guard_deg,
                x_max: c.x_max,
                // The ramp starts at rest (bottom left) and ends near the peak.
                legend: LegendPosition::TopLeft,
            },
            None => ChartData {
                title: Line::from(title),
                desired: &s.current.desired_deg,
                measured: &s.current.measured_deg,
                previous: s.previous.as_ref().map(|p| p.measured_deg.as_slice()),
                previous_name: "previous",
                desired_name: "desired",
                guard: None,
                x_max: s.trial_len_s(),
                legend: LegendPosition::TopRight,
            },
        },
    );
    if let SessionPhase::Rest { remaining_s } = s.phase {
        countdown(frame, chart_a, app, remaining_s);
    }
    if s.phase == SessionPhase::Paused {
        paused(frame, chart_a, app, s.iteration);
    }
    // While the calibration runs its panel takes the side (below), not the chart.
    let calibrating = s.phase == SessionPhase::NotStarted && s.calibration.running();
    if s.phase == SessionPhase::NotStarted
        && !calibrating
        && let Some(plan) = &s.plan
    {
        start_panel(frame, chart_a, app, plan);
    }
    pulse::render(frame, pulse_a, app, s.pulse_width_us, " pulse width");
    if trace_h > 0 {
        let max = app.status.max_pw_us.max(1.0) as u64;
        let w = trace_a.width.saturating_sub(2) as usize;
        let (data, name) = match &cal {
            Some(c) => (
                downsample_t(&s.calibration.trace.pw_us, c.x_max, w),
                " pulse width, calibration (µs) ",
            ),
            None => (
                downsample(&s.current.pw_us, s.samples.max(1), w),
                " pulse width this trial (µs) ",
            ),
        };
        frame.render_widget(
            Sparkline::default()
                .block(Block::bordered().title(name))
                .data(&data)
                .max(max)
                .style(t.gauge()),
            trace_a,
        );
    }

    let mut extra = Vec::new();
    if s.running_mse().is_none()
        && let Some(m) = s.metrics.last()
    {
        extra.push(Line::from(format!("last RMSE {:.1}°", m.rmse_deg)));
    }
    if let Some(p) = session_progress(s) {
        extra.push(Line::from(p));
    }
    if let Some(b) = s.beta {
        // β scales the model-based update (1 = the full step the model suggests).
        extra.push(Line::from(format!("learning step β {b:.2}")));
    }
    if let Some(b) = s
        .metrics
        .iter()
        .min_by(|a, b| a.rmse_deg.total_cmp(&b.rmse_deg))
    {
        extra.push(Line::from(format!(
            "best {:.1}° (it. {})",
            b.rmse_deg, b.iteration
        )));
    }
    if let Some(ms) = s.update_ms {
        extra.push(Line::from(format!("model update {ms:.0} ms")));
    }
    if let Some(r) = &s.calibration.report {
        // The calibration before trial 1: its fit and what it cost in stimulation.
        extra.push(Line::from(Span::styled(
            format!(
                "calibrated {:.0} s stim, e_MSE {} → {}",
                r.fit.stimulation_s,
                sci(r.fit.prior_e_mse_rad2),
                sci(r.fit.e_mse_rad2)
            ),
            t.dim(),
        )));
        if let Some(p) = &r.reach_probe {
            // The short probe after a ramp that stalled with width left.
            extra.push(Line::from(Span::styled(
                format!("reach probe {:.1}° at {:.0} µs", p.reached_deg, p.top_us),
                t.dim(),
            )));
        }
    }
    if let Some(c) = &s.day_check {
        // The new-day check: the arm today against the saved model.
        let text = if c.decision == crate::session::day_check::DayDecision::SameDay {
            "new day: checked today, reused".to_string()
        } else {
            format!(
                "new day: {} (thr. {}, gain {})",
                c.decision,
                pct(c.threshold_shift),
                pct(c.gain_shift)
            )
        };
        extra.push(Line::from(Span::styled(text, t.dim())));
    }
    if let Some(c) = &s.rest_change {
        // The rests follow the muscle (docs/METHOD.md, "Rest adaptation").
        extra.push(Line::from(Span::styled(
            format!("rests now {:.0} s (tiring)", c.to_s),
            t.warn(),
        )));
    }
    if !s.update_note.is_empty() {
        extra.push(Line::from(Span::styled(s.update_note.clone(), t.dim())));
    }
    bars::render(
        frame,
        side,
        app,
        BarsData {
            metrics: &s.metrics,
            running: s
                .running_mse()
                .filter(|_| s.stop.is_none())
                .map(|m| (s.iteration, m)),
            highlight: None,
            extra,
        },
    );
    if calibrating {
        calibration_panel(frame, side, app, cal.as_ref().and_then(|c| c.guard_deg));
    }
}

/// The calibration trial on the chart: its desired peak as a line, and the guard's
/// ceiling above it (desired peak + overshoot margin).
struct CalibrationChart {
    peak: Vec<(f64, f64)>,
    guard_deg: Option<f64>,
    x_max: f64,
}

/// The calibration's chart while it runs and in the rest after it (before trial 1).
fn calibration_chart(s: &crate::tui::app::SessionView) -> Option<CalibrationChart> {
    let c = &s.calibration;
    if c.trace.is_empty() || !(c.running() || s.iteration == 0) {
        return None;
    }
    // The axis grows in 10 s steps (the calibration's length is not known ahead).
    let t = c.trace.samples() as f64 * s.sample_period_s;
    let x_max = ((t / 10.0).ceil() * 10.0).max(10.0);
    let (peak, margin) = match &c.report {
        Some(r) => (Some(r.desired_peak_deg), Some(r.margin_deg)),
        None => (
            c.desired_peak_deg,
            s.plan.as_ref().map(|p| p.overshoot_margin_deg),
        ),
    };
    Some(CalibrationChart {
        peak: peak.map_or(Vec::new(), |p| vec![(0.0, p), (x_max, p)]),
        guard_deg: peak.zip(margin).map(|(p, m)| p + m),
        x_max,
    })
}

/// "session 3:05, ~9:40 left": elapsed session time and what is left of the plan —
/// the running trial or rest, the trials and rests to come, and the calibration while
/// it runs (its length is an estimate). Without a plan, from the pace so far.
pub fn session_progress(s: &crate::tui::app::SessionView) -> Option<String> {
    let calibrating = s.phase == SessionPhase::NotStarted && s.calibration.running();
    if s.iterations == 0 || (s.phase == SessionPhase::NotStarted && !calibrating) {
        return None;
    }
    let elapsed = s.session_time_s();
    let mm = |x: f64| {
        let w = x.max(0.0).round() as u64;
        format!("{}:{:02}", w / 60, w % 60)
    };
    if s.stop.is_some() || matches!(s.phase, SessionPhase::Finished { .. }) {
        return Some(format!("session {}", mm(elapsed)));
    }
    if let Some(p) = &s.plan {
        let n = s.iterations;
        let rest = s.rest_change.map_or(p.rest_s, |c| c.to_s);
        let ts = s.sample_period_s;
        // Trials after the running one (or after the rest), each with the rest before it.
        let after = |i: usize| n.saturating_sub(i) as f64 * (p.trial_s + rest);
        let left_s = match s.phase {
            _ if calibrating => {
                let t = s.calibration.samples as f64 * ts;
                (crate::tui::app::CALIBRATION_ESTIMATE_S - t).max(5.0) + rest + p.trial_s + after(1)
            }
            SessionPhase::Trial => {
                s.samples.saturating_sub(s.k) as f64 * ts + after(s.iteration.max(1))
            }
            SessionPhase::Rest { remaining_s } => remaining_s + p.trial_s + after(s.iteration + 1),
            _ => p.trial_s + after(s.iteration + 1),
        };
        return Some(format!("session {}, ~{} left", mm(elapsed), mm(left_s)));
    }
    let trial_frac = if s.samples > 0 {
        s.k as f64 / s.samples as f64
    } else {
        0.0
    };
    let done = (s.iteration.saturating_sub(1) as f64 + trial_frac) / s.iterations as f64;
    let left = if done > 0.02 {
        format!("~{} left", mm(elapsed * (1.0 - done) / done))
    } else {
        format!("{} trials to go", s.iterations)
    };
    Some(format!("session {}, {left}", mm(elapsed)))
}

/// The fatigue finding in short, and what to do (Session screen and Summary).
pub fn fatigue_lines(f: &FatigueFinding) -> [String; 2] {
    let what = match f.sign {
        FatigueSign::AtLimit { shortfall_deg, .. } => format!(
            "trial {}: pulse width at the {:.0} µs maximum, arm {shortfall_deg:.1}° short",
            f.iteration, f.max_pw_us
        ),
        FatigueSign::Climbing {
            climb_us_per_trial, ..
        } => format!(
            "trial {}: pulse width +{climb_us_per_trial:.0} µs a trial, {:.0} of {:.0} µs, error no longer falls",
            f.iteration, f.peak_us, f.max_pw_us
        ),
    };
    let todo = match f.longest_rest_s {
        Some(l) => format!(
            "→ rests lengthen (to {l:.0} s); raise the limit if the electrode check allows, or stop for today"
        ),
        None => "→ rest longer, raise the limit if the electrode check allows, or stop for today"
            .to_string(),
    };
    [format!("⚠ FATIGUE {what}"), todo]
}

/// Rows `text` takes when word-wrapped at `width` columns.
pub fn wrapped_rows(text: &str, width: usize) -> usize {
    let (mut rows, mut col) = (1, 0);
    for word in text.split(' ') {
        let n = word.chars().count();
        if col > 0 && col + 1 + n > width {
            rows += 1;
            col = 0;
        }
        col += if col > 0 { 1 + n } else { n };
        while col > width {
            rows += 1;
            col -= width;
        }
    }
    rows
}

/// Rows the fatigue note needs at `width` columns.
fn fatigue_rows(f: &FatigueFinding, width: u16) -> u16 {
    let w = usize::from(width.max(1));
    (fatigue_lines(f)
        .iter()
        .map(|l| wrapped_rows(l, w))
        .sum::<usize>() as u16)
        .min(FATIGUE_MAX_H)
}

fn fatigue_note(frame: &mut Frame, area: Rect, app: &App, f: &FatigueFinding) {
    let t = &app.theme;
    let [what, advice] = fatigue_lines(f);
    let lines = vec![
        Line::from(Span::styled(what, t.warn())),
        Line::from(Span::styled(advice, t.bold())),
    ];
    frame.render_widget(
        Paragraph::new(lines).wrap(ratatui::widgets::Wrap { trim: true }),
        area,
    );
}

/// Max pulse width per column: `n` samples of a trial over `w` columns.
pub fn downsample(pw: &[(f64, f64)], n: usize, w: usize) -> Vec<u64> {
    if w == 0 {
        return Vec::new();
    }
    let mut out = vec![0u64; w];
    for (i, &(_, v)) in pw.iter().enumerate() {
        let c = (i * w / n).min(w - 1);
        out[c] = out[c].max(v.max(0.0) as u64);
    }
    let filled = (pw.len() * w).div_ceil(n).min(w);
    out.truncate(filled);
    out
}

/// Max pulse width per column: (t s, µs) points over `w` columns spanning `x_max` s.
pub fn downsample_t(pw: &[(f64, f64)], x_max: f64, w: usize) -> Vec<u64> {
    if w == 0 || x_max <= 0.0 {
        return Vec::new();
    }
    let mut out = vec![0u64; w];
    let mut filled = 0;
    for &(t, v) in pw {
        let c = ((t / x_max * w as f64).max(0.0) as usize).min(w - 1);
        out[c] = out[c].max(v.max(0.0) as u64);
        filled = filled.max(c + 1);
    }
    out.truncate(filled);
    out
}

/// The large rest countdown over the chart.
fn countdown(frame: &mut Frame, chart: Rect, app: &App, remaining_s: f64) {
    let t = &app.theme;
    let secs = format!("{:.0}", remaining_s.max(0.0).ceil());
    let rows = bigtext::big(&secs);
    let w = (rows[0].chars().count() as u16 + 4).max(24);
    let r = centered(chart, w, 6);
    if r.height < 3 {
        return;
    }
    frame.render_widget(Clear, r);
    let mut lines = vec![Line::from(Span::styled("REST — next trial in", t.bold()))];
    lines.extend(
        rows.into_iter()
            .map(|r| Line::from(Span::styled(r, t.title()))),
    );
    lines.push(Line::from("seconds"));
    frame.render_widget(
        Paragraph::new(lines)
            .alignment(ratatui::layout::Alignment::Center)
            .block(Block::bordered()),
        r,
    );
}

/// The start screen: what Enter will run, from the profile the workflow runs.
fn start_panel(frame: &mut Frame, chart: Rect, app: &App, p: &PlanSummary) {
    let t = &app.theme;
    let mut lines = vec![
        Line::from(vec![
            Span::styled("controller  ", t.dim()),
            Span::styled(p.controller.to_uppercase(), t.bold()),
            Span::raw(format!("  (profile {})", p.profile_id)),
        ]),
        Line::from(vec![
            Span::styled("trajectory  ", t.dim()),
            Span::raw(p.trajectory.clone()),
        ]),
        Line::from(vec![
            Span::styled("trials      ", t.dim()),
            Span::raw(if p.max_rest_s > p.rest_s {
                // Rests lengthen up to the longest when the muscle tires.
                format!(
                    "{} × {:.0} s, rest {:.0}–{:.0} s",
                    p.iterations, p.trial_s, p.rest_s, p.max_rest_s
                )
            } else {
                format!(
                    "{} × {:.0} s, rest {:.0} s",
                    p.iterations, p.trial_s, p.rest_s
                )
            }),
        ]),
        Line::from(vec![
            Span::styled("duration    ", t.dim()),
            Span::raw(if app.model.calibrates {
                format!(
                    "about {}, a calibration trial first",
                    mm_ss(p.duration_s() + crate::tui::app::CALIBRATION_ESTIMATE_S + p.rest_s)
                )
            } else {
                format!("about {}", mm_ss(p.duration_s()))
            }),
        ]),
        Line::from(vec![
            Span::styled("max pulse   ", t.dim()),
            Span::raw(format!("{:.0} µs", p.max_pw_us)),
        ]),
    ];
    if p.current_ma.is_some() || p.frequency_hz.is_some() {
        let mut v = Vec::new();
        if let Some(ma) = p.current_ma {
            v.push(format!("{ma:.0} mA"));
        }
        if let Some(hz) = p.frequency_hz {
            v.push(format!("{hz:.0} Hz"));
        }
        lines.push(Line::from(vec![
            Span::styled("current     ", t.dim()),
            Span::raw(v.join(" · ")),
        ]));
    }
    if let Some(r) = &p.refused {
        lines.push(Line::from(Span::styled(r.clone(), t.warn())));
    }
    lines.push(Line::from(vec![
        Span::styled("Enter", t.key()),
        Span::raw(" starts stimulating · "),
        Span::styled("Space", t.key()),
        Span::raw(" stops"),
    ]));
    let w = chart.width.saturating_sub(4).min(64);
    // The refusal is the one long line: count the rows it wraps to.
    let wrapped = p.refused.as_ref().map_or(0, |r| {
        (r.chars().count() as u16).saturating_sub(1) / w.saturating_sub(2).max(1)
    });
    let h = lines.len() as u16 + 2 + wrapped;
    let r = centered(chart, w, h.min(chart.height));
    if r.height < 3 {
        return;
    }
    frame.render_widget(Clear, r);
    frame.render_widget(
        Paragraph::new(lines)
            .wrap(ratatui::widgets::Wrap { trim: true })
            .block(Block::bordered().title(Span::styled(" Next session ", t.title()))),
        r,
    );
}

/// "+12 %" (a shift as a percentage), "–" when unknown.
pub fn pct(x: Option<f64>) -> String {
    x.map_or("–".into(), |v| format!("{:+.0} %", 100.0 * v))
}

/// "1.2e-3": e_MSE values in few columns.
pub fn sci(x: f64) -> String {
    format!("{x:.1e}")
}

/// The calibration trial while it runs (in the side panel, beside its trace): what it
/// does, how long it has stimulated, the live output and angle, and why it is safe
/// (docs/METHOD.md, docs/SAFETY.md).
fn calibration_panel(frame: &mut Frame, side: Rect, app: &App, guard_deg: Option<f64>) {
    let t = &app.theme;
    let s = &app.session;
    let c = &s.calibration;
    let ts = s.sample_period_s;
    let (what, how, name) = if s.day_check_running {
        (
            "checks the saved model on this arm today:",
            "a short slow ramp below its reach",
            " New-day check ",
        )
    } else {
        (
            "fits the model to this arm before trial 1:",
            "a slow ramp, then short pulses",
            " Calibration ",
        )
    };
    let mut text = vec![
        what.to_string(),
        how.to_string(),
        format!(
            "time {:.1} s · stimulating {:.1} s",
            c.samples as f64 * ts,
            c.stimulating_samples as f64 * ts
        ),
        format!(
            "now {:.0} µs · {:.1}° (highest {:.1}°)",
            s.pulse_width_us, c.angle_deg, c.peak_angle_deg
        ),
        "never above the desired peak + margin".to_string(),
    ];
    if let Some(g) = guard_deg {
        text.push(format!("guard cuts at {g:.0}°"));
    }
    let mut lines: Vec<Line> = text
        .into_iter()
        .enumerate()
        .map(|(i, l)| match i {
            2 | 3 => Line::from(l),
            5 => Line::from(Span::styled(l, t.warn())),
            _ => Line::from(Span::styled(l, t.dim())),
        })
        .collect();
    lines.push(Line::from(vec![
        Span::styled("Space", t.key()),
        Span::raw(" stops"),
    ]));
    let r = side;
    if r.height < 3 {
        return;
    }
    frame.render_widget(Clear, r);
    frame.render_widget(
        Paragraph::new(lines)
            .wrap(ratatui::widgets::Wrap { trim: true })
            .block(Block::bordered().title(Span::styled(name, t.title()))),
        r,
    );
}

fn mm_ss(x: f64) -> String {
    let w = x.max(0.0).round() as u64;
    format!("{}:{:02} min", w / 60, w % 60)
}

/// "Paused after trial k": nothing is stimulated until the operator resumes.
fn paused(frame: &mut Frame, chart: Rect, app: &App, iteration: usize) {
    let t = &app.theme;
    let r = centered(chart, 36, 5);
    if r.height < 3 {
        return;
    }
    frame.render_widget(Clear, r);
    let lines = vec![
        Line::from(Span::styled(
            format!("PAUSED after trial {iteration}"),
            t.warn(),
        )),
        Line::from("output 0 µs · arm resting"),
        Line::from(vec![
            Span::styled("p", t.key()),
            Span::raw(" resumes with the next trial"),
        ]),
    ];
    frame.render_widget(
        Paragraph::new(lines)
            .alignment(ratatui::layout::Alignment::Center)
            .block(Block::bordered()),
        r,
    );
}
