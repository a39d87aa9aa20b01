//! TODO: headless

pub mod emulate;
pub mod ports;
