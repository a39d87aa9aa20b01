//! Sensor checks (docs/SAFETY.md, "Sensor checks"): every angle sample and every
//! control tick of a stimulating step passes a [`SensorWatch`] — finite values, a
//! sensor clock that never runs backwards and keeps advancing, no jumps faster than an
//! elbow moves, and the [`FrozenRule`] that catches a sensor no longer following the arm.

/// Why the angle sensor's data cannot be trusted (docs/SAFETY.md, "Sensor checks").
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SensorFault {
    /// A reading (angle or time) that is NaN or infinite.
    NotFinite { what: String },
    /// The sensor clock has not advanced for longer than the silence limit (repeated
    /// timestamps within it are accepted: a clock may tick more coarsely than 100 Hz).
    ClockStuck {
        t_s: f64,
        /// How long (host clock) the timestamp had not advanced, ms.
        #[serde(default)]
        stuck_ms: f64,
    },
    /// A sample older than the one before (the sensor clock ran backwards or reset).
    ClockBackwards { previous_t_s: f64, t_s: f64 },
    /// The angle did not move while stimulation above the motor threshold changed.
    Frozen {
        range_deg: f64,
        pw_change_us: f64,
        window_s: f64,
    },
    /// The arm did not move from where it was at low stimulation although it was
    /// stimulated well above its motor threshold for long enough to move it.
    NoResponse {
        /// Largest smoothed movement since the width was last low, °.
        moved_deg: f64,
        /// Highest width sent meanwhile, µs.
        pw_us: f64,
        /// The motor threshold the rule used, µs …
        threshold_us: f64,
        /// … and whether it was measured (electrode check) or assumed.
        measured: bool,
        /// Time above the threshold plus its margin, s.
        above_s: f64,
    },
    /// Jumps faster than an elbow can move, repeated: the readings are not the arm's.
    Glitches {
        count: usize,
        window_s: f64,
        /// The last rejected jump, °, and the time it had, s.
        jump_deg: f64,
        dt_s: f64,
        max_deg_per_s: f64,
    },
}

impl std::fmt::Display for SensorFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SensorFault::NotFinite { what } => write!(f, "{what} is not a finite number"),
            SensorFault::ClockStuck { t_s, stuck_ms } => write!(
                f,
                "sensor clock stuck (timestamp {t_s:.3} s has not advanced for {stuck_ms:.0} ms)"
            ),
            SensorFault::ClockBackwards { previous_t_s, t_s } => write!(
                f,
                "sensor clock ran backwards ({previous_t_s:.3} s → {t_s:.3} s)"
            ),
            SensorFault::Frozen {
                range_deg,
                pw_change_us,
                window_s,
            } => write!(
                f,
                "angle frozen: moved {range_deg:.2}° in {window_s:.1} s while the pulse width changed by {pw_change_us:.0} µs above the motor threshold"
            ),
            SensorFault::NoResponse {
                moved_deg,
                pw_us,
                threshold_us,
                measured,
                above_s,
            } => write!(
                f,
                "angle frozen or no response: the arm moved {moved_deg:.2}° while stimulated up to {pw_us:.0} µs for {above_s:.1} s, above the {} motor threshold of {threshold_us:.0} µs: check the goniometer, the leads and the electrodes{}",
                if *measured { "measured" } else { "assumed" },
                if *measured {
                    ""
                } else {
                    " (an electrode check measures the threshold)"
                }
            ),
            SensorFault::Glitches {
                count,
                window_s,
                jump_deg,
                dt_s,
                max_deg_per_s,
            } => write!(
                f,
                "{count} impossible jumps within {window_s:.0} s (last {jump_deg:.1}° in {:.0} ms; an elbow moves at most {max_deg_per_s:.0}°/s): the readings are not the arm's",
                dt_s * 1e3
            ),
        }
    }
}

