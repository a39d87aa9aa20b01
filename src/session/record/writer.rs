//! Writing a record as the session runs: whole lines only, samples flushed often,
//! `summary.json` replaced atomically, the writer lock held until the end.

use super::dose::{DoseCounter, PulseSettings};
use super::format::ModelSource;
use super::format::{
    CALIBRATION_FILE, CALIBRATION_ITERATION, DAY_CHECK_FILE, FLUSH_EVERY_SAMPLES,
    ITERATIONS_HEADER, IterationRow, RecordConfig, RecordStatus, RecordSummary, RecordedStop,
    SAMPLES_HEADER, SampleRow, csv_line,
};
use super::lock::try_lock;
use crate::files::{atomic_write, ensure_private_dir};
use crate::session::events::{SessionEvent, StopCause};
use crate::session::zeroing::{file_timestamp_utc, rfc3339_utc};
use crate::signal::{IterationMetrics, SessionSummary};
use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// Writes one session record. Feed it every [`SessionEvent`]; call [`finish`](Self::finish)
/// at the end. Dropping an unfinished writer marks the record interrupted.
pub struct RecordWriter {
    dir: PathBuf,
    samples: File,
    iterations: File,
    events: File,
    /// `calibration.csv`, opened with the first calibration sample.
    calibration: Option<File>,
    /// `day_check.csv`, and whether iteration-0 samples are the new-day check's.
    day_check: Option<File>,
    in_day_check: bool,
    /// The probe file being written (`probe-before.csv` …), between its start and end.
    probe: Option<File>,
    /// Complete sample lines not yet written.
    pending: Vec<u8>,
    pending_rows: usize,
    summary: RecordSummary,
    metrics: Vec<IterationMetrics>,
    finished_event: Option<bool>,
    done: bool,
    dose: DoseCounter,
    _lock: File,
}

fn private_file(path: &Path, append: bool) -> io::Result<File> {
    let mut o = OpenOptions::new();
    o.create(true);
    if append {
        o.append(true);
    } else {
        o.write(true).truncate(true);
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(0o600);
    }
    o.open(path)
}

impl RecordWriter {
    /// Create `root/<UTC time>_<subject id>/` (0700, files 0600), write `config.toml`,
    /// empty data files with headers, and `summary.json` with status `running`.
    pub fn create(root: &Path, config: &RecordConfig) -> io::Result<Self> {
        crate::profile::check_id(&config.subject_id)
            .map_err(|m| io::Error::new(io::ErrorKind::InvalidInput, format!("subject id {m}")))?;
        ensure_private_dir(root)?;
        let now = SystemTime::now();
        let base = format!("{}_{}", file_timestamp_utc(now), config.subject_id);
        let mut dir = root.join(&base);
        let mut n = 1;
        loop {
            match std::fs::create_dir(&dir) {
                Ok(()) => break,
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists && n < 1000 => {
                    n += 1;
                    dir = root.join(format!("{base}-{n}"));
                }
                Err(e) => return Err(e),
            }
        }
        crate::files::set_mode(&dir, 0o700)?;
        let lock = private_file(&dir.join(".writer.lock"), false)?;
        try_lock(&lock, true);

        let mut cfg = config.clone();
        if cfg.software_version.is_empty() {
            cfg.software_version = env!("CARGO_PKG_VERSION").to_string();
        }
        if cfg.started.is_empty() {
            cfg.started = rfc3339_utc(now);
        }
        let text = toml::to_string(&cfg).map_err(io::Error::other)?;
        atomic_write(
            &dir.join("config.toml"),
            format!("# fes-ilc session record configuration\n{text}").as_bytes(),
            false,
        )?;
        let mut samples = private_file(&dir.join("samples.csv"), true)?;
        samples.write_all(format!("{SAMPLES_HEADER}\n").as_bytes())?;
        let mut iterations = private_file(&dir.join("iterations.csv"), true)?;
        iterations.write_all(format!("{ITERATIONS_HEADER}\n").as_bytes())?;
        let events = private_file(&dir.join("events.jsonl"), true)?;
        // A simulated programme's day (docs/SUBJECT.md, "Day-to-day change").
        let simulated_day = cfg
            .extra
            .get(super::format::SIMULATED_DAY_CHANGE_KEY)
            .and_then(|t| t.get("day"))
            .and_then(|d| d.as_integer());
        let summary = RecordSummary {
            status: RecordStatus::Running,
            subject_id: cfg.subject_id.clone(),
            software_version: cfg.software_version.clone(),
            started: cfg.started.clone(),
            ended: None,
            iterations_planned: cfg.iterations,
            iterations_completed: 0,
            last_t_s: 0.0,
            samples: 0,
            stops: Vec::new(),
            summary: None,
            writer_pid: std::process::id(),
            calibration: None,
            overshoot_guard_episodes: 0,
            guard_ended_trials: vec![],
            target: None,
            fatigue: None,
            rest_changes: vec![],
            controller: cfg.controller.clone(),
            trajectory: cfg.trajectory.clone(),
            programme_day: simulated_day
                .or_else(|| super::history::programme_day(root, &cfg.subject_id, &cfg.started)),
            simulated_day,
            model: None,
            final_normalised_error: None,
            dose: None,
            day_check: None,
            probes: vec![],
            protocol: cfg
                .extra
                .get("protocol")
                .and_then(|v| v.as_str())
                .map(str::to_string),
        };
        let mut w = Self {
            dir,
            samples,
            iterations,
            events,
            calibration: None,
            day_check: None,
            in_day_check: false,
            probe: None,
            pending: Vec::with_capacity(1024),
            pending_rows: 0,
            summary,
            metrics: Vec::new(),
            finished_event: None,
            done: false,
            dose: DoseCounter::new(PulseSettings::of(&cfg)),
            _lock: lock,
        };
        w.write_summary()?;
        Ok(w)
    }

