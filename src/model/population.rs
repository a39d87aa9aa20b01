//! The population prior (docs/METHOD.md, "Population prior"): the model a new person's
//! calibration starts from, pretrained on many simulated arms drawn across the range of
//! real arms rather than on the four built-in ones.
//!
//! Arms differ most in where their recruitment starts and how wide it is (thresholds
//! 60–300 µs, saturation 250–800 µs). One network cannot map the same pulse width to
//! "nothing" on one arm and "full flexion" on another, so each arm's pulse widths are
//! expressed in **reference coordinates**: u_ref maps the arm's recruitment range
//! [u_dead, u_sat] onto the reference range [[`REF_DEAD_US`], [`REF_SAT_US`]]. The
//! network then learns what is common (the recruitment curve's shape, the limb's
//! response) and the calibration's input warp ([`super::calibrate`]) moves the prior to
//! the person's own pulse widths from the threshold it measures. Torque, dynamics,
//! stiffness and spasticity vary across the drawn arms too and are averaged by the prior;
//! the calibration's refinement fits them.

use crate::plant::SubjectParams;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Reference recruitment range of the prior's input coordinates (µs).
pub const REF_DEAD_US: f64 = 100.0;
pub const REF_SAT_US: f64 = 400.0;

/// The population part of a pretraining configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Population {
    /// Arms drawn (the configuration's `signals` are shared among them).
    pub arms: usize,
}

/// Default number of arms of the population prior.
pub const DEFAULT_ARMS: usize = 48;

/// Ranges the arms are drawn from (uniform; spasticity on every second arm on average).
/// Wider than the four built-in subjects on purpose: the prior must cover arms nobody
/// has described yet.
pub mod ranges {
    pub const U_DEAD_US: (f64, f64) = (60.0, 300.0);
    /// Width of the recruitment range u_sat − u_dead; u_sat is kept in [250, 800] µs.
    pub const RECRUITMENT_WIDTH_US: (f64, f64) = (150.0, 520.0);
    pub const U_SAT_US: (f64, f64) = (250.0, 800.0);
    pub const C1_NM: (f64, f64) = (4.0, 13.0);
    pub const WN_RAD_S: (f64, f64) = (3.5, 13.0);
    pub const DAMPING: (f64, f64) = (0.15, 0.6);
    pub const STIFFNESS_EXT: (f64, f64) = (0.5, 5.0);
    pub const STIFFNESS_FLEX: (f64, f64) = (0.5, 2.0);
    pub const NEUTRAL_RAD: (f64, f64) = (0.3, 0.65);
    pub const MASS_KG: (f64, f64) = (1.0, 2.4);
    pub const COM_M: (f64, f64) = (0.14, 0.19);
    /// Inertia about the elbow as a multiple of m·r² (the forearm is not a point mass).
    pub const INERTIA_FACTOR: (f64, f64) = (1.4, 1.8);
    pub const THETA_MAX_RAD: (f64, f64) = (2.0, 2.44);
    pub const C_V: (f64, f64) = (0.08, 0.18);
    pub const SPASTICITY: (f64, f64) = (0.0, 1.0);
    pub const SPASTICITY_VTH: (f64, f64) = (0.2, 0.6);
    pub const T_FAT_S: (f64, f64) = (20.0, 90.0);
    pub const T_REC_S: (f64, f64) = (50.0, 130.0);
    pub const PHI_MIN: (f64, f64) = (0.2, 0.45);
}

