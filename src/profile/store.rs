//! The profiles directory: one `ID.toml` per subject, private to the user, written
//! atomically with the previous version kept as `ID.toml.bak`.

use super::{Profile, ProfileError, check_id};
use crate::files::{atomic_write, backup_path, ensure_private_dir};
use std::path::{Path, PathBuf};

/// Environment variable that overrides the default profiles directory.
pub const PROFILES_ENV: &str = "FES_ILC_PROFILES";

/// A profiles directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProfileStore {
    dir: PathBuf,
}

/// One file found by [`ProfileStore::list`]: a valid profile or the reason it is not.
#[derive(Debug)]
pub struct ProfileListing {
    pub id: String,
    pub path: PathBuf,
    pub profile: Result<Profile, ProfileError>,
}

/// The `id` a profile file declares, if it can be read.
fn file_id(path: &Path) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .and_then(|t| t.get("id").and_then(|v| v.as_str().map(str::to_string)))
}

impl ProfileStore {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// `--profiles DIR` if given, else `$FES_ILC_PROFILES`, else
    /// `<data dir>/fes-ilc/profiles` (e.g. `~/.local/share/fes-ilc/profiles`).
    pub fn resolve(flag: Option<&Path>) -> Result<Self, ProfileError> {
        Ok(Self::new(resolve_dir(flag, PROFILES_ENV, "profiles")?))
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Path of profile `id` (which must be a valid id).
    pub fn path_of(&self, id: &str) -> Result<PathBuf, ProfileError> {
        check_id(id).map_err(|m| ProfileError::Invalid {
            path: self.dir.display().to_string(),
            line: 0,
            field: Some("id".into()),
            message: m,
        })?;
        Ok(self.dir.join(format!("{id}.toml")))
    }

    /// Every `*.toml` in the directory, sorted by id. A missing directory is empty.
    pub fn list(&self) -> Result<Vec<ProfileListing>, ProfileError> {
        let rd = match std::fs::read_dir(&self.dir) {
            Ok(rd) => rd,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(io_err(&self.dir, &e)),
        };
        let mut out = Vec::new();
        for entry in rd {
            let entry = entry.map_err(|e| io_err(&self.dir, &e))?;
            let path = entry.path();
            if path.extension().and_then(|e| e.to_str()) != Some("toml") {
                continue;
            }
            let id = path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or_default()
                .to_string();
            let profile = Profile::load(&path);
            let id = profile.as_ref().map_or(id, |p| p.id.clone());
            out.push(ProfileListing { id, path, profile });
        }
        out.sort_by(|a, b| a.id.cmp(&b.id).then_with(|| a.path.cmp(&b.path)));
        // Files sharing an id are listed, but none of them can be picked.
        let mut i = 0;
        while i < out.len() {
            let j = (i..out.len())
                .find(|&j| out[j].id != out[i].id)
                .unwrap_or(out.len());
            if j - i > 1 {
                let paths: Vec<String> = out[i..j]
                    .iter()
                    .map(|l| l.path.display().to_string())
                    .collect();
                for l in &mut out[i..j] {
                    l.profile = Err(ProfileError::Duplicate {
                        id: l.id.clone(),
                        paths: paths.clone(),
                    });
                }
            }
            i = j;
        }
        Ok(out)
    }

    /// The file holding profile `id`: the one `*.toml` whose `id` is `id` (the repo's
    /// examples are named after their simulated subject; `ID.toml` without a readable id
    /// counts as `id`). Two files claiming the same id are an error
    /// ([`ProfileError::Duplicate`]): the limits of the wrong one could be used.
    pub fn find(&self, id: &str) -> Result<Option<PathBuf>, ProfileError> {
        let direct = self.path_of(id)?;
        let Ok(rd) = std::fs::read_dir(&self.dir) else {
            return Ok(direct.exists().then_some(direct));
        };
        let mut found: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("toml"))
            .filter(|p| match file_id(p) {
                Some(v) => v == id,
                None => *p == direct,
            })
            .collect();
        found.sort();
        match found.len() {
            0 | 1 => Ok(found.pop()),
            _ => Err(ProfileError::Duplicate {
                id: id.into(),
                paths: found.iter().map(|p| p.display().to_string()).collect(),
            }),
        }
    }

