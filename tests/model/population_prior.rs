//! The population prior (docs/METHOD.md): pretrained on arms drawn across the range of
//! real arms, deterministic from its seed; on arms drawn with another seed (never seen)
//! the calibration trial fits it to the person — prediction error on the calibration
//! data and on an independent trial of the arm falls, and the calibration stays below
//! the desired peak plus the guard margin.

use fes_ilc::model::population::draw_arms;
use fes_ilc::model::pretrain::{PretrainConfig, pretrain};
use fes_ilc::research::prior_check::check_arm;

#[test]
fn calibration_fits_the_population_prior_to_held_out_arms() {
    // The configuration `run` uses for a new person.
    let cfg = PretrainConfig::population_prior(1200);
    let prior = pretrain(&cfg, &mut |_| {}).unwrap().model;
    let held_out = draw_arms(6, 1001);
    let (mut fitted, mut before, mut after) = (vec![], 0.0, 0.0);
    for (i, p) in held_out.iter().enumerate() {
        let h = check_arm(&prior, p, 50f64.to_radians(), 10 + i as u64).unwrap();
        let f = &h.report.fit;
        assert!(
            f.e_mse_rad2 < 0.2 * f.prior_e_mse_rad2,
            "arm {i}: {:.2e} → {:.2e}",
            f.prior_e_mse_rad2,
            f.e_mse_rad2
        );
        assert!(
            h.calibration_excess_deg <= 10.0,
            "arm {i}: {:.1}° above the peak",
            h.calibration_excess_deg
        );
        fitted.push(f.e_mse_rad2);
        before += h.test_prior_e_mse_rad2;
        after += h.test_e_mse_rad2;
    }
    fitted.sort_by(f64::total_cmp);
    let median = 0.5 * (fitted[2] + fitted[3]);
    assert!(
        median <= 1e-3,
        "median calibration e_MSE {median:.2e}: {fitted:?}"
    );
    assert!(
        after < 0.1 * before,
        "independent trials: {before:.2e} → {after:.2e}"
    );
}

#[test]
fn the_population_prior_is_reproducible_from_its_seed() {
    let cfg = PretrainConfig {
        signals: 96,
        signal_seconds: 8.0,
        ..PretrainConfig::population_prior(96)
    };
    let a = pretrain(&cfg, &mut |_| {}).unwrap().model;
    let b = pretrain(&cfg, &mut |_| {}).unwrap().model;
    assert_eq!(a.content_hash(), b.content_hash());
    let other = PretrainConfig { seed: 2, ..cfg };
    let c = pretrain(&other, &mut |_| {}).unwrap().model;
    assert_ne!(a.content_hash(), c.content_hash());
}
