//! Calibration to the person, the first part of the session step for every front end
//! (`run`, `run --device serial:…`, `script`, the TUI): when the model was not fitted to
//! this person yet, one guarded calibration trial ([`crate::session::calibration`]) runs
//! on the session's engine and record (`calibration.csv`) before the first ILC trial,
//! and the session starts from the calibrated model with a first trial from below. The
//! calibrated model is what the session keeps (record, profile), so the next session of
//! the same person starts from it and skips the calibration.

use crate::model::HammersteinModel;

/// When the session step calibrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CalibratePolicy {
    /// Unless the model is already calibrated, or it was pretrained on exactly the
    /// simulated built-in subject the session runs on.
    #[default]
    Auto,
    Always,
    Never,
}

/// Whether a session on `model` calibrates first. `simulated_subject` names the
/// simulated built-in subject behind the device, if any (a person on real hardware or a
/// subject file is always new to a pretrained model).
pub fn calibrates(
    policy: CalibratePolicy,
    model: &HammersteinModel,
    simulated_subject: Option<&str>,
) -> bool {
    match policy {
        CalibratePolicy::Always => true,
        CalibratePolicy::Never => false,
        CalibratePolicy::Auto => {
            let own_model = simulated_subject.is_some_and(|s| model.provenance.subjects == [s]);
            model.calibration.is_none() && !own_model
        }
    }
}

/// The simulated built-in subject of a profile's stimulator (`sim:NAME`).
pub fn simulated_subject_of(stimulator: &str) -> Option<String> {
    match stimulator.parse() {
        Ok(crate::device::DeviceSpec::Sim(Some(name)))
            if crate::plant::SubjectParams::builtin(&name).is_some() =>
        {
            Some(name)
        }
        _ => None,
    }
}
