//! What the command-driven workflow is started with: the simulated subject, the
//! session's defaults, the model, records and profiles directories.

use crate::control::factory;
use crate::model::pretrain::PretrainConfig;
use crate::plant::SubjectParams;
use crate::profile::{Profile, ProfileStore};
use crate::signal::Trajectory;
use std::path::{Path, PathBuf};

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
    /// The longest rest of the default profile; `None`: 3 × `rest_s`.
    pub max_rest_s: Option<f64>,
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
            max_rest_s: None,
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
        p.session.max_rest_s = self.max_rest_s;
        p
    }
}

/// The session options of `fes-ilc run`, the app (`fes-ilc`) and `fes-ilc demo`,
/// declared once: the simulated subject, the controller, the session's shape, the seed
/// and the model. [`SessionArgs::check`] refuses a bad value in the same words in every
/// front end; [`SessionArgs::apply_to`] writes them into the profile a session's plan
/// is built from ([`crate::workflow::session::SessionPlan::from_profile`]).
#[derive(Debug, Clone, clap::Args)]
pub struct SessionArgs {
    /// Simulated subject: a built-in name (unimpaired-1, unimpaired-2, stroke-1, stroke-2)
    /// or a subject TOML file.
    #[arg(long, default_value = crate::plant::DEFAULT_SUBJECT)]
    pub subject: String,
    /// Controller (npoilc: the paper's NPOILC, robustified; noilc: norm-optimal ILC); a
    /// saved profile in the app keeps its own.
    #[arg(long, value_enum, default_value_t = factory::DEFAULT_CONTROLLER)]
    pub controller: crate::control::ControllerKind,
    /// Desired trajectory: bell[:A_DEG[:C_S[:SIGMA_S]]], sine[:A_DEG],
    /// plateau[:A_DEG[:RISE_S[:HOLD_S]]], two-peaks[:A_DEG], csv:PATH.
    #[arg(long, default_value = "bell:50")]
    pub trajectory: Trajectory,
    /// Iterations (trials) of the session, 1–100.
    #[arg(long, default_value_t = 10)]
    pub iterations: usize,
    /// Trial length (s).
    #[arg(long, default_value_t = 24.0)]
    pub trial_s: f64,
    /// Rest between trials (s).
    #[arg(long, default_value_t = 15.0)]
    pub rest_s: f64,
    /// Longest rest (s) the session may lengthen its rests to when the pulse width nears
    /// its maximum (docs/METHOD.md, "Rest adaptation"). Default: 3 × --rest-s; equal to
    /// --rest-s keeps every rest fixed.
    #[arg(long)]
    pub max_rest_s: Option<f64>,
    /// Seed of the simulated subject (noise) — the session is reproducible from it.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Pretrained model file (default: the cached model, pretrained on first use).
    #[arg(long)]
    pub model: Option<PathBuf>,
}

impl SessionArgs {
    /// Every check of these options, each message naming its flag: the subject, a
    /// readable trajectory and the session bounds of [`crate::limits`].
    pub fn check(&self) -> anyhow::Result<SubjectParams> {
        let params = SubjectParams::resolve(&self.subject)?;
        self.trajectory
            .check_readable()
            .map_err(|e| anyhow::anyhow!("--trajectory {}: {e}", self.trajectory))?;
        self.check_numbers()?;
        Ok(params)
    }

    /// The session bounds (iterations, trial and rest lengths) alone.
    pub fn check_numbers(&self) -> anyhow::Result<()> {
        use crate::limits::{check_iterations, check_max_rest_s, check_rest_s, check_trial_s};
        fn flag(f: &'static str) -> impl Fn(String) -> anyhow::Error {
            move |m| anyhow::anyhow!("--{f} {m}")
        }
        check_iterations(self.iterations).map_err(flag("iterations"))?;
        check_trial_s(self.trial_s).map_err(flag("trial-s"))?;
        check_rest_s(self.rest_s).map_err(flag("rest-s"))?;
        if let Some(m) = self.max_rest_s {
            check_max_rest_s(m, self.rest_s, "--rest-s").map_err(flag("max-rest-s"))?;
        }
        Ok(())
    }

