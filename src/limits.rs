//! The stimulation limits every path obeys, in one place (docs/SAFETY.md). Whatever
//! computes or checks a pulse-width ceiling uses these, never its own literal.

/// Absolute ceiling of any pulse width fes-ilc commands, µs: no profile, flag, script
/// or controller may allow more (the stimulator hardware is built for 0–1000 µs).
pub const HARD_MAX_PW_US: u16 = 1000;

/// How far above the recruitment curve's saturation the default ceiling sits, µs:
/// beyond u_sat more pulse width adds almost no torque, only discomfort.
pub const DEFAULT_MAX_ABOVE_SAT_US: f64 = 100.0;

/// The default pulse-width ceiling for a subject whose recruitment curve saturates at
/// `u_sat_us`: u_sat + 100 µs, never above [`HARD_MAX_PW_US`] (nor below 0).
pub fn default_max_pw_us(u_sat_us: f64) -> f64 {
    (u_sat_us + DEFAULT_MAX_ABOVE_SAT_US).clamp(0.0, f64::from(HARD_MAX_PW_US))
}

/// A new profile for a person on real hardware starts at this pulse-width ceiling, µs:
/// the person's saturation is not known yet (real arms saturate at 250–800 µs), so the
/// clinician raises it when the electrode check shows there is room (docs/SAFETY.md).
pub const NEW_PERSON_MAX_PW_US: u16 = 400;
/// … and within this range of motion (zeroed angle, °), narrowed or widened by hand.
pub const NEW_PERSON_ROM_MIN_DEG: f64 = -10.0;
pub const NEW_PERSON_ROM_MAX_DEG: f64 = 90.0;

/// [`HARD_MAX_PW_US`] as a float, for the limiter and the controllers.
pub fn hard_max_pw_us() -> f64 {
    f64::from(HARD_MAX_PW_US)
}

/// Default largest change of the commanded pulse width between two samples, µs.
pub const DEFAULT_RATE_LIMIT_US_PER_SAMPLE: f64 = 20.0;

/// Stop when the angle sensor has been silent longer than this, ms; also the longest
/// its clock may go without advancing (repeated timestamps within it are accepted).
pub const SENSOR_SILENCE_MS: f64 = 50.0;

/// The stimulator stops by itself when the host is silent longer than this, ms.
pub const WATCHDOG_MS: u16 = 100;

/// With a simulated subject (no device watchdog) the control loop stops when it falls
/// this far behind its schedule, ms: a suspended host (e.g. a 1 s SIGSTOP) is caught,
/// a scheduler hiccup on a loaded machine is not taken for one.
pub const SIM_STALL_LIMIT_MS: u16 = 500;

/// Frozen-sensor rule (docs/SAFETY.md): within any window of this length (s) …
pub const FROZEN_WINDOW_S: f64 = 1.0;
/// … the angle moving less than this (°) …
pub const FROZEN_MAX_RANGE_DEG: f64 = 0.1;
/// … while the commanded pulse width changed by more than this (µs) above the motor
/// threshold means the sensor is not following the arm.
pub const FROZEN_MIN_PW_CHANGE_US: f64 = 100.0;
/// Motor threshold the frozen-sensor rule assumes, µs: above every built-in subject's
/// dead zone (100–180 µs).
pub const DEFAULT_MOTOR_THRESHOLD_US: f64 = 200.0;

/// … and the angle not changing at all (every tick's angle identical: no live sensor
/// reads exactly the same value for a second) while the width changed by more than
/// this (µs) above the no-response level (the threshold plus its margin, below) means
/// the same, however little above the threshold the width is.
pub const FROZEN_EXACT_MIN_PW_CHANGE_US: f64 = 10.0;

