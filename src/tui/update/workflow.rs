//! Workflow events that are not a step's own: session start and records, profiles,
//! the device, errors. The step events go to [`super::steps`].

use super::profiles::{entry_item, profile_item};
use super::steps;
use crate::session::SessionEvent;
use crate::session::electrode_check::CheckConfig;
use crate::tui::app::{App, Connection, PlanSummary, ProfileItem, RampPhase, Step, ZeroingResult};
use crate::workflow::WorkflowEvent;

/// Fold one workflow event into the view models.
pub(super) fn fold(app: &mut App, ev: &WorkflowEvent) {
    match ev {
        WorkflowEvent::StepStarted(s) => steps::started(app, s),
        WorkflowEvent::Zeroing(z) => steps::zeroing(app, z),
        WorkflowEvent::Electrodes(e) => steps::electrodes(app, e),
        WorkflowEvent::Model(m) => steps::model(app, m),
        WorkflowEvent::SessionStarted {
            controller,
            trajectory,
            record_dir,
        } => {
            app.session.controller = controller.clone();
            app.session.trajectory = trajectory.clone();
            if app.session.probe_return.is_some() {
                // A probe on its own: the session's view stays, the record is the probe's.
                return;
            }
            app.session.record_path = record_dir.as_ref().map(|p| p.display().to_string());
            // A new session: its calibration (if any) and findings come with it.
            app.session.calibration = Default::default();
            app.session.guard_episodes = 0;
            app.session.guard_ended_trials = 0;
            app.session.pauses = 0;
            app.session.fatigue = None;
            app.session.rest_change = None;
            if app.demo {
                app.goto(Step::Session);
            }
        }
        WorkflowEvent::Session(ev) => {
            app.fold_session(ev);
            if let SessionEvent::Finished { .. } = ev
                && app.demo
                && app.stopped.is_none()
            {
                app.goto(Step::Summary);
                // The session is the demo's last step: from the summary on, keys act
                // as keys (no race with the AutoFinished that follows the record).
                app.demo = false;
            }
        }
        WorkflowEvent::RecordSaved(dir) => {
            let path = Some(dir.display().to_string());
            match app.session.probe_return.take() {
                Some(back) => {
                    if let Some(p) = app.session.probe.as_mut() {
                        p.record_path = path;
                    }
                    app.session.record_path = back.record_path;
                }
                None => app.session.record_path = path,
            }
        }
        // The report lies in the record folder the summary already names.
        WorkflowEvent::ReportSaved(_) => {}
        WorkflowEvent::Profiles { dir, profiles } => {
            let mut items: Vec<ProfileItem> = profiles.iter().map(entry_item).collect();
            if !items.iter().any(|i| i.invalid.is_none()) {
                // Nothing usable on disk yet: keep the built-in simulated subject.
                items.extend(app.subject.profiles.iter().filter(|p| p.unsaved).cloned());
            }
            if let Some(d) = dir {
                app.subject.store_dir = Some(d.display().to_string());
            }
            app.set_profiles(items);
        }
        WorkflowEvent::Profile { profile, saved } => {
            if app
                .subject
                .pending
                .as_ref()
                .is_some_and(|(id, _)| *id == profile.id)
            {
                // The choice (or the new profile) is confirmed: an error of an earlier
                // attempt is over.
                app.subject.pending = None;
                app.subject.error = None;
            }
            // The start screen shows what this profile runs (the workflow runs it).
            app.session.plan = Some(PlanSummary::of(
                profile,
                app.session.typed_controller.as_deref(),
            ));
            app.session.controller = profile.controller.name.name().to_uppercase();
            // The electrode check ramps up to the profile's maximum, within 30° or the ROM.
            app.electrodes.cap_us = profile.stimulation.max_pw_us as f64;
            app.electrodes.max_angle_deg = CheckConfig::default()
                .max_angle_deg
                .min(profile.range_of_motion.max_deg);
            app.status.subject_id = Some(profile.id.clone());
            app.status.arm = Some(format!("{} arm", profile.arm));
            app.status.max_pw_us = profile.stimulation.max_pw_us as f64;
            let unsaved = saved.is_none()
                && app
                    .subject
                    .profiles
                    .iter()
                    .find(|p| p.id == profile.id)
                    .is_none_or(|p| p.unsaved);
            let item = profile_item(profile, unsaved);
            let mut items = app.subject.profiles.clone();
            // The built-in simulated subject is listed only while the directory has no
            // usable profile (as the directory listing does), never in and out.
            let saved_ones = items.iter().any(|p| !p.unsaved && p.invalid.is_none());
            match items.iter_mut().find(|p| p.id == profile.id) {
                Some(p) => *p = item,
                None if unsaved && saved_ones => {}
                None => items.push(item),
            }
            app.subject.in_use = Some(profile.id.clone());
            app.set_profiles(items);
        }
        WorkflowEvent::Device { name, connected } => {
            // The workflow starts over on a (re)opened device: zero, check and model
            // again (the control thread has dropped its zero offset and model).
            app.zeroing.result = None;
            app.zeroing.progress = None;
            app.electrodes.result = None;
            app.electrodes.phase = RampPhase::Ready;
            app.model = Default::default();
            // Nothing of the previous device's person stays on screen: no live angle
            // of the old sensor, no session of the previous profile shown as this one's.
            app.zeroing.live_angle_deg = None;
            app.zeroing.rate_hz = None;
            app.zeroing.spread_deg = None;
            if !app.session.running() {
                app.session = fresh_session(std::mem::take(&mut app.session));
            }
            app.status.device = Some(name.clone());
            match connected {
                Ok(info) => {
                    app.status.connection = Connection::Connected;
                    app.subject.devices = vec![
                        format!("stimulator {info}"),
                        format!("goniometer of {name}, 100 Hz"),
                    ];
                }
                Err(e) => {
                    app.status.connection = Connection::Lost(e.clone());
                    app.subject.devices = vec![format!("{name}: not connected ({e})")];
                }
            }
        }
        WorkflowEvent::DeviceNotReady { name, reason } => {
            app.zeroing.result = None;
            app.zeroing.progress = None;
            app.electrodes.result = None;
            app.electrodes.phase = RampPhase::Ready;
            app.model = Default::default();
            app.zeroing.live_angle_deg = None;
            app.zeroing.rate_hz = None;
            app.zeroing.spread_deg = None;
            if !app.session.running() {
                app.session = fresh_session(std::mem::take(&mut app.session));
            }
            app.status.device = Some(name.clone());
            app.status.connection = Connection::NotReady(reason.clone());
            app.subject.devices = vec![
                format!("{name}: not ready: {reason}"),
                "e edits the profile (the device opens once it is set)".into(),
            ];
            // Back to the Subject screen, where the missing setting is made.
            if matches!(app.screen, crate::tui::app::Screen::Step(s) if s != Step::Subject)
                && !app.session.running()
            {
                app.goto(Step::Subject);
            }
        }
        // A probe on its own that left no record (refused, stopped before it): the
        // session's view as it was.
        WorkflowEvent::StepFinished { .. } => {
            if let Some(back) = app.session.probe_return.take() {
                app.session.phase = back.phase;
                app.session.summary = back.summary;
                app.session.record_path = back.record_path;
            }
        }
        WorkflowEvent::AutoFinished => app.demo = false,
        WorkflowEvent::Error(msg) => error_text(app, msg),
    }
}

fn error_text(app: &mut App, msg: &str) {
    if let Some((_, before)) = app.subject.pending.take() {
        // The workflow refused the choice: back to the list, the header as it was.
        app.status = before;
        app.subject.chosen = None;
        app.subject.error = Some(msg.into());
        app.screen = crate::tui::app::Screen::Step(Step::Subject);
        return;
    }
    match app.step() {
        Step::Zeroing => {
            app.zeroing.progress = None;
            app.zeroing.result = Some(ZeroingResult::Rejected { reason: msg.into() });
        }
        Step::Model => {
            app.model.progress = None;
            app.model.stage = format!("error: {msg}");
        }
        _ => app.subject.error = Some(msg.into()),
    }
}

/// A session view with nothing of an earlier session: only what the next one runs.
fn fresh_session(old: crate::tui::app::SessionView) -> crate::tui::app::SessionView {
    crate::tui::app::SessionView {
        controller: old.controller,
        trajectory: old.trajectory,
        sample_period_s: old.sample_period_s,
        iterations: old.iterations,
        plan: old.plan,
        typed_controller: old.typed_controller,
        ..Default::default()
    }
}
