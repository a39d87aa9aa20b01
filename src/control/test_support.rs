//! Test helpers shared by the controllers' unit tests: a plant that is exactly its LAD.

use super::{ArxFilter, InputMap};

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
