//! Fatigue made visible (docs/METHOD.md, "Fatigue during a session"). A tiring muscle
//! needs more and more pulse width for the same angle: the ILC raises the input trial
//! after trial until it sits at the session's maximum and the arm still falls short.
//! The learning cannot fix that; the operator can (longer rest, a higher limit, stop
//! for today). Pure functions over a trial's samples; the engine reports the first
//! finding of a session once.

use serde::{Deserialize, Serialize};

/// A sample within this many µs of the session's maximum counts as "at the limit"
/// (the quantiser and the rate limiter leave the last few µs).
pub const AT_LIMIT_US: f64 = 5.0;
/// A measured angle more than this below the desired one falls short (°): above the
/// goniometer's noise and the error of a well-tracked trial.
pub const SHORT_DEG: f64 = 2.0;
/// At-limit-and-short for at least this share of the movement (the samples whose
/// desired angle is above half its peak) is a finding.
pub const AT_LIMIT_SHARE: f64 = 0.10;
/// The climbing sign looks at this many trials, the latest included.
pub const CLIMB_TRIALS: usize = 3;
/// Each trial's peak input rose by at least this fraction of the maximum ...
pub const MIN_CLIMB_FRACTION: f64 = 0.02;
/// ... while the RMSE fell by less than this fraction over those trials ...
pub const STALL_FALL: f64 = 0.10;
/// ... and at that pace the maximum is reached within this many trials.
pub const HEADROOM_TRIALS: f64 = 2.0;

/// What one completed trial says about the load on the muscle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrialLoad {
    pub iteration: usize,
    /// Largest pulse width sent in the trial (µs).
    pub peak_us: f64,
    /// Share of the movement (desired above half its peak) at the limit and short.
    pub limit_share: f64,
    /// Mean shortfall (°) over those samples (0 when there are none).
    pub shortfall_deg: f64,
    /// Mean shortfall (°) around the desired peak (desired at or above
    /// [`PEAK_REGION`] of its peak; negative when the arm went past it): what the
    /// muscle could not deliver where the most force is needed.
    #[serde(default)]
    pub peak_shortfall_deg: f64,
    pub rmse_deg: f64,
}

/// The samples whose desired angle is at or above this fraction of its peak are the
/// peak region of a trial.
pub const PEAK_REGION: f64 = 0.8;

impl TrialLoad {
    /// From the trial's desired y_d(k+1), applied u(k) and measured y(k+1) (rad, µs).
    pub fn of_trial(
        iteration: usize,
        desired_rad: &[f64],
        applied_us: &[f64],
        measured_rad: &[f64],
        max_pw_us: f64,
        rmse_deg: f64,
    ) -> Self {
        let n = desired_rad
            .len()
            .min(applied_us.len())
            .min(measured_rad.len());
        let peak = desired_rad[..n].iter().cloned().fold(0.0f64, f64::max);
        let half = 0.5 * peak;
        let (mut movement, mut short, mut gap) = (0usize, 0usize, 0.0f64);
        let (mut at_peak, mut peak_gap) = (0usize, 0.0f64);
        for k in 0..n {
            if peak > 0.0 && desired_rad[k] >= PEAK_REGION * peak {
                at_peak += 1;
                peak_gap += (desired_rad[k] - measured_rad[k]).to_degrees();
            }
            if half <= 0.0 || desired_rad[k] <= half {
                continue;
            }
            movement += 1;
            let miss = (desired_rad[k] - measured_rad[k]).to_degrees();
            if applied_us[k] >= max_pw_us - AT_LIMIT_US && miss > SHORT_DEG {
                short += 1;
                gap += miss;
            }
        }
        Self {
            iteration,
            peak_us: applied_us[..n].iter().cloned().fold(0.0f64, f64::max),
            limit_share: if movement > 0 {
                short as f64 / movement as f64
            } else {
                0.0
            },
            shortfall_deg: if short > 0 { gap / short as f64 } else { 0.0 },
            peak_shortfall_deg: if at_peak > 0 {
                peak_gap / at_peak as f64
            } else {
                0.0
            },
            rmse_deg,
        }
    }
}

