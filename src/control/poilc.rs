//! Parameter-optimal ILC on the LAD (docs/METHOD.md), cascaded with an inverse recruitment
//! map (NPOILC with NN2, PPOILC with the polynomial; docs/METHOD.md).
//!
//! p_{k+1} = Q[p_k + β_{k+1}·e_k],  β_{k+1} = eᵀ·G_e·e / (w_β + eᵀ·G_eᵀ·G_e·e),
//! u_{k+1} = IRC⁻¹(p_{k+1}). With Q = identity and w_β = 0 this is the paper's update.
//! Q is a zero-phase low-pass: it stops the slow creep of high-frequency error that a
//! second-order LAD cannot describe (the real arm is fourth order or more).

use super::input_map::RobustMap;
use super::lifted::{dot, inverse_lad_input, solve_regularized, zero_phase_lowpass};
use super::{ControlUpdate, InputMap, IterativeController, TrialData};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoilcOptions {
    /// Weight w_β ≥ 0 on β (0 = the paper).
    pub w_beta: f64,
    /// Q-filter cutoff (Hz); `None` = no filter (the paper).
    pub q_cutoff_hz: Option<f64>,
    /// Sample period (s).
    pub ts: f64,
    /// Start from a regularized inversion of the LAD (true) or the paper's scaled
    /// trajectory (false).
    pub invert_first: bool,
    /// The direction of the step (the paper: the error itself).
    pub direction: StepDirection,
    /// The share of the optimal β along that direction taken (1 = the paper). β is
    /// optimal for the model; an arm that differs from it in gain or shape is
    /// over-corrected by the full step and the error zig-zags from trial to trial.
    pub step_share: f64,
}

impl PoilcOptions {
    pub fn paper(ts: f64) -> Self {
        Self {
            w_beta: 0.0,
            q_cutoff_hz: None,
            ts,
            invert_first: false,
            direction: StepDirection::Error,
            step_share: 1.0,
        }
    }
}

/// The direction d of POILC's step p_{k+1} = p_k + β·d, with β the optimum along d.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepDirection {
    /// d = e (the paper, Γ = I). It lowers the error only while eᵀ·G·e > 0 on the real
    /// arm, which a lag the model does not have breaks.
    Error,
    /// d = Gᵀe, the model's adjoint: a descent direction for any phase error below 90°.
    Adjoint,
    /// d = (GᵀG + w·‖G‖²·I)⁻¹·Gᵀe, NOILC's direction with relative input weight w
    /// (‖G‖ the sum of the model's |Markov parameters|, an upper bound of its gain). With
    /// w ≥ 1 every frequency's |G|² is at most w‖G‖², so d is the adjoint reweighted by
    /// a factor within 2 : 1 — the same phase, still a descent direction — that is
    /// smallest where the model's gain is largest: the slow part of the error no longer
    /// crowds out the faster turns of a sine or a fast bell.
    Regularized { weight: f64 },
}

impl StepDirection {
    fn of(self, g: &super::ArxFilter, e: &[f64]) -> Vec<f64> {
        match self {
            StepDirection::Error => e.to_vec(),
            StepDirection::Adjoint => g.apply_transpose(e),
            StepDirection::Regularized { weight } => {
                solve_regularized(g, e, weight * g.gain_bound(e.len()).powi(2), 60)
            }
        }
    }
}

/// The direction the robust NPOILC steps along (docs/METHOD.md, "NPOILC's step").
pub const ROBUST_DIRECTION: StepDirection = StepDirection::Regularized { weight: 1.0 };

/// The share of the optimal step the robust NPOILC takes (docs/METHOD.md, "NPOILC's
/// step"), chosen with [`ROBUST_DIRECTION`] on two populations of unseen arms × two seeds.
pub const ROBUST_STEP_SHARE: f64 = 0.8;

/// NPOILC as fes-ilc runs it (`--controller npoilc`): POILC on NN2's inverse with the
/// robustifications of [`RobustMap`]. `npoilc-paper` is `Poilc<ModelMap>` with
/// [`PoilcOptions::paper`]; PPOILC is `Poilc<ModelMap>` on the polynomial.
pub type Npoilc = Poilc<RobustMap>;

