//! The IRC networks of docs/METHOD.md: a tapped delay line of `n_in` inputs
//! x(t), x(t−1), …, `n_hidden` sigmoid (tanh) units, one linear output, trained by
//! Levenberg–Marquardt as MATLAB's `trainlm` (μ adaptation, early stopping on a
//! validation set). JᵀJ and Jᵀe are accumulated per sample in parallel chunks; the
//! Jacobian is never stored.

use super::lad::Lad;
use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Number of tapped-delay inputs of NN1/NN2.
pub const TAPS: usize = 4;
/// Number of hidden units of NN1/NN2.
pub const HIDDEN: usize = 6;

/// A one-hidden-layer tapped-delay network. Parameters are stored flat:
/// for each hidden unit m: η_{0..n_in, m} then β_m; then ω_0..ω_{H−1}; then β_o.
/// Inputs are mapped by (x − in_offset)/in_scale, the output by out_offset + out_scale·o.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mlp {
    pub n_in: usize,
    pub n_hidden: usize,
    pub params: Vec<f64>,
    pub in_offset: f64,
    pub in_scale: f64,
    pub out_offset: f64,
    pub out_scale: f64,
}

/// Training samples in normalized units: `x` holds `n_in` taps per sample.
#[derive(Debug, Clone, Default)]
pub struct Samples {
    pub n_in: usize,
    pub x: Vec<f64>,
    pub t: Vec<f64>,
}

impl Samples {
    pub fn len(&self) -> usize {
        self.t.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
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
        }
    }
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LmReport {
    pub epochs: usize,
    pub best_epoch: usize,
    /// Mean squared error on the training set (training units) at the returned weights.
    pub train_mse: f64,
    pub val_mse: Option<f64>,
    pub stop: String,
}

