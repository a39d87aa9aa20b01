//! Linear activation dynamics (LAD): SISO ARX of docs/METHOD.md,
//! y(t) = −Σ a_i·y(t−i) + Σ_{j≥1} b_j·w(t−j) (relative degree 1, zero initial state).
//!
//! Sequences follow docs/METHOD.md: `w[k]` is w(k) for k = 0..N−1 and `y[k]` is y(k+1).

use nalgebra::{Complex, DMatrix, DVector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// ARX coefficients: `a = [a1, a2, …]`, `b = [b1, b2, …]` (b1 multiplies w(t−1)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lad {
    pub a: Vec<f64>,
    pub b: Vec<f64>,
}

/// Result of [`Lad::fit`]: the plain LS estimate and the refined one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LadFit {
    /// Final (output-error refined) estimate.
    pub lad: Lad,
    /// The paper's least-squares estimate (first estimate).
    pub ls: Lad,
    /// Free-run simulation MSE of the LS and the refined estimate on the fit data.
    pub oe_mse_ls: f64,
    pub oe_mse: f64,
    pub oe_iterations: usize,
    /// Whether the refined poles are a stable, (near-)critically damped pair.
    pub plausible: bool,
    /// Whether the critically damped parametrisation had to be used.
    pub constrained: bool,
}

/// State-space form x(t+1) = A x(t) + B w(t), y(t) = C x(t) (observer canonical).
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
    pub c: DVector<f64>,
}

impl Lad {
    pub fn new(a: Vec<f64>, b: Vec<f64>) -> Self {
        Self { a, b }
    }

    /// Critically damped second order with double pole `p` and unit DC gain,
    /// split evenly over b1, b2.
    pub fn critically_damped(p: f64) -> Self {
        let g = (1.0 - p) * (1.0 - p);
        Self::new(vec![-2.0 * p, p * p], vec![0.5 * g, 0.5 * g])
    }

    pub fn order(&self) -> usize {
        self.a.len().max(self.b.len())
    }

