//! Headless front ends: the same session engine as the TUI, driven from the command
//! line or a script, with readable tables or JSON lines (`--json`, docs/FORMATS.md), and the
//! file-management subcommands.

pub mod compare;
pub mod emulate;
pub mod events;
pub mod identify;
pub mod output;
pub mod overwrite;
pub mod ports;
pub mod pretrain;
pub mod profile_cmd;
pub mod records_cmd;
pub mod run;
pub mod script;