/// Parameter-optimal ILC on the LAD over any input map.
pub struct Poilc<M: InputMap> {
    name: String,
    map: M,
    opts: PoilcOptions,
    p: Vec<f64>,
}

impl<M: InputMap> Poilc<M> {
    pub fn new(name: &str, map: M, opts: PoilcOptions) -> Self {
        Self {
            name: name.into(),
            map,
            opts,
            p: Vec::new(),
        }
    }

    /// β_{k+1} for error e on LAD g (docs/METHOD.md), computed with O(N) products.
    pub fn beta(g: &super::ArxFilter, e: &[f64], w_beta: f64) -> f64 {
        Self::beta_along(g, e, e, w_beta)
    }

    /// The β minimising ‖e − β·G·d‖² + w_β·β² for the step direction d.
    pub fn beta_along(g: &super::ArxFilter, e: &[f64], d: &[f64], w_beta: f64) -> f64 {
        let gd = g.apply(d);
        let den = w_beta + dot(&gd, &gd);
        if den <= 0.0 { 0.0 } else { dot(e, &gd) / den }
    }

    fn output(&self, beta: Option<f64>, note: String) -> ControlUpdate {
        ControlUpdate {
            u_us: self.map.inverse(&self.p),
            control_signal: self.p.clone(),
            beta,
            note,
        }
    }
}

/// First-iteration LAD input: the desired trajectory scaled by the LAD's static gain —
/// for a bell trajectory a Gaussian membership curve, as the paper's u₁.
pub fn first_lad_input(g: &super::ArxFilter, desired: &[f64]) -> Vec<f64> {
    let k = g.dc_gain();
    let k = if k.abs() > 1e-12 { k } else { 1.0 };
    desired.iter().map(|y| y / k).collect()
}

