//! The pretraining data set (docs/METHOD.md) and the full pretraining run: basis signals
//! through the simulated subjects, recursive identification of the NN and polynomial
//! models, and NN2.
//!
//! Signal length: 10 s (N = 1000). Long enough for the slowest subject (stroke-2,
//! ωₙ = 5 rad/s, plus the limb's own ~1 s response) to settle several times within one
//! signal and for sine/triangle periods of 2–10 s (the band of the 24 s bell
//! trajectories, σ = 3.5 s); short enough that 1500 signals × 4 subjects simulate in a
//! few seconds and fatigue (off here anyway) would not matter.

use super::hammerstein::{HammersteinModel, Provenance};
use super::identify::{
    Identified, IdentifyConfig, Irc, IrcKind, RecursionReport, first_steps, identify_from,
    split_by_signal,
};
use super::mlp::{HIDDEN, LmOptions, Mlp, TAPS};
use super::population::{Population, draw_arms, from_reference, to_reference};
use super::{ModelError, Trial};
use crate::plant::{BUILTIN_SUBJECTS, SimConfig, SimulatedArm, SubjectParams, simulate_trial};
use crate::signal::basis::basis_signals;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Version of the data-set generator (basis signals + simulated subject integration).
/// Bump it when either changes what a configuration produces, so cached models are
/// retrained. 2: slower basis signals, 24 s signals, 5 ms RK4 bound.
pub const DATASET_VERSION: u32 = 2;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PretrainConfig {
    /// Basis signals per subject; with `population`, in all (shared among the arms).
    pub signals: usize,
    pub seed: u64,
    /// Built-in names or subject files (empty with `population`).
    pub subjects: Vec<String>,
    /// Pretrain on arms drawn across the population instead of `subjects`, in reference
    /// pulse-width coordinates (the population prior, [`super::population`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub population: Option<Population>,
    pub signal_seconds: f64,
    pub ts_s: f64,
    pub noise_deg: f64,
    pub fatigue: bool,
    /// Length of the Gaussian test input ũ₀ (s).
    pub test_seconds: f64,
    pub identify: IdentifyConfig,
}

impl Default for PretrainConfig {
    fn default() -> Self {
        Self {
            signals: 1500,
            seed: 1,
            subjects: BUILTIN_SUBJECTS.iter().map(|s| s.to_string()).collect(),
            population: None,
            signal_seconds: crate::signal::DEFAULT_TRIAL_SECONDS,
            ts_s: 0.01,
            noise_deg: 0.3,
            fatigue: false,
            test_seconds: 24.0,
            // The joint NN1 + LAD output-error fit is for a lab's recordings
            // (`identify --data`); with it the pretrained per-subject models made the
            // built-in subjects' sessions worse (`compare`: noilc 0.84° vs 0.57° mean final).
            identify: IdentifyConfig {
                joint_oe: false,
                ..IdentifyConfig::default()
            },
        }
    }
}

impl PretrainConfig {
    /// The population prior with `signals` basis signals in all over
    /// [`super::population::DEFAULT_ARMS`] arms.
    pub fn population_prior(signals: usize) -> Self {
        Self {
            signals,
            subjects: vec![],
            population: Some(Population {
                arms: super::population::DEFAULT_ARMS,
            }),
            ..Self::default()
        }
    }

    /// Short name of what the configuration trains on (cache file names, messages).
    pub fn subjects_label(&self) -> String {
        match &self.population {
            Some(p) => format!("population{}", p.arms),
            None => self.subjects.join("+"),
        }
    }
}

/// One subject's simulated data.
#[derive(Debug, Clone)]
pub struct SubjectData {
    pub name: String,
    pub max_us: f64,
    pub trials: Vec<Trial>,
    /// Gaussian membership test input ũ₀ and its response.
    pub test: Trial,
}

/// Progress events (serialised one per line by `pretrain --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum PretrainEvent {
    Simulated {
        subject: String,
        signals: usize,
        seconds: f64,
    },
    Recursion(RecursionReport),
    Nn2 {
        epochs: usize,
        val_mse_us2: Option<f64>,
        seconds: f64,
    },
    /// How far the whole pretraining is (0…1, forward only) and what it is doing
    /// ([`pretrain_tracked`]).
    Progress {
        fraction: f64,
        work: String,
    },
}

/// Epochs NN2's training may take.
pub const NN2_EPOCHS: usize = 40;

/// Pulse-width cap used for a subject's pretraining signals: the subject's default
/// ceiling ([`crate::limits::default_max_pw_us`]).
pub fn subject_max_us(p: &SubjectParams) -> f64 {
    crate::limits::default_max_pw_us(p.u_sat_us)
}

