//! The Subject screen's data from the workflow: profile list entries, device choices,
//! the app's first fill from the configuration.

use crate::profile::Profile;
use crate::session::electrode_check::CheckConfig;
use crate::session::zeroing::ZeroingConfig;
use crate::tui::app::{App, Connection, ProfileItem, SessionPlan, Step};
use crate::workflow::{ProfileEntry, WorkflowConfig};

/// The simulated subjects offered in the device list (before the serial ports).
pub fn sim_devices() -> Vec<String> {
    crate::plant::BUILTIN_SUBJECTS
        .iter()
        .map(|s| format!("sim:{s}"))
        .collect()
}

/// The device list: the simulated subjects, then each serial port the OS lists now
/// as every stimulator that can sit behind it (FSP/1, RehaStim2, RehaMove3).
pub fn device_choices() -> Vec<String> {
    let mut choices = sim_devices();
    choices.extend(
        crate::device::ports::list()
            .unwrap_or_default()
            .into_iter()
            .flat_map(|p| crate::device::ports::device_specs(&p.name)),
    );
    choices
}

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
        device: p.device.stimulator.clone(),
        fields: vec![
            (
                "stimulation.max_pw_us".into(),
                p.stimulation.max_pw_us.to_string(),
            ),
            ("arm".into(), p.arm.to_string()),
            (
                "range_of_motion.max_deg".into(),
                format!("{}", p.range_of_motion.max_deg),
            ),
            ("session.trajectory".into(), p.session.trajectory.clone()),
            (
                "session.iterations".into(),
                p.session.iterations.to_string(),
            ),
            ("session.rest_s".into(), format!("{}", p.session.rest_s)),
            ("controller.name".into(), p.controller.name.clone()),
            // Typed by hand: a port the listing does not show (a /dev/serial/by-id
            // link, an emulator's pseudo-terminal).
            ("device.stimulator".into(), p.device.stimulator.clone()),
        ],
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

/// Fill the app from the workflow's configuration (status bar, subject, session names).
pub fn prepare_app(app: &mut App, cfg: &WorkflowConfig) {
    let p = cfg.default_profile();
    app.status.subject_id = Some(p.id.clone());
    app.status.arm = Some("simulated".into());
    app.status.device = Some(format!("sim:{}", cfg.subject.name));
    app.status.connection = Connection::Connecting;
    app.status.max_pw_us = cfg.max_pw_us();
    let mut item = profile_item(&p, true);
    item.detail = format!(
        "simulated subject {} · max {:.0} µs · {}",
        cfg.subject.name,
        cfg.max_pw_us(),
        cfg.controller
    );
    app.subject.profiles = vec![item];
    app.subject.store_dir = cfg.profiles.as_ref().map(|s| s.dir().display().to_string());
    app.subject.device_choices = device_choices();
    let z = ZeroingConfig::default();
    app.zeroing.spread_limit_deg = z.max_spread_deg;
    app.zeroing.capture_s = z.duration_s;
    let check = CheckConfig::default();
    app.electrodes.ramp_us_per_s = check.ramp_us_per_s;
    app.electrodes.cap_us = p.stimulation.max_pw_us as f64;
    app.electrodes.max_angle_deg = check.max_angle_deg.min(p.range_of_motion.max_deg);
    app.session.controller = cfg.controller.to_uppercase();
    app.session.plan = Some(SessionPlan::of(&p, app.session.typed_controller.as_deref()));
    app.session.trajectory = cfg.trajectory.to_string();
    app.session.sample_period_s = crate::signal::TS_S;
    if app.demo {
        app.subject.chosen = Some(p.id);
        app.goto(Step::Zeroing);
    }
}
