//! The ratatui front end (SPEC §5): guided workflow screens, the live session screen,
//! summary and replay, over the UI-free core.
//!
//! * [`app`]   the state ([`App`]), [`App::apply`] for engine events, [`App::handle_key`]
//!   for keys, [`UiCommand`]s for the core, the view models the integration fills
//! * [`keys`]  the one key table (emergency stop first)
//! * [`theme`] colour and monochrome (NO_COLOR) styles
//! * [`render`] one module per screen region; [`render::render`] is the top level
//! * [`run`]   the terminal loop: raw mode, input thread, panic hook, bounded redraw

pub mod app;
#[doc(hidden)]
pub mod fixtures;
pub mod keys;
pub mod render;
pub mod run;
pub mod theme;

pub use app::{App, Overlay, Screen, Step, UiCommand};
pub use run::run_tui;
pub use theme::Theme;
