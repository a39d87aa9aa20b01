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
    // One unit for the caption, the ticks and the bars' numbers.
    let axis = MseAxis::of(rec.iterations.iter().map(|i| i.mse_rad2));
    let mse: Vec<(usize, f64)> = rec
        .iterations
        .iter()
        .map(|i| (i.iteration, axis.scaled(i.mse_rad2)))
        .collect();
    let m_max = mse.iter().map(|m| m.1).fold(1e-3, f64::max) * 1.15;
    let n_bars = mse.len().max(c.iterations).max(1);
    let caption = format!("MSE per iteration ({})", axis.unit());
    let mut ch = ChartBuilder::on(&bars_area)
        .caption(caption, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d((1..n_bars).into_segmented(), 0.0..m_max)?;
    ch.configure_mesh()
        .disable_x_mesh()
        .x_desc("iteration")
        .y_label_formatter(&|v| axis.tick(*v, m_max))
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
            axis.value(v),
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
            lines.push(row(format!("\u{a0}\u{a0}{}", chunk.join(" "))));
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
    for l in safety_lines(rec).into_iter().skip(1) {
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
        // Long lines (a calibration's numbers, a stop's message) wrap inside the column.
        let max_chars = ((WIDTH - LEFT_W - 24) as f64 / (0.55 * size as f64)) as usize;
        for part in wrap(&text, max_chars) {
            text_area.draw(&Text::new(
                part,
                (16, y),
                ("monospace", size as f64).into_font().color(&col),
            ))?;
            y += size as i32 + 6;
        }
    }
    Ok(())
}

/// `text` in lines of at most `width` characters, broken between words; a continuation
/// is indented by two no-break spaces (SVG keeps those).
fn wrap(text: &str, width: usize) -> Vec<String> {
    const INDENT: &str = "\u{a0}\u{a0}";
    let mut out: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in text.split(' ') {
        let len = line.chars().count();
        if len > 0 && len + 1 + word.chars().count() > width {
            out.push(std::mem::take(&mut line));
            line.push_str(INDENT);
        } else if !line.is_empty() && line != INDENT {
            line.push(' ');
        }
        line.push_str(word);
    }
    out.push(line);
    out
}

/// The MSE chart's unit: ×10⁻⁴ rad² (the app's unit) while the largest MSE reads
/// between 1 and 5000 in it, else the power of ten of the largest MSE, so the ticks
/// and the bars' numbers never all read "0.0" nor run to many digits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MseAxis {
    /// The unit is 10^exponent rad².
    pub exponent: i32,
}

