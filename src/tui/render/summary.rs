//! Summary screen (docs/METHOD.md, docs/DESIGN.md): per-iteration table, session summary, record path.

use super::bars::MSE_SCALE;
use crate::tui::app::{App, SessionPhase};
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph, Row, Table, Wrap};

pub const SIDE_W: u16 = 40;
/// Below 100 columns: the table keeps room for its "conv best" notes.
pub const SIDE_W_NARROW: u16 = 36;
/// Tables narrower than this take the short headers and number columns.
pub const NARROW_TABLE_W: u16 = 60;

/// ```text
/// ┌ Per iteration ──────────────────────┐┌ Session ────────────┐
/// │ it  MSE ×10⁻⁴  RMSE °  max |e| °    ││ mean / final RMSE   │
/// │  1    71.2      4.8      9.1 ██▍ best│ best, convergence   │
/// └─────────────────────────────────────┘│ record path         │
///                                        └─────────────────────┘
/// ```
pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let s = &app.session;
    let side_w = if area.width >= 100 {
        SIDE_W
    } else {
        SIDE_W_NARROW
    };
    let [table_a, side] =
        Layout::horizontal([Constraint::Min(20), Constraint::Length(side_w)]).areas(area);
    let conv = s.summary.as_ref().and_then(|x| x.convergence_iteration);
    let best = s.summary.as_ref().map(|x| x.best_iteration);
    let max_mse = s.metrics.iter().fold(1e-12f64, |a, m| a.max(m.mse_rad2));
    // Narrow tables (80 columns) shorten the headers and the number columns, so the
    // bars keep most of the table; the unit moves to the title.
    let narrow = table_a.width < NARROW_TABLE_W;
    let (heads, widths, title) = if narrow {
        (
            ["it", "MSE", "RMSE", "max|e|"],
            [2u16, 7, 5, 6],
            " Per iteration (MSE ×10⁻⁴ rad², °) ",
        )
    } else {
        (
            ["it", "MSE×10⁻⁴", "RMSE°", "max|e|°"],
            [3, 9, 7, 8],
            " Per iteration (rad², °) ",
        )
    };
    let note = |it: usize| {
        let mut n = Vec::new();
        if Some(it) == conv {
            n.push("conv");
        }
        if Some(it) == best {
            n.push("best");
        }
        n.join(" ")
    };
    // The bar column: what the numbers leave (borders, 4 column gaps). Each row's note
    // follows its bar; the scale is the largest at which every bar and note fit.
    let col_w = usize::from(
        table_a
            .width
            .saturating_sub(2 + 4 + widths.iter().sum::<u16>()),
    );
    let fits = |bar_w: usize| {
        s.metrics.iter().all(|m| {
            let n = note(m.iteration).chars().count();
            let b = super::hbar(m.mse_rad2 / max_mse, bar_w)
                .chars()
                .count()
                .max(1);
            b + if n > 0 { 1 + n } else { 0 } <= col_w
        })
    };
    let bar_w = (0..=col_w).rev().find(|&w| fits(w)).unwrap_or(0);
    let rows = s.metrics.iter().map(|m| {
        let mut bar = super::hbar(m.mse_rad2 / max_mse, bar_w);
        if bar.is_empty() && m.mse_rad2 > 0.0 {
            bar = "▏".to_string();
        }
        let n = note(m.iteration);
        if !n.is_empty() {
            bar = format!("{bar} {n}");
        }
        let (mse, rmse, max_e) = if narrow {
            (
                format!("{:>7.1}", m.mse_rad2 * MSE_SCALE),
                format!("{:>5.2}", m.rmse_deg),
                format!("{:>6.2}", m.max_abs_error_deg),
            )
        } else {
            (
                format!("{:>8.1}", m.mse_rad2 * MSE_SCALE),
                format!("{:>6.2}", m.rmse_deg),
                format!("{:>7.2}", m.max_abs_error_deg),
            )
        };
        Row::new(vec![format!("{:>2}", m.iteration), mse, rmse, max_e, bar])
    });
    let table = Table::new(
        rows,
        [
            Constraint::Length(widths[0]),
            Constraint::Length(widths[1]),
            Constraint::Length(widths[2]),
            Constraint::Length(widths[3]),
            Constraint::Fill(1),
        ],
    )
    .header(
        Row::new(
            heads
                .iter()
                .zip(widths)
                // Narrow headers sit over their right-aligned numbers.
                .map(|(h, w)| {
                    if narrow {
                        format!("{h:>w$}", w = usize::from(w))
                    } else {
                        h.to_string()
                    }
                })
                .chain([String::new()])
                .collect::<Vec<_>>(),
        )
        .style(t.bold()),
    )
    .block(Block::bordered().title(Span::styled(title, t.title())));
    let results = result_lines(app);
    let mut lines = side_lines(app);
    // The side panel holds everything when it has the room; a short terminal (80×24)
    // first moves the results under the table (where the few rows of a short session
    // leave room), then drops what repeats or explains, in order. The stop cause, the
    // safety events, the record and the keys are never dropped.
    let inner_w = usize::from(side.width.saturating_sub(2)).max(1);
    let rows = |ls: &[Line]| -> usize {
        ls.iter()
            .map(|l| super::session::wrapped_rows(&l.to_string(), inner_w))
            .sum()
    };
    let side_rows = usize::from(side.height.saturating_sub(2));
    let results_at = |ls: &mut Vec<Line<'static>>| {
        // After the status and its notes, before the record.
        let at = ls
            .iter()
            .position(|l| l.to_string() == RECORD_GAP)
            .unwrap_or(ls.len());
        if !results.is_empty() {
            let mut r = vec![Line::from("")];
            r.extend(results.iter().cloned());
            ls.splice(at..at, r);
        }
    };
    let table_rows = (s.metrics.len() + 3) as u16;
    let results_h = results.len() as u16 + 2;
    let mut table_area = table_a;
    let mut results_area = None;
    let mut with_results = lines.clone();
    results_at(&mut with_results);
    if rows(&with_results) <= side_rows || results.is_empty() {
        lines = with_results;
    } else if table_a.height >= table_rows + results_h {
        let [ta, ra] =
            Layout::vertical([Constraint::Length(table_rows), Constraint::Fill(1)]).areas(table_a);
        table_area = ta;
        results_area = Some(ra);
    } else {
        lines = with_results;
    }
    for drop in DROP_ORDER {
        if rows(&lines) <= side_rows {
            break;
        }
        lines.retain(|l| !drop(&l.to_string()));
    }
    frame.render_widget(table, table_area);
    if let Some(ra) = results_area {
        let results: Vec<Line> = results
            .into_iter()
            .filter(|l| rows(std::slice::from_ref(l)) > 0)
            .collect();
        frame.render_widget(
            Paragraph::new(results)
                .wrap(Wrap { trim: false })
                .block(Block::bordered().title(Span::styled(" Results ", t.title()))),
            ra,
        );
    }
    frame.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: false })
            .block(Block::bordered().title(Span::styled(" Session summary ", t.title()))),
        side,
    );
}