    /// Take `--protocol`'s session shape in place of the flags'.
    pub fn follow(&mut self, p: &crate::profile::protocol::Protocol) -> anyhow::Result<()> {
        self.trajectory = p.trajectory.parse()?;
        self.iterations = p.repetitions;
        self.trial_s = p.trial_s;
        self.rest_s = p.rest_s;
        self.max_rest_s = Some(p.longest_rest_s());
        Ok(())
    }

    /// Write the controller and the session's shape into `p` (its plan then follows).
    pub fn apply_to(&self, p: &mut Profile) {
        p.controller.name = self.controller;
        p.session.trajectory = self.trajectory.to_string();
        p.session.iterations = self.iterations;
        p.session.trial_s = self.trial_s;
        p.session.rest_s = self.rest_s;
        p.session.max_rest_s = self.max_rest_s;
    }

    /// The app's and the demo's workflow on these options (checked first); the
    /// pretraining's one subject is `--subject`.
    pub fn workflow_config(&self, pretrain_signals: usize) -> anyhow::Result<WorkflowConfig> {
        let mut cfg = WorkflowConfig::new(self.check()?);
        cfg.controller = self.controller;
        cfg.trajectory = self.trajectory.clone();
        cfg.iterations = self.iterations;
        cfg.trial_s = self.trial_s;
        cfg.rest_s = self.rest_s;
        cfg.max_rest_s = self.max_rest_s;
        cfg.seed = self.seed;
        cfg.model_path = self.model.clone();
        cfg.pretrain.signals = pretrain_signals;
        cfg.pretrain.subjects = vec![self.subject.clone()];
        Ok(cfg)
    }
}

/// Default folder of session records: `$FES_ILC_RECORDS`, else the user's data
/// directory (`…/fes-ilc/records`, as `fes-ilc run` and `fes-ilc records`).
pub fn default_records_dir() -> PathBuf {
    Folders::resolve(None, None, None).records_or_temp()
}

/// The folders one run of `fes-ilc` works in, resolved once (in `main`) and handed to
/// the front end: the global `--profiles`, `--records` and `--models` flags, else
/// `$FES_ILC_PROFILES`, `$FES_ILC_RECORDS` and `$FES_ILC_MODELS`, else the user's data
/// directory (`…/fes-ilc/profiles`, `records`, `models`).
#[derive(Debug, Clone)]
pub struct Folders {
    pub profiles: Folder,
    pub records: Folder,
    /// The model cache and the home of adapted per-profile models.
    pub models: PathBuf,
}

/// A folder of [`Folders`]: where it is, and whether the command line named it.
#[derive(Debug, Clone)]
pub struct Folder {
    /// The flag as typed (`profile list` says when a named folder is missing; `run`
    /// writes a record only when asked for one).
    pub flag: Option<PathBuf>,
    /// `Err`: no flag, no environment variable and no user data directory (the message
    /// says what to pass).
    dir: Result<PathBuf, String>,
}

impl Folder {
    fn resolve(flag: Option<&Path>, env_var: &str, leaf: &str) -> Self {
        Self {
            flag: flag.map(Path::to_path_buf),
            dir: crate::profile::store::resolve_dir(flag, env_var, leaf).map_err(|e| e.to_string()),
        }
    }

    /// The folder, or why there is none.
    pub fn dir(&self) -> Result<&Path, crate::profile::ProfileError> {
        self.dir
            .as_deref()
            .map_err(|m| crate::profile::ProfileError::Other(m.clone()))
    }
}

impl Folders {
    /// The global flags over the environment over the user's data directory.
    pub fn resolve(profiles: Option<&Path>, records: Option<&Path>, models: Option<&Path>) -> Self {
        Self {
            profiles: Folder::resolve(profiles, crate::profile::store::PROFILES_ENV, "profiles"),
            records: Folder::resolve(records, crate::session::record::RECORDS_ENV, "records"),
            models: models.map_or_else(crate::model::cache::cache_dir, Path::to_path_buf),
        }
    }

    /// The profiles folder's store.
    pub fn profile_store(&self) -> Result<ProfileStore, crate::profile::ProfileError> {
        Ok(ProfileStore::new(self.profiles.dir()?))
    }

    /// The records folder; without a user data directory a folder under the system's
    /// temporary directory (the app and the demo always keep their records).
    pub fn records_or_temp(&self) -> PathBuf {
        self.records.dir().map_or_else(
            |_| std::env::temp_dir().join("fes-ilc").join("records"),
            Path::to_path_buf,
        )
    }
}
