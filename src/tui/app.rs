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

/// The guided workflow (SPEC §1), in order.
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
}

/// Subject screen: the profiles and the devices.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SubjectView {
    pub profiles: Vec<ProfileItem>,
    pub selected: usize,
    /// Device lines, e.g. ["stimulator sim:stroke-1 (FSP/1, 4 ch, max 1000 µs)", "goniometer sim 100 Hz"].
    pub devices: Vec<String>,
    /// An error to show (bad profile file, device not found …).
    pub error: Option<String>,
    /// Set once the operator has chosen (Enter).
    pub chosen: Option<String>,
}

/// Result of a zeroing capture (SPEC §5.1).
#[derive(Debug, Clone, PartialEq)]
pub enum ZeroingResult {
    Accepted { offset_deg: f64, at: String },
    Rejected { reason: String },
}

/// Zeroing screen (SPEC §5.1).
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

/// Phase of the electrode check ramp (SPEC §5.2).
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

/// Electrode-check screen (SPEC §5.2).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ElectrodeView {
    pub phase: RampPhase,
    /// (t s, angle °) during the ramp.
    pub angle_deg: Vec<(f64, f64)>,
    /// (t s, pulse width µs) during the ramp.
    pub pw_us: Vec<(f64, f64)>,
    pub ramp_us_per_s: f64,
    pub cap_us: f64,
    pub result: Option<ElectrodeResult>,
}

/// One candidate model in the NN vs polynomial comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelCandidate {
    pub name: String,
    pub e_mse: f64,
    pub chosen: bool,
}

/// Model screen (SPEC §4.2, §4.3).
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
    /// Sample period (s); 0.01 by default (SPEC §2).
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
        }
    }
}

impl SessionView {
    pub fn trial_len_s(&self) -> f64 {
        self.samples as f64 * self.sample_period_s
    }
    pub fn trial_time_s(&self) -> f64 {
        self.k as f64 * self.sample_period_s
    }
    /// MSE of the running trial so far (rad²).
    pub fn running_mse(&self) -> Option<f64> {
        (self.k > 0 && self.phase == SessionPhase::Trial).then(|| self.sq_err_sum / self.k as f64)
    }
    pub fn running(&self) -> bool {
        matches!(self.phase, SessionPhase::Trial | SessionPhase::Rest { .. })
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
                max_pw_us: 1000.0,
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
            SessionEvent::Stopped { t_s, cause } => {
                s.t_s = *t_s;
                let t = Some(*t_s);
                let wall = self.stopped.as_ref().and_then(|x| x.wall_clock.clone());
                self.note_stop(cause.clone(), t);
                if let Some(st) = &mut self.stopped {
                    st.wall_clock = wall;
                }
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
                let t = self.session.running().then_some(self.session.t_s);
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
        if self.demo && keys::is_press(&key) {
            // Any key takes control; the key itself does nothing else.
            self.demo = false;
            out.push(UiCommand::TakeControl);
            return out;
        }
        let Some(action) = action else {
            return out;
        };
        match action {
            Action::EmergencyStop | Action::StopAndAskQuit => unreachable!("handled above"),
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
                self.subject.selected = self.subject.selected.saturating_sub(1);
            }
            Action::Down => {
                let n = self.subject.profiles.len();
                if self.subject.selected + 1 < n {
                    self.subject.selected += 1;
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
                    self.replay = Some(ReplayView {
                        source: "this session".into(),
                        trials: self.session.history.clone(),
                        index: 0,
                    });
                    self.screen = Screen::Replay;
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
            Action::CloseReplay => self.screen = Screen::Step(Step::Summary),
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
                    Step::Subject => {
                        if let Some(p) = self.subject.profiles.get(self.subject.selected) {
                            let id = p.id.clone();
                            self.subject.chosen = Some(id.clone());
                            out.push(UiCommand::SelectProfile(id));
                            self.screen = Screen::Step(Step::Zeroing);
                        }
                    }
                    Step::Summary => {
                        if redo {
                            self.screen = Screen::Step(Step::Session);
                            out.push(UiCommand::StartStep(Step::Session));
                        }
                    }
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