/// Why fatigue is suspected.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "sign", rename_all = "snake_case")]
pub enum FatigueSign {
    /// The input sat at the maximum for `share` of the movement while the arm stayed
    /// `shortfall_deg` short of the desired angle there.
    AtLimit { share: f64, shortfall_deg: f64 },
    /// The peak input climbed `climb_us_per_trial` each trial while the error no longer
    /// fell, `headroom_us` below the maximum.
    Climbing {
        climb_us_per_trial: f64,
        headroom_us: f64,
    },
}

/// A fatigue finding: after which trial, why, and the load then.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FatigueFinding {
    pub iteration: usize,
    #[serde(flatten)]
    pub sign: FatigueSign,
    pub peak_us: f64,
    pub max_pw_us: f64,
    /// The longest rest (s) the session lengthens its own rests to (docs/METHOD.md,
    /// "Rest adaptation"); `None` when its rests are fixed. The advice depends on it:
    /// "rest longer" is no advice to an operator whose session already does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub longest_rest_s: Option<f64>,
}

/// What an operator can do about it, in the order a therapist would try it.
pub const ADVICE: &str = "rest longer between trials, raise the maximum pulse width if the electrode check allows it, or stop for today";

impl FatigueFinding {
    /// The finding in one sentence (without the advice).
    pub fn message(&self) -> String {
        match self.sign {
            FatigueSign::AtLimit {
                share,
                shortfall_deg,
            } => format!(
                "fatigue suspected after trial {}: the pulse width sat at the {:.0} µs maximum for {:.0} % of the movement and the arm stayed {:.1}° short",
                self.iteration,
                self.max_pw_us,
                share * 100.0,
                shortfall_deg
            ),
            FatigueSign::Climbing {
                climb_us_per_trial,
                headroom_us,
            } => format!(
                "fatigue suspected after trial {}: the pulse width climbs {:.0} µs a trial ({:.0} of {:.0} µs, {:.0} µs left) while the error no longer falls",
                self.iteration, climb_us_per_trial, self.peak_us, self.max_pw_us, headroom_us
            ),
        }
    }

    /// What to do about it.
    pub fn advice(&self) -> String {
        match self.longest_rest_s {
            Some(l) => format!(
                "the session lengthens its rests itself (up to {l:.0} s); raise the maximum pulse width if the electrode check allows it, or stop for today"
            ),
            None => ADVICE.to_string(),
        }
    }
}

impl std::fmt::Display for FatigueFinding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message())
    }
}

/// A finding as records and `--json` keep it: the numbers, the sentence, the advice.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FatigueNote {
    #[serde(flatten)]
    pub finding: FatigueFinding,
    pub message: String,
    pub advice: String,
}

impl From<FatigueFinding> for FatigueNote {
    fn from(f: FatigueFinding) -> Self {
        Self {
            finding: f,
            message: f.message(),
            advice: f.advice(),
        }
    }
}

/// The finding for the latest of `loads` (oldest first), if any.
pub fn assess(loads: &[TrialLoad], max_pw_us: f64) -> Option<FatigueFinding> {
    let last = loads.last()?;
    let finding = |sign| FatigueFinding {
        iteration: last.iteration,
        sign,
        peak_us: last.peak_us,
        max_pw_us,
        longest_rest_s: None,
    };
    if last.limit_share >= AT_LIMIT_SHARE {
        return Some(finding(FatigueSign::AtLimit {
            share: last.limit_share,
            shortfall_deg: last.shortfall_deg,
        }));
    }
    let w = loads.get(loads.len().checked_sub(CLIMB_TRIALS)?..)?;
    let climbs: Vec<f64> = w.windows(2).map(|p| p[1].peak_us - p[0].peak_us).collect();
    let min_climb = MIN_CLIMB_FRACTION * max_pw_us;
    let climb = climbs.iter().sum::<f64>() / climbs.len() as f64;
    let headroom = (max_pw_us - last.peak_us).max(0.0);
    let stalled = last.rmse_deg >= (1.0 - STALL_FALL) * w[0].rmse_deg;
    (climbs.iter().all(|c| *c >= min_climb) && stalled && headroom < HEADROOM_TRIALS * climb).then(
        || {
            finding(FatigueSign::Climbing {
                climb_us_per_trial: climb,
                headroom_us: headroom,
            })
        },
    )
}

