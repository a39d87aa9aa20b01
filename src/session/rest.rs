//! Rest that follows the muscle (docs/METHOD.md, "Rest adaptation"). A muscle that
//! does not recover between trials needs more pulse width every trial until the input
//! sits at the session's maximum and the arm falls short: no learning fixes that, a
//! longer rest does. After each trial the plan lengthens the following rests by a step
//! when the input is at the limit, or climbs towards it fast enough to reach it within
//! two trials, up to the session's longest rest. It never shortens them: the muscle
//! that needed the rest still needs it. Pure: the engine asks, sends the event and
//! rests the answer.

use super::fatigue::{MIN_CLIMB_FRACTION, TrialLoad};
use serde::{Deserialize, Serialize};

/// Share of the movement at the limit and short that lengthens the rest: a few samples
/// at the limit already say the muscle has no reserve left.
pub const AT_LIMIT_SHARE: f64 = 0.02;
/// The climb towards the limit is judged over this many consecutive rises.
pub const CLIMB_RISES: usize = 2;
/// At the present climb the maximum is reached within this many trials.
pub const HEADROOM_TRIALS: f64 = 2.0;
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
    if last.limit_share >= AT_LIMIT_SHARE {
        return Some(RestReason::AtLimit {
            share: last.limit_share,
        });
    }
    let w = loads.get(loads.len().checked_sub(CLIMB_RISES + 1)?..)?;
    let rises: Vec<f64> = w.windows(2).map(|p| p[1].peak_us - p[0].peak_us).collect();
    let climb = rises.iter().sum::<f64>() / rises.len() as f64;
    let headroom = (max_pw_us - last.peak_us).max(0.0);
    (rises.iter().all(|r| *r >= MIN_CLIMB_FRACTION * max_pw_us)
        && headroom < HEADROOM_TRIALS * climb)
        .then_some(RestReason::Approaching {
            climb_us_per_trial: climb,
            headroom_us: headroom,
        })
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
            rmse_deg: 1.0,
        }
    }

    #[test]
    fn an_input_climbing_to_its_maximum_lengthens_the_rest_step_by_step_up_to_the_cap() {
        // The moderate-stroke sine: +50 µs a trial towards a 750 µs maximum.
        let mut plan = RestPlan::new(15.0, 45.0);
        let mut loads = vec![];
        let mut changes = vec![];
        for (it, (peak, share)) in [
            (483.0, 0.0),
            (509.0, 0.0),
            (561.0, 0.0),
            (602.0, 0.0),
            (656.0, 0.0),
            (718.0, 0.0),
            (750.0, 0.15),
            (750.0, 0.2),
            (750.0, 0.2),
            (750.0, 0.2),
        ]
        .into_iter()
        .enumerate()
        {
            loads.push(load(it + 1, peak, share));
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
            load(1, 300.0, 0.0),
            load(2, 360.0, 0.0),
            load(3, 420.0, 0.0),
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
    }
}
