//! The subject files shipped with fes-ilc (`assets/subjects/`, docs/SUBJECT.md). They are
//! found next to the program (an installed `share/fes-ilc/assets`, the source tree of a
//! build) and named by their path relative to the assets folder's parent
//! (`assets/subjects/moderate-stroke.toml`), so a profile that names one works from any
//! working directory and on another machine.

use std::path::{Path, PathBuf};

/// Where the shipped assets are looked for: `$FES_ILC_ASSETS` (the `assets` folder
/// itself), the working directory, the program's folder and its parents, the source
/// tree this program was built from.
pub fn assets_roots() -> Vec<PathBuf> {
    let mut roots = Vec::new();
    if let Some(a) = std::env::var_os("FES_ILC_ASSETS") {
        let a = PathBuf::from(a);
        if let Some(parent) = a.parent() {
            roots.push(parent.to_path_buf());
        }
    }
    if let Ok(cwd) = std::env::current_dir() {
        roots.push(cwd);
    }
    if let Ok(exe) = std::env::current_exe() {
        let mut dir = exe.parent().map(Path::to_path_buf);
        for _ in 0..3 {
            let Some(d) = dir else { break };
            roots.push(d.join("share").join("fes-ilc"));
            roots.push(d.clone());
            dir = d.parent().map(Path::to_path_buf);
        }
    }
    roots.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    roots
}

/// The first of [`assets_roots`] that holds `assets/subjects`.
pub fn assets_root() -> Option<PathBuf> {
    assets_roots()
        .into_iter()
        .find(|r| r.join("assets").join("subjects").is_dir())
}

/// One shipped subject file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShippedSubject {
    /// How a profile names it: `assets/subjects/NAME.toml`.
    pub spec: String,
    pub path: PathBuf,
}

/// The shipped subject files, sorted by name (empty when none are found).
pub fn shipped_subject_files() -> Vec<ShippedSubject> {
    let Some(root) = assets_root() else {
        return Vec::new();
    };
    let dir = root.join("assets").join("subjects");
    let mut files: Vec<ShippedSubject> = std::fs::read_dir(&dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "toml"))
        .map(|e| ShippedSubject {
            spec: format!("assets/subjects/{}", e.file_name().to_string_lossy()),
            path: e.path(),
        })
        .collect();
    files.sort_by(|a, b| a.spec.cmp(&b.spec));
    files
}

/// A subject file as named: the path itself when it exists, else a relative
/// `assets/…` path under the shipped assets.
pub fn locate(spec: &str) -> PathBuf {
    let p = Path::new(spec);
    if p.exists() || p.is_absolute() || !spec.starts_with("assets/") {
        return p.to_path_buf();
    }
    assets_roots()
        .into_iter()
        .map(|r| r.join(spec))
        .find(|c| c.exists())
        .unwrap_or_else(|| p.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_subjects_are_found_and_resolve_by_their_portable_name() {
        let files = shipped_subject_files();
        assert!(files.len() >= 10, "{files:?}");
        for f in &files {
            assert!(f.spec.starts_with("assets/subjects/"), "{f:?}");
            crate::plant::SubjectParams::resolve(&f.spec).unwrap();
        }
    }
}
