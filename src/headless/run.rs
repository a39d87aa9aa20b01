//! `fes-ilc run`: one headless session (docs/FORMATS.md) on the simulated subject.

use super::output::Reporter;
use crate::control::Limiter;
use crate::control::factory::{self, ControllerGains};
use crate::control::from_below::FromBelow;
use crate::device::{DeviceSpec, open_devices};
use crate::model::cache;
use crate::model::hammerstein::HammersteinModel;
use crate::model::pretrain::PretrainConfig;
use crate::plant::SubjectParams;
use crate::session::calibration::{CalibrationConfig, calibrate};
use crate::session::record::{MODEL_FILE, RecordConfig, RecordWriter};
use crate::session::zeroing::{ZeroingConfig, zero_sensor};
use crate::session::{
    EmergencyStop, EventSink, SessionConfig, SessionEngine, SessionEvent, SessionOutcome,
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
    /// Controller: noilc (robustified NOILC), npoilc, npoilc-paper, ppoilc or pdilc.
    #[arg(long, default_value = factory::DEFAULT_CONTROLLER)]
    pub controller: String,
    /// Desired trajectory: bell[:A_DEG[:C_S[:SIGMA_S]]], sine[:A_DEG], csv:PATH.
    #[arg(long, default_value = "bell:50")]
    pub trajectory: Trajectory,
    /// Iterations (trials) of the session, 1–100.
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
    /// Signals when the cached model has to be pretrained: on the built-in subject
    /// itself, or on all four built-in subjects for a subject file (which the model has
    /// then never seen).
    #[arg(long, default_value_t = 300)]
    pub pretrain_signals: usize,
    /// Maximum pulse width (µs, ≤ 1000). Default: the subject's saturation + 100 µs.
    #[arg(long)]
    pub max_pw_us: Option<f64>,
    /// Turn fatigue off in the simulated subject.
    #[arg(long)]
    pub no_fatigue: bool,
    /// Device: `sim[:SUBJECT]` (the simulated subject, default) or `serial:PATH` (an
    /// FSP/1 stimulator, e.g. the fes-ilc firmware or `fes-ilc emulate`).
    #[arg(long, default_value = "sim")]
    pub device: String,
    /// Separate goniometer stream `serial:PATH[,BAUD]` (default: ANGLE frames of the device).
    #[arg(long)]
    pub angle: Option<String>,
    /// Write the session record (samples, metrics, events, summary) under this folder.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Pseudonymous subject id in the record (default: SIM-<subject>).
    #[arg(long)]
    pub subject_id: Option<String>,
    /// Keep the pretrained model fixed (no online update of NN1/NN2 between trials).
    #[arg(long)]
    pub no_online_update: bool,
    /// After the session, save the model as the online updates left it (start the next
    /// session from it with `--model`). With `--record` it is also kept in the record.
    #[arg(long)]
    pub save_model: Option<PathBuf>,
    /// Calibration to the person before the first trial (docs/METHOD.md): `auto` runs it
    /// for a subject the model has not seen (subject files, serial devices,
    /// `--new-subject`) unless the model is already calibrated; `always`; `never`.
    #[arg(long, default_value = "auto")]
    pub calibrate: CalibrateMode,
    /// Treat a built-in subject as a new person: start from the population prior and
    /// calibrate, instead of its own pretrained model.
    #[arg(long)]
    pub new_subject: bool,
    /// Overshoot guard: cut the pulse width when the angle is more than this above
    /// the desired angle (°, docs/SAFETY.md).
    #[arg(long, default_value_t = crate::session::engine::DEFAULT_OVERSHOOT_MARGIN_DEG)]
    pub overshoot_margin_deg: f64,
    /// Pulse current (mA) on a `rehastim2:` / `rehamove:` device (required there).
    #[arg(long)]
    pub current_ma: Option<f64>,
    /// Pulse frequency (Hz, 1–50) on those devices (default 40).
    #[arg(long)]
    pub frequency_hz: Option<f64>,
    /// Stimulator channel (1–8) on those devices (default 1).
    #[arg(long)]
    pub channel: Option<u8>,
    /// One JSON object per line; the last line is the summary.
    #[arg(long)]
    pub json: bool,
}

