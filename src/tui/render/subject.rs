//! Subject screen: the profile list, the selected profile and the devices.

use crate::tui::app::App;
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, List, ListItem, ListState, Paragraph, Wrap};

pub const LIST_W: u16 = 30;

/// ```text
/// ┌ Subject profiles ┐┌ Profile / devices ─────────────┐
/// │ > S-017  left    ││ detail of the selected profile │
/// │   S-018  right   ││ devices, errors                │
/// └──────────────────┘└────────────────────────────────┘
/// ```
pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let v = &app.subject;
    let [list_a, detail_a] =
        Layout::horizontal([Constraint::Length(LIST_W), Constraint::Fill(1)]).areas(area);
    let items: Vec<ListItem> = v
        .profiles
        .iter()
        .map(|p| ListItem::new(format!("{:<10} {}", p.id, p.arm)))
        .collect();
    let empty = items.is_empty();
    let list = List::new(items)
        .block(Block::bordered().title(Span::styled(" Subject profiles ", t.title())))
        .highlight_style(t.selected())
        .highlight_symbol("> ");
    let mut st = ListState::default().with_selected((!empty).then_some(v.selected));
    frame.render_stateful_widget(list, list_a, &mut st);

    let mut lines = Vec::new();
    if empty {
        lines.push(Line::from(Span::styled("No profiles found.", t.warn())));
        lines.push(Line::from("Create one: fes-ilc profile new"));
    } else if let Some(p) = v.profiles.get(v.selected) {
        lines.push(Line::from(Span::styled(
            format!("{} ({} arm)", p.id, p.arm),
            t.bold(),
        )));
        lines.push(Line::from(p.detail.clone()));
    }
    lines.push(Line::from(""));
    lines.push(Line::from(Span::styled("Devices", t.bold())));
    if v.devices.is_empty() {
        lines.push(Line::from(Span::styled("none yet", t.dim())));
    }
    for d in &v.devices {
        lines.push(Line::from(format!("• {d}")));
    }
    if let Some(e) = &v.error {
        lines.push(Line::from(""));
        lines.push(Line::from(Span::styled(e.clone(), t.bad())));
    }
    lines.push(Line::from(""));
    lines.push(Line::from(Span::styled(
        "↑/↓ choose · Enter use this subject",
        t.dim(),
    )));
    frame.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(Block::bordered().title(Span::styled(" Profile and devices ", t.title()))),
        detail_a,
    );
}
