//! The zeroing step: the elbow fully extended, **no stimulation** (the stimulator is
//! stopped first and not touched again); the accepted offset goes into the profile with
//! its timestamp and is what every later step of this run subtracts.

use super::{Bench, Sink, WorkflowError, WorkflowEvent, Zero, ZeroingEvent};
use crate::device::{AngleSample, AngleSensor, DeviceError};
use crate::profile::ZeroOffset;
use crate::session::zeroing::{
    ZeroCapture, ZeroingConfig, ZeroingError, moving_average_spread, zero_sensor,
};

/// Rounding of what the profile stores (the session uses the exact offset of this run).
fn profile_entry(z: &ZeroCapture) -> ZeroOffset {
    ZeroOffset {
        offset_deg: (z.offset_deg * 1000.0).round() / 1000.0,
        timestamp: z.timestamp.clone(),
        spread_deg: Some((z.spread_deg * 1000.0).round() / 1000.0),
        rate_hz: Some((z.rate_hz * 10.0).round() / 10.0),
    }
}

/// Zero the sensor. A rejected capture (the arm moved, the rate is off) is reported as
/// [`ZeroingEvent::Rejected`] and returned as [`WorkflowError::Rejected`].
pub fn zero_sensor_step(
    bench: &mut Bench,
    cfg: &ZeroingConfig,
    sink: Sink<'_>,
) -> Result<ZeroCapture, WorkflowError> {
    let prev_offset_deg = bench.zero().map_or(0.0, |z| z.offset_rad.to_degrees());
    let d = bench.devices()?;
    let _ = d.stimulator.stop();
    let mut tap = ZeroTap {
        inner: d.sensor.as_mut(),
        sink: &mut *sink,
        prev_offset_deg,
        duration_s: cfg.duration_s,
        drains: 0,
        samples: Vec::new(),
        next_report: 0,
    };
    let z = match zero_sensor(&mut tap, d.clock.as_mut(), cfg) {
        Ok(z) => z,
        Err(ZeroingError::Device(e)) => return Err(e.into()),
        Err(e) => {
            let reason = e
                .to_string()
                .trim_start_matches("zeroing rejected: ")
                .to_string();
            sink(WorkflowEvent::Zeroing(ZeroingEvent::Rejected {
                reason: reason.clone(),
            }));
            return Err(WorkflowError::Rejected(format!(
                "zeroing rejected: {reason}"
            )));
        }
    };
    let entry = profile_entry(&z);
    bench.profile.zero = Some(entry.clone());
    bench.set_zero(Zero {
        offset_rad: z.offset_rad,
        entry,
    });
    // Stored before it is announced: whoever reads "accepted" finds the offset in the
    // profile (a failed save is its own error event; the offset still holds for this run).
    let saved = bench.save_profile(sink);
    sink(WorkflowEvent::Zeroing(ZeroingEvent::Accepted {
        offset_deg: z.offset_deg,
        spread_deg: z.spread_deg,
        rate_hz: z.rate_hz,
        timestamp: z.timestamp.clone(),
    }));
    saved?;
    Ok(z)
}

/// Passes the samples on to [`zero_sensor`] and reports the live angle, spread and rate
/// on the way (the first drain, stale samples, is not counted).
struct ZeroTap<'a, 's> {
    inner: &'a mut dyn AngleSensor,
    sink: &'a mut (dyn FnMut(WorkflowEvent) + Send + 's),
    prev_offset_deg: f64,
    duration_s: f64,
    drains: usize,
    samples: Vec<AngleSample>,
    next_report: usize,
}

impl AngleSensor for ZeroTap<'_, '_> {
    fn drain(&mut self) -> Result<Vec<AngleSample>, DeviceError> {
        let batch = self.inner.drain()?;
        self.drains += 1;
        if self.drains == 1 {
            return Ok(batch);
        }
        self.samples.extend_from_slice(&batch);
        let n = self.samples.len();
        if n >= self.next_report && n > 1 {
            self.next_report = n + 10;
            let span = self.samples[n - 1].t_s - self.samples[0].t_s;
            let deg: Vec<f64> = self
                .samples
                .iter()
                .map(|s| s.angle_rad.to_degrees())
                .collect();
            (self.sink)(WorkflowEvent::Zeroing(ZeroingEvent::Progress {
                live_angle_deg: deg[n - 1] - self.prev_offset_deg,
                offset_in_force_deg: self.prev_offset_deg,
                spread_deg: moving_average_spread(&deg, 10),
                rate_hz: (n - 1) as f64 / span.max(1e-9),
                fraction: (span / self.duration_s).clamp(0.0, 1.0),
            }));
        }
        Ok(batch)
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}