impl MseAxis {
    pub fn of(mse_rad2: impl Iterator<Item = f64>) -> Self {
        let max = mse_rad2.filter(|v| v.is_finite()).fold(0.0f64, f64::max);
        let exponent = if max <= 0.0 || (1e-4..5e-1).contains(&max) {
            -4
        } else {
            max.log10().floor() as i32
        };
        Self { exponent }
    }
    /// An MSE (rad²) in this unit.
    pub fn scaled(&self, mse_rad2: f64) -> f64 {
        mse_rad2 / 10f64.powi(self.exponent)
    }
    /// "×10⁻⁴ rad²" (or "rad²" for 10⁰).
    pub fn unit(&self) -> String {
        if self.exponent == 0 {
            return "rad²".into();
        }
        let sup: String = self
            .exponent
            .to_string()
            .chars()
            .map(|c| match c {
                '-' => '⁻',
                d => "⁰¹²³⁴⁵⁶⁷⁸⁹"
                    .chars()
                    .nth(d.to_digit(10).unwrap_or(0) as usize)
                    .unwrap_or('?'),
            })
            .collect();
        format!("×10{sup} rad²")
    }
    /// A tick label on an axis up to `top` (in this unit): as many decimals as the
    /// tick steps (a tenth of the axis or so) need to differ.
    pub fn tick(&self, v: f64, top: f64) -> String {
        let step = (top / 10.0).max(1e-12);
        let decimals = (-step.log10().floor()).clamp(0.0, 6.0) as usize;
        format!("{v:.decimals$}")
    }
    /// A bar's number: three significant digits.
    pub fn value(&self, v: f64) -> String {
        let decimals = if v >= 100.0 {
            0
        } else if v >= 10.0 {
            1
        } else {
            2
        };
        format!("{v:.decimals$}")
    }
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

/// What a record says about the session's safety and length, one line each: the
/// durations (session time, stimulation time with the calibration's part), the
/// calibration, the overshoot guard's episodes and the trials it ended, the pauses.
pub fn safety_lines(r: &SessionRecord) -> Vec<String> {
    let s = &r.summary;
    let mut out = Vec::new();
    let mut d = format!("durations   session {}", clock_short(s.last_t_s));
    if let Some(dose) = &s.dose {
        d.push_str(&format!(
            " · stimulation {} · peak {:.0} µs",
            clock_short(dose.stimulation_s),
            dose.max_pulse_width_us
        ));
    }
    if let Some(c) = &s.calibration {
        d.push_str(&format!(
            " · calibration {:.1} s of it",
            c.fit.stimulation_s
        ));
    }
    out.push(d);
    if let Some(c) = &s.calibration {
        out.push(format!(
            "calibration {:.1} s of stimulation · threshold {:.0} µs · top {:.0} µs · peak {:.1}° · e_MSE {:.2e} → {:.2e} rad²",
            c.fit.stimulation_s,
            c.fit.threshold_us,
            c.fit.top_us,
            c.fit.peak_angle_deg,
            c.fit.prior_e_mse_rad2,
            c.fit.e_mse_rad2
        ));
    }
    let mut g = format!("overshoot guard {} episode(s)", s.overshoot_guard_episodes);
    if !s.guard_ended_trials.is_empty() {
        let t: Vec<String> = s.guard_ended_trials.iter().map(|i| i.to_string()).collect();
        g.push_str(&format!(" · ended trial(s) {}", t.join(", ")));
    }
    out.push(g);
    let pauses = r
        .events
        .iter()
        .filter(|e| e.get("event").and_then(|v| v.as_str()) == Some("paused"))
        .count();
    out.push(format!("pauses      {pauses}"));
    out
}

#[cfg(test)]
mod axis_tests {
    use super::*;

    /// Plotters' tick steps are 1, 2 or 5 × 10^k, about ten of them on the axis.
    fn ticks(top: f64) -> Vec<f64> {
        let raw = top / 10.0;
        let p = 10f64.powf(raw.log10().floor());
        let step = [1.0, 2.0, 5.0, 10.0]
            .iter()
            .map(|m| m * p)
            .find(|s| *s >= raw)
            .unwrap();
        (0..)
            .map(|i| i as f64 * step)
            .take_while(|v| *v <= top)
            .collect()
    }

    #[test]
    fn the_caption_ticks_and_bars_share_one_readable_unit() {
        for (max, exponent) in [
            (3.0e-3, -4),
            (1.2e-4, -4),
            (3.0e-7, -7),
            (5.0e-5, -5),
            (0.6, -1),
            (2.5, 0),
            (0.0, -4),
        ] {
            let a = MseAxis::of([max * 0.1, max].into_iter());
            assert_eq!(a.exponent, exponent, "max {max}");
            let top = a.scaled(max).max(1e-3) * 1.15;
            // Every tick reads differently: no row of "0.0".
            let labels: Vec<String> = ticks(top).iter().map(|v| a.tick(*v, top)).collect();
            let mut unique = labels.clone();
            unique.dedup();
            assert_eq!(unique, labels, "max {max}: {labels:?}");
            // The bars' number is the same value as the ticks (in the caption's unit).
            let shown: f64 = a.value(a.scaled(max)).parse().unwrap();
            assert!(
                (shown * 10f64.powi(a.exponent) - max).abs() <= 0.01 * max.max(1e-12),
                "max {max}: {shown} {}",
                a.unit()
            );
        }
        assert_eq!(MseAxis { exponent: -4 }.unit(), "×10⁻⁴ rad²");
        assert_eq!(MseAxis { exponent: -12 }.unit(), "×10⁻¹² rad²");
        assert_eq!(MseAxis { exponent: 0 }.unit(), "rad²");
        assert_eq!(
            wrap("calibration 27.2 s of stimulation · threshold 134 µs", 30),
            [
                "calibration 27.2 s of",
                "\u{a0}\u{a0}stimulation · threshold 134",
                "\u{a0}\u{a0}µs"
            ]
        );
    }
}