    /// The record folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Consume one engine event.
    pub fn on_event(&mut self, ev: &SessionEvent) -> io::Result<()> {
        match ev {
            SessionEvent::Sample {
                iteration,
                k,
                t_s,
                desired_rad,
                angle_rad,
                pulse_width_us,
                control_signal,
            } if *iteration == CALIBRATION_ITERATION => {
                let line = csv_line(&sample_row(
                    *iteration,
                    *k,
                    *t_s,
                    *desired_rad,
                    *angle_rad,
                    *pulse_width_us,
                    *control_signal,
                ))?;
                let (slot, name) = if self.in_day_check {
                    (&mut self.day_check, DAY_CHECK_FILE)
                } else {
                    (&mut self.calibration, CALIBRATION_FILE)
                };
                let file = match slot {
                    Some(f) => f,
                    None => {
                        let mut f = private_file(&self.dir.join(name), true)?;
                        f.write_all(format!("{SAMPLES_HEADER}\n").as_bytes())?;
                        slot.insert(f)
                    }
                };
                file.write_all(&line)?;
                self.dose.add(*pulse_width_us);
                self.summary.last_t_s = *t_s;
                return Ok(());
            }
            SessionEvent::Sample {
                iteration,
                k,
                t_s,
                desired_rad,
                angle_rad,
                pulse_width_us,
                control_signal,
            } => {
                self.pending.extend(csv_line(&sample_row(
                    *iteration,
                    *k,
                    *t_s,
                    *desired_rad,
                    *angle_rad,
                    *pulse_width_us,
                    *control_signal,
                ))?);
                self.pending_rows += 1;
                self.dose.add(*pulse_width_us);
                self.summary.samples += 1;
                self.summary.last_t_s = *t_s;
                if self.pending_rows >= FLUSH_EVERY_SAMPLES {
                    self.flush_samples()?;
                }
                return Ok(());
            }
            SessionEvent::Resting { .. } => {
                // Countdown ticks carry nothing worth keeping.
                return Ok(());
            }
            SessionEvent::ProbeSample {
                when,
                k,
                t_s,
                desired_rad,
                angle_rad,
                pulse_width_us,
            } => {
                let line = csv_line(&SampleRow {
                    iteration: 0,
                    k: *k,
                    t_s: *t_s,
                    desired_deg: desired_rad.to_degrees(),
                    angle_deg: angle_rad.to_degrees(),
                    pulse_width_us: *pulse_width_us,
                    control_signal: 0.0,
                })?;
                let file = match &mut self.probe {
                    Some(f) => f,
                    None => {
                        let mut f = private_file(&self.dir.join(when.file()), false)?;
                        f.write_all(format!("{SAMPLES_HEADER}\n").as_bytes())?;
                        self.probe.insert(f)
                    }
                };
                file.write_all(&line)?;
                self.dose.add(*pulse_width_us);
                self.summary.last_t_s = *t_s;
                return Ok(());
            }
            SessionEvent::ProbeStarted { when, t_s, .. } => {
                let mut f = private_file(&self.dir.join(when.file()), false)?;
                f.write_all(format!("{SAMPLES_HEADER}\n").as_bytes())?;
                self.probe = Some(f);
                self.summary.last_t_s = *t_s;
            }
            SessionEvent::ProbeEnded { when, t_s, metrics } => {
                if let Some(f) = self.probe.take() {
                    f.sync_all()?;
                }
                self.summary
                    .probes
                    .retain(|p: &crate::session::probe::ProbeResult| p.when != *when);
                self.summary
                    .probes
                    .push(crate::session::probe::ProbeResult::of(*when, metrics));
                self.summary.last_t_s = *t_s;
                self.write_event_line(ev)?;
                return self.write_summary();
            }
            SessionEvent::TrialStarted { t_s, .. } => {
                self.flush_samples()?;
                self.summary.last_t_s = *t_s;
            }
            SessionEvent::TrialEnded { t_s, metrics, .. } => {
                self.flush_samples()?;
                let m = metrics;
                self.iterations
                    .write_all(&csv_line(&IterationRow::new(*t_s, m))?)?;
                self.metrics.push(*m);
                self.summary.iterations_completed = self.metrics.len();
                self.summary.final_normalised_error =
                    Some(m.normalised_error).filter(|x| x.is_finite());
                self.summary.summary = SessionSummary::from_iterations(&self.metrics);
                self.summary.last_t_s = *t_s;
                self.samples.sync_data()?;
                self.iterations.sync_data()?;
            }
            SessionEvent::OvershootGuard { t_s, .. } => {
                self.summary.overshoot_guard_episodes += 1;
                self.summary.last_t_s = *t_s;
            }
            SessionEvent::SensorGlitch { t_s, .. } => {
                self.summary.last_t_s = *t_s;
                return self.write_event_line(ev);
            }
            SessionEvent::Calibrated { t_s, report } => {
                if let Some(f) = &mut self.calibration {
                    f.sync_data()?;
                }
                self.summary.calibration = Some(report.clone());
                self.summary.last_t_s = *t_s;
                self.write_event_line(ev)?;
                return self.write_summary();
            }
            SessionEvent::DayCheckStarted { t_s } => {
                self.in_day_check = true;
                self.summary.last_t_s = *t_s;
            }
            SessionEvent::DayChecked { t_s, check } => {
                self.in_day_check = false;
                if let Some(f) = &mut self.day_check {
                    f.sync_data()?;
                }
                self.summary.day_check = Some(check.clone());
                self.summary.last_t_s = *t_s;
                self.write_event_line(ev)?;
                return self.write_summary();
            }
            SessionEvent::FatigueSuspected { t_s, finding } => {
                self.summary.fatigue = Some((*finding).into());
                self.summary.last_t_s = *t_s;
                self.write_event_line(ev)?;
                return self.write_summary();
            }
            SessionEvent::TargetChecked { t_s, target } => {
                self.summary.target = Some(target.clone());
                self.summary.last_t_s = *t_s;
                self.write_event_line(ev)?;
                return self.write_summary();
            }
            SessionEvent::TargetQuestion { t_s, .. } => {
                self.summary.last_t_s = *t_s;
                self.write_event_line(ev)?;
            }
            SessionEvent::GuardEndedTrial { iteration, t_s, .. } => {
                self.summary.guard_ended_trials.push(*iteration);
                self.summary.last_t_s = *t_s;
            }
            SessionEvent::RestLengthened { t_s, change } => {
                self.summary.rest_changes.push(*change);
                self.summary.last_t_s = *t_s;
                self.write_event_line(ev)?;
                return self.write_summary();
            }
            SessionEvent::ModelUpdated { t_s, .. } | SessionEvent::WaitingForRelax { t_s, .. } => {
                self.summary.last_t_s = *t_s
            }
            // Pauses are kept: the record shows when the operator held the session.
            SessionEvent::Paused { t_s, .. } | SessionEvent::Resumed { t_s, .. } => {
                self.summary.last_t_s = *t_s;
                self.write_event_line(ev)?;
            }
            SessionEvent::Stopped { t_s, cause } => {
                self.flush_samples()?;
                self.summary.stops.push(RecordedStop {
                    t_s: *t_s,
                    cause: cause.clone(),
                    message: cause.to_string(),
                });
                self.summary.last_t_s = *t_s;
            }
            SessionEvent::Finished {
                t_s,
                completed,
                summary,
            } => {
                self.flush_samples()?;
                self.finished_event = Some(*completed);
                if let Some(s) = summary {
                    self.summary.summary = Some(s.clone());
                }
                self.summary.last_t_s = *t_s;
            }
        }
        self.write_event_line(ev)?;
        if matches!(
            ev,
            SessionEvent::TrialEnded { .. } | SessionEvent::Stopped { .. }
        ) {
            self.write_summary()?;
        }
        Ok(())
    }

