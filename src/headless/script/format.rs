//! The checked form of a workflow script: its steps, each with the line it came from.

use crate::model::pretrain::PretrainConfig;
use crate::profile::{ArmSide, ProfileError};
use crate::workflow::calibrate::CalibratePolicy;
use std::path::PathBuf;

/// A checked step.
#[derive(Debug, Clone, PartialEq)]
pub enum ScriptStep {
    Zero {
        duration_s: f64,
    },
    ElectrodeCheck {
        ramp_us_per_s: f64,
        cap_us: Option<u16>,
        allow_no_response: bool,
    },
    ModelFile {
        path: PathBuf,
    },
    ModelPretrain {
        config: PretrainConfig,
    },
    Session(SessionStep),
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct SessionStep {
    pub controller: Option<crate::control::ControllerKind>,
    pub trajectory: Option<String>,
    pub iterations: Option<usize>,
    pub trial_s: Option<f64>,
    pub rest_s: Option<f64>,
    /// Longest rest the session may lengthen to (docs/METHOD.md, "Rest adaptation").
    pub max_rest_s: Option<f64>,
    pub seed: Option<u64>,
    pub online_update: bool,
    pub report: bool,
    /// Calibration to the person first (`auto` unless the script says `always`/`never`).
    pub calibrate: CalibratePolicy,
    /// Line of `trajectory` in the script, for errors found against the profile.
    pub trajectory_line: Option<usize>,
    /// Line of `max_rest_s`, likewise.
    pub max_rest_line: Option<usize>,
    /// A protocol (name or file) whose shape replaces the profile's session defaults.
    pub protocol: Option<String>,
    /// Unassisted probe trials before / after the trials.
    pub probes: Option<crate::session::probe::ProbePolicy>,
    /// A `probe` step: one unassisted probe on its own (`probe.csv`), no trials.
    pub probe_only: bool,
    /// When the new-day check runs (`new_day` unless the script says `always`/`never`).
    pub day_check: crate::session::day_check::DayCheckWhen,
}

impl ScriptStep {
    pub fn kind(&self) -> &'static str {
        match self {
            ScriptStep::Zero { .. } => "zero",
            ScriptStep::ElectrodeCheck { .. } => "electrode_check",
            ScriptStep::ModelFile { .. } | ScriptStep::ModelPretrain { .. } => "model",
            ScriptStep::Session(s) if s.probe_only => "probe",
            ScriptStep::Session(_) => "session",
        }
    }
}

/// A checked script.
#[derive(Debug, Clone, PartialEq)]
pub struct Script {
    pub origin: String,
    pub profile: String,
    /// Simulated subject to create the profile from when it is missing.
    pub create_subject: Option<String>,
    pub arm: ArmSide,
    pub seed: u64,
    /// Steps with the 1-based line of their `kind`.
    pub steps: Vec<(ScriptStep, usize)>,
    /// Lines of `profile`, for errors found against the profile.
    pub(super) profile_line: usize,
}

pub(super) fn invalid(
    origin: &str,
    line: usize,
    field: Option<&str>,
    message: impl Into<String>,
) -> anyhow::Error {
    ProfileError::Invalid {
        path: origin.to_string(),
        line,
        field: field.map(str::to_string),
        message: message.into(),
    }
    .into()
}
