//! Sensor zeroing (docs/DESIGN.md): with the elbow fully extended and **no stimulation**, record
//! the goniometer for ≥ 2 s, reject the capture if the arm moved or the sensor rate is off,
//! and return the offset to subtract from every later reading.
//!
//! Zeroing takes no stimulator at all: nothing can be stimulated in this step (docs/SAFETY.md).

use crate::device::{AngleSample, AngleSensor, Clock, DeviceError};
use serde::{Deserialize, Serialize};
use std::time::{Duration, SystemTime};

/// Limits of a zeroing capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZeroingConfig {
    /// Capture length (s); at least 2 s.
    pub duration_s: f64,
    /// Largest peak-to-peak excursion (°) of the 100 ms moving average. Averaging removes
    /// most of the sensor noise (σ ≈ 0.3° raw → ≈ 0.1°), so this measures movement.
    pub max_spread_deg: f64,
    /// Largest standard deviation (°) of the raw samples (noise plus movement).
    pub max_std_deg: f64,
    /// Lowest acceptable sample rate (Hz).
    pub min_rate_hz: f64,
    /// Longest acceptable gap between two samples (ms).
    pub max_gap_ms: f64,
}

impl Default for ZeroingConfig {
    fn default() -> Self {
        Self {
            duration_s: 2.0,
            max_spread_deg: 1.5,
            max_std_deg: 1.0,
            min_rate_hz: 95.0,
            max_gap_ms: 50.0,
        }
    }
}

/// An accepted zeroing capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZeroCapture {
    /// Mean raw reading: subtract it from every raw angle (rad).
    pub offset_rad: f64,
    pub offset_deg: f64,
    /// Peak-to-peak of the 100 ms moving average (°).
    pub spread_deg: f64,
    /// Standard deviation of the raw samples (°).
    pub std_deg: f64,
    pub rate_hz: f64,
    pub max_gap_ms: f64,
    pub samples: usize,
    pub duration_s: f64,
    /// When the capture ended, RFC 3339 UTC (`2026-12-13T01:23:45Z`).
    pub timestamp: String,
}

#[derive(Debug, thiserror::Error)]
pub enum ZeroingError {
    #[error("zeroing: {0}")]
    Device(#[from] DeviceError),
    #[error(
        "zeroing rejected: sensor rate {rate_hz:.1} Hz is below {min_hz:.0} Hz ({samples} samples in {duration_s:.1} s): check the goniometer connection"
    )]
    Rate {
        rate_hz: f64,
        min_hz: f64,
        samples: usize,
        duration_s: f64,
    },
    #[error(
        "zeroing rejected: {gap_ms:.0} ms without a sensor sample (limit {max_ms:.0} ms): check the goniometer connection"
    )]
    Gap { gap_ms: f64, max_ms: f64 },
    #[error(
        "zeroing rejected: the arm moved ({what} {value_deg:.2}° > {limit_deg:.2}°): keep the elbow fully extended and relaxed, then repeat"
    )]
    Moved {
        what: &'static str,
        value_deg: f64,
        limit_deg: f64,
    },
    #[error("zeroing: bad configuration: {0}")]
    Config(String),
    #[error("zeroing rejected: angle sensor: {0}: check the goniometer")]
    Sensor(crate::session::sensor_watch::SensorFault),
}

