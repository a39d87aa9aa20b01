//! TUI tests: `update` with keys and events, the screens as snapshots (`snapshots/`),
//! the operator's views, the TUI on serial and ScienceMode emulators in real time, and
//! the real binary in tmux.
//!
//! One test binary: `cargo test --release --test tui`.

#[path = "../common/mod.rs"]
mod common;

mod tui_app;
mod tui_e2e;
mod tui_history;
mod tui_operator;
mod tui_sciencemode;
mod tui_serial;
mod tui_snapshots;
mod tui_ux;