/// `n` arms drawn from [`ranges`], deterministic from `seed`; every one passes
/// [`SubjectParams::validate`].
pub fn draw_arms(n: usize, seed: u64) -> Vec<SubjectParams> {
    use ranges::*;
    let base = SubjectParams::builtin("unimpaired-1").expect("built-in subject");
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_a2a5);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let mut r = |(lo, hi): (f64, f64)| rng.random_range(lo..=hi);
        let u_dead = r(U_DEAD_US);
        let width = r(RECRUITMENT_WIDTH_US);
        let u_sat = (u_dead + width).clamp(U_SAT_US.0.max(u_dead + 100.0), U_SAT_US.1);
        let mass = r(MASS_KG);
        let com = r(COM_M);
        let spastic = r((0.0, 1.0)) < 0.5;
        let p = SubjectParams {
            name: format!("population-{}", out.len()),
            mass_kg: mass,
            com_m: com,
            inertia_kgm2: mass * com * com * r(INERTIA_FACTOR),
            stiffness_ext_nm_per_rad: r(STIFFNESS_EXT),
            stiffness_flex_nm_per_rad: r(STIFFNESS_FLEX),
            neutral_rad: r(NEUTRAL_RAD),
            damping_nms_per_rad: r(DAMPING),
            theta_max_rad: r(THETA_MAX_RAD),
            u_dead_us: u_dead,
            u_sat_us: u_sat,
            c1_nm: r(C1_NM),
            lad_wn_rad_s: r(WN_RAD_S),
            c_v_s_per_rad: r(C_V),
            spasticity_nms_per_rad: if spastic { r(SPASTICITY) } else { 0.0 },
            spasticity_vth_rad_s: if spastic { r(SPASTICITY_VTH) } else { 0.0 },
            t_fat_s: r(T_FAT_S),
            t_rec_s: r(T_REC_S),
            phi_min: r(PHI_MIN),
            ..base.clone()
        };
        if p.validate().is_ok() {
            out.push(p);
        }
    }
    out
}

/// Gain of the map from `p`'s pulse widths to reference ones.
fn gain(p: &SubjectParams) -> f64 {
    (REF_SAT_US - REF_DEAD_US) / (p.u_sat_us - p.u_dead_us)
}

/// `p`'s pulse width `u_us` in reference coordinates (affine; 0 µs maps below 0).
pub fn to_reference(p: &SubjectParams, u_us: f64) -> f64 {
    REF_DEAD_US + (u_us - p.u_dead_us) * gain(p)
}

/// The pulse width on `p` for the reference width `u_ref` (never below 0 µs).
pub fn from_reference(p: &SubjectParams, u_ref: f64) -> f64 {
    (p.u_dead_us + (u_ref - REF_DEAD_US) / gain(p)).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arms_cover_the_ranges_and_are_reproducible() {
        let a = draw_arms(200, 7);
        assert_eq!(a, draw_arms(200, 7));
        assert_ne!(a, draw_arms(200, 8));
        let lo = |f: fn(&SubjectParams) -> f64| a.iter().map(f).fold(f64::INFINITY, f64::min);
        let hi = |f: fn(&SubjectParams) -> f64| a.iter().map(f).fold(0.0, f64::max);
        assert!(lo(|p| p.u_dead_us) < 75.0 && hi(|p| p.u_dead_us) > 285.0);
        assert!(lo(|p| p.u_sat_us) < 280.0 && hi(|p| p.u_sat_us) > 750.0);
        assert!(lo(|p| p.c1_nm) < 5.0 && hi(|p| p.c1_nm) > 12.0);
        assert!(lo(|p| p.lad_wn_rad_s) < 4.5 && hi(|p| p.lad_wn_rad_s) > 12.0);
        assert!(
            a.iter()
                .all(|p| p.u_sat_us >= p.u_dead_us + 100.0 && p.u_sat_us <= 800.0)
        );
        assert!(a.iter().any(|p| p.spasticity_nms_per_rad > 0.5));
        assert!(a.iter().any(|p| p.spasticity_nms_per_rad == 0.0));
    }

    #[test]
    fn reference_coordinates_map_the_recruitment_range() {
        let p = &draw_arms(1, 3)[0];
        assert!((to_reference(p, p.u_dead_us) - REF_DEAD_US).abs() < 1e-9);
        assert!((to_reference(p, p.u_sat_us) - REF_SAT_US).abs() < 1e-9);
        for u in [0.0, 50.0, 333.0, 700.0] {
            let back = from_reference(p, to_reference(p, u));
            assert!((back - u).abs() < 1e-9, "{u} → {back}");
        }
    }
}
