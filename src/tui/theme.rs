//! Styles. The colour theme uses only the 16 named ANSI colours on the terminal's own
//! background (never sets a background except for the STOPPED banner), so it reads on
//! light and dark terminals. The monochrome theme (NO_COLOR, <https://no-color.org>)
//! uses bold / reverse / underline / dim only; the chart also tells its series apart by
//! marker, so nothing depends on colour.

use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Theme {
    pub mono: bool,
}

impl Default for Theme {
    fn default() -> Self {
        Self::colour()
    }
}

impl Theme {
    pub const fn colour() -> Self {
        Self { mono: false }
    }
    pub const fn monochrome() -> Self {
        Self { mono: true }
    }
    /// Monochrome when `NO_COLOR` is set to a non-empty value.
    pub fn from_env() -> Self {
        Self::from_no_color(std::env::var_os("NO_COLOR").as_deref())
    }
    pub fn from_no_color(v: Option<&std::ffi::OsStr>) -> Self {
        match v {
            Some(s) if !s.is_empty() => Self::monochrome(),
            _ => Self::colour(),
        }
    }

    fn pick(&self, colour: Style, mono: Style) -> Style {
        if self.mono { mono } else { colour }
    }

    pub fn text(&self) -> Style {
        Style::default()
    }
    pub fn bold(&self) -> Style {
        Style::default().add_modifier(Modifier::BOLD)
    }
    pub fn dim(&self) -> Style {
        self.pick(
            Style::default().fg(Color::DarkGray),
            Style::default().add_modifier(Modifier::DIM),
        )
    }
    /// The status bar.
    pub fn header(&self) -> Style {
        Style::default().add_modifier(Modifier::REVERSED)
    }
    pub fn title(&self) -> Style {
        self.pick(
            Style::default()
                .fg(Color::Cyan)
                .add_modifier(Modifier::BOLD),
            Style::default().add_modifier(Modifier::BOLD),
        )
    }
    pub fn border(&self) -> Style {
        Style::default()
    }
    pub fn ok(&self) -> Style {
        self.pick(
            Style::default()
                .fg(Color::Green)
                .add_modifier(Modifier::BOLD),
            Style::default().add_modifier(Modifier::BOLD),
        )
    }
    pub fn warn(&self) -> Style {
        self.pick(
            Style::default()
                .fg(Color::Magenta)
                .add_modifier(Modifier::BOLD),
            Style::default().add_modifier(Modifier::UNDERLINED),
        )
    }
    pub fn bad(&self) -> Style {
        self.pick(
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
            Style::default().add_modifier(Modifier::BOLD | Modifier::UNDERLINED),
        )
    }
    /// "STIMULATING" in the status bar (drawn on the reversed header).
    pub fn stimulating(&self) -> Style {
        self.pick(
            Style::default()
                .fg(Color::Red)
                .add_modifier(Modifier::BOLD | Modifier::REVERSED),
            Style::default().add_modifier(Modifier::BOLD),
        )
    }
    /// The STOPPED banner: white on red; monochrome: bold reverse.
    pub fn stopped(&self) -> Style {
        self.pick(
            Style::default()
                .fg(Color::White)
                .bg(Color::Red)
                .add_modifier(Modifier::BOLD),
            Style::default().add_modifier(Modifier::BOLD | Modifier::REVERSED),
        )
    }
    pub fn demo(&self) -> Style {
        self.pick(
            Style::default()
                .fg(Color::Blue)
                .add_modifier(Modifier::BOLD | Modifier::REVERSED),
            Style::default().add_modifier(Modifier::BOLD | Modifier::REVERSED),
        )
    }
    /// A key name in help and footer.
    pub fn key(&self) -> Style {
        self.pick(
            Style::default()
                .fg(Color::Cyan)
                .add_modifier(Modifier::BOLD),
            Style::default().add_modifier(Modifier::BOLD),
        )
    }
    pub fn estop_key(&self) -> Style {
        self.pick(
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
            Style::default().add_modifier(Modifier::BOLD | Modifier::REVERSED),
        )
    }
    pub fn current_step(&self) -> Style {
        Style::default().add_modifier(Modifier::BOLD | Modifier::REVERSED)
    }
    pub fn selected(&self) -> Style {
        Style::default().add_modifier(Modifier::REVERSED)
    }
    pub fn desired(&self) -> Style {
        self.pick(Style::default().fg(Color::Cyan), Style::default())
    }
    pub fn measured(&self) -> Style {
        self.pick(
            Style::default()
                .fg(Color::Green)
                .add_modifier(Modifier::BOLD),
            Style::default().add_modifier(Modifier::BOLD),
        )
    }
    pub fn previous(&self) -> Style {
        self.dim()
    }
    pub fn bar(&self) -> Style {
        self.pick(Style::default().fg(Color::Blue), Style::default())
    }
    pub fn bar_current(&self) -> Style {
        self.pick(
            Style::default()
                .fg(Color::Green)
                .add_modifier(Modifier::BOLD),
            Style::default().add_modifier(Modifier::BOLD),
        )
    }
    pub fn gauge(&self) -> Style {
        self.pick(Style::default().fg(Color::Red), Style::default())
    }
    pub fn desired_marker(&self) -> Marker {
        Marker::Braille
    }
    pub fn measured_marker(&self) -> Marker {
        Marker::HalfBlock
    }
    pub fn previous_marker(&self) -> Marker {
        Marker::Dot
    }
    /// The overshoot guard's ceiling (shown with the calibration, never with `previous`).
    pub fn guard_marker(&self) -> Marker {
        Marker::Dot
    }
}
