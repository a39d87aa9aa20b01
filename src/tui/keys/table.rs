//! The one key table of the TUI. Every binding, its scope and its help text live here;
//! keys are resolved only through [`super::lookup`], the help overlay and the footer are
//! generated from [`BINDINGS`].
//!
//! The emergency stop comes first in the table and has [`Scope::Always`]: it is matched
//! before any popup, screen or demo rule (docs/SAFETY.md).

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

/// A key as written in the table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    Char(char),
    Ctrl(char),
    Code(KeyCode),
}

impl Key {
    pub fn matches(self, ev: &KeyEvent) -> bool {
        let ctrl = ev.modifiers.contains(KeyModifiers::CONTROL);
        match (self, ev.code) {
            (Key::Ctrl(c), KeyCode::Char(k)) => ctrl && k.eq_ignore_ascii_case(&c),
            (Key::Char(c), KeyCode::Char(k)) => !ctrl && k == c,
            (Key::Code(c), code) => c == code,
            _ => false,
        }
    }
}

/// Where a binding applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    /// Every screen, every popup, every state.
    Always,
    /// While the STOPPED banner waits for acknowledgement.
    Stopped,
    /// In the quit confirmation.
    Confirm,
    /// In the out-of-reach target question.
    Target,
    /// In the help overlay.
    Help,
    /// In a text input (new profile id, field value, search): typed characters go to
    /// the input, except Space (the emergency stop).
    Prompt,
    /// In a list popup (device, profile field, session record).
    Picker,
    /// On the workflow screens (no popup open).
    Screens,
    /// On the subject screen.
    Subject,
    /// On the session screen.
    Session,
    /// On the summary screen.
    Summary,
    /// In the replay view.
    Replay,
    /// In the History view.
    History,
}

/// What a key asks for. [`super::handle_key`] turns actions into state
/// changes and [`crate::tui::app::UiCommand`]s.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    EmergencyStop,
    /// Ctrl-C: emergency stop, then offer to quit.
    StopAndAskQuit,
    /// Ctrl-Z: suspending is refused, with the reason on screen.
    RefuseSuspend,
    Acknowledge,
    ToggleHelp,
    AskQuit,
    ConfirmYes,
    ConfirmNo,
    /// Target question: scale the trajectory to what the arm reached.
    TargetScale,
    /// Target question: keep the target.
    TargetKeep,
    /// Target question: stop before trial 1.
    TargetStop,
    /// Target question (a saved model's reach): calibrate again.
    TargetRecalibrate,
    Up,
    Down,
    Start,
    Redo,
    Back,
    PauseAfterTrial,
    /// Session screen, before the first trial or after the last: one unassisted probe.
    RunProbe,
    OpenReplay,
    ReplayPrev,
    ReplayNext,
    CloseReplay,
    /// Prompt: confirm the input.
    InputConfirm,
    /// Prompt: delete a character; on an empty input, cancel.
    InputBackspace,
    /// Close the prompt or list without choosing.
    ClosePopup,
    /// List popup: choose the highlighted entry.
    Pick,
    /// List popup: look again (serial ports in the device list, saved records).
    RefreshList,
    /// Subject: filter the profile list.
    Search,
    NewProfile,
    EditProfile,
    PickDevice,
    /// Open a saved session record for the replay.
    OpenRecords,
    /// Summary: write the session's record as one CSV.
    Export,
    /// Subject: the highlighted profile's sessions (History view).
    OpenHistory,
    /// History: the newer (↑/k) or older (↓/j) session.
    HistoryMove,
    CloseHistory,
}

/// One row of the key table.
#[derive(Debug, Clone, Copy)]
pub struct Binding {
    pub keys: &'static [Key],
    /// How the keys are written in help and footer.
    pub label: &'static str,
    pub scope: Scope,
    pub action: Action,
    pub help: &'static str,
    /// Short footer text; `None` keeps the binding out of the footer.
    pub footer: Option<&'static str>,
}

