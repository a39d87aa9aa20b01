//! The Subject screen's data from the workflow: profile list entries, device choices,
//! the app's first fill from the configuration.

use crate::session::electrode_check::CheckConfig;
use crate::session::zeroing::ZeroingConfig;
use crate::tui::app::{App, Connection, PlanSummary, Step};
use crate::tui::update::profiles::profile_item;
use crate::workflow::WorkflowConfig;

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
    app.session.controller = cfg.controller.name().to_uppercase();
    app.session.plan = Some(PlanSummary::of(&p, app.session.typed_controller.as_deref()));
    app.session.trajectory = cfg.trajectory.to_string();
    app.session.sample_period_s = crate::signal::TS_S;
    if app.demo {
        app.subject.chosen = Some(p.id);
        app.goto(Step::Zeroing);
    }
}
