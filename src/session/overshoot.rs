//! The real-time overshoot guard (docs/SAFETY.md): a safety layer under every
//! controller and device, not the way a controller converges.
//!
//! The arm answers a change of the pulse width only after its activation lag (≈ 0.25 s),
//! so a guard that waits for the angle to pass the margin acts too late: a steep, strong
//! arm driven hard still swings tens of degrees further. The guard therefore predicts:
//! `predicted = angle + max(0, velocity) × LOOKAHEAD_S` (velocity from a least-squares
//! slope over the last [`SLOPE_SAMPLES`], robust to the goniometer's noise), against
//! the higher of the desired angle now and [`LOOKAHEAD_S`] ahead. Two levels:
//!
//! * **Cut** when the predicted angle has been more than [`CUT_FRACTION`] × margin above
//!   desired for [`CUT_PERSIST_SAMPLES`] in a row: the width is capped [`CUT_SPANS`] of
//!   the recruitment span lower, never below the threshold the calibration measured (on
//!   a steep recruitment curve a 10 % cut is still nearly full force; without a
//!   calibration, by the share desired ÷ predicted within [`NO_CURVE_CUT`]), and cut the same
//!   way again every [`LAG_SAMPLES`] while the prediction stays over and the arm still
//!   rises.
//! * **Off** when the predicted angle is more than the margin above desired (after
//!   [`CUT_PERSIST_SAMPLES`] in a row when the arm rises slower than
//!   [`SLOW_RISE_DEG_PER_S`]), or the angle itself is: the output is switched off
//!   (0 µs) until the arm is back.
//!
//! While the angle stays more than the margin above desired for [`END_SAMPLES`] the
//! guard **ends the trial**: no output for the rest of it (the session goes on; the
//! next trial starts from the controller's next input, which learns the overshoot but
//! not the cut, see [`crate::control::TrialData::guarded`]). Once the angle and its
//! prediction are back within half the margin the cap is released: at once to just
//! below the threshold, then by [`RELEASE_SPANS_PER_S`] recruitment spans a second.
//!
//! The guard also limits how fast the width may rise above the threshold, in the
//! person's recruitment coordinates ([`RISE_SPANS_PER_S`] spans a second): a fixed
//! 20 µs a sample crosses a 70 µs twitch-to-full-force span in 35 ms, faster than any
//! look-ahead can stop.

/// Look-ahead of the prediction (s): the activation lag plus a little.
pub const LOOKAHEAD_S: f64 = 0.3;
/// Samples of the look-ahead at 100 Hz.
pub const LOOKAHEAD_SAMPLES: usize = 30;
/// The cut level, as a fraction of the margin.
pub const CUT_FRACTION: f64 = 0.8;
/// The "off" level above the margin (°), for the prediction (the angle itself: the margin).
pub const OFF_ABOVE_MARGIN_DEG: f64 = 1.0;
/// Where the output comes back after an "off", as a share of the way from the motor
/// threshold to the episode's cut level (halved again at every further "off").
pub const CATCH_SHARE: f64 = 0.5;
/// Depth of one cut, in recruitment spans (never below the threshold).
pub const CUT_SPANS: f64 = 0.25;
/// Samples between two cuts of one episode (0.25 s at 100 Hz: the arm's lag).
pub const LAG_SAMPLES: usize = 25;
/// Samples the prediction must stay over the cut level before a cut (30 ms at 100 Hz).
pub const CUT_PERSIST_SAMPLES: usize = 3;
/// A rise slower than this (°/s) switches off on the prediction only once it has held
/// for [`CUT_PERSIST_SAMPLES`]: six times the noise of the slope of 0.3° goniometer
/// noise, well under an arm driven hard from rest.
pub const SLOW_RISE_DEG_PER_S: f64 = 20.0;
/// Samples the angle may stay over the margin before the guard ends the trial.
pub const END_SAMPLES: usize = 30;
/// Cap growth once back, in recruitment spans per second.
pub const RELEASE_SPANS_PER_S: f64 = 0.5;
/// Largest rise of the width above the threshold, in recruitment spans per second.
pub const RISE_SPANS_PER_S: f64 = 4.0;
/// The share of the width a cut keeps without a calibration (deepest, shallowest).
pub const NO_CURVE_CUT: (f64, f64) = (0.7, 0.9);
/// Cap growth per sample once back, without a calibration (µs).
pub const RELEASE_US_PER_SAMPLE: f64 = 1.0;
/// Samples of the least-squares slope.
const SLOPE_SAMPLES: usize = 10;
/// Smallest recruitment span the guard works with (µs).
const MIN_SPAN_US: f64 = 20.0;
/// Sample period the rates are defined for (s).
const TS_S: f64 = 0.01;

