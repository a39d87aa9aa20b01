//! What a research lab's pipeline picks up by itself (docs/FORMATS.md): a running
//! session on the Lab Streaming Layer ([`lsl_out`]), and records exported as a BIDS
//! motion dataset ([`bids`]) or as MATLAB files ([`mat`]).

pub mod bids;
pub mod lsl_out;
pub mod mat;
