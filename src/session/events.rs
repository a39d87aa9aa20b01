//! Events the session engine emits; front ends (TUI, headless) and the record writer
//! consume them. The engine never waits for a consumer.

use crate::device::DeviceFault;
use crate::model::calibrate::CalibrationFit;
use crate::signal::{IterationMetrics, SessionSummary};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Why stimulation was stopped (docs/SAFETY.md). Every stop is logged with its cause and time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cause", rename_all = "snake_case")]
pub enum StopCause {
    /// Emergency-stop key (Space/Esc) or an operator command.
    Operator,
    /// SIGINT / SIGTERM / SIGHUP (named).
    Signal { name: String },
    /// Measured angle left the profile's range of motion.
    RangeOfMotion {
        angle_deg: f64,
        min_deg: f64,
        max_deg: f64,
    },
    /// No goniometer sample for longer than the limit.
    SensorSilence { silent_ms: f64 },
    /// The device reported a fault or the link failed.
    Device { fault: DeviceFault },
    /// A panic in fes-ilc.
    Panic { message: String },
    /// The angle sensor's data cannot be trusted (not finite, clock stuck or running
    /// backwards, frozen while stimulation changes): see docs/SAFETY.md.
    Sensor {
        fault: crate::session::sensor_watch::SensorFault,
    },
    /// The control loop missed its deadline by more than the board's watchdog (a
    /// suspended or starved host): nothing but STOP is sent after it.
    Stalled { stalled_ms: f64, limit_ms: f64 },
    /// The session record could not be written (disk full, folder made read-only): a
    /// session that cannot be recorded does not go on stimulating.
    RecordFailed { message: String },
    /// The arm did not come to rest near its zero before a trial could start (nothing
    /// was stimulated while waiting).
    NotRelaxed { angle_deg: f64, waited_s: f64 },
    /// The calibration found the desired peak out of the arm's reach and the operator
    /// chose (or left the default) to stop before trial 1 ([`TargetCheck`]).
    TargetUnreachable {
        desired_peak_deg: f64,
        reachable_deg: f64,
        top_us: f64,
    },
    /// The day's stimulation reached the profile's daily limit (today's records
    /// included): the output ramped down and the session ended; its record counts.
    DailyLimit {
        limit_s: f64,
        /// Stimulation today, this session included (s).
        today_s: f64,
    },
}

impl std::fmt::Display for StopCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopCause::Operator => write!(f, "emergency stop by the operator"),
            StopCause::Signal { name } => write!(f, "stopped by signal {name}"),
            StopCause::RangeOfMotion {
                angle_deg,
                min_deg,
                max_deg,
            } => write!(
                f,
                "angle {angle_deg:.1}° outside the range of motion {min_deg:.0}…{max_deg:.0}°"
            ),
            StopCause::SensorSilence { silent_ms } => {
                write!(f, "angle sensor silent for {silent_ms:.0} ms")
            }
            StopCause::Device { fault } => write!(f, "{fault}"),
            StopCause::Panic { message } => write!(f, "internal error: {message}"),
            StopCause::Sensor { fault } => write!(f, "angle sensor: {fault}"),
            StopCause::Stalled {
                stalled_ms,
                limit_ms,
            } => write!(
                f,
                "control loop stalled for {stalled_ms:.0} ms (limit {limit_ms:.0} ms): only STOP was sent after it"
            ),
            StopCause::TargetUnreachable {
                desired_peak_deg,
                reachable_deg,
                top_us,
            } => write!(
                f,
                "target out of reach: reached {reachable_deg:.1}° at {top_us:.0} µs; target {desired_peak_deg:.0}° (nothing more was stimulated; lower the target, or scale or keep it: --unreachable scale|keep for run and script)"
            ),
            StopCause::DailyLimit { limit_s, today_s } => write!(
                f,
                "daily stimulation limit reached: {today_s:.0} s of {limit_s:.0} s today (profile stimulation.daily_limit_s); output ramped down, the record is kept and counts in today's dose"
            ),
            StopCause::RecordFailed { message } => {
                write!(f, "the session record cannot be written: {message}")
            }
            StopCause::NotRelaxed {
                angle_deg,
                waited_s,
            } => write!(
                f,
                "the arm did not relax: still at {angle_deg:.1}° after {waited_s:.0} s (a trial starts only from rest, within {:.0}° of the zero)",
                crate::limits::RELAXED_MAX_DEG
            ),
        }
    }
}

