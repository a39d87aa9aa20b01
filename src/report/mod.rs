//! SVG session reports.

use std::path::{Path, PathBuf};

pub fn write_svg_report(record_dir: &Path) -> anyhow::Result<PathBuf> {
    let _ = record_dir;
    anyhow::bail!("not yet")
}