/// The Gaussian membership test input ũ₀: peak 75 % of `max_us` at mid-trial, σ = N·Ts/7.
pub fn gaussian_test_input(n: usize, ts: f64, max_us: f64) -> Vec<f64> {
    let t_end = n as f64 * ts;
    let (c, s) = (0.5 * t_end, t_end / 7.0);
    (0..n)
        .map(|k| {
            let t = k as f64 * ts;
            0.75 * max_us * (-(t - c).powi(2) / (2.0 * s * s)).exp()
        })
        .collect()
}

fn sim_config(cfg: &PretrainConfig) -> SimConfig {
    SimConfig {
        fatigue: cfg.fatigue,
        noise_deg: cfg.noise_deg,
        offset_deg: 0.0,
        ..SimConfig::default()
    }
}

/// Run one input through a fresh, relaxed arm and zero the output at the relaxed angle.
pub fn run_trial(p: &SubjectParams, sc: &SimConfig, u: &[f64], ts: f64, seed: u64) -> Trial {
    let mut arm = SimulatedArm::new(p.clone(), sc.clone(), seed);
    let rest = arm.relaxed_equilibrium();
    let out = simulate_trial(&mut arm, u, ts);
    Trial {
        u_us: u.to_vec(),
        y_rad: out.measured_rad.iter().map(|y| y - rest).collect(),
    }
}

/// Simulate the data set for one subject (signals in parallel; deterministic).
pub fn simulate_subject(cfg: &PretrainConfig, index: usize, p: &SubjectParams) -> SubjectData {
    simulate_arm(cfg, index, p, cfg.signals, false)
}

/// Simulate `signals` basis signals on arm `index`. With `reference`, the signals are
/// drawn in reference pulse-width coordinates (different ones per arm), sent to the arm
/// in its own, and recorded in reference coordinates ([`super::population`]).
pub fn simulate_arm(
    cfg: &PretrainConfig,
    index: usize,
    p: &SubjectParams,
    signals: usize,
    reference: bool,
) -> SubjectData {
    let n = (cfg.signal_seconds / cfg.ts_s).round() as usize;
    let max_us = subject_max_us(p);
    let sc = sim_config(cfg);
    let base = cfg
        .seed
        .wrapping_mul(1_000_003)
        .wrapping_add(index as u64 * 7919);
    let (gen_max, gen_seed) = if reference {
        let ref_max = crate::limits::default_max_pw_us(super::population::REF_SAT_US);
        (ref_max, base.wrapping_add(0xa2a5))
    } else {
        (max_us, cfg.seed)
    };
    // In reference mode: generated u_ref → the arm's width (capped) → recorded u_ref.
    let to_arm = |u: &[f64]| -> Vec<f64> {
        if reference {
            u.iter()
                .map(|&r| from_reference(p, r).min(max_us))
                .collect()
        } else {
            u.to_vec()
        }
    };
    let recorded = |mut t: Trial| {
        if reference {
            t.u_us.iter_mut().for_each(|u| *u = to_reference(p, *u));
        }
        t
    };
    let generated = basis_signals(signals, n, cfg.ts_s, gen_max, gen_seed);
    let trials: Vec<Trial> = generated
        .par_iter()
        .enumerate()
        .map(|(i, s)| {
            let u = to_arm(&s.u_us);
            recorded(run_trial(p, &sc, &u, cfg.ts_s, base.wrapping_add(i as u64)))
        })
        .collect();
    let nt = (cfg.test_seconds / cfg.ts_s).round() as usize;
    let test = recorded(run_trial(
        p,
        &sc,
        &to_arm(&gaussian_test_input(nt, cfg.ts_s, gen_max)),
        cfg.ts_s,
        base.wrapping_add(0xface),
    ));
    SubjectData {
        name: p.name.clone(),
        max_us: if reference { gen_max } else { max_us },
        trials,
        test,
    }
}

/// Output of a pretraining run.
#[derive(Debug, Clone)]
pub struct PretrainOutput {
    pub model: HammersteinModel,
    pub nn: Identified,
    pub poly: Identified,
    pub signals: usize,
    pub samples: usize,
    pub simulate_seconds: f64,
    pub seconds: f64,
}

