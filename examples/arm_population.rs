//! A population of simulated arms the product has never seen, written as subject files
//! (the `assets/subjects/` schema) for `subject_sweep`. Usage:
//!
//! ```text
//! cargo run --release --example arm_population -- OUT_DIR [COUNT] [SEED]
//! ```
//! COUNT defaults to 100, SEED to 7. The arms span the ranges a clinic meets: thresholds
//! 60–300 µs, twitch-to-full-force spans 50–600 µs, maximum torque 4–13 N·m, activation
//! 4–12 rad/s, and five kinds in turn — plain, steep (spans 50–120 µs), contracture
//! (flexion ends at 60–90°, stiff), weak (2.5–4.5 N·m on a heavier forearm) and
//! fast-tiring (fatigue time constant 15–40 s). Every other parameter is the `stroke-1`
//! base, so the static angle curve stays monotone.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fmt::Write as _;

const KINDS: [&str; 5] = ["plain", "steep", "contracture", "weak", "tiring"];

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let out = args
        .get(1)
        .ok_or_else(|| anyhow::anyhow!("usage: arm_population OUT_DIR [COUNT] [SEED]"))?;
    let count: usize = args.get(2).map_or(Ok(100), |s| s.parse())?;
    let seed: u64 = args.get(3).map_or(Ok(7), |s| s.parse())?;
    std::fs::create_dir_all(out)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for i in 0..count {
        let kind = KINDS[i % KINDS.len()];
        let threshold = rng.random_range(60.0..300.0);
        let span = if kind == "steep" {
            rng.random_range(50.0..120.0)
        } else {
            rng.random_range(50.0..600.0)
        };
        let c1 = if kind == "weak" {
            rng.random_range(2.5..4.5)
        } else {
            rng.random_range(4.0..13.0)
        };
        let mut f = String::new();
        writeln!(f, "# arm_population seed {seed}, arm {i}: {kind}")?;
        writeln!(f, "base = \"stroke-1\"")?;
        writeln!(f, "name = \"pop-{i:03}-{kind}\"")?;
        writeln!(f, "u_dead_us = {threshold:.1}")?;
        writeln!(f, "u_sat_us = {:.1}", threshold + span)?;
        writeln!(f, "c1_nm = {c1:.2}")?;
        writeln!(f, "lad_wn_rad_s = {:.1}", rng.random_range(4.0..12.0))?;
        writeln!(f, "damping_nms_per_rad = {:.2}", rng.random_range(0.3..1.2))?;
        match kind {
            "contracture" => {
                let end_deg: f64 = rng.random_range(60.0..90.0);
                writeln!(
                    f,
                    "stiffness_flex_nm_per_rad = {:.1}",
                    rng.random_range(2.0..6.0)
                )?;
                writeln!(f, "flex_limit_k3_nm = 2.0")?;
                writeln!(f, "flex_limit_k4_per_rad = 12.0")?;
                writeln!(f, "theta_max_rad = {:.3}", end_deg.to_radians())?;
            }
            "weak" => writeln!(f, "mass_kg = {:.2}", rng.random_range(1.6..2.2))?,
            "tiring" => {
                writeln!(f, "t_fat_s = {:.1}", rng.random_range(15.0..40.0))?;
                writeln!(f, "phi_min = {:.2}", rng.random_range(0.2..0.4))?;
            }
            _ => {}
        }
        std::fs::write(format!("{out}/pop-{i:03}.toml"), f)?;
    }
    eprintln!("{count} arms written to {out}");
    Ok(())
}
