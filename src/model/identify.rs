//! Recursive identification of the Hammerstein model (docs/METHOD.md, paper Table 1).
//!
//! 1. w̃ = α·ũ, LAD by least squares, then output-error refinement (the known LS bias).
//! 2. ŵ = G⁻¹(ỹ) by the regularized inverse (Tikhonov on Δw, warm-started at w̃).
//! 3. IRC fit ũ → ŵ: NN1 by Levenberg–Marquardt with early stopping (or the polynomial
//!    by least squares), then a joint output-error pass through the fixed LAD and an OE
//!    refit of the LAD on the new w̃; the DC gain of the LAD is kept at 1 so w is in
//!    "static angle" units (rad).
//! 4. e_MSE = free-run simulation error on the test input ũ₀.
//! 5. Repeat from 1 with w̃ = IRC(ũ) while e_MSE > ε (capped).

use super::lad::Lad;
use super::mlp::{HIDDEN, LmOptions, Mlp, TAPS};
use super::poly::PolyIrc;
use super::{ModelError, Trial, mse};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Tunables of the recursion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct IdentifyConfig {
    /// Preset IRC constant α (rad per µs) of step 1.
    pub alpha: f64,
    /// Accuracy ε on the test e_MSE (rad²).
    pub epsilon_rad2: f64,
    /// Cap on the number of recursions.
    pub max_recursions: usize,
    /// Tikhonov weight λ of the inverse G⁻¹ (on ‖Δw‖², with unit-DC-gain G).
    pub lambda: f64,
    /// CG iteration cap of the inverse (warm-started, so few are needed).
    pub inverse_iterations: usize,
    /// Samples drawn (uniformly, by seed) for the LM training of NN1/NN2.
    pub max_train_samples: usize,
    /// Trials used by the joint output-error pass (0 = off).
    pub oe_trials: usize,
    pub lm: LmOptions,
    /// Epoch cap of the joint output-error pass.
    pub oe_epochs: usize,
    /// Refine the LAD together with NN1 in the output-error pass (exact sensitivities,
    /// unit DC gain kept), instead of NN1 through a fixed LAD followed by a LAD refit.
    pub joint_oe: bool,
    /// Training signals used by steps 1–3 (evenly spaced subset of the training split;
    /// validation gets a fifth of it): bounds the cost for large pretraining sets.
    pub max_fit_trials: usize,
    /// Stop the recursion early when one improved the test e_MSE by less than this
    /// fraction (it has stagnated short of ε).
    pub min_gain: f64,
    pub seed: u64,
}

impl Default for IdentifyConfig {
    fn default() -> Self {
        Self {
            alpha: 0.003,
            epsilon_rad2: 1e-3,
            max_recursions: 4,
            lambda: 0.05,
            inverse_iterations: 400,
            max_train_samples: 30_000,
            oe_trials: 100,
            lm: LmOptions {
                max_epochs: 60,
                ..LmOptions::default()
            },
            oe_epochs: 60,
            joint_oe: true,
            max_fit_trials: 300,
            min_gain: 0.01,
            seed: 1,
        }
    }
}

/// Which IRC the recursion identifies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IrcKind {
    Nn,
    Poly,
}

/// An identified IRC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Irc {
    Nn(Mlp),
    Poly(PolyIrc),
}

impl Irc {
    pub fn run(&self, u_us: &[f64]) -> Vec<f64> {
        match self {
            Irc::Nn(m) => m.run(u_us),
            Irc::Poly(p) => p.run(u_us),
        }
    }
    /// The static recruitment curve: the IRC's output for an input held at each pulse
    /// width of `u_us` long enough to fill the tapped delay line.
    pub fn static_curve(&self, u_us: &[f64]) -> Vec<f64> {
        u_us.iter()
            .map(|&u| *self.run(&[u; TAPS]).last().unwrap_or(&f64::NAN))
            .collect()
    }
    fn scale_output(&mut self, g: f64) {
        match self {
            Irc::Nn(m) => {
                m.out_offset *= g;
                m.out_scale *= g;
            }
            Irc::Poly(p) => {
                p.coef.iter_mut().for_each(|c| *c *= g);
            }
        }
    }
}