/// The frozen-sensor rules (docs/SAFETY.md, "Frozen angle"):
///
/// * **changing stimulation**: within any `window_s`, the commanded pulse width changed
///   by more than `min_pw_change_us` *above* `motor_threshold_us` and the measured angle
///   spanned less than `max_range_deg` — or did not change at all while the width
///   changed by more than [`crate::limits::FROZEN_EXACT_MIN_PW_CHANGE_US`] above the
///   no-response level ([`FrozenRule::response_level_us`]);
/// * **no response**: the arm stayed where it was at low stimulation (≤ half the
///   threshold) while stimulated at or above the threshold plus a margin for long
///   enough to move any arm ([`crate::limits::RESPONSE_MIN_S`], `RESPONSE_DOSE_US_S`).
///
/// Only the part of the stimulation above the threshold counts, so a healthy arm that
/// does not move while the pulse width rises to its threshold (trial start) never
/// triggers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrozenRule {
    pub window_s: f64,
    pub max_range_deg: f64,
    pub min_pw_change_us: f64,
    pub motor_threshold_us: f64,
    /// Whether `motor_threshold_us` was measured on this person (an electrode check):
    /// the no-response rule then allows a smaller margin above it.
    pub threshold_measured: bool,
}

impl Default for FrozenRule {
    fn default() -> Self {
        use crate::limits::*;
        Self {
            window_s: FROZEN_WINDOW_S,
            max_range_deg: FROZEN_MAX_RANGE_DEG,
            min_pw_change_us: FROZEN_MIN_PW_CHANGE_US,
            motor_threshold_us: DEFAULT_MOTOR_THRESHOLD_US,
            threshold_measured: false,
        }
    }
}

impl FrozenRule {
    /// The rule with the motor threshold of the profile's latest electrode check (the
    /// default threshold when it has none or found no response).
    pub fn for_profile(p: &crate::profile::Profile) -> Self {
        let threshold = p
            .electrode_checks
            .iter()
            .rev()
            .find_map(|c| c.threshold_us)
            .filter(|t| t.is_finite() && *t > 0.0 && *t <= crate::limits::hard_max_pw_us());
        match threshold {
            Some(t) => Self {
                motor_threshold_us: t,
                threshold_measured: true,
                ..Self::default()
            },
            None => Self::default(),
        }
    }

    /// The rule for an electrode check, which measures the threshold anew (it may have
    /// moved with the electrodes): the last threshold, or the default, as an assumed
    /// one (the wider margin).
    pub fn for_electrode_check(p: &crate::profile::Profile) -> Self {
        Self {
            threshold_measured: false,
            ..Self::for_profile(p)
        }
    }

    /// Width at and above which the no-response rule counts, µs.
    pub fn response_level_us(&self) -> f64 {
        use crate::limits::*;
        self.motor_threshold_us
            + if self.threshold_measured {
                RESPONSE_MARGIN_MEASURED_US
            } else {
                RESPONSE_MARGIN_ASSUMED_US
            }
    }
}

/// What [`SensorWatch::sample`] made of a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SampleCheck {
    /// Use it.
    Accepted,
    /// A jump faster than an elbow moves from the last accepted sample: a glitch, not
    /// the arm. It is counted and must not be used.
    Glitch { jump_deg: f64, dt_s: f64 },
}

/// Checks every angle sample and every control tick of a stimulating step
/// (docs/SAFETY.md): finite values, a sensor clock that never runs backwards and
/// advances at least every [`crate::limits::SENSOR_SILENCE_MS`], no jumps faster than
/// an elbow moves, and the [`FrozenRule`].
#[derive(Debug, Clone)]
pub struct SensorWatch {
    rule: FrozenRule,
    ts_s: f64,
    last_t_s: Option<f64>,
    /// Host time at which the sensor's timestamp last advanced.
    advanced_at: Option<std::time::Duration>,
    /// The last accepted sample (sensor time s, angle rad).
    last_ok: Option<(f64, f64)>,
    /// Host times of the glitches within the last [`crate::limits::GLITCH_WINDOW_S`].
    recent_glitches: std::collections::VecDeque<std::time::Duration>,
    /// Glitches rejected so far.
    pub glitches: usize,
    /// (zeroed angle rad, commanded pulse width µs) of the last ticks, oldest first.
    ticks: std::collections::VecDeque<(f64, f64)>,
    /// The no-response rule's state.
    response: Response,
}

