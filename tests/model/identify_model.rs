//! Pretrained model: NN2∘NN1, determinism, file handling, online update.

use fes_ilc::model::HammersteinModel;
use fes_ilc::model::pretrain::{PretrainConfig, gaussian_test_input, pretrain, run_trial};
use fes_ilc::plant::{SimConfig, SubjectParams};
use std::sync::OnceLock;

fn small_config(seed: u64) -> PretrainConfig {
    PretrainConfig {
        signals: 90,
        seed,
        subjects: vec!["unimpaired-1".into()],
        ..PretrainConfig::default()
    }
}

fn model() -> &'static HammersteinModel {
    static M: OnceLock<HammersteinModel> = OnceLock::new();
    M.get_or_init(|| pretrain(&small_config(4), &mut |_| {}).unwrap().model)
}

#[test]
fn nn2_inverts_nn1_on_the_operating_range() {
    let m = model();
    let p = SubjectParams::builtin("unimpaired-1").unwrap();
    // Slow ramp through the strictly monotone part of the recruitment curve.
    let (lo, hi) = (p.u_dead_us + 30.0, p.u_sat_us - 50.0);
    let u: Vec<f64> = (0..1000)
        .map(|k| lo + (hi - lo) * 0.5 * (1.0 - (k as f64 * 0.006).cos()))
        .collect();
    let w = m.irc(&u);
    let back = m.inverse_irc(&w);
    let skip = 10;
    let rmse = (u[skip..]
        .iter()
        .zip(&back[skip..])
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        / (u.len() - skip) as f64)
        .sqrt();
    assert!(rmse < 50.0, "NN2∘NN1 RMSE {rmse:.1} µs");
}

#[test]
fn model_predicts_the_test_trial() {
    let m = model();
    // 90 signals only; the full target (1e-3) is checked by `identify --repeats`.
    assert!(m.provenance.e_mse_rad2 < 5e-3, "{:?}", m.provenance);
    assert!(m.lad().is_plausible(), "{:?}", m.lad().poles());
    assert!((m.lad().dc_gain() - 1.0).abs() < 1e-9);
}

#[test]
fn identical_seeds_identical_models() {
    let a = pretrain(&small_config(9), &mut |_| {}).unwrap().model;
    let b = pretrain(&small_config(9), &mut |_| {}).unwrap().model;
    assert_eq!(a.content_hash(), b.content_hash());
    let c = pretrain(&small_config(10), &mut |_| {}).unwrap().model;
    assert_ne!(a.content_hash(), c.content_hash());
}

#[test]
fn save_load_roundtrip_and_corrupt_file_error() {
    let m = model();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.json");
    m.save(&path).unwrap();
    let back = HammersteinModel::load(&path).unwrap();
    assert_eq!(back.content_hash(), m.content_hash());
    let bad = dir.path().join("corrupt.json");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&bad, &text[..text.len() / 2]).unwrap();
    let e = HammersteinModel::load(&bad).unwrap_err().to_string();
    assert!(e.contains("corrupt.json"), "{e}");
    let old = dir.path().join("old.json");
    std::fs::write(
        &old,
        text.replace("\"format_version\": 1", "\"format_version\": 99"),
    )
    .unwrap();
    let e = HammersteinModel::load(&old).unwrap_err().to_string();
    assert!(e.contains("old.json") && e.contains("version 99"), "{e}");
}

#[test]
fn online_update_follows_the_subject_and_does_not_forget() {
    let anchor = model().clone();
    let mut m = anchor.clone();
    let p = SubjectParams::builtin("unimpaired-1").unwrap();
    // A fatigued subject: 20 % weaker than the model expects.
    let mut weak = p.clone();
    weak.c1_nm *= 0.8;
    let sc = SimConfig {
        fatigue: false,
        offset_deg: 0.0,
        ..SimConfig::default()
    };
    let u = gaussian_test_input(2400, 0.01, 550.0);
    let trial = run_trial(&weak, &sc, &u, 0.01, 77);
    let mut last = None;
    for _ in 0..3 {
        let up = m.update_online(&trial.u_us, &trial.y_rad, &anchor);
        assert!(up.mse_after_rad2 <= up.mse_before_rad2 + 1e-12, "{up:?}");
        last = Some(up);
    }
    let up = last.unwrap();
    // Speed is measured in `benches/control.rs`, not asserted here (tests must not
    // depend on machine speed).
    let first = anchor.predict(&trial.u_us);
    let e0 = fes_ilc::model::mse(&first, &trial.y_rad);
    assert!(up.mse_after_rad2 < e0, "{up:?} vs {e0}");
    // Still predicts the original subject reasonably (no catastrophic forgetting).
    let orig = run_trial(&p, &sc, &gaussian_test_input(2400, 0.01, 400.0), 0.01, 78);
    let e_orig = fes_ilc::model::mse(&m.predict(&orig.u_us), &orig.y_rad);
    // The update follows the weaker subject but stays anchored: its error on the
    // original subject is of the order of the subject change, not a blow-up.
    let e_anchor_orig = fes_ilc::model::mse(&anchor.predict(&orig.u_us), &orig.y_rad);
    assert!(
        e_orig < 5.0 * e0.max(e_anchor_orig),
        "{e_orig} vs {e0}, {e_anchor_orig}"
    );
}
