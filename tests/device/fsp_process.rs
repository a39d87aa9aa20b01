//! The real `fes-ilc emulate` binary on a pty, driven by a real host process.
//!
//! `host_child` is not a test on its own: the kill -9 test re-runs this test binary with
//! `FSP_HOST_CHILD_PORT` set and `--ignored --exact host_child`, which arms the
//! emulator, sets 300 µs every 10 ms forever and is then killed with SIGKILL.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fes_ilc::device::emulator::EmulatorStatus;
use fes_ilc::device::fsp::FspStimulator;
use fes_ilc::device::{ArmSettings, Stimulator};

struct Emu {
    child: Child,
    path: String,
    status: PathBuf,
    _dir: tempfile::TempDir,
}

fn spawn_emulator(extra: &[&str]) -> Emu {
    let dir = tempfile::tempdir().unwrap();
    let status = dir.path().join("status");
    let mut child = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .args([
            "emulate",
            "--subject",
            "stroke-1",
            "--seed",
            "7",
            "--watchdog-ms",
            "100",
            "-q",
        ])
        .arg("--status-file")
        .arg(&status)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let path = line.trim().to_string();
    assert!(
        path.starts_with("/dev/"),
        "first stdout line is the pty path: {path:?}"
    );
    Emu {
        child,
        path,
        status,
        _dir: dir,
    }
}

fn read_status(p: &Path) -> Option<(u16, String, String)> {
    let s = std::fs::read_to_string(p).ok()?;
    let (pw, st) = EmulatorStatus::parse_applied_state(&s)?;
    Some((pw, st, s))
}

fn wait_status(
    p: &Path,
    timeout: Duration,
    pred: impl Fn(u16, &str, &str) -> bool,
) -> Option<String> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if let Some((pw, st, line)) = read_status(p)
            && pred(pw, &st, &line)
        {
            return Some(line);
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    None
}

fn wait_exit(child: &mut Child, timeout: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    None
}

#[test]
#[ignore = "helper process for kill9_host_leaves_emulator_at_zero"]
fn host_child() {
    let Ok(port) = std::env::var("FSP_HOST_CHILD_PORT") else {
        return;
    };
    let mut s = FspStimulator::open(&port).unwrap();
    s.connect().unwrap();
    s.arm(ArmSettings {
        max_pw_us: 400,
        watchdog_ms: 100,
    })
    .unwrap();
    loop {
        s.set_pulse_width(300).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn kill9_host_leaves_emulator_at_zero() {
    let mut emu = spawn_emulator(&[]);
    // Hold the slave open ourselves so the host's death is not a hang-up: the board's
    // watchdog alone must zero the output.
    let keep = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&emu.path)
        .unwrap();
    // The helper's name in this test binary: its module path without the crate's name.
    let helper = concat!(module_path!(), "::host_child");
    let helper = helper.split_once("::").map_or(helper, |(_, name)| name);
    let mut host = Command::new(std::env::current_exe().unwrap())
        .args(["--ignored", "--exact", helper, "--nocapture"])
        .env("FSP_HOST_CHILD_PORT", &emu.path)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    wait_status(&emu.status, Duration::from_secs(10), |pw, st, _| {
        pw == 300 && st == "armed"
    })
    .expect("host arms and sets 300 µs");
    host.kill().unwrap(); // SIGKILL: no STOP, no Drop
    let t_kill = Instant::now();
    host.wait().unwrap();
    let line = wait_status(&emu.status, Duration::from_secs(2), |pw, _, _| pw == 0)
        .expect("output zero after the host died");
    let dt = t_kill.elapsed();
    assert!(line.contains("state=faulted"), "{line}");
    assert!(line.contains("last_fault=watchdog"), "{line}");
    // watchdog 100 ms + scheduling slack on a loaded machine
    assert!(dt < Duration::from_millis(250), "zero after {dt:?}");
    eprintln!("kill -9 → zero output after {dt:?}");
    // Close the last slave fd: the emulator sees the hang-up and exits cleanly.
    drop(keep);
    let st = wait_exit(&mut emu.child, Duration::from_secs(5)).expect("emulator exits on hang-up");
    assert!(st.success(), "{st:?}");
    let (pw, _, line) = read_status(&emu.status).unwrap();
    assert_eq!(pw, 0);
    assert!(line.contains("running=0"), "{line}");
}

#[test]
fn emulator_exits_cleanly_on_sigterm_and_when_host_closes() {
    // SIGTERM while a host is connected and stimulating.
    let mut emu = spawn_emulator(&[]);
    let mut s = FspStimulator::open(&emu.path).unwrap();
    s.connect().unwrap();
    s.arm(ArmSettings {
        max_pw_us: 400,
        watchdog_ms: 100,
    })
    .unwrap();
    s.set_pulse_width(250).unwrap();
    wait_status(&emu.status, Duration::from_secs(2), |pw, _, _| pw == 250).unwrap();
    unsafe { libc::kill(emu.child.id() as i32, libc::SIGTERM) };
    let st = wait_exit(&mut emu.child, Duration::from_secs(5)).expect("exits on SIGTERM");
    assert!(st.success(), "{st:?}");
    let (pw, _, line) = read_status(&emu.status).unwrap();
    assert_eq!(pw, 0, "{line}");
    assert!(line.contains("running=0"), "{line}");
    let fault = fes_ilc::device::clock::poll_until(
        Duration::from_secs(1),
        || s.take_fault(),
        &mut |f: &Option<fes_ilc::device::DeviceFault>| f.is_some(),
    );
    assert!(
        matches!(
            fault.flatten(),
            Some(fes_ilc::device::DeviceFault::Disconnected(_))
        ),
        "the host saw the emulator go"
    );

    // The host closing the port ends the emulator.
    let mut emu = spawn_emulator(&[]);
    let mut s = FspStimulator::open(&emu.path).unwrap();
    s.connect().unwrap();
    drop(s);
    let st = wait_exit(&mut emu.child, Duration::from_secs(5)).expect("exits when host closes");
    assert!(st.success());
}

#[test]
fn emulate_bad_flags_give_one_line_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .args(["emulate", "--subject", "nobody"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("unknown subject 'nobody'"), "{err}");
    let out = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .args(["emulate", "--watchdog-ms", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
}

#[test]
fn ports_lists_or_says_none() {
    let out = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .arg("ports")
        .output()
        .unwrap();
    assert!(out.status.success());
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(
        s.starts_with("port") || s.starts_with("no serial ports found"),
        "{s}"
    );
}
