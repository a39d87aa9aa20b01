//! The semantic checks of a parsed profile (docs/FORMATS.md): ids, device specs, limits
//! within the hard limit, a readable trajectory, known controller gains.

use super::{Profile, SCHEMA_VERSION, stimulation};
use crate::limits::HARD_MAX_PW_US;
use crate::signal::Trajectory;

impl Profile {
    /// Semantic checks after parsing: `Err((field path, message))`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        if self.schema_version != SCHEMA_VERSION {
            return bad(
                "schema_version",
                format!(
                    "{} is not supported (this fes-ilc reads {SCHEMA_VERSION})",
                    self.schema_version
                ),
            );
        }
        if let Err(m) = check_id(&self.id) {
            return bad("id", m);
        }
        if let Some(name) = self.device.stimulator.sim_subject() {
            crate::plant::SubjectParams::resolve(name)
                .map_err(|e| ("device.stimulator".to_string(), e.to_string()))?;
        }
        if let Some(a) = &self.device.angle {
            separate_sensor(&self.device.stimulator, a).or_else(|m| bad("device.angle", m))?;
        }
        let s = &self.stimulation;
        if s.max_pw_us > HARD_MAX_PW_US {
            return bad(
                "stimulation.max_pw_us",
                format!(
                    "{} is above the {HARD_MAX_PW_US} µs hard limit",
                    s.max_pw_us
                ),
            );
        }
        if s.max_pw_us == 0 {
            return bad("stimulation.max_pw_us", "must be above 0 µs".into());
        }
        stimulation::validate(s, &self.device.stimulator)
            .or_else(|(f, m)| bad(&format!("stimulation.{f}"), m))?;
        if let Some(d) = s.daily_limit_s
            && !(d.is_finite() && d > 0.0 && d <= 86_400.0)
        {
            return bad(
                "stimulation.daily_limit_s",
                format!("{d} must be in (0, 86400] s of stimulation a day"),
            );
        }
        if !(s.rate_limit_us_per_sample > 0.0 && s.rate_limit_us_per_sample <= 1000.0) {
            return bad(
                "stimulation.rate_limit_us_per_sample",
                format!(
                    "{} must be in (0, 1000] µs per sample",
                    s.rate_limit_us_per_sample
                ),
            );
        }
        let r = &self.range_of_motion;
        if !(r.min_deg.is_finite() && (-30.0..=30.0).contains(&r.min_deg)) {
            return bad(
                "range_of_motion.min_deg",
                format!("{} must be within −30…30°", r.min_deg),
            );
        }
        if !(r.max_deg.is_finite() && r.max_deg <= 160.0) {
            return bad(
                "range_of_motion.max_deg",
                format!("{} must be at most 160°", r.max_deg),
            );
        }
        if r.max_deg <= r.min_deg + 5.0 {
            return bad(
                "range_of_motion.max_deg",
                format!(
                    "{} must be more than 5° above min_deg ({})",
                    r.max_deg, r.min_deg
                ),
            );
        }
        for k in self.controller.gains.keys() {
            if !crate::control::factory::GAIN_KEYS.contains(&k.as_str()) {
                return bad(
                    &format!("controller.gains.{k}"),
                    format!(
                        "unknown gain '{k}' (known: {})",
                        crate::control::factory::GAIN_KEYS.join(", ")
                    ),
                );
            }
        }
        for (k, v) in &self.controller.gains {
            if !v.is_finite() {
                return bad(
                    &format!("controller.gains.{k}"),
                    format!("{v} is not finite"),
                );
            }
        }
        let se = &self.session;
        match se.trajectory.parse::<Trajectory>() {
            // A `csv:` file is read by `check_files` (which checks it the same way).
            Ok(Trajectory::Csv { .. }) => {}
            Ok(t) => t
                .check_within(r.min_deg, r.max_deg)
                .or_else(|m| bad("session.trajectory", m))?,
            Err(e) => return bad("session.trajectory", e.to_string()),
        }
        use crate::limits::{check_iterations, check_max_rest_s, check_rest_s, check_trial_s};
        check_iterations(se.iterations).or_else(|m| bad("session.iterations", m))?;
        check_trial_s(se.trial_s).or_else(|m| bad("session.trial_s", m))?;
        check_rest_s(se.rest_s).or_else(|m| bad("session.rest_s", m))?;
        if let Some(m) = se.max_rest_s {
            check_max_rest_s(m, se.rest_s, "rest_s").or_else(|m| bad("session.max_rest_s", m))?;
        }
        if let Some(z) = &self.zero
            && !(z.offset_deg.is_finite() && z.offset_deg.abs() <= 90.0)
        {
            return bad(
                "zero.offset_deg",
                format!("{} must be within ±90°", z.offset_deg),
            );
        }
        for (i, c) in self.electrode_checks.iter().enumerate() {
            if let Some(t) = c.threshold_us
                && !(t.is_finite() && t > 0.0 && t <= f64::from(HARD_MAX_PW_US))
            {
                return bad(
                    &format!("electrode_checks[{i}].threshold_us"),
                    format!("{t} must be above 0 and at most {HARD_MAX_PW_US} µs"),
                );
            }
            if let Some(g) = c.gain_deg_per_100us
                && !g.is_finite()
            {
                return bad(
                    &format!("electrode_checks[{i}].gain_deg_per_100us"),
                    format!("{g} is not finite"),
                );
            }
        }
        if let Some(m) = &self.model
            && !(m.sha256.len() == 64 && m.sha256.bytes().all(|b| b.is_ascii_hexdigit()))
        {
            return bad("model.sha256", "must be 64 hex digits".into());
        }
        Ok(())
    }
}

