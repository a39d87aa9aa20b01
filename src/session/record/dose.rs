//! The stimulation a session delivered (docs/FORMATS.md, "Dose"): pulses, time with the
//! output on, pulse widths and, where the stimulator sets a current, the charge.
//!
//! Every 10 ms sample holds its pulse width for one sample period, in which the
//! stimulator sends `pulse_hz × Ts` pulses (0.4 at 40 Hz). The calibration trial counts:
//! the person received it.

use super::format::{RecordConfig, SampleRow};
use crate::signal::TS_S;
use serde::{Deserialize, Serialize};

/// Pulse rate of stimulators that do not say (the simulated subject, FSP/1 boards).
pub const DEFAULT_PULSE_HZ: f64 = 40.0;

/// A session's dose, as `summary.json` keeps it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Dose {
    /// Pulses delivered with a non-zero width.
    pub pulses: u64,
    /// Time with a non-zero output (s).
    pub stimulation_s: f64,
    /// Mean width of the pulses delivered (µs); 0 without any.
    pub mean_pulse_width_us: f64,
    /// Widest pulse delivered (µs).
    pub max_pulse_width_us: f64,
    /// Pulse rate the counts assume (Hz).
    pub pulse_hz: f64,
    /// Pulse amplitude (mA), where the stimulator sets one (RehaStim2, RehaMove3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current_ma: Option<f64>,
    /// Phases per pulse carrying that current (2: biphasic).
    pub phases: u8,
    /// Charge delivered (µC) = Σ width × current × phases; only where the current is known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub charge_uc: Option<f64>,
}

/// What a session's stimulator delivers per pulse: read from the record's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PulseSettings {
    pub pulse_hz: f64,
    pub current_ma: Option<f64>,
    pub phases: u8,
}

impl PulseSettings {
    /// A ScienceMode stimulator's current and frequency (`[extra.stimulation]`), else
    /// the pulse rate the device reported (`extra.pulse_hz`), else [`DEFAULT_PULSE_HZ`].
    /// Both ScienceMode stimulators send biphasic pulses.
    pub fn of(config: &RecordConfig) -> Self {
        let stim = config.extra.get("stimulation").and_then(|v| v.as_table());
        let number = |v: &toml::Value| v.as_float().or(v.as_integer().map(|i| i as f64));
        let current_ma = stim.and_then(|t| t.get("current_ma")).and_then(number);
        let pulse_hz = stim
            .and_then(|t| t.get("frequency_hz"))
            .or(config.extra.get("pulse_hz"))
            .and_then(number)
            .filter(|f| *f > 0.0)
            .unwrap_or(DEFAULT_PULSE_HZ);
        Self {
            pulse_hz,
            current_ma,
            phases: if current_ma.is_some() { 2 } else { 1 },
        }
    }
}

/// Adds up the dose sample by sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DoseCounter {
    settings: PulseSettings,
    on_samples: u64,
    width_sum_us: f64,
    max_us: f64,
}

impl DoseCounter {
    pub fn new(settings: PulseSettings) -> Self {
        Self {
            settings,
            on_samples: 0,
            width_sum_us: 0.0,
            max_us: 0.0,
        }
    }

    /// One sample period at `pulse_width_us` (0: output off).
    pub fn add(&mut self, pulse_width_us: f64) {
        if pulse_width_us.is_finite() && pulse_width_us > 0.0 {
            self.on_samples += 1;
            self.width_sum_us += pulse_width_us;
            self.max_us = self.max_us.max(pulse_width_us);
        }
    }

    pub fn dose(&self) -> Dose {
        let s = self.settings;
        let pulses_per_sample = s.pulse_hz * TS_S;
        let pulses = self.on_samples as f64 * pulses_per_sample;
        Dose {
            pulses: pulses.round() as u64,
            // n / 100 rather than n × 0.01: 57.3 s, not 57.300000000000004.
            stimulation_s: self.on_samples as f64 / (1.0 / TS_S).round(),
            mean_pulse_width_us: if self.on_samples == 0 {
                0.0
            } else {
                self.width_sum_us / self.on_samples as f64
            },
            max_pulse_width_us: self.max_us,
            pulse_hz: s.pulse_hz,
            current_ma: s.current_ma,
            phases: s.phases,
            // µs × mA = nC.
            charge_uc: s.current_ma.map(|ma| {
                self.width_sum_us * pulses_per_sample * ma * f64::from(s.phases) / 1000.0
            }),
        }
    }
}

/// The dose of recorded samples (for records written before `summary.json` kept it, and
/// for an interrupted session whose summary lags its samples).
pub fn dose_of_samples<'a>(
    config: &RecordConfig,
    samples: impl IntoIterator<Item = &'a SampleRow>,
) -> Dose {
    let mut c = DoseCounter::new(PulseSettings::of(config));
    for s in samples {
        c.add(s.pulse_width_us);
    }
    c.dose()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(extra: &str) -> RecordConfig {
        let mut c = RecordConfig::from_profile(
            &crate::profile::Profile::new_sim("S-1", "stroke-1", crate::profile::ArmSide::Left)
                .unwrap(),
        );
        c.extra = toml::from_str(extra).unwrap();
        c
    }

    #[test]
    fn biphasic_charge_counts_both_phases() {
        // RehaStim2 at 25 Hz, 20 mA: 4 s at 200 µs = 100 pulses × 200 µs × 20 mA × 2.
        let c = config("[stimulation]\ncurrent_ma = 20.0\nfrequency_hz = 25.0\nchannel = 1\n");
        let mut d = DoseCounter::new(PulseSettings::of(&c));
        for _ in 0..400 {
            d.add(200.0);
        }
        for _ in 0..100 {
            d.add(0.0);
        }
        let d = d.dose();
        assert_eq!(d.pulses, 100);
        assert!((d.stimulation_s - 4.0).abs() < 1e-9);
        assert_eq!(d.phases, 2);
        let hand = 100.0 * 200.0 * 20.0 * 2.0 / 1000.0;
        assert!((d.charge_uc.unwrap() - hand).abs() < 1e-9, "{d:?}");
    }

    #[test]
    fn without_a_current_there_is_no_charge() {
        let c = config("pulse_hz = 50\n");
        let mut d = DoseCounter::new(PulseSettings::of(&c));
        d.add(100.0);
        d.add(300.0);
        d.add(f64::NAN);
        let d = d.dose();
        assert_eq!(d.pulse_hz, 50.0);
        assert_eq!(d.pulses, 1);
        assert_eq!(
            (d.mean_pulse_width_us, d.max_pulse_width_us),
            (200.0, 300.0)
        );
        assert_eq!(d.charge_uc, None);
    }
}
