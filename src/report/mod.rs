//! SVG session reports: `report.svg` next to a session record's files.
//!
//! Layout (1400 × 1000):
//! ```text
//! ┌ title: subject · device · controller · trajectory · status ─────────────────┐
//! ├ angle vs desired, every iteration (light → dark) ─┬ MSE per iteration (bars) ┤
//! ├ pulse width, every iteration ─────────────────────┼ summary table            │
//! │                                                   │ profile & device details │
//! └───────────────────────────────────────────────────┴──────────────────────────┘
//! ```

pub mod progress;

use crate::session::record::{RecordError, SessionRecord};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

const WIDTH: u32 = 1400;
const HEIGHT: u32 = 1000;
const TITLE_H: u32 = 70;
const LEFT_W: u32 = 920;
/// Width of the pulse-width axis' label area: "1000" at 14 px plus the axis name.
const PW_LABEL_AREA: u32 = 72;

/// Colour of iteration `i` (1-based) of `n`: light blue (first) to dark blue (last).
fn ramp(i: usize, n: usize) -> RGBColor {
    let f = if n <= 1 {
        1.0
    } else {
        (i - 1) as f64 / (n - 1) as f64
    };
    let lerp = |a: f64, b: f64| (a + (b - a) * f) as u8;
    RGBColor(lerp(160.0, 8.0), lerp(200.0, 48.0), lerp(240.0, 140.0))
}

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("drawing the report: {0}")]
    Draw(String),
    #[error("{path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Render the report of the record in `record_dir` to `record_dir/report.svg`.
pub fn write_svg_report(record_dir: &Path) -> Result<PathBuf, ReportError> {
    let rec = SessionRecord::load(record_dir)?;
    let out = record_dir.join("report.svg");
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        draw(&root, &rec).map_err(|e| ReportError::Draw(e.to_string()))?;
        root.present()
            .map_err(|e| ReportError::Draw(e.to_string()))?;
    }
    crate::files::atomic_write(&out, svg.as_bytes(), false).map_err(|source| {
        ReportError::Write {
            path: out.clone(),
            source,
        }
    })?;
    Ok(out)
}

