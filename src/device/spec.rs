//! Which devices a session runs on (`--device`, a profile's `device.stimulator`) and
//! opening them: `sim[:SUBJECT]` (the simulated subject, default) or `serial:PATH` (an
//! FSP/1 stimulator, docs/PROTOCOL.md), optionally with a separate goniometer stream.

use super::clock::WallClock;
use super::serial::FspStimulator;
use super::{AngleSensor, Clock, DeviceError, SimRig, Stimulator};
use crate::plant::{SimConfig, SubjectParams};

/// The devices a session drives.
pub struct Devices {
    pub stimulator: Box<dyn Stimulator>,
    pub sensor: Box<dyn AngleSensor>,
    pub clock: Box<dyn Clock>,
}

/// Where a session runs (docs/FORMATS.md, "Device spec").
#[derive(Debug, Clone, PartialEq)]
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
    angle: Option<&str>,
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
        for bad in ["", "sim:", "serial:", "usb:x", "simulated"] {
            assert_eq!(bad.parse::<DeviceSpec>(), Err(BadDeviceSpec(bad.into())));
        }
    }
}
