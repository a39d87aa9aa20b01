//! How well a prior serves a person it has never seen (docs/METHOD.md, "Population
//! prior"): the calibration trial on a simulated arm, through the session engine as in
//! a session, and the prediction error of the prior and of the calibrated model on an
//! independent trial of the same arm. Used by the population-prior test and example.

use crate::control::Limiter;
use crate::device::SimRig;
use crate::model::{HammersteinModel, mse};
use crate::plant::{SimConfig, SimulatedArm, SubjectParams, simulate_trial};
use crate::session::calibration::{CalibrationConfig, CalibrationReport, calibrate};
use crate::session::engine::{Devices, SessionConfig, SessionEngine};
use crate::session::events::{SessionEvent, StopCause};
use crate::session::safety::EmergencyStop;

/// What one held-out arm showed.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldOutArm {
    pub report: CalibrationReport,
    /// Highest angle of the calibration trial above the desired peak (°).
    pub calibration_excess_deg: f64,
    /// Free-run prediction MSE (rad²) on an independent trial of the arm: the prior as
    /// it is, after the calibration's input warp only, and the calibrated model.
    pub test_prior_e_mse_rad2: f64,
    pub test_warped_e_mse_rad2: f64,
    pub test_e_mse_rad2: f64,
}

/// Input of the independent trial: two raised-cosine bumps up to 90 % and 60 % of the
/// calibration's widest pulse (the range a session uses), 24 s.
pub fn test_input(top_us: f64, ts_s: f64) -> Vec<f64> {
    let n = (24.0 / ts_s).round() as usize;
    let bump = |t: f64, t0: f64, len: f64| {
        if (t0..t0 + len).contains(&t) {
            0.5 * (1.0 - (std::f64::consts::TAU * (t - t0) / len).cos())
        } else {
            0.0
        }
    };
    (0..n)
        .map(|k| {
            let t = k as f64 * ts_s;
            top_us * (0.9 * bump(t, 1.0, 10.0) + 0.6 * bump(t, 13.0, 8.0))
        })
        .collect()
}

/// Calibrate `prior` on the simulated arm `p` (fatigue and 0.3° noise on, as `run`)
/// for a session with desired peak `peak_rad`, then score it on an independent trial.
pub fn check_arm(
    prior: &HammersteinModel,
    p: &SubjectParams,
    peak_rad: f64,
    seed: u64,
) -> Result<HeldOutArm, StopCause> {
    let sim = SimConfig {
        offset_deg: 0.0,
        ..SimConfig::default()
    };
    let rig = SimRig::new(p.clone(), sim.clone(), seed);
    let mut dev = Devices {
        stimulator: Box::new(rig.stimulator()),
        sensor: Box::new(rig.sensor()),
        clock: Box::new(rig.clock()),
    };
    dev.stimulator
        .connect()
        .map_err(crate::session::engine::device_cause)?;
    // As in a session: the relaxed arm is zeroed first (no stimulation).
    let zero = crate::session::zeroing::zero_sensor(
        dev.sensor.as_mut(),
        dev.clock.as_mut(),
        &crate::session::zeroing::ZeroingConfig::default(),
    )
    .map_err(|e| StopCause::Panic {
        message: format!("zeroing failed: {e}"),
    })?;
    let cfg = SessionConfig {
        zero_offset_rad: zero.offset_rad,
        limiter: Limiter::new(
            crate::limits::default_max_pw_us(p.u_sat_us),
            crate::limits::DEFAULT_RATE_LIMIT_US_PER_SAMPLE,
        ),
        rom_min_deg: -15.0,
        rom_max_deg: p.theta_max_rad.to_degrees() - 5.0,
        ..SessionConfig::default()
    };
    let ts = cfg.ts_s;
    let mut events: Vec<SessionEvent> = Vec::new();
    let mut engine = SessionEngine::new(cfg, EmergencyStop::new(), &mut events);
    let (model, report) = calibrate(
        &mut engine,
        &mut dev,
        prior,
        peak_rad,
        &CalibrationConfig::default(),
    )?;
    drop(engine);
    let highest = events
        .iter()
        .filter_map(|e| match e {
            SessionEvent::Sample { angle_rad, .. } => Some(*angle_rad),
            _ => None,
        })
        .fold(f64::NEG_INFINITY, f64::max);
    // The independent trial: a fresh arm (no fatigue, so it scores the model only).
    let u = test_input(report.fit.top_us, ts);
    let quiet = SimConfig {
        fatigue: false,
        ..sim
    };
    let mut arm = SimulatedArm::new(p.clone(), quiet, seed.wrapping_add(77));
    let rest = arm.relaxed_equilibrium();
    let y: Vec<f64> = simulate_trial(&mut arm, &u, ts)
        .measured_rad
        .iter()
        .map(|v| v - rest)
        .collect();
    let score = |m: &HammersteinModel| mse(&m.predict(&u), &y);
    let warped = prior.warped_input(report.fit.warp_a, report.fit.warp_b_us);
    Ok(HeldOutArm {
        calibration_excess_deg: (highest - peak_rad).to_degrees(),
        test_prior_e_mse_rad2: score(prior),
        test_warped_e_mse_rad2: score(&warped),
        test_e_mse_rad2: score(&model),
        report,
    })
}