    /// Free-run response y(1..N) to w(0..N−1) from zero initial state.
    pub fn simulate(&self, w: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; w.len()];
        self.simulate_into(w, &mut y);
        y
    }

    /// Gᵀ·v into `out` without allocating: the 2nd-order filter run backwards in time.
    pub fn simulate_adjoint_into(&self, v: &[f64], out: &mut [f64]) {
        let n = v.len().min(out.len());
        if self.a.len() == 2 && self.b.len() == 2 {
            let (a1, a2, b1, b2) = (self.a[0], self.a[1], self.b[0], self.b[1]);
            let (mut y1, mut y2, mut w1) = (0.0, 0.0, 0.0);
            for k in (0..n).rev() {
                let o = -a1 * y1 - a2 * y2 + b1 * v[k] + b2 * w1;
                out[k] = o;
                y2 = y1;
                y1 = o;
                w1 = v[k];
            }
            return;
        }
        out[..n].copy_from_slice(&self.simulate_adjoint(&v[..n]));
    }

    /// [`Lad::simulate`] into `y` (same length as `w`).
    pub fn simulate_into(&self, w: &[f64], y: &mut [f64]) {
        let n = w.len().min(y.len());
        if self.a.len() == 2 && self.b.len() == 2 {
            let (a1, a2, b1, b2) = (self.a[0], self.a[1], self.b[0], self.b[1]);
            let (mut y1, mut y2, mut w1) = (0.0, 0.0, 0.0);
            for k in 0..n {
                // y(k+1) = −a1 y(k) − a2 y(k−1) + b1 w(k) + b2 w(k−1)
                let v = -a1 * y1 - a2 * y2 + b1 * w[k] + b2 * w1;
                y[k] = v;
                y2 = y1;
                y1 = v;
                w1 = w[k];
            }
            return;
        }
        for k in 0..n {
            let mut v = 0.0;
            for (i, ai) in self.a.iter().enumerate() {
                // y(k+1−(i+1)) = y(k−i) = y[k−i−1]
                if k > i {
                    v -= ai * y[k - i - 1];
                }
            }
            for (j, bj) in self.b.iter().enumerate() {
                if k >= j {
                    v += bj * w[k - j];
                }
            }
            y[k] = v;
        }
    }

    /// Gᵀ·v: the anti-causal (time-reversed) filter of the lifted model.
    pub fn simulate_adjoint(&self, v: &[f64]) -> Vec<f64> {
        let r: Vec<f64> = v.iter().rev().copied().collect();
        let mut out = self.simulate(&r);
        out.reverse();
        out
    }

    /// Markov parameters CB, CAB, CA²B, … (the first column of G_e).
    pub fn markov(&self, n: usize) -> Vec<f64> {
        let mut d = vec![0.0; n];
        if n > 0 {
            d[0] = 1.0;
        }
        self.simulate(&d)
    }

    /// Observer canonical state space: A[i][0] = −a_{i+1}, A[i][i+1] = 1, B = b, C = e₁.
    pub fn state_space(&self) -> StateSpace {
        let n = self.order();
        let mut a = DMatrix::zeros(n, n);
        for i in 0..n {
            a[(i, 0)] = -self.a.get(i).copied().unwrap_or(0.0);
            if i + 1 < n {
                a[(i, i + 1)] = 1.0;
            }
        }
        let b = DVector::from_fn(n, |i, _| self.b.get(i).copied().unwrap_or(0.0));
        let mut c = DVector::zeros(n);
        if n > 0 {
            c[0] = 1.0;
        }
        StateSpace { a, b, c }
    }

    /// Poles (roots of z^n + a1 z^(n−1) + … + a_n).
    pub fn poles(&self) -> Vec<Complex<f64>> {
        if self.a.is_empty() {
            return vec![];
        }
        if self.a.len() == 2 {
            let (a1, a2) = (self.a[0], self.a[1]);
            let disc = a1 * a1 - 4.0 * a2;
            return if disc >= 0.0 {
                let s = disc.sqrt();
                vec![
                    Complex::new((-a1 + s) / 2.0, 0.0),
                    Complex::new((-a1 - s) / 2.0, 0.0),
                ]
            } else {
                let s = (-disc).sqrt();
                vec![
                    Complex::new(-a1 / 2.0, s / 2.0),
                    Complex::new(-a1 / 2.0, -s / 2.0),
                ]
            };
        }
        let ss = self.state_space();
        ss.a.complex_eigenvalues().iter().copied().collect()
    }

    /// Steady-state gain Σb / (1 + Σa).
    pub fn dc_gain(&self) -> f64 {
        self.b.iter().sum::<f64>() / (1.0 + self.a.iter().sum::<f64>())
    }

    /// Stable (all poles strictly inside the unit circle).
    pub fn is_stable(&self) -> bool {
        self.poles().iter().all(|p| p.norm() < 1.0)
    }

    /// A stable pair of positive real (or nearly real, damping ratio ≥ 0.6) poles:
    /// what a critically damped continuous second order looks like at 100 Hz.
    pub fn is_plausible(&self) -> bool {
        let poles = self.poles();
        poles.len() == 2
            && self.dc_gain() > 0.0
            && poles.iter().all(|p| {
                let r = p.norm();
                if !(r < 0.9995 && r > 0.3 && p.re > 0.0) {
                    return false;
                }
                // z = e^{sTs}: ζ = −Re(s)/|s| with s = ln z.
                let s = Complex::new(r.ln(), p.im.atan2(p.re));
                -s.re / s.norm() >= 0.6
            })
    }

    /// The same dynamics with unit DC gain, and the factor that was divided out
    /// (multiply the input by it to keep the output unchanged).
    pub fn with_unit_dc_gain(&self) -> (Lad, f64) {
        let g = self.dc_gain();
        let b = self.b.iter().map(|x| x / g).collect();
        (Lad::new(self.a.clone(), b), g)
    }

    /// Plain least squares on the ARX equation error (the paper's estimate), second
    /// order, over all `(w, y)` pairs.
    pub fn fit_ls(data: &[(&[f64], &[f64])]) -> Option<Lad> {
        const P: usize = 4;
        let (ata, atb) = data
            .par_iter()
            .map(|(w, y)| {
                let (mut ata, mut atb) = ([0.0f64; P * P], [0.0f64; P]);
                let n = w.len().min(y.len());
                let (mut y1, mut y2, mut w1) = (0.0, 0.0, 0.0);
                for k in 0..n {
                    let phi = [-y1, -y2, w[k], w1];
                    for i in 0..P {
                        for j in i..P {
                            ata[i * P + j] += phi[i] * phi[j];
                        }
                        atb[i] += phi[i] * y[k];
                    }
                    y2 = y1;
                    y1 = y[k];
                    w1 = w[k];
                }
                (ata, atb)
            })
            .collect::<Vec<_>>()
            .into_iter()
            .fold(([0.0; P * P], [0.0; P]), |(mut a, mut b), (c, d)| {
                for i in 0..P * P {
                    a[i] += c[i];
                }
                for i in 0..P {
                    b[i] += d[i];
                }
                (a, b)
            });
        let m = DMatrix::from_fn(P, P, |i, j| {
            if i <= j {
                ata[i * P + j]
            } else {
                ata[j * P + i]
            }
        });
        let x = m.lu().solve(&DVector::from_column_slice(&atb))?;
        if x.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some(Lad::new(vec![x[0], x[1]], vec![x[2], x[3]]))
    }

    /// Free-run simulation MSE over the data.
    pub fn oe_mse(&self, data: &[(&[f64], &[f64])]) -> f64 {
        let (s, n) = data
            .par_iter()
            .map(|(w, y)| {
                let yh = self.simulate(w);
                let s: f64 = yh.iter().zip(y.iter()).map(|(a, b)| (a - b).powi(2)).sum();
                (s, yh.len().min(y.len()))
            })
            .collect::<Vec<_>>()
            .into_iter()
            .fold((0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        if n == 0 { 0.0 } else { s / n as f64 }
    }

    /// LS first, then an output-error (free-run simulation error) Levenberg–Marquardt
    /// refinement; if the unconstrained refinement is not a plausible pair, a critically
    /// damped parametrisation (double pole p, b1, b2) is fitted instead.
    pub fn fit(data: &[(&[f64], &[f64])]) -> Option<LadFit> {
        let ls = Lad::fit_ls(data)?;
        let oe_mse_ls = if ls.is_stable() {
            ls.oe_mse(data)
        } else {
            f64::INFINITY
        };
        let start = if ls.is_plausible() {
            ls.clone()
        } else {
            // Critically damped start with the LS pole magnitude, DC gain from the data.
            let p = ls
                .poles()
                .iter()
                .map(|p| p.norm())
                .fold(0.0f64, f64::max)
                .clamp(0.8, 0.99);
            let mut l = Lad::critically_damped(p);
            let g = if ls.dc_gain().is_finite() && ls.dc_gain() > 0.0 {
                ls.dc_gain()
            } else {
                1.0
            };
            l.b.iter_mut().for_each(|b| *b *= g);
            l
        };
        let free = |t: &[f64]| Lad::new(vec![t[0], t[1]], vec![t[2], t[3]]);
        let (un, it1) = oe_lm(
            data,
            vec![start.a[0], start.a[1], start.b[0], start.b[1]],
            &free,
            40,
        );
        let un = free(&un);
        if un.is_plausible() {
            let m = un.oe_mse(data);
            return Some(LadFit {
                lad: un,
                ls,
                oe_mse_ls,
                oe_mse: m,
                oe_iterations: it1,
                plausible: true,
                constrained: false,
            });
        }
        let crit = |t: &[f64]| Lad::new(vec![-2.0 * t[0], t[0] * t[0]], vec![t[1], t[2]]);
        let p0 = start
            .poles()
            .iter()
            .map(|p| p.norm())
            .fold(0.0f64, f64::max);
        let p0 = p0.clamp(0.8, 0.99);
        let g = start.dc_gain() * (1.0 - p0).powi(2);
        let (c, it2) = oe_lm(data, vec![p0, 0.5 * g, 0.5 * g], &crit, 40);
        let c = crit(&c);
        let m = c.oe_mse(data);
        Some(LadFit {
            plausible: c.is_plausible(),
            lad: c,
            ls,
            oe_mse_ls,
            oe_mse: m,
            oe_iterations: it1 + it2,
            constrained: true,
        })
    }

    /// Stable regularized inverse: ŵ = argmin ‖G w − y‖² + λ‖Δw‖², solved by conjugate
    /// gradients with G and Gᵀ applied as causal / anti-causal O(N) filters.
    pub fn inverse(&self, y: &[f64], lambda: f64) -> Vec<f64> {
        self.inverse_with(y, lambda, None, 400)
    }

    /// [`Lad::inverse`] with a warm start and an iteration cap.
    pub fn inverse_with(
        &self,
        y: &[f64],
        lambda: f64,
        w0: Option<&[f64]>,
        max_iter: usize,
    ) -> Vec<f64> {
        let n = y.len();
        // Buffers reused by every CG iteration (the operator is two O(N) filters).
        let mut gv = vec![0.0; n];
        let op = |v: &[f64], gv: &mut [f64], out: &mut [f64]| {
            self.simulate_into(v, gv);
            self.simulate_adjoint_into(gv, out);
            for j in 0..n {
                let mut d = 0.0;
                if j >= 1 {
                    d += v[j] - v[j - 1];
                }
                if j + 1 < n {
                    d -= v[j + 1] - v[j];
                }
                out[j] += lambda * d + 1e-12 * v[j];
            }
        };
        let mut rhs = vec![0.0; n];
        self.simulate_adjoint_into(y, &mut rhs);
        let mut x = match w0 {
            Some(w) if w.len() == n => w.to_vec(),
            _ => vec![0.0; n],
        };
        let mut ap = vec![0.0; n];
        op(&x, &mut gv, &mut ap);
        let mut r: Vec<f64> = rhs.iter().zip(&ap).map(|(b, a)| b - a).collect();
        let mut p = r.clone();
        let mut rr: f64 = r.iter().map(|v| v * v).sum();
        let bnorm: f64 = rhs.iter().map(|v| v * v).sum::<f64>().max(1e-300);
        for _ in 0..max_iter {
            if rr <= 1e-16 * bnorm {
                break;
            }
            op(&p, &mut gv, &mut ap);
            let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
            if pap <= 0.0 {
                break;
            }
            let alpha = rr / pap;
            for i in 0..n {
                x[i] += alpha * p[i];
                r[i] -= alpha * ap[i];
            }
            let rr_new: f64 = r.iter().map(|v| v * v).sum();
            let beta = rr_new / rr;
            rr = rr_new;
            for i in 0..n {
                p[i] = r[i] + beta * p[i];
            }
        }
        x
    }
}

/// Free-run SSE of a 2nd-order LAD `[a1, a2, b1, b2]` over the data, without allocating
/// (pairs summed in order).
fn sse2(c: [f64; 4], data: &[(&[f64], &[f64])]) -> f64 {
    let [a1, a2, b1, b2] = c;
    data.par_iter()
        .map(|(w, y)| {
            let (mut y1, mut y2, mut w1, mut s) = (0.0, 0.0, 0.0, 0.0);
            for k in 0..w.len().min(y.len()) {
                let v = -a1 * y1 - a2 * y2 + b1 * w[k] + b2 * w1;
                let e = y[k] - v;
                s += e * e;
                y2 = y1;
                y1 = v;
                w1 = w[k];
            }
            s
        })
        .collect::<Vec<f64>>()
        .iter()
        .sum()
}

/// Normal equations in the coefficients `[a1, a2, b1, b2]` of the free-run error, with
/// the exact output sensitivities (four filters run alongside the simulation).
fn normal2(c: [f64; 4], data: &[(&[f64], &[f64])]) -> ([f64; 16], [f64; 4]) {
    let [a1, a2, b1, b2] = c;
    data.par_iter()
        .map(|(w, y)| {
            let (mut jtj, mut jte) = ([0.0f64; 16], [0.0f64; 4]);
            let (mut y1, mut y2, mut w1) = (0.0, 0.0, 0.0);
            let (mut s1, mut s2) = ([0.0f64; 4], [0.0f64; 4]);
            for k in 0..w.len().min(y.len()) {
                let v = -a1 * y1 - a2 * y2 + b1 * w[k] + b2 * w1;
                let direct = [-y1, -y2, w[k], w1];
                let mut row = [0.0; 4];
                for i in 0..4 {
                    row[i] = direct[i] - a1 * s1[i] - a2 * s2[i];
                }
                s2 = s1;
                s1 = row;
                let e = y[k] - v;
                for i in 0..4 {
                    jte[i] += row[i] * e;
                    for j in 0..4 {
                        jtj[i * 4 + j] += row[i] * row[j];
                    }
                }
                y2 = y1;
                y1 = v;
                w1 = w[k];
            }
            (jtj, jte)
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold(([0.0; 16], [0.0; 4]), |(mut a, mut b), (c, d)| {
            a.iter_mut().zip(c).for_each(|(x, y)| *x += y);
            b.iter_mut().zip(d).for_each(|(x, y)| *x += y);
            (a, b)
        })
}

fn coefficients(l: &Lad) -> [f64; 4] {
    [l.a[0], l.a[1], l.b[0], l.b[1]]
}

/// Levenberg–Marquardt on the free-run simulation error for a parametrised 2nd-order
/// LAD: exact sensitivities in the coefficients, chained through the (numerically
/// differentiated, four-number) map θ → coefficients. Returns the parameters and the
/// number of accepted steps.
fn oe_lm(
    data: &[(&[f64], &[f64])],
    mut theta: Vec<f64>,
    to_lad: &(dyn Fn(&[f64]) -> Lad + Sync),
    max_iter: usize,
) -> (Vec<f64>, usize) {
    let p = theta.len();
    let cost = |t: &[f64]| -> f64 {
        let l = to_lad(t);
        if !l.is_stable() {
            return f64::INFINITY;
        }
        sse2(coefficients(&l), data)
    };
    let mut c = cost(&theta);
    if !c.is_finite() {
        return (theta, 0);
    }
    let mut mu = 1e-3;
    let mut accepted = 0;
    for _ in 0..max_iter {
        let base = coefficients(&to_lad(&theta));
        // D = ∂(a1, a2, b1, b2)/∂θ (4 × p, row-major).
        let mut dmap = vec![0.0; 4 * p];
        for i in 0..p {
            let h = 1e-7 * theta[i].abs().max(1e-3);
            let mut t = theta.clone();
            t[i] += h;
            let ci = coefficients(&to_lad(&t));
            for r in 0..4 {
                dmap[r * p + i] = (ci[r] - base[r]) / h;
            }
        }
        let (sts, ste) = normal2(base, data);
        let mut jtj = vec![0.0; p * p];
        let mut jte = vec![0.0; p];
        for i in 0..p {
            for r in 0..4 {
                jte[i] += dmap[r * p + i] * ste[r];
            }
            for j in 0..p {
                let mut v = 0.0;
                for r in 0..4 {
                    for q in 0..4 {
                        v += dmap[r * p + i] * sts[r * 4 + q] * dmap[q * p + j];
                    }
                }
                jtj[i * p + j] = v;
            }
        }
        let mut improved = false;
        for _ in 0..12 {
            let mut m = DMatrix::from_row_slice(p, p, &jtj);
            for i in 0..p {
                m[(i, i)] += mu * jtj[i * p + i].max(1e-300);
            }
            let Some(d) = m
                .cholesky()
                .map(|ch| ch.solve(&DVector::from_column_slice(&jte)))
            else {
                mu *= 10.0;
                continue;
            };
            let t: Vec<f64> = theta.iter().zip(d.iter()).map(|(a, b)| a + b).collect();
            let ct = cost(&t);
            if ct < c {
                let rel = (c - ct) / c.max(1e-300);
                theta = t;
                c = ct;
                mu = (mu * 0.1).max(1e-12);
                improved = true;
                accepted += 1;
                if rel < 1e-9 {
                    return (theta, accepted);
                }
                break;
            }
            mu *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (theta, accepted)
}

#[cfg(test)]
#[path = "lad_tests.rs"]
mod tests;