#[derive(Debug, Clone, Default)]
struct Response {
    /// The last ticks' angles (rad), for the smoothed angle.
    smooth: std::collections::VecDeque<f64>,
    /// The smoothed angle at the last tick at low stimulation (rad).
    reference: Option<f64>,
    moved_deg: f64,
    above_s: f64,
    dose_us_s: f64,
    peak_us: f64,
}

impl SensorWatch {
    pub fn new(rule: FrozenRule, ts_s: f64) -> Self {
        Self {
            rule,
            ts_s,
            last_t_s: None,
            advanced_at: None,
            last_ok: None,
            recent_glitches: Default::default(),
            glitches: 0,
            ticks: Default::default(),
            response: Response::default(),
        }
    }

    /// The rule in force.
    pub fn rule(&self) -> &FrozenRule {
        &self.rule
    }

    /// Check one raw sample, which arrived at host time `host`, before anything uses
    /// it. A [`SampleCheck::Glitch`] must be dropped; glitches that repeat are a fault.
    pub fn sample(
        &mut self,
        s: &crate::device::AngleSample,
        host: std::time::Duration,
    ) -> Result<SampleCheck, SensorFault> {
        use crate::limits::*;
        check_sample(self.last_t_s, s)?;
        if self.last_t_s == Some(s.t_s) {
            let since = host.saturating_sub(self.advanced_at.unwrap_or(host));
            let stuck_ms = since.as_secs_f64() * 1e3;
            if stuck_ms > SENSOR_SILENCE_MS {
                return Err(SensorFault::ClockStuck {
                    t_s: s.t_s,
                    stuck_ms,
                });
            }
        } else {
            self.advanced_at = Some(host);
        }
        self.last_t_s = Some(s.t_s);
        if let Some((t, a)) = self.last_ok {
            let dt_s = (s.t_s - t).max(GLITCH_MIN_DT_S);
            let jump_deg = (s.angle_rad - a).to_degrees().abs();
            if jump_deg > MAX_ELBOW_DEG_PER_S * dt_s + GLITCH_ALLOWANCE_DEG {
                self.glitches += 1;
                let window = std::time::Duration::from_secs_f64(GLITCH_WINDOW_S);
                self.recent_glitches.push_back(host);
                while self
                    .recent_glitches
                    .front()
                    .is_some_and(|g| host.saturating_sub(*g) > window)
                {
                    self.recent_glitches.pop_front();
                }
                if self.recent_glitches.len() >= GLITCH_STOP_COUNT {
                    return Err(SensorFault::Glitches {
                        count: self.recent_glitches.len(),
                        window_s: GLITCH_WINDOW_S,
                        jump_deg,
                        dt_s,
                        max_deg_per_s: MAX_ELBOW_DEG_PER_S,
                    });
                }
                return Ok(SampleCheck::Glitch { jump_deg, dt_s });
            }
        }
        self.last_ok = Some((s.t_s, s.angle_rad));
        Ok(SampleCheck::Accepted)
    }

    /// Check one control tick: the angle the loop uses and the pulse width commanded.
    pub fn tick(&mut self, angle_rad: f64, pw_us: f64) -> Result<(), SensorFault> {
        if !angle_rad.is_finite() {
            return Err(SensorFault::NotFinite {
                what: "zeroed angle".into(),
            });
        }
        self.changing(angle_rad, pw_us)?;
        self.responding(angle_rad, pw_us)
    }

