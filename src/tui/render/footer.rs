//! Footer: the emergency-stop hint first, then this screen's keys (from the key table).
//! A hint is never cut: on a narrow terminal the keys are written short (`?` for
//! `?/h/F1`), then whole hints are left out — quit first, then from the end, the step's
//! Enter hint last — since help (`?`) lists them all.

use crate::tui::app::{App, Screen, Step};
use crate::tui::keys;
use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;

/// The hints that fit in `width` columns, as (label, text); the first is the stop.
pub fn fitting_hints(
    hints: &[(&'static str, &'static str)],
    width: usize,
) -> Vec<(String, &'static str)> {
    let len = |v: &[(String, &str)]| -> usize {
        1 + v
            .iter()
            .map(|(l, t)| l.chars().count() + 1 + t.chars().count())
            .sum::<usize>()
            + 3 * v.len().saturating_sub(1)
    };
    let mut v: Vec<(String, &str)> = hints.iter().map(|(l, t)| (l.to_string(), *t)).collect();
    if len(&v) <= width {
        return v;
    }
    // Short keys: the first spelling of each (the stop keeps both: Space and Esc).
    for (l, _) in v.iter_mut().skip(1) {
        if let Some((first, _)) = l.split_once('/')
            && !first.is_empty()
        {
            *l = first.to_string();
        }
    }
    while len(&v) > width && v.len() > 1 {
        // Quit goes first (help lists it), then the last hint that is not the step's
        // Enter (kept to the end).
        let i = v
            .iter()
            .position(|(l, _)| l == "q")
            .or_else(|| v.iter().rposition(|(l, _)| l != "Enter").filter(|&i| i > 0))
            .unwrap_or(v.len() - 1);
        v.remove(i);
    }
    v
}

/// The hints, or a notice (e.g. why Ctrl-Z was refused) in place of all but the stop.
/// The subject screen shows its notices in its own body.
pub fn render(frame: &mut Frame, area: Rect, app: &App) {
    let t = &app.theme;
    let hints = keys::footer_hints(&app.scopes());
    let mut spans = vec![Span::raw(" ")];
    let notice = app
        .notice
        .as_deref()
        .filter(|_| app.screen != Screen::Step(Step::Subject));
    for (i, (label, text)) in fitting_hints(&hints, area.width as usize)
        .into_iter()
        .enumerate()
    {
        if i > 0
            && let Some(n) = notice
        {
            spans.push(Span::styled(" · ", t.dim()));
            spans.push(Span::raw(n.to_string()));
            break;
        }
        if i > 0 {
            spans.push(Span::styled(" · ", t.dim()));
        }
        if i == 0 {
            spans.push(Span::styled(format!("{label} {text}"), t.estop_key()));
        } else {
            spans.push(Span::styled(label, t.key()));
            spans.push(Span::raw(format!(" {text}")));
        }
    }
    frame.render_widget(Paragraph::new(Line::from(spans)), area);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hints_are_shortened_then_left_out_whole_never_cut() {
        let hints = [
            ("Space/Esc", "EMERGENCY STOP"),
            ("?/h/F1", "help"),
            ("q", "quit"),
            ("p", "pause after trial"),
            ("Enter", "start/continue"),
        ];
        assert_eq!(fitting_hints(&hints, 200).len(), 5);
        let v = fitting_hints(&hints, 80);
        let text: Vec<String> = v.iter().map(|(l, t)| format!("{l} {t}")).collect();
        let line = format!(" {}", text.join(" · "));
        assert!(line.chars().count() <= 80, "{line}");
        assert_eq!(v[0].0, "Space/Esc");
        assert_eq!(v.last().unwrap().0, "Enter", "{line}");
        assert!(line.contains("? help"), "{line}");
        assert!(line.contains("p pause after trial"), "{line}");
        // Very narrow: the stop alone still shows.
        assert_eq!(fitting_hints(&hints, 10).len(), 1);
    }
}
