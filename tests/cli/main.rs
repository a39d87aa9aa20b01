//! Command-line tests: help texts, refusals, profiles, output files, records, scripts and
//! `compare`, as an operator meets them.
//!
//! One test binary: `cargo test --release --test cli`.

#[path = "../common/mod.rs"]
mod common;

mod cli_help;
mod cli_refusals;
mod compare_summary;
mod compare_text;
mod headless_ux;
mod output_files;
mod profile_cli;
mod records_history;
mod records_writer;
mod script_workflow;
