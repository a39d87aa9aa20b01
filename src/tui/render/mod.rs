//! Rendering: one module per screen region, each with a plain `render(frame, area, …)`.

use super::app::{App, Overlay, Screen, Step};
use ratatui::Frame;
use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};

pub mod banner;
pub mod bars;
pub mod bigtext;
pub mod chart;
pub mod confirm;
pub mod electrodes;
pub mod footer;
pub mod header;
pub mod help;
pub mod history;
pub mod model;
pub mod popup;
pub mod probe;
pub mod pulse;
pub mod replay;
pub mod session;
pub mod steps;
pub mod subject;
pub mod summary;
pub mod zeroing;

/// Status bar height (rows).
pub const HEADER_H: u16 = 1;
/// Step indicator height.
pub const STEPS_H: u16 = 1;
/// Footer (key hints) height.
pub const FOOTER_H: u16 = 1;

/// The whole frame.
///
/// ```text
/// ┌──────────────────────────────────────────────────────────────┐
/// │ header: fes-ilc · subject · device · connection │ output     │ HEADER_H
/// │ steps:  Subject ✓ Zero ✓ … [Session 4/10] Summary │ DEMO     │ STEPS_H
/// ├──────────────────────────────────────────────────────────────┤
/// │                                                              │
/// │ body: the current screen (subject, zeroing, electrodes,      │ fill
/// │       model, session, summary or replay)                     │
/// │                                                              │
/// ├──────────────────────────────────────────────────────────────┤
/// │ footer: Space/Esc EMERGENCY STOP · hints of this screen      │ FOOTER_H
/// └──────────────────────────────────────────────────────────────┘
/// overlays, drawn last: STOPPED banner (top of the body),
/// help, prompt and list popups (centred), quit confirmation (centred)
/// ```
pub fn render(frame: &mut Frame, app: &App) {
    let area = frame.area();
    let [header_a, steps_a, body_a, footer_a] = Layout::vertical([
        Constraint::Length(HEADER_H),
        Constraint::Length(STEPS_H),
        Constraint::Fill(1),
        Constraint::Length(FOOTER_H),
    ])
    .areas(area);
    header::render(frame, header_a, app);
    steps::render(frame, steps_a, app);
    match app.screen {
        Screen::Step(Step::Subject) => subject::render(frame, body_a, app),
        Screen::Step(Step::Zeroing) => zeroing::render(frame, body_a, app),
        Screen::Step(Step::Electrodes) => electrodes::render(frame, body_a, app),
        Screen::Step(Step::Model) => model::render(frame, body_a, app),
        Screen::Step(Step::Session) => session::render(frame, body_a, app),
        Screen::Step(Step::Summary) => summary::render(frame, body_a, app),
        Screen::Replay => replay::render(frame, body_a, app),
        Screen::History => history::render(frame, body_a, app),
    }
    footer::render(frame, footer_a, app);
    // Overlays last.
    if let Some(stop) = &app.stopped {
        banner::render(frame, body_a, app, stop);
    }
    match app.overlay {
        Some(Overlay::Help) => help::render(frame, area, app),
        Some(Overlay::QuitConfirm) => confirm::render(frame, area, app),
        Some(Overlay::Prompt) => popup::prompt(frame, body_a, app),
        Some(Overlay::Picker) => popup::picker(frame, body_a, app),
        Some(Overlay::TargetQuestion) => confirm::target(frame, body_a, app),
        None => {}
    }
}

/// A `w`×`h` rectangle centred in `area`, clipped to it.
pub fn centered(area: Rect, w: u16, h: u16) -> Rect {
    let w = w.min(area.width);
    let h = h.min(area.height);
    Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w,
        h,
    )
}

/// A bar of `frac` (0…1) over `width` cells with eighth blocks.
pub fn hbar(frac: f64, width: usize) -> String {
    const PARTS: [&str; 8] = ["", "▏", "▎", "▍", "▌", "▋", "▊", "▉"];
    let frac = if frac.is_finite() {
        frac.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let eighths = (frac * width as f64 * 8.0).round() as usize;
    let mut s = "█".repeat(eighths / 8);
    s.push_str(PARTS[eighths % 8]);
    s
}

/// Render the app into an off-screen buffer of `w`×`h` (tests, benches).
pub fn render_to_buffer(app: &App, w: u16, h: u16) -> Buffer {
    let mut term =
        ratatui::Terminal::new(ratatui::backend::TestBackend::new(w, h)).expect("test backend");
    term.draw(|f| render(f, app)).expect("test backend draw");
    term.backend().buffer().clone()
}

/// The buffer's text, one line per row, trailing spaces kept (snapshots).
pub fn buffer_to_string(buf: &Buffer) -> String {
    let mut s = String::new();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            s.push_str(buf[(x, y)].symbol());
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tui::Theme;

    #[test]
    fn hbar_fills_eighths_and_clamps() {
        assert_eq!(hbar(0.0, 4), "");
        assert_eq!(hbar(1.0, 4), "████");
        assert_eq!(hbar(0.5 + 1.0 / 64.0, 4), "██▏");
        assert_eq!(hbar(7.0, 2), "██");
        assert_eq!(hbar(f64::NAN, 3), "");
    }

    #[test]
    fn every_screen_survives_20x5() {
        let mut app = App::new(Theme::colour(), true);
        for step in Step::ALL {
            app.goto(step);
            let text = buffer_to_string(&render_to_buffer(&app, 20, 5));
            assert_eq!(text.lines().count(), 5);
        }
        app.screen = Screen::Replay;
        let _ = render_to_buffer(&app, 20, 5);
    }

    #[test]
    fn footer_starts_with_the_emergency_stop() {
        let app = App::new(Theme::monochrome(), false);
        let text = buffer_to_string(&render_to_buffer(&app, 80, 24));
        let last = text.lines().last().unwrap();
        assert!(
            last.trim_start().starts_with("Space/Esc EMERGENCY STOP"),
            "{last}"
        );
    }
}
