//! The elbow goniometer: 100 Hz samples of θ + offset + Gaussian noise, optional dropouts.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

#[derive(Debug, Clone)]
pub struct Goniometer {
    offset_rad: f64,
    noise: Normal<f64>,
    dropout_prob: f64,
    rng: ChaCha8Rng,
}

impl Goniometer {
    pub fn new(offset_deg: f64, noise_deg: f64, dropout_prob: f64, seed: u64) -> Self {
        Self {
            offset_rad: offset_deg.to_radians(),
            noise: Normal::new(0.0, noise_deg.to_radians().max(0.0)).expect("finite noise"),
            dropout_prob: dropout_prob.clamp(0.0, 1.0),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6f6e_696f_6d65_7465),
        }
    }

    /// One reading of the true angle θ (rad); `None` when the sample drops out.
    pub fn read(&mut self, theta: f64) -> Option<f64> {
        let noise = self.noise.sample(&mut self.rng);
        if self.dropout_prob > 0.0 && self.rng.random::<f64>() < self.dropout_prob {
            return None;
        }
        Some(theta + self.offset_rad + noise)
    }

    pub fn offset_rad(&self) -> f64 {
        self.offset_rad
    }
}
