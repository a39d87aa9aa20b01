//! The third-party tools the lab-interchange tests check fes-ilc against, installed by
//! `.ci/install-lab-tools.sh`: pylsl (the reference liblsl) and scipy in `.ci/venv`,
//! the BIDS validator in `.ci/node`. A missing tool skips the test with a message,
//! unless `CI` is set: then the test fails.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn ci_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(".ci")
}

/// The tests' Python scripts (`tests/lab/`).
pub fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/lab")
        .join(name)
}

fn missing(what: &str) -> Option<PathBuf> {
    let msg = format!("{what} is not installed (run .ci/install-lab-tools.sh)");
    if std::env::var_os("CI").is_some() {
        panic!("lab tool test cannot run in CI: {msg}");
    }
    eprintln!("SKIPPED: {msg}");
    None
}

/// The venv's Python if it imports `module`.
pub fn python_with(module: &str) -> Option<PathBuf> {
    let py = ci_dir().join("venv/bin/python");
    let ok = Command::new(&py)
        .args(["-c", &format!("import {module}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if ok { Some(py) } else { missing(module) }
}

/// The BIDS validator's command.
pub fn bids_validator() -> Option<PathBuf> {
    let v = ci_dir().join("node/node_modules/.bin/bids-validator");
    if v.is_file() {
        Some(v)
    } else {
        missing("bids-validator")
    }
}