/// One recursion's log line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecursionReport {
    pub irc: IrcKind,
    pub recursion: usize,
    pub e_mse_rad2: f64,
    /// LAD poles (re, im) after the recursion.
    pub poles: Vec<[f64; 2]>,
    /// LAD poles of the plain LS estimate of step 1.
    pub ls_poles: Vec<[f64; 2]>,
    pub lad_plausible: bool,
    pub lm_epochs: usize,
    pub oe_epochs: usize,
    /// Why the output-error pass stopped ("validation", "mu_max", "min_grad",
    /// "max_epochs"; empty for the polynomial's linear pass).
    #[serde(default)]
    pub oe_stop: String,
    pub seconds: f64,
    /// Where the recursion's time went (s): LAD fit, inverse G⁻¹, IRC fit (LM),
    /// output-error pass and LAD refit.
    pub stage_seconds: StageSeconds,
}

/// Wall time of each step of one recursion (s).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageSeconds {
    pub lad_fit: f64,
    pub inverse: f64,
    pub irc_fit: f64,
    pub output_error: f64,
    pub lad_refit: f64,
}

/// Result of a recursive identification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identified {
    pub lad: Lad,
    pub irc: Irc,
    pub reports: Vec<RecursionReport>,
    pub converged: bool,
    pub e_mse_rad2: f64,
}

impl Identified {
    pub fn recursions(&self) -> usize {
        self.reports.len()
    }
    pub fn predict(&self, u_us: &[f64]) -> Vec<f64> {
        self.lad.simulate(&self.irc.run(u_us))
    }
}

/// Split `n` signals 7 : 1.5 : 1.5 into train / validation / test indices (shuffled by seed).
pub fn split_by_signal(n: usize, seed: u64) -> (Vec<usize>, Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ 0x5911_7000));
    let n_train = ((n as f64) * 0.7).round() as usize;
    let n_val = ((n as f64) * 0.15).round() as usize;
    let n_train = n_train.min(n);
    let n_val = n_val.min(n - n_train);
    let test = idx.split_off(n_train + n_val);
    let val = idx.split_off(n_train);
    (idx, val, test)
}

fn poles_of(l: &Lad) -> Vec<[f64; 2]> {
    l.poles().iter().map(|p| [p.re, p.im]).collect()
}

fn pairs<'a>(trials: &[&'a Trial], w: &'a [Vec<f64>]) -> Vec<(&'a [f64], &'a [f64])> {
    trials
        .iter()
        .zip(w)
        .map(|(t, w)| (&w[..], &t.y_rad[..]))
        .collect()
}

/// Free-run e_MSE of a model on test trials (pooled over samples).
pub fn test_mse(lad: &Lad, irc: &Irc, test: &[&Trial]) -> f64 {
    let (s, n) = test
        .iter()
        .map(|t| {
            let yh = lad.simulate(&irc.run(&t.u_us));
            (mse(&yh, &t.y_rad) * t.y_rad.len() as f64, t.y_rad.len())
        })
        .fold((0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

/// Evenly spaced subset of at most `k` items.
fn subset<'a, T>(v: &[&'a T], k: usize) -> Vec<&'a T> {
    if v.len() <= k {
        return v.to_vec();
    }
    (0..k).map(|i| v[i * v.len() / k]).collect()
}

/// The recursion of docs/METHOD.md for the chosen IRC kind. `progress` sees every recursion.
pub fn identify(
    train: &[&Trial],
    val: &[&Trial],
    test: &[&Trial],
    kind: IrcKind,
    cfg: &IdentifyConfig,
    progress: &mut dyn FnMut(&RecursionReport),
) -> Result<Identified, ModelError> {
    identify_from(train, val, test, kind, cfg, None, progress)
}

/// Steps 1–2 of a recursion: the LAD fitted on (w̃, ỹ) (LS, then output error) and the
/// regularized inverse ŵ = G⁻¹(ỹ) of the training and validation outputs.
#[derive(Debug, Clone)]
pub struct FirstSteps {
    fit: super::lad::LadFit,
    lad: Lad,
    w_hat: Vec<Vec<f64>>,
    w_hat_val: Vec<Vec<f64>>,
    lad_fit_seconds: f64,
    inverse_seconds: f64,
}