    /// The file of profile `id`, or why there is none. A file named `ID.toml` that
    /// declares another id is named in the error with the id to use instead.
    pub fn require(&self, id: &str) -> Result<PathBuf, ProfileError> {
        if let Some(p) = self.find(id)? {
            return Ok(p);
        }
        let direct = self.path_of(id)?;
        if let Some(holds) = file_id(&direct) {
            return Err(ProfileError::NamedOtherwise {
                id: id.into(),
                path: direct.display().to_string(),
                holds,
            });
        }
        Err(ProfileError::NotFound {
            id: id.into(),
            dir: self.dir.display().to_string(),
        })
    }

    /// Take the lock of profile `id` (held while the profile is in use), or say which
    /// process holds it ([`ProfileError::InUse`]).
    pub fn lock(&self, id: &str) -> Result<super::ProfileLock, ProfileError> {
        super::ProfileLock::acquire(&self.dir, id)
    }

    /// Load profile `id`.
    pub fn load(&self, id: &str) -> Result<Profile, ProfileError> {
        Profile::load(&self.require(id)?)
    }

    /// Validate and write `profile` atomically (temp file, fsync, rename); the previous
    /// version, if any, is kept as `ID.toml.bak`. Returns the path written.
    pub fn save(&self, profile: &Profile) -> Result<PathBuf, ProfileError> {
        let path = match self.find(&profile.id)? {
            Some(p) => p,
            None => self.path_of(&profile.id)?,
        };
        self.save_at(profile, path)
    }

    /// Give the profile stored in `path` (a file of this store) the id `new_id`, in
    /// place: the file keeps its name. Refused if another file already uses `new_id`.
    pub fn change_id(
        &self,
        profile: &mut Profile,
        path: &Path,
        new_id: &str,
    ) -> Result<PathBuf, ProfileError> {
        self.path_of(new_id)?;
        if let Some(other) = self.find(new_id)?
            && other != path
        {
            return Err(ProfileError::Exists {
                id: new_id.into(),
                path: other.display().to_string(),
            });
        }
        profile.id = new_id.into();
        self.save_at(profile, path.to_path_buf())
    }

    fn save_at(&self, profile: &Profile, path: PathBuf) -> Result<PathBuf, ProfileError> {
        profile.validate().map_err(|(f, m)| ProfileError::Invalid {
            path: path.display().to_string(),
            line: 0,
            field: Some(f),
            message: m,
        })?;
        ensure_private_dir(&self.dir).map_err(|e| io_err(&self.dir, &e))?;
        atomic_write(&path, profile.to_toml().as_bytes(), true).map_err(|e| io_err(&path, &e))?;
        Ok(path)
    }

    /// Like [`save`](Self::save) but refuses to replace an existing profile.
    pub fn create(&self, profile: &Profile) -> Result<PathBuf, ProfileError> {
        if let Some(path) = self.find(&profile.id)? {
            return Err(ProfileError::Exists {
                id: profile.id.clone(),
                path: path.display().to_string(),
            });
        }
        self.save(profile)
    }

    /// Delete profile `id` and its backup.
    pub fn delete(&self, id: &str) -> Result<PathBuf, ProfileError> {
        let path = self.require(id)?;
        std::fs::remove_file(&path).map_err(|e| io_err(&path, &e))?;
        let _ = std::fs::remove_file(backup_path(&path));
        Ok(path)
    }
}

fn io_err(path: &Path, e: &std::io::Error) -> ProfileError {
    ProfileError::Io {
        path: path.display().to_string(),
        message: super::io_message(e),
    }
}

/// `flag`, else `$env_var`, else `<data dir>/fes-ilc/<leaf>`.
pub fn resolve_dir(
    flag: Option<&Path>,
    env_var: &str,
    leaf: &str,
) -> Result<PathBuf, ProfileError> {
    if let Some(d) = flag {
        return Ok(d.to_path_buf());
    }
    if let Some(d) = std::env::var_os(env_var).filter(|v| !v.is_empty()) {
        return Ok(PathBuf::from(d));
    }
    dirs::data_dir()
        .map(|d| d.join("fes-ilc").join(leaf))
        .ok_or_else(|| {
            ProfileError::Other(format!(
                "no user data directory: pass --{leaf} DIR or set {env_var}"
            ))
        })
}
