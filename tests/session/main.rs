//! Session tests on the simulated subject: what a session does and records through
//! `run`, `script` and the workflow engine — zeroing, the electrode check, the new-day
//! check, fatigue, rest adaptation, probes and the daily limit, new subjects, seeds.
//!
//! One test binary: `cargo test --release --test session`.

#[path = "../common/mod.rs"]
mod common;

mod control_reproducible;
mod day_check;
mod front_ends_agree;
mod new_subjects;
mod probes_and_daily_limit;
mod rest_adaptation;
mod session_fatigue;
mod zeroing_sim;
