//! The lock of a profile in use (`.ID.lock` in the profiles directory, held with an
//! exclusive file lock while a process works on the profile): two TUIs, a TUI and a
//! script, or a `profile edit` during a session never both write one person's profile,
//! so no save drops another's zero or electrode-check entry. The lock file holds the
//! holder's process id for the message; the lock itself is the kernel's, so a process
//! that died (crash, `kill -9`) holds nothing and the next one takes the lock over.

use super::ProfileError;
use std::fs::File;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// A held profile lock; released when dropped (and by the kernel when the process dies).
#[derive(Debug)]
pub struct ProfileLock {
    id: String,
    path: PathBuf,
    _file: File,
}

impl ProfileLock {
    /// The lock file of profile `id` in `dir`.
    pub fn path_in(dir: &Path, id: &str) -> PathBuf {
        dir.join(format!(".{id}.lock"))
    }

    /// Take the lock of profile `id` in `dir`, or say which process holds it.
    pub fn acquire(dir: &Path, id: &str) -> Result<ProfileLock, ProfileError> {
        let path = Self::path_in(dir, id);
        let io = |e: std::io::Error| ProfileError::Io {
            path: path.display().to_string(),
            message: super::error::io_message(&e),
        };
        crate::files::ensure_private_dir(dir).map_err(|e| ProfileError::Io {
            path: dir.display().to_string(),
            message: super::error::io_message(&e),
        })?;
        let mut o = File::options();
        o.read(true).write(true).create(true).truncate(false);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            o.mode(0o600);
        }
        let mut file = o.open(&path).map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                return Err(ProfileError::InUse {
                    id: id.to_string(),
                    pid: text.trim().parse().ok(),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
        }
        // Ours now (a dead holder's pid, if any, is overwritten).
        file.set_len(0).map_err(io)?;
        file.rewind().map_err(io)?;
        writeln!(file, "{}", std::process::id()).map_err(io)?;
        file.flush().map_err(io)?;
        Ok(ProfileLock {
            id: id.to_string(),
            path,
            _file: file,
        })
    }

    /// The id of the profile this lock holds.
    pub fn id(&self) -> &str {
        &self.id
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_lock_is_refused_with_the_pid_and_released_on_drop() {
        let tmp = tempfile::tempdir().unwrap();
        let a = ProfileLock::acquire(tmp.path(), "S-1").unwrap();
        let e = ProfileLock::acquire(tmp.path(), "S-1").unwrap_err();
        assert_eq!(
            e,
            ProfileError::InUse {
                id: "S-1".into(),
                pid: Some(std::process::id())
            }
        );
        assert!(
            e.to_string()
                .contains(&format!("pid {}", std::process::id())),
            "{e}"
        );
        // Another profile is free.
        ProfileLock::acquire(tmp.path(), "S-2").unwrap();
        drop(a);
        ProfileLock::acquire(tmp.path(), "S-1").unwrap();
    }

    #[test]
    fn a_dead_holders_lock_is_taken_over() {
        let tmp = tempfile::tempdir().unwrap();
        // A lock file left by a process that died: its pid, no kernel lock.
        std::fs::write(ProfileLock::path_in(tmp.path(), "S-1"), "999999999\n").unwrap();
        let l = ProfileLock::acquire(tmp.path(), "S-1").unwrap();
        let text = std::fs::read_to_string(l.path()).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
    }
}
