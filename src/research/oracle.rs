//! A research reference: the subject's *true* recruitment curve and an ARX fitted to
//! noise-free simulated data. It shows what a model-based ILC can do with a perfect IRC,
//! so the identified model's share of the remaining error can be seen.

use crate::control::ArxFilter;
use crate::control::input_map::InputMap;
use crate::plant::{RecruitmentCurve, SimConfig, SimulatedArm, SubjectParams, simulate_trial};

pub struct OracleMap {
    irc: RecruitmentCurve,
    lad: ArxFilter,
}

impl OracleMap {
    pub fn new(params: &SubjectParams, ts: f64) -> Self {
        let irc = params.recruitment();
        // Excite with a slow bell at mid-range and fit y(t) = −a1 y(t−1) − a2 y(t−2) + b1 w(t−1) + b2 w(t−2).
        let n = 2400;
        let u: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 * ts;
                params.u_dead_us
                    + 0.6
                        * (params.u_sat_us - params.u_dead_us)
                        * (-(t - 12.0).powi(2) / (2.0 * 3.5f64.powi(2))).exp()
            })
            .collect();
        let mut arm = SimulatedArm::new(params.clone(), SimConfig::ideal(), 0);
        let y0 = arm.true_angle();
        let out = simulate_trial(&mut arm, &u, ts);
        let w: Vec<f64> = u.iter().map(|&u| irc.torque(u) / irc.c1).collect();
        let w0 = w[0];
        let y: Vec<f64> = std::iter::once(0.0)
            .chain(out.true_rad.iter().map(|v| v - y0))
            .collect();
        let w: Vec<f64> = w.iter().map(|v| v - w0).collect();
        let mut ata = nalgebra::Matrix4::<f64>::zeros();
        let mut atb = nalgebra::Vector4::<f64>::zeros();
        for t in 2..n {
            let phi = nalgebra::Vector4::new(-y[t - 1], -y[t - 2], w[t - 1], w[t - 2]);
            ata += phi * phi.transpose();
            atb += phi * y[t];
        }
        let th = ata
            .lu()
            .solve(&atb)
            .unwrap_or_else(|| nalgebra::Vector4::new(-1.9, 0.9, 0.01, 0.01));
        Self {
            irc,
            lad: ArxFilter::new(vec![th[0], th[1]], vec![th[2], th[3]]),
        }
    }

    fn inverse_one(&self, p: f64) -> f64 {
        // h(u)/c1 = p, monotone: bisection on [0, hard limit].
        let target = p.clamp(0.0, 0.999) * self.irc.c1;
        let (mut lo, mut hi) = (0.0, crate::limits::hard_max_pw_us());
        for _ in 0..50 {
            let mid = 0.5 * (lo + hi);
            if self.irc.torque(mid) < target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }
}

impl InputMap for OracleMap {
    fn forward(&self, u_us: &[f64]) -> Vec<f64> {
        u_us.iter()
            .map(|&u| self.irc.torque(u) / self.irc.c1)
            .collect()
    }
    fn inverse(&self, p: &[f64]) -> Vec<f64> {
        p.iter().map(|&p| self.inverse_one(p)).collect()
    }
    fn lad(&self) -> ArxFilter {
        self.lad.clone()
    }
}
