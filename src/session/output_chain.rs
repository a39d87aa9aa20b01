//! The one path from a requested pulse width to what a stimulator is sent, in every
//! stimulating step (docs/SAFETY.md, "Where it is clamped"): overshoot guard → rate
//! limiter → whole-µs quantizer.
//!
//! The guard caps the request and limits its rise in the person's recruitment
//! coordinates; the limiter clamps to the ceiling and limits every change to its rate;
//! the quantizer turns the result into whole µs without exceeding either. One
//! exception, by design: the guard's switch-off acts at once (the arm's activation lag
//! already delays its answer), while its cuts pass the limiter like any fall.

use super::overshoot::{OvershootGuard, Recruitment};
use crate::control::Limiter;
use crate::control::limiter::PulseQuantizer;

/// What one sample of the chain sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shaped {
    /// The whole-µs width for the stimulator.
    pub sent_us: u16,
    /// The guard's cap (not only its rise limit) shaped it (see
    /// [`crate::control::TrialData::guarded`]).
    pub guarded: bool,
}

/// Guard, limiter and quantizer, with the width the chain last allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputChain {
    guard: OvershootGuard,
    limiter: Limiter,
    quantizer: PulseQuantizer,
    /// The limiter's last width (µs, before quantizing): where the next rise starts.
    width_us: f64,
}

impl OutputChain {
    pub fn new(guard: OvershootGuard, limiter: Limiter) -> Self {
        Self {
            guard,
            limiter,
            quantizer: PulseQuantizer::default(),
            width_us: 0.0,
        }
    }

    pub fn guard(&self) -> &OvershootGuard {
        &self.guard
    }

    /// The guard learns from every measured sample ([`OvershootGuard::observe`]).
    pub fn guard_mut(&mut self) -> &mut OvershootGuard {
        &mut self.guard
    }

    pub fn limiter(&self) -> &Limiter {
        &self.limiter
    }

    /// The width the chain last allowed (µs, before quantizing).
    pub fn width_us(&self) -> f64 {
        self.width_us
    }

    /// A trial starts from rest: no cap, no residual, nothing sent.
    pub fn start_trial(&mut self) {
        self.guard.new_trial();
        self.quantizer = PulseQuantizer::default();
        self.width_us = 0.0;
    }

    /// One sample of a trial: `asked_us` is what the input requested, `hint` what it
    /// knows of the recruitment curve (used where no calibration is set).
    pub fn trial_sample(&mut self, asked_us: f64, hint: Option<Recruitment>) -> Shaped {
        self.guard.set_hint(hint);
        let allowed = self.guard.limit(asked_us, self.width_us);
        let guarded = self.guard.ended() || (self.guard.capping() && allowed < asked_us - 0.5);
        // The guard's "off" (its cap at 0 below what was asked, or the end of the
        // trial) acts at once: the activation lag already delays the arm's answer. Its
        // cuts pass the limiter (a cut on a prediction that dropped the width at once
        // dropped a rested arm far below the trajectory), and so does a fall the input
        // asked for itself.
        let pw = if guarded && allowed <= 0.0 {
            0.0
        } else {
            self.limiter.next(self.width_us, allowed)
        };
        self.send(pw, guarded)
    }

    /// After the trial: one sample of the smooth ramp to 0 at the rate limit; `None`
    /// once the output is 0.
    pub fn ramp_down(&mut self) -> Option<Shaped> {
        if self.width_us == 0.0 {
            return None;
        }
        let pw = self.limiter.next(self.width_us, 0.0);
        Some(self.send(pw, false))
    }

    fn send(&mut self, pw: f64, guarded: bool) -> Shaped {
        self.width_us = pw;
        Shaped {
            sent_us: self.quantizer.quantize(pw, &self.limiter),
            guarded,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn request() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => -100.0f64..1500.0,
            1 => Just(0.0),
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
        ]
    }

    proptest! {
        // Seeded: the same cases on every run and every machine.
        #![proptest_config(ProptestConfig {
            cases: 256,
            rng_seed: proptest::test_runner::RngSeed::Fixed(24),
            ..ProptestConfig::default()
        })]
        /// Whatever the input asks and however the arm moves: never above the ceiling,
        /// never a rise above the rate limit, 0 stays 0, and the guard's cap holds
        /// (falls to it pass the limiter, its switch-off is immediate).
        #[test]
        fn the_chain_keeps_every_limit(
            steps in proptest::collection::vec((request(), -20.0f64..80.0), 1..400),
            max_us in 1.0f64..1000.0,
            rate_us in 1.0f64..60.0,
            margin_deg in 2.0f64..30.0,
            threshold_us in proptest::option::of(50.0f64..400.0),
        ) {
            let limiter = Limiter::new(max_us, rate_us);
            let mut guard = OvershootGuard::new(margin_deg);
            guard.set_recruitment(
                threshold_us.and_then(|t| Recruitment::from_calibration(t, t + 80.0)),
            );
            let mut chain = OutputChain::new(guard, limiter);
            chain.start_trial();
            let desired = 20f64.to_radians();
            let (ceiling, rate) = (max_us.floor(), rate_us.floor());
            let (mut prev_sent, mut asked_any) = (0.0f64, false);
            for &(asked, angle_deg) in &steps {
                // What the guard allows now: its cap and its rise limit.
                let cap = chain.guard().limit(f64::INFINITY, chain.width_us());
                let prev_width = chain.width_us();
                let out = chain.trial_sample(asked, None);
                let sent = f64::from(out.sent_us);
                prop_assert!(sent <= ceiling, "{sent} above the ceiling {ceiling}");
                prop_assert!(sent <= prev_sent + rate, "rise {prev_sent} → {sent} above {rate}");
                asked_any |= asked > 0.0;
                if !asked_any {
                    prop_assert_eq!(out.sent_us, 0, "nothing asked, something sent");
                }
                if cap <= 0.0 && (asked > 0.5 || chain.guard().ended()) {
                    prop_assert_eq!(out.sent_us, 0, "the guard's off is immediate");
                } else {
                    // A cut is reached at the rate limit; whole µs carry up to 1 µs
                    // of residual, rounded.
                    let bound = cap.max(prev_width - rate_us) + 1.5;
                    prop_assert!(sent <= bound, "{sent} above the guard's cap {cap}");
                }
                let y = angle_deg.to_radians();
                chain.guard_mut().observe(y, desired, desired, sent);
                prev_sent = sent;
            }
            // The ramp down reaches 0 without a rise.
            while let Some(out) = chain.ramp_down() {
                prop_assert!(f64::from(out.sent_us) <= prev_sent + rate);
                prev_sent = f64::from(out.sent_us);
            }
            prop_assert_eq!(prev_sent, 0.0);
        }
    }
}