/// The blank line before the record: where the results go in the side panel.
const RECORD_GAP: &str = "";

/// What a short side panel drops, in this order, until the rest fits: blank lines and
/// the convergence note, then the trajectory and the report's name, then the controller,
/// the iteration count (the table shows it) and the export hint (the keys show it).
const DROP_ORDER: [fn(&str) -> bool; 3] = [
    |s| s.is_empty() || s == CONVERGENCE_NOTE,
    |s| s.starts_with("trajectory ") || s.starts_with("with report.svg"),
    |s| {
        s.starts_with("controller ")
            || s.starts_with("iterations ")
            || s == "c exports it as one CSV"
    },
];

/// The session's results: iterations, RMSE (mean, final, best) and convergence.
fn result_lines(app: &App) -> Vec<Line<'static>> {
    let t = &app.theme;
    let Some(x) = &app.session.summary else {
        return Vec::new();
    };
    vec![
        Line::from(format!("iterations      {}", x.iterations)),
        Line::from(format!("mean RMSE       {:.2}°", x.mean_rmse_deg)),
        Line::from(format!("final RMSE      {:.2}°", x.final_rmse_deg)),
        Line::from(format!(
            "best RMSE       {:.2}° (it. {})",
            x.best_rmse_deg, x.best_iteration
        )),
        Line::from(x.convergence_text()),
        Line::from(Span::styled(CONVERGENCE_NOTE, t.dim())),
    ]
}

