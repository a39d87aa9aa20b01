//! Which devices a session runs on (`--device`, a profile's `device.stimulator`) and
//! opening them: `sim[:SUBJECT]` (the simulated subject, default) or `serial:PATH` (an
//! FSP/1 stimulator, docs/PROTOCOL.md), optionally with a separate goniometer stream.

use super::clock::WallClock;
use super::fsp::FspStimulator;
use super::{AngleSensor, Clock, DeviceError, SimRig, Stimulator};
use crate::plant::{SimConfig, SubjectParams};

/// The devices a session drives.
pub struct Devices {
    pub stimulator: Box<dyn Stimulator>,
    pub sensor: Box<dyn AngleSensor>,
    pub clock: Box<dyn Clock>,
}

/// Where a session runs (docs/FORMATS.md, "Device spec"): the one parser of the
/// device text (`--device`, a profile's `device.stimulator`, a record's device). A
/// profile stores it typed and writes it back as the same text.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum DeviceSpec {
    /// The simulated subject; `Some(name)` names its subject (built-in or file).
    Sim(Option<String>),
    /// An FSP/1 stimulator on this serial port.
    Serial(String),
    /// `rehastim2:PATH` or `rehamove:PATH` (docs/STIMULATORS.md); the caller sets its
    /// current, frequency and channel before opening.
    ScienceMode(super::sciencemode::spec::ScienceModeSpec),
}

/// A device spec that is neither `sim`, `sim:SUBJECT` nor `serial:PATH`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "bad device '{0}': expected sim, sim:SUBJECT, serial:PATH, rehastim2:PATH or rehamove:PATH"
)]
pub struct BadDeviceSpec(pub String);

impl DeviceSpec {
    /// The simulated subject (`sim`, `sim:SUBJECT`): no person behind it.
    pub fn is_sim(&self) -> bool {
        matches!(self, DeviceSpec::Sim(_))
    }

    /// The subject a `sim:SUBJECT` names (`None` for a bare `sim` and for hardware).
    pub fn sim_subject(&self) -> Option<&str> {
        match self {
            DeviceSpec::Sim(Some(name)) => Some(name),
            _ => None,
        }
    }

    /// The ScienceMode protocol of a `rehastim2:` / `rehamove:` stimulator.
    pub fn sciencemode_protocol(&self) -> Option<super::sciencemode::Protocol> {
        match self {
            DeviceSpec::ScienceMode(sm) => Some(sm.protocol),
            _ => None,
        }
    }
}

impl std::fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(&match self {
            DeviceSpec::Sim(None) => "sim".to_string(),
            DeviceSpec::Sim(Some(name)) => format!("sim:{name}"),
            DeviceSpec::Serial(path) => format!("serial:{path}"),
            DeviceSpec::ScienceMode(sm) => sm.name(),
        })
    }
}

impl TryFrom<String> for DeviceSpec {
    type Error = BadDeviceSpec;
    fn try_from(s: String) -> Result<Self, BadDeviceSpec> {
        s.parse()
    }
}

impl From<DeviceSpec> for String {
    fn from(d: DeviceSpec) -> String {
        d.to_string()
    }
}

/// Compare with a device text (`spec == "sim:stroke-1"`), parsed.
impl PartialEq<str> for DeviceSpec {
    fn eq(&self, other: &str) -> bool {
        other.parse::<DeviceSpec>().is_ok_and(|o| o == *self)
    }
}

impl PartialEq<&str> for DeviceSpec {
    fn eq(&self, other: &&str) -> bool {
        *self == **other
    }
}

impl PartialEq<String> for DeviceSpec {
    fn eq(&self, other: &String) -> bool {
        *self == **other
    }
}