/// The key table, in priority order: the first matching binding in scope wins.
pub const BINDINGS: &[Binding] = &[
    Binding {
        keys: &[Key::Char(' '), Key::Code(KeyCode::Esc)],
        label: "Space/Esc",
        scope: Scope::Always,
        action: Action::EmergencyStop,
        help: "EMERGENCY STOP, anywhere",
        footer: Some("EMERGENCY STOP"),
    },
    Binding {
        keys: &[Key::Ctrl('c')],
        label: "Ctrl-C",
        scope: Scope::Always,
        action: Action::StopAndAskQuit,
        help: "stop, then ask to quit",
        footer: None,
    },
    Binding {
        keys: &[Key::Ctrl('z')],
        label: "Ctrl-Z",
        scope: Scope::Always,
        action: Action::RefuseSuspend,
        help: "refused (could not stop)",
        footer: None,
    },
    Binding {
        keys: &[Key::Char('a'), Key::Code(KeyCode::Enter)],
        label: "a/Enter",
        scope: Scope::Stopped,
        action: Action::Acknowledge,
        help: "acknowledge STOP",
        footer: Some("acknowledge stop"),
    },
    Binding {
        keys: &[Key::Char('y')],
        label: "y",
        scope: Scope::Confirm,
        action: Action::ConfirmYes,
        help: "quit, output off",
        footer: Some("quit"),
    },
    Binding {
        keys: &[Key::Char('n'), Key::Code(KeyCode::Enter), Key::Char('q')],
        label: "n/Enter",
        scope: Scope::Confirm,
        action: Action::ConfirmNo,
        help: "stay",
        footer: Some("stay"),
    },
    Binding {
        keys: &[Key::Char('s')],
        label: "s",
        scope: Scope::Target,
        action: Action::TargetScale,
        help: "scale to the reach",
        footer: Some("scale"),
    },
    Binding {
        keys: &[Key::Char('k')],
        label: "k",
        scope: Scope::Target,
        action: Action::TargetKeep,
        help: "keep the target",
        footer: Some("keep"),
    },
    Binding {
        keys: &[Key::Char('x'), Key::Char('q')],
        label: "x",
        scope: Scope::Target,
        action: Action::TargetStop,
        help: "stop, no trial",
        footer: Some("stop"),
    },
    Binding {
        keys: &[Key::Char('c')],
        label: "c",
        scope: Scope::Target,
        action: Action::TargetRecalibrate,
        help: "calibrate again",
        footer: None,
    },
    Binding {
        keys: &[Key::Code(KeyCode::Enter)],
        label: "Enter",
        scope: Scope::Prompt,
        action: Action::InputConfirm,
        help: "confirm the input",
        footer: Some("ok"),
    },
    Binding {
        keys: &[Key::Code(KeyCode::Backspace)],
        label: "Backspace",
        scope: Scope::Prompt,
        action: Action::InputBackspace,
        help: "delete / cancel",
        footer: Some("delete"),
    },
    Binding {
        keys: &[Key::Code(KeyCode::Tab)],
        label: "Tab",
        scope: Scope::Prompt,
        action: Action::ClosePopup,
        help: "cancel the input",
        footer: Some("cancel"),
    },
    Binding {
        keys: &[Key::Code(KeyCode::Up), Key::Char('k')],
        label: "↑/k",
        scope: Scope::Picker,
        action: Action::Up,
        help: "previous entry",
        footer: None,
    },
    Binding {
        keys: &[Key::Code(KeyCode::Down), Key::Char('j')],
        label: "↓/j",
        scope: Scope::Picker,
        action: Action::Down,
        help: "next entry",
        footer: Some("move"),
    },
    Binding {
        keys: &[Key::Code(KeyCode::Enter)],
        label: "Enter",
        scope: Scope::Picker,
        action: Action::Pick,
        help: "choose this entry",
        footer: Some("choose"),
    },
    Binding {
        keys: &[
            Key::Char('x'),
            Key::Code(KeyCode::Backspace),
            Key::Code(KeyCode::Tab),
            Key::Char('q'),
        ],
        label: "x/Tab",
        scope: Scope::Picker,
        action: Action::ClosePopup,
        help: "close the list",
        footer: Some("close"),
    },
    Binding {
        keys: &[Key::Char('r')],
        label: "r",
        scope: Scope::Picker,
        action: Action::RefreshList,
        help: "refresh the list",
        footer: None,
    },
    Binding {
        keys: &[Key::Char('?'), Key::Char('h'), Key::Code(KeyCode::F(1))],
        label: "?/h/F1",
        scope: Scope::Screens,
        action: Action::ToggleHelp,
        help: "show / hide this help",
        footer: Some("help"),
    },
    Binding {
        keys: &[
            Key::Char('?'),
            Key::Char('h'),
            Key::Code(KeyCode::F(1)),
            Key::Code(KeyCode::Enter),
        ],
        label: "?/Enter",
        scope: Scope::Help,
        action: Action::ToggleHelp,
        help: "close help",
        footer: Some("close help"),
    },
    Binding {
        keys: &[Key::Char('q')],
        label: "q",
        scope: Scope::Screens,
        action: Action::AskQuit,
        help: "quit (asks; output off)",
        footer: Some("quit"),
    },
    Binding {
        keys: &[Key::Code(KeyCode::Up), Key::Char('k')],
        label: "↑/k",
        scope: Scope::Subject,
        action: Action::Up,
        help: "previous profile",
        footer: None,
    },
    Binding {
        keys: &[Key::Code(KeyCode::Down), Key::Char('j')],
        label: "↓/j",
        scope: Scope::Subject,
        action: Action::Down,
        help: "next profile",
        footer: Some("choose"),
    },
    Binding {
        keys: &[Key::Char('/')],
        label: "/",
        scope: Scope::Subject,
        action: Action::Search,
        help: "search profiles",
        footer: Some("search"),
    },
    Binding {
        keys: &[Key::Char('n')],
        label: "n",
        scope: Scope::Subject,
        action: Action::NewProfile,
        help: "new profile",
        footer: Some("new"),
    },
    Binding {
        keys: &[Key::Char('e')],
        label: "e",
        scope: Scope::Subject,
        action: Action::EditProfile,
        help: "edit profile",
        footer: Some("edit"),
    },
    Binding {
        keys: &[Key::Char('d')],
        label: "d",
        scope: Scope::Subject,
        action: Action::PickDevice,
        help: "device of profile",
        footer: Some("device"),
    },
    Binding {
        keys: &[Key::Char('H')],
        label: "H",
        scope: Scope::Subject,
        action: Action::OpenHistory,
        help: "profile's history",
        footer: None,
    },
    Binding {
        keys: &[
            Key::Code(KeyCode::Up),
            Key::Char('k'),
            Key::Code(KeyCode::Down),
            Key::Char('j'),
        ],
        label: "↓/↑",
        scope: Scope::History,
        action: Action::HistoryMove,
        help: "newer/older",
        footer: Some("session"),
    },
    Binding {
        keys: &[Key::Char('x'), Key::Code(KeyCode::Backspace)],
        label: "x",
        scope: Scope::History,
        action: Action::CloseHistory,
        help: "close the history",
        footer: Some("close"),
    },
    Binding {
        keys: &[Key::Char('o')],
        label: "o",
        scope: Scope::Screens,
        action: Action::OpenRecords,
        help: "replay a saved record",
        footer: None,
    },
    Binding {
        keys: &[Key::Char('p')],
        label: "p",
        scope: Scope::Session,
        action: Action::PauseAfterTrial,
        help: "pause/resume",
        footer: Some("pause"),
    },
    Binding {
        keys: &[Key::Char('u')],
        label: "u",
        scope: Scope::Session,
        action: Action::RunProbe,
        help: "probe, output off",
        footer: Some("probe"),
    },
    Binding {
        keys: &[Key::Code(KeyCode::Left), Key::Char('[')],
        label: "←/[",
        scope: Scope::Replay,
        action: Action::ReplayPrev,
        help: "previous trial",
        footer: None,
    },
    Binding {
        keys: &[Key::Code(KeyCode::Right), Key::Char(']')],
        label: "→/]",
        scope: Scope::Replay,
        action: Action::ReplayNext,
        help: "next trial",
        footer: Some("iteration"),
    },
    Binding {
        keys: &[Key::Char('x'), Key::Code(KeyCode::Backspace)],
        label: "x",
        scope: Scope::Replay,
        action: Action::CloseReplay,
        help: "close the replay",
        footer: Some("close"),
    },
    Binding {
        keys: &[Key::Char('v')],
        label: "v",
        scope: Scope::Summary,
        action: Action::OpenReplay,
        help: "replay session",
        footer: Some("replay"),
    },
    Binding {
        keys: &[Key::Char('c')],
        label: "c",
        scope: Scope::Summary,
        action: Action::Export,
        help: "export as CSV",
        footer: Some("CSV"),
    },
    Binding {
        keys: &[Key::Code(KeyCode::Enter)],
        label: "Enter",
        scope: Scope::Screens,
        action: Action::Start,
        help: "start / continue the step",
        footer: Some("start/continue"),
    },
    Binding {
        keys: &[Key::Char('r')],
        label: "r",
        scope: Scope::Screens,
        action: Action::Redo,
        help: "redo this step",
        footer: None,
    },
    Binding {
        keys: &[Key::Code(KeyCode::Backspace)],
        label: "Backspace",
        scope: Scope::Screens,
        action: Action::Back,
        help: "previous step (when idle)",
        footer: None,
    },
];