/// What calibration knows of the person's recruitment curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recruitment {
    /// Motor threshold (µs).
    pub threshold_us: f64,
    /// Width from the threshold to where the arm reached its peak (µs).
    pub span_us: f64,
}

impl Recruitment {
    /// From a calibration's threshold and top width; `None` when they say nothing.
    pub fn from_calibration(threshold_us: f64, top_us: f64) -> Option<Self> {
        (threshold_us.is_finite() && top_us.is_finite() && threshold_us > 0.0).then(|| Self {
            threshold_us,
            span_us: (top_us - threshold_us).max(MIN_SPAN_US),
        })
    }
    fn floor_us(&self) -> f64 {
        (self.threshold_us - 0.2 * self.span_us).max(0.0)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Level {
    Free,
    Cut,
    Off,
}

#[derive(Debug, Clone, PartialEq)]
pub struct OvershootGuard {
    margin_rad: f64,
    recruitment: Option<Recruitment>,
    /// What the running trial's input knows, where no calibration is set (the
    /// calibration ramp's threshold).
    hint: Option<Recruitment>,
    cap_us: Option<f64>,
    level: Level,
    since_cut: usize,
    over_run: usize,
    ended: bool,
    /// Width sent when the episode began (release floor without a calibration).
    episode_start_us: f64,
    /// Width the output returns to once the arm is back under the margin after an
    /// "off": lowered at every new "off" of the episode.
    catch_us: f64,
    /// Samples in a row the prediction has been over the cut level (not yet an episode).
    pending: usize,
    /// Samples in a row the prediction alone has been over the "off" level.
    off_pending: usize,
    recent: std::collections::VecDeque<f64>,
    /// Guard episodes so far (one per crossing of the cut level).
    pub episodes: usize,
    /// Samples spent over the margin so far.
    pub samples_over: usize,
    /// Trials the guard ended so far.
    pub trials_ended: usize,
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
            recruitment: None,
            hint: None,
            cap_us: None,
            level: Level::Free,
            since_cut: 0,
            over_run: 0,
            ended: false,
            episode_start_us: 0.0,
            catch_us: 0.0,
            pending: 0,
            off_pending: 0,
            recent: Default::default(),
            episodes: 0,
            samples_over: 0,
            trials_ended: 0,
        }
    }

    /// Use what calibration found (threshold and span) from now on.
    pub fn set_recruitment(&mut self, r: Option<Recruitment>) {
        self.recruitment = r;
    }

    /// The calibration's curve, else the running trial's hint.
    pub fn recruitment(&self) -> Option<Recruitment> {
        self.recruitment.or(self.hint)
    }

    /// What the running trial's input knows of the curve (used without a calibration).
    pub fn set_hint(&mut self, h: Option<Recruitment>) {
        self.hint = h;
    }

    /// Forget the cap (a new trial starts from rest); the counters stay.
    pub fn new_trial(&mut self) {
        self.cap_us = None;
        self.level = Level::Free;
        self.since_cut = 0;
        self.over_run = 0;
        self.ended = false;
        self.pending = 0;
        self.off_pending = 0;
        self.hint = None;
        self.recent.clear();
    }

