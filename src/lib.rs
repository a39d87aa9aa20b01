//! fes-ilc: functional electrical stimulation of the elbow flexors with a data-driven
//! Hammerstein model and parameter-optimal iterative learning control (NPOILC).
//!
//! The library is the UI-free core; the `fes-ilc` binary puts thin front ends over it
//! (the ratatui TUI in [`tui`] and the scripted/JSON front end in [`headless`]).
//!
//! Layers, bottom up:
//! * [`limits`], [`files`]  the safety constants; private, atomic health-data files
//! * [`signal`]  trajectories, basis signals, metrics (docs/METHOD.md)
//! * [`plant`]   the simulated subject (docs/SUBJECT.md)
//! * [`model`]   Hammerstein model and its identification (docs/METHOD.md)
//! * [`control`] iterative learning controllers and the safety limiter (docs/METHOD.md, docs/SAFETY.md)
//! * [`device`]  stimulator and angle-sensor traits, the sim and FSP/1 serial devices (docs/DESIGN.md)
//! * [`profile`] subject profiles on disk (docs/FORMATS.md)
//! * [`session`] measurements (zeroing, electrode check), the real-time session engine,
//!   stop paths and records (docs/DESIGN.md, docs/SAFETY.md)
//! * [`report`]  SVG session reports
//! * [`research`] studies the product does not use: the oracle recruitment map, the
//!   population-prior check, the synthetic identification set (tests, benchmarks, examples)
//! * [`lab`]     a lab's tools: the Lab Streaming Layer out, BIDS and MATLAB exports (docs/FORMATS.md)
//! * [`workflow`] the workflow engine: one implementation of each step for every front end

pub mod cli;
pub mod control;
pub mod device;
pub mod files;
pub mod headless;
pub mod lab;
pub mod limits;
pub mod model;
pub mod numfmt;
pub mod plant;
pub mod profile;
pub mod report;
pub mod research;
pub mod session;
pub mod signal;
pub mod tui;
pub mod workflow;
