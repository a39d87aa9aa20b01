//! Rest that follows the muscle (docs/METHOD.md, "Rest adaptation"). A muscle that
//! does not recover between trials needs more pulse width every trial until the input
//! sits at the session's maximum and the arm falls short: no learning fixes that, a
//! longer rest does. After each trial the plan lengthens the following rests by a step
//! when the input is at the limit, climbs towards it fast enough to reach it within
//! two trials, or climbs while the arm stays short at the peak (past the muscle's
//! saturation more pulse width buys no force, whatever the session's maximum), up to
//! the session's longest rest. It never shortens them: the muscle
//! that needed the rest still needs it. Pure: the engine asks, sends the event and
//! rests the answer.

use super::fatigue::{MIN_CLIMB_FRACTION, SHORT_DEG, TrialLoad};
use serde::{Deserialize, Serialize};

/// Share of the movement at the limit and short that lengthens the rest: a few samples
/// at the limit already say the muscle has no reserve left.
pub const AT_LIMIT_SHARE: f64 = 0.02;
/// The climb towards the limit is judged over this many consecutive rises.
pub const CLIMB_RISES: usize = 2;
/// At the present climb the maximum is reached within this many trials.
pub const HEADROOM_TRIALS: f64 = 2.0;
/// An input at the limit lengthens the rest only with the arm more than this short (°,
/// mean) around the desired peak: beyond the error of a tracked trial. Reaching the peak
/// with a few flank samples at the limit is a muscle that has what it needs; a longer
/// rest would only make the next trial overshoot (the rested muscle meets the input
/// learned on the tired one).
pub const PEAK_SHORT_DEG: f64 = 1.0;
/// An input climbing over [`CLIMB_RISES`] trials while the shortfall at the peak fell
/// by less than this fraction is not answered by the muscle.
pub const UNANSWERED_FALL: f64 = 0.25;
/// Trials the controller needs to follow a muscle rested longer: no rest is lengthened
/// before the last this many trials of a session (a lengthening before trial 9 of 10
/// took a tracked arm from 0.71° to 1.51°, and the final trial still ended 0.91°).
pub const RELEARN_TRIALS: usize = 2;
/// One lengthening adds this fraction of the session's nominal rest (whole seconds) ...
pub const STEP_FRACTION: f64 = 0.5;
/// ... but at least this much (s).
pub const MIN_STEP_S: f64 = 5.0;
/// The longest rest a session may reach, as a multiple of its nominal rest, unless the
/// operator set it.
pub use crate::limits::DEFAULT_MAX_REST_FACTOR as DEFAULT_MAX_FACTOR;

/// Why the rest was lengthened.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum RestReason {
    /// The input sat at the maximum for `share` of the movement with the arm short.
    AtLimit { share: f64 },
    /// The peak input climbed `climb_us_per_trial` a trial, `headroom_us` below the
    /// maximum.
    Approaching {
        climb_us_per_trial: f64,
        headroom_us: f64,
    },
    /// The peak input climbed `climb_us_per_trial` a trial while the arm stayed
    /// `shortfall_deg` short at the desired peak: the muscle does not answer more input.
    Unanswered {
        climb_us_per_trial: f64,
        shortfall_deg: f64,
    },
}

/// One lengthening: after which trial, from and to how long.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RestChange {
    pub iteration: usize,
    pub from_s: f64,
    pub to_s: f64,
    #[serde(flatten)]
    pub reason: RestReason,
}

impl RestChange {
    /// The change in one sentence.
    pub fn message(&self) -> String {
        let why = match self.reason {
            RestReason::AtLimit { share } => format!(
                "the pulse width sat at its maximum for {:.0} % of the movement",
                share * 100.0
            ),
            RestReason::Approaching {
                climb_us_per_trial,
                headroom_us,
            } => format!(
                "the pulse width climbs {climb_us_per_trial:.0} µs a trial, {headroom_us:.0} µs below its maximum"
            ),
            RestReason::Unanswered {
                climb_us_per_trial,
                shortfall_deg,
            } => format!(
                "the pulse width climbs {climb_us_per_trial:.0} µs a trial while the arm stays {shortfall_deg:.1}° short at the peak"
            ),
        };
        format!(
            "rest lengthened after trial {}: {:.0} → {:.0} s ({why})",
            self.iteration, self.from_s, self.to_s
        )
    }
}

impl std::fmt::Display for RestChange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message())
    }
}

/// The rests of one session.
#[derive(Debug, Clone, PartialEq)]
pub struct RestPlan {
    nominal_s: f64,
    max_s: f64,
    current_s: f64,
}

impl RestPlan {
    /// Rests of `nominal_s`, lengthened up to `max_s` (no adaptation when
    /// `max_s <= nominal_s`).
    pub fn new(nominal_s: f64, max_s: f64) -> Self {
        let nominal_s = nominal_s.max(0.0);
        Self {
            nominal_s,
            max_s: max_s.max(nominal_s),
            current_s: nominal_s,
        }
    }

    /// The rest before the next trial (s).
    pub fn current_s(&self) -> f64 {
        self.current_s
    }

