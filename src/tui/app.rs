//! The TUI's state, without a terminal: [`App::apply`] folds engine events in,
//! [`App::handle_key`] turns keys (through the one key table in [`super::keys`]) into
//! state changes and [`UiCommand`]s for the core. Rendering reads this state only.
//!
//! The screens that other modules feed (subject list, zeroing, electrode check, model)
//! are plain view-model structs ([`SubjectView`], [`ZeroingView`], [`ElectrodeView`],
//! [`ModelView`], [`ReplayView`]) that the integration fills; the session screen is
//! filled from [`SessionEvent`]s by [`App::apply`].

use super::keys::{self, Action, Scope};
use super::theme::Theme;
use crate::session::{SessionEvent, StopCause};
use crate::signal::{IterationMetrics, SessionSummary};
use ratatui::crossterm::event::KeyEvent;
use std::sync::Arc;

/// The guided workflow (docs/DESIGN.md), in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Step {
    Subject,
    Zeroing,
    Electrodes,
    Model,
    Session,
    Summary,
}

impl Step {
    pub const ALL: [Step; 6] = [
        Step::Subject,
        Step::Zeroing,
        Step::Electrodes,
        Step::Model,
        Step::Session,
        Step::Summary,
    ];
    pub fn label(self) -> &'static str {
        match self {
            Step::Subject => "Subject",
            Step::Zeroing => "Zero",
            Step::Electrodes => "Electrodes",
            Step::Model => "Model",
            Step::Session => "Session",
            Step::Summary => "Summary",
        }
    }
    pub fn next(self) -> Option<Step> {
        let i = Step::ALL.iter().position(|s| *s == self)?;
        Step::ALL.get(i + 1).copied()
    }
    pub fn prev(self) -> Option<Step> {
        let i = Step::ALL.iter().position(|s| *s == self)?;
        i.checked_sub(1).map(|i| Step::ALL[i])
    }
}

/// What the screen shows underneath any overlay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Screen {
    Step(Step),
    /// Stepping through the iterations of a record ([`App::replay`]).
    Replay,
}

/// Popups; drawn last.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overlay {
    Help,
    QuitConfirm,
    /// A one-line text input ([`App::prompt`]): new profile id, a field value, search.
    Prompt,
    /// A list to choose from ([`App::picker`]): device, profile field, session record.
    Picker,
}

/// What a [`Prompt`] is for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PromptKind {
    /// Filter the profile list as you type (shown in the list's title).
    Search,
    /// The id of a new profile.
    NewProfile,
    /// A new value for `key` of profile `id`.
    Edit { id: String, key: String },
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
}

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

/// Commands the front end forwards to the core. The UI never acts on devices itself,
/// except that the front end also calls the stop callback directly on an emergency stop.
#[derive(Debug, Clone, PartialEq)]
pub enum UiCommand {
    /// Stop stimulation now (Space, Esc, Ctrl-C). Always the first command of its batch.
    EmergencyStop,
    /// A signal (SIGINT, SIGTERM, SIGHUP) stopped stimulation; the front end is exiting.
    StopBySignal(String),
    /// The operator has seen the STOPPED banner; the core may accept new starts.
    AcknowledgeStop,
    /// The operator chose this subject profile (Subject screen).
    SelectProfile(String),
    /// Create and save a profile with this id and device.
    CreateProfile { id: String, device: String },
    /// Set `key` of profile `id` to `value` (TOML or a bare string) and save it.
    EditProfile {
        id: String,
        key: String,
        value: String,
    },
    /// List the saved session records (answered by [`App::show_records`]).
    ListRecords,
    /// Look for devices again: simulated subjects and the serial ports the OS lists now
    /// (answered by [`App::show_devices`]).
    ListDevices,
    /// Load this record folder for the replay (answered by [`App::open_replay`]).
    OpenRecord(String),
    /// Start (or redo) the step: zeroing capture, electrode ramp, pretrain/load, session.
    StartStep(Step),
    /// Finish the running trial, then hold the session before the next one.
    PauseAfterTrial,
    /// Continue a session held by [`UiCommand::PauseAfterTrial`].
    Resume,
    /// The operator pressed a key during `demo`: the demo stops driving the workflow.
    TakeControl,
    /// Leave the program (stimulation has been stopped first when it was active).
    Quit,
}

