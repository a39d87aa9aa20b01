//! The simulated subject as a device: placeholder, filled by the session engine work.
