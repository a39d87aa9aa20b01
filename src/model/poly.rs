//! 5th-order polynomial IRC (the PPOILC baseline of docs/METHOD.md) and its numerical
//! inverse on the monotone branch.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// w = Σ_k c_k·x^k with x = u/u_scale, fitted on [0, u_scale]. The monotone branch
/// [branch_lo_us, branch_hi_us] runs from the minimum below the maximum to the maximum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolyIrc {
    pub coef: Vec<f64>,
    pub u_scale: f64,
    pub branch_lo_us: f64,
    pub branch_hi_us: f64,
}

pub const POLY_DEGREE: usize = 5;
const GRID: usize = 2001;

impl PolyIrc {
    /// Identity-like start: w = alpha·u.
    pub fn linear(alpha: f64, u_scale: f64) -> Self {
        let mut coef = vec![0.0; POLY_DEGREE + 1];
        coef[1] = alpha * u_scale;
        let mut p = Self {
            coef,
            u_scale,
            branch_lo_us: 0.0,
            branch_hi_us: u_scale,
        };
        p.find_branch();
        p
    }

    /// Least-squares fit on (u, w) sequence pairs.
    pub fn fit(pairs: &[(&[f64], &[f64])], u_scale: f64) -> Option<Self> {
        let p = POLY_DEGREE + 1;
        let mut ata = vec![0.0; p * p];
        let mut atb = vec![0.0; p];
        let mut phi = vec![0.0; p];
        for (u, w) in pairs {
            for (&uk, &wk) in u.iter().zip(w.iter()) {
                let x = uk / u_scale;
                let mut v = 1.0;
                for f in phi.iter_mut() {
                    *f = v;
                    v *= x;
                }
                for i in 0..p {
                    atb[i] += phi[i] * wk;
                    for j in 0..p {
                        ata[i * p + j] += phi[i] * phi[j];
                    }
                }
            }
        }
        let mut m = DMatrix::from_row_slice(p, p, &ata);
        for i in 0..p {
            m[(i, i)] += 1e-10 * (1.0 + ata[i * p + i]);
        }
        let c = m.cholesky()?.solve(&DVector::from_column_slice(&atb));
        let mut poly = Self {
            coef: c.iter().copied().collect(),
            u_scale,
            branch_lo_us: 0.0,
            branch_hi_us: u_scale,
        };
        poly.find_branch();
        Some(poly)
    }

    /// Recompute the monotone branch after the coefficients changed.
    pub fn refresh_branch(&mut self) {
        self.find_branch();
    }

    fn find_branch(&mut self) {
        let vals: Vec<f64> = (0..GRID)
            .map(|i| self.eval_x(i as f64 / (GRID - 1) as f64))
            .collect();
        let hi = (0..GRID)
            .max_by(|&a, &b| vals[a].total_cmp(&vals[b]))
            .unwrap_or(GRID - 1);
        let lo = (0..=hi)
            .min_by(|&a, &b| vals[a].total_cmp(&vals[b]))
            .unwrap_or(0);
        self.branch_lo_us = lo as f64 / (GRID - 1) as f64 * self.u_scale;
        self.branch_hi_us = hi as f64 / (GRID - 1) as f64 * self.u_scale;
    }

    fn eval_x(&self, x: f64) -> f64 {
        self.coef.iter().rev().fold(0.0, |acc, c| acc * x + c)
    }

    /// w for one pulse width (µs).
    pub fn eval(&self, u_us: f64) -> f64 {
        self.eval_x(u_us / self.u_scale)
    }

    pub fn run(&self, u_us: &[f64]) -> Vec<f64> {
        u_us.iter().map(|&u| self.eval(u)).collect()
    }

    /// u (µs) on the monotone branch with f(u) = p, by bisection; p outside the branch's
    /// range is clamped to its ends. Where the branch is flat the smallest u is returned.
    pub fn inverse(&self, p: f64) -> f64 {
        let (lo, hi) = (self.branch_lo_us, self.branch_hi_us);
        let (flo, fhi) = (self.eval(lo), self.eval(hi));
        if !p.is_finite() || p <= flo {
            return lo;
        }
        if p >= fhi {
            return hi;
        }
        // Running maximum makes the branch monotone even with numerical wiggles.
        let (mut a, mut b) = (lo, hi);
        for _ in 0..60 {
            let m = 0.5 * (a + b);
            if self.eval(m) >= p {
                b = m;
            } else {
                a = m;
            }
        }
        b
    }

    pub fn inverse_seq(&self, p: &[f64]) -> Vec<f64> {
        p.iter().map(|&v| self.inverse(v)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_and_inverts_a_sigmoid() {
        let u: Vec<f64> = (0..=600).map(|i| i as f64).collect();
        let w: Vec<f64> = u
            .iter()
            .map(|&x| 1.2 / (1.0 + (-(x - 300.0) / 50.0).exp()))
            .collect();
        let p = PolyIrc::fit(&[(&u, &w)], 600.0).unwrap();
        let fit = p.run(&u);
        assert!(crate::model::mse(&fit, &w) < 2e-3);
        for target in [0.2, 0.6, 1.0] {
            let ui = p.inverse(target);
            assert!((p.eval(ui) - target).abs() < 1e-6, "{target}");
            assert!(ui >= p.branch_lo_us && ui <= p.branch_hi_us);
        }
    }
}
