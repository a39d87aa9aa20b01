//! Devices: the stimulator and the angle sensor (docs/DESIGN.md).
//!
//! The session engine, zeroing and the electrode check talk only to these traits, so
//! they run unchanged on the simulated subject ([`sim`]) and on real hardware: the
//! fes-ilc board over FSP/1 ([`fsp`]), HASOMED stimulators over ScienceMode
//! ([`sciencemode`]), goniometers on their own stream ([`goniometer_stream`],
//! [`lsl_angle`]); every serial device's port is opened and read by [`ports`]. Time is a device concern too ([`Clock`]): the
//! simulated subject advances as fast as the CPU allows, hardware in real time.

use std::sync::Arc;
use std::time::Duration;

pub mod angle_spec;
pub mod clock;
pub mod emulator;
pub mod fsp;
pub mod goniometer_stream;
pub mod lsl_angle;
pub mod ports;
pub mod sciencemode;
pub mod sim;
pub mod spec;

pub use angle_spec::AngleSpec;
pub use sim::{SimAngleSensor, SimClock, SimRig, SimStimulator};
pub use spec::{DeviceSpec, Devices, open_devices};

/// What a stimulator reports about itself after the handshake (FSP/1 INFO).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DeviceInfo {
    pub protocol: u8,
    pub n_channels: u8,
    pub hard_max_pw_us: u16,
    pub pulse_hz: u8,
    pub firmware: String,
    /// What the device said about itself, for the record (`device_id`, `firmware`, …;
    /// "unknown" where it would not say).
    #[serde(default)]
    pub identity: Vec<(String, String)>,
    /// What connecting found and did that the operator should know (a stimulation
    /// left running by an earlier session and stopped, a device that kept its id).
    #[serde(default)]
    pub notes: Vec<String>,
    /// Connecting found a stimulation an earlier session left on and stopped it: the
    /// arm may still be moving.
    #[serde(default)]
    pub stopped_left_over: bool,
}

/// Output state of a stimulator as the operator sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum OutputState {
    Idle,
    Armed,
    /// Stopped by a fault (watchdog, button, over-limit …) until the next arm.
    Faulted,
}

/// Faults a device reports (FSP/1 FAULT codes) or the host detects.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum DeviceFault {
    Watchdog {
        detail: u16,
    },
    BadFrames {
        count: u16,
    },
    StopButton,
    OverLimit {
        requested_us: u16,
    },
    /// Too many acknowledgements missing in a row.
    LostAcks {
        in_a_row: u32,
    },
    /// The port went away (device unplugged, emulator closed).
    Disconnected(String),
    /// An ACK reports a pulse width other than the one commanded (after the board's
    /// clamping and latching rules, docs/PROTOCOL.md).
    AppliedMismatch {
        commanded_us: u16,
        applied_us: u16,
    },
    /// An ACK reports a board state other than the one the host expects.
    StateMismatch {
        state: u8,
        expected: String,
    },
    /// The host sent nothing for longer than the board's watchdog while armed (it was
    /// suspended or starved): only STOP is sent after such a stall.
    HostStalled {
        stalled_ms: u32,
        watchdog_ms: u16,
    },
    Other(String),
}

impl std::fmt::Display for DeviceFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DeviceFault::Watchdog { detail } => write!(f, "device watchdog expired ({detail} ms)"),
            DeviceFault::BadFrames { count } => write!(f, "device dropped {count} corrupt frames"),
            DeviceFault::StopButton => write!(f, "hardware stop button pressed"),
            DeviceFault::OverLimit { requested_us } => {
                write!(
                    f,
                    "request over the armed limit ({requested_us} µs), clamped"
                )
            }
            DeviceFault::LostAcks { in_a_row } => {
                write!(f, "{in_a_row} acknowledgements lost in a row")
            }
            DeviceFault::Disconnected(why) => write!(f, "device disconnected: {why}"),
            DeviceFault::AppliedMismatch {
                commanded_us,
                applied_us,
            } => write!(
                f,
                "board reports {applied_us} µs applied but {commanded_us} µs was commanded"
            ),
            DeviceFault::StateMismatch { state, expected } => {
                let name = match *state {
                    0 => "idle",
                    1 => "armed",
                    2 => "stopped by a fault",
                    _ => "unknown",
                };
                write!(
                    f,
                    "board reports state {state} ({name}) but the host expects it {expected}"
                )
            }
            DeviceFault::HostStalled {
                stalled_ms,
                watchdog_ms,
            } => write!(
                f,
                "host stalled for {stalled_ms} ms while armed (board watchdog {watchdog_ms} ms): only STOP sent"
            ),
            DeviceFault::Other(why) => write!(f, "device fault: {why}"),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    #[error("device I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("{0}")]
    Fault(DeviceFault),
    #[error("protocol: {0}")]
    Protocol(String),
    #[error("device timed out: {0}")]
    Timeout(String),
}

