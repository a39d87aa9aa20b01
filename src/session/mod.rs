//! The session: workflow steps (zeroing, electrode check, ILC session), the real-time
//! loop, the safety supervisor, events and records (SPEC §5).

pub mod electrode_check;
pub mod events;
pub mod record;
pub mod zeroing;

pub use events::{SessionEvent, StopCause};