    /// The changing-stimulation rule over the last window of ticks.
    fn changing(&mut self, angle_rad: f64, pw_us: f64) -> Result<(), SensorFault> {
        let n = ((self.rule.window_s / self.ts_s).round() as usize).max(2);
        self.ticks.push_back((angle_rad, pw_us));
        while self.ticks.len() > n {
            self.ticks.pop_front();
        }
        if self.ticks.len() < n {
            return Ok(());
        }
        let (mut amin, mut amax) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut pmin, mut pmax) = (f64::INFINITY, f64::NEG_INFINITY);
        for &(a, p) in &self.ticks {
            amin = amin.min(a);
            amax = amax.max(a);
            pmin = pmin.min(p);
            pmax = pmax.max(p);
        }
        let range_deg = (amax - amin).to_degrees();
        let change_above = pmax - pmin.max(self.rule.motor_threshold_us);
        let frozen = (change_above > self.rule.min_pw_change_us
            && range_deg < self.rule.max_range_deg)
            || (pmax - pmin.max(self.rule.response_level_us())
                > crate::limits::FROZEN_EXACT_MIN_PW_CHANGE_US
                && amax == amin);
        if frozen {
            return Err(SensorFault::Frozen {
                range_deg,
                pw_change_us: change_above,
                window_s: self.rule.window_s,
            });
        }
        Ok(())
    }

    /// The no-response rule.
    fn responding(&mut self, angle_rad: f64, pw_us: f64) -> Result<(), SensorFault> {
        use crate::limits::*;
        let thr = self.rule.motor_threshold_us;
        let r = &mut self.response;
        let n = ((RESPONSE_SMOOTH_S / self.ts_s).round() as usize).max(1);
        r.smooth.push_back(angle_rad);
        while r.smooth.len() > n {
            r.smooth.pop_front();
        }
        let smoothed = r.smooth.iter().sum::<f64>() / r.smooth.len() as f64;
        if pw_us <= RESPONSE_REST_FRACTION * thr {
            *r = Response {
                smooth: std::mem::take(&mut r.smooth),
                reference: Some(smoothed),
                ..Response::default()
            };
            return Ok(());
        }
        // Not judged before the arm was seen at low stimulation (every trial starts there).
        let Some(reference) = r.reference else {
            return Ok(());
        };
        r.moved_deg = r.moved_deg.max((smoothed - reference).abs().to_degrees());
        if r.moved_deg >= RESPONSE_MIN_MOVE_DEG || pw_us < self.rule.response_level_us() {
            return Ok(());
        }
        r.above_s += self.ts_s;
        r.dose_us_s += (pw_us - thr) * self.ts_s;
        r.peak_us = r.peak_us.max(pw_us);
        if r.above_s >= RESPONSE_MIN_S - 1e-9 && r.dose_us_s >= RESPONSE_DOSE_US_S {
            return Err(SensorFault::NoResponse {
                moved_deg: r.moved_deg,
                pw_us: r.peak_us,
                threshold_us: thr,
                measured: self.rule.threshold_measured,
                above_s: r.above_s,
            });
        }
        Ok(())
    }
}