/// The fitting subsets of the training and validation signals.
fn fit_subsets<'a>(
    train: &[&'a Trial],
    val: &[&'a Trial],
    cfg: &IdentifyConfig,
) -> (Vec<&'a Trial>, Vec<&'a Trial>) {
    (
        subset(train, cfg.max_fit_trials.max(1)),
        subset(val, (cfg.max_fit_trials / 5).max(1)),
    )
}

/// The first recursion's steps 1–2, which do not depend on the IRC kind (w̃ = α·ũ):
/// compute them once for [`identify_from`] of both kinds.
pub fn first_steps(
    train: &[&Trial],
    val: &[&Trial],
    cfg: &IdentifyConfig,
) -> Result<FirstSteps, ModelError> {
    let (train, val) = fit_subsets(train, val, cfg);
    steps_1_2(&train, &val, &initial_w(&train, cfg), None, cfg)
}

fn initial_w(train: &[&Trial], cfg: &IdentifyConfig) -> Vec<Vec<f64>> {
    train
        .iter()
        .map(|t| t.u_us.iter().map(|u| cfg.alpha * u).collect())
        .collect()
}

fn steps_1_2(
    train: &[&Trial],
    val: &[&Trial],
    w_tilde: &[Vec<f64>],
    irc: Option<&Irc>,
    cfg: &IdentifyConfig,
) -> Result<FirstSteps, ModelError> {
    let t0 = Instant::now();
    // Step 1: LS + output-error refinement of the LAD on (w̃, ỹ).
    let fit = Lad::fit(&pairs(train, w_tilde))
        .ok_or_else(|| ModelError::Invalid("LAD least squares is singular".into()))?;
    let (lad, g) = fit.lad.with_unit_dc_gain();
    let lad_fit_seconds = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    // Step 2: ŵ = G⁻¹(ỹ), warm-started at g·w̃.
    let invert = |t: &Trial, w0: &[f64]| -> Vec<f64> {
        let warm: Vec<f64> = w0.iter().map(|v| v * g).collect();
        lad.inverse_with(&t.y_rad, cfg.lambda, Some(&warm), cfg.inverse_iterations)
    };
    let w_hat: Vec<Vec<f64>> = train
        .par_iter()
        .zip(w_tilde.par_iter())
        .map(|(t, w)| invert(t, w))
        .collect();
    let w_hat_val: Vec<Vec<f64>> = val
        .par_iter()
        .map(|t| {
            let w0: Vec<f64> = match irc {
                Some(i) => i.run(&t.u_us),
                None => t.u_us.iter().map(|u| cfg.alpha * u).collect(),
            };
            invert(t, &w0)
        })
        .collect();
    Ok(FirstSteps {
        fit,
        lad,
        w_hat,
        w_hat_val,
        lad_fit_seconds,
        inverse_seconds: t1.elapsed().as_secs_f64(),
    })
}

/// [`identify`] with the first recursion's steps 1–2 optionally precomputed by
/// [`first_steps`] (same signals and configuration).
pub fn identify_from(
    train: &[&Trial],
    val: &[&Trial],
    test: &[&Trial],
    kind: IrcKind,
    cfg: &IdentifyConfig,
    first: Option<&FirstSteps>,
    progress: &mut dyn FnMut(&RecursionReport),
) -> Result<Identified, ModelError> {
    if train.is_empty() || test.is_empty() {
        return Err(ModelError::Invalid(
            "identification needs training and test signals".into(),
        ));
    }
    let (train_sub, val_sub) = fit_subsets(train, val, cfg);
    let (train, val) = (&train_sub[..], &val_sub[..]);
    let u_max = train
        .iter()
        .flat_map(|t| t.u_us.iter())
        .fold(0.0f64, |m, &u| m.max(u))
        .max(1.0);
    let mut w_tilde = initial_w(train, cfg);
    let mut irc: Option<Irc> = None;
    let mut lad = Lad::critically_damped(0.95);
    let mut reports = Vec::new();
    let mut converged = false;
    let mut e_mse = f64::INFINITY;
    let mut best_before = f64::INFINITY;
    let oe_train = subset(train, cfg.oe_trials);
    let oe_val = subset(val, (cfg.oe_trials / 4).max(1));
    for r in 1..=cfg.max_recursions.max(1) {
        let t0 = Instant::now();
        let mut stages = StageSeconds::default();
        // Steps 1–2 (LAD fit, inverse); the first recursion's are the same for both IRC
        // kinds and may come precomputed.
        let st = match (r, first) {
            (1, Some(f)) => f.clone(),
            _ => steps_1_2(train, val, &w_tilde, irc.as_ref(), cfg)?,
        };
        let FirstSteps {
            fit,
            w_hat,
            w_hat_val,
            ..
        } = st;
        lad = st.lad;
        stages.lad_fit = st.lad_fit_seconds;
        stages.inverse = st.inverse_seconds;
        if r == 1 && first.is_some() && kind == IrcKind::Poly {
            // Counted once, in the NN identification.
            stages.lad_fit = 0.0;
            stages.inverse = 0.0;
        }
        let mut lap = Instant::now();
        let mut split = |slot: &mut f64| {
            *slot = lap.elapsed().as_secs_f64();
            lap = Instant::now();
        };
        // Step 3: fit the IRC ũ → ŵ.
        let mut lm_epochs = 0;
        let mut oe_epochs = 0;
        let mut oe_stop = String::new();
        let mut new_irc = match kind {
            IrcKind::Nn => {
                let mut nn = match irc.take() {
                    Some(Irc::Nn(m)) => m,
                    _ => {
                        let (mean, sd) = mean_sd(&w_hat);
                        Mlp::new(TAPS, HIDDEN, (0.0, u_max), (mean, sd), cfg.seed)
                    }
                };
                let tr: Vec<(&[f64], &[f64])> = train
                    .iter()
                    .zip(&w_hat)
                    .map(|(t, w)| (&t.u_us[..], &w[..]))
                    .collect();
                let va: Vec<(&[f64], &[f64])> = val
                    .iter()
                    .zip(&w_hat_val)
                    .map(|(t, w)| (&t.u_us[..], &w[..]))
                    .collect();
                let s_tr = nn.samples(&tr, cfg.max_train_samples, cfg.seed + r as u64);
                let s_va = nn.samples(&va, cfg.max_train_samples / 4, cfg.seed + 99 + r as u64);
                let rep = nn.train_lm(
                    &s_tr,
                    if s_va.is_empty() { None } else { Some(&s_va) },
                    &cfg.lm,
                    None,
                );
                lm_epochs = rep.epochs;
                split(&mut stages.irc_fit);
                if cfg.oe_trials > 0 && cfg.oe_epochs > 0 {
                    let tr: Vec<(&[f64], &[f64])> = oe_train
                        .iter()
                        .map(|t| (&t.u_us[..], &t.y_rad[..]))
                        .collect();
                    let va: Vec<(&[f64], &[f64])> =
                        oe_val.iter().map(|t| (&t.u_us[..], &t.y_rad[..])).collect();
                    let opts = LmOptions {
                        max_epochs: cfg.oe_epochs,
                        max_fail: 10,
                        ..cfg.lm.clone()
                    };
                    let rep = if cfg.joint_oe {
                        let mut joint = lad.clone();
                        let rep = nn.train_oe_joint(&mut joint, &tr, &va, &opts);
                        lad = joint;
                        rep
                    } else {
                        nn.train_oe(&lad, &tr, &va, &opts, None)
                    };
                    oe_epochs = rep.epochs;
                    oe_stop = rep.stop;
                }
                split(&mut stages.output_error);
                Irc::Nn(nn)
            }
            IrcKind::Poly => {
                let pr: Vec<(&[f64], &[f64])> = train
                    .iter()
                    .zip(&w_hat)
                    .map(|(t, w)| (&t.u_us[..], &w[..]))
                    .collect();
                let mut p = PolyIrc::fit(&pr, u_max)
                    .ok_or_else(|| ModelError::Invalid("polynomial IRC fit failed".into()))?;
                split(&mut stages.irc_fit);
                if cfg.oe_trials > 0 {
                    if let Some(q) = poly_oe(&lad, &oe_train, u_max) {
                        p = q;
                    }
                    oe_epochs = 1;
                }
                split(&mut stages.output_error);
                Irc::Poly(p)
            }
        };
        // Re-fit the LAD (OE) on the new w̃ and keep unit DC gain, folding the gain
        // into the IRC so the model's output is unchanged.
        w_tilde = train.par_iter().map(|t| new_irc.run(&t.u_us)).collect();
        let jointly_fitted = cfg.joint_oe && kind == IrcKind::Nn && oe_epochs > 0;
        if !jointly_fitted
            && let Some(f2) = Lad::fit(&pairs(train, &w_tilde))
            && f2.plausible
        {
            let (l2, g2) = f2.lad.with_unit_dc_gain();
            let cand_irc = {
                let mut c = new_irc.clone();
                c.scale_output(g2);
                c
            };
            if test_mse(&l2, &cand_irc, val) <= test_mse(&lad, &new_irc, val) || val.is_empty() {
                lad = l2;
                new_irc = cand_irc;
                w_tilde.iter_mut().flatten().for_each(|w| *w *= g2);
            }
        }
        split(&mut stages.lad_refit);
        // Step 4: test e_MSE by free-run simulation on ũ₀.
        e_mse = test_mse(&lad, &new_irc, test);
        let rep = RecursionReport {
            irc: kind,
            recursion: r,
            e_mse_rad2: e_mse,
            poles: poles_of(&lad),
            ls_poles: poles_of(&fit.ls),
            lad_plausible: lad.is_plausible(),
            lm_epochs,
            oe_epochs,
            oe_stop: oe_stop.clone(),
            seconds: t0.elapsed().as_secs_f64(),
            stage_seconds: stages,
        };
        progress(&rep);
        reports.push(rep);
        irc = Some(new_irc);
        if e_mse <= cfg.epsilon_rad2 {
            converged = true;
            break;
        }
        // Stagnation: another recursion repeats the same fits on the same data; when the
        // last one gained less than `min_gain` of e_MSE, more will not reach ε either.
        if e_mse > (1.0 - cfg.min_gain) * best_before {
            break;
        }
        // A joint output-error pass that stopped on its own (not on its epoch cap) is the
        // recursion's fixed point: the next recursion would invert through the same LAD
        // and refine back to the same optimum.
        // Only without a target ε: with one, recursing until it is met is the criterion.
        if cfg.epsilon_rad2 <= 0.0 && jointly_fitted && oe_stop != "max_epochs" {
            break;
        }
        best_before = best_before.min(e_mse);
    }
    Ok(Identified {
        lad,
        irc: irc.expect("at least one recursion"),
        reports,
        converged,
        e_mse_rad2: e_mse,
    })
}

/// Output-error fit of the polynomial through a fixed LAD: ŷ = Σ c_k·G(x^k) is linear
/// in c, so this is least squares on filtered regressors.
fn poly_oe(lad: &Lad, trials: &[&Trial], u_max: f64) -> Option<PolyIrc> {
    use super::poly::POLY_DEGREE;
    let p = POLY_DEGREE + 1;
    let (ata, atb) = trials
        .par_iter()
        .map(|t| {
            let cols: Vec<Vec<f64>> = (0..p)
                .map(|k| {
                    let xk: Vec<f64> = t.u_us.iter().map(|u| (u / u_max).powi(k as i32)).collect();
                    lad.simulate(&xk)
                })
                .collect();
            let mut ata = vec![0.0; p * p];
            let mut atb = vec![0.0; p];
            for (n, y) in t.y_rad.iter().enumerate() {
                for i in 0..p {
                    atb[i] += cols[i][n] * y;
                    for j in 0..p {
                        ata[i * p + j] += cols[i][n] * cols[j][n];
                    }
                }
            }
            (ata, atb)
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold(
            (vec![0.0; p * p], vec![0.0; p]),
            |(mut a, mut b), (c, d)| {
                a.iter_mut().zip(c).for_each(|(x, y)| *x += y);
                b.iter_mut().zip(d).for_each(|(x, y)| *x += y);
                (a, b)
            },
        );
    let mut m = nalgebra::DMatrix::from_row_slice(p, p, &ata);
    for i in 0..p {
        m[(i, i)] += 1e-10 * (1.0 + ata[i * p + i]);
    }
    let c = m
        .cholesky()?
        .solve(&nalgebra::DVector::from_column_slice(&atb));
    let mut poly = PolyIrc::linear(0.0, u_max);
    poly.coef = c.iter().copied().collect();
    Some(rebranch(poly))
}

fn rebranch(p: PolyIrc) -> PolyIrc {
    // Recompute the monotone branch of the new coefficients.
    let mut q = PolyIrc::linear(1.0, p.u_scale);
    q.coef = p.coef;
    q.refresh_branch();
    q
}

fn mean_sd(v: &[Vec<f64>]) -> (f64, f64) {
    let n: usize = v.iter().map(|x| x.len()).sum();
    let n = n.max(1) as f64;
    let mean = v.iter().flatten().sum::<f64>() / n;
    let var = v.iter().flatten().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt().max(1e-6))
}