impl<M: InputMap> IterativeController for Poilc<M> {
    fn name(&self) -> &str {
        &self.name
    }
    fn adapted_model(&self) -> Option<crate::model::HammersteinModel> {
        self.map.model().cloned()
    }
    fn describe(&self) -> String {
        let q = match self.opts.q_cutoff_hz {
            Some(f) => format!("zero-phase Q filter {f} Hz"),
            None => "no Q filter".into(),
        };
        let mut d = format!(
            "{}: parameter-optimal ILC on the identified LAD, w_β = {}, {q}, inverse recruitment map",
            self.name, self.opts.w_beta
        );
        match self.opts.direction {
            StepDirection::Error => {}
            StepDirection::Adjoint => d.push_str(&format!(
                ", step along the model's adjoint Gᵀe, {:.0} % of the optimal β",
                self.opts.step_share * 100.0
            )),
            StepDirection::Regularized { weight } => d.push_str(&format!(
                ", step along (GᵀG + {weight}‖G‖²I)⁻¹Gᵀe, {:.0} % of the optimal β",
                self.opts.step_share * 100.0
            )),
        }
        if self.opts.invert_first {
            d.push_str(", u₁ by regularized LAD inversion, anti-windup (p from the applied input)");
        }
        let m = self.map.describe();
        if !m.is_empty() {
            d.push_str(", ");
            d.push_str(&m);
        }
        d
    }
    fn first(&mut self, desired: &[f64]) -> ControlUpdate {
        if self.opts.invert_first {
            self.p = inverse_lad_input(
                &self.map.lad(),
                desired,
                self.opts.q_cutoff_hz,
                self.opts.ts,
            );
            self.output(None, "u₁ by regularized inversion of the model".into())
        } else {
            self.p = first_lad_input(&self.map.lad(), desired);
            self.output(None, "u₁ from the model's static inverse".into())
        }
    }
    fn next(&mut self, trial: &TrialData<'_>) -> ControlUpdate {
        let note = self.map.learn(trial).unwrap_or_default();
        let e = super::guarded_error(trial);
        let g = self.map.lad();
        let d = self.opts.direction.of(&g, &e);
        let beta = self.opts.step_share * Self::beta_along(&g, &e, &d, self.opts.w_beta);
        // Anti-windup: learn from what was applied (after the limiter and saturation), not
        // from what was asked for, so p cannot grow where the arm cannot follow.
        let base = if self.opts.invert_first {
            // Where the overshoot guard shaped the input it was not this controller's choice.
            super::guarded_base(trial, self.map.forward(trial.applied_us), &self.p)
        } else {
            self.p.clone()
        };
        let mut p: Vec<f64> = base.iter().zip(&d).map(|(p, d)| p + beta * d).collect();
        if let Some(fc) = self.opts.q_cutoff_hz {
            p = zero_phase_lowpass(&p, fc, self.opts.ts);
        }
        self.p = p;
        self.output(Some(beta), note)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::test_support::{Linear, lad, trial_error_energies};

    #[test]
    fn beta_matches_closed_form_and_error_falls_monotonically() {
        let g = lad();
        let n = 300;
        let yd: Vec<f64> = (1..=n)
            .map(|i| 0.8 * (-((i as f64 - 150.0) / 35.0).powi(2) / 2.0).exp())
            .collect();
        let mut c = Poilc::new("poilc", Linear(g.clone()), PoilcOptions::paper(0.01));
        let mut upd = c.first(&yd);
        let m = g.matrix(n);
        let mut last = f64::INFINITY;
        for _ in 0..8 {
            let y = g.apply(&Linear(g.clone()).forward(&upd.u_us));
            let e: Vec<f64> = yd.iter().zip(&y).map(|(d, y)| d - y).collect();
            let norm = dot(&e, &e);
            assert!(
                norm < last,
                "error must fall monotonically: {norm} ≥ {last}"
            );
            last = norm;
            // Closed form with the explicit matrix.
            let ev = nalgebra::DVector::from_vec(e.clone());
            let ge = &m * &ev;
            let closed = ev.dot(&ge) / ge.dot(&ge);
            upd = c.next(&TrialData {
                desired_rad: &yd,
                applied_us: &upd.u_us.clone(),
                measured_rad: &y,
                guarded: &[],
            });
            assert!((upd.beta.unwrap() - closed).abs() < 1e-9 * closed.abs().max(1.0));
        }
    }

    /// Ten trials of `opts` on a plant that is the model plus a lag of `lag` samples the
    /// model does not know; the RMS error of each trial.
    fn errors_with_unmodelled_lag(opts: PoilcOptions, lag: usize) -> Vec<f64> {
        let g = lad();
        let n = 800;
        // A plateau: rise 2 s, hold 2 s, fall 2 s (smooth ends), 0.8 rad.
        let yd: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 * 0.01;
                let s = |x: f64| {
                    let x = x.clamp(0.0, 1.0);
                    x * x * (3.0 - 2.0 * x)
                };
                0.8 * (s((t - 0.5) / 2.0) - s((t - 4.5) / 2.0))
            })
            .collect();
        let plant = |u: &[f64]| {
            let y = g.apply(&Linear(g.clone()).forward(u));
            (0..n)
                .map(|i| if i >= lag { y[i - lag] } else { 0.0 })
                .collect::<Vec<f64>>()
        };
        let mut c = Poilc::new("poilc", Linear(g.clone()), opts);
        trial_error_energies(&mut c, &yd, plant, 10)
            .into_iter()
            .map(|e| (e / n as f64).sqrt())
            .collect()
    }

    #[test]
    fn the_adjoint_directions_converge_where_the_arm_lags_more_than_the_model() {
        let robust = |direction| PoilcOptions {
            w_beta: 0.0,
            q_cutoff_hz: Some(1.0),
            ts: 0.01,
            invert_first: true,
            direction,
            step_share: ROBUST_STEP_SHARE,
        };
        let mut finals = vec![];
        for direction in [StepDirection::Adjoint, ROBUST_DIRECTION] {
            let errs = errors_with_unmodelled_lag(robust(direction), 25);
            let best = errs.iter().copied().fold(f64::INFINITY, f64::min);
            assert!(
                errs[3..].iter().all(|&e| e <= 1.25 * best.max(1e-3)),
                "{direction:?}: {errs:?}"
            );
            assert!(errs[9] < 0.5 * errs[0], "{direction:?}: {errs:?}");
            finals.push(errs[9]);
        }
        // Γ = I on the same plant: eᵀ·G·e is not what the arm does, and the error grows.
        let ident = errors_with_unmodelled_lag(robust(StepDirection::Error), 25);
        assert!(
            finals.iter().all(|&f| ident[9] > 2.0 * f),
            "identity: {ident:?}, adjoint and regularized finals: {finals:?}"
        );
    }
}
