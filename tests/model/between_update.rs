//! The between-iteration update gives the same pulse widths however it is computed: a
//! 10-iteration simulated session at N = 2400 (the size `benches/identify.rs` times)
//! reproduces the pulse widths recorded before the update was parallelised
//! (`tests/fixtures/between_update_n2400.json`), and is bit-identical on one thread
//! (every sequential path) and on two (the parallel ones).
//!
//! Regenerate the fixture (only when the method changes on purpose):
//! `FES_ILC_WRITE_FIXTURE=1 cargo test --release --test model -- between_update::`.

use fes_ilc::control::factory::{self, ControllerGains};
use fes_ilc::control::{Limiter, TrialData};
use fes_ilc::model::hammerstein::HammersteinModel;
use fes_ilc::model::pretrain::{PretrainConfig, pretrain, run_trial};
use fes_ilc::plant::{SimConfig, SubjectParams};
use fes_ilc::signal::{TS_S, Trajectory};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

const N: usize = 2400;
const ITERATIONS: u64 = 10;
/// Every STRIDE-th pulse width of each trial goes into the fixture (plus the trial's
/// sum and sum of squares, which see every sample).
const STRIDE: usize = 16;

fn model() -> HammersteinModel {
    let cfg = PretrainConfig {
        signals: 20,
        signal_seconds: 5.0,
        subjects: vec!["unimpaired-1".into()],
        ..PretrainConfig::default()
    };
    pretrain(&cfg, &mut |_| {}).unwrap().model
}

/// The applied pulse widths of every trial of a simulated session (µs).
fn session(
    model: &HammersteinModel,
    controller: fes_ilc::control::ControllerKind,
) -> Vec<Vec<f64>> {
    let p = SubjectParams::builtin("stroke-1").unwrap();
    let desired = Trajectory::default().sample(N, TS_S).unwrap();
    let limiter = Limiter::new((p.u_sat_us + 100.0).min(1000.0), 20.0);
    let mut ctl = factory::build(controller, model, &ControllerGains::default(), TS_S);
    let mut u = limiter.limit_trial(&ctl.first(&desired).u_us);
    let mut trials = Vec::new();
    for k in 0..ITERATIONS {
        let y = run_trial(&p, &SimConfig::default(), &u, TS_S, 1 + k).y_rad;
        let next = ctl.next(&TrialData {
            desired_rad: &desired,
            applied_us: &u,
            measured_rad: &y,
            guarded: &[],
        });
        trials.push(u);
        u = limiter.limit_trial(&next.u_us);
    }
    trials.push(u);
    trials
}

fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[derive(Debug, Serialize, Deserialize, PartialEq)]
struct TrialPrint {
    sum: f64,
    sum_sq: f64,
    samples: Vec<f64>,
}

fn print(u: &[f64]) -> TrialPrint {
    TrialPrint {
        sum: u.iter().sum(),
        sum_sq: u.iter().map(|v| v * v).sum(),
        samples: u.iter().step_by(STRIDE).copied().collect(),
    }
}

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/between_update_n2400.json")
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(1.0)
}

#[test]
fn session_pulse_widths_match_the_recorded_ones_on_one_and_two_threads() {
    let m = model();
    use fes_ilc::control::ControllerKind;
    let controllers = [ControllerKind::Noilc, ControllerKind::Npoilc];
    let two: Vec<Vec<Vec<f64>>> = controllers
        .iter()
        .map(|c| on_threads(2, || session(&m, *c)))
        .collect();
    let one: Vec<Vec<Vec<f64>>> = controllers
        .iter()
        .map(|c| on_threads(1, || session(&m, *c)))
        .collect();
    for (c, (a, b)) in controllers.iter().zip(one.iter().zip(&two)) {
        for (k, (ua, ub)) in a.iter().zip(b).enumerate() {
            let same = ua.iter().zip(ub).all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "{c}: trial {} differs between 1 and 2 threads", k + 1);
        }
    }
    let prints: Vec<Vec<TrialPrint>> = two
        .iter()
        .map(|s| s.iter().map(|u| print(u)).collect())
        .collect();
    if std::env::var_os("FES_ILC_WRITE_FIXTURE").is_some() {
        std::fs::create_dir_all(fixture().parent().unwrap()).unwrap();
        std::fs::write(fixture(), serde_json::to_string(&prints).unwrap()).unwrap();
        return;
    }
    let want: Vec<Vec<TrialPrint>> =
        serde_json::from_str(&std::fs::read_to_string(fixture()).unwrap()).unwrap();
    assert_eq!(want.len(), prints.len());
    for (c, (w, g)) in controllers.iter().zip(want.iter().zip(&prints)) {
        assert_eq!(w.len(), g.len(), "{c}: number of trials");
        for (k, (w, g)) in w.iter().zip(g).enumerate() {
            let t = k + 1;
            assert!(
                close(w.sum, g.sum),
                "{c} trial {t}: Σu {} vs {}",
                g.sum,
                w.sum
            );
            assert!(close(w.sum_sq, g.sum_sq), "{c} trial {t}: Σu²");
            assert_eq!(w.samples.len(), g.samples.len());
            for (i, (a, b)) in w.samples.iter().zip(&g.samples).enumerate() {
                assert!(
                    close(*a, *b),
                    "{c} trial {t} sample {}: {b} vs {a}",
                    i * STRIDE
                );
            }
        }
    }
}
