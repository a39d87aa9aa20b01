//! Forearm mechanics in the vertical plane, integrated with fixed-step RK4 (1 ms).
//!
//! Two APIs: [`SimulatedArm`] is stepped by a real-time loop (command a pulse width,
//! advance, read the goniometer); [`simulate_trial`] runs a whole trial in one call.

use super::{
    ActivationDynamics, Fatigue, Goniometer, MomentScaling, RecruitmentCurve, SubjectParams,
};
use serde::{Deserialize, Serialize};

const G: f64 = 9.81;
/// Stimulator pulse period: 40 Hz (the pulse width is held between pulses).
pub const PULSE_PERIOD_S: f64 = 1.0 / 40.0;
/// Internal integration step (upper bound: steps also break at every pulse and sample
/// time). 5 ms keeps ω·h ≤ 0.1 for the fastest mode (joint-limit spring near extension,
/// ~20 rad/s); against 1 ms it moved the angle by at most 1.6e-4° over 30 basis signals
/// per built-in subject (`cargo run --release --example rk4_probe`) and runs 4.5× faster.
pub const RK4_STEP_S: f64 = 0.005;

/// How the simulated subject is run: everything that is not a property of the arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Fatigue on (default) or off.
    pub fatigue: bool,
    /// Goniometer noise σ (degrees).
    pub noise_deg: f64,
    /// Goniometer offset (degrees), unknown to the controller until zeroing.
    pub offset_deg: f64,
    /// Probability that a goniometer sample is missing.
    pub dropout_prob: f64,
    /// Electrode placement quality q ∈ (0, 1].
    pub electrode_quality: f64,
    /// σ of a slowly varying disturbance torque (N·m); 0 = none.
    pub disturbance_nm: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            fatigue: true,
            noise_deg: 0.3,
            offset_deg: 2.5,
            dropout_prob: 0.0,
            electrode_quality: 1.0,
            disturbance_nm: 0.0,
        }
    }
}

impl SimConfig {
    /// No noise, no offset, no fatigue: for tests that compare against hand calculations.
    pub fn ideal() -> Self {
        Self {
            fatigue: false,
            noise_deg: 0.0,
            offset_deg: 0.0,
            ..Self::default()
        }
    }
}

/// State: θ, θ̇, activation z and ż, fitness φ.
#[derive(Debug, Clone, Copy, PartialEq)]
struct State {
    theta: f64,
    theta_dot: f64,
    z: f64,
    z_dot: f64,
    phi: f64,
}

/// The simulated subject, stepped in time.
#[derive(Debug, Clone)]
pub struct SimulatedArm {
    params: SubjectParams,
    config: SimConfig,
    irc: RecruitmentCurve,
    lad: ActivationDynamics,
    fm: MomentScaling,
    fatigue: Fatigue,
    goniometer: Goniometer,
    state: State,
    /// Time since creation (s).
    t: f64,
    /// Latest commanded pulse width (µs) and the one the last pulse used.
    commanded_us: f64,
    held_us: f64,
    next_pulse_t: f64,
    disturbance: f64,
    dist_rng: rand_chacha::ChaCha8Rng,
    /// The target the person is shown now, if any (their voluntary effort follows it).
    shown: Option<ShownTarget>,
    /// Phase of the tremor (rad), drawn from the seed.
    tremor_phase: f64,
}

/// A target shown to the person: `desired[k]` (zeroed, rad) is the angle asked for at
/// `start_t + (k + 1)·ts`, relative to the relaxed arm at `base_rad`.
#[derive(Debug, Clone)]
struct ShownTarget {
    start_t: f64,
    ts: f64,
    base_rad: f64,
    desired: std::sync::Arc<Vec<f64>>,
}

impl ShownTarget {
    /// The target angle (true joint angle, rad) at time `t`; `None` outside the target.
    fn angle(&self, t: f64) -> Option<f64> {
        let x = (t - self.start_t) / self.ts - 1.0;
        let n = self.desired.len();
        if n == 0 || x < -1.0 || x > (n - 1) as f64 {
            return None;
        }
        // Before the first sample the target rises from the rest angle (0).
        let at = |i: isize| -> f64 {
            if i < 0 {
                0.0
            } else {
                self.desired[(i as usize).min(n - 1)]
            }
        };
        let i = x.floor();
        let f = x - i;
        let i = i as isize;
        Some(self.base_rad + at(i) * (1.0 - f) + at(i + 1) * f)
    }
}

