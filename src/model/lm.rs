//! Levenberg–Marquardt machinery shared by the networks' trainers (docs/METHOD.md):
//! the normal equations JᵀJ, Jᵀe accumulated from Jacobian rows, and the trainlm loop.
//!
//! Two accumulations give bit-identical results: [`NormalAccumulator`] takes rows one at
//! a time (many signals in parallel, one accumulator each), [`normal_equations_of_rows`]
//! takes a stored Jacobian and spreads its blocks over the threads (one long trial, the
//! between-iteration update). Both form JᵀJ per block of [`BLOCK_ROWS`] rows with the
//! same product and add the blocks, Jᵀe and the SSE in row order.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Counts the work of a pretraining as it happens (LM epochs here, the rest in
/// [`crate::model::pretrain_progress`]). Not part of a configuration (never serialised,
/// always equal), so cached models keep their names.
#[derive(Clone, Default)]
pub struct EpochHook(pub Option<std::sync::Arc<crate::model::pretrain_progress::Counters>>);

impl std::fmt::Debug for EpochHook {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "EpochHook(set)"
        } else {
            "EpochHook(none)"
        })
    }
}

impl PartialEq for EpochHook {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Levenberg–Marquardt options (defaults as MATLAB `trainlm`, fewer epochs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LmOptions {
    pub max_epochs: usize,
    /// Stop after this many epochs without validation improvement.
    pub max_fail: usize,
    pub mu: f64,
    pub mu_dec: f64,
    pub mu_inc: f64,
    pub mu_max: f64,
    pub min_grad: f64,
    #[serde(skip)]
    pub on_epoch: EpochHook,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_epochs: 100,
            max_fail: 6,
            mu: 1e-3,
            mu_dec: 0.1,
            mu_inc: 10.0,
            mu_max: 1e10,
            min_grad: 1e-9,
            on_epoch: EpochHook::default(),
        }
    }
}

/// Rows per block of the JᵀJ product.
pub(crate) const BLOCK_ROWS: usize = 64;

/// (JᵀJ row-major, Jᵀe, SSE).
pub(crate) type NormalEquations = (Vec<f64>, Vec<f64>, f64);

/// bᵀ·b of a block of rows into `out` (np × np, row-major), overwriting it. Row r, column j
/// of the block is at `data[r·row_stride + j·col_stride]`.
fn block_gram(
    np: usize,
    rows: usize,
    data: &[f64],
    row_stride: usize,
    col_stride: usize,
    beta: f64,
    out: &mut [f64],
) {
    debug_assert!(rows == 0 || (rows - 1) * row_stride + (np - 1) * col_stride < data.len());
    debug_assert!(out.len() >= np * np);
    if rows == 0 {
        return;
    }
    // SAFETY: every element the strides address lies inside `data` (asserted above for
    // debug builds, guaranteed by the callers' layouts); `data` is only read and `out`
    // is a distinct, np × np row-major buffer.
    unsafe {
        matrixmultiply::dgemm(
            np,
            rows,
            np,
            1.0,
            data.as_ptr(),
            col_stride as isize,
            row_stride as isize,
            data.as_ptr(),
            row_stride as isize,
            col_stride as isize,
            beta,
            out.as_mut_ptr(),
            np as isize,
            1,
        );
    }
}

/// A stored Jacobian: `n` rows of `np` entries, row r, column j at
/// `data[r·row_stride + j·col_stride]` (row-major: (np, 1); column-major: (1, n)).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rows<'a> {
    pub data: &'a [f64],
    pub n: usize,
    pub np: usize,
    pub row_stride: usize,
    pub col_stride: usize,
}

