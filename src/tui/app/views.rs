//! The view models of the screens: what each screen shows, filled by
//! [`crate::tui::update`] from keys and workflow events.

use super::StopInfo;
use crate::signal::{IterationMetrics, SessionSummary};
use std::sync::Arc;

/// What a [`Prompt`] is for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PromptKind {
    /// Filter the profile list as you type (shown in the list's title).
    Search,
    /// The id of a new profile.
    NewProfile,
    /// A new value for `key` of profile `id`.
    Edit { id: String, key: String },
    /// The subject file of new profile `id` (its device becomes `sim:PATH`).
    SubjectFile { id: String },
}

/// A one-line text input. Space and Esc stay the emergency stop: Enter confirms,
/// Backspace on an empty input (or Tab) cancels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Prompt {
    pub kind: PromptKind,
    pub title: String,
    pub input: String,
    /// One line of help under the input.
    pub hint: String,
    /// Why the last Enter was refused (the prompt stays open to fix the input).
    pub error: Option<String>,
}

/// What a [`Picker`] chooses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PickerKind {
    /// The device of profile `id` (`sim:SUBJECT` or `serial:PATH`).
    Device { id: String },
    /// The field of profile `id` to edit.
    Field { id: String },
    /// A saved session record to replay.
    Record,
    /// The subject or device of new profile `id` (its limits follow it).
    NewDevice { id: String },
    /// The arm of new profile `id` on `device`.
    NewArm { id: String, device: String },
    /// The subject file of new profile `id`: the shipped ones, or a path typed.
    SubjectFile { id: String },
}

/// The device-list entry that asks for a subject file instead.
pub const SUBJECT_FILE_CHOICE: &str = "file:";

/// The notice Ctrl-Z shows: fes-ilc does not suspend (docs/SAFETY.md).
pub const SUSPEND_REFUSED: &str =
    "Ctrl-Z refused: a suspended fes-ilc could not stop stimulation. Space stops, q quits";

/// A list popup: `labels` shown, `values` returned.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Picker {
    pub kind: PickerKind,
    pub title: String,
    pub labels: Vec<String>,
    pub values: Vec<String>,
    pub selected: usize,
    /// Shown when the list is empty (or loading).
    pub empty: String,
}

/// One profile in the Subject list.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ProfileItem {
    pub id: String,
    pub arm: String,
    /// One line of detail: limits, last session …
    pub detail: String,
    /// Device spec (`sim:stroke-1`, `serial:/dev/ttyUSB0`).
    pub device: String,
    /// Editable fields and their values (`stimulation.max_pw_us` = `600` …).
    pub fields: Vec<(String, String)>,
    /// "3.21° on 2026-03-09T10:41:00Z".
    pub zero: Option<String>,
    /// "2026-03-09T10:52:07Z · …/records/2026-03-09T10-41-00Z_S-017".
    pub last_session: Option<String>,
    /// Electrode-check history, newest first, one line each.
    pub checks: Vec<String>,
    /// Lives in memory only (no profiles directory, or the built-in default).
    pub unsaved: bool,
    /// The file is not a valid profile: why.
    pub invalid: Option<String>,
}

/// Subject screen: the profiles and the devices.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SubjectView {
    pub profiles: Vec<ProfileItem>,
    /// Index into [`SubjectView::visible`] (the filtered list).
    pub selected: usize,
    /// Search text: only profiles whose id or device contains it are listed.
    pub filter: String,
    /// The profiles directory (`None`: profiles cannot be created or edited).
    pub store_dir: Option<String>,
    /// Devices to pick from: `sim:…` subjects, then serial ports.
    pub device_choices: Vec<String>,
    /// Device lines, e.g. ["stimulator sim:stroke-1 (FSP/1, 4 ch, max 1000 µs)", "goniometer sim 100 Hz"].
    pub devices: Vec<String>,
    /// An error to show (bad profile file, device not found …).
    pub error: Option<String>,
    /// Set once the operator has chosen (Enter).
    pub chosen: Option<String>,
    /// A choice the workflow has not confirmed yet, with the header from before it (put
    /// back if the workflow refuses, e.g. the profile is in use by another process).
    pub pending: Option<(String, super::StatusBar)>,
    /// A profile just created here: highlighted when the list next brings it.
    pub created: Option<String>,
    /// The profile the workflow works on now (its devices are [`Self::devices`]).
    pub in_use: Option<String>,
}

