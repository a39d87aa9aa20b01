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
        let mut y = vec![0.0; v.len()];
        self.apply_into(v, &mut y);
        y
    }

    /// [`Self::apply`] into `y` (as long as `v`), without allocating. The terms are added
    /// in the same order for every model order, so the values do not depend on which
    /// loop runs; the 2nd-order loop (the LAD's) has no branches.
    pub fn apply_into(&self, v: &[f64], y: &mut [f64]) {
        let n = v.len();
        assert_eq!(y.len(), n, "output length");
        let (a, b) = (&self.a[..], &self.b[..]);
        // y index i holds y(i+1); w(t−j) = v[t−j]. From `head` on every lag is inside.
        let head = b.len().saturating_sub(1).max(a.len()).min(n);
        for i in 0..head {
            let mut acc = 0.0;
            for (j, bj) in b.iter().enumerate().take(i + 1) {
                acc += bj * v[i - j];
            }
            for (k, ak) in a.iter().enumerate().take(i) {
                acc -= ak * y[i - 1 - k];
            }
            y[i] = acc;
        }
        if let ([a0, a1], [b0, b1]) = (a, b) {
            if head < 2 {
                return;
            }
            let (mut y1, mut y2, mut v1) = (y[head - 1], y[head - 2], v[head - 1]);
            for (vi, yi) in v[head..].iter().zip(&mut y[head..]) {
                let mut acc = 0.0;
                acc += b0 * vi;
                acc += b1 * v1;
                acc -= a0 * y1;
                acc -= a1 * y2;
                *yi = acc;
                (y2, y1, v1) = (y1, acc, *vi);
            }
            return;
        }
        for i in head..n {
            let mut acc = 0.0;
            for (j, bj) in b.iter().enumerate() {
                acc += bj * v[i - j];
            }
            for (k, ak) in a.iter().enumerate() {
                acc -= ak * y[i - 1 - k];
            }
            y[i] = acc;
        }
    }

    /// G_eᵀ·v in O(N): reverse, filter, reverse (G_e is Toeplitz, so G_eᵀ = J·G_e·J).
    pub fn apply_transpose(&self, v: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; v.len()];
        self.apply_transpose_into(v, &mut out, &mut Vec::new());
        out
    }

    /// [`Self::apply_transpose`] into `out`, with `scratch` for the reversed input.
    pub fn apply_transpose_into(&self, v: &[f64], out: &mut [f64], scratch: &mut Vec<f64>) {
        scratch.clear();
        scratch.extend(v.iter().rev());
        self.apply_into(scratch, out);
        out.reverse();
    }

    /// The first `n` Markov parameters (impulse response) CB, CAB, …
    pub fn markov(&self, n: usize) -> Vec<f64> {
        let mut imp = vec![0.0; n];
        if n > 0 {
            imp[0] = 1.0;
        }
        self.apply(&imp)
    }

    /// ‖G‖: the sum of the first `n` |Markov parameters|, a bound of the gain at every
    /// frequency over `n` samples. NOILC's input weight is relative to ‖G‖².
    pub fn gain_bound(&self, n: usize) -> f64 {
        self.markov(n).iter().map(|h| h.abs()).sum()
    }

    /// Steady-state gain G(1).
    pub fn dc_gain(&self) -> f64 {
        self.b.iter().sum::<f64>() / (1.0 + self.a.iter().sum::<f64>())
    }

    /// The explicit lifted matrix (tests only).
    #[cfg(test)]
    pub(crate) fn matrix(&self, n: usize) -> nalgebra::DMatrix<f64> {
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
    let (mut gv, mut scratch) = (vec![0.0; n], Vec::with_capacity(n));
    let mut b = vec![0.0; n];
    g.apply_transpose_into(e, &mut b, &mut scratch);
    let mut x = vec![0.0; n];
    let mut r = b.clone();
    let mut d = r.clone();
    let mut ad = vec![0.0; n];
    let mut rr = dot(&r, &r);
    let tol = 1e-24 * dot(&b, &b).max(1e-300);
    for _ in 0..iters {
        if rr <= tol {
            break;
        }
        // ad = (GᵀG + w·I)·d
        g.apply_into(&d, &mut gv);
        g.apply_transpose_into(&gv, &mut ad, &mut scratch);
        for (ai, di) in ad.iter_mut().zip(&d) {
            *ai += w * di;
        }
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

    /// The filter as first written (bounds checked per term): the fast loops must add the
    /// same terms in the same order, to the bit.
    fn reference_apply(g: &ArxFilter, v: &[f64]) -> Vec<f64> {
        let n = v.len();
        let mut y = vec![0.0; n];
        for i in 0..n {
            let t = i + 1;
            let mut acc = 0.0;
            for (j, bj) in g.b.iter().enumerate() {
                if t > j {
                    acc += bj * v[t - j - 1];
                }
            }
            for (k, ak) in g.a.iter().enumerate() {
                if t > k + 1 {
                    acc -= ak * y[i - k - 1];
                }
            }
            y[i] = acc;
        }
        y
    }

    #[test]
    fn fast_filter_loops_give_the_reference_bits() {
        let v: Vec<f64> = (0..700)
            .map(|i| ((i * 7919) % 101) as f64 / 7.0 - 6.0)
            .collect();
        let orders = [
            lad(),
            ArxFilter::new(vec![-1.2, 0.5, -0.1], vec![0.3]),
            ArxFilter::new(vec![-0.9], vec![0.1, 0.2, 0.05]),
            ArxFilter::new(vec![], vec![1.0]),
        ];
        for g in &orders {
            for len in [0, 1, 2, 3, 700] {
                let v = &v[..len];
                let bits = |x: Vec<f64>| x.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(g.apply(v)),
                    bits(reference_apply(g, v)),
                    "{g:?} n={len}"
                );
                let rev: Vec<f64> = v.iter().rev().copied().collect();
                let mut t = reference_apply(g, &rev);
                t.reverse();
                assert_eq!(bits(g.apply_transpose(v)), bits(t), "{g:?} n={len}");
            }
        }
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
