//! Building the stimulator firmware and its simavr harness for the firmware-in-the-loop
//! tests (`tests/device/firmware_sim.rs`, `tests/device/firmware_session.rs`), as `common::avr`.
//!
//! The tests are `#[ignore = "needs avr-gcc and simavr"]`; run with `--include-ignored`
//! (as CI does), [`build`] fails them where avr-gcc, avr-libc or libsimavr are missing.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

pub fn firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/firmware")
}

pub fn tools_available() -> bool {
    let gcc = Command::new("avr-gcc")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    gcc && Path::new("/usr/include/simavr/sim_avr.h").exists()
}

/// Build firmware + harness once per test process (a failure where the tools are missing).
pub fn build() -> PathBuf {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let res = BUILT.get_or_init(|| {
        if !tools_available() {
            return Err("avr-gcc / avr-libc / libsimavr-dev not installed \
                        (run .ci/install-firmware-deps.sh)"
                .into());
        }
        let out = Command::new("make")
            .arg("-C")
            .arg(firmware_dir())
            .args(["all", "sim"])
            .output()
            .map_err(|e| format!("cannot run make: {e}"))?;
        if !out.status.success() {
            panic!(
                "make -C assets/firmware all sim failed:\n{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        Ok(firmware_dir().join("build"))
    });
    match res {
        Ok(p) => p.clone(),
        Err(msg) => panic!("firmware simulator test: {msg}"),
    }
}
