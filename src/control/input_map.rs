//! Input maps: the recruitment-curve side of the Hammerstein model as a model-based ILC
//! sees it (docs/METHOD.md). The ILC learns a LAD input p; the map turns it into pulse
//! widths u = f⁻¹(p). [`ModelMap`] takes NN1/NN2 (NPOILC) or the polynomial (PPOILC)
//! from the identified model and runs the online update; [`RobustMap`] adds the
//! robustifications fes-ilc uses by default.

use super::{ArxFilter, TrialData};
use crate::model::hammerstein::HammersteinModel;
use crate::model::{IrcKind, Lad};

/// The recruitment-curve side of a Hammerstein model as seen by a model-based ILC:
/// forward u → w and its inverse w → u, optionally re-identified from each trial.
pub trait InputMap: Send {
    fn forward(&self, u_us: &[f64]) -> Vec<f64>;
    fn inverse(&self, p: &[f64]) -> Vec<f64>;
    /// The LAD the ILC update should use (may change with online updates).
    fn lad(&self) -> ArxFilter;
    /// Robustifications of the map, for the controller's description ("" = none).
    fn describe(&self) -> String {
        String::new()
    }
    /// The Hammerstein model behind the map, if it has one.
    fn model(&self) -> Option<&crate::model::HammersteinModel> {
        None
    }
    /// Learn from a finished trial (the online model update, docs/METHOD.md); returns a
    /// log line. Fixed maps learn nothing.
    fn learn(&mut self, _trial: &TrialData<'_>) -> Option<String> {
        None
    }
}

/// The model as an [`InputMap`], updated online from every trial.
pub struct ModelMap {
    pub model: HammersteinModel,
    anchor: HammersteinModel,
    kind: IrcKind,
    online: bool,
}

impl ModelMap {
    pub fn new(model: HammersteinModel, kind: IrcKind, online: bool) -> Self {
        Self {
            anchor: model.clone(),
            model,
            kind,
            online,
        }
    }
}

pub fn arx_of(lad: &Lad) -> ArxFilter {
    ArxFilter::new(lad.a.clone(), lad.b.clone())
}

impl InputMap for ModelMap {
    fn model(&self) -> Option<&HammersteinModel> {
        Some(&self.model)
    }
    fn forward(&self, u_us: &[f64]) -> Vec<f64> {
        match self.kind {
            IrcKind::Nn => self.model.irc(u_us),
            IrcKind::Poly => self.model.poly_irc(u_us),
        }
    }
    fn inverse(&self, p: &[f64]) -> Vec<f64> {
        match self.kind {
            IrcKind::Nn => self.model.inverse_irc(p),
            IrcKind::Poly => self.model.poly_inverse(p),
        }
    }
    fn lad(&self) -> ArxFilter {
        match self.kind {
            IrcKind::Nn => arx_of(self.model.lad()),
            IrcKind::Poly => arx_of(self.model.poly_lad()),
        }
    }
    fn learn(&mut self, t: &TrialData<'_>) -> Option<String> {
        if !self.online || self.kind != IrcKind::Nn {
            return None;
        }
        let r = self
            .model
            .update_online(t.applied_us, t.measured_rad, &self.anchor);
        Some(format!(
            "NN1/NN2 online update {:.1} ms: prediction MSE {:.2e} → {:.2e} rad²",
            r.millis, r.mse_before_rad2, r.mse_after_rad2
        ))
    }
}

/// Robustifications of the NN map (all optional, named in the controller's description).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Robust {
    /// Invert with the monotone numerical inverse of NN1's static curve (with a linear
    /// extension past the top of NN1's monotone range so the ILC can still push) instead
    /// of NN2. The forward map is the same curve, so forward(inverse(p)) = p exactly and
    /// anti-windup (p from the applied input) loses nothing. NN2 is only an
    /// approximation of that inverse: any gap d(p) = f(NN2(p)) − p is re-created every
    /// trial after the anti-windup and the ILC settles with the error that offsets it
    /// (accepting NN2 within 2 % of the curve's span left 1.2–1.5° on steep arms).
    pub static_inverse: bool,
    /// Refit the LAD after every trial from this session's (f(u), y) with the
    /// output-error fit, kept only if CB > 0, the poles are a plausible pair and the fit
    /// beats the current LAD on the same data.
    pub refit_lad: bool,
    /// Exploration limit: never ask for more than [`EXPLORE_US`] above the largest
    /// pulse width applied so far in the session (the model is only trusted on the
    /// range it has seen data from).
    pub explore_limit: bool,
    /// Fatigue drift: the muscle's gain falls from trial to trial when the rest is too
    /// short for full recovery, so an ILC that corrects the last trial's error falls
    /// short again on the next one (a ramp in the iteration domain). A second
    /// iteration-domain (leaky) integrator on the tracking gain s = ⟨y, y_d⟩/⟨y_d, y_d⟩
    /// removes much of that lag: from trial 2 on the expected muscle gain becomes
    /// √(previous · √s) and the next input asks for correspondingly more (within
    /// [`DRIFT_RANGE`]); samples where the input sat at its maximum are left out.
    /// Half strength (√s, not s): the ILC step already corrects the same trial's error,
    /// and at full strength the two together over-corrected a steep arm, which then
    /// overshot and undershot by turns.
    pub fatigue_drift: bool,
}

