//! fes-ilc: functional electrical stimulation of the elbow flexors with a data-driven
//! Hammerstein model and parameter-optimal iterative learning control (NPOILC).
//!
//! The library is the UI-free core; the `fes-ilc` binary puts thin front ends over it
//! (the ratatui TUI in [`tui`] and the scripted/JSON front end in [`headless`]).
//!
//! Layers, bottom up:
//! * [`signal`]  trajectories, basis signals, metrics (SPEC §2, §4.8)
//! * [`plant`]   the simulated subject (SPEC §3, PLANT.md)
//! * [`model`]   Hammerstein model and its identification (SPEC §4.1–§4.3)
//! * [`control`] iterative learning controllers and the safety limiter (SPEC §4.4–§4.7, §5.4)
//! * [`device`]  stimulator and angle-sensor traits, the sim and FSP/1 serial devices (SPEC §6)
//! * [`session`] workflow steps and the real-time session engine (SPEC §5)
//! * [`profile`] subject profiles on disk (SPEC §7)
//! * [`report`]  SVG session reports

pub mod cli;
pub mod control;
pub mod device;
pub mod headless;
pub mod model;
pub mod plant;
pub mod profile;
pub mod report;
pub mod session;
pub mod signal;
pub mod tui;
