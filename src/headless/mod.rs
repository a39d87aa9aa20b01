//! Headless front ends: scripted runs and the file-management subcommands.

pub mod profile_cmd;
pub mod records_cmd;
