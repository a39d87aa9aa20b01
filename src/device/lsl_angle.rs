//! The elbow angle from a Lab Streaming Layer stream (an IMU or motion-capture system
//! publishes one): `lsl:STREAM_NAME[:CHANNEL]` (docs/FORMATS.md). CHANNEL is a channel
//! label or a number from 1 (default 1); the channel's unit is degrees unless the stream
//! declares radians.
//!
//! Every sample keeps the source's own timestamp as the sensor clock and its value as
//! sent, so the session's sensor checks (docs/SAFETY.md) judge them as they judge the
//! serial goniometer: silence, a clock stuck or running backwards, values not finite,
//! a frozen angle. The latency (local LSL clock at arrival minus the sample's timestamp
//! moved onto the local clock) is measured for every sample.

use super::{AngleSample, AngleSensor, DeviceError, DeviceFault};
use labstream::{Buffer, Inlet, Query, StreamInfo};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// How long opening waits for the stream to answer.
pub const RESOLVE_TIMEOUT: Duration = Duration::from_secs(5);
/// Samples kept between two drains (10 s at 100 Hz); older ones are dropped.
const MAX_BUFFERED: usize = 1000;

/// Which stream and channel: parsed from `lsl:NAME[:CHANNEL]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LslAngleSpec {
    pub stream: String,
    pub channel: ChannelRef,
}

/// A channel by its number (from 1) or its label.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChannelRef {
    Number(usize),
    Label(String),
}

impl LslAngleSpec {
    pub fn parse(spec: &str) -> Result<Self, String> {
        let rest = spec
            .strip_prefix("lsl:")
            .ok_or_else(|| format!("'{spec}': expected lsl:STREAM_NAME[:CHANNEL]"))?;
        let (stream, channel) = match rest.rsplit_once(':') {
            Some((s, c)) => (s, c),
            None => (rest, "1"),
        };
        if stream.is_empty() {
            return Err(format!(
                "'{spec}': no stream name (lsl:STREAM_NAME[:CHANNEL])"
            ));
        }
        let channel = match channel.parse::<usize>() {
            Ok(0) => return Err(format!("'{spec}': channels are numbered from 1")),
            Ok(n) => ChannelRef::Number(n),
            Err(_) if !channel.is_empty() => ChannelRef::Label(channel.to_string()),
            Err(_) => return Err(format!("'{spec}': empty channel")),
        };
        Ok(Self {
            stream: stream.to_string(),
            channel,
        })
    }

    /// The channel's index (from 0) in `info`, and the factor to radians.
    fn locate(&self, info: &StreamInfo) -> Result<(usize, f64), String> {
        let channels = info.channels();
        let index = match &self.channel {
            ChannelRef::Number(n) if *n <= channels.len() => n - 1,
            ChannelRef::Number(n) => {
                return Err(format!(
                    "LSL stream '{}' has {} channel(s), not {n}",
                    self.stream,
                    channels.len()
                ));
            }
            ChannelRef::Label(l) => {
                channels.iter().position(|c| &c.label == l).ok_or_else(|| {
                    let labels: Vec<&str> = channels.iter().map(|c| c.label.as_str()).collect();
                    format!(
                        "LSL stream '{}' has no channel '{l}' (channels: {})",
                        self.stream,
                        labels.join(", ")
                    )
                })?
            }
        };
        let unit = channels[index].unit.trim().to_ascii_lowercase();
        let to_rad = match unit.as_str() {
            "" | "deg" | "degree" | "degrees" | "°" => 1f64.to_radians(),
            "rad" | "radian" | "radians" => 1.0,
            other => {
                return Err(format!(
                    "LSL stream '{}' channel {} is in '{other}', not an angle (degrees or radians)",
                    self.stream,
                    index + 1
                ));
            }
        };
        Ok((index, to_rad))
    }
}

/// Arrival latency of the stream's samples (ms).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Latency {
    pub samples: u64,
    pub last_ms: f64,
    pub mean_ms: f64,
    pub max_ms: f64,
}

impl Latency {
    fn add(&mut self, ms: f64) {
        self.samples += 1;
        self.last_ms = ms;
        self.mean_ms += (ms - self.mean_ms) / self.samples as f64;
        self.max_ms = self.max_ms.max(ms);
    }
}

#[derive(Default)]
struct Shared {
    samples: Mutex<VecDeque<AngleSample>>,
    latency: Mutex<Latency>,
    lost: Mutex<Option<String>>,
    quit: AtomicBool,
}