/// When `run` calibrates the model to the person.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CalibrateMode {
    Auto,
    Always,
    Never,
}

impl RunArgs {
    /// Whether this session is for a person the model was not pretrained on.
    pub fn is_new_subject(&self) -> bool {
        self.new_subject
            || SubjectParams::builtin(&self.subject).is_none()
            || !matches!(self.device.parse(), Ok(DeviceSpec::Sim(_)))
    }

    /// Whether to calibrate before the first trial with `model`.
    pub fn calibrates(&self, model: &HammersteinModel) -> bool {
        match self.calibrate {
            CalibrateMode::Always => true,
            CalibrateMode::Never => false,
            CalibrateMode::Auto => self.is_new_subject() && model.calibration.is_none(),
        }
    }
}

impl RunArgs {
    pub fn gains(&self) -> ControllerGains {
        ControllerGains {
            online_update: !self.no_online_update,
            ..ControllerGains::default()
        }
    }

    pub fn pretrain_config(&self) -> PretrainConfig {
        if self.is_new_subject() {
            return Self::model_config_for("", self.pretrain_signals);
        }
        Self::model_config_for(&self.subject, self.pretrain_signals)
    }

    /// The pretraining `run --subject SUBJECT` uses when no `--model` is given: the
    /// built-in subject's own model, else (a person the model has not seen) the
    /// population prior, with as many signals in all as four subjects would have.
    pub fn model_config_for(subject: &str, pretrain_signals: usize) -> PretrainConfig {
        if SubjectParams::builtin(subject).is_some() {
            return PretrainConfig {
                signals: pretrain_signals,
                subjects: vec![subject.to_string()],
                ..PretrainConfig::default()
            };
        }
        PretrainConfig::population_prior(4 * pretrain_signals)
    }
}

/// Every argument check that needs no model: done before pretraining (which can take
/// a minute), so a typo is reported at once.
impl RunArgs {
    pub fn validate(&self) -> anyhow::Result<(SubjectParams, DeviceSpec)> {
        anyhow::ensure!(
            crate::control::CONTROLLERS.contains(&self.controller.as_str()),
            "{}",
            factory::UnknownController(self.controller.clone())
        );
        let params = SubjectParams::resolve(&self.subject)?;
        let spec: DeviceSpec = self.device.parse()?;
        if let DeviceSpec::Sim(Some(name)) = &spec {
            SubjectParams::resolve(name)?;
        }
        self.check_numbers(&params)?;
        Ok((params, spec))
    }

    fn check_numbers(&self, p: &SubjectParams) -> anyhow::Result<f64> {
        let max = self
            .max_pw_us
            .unwrap_or_else(|| crate::limits::default_max_pw_us(p.u_sat_us));
        anyhow::ensure!(
            (0.0..=crate::limits::hard_max_pw_us()).contains(&max),
            "--max-pw-us {max} is outside 0–1000 µs"
        );
        anyhow::ensure!(
            (1..=100).contains(&self.iterations),
            "--iterations {} is outside 1–100",
            self.iterations
        );
        anyhow::ensure!(
            (1.0..=600.0).contains(&self.trial_s),
            "--trial-s {} is outside 1–600 s",
            self.trial_s
        );
        anyhow::ensure!(
            (0.0..=600.0).contains(&self.rest_s),
            "--rest-s {} is outside 0–600 s",
            self.rest_s
        );
        anyhow::ensure!(
            self.pretrain_signals >= 1,
            "--pretrain-signals must be at least 1"
        );
        anyhow::ensure!(
            self.overshoot_margin_deg.is_finite()
                && (0.0..=45.0).contains(&self.overshoot_margin_deg),
            "--overshoot-margin-deg {} is outside 0–45°",
            self.overshoot_margin_deg
        );
        Ok(max)
    }
}

