//! `fes-ilc run`: one headless session (SPEC §8) on the simulated subject.

use super::model_cache;
use super::output::Reporter;
use crate::control::Limiter;
use crate::control::factory::{self, ControllerGains};
use crate::device::SimRig;
use crate::model::hammerstein::HammersteinModel;
use crate::model::pretrain::PretrainConfig;
use crate::plant::{SimConfig, SubjectParams};
use crate::session::{
    Devices, EmergencyStop, EventSink, SessionConfig, SessionEngine, SessionEvent, SessionOutcome,
};
use crate::signal::{TS_S, Trajectory};
use serde_json::json;
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Simulated subject: a built-in name (unimpaired-1, unimpaired-2, stroke-1, stroke-2)
    /// or a subject TOML file.
    #[arg(long, default_value = "unimpaired-1")]
    pub subject: String,
    /// Controller: npoilc (default, robustified), npoilc-paper, ppoilc, pdilc, noilc.
    #[arg(long, default_value = factory::DEFAULT_CONTROLLER)]
    pub controller: String,
    /// Desired trajectory: bell[:A_DEG[:C_S[:SIGMA_S]]], sine[:A_DEG], csv:PATH.
    #[arg(long, default_value = "bell:50")]
    pub trajectory: Trajectory,
    #[arg(long, default_value_t = 10)]
    pub iterations: usize,
    /// Trial length (s).
    #[arg(long, default_value_t = 24.0)]
    pub trial_s: f64,
    /// Rest between trials (s).
    #[arg(long, default_value_t = 15.0)]
    pub rest_s: f64,
    /// Seed of the simulated subject (noise) — the session is reproducible from it.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Pretrained model file (default: the cached model, pretrained on first use).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Signals per subject when the cached model has to be pretrained.
    #[arg(long, default_value_t = 1500)]
    pub pretrain_signals: usize,
    /// Maximum pulse width (µs, ≤ 1000). Default: the subject's saturation + 100 µs.
    #[arg(long)]
    pub max_pw_us: Option<f64>,
    /// Turn fatigue off in the simulated subject.
    #[arg(long)]
    pub no_fatigue: bool,
    /// One JSON object per line; the last line is the summary.
    #[arg(long)]
    pub json: bool,
}

impl RunArgs {
    pub fn pretrain_config(&self) -> PretrainConfig {
        PretrainConfig {
            signals: self.pretrain_signals,
            ..PretrainConfig::default()
        }
    }
}

/// Build the session configuration for a simulated subject.
pub fn session_config(
    a: &RunArgs,
    p: &SubjectParams,
    zero_offset_rad: f64,
) -> anyhow::Result<SessionConfig> {
    let max = a.max_pw_us.unwrap_or((p.u_sat_us + 100.0).min(1000.0));
    anyhow::ensure!(
        (0.0..=1000.0).contains(&max),
        "--max-pw-us {max} is outside 0–1000 µs"
    );
    anyhow::ensure!(
        (1..=100).contains(&a.iterations),
        "--iterations must be 1–100"
    );
    anyhow::ensure!(
        (1.0..=600.0).contains(&a.trial_s),
        "--trial-s must be 1–600 s"
    );
    anyhow::ensure!(
        (0.0..=600.0).contains(&a.rest_s),
        "--rest-s must be 0–600 s"
    );
    Ok(SessionConfig {
        iterations: a.iterations,
        trial_samples: (a.trial_s / TS_S).round() as usize,
        ts_s: TS_S,
        rest_s: a.rest_s,
        trajectory: a.trajectory.clone(),
        limiter: Limiter::new(max, 20.0),
        rom_min_deg: -15.0,
        rom_max_deg: p.theta_max_rad.to_degrees() - 5.0,
        zero_offset_rad,
        ..SessionConfig::default()
    })
}

/// Zero the simulated goniometer: 2 s at rest, no stimulation, mean reading.
fn zero_offset(rig: &SimRig) -> f64 {
    use crate::device::{AngleSensor, Clock};
    let mut clock = rig.clock(None);
    let mut sensor = rig.sensor();
    let _ = sensor.drain();
    let t0 = clock.now();
    clock.wait_until(t0 + std::time::Duration::from_secs(2));
    let s = sensor.drain().unwrap_or_default();
    if s.is_empty() {
        return 0.0;
    }
    s.iter().map(|s| s.angle_rad).sum::<f64>() / s.len() as f64
}