impl std::str::FromStr for DeviceSpec {
    type Err = BadDeviceSpec;
    fn from_str(s: &str) -> Result<Self, BadDeviceSpec> {
        match s.split_once(':') {
            None if s == "sim" => Ok(DeviceSpec::Sim(None)),
            Some(("sim", name)) if !name.is_empty() => Ok(DeviceSpec::Sim(Some(name.to_string()))),
            Some(("serial", path)) if !path.is_empty() => Ok(DeviceSpec::Serial(path.to_string())),
            _ => super::sciencemode::spec::ScienceModeSpec::parse(s)
                .map(DeviceSpec::ScienceMode)
                .ok_or_else(|| BadDeviceSpec(s.to_string())),
        }
    }
}

/// Open the devices for a spec and name them ("sim:stroke-1", "serial:/dev/ttyUSB0").
/// A simulated subject runs with `params`, noise seed `seed` and fatigue on or off, as
/// fast as the CPU allows; hardware runs on the wall clock. `angle` names a separate
/// angle sensor, `serial:PATH[,BAUD]` or `lsl:STREAM[:CHANNEL]` (default: the
/// stimulator's ANGLE frames).
pub fn open_devices(
    spec: &DeviceSpec,
    params: &SubjectParams,
    angle: Option<&super::AngleSpec>,
    seed: u64,
    fatigue: bool,
) -> Result<(Devices, String), DeviceError> {
    Ok(match spec {
        DeviceSpec::Sim(_) => {
            let sim = SimConfig {
                fatigue,
                ..SimConfig::default()
            };
            let rig = SimRig::new(params.clone(), sim, seed);
            (
                Devices {
                    stimulator: Box::new(rig.stimulator()),
                    sensor: Box::new(rig.sensor()),
                    clock: Box::new(rig.clock()),
                },
                format!("sim:{}", params.name),
            )
        }
        DeviceSpec::Serial(path) => {
            let stim = FspStimulator::open(path)?;
            let sensor: Box<dyn AngleSensor> = match angle {
                Some(a) => super::open_angle_sensor(a)?,
                None => Box::new(stim.angle_sensor()),
            };
            (
                Devices {
                    stimulator: Box::new(stim),
                    sensor,
                    clock: Box::new(WallClock::new()),
                },
                format!("serial:{path}"),
            )
        }
        DeviceSpec::ScienceMode(sm) => {
            let (stimulator, sensor) = sm.open(angle)?;
            (
                Devices {
                    stimulator,
                    sensor,
                    clock: Box::new(WallClock::new()),
                },
                sm.name(),
            )
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_form_and_rejects_the_rest() {
        assert_eq!("sim".parse(), Ok(DeviceSpec::Sim(None)));
        assert_eq!(
            "sim:stroke-1".parse(),
            Ok(DeviceSpec::Sim(Some("stroke-1".into())))
        );
        assert_eq!(
            "serial:/dev/ttyUSB0".parse(),
            Ok(DeviceSpec::Serial("/dev/ttyUSB0".into()))
        );
        for bad in [
            "",
            "sim:",
            "serial:",
            "usb:x",
            "simulated",
            "rehamove:",
            "rehastim:/dev/x",
        ] {
            assert_eq!(bad.parse::<DeviceSpec>(), Err(BadDeviceSpec(bad.into())));
        }
    }

    #[test]
    fn the_text_round_trips_through_display_and_serde() {
        #[derive(serde::Serialize, serde::Deserialize)]
        struct T {
            d: DeviceSpec,
        }
        for text in [
            "sim",
            "sim:stroke-1",
            "sim:subjects/me.toml",
            "serial:/dev/ttyUSB0",
            "rehastim2:/dev/ttyUSB0",
            "rehamove:COM3",
        ] {
            let d: DeviceSpec = text.parse().unwrap();
            assert_eq!(d.to_string(), text);
            assert_eq!(d, text);
            let toml_text = format!("d = \"{text}\"\n");
            let t: T = toml::from_str(&toml_text).unwrap();
            assert_eq!(t.d, d);
            assert_eq!(toml::to_string(&t).unwrap(), toml_text);
        }
        let e = toml::from_str::<T>("d = \"usb:x\"").err().unwrap();
        assert!(e.message().contains("bad device 'usb:x'"), "{e}");
    }
}
