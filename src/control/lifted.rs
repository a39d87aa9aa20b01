//! Lifted-system products for the LAD (docs/METHOD.md) in O(N).
//!
//! y_k = G_e·w_k with G_e the lower-triangular Toeplitz matrix of Markov parameters
//! CB, CAB, …  G_e·v is the ARX filter run forward (causal); G_eᵀ·v is the same filter
//! run on the time-reversed signal (anti-causal). Neither forms the N × N matrix.

use serde::{Deserialize, Serialize};

/// SISO ARX y(t) = −Σ a_i·y(t−i) + Σ_{j≥1} b_j·w(t−j): relative degree ≥ 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArxFilter {
    pub a: Vec<f64>,
    pub b: Vec<f64>,
}

impl ArxFilter {
    pub fn new(a: Vec<f64>, b: Vec<f64>) -> Self {
        Self { a, b }
    }

    /// G_e·v: outputs y(1) … y(N) for inputs w(0) … w(N−1), zero initial state.
    pub fn apply(&self, v: &[f64]) -> Vec<f64> {
        let n = v.len();
        let mut y = vec![0.0; n];
        // y index i holds y(i+1); w(t−j) = v[t−j].
        for i in 0..n {
            let t = i + 1;
            let mut acc = 0.0;
            for (j, bj) in self.b.iter().enumerate() {
                let lag = j + 1;
                if t >= lag {
                    acc += bj * v[t - lag];
                }
            }
            for (k, ak) in self.a.iter().enumerate() {
                let lag = k + 1;
                if t > lag {
                    acc -= ak * y[i - lag];
                }
            }
            y[i] = acc;
        }
        y
    }

    /// G_eᵀ·v in O(N): reverse, filter, reverse (G_e is Toeplitz, so G_eᵀ = J·G_e·J).
    pub fn apply_transpose(&self, v: &[f64]) -> Vec<f64> {
        let rev: Vec<f64> = v.iter().rev().copied().collect();
        let mut out = self.apply(&rev);
        out.reverse();
        out
    }

    /// The first `n` Markov parameters (impulse response) CB, CAB, …
    pub fn markov(&self, n: usize) -> Vec<f64> {
        let mut imp = vec![0.0; n];
        if n > 0 {
            imp[0] = 1.0;
        }
        self.apply(&imp)
    }

    /// Steady-state gain G(1).
    pub fn dc_gain(&self) -> f64 {
        self.b.iter().sum::<f64>() / (1.0 + self.a.iter().sum::<f64>())
    }

    /// The explicit lifted matrix (tests and small N only).
    pub fn matrix(&self, n: usize) -> nalgebra::DMatrix<f64> {
        let h = self.markov(n);
        nalgebra::DMatrix::from_fn(n, n, |i, j| if i >= j { h[i - j] } else { 0.0 })
    }
}

/// Zero-phase low-pass (forward–backward first-order) — the ILC "Q filter" that stops
/// high-frequency error from accumulating over iterations. `cutoff_hz` at sample period `ts`.
pub fn zero_phase_lowpass(v: &[f64], cutoff_hz: f64, ts: f64) -> Vec<f64> {
    if v.is_empty() || cutoff_hz <= 0.0 {
        return v.to_vec();
    }
    let alpha = 1.0 - (-2.0 * std::f64::consts::PI * cutoff_hz * ts).exp();
    let pass = |x: &mut Vec<f64>| {
        let mut s = x[0];
        for e in x.iter_mut() {
            s += alpha * (*e - s);
            *e = s;
        }
    };
    let mut out = v.to_vec();
    for _ in 0..2 {
        pass(&mut out);
        out.reverse();
        pass(&mut out);
        out.reverse();
    }
    out
}

pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solve the norm-optimal step (GᵀG + w·I)·x = Gᵀ·e by conjugate gradients (the system
/// is symmetric positive definite), `iters` steps at most, with O(N) products only.
pub fn solve_regularized(g: &ArxFilter, e: &[f64], w: f64, iters: usize) -> Vec<f64> {
    let n = e.len();
    let op = |v: &[f64]| -> Vec<f64> {
        let gv = g.apply(v);
        let mut r = g.apply_transpose(&gv);
        for (ri, vi) in r.iter_mut().zip(v) {
            *ri += w * vi;
        }
        r
    };
    let b = g.apply_transpose(e);
    let mut x = vec![0.0; n];
    let mut r = b.clone();
    let mut d = r.clone();
    let mut rr = dot(&r, &r);
    let tol = 1e-24 * dot(&b, &b).max(1e-300);
    for _ in 0..iters {
        if rr <= tol {
            break;
        }
        let ad = op(&d);
        let alpha = rr / dot(&d, &ad).max(1e-300);
        for i in 0..n {
            x[i] += alpha * d[i];
            r[i] -= alpha * ad[i];
        }
        let rr_new = dot(&r, &r);
        let beta = rr_new / rr;
        for i in 0..n {
            d[i] = r[i] + beta * d[i];
        }
        rr = rr_new;
    }
    x
}

/// First-iteration LAD input by regularized inversion of the LAD (it accounts for the
/// arm's lag, which the static gain does not), smoothed by the Q filter.
pub fn inverse_lad_input(
    g: &ArxFilter,
    desired: &[f64],
    q_cutoff_hz: Option<f64>,
    ts: f64,
) -> Vec<f64> {
    let gain2 = g
        .markov(desired.len())
        .iter()
        .map(|h| h.abs())
        .sum::<f64>()
        .powi(2);
    let p = solve_regularized(g, desired, 1e-5 * gain2, 80);
    match q_cutoff_hz {
        Some(fc) => zero_phase_lowpass(&p, fc, ts),
        None => p,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;

    fn lad() -> ArxFilter {
        // Critically damped double pole at 0.97: (1 − 0.97 q⁻¹)² = 1 − 1.94 q⁻¹ + 0.9409 q⁻²
        ArxFilter::new(vec![-1.94, 0.9409], vec![0.0005, 0.00045])
    }

    #[test]
    fn lifted_products_equal_explicit_matrix() {
        let g = lad();
        let n = 40;
        let m = g.matrix(n);
        let v: Vec<f64> = (0..n).map(|i| ((i * 7919) % 13) as f64 - 6.0).collect();
        let dv = DVector::from_vec(v.clone());
        let gv = &m * &dv;
        let gtv = m.transpose() * &dv;
        for i in 0..n {
            assert!((g.apply(&v)[i] - gv[i]).abs() < 1e-12);
            assert!((g.apply_transpose(&v)[i] - gtv[i]).abs() < 1e-12);
        }
        assert!(
            (g.markov(n)[0] - 0.0005).abs() < 1e-15,
            "CB = b1: relative degree 1"
        );
    }

    #[test]
    fn lowpass_keeps_dc_and_kills_nyquist() {
        let dc = zero_phase_lowpass(&[1.0; 200], 2.0, 0.01);
        assert!(dc.iter().all(|x| (x - 1.0).abs() < 1e-12));
        let alt: Vec<f64> = (0..400)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let f = zero_phase_lowpass(&alt, 2.0, 0.01);
        assert!(f[100..300].iter().all(|x| x.abs() < 0.02));
    }
}
