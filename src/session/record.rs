//! Session records (docs/FORMATS.md): one folder per session, written as the session runs.
//!
//! ```text
//! 2026-12-13T01-23-45Z_SIM-U1/
//!   config.toml      profile snapshot, software version, seed, controller, trajectory, device
//!   samples.csv      iteration,k,t_s,desired_deg,angle_deg,pulse_width_us,control_signal
//!   calibration.csv  the calibration trial (iteration 0), same columns (only if one ran)
//!   iterations.csv   per-iteration metrics (docs/METHOD.md)
//!   events.jsonl     one JSON object per line: trials, stops, faults, model updates
//!   summary.json     status running → completed | stopped | interrupted, and the session summary (docs/METHOD.md, metrics)
//!   .writer.lock     held (flock) while a writer is alive
//! ```
//!
//! Crash safety: data files only ever receive whole lines in one `write` call, samples are
//! flushed at least every 10 samples (100 ms of session time), and `summary.json` is
//! replaced atomically. A record whose summary still says `running` while no writer holds
//! the lock was interrupted (crash, `kill -9`, power loss) and reads as such.

use super::events::{SessionEvent, StopCause};
use super::zeroing::{file_timestamp_utc, rfc3339_utc};
use crate::files::{atomic_write, ensure_private_dir};
use crate::profile::Profile;
use crate::profile::store::resolve_dir;
use crate::signal::{IterationMetrics, SessionSummary};
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// Environment variable that overrides the default records directory.
pub const RECORDS_ENV: &str = "FES_ILC_RECORDS";
/// The model as the session's online updates left it, kept in the record.
pub const MODEL_FILE: &str = "model.json";
pub const SAMPLES_HEADER: &str =
    "iteration,k,t_s,desired_deg,angle_deg,pulse_width_us,control_signal";
pub const ITERATIONS_HEADER: &str =
    "iteration,t_s,mse_rad2,rmse_rad,rmse_deg,max_abs_error_rad,max_abs_error_deg,normalised_error";
/// The columns every version of `iterations.csv` starts with (older records lack
/// `normalised_error`; it reads as NaN).
const ITERATIONS_HEADER_V1: &str =
    "iteration,t_s,mse_rad2,rmse_rad,rmse_deg,max_abs_error_rad,max_abs_error_deg";
/// The calibration trial's samples (iteration 0), same columns as `samples.csv`.
pub const CALIBRATION_FILE: &str = "calibration.csv";
/// Iteration number of the calibration trial in events and `calibration.csv`.
pub const CALIBRATION_ITERATION: usize = 0;
/// Samples are written at least this often (10 samples = 100 ms of session time).
pub const FLUSH_EVERY_SAMPLES: usize = 10;

/// `--records DIR` if given, else `$FES_ILC_RECORDS`, else `<data dir>/fes-ilc/records`.
pub fn records_dir(flag: Option<&Path>) -> Result<PathBuf, crate::profile::ProfileError> {
    resolve_dir(flag, RECORDS_ENV, "records")
}

/// What a session was run with: `config.toml` of the record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordConfig {
    /// Pseudonymous subject id (the folder name ends with it).
    pub subject_id: String,
    /// Device spec, e.g. `sim:stroke-1` or `serial:/dev/ttyUSB0`.
    pub device: String,
    pub controller: String,
    /// Trajectory spec (`bell:50` …).
    pub trajectory: String,
    pub iterations: usize,
    pub trial_s: f64,
    pub rest_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// SHA-256 of the model the session started from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_sha256: Option<String>,
    /// Filled in by [`RecordWriter::create`] when empty.
    #[serde(default)]
    pub software_version: String,
    /// RFC 3339 UTC; filled in by [`RecordWriter::create`] when empty.
    #[serde(default)]
    pub started: String,
    /// Anything else worth keeping (controller gains, sim config …).
    #[serde(default, skip_serializing_if = "toml::Table::is_empty")]
    pub extra: toml::Table,
    /// Snapshot of the profile at session start (last: TOML tables go at the end).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub profile: Option<Profile>,
}

impl RecordConfig {
    /// A config from a profile's session defaults.
    pub fn from_profile(profile: &Profile) -> Self {
        Self {
            subject_id: profile.id.clone(),
            device: profile.device.stimulator.clone(),
            controller: profile.controller.name.clone(),
            trajectory: profile.session.trajectory.clone(),
            iterations: profile.session.iterations,
            trial_s: profile.session.trial_s,
            rest_s: profile.session.rest_s,
            seed: None,
            model_sha256: profile.model.as_ref().map(|m| m.sha256.clone()),
            software_version: String::new(),
            started: String::new(),
            extra: toml::Table::new(),
            profile: Some(profile.clone()),
        }
    }
}