/// One whole simulated session; `sink` sees every event.
pub fn simulate_session(
    a: &RunArgs,
    params: &SubjectParams,
    model: &HammersteinModel,
    gains: &ControllerGains,
    sink: &mut dyn EventSink,
) -> anyhow::Result<(SessionOutcome, String)> {
    let mut controller = factory::build(&a.controller, model, gains, TS_S)?;
    let sim = SimConfig {
        fatigue: !a.no_fatigue,
        ..SimConfig::default()
    };
    let rig = SimRig::new(params.clone(), sim, a.seed);
    let offset = zero_offset(&rig);
    let cfg = session_config(a, params, offset)?;
    let mut devices = Devices {
        stimulator: Box::new(rig.stimulator()),
        sensor: Box::new(rig.sensor()),
        clock: Box::new(rig.clock(None)),
    };
    let outcome = SessionEngine::new(cfg, EmergencyStop::new(), sink)
        .run(&mut devices, controller.as_mut())?;
    Ok((outcome, controller.describe()))
}

/// JSON lines for the iteration-level events; samples are left out (they go to records).
struct JsonProgress(Reporter);
impl EventSink for JsonProgress {
    fn emit(&mut self, ev: SessionEvent) {
        match &ev {
            SessionEvent::TrialEnded { metrics, .. } => self.0.progress(json!({
                "event": "iteration",
                "iteration": metrics.iteration,
                "mse_rad2": metrics.mse_rad2,
                "rmse_rad": metrics.rmse_rad,
                "rmse_deg": metrics.rmse_deg,
                "max_abs_error_deg": metrics.max_abs_error_deg,
            })),
            SessionEvent::ModelUpdated { iteration, update_ms, beta, note, .. } => self.0.progress(json!({
                "event": "model_updated", "iteration": iteration, "update_ms": update_ms, "beta": beta, "note": note,
            })),
            SessionEvent::Stopped { t_s, cause } => self.0.progress(json!({
                "event": "stopped", "t_s": t_s, "cause": cause, "message": cause.to_string(),
            })),
            _ => {}
        }
        if !self.0.json
            && let SessionEvent::TrialEnded { metrics: m, .. } = &ev
        {
            println!(
                "{:>9} {:>12.3e} {:>9.2} {:>11.2}",
                m.iteration, m.mse_rad2, m.rmse_deg, m.max_abs_error_deg
            );
        }
    }
}

pub fn run(a: RunArgs) -> anyhow::Result<()> {
    let rep = Reporter::new(a.json);
    let params = SubjectParams::resolve(&a.subject)?;
    let model = model_cache::obtain(a.model.as_deref(), &a.pretrain_config(), &mut |s| {
        rep.note(&s)
    })?;
    let started = std::time::Instant::now();
    if !a.json {
        println!(
            "subject {} · controller {} · trajectory {} · {} iterations · seed {}",
            params.name, a.controller, a.trajectory, a.iterations, a.seed
        );
        println!("iteration     MSE rad²  RMSE (°)  max |e| (°)");
    }
    let (out, description) = simulate_session(
        &a,
        &params,
        &model,
        &ControllerGains::default(),
        &mut JsonProgress(rep),
    )?;
    let s = out.summary.clone();
    let summary = json!({
        "event": "summary",
        "subject": params.name,
        "controller": a.controller,
        "controller_description": description,
        "trajectory": a.trajectory.to_string(),
        "seed": a.seed,
        "iterations": out.iterations.len(),
        "completed": out.completed(),
        "stopped": out.stopped.as_ref().map(|c| c.to_string()),
        "final_rmse_deg": s.as_ref().map(|s| s.final_rmse_deg),
        "mean_rmse_deg": s.as_ref().map(|s| s.mean_rmse_deg),
        "best_rmse_deg": s.as_ref().map(|s| s.best_rmse_deg),
        "convergence_iteration": s.as_ref().and_then(|s| s.convergence_iteration),
        "mse_rad2": out.iterations.iter().map(|m| m.mse_rad2).collect::<Vec<_>>(),
        "update_ms_max": out.update_ms.iter().cloned().fold(0.0, f64::max),
        "model_hash": model.content_hash(),
        "seconds": started.elapsed().as_secs_f64(),
    });
    if a.json {
        rep.summary(summary);
    } else if let Some(s) = s {
        println!("{description}");
        println!(
            "mean RMSE {:.2}° · final RMSE {:.2}° · best {:.2}° (iteration {}) · convergence {}",
            s.mean_rmse_deg,
            s.final_rmse_deg,
            s.best_rmse_deg,
            s.best_iteration,
            s.convergence_iteration
                .map(|i| format!("iteration {i}"))
                .unwrap_or_else(|| "not reached".into())
        );
    }
    if let Some(c) = out.stopped {
        anyhow::bail!("session stopped: {c}");
    }
    Ok(())
}
