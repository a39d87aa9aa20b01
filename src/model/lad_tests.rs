use super::*;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

fn inputs(count: usize, n: usize, seed: u64) -> Vec<Vec<f64>> {
    crate::signal::basis::basis_signals(count, n, 0.01, 1.0, seed)
        .into_iter()
        .map(|s| s.u_us)
        .collect()
}

#[test]
fn ls_recovers_known_coefficients_noise_free() {
    let truth = Lad::new(vec![-1.6, 0.65], vec![0.02, 0.03]);
    let ws = inputs(20, 800, 1);
    let ys: Vec<Vec<f64>> = ws.iter().map(|w| truth.simulate(w)).collect();
    let data: Vec<(&[f64], &[f64])> = ws.iter().zip(&ys).map(|(w, y)| (&w[..], &y[..])).collect();
    let est = Lad::fit_ls(&data).unwrap();
    for (e, t) in est
        .a
        .iter()
        .chain(&est.b)
        .zip(truth.a.iter().chain(&truth.b))
    {
        assert!((e - t).abs() < 1e-8, "{est:?}");
    }
}

#[test]
fn oe_refinement_fixes_noisy_ls_bias() {
    // Critically damped plant, double pole 0.970, unit DC gain; 0.3° noise at 100 Hz.
    let truth = Lad::critically_damped(0.970);
    let ws = inputs(60, 1000, 2);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let noise = Normal::new(0.0, 0.3f64.to_radians()).unwrap();
    let ys: Vec<Vec<f64>> = ws
        .iter()
        .map(|w| {
            truth
                .simulate(w)
                .into_iter()
                .map(|y| y + noise.sample(&mut rng))
                .collect()
        })
        .collect();
    let data: Vec<(&[f64], &[f64])> = ws.iter().zip(&ys).map(|(w, y)| (&w[..], &y[..])).collect();
    let fit = Lad::fit(&data).unwrap();
    let ls_poles = fit.ls.poles();
    // The trap: LS is visibly biased away from the double pole.
    assert!(
        ls_poles
            .iter()
            .any(|p| (p - Complex::new(0.97, 0.0)).norm() > 0.05),
        "LS unexpectedly unbiased: {ls_poles:?}"
    );
    assert!(fit.plausible, "{fit:?}");
    for p in fit.lad.poles() {
        assert!((p - Complex::new(0.97, 0.0)).norm() < 0.02, "{p}");
    }
    assert!((fit.lad.dc_gain() - 1.0).abs() < 0.02);
    assert!(
        fit.oe_mse < 1.2 * 0.3f64.to_radians().powi(2),
        "{}",
        fit.oe_mse
    );
}

#[test]
fn lifted_markov_matches_explicit_products() {
    let l = Lad::new(vec![-1.7, 0.72], vec![0.011, 0.006]);
    let ss = l.state_space();
    let m = l.markov(30);
    let mut x = ss.b.clone();
    for (k, mk) in m.iter().enumerate() {
        let v = ss.c.dot(&x);
        assert!((v - mk).abs() < 1e-12, "k={k}: {v} vs {mk}");
        x = &ss.a * x;
    }
    // Lifted G_e·w equals the filter.
    let w: Vec<f64> = (0..30).map(|i| (i as f64 * 0.3).sin()).collect();
    let y = l.simulate(&w);
    for i in 0..30 {
        let v: f64 = (0..=i).map(|j| m[i - j] * w[j]).sum();
        assert!((v - y[i]).abs() < 1e-12);
    }
    // Adjoint: ⟨G w, v⟩ = ⟨w, Gᵀ v⟩.
    let v: Vec<f64> = (0..30).map(|i| (i as f64 * 0.7).cos()).collect();
    let gtv = l.simulate_adjoint(&v);
    let lhs: f64 = y.iter().zip(&v).map(|(a, b)| a * b).sum();
    let rhs: f64 = w.iter().zip(&gtv).map(|(a, b)| a * b).sum();
    assert!((lhs - rhs).abs() < 1e-10);
}

#[test]
fn regularized_inverse_recovers_smooth_input() {
    let l = Lad::critically_damped(0.95);
    let w: Vec<f64> = (0..1500)
        .map(|i| 0.8 * (-(i as f64 - 700.0).powi(2) / (2.0 * 150.0f64.powi(2))).exp())
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let noise = Normal::new(0.0, 0.005).unwrap();
    let y: Vec<f64> = l
        .simulate(&w)
        .into_iter()
        .map(|v| v + noise.sample(&mut rng))
        .collect();
    let wh = l.inverse(&y, 1.0);
    let err = crate::model::mse(&w, &wh);
    assert!(err < 1e-4, "{err}");
}