/// Record status in `summary.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordStatus {
    /// A writer is (or, if none holds the lock, was) writing.
    Running,
    /// Every planned iteration ran.
    Completed,
    /// Stopped early: emergency stop, safety stop, operator quit.
    Stopped,
    /// The writer died without finishing (crash, kill -9, power loss).
    Interrupted,
}

impl std::fmt::Display for RecordStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RecordStatus::Running => "running",
            RecordStatus::Completed => "completed",
            RecordStatus::Stopped => "stopped",
            RecordStatus::Interrupted => "interrupted",
        })
    }
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordSummary {
    pub status: RecordStatus,
    pub subject_id: String,
    pub software_version: String,
    pub started: String,
    #[serde(default)]
    pub ended: Option<String>,
    pub iterations_planned: usize,
    pub iterations_completed: usize,
    /// Session time of the last event written (s).
    pub last_t_s: f64,
    pub samples: usize,
    /// Every stimulation stop, with its session time.
    #[serde(default)]
    pub stops: Vec<RecordedStop>,
    /// The session summary of docs/METHOD.md (so far, while running).
    #[serde(default)]
    pub summary: Option<SessionSummary>,
    /// Process id of the writer (informational; liveness uses the lock).
    #[serde(default)]
    pub writer_pid: u32,
    /// The calibration to the person, if the session ran one (docs/METHOD.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<super::calibration::CalibrationReport>,
    /// How often the overshoot guard cut the pulse width (calibration included).
    #[serde(default)]
    pub overshoot_guard_episodes: usize,
    /// The session's fatigue finding with its advice, if it showed one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fatigue: Option<super::fatigue::FatigueNote>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedStop {
    pub t_s: f64,
    pub cause: StopCause,
    pub message: String,
}

/// Writes one session record. Feed it every [`SessionEvent`]; call [`finish`](Self::finish)
/// at the end. Dropping an unfinished writer marks the record interrupted.
pub struct RecordWriter {
    dir: PathBuf,
    samples: File,
    iterations: File,
    events: File,
    /// `calibration.csv`, opened with the first calibration sample.
    calibration: Option<File>,
    /// Complete sample lines not yet written.
    pending: String,
    pending_rows: usize,
    summary: RecordSummary,
    metrics: Vec<IterationMetrics>,
    finished_event: Option<bool>,
    done: bool,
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

#[cfg(unix)]
pub(crate) fn try_lock(file: &File, exclusive_wait: bool) -> bool {
    use std::os::unix::io::AsRawFd;
    let op = if exclusive_wait {
        libc::LOCK_EX
    } else {
        libc::LOCK_EX | libc::LOCK_NB
    };
    // SAFETY: flock on a file descriptor we own; no memory is touched.
    unsafe { libc::flock(file.as_raw_fd(), op) == 0 }
}

#[cfg(not(unix))]
pub(crate) fn try_lock(_file: &File, _exclusive_wait: bool) -> bool {
    true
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
            fatigue: None,
        };
        let mut w = Self {
            dir,
            samples,
            iterations,
            events,
            calibration: None,
            pending: String::with_capacity(1024),
            pending_rows: 0,
            summary,
            metrics: Vec::new(),
            finished_event: None,
            done: false,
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
                let line = format!(
                    "{iteration},{k},{},{},{},{},{}\n",
                    num(*t_s),
                    num(desired_rad.to_degrees()),
                    num(angle_rad.to_degrees()),
                    num(*pulse_width_us),
                    num(*control_signal)
                );
                let file = match &mut self.calibration {
                    Some(f) => f,
                    None => {
                        let mut f = private_file(&self.dir.join(CALIBRATION_FILE), true)?;
                        f.write_all(format!("{SAMPLES_HEADER}\n").as_bytes())?;
                        self.calibration.insert(f)
                    }
                };
                file.write_all(line.as_bytes())?;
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
                use std::fmt::Write as _;
                let _ = writeln!(
                    self.pending,
                    "{iteration},{k},{},{},{},{},{}",
                    num(*t_s),
                    num(desired_rad.to_degrees()),
                    num(angle_rad.to_degrees()),
                    num(*pulse_width_us),
                    num(*control_signal)
                );
                self.pending_rows += 1;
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
            SessionEvent::TrialStarted { t_s, .. } => {
                self.flush_samples()?;
                self.summary.last_t_s = *t_s;
            }
            SessionEvent::TrialEnded { t_s, metrics, .. } => {
                self.flush_samples()?;
                let m = metrics;
                self.iterations.write_all(
                    format!(
                        "{},{},{},{},{},{},{},{}\n",
                        m.iteration,
                        num(*t_s),
                        num(m.mse_rad2),
                        num(m.rmse_rad),
                        num(m.rmse_deg),
                        num(m.max_abs_error_rad),
                        num(m.max_abs_error_deg),
                        num(m.normalised_error)
                    )
                    .as_bytes(),
                )?;
                self.metrics.push(*m);
                self.summary.iterations_completed = self.metrics.len();
                self.summary.summary = SessionSummary::from_iterations(&self.metrics);
                self.summary.last_t_s = *t_s;
                self.samples.sync_data()?;
                self.iterations.sync_data()?;
            }
            SessionEvent::OvershootGuard { t_s, .. } => {
                self.summary.overshoot_guard_episodes += 1;
                self.summary.last_t_s = *t_s;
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
            SessionEvent::FatigueSuspected { t_s, finding } => {
                self.summary.fatigue = Some((*finding).into());
                self.summary.last_t_s = *t_s;
                self.write_event_line(ev)?;
                return self.write_summary();
            }
            SessionEvent::ModelUpdated { t_s, .. }
            | SessionEvent::Paused { t_s, .. }
            | SessionEvent::Resumed { t_s, .. } => self.summary.last_t_s = *t_s,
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
                m.insert("desired_in".into(), "samples.csv".into());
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
            self.samples.write_all(self.pending.as_bytes())?;
            self.pending.clear();
            self.pending_rows = 0;
        }
        Ok(())
    }