type DrawResult<T> = Result<T, Box<dyn std::error::Error>>;

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    rec: &SessionRecord,
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let c = &rec.config;
    let (title, body) = root.split_vertically(TITLE_H);
    title.draw(&Text::new(
        format!(
            "fes-ilc session {} · {} · {}",
            c.subject_id, c.controller, c.trajectory
        ),
        (20, 12),
        ("sans-serif", 28).into_font().color(&BLACK),
    ))?;
    title.draw(&Text::new(
        format!(
            "{} · started {} · status {} · {} of {} iterations · fes-ilc {}",
            c.device,
            c.started,
            rec.status,
            rec.iterations.len(),
            c.iterations,
            c.software_version
        ),
        (20, 46),
        ("sans-serif", 16).into_font().color(&RGBColor(80, 80, 80)),
    ))?;
    let (left, right) = body.split_horizontally(LEFT_W);
    let (angle_area, pw_area) = left.split_vertically((body.dim_in_pixel().1 as f64 * 0.62) as u32);
    let (bars_area, text_area) = right.split_vertically(380);

    let n_it = rec
        .samples
        .iter()
        .map(|s| s.iteration)
        .max()
        .unwrap_or(0)
        .max(rec.iterations.len());
    let t_max = c.trial_s.max(
        rec.samples
            .iter()
            .map(|s| s.k as f64 * crate::signal::TS_S)
            .fold(0.0, f64::max),
    );
    // Per-iteration series against trial time t = k·Ts.
    let series =
        |it: usize, f: &dyn Fn(&crate::session::record::SampleRow) -> f64| -> Vec<(f64, f64)> {
            rec.samples
                .iter()
                .filter(|s| s.iteration == it)
                .map(|s| (s.k as f64 * crate::signal::TS_S, f(s)))
                .collect()
        };

    // Angle vs desired.
    let (a_lo, a_hi) = rec.samples.iter().fold((0.0f64, 10.0f64), |(lo, hi), s| {
        (
            lo.min(s.angle_deg).min(s.desired_deg),
            hi.max(s.angle_deg).max(s.desired_deg),
        )
    });
    let mut ch = ChartBuilder::on(&angle_area)
        .caption(
            "Elbow angle vs desired (°), every iteration: light = first, dark = last",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_max, (a_lo - 5.0).floor()..(a_hi + 5.0).ceil())?;
    ch.configure_mesh()
        .x_desc("trial time (s)")
        .y_desc("angle (°)")
        .light_line_style(RGBColor(235, 235, 235))
        .label_style(("sans-serif", 14))
        .draw()?;
    for it in 1..=n_it {
        let col = ramp(it, n_it);
        let s = ch.draw_series(LineSeries::new(
            series(it, &|s| s.angle_deg),
            col.stroke_width(2),
        ))?;
        if it == 1 || it == n_it {
            s.label(format!("iteration {it}")).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(3))
            });
        }
    }
    if n_it > 0 {
        ch.draw_series(LineSeries::new(
            series(n_it, &|s| s.desired_deg),
            RGBColor(200, 30, 30).stroke_width(2),
        ))?
        .label("desired")
        .legend(|(x, y)| {
            PathElement::new(
                vec![(x, y), (x + 20, y)],
                RGBColor(200, 30, 30).stroke_width(3),
            )
        });
    }
    ch.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .label_font(("sans-serif", 14))
        .draw()?;

    // Pulse width.
    let pw_max = rec
        .samples
        .iter()
        .map(|s| s.pulse_width_us)
        .fold(50.0, f64::max);
    let pw_cap = c.profile.as_ref().map(|p| p.stimulation.max_pw_us as f64);
    let y_top = pw_cap.unwrap_or(pw_max).max(pw_max) * 1.08;
    let mut ch = ChartBuilder::on(&pw_area)
        .caption("Stimulation pulse width (µs)", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        // Room for four-digit ticks ("1000") beside the rotated axis name.
        .y_label_area_size(PW_LABEL_AREA)
        .build_cartesian_2d(0.0..t_max, 0.0..y_top)?;
    ch.configure_mesh()
        .x_desc("trial time (s)")
        .y_desc("pulse width (µs)")
        .light_line_style(RGBColor(235, 235, 235))
        .label_style(("sans-serif", 14))
        .draw()?;
    for it in 1..=n_it {
        ch.draw_series(LineSeries::new(
            series(it, &|s| s.pulse_width_us),
            ramp(it, n_it).stroke_width(1),
        ))?;
    }
    if let Some(cap) = pw_cap {
        ch.draw_series(LineSeries::new(
            [(0.0, cap), (t_max, cap)],
            RGBColor(200, 30, 30).stroke_width(1),
        ))?
        .label(format!("profile max {cap:.0} µs"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RGBColor(200, 30, 30)));
        ch.configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .label_font(("sans-serif", 14))
            .draw()?;
    }

    // MSE bars.
    let mse: Vec<(usize, f64)> = rec
        .iterations
        .iter()
        .map(|i| (i.iteration, i.mse_rad2 * 1e4))
        .collect();
    let m_max = mse.iter().map(|m| m.1).fold(1e-3, f64::max) * 1.15;
    let n_bars = mse.len().max(c.iterations).max(1);
    let mut ch = ChartBuilder::on(&bars_area)
        .caption("MSE per iteration (×10⁻⁴ rad²)", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d((1..n_bars).into_segmented(), 0.0..m_max)?;
    ch.configure_mesh()
        .disable_x_mesh()
        .x_desc("iteration")
        .label_style(("sans-serif", 14))
        .draw()?;
    ch.draw_series(mse.iter().map(|&(it, v)| {
        let col = ramp(it, n_it.max(1));
        let mut r = Rectangle::new(
            [
                (SegmentValue::Exact(it), 0.0),
                (SegmentValue::Exact(it + 1), v),
            ],
            col.filled(),
        );
        r.set_margin(0, 0, 4, 4);
        r
    }))?;
    ch.draw_series(mse.iter().map(|&(it, v)| {
        Text::new(
            format!("{v:.1}"),
            (SegmentValue::CenterOf(it), v + 0.01 * m_max),
            ("sans-serif", 13).into_font().color(&BLACK).pos(
                plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Bottom,
                ),
            ),
        )
    }))?;

    // Summary table and details.
    let mut lines: Vec<(String, u32, RGBColor)> = Vec::new();
    let head = |s: &str| (s.to_string(), 18u32, BLACK);
    let row = |s: String| (s, 15u32, RGBColor(40, 40, 40));
    lines.push(head("Summary (metrics: docs/METHOD.md)"));
    match rec.session_summary() {
        Some(s) => {
            lines.push(row(format!("mean RMSE: {:.2}°", s.mean_rmse_deg)));
            lines.push(row(format!("final RMSE: {:.2}°", s.final_rmse_deg)));
            lines.push(row(format!(
                "best RMSE: {:.2}° (iteration {})",
                s.best_rmse_deg, s.best_iteration
            )));
            lines.push(row(format!(
                "convergence: {}",
                s.convergence_iteration
                    .map_or("not converged".into(), |i| format!("iteration {i}"))
            )));
        }
        None => lines.push(row("no completed iteration".into())),
    }
    if let Some(last) = rec.iterations.last() {
        lines.push(row(format!(
            "final max |e|: {:.2}°",
            last.max_abs_error_deg
        )));
    }
    let norms: Vec<String> = rec
        .iterations
        .iter()
        .filter(|i| i.normalised_error.is_finite())
        .map(|i| format!("{}:{:.3}", i.iteration, i.normalised_error))
        .collect();
    if !norms.is_empty() {
        lines.push(row("‖e‖/‖y_d‖ per iteration:".into()));
        for chunk in norms.chunks(5) {
            lines.push(row(format!("  {}", chunk.join(" "))));
        }
    }
    let (duration_s, stim_s) = session_times(rec);
    lines.push(row(format!(
        "session duration: {}",
        crate::report::clock(duration_s)
    )));
    lines.push(row(format!(
        "stimulation time: {} (pulse width > 0)",
        crate::report::clock(stim_s)
    )));
    // The safety events, as `records show` and the app's Summary list them.
    for l in crate::headless::records_cmd::safety_lines(rec)
        .into_iter()
        .skip(1)
    {
        lines.push(row(l.split_whitespace().collect::<Vec<_>>().join(" ")));
    }
    for s in &rec.summary.stops {
        lines.push((
            format!("STOP {:.1} s: {}", s.t_s, s.message),
            15,
            RGBColor(190, 20, 20),
        ));
    }
    lines.push(("".into(), 10, BLACK));
    lines.push(head("Profile and device"));
    lines.push(row(format!("subject: {}", c.subject_id)));
    lines.push(row(format!("device: {}", c.device)));
    if let Some(p) = &c.profile {
        lines.push(row(format!("arm: {}", p.arm)));
        lines.push(row(format!(
            "max pulse width   {} µs (rate {} µs/sample)",
            p.stimulation.max_pw_us, p.stimulation.rate_limit_us_per_sample
        )));
        lines.push(row(format!(
            "range of motion   {:.0}…{:.0}°",
            p.range_of_motion.min_deg, p.range_of_motion.max_deg
        )));
        if let Some(z) = &p.zero {
            lines.push(row(format!(
                "zero offset: {:.2}° ({})",
                z.offset_deg, z.timestamp
            )));
        }
        if let Some(e) = p.electrode_checks.last() {
            lines.push(row(format!(
                "electrodes        {} (threshold {})",
                e.verdict,
                e.threshold_us.map_or("-".into(), |t| format!("{t:.0} µs"))
            )));
        }
    }
    lines.push(row(format!(
        "controller        {}   trajectory {}",
        c.controller, c.trajectory
    )));
    lines.push(row(format!(
        "trial / rest      {} s / {} s   seed {}",
        c.trial_s,
        c.rest_s,
        c.seed.map_or("-".into(), |s| s.to_string())
    )));
    if let Some(h) = &c.model_sha256 {
        lines.push(row(format!("model sha256: {}…", &h[..h.len().min(16)])));
    }
    let mut y = 16;
    for (text, size, col) in lines {
        text_area.draw(&Text::new(
            text,
            (16, y),
            ("monospace", size as f64).into_font().color(&col),
        ))?;
        y += size as i32 + 9;
    }
    Ok(())
}

/// Session duration (session clock at the last recorded event) and the total time the
/// stimulator was delivering pulses (samples with a pulse width > 0), in seconds.
pub fn session_times(rec: &SessionRecord) -> (f64, f64) {
    let last_sample = rec.samples.iter().map(|s| s.t_s).fold(0.0, f64::max);
    let stim = rec
        .samples
        .iter()
        .filter(|s| s.pulse_width_us > 0.0)
        .count() as f64
        * crate::signal::TS_S;
    // The record's dose counts the calibration trial's stimulation too.
    let stim = rec.summary.dose.as_ref().map_or(stim, |d| d.stimulation_s);
    (rec.summary.last_t_s.max(last_sample), stim)
}

/// `m:ss`, the one way durations are written ("7:05"; "0:14").
pub fn clock_short(s: f64) -> String {
    let whole = s.max(0.0).round() as u64;
    format!("{}:{:02}", whole / 60, whole % 60)
}

/// `m:ss` (and the seconds) for a report line: "7:05 (425.0 s)".
pub fn clock(s: f64) -> String {
    let whole = s.max(0.0).round() as u64;
    format!("{}:{:02} ({s:.1} s)", whole / 60, whole % 60)
}
