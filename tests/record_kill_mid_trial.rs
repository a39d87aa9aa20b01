//! Crash safety of session records (SPEC §7): `kill -9` a real-time `fes-ilc run` (over
//! serial, against `fes-ilc emulate`) in the middle of a trial; the record left behind
//! parses, reads as interrupted, and lacks at most 100 ms of samples before the kill.

#![allow(dead_code)] // helpers shared (by copy) with run_serial_session.rs

use fes_ilc::device::emulator::EmulatorStatus;
use fes_ilc::headless::model_cache::cache_path;
use fes_ilc::model::hammerstein::HammersteinModel;
use fes_ilc::model::pretrain::{PretrainConfig, pretrain};
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::io::{BufRead, BufReader, Read, Seek};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

/// The small model the example script asks for (60 signals, unimpaired-1), pretrained
/// once into `CARGO_TARGET_TMPDIR/models` (the `$FES_ILC_MODELS` the processes get).
fn models_dir() -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("models");
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = PretrainConfig {
            signals: 60,
            subjects: vec!["unimpaired-1".into()],
            ..PretrainConfig::default()
        };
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

fn small_model() -> PathBuf {
    let dir = models_dir();
    std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.to_string_lossy().ends_with("-n60-unimpaired-1.json"))
        .unwrap()
}
/// Real-time tests share two cores: run them one at a time.
fn serial_lock() -> MutexGuard<'static, ()> {
    static L: Mutex<()> = Mutex::new(());
    L.lock().unwrap_or_else(|p| p.into_inner())
}

struct Emu {
    child: Child,
    path: String,
    status: PathBuf,
}

