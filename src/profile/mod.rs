//! Subject profiles (docs/FORMATS.md): one TOML file per subject, schema version 1.
//!
//! ```toml
//! schema_version = 1
//! id = "SIM-S1"                 # pseudonymous: never a name
//! arm = "left"                  # left | right
//!
//! [device]
//! stimulator = "sim:stroke-1"   # sim[:SUBJECT], serial:PATH, rehastim2:PATH, rehamove:PATH
//! # angle = "serial:/dev/ttyUSB1"   (optional; default: the stimulator's goniometer)
//!
//! [stimulation]
//! max_pw_us = 600               # ≤ 1000 µs hard limit
//! rate_limit_us_per_sample = 20 # largest change of the pulse width per 10 ms sample
//!
//! [range_of_motion]
//! min_deg = -5.0
//! max_deg = 110.0
//!
//! [controller]
//! name = "npoilc"
//! gains = { }                   # e.g. { kp_us_per_deg = 12.0 } (pdilc), { noilc_weight = 0.01 }
//!
//! [session]
//! trajectory = "bell:50"
//! iterations = 10
//! trial_s = 24.0
//! rest_s = 15.0
//! max_rest_s = 45.0             # optional: rests lengthen up to this when the muscle tires
//! lsl = true                    # optional: publish sessions on the Lab Streaming Layer
//!
//! [zero]                        # written by the zeroing step (optional)
//! offset_deg = 7.1
//! timestamp = "2026-12-13T01:23:45Z"
//!
//! [[electrode_checks]]          # one per electrode check, oldest first (optional)
//! timestamp = "…"
//! verdict = "good"              # good | weak | no_response
//! threshold_us = 172.0
//! gain_deg_per_100us = 31.0
//!
//! [model]                       # the subject's model file (optional)
//! path = "models/SIM-S1.json"
//! sha256 = "…"
//!
//! [last_session]                # the last session record (optional)
//! path = "…/records/2026-12-13T01-23-45Z_SIM-S1"
//! ```
//!
//! Invalid files are reported as `FILE:LINE: field 'NAME': problem`.

pub mod device_defaults;
mod error;
pub mod lock;
pub mod protocol;
pub mod stimulation;
pub mod store;
mod validate;

pub use error::{ProfileError, locate};
use error::{de_error, io_message};
pub use lock::ProfileLock;
pub use store::ProfileStore;
pub use validate::{check_angle_spec, check_id};

use crate::signal::Trajectory;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The value that clears an optional field in [`Profile::set`] (`device.angle = none`).
pub const UNSET: &str = "none";

/// A profile field an operator sets by hand (the TUI's editor, `profile edit --set`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EditableField {
    pub key: &'static str,
    /// May be left unset ([`UNSET`] clears it).
    pub optional: bool,
    /// What it is, in a few words (shown with the value).
    pub what: &'static str,
}

const fn field(key: &'static str, optional: bool, what: &'static str) -> EditableField {
    EditableField {
        key,
        optional,
        what,
    }
}

/// Every field of `[device]`, `[stimulation]`, `[range_of_motion]`, `[controller]` and
/// `[session]` that is set by hand, in file order (results such as the zero, the
/// electrode checks and the model are written by the steps).
pub const EDITABLE_FIELDS: &[EditableField] = &[
    field("arm", false, "left | right"),
    field(
        "device.stimulator",
        false,
        "sim[:SUBJECT], serial:, rehastim2:, rehamove:",
    ),
    field("device.angle", true, "separate angle sensor"),
    field("stimulation.max_pw_us", false, "µs, ≤ 1000"),
    field(
        "stimulation.rate_limit_us_per_sample",
        false,
        "µs per 10 ms",
    ),
    field("stimulation.current_ma", true, "mA, RehaStim2/RehaMove"),
    field("stimulation.max_current_ma", true, "mA ceiling"),
    field("stimulation.frequency_hz", true, "Hz, default 40"),
    field("stimulation.channel", true, "1…8, default 1"),
    field("range_of_motion.min_deg", false, "°, −30…30"),
    field("range_of_motion.max_deg", false, "°, ≤ 160"),
    field("controller.name", false, "noilc, npoilc, pdilc …"),
    field("session.trajectory", false, "bell:50, sine:40 …"),
    field("session.iterations", false, "1…100"),
    field("session.trial_s", false, "s, 1…600"),
    field("session.rest_s", false, "s, 0…3600"),
    field("session.max_rest_s", true, "s, longest rest"),
    field("session.lsl", false, "true | false"),
];

/// The schema version this build writes and reads.
pub const SCHEMA_VERSION: u32 = 1;