    /// The request allowed at this sample, `prev_us` the width sent before: the cap,
    /// and the rise limit in recruitment coordinates.
    pub fn limit(&self, request_us: f64, prev_us: f64) -> f64 {
        if self.ended {
            return 0.0;
        }
        let mut r = match self.cap_us {
            Some(c) => request_us.min(c),
            None => request_us,
        };
        if let Some(rc) = self.recruitment() {
            let from = prev_us.max(rc.floor_us());
            let step = (RISE_SPANS_PER_S * rc.span_us * TS_S).max(1.0);
            if r > from + step {
                r = from + step;
            }
        }
        r
    }

    /// Whether the guard holds a cap now.
    pub fn capping(&self) -> bool {
        self.cap_us.is_some()
    }

    /// Whether the guard ended this trial (no output for the rest of it).
    pub fn ended(&self) -> bool {
        self.ended
    }

    fn slope(&self) -> f64 {
        let n = self.recent.len();
        if n < 4 {
            return 0.0;
        }
        let mx = (n - 1) as f64 / 2.0;
        let my = self.recent.iter().sum::<f64>() / n as f64;
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (i, y) in self.recent.iter().enumerate() {
            let dx = i as f64 - mx;
            sxy += dx * (y - my);
            sxx += dx * dx;
        }
        sxy / sxx / TS_S
    }

    /// The width a cut leaves from `sent_us`, `ratio` the reference over the predicted
    /// angle. Without a curve the width is scaled by that ratio (within
    /// [`NO_CURVE_CUT`]): the angle rises at least in proportion to the width above any
    /// threshold, so the cut is at least as deep as the one a straight recruitment line
    /// through the threshold would need.
    fn cut_from(&self, sent_us: f64, ratio: f64) -> f64 {
        match self.recruitment() {
            Some(rc) if sent_us > rc.threshold_us => {
                (sent_us - CUT_SPANS * rc.span_us).max(rc.threshold_us)
            }
            Some(_) => sent_us,
            None => ratio.clamp(NO_CURVE_CUT.0, NO_CURVE_CUT.1) * sent_us,
        }
    }