/// Train NN2 (inverse IRC): inputs NN1(u) taps, targets u, early stopping on `val`.
pub fn train_nn2(
    nn1: &Mlp,
    train: &[&Trial],
    val: &[&Trial],
    cfg: &IdentifyConfig,
) -> (Mlp, super::mlp::LmReport) {
    if let Some(c) = &cfg.lm.on_epoch.0 {
        c.nn2_started();
    }
    let w_tr: Vec<Vec<f64>> = train.par_iter().map(|t| nn1.run(&t.u_us)).collect();
    let w_va: Vec<Vec<f64>> = val.par_iter().map(|t| nn1.run(&t.u_us)).collect();
    let (lo, hi) = w_tr
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &w| {
            (a.min(w), b.max(w))
        });
    let n: usize = train.iter().map(|t| t.u_us.len()).sum();
    let mean = train.iter().flat_map(|t| t.u_us.iter()).sum::<f64>() / n.max(1) as f64;
    let sd = (train
        .iter()
        .flat_map(|t| t.u_us.iter())
        .map(|u| (u - mean).powi(2))
        .sum::<f64>()
        / n.max(1) as f64)
        .sqrt();
    let mut nn2 = Mlp::new(
        TAPS,
        HIDDEN,
        (lo.min(0.0), hi.max(lo + 1e-3)),
        (mean, sd),
        cfg.seed + 2,
    );
    let tr: Vec<(&[f64], &[f64])> = w_tr
        .iter()
        .zip(train)
        .map(|(w, t)| (&w[..], &t.u_us[..]))
        .collect();
    let va: Vec<(&[f64], &[f64])> = w_va
        .iter()
        .zip(val)
        .map(|(w, t)| (&w[..], &t.u_us[..]))
        .collect();
    let s_tr = nn2.samples(&tr, cfg.max_train_samples, cfg.seed + 7);
    let s_va = nn2.samples(&va, cfg.max_train_samples / 4, cfg.seed + 8);
    let rep = nn2.train_lm(
        &s_tr,
        if s_va.is_empty() { None } else { Some(&s_va) },
        &LmOptions {
            max_epochs: NN2_EPOCHS,
            on_epoch: cfg.lm.on_epoch.clone(),
            ..LmOptions::default()
        },
        None,
    );
    (nn2, rep)
}

/// Identify NN and polynomial models and NN2 from trials (split by signal 7:1.5:1.5;
/// `test` are the ũ₀ trials; if empty, the split's test signals are used).
pub fn identify_all(
    trials: &[Trial],
    test: &[&Trial],
    cfg: &IdentifyConfig,
    ts_s: f64,
    provenance_config: serde_json::Value,
    subjects: Vec<String>,
    events: &mut dyn FnMut(PretrainEvent),
) -> Result<(HammersteinModel, Identified, Identified), ModelError> {
    let (tr, va, te) = split_by_signal(trials.len(), cfg.seed);
    let train: Vec<&Trial> = tr.iter().map(|&i| &trials[i]).collect();
    let val: Vec<&Trial> = va.iter().map(|&i| &trials[i]).collect();
    let split_test: Vec<&Trial> = te.iter().map(|&i| &trials[i]).collect();
    let test: Vec<&Trial> = if test.is_empty() {
        split_test
    } else {
        test.to_vec()
    };
    // The first recursion's LAD fit and inverse are shared; the two kinds then run
    // side by side (each deterministic on its own), their reports emitted in order.
    let first = first_steps(&train, &val, cfg)?;
    let run = |kind: IrcKind| {
        let mut reports = Vec::new();
        let r = identify_from(&train, &val, &test, kind, cfg, Some(&first), &mut |r| {
            if let (IrcKind::Nn, Some(c)) = (kind, &cfg.lm.on_epoch.0) {
                c.nn_recursion_done();
            }
            reports.push(r.clone())
        });
        (r, reports)
    };
    let ((nn, nn_reports), (poly, poly_reports)) =
        rayon::join(|| run(IrcKind::Nn), || run(IrcKind::Poly));
    for r in nn_reports.into_iter().chain(poly_reports) {
        events(PretrainEvent::Recursion(r));
    }
    let (nn, poly) = (nn?, poly?);
    let (Irc::Nn(nn1), Irc::Poly(p)) = (&nn.irc, &poly.irc) else {
        return Err(ModelError::Invalid("unexpected IRC kinds".into()));
    };
    let t0 = Instant::now();
    let (nn2, rep) = train_nn2(nn1, &train, &val, cfg);
    events(PretrainEvent::Nn2 {
        epochs: rep.epochs,
        val_mse_us2: rep.val_mse.map(|v| v * nn2.out_scale.powi(2)),
        seconds: t0.elapsed().as_secs_f64(),
    });
    let u_max = trials
        .iter()
        .flat_map(|t| t.u_us.iter())
        .fold(0.0f64, |m, &u| m.max(u));
    let model = HammersteinModel::from_parts(
        nn.lad.clone(),
        nn1.clone(),
        nn2,
        p.clone(),
        poly.lad.clone(),
        ts_s,
        u_max,
        Provenance {
            config: provenance_config,
            seed: cfg.seed,
            subjects,
            crate_version: env!("CARGO_PKG_VERSION").to_string(),
            e_mse_rad2: nn.e_mse_rad2,
            poly_e_mse_rad2: poly.e_mse_rad2,
            recursions: nn.recursions(),
            poly_recursions: poly.recursions(),
        },
    );
    Ok((model, nn, poly))
}