/// The normal equations of a stored Jacobian with residuals `e` (one per row), the
/// blocks' products in parallel; bit-identical to feeding the rows one by one through
/// a [`NormalAccumulator`].
pub(crate) fn normal_equations_of_rows(j: Rows<'_>, e: &[f64]) -> NormalEquations {
    let np = j.np;
    let n = j.n.min(e.len());
    let blocks: Vec<Vec<f64>> = (0..n.div_ceil(BLOCK_ROWS))
        .into_par_iter()
        .map(|b| {
            let r0 = b * BLOCK_ROWS;
            let mut out = vec![0.0; np * np];
            block_gram(
                np,
                (n - r0).min(BLOCK_ROWS),
                &j.data[r0 * j.row_stride..],
                j.row_stride,
                j.col_stride,
                0.0,
                &mut out,
            );
            out
        })
        .collect();
    // The accumulator adds each block's product to JᵀJ (C ← C + BᵀB, one rounding per
    // entry); adding the stored products in block order rounds the same way.
    let mut jtj = vec![0.0; np * np];
    for b in blocks {
        jtj.iter_mut().zip(b).for_each(|(a, p)| *a += p);
    }
    let jte: Vec<f64> = (0..np)
        .into_par_iter()
        .map(|c| {
            let mut acc = 0.0;
            for (r, e) in e[..n].iter().enumerate() {
                acc += j.data[r * j.row_stride + c * j.col_stride] * e;
            }
            acc
        })
        .collect();
    let mut sse = 0.0;
    for e in &e[..n] {
        sse += e * e;
    }
    (jtj, jte, sse)
}

/// Accumulates JᵀJ, Jᵀe and the SSE row by row. JᵀJ is formed per block of
/// [`BLOCK_ROWS`] rows by one matrix product instead of a rank-1 update per row (the
/// hot path of every LM epoch); the order of operations is fixed by the row order.
pub(crate) struct NormalAccumulator {
    np: usize,
    block: Vec<f64>,
    rows: usize,
    jtj: Vec<f64>,
    jte: Vec<f64>,
    sse: f64,
}

impl NormalAccumulator {
    pub(crate) fn new(np: usize) -> Self {
        Self {
            np,
            block: vec![0.0; np * BLOCK_ROWS],
            rows: 0,
            jtj: vec![0.0; np * np],
            jte: vec![0.0; np],
            sse: 0.0,
        }
    }

    /// The slot for the next row of J (overwrite every entry, then [`Self::commit`]).
    #[inline]
    pub(crate) fn row(&mut self) -> &mut [f64] {
        let np = self.np;
        &mut self.block[self.rows * np..(self.rows + 1) * np]
    }

    /// Take the row just written with its residual e.
    #[inline]
    pub(crate) fn commit(&mut self, e: f64) {
        let np = self.np;
        let row = &self.block[self.rows * np..(self.rows + 1) * np];
        for (j, r) in self.jte.iter_mut().zip(row) {
            *j += r * e;
        }
        self.sse += e * e;
        self.rows += 1;
        if self.rows == BLOCK_ROWS {
            self.flush();
        }
    }

    fn flush(&mut self) {
        if self.rows == 0 {
            return;
        }
        let np = self.np;
        // jtj (np × np, row-major) += Bᵀ·B with B the rows × np block (row-major).
        block_gram(np, self.rows, &self.block, np, 1, 1.0, &mut self.jtj);
        self.rows = 0;
    }

    pub(crate) fn finish(mut self) -> NormalEquations {
        self.flush();
        (self.jtj, self.jte, self.sse)
    }
}

/// Sum per-chunk (JᵀJ, Jᵀe, SSE) in chunk order.
pub(crate) fn sum_normal_equations(
    parts: Vec<(Vec<f64>, Vec<f64>, f64)>,
    np: usize,
) -> (Vec<f64>, Vec<f64>, f64) {
    parts.into_iter().fold(
        (vec![0.0; np * np], vec![0.0; np], 0.0),
        |(mut a, mut b, s1), (c, d, s2)| {
            a.iter_mut().zip(c).for_each(|(x, y)| *x += y);
            b.iter_mut().zip(d).for_each(|(x, y)| *x += y);
            (a, b, s1 + s2)
        },
    )
}