impl Mlp {
    /// A randomly initialised network (Nguyen–Widrow style), deterministic from `seed`.
    /// `in_range` is the (min, max) of the raw input, `out_mean_sd` the target statistics.
    pub fn new(
        n_in: usize,
        n_hidden: usize,
        in_range: (f64, f64),
        out_mean_sd: (f64, f64),
        seed: u64,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let beta = 0.7 * (n_hidden as f64).powf(1.0 / n_in as f64);
        let mut params = Vec::with_capacity(n_hidden * (n_in + 2) + 1);
        for _ in 0..n_hidden {
            let w: Vec<f64> = (0..n_in).map(|_| rng.random_range(-1.0..1.0)).collect();
            let norm = w.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-9);
            params.extend(w.iter().map(|v| beta * v / norm / n_in as f64));
            params.push(rng.random_range(-beta..beta));
        }
        for _ in 0..n_hidden {
            params.push(rng.random_range(-0.5..0.5));
        }
        params.push(0.0);
        let half = ((in_range.1 - in_range.0) / 2.0).max(1e-9);
        Self {
            n_in,
            n_hidden,
            params,
            in_offset: (in_range.0 + in_range.1) / 2.0,
            in_scale: half,
            out_offset: out_mean_sd.0,
            out_scale: out_mean_sd.1.max(1e-9),
        }
    }

    pub fn n_params(&self) -> usize {
        self.params.len()
    }

    /// Normalized output for normalized taps.
    #[inline]
    fn forward(&self, p: &[f64], x: &[f64]) -> f64 {
        let (ni, nh) = (self.n_in, self.n_hidden);
        let wo = nh * (ni + 1);
        let mut o = p[wo + nh];
        for m in 0..nh {
            let row = &p[m * (ni + 1)..(m + 1) * (ni + 1)];
            let mut z = row[ni];
            for l in 0..ni {
                z += row[l] * x[l];
            }
            o += p[wo + m] * tanh(z);
        }
        o
    }

    /// Normalized output and its gradient with respect to the parameters.
    #[inline]
    fn forward_grad(&self, p: &[f64], x: &[f64], g: &mut [f64]) -> f64 {
        let (ni, nh) = (self.n_in, self.n_hidden);
        let wo = nh * (ni + 1);
        let mut o = p[wo + nh];
        for m in 0..nh {
            let base = m * (ni + 1);
            let mut z = p[base + ni];
            for l in 0..ni {
                z += p[base + l] * x[l];
            }
            let h = tanh(z);
            let om = p[wo + m];
            o += om * h;
            let d = om * (1.0 - h * h);
            for l in 0..ni {
                g[base + l] = d * x[l];
            }
            g[base + ni] = d;
            g[wo + m] = h;
        }
        g[wo + nh] = 1.0;
        o
    }

    /// Normalized taps at time k of a raw sequence (zero before the start).
    #[inline]
    fn taps(&self, seq: &[f64], k: usize, out: &mut [f64]) {
        for (l, o) in out.iter_mut().enumerate().take(self.n_in) {
            let v = if k >= l { seq[k - l] } else { 0.0 };
            *o = (v - self.in_offset) / self.in_scale;
        }
    }

    /// Run the network over a raw sequence (tapped delay line, zero initial taps).
    pub fn run(&self, seq: &[f64]) -> Vec<f64> {
        let mut x = vec![0.0; self.n_in];
        (0..seq.len())
            .map(|k| {
                self.taps(seq, k, &mut x);
                self.out_offset + self.out_scale * self.forward(&self.params, &x)
            })
            .collect()
    }

    /// Training samples from (input, target) sequences; at most `max_samples` drawn
    /// uniformly without replacement (deterministic from `seed`).
    pub fn samples(&self, seqs: &[(&[f64], &[f64])], max_samples: usize, seed: u64) -> Samples {
        let total: usize = seqs.iter().map(|(x, _)| x.len()).sum();
        let keep_prob = if total <= max_samples {
            1.0
        } else {
            max_samples as f64 / total as f64
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut s = Samples {
            n_in: self.n_in,
            x: Vec::with_capacity(max_samples.min(total) * self.n_in + 16),
            t: Vec::with_capacity(max_samples.min(total) + 16),
        };
        let mut taps = vec![0.0; self.n_in];
        for (x, t) in seqs {
            for k in 0..x.len().min(t.len()) {
                if keep_prob < 1.0 && rng.random::<f64>() >= keep_prob {
                    continue;
                }
                self.taps(x, k, &mut taps);
                s.x.extend_from_slice(&taps);
                s.t.push((t[k] - self.out_offset) / self.out_scale);
            }
        }
        s
    }

    fn sse(&self, p: &[f64], s: &Samples) -> f64 {
        let ni = self.n_in;
        s.x.par_chunks(ni * SAMPLE_CHUNK)
            .zip(s.t.par_chunks(SAMPLE_CHUNK))
            .map(|(xs, ts)| {
                ts.iter()
                    .enumerate()
                    .map(|(i, t)| (t - self.forward(p, &xs[i * ni..(i + 1) * ni])).powi(2))
                    .sum::<f64>()
            })
            .collect::<Vec<f64>>()
            .iter()
            .sum()
    }

    /// JᵀJ (full), Jᵀe and SSE over the samples (fixed chunks, summed in order, so
    /// the result does not depend on the thread count).
    fn normal_equations(&self, p: &[f64], s: &Samples) -> (Vec<f64>, Vec<f64>, f64) {
        let np = p.len();
        let ni = self.n_in;
        let parts =
            s.x.par_chunks(ni * SAMPLE_CHUNK)
                .zip(s.t.par_chunks(SAMPLE_CHUNK))
                .map(|(xs, ts)| {
                    let mut acc = NormalAccumulator::new(np);
                    for (i, t) in ts.iter().enumerate() {
                        let o = self.forward_grad(p, &xs[i * ni..(i + 1) * ni], acc.row());
                        acc.commit(t - o);
                    }
                    acc.finish()
                })
                .collect::<Vec<_>>();
        sum_normal_equations(parts, np)
    }

    /// One LM epoch's normal equations on `s` (exposed for benchmarks).
    pub fn lm_epoch_cost(&self, s: &Samples) -> f64 {
        self.normal_equations(&self.params, s).2
    }

    /// Levenberg–Marquardt on the sample targets, early stopping on `val`; with an
    /// `anchor` (weights, ρ) the cost gains ρ‖θ − θ_anchor‖².
    pub fn train_lm(
        &mut self,
        train: &Samples,
        val: Option<&Samples>,
        opts: &LmOptions,
        anchor: Option<(&[f64], f64)>,
    ) -> LmReport {
        let n = train.len().max(1) as f64;
        let nv = val.map(|v| v.len().max(1) as f64).unwrap_or(1.0);
        let mut p = self.params.clone();
        let this = &*self;
        let rep = lm_loop(
            &mut p,
            |p| this.normal_equations(p, train),
            |p| this.sse(p, train),
            val.map(|v| move |p: &[f64]| this.sse(p, v)),
            anchor,
            opts,
        );
        self.params = p;
        LmReport {
            train_mse: rep.0 / n,
            val_mse: rep.1.map(|v| v / nv),
            epochs: rep.2,
            best_epoch: rep.3,
            stop: rep.4,
        }
    }

    /// Output-error training through a fixed LAD: minimise the free-run simulation
    /// error Σ(y − G·NN(u))² over whole trials (sensitivities filtered through G).
    /// Early stopping on `val` trials. Used for the joint refinement and the online update.
    pub fn train_oe(
        &mut self,
        lad: &Lad,
        train: &[(&[f64], &[f64])],
        val: &[(&[f64], &[f64])],
        opts: &LmOptions,
        anchor: Option<(&[f64], f64)>,
    ) -> LmReport {
        let n: usize = train.iter().map(|(u, _)| u.len()).sum();
        let nv: usize = val.iter().map(|(u, _)| u.len()).sum();
        let mut p = self.params.clone();
        let this = self.clone();
        let l2 = Lad2::leading(lad);
        let rep = lm_loop(
            &mut p,
            |p| this.oe_normal_equations(&l2, p, train, false),
            |p| this.oe_sse(lad, p, train),
            if val.is_empty() {
                None
            } else {
                Some(|p: &[f64]| this.oe_sse(lad, p, val))
            },
            anchor,
            opts,
        );
        self.params = p;
        LmReport {
            train_mse: rep.0 / n.max(1) as f64,
            val_mse: rep.1.map(|v| v / nv.max(1) as f64),
            epochs: rep.2,
            best_epoch: rep.3,
            stop: rep.4,
        }
    }

    /// Network output (raw units) at time k of a raw input sequence.
    #[inline]
    fn output_at(&self, p: &[f64], u: &[f64], k: usize, x: &mut [f64]) -> f64 {
        self.taps(u, k, x);
        self.out_offset + self.out_scale * self.forward(p, x)
    }

    /// Free-run SSE of one trial through a 2nd-order LAD, without allocating.
    fn oe_trial_sse(&self, lad: &Lad2, p: &[f64], u: &[f64], y: &[f64]) -> f64 {
        let mut x = [0.0; MAX_TAPS];
        let x = &mut x[..self.n_in];
        let (mut y1, mut y2, mut w1, mut sse) = (0.0, 0.0, 0.0, 0.0);
        for (k, &y_k) in y.iter().enumerate().take(u.len()) {
            let w = self.output_at(p, u, k, x);
            let yh = -lad.a1 * y1 - lad.a2 * y2 + lad.b1 * w + lad.b2 * w1;
            y2 = y1;
            y1 = yh;
            w1 = w;
            let e = y_k - yh;
            sse += e * e;
        }
        sse
    }

    fn oe_sse(&self, lad: &Lad, p: &[f64], trials: &[(&[f64], &[f64])]) -> f64 {
        match Lad2::of(lad) {
            Some(l) => trials
                .par_iter()
                .map(|(u, y)| self.oe_trial_sse(&l, p, u, y))
                .collect::<Vec<f64>>()
                .iter()
                .sum(),
            None => {
                let m = Mlp {
                    params: p.to_vec(),
                    ..self.clone()
                };
                trials
                    .par_iter()
                    .map(|(u, y)| crate::model::mse(&lad.simulate(&m.run(u)), y) * u.len() as f64)
                    .collect::<Vec<f64>>()
                    .iter()
                    .sum()
            }
        }
    }

    /// Normal equations of the output error through the LAD. With `joint`, three LAD
    /// parameters (a1, a2, b1) follow the network's, with b2 = 1 + a1 + a2 − b1 so the
    /// DC gain stays 1 (the network carries the gain: no redundant direction).
    /// Sensitivities are exact: each parameter's ∂w/∂θ filtered through the LAD, plus
    /// the LAD's own regressors for (a1, a2, b1).
    fn oe_normal_equations(
        &self,
        lad: &Lad2,
        p: &[f64],
        trials: &[(&[f64], &[f64])],
        joint: bool,
    ) -> (Vec<f64>, Vec<f64>, f64) {
        let nn = self.n_params();
        let np = if joint { nn + 3 } else { nn };
        let Lad2 { a1, a2, b1, b2 } = *lad;
        let parts = trials
            .par_iter()
            .map(|(u, y)| {
                let mut acc = NormalAccumulator::new(np);
                let mut x = [0.0; MAX_TAPS];
                let x = &mut x[..self.n_in];
                let mut g = vec![0.0; nn];
                // Sensitivity filter states: s(t−1), s(t−2), d(t−1) per parameter.
                let mut s1 = vec![0.0; np];
                let mut s2 = vec![0.0; np];
                let mut d1 = vec![0.0; nn];
                let (mut y1, mut y2, mut w1) = (0.0, 0.0, 0.0);
                for k in 0..u.len().min(y.len()) {
                    self.taps(u, k, x);
                    let o = self.forward_grad(p, x, &mut g);
                    let w = self.out_offset + self.out_scale * o;
                    let yh = -a1 * y1 - a2 * y2 + b1 * w + b2 * w1;
                    let row = acc.row();
                    for i in 0..nn {
                        let d = self.out_scale * g[i];
                        let s = -a1 * s1[i] - a2 * s2[i] + b1 * d + b2 * d1[i];
                        s2[i] = s1[i];
                        s1[i] = s;
                        d1[i] = d;
                        row[i] = s;
                    }
                    if joint {
                        let direct = [w1 - y1, w1 - y2, w - w1];
                        for (j, r) in direct.iter().enumerate() {
                            let i = nn + j;
                            let s = r - a1 * s1[i] - a2 * s2[i];
                            s2[i] = s1[i];
                            s1[i] = s;
                            row[i] = s;
                        }
                    }
                    y2 = y1;
                    y1 = yh;
                    w1 = w;
                    acc.commit(y[k] - yh);
                }
                acc.finish()
            })
            .collect::<Vec<_>>();
        sum_normal_equations(parts, np)
    }

    /// Joint output-error refinement of the network and a 2nd-order LAD (kept at unit
    /// DC gain): Levenberg–Marquardt on the free-run error Σ(y − G·NN(u))² with exact
    /// sensitivities, early stopping on `val`. Removes the bias the inverse-based fit
    /// leaves in the poles. Other LAD orders fall back to [`Self::train_oe`].
    pub fn train_oe_joint(
        &mut self,
        lad: &mut Lad,
        train: &[(&[f64], &[f64])],
        val: &[(&[f64], &[f64])],
        opts: &LmOptions,
    ) -> LmReport {
        let (unit, g) = lad.with_unit_dc_gain();
        if Lad2::of(&unit).is_none() || !g.is_finite() || g <= 0.0 {
            return self.train_oe(lad, train, val, opts, None);
        }
        // Fold the DC gain into the network's output map; the model output is unchanged.
        self.out_offset *= g;
        self.out_scale *= g;
        *lad = unit;
        let nn = self.n_params();
        let n: usize = train.iter().map(|(u, _)| u.len()).sum();
        let nv: usize = val.iter().map(|(u, _)| u.len()).sum();
        let mut p = self.params.clone();
        p.extend([lad.a[0], lad.a[1], lad.b[0]]);
        let this = self.clone();
        let split = |p: &[f64]| -> Option<Lad2> {
            let (a1, a2, b1) = (p[nn], p[nn + 1], p[nn + 2]);
            let l = Lad2 {
                a1,
                a2,
                b1,
                b2: 1.0 + a1 + a2 - b1,
            };
            l.is_stable().then_some(l)
        };
        let cost = |p: &[f64], set: &[(&[f64], &[f64])]| -> f64 {
            match split(p) {
                Some(l) => set
                    .par_iter()
                    .map(|(u, y)| this.oe_trial_sse(&l, &p[..nn], u, y))
                    .collect::<Vec<f64>>()
                    .iter()
                    .sum(),
                None => f64::INFINITY,
            }
        };
        let rep = lm_loop(
            &mut p,
            |p| match split(p) {
                Some(l) => this.oe_normal_equations(&l, &p[..nn], train, true),
                None => (
                    vec![0.0; (nn + 3) * (nn + 3)],
                    vec![0.0; nn + 3],
                    f64::INFINITY,
                ),
            },
            |p| cost(p, train),
            if val.is_empty() {
                None
            } else {
                Some(|p: &[f64]| cost(p, val))
            },
            None,
            opts,
        );
        if let Some(l) = split(&p) {
            *lad = l.to_lad();
            self.params = p[..nn].to_vec();
        }
        LmReport {
            train_mse: rep.0 / n.max(1) as f64,
            val_mse: rep.1.map(|v| v / nv.max(1) as f64),
            epochs: rep.2,
            best_epoch: rep.3,
            stop: rep.4,
        }
    }
}

