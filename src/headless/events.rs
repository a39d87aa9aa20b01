//! The lines `run` and `script` show for the workflow's events, built here once: each
//! event's JSON line (`--json`, docs/FORMATS.md, "JSON lines") and its text line, so the
//! two front ends say the same about the same event. A script's lines carry its step.

use super::output::Reporter;
use crate::session::SessionEvent;
use crate::workflow::{ElectrodeEvent, ModelEvent, WorkflowEvent, ZeroingEvent};
use serde_json::{Value, json};

/// A number for JSON (`null` when not finite).
pub(crate) fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// What a headless front end shows of the workflow's events. It remembers whether the
/// trial-0 ramp running is the new-day check or the calibration (both run as trial 0).
#[derive(Debug, Default, Clone, Copy)]
pub struct EventLines {
    /// The script step the events belong to (`"step"` in each line); `None` for `run`.
    pub step: Option<usize>,
    day_check: bool,
}

impl EventLines {
    /// The lines of a script's step `step` (1-based).
    pub fn of_step(step: usize) -> Self {
        Self {
            step: Some(step),
            day_check: false,
        }
    }

    /// Show `ev`: its JSON line (`--json`), else its text line on stdout; the model
    /// step's notes go to stderr. A finished trial's row is the front end's own table.
    pub fn show(&mut self, rep: Reporter, ev: &WorkflowEvent) {
        if let WorkflowEvent::Model(m) = ev {
            return model_notes(rep, m);
        }
        let Some((mut v, text)) = self.line(ev) else {
            return;
        };
        if let Some(s) = self.step {
            v["step"] = json!(s);
        }
        rep.progress(v);
        if let Some(t) = text.filter(|_| !rep.json) {
            println!("{t}");
        }
    }