/// Connection of the devices, as the status bar shows it.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Connection {
    #[default]
    Disconnected,
    Connecting,
    Connected,
    Lost(String),
}

/// Stimulator output as the status bar shows it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Output {
    #[default]
    Idle,
    Armed,
    Stimulating {
        pw_us: f64,
    },
}

/// Why and when stimulation stopped; shown in the red banner until acknowledged.
#[derive(Debug, Clone, PartialEq)]
pub struct StopInfo {
    pub cause: StopCause,
    /// Session time of the stop, if a session was running.
    pub t_s: Option<f64>,
    /// Wall-clock time "HH:MM:SS", filled by the front end.
    pub wall_clock: Option<String>,
}

/// Status bar data (filled by the integration).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StatusBar {
    /// Pseudonymous subject id, e.g. "S-017".
    pub subject_id: Option<String>,
    /// "left arm" / "right arm".
    pub arm: Option<String>,
    /// [`crate::device::Stimulator::describe`], e.g. "sim:stroke-1".
    pub device: Option<String>,
    pub connection: Connection,
    pub output: Output,
    /// The profile's maximum pulse width (µs), the gauge's full scale.
    pub max_pw_us: f64,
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
    RampUp,
    RampDown,
    Done,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Good,
    Weak,
    NoResponse,
}

impl Verdict {
    pub fn label(self) -> &'static str {
        match self {
            Verdict::Good => "GOOD",
            Verdict::Weak => "WEAK",
            Verdict::NoResponse => "NO RESPONSE",
        }
    }
}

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
    pub cap_us: f64,
    /// What the stimulator cannot detect at the profile's current (shown in the panel).
    pub device_warning: Option<String>,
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
    pub ready: bool,
    /// Why the profile's model was not used ("… is missing: pretraining again").
    pub warning: Option<String>,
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
    pub t_s: f64,
    /// Device clock at this session's first trial start: session time is `t_s − t0_s`
    /// (the clock runs on across sessions of one app run).
    pub t0_s: f64,
    /// Why and when this session stopped early (kept after the banner is acknowledged,
    /// for the Summary).
    pub stop: Option<StopInfo>,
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
            t_s: 0.0,
            t0_s: 0.0,
            stop: None,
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

/// Replay of a loaded record (or of the session just run).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReplayView {
    /// Where it came from ("this session" or a record folder).
    pub source: String,
    pub trials: Vec<TrialTrace>,
    pub index: usize,
}

/// The whole TUI state.
#[derive(Debug, Clone)]
pub struct App {
    pub theme: Theme,
    pub screen: Screen,
    pub overlay: Option<Overlay>,
    /// `fes-ilc demo`: the workflow runs by itself until a key is pressed.
    pub demo: bool,
    pub status: StatusBar,
    pub stopped: Option<StopInfo>,
    pub subject: SubjectView,
    pub zeroing: ZeroingView,
    pub electrodes: ElectrodeView,
    pub model: ModelView,
    pub session: SessionView,
    pub replay: Option<ReplayView>,
    pub prompt: Option<Prompt>,
    pub picker: Option<Picker>,
    /// The screen the replay returns to.
    pub replay_back: Step,
    /// A short notice on the footer line's left (e.g. "profile saved"); errors go to the
    /// screen that caused them.
    pub notice: Option<String>,
    /// Set when the operator confirmed quitting.
    pub quit: bool,
}

impl App {
    /// A fresh app on the Subject screen.
    pub fn new(theme: Theme, demo: bool) -> Self {
        Self {
            theme,
            screen: Screen::Step(Step::Subject),
            overlay: None,
            demo,
            status: StatusBar {
                max_pw_us: crate::limits::hard_max_pw_us(),
                ..StatusBar::default()
            },
            stopped: None,
            subject: SubjectView::default(),
            zeroing: ZeroingView {
                spread_limit_deg: 0.5,
                capture_s: 2.0,
                ..ZeroingView::default()
            },
            electrodes: ElectrodeView {
                ramp_us_per_s: 20.0,
                cap_us: 400.0,
                ..ElectrodeView::default()
            },
            model: ModelView::default(),
            session: SessionView::default(),
            replay: None,
            prompt: None,
            picker: None,
            replay_back: Step::Summary,
            notice: None,
            quit: false,
        }
    }

