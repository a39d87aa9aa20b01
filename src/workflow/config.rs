//! What the command-driven workflow is started with: the simulated subject, the
//! session's defaults, the model, records and profiles directories.

use crate::control::factory;
use crate::model::pretrain::PretrainConfig;
use crate::plant::SubjectParams;
use crate::profile::{Profile, ProfileStore};
use crate::signal::Trajectory;
use std::path::PathBuf;

/// What the workflow runs on.
#[derive(Debug, Clone)]
pub struct WorkflowConfig {
    /// The simulated subject behind `sim` devices (and of the default profile).
    pub subject: SubjectParams,
    pub controller: crate::control::ControllerKind,
    pub trajectory: Trajectory,
    pub iterations: usize,
    pub trial_s: f64,
    pub rest_s: f64,
    pub seed: u64,
    /// x times real time for simulated devices; `None` = as fast as possible.
    pub speed: Option<f64>,
    pub pretrain: PretrainConfig,
    /// An explicit model file instead of the profile's model or the cache.
    pub model_path: Option<PathBuf>,
    /// Model cache directory; `None`: [`cache::cache_dir`].
    pub models_dir: Option<PathBuf>,
    /// Root of the session records; `None` writes none.
    pub records: Option<PathBuf>,
    pub max_pw_us: Option<f64>,
    /// Profiles directory: list/create/edit/select, results written back. `None`: the
    /// default profile in memory only.
    pub profiles: Option<ProfileStore>,
    /// Run every step by itself (demo).
    pub auto: bool,
}

impl WorkflowConfig {
    pub fn new(subject: SubjectParams) -> Self {
        Self {
            subject,
            controller: factory::DEFAULT_CONTROLLER,
            trajectory: Trajectory::default(),
            iterations: 10,
            trial_s: 24.0,
            rest_s: 15.0,
            seed: 1,
            speed: Some(1.0),
            pretrain: PretrainConfig::default(),
            model_path: None,
            models_dir: None,
            records: None,
            max_pw_us: None,
            profiles: None,
            auto: false,
        }
    }

    pub fn max_pw_us(&self) -> f64 {
        self.max_pw_us
            .unwrap_or_else(|| crate::limits::default_max_pw_us(self.subject.u_sat_us))
            .clamp(0.0, crate::limits::hard_max_pw_us())
    }

    /// The in-memory profile of the simulated subject, with this configuration's
    /// controller, trajectory, session lengths and limits (id = subject name).
    pub fn default_profile(&self) -> Profile {
        let id: String = self
            .subject
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '_'
                }
            })
            .take(64)
            .collect();
        let id = if crate::profile::check_id(&id).is_ok() {
            id
        } else {
            "SIM".to_string()
        };
        // `sim`: the configured subject (which may come from a subject file).
        let mut p = Profile::in_memory_sim(&id, &self.subject, self.max_pw_us());
        p.controller.name = self.controller;
        p.session.trajectory = self.trajectory.to_string();
        p.session.iterations = self.iterations;
        p.session.trial_s = self.trial_s;
        p.session.rest_s = self.rest_s;
        p
    }
}

/// Default folder of session records: `$FES_ILC_RECORDS`, else the user's data
/// directory (`…/fes-ilc/records`, as `fes-ilc run` and `fes-ilc records`).
pub fn default_records_dir() -> PathBuf {
    crate::session::record::records_dir(None)
        .unwrap_or_else(|_| std::env::temp_dir().join("fes-ilc").join("records"))
}
