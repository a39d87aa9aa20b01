//! `progress.svg`: a patient's sessions against the day of the programme, in the style
//! of `report.svg`.
//!
//! Layout (1400 × 1000):
//! ```text
//! ┌ title: subject · sessions · days ───────────────────────────────────────────┐
//! ├ tracking error per session (final, best RMSE) ─────┬ totals                  │
//! ├ stimulation time per session (bars) ───────────────┤ the latest sessions     │
//! ├ pulse width per session (mean, highest) ───────────┤                         │
//! └────────────────────────────────────────────────────┴─────────────────────────┘
//! ```
//! Sessions on the same day sit side by side around that day.

use super::{HEIGHT, LEFT_W, ReportError, TITLE_H, WIDTH, clock};
use crate::session::record::RecordStatus;
use crate::session::record::history::HistoryRow;
use plotters::prelude::*;
use std::path::Path;

/// Sessions listed in the text column (newest first).
const LISTED: usize = 24;
const BLUE: RGBColor = RGBColor(8, 48, 140);
const LIGHT_BLUE: RGBColor = RGBColor(120, 170, 230);
const RED: RGBColor = RGBColor(200, 30, 30);
const GREY: RGBColor = RGBColor(80, 80, 80);

/// Draw the sessions in `rows` (any order) to `out`.
pub fn write_progress_svg(
    subject_id: &str,
    rows: &[HistoryRow],
    out: &Path,
) -> Result<(), ReportError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        draw(&root, subject_id, rows).map_err(|e| ReportError::Draw(e.to_string()))?;
        root.present()
            .map_err(|e| ReportError::Draw(e.to_string()))?;
    }
    crate::files::atomic_write(out, svg.as_bytes(), false).map_err(|source| ReportError::Write {
        path: out.to_path_buf(),
        source,
    })
}

type DrawResult<T> = Result<T, Box<dyn std::error::Error>>;

