//! What a session runs with besides devices and the controller: lengths, trajectory,
//! the limiter and the safety limits (docs/SAFETY.md).

use super::sensor_watch::FrozenRule;
use crate::control::Limiter;
use crate::limits::DEFAULT_OVERSHOOT_MARGIN_DEG;
use crate::signal::Trajectory;

/// Everything a session needs besides devices and the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionConfig {
    pub iterations: usize,
    pub trial_samples: usize,
    pub ts_s: f64,
    pub rest_s: f64,
    /// The longest rest the session may lengthen its rests to when the input nears its
    /// maximum ([`super::rest::RestPlan`]); `rest_s` or less (the default here; the
    /// workflow's plans default to three times `rest_s`) keeps every rest fixed.
    pub max_rest_s: f64,
    pub trajectory: Trajectory,
    pub limiter: Limiter,
    /// Range of motion (zeroed angle, degrees): outside it stimulation stops.
    pub rom_min_deg: f64,
    pub rom_max_deg: f64,
    /// Goniometer zero offset (rad), subtracted from every raw reading.
    pub zero_offset_rad: f64,
    /// Stop when no sample arrived for longer than this.
    pub sensor_silence_ms: f64,
    pub watchdog_ms: u16,
    /// Overshoot guard: when the measured angle is more than this above the desired
    /// angle (°), the pulse width is cut back from the next sample on (docs/SAFETY.md).
    pub overshoot_margin_deg: f64,
    /// When the angle counts as frozen (docs/SAFETY.md).
    pub frozen: FrozenRule,
    /// The profile's daily stimulation limit and what today's records already hold:
    /// the session stops when its own stimulation would take the day past the limit.
    pub daily_limit: Option<DailyLimit>,
}

/// A day's stimulation budget (docs/SAFETY.md, "Daily stimulation limit").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DailyLimit {
    /// Stimulation time allowed per day (s of non-zero output).
    pub limit_s: f64,
    /// Stimulation time today's earlier records hold (s).
    pub used_today_s: f64,
}

impl DailyLimit {
    /// Samples of non-zero output this session may still send.
    pub fn remaining_samples(&self, ts_s: f64) -> u64 {
        ((self.limit_s - self.used_today_s).max(0.0) / ts_s).round() as u64
    }
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            iterations: 10,
            trial_samples: crate::signal::DEFAULT_TRIAL_SAMPLES,
            ts_s: crate::signal::TS_S,
            rest_s: 15.0,
            max_rest_s: 0.0,
            trajectory: Trajectory::default(),
            limiter: Limiter::new(600.0, crate::limits::DEFAULT_RATE_LIMIT_US_PER_SAMPLE),
            rom_min_deg: -15.0,
            rom_max_deg: 120.0,
            zero_offset_rad: 0.0,
            sensor_silence_ms: crate::limits::SENSOR_SILENCE_MS,
            watchdog_ms: crate::limits::WATCHDOG_MS,
            overshoot_margin_deg: DEFAULT_OVERSHOOT_MARGIN_DEG,
            frozen: FrozenRule::default(),
            daily_limit: None,
        }
    }
}