impl Drop for Emu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn spawn_emulator(dir: &Path) -> Emu {
    let status = dir.join("emulator.status");
    let mut child = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .args(["emulate", "--subject", "stroke-1", "--seed", "3", "-q"])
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
fn read_status(p: &Path) -> Option<(u16, String, String)> {
    let s = std::fs::read_to_string(p).ok()?;
    let (pw, st) = EmulatorStatus::parse_applied_state(&s)?;
    Some((pw, st, s.trim().to_string()))
}

fn wait_status(p: &Path, timeout: Duration, pred: impl Fn(u16, &str) -> bool) -> Option<String> {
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

fn wait_exit(child: &mut Child, timeout: Duration) -> Option<std::process::ExitStatus> {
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
fn spawn_run(port: &str, record: &Path, iterations: &str, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .args(["run", "--subject", "stroke-1", "--controller", "npoilc"])
        .args([
            "--trajectory",
            "bell:30:1:0.4",
            "--trial-s",
            "2",
            "--rest-s",
            "0.5",
        ])
        .args(["--iterations", iterations])
        .arg("--device")
        .arg(format!("serial:{port}"))
        .arg("--model")
        .arg(small_model())
        .arg("--record")
        .arg(record)
        .arg("--json")
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn only_record(root: &Path) -> PathBuf {
    let v = fes_ilc::session::record::list_records(root).unwrap();
    assert_eq!(v.len(), 1, "{v:?}");
    v[0].clone()
}

fn output_of(mut child: Child) -> (String, String) {
    use std::io::Read;
    let (mut o, mut e) = (String::new(), String::new());
    child.stdout.take().unwrap().read_to_string(&mut o).unwrap();
    child.stderr.take().unwrap().read_to_string(&mut e).unwrap();
    let _ = child.wait();
    (o, e)
}

/// Follows `samples.csv` as it grows: the smallest (seen − t_s) over all rows read is the
/// wall-clock instant of the host's session time 0, to within the polling delay (the
/// estimate is never early, so missing time computed from it is never overstated).
struct Tail {
    path: PathBuf,
    pos: u64,
    partial: String,
    epoch: Option<Instant>,
    rows: usize,
}

impl Tail {
    fn poll(&mut self) {
        let Ok(mut f) = std::fs::File::open(&self.path) else {
            return;
        };
        let seen = Instant::now();
        f.seek(std::io::SeekFrom::Start(self.pos)).unwrap();
        let mut s = String::new();
        f.read_to_string(&mut s).unwrap();
        self.pos += s.len() as u64;
        self.partial.push_str(&s);
        let Some(end) = self.partial.rfind('\n') else {
            return;
        };
        let done: String = self.partial.drain(..=end).collect();
        for line in done.lines() {
            let Some(t) = line.split(',').nth(2).and_then(|t| t.parse::<f64>().ok()) else {
                continue; // header
            };
            self.rows += 1;
            let e = seen - Duration::from_secs_f64(t);
            self.epoch = Some(self.epoch.map_or(e, |x: Instant| x.min(e)));
        }
    }
}

#[test]
fn kill9_mid_trial_leaves_a_readable_interrupted_record() {
    let _g = serial_lock();
    let mut worst: f64 = 0.0;
    for (rep, after_ms) in [650u64, 1020, 1370].into_iter().enumerate() {
        let tmp = tempfile::tempdir().unwrap();
        let emu = spawn_emulator(tmp.path());
        let records = tmp.path().join("records");
        let mut run = spawn_run(&emu.path, &records, "3", &[]);
        wait_status(&emu.status, Duration::from_secs(20), |pw, st| {
            st == "armed" && pw > 0
        })
        .expect("the first trial starts");
        let dir = only_record(&records);
        let mut tail = Tail {
            path: dir.join("samples.csv"),
            pos: 0,
            partial: String::new(),
            epoch: None,
            rows: 0,
        };
        // Kill at a different point of the trial each time.
        let t_arm = Instant::now();
        while t_arm.elapsed() < Duration::from_millis(after_ms) {
            tail.poll();
            std::thread::sleep(Duration::from_micros(300));
        }
        run.kill().unwrap(); // SIGKILL: no handler, no Drop, no flush
        let t_kill = Instant::now();
        run.wait().unwrap();
        tail.poll();
        let epoch = tail.epoch.expect("samples were written while running");
        let kill_session_s = (t_kill - epoch).as_secs_f64();

        // Every file parses; the record reads as interrupted.
        let rec = SessionRecord::load(&dir).unwrap();
        assert_eq!(rec.status, RecordStatus::Interrupted);
        assert_eq!(rec.summary.status, RecordStatus::Running, "as left on disk");
        let text = std::fs::read_to_string(dir.join("samples.csv")).unwrap();
        assert!(text.ends_with('\n'), "whole lines only");
        assert_eq!(text.lines().count() - 1, rec.samples.len());
        for f in ["events.jsonl", "iterations.csv"] {
            let t = std::fs::read_to_string(dir.join(f)).unwrap();
            assert!(t.is_empty() || t.ends_with('\n'), "{f}");
        }
        assert!(!rec.events.is_empty());
        let last = rec.samples.last().expect("samples on disk");
        let missing_s = kill_session_s - last.t_s;
        assert!(
            missing_s <= 0.100,
            "rep {rep}: {:.0} ms of samples lost (kill at session time {kill_session_s:.3} s, last sample {:.3} s)",
            missing_s * 1e3,
            last.t_s
        );
        assert!(missing_s > -0.005, "clock estimate sane: {missing_s}");
        // Samples are contiguous up to the kill.
        let it = last.iteration;
        let n = rec.samples.iter().filter(|s| s.iteration == it).count();
        assert_eq!(n, last.k, "no gaps in iteration {it}");
        worst = worst.max(missing_s);

        // `records show` says interrupted.
        let out = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
            .args(["records", "show"])
            .arg(&dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s = String::from_utf8_lossy(&out.stdout);
        assert!(s.contains("interrupted"), "{s}");
        // The board zeroes by its watchdog once the host is gone.
        let line = wait_status(&emu.status, Duration::from_secs(2), |pw, _| pw == 0)
            .expect("board at zero after the host died");
        eprintln!(
            "kill -9 after {after_ms} ms of trial {it}: {} samples on disk (k = {}), {:.0} ms lost; board: {line}",
            rec.samples.len(),
            last.k,
            missing_s * 1e3
        );
    }
    eprintln!("worst loss {:.0} ms", worst * 1e3);
}
