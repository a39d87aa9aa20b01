//! Research tools the product does not use: references and generated data for the
//! studies in `examples/`, the identification benchmarks and the tests that judge the
//! method against a known truth (docs/METHOD.md). Nothing in a session, the TUI or the
//! headless commands depends on this module.

pub mod oracle;
pub mod prior_check;
pub mod synthetic;
