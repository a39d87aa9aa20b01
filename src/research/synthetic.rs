//! A known Hammerstein system for checking identification from data: sigmoid
//! recruitment, critically damped second-order LAD, white measurement noise. It is the
//! reference set of `identify --data` tests and benchmarks (docs/METHOD.md): with the
//! truth known, the fit can be judged against the noise floor σ² and the true poles.

use crate::model::Trial;
use crate::model::lad::Lad;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::io::Write;

/// What to generate.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticSet {
    pub signals: usize,
    pub samples: usize,
    pub ts_s: f64,
    /// Largest pulse width of the basis signals (µs).
    pub max_us: f64,
    /// Double pole of the unit-DC-gain LAD.
    pub pole: f64,
    /// Measurement noise σ (rad).
    pub noise_rad: f64,
    /// Every `test_every`-th signal is tagged `test` (0 = no split column).
    pub test_every: usize,
    pub seed: u64,
}

impl Default for SyntheticSet {
    /// 300 × 1000 samples at 100 Hz, 240/60 train/test by signal, pole 0.9704, σ 5 mrad.
    fn default() -> Self {
        Self {
            signals: 300,
            samples: 1000,
            ts_s: 0.01,
            max_us: 600.0,
            pole: 0.9704,
            noise_rad: 0.005,
            test_every: 5,
            seed: 21,
        }
    }
}

/// The true recruitment curve (rad of static angle for a pulse width in µs): a sigmoid
/// with threshold near 200 µs and saturation near 450 µs, zero at u = 0.
pub fn sigmoid_irc(u_us: f64) -> f64 {
    let s = |x: f64| 1.0 / (1.0 + (-x).exp());
    1.2 * (s((u_us - 300.0) / 40.0) - s(-300.0 / 40.0))
}

impl SyntheticSet {
    /// The true LAD.
    pub fn lad(&self) -> Lad {
        Lad::critically_damped(self.pole)
    }

    /// The signals with noisy outputs and whether each is a test signal.
    pub fn trials(&self) -> Vec<(Trial, bool)> {
        let lad = self.lad();
        let inputs = crate::signal::basis::basis_signals(
            self.signals,
            self.samples,
            self.ts_s,
            self.max_us,
            self.seed,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x0005_eed5);
        let noise = Normal::new(0.0, self.noise_rad.max(0.0)).expect("finite σ");
        inputs
            .into_iter()
            .enumerate()
            .map(|(i, s)| {
                let w: Vec<f64> = s.u_us.iter().map(|&u| sigmoid_irc(u)).collect();
                let y_rad = lad
                    .simulate(&w)
                    .into_iter()
                    .map(|y| y + noise.sample(&mut rng))
                    .collect();
                let test = self.test_every > 0 && i % self.test_every == self.test_every - 1;
                (
                    Trial {
                        u_us: s.u_us,
                        y_rad,
                    },
                    test,
                )
            })
            .collect()
    }

    /// Write the long-format CSV `identify --data` reads (docs/FORMATS.md).
    pub fn write_csv(&self, path: &std::path::Path) -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
        let split = self.test_every > 0;
        if split {
            writeln!(f, "signal,u_us,y_rad,split")?;
        } else {
            writeln!(f, "signal,u_us,y_rad")?;
        }
        for (i, (t, test)) in self.trials().iter().enumerate() {
            let tag = if *test { "test" } else { "train" };
            for (u, y) in t.u_us.iter().zip(&t.y_rad) {
                if split {
                    writeln!(f, "s{i},{u:.4},{y:.7},{tag}")?;
                } else {
                    writeln!(f, "s{i},{u:.4},{y:.7}")?;
                }
            }
        }
        f.flush()
    }
}
