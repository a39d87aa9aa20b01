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
        Scope::Help => " [help]",
        Scope::Screens => "",
        Scope::Subject => " [subject]",
        Scope::Session => " [session]",
        Scope::Summary => " [summary]",
        Scope::Replay => " [replay]",
    }
}

pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let mut lines: Vec<Line> = BINDINGS
        .iter()
        .filter(|b| b.scope != Scope::Help)
        .map(|b| {
            let key_style = if b.scope == Scope::Always {
                t.estop_key()
            } else {
                t.key()
            };
            Line::from(vec![
                Span::styled(format!(" {:<10}", b.label), key_style),
                Span::raw(format!(" {}{}", b.help, scope_note(b.scope))),
            ])
        })
        .collect();
    lines.push(Line::from(Span::styled(
        " demo: any key takes control; Space/Esc still stops first",
        t.dim(),
    )));
    let h = lines.len() as u16 + 2;
    let r = centered(area, HELP_W, h);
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
