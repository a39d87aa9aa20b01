//! Workflow events of the steps before the session: zeroing, electrode check, model.

use crate::tui::app::wall_clock_now;
use crate::tui::app::{
    App, ElectrodeResult, ModelCandidate, Output, RampPhase, Step, ZeroingResult,
};
use crate::workflow::{ElectrodeEvent, ModelEvent, WorkflowStep, ZeroingEvent};

pub(super) fn ui_step(s: WorkflowStep) -> Step {
    match s {
        WorkflowStep::Zeroing => Step::Zeroing,
        WorkflowStep::Electrodes => Step::Electrodes,
        WorkflowStep::Model => Step::Model,
        WorkflowStep::Session => Step::Session,
    }
}

/// A step begins: clear what its screen showed of the last run.
pub(super) fn started(app: &mut App, s: &WorkflowStep) {
    if app.demo {
        app.goto(ui_step(*s));
    }
    match s {
        WorkflowStep::Zeroing => {
            app.zeroing.result = None;
            app.zeroing.progress = Some(0.0);
        }
        WorkflowStep::Electrodes => {
            app.electrodes.phase = RampPhase::RampUp;
            app.electrodes.angle_deg.clear();
            app.electrodes.pw_us.clear();
            app.electrodes.result = None;
        }
        WorkflowStep::Model => {
            app.model.warning = None;
            app.model.ready = false;
            app.model.progress = Some(0.0);
            app.model.e_mse_per_recursion.clear();
            app.model.candidates.clear();
        }
        WorkflowStep::Session => {}
    }
}

pub(super) fn zeroing(app: &mut App, z: &ZeroingEvent) {
    match z {
        ZeroingEvent::Progress {
            live_angle_deg,
            offset_in_force_deg,
            spread_deg,
            rate_hz,
            fraction,
        } => {
            let v = &mut app.zeroing;
            v.live_angle_deg = Some(*live_angle_deg);
            v.offset_in_force_deg = *offset_in_force_deg;
            v.spread_deg = Some(*spread_deg);
            v.rate_hz = Some(*rate_hz);
            v.progress = Some(*fraction);
        }
        ZeroingEvent::Accepted {
            offset_deg,
            spread_deg,
            rate_hz,
            ..
        } => {
            let v = &mut app.zeroing;
            // The live angle had the offset in force removed (the profile's, or an
            // earlier capture's): now the new one instead, subtracted once.
            let prev = v.offset_in_force_deg;
            v.live_angle_deg = v.live_angle_deg.map(|a| a + prev - offset_deg);
            v.offset_in_force_deg = *offset_deg;
            v.spread_deg = Some(*spread_deg);
            v.rate_hz = Some(*rate_hz);
            v.progress = None;
            v.result = Some(ZeroingResult::Accepted {
                offset_deg: *offset_deg,
                at: wall_clock_now(),
            });
        }
        ZeroingEvent::Rejected { reason } => {
            app.zeroing.progress = None;
            app.zeroing.result = Some(ZeroingResult::Rejected {
                reason: reason.clone(),
            });
        }
    }
}

pub(super) fn electrodes(app: &mut App, e: &ElectrodeEvent) {
    match e {
        ElectrodeEvent::Started {
            ramp_us_per_s,
            cap_us,
            warning,
        } => {
            app.electrodes.ramp_us_per_s = *ramp_us_per_s;
            app.electrodes.cap_us = *cap_us;
            app.electrodes.device_warning = warning.clone();
            app.electrodes.phase = RampPhase::RampUp;
        }
        ElectrodeEvent::WaitingForRelax { angle_deg } => {
            app.electrodes.phase = RampPhase::WaitingForRelax;
            app.electrodes.relax_deg = *angle_deg;
        }
        ElectrodeEvent::Sample {
            t_s,
            angle_deg,
            pw_us,
            ramping_up,
        } => {
            let v = &mut app.electrodes;
            v.angle_deg.push((*t_s, *angle_deg));
            v.pw_us.push((*t_s, *pw_us));
            v.phase = if *ramping_up {
                RampPhase::RampUp
            } else {
                RampPhase::RampDown
            };
            if app.stopped.is_none() {
                app.status.output = if *pw_us > 0.0 {
                    Output::Stimulating { pw_us: *pw_us }
                } else {
                    Output::Armed
                };
            }
        }
        ElectrodeEvent::Done {
            threshold_us,
            gain_deg_per_100us,
            verdict,
            advice,
            history,
        } => {
            app.electrodes.phase = RampPhase::Done;
            app.electrodes.result = Some(ElectrodeResult {
                threshold_us: *threshold_us,
                gain_deg_per_100us: *gain_deg_per_100us,
                verdict: *verdict,
                advice: vec![advice.clone()],
                history: history.clone(),
            });
            app.status.output = Output::Idle;
        }
        ElectrodeEvent::Stopped { cause } => {
            app.electrodes.phase = RampPhase::Ready;
            if app.stopped.is_none() {
                app.note_stop(cause.clone(), None);
            }
            if let Some(st) = &mut app.stopped {
                st.confirmed = true;
            }
            app.status.output = Output::Idle;
        }
    }
}

pub(super) fn model(app: &mut App, m: &ModelEvent) {
    match m {
        ModelEvent::Started { source } => {
            app.model.source = source.clone();
            app.model.stage = "starting".into();
            app.model.progress = Some(0.0);
        }
        ModelEvent::Progress {
            stage,
            fraction,
            e_mse_rad2,
        } => {
            app.model.stage = stage.clone();
            if let Some(f) = fraction {
                app.model.progress = Some(*f);
            }
            if let Some(e) = e_mse_rad2 {
                app.model.e_mse_per_recursion.push(*e);
            }
        }
        ModelEvent::Warning { message } => {
            app.model.warning = Some(message.clone());
            // Also on the footer: a warning at a session's start (a raised target
            // calibrates again) arrives while the Session screen is shown.
            app.notice = Some(message.clone());
        }
        // The same stages arrive as `Progress` lines; the structured form is for `--json`.
        ModelEvent::Pretrain(_) => {}
        ModelEvent::Ready {
            source,
            nn_e_mse_rad2,
            poly_e_mse_rad2,
            provenance,
            calibration,
            calibrates,
        } => {
            app.model.calibration = calibration.clone();
            app.model.calibrates = *calibrates;
            app.model.provenance = provenance.clone();
            app.model.source = source.clone();
            app.model.stage = "ready".into();
            app.model.progress = None;
            app.model.ready = true;
            let poly_chosen = app.session.controller.to_lowercase().starts_with("ppoilc");
            app.model.candidates = [
                ("NN (NPOILC)", nn_e_mse_rad2, !poly_chosen),
                ("polynomial (PPOILC)", poly_e_mse_rad2, poly_chosen),
            ]
            .into_iter()
            .filter_map(|(n, e, c)| {
                e.map(|e| ModelCandidate {
                    name: n.into(),
                    e_mse: e,
                    chosen: c,
                })
            })
            .collect();
        }
    }
}