/// tanh from one `exp`: about three times faster than libm's `tanh` (which goes through
/// `expm1`) and within a few ulp of it in absolute terms, which is what the hidden units
/// need; the hot path of every network evaluation.
#[inline]
pub fn tanh(z: f64) -> f64 {
    if z.abs() > 19.0 {
        return z.signum();
    }
    let e = (2.0 * z).exp();
    (e - 1.0) / (e + 1.0)
}

/// Largest tapped-delay length the allocation-free paths support.
const MAX_TAPS: usize = 16;

/// Samples per parallel chunk of the sample-based LM: fixed, so sums are reproducible.
const SAMPLE_CHUNK: usize = 2048;

/// Rows per block of the JᵀJ product.
const BLOCK_ROWS: usize = 64;

/// A 2nd-order LAD's coefficients, for the allocation-free inner loops.
#[derive(Debug, Clone, Copy)]
struct Lad2 {
    a1: f64,
    a2: f64,
    b1: f64,
    b2: f64,
}

impl Lad2 {
    fn of(l: &Lad) -> Option<Self> {
        (l.a.len() == 2 && l.b.len() == 2).then(|| Self {
            a1: l.a[0],
            a2: l.a[1],
            b1: l.b[0],
            b2: l.b[1],
        })
    }
    /// The first two coefficients of any LAD (zeros if missing): the sensitivity
    /// filter of [`Mlp::train_oe`].
    fn leading(l: &Lad) -> Self {
        let c = |v: &[f64], i: usize| v.get(i).copied().unwrap_or(0.0);
        Self {
            a1: c(&l.a, 0),
            a2: c(&l.a, 1),
            b1: c(&l.b, 0),
            b2: c(&l.b, 1),
        }
    }
    fn to_lad(self) -> Lad {
        Lad::new(vec![self.a1, self.a2], vec![self.b1, self.b2])
    }
    /// Schur–Cohn (Jury) test for z² + a1 z + a2.
    fn is_stable(&self) -> bool {
        self.a2.abs() < 1.0 && self.a1.abs() < 1.0 + self.a2
    }
}