/// Follows a session's trials and reports the first finding once.
#[derive(Debug, Clone, PartialEq)]
pub struct FatigueWatch {
    max_pw_us: f64,
    longest_rest_s: Option<f64>,
    loads: Vec<TrialLoad>,
    reported: bool,
}

impl FatigueWatch {
    pub fn new(max_pw_us: f64) -> Self {
        Self {
            max_pw_us,
            longest_rest_s: None,
            loads: Vec::new(),
            reported: false,
        }
    }

    /// A session whose rests lengthen up to `longest_rest_s` (its findings say so).
    pub fn with_adaptive_rest(mut self, longest_rest_s: Option<f64>) -> Self {
        self.longest_rest_s = longest_rest_s;
        self
    }

    /// The session's trials so far, oldest first.
    pub fn loads(&self) -> &[TrialLoad] {
        &self.loads
    }

    /// Add a completed trial; `Some` the first time the session shows fatigue.
    pub fn observe(&mut self, load: TrialLoad) -> Option<FatigueFinding> {
        self.loads.push(load);
        if self.reported {
            return None;
        }
        let f = assess(&self.loads, self.max_pw_us)?;
        self.reported = true;
        Some(FatigueFinding {
            longest_rest_s: self.longest_rest_s,
            ..f
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bell-like movement of `n` samples up to `peak_deg`.
    fn movement(n: usize, peak_deg: f64) -> Vec<f64> {
        (0..n)
            .map(|k| {
                let x = (k as f64 / n as f64 - 0.5) * 6.0;
                (peak_deg * (-x * x).exp()).to_radians()
            })
            .collect()
    }

    fn load(it: usize, peak_us: f64, rmse_deg: f64) -> TrialLoad {
        TrialLoad {
            iteration: it,
            peak_us,
            limit_share: 0.0,
            shortfall_deg: 0.0,
            peak_shortfall_deg: 0.0,
            rmse_deg,
        }
    }

    #[test]
    fn input_at_the_limit_with_the_arm_short_is_fatigue() {
        let d = movement(400, 50.0);
        // The input saturates at 600 µs over the movement; the arm reaches 80 % of it.
        let u: Vec<f64> = d
            .iter()
            .map(|y| (y.to_degrees() * 30.0).min(600.0))
            .collect();
        let y: Vec<f64> = d.iter().map(|y| 0.8 * y).collect();
        let l = TrialLoad::of_trial(4, &d, &u, &y, 600.0, 5.0);
        assert_eq!(l.peak_us, 600.0);
        assert!(l.limit_share > 0.5, "{l:?}");
        assert!(l.shortfall_deg > SHORT_DEG, "{l:?}");
        let f = assess(&[l], 600.0).expect("fatigue");
        assert_eq!(f.iteration, 4);
        assert!(matches!(f.sign, FatigueSign::AtLimit { .. }));
        assert!(f.message().contains("600 µs maximum"), "{}", f.message());
    }

    #[test]
    fn at_the_limit_but_on_target_or_below_it_short_is_not() {
        let d = movement(400, 50.0);
        let sat: Vec<f64> = d
            .iter()
            .map(|y| (y.to_degrees() * 30.0).min(600.0))
            .collect();
        // At the limit and tracking: the limit is just what this arm needs.
        let on = TrialLoad::of_trial(1, &d, &sat, &d, 600.0, 0.3);
        assert_eq!(on.limit_share, 0.0);
        // Short but with headroom: the learning is still on its way.
        let low: Vec<f64> = sat.iter().map(|u| 0.5 * u).collect();
        let short: Vec<f64> = d.iter().map(|y| 0.8 * y).collect();
        let l = TrialLoad::of_trial(1, &d, &low, &short, 600.0, 5.0);
        assert_eq!(l.limit_share, 0.0);
        assert_eq!(assess(&[on], 600.0), None);
        assert_eq!(assess(&[l], 600.0), None);
    }

    #[test]
    fn a_climbing_input_with_a_stalled_error_near_the_limit_is_fatigue() {
        // The stroke-1 sine shape: +30 µs a trial, RMSE down by 5 % only.
        let loads = [
            load(7, 497.0, 2.36),
            load(8, 527.0, 2.28),
            load(9, 561.0, 2.24),
        ];
        let f = assess(&loads, 600.0).expect("fatigue");
        assert_eq!(f.iteration, 9);
        match f.sign {
            FatigueSign::Climbing {
                climb_us_per_trial,
                headroom_us,
            } => {
                assert!((climb_us_per_trial - 32.0).abs() < 1e-9);
                assert!((headroom_us - 39.0).abs() < 1e-9);
            }
            s => panic!("{s:?}"),
        }
        // Far from the limit, still learning, or a flat input: no finding.
        assert_eq!(assess(&loads[..2], 600.0), None);
        let far = [
            load(1, 297.0, 2.36),
            load(2, 327.0, 2.28),
            load(3, 361.0, 2.24),
        ];
        assert_eq!(assess(&far, 600.0), None);
        let learning = [
            load(7, 497.0, 3.0),
            load(8, 527.0, 2.5),
            load(9, 561.0, 2.0),
        ];
        assert_eq!(assess(&learning, 600.0), None);
        let flat = [
            load(7, 266.0, 0.32),
            load(8, 268.0, 0.32),
            load(9, 269.0, 0.33),
        ];
        assert_eq!(assess(&flat, 550.0), None);
    }

    #[test]
    fn the_watch_reports_once_per_session() {
        let mut w = FatigueWatch::new(600.0);
        let at = TrialLoad {
            limit_share: 0.3,
            shortfall_deg: 4.0,
            ..load(1, 600.0, 5.0)
        };
        assert!(w.observe(at).is_some());
        assert_eq!(w.observe(TrialLoad { iteration: 2, ..at }), None);
    }

    #[test]
    fn the_finding_round_trips_through_json() {
        let f = FatigueFinding {
            iteration: 3,
            sign: FatigueSign::AtLimit {
                share: 0.25,
                shortfall_deg: 5.0,
            },
            peak_us: 599.0,
            max_pw_us: 600.0,
            longest_rest_s: None,
        };
        let j = serde_json::to_value(f).unwrap();
        assert_eq!(j["sign"], "at_limit");
        assert!(j.get("longest_rest_s").is_none());
        assert_eq!(serde_json::from_value::<FatigueFinding>(j).unwrap(), f);
        assert!(f.advice().starts_with("rest longer"));
        // A session that lengthens its own rests says so instead.
        let adaptive = FatigueFinding {
            longest_rest_s: Some(45.0),
            ..f
        };
        let j = serde_json::to_value(adaptive).unwrap();
        assert_eq!(j["longest_rest_s"], 45.0);
        assert_eq!(
            serde_json::from_value::<FatigueFinding>(j).unwrap(),
            adaptive
        );
        let advice = adaptive.advice();
        assert!(
            advice.contains("lengthens its rests itself (up to 45 s)")
                && !advice.contains("rest longer"),
            "{advice}"
        );
    }
}
