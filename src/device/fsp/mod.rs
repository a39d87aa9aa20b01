//! FSP/1 — the fes-ilc stimulator protocol (docs/PROTOCOL.md), in layers: the frame
//! codec ([`codec`], re-exported here), the link state the reader thread keeps (ACK
//! tracking and checks, faults, ANGLE samples; `link`) and the host driver
//! ([`FspStimulator`], with the board's goniometer as [`FspAngleSensor`]). The port and
//! its reader thread are the shared ones of [`crate::device::ports`].

pub mod codec;
mod host;
mod link;

pub use codec::*;
pub use host::{FspAngleSensor, FspConfig, FspStimulator};
pub use link::{LinkStats, applied_matches};
