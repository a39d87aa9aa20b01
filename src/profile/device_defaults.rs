//! A new profile's limits follow its device (docs/SAFETY.md, "Pulse-width limits"): a
//! simulated subject (built-in or subject file) brings its own saturation and range of
//! motion; a person on real hardware starts from cautious limits the clinician raises
//! after the electrode check. Changing a profile's device moves the limits that were
//! still the old device's defaults and keeps those set by hand (within the new device's
//! pulse-width range).

use super::{ArmSide, Profile, ProfileError, RangeOfMotion};
use crate::device::DeviceSpec;
use crate::limits::{NEW_PERSON_MAX_PW_US, NEW_PERSON_ROM_MAX_DEG, NEW_PERSON_ROM_MIN_DEG};

/// The limits a new profile on `device` starts with.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceLimits {
    pub max_pw_us: u16,
    pub range_of_motion: RangeOfMotion,
}

impl DeviceLimits {
    /// One line for pickers: "max 550 µs · ROM −10…105°".
    pub fn describe(&self) -> String {
        format!(
            "max {} µs · ROM {:.0}…{:.0}°",
            self.max_pw_us, self.range_of_motion.min_deg, self.range_of_motion.max_deg
        )
    }
}

/// The simulated subject behind `device` (`sim:NAME`, `sim:FILE.toml`), if any; a bare
/// `sim` is `fallback`.
fn sim_subject<'a>(device: &'a DeviceSpec, fallback: &'a str) -> Option<&'a str> {
    match device {
        DeviceSpec::Sim(Some(name)) => Some(name),
        DeviceSpec::Sim(None) => Some(fallback),
        _ => None,
    }
}

fn parse(device: &str) -> Result<DeviceSpec, ProfileError> {
    device
        .parse()
        .map_err(|e| ProfileError::Other(format!("{e}")))
}

/// The device's own pulse-width ceiling (ScienceMode stimulators: 500 µs).
fn device_cap_us(device: &DeviceSpec) -> u16 {
    match device {
        DeviceSpec::ScienceMode(_) => crate::device::sciencemode::MAX_PW_US,
        _ => crate::limits::HARD_MAX_PW_US,
    }
}

/// The starting limits for `device` (a bare `sim` stands for `fallback_subject`).
pub fn limits_for(device: &str, fallback_subject: &str) -> Result<DeviceLimits, ProfileError> {
    limits_for_spec(&parse(device)?, fallback_subject)
}

/// [`limits_for`] of a parsed device.
pub fn limits_for_spec(
    spec: &DeviceSpec,
    fallback_subject: &str,
) -> Result<DeviceLimits, ProfileError> {
    Ok(match sim_subject(spec, fallback_subject) {
        Some(subject) => {
            let p = Profile::new_sim("x", subject, ArmSide::Left)?;
            DeviceLimits {
                max_pw_us: p.stimulation.max_pw_us,
                range_of_motion: p.range_of_motion.clone(),
            }
        }
        None => DeviceLimits {
            max_pw_us: NEW_PERSON_MAX_PW_US.min(device_cap_us(spec)),
            range_of_motion: RangeOfMotion {
                min_deg: NEW_PERSON_ROM_MIN_DEG,
                max_deg: NEW_PERSON_ROM_MAX_DEG,
            },
        },
    })
}

impl Profile {
    /// A new profile `id` on `device` for the `arm`, its limits from the device.
    pub fn for_device(
        id: &str,
        device: &str,
        arm: ArmSide,
        fallback_subject: &str,
    ) -> Result<Profile, ProfileError> {
        let spec = parse(device)?;
        let limits = limits_for_spec(&spec, fallback_subject)?;
        let mut p = Profile::new_sim(id, "unimpaired-1", arm)?;
        p.device.stimulator = spec;
        p.stimulation.max_pw_us = limits.max_pw_us;
        p.range_of_motion = limits.range_of_motion.clone();
        p.validate().map_err(|(f, m)| ProfileError::Invalid {
            path: id.into(),
            line: 0,
            field: Some(f),
            message: m,
        })?;
        Ok(p)
    }