/// Which arm is stimulated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmSide {
    Left,
    Right,
}

impl std::fmt::Display for ArmSide {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ArmSide::Left => "left",
            ArmSide::Right => "right",
        })
    }
}

impl std::str::FromStr for ArmSide {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "left" => Ok(ArmSide::Left),
            "right" => Ok(ArmSide::Right),
            _ => Err(format!("arm '{s}': expected left or right")),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceSettings {
    /// `sim[:SUBJECT]`, `serial:PATH`, `rehastim2:PATH` or `rehamove:PATH`
    /// (docs/FORMATS.md), parsed when the profile is read and written back as the same text.
    pub stimulator: crate::device::DeviceSpec,
    /// A separate angle sensor (`serial:PATH[,BAUD]`, `lsl:STREAM[:CHANNEL]`), parsed when
    /// the profile is read and written back as the same text; `None` = the stimulator's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle: Option<crate::device::AngleSpec>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StimulationLimits {
    /// Pulse-width cap (µs), ≤ 1000.
    pub max_pw_us: u16,
    /// Largest pulse-width change per 10 ms sample (µs).
    pub rate_limit_us_per_sample: f64,
    /// Pulse amplitude (mA) on current-set stimulators (`rehastim2:`, `rehamove:`;
    /// docs/STIMULATORS.md); the pulse width stays the ILC's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current_ma: Option<f64>,
    /// Highest current allowed for this subject (mA), below the device's own maximum.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_current_ma: Option<f64>,
    /// Pulse frequency (Hz) on those stimulators (default 40).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frequency_hz: Option<f64>,
    /// Stimulator channel, 1-based (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channel: Option<u8>,
    /// The most stimulation this person receives in a day: seconds of non-zero output
    /// summed over today's session records (docs/SAFETY.md, "Daily stimulation
    /// limit"); unset: [`crate::limits::DEFAULT_DAILY_LIMIT_S`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub daily_limit_s: Option<f64>,
}

impl StimulationLimits {
    /// The daily stimulation limit in force (s).
    pub fn daily_limit_s(&self) -> f64 {
        self.daily_limit_s
            .unwrap_or(crate::limits::DEFAULT_DAILY_LIMIT_S)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeOfMotion {
    pub min_deg: f64,
    pub max_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSettings {
    /// `npoilc`, `npoilc-paper`, `ppoilc`, `pdilc` or `noilc`, parsed when the profile
    /// is read.
    pub name: crate::control::ControllerKind,
    #[serde(default)]
    pub gains: BTreeMap<String, f64>,
}

impl ControllerSettings {
    /// The gains table as controller gains (defaults for keys it does not set); an
    /// unknown key is an error naming it.
    pub fn controller_gains(&self) -> Result<crate::control::factory::ControllerGains, String> {
        use crate::control::factory::ControllerGains;
        if self.gains.is_empty() {
            return Ok(ControllerGains::default());
        }
        let t: toml::Table = self
            .gains
            .iter()
            .map(|(k, v)| (k.clone(), toml::Value::Float(*v)))
            .collect();
        ControllerGains::deserialize(t)
            .map_err(|e| format!("profile controller.gains: {}", e.message()))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionDefaults {
    /// Trajectory spec, e.g. `bell:50`, `sine:40`, `csv:PATH`.
    pub trajectory: String,
    pub iterations: usize,
    pub trial_s: f64,
    pub rest_s: f64,
    /// The longest the session may lengthen its rests to when the muscle tires
    /// (docs/METHOD.md, "Rest adaptation"); unset: three times `rest_s`; equal to
    /// `rest_s`: fixed rests.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_rest_s: Option<f64>,
    /// Publish the session on the Lab Streaming Layer (docs/FORMATS.md), as `--lsl`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub lsl: bool,
    /// The protocol this person's sessions follow (`paper`, `southampton`, a name in
    /// the profiles folder's `protocols/`, or a file): its trajectory, trials, rests and
    /// probes replace the values above (docs/FORMATS.md, "Protocols").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protocol: Option<String>,
    /// Unassisted probe trials without a protocol: `none` (default), `before`,
    /// `after` or `both`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probes: Option<protocol::ProbePolicy>,
}

impl SessionDefaults {
    /// The longest rest of a session on these defaults (s).
    pub fn longest_rest_s(&self) -> f64 {
        self.max_rest_s
            .unwrap_or(self.rest_s * crate::limits::DEFAULT_MAX_REST_FACTOR)
            .max(self.rest_s)
    }
}

impl Default for SessionDefaults {
    fn default() -> Self {
        Self {
            trajectory: "bell:50".into(),
            iterations: 10,
            trial_s: 24.0,
            rest_s: 15.0,
            max_rest_s: None,
            lsl: false,
            protocol: None,
            probes: None,
        }
    }
}

/// The stored result of the zeroing step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZeroOffset {
    /// Raw goniometer reading with the elbow fully extended (°).
    pub offset_deg: f64,
    /// RFC 3339 UTC.
    pub timestamp: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_hz: Option<f64>,
}

impl ZeroOffset {
    pub fn offset_rad(&self) -> f64 {
        self.offset_deg.to_radians()
    }
}

/// Verdict of an electrode check (docs/DESIGN.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Good,
    Weak,
    NoResponse,
}

impl Verdict {
    /// The verdict as a screen shows it ("GOOD", "NO RESPONSE").
    pub fn label(self) -> &'static str {
        match self {
            Verdict::Good => "GOOD",
            Verdict::Weak => "WEAK",
            Verdict::NoResponse => "NO RESPONSE",
        }
    }
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Verdict::Good => "good",
            Verdict::Weak => "weak",
            Verdict::NoResponse => "no response",
        })
    }
}

