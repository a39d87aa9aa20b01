//! Basis input signals for the pretraining data set (docs/METHOD.md): sines, triangle waves
//! and Gaussian membership curves of varied amplitude, phase and period/width.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BasisKind {
    Sine,
    Triangle,
    Gaussian,
}

/// One pretraining input signal: pulse width in µs, ≥ 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BasisSignal {
    pub kind: BasisKind,
    pub u_us: Vec<f64>,
}

/// `count` signals of `n` samples with peak pulse widths up to `max_us`, deterministic
/// from `seed`. Signals cycle through the three kinds; each is non-negative and starts
/// near zero so a trial begins from the relaxed arm.
///
/// Periods run from 2 s to twice the signal length and Gaussian widths up to 0.4 of it,
/// so the set holds the slow sweeps through the steep part of the recruitment curve
/// that a session's bell trajectory makes: with only fast content (periods ≤ T, widths
/// ≤ 0.2 T) the identified model missed the Gaussian test input by 2e-3 rad².
pub fn basis_signals(count: usize, n: usize, ts: f64, max_us: f64, seed: u64) -> Vec<BasisSignal> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let t_end = n as f64 * ts;
    (0..count)
        .map(|i| {
            let kind = [BasisKind::Sine, BasisKind::Triangle, BasisKind::Gaussian][i % 3];
            let amp = max_us * rng.random_range(0.25..1.0);
            let u_us = match kind {
                BasisKind::Sine => {
                    let period = rng.random_range(2.0..(2.0 * t_end).max(2.5));
                    let phase = rng.random_range(0.0..std::f64::consts::TAU);
                    (0..n)
                        .map(|k| {
                            let t = k as f64 * ts;
                            amp * 0.5 * (1.0 + (std::f64::consts::TAU * t / period + phase).sin())
                        })
                        .collect()
                }
                BasisKind::Triangle => {
                    let period = rng.random_range(2.0..(2.0 * t_end).max(2.5));
                    let phase = rng.random_range(0.0..1.0);
                    (0..n)
                        .map(|k| {
                            let x = (k as f64 * ts / period + phase).fract();
                            amp * (1.0 - (2.0 * x - 1.0).abs())
                        })
                        .collect()
                }
                BasisKind::Gaussian => {
                    let c = rng.random_range(0.2..0.8) * t_end;
                    let sigma = rng.random_range(0.04..0.4) * t_end;
                    (0..n)
                        .map(|k| {
                            let t = k as f64 * ts;
                            amp * (-(t - c).powi(2) / (2.0 * sigma * sigma)).exp()
                        })
                        .collect()
                }
            };
            BasisSignal {
                kind,
                u_us: fade_in(u_us, (0.5 / ts) as usize),
            }
        })
        .collect()
}

/// Raised-cosine fade over the first `k` samples, so no signal starts with a jump.
fn fade_in(mut u: Vec<f64>, k: usize) -> Vec<f64> {
    let k = k.min(u.len());
    for (i, v) in u.iter_mut().take(k).enumerate() {
        *v *= 0.5 * (1.0 - (std::f64::consts::PI * i as f64 / k as f64).cos());
    }
    u
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_nonnegative_and_bounded() {
        let a = basis_signals(30, 1000, 0.01, 500.0, 4);
        assert_eq!(a, basis_signals(30, 1000, 0.01, 500.0, 4));
        assert_ne!(a, basis_signals(30, 1000, 0.01, 500.0, 5));
        for s in &a {
            assert!(s.u_us.iter().all(|&u| (0.0..=500.0).contains(&u)));
            assert_eq!(s.u_us[0], 0.0);
        }
    }
}
