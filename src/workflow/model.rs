//! The model step: where a session's model comes from, the same for every front end.
//!
//! * [`ModelSource::File`]: a file the operator names (`--model`, a script's `path`).
//! * [`ModelSource::Profile`]: the profile's own model when its file is there and its
//!   content hash matches the profile; otherwise (missing, unreadable or changed file)
//!   a [`ModelEvent::Warning`] says why and the model is **pretrained afresh** into the
//!   cache for the profile's pretraining configuration — a changed file is never used
//!   and never silently replaced by another one. A profile without a model uses the
//!   cache (pretrained on first use).
//! * [`ModelSource::Pretrain`]: the cache for a configuration, pretrained on first use.
//!
//! The model used becomes the profile's model reference (path + sha256).

use super::{Bench, ModelEvent, Sink, WorkflowError, WorkflowEvent};
use crate::device::DeviceSpec;
use crate::model::IrcKind;
use crate::model::cache;
use crate::model::hammerstein::HammersteinModel;
use crate::model::pretrain::{PretrainConfig, PretrainEvent};
use crate::profile::{ModelRef, Profile};
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq)]
pub enum ModelSource {
    File(PathBuf),
    /// The profile's model; `fallback` is the pretraining used when it has none or it
    /// cannot be used.
    Profile {
        fallback: PretrainConfig,
    },
    Pretrain(PretrainConfig),
}

/// What the model step found.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelReady {
    pub path: PathBuf,
    pub sha256: String,
    /// Human description ("loaded …", "pretrained, cached at …").
    pub source: String,
    pub pretrained: bool,
}

/// The pretraining configuration for a profile: its simulated subject (`sim:NAME`),
/// `base`'s subjects for a bare `sim`, the population prior for real hardware (whose
/// person the model has then never seen).
pub fn profile_pretrain_config(profile: &Profile, base: &PretrainConfig) -> PretrainConfig {
    let mut pc = base.clone();
    let fallback = base.subjects.first().map_or("", String::as_str);
    let person = super::calibrate::person_of(&profile.device.stimulator, fallback);
    match (&profile.device.stimulator, person) {
        // A built-in simulated subject: its own model (the paper's per-subject case).
        (DeviceSpec::Sim(Some(_)), super::calibrate::Person::Builtin(name)) => {
            pc.subjects = vec![name]
        }
        (DeviceSpec::Sim(None), super::calibrate::Person::Builtin(_)) => {}
        // A new person (a subject file, real hardware) is new to every pretrained arm:
        // the population prior (as many signals in all as four subjects), calibrated
        // in the session.
        _ => {
            let population = PretrainConfig::population_prior(4 * base.signals);
            pc.signals = population.signals;
            pc.subjects = population.subjects;
            pc.population = population.population;
        }
    }
    pc
}

/// The profile's own model, if its file is there and its content hash matches;
/// `Err(why)` otherwise, `Ok(None)` when the profile names none.
pub fn profile_model(profile: &Profile) -> Result<Option<(HammersteinModel, PathBuf)>, String> {
    let Some(r) = &profile.model else {
        return Ok(None);
    };
    let path = PathBuf::from(&r.path);
    if !path.exists() {
        return Err(format!("the profile's model {} is missing", r.path));
    }
    let m = HammersteinModel::load(&path)
        .map_err(|e| format!("the profile's model is unreadable ({e})"))?;
    let hash = m.content_hash();
    if hash != r.sha256 {
        return Err(format!(
            "the profile's model {} has changed (sha256 {}… ≠ {}… in the profile)",
            r.path,
            &hash[..12],
            &r.sha256[..12.min(r.sha256.len())]
        ));
    }
    Ok(Some((m, path)))
}

