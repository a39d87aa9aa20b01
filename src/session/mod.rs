//! The session: workflow steps (zeroing, electrode check, ILC session), the real-time
//! loop, the safety supervisor, events and records (docs/DESIGN.md).

pub mod calibration;
pub mod config;
pub mod day_check;
pub mod electrode_check;
pub mod engine;
pub mod events;
pub mod fatigue;
pub mod output_chain;
pub mod overshoot;
pub mod probe;
pub mod record;
pub mod rest;
pub mod safety;
pub mod sensor_watch;
pub mod zeroing;

pub use engine::{Devices, SessionConfig, SessionEngine, SessionError, SessionOutcome};
pub use events::{EventSink, NullSink, SessionEvent, StopCause};
/// The writer lock and the take-over of a dead writer's record (its old path).
pub use record::lock as record_lock;
pub use safety::EmergencyStop;