/// One event of a running session. `t_s` is session time (since start).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum SessionEvent {
    /// Before trial `iteration` (0 = calibration) the arm is not yet at rest near its
    /// zero: nothing is stimulated until it is (about once a second while waiting).
    WaitingForRelax {
        iteration: usize,
        t_s: f64,
        /// Zeroed angle now.
        angle_rad: f64,
        waited_s: f64,
    },
    /// A trial begins. `desired_rad` holds y_d(1) … y_d(N).
    TrialStarted {
        iteration: usize,
        iterations: usize,
        t_s: f64,
        samples: usize,
        desired_rad: Arc<Vec<f64>>,
    },
    /// One 10 ms sample of the running trial (k = 1 … N).
    Sample {
        iteration: usize,
        k: usize,
        t_s: f64,
        desired_rad: f64,
        /// Zeroed measured angle.
        angle_rad: f64,
        /// Pulse width commanded after the limiter (µs).
        pulse_width_us: f64,
        /// The controller's own signal for this sample (e.g. POILC's p(t)), before NN2.
        control_signal: f64,
    },
    /// The overshoot guard cut the pulse width: the angle was more than the margin above
    /// the desired angle (docs/SAFETY.md). One event per episode.
    OvershootGuard {
        iteration: usize,
        k: usize,
        t_s: f64,
        angle_rad: f64,
        desired_rad: f64,
        /// The cap put on the next pulse widths (µs).
        cut_to_us: f64,
    },
    /// An angle sample further from the last one than an elbow can move in the time
    /// between them was dropped (docs/SAFETY.md, "Sensor checks"); `count` is the
    /// step's total so far. Glitches that repeat stop the step.
    SensorGlitch {
        iteration: usize,
        t_s: f64,
        jump_deg: f64,
        dt_s: f64,
        count: usize,
    },
    /// The angle stayed more than the margin above the desired angle with the output
    /// off: the guard ended the trial (no output for the rest of it); the session goes on.
    GuardEndedTrial {
        iteration: usize,
        k: usize,
        t_s: f64,
        angle_rad: f64,
        desired_rad: f64,
    },
    /// The desired peak checked against the calibration, before trial 1.
    TargetChecked { t_s: f64, target: TargetCheck },
    /// The target is out of reach and the front end decides: the session holds with no
    /// output until the operator answers through [`TargetAnswer`] (scale, keep or stop).
    TargetQuestion { t_s: f64, target: TargetCheck },
    /// The calibration trial ended and the model was fitted to it (iteration 0).
    Calibrated { t_s: f64, report: CalibrationReport },
    /// The new-day check's ramp begins (iteration 0; its samples are the check's).
    DayCheckStarted { t_s: f64 },
    /// The new-day check compared the arm with the saved model and decided.
    DayChecked {
        t_s: f64,
        check: crate::session::day_check::DayCheck,
    },
    /// A trial ended with these metrics.
    TrialEnded {
        iteration: usize,
        t_s: f64,
        metrics: IterationMetrics,
    },
    /// The session shows fatigue (docs/METHOD.md): reported once, after the trial
    /// `finding.iteration`, with advice for the operator.
    FatigueSuspected {
        t_s: f64,
        finding: crate::session::fatigue::FatigueFinding,
    },
    /// The rests from now on are longer: the input nears its maximum (docs/METHOD.md,
    /// "Rest adaptation").
    RestLengthened {
        t_s: f64,
        change: crate::session::rest::RestChange,
    },
    /// The model and controller were updated between trials.
    ModelUpdated {
        iteration: usize,
        t_s: f64,
        update_ms: f64,
        /// POILC step size β of the next iteration, if the controller has one.
        beta: Option<f64>,
        note: String,
    },
    /// Rest between trials: seconds left.
    Resting {
        iteration: usize,
        t_s: f64,
        remaining_s: f64,
    },
    /// The operator paused after the trial: the session holds after the rest of
    /// `iteration` (no stimulation) until resumed.
    Paused { iteration: usize, t_s: f64 },
    /// The held session continues with the next trial.
    Resumed { iteration: usize, t_s: f64 },
    /// An unassisted probe trial begins: no output, the person follows `desired_rad`
    /// on their own (docs/METHOD.md, "Probe trials").
    ProbeStarted {
        when: crate::session::probe::ProbeWhen,
        t_s: f64,
        samples: usize,
        desired_rad: Arc<Vec<f64>>,
    },
    /// One 10 ms sample of the probe (k = 1 … N; the pulse width is 0).
    ProbeSample {
        when: crate::session::probe::ProbeWhen,
        k: usize,
        t_s: f64,
        desired_rad: f64,
        angle_rad: f64,
        pulse_width_us: f64,
    },
    /// The probe ended with these tracking metrics.
    ProbeEnded {
        when: crate::session::probe::ProbeWhen,
        t_s: f64,
        metrics: IterationMetrics,
    },
    /// Stimulation stopped by the safety supervisor.
    Stopped { t_s: f64, cause: StopCause },
    /// The session ended (completed or not).
    Finished {
        t_s: f64,
        completed: bool,
        summary: Option<SessionSummary>,
    },
}

