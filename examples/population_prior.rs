//! The population prior on arms it never saw (docs/METHOD.md, "Population prior"):
//! pretrains it (timed, into a temporary folder unless a model is given), draws
//! held-out arms from the same ranges with another seed, runs the calibration trial on
//! each through the session engine and prints the prediction error before and after.
//!
//! ```text
//! nice cargo run --release --example population_prior -- [ARMS] [PEAK_DEG] [MODEL]
//! ```
//! ARMS defaults to 8, PEAK_DEG to 50. e_MSE columns (rad²): "calib" on the calibration
//! trial itself (prior → warped → fitted), "test" on an independent trial of the arm.

use fes_ilc::model::HammersteinModel;
use fes_ilc::model::population::draw_arms;
use fes_ilc::model::pretrain::{PretrainConfig, pretrain};
use fes_ilc::research::prior_check::check_arm;
use rayon::prelude::*;
use std::time::Instant;

/// Seed of the held-out arms (the prior's arms are drawn from its own seed, 1).
const HELD_OUT_SEED: u64 = 1001;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arms: usize = args.first().map(|s| s.parse()).transpose()?.unwrap_or(8);
    let peak_deg: f64 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(50.0);
    let prior = match args.get(2) {
        Some(p) => HammersteinModel::load(std::path::Path::new(p))?,
        None => {
            // The configuration `run` uses for a new person (4 × 300 signals).
            let cfg = PretrainConfig::population_prior(1200);
            let t0 = Instant::now();
            let out = pretrain(&cfg, &mut |_| {})?;
            println!(
                "pretrained the population prior: {} arms, {} signals, {:.1} s wall, training e_MSE {:.3e} rad²",
                cfg.population.as_ref().map_or(0, |p| p.arms),
                out.signals,
                t0.elapsed().as_secs_f64(),
                out.model.provenance.e_mse_rad2
            );
            out.model
        }
    };
    let held_out = draw_arms(arms, HELD_OUT_SEED);
    let rows: Vec<_> = held_out
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            (
                p,
                check_arm(&prior, p, peak_deg.to_radians(), 10 + i as u64),
            )
        })
        .collect();
    println!(
        "{:>4} {:>6} {:>6} {:>5} {:>5} | {:>9} {:>9} {:>9} | {:>9} {:>9} {:>9} | {:>6} {:>6}",
        "arm",
        "dead",
        "sat",
        "c1",
        "wn",
        "calib pr",
        "warped",
        "fitted",
        "test pr",
        "warped",
        "fitted",
        "stim s",
        "above"
    );
    let (mut before, mut after, mut n) = (0.0, 0.0, 0);
    for (i, (p, r)) in rows.iter().enumerate() {
        match r {
            Ok(h) => {
                let f = &h.report.fit;
                println!(
                    "{:>4} {:>6.0} {:>6.0} {:>5.1} {:>5.1} | {:>9.2e} {:>9.2e} {:>9.2e} | {:>9.2e} {:>9.2e} {:>9.2e} | {:>6.1} {:>6.1}",
                    i,
                    p.u_dead_us,
                    p.u_sat_us,
                    p.c1_nm,
                    p.lad_wn_rad_s,
                    f.prior_e_mse_rad2,
                    f.warped_e_mse_rad2,
                    f.e_mse_rad2,
                    h.test_prior_e_mse_rad2,
                    h.test_warped_e_mse_rad2,
                    h.test_e_mse_rad2,
                    f.stimulation_s,
                    h.calibration_excess_deg
                );
                before += h.test_prior_e_mse_rad2;
                after += h.test_e_mse_rad2;
                n += 1;
            }
            Err(c) => println!("{i:>4} calibration stopped: {c}"),
        }
    }
    if n > 0 {
        println!(
            "mean test e_MSE over {n} held-out arms: prior {:.3e} → calibrated {:.3e} rad²",
            before / n as f64,
            after / n as f64
        );
    }
    Ok(())
}