/// Build the session configuration for a simulated subject.
pub fn session_config(
    a: &RunArgs,
    p: &SubjectParams,
    zero_offset_rad: f64,
) -> anyhow::Result<SessionConfig> {
    let max = a.check_numbers(p)?;
    Ok(SessionConfig {
        iterations: a.iterations,
        trial_samples: (a.trial_s / TS_S).round() as usize,
        ts_s: TS_S,
        rest_s: a.rest_s,
        trajectory: a.trajectory.clone(),
        limiter: Limiter::new(max, crate::limits::DEFAULT_RATE_LIMIT_US_PER_SAMPLE),
        rom_min_deg: -15.0,
        rom_max_deg: p.theta_max_rad.to_degrees() - 5.0,
        zero_offset_rad,
        overshoot_margin_deg: a.overshoot_margin_deg,
        ..SessionConfig::default()
    })
}

/// One whole session: zeroing (no stimulation), then the ILC session; `sink` sees
/// every event and `estop` can stop it from any thread.
pub fn run_session(
    a: &RunArgs,
    params: &SubjectParams,
    model: &HammersteinModel,
    gains: &ControllerGains,
    sink: &mut dyn EventSink,
    estop: &EmergencyStop,
) -> anyhow::Result<(SessionOutcome, String, Option<PathBuf>)> {
    // Fail on a bad controller name before anything stimulates.
    factory::build(&a.controller, model, gains, TS_S)?;
    let mut spec: DeviceSpec = a.device.parse()?;
    let mut extra = toml::Table::new();
    if let DeviceSpec::ScienceMode(sm) = &mut spec {
        sm.stim = Some(
            crate::device::sciencemode::profile::resolve(
                sm.protocol,
                None,
                a.current_ma,
                a.frequency_hz,
                a.channel,
            )
            .map_err(anyhow::Error::msg)?,
        );
        extra.insert("stimulation".into(), sm.record_table().into());
    } else if a.current_ma.is_some() || a.frequency_hz.is_some() || a.channel.is_some() {
        anyhow::bail!(
            "--current-ma, --frequency-hz and --channel apply to rehastim2:/rehamove: devices only"
        );
    }
    let (mut devices, device_name) =
        open_devices(&spec, params, a.angle.as_deref(), a.seed, !a.no_fatigue)?;
    estop.add_handle(devices.stimulator.stop_handle());
    let info = devices.stimulator.connect()?;
    let zero = zero_sensor(
        devices.sensor.as_mut(),
        devices.clock.as_mut(),
        &ZeroingConfig::default(),
    )
    .map_err(|e| anyhow::anyhow!("sensor zeroing failed: {e}"))?;
    let mut cfg = session_config(a, params, zero.offset_rad)?;
    // The device's pulse-width range caps the limiter (RehaStim2: 500 µs), said up front.
    let device_max = f64::from(info.hard_max_pw_us);
    if cfg.limiter.max_pw_us > device_max {
        eprintln!(
            "fes-ilc: note: {device_name} allows at most {device_max} µs: the session's maximum pulse width is lowered from {} µs to {device_max} µs",
            cfg.limiter.max_pw_us
        );
        cfg.limiter.max_pw_us = device_max;
    }
    let mut writer = match &a.record {
        Some(root) => {
            let rc = RecordConfig {
                subject_id: a
                    .subject_id
                    .clone()
                    .unwrap_or_else(|| format!("SIM-{}", params.name)),
                device: device_name.clone(),
                controller: a.controller.clone(),
                trajectory: a.trajectory.to_string(),
                iterations: a.iterations,
                trial_s: a.trial_s,
                rest_s: a.rest_s,
                seed: Some(a.seed),
                model_sha256: Some(model.content_hash()),
                software_version: String::new(),
                started: String::new(),
                extra,
                profile: None,
            };
            let mut w = RecordWriter::create(root, &rc)
                .map_err(|e| anyhow::anyhow!("record {}: {e}", root.display()))?;
            w.log("zeroed", 0.0, json!({"offset_deg": zero.offset_deg, "spread_deg": zero.spread_deg, "rate_hz": zero.rate_hz}))?;
            Some(w)
        }
        None => None,
    };
    let mut tee = Tee {
        first: sink,
        record: writer.as_mut(),
        error: None,
    };
    let peak = cfg
        .trajectory
        .sample(cfg.trial_samples, cfg.ts_s)?
        .iter()
        .cloned()
        .fold(0.0f64, f64::max);
    let limiter = cfg.limiter;
    let mut engine = SessionEngine::new(cfg, estop.clone(), &mut tee);
    let mut calibration = None;
    let start_model = if a.calibrates(model) {
        match calibrate(
            &mut engine,
            &mut devices,
            model,
            peak,
            &CalibrationConfig::default(),
        ) {
            Ok((m, report)) => {
                calibration = Some(report);
                m
            }
            // A stop during the calibration ends the session like a stop in a trial:
            // the record says why and the summary is written (no ILC trial ran).
            Err(cause) => {
                let outcome = engine.stopped_before_trials(&devices, cause);
                if let Some(e) = tee.error.take() {
                    anyhow::bail!("writing the record failed: {e}");
                }
                let dir = writer.map(RecordWriter::finish).transpose()?;
                return Ok((outcome, format!("{} (calibration)", a.controller), dir));
            }
        }
    } else {
        model.clone()
    };
    let inner = factory::build(&a.controller, &start_model, gains, TS_S)?;
    let mut controller: Box<dyn crate::control::IterativeController> =
        if start_model.calibration.is_some() {
            Box::new(FromBelow::new(inner, start_model.clone(), limiter))
        } else {
            inner
        };
    let mut outcome = engine.run(&mut devices, controller.as_mut())?;
    outcome.calibration = calibration;
    if let Some(e) = tee.error.take() {
        anyhow::bail!("writing the record failed: {e}");
    }
    let dir = writer.map(RecordWriter::finish).transpose()?;
    if let Some(d) = &dir {
        crate::report::write_svg_report(d)
            .map_err(|e| anyhow::anyhow!("report.svg in {}: {e:#}", d.display()))?;
    }
    // What the session learned is not thrown away: the adapted model goes into the
    // (already closed, so never lost) record and to `--save-model`.
    if let Some(m) = controller
        .adapted_model()
        .filter(|_| !outcome.iterations.is_empty())
    {
        if let Some(d) = &dir {
            m.save(d.join(MODEL_FILE))
                .map_err(|e| anyhow::anyhow!("saving the adapted model in the record: {e}"))?;
        }
        if let Some(p) = &a.save_model {
            m.save(p)
                .map_err(|e| anyhow::anyhow!("saving the adapted model: {e}"))?;
        }
    }
    Ok((outcome, controller.describe(), dir))
}