/// One electrode check in the profile's history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ElectrodeCheckEntry {
    pub timestamp: String,
    pub verdict: Verdict,
    /// Motor threshold (µs); absent when there was no response.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threshold_us: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain_deg_per_100us: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelRef {
    pub path: String,
    /// SHA-256 of the model file (hex); checked on load.
    pub sha256: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LastSession {
    pub path: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timestamp: Option<String>,
}

/// A subject profile (schema version 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    pub schema_version: u32,
    /// Pseudonymous id (letters, digits, `-`, `_`; also the file name).
    pub id: String,
    pub arm: ArmSide,
    pub device: DeviceSettings,
    pub stimulation: StimulationLimits,
    pub range_of_motion: RangeOfMotion,
    pub controller: ControllerSettings,
    pub session: SessionDefaults,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zero: Option<ZeroOffset>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub electrode_checks: Vec<ElectrodeCheckEntry>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelRef>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_session: Option<LastSession>,
}

impl Profile {
    /// A fresh profile for a simulated subject (`sim_subject` = built-in name).
    pub fn new_sim(id: &str, sim_subject: &str, arm: ArmSide) -> Result<Profile, ProfileError> {
        let params = crate::plant::SubjectParams::resolve(sim_subject)
            .map_err(|e| ProfileError::Other(e.to_string()))?;
        let max_pw = crate::limits::default_max_pw_us(params.u_sat_us).round() as u16;
        let max_deg = (params.theta_max_rad.to_degrees() - 15.0)
            .clamp(60.0, 120.0)
            .round();
        let p = Profile {
            schema_version: SCHEMA_VERSION,
            id: id.to_string(),
            arm,
            device: DeviceSettings {
                stimulator: crate::device::DeviceSpec::Sim(Some(sim_subject.to_string())),
                angle: None,
            },
            stimulation: StimulationLimits {
                max_pw_us: max_pw,
                rate_limit_us_per_sample: crate::limits::DEFAULT_RATE_LIMIT_US_PER_SAMPLE,
                current_ma: None,
                max_current_ma: None,
                frequency_hz: None,
                channel: None,
                daily_limit_s: None,
            },
            range_of_motion: RangeOfMotion {
                min_deg: -10.0,
                max_deg,
            },
            controller: ControllerSettings {
                name: crate::control::factory::DEFAULT_CONTROLLER,
                gains: BTreeMap::new(),
            },
            session: SessionDefaults::default(),
            zero: None,
            electrode_checks: Vec::new(),
            model: None,
            last_session: None,
        };
        p.validate().map_err(|(f, m)| ProfileError::Invalid {
            path: "<new>".into(),
            line: 0,
            field: Some(f),
            message: m,
        })?;
        Ok(p)
    }

    /// The in-memory profile of a simulated subject a session runs on without a stored
    /// profile (`run`, `compare`, the TUI before a profile is chosen, the demo): device
    /// `sim` (the subject `params`), pulse-width ceiling `max_pw_us` (clamped to the hard
    /// limit), range of motion −15° … θ_max − 5°, the default rate limit, controller and
    /// session. Not validated: the caller's own checks ran on the numbers it sets.
    pub fn in_memory_sim(
        id: &str,
        params: &crate::plant::SubjectParams,
        max_pw_us: f64,
    ) -> Profile {
        let mut p = Profile::new_sim("SIM", "unimpaired-1", ArmSide::Left)
            .expect("the built-in subject makes a valid profile");
        p.id = id.to_string();
        p.device.stimulator = crate::device::DeviceSpec::Sim(None);
        p.stimulation.max_pw_us = max_pw_us
            .clamp(0.0, crate::limits::hard_max_pw_us())
            .round() as u16;
        p.range_of_motion = RangeOfMotion {
            min_deg: -15.0,
            max_deg: params.theta_max_rad.to_degrees() - 5.0,
        };
        p
    }