/// What a calibration did (events.jsonl, summary.json, the profile, the TUI).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationReport {
    #[serde(flatten)]
    pub fit: CalibrationFit,
    /// Desired peak the excitation aimed at and the guard margin (°).
    pub desired_peak_deg: f64,
    pub margin_deg: f64,
    /// Overshoot-guard episodes during the calibration trial.
    pub guard_episodes: usize,
    /// Whether the calibration ramp came within its tolerance of the desired peak
    /// (else it ended at the maximum pulse width, where the arm stalled, or its time).
    #[serde(default = "yes")]
    pub reached_peak: bool,
    /// The session's maximum pulse width (µs; 0 in records written before it was kept).
    #[serde(default)]
    pub max_pw_us: f64,
    /// The short reach probe after a ramp that stalled with width left below the desired
    /// peak (none when the ramp reached the peak or the maximum).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reach_probe: Option<ReachProbe>,
}

/// What the reach probe found (docs/METHOD.md, "A target out of reach"): after a rest,
/// a brief fast ramp toward the maximum that ends once the arm holds within the
/// tolerance of the desired peak.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReachProbe {
    /// Highest angle the arm held for [`ReachProbe::HOLD_S`] (smoothed, °).
    pub reached_deg: f64,
    /// Highest width the probe asked for up to then (µs).
    pub top_us: f64,
    /// Whether it held within the tolerance of the desired peak.
    pub reached_target: bool,
    /// Rest before it (s) and its stimulation (s).
    pub rest_s: f64,
    pub stimulation_s: f64,
}

impl ReachProbe {
    /// How long an angle must be held to count as reached (s): a swing past the arm's
    /// static angle does not count.
    pub const HOLD_S: f64 = 0.3;

    /// One line for the operator.
    pub fn message(&self) -> String {
        format!(
            "reach probe after a {:.0} s rest: held {:.1}° at {:.0} µs{}",
            self.rest_s,
            self.reached_deg,
            self.top_us,
            if self.reached_target {
                " (the desired peak)"
            } else {
                ""
            }
        )
    }
}

fn yes() -> bool {
    true
}

/// What to do when the desired peak is out of the arm's reach (`--unreachable`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum UnreachableAction {
    /// Scale the trajectory to what the arm reaches (minus the tolerance).
    Scale,
    /// Keep the target (the trials will fall short; never called fatigue).
    Keep,
    /// Stop before trial 1 (the calibration is kept).
    #[default]
    Stop,
    /// Calibrate again and check the target against the fresh reach. Offered where the
    /// reach is a saved model's (the TUI's question; `run` and `script` have
    /// `--calibrate always`); after a fresh calibration it stops, as `stop`.
    #[value(skip)]
    Recalibrate,
}

impl std::fmt::Display for UnreachableAction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            UnreachableAction::Scale => "scale",
            UnreachableAction::Keep => "keep",
            UnreachableAction::Stop => "stop",
            UnreachableAction::Recalibrate => "recalibrate",
        })
    }
}

/// Where an interactive front end puts the operator's answer to a
/// [`SessionEvent::TargetQuestion`]; the session takes it from there.
pub type TargetAnswer = std::sync::Arc<std::sync::Mutex<Option<UnreachableAction>>>;

/// The desired peak against what the calibration reached (summary `target`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetCheck {
    pub desired_peak_deg: f64,
    /// Highest angle the calibration reached (°), at `top_us`.
    pub reachable_deg: f64,
    pub top_us: f64,
    /// The session's maximum pulse width (µs; 0 when not known).
    #[serde(default)]
    pub max_pw_us: f64,
    pub reachable: bool,
    /// `none` when reachable, else the action taken.
    pub action: String,
    /// The trajectory's scale when the action is `scale` (1 otherwise).
    pub scale: f64,
    /// Where `reachable_deg` comes from (`ramp` in records written before the probe).
    #[serde(default)]
    pub source: ReachSource,
    /// The reach is the saved model's, from the calibration of an earlier session
    /// (nothing was stimulated for this check).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub from_saved_model: bool,
}

