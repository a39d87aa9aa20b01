//! The stimulation limiter: where docs/SAFETY.md's clamp and rate limit live. Every
//! controller's output passes through it before it reaches a stimulator.

use serde::{Deserialize, Serialize};

use crate::limits::hard_max_pw_us;

/// Whole-µs commands with sub-µs average resolution: the stimulator takes integer
/// pulse widths (FSP/1 SET is a u16), so each command carries the previous rounding
/// residual forward (error diffusion). The arm low-passes at about 1 Hz, so what it
/// feels is the average; on the steep part of a recruitment curve (≈ 1.6° per µs on
/// unimpaired-1 near 50°) plain rounding alone would leave a degree of error no ILC
/// can learn away. Never above the limiter's maximum, never a rise larger than its
/// rate limit (whole µs), a fall at most as fast as asked, and 0 stays exactly 0.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PulseQuantizer {
    residual: f64,
    last: f64,
}

impl PulseQuantizer {
    /// The whole-µs pulse width to send for the width `pw_us` the limiter allowed.
    pub fn quantize(&mut self, pw_us: f64, limiter: &Limiter) -> u16 {
        if pw_us.is_nan() || pw_us <= 0.0 {
            self.residual = 0.0;
            self.last = 0.0;
            return 0;
        }
        let top = limiter.max_pw_us.floor();
        let mut cmd = (pw_us + self.residual).round().clamp(0.0, top);
        let step = limiter.max_step_us.floor();
        if step >= 1.0 {
            // Never a rise above the rate limit; a fall may be immediate (the limiter
            // limits the controller's falls; the overshoot guard's switch-off acts at once).
            cmd = cmd.min(self.last + step);
            if pw_us >= self.last - step {
                cmd = cmd.max(self.last - step);
            }
        }
        self.residual = (pw_us + self.residual - cmd).clamp(-1.0, 1.0);
        self.last = cmd;
        cmd as u16
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Limiter {
    /// Profile maximum pulse width (µs), itself capped at [`crate::limits::HARD_MAX_PW_US`].
    pub max_pw_us: f64,
    /// Largest change between two consecutive samples (µs per 10 ms).
    pub max_step_us: f64,
}

impl Limiter {
    pub fn new(max_pw_us: f64, max_step_us: f64) -> Self {
        Self {
            max_pw_us: if max_pw_us.is_finite() {
                max_pw_us.clamp(0.0, hard_max_pw_us())
            } else {
                0.0
            },
            max_step_us: if max_step_us.is_finite() {
                max_step_us.max(0.0)
            } else {
                0.0
            },
        }
    }

    /// Next safe pulse width given the previous applied one. NaN requests mean zero.
    pub fn next(&self, previous_us: f64, requested_us: f64) -> f64 {
        let req = if requested_us.is_finite() {
            requested_us
        } else {
            0.0
        };
        let req = req.clamp(0.0, self.max_pw_us);
        let prev = previous_us.clamp(0.0, self.max_pw_us);
        req.clamp(prev - self.max_step_us, prev + self.max_step_us)
    }

    /// A whole trial's input from rest (previous = 0), in place of the controller's request.
    pub fn limit_trial(&self, requested_us: &[f64]) -> Vec<f64> {
        let mut prev = 0.0;
        requested_us
            .iter()
            .map(|&r| {
                prev = self.next(prev, r);
                prev
            })
            .collect()
    }

    /// Samples a smooth ramp to zero from `from_us` takes (end of trial).
    pub fn ramp_down(&self, from_us: f64) -> Vec<f64> {
        let mut out = Vec::new();
        let mut pw = from_us.clamp(0.0, self.max_pw_us);
        while pw > 0.0 {
            pw = self.next(pw, 0.0);
            out.push(pw);
            if self.max_step_us == 0.0 {
                out.push(0.0);
                break;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantizer_keeps_the_average_and_the_limits() {
        let lim = Limiter::new(600.0, 20.0);
        let mut q = PulseQuantizer::default();
        let mut pw = 0.0;
        let cmds: Vec<u16> = (0..1000)
            .map(|_| {
                pw = lim.next(pw, 250.3);
                q.quantize(pw, &lim)
            })
            .collect();
        // The rate limit holds for what is sent, too.
        assert!(
            cmds.windows(2).all(|w| w[0].abs_diff(w[1]) <= 20),
            "{cmds:?}"
        );
        let cmds = &cmds[100..];
        let mean = cmds.iter().map(|&c| c as f64).sum::<f64>() / cmds.len() as f64;
        assert!((mean - 250.3).abs() < 0.01, "mean {mean}");
        assert!(cmds.iter().all(|&c| c == 250 || c == 251));
        // Plain rounding would send 250 every time: a 0.3 µs bias.
        assert!(cmds.contains(&251));
        // Never above the maximum, even with a residual pushing up.
        let top = Limiter::new(599.7, 1000.0);
        let mut q = PulseQuantizer::default();
        q.quantize(599.6, &top);
        assert!((0..50).all(|_| q.quantize(599.7, &top) <= 599));
        // Zero is zero, whatever the residual.
        assert_eq!(q.quantize(0.0, &lim), 0);
        assert_eq!(q.quantize(f64::NAN, &lim), 0);
    }
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn never_exceeds_max_or_rate(reqs in proptest::collection::vec(prop_oneof![
            -1e6f64..1e6, Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)], 1..300),
            max in 0.0f64..2000.0, step in 0.0f64..200.0) {
            let l = Limiter::new(max, step);
            let out = l.limit_trial(&reqs);
            let mut prev = 0.0;
            for &o in &out {
                prop_assert!((0.0..=hard_max_pw_us()).contains(&o));
                prop_assert!(o <= l.max_pw_us);
                prop_assert!((o - prev).abs() <= step + 1e-9);
                prev = o;
            }
            let down = l.ramp_down(prev);
            prop_assert_eq!(down.last().copied().unwrap_or(0.0), 0.0);
        }
    }
}
