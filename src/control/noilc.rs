//! Norm-optimal ILC on the LAD (the classical reference, docs/METHOD.md):
//! Δp = argmin ‖e − G·Δp‖² + w‖Δp‖², i.e. (GᵀG + w·I)·Δp = Gᵀ·e, solved by conjugate
//! gradients with the O(N) products of [`super::lifted`] — no N × N matrix.

use super::lifted::{inverse_lad_input, solve_regularized, zero_phase_lowpass};
use super::{ArxFilter, ControlUpdate, InputMap, IterativeController, TrialData};

pub struct Noilc<M: InputMap> {
    name: String,
    map: M,
    /// Input weight relative to ‖G‖² (dimensionless).
    pub weight: f64,
    pub q_cutoff_hz: Option<f64>,
    pub ts: f64,
    p: Vec<f64>,
}

impl<M: InputMap> Noilc<M> {
    pub fn new(name: &str, map: M, weight: f64, q_cutoff_hz: Option<f64>, ts: f64) -> Self {
        Self {
            name: name.into(),
            map,
            weight,
            q_cutoff_hz,
            ts,
            p: Vec::new(),
        }
    }
}

impl<M: InputMap> IterativeController for Noilc<M> {
    fn name(&self) -> &str {
        &self.name
    }
    fn adapted_model(&self) -> Option<crate::model::HammersteinModel> {
        self.map.model().cloned()
    }
    fn describe(&self) -> String {
        let q = match self.q_cutoff_hz {
            Some(f) => format!("zero-phase Q filter {f} Hz"),
            None => "no Q filter".into(),
        };
        let m = self.map.describe();
        format!(
            "{}: norm-optimal ILC on the identified LAD (CG, O(N) per step), input weight {} ‖G‖², {q}, anti-windup (p from the applied input){}{m}",
            self.name,
            self.weight,
            if m.is_empty() { "" } else { ", " }
        )
    }
    fn first(&mut self, desired: &[f64]) -> ControlUpdate {
        self.p = inverse_lad_input(&self.map.lad(), desired, self.q_cutoff_hz, self.ts);
        ControlUpdate {
            u_us: self.map.inverse(&self.p),
            control_signal: self.p.clone(),
            beta: None,
            note: String::new(),
        }
    }
    fn next(&mut self, t: &TrialData<'_>) -> ControlUpdate {
        let e = super::guarded_error(t);
        let weight = self.weight;
        let step =
            |g: &ArxFilter| solve_regularized(g, &e, weight * g.gain_bound(e.len()).powi(2), 60);
        // The step needs the LAD after the model update, which leaves it as it is unless
        // the map refits it: solve with the current LAD while the update runs, and again
        // only if the LAD did change.
        let lad_before = self.map.lad();
        let map = &mut self.map;
        let (note, dp) = rayon::join(|| map.learn(t), || step(&lad_before));
        let note = note.unwrap_or_default();
        let g = self.map.lad();
        let dp = if g == lad_before { dp } else { step(&g) };
        // Anti-windup: start from what was applied, not from what was asked for.
        // Where the overshoot guard shaped the input it was not this controller's choice.
        let base = super::guarded_base(t, self.map.forward(t.applied_us), &self.p);
        let mut p: Vec<f64> = base.iter().zip(&dp).map(|(p, d)| p + d).collect();
        if let Some(fc) = self.q_cutoff_hz {
            p = zero_phase_lowpass(&p, fc, self.ts);
        }
        self.p = p;
        ControlUpdate {
            u_us: self.map.inverse(&self.p),
            control_signal: self.p.clone(),
            beta: None,
            note,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::test_support::{Linear, lad, trial_error_energies};

    #[test]
    fn cg_solves_the_regularized_normal_equations() {
        let g = lad();
        let n = 60;
        let e: Vec<f64> = (0..n).map(|i| (i as f64 / 9.0).sin()).collect();
        let x = solve_regularized(&g, &e, 0.01, 200);
        let m = g.matrix(n);
        let a = m.transpose() * &m + nalgebra::DMatrix::identity(n, n) * 0.01;
        let b = m.transpose() * nalgebra::DVector::from_vec(e);
        let exact = a.lu().solve(&b).unwrap();
        for i in 0..n {
            assert!(
                (x[i] - exact[i]).abs() < 1e-6 * exact.amax().max(1.0),
                "{i}"
            );
        }
    }

    #[test]
    fn converges_on_a_linear_plant() {
        let g = lad();
        let n = 300;
        let yd: Vec<f64> = (1..=n)
            .map(|i| 0.8 * (-((i as f64 - 150.0) / 35.0).powi(2) / 2.0).exp())
            .collect();
        let mut c = Noilc::new("noilc", Linear(g.clone()), 1e-4, None, 0.01);
        let plant = |u: &[f64]| g.apply(&Linear(g.clone()).forward(u));
        let norms = trial_error_energies(&mut c, &yd, plant, 5);
        // The first input already inverts the model; learning then removes what the
        // regularization left, monotonically, to a small fraction of the reference.
        let reference: f64 = yd.iter().map(|y| y * y).sum();
        assert!(norms[0] < 0.05 * reference, "{norms:?}");
        assert!(norms.windows(2).all(|w| w[1] <= w[0] * 1.0001), "{norms:?}");
        assert!(norms[4] < 1e-4 * reference, "{norms:?}");
    }
}
