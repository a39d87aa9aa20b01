//! The simulated subject (docs/SUBJECT.md): a Freeman-structure FES arm model.
//!
//! The muscle is a Hammerstein chain — [`RecruitmentCurve`] then
//! [`ActivationDynamics`] — whose torque is scaled by [`MomentScaling`] and
//! [`Fatigue`] and drives the forearm's vertical-plane mechanics ([`arm`]). The
//! [`Goniometer`] adds the offset and noise the real sensor has. Parameter values are
//! engineering estimates (docs/SUBJECT.md), not the identified values of Freeman et al. 2009.

pub mod arm;
pub mod day_change;
pub mod goniometer;
pub mod muscle;
pub mod shipped;
pub mod subject;

pub use arm::{SimConfig, SimulatedArm, TrialOutput, simulate_trial};
pub use day_change::{DayChange, DayShift};
pub use goniometer::Goniometer;
pub use muscle::{ActivationDynamics, Fatigue, MomentScaling, RecruitmentCurve};
pub use shipped::shipped_subject_files;

/// The simulated subject every command starts from when none is given (`fes-ilc`,
/// `demo`, `run`, `profile new`, `emulate`, `identify`).
pub const DEFAULT_SUBJECT: &str = "unimpaired-1";
pub use subject::{BUILTIN_SUBJECTS, SubjectError, SubjectParams};