/// No-response rule (docs/SAFETY.md, "Frozen angle"): the stimulation counts once the
/// width is at least the motor threshold plus this margin (µs) when the threshold was
/// measured on the person (the electrode check's threshold is where the arm rose 3°) …
pub const RESPONSE_MARGIN_MEASURED_US: f64 = 20.0;
/// … or plus this margin (µs) when it is only assumed ([`DEFAULT_MOTOR_THRESHOLD_US`]).
pub const RESPONSE_MARGIN_ASSUMED_US: f64 = 100.0;
/// The arm must have moved from where it was at low stimulation (width at most this
/// fraction of the threshold) …
pub const RESPONSE_REST_FRACTION: f64 = 0.5;
/// … by at least this much (°, the angle averaged over [`RESPONSE_SMOOTH_S`] so a live
/// sensor's noise does not count as movement) …
pub const RESPONSE_MIN_MOVE_DEG: f64 = 0.5;
pub const RESPONSE_SMOOTH_S: f64 = 0.2;
/// … once it has been stimulated at or above that level for this long (s) and with at
/// least this much width above the threshold over time (µs·s: 2 s at 20 µs above, 1 s
/// at 40 µs above); else the sensor is not following the arm (or the arm does not
/// respond at all) and the step stops.
pub const RESPONSE_MIN_S: f64 = 1.0;
pub const RESPONSE_DOSE_US_S: f64 = 40.0;

/// The fastest an elbow moves, °/s. Fast voluntary elbow flexion peaks near
/// 600–1000 °/s; electrically stimulated biceps in this setting stay far below it.
/// A sample further from the last accepted one than this speed allows (plus
/// [`GLITCH_ALLOWANCE_DEG`] for noise and quantization), over at least
/// [`GLITCH_MIN_DT_S`], is a sensor glitch: dropped and counted, never used.
pub const MAX_ELBOW_DEG_PER_S: f64 = 1500.0;
pub const GLITCH_ALLOWANCE_DEG: f64 = 5.0;
pub const GLITCH_MIN_DT_S: f64 = 0.01;
/// This many glitches within [`GLITCH_WINDOW_S`] stop the step: the readings are not
/// the arm's.
pub const GLITCH_STOP_COUNT: usize = 3;
pub const GLITCH_WINDOW_S: f64 = 1.0;

/// Widths below this may be applied (and ACKed) as 0 µs by a board that cannot produce
/// them (docs/PROTOCOL.md, "Where boards may differ").
pub const MIN_PRODUCIBLE_PW_US: u16 = 20;

/// Before the calibration and every trial the arm must be relaxed (docs/SAFETY.md,
/// "Starting from rest"): within this angle of its zero (°) …
pub const RELAXED_MAX_DEG: f64 = 5.0;
/// … and still: the mean angles of the two halves of the last [`RELAXED_WINDOW_S`] less
/// than this apart (°; 0.5° in 0.25 s is 2°/s, far above a goniometer's averaged noise) …
pub const RELAXED_STILL_DEG: f64 = 0.5;
pub const RELAXED_WINDOW_S: f64 = 0.5;
/// … else the step waits (nothing is stimulated) and stops after this long (s).
pub const RELAX_TIMEOUT_S: f64 = 30.0;

/// Default overshoot-guard margin (°) above the desired angle.
pub const DEFAULT_OVERSHOOT_MARGIN_DEG: f64 = 10.0;
/// The overshoot-guard margins an operator may choose (°, docs/SAFETY.md): below 2° the
/// guard would cut on sensor noise, above 30° it would no longer guard anything.
pub const OVERSHOOT_MARGIN_RANGE_DEG: (f64, f64) = (2.0, 30.0);

/// Refuse an overshoot-guard margin outside [`OVERSHOOT_MARGIN_RANGE_DEG`] (NaN and ∞
/// included): the guard can be narrowed or widened, never switched off.
pub fn check_overshoot_margin_deg(margin_deg: f64) -> Result<(), String> {
    let (lo, hi) = OVERSHOOT_MARGIN_RANGE_DEG;
    if margin_deg.is_finite() && (lo..=hi).contains(&margin_deg) {
        Ok(())
    } else {
        Err(format!(
            "overshoot margin {margin_deg}° is outside {lo}–{hi}° (the guard cannot be switched off)"
        ))
    }
}

/// Stimulation a person receives in a day unless their profile sets
/// `stimulation.daily_limit_s` (s of non-zero output over the day's session records):
/// 30 minutes, several one-hour therapy sessions' worth (a 10-trial session of 24 s
/// trials stimulates for at most 4 minutes, its calibration for under one).
pub const DEFAULT_DAILY_LIMIT_S: f64 = 1800.0;