    /// Session time of the last event written (s).
    pub fn last_t_s(&self) -> f64 {
        self.summary.last_t_s
    }

    /// Log something that is not a [`SessionEvent`] (a device fault seen outside a trial,
    /// a note by the operator …) to `events.jsonl`, tagged `"event": kind`.
    pub fn log(&mut self, kind: &str, t_s: f64, fields: serde_json::Value) -> io::Result<()> {
        let mut obj = serde_json::Map::new();
        obj.insert("event".into(), kind.into());
        obj.insert("t_s".into(), t_s.into());
        if let serde_json::Value::Object(m) = fields {
            obj.extend(m);
        }
        obj.insert("wall_time".into(), rfc3339_utc(SystemTime::now()).into());
        self.write_json_line(&serde_json::Value::Object(obj))
    }

    fn write_event_line(&mut self, ev: &SessionEvent) -> io::Result<()> {
        let mut v = serde_json::to_value(ev).map_err(io::Error::other)?;
        if let serde_json::Value::Object(m) = &mut v {
            // y_d is in samples.csv; keep the event line short.
            if m.remove("desired_rad").is_some() {
                let file = match ev {
                    SessionEvent::ProbeStarted { when, .. } => when.file(),
                    _ => "samples.csv",
                };
                m.insert("desired_in".into(), file.into());
            }
            if let SessionEvent::Stopped { cause, .. } = ev {
                m.insert("message".into(), cause.to_string().into());
            }
            m.insert("wall_time".into(), rfc3339_utc(SystemTime::now()).into());
        }
        self.write_json_line(&v)
    }

