//! Output files never replace their inputs, and an existing file only with `--force`
//! (docs/SAFETY.md, "Files").

use anyhow::bail;
use std::path::{Path, PathBuf};

/// The absolute form of `p` with symlinks resolved as far as the path exists (the file
/// itself may not exist yet).
fn resolved(p: &Path) -> PathBuf {
    if let Ok(c) = p.canonicalize() {
        return c;
    }
    let parent = p.parent().filter(|d| !d.as_os_str().is_empty());
    let dir = parent
        .map(|d| d.canonicalize().unwrap_or_else(|_| d.to_path_buf()))
        .unwrap_or_else(|| std::env::current_dir().unwrap_or_default());
    match p.file_name() {
        Some(n) => dir.join(n),
        None => dir,
    }
}

/// Refuse to write `out` when it is one of `inputs`, lies inside one of `input_dirs`
/// (a record's folder), or exists and `force` is not given.
pub fn check_output(
    out: &Path,
    inputs: &[&Path],
    input_dirs: &[&Path],
    force: bool,
) -> anyhow::Result<()> {
    let o = resolved(out);
    for i in inputs {
        if resolved(i) == o {
            bail!(
                "refusing to write {}: it is the input {}; choose another --out",
                out.display(),
                i.display()
            );
        }
    }
    for d in input_dirs {
        if o.starts_with(resolved(d)) {
            bail!(
                "refusing to write {} inside the record {}: records are never modified; choose an --out outside it",
                out.display(),
                d.display()
            );
        }
    }
    if !force && out.exists() {
        bail!("{} exists: pass --force to overwrite it", out.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_records_and_existing_files_are_protected() {
        let d = tempfile::tempdir().unwrap();
        let data = d.path().join("data.csv");
        std::fs::write(&data, "x").unwrap();
        let rec = d.path().join("rec");
        std::fs::create_dir(&rec).unwrap();
        assert!(check_output(&data, &[&data], &[], true).is_err());
        let sneaky = d.path().join("rec/../data.csv");
        assert!(check_output(&sneaky, &[&data], &[], true).is_err());
        assert!(check_output(&rec.join("samples.csv"), &[], &[&rec], true).is_err());
        assert!(check_output(&data, &[], &[], false).is_err());
        check_output(&data, &[], &[], true).unwrap();
        check_output(&d.path().join("new.csv"), &[&data], &[&rec], false).unwrap();
    }
}