/// Range of the expected muscle gain the drift compensation may assume.
pub const DRIFT_RANGE: (f64, f64) = (0.7, 1.1);

/// The share of the desired movement (by ⟨y_d, y_d⟩) that must be free of the overshoot
/// guard and of the input's maximum for a trial the guard cut to update the drift
/// estimate.
pub const DRIFT_MIN_SHARE: f64 = 0.5;

/// How far past the largest pulse width seen so far an input may go (µs per trial).
pub const EXPLORE_US: f64 = 100.0;

/// NN1's static curve made strictly monotone on a grid, with a linear extension.
#[derive(Debug, Clone)]
struct StaticCurve {
    step_us: f64,
    w: Vec<f64>,
    slope_ext: f64,
}

impl StaticCurve {
    fn new(model: &HammersteinModel, u_top: f64) -> Self {
        let step_us = 2.0;
        let n = (u_top / step_us).ceil() as usize + 1;
        let s: Vec<f64> = (0..n)
            .map(|i| model.irc(&[i as f64 * step_us; 4])[3])
            .collect();
        // Mean slope over the range; flat (dead-zone, saturated) or falling parts get a
        // floor of a quarter of it so the curve is strictly increasing, and the
        // extension past the range continues at half of it.
        let span = (s.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - s[0]).max(1e-6);
        let mean_slope = span / (step_us * (n - 1).max(1) as f64);
        let floor = 0.25 * mean_slope * step_us;
        let mut w = Vec::with_capacity(n);
        w.push(s[0]);
        for i in 1..n {
            let prev = w[i - 1];
            w.push(prev + (s[i] - s[i - 1]).max(floor));
        }
        Self {
            step_us,
            w,
            slope_ext: 0.5 * mean_slope,
        }
    }
    fn forward(&self, u: f64) -> f64 {
        let n = self.w.len();
        let x = (u.max(0.0)) / self.step_us;
        let i = x.floor() as usize;
        if i + 1 >= n {
            return self.w[n - 1] + self.slope_ext * (u - (n - 1) as f64 * self.step_us);
        }
        let f = x - i as f64;
        self.w[i] * (1.0 - f) + self.w[i + 1] * f
    }
    fn inverse(&self, p: f64) -> f64 {
        let n = self.w.len();
        if p <= self.w[0] {
            return 0.0;
        }
        if p >= self.w[n - 1] {
            return (n - 1) as f64 * self.step_us + (p - self.w[n - 1]) / self.slope_ext;
        }
        let i = self.w.partition_point(|&v| v <= p).saturating_sub(1);
        let f = (p - self.w[i]) / (self.w[i + 1] - self.w[i]).max(1e-300);
        (i as f64 + f) * self.step_us
    }
}

/// [`ModelMap`] with the robustifications of [`Robust`].
pub struct RobustMap {
    pub inner: ModelMap,
    pub robust: Robust,
    /// Upper end of the curve and of every inverse (µs).
    u_top: f64,
    curve: StaticCurve,
    history: Vec<(Vec<f64>, Vec<f64>)>,
    pub lad_refits: usize,
    u_seen_max: Option<f64>,
    /// Expected muscle gain of the next trial relative to the model (1 = no drift).
    pub drift: f64,
}

impl RobustMap {
    pub fn new(inner: ModelMap, robust: Robust, u_top: f64) -> Self {
        let curve = StaticCurve::new(&inner.model, inner.model.u_max_us);
        Self {
            inner,
            robust,
            u_top,
            curve,
            history: Vec::new(),
            lad_refits: 0,
            u_seen_max: None,
            drift: 1.0,
        }
    }

