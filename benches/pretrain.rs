//! Pretraining wall time and one LM epoch.
//!
//! `full_default`: the whole default pretraining (the default prior: every signal and
//! subject of `PretrainConfig::default()`), the figure that must stay ≤ 10 s on 2 cores
//! (also reported by `fes-ilc pretrain --json`, summary `seconds`). Here also a scaled-down pretraining
//! (150 signals × 1 subject, ~1/40 of the data; identification cost is dominated by
//! the capped sample counts, so it does not scale linearly) and one LM epoch on the
//! default 40 000-sample training subset are benchmarked.

use criterion::{Criterion, criterion_group, criterion_main};
use fes_ilc::model::mlp::{HIDDEN, Mlp, TAPS};
use fes_ilc::model::pretrain::{PretrainConfig, pretrain};

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("pretrain");
    g.sample_size(10);
    g.measurement_time(std::time::Duration::from_secs(60));
    g.bench_function("full_default", |b| {
        b.iter(|| pretrain(&PretrainConfig::default(), &mut |_| {}).unwrap())
    });
    g.measurement_time(std::time::Duration::from_secs(5));
    g.bench_function("scaled_150_signals_1_subject", |b| {
        b.iter(|| {
            let cfg = PretrainConfig {
                signals: 150,
                subjects: vec!["unimpaired-1".into()],
                ..PretrainConfig::default()
            };
            pretrain(&cfg, &mut |_| {}).unwrap()
        })
    });
    let u: Vec<Vec<f64>> = fes_ilc::signal::basis::basis_signals(60, 1000, 0.01, 550.0, 3)
        .into_iter()
        .map(|s| s.u_us)
        .collect();
    let w: Vec<Vec<f64>> = u
        .iter()
        .map(|s| s.iter().map(|x| (x / 300.0).tanh()).collect())
        .collect();
    let nn = Mlp::new(TAPS, HIDDEN, (0.0, 550.0), (0.5, 0.3), 1);
    let pairs: Vec<(&[f64], &[f64])> = u.iter().zip(&w).map(|(a, b)| (&a[..], &b[..])).collect();
    let s = nn.samples(&pairs, 40_000, 1);
    g.bench_function("lm_epoch_40k_samples", |b| b.iter(|| nn.lm_epoch_cost(&s)));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