/// Fan events out to the front end and the record writer.
struct Tee<'a> {
    first: &'a mut dyn EventSink,
    record: Option<&'a mut RecordWriter>,
    error: Option<std::io::Error>,
}

impl EventSink for Tee<'_> {
    fn emit(&mut self, ev: SessionEvent) {
        if let Some(w) = self.record.as_deref_mut()
            && self.error.is_none()
            && let Err(e) = w.on_event(&ev)
        {
            self.error = Some(e);
        }
        self.first.emit(ev);
    }
}

/// A number for JSON (`null` when not finite).
pub(crate) fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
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
                "normalised_error": finite(metrics.normalised_error),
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
                "{:>9} {:>12.3e} {:>9.2} {:>11.2} {:>9.3}",
                m.iteration, m.mse_rad2, m.rmse_deg, m.max_abs_error_deg, m.normalised_error
            );
        }
    }
}

pub fn run(mut a: RunArgs, records_flag: Option<&std::path::Path>) -> anyhow::Result<()> {
    if a.record.is_none() {
        a.record = records_flag.map(PathBuf::from);
    }
    let rep = Reporter::new(a.json);
    let (params, _) = a.validate()?;
    let cfg = a.pretrain_config();
    if a.model.is_none() && !cache::cache_path(&cfg).exists() {
        rep.progress(json!({
            "event": "pretrain", "stage": "started", "signals": cfg.signals,
            "subjects": cfg.subjects, "cache": cache::cache_path(&cfg).display().to_string(),
        }));
    }
    let model =
        cache::obtain_with_events(a.model.as_deref(), &cfg, &mut |s| rep.note(&s), &mut |e| {
            rep.progress(pretrain_progress(e))
        })?;
    let started = std::time::Instant::now();
    if !a.json {
        println!(
            "subject {} · controller {} · trajectory {} · {} iterations · seed {}",
            params.name, a.controller, a.trajectory, a.iterations, a.seed
        );
        println!("iteration     MSE rad²  RMSE (°)  max |e| (°)  ‖e‖/‖y_d‖");
    }
    // SIGINT / SIGTERM / SIGHUP stop stimulation at once (the STOP goes to the device
    // from the signal thread); the engine then ends the session and the record says why.
    let estop = EmergencyStop::new();
    let in_session = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = in_session.clone();
    estop.install_signal_handlers(move |_| {
        if !flag.load(std::sync::atomic::Ordering::SeqCst) {
            std::process::exit(130);
        }
    })?;
    in_session.store(true, std::sync::atomic::Ordering::SeqCst);
    let (out, description, record_dir) = run_session(
        &a,
        &params,
        &model,
        &a.gains(),
        &mut JsonProgress(rep),
        &estop,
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
        "rmse_deg": out.iterations.iter().map(|m| m.rmse_deg).collect::<Vec<_>>(),
        "normalised_error": out.iterations.iter().map(|m| finite(m.normalised_error)).collect::<Vec<_>>(),
        "update_ms_max": out.update_ms.iter().cloned().fold(0.0, f64::max),
        "overshoot_guard_episodes": out.overshoot_guard_episodes,
        "calibration": out.calibration,
        "model_hash": model.content_hash(),
        "record": record_dir.as_ref().map(|d| d.display().to_string()),
        "report": record_dir.as_ref().map(|d| d.join("report.svg").display().to_string()),
        "seconds": started.elapsed().as_secs_f64(),
    });
    if a.json {
        rep.summary(summary);
    } else if let Some(s) = s {
        println!("{description}");
        if let Some(c) = &out.calibration {
            println!(
                "calibration: {:.1} s of stimulation, threshold {:.0} µs, top {:.0} µs, peak {:.1}° · e_MSE {:.2e} → {:.2e} rad² (prior → fitted)",
                c.fit.stimulation_s,
                c.fit.threshold_us,
                c.fit.top_us,
                c.fit.peak_angle_deg,
                c.fit.prior_e_mse_rad2,
                c.fit.e_mse_rad2
            );
        }
        println!(
            "overshoot guard: {} episode(s)",
            out.overshoot_guard_episodes
        );
        println!(
            "mean RMSE {:.2}° · final RMSE {:.2}° · best {:.2}° (iteration {}) · convergence {}",
            s.mean_rmse_deg,
            s.final_rmse_deg,
            s.best_rmse_deg,
            s.best_iteration,
            s.convergence_iteration
                .map(|i| format!("iteration {i}"))
                .unwrap_or_else(|| "not converged".into())
        );
    }
    if let Some(d) = record_dir.as_ref().filter(|_| !a.json) {
        println!(
            "record {} · report {}",
            d.display(),
            d.join("report.svg").display()
        );
    }
    if let Some(c) = out.stopped {
        anyhow::bail!("session stopped: {c}");
    }
    Ok(())
}

/// A pretraining event as a `--json` progress line: `{"event": "pretrain", "stage": …}`.
pub fn pretrain_progress(e: &crate::model::pretrain::PretrainEvent) -> serde_json::Value {
    let mut v = serde_json::to_value(e).unwrap_or_default();
    if let serde_json::Value::Object(m) = &mut v {
        let stage = m.remove("event").unwrap_or_default();
        m.insert("stage".into(), stage);
        m.insert("event".into(), "pretrain".into());
    }
    v
}