    fn describe_map(&self) -> String {
        let mut v = vec![];
        if self.robust.static_inverse {
            v.push(
                "exact inverse of NN1's monotone static curve (linear extension past NN1's range)",
            );
        }
        if self.robust.refit_lad {
            v.push(
                "LAD refitted per trial (output-error fit, CB > 0 and plausible poles required)",
            );
        }
        if self.robust.explore_limit {
            v.push("exploration limit +100 µs past the largest input seen");
        }
        if self.robust.fatigue_drift {
            v.push("fatigue drift compensation (leaky half-strength integrator on the tracking gain, 0.7–1.1)");
        }
        if self.inner.online {
            v.push("NN1/NN2 online update");
        }
        v.join(", ")
    }

    fn refit(&mut self) -> Option<String> {
        let data: Vec<(Vec<f64>, Vec<f64>)> = self
            .history
            .iter()
            .map(|(u, y)| (self.forward(u), y.clone()))
            .collect();
        let refs: Vec<(&[f64], &[f64])> = data
            .iter()
            .map(|(w, y)| (w.as_slice(), y.as_slice()))
            .collect();
        let fit = Lad::fit(&refs)?;
        let cur = self.inner.model.lad().clone();
        let cur_mse = if cur.is_stable() {
            cur.oe_mse(&refs)
        } else {
            f64::INFINITY
        };
        let l = &fit.lad;
        let ok = fit.plausible
            && l.b.first().is_some_and(|b| *b > 0.0)
            && l.dc_gain() > 0.0
            && fit.oe_mse < cur_mse;
        if !ok {
            return Some(format!(
                "LAD refit rejected (plausible {}, CB {:.2e}, MSE {:.2e} vs {:.2e})",
                fit.plausible,
                l.b.first().copied().unwrap_or(0.0),
                fit.oe_mse,
                cur_mse
            ));
        }
        let m = &self.inner.model;
        // Only the LAD's shape is taken: with unit DC gain it cannot trade gain with the
        // online-updated NN1 (refitted freely, its DC gain drifted 0.78 → 0.51 over a
        // session while NN1 grew to match, and the unimpaired subjects crept).
        let (shape, _) = fit.lad.with_unit_dc_gain();
        let mut nm = HammersteinModel::from_parts(
            shape,
            m.nn1().clone(),
            m.nn2().clone(),
            m.poly().clone(),
            m.poly_lad().clone(),
            m.ts_s,
            m.u_max_us,
            m.provenance.clone(),
        );
        nm.online_updates = m.online_updates;
        self.inner.model = nm;
        self.lad_refits += 1;
        Some(format!(
            "LAD refit: MSE {:.2e} → {:.2e} rad², dc {:.3}",
            cur_mse,
            fit.oe_mse,
            fit.lad.dc_gain()
        ))
    }

    /// The model side of [`InputMap::learn`]: remember the trial, refit the LAD if
    /// enabled, run the inner map's online update and rebuild the static curve from it.
    fn learn_model(&mut self, t: &TrialData<'_>) -> Option<String> {
        let (applied_us, measured_rad) = (t.applied_us, t.measured_rad);
        let mut notes = vec![];
        let m = applied_us.iter().cloned().fold(0.0, f64::max);
        self.u_seen_max = Some(self.u_seen_max.unwrap_or(0.0).max(m));
        self.history
            .push((applied_us.to_vec(), measured_rad.to_vec()));
        if self.history.len() > 3 {
            self.history.remove(0);
        }
        if self.robust.refit_lad
            && let Some(n) = self.refit()
        {
            notes.push(n);
        }
        if let Some(n) = self.inner.learn(t) {
            notes.push(n);
            self.curve = StaticCurve::new(&self.inner.model, self.inner.model.u_max_us);
        }
        (!notes.is_empty()).then(|| notes.join("; "))
    }

