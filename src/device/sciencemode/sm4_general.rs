//! The ScienceMode 4 general layer beside the mid level: who the device is
//! (GetDeviceId, GetExtendedVersion), what it is doing (GetStimStatus), Reset, and the
//! packets the device sends on its own (GeneralError, UnknownCommand). The payloads are
//! the ones the device sends after its result byte (docs/STIMULATORS.md); the requests
//! have none.

use std::fmt;

/// The device id is ten ASCII characters.
pub const DEVICE_ID_LEN: usize = 10;

/// What the stimulation part of the device is doing (GetStimStatus).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StimStatus {
    Uninitialised,
    LowLevelInitialised,
    MidLevelInitialised,
    MidLevelRunning,
    Unknown(u8),
}

impl StimStatus {
    pub fn from_byte(b: u8) -> Self {
        match b {
            0 => StimStatus::Uninitialised,
            1 => StimStatus::LowLevelInitialised,
            2 => StimStatus::MidLevelInitialised,
            3 => StimStatus::MidLevelRunning,
            x => StimStatus::Unknown(x),
        }
    }

    pub fn byte(self) -> u8 {
        match self {
            StimStatus::Uninitialised => 0,
            StimStatus::LowLevelInitialised => 1,
            StimStatus::MidLevelInitialised => 2,
            StimStatus::MidLevelRunning => 3,
            StimStatus::Unknown(x) => x,
        }
    }

    /// How the record and the log name it.
    pub fn describe(self) -> String {
        match self {
            StimStatus::Uninitialised => "no level initialised".into(),
            StimStatus::LowLevelInitialised => "low level initialised".into(),
            StimStatus::MidLevelInitialised => "mid level initialised".into(),
            StimStatus::MidLevelRunning => "mid level running".into(),
            StimStatus::Unknown(x) => format!("unknown stim status {x}"),
        }
    }
}

/// The high-voltage byte of GetStimStatus: a level, not a flag (0 default, 1 off,
/// 2–6 = 30, 60, 90, 120, 150 V).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HighVoltage(pub u8);

impl HighVoltage {
    pub const DEFAULT: HighVoltage = HighVoltage(0);
    pub const OFF: HighVoltage = HighVoltage(1);
    pub const V150: HighVoltage = HighVoltage(6);

    pub fn is_on(self) -> bool {
        (2..=6).contains(&self.0)
    }

    pub fn describe(self) -> String {
        match self.0 {
            0 => "high voltage default".into(),
            1 => "high voltage off".into(),
            v @ 2..=6 => format!("high voltage {} V", 30 * (v as u32 - 1)),
            v => format!("high voltage level {v}"),
        }
    }
}

/// GetStimStatus_Ack: result, status, high-voltage level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StimStatusReply {
    pub result: u8,
    pub status: StimStatus,
    pub high_voltage: HighVoltage,
}

impl StimStatusReply {
    pub fn payload(&self) -> Vec<u8> {
        vec![self.result, self.status.byte(), self.high_voltage.0]
    }

    pub fn parse(p: &[u8]) -> Option<Self> {
        match p {
            [result, status, hv, ..] => Some(Self {
                result: *result,
                status: StimStatus::from_byte(*status),
                high_voltage: HighVoltage(*hv),
            }),
            _ => None,
        }
    }
}

/// A major.minor.revision version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Version {
    pub major: u8,
    pub minor: u8,
    pub revision: u8,
}

impl Version {
    pub const fn new(major: u8, minor: u8, revision: u8) -> Self {
        Self {
            major,
            minor,
            revision,
        }
    }
}

impl fmt::Display for Version {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.revision)
    }
}

/// GetExtendedVersion_Ack: result, firmware x.y.z, ScienceMode x.y.z, the firmware
/// hash (4 bytes, most significant first), its type (1 git, 2 ELF MD5, 3 ELF SHA-256)
/// and whether it is valid (1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExtendedVersion {
    pub result: u8,
    pub firmware: Version,
    pub sciencemode: Version,
    pub hash: u32,
    pub hash_type: u8,
    pub hash_valid: bool,
}

impl ExtendedVersion {
    pub fn payload(&self) -> Vec<u8> {
        let f = self.firmware;
        let s = self.sciencemode;
        let mut out = vec![
            self.result,
            f.major,
            f.minor,
            f.revision,
            s.major,
            s.minor,
            s.revision,
        ];
        out.extend(self.hash.to_be_bytes());
        out.push(self.hash_type);
        out.push(self.hash_valid as u8);
        out
    }

    pub fn parse(p: &[u8]) -> Option<Self> {
        if p.len() < 13 {
            return None;
        }
        Some(Self {
            result: p[0],
            firmware: Version::new(p[1], p[2], p[3]),
            sciencemode: Version::new(p[4], p[5], p[6]),
            hash: u32::from_be_bytes([p[7], p[8], p[9], p[10]]),
            hash_type: p[11],
            hash_valid: p[12] == 1,
        })
    }
}

/// GetDeviceId_Ack payload: result, then the id in exactly ten bytes (cut or padded
/// with NUL).
pub fn device_id_payload(result: u8, id: &str) -> Vec<u8> {
    let mut out = vec![result];
    let mut bytes: Vec<u8> = id.bytes().take(DEVICE_ID_LEN).collect();
    bytes.resize(DEVICE_ID_LEN, 0);
    out.extend(bytes);
    out
}

/// (result, id) of a GetDeviceId_Ack; the id without trailing NULs or blanks, any
/// non-printable byte shown as '?'.
pub fn parse_device_id(p: &[u8]) -> Option<(u8, String)> {
    let (&result, rest) = p.split_first()?;
    if rest.len() < DEVICE_ID_LEN {
        return None;
    }
    let id: String = rest[..DEVICE_ID_LEN]
        .iter()
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                b as char
            } else if b == 0 {
                ' '
            } else {
                '?'
            }
        })
        .collect();
    Some((result, id.trim_end().to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payloads_round_trip_and_read_like_the_c_library() {
        let v = ExtendedVersion {
            result: 0,
            firmware: Version::new(1, 2, 3),
            sciencemode: Version::new(4, 0, 1),
            hash: 0x0000_3039,
            hash_type: 1,
            hash_valid: true,
        };
        let p = v.payload();
        assert_eq!(p, vec![0, 1, 2, 3, 4, 0, 1, 0, 0, 0x30, 0x39, 1, 1]);
        assert_eq!(ExtendedVersion::parse(&p), Some(v));
        assert_eq!(ExtendedVersion::parse(&p[..12]), None);

        let s = StimStatusReply {
            result: 0,
            status: StimStatus::MidLevelRunning,
            high_voltage: HighVoltage::V150,
        };
        assert_eq!(s.payload(), vec![0, 3, 6]);
        assert_eq!(StimStatusReply::parse(&s.payload()), Some(s));
        assert!(HighVoltage::V150.is_on() && HighVoltage(2).is_on());
        assert!(!HighVoltage::OFF.is_on() && !HighVoltage::DEFAULT.is_on());
        assert_eq!(HighVoltage(3).describe(), "high voltage 60 V");

        let id = device_id_payload(0, "P24-0042");
        assert_eq!(id.len(), 11);
        assert_eq!(parse_device_id(&id), Some((0, "P24-0042".to_string())));
        assert_eq!(parse_device_id(&id[..10]), None);
        let long = device_id_payload(0, "ABCDEFGHIJKLMN");
        assert_eq!(parse_device_id(&long), Some((0, "ABCDEFGHIJ".to_string())));
    }
}