    /// After the angle `y_rad` measured for the desired `desired_rad` (and
    /// `desired_ahead_rad`, the desired angle [`LOOKAHEAD_S`] later), with `sent_us`
    /// the width that produced it. Returns the new cap when an episode begins.
    pub fn observe(
        &mut self,
        y_rad: f64,
        desired_rad: f64,
        desired_ahead_rad: f64,
        sent_us: f64,
    ) -> Option<f64> {
        self.recent.push_back(y_rad);
        if self.recent.len() > SLOPE_SAMPLES {
            self.recent.pop_front();
        }
        let v = self.slope();
        let predicted = y_rad + v.max(0.0) * LOOKAHEAD_S;
        let reference = desired_rad.max(desired_ahead_rad);
        let excess_now = y_rad - desired_rad;
        let excess_pred = predicted - reference;
        let ratio = if predicted > 0.0 {
            reference.max(0.0) / predicted
        } else {
            1.0
        };
        if excess_now > self.margin_rad {
            self.samples_over += 1;
            self.over_run += 1;
            if self.over_run >= END_SAMPLES && !self.ended {
                self.ended = true;
                self.trials_ended += 1;
            }
        } else {
            self.over_run = 0;
        }
        let starts = self.level == Level::Free;
        let off_pred = self.margin_rad + OFF_ABOVE_MARGIN_DEG.to_radians();
        if starts {
            // A cut on the prediction alone waits until it has held for
            // [`CUT_PERSIST_SAMPLES`]: one noisy sample near a peak, with the slope it
            // lends, is no reason to drop the output. A prediction already over the
            // "off" level cuts at once (and switches off once it has held).
            let cut_only = excess_pred > CUT_FRACTION * self.margin_rad
                && excess_pred <= off_pred
                && excess_now <= self.margin_rad;
            self.pending = if cut_only { self.pending + 1 } else { 0 };
            if cut_only && self.pending < CUT_PERSIST_SAMPLES {
                return None;
            }
        }
        let hold = sent_us.max(0.0);
        if starts && excess_pred > CUT_FRACTION * self.margin_rad {
            self.episode_start_us = hold;
            self.catch_us = self.cut_from(hold, ratio);
            self.episodes += 1;
        }
        // A prediction made of a slow rise switches off only once it has held over the
        // "off" level for [`CUT_PERSIST_SAMPLES`]: the noise of a 10-sample slope lends
        // an arm held a few degrees over ±1° of look-ahead, and an "off" drops a tiring
        // arm tens of degrees. A fast rise (an arm driven hard) and the angle itself
        // over the margin switch off at once.
        let off_on_pred = excess_pred > off_pred && excess_now <= self.margin_rad;
        self.off_pending = if off_on_pred { self.off_pending + 1 } else { 0 };
        let slow = v < SLOW_RISE_DEG_PER_S.to_radians();
        let off_pred_now = off_on_pred && (!slow || self.off_pending >= CUT_PERSIST_SAMPLES);
        if excess_now > self.margin_rad || off_pred_now {
            // Off: the activation still rising would carry the arm past the margin.
            // Back from an "off" between the threshold and the cut: near the width that
            // drove the arm over it rebounds and the guard chatters; at the threshold a
            // lightly damped arm held at 60° falls to full extension.
            self.catch_us = match self.recruitment() {
                // Once per switch-off: half-way from the threshold to the last catch.
                Some(rc) if self.level != Level::Off => {
                    rc.threshold_us + CATCH_SHARE * (self.catch_us - rc.threshold_us).max(0.0)
                }
                Some(_) => self.catch_us,
                None => self.cut_from(self.catch_us.min(hold), ratio),
            };
            self.level = Level::Off;
            self.cap_us = Some(0.0);
            self.since_cut = 0;
            return starts.then_some(0.0);
        }
        // What the cap may not rise above while the prediction stays over: the width
        // sent, or, on the way back from an "off" (nothing sent), the catch level.
        let mut hold = hold;
        if self.level == Level::Off {
            // Back under the margin and no longer heading over it: catch the falling
            // arm (a lightly damped arm dropped from high swings into extension).
            self.level = Level::Cut;
            self.cap_us = Some(self.catch_us);
            self.since_cut = 0;
        }
        if self.level == Level::Cut && hold < self.catch_us && self.cap_us == Some(self.catch_us) {
            hold = self.catch_us;
        }
        if excess_pred > CUT_FRACTION * self.margin_rad {
            self.since_cut += 1;
            let rising = v > 0.0;
            let cut = starts || (rising && self.since_cut >= LAG_SAMPLES);
            self.level = Level::Cut;
            let c = if cut {
                self.since_cut = 0;
                self.cut_from(hold, ratio)
            } else {
                hold
            };
            self.cap_us = Some(self.cap_us.map_or(c, |old| old.min(c)));
            return starts.then_some(self.cap_us.unwrap_or(c));
        }
        if excess_now < 0.5 * self.margin_rad
            && excess_pred < 0.5 * self.margin_rad
            && let Some(c) = self.cap_us
        {
            self.level = Level::Free;
            let (floor, step) = match self.recruitment() {
                Some(rc) => (rc.floor_us(), RELEASE_SPANS_PER_S * rc.span_us * TS_S),
                None => (0.5 * self.episode_start_us, RELEASE_US_PER_SAMPLE),
            };
            self.cap_us = Some(c.max(floor) + step);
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

/// Undershoot (°) below which an arm the guard dropped counts as caught up again.
pub const RECOVERED_DEG: f64 = 2.0;
/// Samples in a row within [`RECOVERED_DEG`] that count as back (0.25 s).
pub const SETTLED_SAMPLES: usize = 25;
/// Longest the catch-up after a guard cut is put down to the guard (samples, 3 s).
pub const RECOVERY_SAMPLES: usize = 300;

/// Mark as shaped by the guard, after each sample it shaped: the arm's lag
/// ([`LAG_SAMPLES`]), and then, until the arm has stayed within [`RECOVERED_DEG`] of
/// the desired angle for [`SETTLED_SAMPLES`], its fall and catch-up (at most
/// [`RECOVERY_SAMPLES`]): an arm cut above the trajectory passes through it on its way
/// down, and the undershoot after is the cut's too. A steep arm
/// switched off near the peak falls tens of degrees and climbs back for seconds; an
/// ILC that took that undershoot as its own input's would push harder there next
/// trial, overshoot again and learn a limit cycle with the guard.
pub fn mark_recovery(guarded: &mut [bool], desired_rad: &[f64], measured_rad: &[f64]) {
    let band = RECOVERED_DEG.to_radians();
    let mut last_cut: Option<usize> = None;
    let mut catching_up = false;
    let mut settled = 0usize;
    for (i, g) in guarded.iter_mut().enumerate() {
        if *g {
            last_cut = Some(i);
            catching_up = true;
            settled = 0;
            continue;
        }
        let Some(c) = last_cut else { continue };
        let since = i - c;
        let away = match (desired_rad.get(i), measured_rad.get(i)) {
            (Some(d), Some(y)) => (d - y).abs() > band,
            _ => false,
        };
        // Back means settled near the desired angle, not passing through it on the
        // way down from above.
        settled = if away { 0 } else { settled + 1 };
        catching_up &= since <= LAG_SAMPLES || settled < SETTLED_SAMPLES;
        if since <= LAG_SAMPLES || (catching_up && since <= LAG_SAMPLES + RECOVERY_SAMPLES) {
            *g = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuts_on_the_prediction_switches_off_and_never_raises_until_back() {
        let mut g = OvershootGuard::new(10.0);
        g.set_recruitment(Recruitment::from_calibration(200.0, 270.0));
        let d = 0.5;
        let deg = |x: f64| x.to_radians();
        // Settled 3° over desired: nothing.
        for _ in 0..12 {
            assert_eq!(g.observe(d + deg(3.0), d, d, 250.0), None);
        }
        assert_eq!(g.limit(250.0, 250.0), 250.0);
        // Rising at 10°/s from 3° over: the prediction (3° ahead) passes the cut level,
        // 8° over, at 5°; once it has stayed over for the persistence time, a cut by a
        // quarter span.
        let mut y = d + deg(3.0);
        let mut cap = None;
        let mut waited = 0;
        while cap.is_none() && y < d + deg(7.0) {
            y += deg(0.1);
            cap = g.observe(y, d, d, 260.0);
            if cap.is_none() {
                waited = waited.max(g.pending);
            }
        }
        assert_eq!(
            waited,
            CUT_PERSIST_SAMPLES - 1,
            "cut after the persistence time"
        );
        let cut = 260.0 - CUT_SPANS * 70.0;
        assert_eq!(cap, Some(cut));
        assert_eq!(g.episodes, 1);
        assert!(g.limit(400.0, cut) <= cut);
        // Faster still: predicted past the margin → off.
        for _ in 0..5 {
            y += deg(0.6);
            g.observe(y, d, d, cut);
        }
        assert_eq!(g.limit(400.0, 0.0), 0.0);
        assert_eq!(g.episodes, 1);
        // Falling back, still above half the margin: stays off.
        g.observe(d + deg(7.0), d, d, 0.0);
        assert_eq!(g.limit(400.0, 0.0), 0.0);
        // Back well within (and not rising): released to just below the threshold.
        for _ in 0..SLOPE_SAMPLES {
            g.observe(d, d, d, 0.0);
        }
        let c = g.limit(400.0, 0.0);
        assert!(c > 180.0 && c < 200.0, "{c}");
    }

    /// Without a calibration the cut is in proportion to how far the prediction is over:
    /// an arm predicted 8–9° over a 50° peak keeps about 85 % of its width (a fixed 30 %
    /// cut dropped such an arm 20° below the trajectory), and one predicted far over
    /// loses at most 30 % in one cut.
    #[test]
    fn without_a_curve_a_cut_is_in_proportion_to_the_prediction() {
        let deg = |x: f64| x.to_radians();
        let first_cut = |rise_deg_per_sample: f64| {
            let mut g = OvershootGuard::new(10.0);
            let d = deg(50.0);
            let mut y = d + deg(5.0);
            for _ in 0..SLOPE_SAMPLES {
                g.observe(y, d, d, 600.0);
            }
            loop {
                y += deg(rise_deg_per_sample);
                if let Some(c) = g.observe(y, d, d, 600.0) {
                    return (c, (y - d).to_degrees());
                }
            }
        };
        let (slow, over) = first_cut(0.02);
        assert!(over < 10.0, "cut before the margin: {over}°");
        assert!(slow > 0.8 * 600.0 && slow < 0.9 * 600.0, "{slow}");
        // Held 8.5° over a 10° trajectory (18.5° for 10°): the deepest cut, 30 %.
        let mut g = OvershootGuard::new(10.0);
        let d = deg(10.0);
        let cap = (0..CUT_PERSIST_SAMPLES).find_map(|_| g.observe(d + deg(8.5), d, d, 400.0));
        assert_eq!(cap, Some(NO_CURVE_CUT.0 * 400.0), "{cap:?}");
    }

    #[test]
    fn the_fall_after_a_cut_is_the_guards_until_the_arm_is_back_near_the_desired_angle() {
        // Desired 70° throughout; a cut at sample 10; the arm stays over until sample
        // 40, falls to 25° passing through the desired angle on the way (samples
        // 43–47, after the lag), climbs back to 69° by sample 200 and stays there; from
        // sample 260 it sags to 60° (the input's own error).
        let n = 400;
        let d = vec![70f64.to_radians(); n];
        let y: Vec<f64> = (0..n)
            .map(|i| {
                let deg = match i {
                    0..=40 => 75.0,
                    41..=90 => 75.0 - (i - 40) as f64,
                    91..=200 => 25.0 + 44.0 * (i - 90) as f64 / 110.0,
                    201..=259 => 69.0,
                    _ => 60.0,
                };
                deg.to_radians()
            })
            .collect();
        let mut g = vec![false; n];
        g[10] = true;
        mark_recovery(&mut g, &d, &y);
        assert!(g[11..=LAG_SAMPLES + 10].iter().all(|&x| x), "the lag");
        assert!(
            g[40..=200].iter().all(|&x| x),
            "the fall through the desired angle and the catch-up"
        );
        assert!(
            !g[260..].iter().any(|&x| x),
            "the sag after the arm was back is the input's"
        );
        // Without a cut nothing is marked.
        let mut none = vec![false; n];
        mark_recovery(&mut none, &d, &y);
        assert!(!none.iter().any(|&x| x));
        // The catch-up is bounded: an arm that never comes back is the guard's for 3 s.
        let low = vec![10f64.to_radians(); n];
        let mut g = vec![false; n];
        g[0] = true;
        mark_recovery(&mut g, &d, &low);
        assert!(g[LAG_SAMPLES + RECOVERY_SAMPLES]);
        assert!(!g[LAG_SAMPLES + RECOVERY_SAMPLES + 1]);
    }

    #[test]
    fn ends_the_trial_when_the_arm_stays_over() {
        let mut g = OvershootGuard::new(10.0);
        let d = 0.5;
        for _ in 0..END_SAMPLES + 1 {
            g.observe(d + 12f64.to_radians(), d, d, 0.0);
        }
        assert!(g.ended());
        assert_eq!(g.trials_ended, 1);
        assert_eq!(g.limit(300.0, 0.0), 0.0);
        g.new_trial();
        assert!(!g.ended());
        assert_eq!(g.limit(300.0, 0.0), 300.0);
    }

    #[test]
    fn one_noisy_sample_over_the_cut_level_does_not_cut_a_prediction_that_holds_does() {
        // Near a peak, 4° over and rising slowly; one goniometer sample 0.6° high lends
        // the slope enough to put the prediction just over the cut level.
        let mut g = OvershootGuard::new(10.0);
        g.set_recruitment(Recruitment::from_calibration(200.0, 270.0));
        let d = 1.0;
        let deg = |x: f64| x.to_radians();
        let mut y = d + deg(3.0);
        for _ in 0..SLOPE_SAMPLES {
            y += deg(0.1);
            assert_eq!(g.observe(y, d, d, 260.0), None);
        }
        assert_eq!(g.observe(y + deg(0.6), d, d, 260.0), None, "one sample");
        assert_eq!(g.episodes, 0);
        assert_eq!(g.limit(260.0, 260.0), 260.0);
        // A prediction that stays over for the persistence time is cut.
        let mut cut = None;
        for _ in 0..CUT_PERSIST_SAMPLES {
            y += deg(0.3);
            cut = cut.or(g.observe(y, d, d, 260.0));
        }
        assert_eq!(cut, Some(260.0 - CUT_SPANS * 70.0));
        assert_eq!(g.episodes, 1);
    }

    #[test]
    fn one_noisy_sample_over_the_off_level_cuts_a_prediction_that_holds_switches_off() {
        // A tiring arm held 7° over a plateau: one goniometer sample 2.5° high lends the
        // slope a prediction over margin + 1°. Switching off there dropped such an arm
        // 30° below the plateau; a cut is enough.
        let deg = |x: f64| x.to_radians();
        let d = 1.0;
        let held = |g: &mut OvershootGuard| {
            g.set_recruitment(Recruitment::from_calibration(200.0, 270.0));
            for _ in 0..SLOPE_SAMPLES {
                assert_eq!(g.observe(d + deg(7.0), d, d, 260.0), None);
            }
        };
        let mut g = OvershootGuard::new(10.0);
        held(&mut g);
        let cut = g.observe(d + deg(9.5), d, d, 260.0);
        assert_eq!(cut, Some(260.0 - CUT_SPANS * 70.0), "cut, not off");
        for _ in 0..5 {
            g.observe(d + deg(7.0), d, d, 260.0);
        }
        assert!(g.limit(260.0, 260.0) > 200.0, "still on");
        // Rising fast (50°/s) below the margin: off on the prediction.
        let mut g = OvershootGuard::new(10.0);
        held(&mut g);
        for i in 1..=5 {
            g.observe(d + deg(7.0 + 0.5 * i as f64), d, d, 260.0);
        }
        assert_eq!(g.limit(260.0, 260.0), 0.0, "off");
        // Rising slowly (15°/s) and staying predicted over margin + 1°: off as well,
        // before the angle itself reaches the margin.
        let mut g = OvershootGuard::new(10.0);
        g.set_recruitment(Recruitment::from_calibration(200.0, 270.0));
        let mut y = 5.0;
        for _ in 0..SLOPE_SAMPLES {
            assert_eq!(g.observe(d + deg(y), d, d, 260.0), None);
        }
        for _ in 0..30 {
            y += 0.15;
            g.observe(d + deg(y), d, d, 260.0);
        }
        assert!(y < 10.0);
        assert_eq!(g.limit(260.0, 260.0), 0.0, "a slow rise held over");
        // The angle itself over the margin switches off at once.
        let mut g = OvershootGuard::new(10.0);
        held(&mut g);
        g.observe(d + deg(10.5), d, d, 260.0);
        assert_eq!(g.limit(260.0, 260.0), 0.0, "over the margin");
    }

    #[test]
    fn the_rise_is_limited_in_recruitment_spans() {
        let mut g = OvershootGuard::new(10.0);
        // Below the threshold anything goes; above it 4 spans a second.
        assert_eq!(g.limit(500.0, 100.0), 500.0);
        g.set_recruitment(Recruitment::from_calibration(200.0, 270.0));
        assert!((g.limit(500.0, 100.0) - (186.0 + 2.8)).abs() < 1e-9);
        assert!((g.limit(500.0, 230.0) - 232.8).abs() < 1e-9);
        assert_eq!(g.limit(150.0, 230.0), 150.0);
    }
}
