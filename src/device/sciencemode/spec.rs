//! A ScienceMode device spec (`rehastim2:PATH`, `rehamove:PATH`) and opening it. The
//! profile's current / frequency / channel are checked and resolved in
//! `crate::profile::stimulation`.

use super::{Protocol, StimParams};

/// The protocol a device spec names (`rehastim2:PATH`, `rehamove:PATH`), if any.
pub fn protocol_of(spec: &str) -> Option<(Protocol, &str)> {
    let (kind, path) = spec.split_once(':')?;
    if path.is_empty() {
        return None;
    }
    match kind {
        "rehastim2" => Some((Protocol::ScienceMode2, path)),
        "rehamove" => Some((Protocol::ScienceMode4, path)),
        _ => None,
    }
}

/// An opened stimulator and the goniometer stream it needs.
pub type OpenedDevice = (
    Box<dyn crate::device::Stimulator>,
    Box<dyn crate::device::AngleSensor>,
);

/// A ScienceMode stimulator to open: which protocol, its port, its parameters (set
/// by the caller from the command line or the profile before opening).
#[derive(Debug, Clone, PartialEq)]
pub struct ScienceModeSpec {
    pub protocol: Protocol,
    pub path: String,
    pub stim: Option<StimParams>,
}

impl ScienceModeSpec {
    pub fn parse(spec: &str) -> Option<Self> {
        protocol_of(spec).map(|(protocol, path)| Self {
            protocol,
            path: path.to_string(),
            stim: None,
        })
    }

    /// `rehastim2:PATH` / `rehamove:PATH`.
    pub fn name(&self) -> String {
        match self.protocol {
            Protocol::ScienceMode2 => format!("rehastim2:{}", self.path),
            Protocol::ScienceMode4 => format!("rehamove:{}", self.path),
        }
    }

    /// Open the stimulator and the separate goniometer stream it needs.
    pub fn open(
        &self,
        angle: Option<&crate::device::AngleSpec>,
    ) -> Result<OpenedDevice, crate::device::DeviceError> {
        let stim = self.stim.ok_or_else(|| {
            crate::device::DeviceError::Protocol(format!(
                "{} needs a current (--current-ma MA or the profile's stimulation.current_ma)",
                self.name()
            ))
        })?;
        let angle = angle.ok_or_else(|| {
            crate::device::DeviceError::Protocol(format!(
                "{} has no goniometer: give the angle stream with --angle serial:PATH or lsl:STREAM (profile: device.angle)",
                self.name()
            ))
        })?;
        let sensor = crate::device::open_angle_sensor(angle)?;
        let s: Box<dyn crate::device::Stimulator> = match self.protocol {
            Protocol::ScienceMode2 => {
                Box::new(super::sm2_driver::RehaStim2::open(&self.path, stim)?)
            }
            Protocol::ScienceMode4 => {
                Box::new(super::sm4_driver::RehaMove3::open(&self.path, stim)?)
            }
        };
        Ok((s, sensor))
    }

    /// The parameters as record metadata.
    pub fn record_table(&self) -> toml::Table {
        let mut t = toml::Table::new();
        t.insert("device".into(), self.protocol.device_name().into());
        if let Some(s) = self.stim {
            t.insert("current_ma".into(), s.current_ma.into());
            t.insert("frequency_hz".into(), s.frequency_hz.into());
            t.insert("channel".into(), i64::from(s.channel).into());
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_specs() {
        assert_eq!(
            protocol_of("rehastim2:/dev/x"),
            Some((Protocol::ScienceMode2, "/dev/x"))
        );
        assert_eq!(
            protocol_of("rehamove:/dev/x"),
            Some((Protocol::ScienceMode4, "/dev/x"))
        );
        assert_eq!(protocol_of("rehamove:"), None);
        assert_eq!(protocol_of("rehastim:/dev/x"), None);
    }
}