/// What measured the reach the target check uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReachSource {
    /// The calibration ramp.
    #[default]
    Ramp,
    /// The short probe after a ramp that stalled with width left.
    ReachProbe,
}

impl std::fmt::Display for ReachSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ReachSource::Ramp => "ramp",
            ReachSource::ReachProbe => "reach_probe",
        })
    }
}

impl TargetCheck {
    /// Tolerance below the desired peak that still counts as reached (°).
    pub const TOLERANCE_DEG: f64 = 3.0;
    /// Pulse width left below the maximum that the message names (µs), and below which
    /// a stalled calibration ramp is followed by the reach probe.
    pub const HEADROOM_US: f64 = 20.0;

    /// From a calibration and the action for an unreachable target.
    pub fn of(report: &CalibrationReport, action: UnreachableAction) -> Self {
        let desired = report.desired_peak_deg;
        let (mut reached, mut top_us) = (report.fit.peak_angle_deg, report.fit.top_us);
        let mut reachable = report.reached_peak && reached >= desired - Self::TOLERANCE_DEG;
        let mut source = ReachSource::Ramp;
        // The probe only ever adds reach it held (never a swing past the static angle),
        // with the same tolerance.
        if let Some(p) = report.reach_probe.filter(|_| !reachable)
            && (p.reached_target || p.reached_deg > reached)
        {
            reachable = p.reached_target && p.reached_deg >= desired - Self::TOLERANCE_DEG;
            (reached, top_us, source) = (p.reached_deg, p.top_us, ReachSource::ReachProbe);
        }
        let mut check = Self::verdict(desired, reached, top_us, reachable, action);
        (check.max_pw_us, check.source) = (report.max_pw_us, source);
        check
    }

    /// A session's desired peak against the reach a saved model's calibration found out
    /// of reach for its own target: the arm is not stimulated again to learn it.
    pub fn of_saved(
        limit: &crate::model::calibrate::ReachLimit,
        desired_peak_deg: f64,
        max_pw_us: f64,
        action: UnreachableAction,
    ) -> Self {
        let reachable = limit.reached_deg >= desired_peak_deg - Self::TOLERANCE_DEG;
        let mut check = Self::verdict(
            desired_peak_deg,
            limit.reached_deg,
            limit.top_us,
            reachable,
            action,
        );
        check.max_pw_us = max_pw_us;
        check.from_saved_model = true;
        if limit.by_reach_probe {
            check.source = ReachSource::ReachProbe;
        }
        check
    }

    /// The saved form of an out-of-reach verdict (`None` when the target was reached).
    pub fn reach_limit(&self) -> Option<crate::model::calibrate::ReachLimit> {
        (!self.reachable).then_some(crate::model::calibrate::ReachLimit {
            reached_deg: self.reachable_deg,
            top_us: self.top_us,
            by_reach_probe: self.source == ReachSource::ReachProbe,
        })
    }

    fn verdict(
        desired: f64,
        reached: f64,
        top_us: f64,
        reachable: bool,
        action: UnreachableAction,
    ) -> Self {
        let scale = if !reachable && action == UnreachableAction::Scale && desired > 0.0 {
            ((reached - Self::TOLERANCE_DEG) / desired).clamp(0.0, 1.0)
        } else {
            1.0
        };
        Self {
            desired_peak_deg: desired,
            reachable_deg: reached,
            top_us,
            max_pw_us: 0.0,
            reachable,
            action: if reachable {
                "none".into()
            } else {
                action.to_string()
            },
            scale,
            source: ReachSource::Ramp,
            from_saved_model: false,
        }
    }