impl SimulatedArm {
    /// A relaxed arm at its passive equilibrium, fully fit.
    pub fn new(params: SubjectParams, config: SimConfig, seed: u64) -> Self {
        use rand::SeedableRng;
        let mut arm = Self {
            irc: params.recruitment(),
            lad: params.activation(),
            fm: params.moment_scaling(),
            fatigue: params.fatigue(),
            goniometer: Goniometer::new(
                config.offset_deg,
                config.noise_deg,
                config.dropout_prob,
                seed,
            ),
            state: State {
                theta: 0.0,
                theta_dot: 0.0,
                z: 0.0,
                z_dot: 0.0,
                phi: 1.0,
            },
            t: 0.0,
            commanded_us: 0.0,
            held_us: 0.0,
            next_pulse_t: 0.0,
            disturbance: 0.0,
            dist_rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed.wrapping_add(0x5eed)),
            shown: None,
            tremor_phase: (seed % 6283) as f64 / 1000.0,
            params,
            config,
        };
        arm.state.theta = arm.relaxed_equilibrium();
        arm
    }

    pub fn params(&self) -> &SubjectParams {
        &self.params
    }
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Change electrode placement quality (the operator moved the electrodes).
    pub fn set_electrode_quality(&mut self, q: f64) {
        self.config.electrode_quality = q.clamp(0.01, 1.0);
    }

    /// Show the person a target from now on: `desired[k]` (zeroed angle, rad) is asked
    /// for `(k + 1)·ts` seconds from now; `None` shows none. A person with voluntary
    /// effort ([`SubjectParams::voluntary`]) tries to follow it (docs/SUBJECT.md).
    pub fn show_target(&mut self, desired: Option<std::sync::Arc<Vec<f64>>>, ts: f64) {
        self.shown = desired.map(|desired| ShownTarget {
            start_t: self.t,
            ts,
            base_rad: self.relaxed_equilibrium(),
            desired,
        });
    }

    /// The person's own torque at time `t` (N·m): their fraction of the torque that
    /// following the shown target `delay` earlier needs (inverse dynamics of the
    /// passive arm along the target), plus their tremor while they try.
    fn voluntary_torque(&self, t: f64) -> f64 {
        let p = &self.params;
        let Some(shown) = self.shown.as_ref().filter(|_| p.voluntary()) else {
            return 0.0;
        };
        let s = t - p.voluntary_delay_s;
        let h = shown.ts;
        let (Some(a), Some(b), Some(c)) = (shown.angle(s - h), shown.angle(s), shown.angle(s + h))
        else {
            return 0.0;
        };
        let vel = (c - a) / (2.0 * h);
        let acc = (c - 2.0 * b + a) / (h * h);
        let need = p.inertia_kgm2 * acc - self.passive_torque(b, vel);
        let tremor = if p.tremor_nm > 0.0 {
            p.tremor_nm * (std::f64::consts::TAU * p.tremor_hz * t + self.tremor_phase).sin()
        } else {
            0.0
        };
        p.voluntary_fraction * need + tremor
    }

    /// Static angle where gravity, passive springs and the given muscle torque balance.
    pub fn static_angle(&self, muscle_torque: f64) -> f64 {
        // Net torque is strictly decreasing in θ for the docs/SUBJECT.md parameter ranges: bisect.
        let (mut lo, mut hi) = (-0.5, self.params.theta_max_rad + 0.3);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if self.static_torque(mid, muscle_torque) > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }

    /// Relaxed (no stimulation) equilibrium angle (rad).
    pub fn relaxed_equilibrium(&self) -> f64 {
        self.static_angle(0.0)
    }

    /// Static angle for a constant pulse width (fully fit muscle).
    pub fn static_angle_for_pw(&self, pw_us: f64) -> f64 {
        let q = self.config.electrode_quality;
        let demand = q * self.irc.torque(pw_us / q.sqrt());
        // Solve θ with F_m(θ, 0)·demand acting.
        let (mut lo, mut hi) = (-0.5, self.params.theta_max_rad + 0.3);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            let tau = demand * self.fm.factor(mid, 0.0);
            if self.static_torque(mid, tau) > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }

    fn passive_torque(&self, theta: f64, theta_dot: f64) -> f64 {
        let p = &self.params;
        let k = if theta < p.neutral_rad {
            p.stiffness_ext_nm_per_rad
        } else {
            p.stiffness_flex_nm_per_rad
        };
        let spasticity = p.spasticity_nms_per_rad * (-theta_dot - p.spasticity_vth_rad_s).max(0.0);
        -p.mass_kg * G * p.com_m * theta.sin()
            - p.damping_nms_per_rad * theta_dot
            - k * (theta - p.neutral_rad)
            + p.ext_limit_k1_nm * (-p.ext_limit_k2_per_rad * theta).exp()
            - p.flex_limit_k3_nm * (-p.flex_limit_k4_per_rad * (p.theta_max_rad - theta)).exp()
            + spasticity
    }

    fn static_torque(&self, theta: f64, muscle: f64) -> f64 {
        muscle + self.passive_torque(theta, 0.0)
    }

    fn derivative(&self, s: &State, demand: f64, voluntary: f64) -> State {
        let p = &self.params;
        let (dz, dzdot) = self.lad.derivative(s.z, s.z_dot, demand);
        let phi = if self.config.fatigue { s.phi } else { 1.0 };
        let muscle = phi
            * self.fm.factor(s.theta, s.theta_dot)
            * self.config.electrode_quality
            * s.z.max(0.0);
        let acc =
            (muscle + voluntary + self.passive_torque(s.theta, s.theta_dot) + self.disturbance)
                / p.inertia_kgm2;
        let dphi = if self.config.fatigue {
            self.fatigue.derivative(s.phi, s.z / p.c1_nm)
        } else {
            0.0
        };
        State {
            theta: s.theta_dot,
            theta_dot: acc,
            z: dz,
            z_dot: dzdot,
            phi: dphi,
        }
    }

    fn rk4(&mut self, h: f64) {
        let q = self.config.electrode_quality;
        let demand = self.irc.torque(self.held_us / q.sqrt());
        let s = self.state;
        let add = |a: &State, b: &State, k: f64| State {
            theta: a.theta + k * b.theta,
            theta_dot: a.theta_dot + k * b.theta_dot,
            z: a.z + k * b.z,
            z_dot: a.z_dot + k * b.z_dot,
            phi: a.phi + k * b.phi,
        };
        let (v0, v1, v2) = if self.shown.is_some() {
            (
                self.voluntary_torque(self.t),
                self.voluntary_torque(self.t + h / 2.0),
                self.voluntary_torque(self.t + h),
            )
        } else {
            (0.0, 0.0, 0.0)
        };
        let k1 = self.derivative(&s, demand, v0);
        let k2 = self.derivative(&add(&s, &k1, h / 2.0), demand, v1);
        let k3 = self.derivative(&add(&s, &k2, h / 2.0), demand, v1);
        let k4 = self.derivative(&add(&s, &k3, h), demand, v2);
        let mut n = s;
        n.theta += h / 6.0 * (k1.theta + 2.0 * k2.theta + 2.0 * k3.theta + k4.theta);
        n.theta_dot +=
            h / 6.0 * (k1.theta_dot + 2.0 * k2.theta_dot + 2.0 * k3.theta_dot + k4.theta_dot);
        n.z += h / 6.0 * (k1.z + 2.0 * k2.z + 2.0 * k3.z + k4.z);
        n.z_dot += h / 6.0 * (k1.z_dot + 2.0 * k2.z_dot + 2.0 * k3.z_dot + k4.z_dot);
        n.phi += h / 6.0 * (k1.phi + 2.0 * k2.phi + 2.0 * k3.phi + k4.phi);
        n.phi = n.phi.clamp(self.params.phi_min, 1.0);
        self.state = n;
    }

    /// Set the pulse width the stimulator will use from its next pulse on (µs).
    pub fn command(&mut self, pw_us: f64) {
        self.commanded_us = pw_us.clamp(0.0, crate::limits::hard_max_pw_us());
    }

    /// Stop output at once (emergency stop): no waiting for the next pulse.
    pub fn cut_output(&mut self) {
        self.commanded_us = 0.0;
        self.held_us = 0.0;
    }

    /// Advance time by `dt` seconds (any length; integrated in ≤ 1 ms steps).
    pub fn advance(&mut self, dt: f64) {
        let end = self.t + dt;
        while self.t < end - 1e-12 {
            if self.t >= self.next_pulse_t - 1e-12 {
                self.held_us = self.commanded_us;
                self.next_pulse_t += PULSE_PERIOD_S;
                if self.config.disturbance_nm > 0.0 {
                    use rand_distr::{Distribution, Normal};
                    // First-order random walk toward zero, ~1 s correlation.
                    let n: f64 = Normal::new(0.0, 1.0).unwrap().sample(&mut self.dist_rng);
                    let a = (-PULSE_PERIOD_S).exp();
                    self.disturbance = a * self.disturbance
                        + (1.0 - a * a).sqrt() * self.config.disturbance_nm * n;
                }
            }
            let h = RK4_STEP_S
                .min(end - self.t)
                .min(self.next_pulse_t - self.t)
                .max(1e-9);
            self.rk4(h);
            self.t += h;
        }
    }

    /// Rest with no stimulation (fatigue recovers).
    pub fn rest(&mut self, seconds: f64) {
        self.command(0.0);
        self.advance(seconds);
    }

    /// A goniometer reading now (rad, with offset and noise), `None` on dropout.
    pub fn read_goniometer(&mut self) -> Option<f64> {
        self.goniometer.read(self.state.theta)
    }

    /// True joint angle (rad), for tests and plots of the simulation itself.
    pub fn true_angle(&self) -> f64 {
        self.state.theta
    }
    pub fn angular_velocity(&self) -> f64 {
        self.state.theta_dot
    }
    pub fn fitness(&self) -> f64 {
        self.state.phi
    }
    /// Pulse width the last pulse used (µs).
    pub fn applied_pw_us(&self) -> f64 {
        self.held_us
    }
    pub fn time_s(&self) -> f64 {
        self.t
    }
    /// Goniometer offset the zeroing step should find (rad), relative to the relaxed angle.
    pub fn goniometer_offset_rad(&self) -> f64 {
        self.goniometer.offset_rad()
    }
}