/// A sample is usable if its time and angle are finite and its time is not earlier
/// than the previous sample's (a repeated time is judged by [`SensorWatch::sample`]).
pub fn check_sample(
    previous_t_s: Option<f64>,
    s: &crate::device::AngleSample,
) -> Result<(), SensorFault> {
    if !s.angle_rad.is_finite() {
        return Err(SensorFault::NotFinite {
            what: format!("angle at t = {:.3} s", s.t_s),
        });
    }
    if !s.t_s.is_finite() {
        return Err(SensorFault::NotFinite {
            what: "sample time".into(),
        });
    }
    match previous_t_s {
        Some(p) if s.t_s < p => Err(SensorFault::ClockBackwards {
            previous_t_s: p,
            t_s: s.t_s,
        }),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::device::AngleSample;

    fn sample(t_s: f64, angle_rad: f64) -> AngleSample {
        AngleSample { t_s, angle_rad }
    }

    fn ms(m: u64) -> std::time::Duration {
        std::time::Duration::from_millis(m)
    }

    #[test]
    fn samples_must_be_finite_and_never_earlier() {
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        w.sample(&sample(0.01, 0.1), ms(10)).unwrap();
        w.sample(&sample(0.02, 0.1), ms(20)).unwrap();
        assert!(matches!(
            w.sample(&sample(0.03, f64::NAN), ms(30)),
            Err(SensorFault::NotFinite { .. })
        ));
        assert!(matches!(
            w.sample(&sample(f64::INFINITY, 0.0), ms(30)),
            Err(SensorFault::NotFinite { .. })
        ));
        assert_eq!(
            w.sample(&sample(0.015, 0.1), ms(30)),
            Err(SensorFault::ClockBackwards {
                previous_t_s: 0.02,
                t_s: 0.015
            })
        );
        w.sample(&sample(0.03, 0.1), ms(30)).unwrap();
    }

    #[test]
    fn a_coarse_sensor_clock_is_not_stuck_until_it_stops_for_the_silence_limit() {
        // A clock ticking every 16 ms, sampled at 100 Hz: every other timestamp repeats.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        for k in 0..500u64 {
            let t = (k * 10 / 16 * 16) as f64 / 1e3;
            assert_eq!(
                w.sample(&sample(t, 0.1), ms(10 * k)),
                Ok(SampleCheck::Accepted),
                "k = {k}"
            );
        }
        // A clock that stops: stuck once it has not advanced for more than 50 ms.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        w.sample(&sample(1.0, 0.1), ms(1000)).unwrap();
        for k in 1..=5 {
            w.sample(&sample(1.0, 0.1), ms(1000 + 10 * k)).unwrap();
        }
        assert_eq!(
            w.sample(&sample(1.0, 0.1), ms(1060)),
            Err(SensorFault::ClockStuck {
                t_s: 1.0,
                stuck_ms: 60.0
            })
        );
    }

    #[test]
    fn an_impossible_jump_is_a_glitch_and_repeated_glitches_stop() {
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        w.sample(&sample(0.00, 0.2), ms(0)).unwrap();
        // +100° in 10 ms: dropped, and the next sample is compared with the last good one.
        let spike = 0.2 + 100f64.to_radians();
        assert!(matches!(
            w.sample(&sample(0.01, spike), ms(10)),
            Ok(SampleCheck::Glitch { .. })
        ));
        assert_eq!(w.glitches, 1);
        assert_eq!(
            w.sample(&sample(0.02, 0.21), ms(20)),
            Ok(SampleCheck::Accepted)
        );
        // A fast but possible movement (10° in 10 ms = 1000 °/s) is the arm.
        assert_eq!(
            w.sample(&sample(0.03, 0.21 + 10f64.to_radians()), ms(30)),
            Ok(SampleCheck::Accepted)
        );
        // Three glitches within a second stop.
        w.sample(&sample(0.04, -1.0), ms(40)).unwrap();
        assert!(matches!(
            w.sample(&sample(0.05, 2.5), ms(50)),
            Err(SensorFault::Glitches { count: 3, .. })
        ));
        // … but not three spread over more than a second.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        for k in 0..400u64 {
            let a = if k % 120 == 60 { 2.0 } else { 0.2 };
            w.sample(&sample(k as f64 * 0.01, a), ms(10 * k)).unwrap();
        }
        assert_eq!(w.glitches, 3);
    }

    #[test]
    fn frozen_angle_under_rising_stimulation_is_caught() {
        // Constant angle while the pulse width ramps 100 → 400 µs in 1.5 s.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        let first = (0..150).find(|&k| w.tick(0.2, 100.0 + 2.0 * k as f64).is_err());
        // Stops at the first tick whose 1 s window holds a change of more than 100 µs
        // above the 200 µs threshold: pw = 302 µs at k = 101 …
        assert_eq!(first, Some(101), "{first:?}");
        // … as it does with a live sensor's noise (±0.02°).
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        let first = (0..150).find(|&k| {
            let a = 0.2 + (0.02f64).to_radians() * if k % 2 == 0 { 1.0 } else { -1.0 };
            w.tick(a, 100.0 + 2.0 * k as f64).is_err()
        });
        assert_eq!(first, Some(101), "{first:?}");
    }

    #[test]
    fn healthy_arm_below_threshold_is_not_frozen() {
        // Trial start: a still (noiseless) arm while the pulse width rises 0 → 199 µs,
        // then a steady stimulation above threshold with the arm at rest: no stop.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        for k in 0..200 {
            w.tick(0.0, (k as f64).min(199.0)).unwrap();
        }
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        for _ in 0..300 {
            w.tick(0.5, 450.0).unwrap();
        }
        // A moving arm under a large change is fine too.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        for k in 0..300 {
            let pw = 200.0 + (k % 100) as f64 * 3.0;
            w.tick(0.5 + 0.002 * k as f64, pw).unwrap();
        }
        // A profile threshold of 350 µs: a ramp 200 → 440 µs of a still arm (not at rest
        // for the no-response rule, which has not seen it at low stimulation).
        let mut w = SensorWatch::new(
            FrozenRule {
                motor_threshold_us: 350.0,
                ..FrozenRule::default()
            },
            0.01,
        );
        for k in 0..120 {
            w.tick(0.0, 200.0 + 2.0 * k as f64 + 1e-3 * (k % 2) as f64)
                .unwrap();
        }
    }

    #[test]
    fn an_exactly_constant_angle_is_frozen_at_any_width_that_changes() {
        // A profile threshold of 310 µs and widths 310…400 µs: within 100 µs of it, so
        // the wide rule cannot see it, but no live sensor repeats one value for 1 s.
        let rule = FrozenRule {
            motor_threshold_us: 310.0,
            threshold_measured: true,
            ..FrozenRule::default()
        };
        let mut w = SensorWatch::new(rule, 0.01);
        let first =
            (0..300).find(|&k| w.tick(0.3, 330.0 + 30.0 * (k as f64 * 0.05).sin()).is_err());
        assert!(first.is_some_and(|k| k <= 100), "{first:?}");
        // The same widths with a noisy (live) reading of a still arm: no stop from this
        // rule (the arm moved < 0.1° but the width changed < 100 µs above threshold).
        let mut w = SensorWatch::new(rule, 0.01);
        for k in 0..300 {
            let noise = 1e-4 * ((k * 7919 % 13) as f64 - 6.0);
            let pw = 330.0 + 30.0 * (k as f64 * 0.05).sin();
            // A moving arm: the no-response rule is satisfied.
            let a = 0.3 * (1.0 - (-(k as f64) / 50.0).exp()) + noise;
            w.tick(a, pw).unwrap();
        }
    }

    #[test]
    fn an_arm_that_does_not_move_under_stimulation_above_the_threshold_is_caught() {
        // Calibration-like ramp at 25 µs/s; the sensor reads a live but unmoving arm
        // (noise ±0.05°, so neither changing-stimulation rule sees it).
        let noise = |k: usize| (0.05f64).to_radians() * ((k * 7919 % 11) as f64 - 5.0) / 5.0;
        for (measured, threshold, stop_below) in [(false, 200.0, 330.0), (true, 310.0, 365.0)] {
            let rule = FrozenRule {
                motor_threshold_us: threshold,
                threshold_measured: measured,
                ..FrozenRule::default()
            };
            let mut w = SensorWatch::new(rule, 0.01);
            let mut stopped = None;
            for k in 0..4000 {
                let pw = 0.25 * k as f64;
                if let Err(f) = w.tick(0.1 + noise(k), pw) {
                    stopped = Some((pw, f));
                    break;
                }
            }
            let (pw, f) = stopped.expect("stopped");
            assert!(matches!(f, SensorFault::NoResponse { .. }), "{f:?}");
            assert!(pw < stop_below, "{measured}: {pw} µs");
            assert!(f.to_string().contains("no response"), "{f}");
        }
    }

    #[test]
    fn an_arm_that_rises_or_hangs_still_after_rising_is_not_caught() {
        // Ramp to 400 µs and hold: the arm (noiseless) rises 2° at 300 µs and then hangs
        // still at its equilibrium for 10 s.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        for k in 0..1600 {
            let pw = (0.5 * k as f64).min(400.0);
            let a = (((pw - 250.0).max(0.0)) * 0.04).to_radians();
            w.tick(a, pw).unwrap();
        }
        // A noiseless arm that does not move below 300 µs (below gravity) on a slow ramp
        // with an assumed threshold: the rule waits until 300 µs and then 1 s.
        let mut w = SensorWatch::new(FrozenRule::default(), 0.01);
        for k in 0..1200 {
            let pw = 0.25 * k as f64;
            let a = (((pw - 299.0).max(0.0)) * 0.1).to_radians();
            w.tick(a, pw).unwrap();
        }
    }
}
