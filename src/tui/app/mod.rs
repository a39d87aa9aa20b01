//! The TUI's state, without a terminal. [`crate::tui::update::update`] is the one way it
//! changes (keys, ticks, workflow events); rendering reads it only.
//!
//! The screens are plain view-model structs ([`views`]): [`SubjectView`], [`ZeroingView`],
//! [`ElectrodeView`], [`ModelView`], [`SessionView`], [`ReplayView`].

pub mod trace;
pub mod views;

pub use views::*;

use super::theme::Theme;
use crate::session::StopCause;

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
    /// A patient's sessions, from the Subject screen ([`App::history`]).
    History,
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
    /// The target is out of reach: scale, keep or stop ([`SessionView::target_question`]).
    TargetQuestion,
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
    /// Read the sessions of this profile for the History view (answered by
    /// [`App::open_history`]).
    OpenHistory(String),
    /// Start (or redo) the step: zeroing capture, electrode ramp, pretrain/load, session.
    StartStep(Step),
    /// One unassisted probe on its own (output off, `probe.csv`), Session screen.
    RunProbe,
    /// Finish the running trial, then hold the session before the next one.
    PauseAfterTrial,
    /// Continue a session held by [`UiCommand::PauseAfterTrial`].
    Resume,
    /// The operator's answer to an out-of-reach target.
    AnswerTarget(crate::session::events::UnreachableAction),
    /// The operator pressed a key during `demo`: the demo stops driving the workflow.
    TakeControl,
    /// Write the record in this folder as one tidy CSV next to it (Summary).
    ExportCsv(String),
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
    /// The profile cannot open its device until a setting is made (which one, and how).
    NotReady(String),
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
    /// The core has reported the stop. Until then, samples still in the channel were
    /// sent before the stop handle zeroed the output: they are drawn but do not set the
    /// output shown. After it, a sample with output on is an anomaly and is shown as one.
    pub confirmed: bool,
}

/// Local wall-clock time "HH:MM:SS" (for the STOPPED banner).
pub fn wall_clock_now() -> String {
    let now = jiff::Timestamp::now();
    match jiff::tz::TimeZone::try_system() {
        Ok(tz) => now.to_zoned(tz).strftime("%H:%M:%S").to_string(),
        // No local time zone known: say the time is UTC.
        Err(_) => format!("{} UTC", now.strftime("%H:%M:%S")),
    }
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
    /// The History view's rows, once loaded.
    pub history: Option<HistoryView>,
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
                cap_us: crate::limits::hard_max_pw_us(),
                max_angle_deg: crate::session::electrode_check::CheckConfig::default()
                    .max_angle_deg,
                ..ElectrodeView::default()
            },
            model: ModelView::default(),
            session: SessionView::default(),
            replay: None,
            history: None,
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
            Screen::History => Step::Subject,
        }
    }

    /// Has this step been completed?
    pub fn step_done(&self, step: Step) -> bool {
        match step {
            // Chosen, and its device connected: a profile that cannot open its device
            // yet is not done.
            Step::Subject => {
                self.subject.chosen.is_some() && self.status.connection == Connection::Connected
            }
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
                RampPhase::WaitingForRelax | RampPhase::RampUp | RampPhase::RampDown
            )
            || self.model.progress.is_some()
    }

    /// A sample's output may set the output shown: no stop, or one the core confirmed
    /// (samples queued before the stop handle acted are history, not the output now).
    pub fn sample_sets_output(&self) -> bool {
        self.stopped.as_ref().is_none_or(|s| s.confirmed)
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
            confirmed: false,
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
        let created = self
            .subject
            .created
            .take_if(|id| items.iter().any(|p| p.id == *id));
        let keep = created.or(keep);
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

    /// Show a patient's history (the History view).
    pub fn open_history(&mut self, h: HistoryView) {
        self.notice = None;
        self.history = Some(h);
        self.screen = Screen::History;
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