/// The longest rest a session may lengthen its rests to when the muscle tires, as a
/// multiple of its rest, unless the operator set it (docs/METHOD.md, "Rest adaptation").
pub const DEFAULT_MAX_REST_FACTOR: f64 = 3.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_max_is_saturation_plus_100_capped_at_the_hard_limit() {
        assert_eq!(default_max_pw_us(450.0), 550.0);
        assert_eq!(default_max_pw_us(950.0), 1000.0);
        assert_eq!(default_max_pw_us(f64::INFINITY), 1000.0);
        assert_eq!(default_max_pw_us(-200.0), 0.0);
    }

    #[test]
    fn the_overshoot_margin_has_a_range() {
        for ok in [2.0, 10.0, 30.0] {
            assert!(check_overshoot_margin_deg(ok).is_ok());
        }
        for bad in [1e9, -5.0, f64::NAN, f64::INFINITY, 1.9, 30.1] {
            assert!(check_overshoot_margin_deg(bad).is_err(), "{bad}");
        }
    }
}

/// The shape of every session, whoever asks for it (profile, `run` flags, script step,
/// protocol): 1–100 trials of 1–600 s each. The TUI and every command check it here.
pub const ITERATIONS_RANGE: (usize, usize) = (1, 100);
pub const TRIAL_S_RANGE: (f64, f64) = (1.0, 600.0);
/// Any rest between two trials, also the longest a rest may lengthen to (s): an hour.
/// A rest never stimulates, so this only keeps a typo (minutes for seconds) from
/// leaving a session idle for hours.
pub const MAX_REST_S: f64 = 3600.0;

/// `n` trials: "0 is outside 1–100" (the caller names the field).
pub fn check_iterations(n: usize) -> Result<(), String> {
    let (lo, hi) = ITERATIONS_RANGE;
    if (lo..=hi).contains(&n) {
        Ok(())
    } else {
        Err(format!("{n} is outside {lo}–{hi}"))
    }
}

/// A trial of `s` seconds: "0.5 is outside 1–600 s".
pub fn check_trial_s(s: f64) -> Result<(), String> {
    let (lo, hi) = TRIAL_S_RANGE;
    if s.is_finite() && (lo..=hi).contains(&s) {
        Ok(())
    } else {
        Err(format!("{s} is outside {lo}–{hi} s"))
    }
}

/// A rest of `s` seconds: "-5 is outside 0–3600 s".
pub fn check_rest_s(s: f64) -> Result<(), String> {
    if s.is_finite() && (0.0..=MAX_REST_S).contains(&s) {
        Ok(())
    } else {
        Err(format!("{s} is outside 0–{MAX_REST_S} s"))
    }
}

/// The longest rest `m` of a session whose rest is `rest_s` (named `rest_name` in the
/// caller's words: `rest_s`, `--rest-s`): "10 must be from rest_s (15 s) to 3600 s".
pub fn check_max_rest_s(m: f64, rest_s: f64, rest_name: &str) -> Result<(), String> {
    if m.is_finite() && m >= rest_s && m <= MAX_REST_S {
        Ok(())
    } else {
        Err(format!(
            "{m} must be from {rest_name} ({rest_s} s) to {MAX_REST_S} s"
        ))
    }
}

#[cfg(test)]
mod session_shape_tests {
    use super::*;

    #[test]
    fn one_range_for_every_session_number() {
        assert!(check_iterations(1).is_ok() && check_iterations(100).is_ok());
        assert_eq!(check_iterations(0).unwrap_err(), "0 is outside 1–100");
        assert!(check_trial_s(600.0).is_ok());
        assert_eq!(check_trial_s(0.5).unwrap_err(), "0.5 is outside 1–600 s");
        assert!(check_trial_s(f64::NAN).is_err());
        assert!(check_rest_s(0.0).is_ok() && check_rest_s(MAX_REST_S).is_ok());
        assert_eq!(check_rest_s(-5.0).unwrap_err(), "-5 is outside 0–3600 s");
        assert!(check_rest_s(f64::INFINITY).is_err());
        assert!(check_max_rest_s(45.0, 15.0, "rest_s").is_ok());
        assert_eq!(
            check_max_rest_s(10.0, 15.0, "rest_s").unwrap_err(),
            "10 must be from rest_s (15 s) to 3600 s"
        );
        assert!(check_max_rest_s(3601.0, 15.0, "rest_s").is_err());
    }
}
