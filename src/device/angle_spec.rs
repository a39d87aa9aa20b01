//! A separate angle sensor (`--angle`, a profile's `device.angle`): the one parser of
//! its text, `serial:PATH[,BAUD]` (a goniometer stream on its own serial link) or
//! `lsl:STREAM_NAME[:CHANNEL]` (a Lab Streaming Layer stream). A profile stores it typed
//! and writes it back as the same text.

use super::lsl_angle::LslAngleSpec;

/// A separate angle sensor.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum AngleSpec {
    /// A goniometer stream `serial:PATH[,BAUD]` (115 200 baud unless given).
    Serial { path: String, baud: Option<u32> },
    /// A Lab Streaming Layer stream `lsl:STREAM_NAME[:CHANNEL]` (a channel number from 1
    /// or a label; the first channel unless given).
    Lsl {
        stream: String,
        channel: Option<String>,
    },
}

/// The baud rate of a `serial:` goniometer stream without one.
pub const DEFAULT_BAUD: u32 = 115_200;

impl AngleSpec {
    /// The Lab Streaming Layer stream of an `lsl:` spec, its channel resolved.
    pub fn lsl(&self) -> Option<LslAngleSpec> {
        match self {
            AngleSpec::Lsl { .. } => LslAngleSpec::parse(&self.to_string()).ok(),
            AngleSpec::Serial { .. } => None,
        }
    }

    /// The port and baud rate of a `serial:` spec.
    pub fn serial(&self) -> Option<(&str, u32)> {
        match self {
            AngleSpec::Serial { path, baud } => Some((path, baud.unwrap_or(DEFAULT_BAUD))),
            AngleSpec::Lsl { .. } => None,
        }
    }
}

impl std::str::FromStr for AngleSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if let Some(rest) = s.strip_prefix("lsl:") {
            // The stream's own checks (a name, a channel from 1, …), then its parts as typed.
            LslAngleSpec::parse(s)?;
            let (stream, channel) = match rest.rsplit_once(':') {
                Some((st, ch)) => (st, Some(ch.to_string())),
                None => (rest, None),
            };
            return Ok(AngleSpec::Lsl {
                stream: stream.to_string(),
                channel,
            });
        }
        let expected = || {
            format!(
                "'{s}': expected serial:PATH[,BAUD] (a separate goniometer stream) or lsl:STREAM_NAME[:CHANNEL] (a Lab Streaming Layer stream)"
            )
        };
        let rest = s.strip_prefix("serial:").ok_or_else(expected)?;
        let (path, baud) = match rest.rsplit_once(',') {
            Some((p, b)) => (
                p,
                Some(
                    b.trim()
                        .parse::<u32>()
                        .ok()
                        .filter(|b| *b > 0)
                        .ok_or_else(|| format!("'{s}': bad baud rate '{b}'"))?,
                ),
            ),
            None => (rest, None),
        };
        if path.is_empty() {
            return Err(expected());
        }
        Ok(AngleSpec::Serial {
            path: path.to_string(),
            baud,
        })
    }
}

impl std::fmt::Display for AngleSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(&match self {
            AngleSpec::Serial { path, baud: None } => format!("serial:{path}"),
            AngleSpec::Serial {
                path,
                baud: Some(b),
            } => format!("serial:{path},{b}"),
            AngleSpec::Lsl {
                stream,
                channel: None,
            } => format!("lsl:{stream}"),
            AngleSpec::Lsl {
                stream,
                channel: Some(c),
            } => format!("lsl:{stream}:{c}"),
        })
    }
}

impl TryFrom<String> for AngleSpec {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<AngleSpec> for String {
    fn from(a: AngleSpec) -> String {
        a.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::AngleSpec;

    #[test]
    fn an_angle_spec_reads_and_writes_the_same_text() {
        for s in [
            "serial:/dev/ttyUSB1",
            "serial:/dev/ttyUSB1,9600",
            "lsl:imu",
            "lsl:imu:2",
            "lsl:imu:elbow",
        ] {
            assert_eq!(s.parse::<AngleSpec>().unwrap().to_string(), s);
        }
        for (bad, says) in [
            ("bogus", "expected serial:PATH[,BAUD]"),
            ("serial:", "expected serial:PATH[,BAUD]"),
            ("serial:/dev/x,fast", "bad baud rate 'fast'"),
            ("serial:/dev/x,0", "bad baud rate '0'"),
            ("lsl:", "no stream name"),
            ("lsl:imu:0", "numbered from 1"),
        ] {
            let e = bad.parse::<AngleSpec>().unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
