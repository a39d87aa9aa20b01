//! The third-party tools the lab-interchange tests check fes-ilc against, installed by
//! `.ci/install-lab-tools.sh`: pylsl (the reference liblsl) and scipy in `.ci/venv`,
//! the BIDS validator in `.ci/node`. The tests that use them are `#[ignore = "needs …"]`;
//! run with `--include-ignored` (as CI does), a missing tool fails the test.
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

fn missing(what: &str) -> ! {
    panic!("{what} is not installed (run .ci/install-lab-tools.sh)")
}

/// The venv's Python if it imports `module`.
pub fn python_with(module: &str) -> PathBuf {
    let py = ci_dir().join("venv/bin/python");
    let ok = Command::new(&py)
        .args(["-c", &format!("import {module}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if ok { py } else { missing(module) }
}

/// The BIDS validator's command.
pub fn bids_validator() -> PathBuf {
    let v = ci_dir().join("node/node_modules/.bin/bids-validator");
    if v.is_file() {
        v
    } else {
        missing("bids-validator")
    }
}