/// Record the sensor with stimulation off and compute the zero offset.
///
/// Samples already queued in the sensor are discarded first. The clock paces the capture
/// (real time on hardware, instant on the simulated subject).
pub fn zero_sensor(
    sensor: &mut dyn AngleSensor,
    clock: &mut dyn Clock,
    config: &ZeroingConfig,
) -> Result<ZeroCapture, ZeroingError> {
    if config.duration_s.is_nan() || config.duration_s < 2.0 || !config.duration_s.is_finite() {
        return Err(ZeroingError::Config(format!(
            "duration {} s: zeroing needs at least 2 s",
            config.duration_s
        )));
    }
    sensor.drain()?; // stale samples from before the capture
    let start = clock.now();
    let total = Duration::from_secs_f64(config.duration_s);
    let tick = Duration::from_millis(10);
    let mut samples: Vec<AngleSample> = Vec::new();
    // Arrival times (clock) of the first and last sample, to catch silence at either end.
    let mut first_arrival: Option<Duration> = None;
    let mut last_arrival: Option<Duration> = None;
    let mut max_gap_ms = 0.0f64;
    let mut t = start;
    let mut watch = crate::session::sensor_watch::SensorWatch::new(Default::default(), 0.01);
    while t < start + total {
        t += tick;
        clock.wait_until(t);
        let batch = sensor.drain()?;
        if !batch.is_empty() {
            let now = clock.now();
            if first_arrival.is_none() {
                first_arrival = Some(now);
            }
            last_arrival = Some(now);
            for x in &batch {
                let check = watch.sample(x, now).map_err(ZeroingError::Sensor)?;
                if check == crate::session::sensor_watch::SampleCheck::Accepted {
                    samples.push(*x);
                }
            }
        } else {
            // Silence measured on the host clock.
            let since = last_arrival.unwrap_or(start);
            let silent = (clock.now().saturating_sub(since)).as_secs_f64() * 1e3;
            max_gap_ms = max_gap_ms.max(silent);
        }
    }
    let duration_s = (clock.now().saturating_sub(start)).as_secs_f64();
    let n = samples.len();
    let rate_hz = n as f64 / duration_s.max(1e-9);
    if rate_hz < config.min_rate_hz {
        return Err(ZeroingError::Rate {
            rate_hz,
            min_hz: config.min_rate_hz,
            samples: n,
            duration_s,
        });
    }
    // Gaps on the sensor's own clock.
    for w in samples.windows(2) {
        max_gap_ms = max_gap_ms.max((w[1].t_s - w[0].t_s) * 1e3);
    }
    if max_gap_ms > config.max_gap_ms {
        return Err(ZeroingError::Gap {
            gap_ms: max_gap_ms,
            max_ms: config.max_gap_ms,
        });
    }
    let angles: Vec<f64> = samples.iter().map(|s| s.angle_rad).collect();
    let mean = angles.iter().sum::<f64>() / n as f64;
    let var = angles.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n as f64;
    let std_deg = var.sqrt().to_degrees();
    let spread_deg = moving_average_spread(&angles, 10).to_degrees();
    if spread_deg > config.max_spread_deg {
        return Err(ZeroingError::Moved {
            what: "peak-to-peak",
            value_deg: spread_deg,
            limit_deg: config.max_spread_deg,
        });
    }
    if std_deg > config.max_std_deg {
        return Err(ZeroingError::Moved {
            what: "standard deviation",
            value_deg: std_deg,
            limit_deg: config.max_std_deg,
        });
    }
    Ok(ZeroCapture {
        offset_rad: mean,
        offset_deg: mean.to_degrees(),
        spread_deg,
        std_deg,
        rate_hz,
        max_gap_ms,
        samples: n,
        duration_s,
        timestamp: rfc3339_utc(SystemTime::now()),
    })
}

/// Peak-to-peak of the `w`-sample moving average (all of `x` if shorter).
pub fn moving_average_spread(x: &[f64], w: usize) -> f64 {
    let w = w.clamp(1, x.len().max(1));
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    let mut sum: f64 = x.iter().take(w).sum();
    for i in w..=x.len() {
        let m = sum / w as f64;
        lo = lo.min(m);
        hi = hi.max(m);
        if i < x.len() {
            sum += x[i] - x[i - w];
        }
    }
    if hi >= lo { hi - lo } else { 0.0 }
}

/// `t` as RFC 3339 UTC with whole seconds, e.g. `2026-12-13T01:23:45Z`.
pub fn rfc3339_utc(t: SystemTime) -> String {
    utc(t, "%Y-%m-%dT%H:%M:%SZ")
}

/// Like [`rfc3339_utc`] but safe in file names on every OS: `2026-12-13T01-23-45Z`.
pub fn file_timestamp_utc(t: SystemTime) -> String {
    utc(t, "%Y-%m-%dT%H-%M-%SZ")
}

fn utc(t: SystemTime, format: &str) -> String {
    jiff::Timestamp::try_from(t)
        .unwrap_or(jiff::Timestamp::UNIX_EPOCH)
        .strftime(format)
        .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::UNIX_EPOCH;

    #[test]
    fn timestamps() {
        let t = UNIX_EPOCH + Duration::from_secs(1_796_952_225);
        assert_eq!(rfc3339_utc(t), "2026-12-11T01:23:45Z");
        assert_eq!(file_timestamp_utc(t), "2026-12-11T01-23-45Z");
        assert_eq!(rfc3339_utc(UNIX_EPOCH), "1970-01-01T00:00:00Z");
        let leap = UNIX_EPOCH + Duration::from_secs(951_782_400); // 2000-02-29
        assert_eq!(rfc3339_utc(leap), "2000-02-29T00:00:00Z");
    }

    #[test]
    fn spread_of_constant_is_zero() {
        assert_eq!(moving_average_spread(&[1.0; 50], 10), 0.0);
        let ramp: Vec<f64> = (0..100).map(|i| i as f64).collect();
        assert!((moving_average_spread(&ramp, 10) - 90.0).abs() < 1e-9);
    }
}