    /// After a completed trial (`loads` oldest first, the latest included): `Some` when
    /// the following rests become longer.
    pub fn after_trial(&mut self, loads: &[TrialLoad], max_pw_us: f64) -> Option<RestChange> {
        if self.current_s >= self.max_s {
            return None;
        }
        let last = loads.last()?;
        let reason = why_lengthen(loads, max_pw_us)?;
        let step = (STEP_FRACTION * self.nominal_s).round().max(MIN_STEP_S);
        let from_s = self.current_s;
        self.current_s = (self.current_s + step).min(self.max_s);
        Some(RestChange {
            iteration: last.iteration,
            from_s,
            to_s: self.current_s,
            reason,
        })
    }
}

/// Whether the latest trial asks for a longer rest, and why.
fn why_lengthen(loads: &[TrialLoad], max_pw_us: f64) -> Option<RestReason> {
    let last = loads.last()?;
    // An arm past its peak will be given less input next trial: the climb ends there.
    if last.peak_shortfall_deg <= 0.0 {
        return None;
    }
    if last.limit_share >= AT_LIMIT_SHARE && last.peak_shortfall_deg > PEAK_SHORT_DEG {
        return Some(RestReason::AtLimit {
            share: last.limit_share,
        });
    }
    let w = loads.get(loads.len().checked_sub(CLIMB_RISES + 1)?..)?;
    let rises: Vec<f64> = w.windows(2).map(|p| p[1].peak_us - p[0].peak_us).collect();
    let climb = rises.iter().sum::<f64>() / rises.len() as f64;
    let headroom = (max_pw_us - last.peak_us).max(0.0);
    if !rises.iter().all(|r| *r >= MIN_CLIMB_FRACTION * max_pw_us) {
        return None;
    }
    if headroom < HEADROOM_TRIALS * climb {
        return Some(RestReason::Approaching {
            climb_us_per_trial: climb,
            headroom_us: headroom,
        });
    }
    let short = last.peak_shortfall_deg;
    (short > SHORT_DEG && short > (1.0 - UNANSWERED_FALL) * w[0].peak_shortfall_deg).then_some(
        RestReason::Unanswered {
            climb_us_per_trial: climb,
            shortfall_deg: short,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(it: usize, peak_us: f64, limit_share: f64) -> TrialLoad {
        TrialLoad {
            iteration: it,
            peak_us,
            limit_share,
            shortfall_deg: if limit_share > 0.0 { 3.0 } else { 0.0 },
            peak_shortfall_deg: 3.0,
            rmse_deg: 1.0,
        }
    }

    #[test]
    fn an_input_climbing_to_its_maximum_lengthens_the_rest_step_by_step_up_to_the_cap() {
        // The moderate-stroke sine: +50 µs a trial towards a 750 µs maximum.
        let mut plan = RestPlan::new(15.0, 45.0);
        let mut loads = vec![];
        let mut changes = vec![];
        // (peak µs, share at the limit, shortfall at the desired peak °)
        for (it, (peak, share, short)) in [
            (483.0, 0.0, 9.1),
            (509.0, 0.0, 7.8),
            (561.0, 0.0, 2.7),
            (602.0, 0.0, 2.2),
            (656.0, 0.0, 1.5),
            (718.0, 0.0, 2.0),
            (750.0, 0.15, 3.0),
            (750.0, 0.2, 3.0),
            (750.0, 0.2, 3.0),
            (750.0, 0.2, 3.0),
        ]
        .into_iter()
        .enumerate()
        {
            loads.push(TrialLoad {
                peak_shortfall_deg: short,
                ..load(it + 1, peak, share)
            });
            if let Some(c) = plan.after_trial(&loads, 750.0) {
                changes.push(c);
            }
        }
        let at: Vec<(usize, f64)> = changes.iter().map(|c| (c.iteration, c.to_s)).collect();
        // Trial 5: 656 µs after +41/+54 µs, 94 µs left < 2 × 47.5 µs.
        assert_eq!(
            at,
            vec![(5, 23.0), (6, 31.0), (7, 39.0), (8, 45.0)],
            "{changes:?}"
        );
        assert!(matches!(changes[0].reason, RestReason::Approaching { .. }));
        assert!(matches!(changes[2].reason, RestReason::AtLimit { .. }));
        assert_eq!(plan.current_s(), 45.0);
        assert!(
            changes[0].message().contains("15 → 23 s"),
            "{}",
            changes[0].message()
        );
    }

    #[test]
    fn learning_far_from_the_limit_or_a_steady_input_keeps_the_rest() {
        let mut plan = RestPlan::new(15.0, 45.0);
        // Learning from below: +60 µs a trial but 300 µs of headroom.
        let far = [
            at_peak(1, 300.0, 9.0),
            at_peak(2, 360.0, 6.0),
            at_peak(3, 420.0, 3.0),
        ];
        assert_eq!(plan.after_trial(&far, 750.0), None);
        // Close to the limit but steady: what this arm needs, and it has it.
        let steady = [
            load(4, 700.0, 0.0),
            load(5, 705.0, 0.0),
            load(6, 706.0, 0.0),
        ];
        assert_eq!(plan.after_trial(&steady, 750.0), None);
        // One sample in a hundred at the limit is the rate limiter, not the muscle.
        assert_eq!(plan.after_trial(&[load(7, 750.0, 0.01)], 750.0), None);
        assert_eq!(plan.current_s(), 15.0);
    }

    fn at_peak(it: usize, peak_us: f64, peak_shortfall_deg: f64) -> TrialLoad {
        TrialLoad {
            peak_shortfall_deg,
            ..load(it, peak_us, 0.0)
        }
    }

    #[test]
    fn an_input_the_muscle_no_longer_answers_lengthens_the_rest() {
        // The built-in stroke-1 arm on sine:50 (saturation 500 µs, maximum 600 µs): the
        // input climbs ~30 µs a trial past the saturation, far from the maximum, while
        // the arm stays 3° short at the peak.
        let mut plan = RestPlan::new(15.0, 45.0);
        let mut loads = vec![];
        let mut changes = vec![];
        for (it, (peak, short)) in [
            (348.0, 11.6),
            (367.0, 10.1),
            (395.0, 6.0),
            (420.0, 4.7),
            (445.0, 4.3),
            (475.0, 3.2),
            (507.0, 3.0),
            (536.0, 3.2),
        ]
        .into_iter()
        .enumerate()
        {
            loads.push(at_peak(it + 1, peak, short));
            changes.extend(plan.after_trial(&loads, 600.0));
        }
        // While the shortfall still fell by a quarter in two trials, learning was
        // answering; from trial 8 on it is not.
        assert_eq!(changes.len(), 1, "{changes:?}");
        assert_eq!(changes[0].iteration, 8);
        let RestReason::Unanswered {
            climb_us_per_trial,
            shortfall_deg,
        } = changes[0].reason
        else {
            panic!("{changes:?}")
        };
        assert!((climb_us_per_trial - 30.5).abs() < 1e-9 && shortfall_deg == 3.2);
        assert!(
            changes[0].message().contains("3.2° short at the peak"),
            "{}",
            changes[0].message()
        );
        // A climb with the shortfall within the noise is learning that is done.
        let mut plan = RestPlan::new(15.0, 45.0);
        let small = [
            at_peak(1, 475.0, 1.5),
            at_peak(2, 507.0, 1.5),
            at_peak(3, 536.0, 1.5),
        ];
        assert_eq!(plan.after_trial(&small, 600.0), None);
    }

    #[test]
    fn an_arm_that_reached_its_peak_keeps_its_rest() {
        // A few flank samples at the limit with the climb over and the arm at its peak,
        // or an input racing towards the limit with the arm already past the peak: a
        // longer rest would only make the next trial overshoot.
        let mut plan = RestPlan::new(15.0, 45.0);
        let flank = TrialLoad {
            limit_share: 0.022,
            ..at_peak(9, 700.0, 0.45)
        };
        assert_eq!(plan.after_trial(&[flank], 700.0), None);
        let past = [
            at_peak(5, 587.0, 1.9),
            at_peak(6, 640.0, 2.3),
            at_peak(7, 690.0, -0.6),
        ];
        assert_eq!(plan.after_trial(&past, 700.0), None);
        // The same climb with the arm just reaching its peak will fall short next trial.
        let short = [
            at_peak(5, 587.0, 1.9),
            at_peak(6, 640.0, 2.3),
            at_peak(7, 690.0, 0.6),
        ];
        assert!(matches!(
            plan.after_trial(&short, 700.0).map(|c| c.reason),
            Some(RestReason::Approaching { .. })
        ));
    }

    #[test]
    fn a_fixed_rest_never_changes() {
        let mut plan = RestPlan::new(15.0, 15.0);
        assert_eq!(plan.after_trial(&[load(1, 750.0, 0.5)], 750.0), None);
        let mut zero = RestPlan::new(0.0, 0.0);
        assert_eq!(zero.after_trial(&[load(1, 750.0, 0.5)], 750.0), None);
        assert_eq!(zero.current_s(), 0.0);
    }

    #[test]
    fn the_change_round_trips_through_json() {
        let c = RestChange {
            iteration: 3,
            from_s: 15.0,
            to_s: 23.0,
            reason: RestReason::AtLimit { share: 0.2 },
        };
        let j = serde_json::to_value(c).unwrap();
        assert_eq!(j["reason"], "at_limit");
        assert_eq!(serde_json::from_value::<RestChange>(j).unwrap(), c);
        let u = RestChange {
            reason: RestReason::Unanswered {
                climb_us_per_trial: 30.0,
                shortfall_deg: 3.2,
            },
            ..c
        };
        let j = serde_json::to_value(u).unwrap();
        assert_eq!(j["reason"], "unanswered");
        assert_eq!(j["shortfall_deg"], 3.2);
        assert_eq!(serde_json::from_value::<RestChange>(j).unwrap(), u);
    }
}
