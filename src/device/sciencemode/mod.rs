//! HASOMED stimulators (docs/STIMULATORS.md), in layers: the serial link ([`link`]:
//! the shared port and reader thread, ack tracking), one host state machine
//! ([`host`]: arming, the armed maximum, updates, stop with retries, faults) with a
//! dialect per protocol — RehaStim2 over ScienceMode 2 ([`sm2_driver`]) and RehaMove3 /
//! P24 over ScienceMode 4 mid level ([`sm4_driver`]) — their frame codecs, and their
//! emulators for tests and `fes-ilc emulate` ([`emu`], `sm2_emulator`, `sm4_emulator`).
//!
//! Both stimulate with a current the operator sets (the profile's, mA) and the pulse
//! width the ILC chooses (µs, capped at [`MAX_PW_US`]); neither reads a goniometer,
//! so the angle comes from a separate stream (`--angle serial:PATH`).

pub mod emu;
pub mod host;
pub mod link;
pub mod sm2_codec;
pub mod sm2_driver;
pub mod sm2_emulator;
mod sm2_idle;
pub mod sm4_codec;
pub mod sm4_driver;
pub mod sm4_emulator;
pub mod sm4_general;
pub mod spec;

/// Longest pulse (phase) width either driver commands (RehaStim2: protocol maximum).
pub const MAX_PW_US: u16 = 500;
/// RehaStim2's current range (mA).
pub const SM2_MAX_CURRENT_MA: f64 = 130.0;
/// ScienceMode 4's point current range (mA).
pub const SM4_MAX_CURRENT_MA: f64 = 150.0;
/// Below this current a RehaMove3 cannot detect an electrode error.
pub const SM4_ELECTRODE_DETECT_MIN_MA: f64 = 15.0;
/// Pulse frequency range both devices accept here (Hz).
pub const FREQUENCY_RANGE_HZ: (f64, f64) = (1.0, 50.0);
/// Channels (1-based).
pub const MAX_CHANNEL: u8 = 8;

/// Which protocol a device speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    ScienceMode2,
    ScienceMode4,
}

impl Protocol {
    pub fn max_current_ma(self) -> f64 {
        match self {
            Protocol::ScienceMode2 => SM2_MAX_CURRENT_MA,
            Protocol::ScienceMode4 => SM4_MAX_CURRENT_MA,
        }
    }
    pub fn device_name(self) -> &'static str {
        match self {
            Protocol::ScienceMode2 => "RehaStim2",
            Protocol::ScienceMode4 => "RehaMove3",
        }
    }
}

/// The stimulation parameters these devices need besides the pulse width.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StimParams {
    /// Pulse amplitude (mA).
    pub current_ma: f64,
    pub frequency_hz: f64,
    /// 1-based channel.
    pub channel: u8,
}

impl Default for StimParams {
    fn default() -> Self {
        Self {
            current_ma: 20.0,
            frequency_hz: 40.0,
            channel: 1,
        }
    }
}

impl StimParams {
    /// Check against the device's hard limits (a message naming the field otherwise).
    pub fn validate(&self, protocol: Protocol) -> Result<(), (String, String)> {
        let max = protocol.max_current_ma();
        if !(self.current_ma.is_finite() && self.current_ma >= 0.0 && self.current_ma <= max) {
            return Err((
                "current_ma".into(),
                format!(
                    "{} mA is outside 0–{max} mA ({})",
                    self.current_ma,
                    protocol.device_name()
                ),
            ));
        }
        let (lo, hi) = FREQUENCY_RANGE_HZ;
        if !(self.frequency_hz.is_finite() && (lo..=hi).contains(&self.frequency_hz)) {
            return Err((
                "frequency_hz".into(),
                format!("{} Hz is outside {lo}–{hi} Hz", self.frequency_hz),
            ));
        }
        if !(1..=MAX_CHANNEL).contains(&self.channel) {
            return Err((
                "channel".into(),
                format!("channel {} is outside 1–{MAX_CHANNEL}", self.channel),
            ));
        }
        Ok(())
    }
}
