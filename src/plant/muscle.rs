//! The stimulated muscle: recruitment, activation, moment scaling and fatigue.

use super::SubjectParams;

/// Isometric recruitment curve h(u) = c1·(e^(c2·u) − 1)/(e^(c2·u) + c3) (docs/SUBJECT.md),
/// parameterised by its 5 % and 95 % points so the numbers mean something to a clinician.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecruitmentCurve {
    pub c1: f64,
    pub c2: f64,
    pub c3: f64,
}

impl RecruitmentCurve {
    /// Solve c2, c3 so that h(u_dead) = 5 % and h(u_sat) = 95 % of c1.
    pub fn from_points(c1: f64, u_dead: f64, u_sat: f64) -> Self {
        let ratio = u_sat / u_dead;
        let f = |c3: f64| (19.0 * c3 + 20.0).ln() / (c3 / 19.0 + 20.0 / 19.0).ln() - ratio;
        // f falls monotonically from ~58 − r at c3 → 0 to 1 − r at c3 → ∞: bisect in log c3.
        let (mut lo, mut hi) = (-30.0f64, 40.0f64);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if f(mid.exp()) > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let c3 = (0.5 * (lo + hi)).exp();
        let c2 = (19.0 * c3 + 20.0).ln() / u_sat;
        Self { c1, c2, c3 }
    }

    /// Torque demand (N·m) for pulse width `u_us` (negative inputs give zero).
    pub fn torque(&self, u_us: f64) -> f64 {
        let u = u_us.max(0.0);
        let e = (self.c2 * u).min(700.0).exp();
        self.c1 * (e - 1.0) / (e + self.c3)
    }
}

/// Critically damped second-order activation τ̈ + 2ωₙτ̇ + ωₙ²τ = ωₙ²τ_a (unit DC gain).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActivationDynamics {
    pub wn: f64,
}

impl ActivationDynamics {
    /// d/dt of (z, ż) given the demand τ_a.
    pub fn derivative(&self, z: f64, zdot: f64, demand: f64) -> (f64, f64) {
        let w = self.wn;
        (zdot, w * w * (demand - z) - 2.0 * w * zdot)
    }
}

/// Torque–angle × torque–velocity factor F_m(θ, θ̇) ≥ 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MomentScaling {
    pub theta_opt: f64,
    pub width: f64,
    pub c_v: f64,
}

impl MomentScaling {
    pub fn factor(&self, theta: f64, theta_dot: f64) -> f64 {
        let a = (theta - self.theta_opt) / self.width;
        (-a * a).exp() * (1.0 - self.c_v * theta_dot).max(0.0)
    }
}

/// Riener-type fitness φ ∈ [φ_min, 1]; drops while the muscle works, recovers at rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fatigue {
    pub t_fat: f64,
    pub t_rec: f64,
    pub phi_min: f64,
}

impl Fatigue {
    /// dφ/dt at activation level r = z/c1 ∈ [0, 1].
    pub fn derivative(&self, phi: f64, r: f64) -> f64 {
        let r = r.clamp(0.0, 1.0);
        (self.phi_min - phi) * r / self.t_fat + (1.0 - phi) * (1.0 - r) / self.t_rec
    }
}

impl SubjectParams {
    pub fn recruitment(&self) -> RecruitmentCurve {
        RecruitmentCurve::from_points(self.c1_nm, self.u_dead_us, self.u_sat_us)
    }
    pub fn activation(&self) -> ActivationDynamics {
        ActivationDynamics {
            wn: self.lad_wn_rad_s,
        }
    }
    pub fn moment_scaling(&self) -> MomentScaling {
        MomentScaling {
            theta_opt: self.theta_opt_rad,
            width: self.width_rad,
            c_v: self.c_v_s_per_rad,
        }
    }
    pub fn fatigue(&self) -> Fatigue {
        Fatigue {
            t_fat: self.t_fat_s,
            t_rec: self.t_rec_s,
            phi_min: self.phi_min,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recruitment_hits_its_5_and_95_percent_points() {
        for name in super::super::BUILTIN_SUBJECTS {
            let p = SubjectParams::builtin(name).unwrap();
            let h = p.recruitment();
            assert!(
                (h.torque(p.u_dead_us) / p.c1_nm - 0.05).abs() < 1e-9,
                "{name}"
            );
            assert!(
                (h.torque(p.u_sat_us) / p.c1_nm - 0.95).abs() < 1e-9,
                "{name}"
            );
            assert_eq!(h.torque(0.0), 0.0);
            // monotone
            let mut last = -1.0;
            for u in 0..1000 {
                let t = h.torque(u as f64);
                assert!(t > last);
                last = t;
            }
        }
    }
}
