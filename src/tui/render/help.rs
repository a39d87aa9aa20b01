//! Help overlay: every binding of the key table.

use super::centered;
use crate::tui::app::App;
use crate::tui::keys::{BINDINGS, Scope};
use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Clear, Paragraph};

pub const HELP_W: u16 = 72;

fn scope_note(s: Scope) -> &'static str {
    match s {
        Scope::Always => "",
        Scope::Stopped => " [stopped]",
        Scope::Confirm => " [quit?]",
        Scope::Target => " [target]",
        Scope::Help => " [help]",
        Scope::Screens => "",
        Scope::Subject => " [subject]",
        Scope::Session => " [session]",
        Scope::Summary => " [summary]",
        Scope::Replay => " [replay]",
        Scope::History => " [history]",
        Scope::Prompt => " [input]",
        Scope::Picker => " [list]",
    }
}

/// `s` cut to `w` characters (with "…" when cut).
fn fit(s: &str, w: usize) -> String {
    if s.chars().count() <= w {
        s.to_string()
    } else {
        let mut t: String = s.chars().take(w.saturating_sub(1)).collect();
        t.push('…');
        t
    }
}

/// One column of [`HELP_W`] when every key fits in the height, else two columns
/// (help texts cut to the column), so every key is listed at 80×24.
///
/// ```text
/// ┌ Keys — ? or Enter closes ─────────────────────────────┐
/// │ Space/Esc  EMERGENCY STOP…   │ p     pause after trial… │
/// │ …                            │ …                        │
/// └────────────────────────────────────────────────────────┘
/// ```
pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let entries: Vec<(&str, String, bool)> = BINDINGS
        .iter()
        .filter(|b| b.scope != Scope::Help)
        .map(|b| {
            (
                b.label,
                format!("{}{}", b.help, scope_note(b.scope)),
                b.scope == Scope::Always,
            )
        })
        .collect();
    let demo = " demo: any key takes control; Space/Esc still stops first";
    let one_column = entries.len() as u16 + 3 <= area.height;
    let (w, rows) = if one_column {
        (HELP_W, entries.len())
    } else {
        (area.width.min(120), entries.len().div_ceil(2))
    };
    let col_w = if one_column {
        w.saturating_sub(2) as usize
    } else {
        (w.saturating_sub(2) / 2) as usize
    };
    let cell = |i: usize| -> Vec<Span> {
        let Some((label, help, estop)) = entries.get(i) else {
            return vec![Span::raw(" ".repeat(col_w))];
        };
        let key_style = if *estop { t.estop_key() } else { t.key() };
        let text = fit(&format!(" {help}"), col_w.saturating_sub(11));
        let pad = col_w.saturating_sub(11 + text.chars().count());
        vec![
            Span::styled(format!(" {label:<10}"), key_style),
            Span::raw(text),
            Span::raw(" ".repeat(pad)),
        ]
    };
    let mut lines: Vec<Line> = (0..rows)
        .map(|r| {
            if one_column {
                Line::from(cell(r))
            } else {
                let mut v = cell(r);
                v.extend(cell(r + rows));
                Line::from(v)
            }
        })
        .collect();
    // The demo's own rule, while a demo runs (the rows are needed for the keys at 80×24).
    if app.demo {
        lines.push(Line::from(Span::styled(
            fit(demo, w.saturating_sub(2) as usize),
            t.dim(),
        )));
    }
    let h = lines.len() as u16 + 2;
    let r = centered(area, w, h);
    frame.render_widget(Clear, r);
    frame.render_widget(
        Paragraph::new(lines).block(
            Block::bordered()
                .title(Span::styled(" Keys — ? or Enter closes ", t.title()))
                .border_style(t.border()),
        ),
        r,
    );
}