/// Each session's x: its day, spread by up to ±0.3 among the sessions of that day.
fn positions(rows: &[&HistoryRow]) -> Vec<f64> {
    rows.iter()
        .map(|r| {
            let same: Vec<&&HistoryRow> = rows
                .iter()
                .filter(|o| o.programme_day == r.programme_day)
                .collect();
            let k = same.iter().position(|o| o.record == r.record).unwrap_or(0);
            let n = same.len();
            let off = if n <= 1 {
                0.0
            } else {
                -0.3 + 0.6 * k as f64 / (n - 1) as f64
            };
            r.programme_day as f64 + off
        })
        .collect()
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    subject_id: &str,
    rows: &[HistoryRow],
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let mut rows: Vec<&HistoryRow> = rows.iter().collect();
    rows.sort_by(|a, b| a.started.cmp(&b.started).then(a.record.cmp(&b.record)));
    let xs = positions(&rows);
    let last_day = rows
        .iter()
        .map(|r| r.programme_day)
        .max()
        .unwrap_or(1)
        .max(1);
    let x_range = 0.5..last_day as f64 + 0.5;
    // A tick per day, up to 15 (whole days only).
    let x_ticks = (last_day as usize).min(15) + 1;

    let (title, body) = root.split_vertically(TITLE_H);
    title.draw(&Text::new(
        format!("fes-ilc progress {subject_id} · {} session(s)", rows.len()),
        (20, 12),
        ("sans-serif", 28).into_font().color(&BLACK),
    ))?;
    let first = rows.first().map_or("", |r| r.started.as_str());
    let last = rows.last().map_or("", |r| r.started.as_str());
    // A simulated programme numbers its own days; its sessions ran on real dates.
    let subtitle = if rows.iter().any(|r| r.simulated_day.is_some()) {
        format!(
            "simulated programme days 1–{last_day} · sessions run {} … {} · UTC dates",
            &first[..first.len().min(10)],
            &last[..last.len().min(10)]
        )
    } else {
        format!(
            "day 1 = {} · last session day {last_day} ({last}) · UTC dates",
            &first[..first.len().min(10)]
        )
    };
    title.draw(&Text::new(
        subtitle,
        (20, 46),
        ("sans-serif", 16).into_font().color(&GREY),
    ))?;
    let (left, right) = body.split_horizontally(LEFT_W);
    let panels = left.split_evenly((3, 1));

    // Tracking error.
    let any_probe = rows
        .iter()
        .any(|r| r.probe_before_rmse_deg.is_some() || r.probe_after_rmse_deg.is_some());
    let probe_top = rows
        .iter()
        .flat_map(|r| [r.probe_before_rmse_deg, r.probe_after_rmse_deg])
        .flatten()
        .fold(1.0f64, f64::max)
        * 1.35;
    let err_top = rows
        .iter()
        .filter_map(|r| r.final_rmse_deg)
        .fold(1.0f64, f64::max)
        * 1.35;
    let mut ch = ChartBuilder::on(&panels[0])
        .caption(
            "Tracking error per session: final and best RMSE (°), unassisted probes; × = stopped early",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .right_y_label_area_size(if any_probe { 64 } else { 0 })
        .build_cartesian_2d(x_range.clone(), 0.0..err_top)?
        .set_secondary_coord(x_range.clone(), 0.0..probe_top);
    ch.configure_mesh()
        .x_desc("day of the programme")
        .x_labels(x_ticks)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("RMSE (°)")
        .light_line_style(RGBColor(235, 235, 235))
        .label_style(("sans-serif", 14))
        .draw()?;
    if any_probe {
        // The unassisted probes (output off) on their own scale, right.
        ch.configure_secondary_axes()
            .y_desc("unassisted probe RMSE (°)")
            .label_style(("sans-serif", 14))
            .draw()?;
        let probe_series = |f: fn(&HistoryRow) -> Option<f64>| -> Vec<(f64, f64)> {
            rows.iter()
                .zip(&xs)
                .filter_map(|(r, &x)| Some((x, f(r)?)))
                .collect()
        };
        let before = probe_series(|r| r.probe_before_rmse_deg);
        let after = probe_series(|r| r.probe_after_rmse_deg);
        let orange = RGBColor(230, 120, 20);
        let green = RGBColor(30, 150, 60);
        ch.draw_secondary_series(LineSeries::new(before.clone(), orange.stroke_width(2)))?
            .label("probe before (right axis)")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], orange.stroke_width(3))
            });
        ch.draw_secondary_series(before.iter().map(|&p| Circle::new(p, 3, orange.filled())))?;
        ch.draw_secondary_series(LineSeries::new(after.clone(), green.stroke_width(2)))?
            .label("probe after (right axis)")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], green.stroke_width(3))
            });
        ch.draw_secondary_series(after.iter().map(|&p| Circle::new(p, 3, green.filled())))?;
    }
    let finals: Vec<(f64, f64)> = rows
        .iter()
        .zip(&xs)
        .filter_map(|(r, &x)| Some((x, r.final_rmse_deg?)))
        .collect();
    let bests: Vec<(f64, f64)> = rows
        .iter()
        .zip(&xs)
        .filter_map(|(r, &x)| Some((x, r.best_rmse_deg?)))
        .collect();
    ch.draw_series(LineSeries::new(bests.clone(), LIGHT_BLUE.stroke_width(2)))?
        .label("best RMSE")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], LIGHT_BLUE.stroke_width(3)));
    ch.draw_series(
        bests
            .iter()
            .map(|&p| Circle::new(p, 3, LIGHT_BLUE.filled())),
    )?;
    ch.draw_series(LineSeries::new(finals.clone(), BLUE.stroke_width(2)))?
        .label("final RMSE")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(3)));
    ch.draw_series(finals.iter().map(|&p| Circle::new(p, 4, BLUE.filled())))?;
    ch.draw_series(
        rows.iter()
            .zip(&xs)
            .filter(|(r, _)| r.status != RecordStatus::Completed)
            .map(|(r, &x)| {
                Cross::new((x, r.final_rmse_deg.unwrap_or(0.0)), 7, RED.stroke_width(2))
            }),
    )?;
    ch.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .label_font(("sans-serif", 14))
        .draw()?;

    // Stimulation time.
    let stim_top = rows
        .iter()
        .map(|r| r.dose.stimulation_s)
        .fold(1.0f64, f64::max)
        * 1.15;
    let bar_w = 0.6 / rows.iter().map(|r| same_day(&rows, r)).max().unwrap_or(1) as f64;
    let mut ch = ChartBuilder::on(&panels[1])
        .caption(
            "Dose per session: stimulation time with the output on (s), calibration included",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(x_range.clone(), 0.0..stim_top)?;
    ch.configure_mesh()
        .x_desc("day of the programme")
        .x_labels(x_ticks)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("stimulation (s)")
        .light_line_style(RGBColor(235, 235, 235))
        .label_style(("sans-serif", 14))
        .draw()?;
    ch.draw_series(rows.iter().zip(&xs).map(|(r, &x)| {
        let col = if r.status == RecordStatus::Completed {
            BLUE
        } else {
            RED
        };
        Rectangle::new(
            [
                (x - bar_w * 0.45, 0.0),
                (x + bar_w * 0.45, r.dose.stimulation_s),
            ],
            col.mix(0.8).filled(),
        )
    }))?;

    // Pulse width.
    let pw_top = rows
        .iter()
        .map(|r| r.dose.max_pulse_width_us)
        .fold(50.0f64, f64::max)
        * 1.1;
    let mut ch = ChartBuilder::on(&panels[2])
        .caption(
            "Pulse width per session: mean of the pulses delivered and highest (µs)",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(super::PW_LABEL_AREA)
        .build_cartesian_2d(x_range, 0.0..pw_top)?;
    ch.configure_mesh()
        .x_desc("day of the programme")
        .x_labels(x_ticks)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("pulse width (µs)")
        .light_line_style(RGBColor(235, 235, 235))
        .label_style(("sans-serif", 14))
        .draw()?;
    let means: Vec<(f64, f64)> = rows
        .iter()
        .zip(&xs)
        .map(|(r, &x)| (x, r.dose.mean_pulse_width_us))
        .collect();
    let maxes: Vec<(f64, f64)> = rows
        .iter()
        .zip(&xs)
        .map(|(r, &x)| (x, r.dose.max_pulse_width_us))
        .collect();
    ch.draw_series(LineSeries::new(maxes.clone(), LIGHT_BLUE.stroke_width(2)))?
        .label("highest")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], LIGHT_BLUE.stroke_width(3)));
    ch.draw_series(
        maxes
            .iter()
            .map(|&p| Circle::new(p, 3, LIGHT_BLUE.filled())),
    )?;
    ch.draw_series(LineSeries::new(means.clone(), BLUE.stroke_width(2)))?
        .label("mean")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(3)));
    ch.draw_series(means.iter().map(|&p| Circle::new(p, 4, BLUE.filled())))?;
    ch.configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .label_font(("sans-serif", 14))
        .draw()?;

    // Totals and the latest sessions.
    let mut lines: Vec<(String, u32, RGBColor)> = Vec::new();
    let head = |s: &str| (s.to_string(), 18u32, BLACK);
    let row = |s: String| (s, 15u32, RGBColor(40, 40, 40));
    lines.push(head("Programme"));
    let count = |st: RecordStatus| rows.iter().filter(|r| r.status == st).count();
    lines.push(row(format!(
        "sessions: {} ({} completed, {} stopped, {} interrupted)",
        rows.len(),
        count(RecordStatus::Completed),
        count(RecordStatus::Stopped),
        count(RecordStatus::Interrupted)
    )));
    lines.push(row(format!("days: {last_day}")));
    let stim: f64 = rows.iter().map(|r| r.dose.stimulation_s).sum();
    let pulses: u64 = rows.iter().map(|r| r.dose.pulses).sum();
    lines.push(row(format!("stimulation: {}", clock(stim))));
    lines.push(row(format!("pulses: {pulses}")));
    let charges: Vec<f64> = rows.iter().filter_map(|r| r.dose.charge_uc).collect();
    if !charges.is_empty() {
        lines.push(row(format!(
            "charge: {:.0} µC ({} session(s) with a known current)",
            charges.iter().sum::<f64>(),
            charges.len()
        )));
    }
    if let (Some(f), Some(l)) = (finals.first(), finals.last()) {
        lines.push(row(format!(
            "final RMSE first → last: {:.2}° → {:.2}°",
            f.1, l.1
        )));
    }
    if let Some(b) = bests.iter().map(|b| b.1).min_by(f64::total_cmp) {
        lines.push(row(format!("best RMSE of any session: {b:.2}°")));
    }
    lines.push(("".into(), 10, BLACK));
    lines.push(head("Latest sessions"));
    lines.push(row(
        "day · trajectory · final RMSE · stimulation · status".into()
    ));
    for r in rows.iter().rev().take(LISTED) {
        let col = if r.status == RecordStatus::Completed {
            RGBColor(40, 40, 40)
        } else {
            RGBColor(190, 20, 20)
        };
        lines.push((
            format!(
                "{} · {} · {} · {:.1} s · {}{}",
                r.programme_day,
                r.trajectory,
                r.final_rmse_deg.map_or("-".into(), |v| format!("{v:.2}°")),
                r.dose.stimulation_s,
                r.status,
                r.stop_cause
                    .as_ref()
                    .filter(|_| r.status != RecordStatus::Completed)
                    .map_or(String::new(), |c| format!(" ({c})"))
            ),
            15,
            col,
        ));
    }
    if rows.len() > LISTED {
        lines.push(row(format!("… {} earlier", rows.len() - LISTED)));
    }
    let mut y = 16;
    for (text, size, col) in lines {
        right.draw(&Text::new(
            text,
            (16, y),
            ("monospace", size as f64).into_font().color(&col),
        ))?;
        y += size as i32 + 9;
    }
    Ok(())
}

/// Sessions on the day of `r`.
fn same_day(rows: &[&HistoryRow], r: &HistoryRow) -> usize {
    rows.iter()
        .filter(|o| o.programme_day == r.programme_day)
        .count()
}