/// Generic LM loop (trainlm): returns (train SSE, val SSE, epochs, best epoch, reason).
pub(crate) fn lm_loop<N, C, V>(
    p: &mut Vec<f64>,
    normal: N,
    cost: C,
    val_cost: Option<V>,
    anchor: Option<(&[f64], f64)>,
    opts: &LmOptions,
) -> (f64, Option<f64>, usize, usize, String)
where
    N: Fn(&[f64]) -> (Vec<f64>, Vec<f64>, f64),
    C: Fn(&[f64]) -> f64,
    V: Fn(&[f64]) -> f64,
{
    let np = p.len();
    let reg = |p: &[f64]| -> f64 {
        match anchor {
            Some((a, rho)) => rho * p.iter().zip(a).map(|(x, y)| (x - y).powi(2)).sum::<f64>(),
            None => 0.0,
        }
    };
    let mut mu = opts.mu;
    let mut best_p = p.clone();
    let mut best_val = val_cost.as_ref().map(|v| v(p));
    let mut best_epoch = 0;
    let mut fails = 0;
    let mut epochs = 0;
    let mut stop = "max_epochs".to_string();
    let mut cur = f64::NAN;
    for epoch in 1..=opts.max_epochs {
        epochs = epoch;
        if let Some(c) = &opts.on_epoch.0 {
            c.epoch();
        }
        let (mut jtj, mut jte, sse) = normal(p);
        if let Some((a, rho)) = anchor {
            for i in 0..np {
                jtj[i * np + i] += rho;
                jte[i] -= rho * (p[i] - a[i]);
            }
        }
        cur = sse + reg(p);
        let grad = jte.iter().map(|v| v * v).sum::<f64>().sqrt();
        if grad < opts.min_grad {
            stop = "min_grad".into();
            break;
        }
        let mut accepted = false;
        while mu <= opts.mu_max {
            let mut m = DMatrix::from_row_slice(np, np, &jtj);
            for i in 0..np {
                m[(i, i)] += mu;
            }
            if let Some(ch) = m.cholesky() {
                let d = ch.solve(&DVector::from_column_slice(&jte));
                let trial: Vec<f64> = p.iter().zip(d.iter()).map(|(a, b)| a + b).collect();
                let c = cost(&trial) + reg(&trial);
                if c.is_finite() && c < cur {
                    *p = trial;
                    cur = c;
                    mu *= opts.mu_dec;
                    accepted = true;
                    break;
                }
            }
            mu *= opts.mu_inc;
        }
        if !accepted {
            stop = "mu_max".into();
            break;
        }
        match (&val_cost, best_val) {
            (Some(v), Some(bv)) => {
                let vc = v(p);
                if vc < bv {
                    best_val = Some(vc);
                    best_p = p.clone();
                    best_epoch = epoch;
                    fails = 0;
                } else {
                    fails += 1;
                    if fails >= opts.max_fail {
                        stop = "validation".into();
                        break;
                    }
                }
            }
            _ => {
                best_p = p.clone();
                best_epoch = epoch;
            }
        }
    }
    if val_cost.is_some() {
        *p = best_p;
        cur = cost(p);
    } else if cur.is_nan() {
        cur = cost(p);
    } else {
        cur -= reg(p);
    }
    (cur, best_val, epochs, best_epoch, stop)
}
#[cfg(test)]
mod tests {
    use super::*;

    fn rows(n: usize, np: usize) -> (Vec<f64>, Vec<f64>) {
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let j: Vec<f64> = (0..n * np).map(|_| next() * 3.0).collect();
        let e: Vec<f64> = (0..n).map(|_| next()).collect();
        (j, e)
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The stored-Jacobian path rounds exactly as the row-by-row accumulator, in either
    /// layout and with a partial last block, so switching between them cannot change a
    /// trained network.
    #[test]
    fn stored_rows_give_the_accumulators_bits() {
        let (n, np) = (64 * 5 + 37, 37);
        let (j, e) = rows(n, np);
        let mut acc = NormalAccumulator::new(np);
        for (r, er) in e.iter().enumerate() {
            acc.row().copy_from_slice(&j[r * np..(r + 1) * np]);
            acc.commit(*er);
        }
        let (a_jtj, a_jte, a_sse) = acc.finish();
        let row_major = Rows {
            data: &j,
            n,
            np,
            row_stride: np,
            col_stride: 1,
        };
        let (jtj, jte, sse) = normal_equations_of_rows(row_major, &e);
        assert_eq!(bits(&jtj), bits(&a_jtj));
        assert_eq!(bits(&jte), bits(&a_jte));
        assert_eq!(sse.to_bits(), a_sse.to_bits());
        let col: Vec<f64> = (0..np)
            .flat_map(|c| (0..n).map(move |r| (r, c)))
            .map(|(r, c)| j[r * np + c])
            .collect();
        let col_major = Rows {
            data: &col,
            n,
            np,
            row_stride: 1,
            col_stride: n,
        };
        let (jtj, jte, _) = normal_equations_of_rows(col_major, &e);
        assert_eq!(bits(&jtj), bits(&a_jtj));
        assert_eq!(bits(&jte), bits(&a_jte));
    }
}
