//! Identification gives bit-identical results for the same seed whatever the number of
//! threads: parallel sums use fixed chunks and are reduced in order.

use fes_ilc::model::identify::{IdentifyConfig, IrcKind, identify};
use fes_ilc::research::synthetic::SyntheticSet;

fn run(threads: usize) -> (Vec<f64>, Vec<f64>, f64) {
    let set = SyntheticSet {
        signals: 40,
        samples: 400,
        ..SyntheticSet::default()
    };
    let data = set.trials();
    let train: Vec<_> = data.iter().filter(|(_, t)| !t).map(|(t, _)| t).collect();
    let test: Vec<_> = data.iter().filter(|(_, t)| *t).map(|(t, _)| t).collect();
    let (tr, va) = train.split_at(26);
    let cfg = IdentifyConfig {
        epsilon_rad2: 0.0,
        max_recursions: 2,
        max_train_samples: 5000,
        oe_epochs: 8,
        ..IdentifyConfig::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let id = pool
        .install(|| identify(tr, va, &test, IrcKind::Nn, &cfg, &mut |_| {}))
        .unwrap();
    let fes_ilc::model::identify::Irc::Nn(nn) = &id.irc else {
        panic!("NN expected")
    };
    let lad: Vec<f64> = id.lad.a.iter().chain(&id.lad.b).copied().collect();
    (lad, nn.params.clone(), id.e_mse_rad2)
}

#[test]
fn same_seed_same_model_on_one_and_three_threads() {
    let a = run(1);
    let b = run(3);
    assert_eq!(a.0, b.0, "LAD differs");
    assert_eq!(a.1, b.1, "NN1 differs");
    assert_eq!(a.2.to_bits(), b.2.to_bits());
}
