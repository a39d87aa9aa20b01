//! The Subject screen's keys: the profile list, search, new profile, field editing, the
//! device list, and the prompts and pickers they open.

use super::Action;
use crate::profile::device_defaults::limits_for;
use crate::tui::app::{
    App, Overlay, Picker, PickerKind, ProfileItem, Prompt, PromptKind, SUBJECT_FILE_CHOICE,
    UiCommand,
};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

/// Typed text goes to the open prompt (Space never does: it is the emergency stop).
pub(super) fn type_char(app: &mut App, key: &KeyEvent) {
    if let Some(p) = &mut app.prompt
        && app.overlay == Some(Overlay::Prompt)
        && let KeyCode::Char(c) = key.code
        && !key.modifiers.contains(KeyModifiers::CONTROL)
        && super::is_press(key)
        && p.input.chars().count() < 64
    {
        p.input.push(c);
        if p.kind == PromptKind::Search {
            app.subject.filter = p.input.clone();
            app.subject.selected = 0;
        }
    }
}

pub(super) fn action(app: &mut App, action: Action, out: &mut Vec<UiCommand>) {
    match action {
        Action::InputConfirm => app.prompt_confirm(out),
        Action::InputBackspace => {
            if let Some(p) = &mut app.prompt {
                if p.input.pop().is_none() {
                    app.close_popup();
                } else if p.kind == PromptKind::Search {
                    app.subject.filter = p.input.clone();
                    app.subject.selected = 0;
                }
            }
        }
        Action::ClosePopup => app.close_popup(),
        Action::Pick => app.picker_pick(out),
        Action::RefreshList => match app.picker.as_mut().map(|p| &p.kind) {
            Some(PickerKind::Device { .. }) => {
                app.notice = Some("looking for serial ports…".into());
                out.push(UiCommand::ListDevices);
            }
            Some(PickerKind::Record) => {
                if let Some(p) = &mut app.picker {
                    p.empty = "loading records…".into();
                }
                out.push(UiCommand::ListRecords);
            }
            _ => {}
        },
        Action::Search => {
            let f = app.subject.filter.clone();
            app.open_prompt(
                PromptKind::Search,
                " search ",
                f,
                "type to filter · Enter keeps the filter · Backspace on empty clears",
            );
        }
        Action::NewProfile => {
            if app.subject.store_dir.is_none() {
                app.subject.error =
                    Some("profiles cannot be created here: no profiles directory".into());
            } else {
                app.open_prompt(
                    PromptKind::NewProfile,
                    " New profile ",
                    String::new(),
                    "pseudonymous id (letters, digits, - _) · Enter: subject or device next · Tab cancels",
                );
            }
        }
        Action::EditProfile => match app.editable_profile() {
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
                app.open_picker(picker);
            }
            Err(e) => app.subject.error = Some(e),
        },
        Action::PickDevice => match app.editable_profile() {
            Ok(p) => {
                let id = p.id.clone();
                let choices = app.subject.device_choices.clone();
                let selected = choices.iter().position(|c| *c == p.device).unwrap_or(0);
                app.open_picker(Picker {
                    kind: PickerKind::Device { id: id.clone() },
                    title: format!(" Device of {id} "),
                    labels: choices.clone(),
                    values: choices,
                    selected,
                    empty: "no devices found".into(),
                });
            }
            Err(e) => app.subject.error = Some(e),
        },
        Action::Up => {
            if let Some(p) = &mut app.picker {
                p.selected = p.selected.saturating_sub(1);
            } else {
                app.subject.selected = app.subject.selected.saturating_sub(1);
            }
        }
        Action::Down => {
            if let Some(p) = &mut app.picker {
                if p.selected + 1 < p.values.len() {
                    p.selected += 1;
                }
            } else {
                let n = app.subject.visible().len();
                if app.subject.selected + 1 < n {
                    app.subject.selected += 1;
                }
            }
        }
        _ => {}
    }
}

impl App {
    pub(super) fn open_prompt(&mut self, kind: PromptKind, title: &str, input: String, hint: &str) {
        self.prompt = Some(Prompt {
            kind,
            title: title.into(),
            input,
            hint: hint.into(),
            error: None,
        });
        self.overlay = Some(Overlay::Prompt);
    }

    pub(super) fn open_picker(&mut self, picker: Picker) {
        self.picker = Some(picker);
        self.overlay = Some(Overlay::Picker);
    }

    pub(super) fn close_popup(&mut self) {
        self.overlay = None;
        self.prompt = None;
        self.picker = None;
    }

