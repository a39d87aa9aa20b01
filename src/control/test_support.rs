//! Test helpers shared by the controllers' unit tests: a plant that is exactly its LAD.

use super::{ArxFilter, InputMap, IterativeController, TrialData};

/// A linear "recruitment" w = u/1000: the plant is exactly the LAD.
pub struct Linear(pub ArxFilter);
impl InputMap for Linear {
    fn forward(&self, u: &[f64]) -> Vec<f64> {
        u.iter().map(|u| u / 1000.0).collect()
    }
    fn inverse(&self, p: &[f64]) -> Vec<f64> {
        p.iter().map(|p| p * 1000.0).collect()
    }
    fn lad(&self) -> ArxFilter {
        self.0.clone()
    }
}

pub fn lad() -> ArxFilter {
    ArxFilter::new(vec![-1.94, 0.9409], vec![0.02, 0.018])
}

/// `trials` trials of controller `c` on `plant` (input → output) towards `yd`: the sum
/// of squared errors of each trial, the controller learning from each.
pub fn trial_error_energies(
    c: &mut dyn IterativeController,
    yd: &[f64],
    plant: impl Fn(&[f64]) -> Vec<f64>,
    trials: usize,
) -> Vec<f64> {
    let mut u = c.first(yd).u_us;
    let mut energies = vec![];
    for _ in 0..trials {
        let y = plant(&u);
        energies.push(yd.iter().zip(&y).map(|(d, y)| (d - y).powi(2)).sum());
        u = c
            .next(&TrialData {
                desired_rad: yd,
                applied_us: &u,
                measured_rad: &y,
                guarded: &[],
            })
            .u_us;
    }
    energies
}