/// An LSL inlet as an [`AngleSensor`].
pub struct LslAngleSensor {
    name: String,
    shared: Arc<Shared>,
    reader: Option<JoinHandle<()>>,
}

impl LslAngleSensor {
    /// Find the stream, check the channel, and start reading.
    pub fn open_spec(spec: &str) -> Result<Self, DeviceError> {
        let s = LslAngleSpec::parse(spec).map_err(DeviceError::Protocol)?;
        let io = |e: labstream::Error| DeviceError::Protocol(format!("{spec}: {e}"));
        let found = labstream::resolve_first(&Query::name(&s.stream), RESOLVE_TIMEOUT)
            .map_err(io)?
            .ok_or_else(|| {
                DeviceError::Timeout(format!(
                    "no LSL stream named '{}' answered within {} s",
                    s.stream,
                    RESOLVE_TIMEOUT.as_secs()
                ))
            })?;
        if found.format() == labstream::Format::String {
            return Err(DeviceError::Protocol(format!(
                "LSL stream '{}' carries text, not angles",
                s.stream
            )));
        }
        let mut inlet = Inlet::builder(&found)
            .buffer(Buffer::Seconds(10.0))
            .recover(false)
            .open(RESOLVE_TIMEOUT)
            .map_err(io)?;
        // The full description (channel labels and units) is the source's own answer.
        let full = found.fetch(RESOLVE_TIMEOUT).map_err(io)?;
        let (channel, to_rad) = s.locate(&full).map_err(DeviceError::Protocol)?;
        let name = format!("{spec} ({})", found.hostname());
        let shared = Arc::new(Shared::default());
        let sh = shared.clone();
        let reader = std::thread::Builder::new()
            .name("lsl-angle".into())
            .spawn(move || read(&mut inlet, channel, to_rad, &sh))
            .map_err(DeviceError::Io)?;
        Ok(Self {
            name,
            shared,
            reader: Some(reader),
        })
    }

    /// Arrival latency so far.
    pub fn latency(&self) -> Latency {
        *lock(&self.shared.latency)
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn read(inlet: &mut Inlet, channel: usize, to_rad: f64, sh: &Shared) {
    while !sh.quit.load(Ordering::SeqCst) {
        match inlet.pull::<f64>(Duration::from_millis(5)) {
            Ok(Some((ts, values))) => {
                let now = labstream::clock();
                let offset = inlet.time_correction().unwrap_or(0.0);
                lock(&sh.latency).add((now - (ts + offset)) * 1000.0);
                let mut q = lock(&sh.samples);
                if q.len() >= MAX_BUFFERED {
                    q.pop_front();
                }
                q.push_back(AngleSample {
                    t_s: ts,
                    angle_rad: values.get(channel).copied().unwrap_or(f64::NAN) * to_rad,
                });
            }
            Ok(None) | Err(labstream::Error::Timeout) => {}
            Err(e) => {
                *lock(&sh.lost) = Some(e.to_string());
                return;
            }
        }
    }
}

impl AngleSensor for LslAngleSensor {
    fn drain(&mut self) -> Result<Vec<AngleSample>, DeviceError> {
        let v: Vec<AngleSample> = lock(&self.shared.samples).drain(..).collect();
        if v.is_empty()
            && let Some(why) = lock(&self.shared.lost).clone()
        {
            return Err(DeviceError::Fault(DeviceFault::Disconnected(format!(
                "{}: LSL stream lost ({why})",
                self.name
            ))));
        }
        Ok(v)
    }

    fn describe(&self) -> String {
        self.name.clone()
    }

    fn latency(&self) -> Option<Latency> {
        Some(LslAngleSensor::latency(self))
    }
}

impl Drop for LslAngleSensor {
    fn drop(&mut self) {
        self.shared.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.reader.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_name_a_stream_and_a_channel() {
        let p = |s: &str| LslAngleSpec::parse(s);
        assert_eq!(
            p("lsl:Vicon").unwrap(),
            LslAngleSpec {
                stream: "Vicon".into(),
                channel: ChannelRef::Number(1)
            }
        );
        assert_eq!(p("lsl:imu:3").unwrap().channel, ChannelRef::Number(3));
        assert_eq!(
            p("lsl:imu:elbow").unwrap().channel,
            ChannelRef::Label("elbow".into())
        );
        for bad in ["lsl:", "lsl::2", "lsl:imu:0", "lsl:imu:", "serial:/dev/x"] {
            assert!(p(bad).is_err(), "{bad}");
        }
    }
}
