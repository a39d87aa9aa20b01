//! The writer lock of a record (`.writer.lock`, held with a file lock while a writer lives),
//! and what is left behind by a writer that died (crash, kill -9, power loss): its
//! `.writer.lock` and any half-written temporary files stay in the folder and its
//! `summary.json` still says `running`. Whoever reads the record next takes the stale
//! lock over, marks the record interrupted and says so (docs/FORMATS.md, "Records").

use super::format::{RecordStatus, RecordSummary};
use crate::files::atomic_write;
use std::fs::File;
use std::io;
use std::path::Path;

/// The lock file a live writer holds (a file lock) for the whole session.
pub const LOCK_FILE: &str = ".writer.lock";

/// Take the lock of `file` (the OS's advisory file lock, released when the file is
/// closed): wait for it when `exclusive_wait`, else only if it is free now.
pub(crate) fn try_lock(file: &File, exclusive_wait: bool) -> bool {
    if exclusive_wait {
        file.lock().is_ok()
    } else {
        file.try_lock().is_ok()
    }
}

/// What [`take_over_stale`] repaired.
#[derive(Debug, Clone, PartialEq)]
pub struct TakenOver {
    /// The dead writer's process id (from `summary.json`).
    pub writer_pid: u32,
    /// Whether `summary.json` said `running` and now says `interrupted`.
    pub marked_interrupted: bool,
    /// Leftover temporary files removed.
    pub temp_files_removed: usize,
}

impl std::fmt::Display for TakenOver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "its writer (pid {}) is gone: took over its stale lock",
            self.writer_pid
        )?;
        if self.marked_interrupted {
            f.write_str(", marked the record interrupted")?;
        }
        if self.temp_files_removed > 0 {
            write!(
                f,
                ", removed {} unfinished temporary file(s)",
                self.temp_files_removed
            )?;
        }
        Ok(())
    }
}

/// Whether process `pid` exists (signal 0 probes without delivering anything).
fn pid_alive(pid: u32) -> bool {
    if pid == 0 {
        return false;
    }
    #[cfg(unix)]
    {
        let Ok(p) = libc::pid_t::try_from(pid) else {
            return false;
        };
        // SAFETY: kill with signal 0 only checks for the process; no memory is touched.
        let r = unsafe { libc::kill(p, 0) };
        r == 0 || io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
    }
    #[cfg(not(unix))]
    {
        true
    }
}

/// If `dir` holds a lock no process holds and whose writer's pid is no longer alive,
/// take it over: mark a `running` summary `interrupted`, remove leftover temporary
/// files and the lock. `Ok(None)`: no lock file, or its writer is alive.
pub fn take_over_stale(dir: &Path) -> io::Result<Option<TakenOver>> {
    let lock_path = dir.join(LOCK_FILE);
    let lock = match File::options().read(true).write(true).open(&lock_path) {
        Ok(f) => f,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e),
    };
    if !try_lock(&lock, false) {
        return Ok(None); // a live writer holds it
    }
    let summary_path = dir.join("summary.json");
    let summary: Option<RecordSummary> = std::fs::read_to_string(&summary_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let writer_pid = summary.as_ref().map_or(0, |s| s.writer_pid);
    if writer_pid == std::process::id() || pid_alive(writer_pid) {
        // Not provably dead (a live pid without the lock: leave it alone).
        return Ok(None);
    }
    let mut marked_interrupted = false;
    if let Some(mut s) = summary
        && s.status == RecordStatus::Running
    {
        s.status = RecordStatus::Interrupted;
        let text = serde_json::to_string_pretty(&s).map_err(io::Error::other)?;
        atomic_write(&summary_path, format!("{text}\n").as_bytes(), false)?;
        marked_interrupted = true;
    }
    let mut temp_files_removed = 0;
    for e in std::fs::read_dir(dir)?.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let temp = (name.starts_with(".fes-ilc-") && name.ends_with(".tmp"))
            || name.ends_with(".json.tmp");
        if temp && std::fs::remove_file(e.path()).is_ok() {
            temp_files_removed += 1;
        }
    }
    std::fs::remove_file(&lock_path)?;
    Ok(Some(TakenOver {
        writer_pid,
        marked_interrupted,
        temp_files_removed,
    }))
}