    /// Move the profile to `device`. A limit still at the old device's default takes the
    /// new device's; one set by hand stays, capped to the new device's pulse-width
    /// range. Returns what changed, e.g. ["max_pw_us 550 → 600 µs"].
    ///
    /// From a simulated subject to real hardware every limit takes the new-person
    /// limits: a simulated arm's limits, defaults or set by hand, never describe a person.
    pub fn change_device(
        &mut self,
        device: &str,
        fallback_subject: &str,
    ) -> Result<Vec<String>, ProfileError> {
        let spec = parse(device)?;
        let was_sim = self.device.stimulator.is_sim();
        let to_hardware = !spec.is_sim();
        let old = if was_sim && to_hardware {
            // Every limit counts as the old device's default: all of them move.
            Some(DeviceLimits {
                max_pw_us: self.stimulation.max_pw_us,
                range_of_motion: self.range_of_motion.clone(),
            })
        } else {
            limits_for_spec(&self.device.stimulator, fallback_subject).ok()
        };
        let new = limits_for_spec(&spec, fallback_subject)?;
        let before = self.clone();
        self.set_value("device.stimulator", device)?;
        let mut changed = Vec::new();
        let cap = device_cap_us(&spec);
        let pw = self.stimulation.max_pw_us;
        let next_pw = match &old {
            Some(o) if o.max_pw_us == pw => new.max_pw_us,
            _ => pw.min(cap),
        };
        if next_pw != pw {
            changed.push(format!("max_pw_us {pw} → {next_pw} µs"));
            self.stimulation.max_pw_us = next_pw;
        }
        if old
            .as_ref()
            .is_some_and(|o| o.range_of_motion == self.range_of_motion)
            && self.range_of_motion != new.range_of_motion
        {
            let r = &self.range_of_motion;
            changed.push(format!(
                "ROM {:.0}…{:.0}° → {:.0}…{:.0}°",
                r.min_deg, r.max_deg, new.range_of_motion.min_deg, new.range_of_motion.max_deg
            ));
            self.range_of_motion = new.range_of_motion.clone();
        }
        // The session's trajectory must still fit the (possibly narrower) range.
        if let Err((field, message)) = self.validate() {
            *self = before;
            return Err(ProfileError::Invalid {
                path: "--set".into(),
                line: 0,
                field: Some(field),
                message: format!("{message} (after moving to {device})"),
            });
        }
        Ok(changed)
    }

    /// Apply `KEY=VALUE` edits in order (each as [`Self::set`]), then refuse a move to a
    /// device the profile could not stimulate with: a current-set stimulator
    /// (`rehastim2:`, `rehamove:`) needs `stimulation.current_ma`. All or nothing: on error `self` is unchanged. Returns
    /// what the device-change rule moved.
    pub fn edit(
        &mut self,
        sets: &[(&str, &str)],
        fallback_subject: &str,
    ) -> Result<Vec<String>, ProfileError> {
        let mut p = self.clone();
        let mut changed = Vec::new();
        for (k, v) in sets {
            if *k == "device.stimulator" {
                changed.extend(p.change_device(v, fallback_subject)?);
            } else {
                p.set(k, v)?;
            }
        }
        let current_cleared =
            self.stimulation.current_ma.is_some() && p.stimulation.current_ma.is_none();
        if p.device.stimulator != self.device.stimulator || current_cleared {
            p.check_current()?;
        }
        *self = p;
        Ok(changed)
    }

    /// What the profile still lacks to stimulate on its device, in the profile's own
    /// words (the field to set, its range), or `Ok` when nothing is missing. The same
    /// for every front end: no command-line flag is named.
    pub fn check_ready(&self) -> Result<(), String> {
        if let Some(protocol) = self.sciencemode_protocol()
            && self.stimulation.current_ma.is_none()
        {
            let max = self
                .stimulation
                .max_current_ma
                .unwrap_or(protocol.max_current_ma())
                .min(protocol.max_current_ma());
            return Err(format!(
                "a {} needs a current: set stimulation.current_ma in profile {} (mA, at most {max} mA)",
                protocol.device_name(),
                self.id
            ));
        }
        Ok(())
    }