/// A valid profile id: 1–64 of `A–Z a–z 0–9 - _`, not starting with `-` or `.`.
pub fn check_id(id: &str) -> Result<(), String> {
    if id.is_empty() || id.len() > 64 {
        return Err(format!("'{id}' must be 1–64 characters"));
    }
    if !id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        || id.starts_with('-')
    {
        return Err(format!(
            "'{id}' may only use letters, digits, '-' and '_' (and not start with '-')"
        ));
    }
    Ok(())
}

/// A separate angle sensor: `serial:PATH[,BAUD]` or `lsl:STREAM_NAME[:CHANNEL]`, and only with a device that is
/// not the simulated subject (which measures its own arm: another sensor would be
/// silently ignored).
pub fn check_angle_spec(
    stimulator: &crate::device::DeviceSpec,
    angle: &str,
) -> Result<crate::device::AngleSpec, String> {
    separate_sensor(stimulator, angle)?;
    angle.parse()
}

/// The rule of [`check_angle_spec`] on the device: no separate sensor with `sim`.
fn separate_sensor(
    stimulator: &crate::device::DeviceSpec,
    angle: &(impl std::fmt::Display + ?Sized),
) -> Result<(), String> {
    if stimulator.is_sim() {
        return Err(format!(
            "'{angle}': the simulated device ({stimulator}) has its own angle sensor; a separate one cannot be used with it"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::profile::{ArmSide, ElectrodeCheckEntry, Profile, Verdict};

    #[test]
    fn an_electrode_check_threshold_must_be_a_pulse_width() {
        let mut p = Profile::new_sim("P-1", "stroke-1", ArmSide::Right).unwrap();
        for (t, ok) in [
            (1e9, false),
            (f64::NAN, false),
            (-50.0, false),
            (0.0, false),
            (f64::INFINITY, false),
            (310.0, true),
            (1000.0, true),
        ] {
            p.electrode_checks = vec![ElectrodeCheckEntry {
                timestamp: "2026-01-01T00:00:00Z".into(),
                verdict: Verdict::Good,
                threshold_us: Some(t),
                gain_deg_per_100us: None,
                note: None,
            }];
            match p.validate() {
                Ok(()) => assert!(ok, "{t} accepted"),
                Err((f, m)) => {
                    assert!(!ok, "{t} refused: {m}");
                    assert_eq!(f, "electrode_checks[0].threshold_us");
                }
            }
        }
    }
}