    fn write_summary(&mut self) -> io::Result<()> {
        let text = serde_json::to_string_pretty(&self.summary).map_err(io::Error::other)?;
        atomic_write(
            &self.dir.join("summary.json"),
            format!("{text}\n").as_bytes(),
            false,
        )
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
        let _ = std::fs::remove_file(self.dir.join(super::record_lock::LOCK_FILE));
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
        let _ = std::fs::remove_file(self.dir.join(super::record_lock::LOCK_FILE));
        Ok(self.dir.clone())
    }
}

impl Drop for RecordWriter {
    fn drop(&mut self) {
        if !self.done {
            // Unwinding from a panic (the hook has already stopped stimulation): the
            // record says so, with the message, as its stop cause.
            if std::thread::panicking()
                && let Some(cause @ StopCause::Panic { .. }) = super::safety::global().cause()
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

/// Shortest exact decimal for a finite number; `NaN` as empty (missing) field.
fn num(x: f64) -> String {
    if x.is_finite() {
        let s = format!("{x}");
        if s == "-0" { "0".into() } else { s }
    } else {
        String::new()
    }
}

/// One row of `samples.csv` (degrees, as in the file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SampleRow {
    pub iteration: usize,
    pub k: usize,
    pub t_s: f64,
    pub desired_deg: f64,
    pub angle_deg: f64,
    pub pulse_width_us: f64,
    pub control_signal: f64,
}

/// One row of `iterations.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IterationRow {
    pub iteration: usize,
    pub t_s: f64,
    pub mse_rad2: f64,
    pub rmse_rad: f64,
    pub rmse_deg: f64,
    pub max_abs_error_rad: f64,
    pub max_abs_error_deg: f64,
    /// ‖e‖/‖y_d‖; NaN (empty) in records written before the column existed.
    #[serde(
        default = "crate::signal::metrics::nan",
        with = "crate::signal::metrics::nan_as_null"
    )]
    pub normalised_error: f64,
}

