//! Device tests: the FSP/1, ScienceMode 2 and ScienceMode 4 drivers and emulators over
//! real pseudo-terminals, the clean-room devices, the firmware in simavr, faults on the
//! wire, and `run`/`script` sessions on those devices in real time.
//!
//! One test binary: `cargo test --release --test device` (one file: add its name as a
//! filter, e.g. `-- safety_wire::`). The real-time rigs take `common::serial_lock()`.

#[path = "../common/mod.rs"]
mod common;

mod device_cleanroom;
mod firmware_session;
mod firmware_sim;
mod frozen_sensor_wire;
mod fsp_golden;
mod fsp_link;
mod fsp_process;
mod fsp_session;
mod record_kill_mid_trial;
mod run_serial_session;
mod safety_wire;
mod sciencemode_clients;
mod sciencemode_codecs;
mod sciencemode_script;
mod sciencemode_session;
mod script_serial;