    /// The workflow step shown (Replay counts as Summary).
    pub fn step(&self) -> Step {
        match self.screen {
            Screen::Step(s) => s,
            Screen::Replay => Step::Summary,
        }
    }

    /// Has this step been completed?
    pub fn step_done(&self, step: Step) -> bool {
        match step {
            Step::Subject => self.subject.chosen.is_some(),
            Step::Zeroing => matches!(self.zeroing.result, Some(ZeroingResult::Accepted { .. })),
            Step::Electrodes => self.electrodes.result.is_some(),
            Step::Model => self.model.ready,
            Step::Session => matches!(self.session.phase, SessionPhase::Finished { .. }),
            Step::Summary => false,
        }
    }

    /// Is a step running right now (so Back is refused)?
    pub fn step_busy(&self) -> bool {
        self.session.running()
            || self.zeroing.progress.is_some()
            || matches!(
                self.electrodes.phase,
                RampPhase::RampUp | RampPhase::RampDown
            )
            || self.model.progress.is_some()
    }

    /// Output could be on: stimulating, armed, or a session between trials.
    pub fn stimulation_active(&self) -> bool {
        !matches!(self.status.output, Output::Idle) || self.session.running()
    }

    /// Move to a screen (the integration, e.g. demo mode, may call this).
    pub fn goto(&mut self, step: Step) {
        self.screen = Screen::Step(step);
    }

    /// Record a stop (from an event, or from the emergency-stop key at once).
    pub fn note_stop(&mut self, cause: StopCause, t_s: Option<f64>) {
        self.stopped = Some(StopInfo {
            cause,
            t_s,
            wall_clock: None,
        });
        self.status.output = Output::Idle;
        self.session.pulse_width_us = 0.0;
        // The banner must be seen: close popups over it.
        self.overlay = None;
        self.prompt = None;
        self.picker = None;
    }

    /// Replace the profile list (from the profiles directory), keeping the highlighted
    /// profile highlighted when it is still listed.
    pub fn set_profiles(&mut self, items: Vec<ProfileItem>) {
        let keep = self.subject.current().map(|p| p.id.clone());
        self.subject.profiles = items;
        let vis = self.subject.visible();
        self.subject.selected = keep
            .and_then(|id| vis.iter().position(|&i| self.subject.profiles[i].id == id))
            .unwrap_or(0)
            .min(vis.len().saturating_sub(1));
    }

    /// The saved session records, for the record picker (if it is still open).
    pub fn show_records(&mut self, labels: Vec<String>, values: Vec<String>) {
        if let Some(p) = &mut self.picker
            && p.kind == PickerKind::Record
        {
            p.empty = "no session records yet".into();
            p.labels = labels;
            p.values = values;
            p.selected = 0;
        }
    }

    /// The device list after a refresh: the choices, and the device picker if it is
    /// open (the highlighted device stays highlighted if it is still there).
    pub fn show_devices(&mut self, choices: Vec<String>) {
        self.subject.device_choices = choices.clone();
        if let Some(p) = &mut self.picker
            && matches!(p.kind, PickerKind::Device { .. })
        {
            let keep = p.values.get(p.selected).cloned();
            p.selected = keep
                .and_then(|k| choices.iter().position(|c| *c == k))
                .unwrap_or(0);
            p.empty = "no devices found".into();
            p.labels = choices.clone();
            p.values = choices;
        }
    }

    fn open_prompt(&mut self, kind: PromptKind, title: &str, input: String, hint: &str) {
        self.prompt = Some(Prompt {
            kind,
            title: title.into(),
            input,
            hint: hint.into(),
        });
        self.overlay = Some(Overlay::Prompt);
    }

