//! Popups drawn over the screen: the one-line text input ([`prompt`]) and the list to
//! choose from ([`picker`]). The search prompt is drawn in the subject list instead.

use super::centered;
use crate::tui::app::{App, PromptKind};
use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Clear, List, ListItem, ListState, Paragraph, Wrap};

/// Width of both popups (clipped to the screen).
pub const POPUP_W: u16 = 64;
/// Rows of the list popup at most.
pub const PICKER_ROWS: u16 = 14;

/// ```text
/// ┌ New profile ─────────────────────────┐
/// │ > S-019▏                             │
/// │ hint                                 │
/// │ Space/Esc emergency stop             │
/// └──────────────────────────────────────┘
/// ```
pub fn prompt(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let Some(p) = &app.prompt else {
        return;
    };
    if p.kind == PromptKind::Search {
        return; // shown in the subject list's title
    }
    let mut lines = vec![Line::from(vec![
        Span::styled("> ", t.key()),
        Span::styled(p.input.clone(), t.bold()),
        Span::styled("▏", t.key()),
    ])];
    if let Some(e) = &p.error {
        lines.push(Line::from(Span::styled(e.clone(), t.bad())));
    }
    lines.push(Line::from(Span::styled(p.hint.clone(), t.dim())));
    lines.push(Line::from(Span::styled(
        "Space/Esc still EMERGENCY STOP",
        t.dim(),
    )));
    let r = centered(area, POPUP_W, lines.len() as u16 + 2 + 1);
    frame.render_widget(Clear, r);
    frame.render_widget(
        Paragraph::new(lines).wrap(Wrap { trim: true }).block(
            Block::bordered()
                .title(Span::styled(p.title.clone(), t.title()))
                .border_style(t.bold()),
        ),
        r,
    );
}

/// ```text
/// ┌ Device of S-017 ─────────────────────┐
/// │ > sim:stroke-1                       │
/// │   serial:/dev/ttyUSB0                │
/// └ ↑/↓ Enter choose · x close ──────────┘
/// ```
pub fn picker(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let Some(p) = &app.picker else {
        return;
    };
    let rows = (p.labels.len().max(1) as u16).min(PICKER_ROWS);
    let r = centered(area, POPUP_W, rows + 2);
    frame.render_widget(Clear, r);
    let block = Block::bordered()
        .title(Span::styled(p.title.clone(), t.title()))
        .title_bottom(Span::styled(" ↑/↓ · Enter choose · x close ", t.dim()))
        .border_style(t.bold());
    if p.labels.is_empty() {
        frame.render_widget(
            Paragraph::new(Span::styled(p.empty.clone(), t.dim())).block(block),
            r,
        );
        return;
    }
    let items: Vec<ListItem> = p.labels.iter().map(|l| ListItem::new(l.clone())).collect();
    let mut st = ListState::default().with_selected(Some(p.selected));
    frame.render_stateful_widget(
        List::new(items)
            .block(block)
            .highlight_style(t.selected())
            .highlight_symbol("> "),
        r,
        &mut st,
    );
}