/// The full pretraining of docs/METHOD.md.
pub fn pretrain(
    cfg: &PretrainConfig,
    events: &mut dyn FnMut(PretrainEvent),
) -> Result<PretrainOutput, ModelError> {
    pretrain_counted(cfg, events, None)
}

/// [`pretrain`], also reporting [`PretrainEvent::Progress`] through `report` as the work
/// moves (epoch by epoch, from a reporter thread of its own; the model is the same).
pub fn pretrain_tracked(
    cfg: &PretrainConfig,
    events: &mut dyn FnMut(PretrainEvent),
    report: &(dyn Fn(PretrainEvent) + Sync),
) -> Result<PretrainOutput, ModelError> {
    use super::pretrain_progress::{Counters, Plan, Reporter};
    use std::sync::atomic::{AtomicBool, Ordering};
    let counters = std::sync::Arc::new(Counters::default());
    let progress = |fraction: f64, work: String| report(PretrainEvent::Progress { fraction, work });
    let reporter = Reporter::new(
        Plan {
            arms: cfg
                .population
                .as_ref()
                .map_or(cfg.subjects.len(), |p| p.arms),
            recursions: cfg.identify.max_recursions,
            epochs_per_recursion: cfg.identify.lm.max_epochs + cfg.identify.oe_epochs,
            nn2_epochs: NN2_EPOCHS,
        },
        &progress,
    );
    let done = AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(|| {
            while !done.load(Ordering::SeqCst) {
                reporter.poll(&counters);
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        });
        let out = pretrain_counted(cfg, events, Some(counters.clone()));
        done.store(true, Ordering::SeqCst);
        if out.is_ok() {
            counters.finish();
        }
        reporter.poll(&counters);
        out
    })
}

fn pretrain_counted(
    cfg: &PretrainConfig,
    events: &mut dyn FnMut(PretrainEvent),
    counters: Option<std::sync::Arc<super::pretrain_progress::Counters>>,
) -> Result<PretrainOutput, ModelError> {
    let t0 = Instant::now();
    if cfg.signals < 4 {
        return Err(ModelError::Invalid("need at least 4 signals".into()));
    }
    let params: Vec<SubjectParams> = match &cfg.population {
        Some(pop) => draw_arms(pop.arms, cfg.seed),
        None => cfg
            .subjects
            .iter()
            .map(|s| SubjectParams::resolve(s).map_err(|e| ModelError::Invalid(e.to_string())))
            .collect::<Result<_, _>>()?,
    };
    if params.is_empty() {
        return Err(ModelError::Invalid("no subjects".into()));
    }
    let reference = cfg.population.is_some();
    let per_arm = if reference {
        cfg.signals.div_ceil(params.len()).max(2)
    } else {
        cfg.signals
    };
    let mut data = Vec::new();
    for (i, p) in params.iter().enumerate() {
        let ts = Instant::now();
        let d = simulate_arm(cfg, i, p, per_arm, reference);
        if let Some(c) = &counters {
            c.arm_simulated();
        }
        events(PretrainEvent::Simulated {
            subject: d.name.clone(),
            signals: d.trials.len(),
            seconds: ts.elapsed().as_secs_f64(),
        });
        data.push(d);
    }
    let simulate_seconds = t0.elapsed().as_secs_f64();
    // Pool subjects; signal i of subject s is its own signal for the split.
    let tests: Vec<Trial> = data.iter().map(|d| d.test.clone()).collect();
    let trials: Vec<Trial> = data.into_iter().flat_map(|d| d.trials).collect();
    let samples: usize = trials.iter().map(|t| t.u_us.len()).sum();
    let test_refs: Vec<&Trial> = tests.iter().collect();
    let mut icfg = cfg.identify.clone();
    icfg.seed = cfg.seed;
    icfg.lm.on_epoch = super::lm::EpochHook(counters);
    let (model, nn, poly) = identify_all(
        &trials,
        &test_refs,
        &icfg,
        cfg.ts_s,
        serde_json::to_value(cfg).unwrap_or(serde_json::Value::Null),
        params.iter().map(|p| p.name.clone()).collect(),
        events,
    )?;
    Ok(PretrainOutput {
        model,
        nn,
        poly,
        signals: trials.len(),
        samples,
        simulate_seconds,
        seconds: t0.elapsed().as_secs_f64(),
    })
}
