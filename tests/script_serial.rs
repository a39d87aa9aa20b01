//! `fes-ilc script` on hardware: a profile whose device is `serial:PATH`, run against
//! `fes-ilc emulate` in real time — zeroing, electrode check and a short session over
//! FSP/1, results written back to the profile.

#![allow(dead_code)] // helpers shared (by copy) with run_serial_session.rs

use fes_ilc::device::emulator::EmulatorStatus;
use fes_ilc::headless::model_cache::cache_path;
use fes_ilc::model::hammerstein::HammersteinModel;
use fes_ilc::model::pretrain::{PretrainConfig, pretrain};
use fes_ilc::profile::{ArmSide, Profile, ProfileStore, Verdict};
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::io::{BufRead, BufReader};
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

#[test]
fn script_over_serial_zeroes_checks_and_runs_a_session() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let (profiles, records) = (tmp.path().join("profiles"), tmp.path().join("records"));
    let mut p = Profile::new_sim("S-017", "stroke-1", ArmSide::Left).unwrap();
    p.set("device.stimulator", &format!("serial:{}", emu.path))
        .unwrap();
    ProfileStore::new(&profiles).create(&p).unwrap();
    let file = tmp.path().join("bedside.toml");
    std::fs::write(
        &file,
        format!(
            "profile = \"S-017\"\n\
             [[step]]\nkind = \"zero\"\n\
             [[step]]\nkind = \"electrode_check\"\nramp_us_per_s = 100\n\
             [[step]]\nkind = \"model\"\npath = {:?}\n\
             [[step]]\nkind = \"session\"\ntrajectory = \"bell:30:1:0.4\"\n\
             iterations = 3\ntrial_s = 2\nrest_s = 0.5\n",
            small_model().display().to_string()
        ),
    )
    .unwrap();
    let t0 = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .arg("--profiles")
        .arg(&profiles)
        .arg("--records")
        .arg(&records)
        .arg("script")
        .arg(&file)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let st = wait_exit(&mut child, Duration::from_secs(55)).expect("script ends in time");
    let out = child.wait_with_output().unwrap();
    assert!(st.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let summary = lines.last().unwrap();
    assert_eq!(summary["completed"], true, "{summary}");
    assert_eq!(summary["device"], format!("serial:{}", emu.path));

    let p = ProfileStore::new(&profiles).load("S-017").unwrap();
    let z = p.zero.as_ref().unwrap();
    assert!(z.rate_hz.unwrap() >= 95.0, "{z:?}");
    assert_eq!(p.electrode_checks.len(), 1);
    let check = &p.electrode_checks[0];
    assert_ne!(check.verdict, Verdict::NoResponse, "{check:?}");
    let rec = SessionRecord::load(Path::new(&p.last_session.as_ref().unwrap().path)).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed);
    assert_eq!(rec.samples.len(), 3 * 200);
    assert_eq!(rec.config.device, format!("serial:{}", emu.path));
    assert!(rec.dir.join("report.svg").is_file());
    let (pw, state, line) = read_status(&emu.status).unwrap();
    assert_eq!((pw, state.as_str()), (0, "idle"), "{line}");
    eprintln!(
        "serial script in {:.1} s: offset {:.2}°, electrodes {} at {:?} µs, final RMSE {:.2}°",
        t0.elapsed().as_secs_f64(),
        z.offset_deg,
        check.verdict,
        check.threshold_us,
        rec.iterations[2].rmse_deg
    );
}

#[test]
fn sigterm_during_a_script_session_stops_on_the_wire_and_keeps_the_results() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    // Only STOP (idle) or the watchdog (faulted) may zero the board: hold the slave open.
    let _keep = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&emu.path)
        .unwrap();
    let (profiles, records) = (tmp.path().join("profiles"), tmp.path().join("records"));
    let mut p = Profile::new_sim("S-018", "stroke-1", ArmSide::Left).unwrap();
    p.set("device.stimulator", &format!("serial:{}", emu.path))
        .unwrap();
    ProfileStore::new(&profiles).create(&p).unwrap();
    let file = tmp.path().join("stop.toml");
    std::fs::write(
        &file,
        format!(
            "profile = \"S-018\"\n[[step]]\nkind = \"zero\"\n\
             [[step]]\nkind = \"model\"\npath = {:?}\n\
             [[step]]\nkind = \"session\"\ntrajectory = \"bell:30:1:0.4\"\n\
             iterations = 3\ntrial_s = 2\nrest_s = 0.5\n\
             [[step]]\nkind = \"zero\"\n",
            small_model().display().to_string()
        ),
    )
    .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .arg("--profiles")
        .arg(&profiles)
        .arg("--records")
        .arg(&records)
        .args(["script", file.to_str().unwrap(), "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_status(&emu.status, Duration::from_secs(20), |pw, st| {
        st == "armed" && pw > 20
    })
    .expect("the session stimulates");
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let t = Instant::now();
    let line = wait_status(&emu.status, Duration::from_secs(2), |pw, _| pw == 0).unwrap();
    let dt = t.elapsed();
    assert!(
        line.contains("state=idle") && line.contains("last_fault=none"),
        "{line}"
    );
    assert!(dt < Duration::from_millis(100), "{dt:?}");
    let st = wait_exit(&mut child, Duration::from_secs(10)).expect("script ends");
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(st.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("step 3 (session)"), "{err}");
    assert!(err.contains("stopped by signal SIGTERM"), "{err}");
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(summary["completed"], false);
    assert_eq!(
        summary["steps_completed"], 2,
        "the last zero step never ran"
    );
    let p = ProfileStore::new(&profiles).load("S-018").unwrap();
    assert!(p.zero.is_some() && p.model.is_some());
    let rec = SessionRecord::load(Path::new(&p.last_session.as_ref().unwrap().path)).unwrap();
    assert_eq!(rec.status, RecordStatus::Stopped);
    assert_eq!(
        rec.summary.stops[0].cause,
        fes_ilc::session::events::StopCause::Signal {
            name: "SIGTERM".into()
        }
    );
    eprintln!(
        "script SIGTERM: board idle at 0 µs after {dt:?}; {}",
        err.trim()
    );
}