impl SubjectView {
    /// Indices into `profiles` of the profiles the filter lets through.
    pub fn visible(&self) -> Vec<usize> {
        let f = self.filter.to_lowercase();
        self.profiles
            .iter()
            .enumerate()
            .filter(|(_, p)| {
                f.is_empty()
                    || p.id.to_lowercase().contains(&f)
                    || p.device.to_lowercase().contains(&f)
            })
            .map(|(i, _)| i)
            .collect()
    }

    /// The highlighted profile.
    pub fn current(&self) -> Option<&ProfileItem> {
        self.visible()
            .get(self.selected)
            .and_then(|&i| self.profiles.get(i))
    }
}

/// Result of a zeroing capture (docs/DESIGN.md).
#[derive(Debug, Clone, PartialEq)]
pub enum ZeroingResult {
    Accepted { offset_deg: f64, at: String },
    Rejected { reason: String },
}

/// Zeroing screen (docs/DESIGN.md).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ZeroingView {
    /// Zeroed live angle (with the current offset).
    pub live_angle_deg: Option<f64>,
    /// The offset the live angle has removed (°): the profile's before a capture.
    pub offset_in_force_deg: f64,
    /// Spread of the capture so far and its limit.
    pub spread_deg: Option<f64>,
    pub spread_limit_deg: f64,
    /// Sensor rate (Hz).
    pub rate_hz: Option<f64>,
    /// 0…1 while recording; `None` when not recording.
    pub progress: Option<f64>,
    /// Seconds to record (≥ 2).
    pub capture_s: f64,
    pub result: Option<ZeroingResult>,
}

/// Phase of the electrode check ramp (docs/DESIGN.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RampPhase {
    #[default]
    Ready,
    /// Before the ramp: nothing is stimulated until the arm is at rest near its zero.
    WaitingForRelax,
    RampUp,
    RampDown,
    Done,
}

/// The electrode check's verdict: the one the profile stores.
pub use crate::profile::Verdict;

#[derive(Debug, Clone, PartialEq)]
pub struct ElectrodeResult {
    pub threshold_us: Option<f64>,
    /// Response gain, degrees per 100 µs above threshold.
    pub gain_deg_per_100us: Option<f64>,
    pub verdict: Verdict,
    pub advice: Vec<String>,
    /// Comparison with the profile's history, e.g. "threshold +85 µs vs last: electrode moved?".
    pub history: Option<String>,
}

/// Electrode-check screen (docs/DESIGN.md).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ElectrodeView {
    pub phase: RampPhase,
    /// (t s, angle °) during the ramp.
    pub angle_deg: Vec<(f64, f64)>,
    /// (t s, pulse width µs) during the ramp.
    pub pw_us: Vec<(f64, f64)>,
    pub ramp_us_per_s: f64,
    /// The ramp's cap: the profile's maximum pulse width (the check never goes above it),
    /// the same number before and during the check.
    pub cap_us: f64,
    /// The ramp also stops when the zeroed angle passes this (°): 30° or the profile's
    /// range of motion, whichever is lower.
    pub max_angle_deg: f64,
    /// What the stimulator cannot detect at the profile's current (shown in the panel).
    pub device_warning: Option<String>,
    /// The zeroed angle while the check waits for the arm to relax (°).
    pub relax_deg: f64,
    pub result: Option<ElectrodeResult>,
}

/// One candidate model in the NN vs polynomial comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelCandidate {
    pub name: String,
    pub e_mse: f64,
    pub chosen: bool,
}

