//! Lab-interchange tests: BIDS and MATLAB exports and Lab Streaming Layer streams,
//! against the reference tools (the Python scripts beside this file).
//!
//! One test binary: `cargo test --release --test lab`.

#[path = "../common/mod.rs"]
mod common;

mod lab_exports;
mod lab_streams;