/// Limits the host arms the stimulator with (docs/SAFETY.md, FSP/1 ARM).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArmSettings {
    pub max_pw_us: u16,
    pub watchdog_ms: u16,
}

/// A cloneable, thread-safe way to stop stimulation *now*, bypassing the control
/// loop's queue: the emergency-stop key, signal handlers, the panic hook and drop
/// guards all hold one. Calling it must never block for long and never panic.
pub type StopHandle = Arc<dyn Fn() + Send + Sync>;

/// A stimulator (one channel is used: the biceps).
pub trait Stimulator: Send {
    /// Handshake (FSP/1 HELLO/INFO).
    fn connect(&mut self) -> Result<DeviceInfo, DeviceError>;
    /// Arm with the profile's limits; output stays zero until `set_pulse_width`.
    fn arm(&mut self, settings: ArmSettings) -> Result<(), DeviceError>;
    /// Command the pulse width for the next sample period; called every tick while armed.
    fn set_pulse_width(&mut self, pw_us: u16) -> Result<(), DeviceError>;
    /// Keep the link alive while idle (FSP/1 PING).
    fn keep_alive(&mut self) -> Result<(), DeviceError>;
    /// Stop output and disarm. Always obeyed.
    fn stop(&mut self) -> Result<(), DeviceError>;
    /// Pulse width the device reports as applied (last ACK), in µs.
    fn applied_pw_us(&self) -> u16;
    fn output_state(&self) -> OutputState;
    /// A fault reported since the last call, if any.
    fn take_fault(&mut self) -> Option<DeviceFault>;
    /// A handle that stops output from any thread.
    fn stop_handle(&self) -> StopHandle;
    /// Short human description ("sim:stroke-1", "serial:/dev/ttyUSB0").
    fn describe(&self) -> String;
    /// Whether a device watchdog cuts the output when the host falls silent. A real
    /// board's commands go stale after its watchdog, so the control loop stops when it
    /// falls that far behind; a simulated subject has none, so the loop allows the
    /// longer `limits::SIM_STALL_LIMIT_MS` (docs/SAFETY.md).
    fn has_watchdog(&self) -> bool {
        true
    }
    /// The target the person is shown from now on, to follow with their own effort:
    /// `desired[k]` (zeroed angle, rad) is asked for `(k + 1)` samples from now; `None`
    /// when nothing is shown. A stimulator ignores it (the operator's screen shows the
    /// target); the simulated subject's voluntary effort follows it (docs/SUBJECT.md).
    fn show_target(&mut self, _desired: Option<Arc<Vec<f64>>>) {}
}

/// One goniometer sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AngleSample {
    /// Sensor's own clock, seconds.
    pub t_s: f64,
    /// Raw measured angle, radians, before the profile's zero offset is removed.
    pub angle_rad: f64,
}

/// An elbow angle sensor sampled at 100 Hz.
pub trait AngleSensor: Send {
    /// All samples that arrived since the last call (oldest first); empty if none.
    fn drain(&mut self) -> Result<Vec<AngleSample>, DeviceError>;
    fn describe(&self) -> String;
    /// How late samples arrive, for a sensor on a network stream (`lsl:`).
    fn latency(&self) -> Option<lsl_angle::Latency> {
        None
    }
}

/// A separate angle sensor from its spec: `serial:PATH[,BAUD]` (a goniometer on its own
/// serial link) or `lsl:STREAM_NAME[:CHANNEL]` (a Lab Streaming Layer stream).
pub fn open_angle_sensor(spec: &AngleSpec) -> Result<Box<dyn AngleSensor>, DeviceError> {
    Ok(match spec.serial() {
        Some((path, baud)) => Box::new(goniometer_stream::GoniometerStream::open(path, baud)?),
        None => Box::new(lsl_angle::LslAngleSensor::open_spec(&spec.to_string())?),
    })
}

/// The session's notion of time: simulated subjects advance instantly, hardware in
/// real time. `wait_until` returns when time `t` (since session start) has come.
pub trait Clock: Send {
    fn now(&self) -> Duration;
    fn wait_until(&mut self, t: Duration);
    /// How far the loop is behind `deadline` in real time (zero when on time). A clock
    /// that is not paced by real time (the fast simulation) is never late.
    fn late_by(&self, deadline: Duration) -> Duration {
        self.now().saturating_sub(deadline)
    }
}
