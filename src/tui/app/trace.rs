//! A bounded live trace (the calibration trial's angle and pulse width): memory stays
//! under [`CalibrationTrace::CAP`] points however long the trial runs.

/// Every `stride`-th sample of a trial, the stride doubling (and every other point
/// dropped) whenever the trace would pass [`Self::CAP`] points: a 60 s calibration at
/// 100 Hz keeps one point per 80 ms, more than a chart's columns resolve.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationTrace {
    /// (t s, zeroed angle °).
    pub angle_deg: Vec<(f64, f64)>,
    /// (t s, pulse width µs).
    pub pw_us: Vec<(f64, f64)>,
    stride: usize,
    seen: usize,
}

impl Default for CalibrationTrace {
    fn default() -> Self {
        Self {
            angle_deg: Vec::new(),
            pw_us: Vec::new(),
            stride: 1,
            seen: 0,
        }
    }
}

impl CalibrationTrace {
    /// Most points kept (each series).
    pub const CAP: usize = 1024;

    /// One sample at trial time `t_s`.
    pub fn push(&mut self, t_s: f64, angle_deg: f64, pw_us: f64) {
        let keep = self.seen.is_multiple_of(self.stride);
        self.seen += 1;
        if !keep {
            return;
        }
        self.angle_deg.push((t_s, angle_deg));
        self.pw_us.push((t_s, pw_us));
        if self.angle_deg.len() > Self::CAP {
            // Kept samples are the multiples of the stride: keep those of twice it.
            for v in [&mut self.angle_deg, &mut self.pw_us] {
                let mut i = 0;
                v.retain(|_| {
                    i += 1;
                    (i - 1) % 2 == 0
                });
            }
            self.stride *= 2;
        }
    }

    pub fn is_empty(&self) -> bool {
        self.angle_deg.is_empty()
    }

    /// Samples pushed so far (kept or not).
    pub fn samples(&self) -> usize {
        self.seen
    }
}

#[cfg(test)]
mod tests {
    use super::CalibrationTrace;

    #[test]
    fn a_long_calibration_stays_bounded_and_in_order() {
        let mut c = CalibrationTrace::default();
        // 90 s at 100 Hz: longer than any calibration.
        for k in 1..=9000 {
            let t = k as f64 * 0.01;
            c.push(t, t.sin(), k as f64);
        }
        assert_eq!(c.samples(), 9000);
        assert!(c.angle_deg.len() <= CalibrationTrace::CAP);
        assert!(c.angle_deg.len() > CalibrationTrace::CAP / 4);
        assert_eq!(c.angle_deg.len(), c.pw_us.len());
        assert!(c.angle_deg.windows(2).all(|w| w[0].0 < w[1].0));
        // Evenly spaced, from the first sample to near the last.
        let dt: Vec<f64> = c.pw_us.windows(2).map(|w| w[1].1 - w[0].1).collect();
        assert!(dt.iter().all(|&d| d == dt[0]), "{dt:?}");
        assert_eq!(c.pw_us[0].1, 1.0);
        assert!(c.pw_us.last().unwrap().1 > 9000.0 - dt[0]);
    }

    #[test]
    fn a_short_trace_keeps_every_sample() {
        let mut c = CalibrationTrace::default();
        for k in 0..500 {
            c.push(k as f64 * 0.01, 0.0, 0.0);
        }
        assert_eq!(c.angle_deg.len(), 500);
    }
}
