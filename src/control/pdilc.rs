//! Model-free PD-type ILC (the paper's baseline, docs/METHOD.md):
//! u_{k+1}(t) = u_k(t) + k_p·e_k(t+1) + k_d·(e_k(t+1) − e_k(t)), gains in µs per degree.

use super::{ControlUpdate, IterativeController, TrialData};

pub struct Pdilc {
    kp_us_per_deg: f64,
    kd_us_per_deg: f64,
    first_u: Vec<f64>,
}

impl Pdilc {
    /// `first_u`: the input of iteration 1 (the same u₁ the model-based controllers use).
    pub fn new(kp_us_per_deg: f64, kd_us_per_deg: f64, first_u: Vec<f64>) -> Self {
        Self {
            kp_us_per_deg,
            kd_us_per_deg,
            first_u,
        }
    }
}

impl Pdilc {
    /// Replace the input of iteration 1 (known only once the trajectory is).
    pub fn set_first_input(&mut self, first_u: Vec<f64>) {
        self.first_u = first_u;
    }
}

impl IterativeController for Pdilc {
    fn name(&self) -> &str {
        "pdilc"
    }
    fn describe(&self) -> String {
        format!(
            "pdilc: PD-type ILC, k_p = {} µs/°, k_d = {} µs/° (paper gains)",
            self.kp_us_per_deg, self.kd_us_per_deg
        )
    }
    fn first(&mut self, desired: &[f64]) -> ControlUpdate {
        let mut u = self.first_u.clone();
        u.resize(desired.len(), 0.0);
        ControlUpdate {
            control_signal: u.clone(),
            u_us: u,
            beta: None,
            note: String::new(),
        }
    }
    fn next(&mut self, t: &TrialData<'_>) -> ControlUpdate {
        // e[i] = e(i+1); e(0) = 0 (both start at rest).
        let e: Vec<f64> = t
            .desired_rad
            .iter()
            .zip(t.measured_rad)
            .map(|(d, y)| (d - y).to_degrees())
            .collect();
        let u: Vec<f64> = (0..e.len())
            .map(|i| {
                let prev = if i == 0 { 0.0 } else { e[i - 1] };
                t.applied_us[i] + self.kp_us_per_deg * e[i] + self.kd_us_per_deg * (e[i] - prev)
            })
            .collect();
        ControlUpdate {
            control_signal: u.clone(),
            u_us: u,
            beta: None,
            note: String::new(),
        }
    }
}