    /// The drift integrator of [`Robust::fatigue_drift`].
    fn track_drift(&mut self, t: &TrialData<'_>) -> Option<String> {
        let (desired, applied, measured) = (t.desired_rad, t.applied_us, t.measured_rad);
        // From trial 2 on: the first trial's shortfall is the model's, which the ILC
        // step itself corrects (`history` holds the trials before this one).
        if !self.robust.fatigue_drift || self.history.is_empty() {
            return None;
        }
        // Where the input sat on a plateau at its maximum the limiter clamped it: no more
        // can be asked there, so those samples (and the 0.5 s the arm lags behind them)
        // say nothing about the gain the next input should assume.
        let top = applied.iter().cloned().fold(0.0f64, f64::max);
        let at_top: Vec<usize> = (0..applied.len())
            .filter(|&k| top > 0.0 && applied[k] >= top - 1.0)
            .collect();
        let mut usable = vec![true; desired.len().min(measured.len())];
        if at_top.len() * 100 >= applied.len().max(1) {
            const LAG: usize = 50;
            for &k in &at_top {
                let lo = k.saturating_sub(LAG);
                let hi = (k + LAG + 1).min(usable.len());
                usable[lo.min(hi)..hi].iter_mut().for_each(|u| *u = false);
            }
        }
        // Where the overshoot guard shaped the input (and while the arm recovered from the
        // cut) the shortfall is the guard's, not the muscle's: counted as fatigue it asks
        // for more input, which the guard cuts again (a steep, lightly damped arm the guard
        // cut in every trial read tracking gains of 0.58–0.74, and its expected muscle gain
        // fell to 0.80 while the guard's episodes grew).
        let guarded = |k: usize| t.guarded.get(k).copied().unwrap_or(false);
        let (mut all, mut dd, mut yd) = (0.0, 0.0, 0.0);
        for (k, ok) in usable.iter().enumerate() {
            all += desired[k] * desired[k];
            if *ok && !guarded(k) {
                dd += desired[k] * desired[k];
                yd += desired[k] * measured[k];
            }
        }
        let cut = (0..usable.len()).any(guarded);
        if cut && dd < DRIFT_MIN_SHARE * all {
            // Too little of the movement says anything about the muscle: no new shortfall,
            // so the estimate leaks back towards 1 (a held estimate below 1 would go on
            // raising every next input through the anti-windup base).
            self.drift = self.drift.sqrt().clamp(DRIFT_RANGE.0, DRIFT_RANGE.1);
            return Some(format!(
                "fatigue drift: {:.0} % of the movement free of the guard and the maximum, no new estimate; expected muscle gain {:.3}",
                100.0 * dd / all.max(1e-12),
                self.drift
            ));
        }
        if dd <= 1e-9 || !yd.is_finite() {
            return None;
        }
        let s = (yd / dd).clamp(0.5, 1.5);
        // Leaky: half of the old estimate is forgotten every trial, so a shortfall that
        // stops (fatigue reaching its steady state) lets the estimate return to 1
        // instead of compounding. Half strength: √s.
        self.drift = (self.drift.sqrt() * s.powf(0.25)).clamp(DRIFT_RANGE.0, DRIFT_RANGE.1);
        Some(format!(
            "fatigue drift: tracking gain {s:.3}, expected muscle gain {:.3}",
            self.drift
        ))
    }
}

