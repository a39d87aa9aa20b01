//! What the workflow engine reports while it runs a step. Every front end sees the same
//! events: the TUI draws them, `run` and `script` print them or write JSON lines.

use crate::profile::{Profile, Verdict};
use crate::session::{SessionEvent, StopCause};
use std::path::PathBuf;

/// The steps of the workflow, in the order a session needs them (docs/DESIGN.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorkflowStep {
    Zeroing,
    Electrodes,
    Model,
    Session,
}

impl WorkflowStep {
    pub const ORDER: [WorkflowStep; 4] = [
        WorkflowStep::Zeroing,
        WorkflowStep::Electrodes,
        WorkflowStep::Model,
        WorkflowStep::Session,
    ];
}

#[derive(Debug, Clone, PartialEq)]
pub enum ZeroingEvent {
    /// During the capture.
    Progress {
        /// Angle with the offset in force before this capture removed.
        live_angle_deg: f64,
        /// That offset (°; 0 without one): the raw reading is `live + offset`.
        offset_in_force_deg: f64,
        spread_deg: f64,
        rate_hz: f64,
        fraction: f64,
    },
    Accepted {
        offset_deg: f64,
        spread_deg: f64,
        rate_hz: f64,
        timestamp: String,
    },
    Rejected {
        reason: String,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub enum ElectrodeEvent {
    Started {
        ramp_us_per_s: f64,
        cap_us: f64,
        /// What the device cannot report at this profile's settings (shown with the
        /// check; e.g. a RehaMove3 below 15 mA detects no electrode error).
        warning: Option<String>,
    },
    /// Before the ramp: the arm is not at rest near its zero yet (zeroed angle), about
    /// once a second; nothing is stimulated meanwhile.
    WaitingForRelax { angle_deg: f64 },
    /// One sample of the ramp (zeroed angle), every 50 ms.
    Sample {
        t_s: f64,
        angle_deg: f64,
        pw_us: f64,
        ramping_up: bool,
    },
    Done {
        threshold_us: Option<f64>,
        gain_deg_per_100us: Option<f64>,
        verdict: Verdict,
        advice: String,
        /// Comparison with the profile's previous check, if there was one.
        history: Option<String>,
    },
    /// The check was cut short (emergency stop, sensor silence, device fault).
    Stopped { cause: StopCause },
}

#[derive(Debug, Clone, PartialEq)]
pub enum ModelEvent {
    Started {
        source: String,
    },
    Progress {
        stage: String,
        fraction: Option<f64>,
        /// e_MSE of a finished NN identification recursion (rad²).
        e_mse_rad2: Option<f64>,
    },
    /// The profile's model could not be used (file missing, unreadable, or its content
    /// hash differs from the profile's): the workflow pretrains again.
    Warning {
        message: String,
    },
    /// A structured pretraining stage (what `--json` front ends stream).
    Pretrain(crate::model::pretrain::PretrainEvent),
    Ready {
        source: String,
        /// Test e_MSE (rad²) of the NN and polynomial IRC: from this pretraining, or
        /// from a loaded model's provenance.
        nn_e_mse_rad2: Option<f64>,
        poly_e_mse_rad2: Option<f64>,
        /// Where the model came from: subjects, signals, seed, version, online updates.
        provenance: String,
        /// The model's fit to this person, if a calibration trial fitted it.
        calibration: Option<crate::model::calibrate::CalibrationFit>,
        /// Whether a session of this profile on it starts with a calibration trial.
        calibrates: bool,
    },
}

/// One file of the profiles directory.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileEntry {
    pub id: String,
    pub path: Option<PathBuf>,
    /// The profile, or why the file is not valid.
    pub profile: Result<Profile, String>,
}

/// What the control thread reports.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkflowEvent {
    StepStarted(WorkflowStep),
    Zeroing(ZeroingEvent),
    Electrodes(ElectrodeEvent),
    Model(ModelEvent),
    /// A session begins: what runs and where its record goes.
    SessionStarted {
        controller: String,
        trajectory: String,
        record_dir: Option<PathBuf>,
    },
    Session(SessionEvent),
    /// The session's record is closed (after `Session(Finished)`).
    RecordSaved(PathBuf),
    /// The session's `report.svg` is written (after `RecordSaved`).
    ReportSaved(PathBuf),
    StepFinished {
        step: WorkflowStep,
        ok: bool,
    },
    /// The profiles directory (with a store), sorted by id.
    Profiles {
        dir: Option<PathBuf>,
        profiles: Vec<ProfileEntry>,
    },
    /// The profile in use: after selection and after every change (`saved`: the file
    /// written, `None` when it lives in memory only).
    Profile {
        profile: Box<Profile>,
        saved: Option<PathBuf>,
    },
    /// The device of the profile in use: its name and whether it is connected.
    Device {
        name: String,
        connected: Result<String, String>,
    },
    /// The device of the profile in use cannot be opened until the profile says more
    /// (e.g. a current-set stimulator without `stimulation.current_ma`): a setting to
    /// make, not a lost link.
    DeviceNotReady {
        name: String,
        reason: String,
    },
    /// Auto mode ran every step (or was taken over).
    AutoFinished,
    Error(String),
}