/// Accumulates JᵀJ, Jᵀe and the SSE row by row. JᵀJ is formed per block of
/// [`BLOCK_ROWS`] rows by one matrix product instead of a rank-1 update per row (the
/// hot path of every LM epoch); the order of operations is fixed by the row order.
struct NormalAccumulator {
    np: usize,
    block: Vec<f64>,
    rows: usize,
    jtj: Vec<f64>,
    jte: Vec<f64>,
    sse: f64,
}

impl NormalAccumulator {
    fn new(np: usize) -> Self {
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
    fn row(&mut self) -> &mut [f64] {
        let np = self.np;
        &mut self.block[self.rows * np..(self.rows + 1) * np]
    }

    /// Take the row just written with its residual e.
    #[inline]
    fn commit(&mut self, e: f64) {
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
        // SAFETY: the pointers and strides describe the two live, correctly sized
        // buffers; `block` is only read and `jtj` is a distinct allocation.
        unsafe {
            matrixmultiply::dgemm(
                np,
                self.rows,
                np,
                1.0,
                self.block.as_ptr(),
                1,
                np as isize,
                self.block.as_ptr(),
                np as isize,
                1,
                1.0,
                self.jtj.as_mut_ptr(),
                np as isize,
                1,
            );
        }
        self.rows = 0;
    }

    fn finish(mut self) -> (Vec<f64>, Vec<f64>, f64) {
        self.flush();
        (self.jtj, self.jte, self.sse)
    }
}

/// Sum per-chunk (JᵀJ, Jᵀe, SSE) in chunk order.
fn sum_normal_equations(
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
fn lm_loop<N, C, V>(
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

    #[test]
    fn fast_tanh_matches_libm() {
        for i in -4000..=4000 {
            let z = i as f64 * 0.01;
            assert!((tanh(z) - z.tanh()).abs() < 4e-16, "{z}");
        }
        assert_eq!(tanh(50.0), 1.0);
        assert_eq!(tanh(-50.0), -1.0);
    }

    /// The joint output-error normal equations use exact sensitivities: Jᵀe equals
    /// −½ ∂SSE/∂θ by central differences, for the network and the LAD parameters.
    #[test]
    fn joint_oe_gradient_matches_finite_differences() {
        let nn = Mlp::new(TAPS, HIDDEN, (0.0, 500.0), (0.3, 0.2), 3);
        let u: Vec<f64> = (0..400)
            .map(|k| 250.0 * (1.0 + (k as f64 * 0.02).sin()))
            .collect();
        let truth = Lad::critically_damped(0.96);
        let y: Vec<f64> = truth
            .simulate(&u.iter().map(|v| (v / 300.0).tanh()).collect::<Vec<_>>())
            .iter()
            .map(|v| v + 0.01)
            .collect();
        let trials = [(&u[..], &y[..])];
        let (a1, a2, b1) = (-1.9, 0.905, 0.004);
        let mut theta = nn.params.clone();
        theta.extend([a1, a2, b1]);
        let nn_n = nn.n_params();
        let sse = |t: &[f64]| {
            let l = Lad2 {
                a1: t[nn_n],
                a2: t[nn_n + 1],
                b1: t[nn_n + 2],
                b2: 1.0 + t[nn_n] + t[nn_n + 1] - t[nn_n + 2],
            };
            nn.oe_trial_sse(&l, &t[..nn_n], &u, &y)
        };
        let l = Lad2 {
            a1,
            a2,
            b1,
            b2: 1.0 + a1 + a2 - b1,
        };
        let (jtj, jte, s) = nn.oe_normal_equations(&l, &theta[..nn_n], &trials, true);
        assert!((s - sse(&theta)).abs() < 1e-9 * s.max(1.0));
        let np = theta.len();
        assert_eq!(jtj.len(), np * np);
        for i in 0..np {
            let h = 1e-6 * theta[i].abs().max(1e-3);
            let mut tp = theta.clone();
            tp[i] += h;
            let mut tm = theta.clone();
            tm[i] -= h;
            let fd = -(sse(&tp) - sse(&tm)) / (4.0 * h);
            assert!(
                (fd - jte[i]).abs() <= 1e-4 * fd.abs().max(1e-3),
                "parameter {i}: finite difference {fd} vs {}",
                jte[i]
            );
        }
        // JᵀJ symmetric.
        for i in 0..np {
            for j in 0..i {
                assert!(
                    (jtj[i * np + j] - jtj[j * np + i]).abs()
                        <= 1e-9 * jtj[i * np + i].abs().max(1e-12)
                );
            }
        }
    }

    #[test]
    fn lm_fits_a_known_small_network() {
        let mut teacher = Mlp::new(2, 3, (-1.0, 1.0), (0.0, 1.0), 11);
        teacher.params.iter_mut().for_each(|p| *p *= 2.0);
        let seq: Vec<f64> = (0..3000)
            .map(|i| (i as f64 * 0.013).sin() * (i as f64 * 0.0031).cos())
            .collect();
        let target = teacher.run(&seq);
        let mut student = Mlp::new(2, 3, (-1.0, 1.0), (0.0, 1.0), 5);
        let s = student.samples(&[(&seq, &target)], 10_000, 1);
        let var = target.iter().map(|t| t * t).sum::<f64>() / target.len() as f64;
        let rep = student.train_lm(
            &s,
            None,
            &LmOptions {
                max_epochs: 300,
                ..LmOptions::default()
            },
            None,
        );
        assert!(rep.train_mse < 1e-6 * var.max(1e-3), "{rep:?}");
        let out = student.run(&seq);
        assert!(crate::model::mse(&out, &target) < 1e-6 * var.max(1e-3));
    }
}
