//! The IRC networks of docs/METHOD.md: a tapped delay line of `n_in` inputs
//! x(t), x(t−1), …, `n_hidden` sigmoid (tanh) units, one linear output, trained by
//! Levenberg–Marquardt as MATLAB's `trainlm` (μ adaptation, early stopping on a
//! validation set). JᵀJ and Jᵀe are accumulated per sample in parallel chunks
//! ([`super::lm`]); the output-error training through a LAD is in [`oe`].

mod oe;

use super::lm::{NormalAccumulator, lm_loop, sum_normal_equations};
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
#[serde(deny_unknown_fields)]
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

pub use super::lm::LmOptions;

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
        self.run_params(&self.params, seq, RUN_PARALLEL_FROM)
    }

    /// [`Self::run`] with parameters `p`; a sequence of at least `parallel_from` samples
    /// is split over the threads (every sample is computed alike, so the values are too).
    fn run_params(&self, p: &[f64], seq: &[f64], parallel_from: usize) -> Vec<f64> {
        let mut out = vec![0.0; seq.len()];
        let run_chunk = |c: usize, o: &mut [f64]| {
            let mut x = vec![0.0; self.n_in];
            for (i, v) in o.iter_mut().enumerate() {
                self.taps(seq, c * RUN_CHUNK + i, &mut x);
                *v = self.out_offset + self.out_scale * self.forward(p, &x);
            }
        };
        if seq.len() >= parallel_from {
            out.par_chunks_mut(RUN_CHUNK)
                .enumerate()
                .for_each(|(c, o)| run_chunk(c, o));
        } else {
            run_chunk(0, &mut out);
        }
        out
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

/// Samples per parallel chunk of [`Mlp::run`] on a long sequence.
const RUN_CHUNK: usize = 512;

/// Shortest sequence [`Mlp::run`] splits over the threads (a trial of the session;
/// identification's shorter signals already run one per thread).
const RUN_PARALLEL_FROM: usize = 2048;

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
