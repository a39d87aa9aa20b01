//! Identification from data and the between-iteration update (docs/METHOD.md).
//!
//! * `identify_data/reference_300x1000`: the whole `identify --data` on the reference
//!   synthetic set (300 × 1000 samples at 100 Hz, 240/60 train/test by signal, sigmoid
//!   recruitment, double pole 0.9704, σ = 5 mrad), CSV loading included.
//! * `between_iteration_update_n2400/iteration_K`: update K of a 10-iteration simulated
//!   session of the default controller at N = 2400 (model update, the online NN1/NN2
//!   update included, and the next input); iteration 1 is the first online NN update.
//!   The largest of them is the figure that must stay inside the rest between trials.
//!
//! Quick run: `cargo bench --bench identify -- --quick` (figures are whole-call times;
//! they are pessimistic while other work shares the cores).

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use fes_ilc::control::factory::{self, ControllerGains, DEFAULT_CONTROLLER};
use fes_ilc::control::{Limiter, TrialData};
use fes_ilc::headless::identify::run_data;
use fes_ilc::model::hammerstein::HammersteinModel;
use fes_ilc::model::pretrain::{PretrainConfig, pretrain, run_trial};
use fes_ilc::plant::{SimConfig, SubjectParams};
use fes_ilc::research::synthetic::SyntheticSet;
use fes_ilc::signal::{TS_S, Trajectory};
use std::time::Duration;

fn identify_data(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("reference.csv");
    SyntheticSet::default().write_csv(&path).unwrap();
    let mut g = c.benchmark_group("identify_data");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(40));
    g.bench_function("reference_300x1000", |b| {
        b.iter(|| run_data(&path, None, 1, 0.0, false).unwrap())
    });
    g.finish();
}

fn model() -> HammersteinModel {
    if let Some(p) = std::env::var_os("FES_ILC_BENCH_MODEL") {
        return HammersteinModel::load(p).unwrap();
    }
    let cfg = PretrainConfig {
        signals: 20,
        signal_seconds: 5.0,
        subjects: vec!["unimpaired-1".into()],
        ..PretrainConfig::default()
    };
    pretrain(&cfg, &mut |_| {}).unwrap().model
}

fn between_iteration_update(c: &mut Criterion) {
    let model = model();
    let gains = ControllerGains::default();
    let p = SubjectParams::builtin("stroke-1").unwrap();
    let n = 2400;
    let desired = Trajectory::default().sample(n, TS_S).unwrap();
    let limiter = Limiter::new((p.u_sat_us + 100.0).min(1000.0), 20.0);
    let build = || factory::build(DEFAULT_CONTROLLER, &model, &gains, TS_S);
    // The session's trials: each input through the simulated arm.
    let mut ctl = build();
    let mut u = limiter.limit_trial(&ctl.first(&desired).u_us);
    let mut trials = Vec::new();
    for k in 0..10u64 {
        let y = run_trial(&p, &SimConfig::default(), &u, TS_S, 1 + k).y_rad;
        let next = ctl.next(&TrialData {
            desired_rad: &desired,
            applied_us: &u,
            measured_rad: &y,
            guarded: &[],
        });
        trials.push((u, y));
        u = limiter.limit_trial(&next.u_us);
    }
    let mut g = c.benchmark_group("between_iteration_update_n2400");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    for k in 1..trials.len() {
        g.bench_function(format!("iteration_{k}"), |b| {
            b.iter_batched(
                || {
                    // Replay the session up to update k (not timed).
                    let mut c = build();
                    c.first(&desired);
                    for (u, y) in &trials[..k - 1] {
                        c.next(&TrialData {
                            desired_rad: &desired,
                            applied_us: u,
                            measured_rad: y,
                            guarded: &[],
                        });
                    }
                    c
                },
                |mut c| {
                    let (u, y) = &trials[k - 1];
                    c.next(&TrialData {
                        desired_rad: &desired,
                        applied_us: u,
                        measured_rad: y,
                        guarded: &[],
                    })
                },
                BatchSize::LargeInput,
            )
        });
    }
    g.finish();
}

criterion_group!(benches, between_iteration_update, identify_data);
criterion_main!(benches);