    /// A current-set stimulator needs a current in the profile.
    pub fn check_current(&self) -> Result<(), ProfileError> {
        if let Some(protocol) = self.sciencemode_protocol()
            && self.stimulation.current_ma.is_none()
        {
            return Err(ProfileError::Invalid {
                path: "--set".into(),
                line: 0,
                field: Some("stimulation.current_ma".into()),
                message: format!(
                    "a {} needs a current: set stimulation.current_ma (mA, at most {} mA) in the same edit or before",
                    protocol.device_name(),
                    protocol.max_current_ma()
                ),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_follow_the_subject_and_hardware_starts_cautious() {
        let u1 = limits_for("sim:unimpaired-1", "unimpaired-1").unwrap();
        let s1 = limits_for("sim:stroke-1", "unimpaired-1").unwrap();
        assert_eq!(u1.max_pw_us, 550);
        assert_eq!(s1.max_pw_us, 600);
        assert_ne!(u1.range_of_motion, s1.range_of_motion);
        let hw = limits_for("serial:/dev/ttyUSB0", "unimpaired-1").unwrap();
        assert_eq!(hw.max_pw_us, NEW_PERSON_MAX_PW_US);
        let sm = limits_for("rehastim2:/dev/ttyUSB0", "unimpaired-1").unwrap();
        assert!(sm.max_pw_us <= crate::device::sciencemode::MAX_PW_US);
        assert_eq!(
            limits_for("sim", "stroke-1").unwrap(),
            limits_for("sim:stroke-1", "x").unwrap()
        );
    }

    #[test]
    fn a_device_change_moves_default_limits_and_keeps_hand_set_ones() {
        let mut p = Profile::for_device("S-1", "sim:unimpaired-1", ArmSide::Right, "x").unwrap();
        assert_eq!(p.arm, ArmSide::Right);
        let changed = p.change_device("sim:stroke-1", "x").unwrap();
        let s1 = limits_for("sim:stroke-1", "x").unwrap();
        assert_eq!(p.device.stimulator, "sim:stroke-1");
        assert_eq!(p.stimulation.max_pw_us, s1.max_pw_us, "{changed:?}");
        assert_eq!(p.range_of_motion, s1.range_of_motion);
        assert_eq!(changed.len(), 2, "{changed:?}");
        // From a simulated arm to a person every limit is the new person's, set by
        // hand or not.
        p.stimulation.max_pw_us = 700;
        p.change_device("rehastim2:/dev/ttyUSB0", "x").unwrap();
        assert_eq!(p.stimulation.max_pw_us, NEW_PERSON_MAX_PW_US.min(500));
        assert_eq!(p.range_of_motion.max_deg, NEW_PERSON_ROM_MAX_DEG);
        // On hardware a hand-set maximum stays, but never above what the device can do.
        p.stimulation.max_pw_us = 700;
        p.change_device("serial:/dev/ttyUSB1", "x").unwrap();
        assert_eq!(p.stimulation.max_pw_us, 700);
        p.change_device("rehamove:/dev/ttyUSB1", "x").unwrap();
        assert_eq!(p.stimulation.max_pw_us, 500);
        p.stimulation.max_pw_us = 450;
        p.change_device("sim:stroke-2", "x").unwrap();
        assert_eq!(p.stimulation.max_pw_us, 450);
    }

    #[test]
    fn set_applies_the_device_rule_and_edit_requires_a_current() {
        let mut p = Profile::new_sim("S-1", "stroke-1", ArmSide::Left).unwrap();
        p.set("device.stimulator", "serial:/dev/ttyUSB0").unwrap();
        assert_eq!(p.stimulation.max_pw_us, NEW_PERSON_MAX_PW_US);
        let mut q = Profile::new_sim("S-2", "stroke-1", ArmSide::Left).unwrap();
        let before = q.clone();
        assert!(
            q.edit(&[("device.stimulator", "rehastim2:/dev/x")], "x")
                .is_err()
        );
        assert_eq!(q, before);
        q.edit(
            &[
                ("device.stimulator", "rehastim2:/dev/x"),
                ("stimulation.current_ma", "25"),
            ],
            "x",
        )
        .unwrap();
        assert_eq!(q.stimulation.current_ma, Some(25.0));
    }
}
