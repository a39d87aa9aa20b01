//! Subject screen: the profile list (filtered by the search), the highlighted profile
//! with its last session and electrode-check history, and the devices.

use crate::tui::app::{App, Overlay, PromptKind};
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, List, ListItem, ListState, Paragraph, Wrap};

pub const LIST_W: u16 = 30;
/// Electrode checks listed (newest first).
pub const CHECKS_SHOWN: usize = 4;

/// ```text
/// ┌ Subject profiles /filter ┐┌ Profile and devices ───────────────┐
/// │ > S-017  left            ││ id, arm, device, limits, session    │
/// │   S-018  right           ││ zero, last session                  │
/// │                          ││ electrode checks (newest first)     │
/// │ dir                      ││ devices · errors · keys             │
/// └──────────────────────────┘└────────────────────────────────────┘
/// ```
pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let v = &app.subject;
    let [list_a, detail_a] =
        Layout::horizontal([Constraint::Length(LIST_W), Constraint::Fill(1)]).areas(area);
    let visible = v.visible();
    let items: Vec<ListItem> = visible
        .iter()
        .map(|&i| {
            let p = &v.profiles[i];
            let mark = if p.invalid.is_some() {
                " !"
            } else if p.unsaved {
                " *"
            } else {
                ""
            };
            ListItem::new(format!("{:<12} {}{mark}", p.id, p.arm))
        })
        .collect();
    let empty = items.is_empty();
    let searching = app.overlay == Some(Overlay::Prompt)
        && app
            .prompt
            .as_ref()
            .is_some_and(|p| p.kind == PromptKind::Search);
    let mut title = vec![Span::styled(" Subject profiles ", t.title())];
    if searching {
        title.push(Span::styled(format!("/{}▏", v.filter), t.key()));
    } else if !v.filter.is_empty() {
        title.push(Span::styled(format!("/{} ", v.filter), t.dim()));
    }
    let mut block = Block::bordered().title(Line::from(title));
    if let Some(d) = &v.store_dir {
        block = block.title_bottom(Span::styled(format!(" {d} "), t.dim()));
    }
    let list = List::new(items)
        .block(block)
        .highlight_style(t.selected())
        .highlight_symbol("> ");
    let mut st = ListState::default().with_selected((!empty).then_some(v.selected));
    frame.render_stateful_widget(list, list_a, &mut st);

    let mut lines = Vec::new();
    if empty {
        if v.filter.is_empty() {
            lines.push(Line::from(Span::styled("No profiles found.", t.warn())));
        } else {
            lines.push(Line::from(Span::styled(
                format!("No profile matches '{}'.", v.filter),
                t.warn(),
            )));
        }
        lines.push(Line::from("n creates one (or: fes-ilc profile new)"));
    } else if let Some(p) = v.current() {
        lines.push(Line::from(Span::styled(
            format!("{} ({} arm)", p.id, p.arm),
            t.bold(),
        )));
        if let Some(e) = &p.invalid {
            lines.push(Line::from(Span::styled(format!("invalid: {e}"), t.bad())));
        }
        if !p.detail.is_empty() {
            lines.push(Line::from(p.detail.clone()));
        }
        if p.unsaved {
            lines.push(Line::from(Span::styled(
                "not saved: results stay in memory",
                t.dim(),
            )));
        }
        lines.push(Line::from(vec![
            Span::styled("zero ", t.dim()),
            Span::raw(p.zero.clone().unwrap_or_else(|| "not zeroed yet".into())),
        ]));
        lines.push(Line::from(vec![
            Span::styled("last session ", t.dim()),
            Span::raw(p.last_session.clone().unwrap_or_else(|| "none".into())),
        ]));
        lines.push(Line::from(Span::styled(
            "Electrode checks (newest first)",
            t.bold(),
        )));
        if p.checks.is_empty() {
            lines.push(Line::from(Span::styled("none yet", t.dim())));
        }
        for c in p.checks.iter().take(CHECKS_SHOWN) {
            lines.push(Line::from(format!("• {c}")));
        }
        if p.checks.len() > CHECKS_SHOWN {
            lines.push(Line::from(Span::styled(
                format!("… {} older", p.checks.len() - CHECKS_SHOWN),
                t.dim(),
            )));
        }
    }
    lines.push(Line::from(Span::styled("Devices", t.bold())));
    // The devices opened are the profile in use's: another highlighted profile shows
    // its own device, opened when it is chosen.
    match v.current() {
        Some(p) if v.in_use.as_ref().is_some_and(|u| *u != p.id) => {
            if !p.device.is_empty() {
                lines.push(Line::from(format!("• {} · opens on Enter", p.device)));
            }
        }
        _ => {
            if v.devices.is_empty() {
                lines.push(Line::from(Span::styled("none yet", t.dim())));
            }
            for d in &v.devices {
                lines.push(Line::from(format!("• {d}")));
            }
        }
    }
    if let Some(e) = &v.error {
        lines.push(Line::from(Span::styled(e.clone(), t.bad())));
    }
    if let Some(n) = &app.notice {
        lines.push(Line::from(Span::styled(n.clone(), t.ok())));
    }
    lines.push(Line::from(Span::styled(
        "↑/↓ choose · Enter use · / search · n new · e edit · d device · o records",
        t.dim(),
    )));
    frame.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(Block::bordered().title(Span::styled(" Profile and devices ", t.title()))),
        detail_a,
    );
}