/// Result of a batch trial.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialOutput {
    /// Goniometer readings y(1) … y(N) (rad, raw: offset included); a dropped sample
    /// repeats the previous reading.
    pub measured_rad: Vec<f64>,
    /// True angle θ(1) … θ(N) (rad).
    pub true_rad: Vec<f64>,
}

/// Run one trial: u(t) is applied during [t·Ts, (t+1)·Ts) and y(t+1) read at its end
/// (relative degree 1, docs/METHOD.md).
pub fn simulate_trial(arm: &mut SimulatedArm, u_us: &[f64], ts: f64) -> TrialOutput {
    let mut measured = Vec::with_capacity(u_us.len());
    let mut truth = Vec::with_capacity(u_us.len());
    let mut last = arm.read_goniometer().unwrap_or(arm.true_angle());
    for &u in u_us {
        arm.command(u);
        arm.advance(ts);
        if let Some(y) = arm.read_goniometer() {
            last = y;
        }
        measured.push(last);
        truth.push(arm.true_angle());
    }
    TrialOutput {
        measured_rad: measured,
        true_rad: truth,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm(name: &str) -> SimulatedArm {
        SimulatedArm::new(SubjectParams::builtin(name).unwrap(), SimConfig::ideal(), 1)
    }

    #[test]
    fn relaxed_equilibrium_matches_hand_calculation() {
        // unimpaired-1 at rest: m·g·l_c·sin θ + K(θ − θ₀) = k1·e^(−k2·θ) (flexion limit negligible).
        let a = arm("unimpaired-1");
        let th = a.relaxed_equilibrium();
        let lhs = 1.89 * 9.81 * 0.173 * th.sin() + 1.0 * (th - 0.35);
        let rhs = 2.0 * (-10.0 * th).exp() - 2.0 * (-10.0f64 * (2.44 - th)).exp();
        assert!((lhs - rhs).abs() < 1e-9, "θ = {th}");
        assert!(
            th > 0.05 && th < 0.3,
            "relaxed arm rests at a small flexion: {th}"
        );
    }

    #[test]
    fn relaxed_arm_stays_put() {
        let mut a = arm("stroke-1");
        let th0 = a.true_angle();
        a.advance(5.0);
        assert!((a.true_angle() - th0).abs() < 1e-6);
    }

    #[test]
    fn step_response_settles_at_static_angle() {
        for name in super::super::BUILTIN_SUBJECTS {
            let mut a = arm(name);
            let pw = a.params().u_dead_us + 0.5 * (a.params().u_sat_us - a.params().u_dead_us);
            let target = a.static_angle_for_pw(pw);
            a.command(pw);
            a.advance(15.0);
            assert!(
                (a.true_angle() - target).abs() < 1e-3,
                "{name}: {} vs {target}",
                a.true_angle()
            );
            assert!(target > a.relaxed_equilibrium() + 0.1, "{name} flexes");
        }
    }

    #[test]
    fn static_curve_is_monotone_without_folds() {
        // A fold shows as several equilibria for one pulse width: require the static net
        // torque to cross zero exactly once over the range of motion, for every width.
        for name in super::super::BUILTIN_SUBJECTS {
            let a = arm(name);
            let irc = a.params().recruitment();
            let mut last = a.static_angle_for_pw(0.0);
            for pw in (10..=700).step_by(10) {
                let th = a.static_angle_for_pw(pw as f64);
                assert!(th >= last - 1e-9, "{name} at {pw}");
                last = th;
                let demand = irc.torque(pw as f64);
                let mut crossings = 0;
                let mut prev = None;
                for i in 0..=400 {
                    let theta = -0.2 + i as f64 * (a.params().theta_max_rad + 0.7) / 400.0;
                    let net = a.static_torque(theta, demand * a.fm.factor(theta, 0.0)) > 0.0;
                    if prev.is_some_and(|p| p != net) {
                        crossings += 1;
                    }
                    prev = Some(net);
                }
                assert_eq!(crossings, 1, "{name} at {pw} µs has {crossings} equilibria");
            }
        }
    }

    #[test]
    fn zero_order_hold_at_40_hz() {
        let mut a = arm("unimpaired-1");
        a.command(300.0);
        a.advance(0.010);
        assert_eq!(a.applied_pw_us(), 300.0);
        a.command(100.0);
        a.advance(0.010); // t = 20 ms: still the pulse from t = 0
        assert_eq!(a.applied_pw_us(), 300.0);
        a.advance(0.010); // t = 30 ms: the pulse at 25 ms took the new width
        assert_eq!(a.applied_pw_us(), 100.0);
    }

    #[test]
    fn fatigue_lowers_torque_and_recovers() {
        let p = SubjectParams::builtin("stroke-1").unwrap();
        let mut a = SimulatedArm::new(
            p.clone(),
            SimConfig {
                noise_deg: 0.0,
                ..SimConfig::default()
            },
            3,
        );
        a.command(450.0);
        a.advance(20.0);
        let tired = a.fitness();
        assert!(tired < 0.8, "{tired}");
        a.rest(60.0);
        assert!(a.fitness() > tired + 0.1);
    }

    #[test]
    fn same_seed_same_trial() {
        let p = SubjectParams::builtin("stroke-2").unwrap();
        let u: Vec<f64> = (0..500)
            .map(|i| 300.0 * (i as f64 / 80.0).sin().abs())
            .collect();
        let run = |seed| {
            let mut a = SimulatedArm::new(p.clone(), SimConfig::default(), seed);
            simulate_trial(&mut a, &u, 0.01)
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }

    #[test]
    fn voluntary_effort_follows_the_shown_target_by_its_fraction() {
        // bell-like target to 40° over 4 s, as the screen shows it.
        let target: Vec<f64> = (1..=400)
            .map(|k| {
                let t = k as f64 * 0.01;
                40f64.to_radians() * (-((t - 2.0) / 0.6).powi(2)).exp()
            })
            .collect();
        let run = |fraction: f64, delay: f64| {
            let p = SubjectParams {
                voluntary_fraction: fraction,
                voluntary_delay_s: delay,
                ..SubjectParams::builtin("stroke-1").unwrap()
            };
            let mut a = SimulatedArm::new(p, SimConfig::ideal(), 1);
            let rest = a.true_angle();
            a.show_target(Some(std::sync::Arc::new(target.clone())), 0.01);
            let mut sq = 0.0;
            for d in &target {
                a.advance(0.01);
                sq += (a.true_angle() - rest - d).powi(2);
            }
            (sq / target.len() as f64).sqrt().to_degrees()
        };
        let rms_target = (target.iter().map(|d| d * d).sum::<f64>() / 400.0)
            .sqrt()
            .to_degrees();
        let (none, half, full, late) = (run(0.0, 0.0), run(0.5, 0.0), run(1.0, 0.0), run(1.0, 0.3));
        assert!((none - rms_target).abs() < 1e-6, "{none} vs {rms_target}");
        assert!(full < 0.5, "all the torque it needs: follows ({full}°)");
        assert!(half > 3.0 * full && half < none, "{half}");
        assert!(late > full + 1.0, "a delay lags the target ({late}°)");
    }

    #[test]
    fn goniometer_offset_and_noise() {
        let p = SubjectParams::builtin("unimpaired-2").unwrap();
        let mut a = SimulatedArm::new(p, SimConfig::default(), 11);
        let th = a.true_angle();
        let n = 4000;
        let ys: Vec<f64> = (0..n).map(|_| a.read_goniometer().unwrap() - th).collect();
        let mean = ys.iter().sum::<f64>() / n as f64;
        let sd = (ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!(
            (mean.to_degrees() - 2.5).abs() < 0.05,
            "{}",
            mean.to_degrees()
        );
        assert!((sd.to_degrees() - 0.3).abs() < 0.02, "{}", sd.to_degrees());
    }
}
