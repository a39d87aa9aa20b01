//! Calibration to the person, the first part of the session step for every front end
//! (`run`, `run --device serial:…`, `script`, the TUI): when the model was not fitted to
//! this person yet, one guarded calibration trial ([`crate::session::calibration`]) runs
//! on the session's engine and record (`calibration.csv`) before the first ILC trial,
//! and the session starts from the calibrated model with a first trial from below. The
//! calibrated model is what the session keeps (record, profile), so the next session of
//! the same person starts from it and skips the calibration.

use crate::model::HammersteinModel;

/// When the session step calibrates: `auto`, `always` or `never` (`run --calibrate`,
/// a script's `calibrate`), parsed once where it is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum CalibratePolicy {
    /// Unless the model is already calibrated, or it was pretrained on exactly the
    /// simulated built-in subject the session runs on.
    #[default]
    Auto,
    Always,
    Never,
}

impl std::str::FromStr for CalibratePolicy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        use clap::ValueEnum;
        <Self as ValueEnum>::from_str(s, false)
            .map_err(|_| format!("'{s}' is not auto, always or never"))
    }
}

/// Who is behind the session's device, as far as calibration is concerned.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Person {
    /// A person on real hardware, a subject file, or `--new-subject`: new to any
    /// pretrained model.
    #[default]
    New,
    /// The simulated built-in subject of this name.
    Builtin(String),
    /// A simulated built-in subject the profile does not name (bare `sim`; the front
    /// end picked it and pretrained its model on it).
    SomeBuiltin,
}

impl Person {
    /// The person behind a profile's stimulator (`sim:NAME`, `sim`, anything else).
    pub fn of_stimulator(stimulator: &crate::device::DeviceSpec) -> Self {
        match stimulator {
            crate::device::DeviceSpec::Sim(Some(name))
                if crate::plant::SubjectParams::builtin(name).is_some() =>
            {
                Person::Builtin(name.clone())
            }
            crate::device::DeviceSpec::Sim(None) => Person::SomeBuiltin,
            _ => Person::New,
        }
    }
}

/// The one "new person" rule of every front end (the TUI, `run`, `script`): the person
/// behind `stimulator` is known to a pretrained model only when it is a simulated
/// built-in subject (`sim:NAME`; a bare `sim` is `fallback_subject`). A subject file, a
/// person on hardware, or anyone the front end was told is new is [`Person::New`]: the
/// model is the population prior, calibrated in the session
/// ([`crate::workflow::model::profile_pretrain_config`], [`calibrates`]).
pub fn person_of(stimulator: &crate::device::DeviceSpec, fallback_subject: &str) -> Person {
    match Person::of_stimulator(stimulator) {
        Person::SomeBuiltin if crate::plant::SubjectParams::builtin(fallback_subject).is_some() => {
            Person::Builtin(fallback_subject.to_string())
        }
        Person::SomeBuiltin => Person::New,
        p => p,
    }
}

/// The test error (rad²) above which a model is flagged to the operator: ten times
/// the 1e-3 rad² a good identification reaches (docs/METHOD.md).
pub const POOR_MODEL_E_MSE_RAD2: f64 = 1e-2;

/// What to tell the operator about a model whose test error is far above what a good
/// identification reaches (`None`: nothing to say). A session that calibrates first
/// fits the model to the arm before the first trial (a population prior always fits a
/// new arm poorly until then), so only a model used as it is gets the warning.
pub fn poor_model_warning(e_mse_rad2: Option<f64>, calibrates: bool) -> Option<String> {
    let e = e_mse_rad2.filter(|e| e.is_finite())?;
    (e > POOR_MODEL_E_MSE_RAD2 && !calibrates).then(|| {
        format!(
            "the model's test e_MSE {e:.2e} rad² is far above 1e-3 rad² and the session uses it without calibrating: it fits this arm poorly; calibrate (--calibrate always), pretrain with more signals or check the subject"
        )
    })
}

/// Whether a session on `model` for `person` calibrates first. `Auto` leaves a model
/// alone that is already calibrated or was pretrained on exactly this simulated
/// built-in subject (the paper's per-subject simulation).
pub fn calibrates(policy: CalibratePolicy, model: &HammersteinModel, person: &Person) -> bool {
    let subjects = &model.provenance.subjects;
    let own_model = match person {
        Person::New => false,
        Person::Builtin(name) => subjects.len() == 1 && &subjects[0] == name,
        Person::SomeBuiltin => {
            subjects.len() == 1 && crate::plant::SubjectParams::builtin(&subjects[0]).is_some()
        }
    };
    match policy {
        CalibratePolicy::Always => true,
        CalibratePolicy::Never => false,
        CalibratePolicy::Auto => model.calibration.is_none() && !own_model,
    }
}

#[cfg(test)]
mod new_person_tests {
    use super::*;
    use crate::model::pretrain::PretrainConfig;
    use crate::profile::{ArmSide, Profile};
    use crate::workflow::model::profile_pretrain_config;

    #[test]
    fn only_a_builtin_subject_is_known_everyone_else_gets_the_population_prior() {
        let base = PretrainConfig {
            signals: 100,
            subjects: vec!["unimpaired-1".into()],
            ..PretrainConfig::default()
        };
        for (device, known) in [
            ("sim:stroke-1", Some("stroke-1")),
            ("sim", Some("unimpaired-1")),
            ("sim:assets/subjects/moderate-stroke.toml", None),
            ("serial:/dev/ttyUSB0", None),
            ("rehastim2:/dev/ttyUSB0", None),
        ] {
            let mut p = Profile::new_sim("S-1", "stroke-1", ArmSide::Left).unwrap();
            p.device.stimulator = device.parse().unwrap();
            let pc = profile_pretrain_config(&p, &base);
            match known {
                Some(name) => {
                    assert_eq!(
                        person_of(&p.device.stimulator, "unimpaired-1"),
                        Person::Builtin(name.into())
                    );
                    assert_eq!(pc.subjects, vec![name.to_string()], "{device}");
                    assert!(pc.population.is_none(), "{device}");
                }
                None => {
                    assert_eq!(
                        person_of(&p.device.stimulator, "unimpaired-1"),
                        Person::New,
                        "{device}"
                    );
                    // Never pretrained on the very arm it is then used on.
                    assert!(pc.subjects.is_empty(), "{device}: {:?}", pc.subjects);
                    assert!(pc.population.is_some(), "{device}");
                }
            }
        }
        assert!(poor_model_warning(Some(1.48e-1), false).is_some());
        assert!(poor_model_warning(Some(1.2e-3), false).is_none());
        assert!(poor_model_warning(None, false).is_none());
        // A prior the session calibrates first is expected to fit a new arm poorly.
        assert!(poor_model_warning(Some(1.48e-1), true).is_none());
    }
}
