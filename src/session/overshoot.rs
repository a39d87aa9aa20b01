//! The real-time overshoot guard (docs/SAFETY.md): a safety layer under every
//! controller and device, not the way a controller converges.
//!
//! When the measured angle is more than `margin` above the desired angle, the next
//! pulse width is capped at [`BACKOFF`] × the width just sent, and cut by the same
//! factor again every [`LAG_SAMPLES`] while the arm is still over and still rising
//! (the arm answers a cut only after its activation lag, so cutting every sample would
//! drop it far below the trajectory); the cap is held while the arm is over but no
//! longer rising, and never raised while over. Once the angle is back within half the
//! margin the cap is released slowly ([`RELEASE_US_PER_SAMPLE`]), so the arm returns
//! to the trajectory without a second jerk. The engine sends what the guard allowed,
//! records it as the applied input, and the ILC learns from that.

/// Cap factor at the start of an episode and per [`LAG_SAMPLES`] while still rising.
pub const BACKOFF: f64 = 0.9;
/// Samples between two cuts of one episode (0.25 s at 100 Hz: the arm's lag).
pub const LAG_SAMPLES: usize = 25;
/// Cap growth per sample once the angle is back within half the margin (µs).
pub const RELEASE_US_PER_SAMPLE: f64 = 1.0;
/// Samples over which "still rising" is judged (noise-robust slope).
const SLOPE_SAMPLES: usize = 5;

#[derive(Debug, Clone, PartialEq)]
pub struct OvershootGuard {
    margin_rad: f64,
    cap_us: Option<f64>,
    over: bool,
    since_cut: usize,
    recent: std::collections::VecDeque<f64>,
    /// Guard episodes so far (one per crossing of the margin).
    pub episodes: usize,
    /// Samples spent over the margin so far.
    pub samples_over: usize,
}

impl OvershootGuard {
    /// A guard with `margin_deg` above the desired angle; a non-finite or negative
    /// margin is taken as the default 10° (the guard cannot be switched off).
    pub fn new(margin_deg: f64) -> Self {
        let m = if margin_deg.is_finite() && margin_deg >= 0.0 {
            margin_deg
        } else {
            crate::limits::DEFAULT_OVERSHOOT_MARGIN_DEG
        };
        Self {
            margin_rad: m.to_radians(),
            cap_us: None,
            over: false,
            since_cut: 0,
            recent: Default::default(),
            episodes: 0,
            samples_over: 0,
        }
    }

    /// Forget the cap (a new trial starts from rest); the counters stay.
    pub fn new_trial(&mut self) {
        self.cap_us = None;
        self.over = false;
        self.since_cut = 0;
        self.recent.clear();
    }

    /// The request allowed at this sample.
    pub fn limit(&self, request_us: f64) -> f64 {
        match self.cap_us {
            Some(c) => request_us.min(c),
            None => request_us,
        }
    }

    /// Whether the guard holds a cap now.
    pub fn capping(&self) -> bool {
        self.cap_us.is_some()
    }

    /// After the angle `y_rad` measured for the desired `desired_rad`, with `sent_us`
    /// the width that produced it. Returns the new cap when an episode begins.
    pub fn observe(&mut self, y_rad: f64, desired_rad: f64, sent_us: f64) -> Option<f64> {
        self.recent.push_back(y_rad);
        if self.recent.len() > SLOPE_SAMPLES {
            self.recent.pop_front();
        }
        let rising =
            self.recent.len() < 2 || y_rad > self.recent.front().copied().unwrap_or(y_rad) + 1e-4;
        let excess = y_rad - desired_rad;
        if excess > self.margin_rad {
            self.samples_over += 1;
            let hold = sent_us.max(0.0);
            let starts = !self.over;
            self.since_cut += 1;
            let cut = starts || (rising && self.since_cut >= LAG_SAMPLES);
            let c = if cut {
                self.since_cut = 0;
                BACKOFF * hold
            } else {
                hold
            };
            self.cap_us = Some(self.cap_us.map_or(c, |old| old.min(c)));
            if starts {
                self.over = true;
                self.episodes += 1;
                return self.cap_us;
            }
            return None;
        }
        self.over = false;
        if excess < 0.5 * self.margin_rad
            && let Some(c) = self.cap_us
        {
            self.cap_us = Some(c + RELEASE_US_PER_SAMPLE);
        }
        None
    }

    /// Drop a cap that no longer limits anything (above the profile maximum).
    pub fn release_above(&mut self, max_us: f64) {
        if self.cap_us.is_some_and(|c| c >= max_us) {
            self.cap_us = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuts_while_over_and_never_raises_until_back() {
        let mut g = OvershootGuard::new(10.0);
        let d = 0.5;
        assert_eq!(g.observe(d + 0.05, d, 300.0), None);
        assert_eq!(g.limit(400.0), 400.0);
        let cap = g.observe(d + 11f64.to_radians(), d, 300.0).unwrap();
        assert!((cap - 270.0).abs() < 1e-9);
        assert_eq!(g.limit(400.0), 270.0);
        // Still over and rising: held until the arm had time to answer, then cut again.
        for i in 0..LAG_SAMPLES - 1 {
            g.observe(d + (11.0 + 0.1 * i as f64).to_radians(), d, 270.0);
            assert_eq!(g.limit(400.0), 270.0);
        }
        g.observe(d + 14f64.to_radians(), d, 270.0);
        assert!((g.limit(400.0) - 243.0).abs() < 1e-9);
        let held = g.limit(400.0);
        // Over but falling: hold, no increase.
        g.observe(d + 11.5f64.to_radians(), d, held);
        g.observe(d + 11.0f64.to_radians(), d, held);
        assert!(g.limit(400.0) <= held);
        // Between half the margin and the margin: still no increase.
        g.observe(d + 7f64.to_radians(), d, held);
        assert!(g.limit(400.0) <= held);
        // Back well within: released slowly.
        let capped = g.limit(400.0);
        g.observe(d, d, capped);
        assert!(g.limit(400.0) > capped && g.limit(400.0) <= capped + 1.0 + 1e-9);
        assert_eq!(g.episodes, 1);
    }
}