    /// The session trajectory (validated on load).
    pub fn trajectory(&self) -> Trajectory {
        self.session.trajectory.parse().unwrap_or_default()
    }

    /// The ScienceMode protocol of the profile's stimulator, if it is one.
    pub fn sciencemode_protocol(&self) -> Option<crate::device::sciencemode::Protocol> {
        self.device.stimulator.sciencemode_protocol()
    }

    /// Zero offset (rad); 0 before the first zeroing.
    pub fn zero_offset_rad(&self) -> f64 {
        self.zero.as_ref().map_or(0.0, ZeroOffset::offset_rad)
    }

    /// The profile as TOML text (what [`ProfileStore::save`] writes).
    pub fn to_toml(&self) -> String {
        let body = toml::to_string(self).expect("a profile always serialises");
        format!(
            "# fes-ilc subject profile (schema {SCHEMA_VERSION}). Pseudonymous: no names here.\n{body}"
        )
    }

    /// Parse and validate profile text; `origin` names the file in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Profile, ProfileError> {
        // 1. Syntax (and the schema version, for migration).
        let table: toml::Table = toml::from_str(text).map_err(|e| de_error(text, origin, &e))?;
        let version = match table.get("schema_version") {
            Some(toml::Value::Integer(v)) => *v,
            Some(_) => {
                return Err(ProfileError::Invalid {
                    path: origin.into(),
                    line: locate(text, "schema_version"),
                    field: Some("schema_version".into()),
                    message: "must be an integer".into(),
                });
            }
            None => {
                return Err(ProfileError::Invalid {
                    path: origin.into(),
                    line: 1,
                    field: Some("schema_version".into()),
                    message: format!(
                        "missing (this fes-ilc writes schema_version = {SCHEMA_VERSION})"
                    ),
                });
            }
        };
        // 2. Typed parse: straight from the text when current (exact spans), else migrate.
        let profile: Profile = if version == SCHEMA_VERSION as i64 {
            toml::from_str(text).map_err(|e| de_error(text, origin, &e))?
        } else {
            let migrated = migrate(table, version).map_err(|m| ProfileError::Invalid {
                path: origin.into(),
                line: locate(text, "schema_version"),
                field: Some("schema_version".into()),
                message: m,
            })?;
            Profile::deserialize(migrated).map_err(|e| ProfileError::Invalid {
                path: origin.into(),
                line: 0,
                field: None,
                message: e.message().to_string(),
            })?
        };
        // 3. Semantics.
        profile
            .validate()
            .map_err(|(field, message)| ProfileError::Invalid {
                path: origin.into(),
                line: locate(text, &field),
                field: Some(field.rsplit('.').next().unwrap_or(&field).to_string()),
                message,
            })?;
        Ok(profile)
    }

    /// What [`Self::validate`] does not read: the files the profile names (a `csv:`
    /// trajectory must exist and hold a usable trajectory). Separate so a profile whose
    /// file went missing can still be loaded and edited; every front end calls it
    /// before anything runs or is saved.
    pub fn check_files(&self) -> Result<(), ProfileError> {
        let t: Trajectory = self.trajectory();
        let r = &self.range_of_motion;
        t.check_readable()
            .map_err(|e| e.to_string())
            .and_then(|_| t.check_within(r.min_deg, r.max_deg))
            .map_err(|message| ProfileError::Invalid {
                path: format!("profile '{}'", self.id),
                line: 0,
                field: Some("session.trajectory".into()),
                message,
            })
    }

    /// Load and validate a profile file.
    pub fn load(path: &Path) -> Result<Profile, ProfileError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ProfileError::Io {
            path: origin.clone(),
            message: io_message(&e),
        })?;
        Profile::parse(&text, &origin)
    }

    /// Set one value by dotted key (`stimulation.max_pw_us`, `arm`, `controller.gains.kp_us_per_deg`).
    /// `value` is TOML (`500`, `"bell:40"`, `true`) or a bare string (`bell:40`).
    /// The result is re-validated; on error `self` is unchanged.
    ///
    /// `device.stimulator` goes through the device-change rule ([`Self::change_device`]),
    /// so every front end moves the limits the same way.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), ProfileError> {
        if key == "device.stimulator" {
            return self
                .change_device(value, crate::plant::BUILTIN_SUBJECTS[0])
                .map(|_| ());
        }
        self.set_value(key, value)
    }

    /// The value of `key` as [`Self::set`] takes it (`None`: an optional field not set).
    pub fn field_value(&self, key: &str) -> Option<String> {
        let table = toml::Table::try_from(self).ok()?;
        let mut cur = &table;
        let parts: Vec<&str> = key.split('.').collect();
        for p in &parts[..parts.len() - 1] {
            cur = cur.get(*p)?.as_table()?;
        }
        Some(match cur.get(parts[parts.len() - 1])? {
            toml::Value::String(s) => s.clone(),
            v => v.to_string(),
        })
    }

    /// [`Self::set`] without the device-change rule (the rule itself uses it).
    /// [`UNSET`] removes an optional field (one of [`EDITABLE_FIELDS`] marked optional).
    fn set_value(&mut self, key: &str, value: &str) -> Result<(), ProfileError> {
        let err = |m: String| ProfileError::Invalid {
            path: "--set".into(),
            line: 0,
            field: Some(key.to_string()),
            message: m,
        };
        let mut table = toml::Table::try_from(&*self).map_err(|e| err(e.to_string()))?;
        let parts: Vec<&str> = key.split('.').collect();
        if parts.iter().any(|p| p.is_empty()) {
            return Err(err("empty key segment".into()));
        }
        if value.trim() == UNSET {
            if !EDITABLE_FIELDS.iter().any(|f| f.key == key && f.optional) {
                return Err(err(format!(
                    "is required: '{UNSET}' only clears an optional field"
                )));
            }
            let mut cur = &mut table;
            for p in &parts[..parts.len() - 1] {
                match cur.get_mut(*p) {
                    Some(toml::Value::Table(t)) => cur = t,
                    _ => return Ok(()),
                }
            }
            cur.remove(parts[parts.len() - 1]);
            let p = Profile::deserialize(table).map_err(|e| err(e.message().to_string()))?;
            p.validate().map_err(|(f, m)| ProfileError::Invalid {
                path: "--set".into(),
                line: 0,
                field: Some(f),
                message: m,
            })?;
            *self = p;
            return Ok(());
        }
        let parsed: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_string()));
        // Walk to the parent table, creating optional sections on the way.
        let mut cur = &mut table;
        for p in &parts[..parts.len() - 1] {
            let entry = cur
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            cur = match entry {
                toml::Value::Table(t) => t,
                _ => return Err(err(format!("'{p}' is not a section"))),
            };
        }
        let last = parts[parts.len() - 1];
        let new = match (cur.get(last), parsed) {
            (Some(toml::Value::String(_)), v) if !v.is_str() => toml::Value::String(value.into()),
            (Some(toml::Value::Float(_)), toml::Value::Integer(i)) => toml::Value::Float(i as f64),
            (None, toml::Value::Integer(i)) if parts.first() == Some(&"controller") => {
                toml::Value::Float(i as f64)
            }
            (_, v) => v,
        };
        cur.insert(last.to_string(), new);
        let p = Profile::deserialize(table).map_err(|e| err(e.message().to_string()))?;
        p.validate().map_err(|(f, m)| ProfileError::Invalid {
            path: "--set".into(),
            line: 0,
            field: Some(f),
            message: m,
        })?;
        *self = p;
        Ok(())
    }

    /// Append an electrode-check result to the history (oldest first, at most 50 kept).
    pub fn push_electrode_check(&mut self, entry: ElectrodeCheckEntry) {
        self.electrode_checks.push(entry);
        let n = self.electrode_checks.len();
        if n > 50 {
            self.electrode_checks.drain(..n - 50);
        }
    }
}

/// Schema migration hook: bring a parsed table from `from` up to [`SCHEMA_VERSION`].
/// Version 1 is the first schema, so only newer-than-supported files reach here today.
pub fn migrate(table: toml::Table, from: i64) -> Result<toml::Table, String> {
    match from {
        v if v == SCHEMA_VERSION as i64 => Ok(table),
        v if v > SCHEMA_VERSION as i64 => Err(format!(
            "{v} is newer than this fes-ilc supports ({SCHEMA_VERSION}): upgrade fes-ilc"
        )),
        v => Err(format!(
            "{v} is not a known schema version (this fes-ilc reads {SCHEMA_VERSION})"
        )),
    }
}

#[cfg(test)]
mod tests;
