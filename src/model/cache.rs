//! Where `run`, `compare`, scripts and the TUI get their pretrained model: a file named
//! on the command line, or a cache keyed by the pretraining configuration, filled by
//! pretraining on first use, so pretraining is never repeated needlessly
//! (docs/FORMATS.md, "Models").

use super::ModelError;
use super::hammerstein::HammersteinModel;
use super::pretrain::{PretrainConfig, PretrainEvent, pretrain};
use std::path::{Path, PathBuf};

/// Environment variable naming the model folder (`--models DIR` wins over it).
pub const MODELS_ENV: &str = "FES_ILC_MODELS";

/// Model folder without `--models DIR` (which `main` puts over it,
/// [`crate::workflow::Folders`]): `$FES_ILC_MODELS`, else the user's data directory.
pub fn cache_dir() -> PathBuf {
    if let Some(d) = std::env::var_os(MODELS_ENV).filter(|v| !v.is_empty()) {
        return PathBuf::from(d);
    }
    dirs::data_dir()
        .unwrap_or_else(std::env::temp_dir)
        .join("fes-ilc")
        .join("models")
}

/// The cached model file for a pretraining configuration. The name carries a digest
/// of the whole configuration and of the data-set generator's version, so a change to
/// either (signal length, identification settings, basis signals) never reuses a model
/// trained on other data.
pub fn cache_path(cfg: &PretrainConfig) -> PathBuf {
    cache_path_in(&cache_dir(), cfg)
}

/// [`cache_path`] in another directory.
pub fn cache_path_in(dir: &Path, cfg: &PretrainConfig) -> PathBuf {
    use sha2::{Digest, Sha256};
    let cfg_json = serde_json::to_vec(cfg).unwrap_or_default();
    let mut h = Sha256::new();
    h.update(super::pretrain::DATASET_VERSION.to_le_bytes());
    h.update(&cfg_json);
    let digest: String = h.finalize()[..6]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let key = format!(
        "pretrained-v{}-s{}-n{}-{}-{digest}.json",
        super::hammerstein::MODEL_FORMAT_VERSION,
        cfg.seed,
        cfg.signals,
        subjects_file_label(cfg)
    );
    dir.join(key)
}

/// The subjects part of a cache file name, always one flat file-name-safe component: a
/// built-in subject by its name, a subject file by its stem and a digest of its
/// canonical path and content (a path such as `../../a/b/arm.toml` never becomes folders
/// under the models directory nor leaves it, and an edited file is a new model).
fn subjects_file_label(cfg: &PretrainConfig) -> String {
    use sha2::{Digest, Sha256};
    if cfg.population.is_some() {
        return cfg.subjects_label();
    }
    let safe = |s: &str| -> String {
        s.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '_'
                }
            })
            .take(40)
            .collect()
    };
    let label = cfg
        .subjects
        .iter()
        .map(|name| {
            if crate::plant::SubjectParams::builtin(name).is_some() {
                return safe(name);
            }
            let path = Path::new(name);
            let canonical = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
            let mut h = Sha256::new();
            h.update(canonical.to_string_lossy().as_bytes());
            h.update([0u8]);
            h.update(std::fs::read(path).unwrap_or_default());
            let d: String = h.finalize()[..4]
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect();
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_default();
            format!("{}-{d}", safe(&stem))
        })
        .collect::<Vec<_>>()
        .join("+");
    if label.len() <= 120 {
        return label;
    }
    // Many subjects: their count and a digest of the labels keep the name short.
    let d: String = Sha256::digest(label.as_bytes())[..6]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    format!("{}subjects-{d}", cfg.subjects.len())
}

/// Load `explicit`, or the cached model for `cfg`, pretraining (and caching) if absent.
/// `progress` receives human-readable lines while pretraining.
pub fn obtain(
    explicit: Option<&Path>,
    cfg: &PretrainConfig,
    progress: &mut dyn FnMut(String),
) -> Result<HammersteinModel, ModelError> {
    obtain_with_events(explicit, cfg, progress, &mut |_| {})
}