    fn open_picker(&mut self, picker: Picker) {
        self.picker = Some(picker);
        self.overlay = Some(Overlay::Picker);
    }

    fn close_popup(&mut self) {
        self.overlay = None;
        self.prompt = None;
        self.picker = None;
    }

    /// The highlighted profile if it can be edited (saved, valid), else a reason.
    fn editable_profile(&self) -> Result<&ProfileItem, String> {
        if self.subject.store_dir.is_none() {
            return Err("profiles cannot be edited here: no profiles directory".into());
        }
        let p = self.subject.current().ok_or("no profile selected")?;
        if let Some(e) = &p.invalid {
            return Err(format!("{} is not a valid profile: {e}", p.id));
        }
        if p.unsaved {
            return Err(format!(
                "{} is the built-in simulated subject: press n to create a profile",
                p.id
            ));
        }
        Ok(p)
    }

    fn prompt_confirm(&mut self, out: &mut Vec<UiCommand>) {
        let Some(p) = self.prompt.take() else {
            return;
        };
        self.overlay = None;
        let input = p.input.trim().to_string();
        match p.kind {
            PromptKind::Search => {
                self.subject.filter = input;
                self.subject.selected = 0;
            }
            PromptKind::NewProfile if !input.is_empty() => {
                let device = self
                    .subject
                    .device_choices
                    .first()
                    .cloned()
                    .unwrap_or_else(|| "sim".into());
                self.notice = Some(format!("creating profile {input} on {device}"));
                self.subject.filter.clear();
                out.push(UiCommand::CreateProfile { id: input, device });
            }
            PromptKind::Edit { id, key } if !input.is_empty() => {
                self.notice = Some(format!("{id}: {key} = {input}"));
                out.push(UiCommand::EditProfile {
                    id,
                    key,
                    value: input,
                });
            }
            _ => {}
        }
    }

    fn picker_pick(&mut self, out: &mut Vec<UiCommand>) {
        let Some(p) = self.picker.take() else {
            return;
        };
        self.overlay = None;
        let Some(value) = p.values.get(p.selected).cloned() else {
            return;
        };
        match p.kind {
            PickerKind::Device { id } => {
                self.notice = Some(format!("{id}: device {value}"));
                out.push(UiCommand::EditProfile {
                    id,
                    key: "device.stimulator".into(),
                    value,
                });
            }
            PickerKind::Field { id } => {
                let current = self
                    .subject
                    .profiles
                    .iter()
                    .find(|x| x.id == id)
                    .and_then(|x| x.fields.iter().find(|(k, _)| *k == value))
                    .map(|(_, v)| v.clone())
                    .unwrap_or_default();
                self.open_prompt(
                    PromptKind::Edit {
                        id: id.clone(),
                        key: value.clone(),
                    },
                    &format!(" {id}: {value} "),
                    current,
                    "Enter saves · Backspace on empty/Tab cancels",
                );
            }
            PickerKind::Record => {
                self.notice = Some("loading the record…".into());
                out.push(UiCommand::OpenRecord(value));
            }
        }
    }