/// Model screen (docs/METHOD.md).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModelView {
    /// "pretraining 1500 signals" / "loaded ~/.local/share/fes-ilc/models/S-017.json".
    pub source: String,
    /// Current stage, e.g. "identification, recursion 4".
    pub stage: String,
    /// 0…1 while working.
    pub progress: Option<f64>,
    /// Identification error e_MSE per recursion.
    pub e_mse_per_recursion: Vec<f64>,
    pub candidates: Vec<ModelCandidate>,
    /// Where the ready model came from (subjects, signals, seed, version, online updates).
    pub provenance: String,
    pub ready: bool,
    /// Why the profile's model was not used ("… is missing: pretraining again").
    pub warning: Option<String>,
    /// The model's fit to this person (loaded with it, or from this run's calibration).
    pub calibration: Option<crate::model::calibrate::CalibrationFit>,
    /// Whether the next session starts with a calibration trial.
    pub calibrates: bool,
}

/// Session phase as the screen shows it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum SessionPhase {
    #[default]
    NotStarted,
    Trial,
    Rest {
        remaining_s: f64,
    },
    /// Held after a rest by "pause after trial" (no stimulation) until resumed.
    Paused,
    Finished {
        completed: bool,
    },
}

/// One finished (or cut-off) trial, kept for the previous-trial trace and the replay.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrialTrace {
    pub iteration: usize,
    /// (t s, °) for each.
    pub desired_deg: Arc<Vec<(f64, f64)>>,
    pub measured_deg: Vec<(f64, f64)>,
    pub pw_us: Vec<(f64, f64)>,
    pub metrics: Option<IterationMetrics>,
}

/// What the next session will run, shown on the start screen before Enter: the
/// profile's settings, which are what the workflow runs.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlanSummary {
    pub profile_id: String,
    pub controller: String,
    pub trajectory: String,
    pub iterations: usize,
    pub trial_s: f64,
    pub rest_s: f64,
    /// The longest the session may lengthen its rests to (docs/METHOD.md, "Rest
    /// adaptation").
    pub max_rest_s: f64,
    pub max_pw_us: f64,
    /// Pulse amplitude and frequency on stimulators that take them (`rehastim2:`, `rehamove:`).
    pub current_ma: Option<f64>,
    pub frequency_hz: Option<f64>,
    /// A typed `--controller` this profile does not run, and why.
    pub refused: Option<String>,
    /// The overshoot guard's margin above the desired angle (°, docs/SAFETY.md).
    pub overshoot_margin_deg: f64,
}

impl PlanSummary {
    /// The plan of `p`; `typed` is a `--controller` from the command line, refused with a
    /// message when the profile runs another one.
    pub fn of(p: &crate::profile::Profile, typed: Option<&str>) -> Self {
        let current = p.sciencemode_protocol().is_some();
        // A profile's protocol (a shipped one or a file) gives the session its shape.
        let proto = p
            .session
            .protocol
            .as_deref()
            .and_then(|n| crate::profile::protocol::Protocol::resolve(n, None).ok());
        Self {
            profile_id: p.id.clone(),
            controller: p.controller.name.to_string(),
            trajectory: proto
                .as_ref()
                .map_or(p.session.trajectory.clone(), |q| q.trajectory.clone()),
            iterations: proto.as_ref().map_or(p.session.iterations, |q| q.repetitions),
            trial_s: proto.as_ref().map_or(p.session.trial_s, |q| q.trial_s),
            rest_s: proto.as_ref().map_or(p.session.rest_s, |q| q.rest_s),
            max_rest_s: proto
                .as_ref()
                .map_or(p.session.longest_rest_s(), |q| q.longest_rest_s()),
            max_pw_us: p.stimulation.max_pw_us as f64,
            current_ma: p.stimulation.current_ma.filter(|_| current),
            frequency_hz: current.then(|| p.stimulation.frequency_hz.unwrap_or(40.0)),
            refused: typed
                .filter(|c| !c.eq_ignore_ascii_case(p.controller.name.name()))
                .map(|c| {
                    format!(
                        "--controller {c} not applied: profile {} runs {} (e on the Subject screen edits controller.name)",
                        p.id, p.controller.name
                    )
                }),
            // The margin the workflow's plan of this profile runs with.
            overshoot_margin_deg: crate::workflow::session::SessionPlan::from_profile(p)
                .map_or(crate::session::engine::DEFAULT_OVERSHOOT_MARGIN_DEG, |w| {
                    w.overshoot_margin_deg
                }),
        }
    }