/// [`obtain`], also handing every [`PretrainEvent`] to `events` (the TUI's Model screen
/// shows the stage and e_MSE per recursion from them).
pub fn obtain_with_events(
    explicit: Option<&Path>,
    cfg: &PretrainConfig,
    progress: &mut dyn FnMut(String),
    events: &mut dyn FnMut(&PretrainEvent),
) -> Result<HammersteinModel, ModelError> {
    obtain_in(&cache_dir(), explicit, cfg, progress, events)
}

/// [`obtain_with_events`] with the cache in `dir`.
pub fn obtain_in(
    dir: &Path,
    explicit: Option<&Path>,
    cfg: &PretrainConfig,
    progress: &mut dyn FnMut(String),
    events: &mut dyn FnMut(&PretrainEvent),
) -> Result<HammersteinModel, ModelError> {
    if let Some(p) = explicit {
        return HammersteinModel::load(p);
    }
    let path = cache_path_in(dir, cfg);
    if path.exists() {
        match HammersteinModel::load(&path) {
            Ok(m) => return Ok(m),
            Err(e) => progress(format!("cached model unusable ({e}); pretraining again")),
        }
    }
    pretrain_into(&path, cfg, progress, events)
}

/// Pretrain for `cfg` whatever is at `path` and save the model there (atomically).
pub fn pretrain_into(
    path: &Path,
    cfg: &PretrainConfig,
    progress: &mut dyn FnMut(String),
    events: &mut dyn FnMut(&PretrainEvent),
) -> Result<HammersteinModel, ModelError> {
    pretrain_into_tracked(path, cfg, progress, events, None)
}

/// [`pretrain_into`], with `PretrainEvent::Progress` through `report` as the work moves
/// ([`super::pretrain::pretrain_tracked`]).
pub fn pretrain_into_tracked(
    path: &Path,
    cfg: &PretrainConfig,
    progress: &mut dyn FnMut(String),
    events: &mut dyn FnMut(&PretrainEvent),
    report: Option<&(dyn Fn(PretrainEvent) + Sync)>,
) -> Result<HammersteinModel, ModelError> {
    progress(format!(
        "pretraining the model ({} signals, {}), once; cached at {}",
        cfg.signals,
        cfg.subjects_label(),
        path.display()
    ));
    let mut on_event = |e: PretrainEvent| {
        events(&e);
        if let PretrainEvent::Recursion(r) = &e {
            progress(format!(
                "  {:?} recursion {}: e_MSE {:.2e} rad²",
                r.irc, r.recursion, r.e_mse_rad2
            ));
        }
    };
    let out = match report {
        Some(r) => super::pretrain::pretrain_tracked(cfg, &mut on_event, r)?,
        None => pretrain(cfg, &mut on_event)?,
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    // Models are fitted to people's arms: a private folder, like records.
    crate::files::ensure_private_dir(dir).map_err(|e| ModelError::File {
        path: dir.display().to_string(),
        msg: format!("creating the folder: {e}"),
    })?;
    out.model.save(path)?;
    Ok(out.model)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cache_names_are_flat_and_follow_the_subject_file() {
        let tmp = tempfile::tempdir().unwrap();
        let models = tmp.path().join("models");
        let nested = tmp.path().join("a/b");
        std::fs::create_dir_all(&nested).unwrap();
        let file = nested.join("arm.toml");
        std::fs::write(&file, "# one arm\n").unwrap();
        // A relative path that climbs out of any models folder.
        let climbing = format!("{}/../b/arm.toml", nested.display());
        let cfg = |subject: &str| PretrainConfig {
            subjects: vec![subject.to_string(), "stroke-1".into()],
            ..PretrainConfig::default()
        };
        let p = cache_path_in(&models, &cfg(&climbing));
        assert_eq!(p.parent(), Some(models.as_path()), "{}", p.display());
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        assert!(!name.contains('/') && !name.contains(".."), "{name}");
        assert!(
            name.contains("-arm-") && name.contains("+stroke-1-"),
            "{name}"
        );
        // The same file by another path is the same model; edited, another one.
        let direct = cache_path_in(&models, &cfg(&file.display().to_string()));
        let label = |p: &Path| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .split('+')
                .next()
                .unwrap()
                .to_string()
        };
        assert_eq!(label(&direct), label(&p));
        std::fs::write(&file, "# the arm, edited\n").unwrap();
        assert_ne!(label(&cache_path_in(&models, &cfg(&climbing))), label(&p));
    }
}
