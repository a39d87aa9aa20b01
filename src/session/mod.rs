//! The session: workflow steps (zeroing, electrode check, ILC session), the real-time
//! loop, the safety supervisor, events and records (SPEC §5).

pub mod events;

pub use events::{SessionEvent, StopCause};