impl InputMap for RobustMap {
    fn model(&self) -> Option<&HammersteinModel> {
        self.inner.model()
    }
    fn learn(&mut self, t: &TrialData<'_>) -> Option<String> {
        let drift = self.track_drift(t);
        let rest = self.learn_model(t);
        match (drift, rest) {
            (Some(a), Some(b)) => Some(format!("{b}; {a}")),
            (a, b) => a.or(b),
        }
    }
    fn describe(&self) -> String {
        self.describe_map()
    }
    fn forward(&self, u_us: &[f64]) -> Vec<f64> {
        if self.robust.static_inverse {
            u_us.iter().map(|&u| self.curve.forward(u)).collect()
        } else {
            self.inner.forward(u_us)
        }
    }
    fn inverse(&self, p: &[f64]) -> Vec<f64> {
        if !self.robust.static_inverse {
            return self.inner.inverse(p);
        }
        let scaled: Vec<f64>;
        let p = if self.drift != 1.0 {
            // Ask for what the weaker (or stronger) muscle needs to deliver p.
            let base = self.curve.w[0];
            scaled = p.iter().map(|&v| base + (v - base) / self.drift).collect();
            &scaled[..]
        } else {
            p
        };
        let cap = match (self.robust.explore_limit, self.u_seen_max) {
            (true, Some(m)) => (m + EXPLORE_US).min(self.u_top),
            _ => self.u_top,
        };
        p.iter()
            .map(|&p| self.curve.inverse(p).clamp(0.0, cap))
            .collect()
    }
    fn lad(&self) -> ArxFilter {
        self.inner.lad()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::hammerstein::Provenance;
    use crate::model::lad::Lad;
    use crate::model::mlp::Mlp;
    use crate::model::poly::PolyIrc;

    /// NN1 a monotone sigmoid w = 0.9 + 0.8·tanh((ū − 250)/250) over its four taps; NN2
    /// a network that answers 240 µs whatever it is asked (a poor inverse).
    fn model() -> HammersteinModel {
        let mut nn1 = Mlp::new(4, 1, (0.0, 500.0), (0.9, 0.8), 1);
        nn1.params = vec![0.25, 0.25, 0.25, 0.25, 0.0, 1.0, 0.0];
        let mut nn2 = Mlp::new(4, 1, (0.0, 1.8), (240.0, 100.0), 2);
        nn2.params.iter_mut().for_each(|v| *v = 0.0);
        let prov = Provenance {
            config: serde_json::json!({}),
            seed: 1,
            subjects: vec![],
            crate_version: "test".into(),
            e_mse_rad2: 1e-3,
            poly_e_mse_rad2: 1e-2,
            recursions: 1,
            poly_recursions: 1,
        };
        HammersteinModel::from_parts(
            Lad::critically_damped(0.97),
            nn1,
            nn2,
            PolyIrc::linear(0.002, 500.0),
            Lad::critically_damped(0.97),
            0.01,
            500.0,
            prov,
        )
    }

    fn map() -> RobustMap {
        let robust = Robust {
            static_inverse: true,
            ..Robust::default()
        };
        RobustMap::new(ModelMap::new(model(), IrcKind::Nn, false), robust, 1000.0)
    }

    #[test]
    fn the_inverse_is_exact_on_the_forward_curve() {
        // The anti-windup maps the applied input forward and the next input back: any gap
        // between the two is an error the ILC settles with. 1 % of the curve's span next
        // to NN2's constant answer was accepted from NN2 before.
        let m = map();
        let span = m.curve.w[m.curve.w.len() - 1] - m.curve.w[0];
        let near_nn2 = m.forward(&[240.0])[0] + 0.01 * span;
        let mut ps: Vec<f64> = (1..100)
            .map(|i| m.curve.w[0] + span * i as f64 / 100.0)
            .collect();
        ps.push(near_nn2);
        let back = m.forward(&m.inverse(&ps));
        for (p, b) in ps.iter().zip(&back) {
            assert!((p - b).abs() <= 1e-9 * span, "p {p} → {b}");
        }
    }

    #[test]
    fn inputs_round_trip_through_the_map() {
        // Every pulse width on the monotone part comes back as itself: the ILC's next
        // input for a zero step is the input it applied.
        let m = map();
        let u: Vec<f64> = (0..=40).map(|i| 5.0 + 12.0 * i as f64).collect();
        let back = m.inverse(&m.forward(&u));
        for (a, b) in u.iter().zip(&back) {
            assert!((a - b).abs() < 1e-6, "{a} µs → {b} µs");
        }
    }

    fn trial_with<'a>(d: &'a [f64], u: &'a [f64], y: &'a [f64], g: &'a [bool]) -> TrialData<'a> {
        TrialData {
            desired_rad: d,
            applied_us: u,
            measured_rad: y,
            guarded: g,
        }
    }

    #[test]
    fn a_shortfall_the_guard_caused_is_not_taken_for_fatigue() {
        // Two trials of a bell the arm follows at 0.7 of the desired angle. Where that
        // shortfall is the muscle's the drift estimate falls; where the guard shaped most
        // of the movement (and the arm fell after its cut) it is left as it was.
        let d: Vec<f64> = (0..400)
            .map(|k| 0.8 * (-((k as f64 - 200.0) / 60.0).powi(2)).exp())
            .collect();
        let y: Vec<f64> = d.iter().map(|v| 0.7 * v).collect();
        // Not on a plateau at its maximum (the limiter's samples are left out anyway).
        let u: Vec<f64> = (0..d.len()).map(|k| 150.0 + 0.5 * k as f64).collect();
        let free = vec![false; d.len()];
        let mut guarded = free.clone();
        guarded[120..300].iter_mut().for_each(|g| *g = true);

        let mut tiring = map();
        tiring.robust.fatigue_drift = true;
        let mut cut = map();
        cut.robust.fatigue_drift = true;
        for _ in 0..2 {
            tiring.learn(&trial_with(&d, &u, &y, &free));
            cut.learn(&trial_with(&d, &u, &y, &guarded));
        }
        assert!(
            tiring.drift < 0.95,
            "a muscle shortfall: drift {}",
            tiring.drift
        );
        assert_eq!(cut.drift, 1.0, "a guard's shortfall");
    }
}