    /// Trials and the rests between them (s).
    pub fn duration_s(&self) -> f64 {
        self.iterations as f64 * self.trial_s
            + self.iterations.saturating_sub(1) as f64 * self.rest_s
    }
}

/// About how long a calibration trial runs (s): a guarded ramp and a few bumps, 24–38 s
/// on the shipped subjects (docs/METHOD.md); the plan's estimate before it ends.
pub const CALIBRATION_ESTIMATE_S: f64 = 30.0;

/// Session screen, filled by [`App::apply`] (plus controller/trajectory names and the
/// record path from the integration).
#[derive(Debug, Clone, PartialEq)]
pub struct SessionView {
    pub controller: String,
    pub trajectory: String,
    /// Sample period (s); 0.01 by default (docs/METHOD.md).
    pub sample_period_s: f64,
    pub iteration: usize,
    pub iterations: usize,
    pub samples: usize,
    pub k: usize,
    pub phase: SessionPhase,
    pub current: TrialTrace,
    pub previous: Option<TrialTrace>,
    pub history: Vec<TrialTrace>,
    pub pulse_width_us: f64,
    pub sq_err_sum: f64,
    pub metrics: Vec<IterationMetrics>,
    pub beta: Option<f64>,
    pub update_ms: Option<f64>,
    pub update_note: String,
    pub pause_requested: bool,
    pub summary: Option<SessionSummary>,
    pub record_path: Option<String>,
    /// The CSV written by the Summary's export (`x`), or why it failed.
    pub export_path: Option<String>,
    /// What the next session runs (the start screen).
    pub plan: Option<PlanSummary>,
    /// `--controller` as typed on the command line (`None`: not typed).
    pub typed_controller: Option<String>,
    pub export_error: Option<String>,
    pub t_s: f64,
    /// Device clock at this session's first trial start: session time is `t_s − t0_s`
    /// (the clock runs on across sessions of one app run).
    pub t0_s: f64,
    /// Why and when this session stopped early (kept after the banner is acknowledged,
    /// for the Summary).
    pub stop: Option<StopInfo>,
    /// The session's fatigue finding (docs/METHOD.md), shown with its advice.
    pub fatigue: Option<crate::session::fatigue::FatigueFinding>,
    /// While the next trial waits for the arm to relax: its zeroed angle now (°).
    pub waiting_for_relax_deg: Option<f64>,
    /// The latest lengthening of the rest, if the session lengthened it.
    pub rest_change: Option<crate::session::rest::RestChange>,
    /// An out-of-reach target the operator is asked about (scale, keep or stop).
    pub target_question: Option<crate::session::events::TargetCheck>,
    /// The calibration trial before the first ILC trial: live, then its fit.
    pub calibration: CalibrationView,
    /// Overshoot-guard episodes (calibration included) and trials the guard ended.
    pub guard_episodes: usize,
    pub guard_ended_trials: usize,
    /// Times the session was held by "pause after trial".
    pub pauses: usize,
    /// The new-day check before the first trial of a saved model: whether its ramp
    /// runs (its samples fill `calibration`'s live panel), then its decision.
    pub day_check_running: bool,
    pub day_check: Option<crate::session::day_check::DayCheck>,
    /// The unassisted probe running now (or the last one, with its error).
    pub probe: Option<ProbeView>,
    /// A probe on its own asked for with the key: the session view to return to after
    /// it (its own record is the probe's, not the session's).
    pub probe_return: Option<ProbeReturn>,
}

/// What a probe on its own leaves as it was: the session's phase, summary and record.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeReturn {
    pub phase: SessionPhase,
    pub summary: Option<SessionSummary>,
    pub record_path: Option<String>,
}

