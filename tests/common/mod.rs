//! Helpers shared by the integration tests that drive the real binary against the
//! board emulator: a small cached model, the emulator process and its status file,
//! `fes-ilc run` children, records.
#![allow(dead_code)]

pub mod avr;
pub mod fixtures;
pub mod fsp_wire;
pub mod lab_tools;
pub mod proxy;
pub mod tui_rig;

use fes_ilc::device::emulator::EmulatorStatus;
use fes_ilc::model::cache::cache_path;
use fes_ilc::model::hammerstein::HammersteinModel;
use fes_ilc::model::pretrain::{PretrainConfig, pretrain};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

/// The fes-ilc binary under test.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
}

/// Run `cmd` to completion; fails the test with its stderr unless it succeeded.
pub fn run_ok(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A 20-signal, 5 s pretraining on one subject through the CLI, saved as
/// `dir/model.json` (fast; for tests that only need some model).
pub fn tiny_model(dir: &Path, subject: &str) -> PathBuf {
    let model = dir.join("model.json");
    run_ok(
        bin()
            .env("FES_ILC_MODELS", dir)
            .args(["pretrain", "--signals", "20", "--signal-seconds", "5"])
            .args(["--subjects", subject, "--out"])
            .arg(&model),
    );
    model
}

/// The small model the example script asks for (60 signals, unimpaired-1), pretrained
/// once into `CARGO_TARGET_TMPDIR/models` (the `$FES_ILC_MODELS` the processes get).
fn small_model_config() -> PretrainConfig {
    PretrainConfig {
        signals: 60,
        subjects: vec!["unimpaired-1".into()],
        ..PretrainConfig::default()
    }
}

pub fn models_dir() -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("models");
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = small_model_config();
        let name = cache_path(&cfg).file_name().unwrap().to_owned();
        let path = dir.join(name);
        if HammersteinModel::load(&path).is_err() {
            let m = pretrain(&cfg, &mut |_| {}).unwrap().model;
            let tmp = dir.join(format!(".tmp-{}", std::process::id()));
            m.save(&tmp).unwrap();
            std::fs::rename(&tmp, &path).unwrap();
        }
        dir
    })
    .clone()
}

/// The small model's file (the cache name `run` would look for).
pub fn small_model() -> PathBuf {
    models_dir().join(cache_path(&small_model_config()).file_name().unwrap())
}
/// Real-time tests share two cores: run them one at a time.
pub fn serial_lock() -> MutexGuard<'static, ()> {
    static L: Mutex<()> = Mutex::new(());
    L.lock().unwrap_or_else(|p| p.into_inner())
}

pub struct Emu {
    pub child: Child,
    pub path: String,
    pub status: PathBuf,
}

impl Drop for Emu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn spawn_emulator(dir: &Path) -> Emu {
    spawn_emulator_with(dir, &[])
}

/// `fes-ilc emulate` (stroke-1, seed 3) with extra arguments, e.g. `--hard-max-us 100`.
pub fn spawn_emulator_with(dir: &Path, extra: &[&str]) -> Emu {
    let status = dir.join("emulator.status");
    let mut child = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .args(["emulate", "--subject", "stroke-1", "--seed", "3", "-q"])
        .args(extra)
        .arg("--status-file")
        .arg(&status)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let path = line.trim().to_string();
    assert!(path.starts_with("/dev/"), "pty path: {path:?}");
    Emu {
        child,
        path,
        status,
    }
}

/// `(applied_pw_us, state, whole line)` of the emulator's status file.
pub fn read_status(p: &Path) -> Option<(u16, String, String)> {
    let s = std::fs::read_to_string(p).ok()?;
    let (pw, st) = EmulatorStatus::parse_applied_state(&s)?;
    Some((pw, st, s.trim().to_string()))
}

pub fn wait_status(
    p: &Path,
    timeout: Duration,
    pred: impl Fn(u16, &str) -> bool,
) -> Option<String> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if let Some((pw, st, line)) = read_status(p)
            && pred(pw, &st)
        {
            return Some(line);
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    None
}

pub fn wait_exit(child: &mut Child, timeout: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let _ = child.kill();
    None
}

/// `fes-ilc run` on the emulator's port with 2 s trials of a bell that stimulates at once.
pub fn spawn_run(port: &str, record: &Path, iterations: &str, extra: &[&str]) -> Child {
    // `extra` may name its own trajectory (an option given twice is an error).
    let trajectory: &[&str] = if extra.contains(&"--trajectory") {
        &[]
    } else {
        &["--trajectory", "bell:30:1:0.4"]
    };
    Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .args(["run", "--subject", "stroke-1", "--controller", "npoilc"])
        .args(trajectory)
        .args(["--trial-s", "2", "--rest-s", "0.5"])
        .args(["--iterations", iterations])
        .arg("--device")
        .arg(format!("serial:{port}"))
        .arg("--model")
        .arg(small_model())
        .arg("--record")
        .arg(record)
        .arg("--json")
        .args(extra)
        // A serial device is a new subject, calibrated first (~45 s of stimulation);
        // these tests are about the link and the record, so unless they ask for it the
        // session starts at once.
        .args(
            (!extra.contains(&"--calibrate"))
                .then_some(["--calibrate", "never"])
                .into_iter()
                .flatten(),
        )
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

pub fn only_record(root: &Path) -> PathBuf {
    let v = fes_ilc::session::record::list_records(root).unwrap();
    assert_eq!(v.len(), 1, "{v:?}");
    v[0].clone()
}

pub fn output_of(mut child: Child) -> (String, String) {
    use std::io::Read;
    let (mut o, mut e) = (String::new(), String::new());
    child.stdout.take().unwrap().read_to_string(&mut o).unwrap();
    child.stderr.take().unwrap().read_to_string(&mut e).unwrap();
    let _ = child.wait();
    (o, e)
}

/// The JSON lines a `--json` command printed (other lines are skipped).
pub fn json_lines(out: &std::process::Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}
