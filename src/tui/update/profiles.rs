//! The Subject list entries of profiles, as the workflow reports them and as the
//! start screen first shows them.

use crate::profile::Profile;
use crate::tui::app::ProfileItem;
use crate::workflow::ProfileEntry;

/// The Subject list entry of a profile.
pub fn profile_item(p: &Profile, unsaved: bool) -> ProfileItem {
    let checks = p
        .electrode_checks
        .iter()
        .rev()
        .map(|c| {
            let mut s = format!("{} {}", c.timestamp, c.verdict);
            if let Some(t) = c.threshold_us {
                s.push_str(&format!(" · {t:.0} µs"));
            }
            if let Some(g) = c.gain_deg_per_100us {
                s.push_str(&format!(" · {g:.1}°/100 µs"));
            }
            if let Some(n) = &c.note {
                s.push_str(&format!(" · {n}"));
            }
            s
        })
        .collect();
    ProfileItem {
        id: p.id.clone(),
        arm: p.arm.to_string(),
        detail: format!(
            "{} · max {} µs · ROM {:.0}…{:.0}° · {} · {} × {:.0} s",
            p.device.stimulator,
            p.stimulation.max_pw_us,
            p.range_of_motion.min_deg,
            p.range_of_motion.max_deg,
            p.controller.name,
            p.session.iterations,
            p.session.trial_s
        ),
        device: p.device.stimulator.to_string(),
        // Every field set by hand, with the profile's own checks when saved.
        fields: crate::profile::EDITABLE_FIELDS
            .iter()
            .map(|f| {
                let v = p.field_value(f.key).unwrap_or_else(|| {
                    if f.optional {
                        crate::profile::UNSET.to_string()
                    } else {
                        "false".to_string()
                    }
                });
                (f.key.to_string(), v)
            })
            .collect(),
        zero: p
            .zero
            .as_ref()
            .map(|z| format!("{:.2}° on {}", z.offset_deg, z.timestamp)),
        last_session: p.last_session.as_ref().map(|l| match &l.timestamp {
            Some(t) => format!("{t} · {}", l.path),
            None => l.path.clone(),
        }),
        checks,
        unsaved,
        invalid: None,
    }
}

pub(crate) fn entry_item(e: &ProfileEntry) -> ProfileItem {
    match &e.profile {
        Ok(p) => profile_item(p, false),
        Err(msg) => ProfileItem {
            id: e.id.clone(),
            arm: "?".into(),
            invalid: Some(msg.clone()),
            ..ProfileItem::default()
        },
    }
}
