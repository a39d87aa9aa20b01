//! Day-to-day change of a simulated arm (a simulation assumption, docs/SUBJECT.md):
//! electrodes placed anew each day move the motor threshold and the response gain.
//! A subject file's `[day_change]` table says which day's placement the file
//! describes; the recruitment curve's pulse widths (u_dead, u_sat) are scaled by
//! 1 + threshold shift and the maximum torque c1 by 1 + gain shift.

use serde::{Deserialize, Serialize};

/// The `[day_change]` table of a subject file. Without a `seed` and without fixed
/// shifts nothing changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DayChange {
    /// The day's placement: each seed draws a threshold shift in ±`threshold` and a
    /// gain shift in ±`gain` (uniform, deterministic).
    pub seed: Option<u64>,
    /// Largest relative change of the threshold a seed draws (0.20 = ±20 %).
    pub threshold: f64,
    /// Largest relative change of the gain a seed draws (0.25 = ±25 %).
    pub gain: f64,
    /// A fixed threshold shift (fraction, e.g. 0.15), instead of the seed's draw.
    pub threshold_shift: Option<f64>,
    /// A fixed gain shift (fraction), instead of the seed's draw.
    pub gain_shift: Option<f64>,
    /// The day of the programme this placement stands for (1 = the first day), when a
    /// simulated programme runs its days on one real day: the record's programme day.
    pub day: Option<u32>,
}

impl Default for DayChange {
    fn default() -> Self {
        Self {
            seed: None,
            threshold: 0.20,
            gain: 0.25,
            threshold_shift: None,
            gain_shift: None,
            day: None,
        }
    }
}

/// The change of one day, as fractions (0 = as on the day the arm was described).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DayShift {
    /// Relative change of the recruitment curve's pulse widths (threshold).
    pub threshold: f64,
    /// Relative change of the maximum torque (gain).
    pub gain: f64,
    /// The simulated programme day the file stands for (`[day_change] day`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub day: Option<u32>,
}

impl DayChange {
    /// The shift of the day this table describes.
    pub fn shift(&self) -> DayShift {
        use rand::{RngExt, SeedableRng};
        let mut draw = self.seed.map(|s| {
            rand_chacha::ChaCha8Rng::seed_from_u64(s.wrapping_mul(0x9e37_79b9).wrapping_add(0xda7))
        });
        let mut pick = |fixed: Option<f64>, range: f64| {
            let drawn = draw
                .as_mut()
                .map(|r| range * (2.0 * r.random::<f64>() - 1.0))
                .unwrap_or(0.0);
            fixed.unwrap_or(drawn)
        };
        let threshold = pick(self.threshold_shift, self.threshold);
        let gain = pick(self.gain_shift, self.gain);
        DayShift {
            threshold,
            gain,
            day: self.day,
        }
    }

    /// Checks of the table: (field, problem).
    pub fn validate(&self) -> Result<(), (String, String)> {
        for (f, v) in [("threshold", self.threshold), ("gain", self.gain)] {
            if !(v.is_finite() && (0.0..0.9).contains(&v)) {
                return Err((format!("day_change.{f}"), "must be in [0, 0.9)".into()));
            }
        }
        for (f, v) in [
            ("threshold_shift", self.threshold_shift),
            ("gain_shift", self.gain_shift),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v > -0.9 && v < 2.0)
            {
                return Err((format!("day_change.{f}"), "must be in (-0.9, 2)".into()));
            }
        }
        if self.day == Some(0) {
            return Err(("day_change.day".into(), "must be 1 or more".into()));
        }
        Ok(())
    }
}

impl DayShift {
    /// Apply the day's change to an arm.
    pub fn apply(&self, p: &mut super::SubjectParams) {
        let t = 1.0 + self.threshold;
        p.u_dead_us *= t;
        p.u_sat_us *= t;
        p.c1_nm *= 1.0 + self.gain;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_draw_within_the_ranges_and_repeat() {
        let mut seen_t = (f64::MAX, f64::MIN);
        for seed in 0..200 {
            let c = DayChange {
                seed: Some(seed),
                ..DayChange::default()
            };
            let s = c.shift();
            assert_eq!(s, c.shift(), "deterministic");
            assert!(s.threshold.abs() <= 0.20 && s.gain.abs() <= 0.25, "{s:?}");
            seen_t = (seen_t.0.min(s.threshold), seen_t.1.max(s.threshold));
        }
        assert!(seen_t.0 < -0.15 && seen_t.1 > 0.15, "{seen_t:?}");
        assert_eq!(DayChange::default().shift(), DayShift::default());
    }

    #[test]
    fn a_programme_day_is_carried_and_day_zero_refused() {
        let c = DayChange {
            seed: Some(4),
            day: Some(10),
            ..DayChange::default()
        };
        assert_eq!(c.shift().day, Some(10));
        assert!(c.validate().is_ok());
        let zero = DayChange {
            day: Some(0),
            ..DayChange::default()
        };
        assert_eq!(zero.validate().unwrap_err().0, "day_change.day");
    }
}