    /// The highlighted profile if it can be edited (saved, valid), else a reason.
    pub(super) fn editable_profile(&self) -> Result<&ProfileItem, String> {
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

    pub(super) fn prompt_confirm(&mut self, out: &mut Vec<UiCommand>) {
        let Some(p) = self.prompt.take() else {
            return;
        };
        self.overlay = None;
        let input = p.input.trim().to_string();
        match p.kind.clone() {
            PromptKind::Search => {
                self.subject.filter = input;
                self.subject.selected = 0;
            }
            PromptKind::NewProfile if !input.is_empty() => {
                // Checked on Enter: a bad or taken id is said here, not after the arm.
                let taken = self
                    .subject
                    .profiles
                    .iter()
                    .any(|x| x.id == input && !x.unsaved);
                match crate::profile::check_id(&input) {
                    Err(e) => self.refuse_prompt(p, e),
                    Ok(()) if taken => {
                        self.refuse_prompt(p, format!("a profile {input} exists already"))
                    }
                    Ok(()) => self.pick_new_device(input),
                }
            }
            PromptKind::SubjectFile { id } if !input.is_empty() => {
                // Checked on Enter: a missing or invalid file is said here, at once.
                match crate::plant::SubjectParams::resolve(&input) {
                    Ok(_) => self.pick_new_arm(id, format!("sim:{input}")),
                    Err(e) => self.refuse_prompt(p, e.to_string()),
                }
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

    /// Keep prompt `p` open with its input and why Enter was refused.
    fn refuse_prompt(&mut self, mut p: Prompt, why: String) {
        p.error = Some(why);
        self.prompt = Some(p);
        self.overlay = Some(Overlay::Prompt);
    }

    pub(super) fn picker_pick(&mut self, out: &mut Vec<UiCommand>) {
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
                let hint = match crate::profile::EDITABLE_FIELDS
                    .iter()
                    .find(|f| f.key == value)
                {
                    Some(f) if f.optional => format!(
                        "{} · {} clears · Enter saves · Tab cancels",
                        f.what,
                        crate::profile::UNSET
                    ),
                    Some(f) => format!("{} · Enter saves · Tab cancels", f.what),
                    None => "Enter saves · Backspace on empty/Tab cancels".into(),
                };
                let current = if current == crate::profile::UNSET {
                    String::new()
                } else {
                    current
                };
                self.open_prompt(
                    PromptKind::Edit {
                        id: id.clone(),
                        key: value.clone(),
                    },
                    &format!(" {id}: {value} "),
                    current,
                    &hint,
                );
            }
            PickerKind::Record => {
                self.notice = Some("loading the record…".into());
                out.push(UiCommand::OpenRecord(value));
            }
            PickerKind::NewDevice { id } if value == SUBJECT_FILE_CHOICE => {
                self.pick_subject_file(id)
            }
            PickerKind::SubjectFile { id } if value == SUBJECT_FILE_CHOICE => self.open_prompt(
                PromptKind::SubjectFile { id },
                " Subject file ",
                String::new(),
                "path of a subject TOML file (docs/SUBJECT.md) · Enter continues · Tab cancels",
            ),
            PickerKind::SubjectFile { id } => self.pick_new_arm(id, format!("sim:{value}")),
            PickerKind::NewDevice { id } => self.pick_new_arm(id, value),
            PickerKind::NewArm { id, device } => self.create_profile(id, device, &value, out),
        }
    }

    /// New profile, step 2: the subject (simulated, a subject file) or the device,
    /// each with the limits the profile will start with.
    fn pick_new_device(&mut self, id: String) {
        let fallback = crate::plant::BUILTIN_SUBJECTS[0];
        let mut values = self.subject.device_choices.clone();
        let mut labels: Vec<String> = values
            .iter()
            .map(|d| match limits_for(d, fallback) {
                Ok(l) => format!("{d} · {}", l.describe()),
                Err(_) => d.clone(),
            })
            .collect();
        labels.push("a subject file… (simulated arm)".into());
        values.push(SUBJECT_FILE_CHOICE.into());
        self.open_picker(Picker {
            kind: PickerKind::NewDevice { id: id.clone() },
            title: format!(" {id}: subject or device "),
            labels,
            values,
            selected: 0,
            empty: "no devices found".into(),
        });
    }

    /// New profile, step 2b: a shipped subject file, or one typed.
    fn pick_subject_file(&mut self, id: String) {
        let mut values: Vec<String> = crate::plant::shipped_subject_files()
            .iter()
            .map(|f| f.spec.clone())
            .collect();
        let mut labels: Vec<String> = values
            .iter()
            .map(
                |v| match limits_for(&format!("sim:{v}"), crate::plant::BUILTIN_SUBJECTS[0]) {
                    Ok(l) => format!("{v} · {}", l.describe()),
                    Err(_) => v.clone(),
                },
            )
            .collect();
        labels.push("another file… (type its path)".into());
        values.push(SUBJECT_FILE_CHOICE.into());
        self.open_picker(Picker {
            kind: PickerKind::SubjectFile { id: id.clone() },
            title: format!(" {id}: subject file "),
            labels,
            values,
            selected: 0,
            empty: String::new(),
        });
    }

    /// New profile, step 3: the arm.
    fn pick_new_arm(&mut self, id: String, device: String) {
        self.open_picker(Picker {
            kind: PickerKind::NewArm {
                id: id.clone(),
                device: device.clone(),
            },
            title: format!(" {id} on {device}: arm "),
            labels: vec!["left arm".into(), "right arm".into()],
            values: vec!["left".into(), "right".into()],
            selected: 0,
            empty: String::new(),
        });
    }

    /// Create the profile; the header names it at once (the workflow selects it).
    fn create_profile(&mut self, id: String, device: String, arm: &str, out: &mut Vec<UiCommand>) {
        let limits = limits_for(&device, crate::plant::BUILTIN_SUBJECTS[0]);
        match &limits {
            Ok(l) => {
                self.notice = Some(format!(
                    "creating {id} ({arm} arm) on {device}: {}",
                    l.describe()
                ));
            }
            Err(e) => self.notice = Some(format!("creating {id} on {device}: {e}")),
        }
        // The header names the new profile once the workflow has created it (its
        // Profile event); a refusal puts the header back as it was.
        self.subject.pending = Some((id.clone(), self.status.clone()));
        self.subject.error = None;
        self.subject.filter.clear();
        self.subject.created = Some(id.clone());
        out.push(UiCommand::CreateProfile {
            id: id.clone(),
            device,
        });
        if arm != "left" {
            out.push(UiCommand::EditProfile {
                id,
                key: "arm".into(),
                value: arm.into(),
            });
        }
    }
}
