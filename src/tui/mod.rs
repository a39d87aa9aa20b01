//! The ratatui front end (docs/DESIGN.md): guided workflow screens, the live session screen,
//! summary and replay, over the UI-free core.
//!
//! * [`app`]   the state ([`App`]), [`App::apply`] for engine events, [`App::handle_key`]
//!   for keys, [`UiCommand`]s for the core, the view models the integration fills
//! * [`keys`]  the one key table (emergency stop first)
//! * [`theme`] colour and monochrome (NO_COLOR) styles
//! * [`render`] one module per screen region; [`render::render`] is the top level
//! * [`run`]   the terminal loop: raw mode, input thread, panic hook, bounded redraw
//!
//! Wiring (integration): build `App::new(Theme::from_env(), demo)`, fill
//! `app.status` (subject, device, connection, `max_pw_us`), `app.subject`,
//! `app.session.controller`/`trajectory`/`sample_period_s`, then call
//! [`run_tui`] (or [`run::run_tui_with`] with a hook that updates the zeroing,
//! electrode, model and status view models from the workflow's own state) with the
//! engine's event receiver, a command sender and the stop handle
//! ([`crate::device::StopHandle`]). The TUI calls the stop handle itself on
//! Space/Esc/Ctrl-C, SIGINT/SIGTERM/SIGHUP, a panic and before `Quit`; the core must
//! still treat [`UiCommand::EmergencyStop`] as a stop, and must not restart output
//! before [`UiCommand::AcknowledgeStop`].

pub mod app;
#[doc(hidden)]
pub mod fixtures;
pub mod glue;
pub mod keys;
pub mod render;
pub mod run;
pub mod theme;

pub use app::{App, Overlay, Screen, Step, UiCommand};
pub use run::run_tui;
pub use theme::Theme;