/// Obtain the model (see the module documentation) and make it the bench's and the
/// profile's model.
pub fn obtain_model(
    bench: &mut Bench,
    source: &ModelSource,
    sink: Sink<'_>,
) -> Result<ModelReady, WorkflowError> {
    let started = |sink: &mut Sink<'_>, s: String| {
        sink(WorkflowEvent::Model(ModelEvent::Started { source: s }))
    };
    let mut sink = sink;
    let (config, afresh) = match source {
        ModelSource::File(p) => {
            started(&mut sink, format!("loading {}", p.display()));
            let m = HammersteinModel::load(p)?;
            let src = format!("loaded {}", p.display());
            return adopt(bench, m, p.clone(), src, false, None, sink);
        }
        ModelSource::Profile { fallback } => match profile_model(&bench.profile) {
            Ok(Some((m, p))) => {
                started(
                    &mut sink,
                    format!("loading the profile's model {}", p.display()),
                );
                let src = format!("profile model {} (sha256 ok)", p.display());
                return adopt(bench, m, p, src, false, None, sink);
            }
            Ok(None) => (fallback, false),
            Err(why) => {
                sink(WorkflowEvent::Model(ModelEvent::Warning {
                    message: format!("{why}: pretraining again"),
                }));
                (fallback, true)
            }
        },
        ModelSource::Pretrain(c) => (c, false),
    };
    let cache = cache::cache_path_in(&bench.settings.models_dir, config);
    if !afresh && cache.exists() {
        started(&mut sink, format!("loading {}", cache.display()));
        match HammersteinModel::load(&cache) {
            Ok(m) => {
                let src = format!("loaded {}", cache.display());
                return adopt(bench, m, cache, src, false, None, sink);
            }
            Err(e) => sink(WorkflowEvent::Model(ModelEvent::Warning {
                message: format!("cached model unusable ({e}): pretraining again"),
            })),
        }
    }
    started(
        &mut sink,
        format!(
            "pretraining {} signals on {}",
            config.signals,
            config.subjects.join(", ")
        ),
    );
    let (m, e_mse) = pretrain_with_progress(&cache, config, &mut sink)?;
    let src = format!("pretrained, cached at {}", cache.display());
    adopt(bench, m, cache, src, true, Some(e_mse), sink)
}

/// The last e_MSE (rad²) of the NN and the polynomial identification.
type EMse = (Option<f64>, Option<f64>);

/// Pretrain into `cache`, reporting each stage as [`ModelEvent::Progress`]: the
/// structured stages with a fraction, the human-readable lines without one. Returns the
/// model and the last NN / polynomial e_MSE.
fn pretrain_with_progress(
    cache: &std::path::Path,
    config: &PretrainConfig,
    sink: &mut Sink<'_>,
) -> Result<(HammersteinModel, EMse), WorkflowError> {
    let (mut nn_e, mut poly_e) = (None, None);
    let max_r = config.identify.max_recursions.max(1) as f64;
    // The callbacks report through the one sink, the progress from a reporter thread;
    // the bar only moves forward whoever reports.
    let out = std::sync::Mutex::new((&mut **sink, 0.0f64));
    let send = |ev: ModelEvent| {
        let mut s = out.lock().unwrap_or_else(|p| p.into_inner());
        let ev = match ev {
            ModelEvent::Progress {
                stage,
                fraction: Some(f),
                e_mse_rad2,
            } => {
                s.1 = s.1.max(f);
                ModelEvent::Progress {
                    stage,
                    fraction: Some(s.1),
                    e_mse_rad2,
                }
            }
            ev => ev,
        };
        (s.0)(WorkflowEvent::Model(ev));
    };
    let report = |e: PretrainEvent| {
        if let PretrainEvent::Progress { fraction, work } = &e {
            send(ModelEvent::Pretrain(e.clone()));
            send(ModelEvent::Progress {
                stage: work.clone(),
                fraction: Some(*fraction),
                e_mse_rad2: None,
            });
        }
    };
    let mut on_event = |e: &PretrainEvent| {
        send(ModelEvent::Pretrain(e.clone()));
        let (stage, fraction, e_mse) = match e {
            PretrainEvent::Simulated {
                subject, signals, ..
            } => (
                format!("simulated {signals} signals on {subject}"),
                0.1,
                None,
            ),
            PretrainEvent::Recursion(r) => {
                let (base, name) = match r.irc {
                    IrcKind::Nn => {
                        nn_e = Some(r.e_mse_rad2);
                        (0.1, "NN1")
                    }
                    IrcKind::Poly => {
                        poly_e = Some(r.e_mse_rad2);
                        (0.5, "polynomial")
                    }
                };
                (
                    format!(
                        "{name} identification, recursion {} (e_MSE {:.2e} rad²)",
                        r.recursion, r.e_mse_rad2
                    ),
                    (base + 0.4 * r.recursion as f64 / max_r).min(0.9),
                    matches!(r.irc, IrcKind::Nn).then_some(r.e_mse_rad2),
                )
            }
            PretrainEvent::Nn2 { epochs, .. } => {
                (format!("NN2 inverse trained ({epochs} epochs)"), 1.0, None)
            }
            // Sent by `report` above.
            PretrainEvent::Progress { .. } => return,
        };
        send(ModelEvent::Progress {
            stage,
            fraction: Some(fraction),
            e_mse_rad2: e_mse,
        });
    };
    let mut on_line = |line: String| {
        send(ModelEvent::Progress {
            stage: line.trim().to_string(),
            fraction: None,
            e_mse_rad2: None,
        });
    };
    let m =
        cache::pretrain_into_tracked(cache, config, &mut on_line, &mut on_event, Some(&report))?;
    Ok((m, (nn_e, poly_e)))
}