    /// For the operator, with the numbers.
    pub fn message(&self) -> String {
        let mut probe = if self.source == ReachSource::ReachProbe {
            " in the reach probe"
        } else {
            ""
        }
        .to_string();
        if self.from_saved_model {
            probe.push_str(" at the saved model's calibration");
        }
        let mut head = format!(
            "target out of reach: reached {:.1}° at {:.0} µs{probe}; target {:.0}°",
            self.reachable_deg, self.top_us, self.desired_peak_deg
        );
        // A ramp that stopped rising below the maximum: the arm saturated or tired on the
        // slow ramp; a trial's faster movement sometimes reaches further.
        let headroom = self.max_pw_us - self.top_us;
        if headroom >= Self::HEADROOM_US {
            head.push_str(&format!(
                " (the angle stopped rising {headroom:.0} µs below the {:.0} µs maximum: the arm saturated or tired)",
                self.max_pw_us
            ));
        }
        match self.action.as_str() {
            "scale" => format!(
                "{head}: trajectory scaled ×{:.2} (peak {:.1}°)",
                self.scale,
                self.scale * self.desired_peak_deg
            ),
            "keep" => format!("{head}: target kept (the trials will fall short of it)"),
            "stop" if self.from_saved_model => format!(
                "{head}: stopped before trial 1, with nothing stimulated (lower the target, or scale or keep it; `--calibrate always` measures the reach again)"
            ),
            "stop" => format!(
                "{head}: stopped before trial 1 (the calibrated model is kept with the record and the profile)"
            ),
            _ => format!(
                "target {:.0}° within reach (reached {:.1}° at {:.0} µs{probe})",
                self.desired_peak_deg, self.reachable_deg, self.top_us
            ),
        }
    }
}

/// Where the engine sends its events. Implementations must not block.
pub trait EventSink {
    fn emit(&mut self, ev: SessionEvent);
}

impl EventSink for Vec<SessionEvent> {
    fn emit(&mut self, ev: SessionEvent) {
        self.push(ev);
    }
}

impl EventSink for std::sync::mpsc::Sender<SessionEvent> {
    fn emit(&mut self, ev: SessionEvent) {
        // A front end that went away must not stop the session (or its safety checks).
        let _ = self.send(ev);
    }
}

/// Discards events (fast batch comparisons).
pub struct NullSink;
impl EventSink for NullSink {
    fn emit(&mut self, _ev: SessionEvent) {}
}

/// Fan an event out to several sinks (record writer + front end).
pub struct FnSink<F: FnMut(SessionEvent)>(pub F);
impl<F: FnMut(SessionEvent)> EventSink for FnSink<F> {
    fn emit(&mut self, ev: SessionEvent) {
        (self.0)(ev)
    }
}

#[cfg(test)]
mod target_tests {
    use super::*;

    fn check(top_us: f64, max_pw_us: f64) -> TargetCheck {
        TargetCheck {
            desired_peak_deg: 50.0,
            reachable_deg: 42.5,
            top_us,
            max_pw_us,
            reachable: false,
            action: "stop".into(),
            scale: 1.0,
            source: ReachSource::Ramp,
            from_saved_model: false,
        }
    }

    #[test]
    fn an_out_of_reach_message_names_the_width_left_below_the_maximum() {
        let m = check(566.0, 745.0).message();
        assert!(
            m.starts_with("target out of reach: reached 42.5° at 566 µs; target 50°"),
            "{m}"
        );
        assert!(m.contains("179 µs below the 745 µs maximum"), "{m}");
        // At the maximum, or in a record written before the maximum was kept: no claim.
        assert!(!check(745.0, 745.0).message().contains("below the"));
        assert!(!check(566.0, 0.0).message().contains("below the"));
    }

    /// What a calibration found out of reach is kept, and a later target is judged
    /// against it with the same tolerance and scaling as after a calibration.
    #[test]
    fn a_saved_reach_judges_a_later_target_as_the_calibration_did() {
        let limit = check(566.0, 745.0)
            .reach_limit()
            .expect("out of reach: kept");
        assert_eq!((limit.reached_deg, limit.top_us), (42.5, 566.0));
        let within = TargetCheck {
            reachable: true,
            ..check(566.0, 745.0)
        };
        assert_eq!(within.reach_limit(), None, "a reached target keeps nothing");

        let later =
            |desired| TargetCheck::of_saved(&limit, desired, 745.0, UnreachableAction::Scale);
        let t = later(45.0);
        assert!(t.reachable && t.action == "none" && t.scale == 1.0, "{t:?}");
        let t = later(60.0);
        assert!(!t.reachable && t.from_saved_model, "{t:?}");
        assert!((t.scale * 60.0 - (42.5 - TargetCheck::TOLERANCE_DEG)).abs() < 1e-9);
        assert!(
            t.message().contains("at the saved model's calibration"),
            "{}",
            t.message()
        );
    }
}
