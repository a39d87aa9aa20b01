//! The profile's stimulation parameters for current-set stimulators (RehaStim2,
//! RehaMove3; docs/STIMULATORS.md): validation with the device's limits, and resolving the
//! session's [`StimParams`] from the profile (the command line's overrides are already in it).

use super::StimulationLimits;
use crate::device::sciencemode::{self as sm, Protocol, StimParams};

/// Check the current / frequency / channel fields: `Err((field, message))`. The device
/// limits apply when `device` names one of these stimulators, the widest otherwise.
pub fn validate(
    s: &StimulationLimits,
    device: &crate::device::DeviceSpec,
) -> Result<(), (String, String)> {
    let protocol = device.sciencemode_protocol();
    let hard = protocol.map_or(sm::SM4_MAX_CURRENT_MA, Protocol::max_current_ma);
    let what = protocol.map_or("any supported stimulator", Protocol::device_name);
    let in_range = |v: f64, lo: f64, hi: f64| v.is_finite() && v >= lo && v <= hi;
    if let Some(m) = s.max_current_ma
        && !in_range(m, 0.0, hard)
    {
        return Err((
            "max_current_ma".into(),
            format!("{m} mA is outside 0–{hard} mA ({what})"),
        ));
    }
    if let Some(c) = s.current_ma {
        let cap = s.max_current_ma.unwrap_or(hard).min(hard);
        if !in_range(c, 0.0, cap) {
            return Err((
                "current_ma".into(),
                format!(
                    "{c} mA is outside 0–{cap} mA ({})",
                    if s.max_current_ma.is_some_and(|m| m < hard) {
                        "the profile's max_current_ma"
                    } else {
                        what
                    }
                ),
            ));
        }
    }
    if let Some(f) = s.frequency_hz {
        let (lo, hi) = sm::FREQUENCY_RANGE_HZ;
        if !in_range(f, lo, hi) {
            return Err((
                "frequency_hz".into(),
                format!("{f} Hz is outside {lo}–{hi} Hz"),
            ));
        }
    }
    if let Some(ch) = s.channel
        && !(1..=sm::MAX_CHANNEL).contains(&ch)
    {
        return Err((
            "channel".into(),
            format!("channel {ch} is outside 1–{}", sm::MAX_CHANNEL),
        ));
    }
    Ok(())
}

/// The session's parameters from the profile: its current (required), capped by its
/// `max_current_ma` and the device maximum; frequency and channel default when unset.
pub fn resolve(protocol: Protocol, limits: &StimulationLimits) -> Result<StimParams, String> {
    let d = StimParams::default();
    let current = limits.current_ma.ok_or_else(|| {
        format!(
            "a {} needs a current: give --current-ma MA or the profile's stimulation.current_ma",
            protocol.device_name()
        )
    })?;
    if let Some(max) = limits.max_current_ma
        && current > max
    {
        return Err(format!(
            "current {current} mA is above the profile's max_current_ma {max} mA"
        ));
    }
    let p = StimParams {
        current_ma: current,
        frequency_hz: limits.frequency_hz.unwrap_or(d.frequency_hz),
        channel: limits.channel.unwrap_or(d.channel),
    };
    p.validate(protocol).map_err(|(f, m)| format!("{f}: {m}"))?;
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::sciencemode::Protocol;
    use crate::profile::Profile;

    fn profile_text(device: &str, extra: &str) -> String {
        let mut p = Profile::new_sim("S-01", "stroke-1", crate::profile::ArmSide::Left).unwrap();
        p.device.stimulator = device.parse().unwrap();
        p.device.angle = Some("serial:/dev/ttyUSB1".parse().unwrap());
        let text = toml::to_string(&p).unwrap();
        text.replace("[stimulation]\n", &format!("[stimulation]\n{extra}"))
    }

    #[test]
    fn profile_fields_are_validated_with_file_line_and_field() {
        let ok = profile_text("rehastim2:/dev/ttyUSB0", "current_ma = 40.0\nchannel = 2\n");
        let p = Profile::parse(&ok, "s.toml").unwrap();
        assert_eq!(p.stimulation.current_ma, Some(40.0));
        for (extra, field, what) in [
            ("current_ma = 140.0\n", "current_ma", "130"),
            (
                "max_current_ma = 30.0\ncurrent_ma = 40.0\n",
                "current_ma",
                "max_current_ma",
            ),
            ("frequency_hz = 80.0\n", "frequency_hz", "1–50"),
            ("channel = 9\n", "channel", "1–8"),
        ] {
            let text = profile_text("rehastim2:/dev/ttyUSB0", extra);
            let e = Profile::parse(&text, "s.toml").unwrap_err().to_string();
            assert!(e.starts_with("s.toml:"), "{e}");
            assert!(e.contains(&format!("field '{field}'")), "{e}");
            assert!(e.contains(what), "{e}");
            let line: usize = e.split(':').nth(1).unwrap().parse().unwrap_or(0);
            assert!(line > 0, "a line number: {e}");
        }
        // 140 mA is fine for a RehaMove3 (150 mA), not for a RehaStim2 (130 mA).
        let text = profile_text("rehamove:/dev/ttyUSB0", "current_ma = 140.0\n");
        assert!(Profile::parse(&text, "s.toml").is_ok());
    }

    #[test]
    fn the_profile_current_capped_by_its_max_and_the_device() {
        let mut p = Profile::new_sim("S-01", "stroke-1", crate::profile::ArmSide::Left).unwrap();
        p.stimulation.current_ma = Some(30.0);
        p.stimulation.max_current_ma = Some(45.0);
        let s = resolve(Protocol::ScienceMode2, &p.stimulation).unwrap();
        assert_eq!((s.current_ma, s.frequency_hz, s.channel), (30.0, 40.0, 1));
        p.stimulation.channel = Some(3);
        assert_eq!(
            resolve(Protocol::ScienceMode2, &p.stimulation)
                .unwrap()
                .channel,
            3
        );
        p.stimulation.current_ma = Some(50.0);
        assert!(resolve(Protocol::ScienceMode2, &p.stimulation).is_err());
        let mut l = p.stimulation.clone();
        l.current_ma = None;
        l.max_current_ma = None;
        assert!(
            resolve(Protocol::ScienceMode2, &l).is_err(),
            "a current is required"
        );
        l.current_ma = Some(131.0);
        assert!(resolve(Protocol::ScienceMode2, &l).is_err());
        assert!(resolve(Protocol::ScienceMode4, &l).is_ok());
    }
}