/// Make `m` the bench's model and the profile's model reference; report it ready.
fn adopt(
    bench: &mut Bench,
    m: HammersteinModel,
    path: PathBuf,
    source: String,
    pretrained: bool,
    e_mse: Option<EMse>,
    sink: Sink<'_>,
) -> Result<ModelReady, WorkflowError> {
    let path = std::fs::canonicalize(&path).unwrap_or(path);
    let r = ModelRef {
        path: path.display().to_string(),
        sha256: m.content_hash(),
    };
    if bench.profile.model.as_ref() != Some(&r) {
        bench.profile.model = Some(r.clone());
        bench.save_profile(&mut *sink)?;
    }
    // A loaded model brings its fit quality in its provenance.
    let pv = &m.provenance;
    let finite = |x: f64| x.is_finite().then_some(x);
    let (nn, poly) = e_mse.unwrap_or((finite(pv.e_mse_rad2), finite(pv.poly_e_mse_rad2)));
    let provenance = provenance_text(&m);
    let calibration = m.calibration.clone();
    let person = super::calibrate::Person::of_stimulator(&bench.profile.device.stimulator);
    let calibrates = super::calibrate::calibrates(Default::default(), &m, &person);
    // A calibrated model's fit to this person is its calibration's, not the test error
    // of the prior it came from (a population prior's is high by design).
    let fit_e = match &calibration {
        Some(c) => finite(c.e_mse_rad2),
        None => nn,
    };
    if let Some(message) = super::calibrate::poor_model_warning(fit_e, calibrates) {
        sink(WorkflowEvent::Model(ModelEvent::Warning { message }));
    }
    bench.use_model(m);
    sink(WorkflowEvent::Model(ModelEvent::Ready {
        source: source.clone(),
        nn_e_mse_rad2: nn,
        poly_e_mse_rad2: poly,
        provenance,
        calibration,
        calibrates,
    }));
    Ok(ModelReady {
        path,
        sha256: r.sha256,
        source,
        pretrained,
    })
}

/// The arms a model was pretrained on, in a few words: the names of a few subjects, or
/// "the population prior (48 arms)" for the population's generated arms.
pub fn trained_on(subjects: &[String]) -> String {
    let population = subjects
        .iter()
        .filter(|s| s.starts_with("population-"))
        .count();
    if population > 4 {
        let others: Vec<&str> = subjects
            .iter()
            .filter(|s| !s.starts_with("population-"))
            .map(String::as_str)
            .collect();
        let mut t = format!("the population prior ({population} arms)");
        if !others.is_empty() {
            t.push_str(&format!(" and {}", others.join(", ")));
        }
        return t;
    }
    subjects.join(", ")
}

/// One line on where a model came from, for the Model step:
/// "pretrained on unimpaired-1 · 300 signals · seed 1 · fes-ilc 0.4.0 · 2 online updates".
pub fn provenance_text(m: &HammersteinModel) -> String {
    let pv = &m.provenance;
    let mut parts = vec![if pv.subjects.is_empty() {
        "pretrained".to_string()
    } else {
        format!("pretrained on {}", trained_on(&pv.subjects))
    }];
    if let Some(n) = pv.config.get("signals").and_then(|v| v.as_u64()) {
        parts.push(format!("{n} signals"));
    }
    parts.push(format!("seed {}", pv.seed));
    if !pv.crate_version.is_empty() {
        parts.push(format!("fes-ilc {}", pv.crate_version));
    }
    parts.push(match m.online_updates {
        0 => "no online updates yet".into(),
        1 => "1 online update".into(),
        n => format!("{n} online updates"),
    });
    parts.join(" · ")
}