    /// Fold one engine event into the state.
    pub fn apply(&mut self, ev: &SessionEvent) {
        let s = &mut self.session;
        match ev {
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
                    s.t0_s = *t_s;
                    s.stop = None;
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
                t_s,
                pulse_width_us,
                ..
            } => {
                // The calibration trial: live output, not a trial trace.
                s.pulse_width_us = *pulse_width_us;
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
            SessionEvent::OvershootGuard { t_s, .. } | SessionEvent::Calibrated { t_s, .. } => {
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
                s.pulse_width_us = *pulse_width_us;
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
                s.phase = SessionPhase::Paused;
                s.pause_requested = true;
                s.t_s = *t_s;
            }
            SessionEvent::Resumed { t_s, .. } => {
                s.phase = SessionPhase::Rest { remaining_s: 0.0 };
                s.pause_requested = false;
                s.t_s = *t_s;
            }
            SessionEvent::Stopped { t_s, cause } => {
                s.t_s = *t_s;
                let t = Some(s.session_time_s());
                let wall = self.stopped.as_ref().and_then(|x| x.wall_clock.clone());
                self.note_stop(cause.clone(), t);
                if let Some(st) = &mut self.stopped {
                    st.wall_clock = wall;
                }
                self.session.stop = self.stopped.clone();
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

    /// Scopes in force, for the key table.
    pub fn scopes(&self) -> Vec<Scope> {
        if self.overlay == Some(Overlay::QuitConfirm) {
            return vec![Scope::Confirm];
        }
        if self.overlay == Some(Overlay::Help) {
            return vec![Scope::Help];
        }
        if self.overlay == Some(Overlay::Prompt) && self.prompt.is_some() {
            return vec![Scope::Prompt];
        }
        if self.overlay == Some(Overlay::Picker) && self.picker.is_some() {
            return vec![Scope::Picker];
        }
        let mut v = Vec::new();
        if self.stopped.is_some() {
            v.push(Scope::Stopped);
        }
        match self.screen {
            Screen::Replay => v.push(Scope::Replay),
            Screen::Step(Step::Subject) => v.push(Scope::Subject),
            Screen::Step(Step::Session) => v.push(Scope::Session),
            Screen::Step(Step::Summary) => v.push(Scope::Summary),
            Screen::Step(_) => {}
        }
        v.push(Scope::Screens);
        v
    }

    /// One key press → state change + commands for the core. Emergency-stop keys are
    /// resolved first in every state (see [`keys::BINDINGS`]).
    pub fn handle_key(&mut self, key: KeyEvent) -> Vec<UiCommand> {
        let action = keys::lookup(&self.scopes(), &key);
        let mut out = Vec::new();
        match action {
            Some(Action::EmergencyStop) | Some(Action::StopAndAskQuit) => {
                out.push(UiCommand::EmergencyStop);
                let t = self
                    .session
                    .running()
                    .then_some(self.session.session_time_s());
                let keep = self
                    .stopped
                    .as_ref()
                    .is_some_and(|s| s.cause != StopCause::Operator);
                if !keep {
                    self.note_stop(StopCause::Operator, t);
                } else {
                    self.overlay = None;
                    self.status.output = Output::Idle;
                }
                if action == Some(Action::StopAndAskQuit) {
                    self.overlay = Some(Overlay::QuitConfirm);
                }
                if self.demo {
                    self.demo = false;
                    out.push(UiCommand::TakeControl);
                }
                return out;
            }
            _ => {}
        }
        if action == Some(Action::RefuseSuspend) {
            // A stopped process cannot send STOP, run its checks or answer the board's
            // watchdog: suspending is refused, and the operator is told why and how to
            // leave. Output, if any, carries on under the running safety checks.
            self.notice = Some(SUSPEND_REFUSED.into());
            return out;
        }
        if self.demo && keys::is_press(&key) {
            // Any key takes control; the key itself does nothing else.
            self.demo = false;
            out.push(UiCommand::TakeControl);
            return out;
        }
        let Some(action) = action else {
            // Typed text goes to the open prompt.
            if let Some(p) = &mut self.prompt
                && self.overlay == Some(Overlay::Prompt)
                && let ratatui::crossterm::event::KeyCode::Char(c) = key.code
                && !key
                    .modifiers
                    .contains(ratatui::crossterm::event::KeyModifiers::CONTROL)
                && keys::is_press(&key)
                && p.input.chars().count() < 64
            {
                p.input.push(c);
                if p.kind == PromptKind::Search {
                    self.subject.filter = p.input.clone();
                    self.subject.selected = 0;
                }
            }
            return out;
        };
        self.notice = None;
        match action {
            Action::EmergencyStop | Action::StopAndAskQuit | Action::RefuseSuspend => {
                unreachable!("handled above")
            }
            Action::InputConfirm => self.prompt_confirm(&mut out),
            Action::InputBackspace => {
                if let Some(p) = &mut self.prompt {
                    if p.input.pop().is_none() {
                        self.close_popup();
                    } else if p.kind == PromptKind::Search {
                        self.subject.filter = p.input.clone();
                        self.subject.selected = 0;
                    }
                }
            }
            Action::ClosePopup => self.close_popup(),
            Action::Pick => self.picker_pick(&mut out),
            Action::RefreshList => match self.picker.as_mut().map(|p| &p.kind) {
                Some(PickerKind::Device { .. }) => {
                    self.notice = Some("looking for serial ports…".into());
                    out.push(UiCommand::ListDevices);
                }
                Some(PickerKind::Record) => {
                    if let Some(p) = &mut self.picker {
                        p.empty = "loading records…".into();
                    }
                    out.push(UiCommand::ListRecords);
                }
                _ => {}
            },
            Action::Search => {
                let f = self.subject.filter.clone();
                self.open_prompt(
                    PromptKind::Search,
                    " search ",
                    f,
                    "type to filter · Enter keeps the filter · Backspace on empty clears",
                );
            }
            Action::NewProfile => {
                if self.subject.store_dir.is_none() {
                    self.subject.error =
                        Some("profiles cannot be created here: no profiles directory".into());
                } else {
                    self.open_prompt(
                        PromptKind::NewProfile,
                        " New profile ",
                        String::new(),
                        "pseudonymous id (letters, digits, - _) · Enter creates · Tab cancels",
                    );
                }
            }
            Action::EditProfile => match self.editable_profile() {
                Ok(p) => {
                    let id = p.id.clone();
                    let picker = Picker {
                        kind: PickerKind::Field { id: id.clone() },
                        title: format!(" Edit {id} "),
                        labels: p.fields.iter().map(|(k, v)| format!("{k} = {v}")).collect(),
                        values: p.fields.iter().map(|(k, _)| k.clone()).collect(),
                        selected: 0,
                        empty: "nothing to edit".into(),
                    };
                    self.open_picker(picker);
                }
                Err(e) => self.subject.error = Some(e),
            },
            Action::PickDevice => match self.editable_profile() {
                Ok(p) => {
                    let id = p.id.clone();
                    let choices = self.subject.device_choices.clone();
                    let selected = choices.iter().position(|c| *c == p.device).unwrap_or(0);
                    self.open_picker(Picker {
                        kind: PickerKind::Device { id: id.clone() },
                        title: format!(" Device of {id} "),
                        labels: choices.clone(),
                        values: choices,
                        selected,
                        empty: "no devices found".into(),
                    });
                }
                Err(e) => self.subject.error = Some(e),
            },
            Action::OpenRecords => {
                if !self.step_busy() && !self.session.running() {
                    self.open_picker(Picker {
                        kind: PickerKind::Record,
                        title: " Open a session record ".into(),
                        labels: vec![],
                        values: vec![],
                        selected: 0,
                        empty: "loading records…".into(),
                    });
                    out.push(UiCommand::ListRecords);
                }
            }
            Action::Acknowledge => {
                self.stopped = None;
                out.push(UiCommand::AcknowledgeStop);
            }
            Action::ToggleHelp => {
                self.overlay = match self.overlay {
                    Some(Overlay::Help) => None,
                    _ => Some(Overlay::Help),
                };
            }
            Action::AskQuit => self.overlay = Some(Overlay::QuitConfirm),
            Action::ConfirmNo => self.overlay = None,
            Action::ConfirmYes => {
                self.overlay = None;
                if self.stimulation_active() {
                    // Never leave with output on: stop first.
                    out.push(UiCommand::EmergencyStop);
                    let t = self.session.running().then_some(self.session.t_s);
                    if self.stopped.is_none() {
                        self.note_stop(StopCause::Operator, t);
                    }
                }
                self.quit = true;
                out.push(UiCommand::Quit);
            }
            Action::Up => {
                if let Some(p) = &mut self.picker {
                    p.selected = p.selected.saturating_sub(1);
                } else {
                    self.subject.selected = self.subject.selected.saturating_sub(1);
                }
            }
            Action::Down => {
                if let Some(p) = &mut self.picker {
                    if p.selected + 1 < p.values.len() {
                        p.selected += 1;
                    }
                } else {
                    let n = self.subject.visible().len();
                    if self.subject.selected + 1 < n {
                        self.subject.selected += 1;
                    }
                }
            }
            Action::PauseAfterTrial => {
                if self.stopped.is_none() && self.session.running() {
                    if self.session.pause_requested {
                        self.session.pause_requested = false;
                        out.push(UiCommand::Resume);
                    } else {
                        self.session.pause_requested = true;
                        out.push(UiCommand::PauseAfterTrial);
                    }
                }
            }
            Action::OpenReplay => {
                if !self.session.history.is_empty() {
                    self.open_replay(ReplayView {
                        source: "this session".into(),
                        trials: self.session.history.clone(),
                        index: 0,
                    });
                }
            }
            Action::ReplayPrev => {
                if let Some(r) = &mut self.replay {
                    r.index = r.index.saturating_sub(1);
                }
            }
            Action::ReplayNext => {
                if let Some(r) = &mut self.replay
                    && r.index + 1 < r.trials.len()
                {
                    r.index += 1;
                }
            }
            Action::CloseReplay => self.screen = Screen::Step(self.replay_back),
            Action::Back => {
                if !self.step_busy()
                    && let Some(p) = self.step().prev()
                {
                    self.screen = Screen::Step(p);
                }
            }
            Action::Start | Action::Redo => {
                // Nothing starts while the STOPPED banner waits for acknowledgement.
                if self.stopped.is_some() || self.screen == Screen::Replay || self.step_busy() {
                    return out;
                }
                let step = self.step();
                let redo = action == Action::Redo;
                match step {
                    Step::Subject => match self.subject.current() {
                        Some(ProfileItem {
                            invalid: Some(e),
                            id,
                            ..
                        }) => self.subject.error = Some(format!("{id}: {e}")),
                        Some(p) => {
                            let id = p.id.clone();
                            self.subject.chosen = Some(id.clone());
                            self.subject.error = None;
                            out.push(UiCommand::SelectProfile(id));
                            self.screen = Screen::Step(Step::Zeroing);
                        }
                        None => {}
                    },
                    // A new session goes through the start screen: `r` only opens it,
                    // Enter on it starts stimulating (one deliberate key).
                    Step::Summary | Step::Session
                        if redo && self.session.phase != SessionPhase::NotStarted =>
                    {
                        self.screen = Screen::Step(Step::Session);
                        self.session.phase = SessionPhase::NotStarted;
                    }
                    Step::Summary | Step::Session if redo => {}
                    _ if self.step_done(step) && !redo => {
                        if let Some(n) = step.next() {
                            self.screen = Screen::Step(n);
                        }
                    }
                    _ => out.push(UiCommand::StartStep(step)),
                }
            }
        }
        out
    }

    /// Open a replay of a loaded record.
    pub fn open_replay(&mut self, replay: ReplayView) {
        if let Screen::Step(s) = self.screen {
            self.replay_back = s;
        }
        self.notice = None;
        self.replay = Some(replay);
        self.screen = Screen::Replay;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::crossterm::event::{KeyCode, KeyModifiers};

    #[test]
    fn space_stops_even_in_quit_confirmation() {
        let mut a = App::new(Theme::colour(), false);
        a.overlay = Some(Overlay::QuitConfirm);
        let c = a.handle_key(KeyEvent::new(KeyCode::Char(' '), KeyModifiers::NONE));
        assert_eq!(c, vec![UiCommand::EmergencyStop]);
        assert!(a.stopped.is_some());
        assert_eq!(a.overlay, None);
        assert!(!a.quit);
    }

    #[test]
    fn samples_after_a_stop_do_not_show_stimulating() {
        let mut a = App::new(Theme::colour(), false);
        a.note_stop(StopCause::Operator, None);
        a.apply(&SessionEvent::Sample {
            iteration: 1,
            k: 1,
            t_s: 0.01,
            desired_rad: 0.1,
            angle_rad: 0.0,
            pulse_width_us: 200.0,
            control_signal: 0.0,
        });
        assert_eq!(a.status.output, Output::Idle);
    }
}
