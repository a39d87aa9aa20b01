//! Session events → the Session screen (trial traces, metrics, phase, output state).

use crate::session::SessionEvent;
use crate::tui::app::{App, Output, Screen, SessionPhase, Step, TrialTrace};
use std::sync::Arc;

impl App {
    /// Fold one session event into the state.
    pub(super) fn fold_session(&mut self, ev: &SessionEvent) {
        let sets_output = self.sample_sets_output();
        let s = &mut self.session;
        if !matches!(ev, SessionEvent::WaitingForRelax { .. }) {
            s.waiting_for_relax_deg = None;
        }
        // Phases in which nothing is sent: the header says so on every screen (it
        // follows what was last sent, not the last sample of the trial before).
        let output_off = matches!(
            ev,
            SessionEvent::WaitingForRelax { .. }
                | SessionEvent::Calibrated { .. }
                | SessionEvent::DayChecked { .. }
                | SessionEvent::TargetChecked { .. }
                | SessionEvent::TargetQuestion { .. }
                | SessionEvent::GuardEndedTrial { .. }
                | SessionEvent::Resting { .. }
                | SessionEvent::Paused { .. }
        );
        if output_off && self.stopped.is_none() && self.status.output != Output::Idle {
            self.status.output = Output::Armed;
            s.pulse_width_us = 0.0;
        }
        // The Summary counts the guard's episodes (calibration included).
        match ev {
            SessionEvent::OvershootGuard { .. } => s.guard_episodes += 1,
            SessionEvent::GuardEndedTrial { .. } => s.guard_ended_trials += 1,
            _ => {}
        }
        match ev {
            SessionEvent::WaitingForRelax { t_s, angle_rad, .. } => {
                s.waiting_for_relax_deg = Some(angle_rad.to_degrees());
                s.t_s = *t_s;
            }
            SessionEvent::TrialStarted {
                iteration,
                iterations,
                t_s,
                samples,
                desired_rad,
            } => {
                let ts = s.sample_period_s;
                let desired: Vec<(f64, f64)> = desired_rad
                    .iter()
                    .enumerate()
                    .map(|(i, y)| ((i + 1) as f64 * ts, y.to_degrees()))
                    .collect();
                let old = std::mem::take(&mut s.current);
                let new_session =
                    *iteration <= 1 || matches!(s.phase, SessionPhase::Finished { .. });
                if new_session {
                    s.previous = None;
                    s.history.clear();
                    s.metrics.clear();
                    s.summary = None;
                    s.beta = None;
                    s.update_ms = None;
                    s.pause_requested = false;
                    // Session time from the session's first trial: the calibration's
                    // when one ran (its trial 1 keeps that origin).
                    if *iteration == 0 || s.calibration.samples == 0 {
                        s.t0_s = *t_s;
                    }
                    s.stop = None;
                    s.fatigue = None;
                    s.rest_change = None;
                    s.export_path = None;
                    s.export_error = None;
                } else if !old.measured_deg.is_empty() && old.iteration != *iteration {
                    s.previous = Some(old);
                }
                s.current = TrialTrace {
                    iteration: *iteration,
                    desired_deg: Arc::new(desired),
                    measured_deg: Vec::with_capacity(*samples),
                    pw_us: Vec::with_capacity(*samples),
                    metrics: None,
                };
                s.iteration = *iteration;
                s.iterations = *iterations;
                s.samples = *samples;
                s.k = 0;
                s.sq_err_sum = 0.0;
                s.phase = SessionPhase::Trial;
                s.t_s = *t_s;
                if self.screen == Screen::Step(Step::Model)
                    || self.screen == Screen::Step(Step::Summary)
                {
                    self.screen = Screen::Step(Step::Session);
                }
                if self.status.output == Output::Idle && self.stopped.is_none() {
                    self.status.output = Output::Armed;
                }
            }
            SessionEvent::Sample {
                iteration: crate::session::record::CALIBRATION_ITERATION,
                k,
                t_s,
                desired_rad,
                pulse_width_us,
                angle_rad,
                ..
            } => {
                // The calibration trial: live output and its own panel, not a trial trace.
                let c = &mut s.calibration;
                if c.report.is_some() {
                    *c = Default::default();
                }
                c.samples += 1;
                c.stimulating_samples += usize::from(*pulse_width_us > 0.0);
                c.angle_deg = angle_rad.to_degrees();
                c.peak_angle_deg = c.peak_angle_deg.max(c.angle_deg);
                // The calibration's desired angle is its desired peak throughout.
                c.desired_peak_deg = Some(desired_rad.to_degrees()).filter(|d| *d > 0.0);
                let t = *k as f64 * s.sample_period_s;
                c.trace.push(t, c.angle_deg, *pulse_width_us);
                if sets_output {
                    s.pulse_width_us = *pulse_width_us;
                }
                s.t_s = *t_s;
                if self.stopped.is_none() {
                    self.status.output = if *pulse_width_us > 0.0 {
                        Output::Stimulating {
                            pw_us: *pulse_width_us,
                        }
                    } else {
                        Output::Armed
                    };
                }
            }
            SessionEvent::OvershootGuard { t_s, .. }
            | SessionEvent::SensorGlitch { t_s, .. }
            | SessionEvent::GuardEndedTrial { t_s, .. }
            | SessionEvent::TargetChecked { t_s, .. } => {
                s.t_s = *t_s;
                s.target_question = None;
                if self.overlay == Some(crate::tui::app::Overlay::TargetQuestion) {
                    self.overlay = None;
                }
            }
            SessionEvent::TargetQuestion { t_s, target } => {
                s.t_s = *t_s;
                s.target_question = Some(target.clone());
                // A popup the operator did not open (help, a prompt) gives way: the
                // session holds until this is answered.
                self.overlay = Some(crate::tui::app::Overlay::TargetQuestion);
            }
            SessionEvent::Calibrated { t_s, report } => {
                s.calibration.report = Some(report.clone());
                s.pulse_width_us = 0.0;
                s.t_s = *t_s;
                // The Model step shows the model the session now starts from.
                self.model.calibration = Some(report.fit.clone());
                self.model.calibrates = false;
            }
            SessionEvent::DayCheckStarted { t_s } => {
                s.calibration = Default::default();
                s.day_check_running = true;
                s.day_check = None;
                s.t_s = *t_s;
            }
            SessionEvent::DayChecked { t_s, check } => {
                // A calibration after it starts its own panel afresh.
                s.calibration = Default::default();
                s.day_check_running = false;
                s.day_check = Some(check.clone());
                s.pulse_width_us = 0.0;
                s.t_s = *t_s;
            }
            SessionEvent::FatigueSuspected { t_s, finding } => {
                s.fatigue = Some(*finding);
                s.t_s = *t_s;
            }
            SessionEvent::RestLengthened { t_s, change } => {
                s.rest_change = Some(*change);
                s.t_s = *t_s;
            }
            SessionEvent::Sample {
                k,
                t_s,
                desired_rad,
                angle_rad,
                pulse_width_us,
                ..
            } => {
                let t = *k as f64 * s.sample_period_s;
                s.current.measured_deg.push((t, angle_rad.to_degrees()));
                s.current.pw_us.push((t, *pulse_width_us));
                s.k = *k;
                s.sq_err_sum += (desired_rad - angle_rad).powi(2);
                if sets_output {
                    s.pulse_width_us = *pulse_width_us;
                }
                s.t_s = *t_s;
                if self.stopped.is_none() {
                    self.status.output = if *pulse_width_us > 0.0 {
                        Output::Stimulating {
                            pw_us: *pulse_width_us,
                        }
                    } else {
                        Output::Armed
                    };
                }
            }
            SessionEvent::TrialEnded { t_s, metrics, .. } => {
                s.current.metrics = Some(*metrics);
                s.history.push(s.current.clone());
                s.metrics.push(*metrics);
                s.pulse_width_us = 0.0;
                s.t_s = *t_s;
                if self.stopped.is_none() {
                    self.status.output = Output::Armed;
                }
            }
            SessionEvent::ModelUpdated {
                t_s,
                update_ms,
                beta,
                note,
                ..
            } => {
                s.update_ms = Some(*update_ms);
                s.beta = *beta;
                s.update_note = note.clone();
                s.t_s = *t_s;
            }
            SessionEvent::Resting {
                t_s, remaining_s, ..
            } => {
                s.phase = SessionPhase::Rest {
                    remaining_s: *remaining_s,
                };
                s.t_s = *t_s;
            }
            SessionEvent::Paused { t_s, .. } => {
                s.pauses += 1;
                s.phase = SessionPhase::Paused;
                s.pause_requested = true;
                s.t_s = *t_s;
            }
            SessionEvent::Resumed { t_s, .. } => {
                s.phase = SessionPhase::Rest { remaining_s: 0.0 };
                s.pause_requested = false;
                s.t_s = *t_s;
            }
            SessionEvent::ProbeStarted {
                when,
                t_s,
                desired_rad,
                ..
            } => {
                s.probe = Some(crate::tui::app::ProbeView {
                    when: Some(*when),
                    desired_deg: Arc::new(desired_rad.iter().map(|d| d.to_degrees()).collect()),
                    ..Default::default()
                });
                s.t_s = *t_s;
                if self.status.output == Output::Idle && self.stopped.is_none() {
                    self.status.output = Output::Armed;
                }
                if matches!(
                    self.screen,
                    Screen::Step(Step::Model) | Screen::Step(Step::Summary)
                ) {
                    self.screen = Screen::Step(Step::Session);
                }
            }
            SessionEvent::ProbeSample {
                k,
                t_s,
                desired_rad,
                angle_rad,
                ..
            } => {
                if let Some(p) = s.probe.as_mut() {
                    p.k = *k;
                    p.target_deg = desired_rad.to_degrees();
                    p.angle_deg = angle_rad.to_degrees();
                    p.measured_deg
                        .push((*k as f64 * s.sample_period_s, p.angle_deg));
                }
                s.pulse_width_us = 0.0;
                s.t_s = *t_s;
            }
            SessionEvent::ProbeEnded { t_s, metrics, .. } => {
                if let Some(p) = s.probe.as_mut() {
                    p.metrics = Some(*metrics);
                }
                s.t_s = *t_s;
            }
            SessionEvent::Stopped { t_s, cause } => {
                s.t_s = *t_s;
                s.target_question = None;
                if self.overlay == Some(crate::tui::app::Overlay::TargetQuestion) {
                    self.overlay = None;
                }
                let t = Some(s.session_time_s());
                let wall = self.stopped.as_ref().and_then(|x| x.wall_clock.clone());
                self.note_stop(cause.clone(), t);
                if let Some(st) = &mut self.stopped {
                    st.wall_clock = wall;
                    st.confirmed = true;
                }
                self.session.stop = self.stopped.clone();
            }
            SessionEvent::Finished { t_s, .. } if s.probe_return.is_some() => {
                // The end of a probe on its own: the session's phase and summary stay.
                if let Some(back) = &s.probe_return {
                    s.phase = back.phase;
                    s.summary = back.summary.clone();
                }
                s.pulse_width_us = 0.0;
                s.t_s = *t_s;
            }
            SessionEvent::Finished {
                t_s,
                completed,
                summary,
            } => {
                s.phase = SessionPhase::Finished {
                    completed: *completed,
                };
                s.summary = summary.clone();
                s.t_s = *t_s;
                s.pulse_width_us = 0.0;
                // A trial cut short by a stop is kept for the replay too.
                if !s.current.measured_deg.is_empty()
                    && s.history.last().map(|h| h.iteration) != Some(s.current.iteration)
                {
                    s.history.push(s.current.clone());
                }
                if self.stopped.is_none() {
                    self.status.output = Output::Idle;
                    if *completed && self.screen == Screen::Step(Step::Session) {
                        self.screen = Screen::Step(Step::Summary);
                    }
                }
            }
        }
    }
}
