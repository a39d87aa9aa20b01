//! Output-error training of a network through a LAD (docs/METHOD.md): the free-run
//! error Σ(y − G·NN(u))² with exact sensitivities, for the online update (NN1 alone)
//! and the joint refinement of NN1 and a 2nd-order LAD in `identify --data`.
//!
//! Many trials run one per thread; fewer trials than threads (the online update's one
//! trial of N = 2400) are each spread over the threads instead. Both give the same bits.

use super::{LmOptions, LmReport, MAX_TAPS, Mlp};
use crate::model::lad::Lad;
use crate::model::lm::{
    NormalAccumulator, NormalEquations, Rows, lm_loop, normal_equations_of_rows,
    sum_normal_equations,
};
use rayon::prelude::*;

/// Samples per parallel chunk when one trial is spread over the threads.
const TIME_CHUNK: usize = 256;

/// Whether to spread each trial over the threads (results are the same either way).
fn wide(trials: usize) -> bool {
    trials < rayon::current_num_threads()
}

impl Mlp {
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
        let n = u.len().min(y.len());
        lad.free_run_sse((0..n).map(|k| self.output_at(p, u, k, x)), y)
    }

    fn oe_sse(&self, lad: &Lad, p: &[f64], trials: &[(&[f64], &[f64])]) -> f64 {
        match Lad2::of(lad) {
            Some(l) => self.oe_sse2(&l, p, trials),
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
    ) -> NormalEquations {
        let nn = self.n_params();
        let np = if joint { nn + 3 } else { nn };
        let parts: Vec<NormalEquations> = if wide(trials.len()) {
            trials
                .iter()
                .map(|(u, y)| self.oe_trial_normal_equations_wide(lad, p, u, y, joint))
                .collect()
        } else {
            trials
                .par_iter()
                .map(|(u, y)| self.oe_trial_normal_equations(lad, p, u, y, joint))
                .collect()
        };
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
                Some(l) => this.oe_sse2(&l, &p[..nn], set),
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

    /// One trial's part of [`Self::oe_normal_equations`], row by row on one thread.
    fn oe_trial_normal_equations(
        &self,
        lad: &Lad2,
        p: &[f64],
        u: &[f64],
        y: &[f64],
        joint: bool,
    ) -> NormalEquations {
        let nn = self.n_params();
        let np = if joint { nn + 3 } else { nn };
        let Lad2 { a1, a2, b1, b2 } = *lad;
        let mut acc = NormalAccumulator::new(np);
        let mut x = [0.0; MAX_TAPS];
        let x = &mut x[..self.n_in];
        let mut g = vec![0.0; nn];
        // Sensitivity filter states: s(t−1), s(t−2), d(t−1) per parameter.
        let mut s1 = vec![0.0; np];
        let mut s2 = vec![0.0; np];
        let mut d1 = vec![0.0; nn];
        let (mut y1, mut y2, mut w1) = (0.0, 0.0, 0.0);
        for (k, &y_k) in y.iter().enumerate().take(u.len()) {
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
            acc.commit(y_k - yh);
        }
        acc.finish()
    }

    /// [`Self::oe_trial_normal_equations`] for one long trial spread over the threads,
    /// rounding the same way: the network's outputs and gradients per time chunk in
    /// parallel (its taps are inputs: no recursion), the free-run output in time order,
    /// each parameter's sensitivity filter as a column in parallel, JᵀJ by blocks.
    fn oe_trial_normal_equations_wide(
        &self,
        lad: &Lad2,
        p: &[f64],
        u: &[f64],
        y: &[f64],
        joint: bool,
    ) -> NormalEquations {
        let n = u.len().min(y.len());
        let nn = self.n_params();
        let np = if joint { nn + 3 } else { nn };
        if n == 0 {
            return (vec![0.0; np * np], vec![0.0; np], 0.0);
        }
        let Lad2 { a1, a2, b1, b2 } = *lad;
        // w(k) and ∂w/∂θ in network units (row-major, n × nn).
        let mut g = vec![0.0; n * nn];
        let mut w = vec![0.0; n];
        g.par_chunks_mut(nn * TIME_CHUNK)
            .zip(w.par_chunks_mut(TIME_CHUNK))
            .enumerate()
            .for_each(|(c, (gc, wc))| {
                let mut x = [0.0; MAX_TAPS];
                let x = &mut x[..self.n_in];
                for (i, wk) in wc.iter_mut().enumerate() {
                    self.taps(u, c * TIME_CHUNK + i, x);
                    let o = self.forward_grad(p, x, &mut gc[i * nn..(i + 1) * nn]);
                    *wk = self.out_offset + self.out_scale * o;
                }
            });
        let mut yh = vec![0.0; n];
        let mut e = vec![0.0; n];
        let (mut y1, mut y2, mut w1) = (0.0, 0.0, 0.0);
        for k in 0..n {
            let v = -a1 * y1 - a2 * y2 + b1 * w[k] + b2 * w1;
            yh[k] = v;
            e[k] = y[k] - v;
            y2 = y1;
            y1 = v;
            w1 = w[k];
        }
        let back = |v: &[f64], k: usize, lag: usize| if k >= lag { v[k - lag] } else { 0.0 };
        // Sensitivities (column-major, np × n): the LAD filter per parameter.
        let mut s = vec![0.0; np * n];
        s.par_chunks_mut(n).enumerate().for_each(|(i, col)| {
            let (mut s1, mut s2) = (0.0, 0.0);
            if i < nn {
                let mut d1 = 0.0;
                for (k, out) in col.iter_mut().enumerate() {
                    let d = self.out_scale * g[k * nn + i];
                    let v = -a1 * s1 - a2 * s2 + b1 * d + b2 * d1;
                    s2 = s1;
                    s1 = v;
                    d1 = d;
                    *out = v;
                }
            } else {
                for (k, out) in col.iter_mut().enumerate() {
                    let (w1, y1, y2) = (back(&w, k, 1), back(&yh, k, 1), back(&yh, k, 2));
                    let r = match i - nn {
                        0 => w1 - y1,
                        1 => w1 - y2,
                        _ => w[k] - w1,
                    };
                    let v = r - a1 * s1 - a2 * s2;
                    s2 = s1;
                    s1 = v;
                    *out = v;
                }
            }
        });
        let rows = Rows {
            data: &s,
            n,
            np,
            row_stride: 1,
            col_stride: n,
        };
        normal_equations_of_rows(rows, &e)
    }

    /// Free-run SSE of `trials` through `lad`, summed in trial order.
    fn oe_sse2(&self, lad: &Lad2, p: &[f64], trials: &[(&[f64], &[f64])]) -> f64 {
        let parts: Vec<f64> = if wide(trials.len()) {
            trials
                .iter()
                .map(|(u, y)| self.oe_trial_sse_wide(lad, p, u, y))
                .collect()
        } else {
            trials
                .par_iter()
                .map(|(u, y)| self.oe_trial_sse(lad, p, u, y))
                .collect()
        };
        parts.iter().sum()
    }

    /// [`Self::oe_trial_sse`] with the network run over the threads, same rounding.
    fn oe_trial_sse_wide(&self, lad: &Lad2, p: &[f64], u: &[f64], y: &[f64]) -> f64 {
        let n = u.len().min(y.len());
        let w = self.run_params(p, &u[..n], 0);
        lad.free_run_sse(w.into_iter(), y)
    }
}

/// A 2nd-order LAD's coefficients, for the allocation-free inner loops.
#[derive(Debug, Clone, Copy)]
pub(super) struct Lad2 {
    a1: f64,
    a2: f64,
    b1: f64,
    b2: f64,
}

impl Lad2 {
    /// Sum of squared errors of `y` against the LAD run free on the NN1 outputs `w`
    /// (zero initial state; stops at the shorter of the two).
    fn free_run_sse(&self, w: impl Iterator<Item = f64>, y: &[f64]) -> f64 {
        let (mut y1, mut y2, mut w1, mut sse) = (0.0, 0.0, 0.0, 0.0);
        for (&y_k, w) in y.iter().zip(w) {
            let yh = -self.a1 * y1 - self.a2 * y2 + self.b1 * w + self.b2 * w1;
            y2 = y1;
            y1 = yh;
            w1 = w;
            let e = y_k - yh;
            sse += e * e;
        }
        sse
    }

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::mlp::{HIDDEN, TAPS};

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

    /// A long trial spread over the threads gives the bits of the one-thread path, for
    /// the network alone and jointly with the LAD, and for the free-run cost.
    #[test]
    fn wide_trial_paths_give_the_one_thread_bits() {
        let nn = Mlp::new(TAPS, HIDDEN, (0.0, 500.0), (0.3, 0.2), 5);
        let u: Vec<f64> = (0..2400 + 17)
            .map(|k| 250.0 * (1.0 + (k as f64 * 0.013).sin()))
            .collect();
        let y: Vec<f64> = Lad::critically_damped(0.97)
            .simulate(&u.iter().map(|v| (v / 300.0).tanh()).collect::<Vec<_>>());
        let l = Lad2 {
            a1: -1.93,
            a2: 0.932,
            b1: 0.0012,
            b2: 1.0 - 1.93 + 0.932 - 0.0012,
        };
        let p = &nn.params;
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for joint in [false, true] {
            let (a, b, c) = nn.oe_trial_normal_equations(&l, p, &u, &y, joint);
            let (x, y2, z) = nn.oe_trial_normal_equations_wide(&l, p, &u, &y, joint);
            assert_eq!(bits(&a), bits(&x), "JᵀJ, joint {joint}");
            assert_eq!(bits(&b), bits(&y2), "Jᵀe, joint {joint}");
            assert_eq!(c.to_bits(), z.to_bits(), "SSE, joint {joint}");
        }
        let one = nn.oe_trial_sse(&l, p, &u, &y);
        let wide = nn.oe_trial_sse_wide(&l, p, &u, &y);
        assert_eq!(one.to_bits(), wide.to_bits());
        assert_eq!(nn.run(&u), nn.run_params(p, &u, 0));
        assert_eq!(nn.run(&u), nn.run_params(p, &u, usize::MAX));
    }
}