/// The side panel without the results: status, times and safety events, the session's
/// notes, the record and the keys.
fn side_lines(app: &App) -> Vec<Line<'static>> {
    let t = &app.theme;
    let s = &app.session;
    let mut lines = Vec::new();
    match s.phase {
        SessionPhase::Finished { completed: true } => {
            lines.push(Line::from(Span::styled("session completed", t.ok())));
            lines.extend(time_lines(app));
        }
        SessionPhase::Finished { completed: false } => {
            lines.push(Line::from(Span::styled("■ session STOPPED early", t.bad())));
            lines.extend(stopped_lines(app));
        }
        _ => lines.push(Line::from(Span::styled("session not finished", t.dim()))),
    }
    if !s.controller.is_empty() {
        lines.push(Line::from(format!("controller {}", s.controller)));
    }
    if !s.trajectory.is_empty() {
        lines.push(Line::from(format!("trajectory {}", s.trajectory)));
    }
    if let Some(r) = &s.calibration.report {
        lines.push(Line::from(format!(
            "calibrated first: {:.0} s stim, e_MSE {} → {} rad²; the next session skips it",
            r.fit.stimulation_s,
            super::session::sci(r.fit.prior_e_mse_rad2),
            super::session::sci(r.fit.e_mse_rad2)
        )));
    }
    if let Some(c) = &s.day_check {
        lines.push(Line::from(c.message()));
    }
    if let Some(c) = &s.rest_change {
        lines.push(Line::from(Span::styled(
            format!("rests lengthened to {:.0} s: the muscle tired", c.to_s),
            t.warn(),
        )));
    }
    if let Some(f) = &s.fatigue {
        let [what, advice] = super::session::fatigue_lines(f);
        lines.push(Line::from(Span::styled(what, t.warn())));
        lines.push(Line::from(Span::styled(advice, t.bold())));
    }
    lines.push(Line::from(RECORD_GAP));
    match &s.record_path {
        Some(p) => {
            lines.push(Line::from(Span::styled("record saved in", t.bold())));
            lines.push(Line::from(p.clone()));
            // Written by the workflow when the record is closed.
            lines.push(Line::from("with report.svg, the session report"));
            match (&s.export_path, &s.export_error) {
                (Some(csv), _) => {
                    // Beside the record (the usual case): the file name is enough.
                    let parent = std::path::Path::new(p).parent();
                    let csv_path = std::path::Path::new(csv);
                    let text = match (parent, csv_path.parent(), csv_path.file_name()) {
                        (Some(a), Some(b), Some(n)) if a == b => {
                            format!("CSV written beside the record: {}", n.to_string_lossy())
                        }
                        _ => format!("CSV written: {csv}"),
                    };
                    lines.push(Line::from(Span::styled(text, t.ok())))
                }
                (None, Some(e)) => lines.push(Line::from(Span::styled(
                    format!("CSV export: {e}"),
                    t.bad(),
                ))),
                (None, None) => lines.push(Line::from("c exports it as one CSV")),
            }
        }
        None => lines.push(Line::from(Span::styled("no record written", t.dim()))),
    }
    lines.push(Line::from(""));
    lines.push(Line::from(Span::styled(
        "v replay · c CSV · r new · q quit",
        t.dim(),
    )));
    lines
}

/// What "converged" means, under the convergence line (dropped first when short of room).
const CONVERGENCE_NOTE: &str = "(MSE ≤ 20 % of peak, after it)";

/// How long the session ran (session time, from its first trial, the calibration's
/// when one ran), how long it stimulated (calibration included) and how widely, and the
/// safety events: overshoot-guard episodes and pauses. The same definitions as the
/// record and its report.
fn time_lines(app: &App) -> Vec<Line<'static>> {
    let s = &app.session;
    let pw = s.history.iter().flat_map(|h| h.pw_us.iter().map(|p| p.1));
    let (peak, on) = pw.fold((0.0f64, 0usize), |(m, n), x| {
        (m.max(x), n + usize::from(x > 0.0))
    });
    let cal = s.calibration.stimulating_samples;
    let mut stim = format!(
        "stimulation {}",
        crate::report::clock_short((on + cal) as f64 * s.sample_period_s)
    );
    if cal > 0 {
        stim.push_str(&format!(
            " (calibration {:.0} s)",
            cal as f64 * s.sample_period_s
        ));
    }
    vec![
        Line::from(format!(
            "duration {} · peak {peak:.0} µs",
            crate::report::clock_short(s.session_time_s())
        )),
        Line::from(stim),
        // One line at 80 columns: the overshoot guard's episodes, the trials it ended.
        Line::from(format!(
            "guard episodes {}{} · pauses {}",
            s.guard_episodes,
            match s.guard_ended_trials {
                0 => String::new(),
                n => format!(" ({n} trial(s) ended)"),
            },
            s.pauses
        )),
    ]
}

/// What a stopped session did: cause, time, completed trials, duration, peak pulse
/// width and total stimulation time (from the traces the app kept).
fn stopped_lines(app: &App) -> Vec<Line<'static>> {
    let s = &app.session;
    let mut v = Vec::new();
    if let Some(st) = &s.stop {
        v.push(Line::from(format!("cause: {}", st.cause)));
        let when = super::banner::stop_time(st);
        if !when.is_empty() {
            v.push(Line::from(when));
        }
    }
    v.push(Line::from(format!(
        "completed {} of {} trials",
        s.metrics.len(),
        s.iterations
    )));
    v.extend(time_lines(app));

    v
}