    fn write_json_line(&mut self, v: &serde_json::Value) -> io::Result<()> {
        let mut line = serde_json::to_string(v).map_err(io::Error::other)?;
        line.push('\n');
        self.events.write_all(line.as_bytes())
    }

    /// Write buffered sample rows (whole lines, one write call).
    pub fn flush_samples(&mut self) -> io::Result<()> {
        if !self.pending.is_empty() {
            self.samples.write_all(&self.pending)?;
            self.pending.clear();
            self.pending_rows = 0;
        }
        Ok(())
    }

    fn write_summary(&mut self) -> io::Result<()> {
        self.refresh_summary();
        let text = serde_json::to_string_pretty(&self.summary).map_err(io::Error::other)?;
        atomic_write(
            &self.dir.join("summary.json"),
            format!("{text}\n").as_bytes(),
            false,
        )
    }

    /// The dose so far, and the model's source once a trial has run on it.
    fn refresh_summary(&mut self) {
        self.summary.dose = Some(self.dose.dose());
        let adapted = self
            .summary
            .day_check
            .as_ref()
            .is_some_and(|c| c.decision == crate::session::day_check::DayDecision::Adapt);
        self.summary.model = if self.summary.calibration.is_some() {
            Some(ModelSource::Calibrated)
        } else if adapted && (self.summary.iterations_completed > 0 || self.done) {
            Some(ModelSource::Adapted)
        } else if self.summary.iterations_completed > 0 || self.done {
            Some(ModelSource::Reused)
        } else {
            None
        };
    }

    /// The summary as it stands.
    pub fn summary(&self) -> &RecordSummary {
        &self.summary
    }