/// An unassisted probe trial as the Session screen shows it: the target large.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ProbeView {
    pub when: Option<crate::session::probe::ProbeWhen>,
    /// The target (°), y_d(1) … y_d(N).
    pub desired_deg: Arc<Vec<f64>>,
    /// Samples so far.
    pub k: usize,
    /// The target now and the measured angle now (°).
    pub target_deg: f64,
    pub angle_deg: f64,
    /// Measured angle so far (t s, °).
    pub measured_deg: Vec<(f64, f64)>,
    /// Its tracking error once it ended.
    pub metrics: Option<IterationMetrics>,
    /// The record of a probe run on its own (`probe.csv` in it).
    pub record_path: Option<String>,
}

impl ProbeView {
    /// Whether the probe is still running.
    pub fn running(&self) -> bool {
        self.metrics.is_none()
    }
}

/// The calibration to the person (docs/METHOD.md) as the Session screen shows it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CalibrationView {
    /// Samples of the calibration trial so far, and those with a non-zero pulse width.
    pub samples: usize,
    pub stimulating_samples: usize,
    /// Latest zeroed angle (°) and its highest so far.
    pub angle_deg: f64,
    pub peak_angle_deg: f64,
    /// The desired peak the excitation aims at (the trial's desired angle, °).
    pub desired_peak_deg: Option<f64>,
    /// Angle and pulse width so far (bounded), for the chart and the pulse strip.
    pub trace: super::trace::CalibrationTrace,
    /// The fit, once the trial ended.
    pub report: Option<crate::session::calibration::CalibrationReport>,
}

impl CalibrationView {
    /// Whether the calibration trial is running (samples came, no fit yet).
    pub fn running(&self) -> bool {
        self.samples > 0 && self.report.is_none()
    }
}

impl Default for SessionView {
    fn default() -> Self {
        Self {
            controller: String::new(),
            trajectory: String::new(),
            sample_period_s: 0.01,
            iteration: 0,
            iterations: 0,
            samples: 0,
            k: 0,
            phase: SessionPhase::NotStarted,
            current: TrialTrace::default(),
            previous: None,
            history: Vec::new(),
            pulse_width_us: 0.0,
            sq_err_sum: 0.0,
            metrics: Vec::new(),
            beta: None,
            update_ms: None,
            update_note: String::new(),
            pause_requested: false,
            summary: None,
            record_path: None,
            export_path: None,
            plan: None,
            typed_controller: None,
            export_error: None,
            t_s: 0.0,
            t0_s: 0.0,
            stop: None,
            fatigue: None,
            waiting_for_relax_deg: None,
            rest_change: None,
            target_question: None,
            calibration: CalibrationView::default(),
            guard_episodes: 0,
            guard_ended_trials: 0,
            pauses: 0,
            day_check_running: false,
            day_check: None,
            probe: None,
            probe_return: None,
        }
    }
}

impl SessionView {
    pub fn trial_len_s(&self) -> f64 {
        self.samples as f64 * self.sample_period_s
    }
    /// Time since this session's first trial started (s).
    pub fn session_time_s(&self) -> f64 {
        (self.t_s - self.t0_s).max(0.0)
    }
    pub fn trial_time_s(&self) -> f64 {
        self.k as f64 * self.sample_period_s
    }
    /// MSE of the running trial so far (rad²).
    pub fn running_mse(&self) -> Option<f64> {
        (self.k > 0 && self.phase == SessionPhase::Trial).then(|| self.sq_err_sum / self.k as f64)
    }
    pub fn running(&self) -> bool {
        matches!(
            self.phase,
            SessionPhase::Trial | SessionPhase::Rest { .. } | SessionPhase::Paused
        )
    }
}

/// A patient's history (the History view, from the Subject screen): one row per
/// session of the profile, newest first, as `records history` reads them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HistoryView {
    pub profile: String,
    pub rows: Vec<crate::session::record::history::HistoryRow>,
    /// The highlighted row (its details are shown below the table).
    pub selected: usize,
}

/// Replay of a loaded record (or of the session just run).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReplayView {
    /// Where it came from ("this session" or a record folder).
    pub source: String,
    pub trials: Vec<TrialTrace>,
    pub index: usize,
}
