//! Signals: desired trajectories (docs/METHOD.md), basis signals for pretraining (docs/METHOD.md)
//! and tracking metrics (docs/METHOD.md).

pub mod basis;
pub mod metrics;
pub mod trajectory;

pub use metrics::{IterationMetrics, SessionSummary};
pub use trajectory::{Trajectory, TrajectoryError};

/// Sample period of the whole system: 10 ms (100 Hz).
pub const TS_S: f64 = 0.01;
/// Default trial length: 24 s = 2400 samples. Nothing may assume this value.
pub const DEFAULT_TRIAL_SAMPLES: usize = 2400;
/// The same in seconds; also the default length of a pretraining / identification
/// signal, so the model is fitted on inputs as long and as slow as a session's.
pub const DEFAULT_TRIAL_SECONDS: f64 = DEFAULT_TRIAL_SAMPLES as f64 * TS_S;