    /// Flush and sync everything, write the final `summary.json` and release the lock.
    /// Status: `completed` after `Finished { completed: true }`, `stopped` after an
    /// unfinished `Finished` or a stop, else `interrupted`. Returns the record folder.
    pub fn finish(mut self) -> io::Result<PathBuf> {
        let status = match self.finished_event {
            Some(true) => RecordStatus::Completed,
            Some(false) => RecordStatus::Stopped,
            None if !self.summary.stops.is_empty() => RecordStatus::Stopped,
            None => RecordStatus::Interrupted,
        };
        self.close(status)?;
        Ok(self.dir.clone())
    }

    fn close(&mut self, status: RecordStatus) -> io::Result<()> {
        self.done = true;
        self.flush_samples()?;
        self.samples.sync_all()?;
        self.iterations.sync_all()?;
        self.events.sync_all()?;
        if self.summary.summary.is_none() {
            self.summary.summary = SessionSummary::from_iterations(&self.metrics);
        }
        self.summary.status = status;
        self.summary.ended = Some(rfc3339_utc(SystemTime::now()));
        self.write_summary()?;
        // A closed record has no lock file: one left in a folder means its writer died.
        let _ = std::fs::remove_file(self.dir.join(super::lock::LOCK_FILE));
        Ok(())
    }
}

impl RecordWriter {
    /// Close a record whose writing failed (disk full, folder read-only): record the
    /// stop `cause` and status `stopped`, as far as the file system still allows. The
    /// summary is written atomically, else (a folder made read-only) in place; data
    /// already written stays, a torn last line is skipped by [`SessionRecord::load`].
    pub fn close_failed(mut self, t_s: f64, cause: StopCause) -> io::Result<PathBuf> {
        self.done = true;
        let _ = self.flush_samples();
        let _ = self.write_event_line(&SessionEvent::Stopped {
            t_s,
            cause: cause.clone(),
        });
        self.summary.stops.push(RecordedStop {
            t_s,
            message: cause.to_string(),
            cause,
        });
        self.summary.last_t_s = self.summary.last_t_s.max(t_s);
        if self.summary.summary.is_none() {
            self.summary.summary = SessionSummary::from_iterations(&self.metrics);
        }
        self.summary.status = RecordStatus::Stopped;
        self.summary.ended = Some(rfc3339_utc(SystemTime::now()));
        self.refresh_summary();
        let text = serde_json::to_string_pretty(&self.summary).map_err(io::Error::other)?;
        let path = self.dir.join("summary.json");
        let text = format!("{text}\n");
        if let Err(e) = atomic_write(&path, text.as_bytes(), false) {
            if e.kind() != io::ErrorKind::PermissionDenied {
                return Err(e);
            }
            // The folder is read-only, the file itself may still be writable.
            let mut f = OpenOptions::new().write(true).truncate(true).open(&path)?;
            f.write_all(text.as_bytes())?;
            f.sync_all()?;
        }
        let _ = self.events.sync_all();
        let _ = self.samples.sync_all();
        let _ = std::fs::remove_file(self.dir.join(super::lock::LOCK_FILE));
        Ok(self.dir.clone())
    }
}

impl Drop for RecordWriter {
    fn drop(&mut self) {
        if !self.done {
            // Unwinding from a panic (the hook has already stopped stimulation): the
            // record says so, with the message, as its stop cause.
            if std::thread::panicking()
                && let Some(cause @ StopCause::Panic { .. }) =
                    crate::session::safety::global().cause()
            {
                let t_s = self.summary.last_t_s;
                let _ = self.on_event(&SessionEvent::Stopped { t_s, cause });
                let _ = self.close(RecordStatus::Stopped);
                return;
            }
            // Best effort: keep what we have and say it was interrupted.
            let _ = self.close(RecordStatus::Interrupted);
        }
    }
}

/// One `samples.csv`-shaped row from a sample event's fields (angles in degrees).
fn sample_row(
    iteration: usize,
    k: usize,
    t_s: f64,
    desired_rad: f64,
    angle_rad: f64,
    pulse_width_us: f64,
    control_signal: f64,
) -> SampleRow {
    SampleRow {
        iteration,
        k,
        t_s,
        desired_deg: desired_rad.to_degrees(),
        angle_deg: angle_rad.to_degrees(),
        pulse_width_us,
        control_signal,
    }
}