impl IterationRow {
    pub fn metrics(&self) -> IterationMetrics {
        IterationMetrics {
            iteration: self.iteration,
            mse_rad2: self.mse_rad2,
            rmse_rad: self.rmse_rad,
            rmse_deg: self.rmse_deg,
            max_abs_error_rad: self.max_abs_error_rad,
            max_abs_error_deg: self.max_abs_error_deg,
            normalised_error: self.normalised_error,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    /// `line` 0: no particular line.
    #[error("{path}{}: {message}", if *line == 0 { String::new() } else { format!(":{line}") })]
    Parse {
        path: String,
        line: usize,
        message: String,
    },
    #[error("{0}: not a fes-ilc session record (no summary.json)")]
    NotARecord(String),
}

/// A session record read back from disk.
#[derive(Debug, Clone)]
pub struct SessionRecord {
    pub dir: PathBuf,
    pub config: RecordConfig,
    pub summary: RecordSummary,
    /// `summary.status`, except `running` with no live writer reads `interrupted`.
    pub status: RecordStatus,
    pub samples: Vec<SampleRow>,
    pub iterations: Vec<IterationRow>,
    pub events: Vec<serde_json::Value>,
}

impl SessionRecord {
    /// Read a record folder. A trailing partial line (a crash mid-write of an older
    /// version or a foreign tool) is ignored; any other bad line is an error naming it.
    pub fn load(dir: &Path) -> Result<SessionRecord, RecordError> {
        let summary_path = dir.join("summary.json");
        if !summary_path.exists() {
            return Err(RecordError::NotARecord(dir.display().to_string()));
        }
        let summary: RecordSummary = read_json(&summary_path)?;
        let config_path = dir.join("config.toml");
        let config: RecordConfig = {
            let text = read_text(&config_path)?;
            toml::from_str(&text).map_err(|e: toml::de::Error| RecordError::Parse {
                path: config_path.display().to_string(),
                line: e.span().map_or(0, |s| {
                    text[..s.start.min(text.len())].matches('\n').count() + 1
                }),
                message: e.message().to_string(),
            })?
        };
        let status = if summary.status == RecordStatus::Running && !writer_alive(dir) {
            RecordStatus::Interrupted
        } else {
            summary.status
        };
        let samples = read_csv(&dir.join("samples.csv"), SAMPLES_HEADER)?;
        let iterations = read_csv(&dir.join("iterations.csv"), ITERATIONS_HEADER_V1)?;
        let events_path = dir.join("events.jsonl");
        let text = read_text(&events_path)?;
        let mut events = Vec::new();
        for (i, line) in complete_lines(&text).enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            events.push(serde_json::from_str(line).map_err(|e| RecordError::Parse {
                path: events_path.display().to_string(),
                line: i + 1,
                message: e.to_string(),
            })?);
        }
        Ok(SessionRecord {
            dir: dir.to_path_buf(),
            config,
            summary,
            status,
            samples,
            iterations,
            events,
        })
    }

    /// Per-iteration metrics.
    pub fn metrics(&self) -> Vec<IterationMetrics> {
        self.iterations.iter().map(IterationRow::metrics).collect()
    }

    /// The session summary (from `summary.json`, else recomputed from the iterations).
    pub fn session_summary(&self) -> Option<SessionSummary> {
        self.summary
            .summary
            .clone()
            .or_else(|| SessionSummary::from_iterations(&self.metrics()))
    }
}

/// True if some process holds the record's writer lock.
pub fn writer_alive(dir: &Path) -> bool {
    match File::open(dir.join(".writer.lock")) {
        Ok(f) => !try_lock(&f, false),
        Err(_) => false,
    }
}

fn read_text(path: &Path) -> Result<String, RecordError> {
    std::fs::read_to_string(path).map_err(|e| RecordError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, RecordError> {
    serde_json::from_str(&read_text(path)?).map_err(|e| RecordError::Parse {
        path: path.display().to_string(),
        line: e.line(),
        message: e.to_string(),
    })
}

/// Lines that end in '\n' (a final unterminated fragment is dropped).
fn complete_lines(text: &str) -> impl Iterator<Item = &str> {
    let end = text.rfind('\n').map_or(0, |i| i + 1);
    text[..end].lines()
}

fn read_csv<T: serde::de::DeserializeOwned>(
    path: &Path,
    header: &str,
) -> Result<Vec<T>, RecordError> {
    let text = read_text(path)?;
    let body: String = complete_lines(&text).flat_map(|l| [l, "\n"]).collect();
    let perr = |line: usize, message: String| RecordError::Parse {
        path: path.display().to_string(),
        line,
        message,
    };
    if !body.starts_with(header) {
        return Err(perr(1, format!("expected header '{header}'")));
    }
    let columns: Vec<&str> = header.split(',').collect();
    let mut rdr = csv::Reader::from_reader(body.as_bytes());
    let mut out = Vec::new();
    for (i, row) in rdr.deserialize().enumerate() {
        out.push(
            row.map_err(|e: csv::Error| perr(i + 2, crate::model::csv_message(&e, &columns)))?,
        );
    }
    Ok(out)
}

/// Record folders under `root` (newest first by name). A missing root is empty.
pub fn list_records(root: &Path) -> io::Result<Vec<PathBuf>> {
    let rd = match std::fs::read_dir(root) {
        Ok(rd) => rd,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("summary.json").is_file())
        .collect();
    v.sort();
    v.reverse();
    Ok(v)
}
