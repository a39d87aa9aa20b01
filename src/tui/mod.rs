//! The ratatui front end (docs/DESIGN.md): guided workflow screens, the live session screen,
//! summary and replay, over the UI-free core.
//!
//! * [`app`]    the state ([`App`]) and its view models, [`UiCommand`]s for the core
//! * [`update`] the one update path: [`update::update`] folds a [`update::Msg`] (key, tick,
//!   workflow event, an answer of the command thread) into the state
//! * [`keys`]   the one key table (emergency stop first) and each screen's key handling
//! * [`theme`]  colour and monochrome (NO_COLOR) styles
//! * [`render`] one module per screen region; [`render::render`] is the top level
//! * [`run`]    the terminal loop: raw mode, input thread, panic hook, bounded redraw
//! * [`glue`]   the wiring to [`crate::workflow`] and the command lines
//!
//! The TUI calls the stop handle itself on Space/Esc/Ctrl-C, SIGINT/SIGTERM/SIGHUP, a
//! panic and before `Quit`; the core must still treat [`UiCommand::EmergencyStop`] as a
//! stop, and must not restart output before [`UiCommand::AcknowledgeStop`].

pub mod app;
pub mod glue;
pub mod keys;
pub mod render;
pub mod run;
pub mod theme;
pub mod update;

pub use app::{App, Overlay, Screen, Step, UiCommand};
pub use run::run_tui;
pub use theme::Theme;
pub use update::{Msg, update};
