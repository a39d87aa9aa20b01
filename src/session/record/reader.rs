//! Reading a record back: a torn last line is skipped, any other bad line is an error
//! naming its file and line; a `running` record without a live writer reads interrupted.

use super::format::{
    ITERATIONS_HEADER_V1, IterationRow, RecordConfig, RecordStatus, RecordSummary, SAMPLES_HEADER,
    SampleRow,
};
use super::lock::try_lock;
use crate::signal::{IterationMetrics, SessionSummary};
use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};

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

pub(super) fn read_csv<T: serde::de::DeserializeOwned>(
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
