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
            o += p[wo + m] * z.tanh();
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
            let h = z.tanh();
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
        s.x.par_chunks(ni * 4096)
            .zip(s.t.par_chunks(4096))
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

    /// JᵀJ (full), Jᵀe and SSE over the samples.
    fn normal_equations(&self, p: &[f64], s: &Samples) -> (Vec<f64>, Vec<f64>, f64) {
        let np = p.len();
        let ni = self.n_in;
        let parts =
            s.x.par_chunks(ni * 2048)
                .zip(s.t.par_chunks(2048))
                .map(|(xs, ts)| {
                    let (mut jtj, mut jte, mut sse) = (vec![0.0; np * np], vec![0.0; np], 0.0);
                    let mut g = vec![0.0; np];
                    for (i, t) in ts.iter().enumerate() {
                        let o = self.forward_grad(p, &xs[i * ni..(i + 1) * ni], &mut g);
                        let e = t - o;
                        sse += e * e;
                        accumulate(&mut jtj, &mut jte, &g, e);
                    }
                    (jtj, jte, sse)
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
        let rep = lm_loop(
            &mut p,
            |p| this.oe_normal_equations(lad, p, train),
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

    fn with_params(&self, p: &[f64]) -> Mlp {
        Mlp {
            params: p.to_vec(),
            ..self.clone()
        }
    }

    fn oe_sse(&self, lad: &Lad, p: &[f64], trials: &[(&[f64], &[f64])]) -> f64 {
        let m = self.with_params(p);
        trials
            .par_iter()
            .map(|(u, y)| {
                let yh = lad.simulate(&m.run(u));
                yh.iter()
                    .zip(y.iter())
                    .map(|(a, b)| (a - b).powi(2))
                    .sum::<f64>()
            })
            .collect::<Vec<f64>>()
            .iter()
            .sum()
    }

    fn oe_normal_equations(
        &self,
        lad: &Lad,
        p: &[f64],
        trials: &[(&[f64], &[f64])],
    ) -> (Vec<f64>, Vec<f64>, f64) {
        let np = p.len();
        let a1 = lad.a.first().copied().unwrap_or(0.0);
        let a2 = lad.a.get(1).copied().unwrap_or(0.0);
        let b1 = lad.b.first().copied().unwrap_or(0.0);
        let b2 = lad.b.get(1).copied().unwrap_or(0.0);
        let parts = trials
            .par_iter()
            .map(|(u, y)| {
                let (mut jtj, mut jte, mut sse) = (vec![0.0; np * np], vec![0.0; np], 0.0);
                let mut x = vec![0.0; self.n_in];
                let mut g = vec![0.0; np];
                // Sensitivity filter states: s(t), s(t−1), d(t−1) per parameter.
                let mut s1 = vec![0.0; np];
                let mut s2 = vec![0.0; np];
                let mut d1 = vec![0.0; np];
                let mut row = vec![0.0; np];
                let (mut y1, mut y2, mut w1) = (0.0, 0.0, 0.0);
                for k in 0..u.len().min(y.len()) {
                    self.taps(u, k, &mut x);
                    let o = self.forward_grad(p, &x, &mut g);
                    let w = self.out_offset + self.out_scale * o;
                    let yh = -a1 * y1 - a2 * y2 + b1 * w + b2 * w1;
                    y2 = y1;
                    y1 = yh;
                    w1 = w;
                    for i in 0..np {
                        let d = self.out_scale * g[i];
                        let s = -a1 * s1[i] - a2 * s2[i] + b1 * d + b2 * d1[i];
                        s2[i] = s1[i];
                        s1[i] = s;
                        d1[i] = d;
                        row[i] = s;
                    }
                    let e = y[k] - yh;
                    sse += e * e;
                    accumulate(&mut jtj, &mut jte, &row, e);
                }
                (jtj, jte, sse)
            })
            .collect::<Vec<_>>();
        sum_normal_equations(parts, np)
    }
}

/// Sum per-chunk (JᵀJ upper triangle, Jᵀe, SSE) and mirror JᵀJ to full.
fn sum_normal_equations(
    parts: Vec<(Vec<f64>, Vec<f64>, f64)>,
    np: usize,
) -> (Vec<f64>, Vec<f64>, f64) {
    let (mut jtj, jte, sse) = parts.into_iter().fold(
        (vec![0.0; np * np], vec![0.0; np], 0.0),
        |(mut a, mut b, s1), (c, d, s2)| {
            a.iter_mut().zip(c).for_each(|(x, y)| *x += y);
            b.iter_mut().zip(d).for_each(|(x, y)| *x += y);
            (a, b, s1 + s2)
        },
    );
    mirror(&mut jtj, np);
    (jtj, jte, sse)
}

/// Upper-triangle rank-1 update of JᵀJ and Jᵀe.
#[inline]
fn accumulate(jtj: &mut [f64], jte: &mut [f64], g: &[f64], e: f64) {
    let np = g.len();
    for i in 0..np {
        let gi = g[i];
        jte[i] += gi * e;
        let row = &mut jtj[i * np..(i + 1) * np];
        for j in i..np {
            row[j] += gi * g[j];
        }
    }
}

fn mirror(jtj: &mut [f64], np: usize) {
    for i in 0..np {
        for j in 0..i {
            jtj[i * np + j] = jtj[j * np + i];
        }
    }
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