    /// The JSON line (without the step) and the text line of a zeroing, electrode or
    /// session event; `None` for the events headless front ends do not show (samples,
    /// trial starts, …).
    pub fn line(&mut self, ev: &WorkflowEvent) -> Option<(Value, Option<String>)> {
        let what = if self.day_check {
            "day_check"
        } else {
            "calibration"
        };
        let s = match ev {
            WorkflowEvent::Zeroing(ZeroingEvent::Accepted {
                offset_deg,
                spread_deg,
                rate_hz,
                ..
            }) => {
                return Some((
                    json!({"event": "zeroing", "accepted": true, "offset_deg": offset_deg,
                        "spread_deg": spread_deg, "rate_hz": rate_hz}),
                    Some(format!(
                        "zero set: offset {offset_deg:.2}° (spread {spread_deg:.2}°, {rate_hz:.0} Hz)"
                    )),
                ));
            }
            WorkflowEvent::Zeroing(ZeroingEvent::Rejected { reason }) => {
                return Some((
                    json!({"event": "zeroing", "accepted": false, "message": reason}),
                    Some(format!("zeroing rejected: {reason}")),
                ));
            }
            WorkflowEvent::Electrodes(ElectrodeEvent::WaitingForRelax { angle_deg }) => {
                return Some(relax(0, angle_deg.to_radians()));
            }
            WorkflowEvent::Session(s) => s,
            _ => return None,
        };
        Some(match s {
            SessionEvent::DayCheckStarted { t_s } => {
                self.day_check = true;
                (
                    json!({"event": "day_check", "stage": "started", "t_s": t_s}),
                    Some("new-day check: a guarded ramp below the calibrated reach compares the arm with the saved model…"
                        .to_string()),
                )
            }
            // The check's decision; a calibration may follow.
            SessionEvent::DayChecked { check, .. } => {
                self.day_check = false;
                (
                    json!({"event": "day_checked", "check": check, "message": check.message()}),
                    Some(format!("  ☀ {}", check.message())),
                )
            }
            // The calibration trial's first sample: it has no TrialStarted of its own.
            SessionEvent::Sample {
                iteration: 0,
                k: 1,
                t_s,
                ..
            } if !self.day_check => (
                json!({"event": "calibration", "stage": "started", "t_s": t_s}),
                Some(
                    "calibration trial: a guarded ramp and short pulses fit the model to this arm…"
                        .to_string(),
                ),
            ),
            SessionEvent::Sample {
                iteration: 0,
                k,
                t_s,
                angle_rad,
                pulse_width_us,
                ..
            } if *k > 0 && *k % 500 == 0 => {
                let (deg, secs) = (angle_rad.to_degrees(), *k as f64 * crate::signal::TS_S);
                let label = if self.day_check {
                    "new-day check"
                } else {
                    "calibration"
                };
                (
                    json!({"event": what, "stage": "progress", "t_s": t_s,
                        "trial_s": secs, "angle_deg": finite(deg), "pulse_width_us": pulse_width_us}),
                    Some(format!(
                        "  {label} {secs:.0} s · {deg:.1}° · {pulse_width_us:.0} µs"
                    )),
                )
            }
            SessionEvent::Calibrated { t_s, report } => {
                let f = &report.fit;
                (
                    {
                        let mut v = json!({"event": "calibration", "stage": "fitted", "t_s": t_s,
                            "stimulation_s": f.stimulation_s, "e_mse_rad2": f.e_mse_rad2,
                            "prior_e_mse_rad2": f.prior_e_mse_rad2});
                        if let Some(p) = &report.reach_probe {
                            v["reach_probe"] = json!(p);
                        }
                        v
                    },
                    Some(format!(
                        "calibrated: {:.1} s of stimulation · e_MSE {:.2e} → {:.2e} rad² (prior → fitted){}",
                        f.stimulation_s,
                        f.prior_e_mse_rad2,
                        f.e_mse_rad2,
                        report
                            .reach_probe
                            .map_or(String::new(), |p| format!(" · {}", p.message()))
                    )),
                )
            }
            SessionEvent::TrialEnded { metrics, .. } => (
                json!({
                    "event": "iteration",
                    "iteration": metrics.iteration,
                    "mse_rad2": metrics.mse_rad2,
                    "rmse_rad": metrics.rmse_rad,
                    "rmse_deg": metrics.rmse_deg,
                    "max_abs_error_deg": metrics.max_abs_error_deg,
                    "normalised_error": finite(metrics.normalised_error),
                }),
                None,
            ),
            SessionEvent::ModelUpdated {
                iteration,
                update_ms,
                beta,
                note,
                ..
            } => (
                json!({
                    "event": "model_updated", "iteration": iteration, "update_ms": update_ms,
                    "beta": beta, "note": note,
                }),
                None,
            ),
            SessionEvent::Stopped { t_s, cause } => (
                json!({
                    "event": "stopped", "t_s": t_s, "cause": cause, "message": cause.to_string(),
                }),
                None,
            ),
            SessionEvent::FatigueSuspected { finding, .. } => {
                let mut v = json!(crate::session::fatigue::FatigueNote::from(*finding));
                v["event"] = json!("fatigue_suspected");
                (
                    v,
                    Some(format!("  ⚠ {} — {}", finding.message(), finding.advice())),
                )
            }
            SessionEvent::RestLengthened { change, .. } => {
                let mut v = json!(change);
                v["event"] = json!("rest_lengthened");
                v["message"] = json!(change.message());
                (v, Some(format!("  ⏱ {change}")))
            }
            SessionEvent::WaitingForRelax {
                iteration,
                angle_rad,
                ..
            } => relax(*iteration, *angle_rad),
            SessionEvent::SensorGlitch {
                iteration,
                t_s,
                jump_deg,
                dt_s,
                count,
            } => {
                let message = format!(
                    "angle sample dropped: a jump of {jump_deg:.1}° in {:.0} ms is faster than an elbow moves (glitch {count} of this trial)",
                    dt_s * 1e3
                );
                (
                    json!({
                        "event": "sensor_glitch", "iteration": iteration, "t_s": t_s,
                        "jump_deg": jump_deg, "dt_s": dt_s, "count": count, "message": message,
                    }),
                    Some(format!("  ⚠ {message}")),
                )
            }
            SessionEvent::TargetChecked { target, .. } if !target.reachable => (
                json!({
                    "event": "target_unreachable", "target": target, "message": target.message(),
                }),
                Some(format!("  ⚠ {}", target.message())),
            ),
            _ => return None,
        })
    }
}

/// A trial waiting for the arm to relax: a `waiting_for_relax` line.
fn relax(iteration: usize, angle_rad: f64) -> (Value, Option<String>) {
    let deg = angle_rad.to_degrees();
    let message = crate::session::engine::relax_message(deg);
    (
        json!({
            "event": "waiting_for_relax", "iteration": iteration, "angle_deg": finite(deg),
            "message": message,
        }),
        Some(format!("  … {message}")),
    )
}

/// The model step's warnings (a `warning` line, and stderr) and pretraining progress
/// (`pretrain` lines); its stages in words on stderr.
fn model_notes(rep: Reporter, ev: &ModelEvent) {
    match ev {
        ModelEvent::Warning { message } => {
            rep.progress(json!({"event": "warning", "message": message}));
            rep.note(message);
        }
        ModelEvent::Progress {
            stage,
            fraction: None,
            ..
        } => rep.note(stage),
        ModelEvent::Pretrain(e) => rep.progress(pretrain_progress(e)),
        _ => {}
    }
}

/// The model step's notes of any workflow event (nothing for the others).
pub fn print_model_notes(rep: Reporter, ev: &WorkflowEvent) {
    if let WorkflowEvent::Model(m) = ev {
        model_notes(rep, m);
    }
}

/// A pretraining event as a `--json` progress line: `{"event": "pretrain", "stage": …}`.
pub fn pretrain_progress(e: &crate::model::pretrain::PretrainEvent) -> Value {
    let mut v = serde_json::to_value(e).unwrap_or_default();
    if let Value::Object(m) = &mut v {
        let stage = m.remove("event").unwrap_or_default();
        m.insert("stage".into(), stage);
        m.insert("event".into(), "pretrain".into());
    }
    v
}
