//! End-to-end tests of the real `fes-ilc` binary in tmux: the demo is started
//! in a detached 120×40 tmux session, the screen is read with `capture-pane`, keys are
//! sent with `send-keys`. The tests are `#[ignore = "needs tmux"]`: `--include-ignored`
//! (as `.ci/run`, which installs tmux) runs them, and they fail where tmux is missing.
//!
//! The model cache is an isolated temp dir, pre-seeded once with
//! `fes-ilc pretrain --subjects unimpaired-1 --signals 100 --out DIR/<cache name>` so the
//! demo loads instead of pretraining.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_fes-ilc");
const SIGNALS: usize = 100;

/// The turn of one tmux test (one at a time). These tests are `#[ignore = "needs tmux"]`:
/// run with `--include-ignored` (as CI does), they fail where tmux is missing.
fn one_tmux_test() -> std::sync::MutexGuard<'static, ()> {
    let ok = Command::new("tmux")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(ok, "tmux is not installed (.ci/run installs it)");
    // One demo at a time, and none beside this binary's other real-time rigs: the
    // machine is small and shared.
    crate::common::serial_lock()
}

/// The pre-seeded model cache directory (shared by the tests of this file).
fn models_dir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = fes_ilc::model::pretrain::PretrainConfig {
            signals: SIGNALS,
            subjects: vec!["unimpaired-1".into()],
            ..Default::default()
        };
        let name = fes_ilc::model::cache::cache_path(&cfg)
            .file_name()
            .unwrap()
            .to_owned();
        let st = Command::new(BIN)
            .args(["pretrain", "--subjects", "unimpaired-1", "--signals"])
            .arg(SIGNALS.to_string())
            .arg("--json")
            .arg("--out")
            .arg(dir.path().join(name))
            .output()
            .expect("fes-ilc pretrain");
        assert!(
            st.status.success(),
            "pretrain failed: {}",
            String::from_utf8_lossy(&st.stderr)
        );
        dir
    })
    .path()
}

/// A tmux server of our own (its own socket) running one demo.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn start(records: &Path, extra: &[&str]) -> Tmux {
        let mut cmd = format!(
            "env FES_ILC_MODELS='{}' TERM=xterm-256color '{}' demo --pretrain-signals {} --records '{}'",
            models_dir().display(),
            BIN,
            SIGNALS,
            records.display()
        );
        for e in extra {
            cmd.push(' ');
            cmd.push_str(e);
        }
        Tmux::start_cmd(&cmd)
    }

    /// A tmux server of our own running the shell command `cmd` (then "fes-ilc exited N").
    fn start_cmd(cmd: &str) -> Tmux {
        let socket = format!(
            "fes-ilc-e2e-{}-{}",
            std::process::id(),
            Instant::now().elapsed().as_nanos() ^ rand_suffix()
        );
        let shell = format!("{cmd}; echo \"fes-ilc exited $?\"; sleep 600");
        let st = Command::new("tmux")
            .args(["-L", &socket, "-f", "/dev/null", "new-session", "-d"])
            .args(["-x", "120", "-y", "40", "-s", "e2e", "sh", "-c", &shell])
            .status()
            .expect("tmux new-session");
        assert!(st.success());
        Tmux { socket }
    }

    fn capture(&self) -> String {
        let o = Command::new("tmux")
            .args(["-L", &self.socket, "capture-pane", "-p", "-t", "e2e"])
            .output()
            .expect("capture-pane");
        String::from_utf8_lossy(&o.stdout).into_owned()
    }

    fn send(&self, key: &str) {
        let st = Command::new("tmux")
            .args(["-L", &self.socket, "send-keys", "-t", "e2e", key])
            .status()
            .expect("send-keys");
        assert!(st.success());
    }

    /// Poll the screen until `pred` holds; panics with the last screen on timeout.
    fn wait_for(&self, what: &str, timeout: Duration, pred: impl Fn(&str) -> bool) -> String {
        let t0 = Instant::now();
        loop {
            let s = self.capture();
            if pred(&s) {
                return s;
            }
            if t0.elapsed() > timeout {
                panic!("timed out after {timeout:?} waiting for {what}; screen:\n{s}");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Tmux {
    /// Pid of the `fes-ilc` process running in the pane (a child of the pane's shell).
    fn fes_ilc_pid(&self) -> Option<i32> {
        let o = Command::new("tmux")
            .args([
                "-L",
                &self.socket,
                "list-panes",
                "-t",
                "e2e",
                "-F",
                "#{pane_pid}",
            ])
            .output()
            .ok()?;
        let shell: i32 = String::from_utf8_lossy(&o.stdout).trim().parse().ok()?;
        std::fs::read_dir("/proc").ok()?.find_map(|e| {
            let pid: i32 = e.ok()?.file_name().to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
            // pid (comm) state ppid …
            let (comm, rest) = stat.split_once(") ")?;
            let ppid: i32 = rest.split_whitespace().nth(1)?.parse().ok()?;
            (ppid == shell && comm.ends_with("(fes-ilc")).then_some(pid)
        })
    }

    fn kill_server(&self) {
        let _ = Command::new("tmux")
            .args(["-L", &self.socket, "kill-server"])
            .status();
    }
}

/// Running (not exited, not a zombie waiting to be reaped).
fn alive(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            s.split_once(") ")
                .map(|(_, r)| !r.starts_with('Z') && !r.starts_with('X'))
        })
        .unwrap_or(false)
}

/// Kills the process with SIGKILL when dropped (so a failing test leaves no orphan).
struct KillOnDrop(i32);
impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if alive(self.0) {
            // SAFETY: kill(2) on a pid this test found as its own fes-ilc child.
            unsafe {
                libc::kill(self.0, libc::SIGKILL);
            }
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["-L", &self.socket, "kill-server"])
            .status();
    }
}

fn rand_suffix() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0)
}

/// "Iteration K/10 · trial" → K.
fn running_iteration(screen: &str) -> Option<usize> {
    let i = screen.find("Iteration ")?;
    let rest = &screen[i + "Iteration ".len()..];
    let (num, tail) = rest.split_once('/')?;
    if !tail.starts_with("10 · trial") {
        return None;
    }
    num.trim().parse().ok()
}

fn record_dir(root: &Path) -> Option<PathBuf> {
    std::fs::read_dir(root)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| p.is_dir())
}

fn wait_record(root: &Path, timeout: Duration, status: &str) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        if let Some(d) = record_dir(root)
            && let Ok(s) = std::fs::read_to_string(d.join("summary.json"))
            && let Ok(v) = serde_json::from_str::<serde_json::Value>(&s)
            && v["status"] == status
        {
            return v;
        }
        assert!(
            t0.elapsed() < timeout,
            "no record with status {status} under {}: {:?}",
            root.display(),
            record_dir(root).map(|d| std::fs::read_to_string(d.join("summary.json")))
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn quit(t: &Tmux) {
    t.send("q");
    t.wait_for("the quit question", Duration::from_secs(30), |s| {
        s.contains("y quit") || s.contains("Quit") || s.contains("quit?")
    });
    t.send("y");
    let s = t.wait_for("the program to exit", Duration::from_secs(30), |s| {
        s.contains("fes-ilc exited")
    });
    assert!(s.contains("fes-ilc exited 0"), "{s}");
    // The terminal is restored: the alternate screen is gone.
    assert!(!s.contains("EMERGENCY STOP"), "{s}");
}

#[test]
#[ignore = "needs tmux"]
fn space_during_iteration_3_stops_with_the_operator_cause() {
    let _one = one_tmux_test();
    let rec = tempfile::tempdir().unwrap();
    let t = Tmux::start(rec.path(), &["--speed", "50"]);
    let s = t.wait_for("iteration 3 running", Duration::from_secs(300), |s| {
        running_iteration(s).is_some_and(|k| k >= 3)
    });
    let it = running_iteration(&s).unwrap();
    t.send("Space");
    let s = t.wait_for("the STOPPED banner", Duration::from_secs(30), |s| {
        s.contains("STOPPED") && s.contains("emergency stop by the operator")
    });
    assert!(s.contains("STOPPED 0 µs"), "status bar: {s}");
    assert!(s.contains("output 0 µs"), "banner: {s}");
    assert!(!s.contains("STIMULATING"), "{s}");
    // The record says: stopped by the operator, during the iteration we saw running.
    let v = wait_record(rec.path(), Duration::from_secs(30), "stopped");
    assert_eq!(v["stops"][0]["cause"]["cause"], "operator", "{v}");
    let done = v["iterations_completed"].as_u64().unwrap() as usize;
    assert!(
        done + 1 >= it && done < 10,
        "{done} iterations done, saw {it}"
    );
    let dir = record_dir(rec.path()).unwrap();
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    assert!(
        events
            .lines()
            .any(|l| l.contains("\"event\":\"stopped\"") && l.contains("\"cause\":\"operator\"")),
        "{events}"
    );
    assert!(
        events
            .lines()
            .last()
            .unwrap()
            .contains("\"completed\":false"),
        "{events}"
    );
    // Still stopped a moment later: nothing restarted by itself.
    std::thread::sleep(Duration::from_millis(500));
    let s = t.capture();
    assert!(s.contains("STOPPED 0 µs"), "{s}");
    quit(&t);
}

#[test]
#[ignore = "needs tmux"]
fn demo_runs_through_to_the_summary() {
    let _one = one_tmux_test();
    let rec = tempfile::tempdir().unwrap();
    let t = Tmux::start(rec.path(), &["--speed", "50"]);
    let s = t.wait_for("the summary", Duration::from_secs(400), |s| {
        s.contains("[Summary]") && s.contains("session completed")
    });
    // Ten rows with an MSE bar each.
    let bars = (1..=10)
        .filter(|k| {
            s.lines().any(|l| {
                l.trim_start_matches('│').starts_with(&format!("{k:>2} "))
                    && l.chars().any(|c| "█▉▊▋▌▍▎▏".contains(c))
            })
        })
        .count();
    assert_eq!(bars, 10, "{s}");
    assert!(s.contains("iterations      10"), "{s}");
    let final_line = s
        .lines()
        .find(|l| l.contains("final RMSE"))
        .unwrap_or_else(|| panic!("no final RMSE: {s}"));
    assert!(final_line.contains('°'), "{final_line}");
    assert!(s.contains("record saved in"), "{s}");
    let v = wait_record(rec.path(), Duration::from_secs(30), "completed");
    assert_eq!(v["iterations_completed"], 10, "{v}");
    assert!(v["summary"]["final_rmse_deg"].as_f64().is_some(), "{v}");
    quit(&t);
}

/// `r` on the Summary opens the session start screen; nothing is
/// stimulated and no new record is begun until Enter confirms it there.
#[test]
#[ignore = "needs tmux"]
fn new_session_from_the_summary_waits_for_enter() {
    let _one = one_tmux_test();
    let rec = tempfile::tempdir().unwrap();
    let t = Tmux::start(rec.path(), &["--speed", "50"]);
    t.wait_for("the summary", Duration::from_secs(400), |s| {
        s.contains("[Summary]") && s.contains("session completed")
    });
    wait_record(rec.path(), Duration::from_secs(30), "completed");
    let records = || std::fs::read_dir(rec.path()).unwrap().count();
    assert_eq!(records(), 1);
    // The first key takes control of the demo; `r` then asks for a new session.
    t.send("r");
    let s = t.wait_for("control taken", Duration::from_secs(30), |s| {
        !s.contains("DEMO — any key")
    });
    if s.contains("[Summary]") {
        t.send("r");
    }
    let s = t.wait_for("the session start screen", Duration::from_secs(30), |s| {
        s.contains("Session — Enter starts")
    });
    assert!(!s.contains("STIMULATING"), "{s}");
    // Still waiting a moment later: nothing started by itself.
    std::thread::sleep(Duration::from_millis(1500));
    let s = t.capture();
    assert!(s.contains("Session — Enter starts"), "{s}");
    assert!(!s.contains("STIMULATING"), "{s}");
    assert_eq!(records(), 1, "a new session record was begun without Enter");
    // Enter is the deliberate key: the session starts.
    t.send("Enter");
    t.wait_for("the new session running", Duration::from_secs(60), |s| {
        running_iteration(s).is_some()
    });
    assert_eq!(records(), 2);
    t.send("Space");
    t.wait_for("the STOPPED banner", Duration::from_secs(30), |s| {
        s.contains("STOPPED 0 µs")
    });
    quit(&t);
}

/// Bytes written to the terminal per second during a running trial (target ≤ 20 KB/s).
/// `cargo test --release --test tui -- --ignored --nocapture tui_e2e::terminal_bytes`
/// (`FES_ILC_E2E_SPEED` sets the demo speed, default 1).
#[test]
#[ignore = "measurement: prints bytes/s through a pty"]
fn terminal_bytes_per_second_during_a_trial() {
    use std::io::Read;
    use std::os::fd::{FromRawFd, OwnedFd};
    use std::os::unix::process::CommandExt;
    let _one = crate::common::serial_lock();
    let speed = std::env::var("FES_ILC_E2E_SPEED").unwrap_or_else(|_| "1".into());
    let rec = tempfile::tempdir().unwrap();
    let ws = libc::winsize {
        ws_row: 40,
        ws_col: 120,
        ws_xpixel: 0,
        ws_ypixel: 0,
    };
    let (mut master, mut slave): (libc::c_int, libc::c_int) = (0, 0);
    // SAFETY: openpty writes two fds through valid pointers.
    let r = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            &ws,
        )
    };
    assert_eq!(r, 0, "openpty");
    // SAFETY: both fds were just opened by openpty and are owned here.
    let slave_fd = unsafe { OwnedFd::from_raw_fd(slave) };
    let mut child = unsafe {
        Command::new(BIN)
            .args(["demo", "--speed", &speed, "--pretrain-signals"])
            .arg(SIGNALS.to_string())
            .arg("--records")
            .arg(rec.path())
            .env("FES_ILC_MODELS", models_dir())
            .env("TERM", "xterm-256color")
            .stdin(slave_fd.try_clone().unwrap())
            .stdout(slave_fd.try_clone().unwrap())
            .stderr(slave_fd)
            .pre_exec(|| {
                libc::setsid();
                libc::ioctl(0, libc::TIOCSCTTY, 0);
                Ok(())
            })
            .spawn()
            .expect("spawn fes-ilc")
    };
    let mut f = unsafe { std::fs::File::from_raw_fd(master) };
    let mut wf = f.try_clone().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<(Instant, Vec<u8>)>();
    let mut answer = f.try_clone().unwrap();
    std::thread::spawn(move || {
        use std::io::Write;
        let mut buf = vec![0u8; 65536];
        loop {
            match f.read(&mut buf) {
                Ok(0) | Err(_) => return,
                Ok(n) => {
                    // Answer cursor-position queries as a terminal would.
                    if buf[..n].windows(4).any(|w| w == b"\x1b[6n") {
                        let _ = answer.write_all(b"\x1b[1;1R");
                    }
                    if tx.send((Instant::now(), buf[..n].to_vec())).is_err() {
                        return;
                    }
                }
            }
        }
    });
    // Wait until a trial runs ("· trial " appears in the session title).
    let t0 = Instant::now();
    let mut tail: Vec<u8> = Vec::new();
    let start = loop {
        let (t, chunk) = rx
            .recv_timeout(Duration::from_secs(300))
            .unwrap_or_else(|e| {
                panic!(
                    "no trial seen ({e}); last output: {}",
                    String::from_utf8_lossy(&tail[tail.len().saturating_sub(2000)..])
                )
            });
        tail.extend_from_slice(&chunk);
        let needle = "· trial ".as_bytes();
        if tail.windows(needle.len()).any(|w| w == needle) {
            break t;
        }
        if tail.len() > 1 << 16 {
            tail.drain(..tail.len() - 4096);
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "no trial started");
    };
    let window = Duration::from_secs(10);
    let mut bytes = 0usize;
    while let Ok((t, chunk)) = rx.recv_timeout(Duration::from_secs(5)) {
        if t.duration_since(start) > window {
            break;
        }
        bytes += chunk.len();
    }
    let per_s = bytes as f64 / window.as_secs_f64();
    println!(
        "terminal output during a trial at speed {speed}: {bytes} bytes in {window:?} = {:.1} KB/s",
        per_s / 1000.0
    );
    // Stop and quit.
    use std::io::Write;
    let _ = wf.write_all(b" ");
    std::thread::sleep(Duration::from_millis(300));
    let _ = wf.write_all(b"q");
    std::thread::sleep(Duration::from_millis(300));
    let _ = wf.write_all(b"y");
    let t1 = Instant::now();
    while t1.elapsed() < Duration::from_secs(10) {
        if child.try_wait().ok().flatten().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(per_s <= 20_000.0, "{per_s:.0} B/s > 20 KB/s");
}

/// An SSH session that drops (here: the tmux server killed under the demo) hangs up the
/// terminal: fes-ilc must stop stimulation, record the signal as the cause and exit
/// within a few seconds instead of spinning on a dead terminal.
#[test]
#[ignore = "needs tmux"]
fn terminal_hang_up_stops_records_the_signal_and_exits() {
    let _one = one_tmux_test();
    let rec = tempfile::tempdir().unwrap();
    let t = Tmux::start(rec.path(), &["--speed", "20"]);
    t.wait_for("a trial running", Duration::from_secs(300), |s| {
        running_iteration(s).is_some()
    });
    let pid = t.fes_ilc_pid().expect("fes-ilc pid in the tmux pane");
    let _kill = KillOnDrop(pid);
    assert!(alive(pid));
    t.kill_server();
    let t0 = Instant::now();
    while alive(pid) {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "fes-ilc (pid {pid}) still running 5 s after the terminal hung up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // Output was stopped by the signal, and the record says so.
    let v = wait_record(rec.path(), Duration::from_secs(10), "stopped");
    assert_eq!(v["stops"][0]["cause"]["cause"], "signal", "{v}");
    assert_eq!(v["stops"][0]["cause"]["name"], "SIGHUP", "{v}");
}

/// The header follows the output: in a rest nothing is sent and the header must say so
/// (armed, 0 µs). (The rest after the
/// calibration is checked on the real workflow's events in `tui_serial.rs`.)
#[test]
#[ignore = "needs tmux"]
fn the_header_is_not_stimulating_in_a_rest() {
    let _one = one_tmux_test();
    let rec = tempfile::tempdir().unwrap();
    let t = Tmux::start(rec.path(), &["--speed", "2"]);
    t.wait_for("a trial stimulating", Duration::from_secs(300), |s| {
        s.contains("STIMULATING")
    });
    let s = t.wait_for("the rest after trial 1", Duration::from_secs(120), |s| {
        s.contains("· rest ")
    });
    assert!(!s.contains("STIMULATING"), "{s}");
    assert!(s.contains("armed 0 µs"), "{s}");
    t.send("Space");
    t.wait_for("the STOPPED banner", Duration::from_secs(30), |s| {
        s.contains("STOPPED 0 µs")
    });
}

/// Two TUIs on one profiles folder: the second cannot take the profile the first has in
/// use and is told which process holds it; nothing of the first's is overwritten.
#[test]
#[ignore = "needs tmux"]
fn a_second_tui_is_refused_the_profile_the_first_has_in_use() {
    let _one = one_tmux_test();
    let tmp = tempfile::tempdir().unwrap();
    let profiles = tmp.path().join("profiles");
    let st = Command::new(BIN)
        .arg("--profiles")
        .arg(&profiles)
        .args(["profile", "new", "P-001", "--subject", "stroke-1"])
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let tui = || {
        format!(
            "env FES_ILC_MODELS='{}' TERM=xterm-256color '{}' --profiles '{}' --records '{}'",
            models_dir().display(),
            BIN,
            profiles.display(),
            tmp.path().join("records").display()
        )
    };
    let first = Tmux::start_cmd(&tui());
    first.wait_for("the profile list", Duration::from_secs(30), |s| {
        s.contains("P-001")
    });
    first.send("Enter");
    first.wait_for("the profile in use", Duration::from_secs(30), |s| {
        s.contains("P-001 (left arm)")
    });
    let lock = std::fs::read_to_string(profiles.join(".P-001.lock")).unwrap();
    let holder = lock.trim().to_string();

    let second = Tmux::start_cmd(&tui());
    second.wait_for("the profile list", Duration::from_secs(30), |s| {
        s.contains("P-001")
    });
    second.send("Enter");
    let s = second.wait_for("the refusal", Duration::from_secs(30), |s| {
        s.contains("in use by another process")
    });
    assert!(s.contains(&format!("pid {holder}")), "{s}");
    let header = s.lines().next().unwrap_or_default();
    assert!(
        !header.contains("P-001"),
        "the second must not use it:\n{s}"
    );
    assert!(s.contains("[Subject]"), "back on the list:\n{s}");

    // Once the first quits, the profile is free for the second.
    quit(&first);
    second.send("Enter");
    second.wait_for(
        "the profile in use by the second",
        Duration::from_secs(30),
        |s| s.contains("P-001 (left arm)"),
    );
    quit(&second);
}

/// "trial 11.2 / 24.0 s" → 11.2 (the running trial's time on the Session screen).
fn trial_time_s(screen: &str) -> Option<f64> {
    let i = screen.find("· trial ")?;
    let rest = &screen[i + "· trial ".len()..];
    rest.split_once(" / ")?.0.trim().parse().ok()
}

/// Stopped with the arm up, a new session does not start in mid-air: it waits until the
/// arm is back near its zero and still (shown, and in the record), then stimulates.
#[test]
#[ignore = "needs tmux"]
fn a_new_session_after_a_stop_in_mid_air_waits_for_the_arm_to_relax() {
    let _one = one_tmux_test();
    let rec = tempfile::tempdir().unwrap();
    let t = Tmux::start(rec.path(), &["--speed", "3"]);
    // Near the bell's peak of trial 1: the arm is well up.
    t.wait_for("trial 1 near its peak", Duration::from_secs(300), |s| {
        running_iteration(s) == Some(1) && trial_time_s(s).is_some_and(|x| x >= 10.0)
    });
    t.send("Space");
    t.wait_for("the STOPPED banner", Duration::from_secs(30), |s| {
        s.contains("STOPPED 0 µs")
    });
    wait_record(rec.path(), Duration::from_secs(30), "stopped");
    t.send("a");
    t.send("r");
    let s = t.wait_for("the session start screen", Duration::from_secs(30), |s| {
        s.contains("Session — Enter starts")
    });
    assert!(!s.contains("STIMULATING"), "{s}");
    t.send("Enter");
    t.wait_for("the new session running", Duration::from_secs(120), |s| {
        running_iteration(s).is_some()
    });
    // The new session's record: it waited for the arm (well above 5° at first), and its
    // first sample was taken with the arm at rest.
    let second = std::fs::read_dir(rec.path())
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .find(|p| {
            std::fs::read_to_string(p.join("summary.json")).is_ok_and(|s| s.contains("running"))
        })
        .expect("the new session's record");
    let events = std::fs::read_to_string(second.join("events.jsonl")).unwrap();
    let waits: Vec<serde_json::Value> = events
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .filter(|v: &serde_json::Value| v["event"] == "waiting_for_relax")
        .collect();
    let first = waits.first().unwrap_or_else(|| panic!("no wait: {events}"));
    let angle = first["angle_rad"].as_f64().unwrap().to_degrees();
    assert!(
        angle > 5.0,
        "the arm was up when the session began: {first}"
    );
    t.send("Space");
    t.wait_for("the STOPPED banner", Duration::from_secs(30), |s| {
        s.contains("STOPPED 0 µs")
    });
}

/// `fes-ilc emulate --stay-plugged` (an FSP/1 board that stays plugged in); killed on drop.
struct Board {
    child: std::process::Child,
    path: String,
}

impl Board {
    fn spawn() -> Board {
        use std::io::BufRead;
        let mut child = Command::new(BIN)
            .args(["emulate", "--subject", "stroke-1", "--seed", "3", "-q"])
            .arg("--stay-plugged")
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut path = String::new();
        std::io::BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut path)
            .unwrap();
        Board {
            child,
            path: path.trim().to_string(),
        }
    }
}

impl Drop for Board {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// In the TUI, profile A on one board, B on another, then A again: A's board connects
/// again (the old port was released when the TUI switched away from it).
#[test]
#[ignore = "needs tmux"]
fn switching_serial_profiles_in_the_tui_and_back_reconnects_the_first_board() {
    let _one = one_tmux_test();
    let tmp = tempfile::tempdir().unwrap();
    let profiles = tmp.path().join("profiles");
    let (a, b) = (Board::spawn(), Board::spawn());
    for (id, board) in [("A-1", &a), ("B-1", &b)] {
        for args in [
            vec!["profile", "new", id],
            vec![
                "profile",
                "edit",
                id,
                "--set",
                &format!("device.stimulator=serial:{}", board.path),
            ],
        ] {
            let st = Command::new(BIN)
                .arg("--profiles")
                .arg(&profiles)
                .args(&args)
                .output()
                .unwrap();
            assert!(
                st.status.success(),
                "{}",
                String::from_utf8_lossy(&st.stderr)
            );
        }
    }
    let t = Tmux::start_cmd(&format!(
        "env FES_ILC_MODELS='{}' TERM=xterm-256color '{}' --profiles '{}' --records '{}'",
        models_dir().display(),
        BIN,
        profiles.display(),
        tmp.path().join("records").display()
    ));
    let on = |id: &'static str, path: String| {
        move |s: &str| {
            let header = s.lines().next().unwrap_or_default();
            header.contains(&format!("{id} (left arm)"))
                && header.contains(&path)
                && header.contains("connected")
        }
    };
    t.wait_for("the profile list", Duration::from_secs(30), |s| {
        s.contains("A-1") && s.contains("B-1")
    });
    // Keys on the profile list, then the header until it names the profile on its board.
    let choose = |keys: &[&str], id: &'static str, board: &Board| {
        for k in keys {
            t.send(k);
        }
        t.wait_for(id, Duration::from_secs(30), on(id, board.path.clone()));
        t.send("BSpace");
        t.wait_for("the list again", Duration::from_secs(10), |s| {
            s.contains("[Subject]")
        });
    };
    choose(&["Enter"], "A-1", &a);
    choose(&["Down", "Enter"], "B-1", &b);
    t.send("Up");
    t.send("Enter");
    let s = t.wait_for("board A connected again", Duration::from_secs(30), |s| {
        on("A-1", a.path.clone())(s) || s.contains("LINK LOST")
    });
    assert!(
        !s.contains("LINK LOST") && !s.contains("exclusive lock"),
        "{s}"
    );
    quit(&t);
}

/// A finished session of `id` written by the record writer (no stimulation needed).
fn write_session(records: &Path, id: &str, started: &str, rmse_deg: f64) {
    use fes_ilc::session::SessionEvent;
    use fes_ilc::session::record::{RecordConfig, RecordWriter};
    let rc = RecordConfig {
        subject_id: id.into(),
        device: "sim:stroke-1".into(),
        controller: "npoilc".into(),
        trajectory: "bell:50".into(),
        iterations: 1,
        trial_s: 1.0,
        rest_s: 15.0,
        max_rest_s: None,
        seed: None,
        model_sha256: None,
        software_version: "test".into(),
        started: started.into(),
        extra: toml::Table::new(),
        profile: None,
    };
    let mut w = RecordWriter::create(records, &rc).unwrap();
    w.on_event(&SessionEvent::TrialStarted {
        iteration: 1,
        iterations: 1,
        t_s: 0.0,
        samples: 100,
        desired_rad: std::sync::Arc::new(vec![0.5; 100]),
    })
    .unwrap();
    for k in 1..=100 {
        w.on_event(&SessionEvent::Sample {
            iteration: 1,
            k,
            t_s: k as f64 * 0.01,
            desired_rad: 0.5,
            angle_rad: 0.48,
            pulse_width_us: 200.0,
            control_signal: 0.0,
        })
        .unwrap();
    }
    let e = rmse_deg.to_radians();
    w.on_event(&SessionEvent::TrialEnded {
        iteration: 1,
        t_s: 1.0,
        metrics: fes_ilc::signal::IterationMetrics {
            iteration: 1,
            mse_rad2: e * e,
            rmse_rad: e,
            rmse_deg,
            max_abs_error_rad: e,
            max_abs_error_deg: rmse_deg,
            normalised_error: e / 0.5,
        },
    })
    .unwrap();
    w.on_event(&SessionEvent::Finished {
        t_s: 1.0,
        completed: true,
        summary: None,
    })
    .unwrap();
    w.finish().unwrap();
}

#[test]
#[ignore = "needs tmux"]
fn the_history_view_opens_from_the_subject_screen() {
    let _one = one_tmux_test();
    let tmp = tempfile::tempdir().unwrap();
    let profiles = tmp.path().join("profiles");
    let records = tmp.path().join("records");
    let st = Command::new(BIN)
        .arg("--profiles")
        .arg(&profiles)
        .args(["profile", "new", "P-001", "--subject", "stroke-1"])
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    write_session(&records, "P-001", "2026-03-02T09:00:00Z", 2.5);
    write_session(&records, "P-001", "2026-03-05T09:00:00Z", 1.25);
    let t = Tmux::start_cmd(&format!(
        "env FES_ILC_MODELS='{}' TERM=xterm-256color '{}' --profiles '{}' --records '{}'",
        models_dir().display(),
        BIN,
        profiles.display(),
        records.display()
    ));
    t.wait_for("the profile list", Duration::from_secs(30), |s| {
        s.contains("P-001")
    });
    t.send("H");
    let s = t.wait_for("the history", Duration::from_secs(30), |s| {
        s.contains("History · P-001 · 2 sessions")
    });
    // Newest first: day 4 above day 1, with their final errors and the charts.
    let newest = s.find("03-05 09:00").expect("the newest session");
    let oldest = s.find("03-02 09:00").expect("the oldest session");
    assert!(newest < oldest, "{s}");
    for want in [
        "1.25",
        "2.50",
        "final error (°) by day",
        "stimulation (s) per session",
    ] {
        assert!(s.contains(want), "lacks {want:?}:\n{s}");
    }
    t.send("x");
    t.wait_for("the Subject screen", Duration::from_secs(30), |s| {
        s.contains("[Subject]") && !s.contains("History ·")
    });
    quit(&t);
}

/// `u` on the session start screen runs one unassisted probe in the real binary: the
/// screen shows it with the target large, and a record of its own holds `probe.csv`
/// with its error in `summary.json` (as a script's `probe` step writes it).
#[test]
#[ignore = "needs tmux"]
fn the_probe_key_records_one_unassisted_probe() {
    let _one = one_tmux_test();
    let rec = tempfile::tempdir().unwrap();
    let t = Tmux::start(rec.path(), &["--speed", "50"]);
    t.wait_for("the summary", Duration::from_secs(400), |s| {
        s.contains("[Summary]") && s.contains("session completed")
    });
    wait_record(rec.path(), Duration::from_secs(30), "completed");
    let session = record_dir(rec.path()).unwrap();
    t.send("r");
    let s = t.wait_for("control taken", Duration::from_secs(30), |s| {
        !s.contains("DEMO — any key")
    });
    if s.contains("[Summary]") {
        t.send("r");
    }
    t.wait_for("the session start screen", Duration::from_secs(30), |s| {
        s.contains("Session — Enter starts")
    });
    t.send("u");
    let s = t.wait_for("the probe screen", Duration::from_secs(60), |s| {
        s.contains("Probe (output off)")
    });
    assert!(s.contains("TARGET") && s.contains("YOUR ARM"), "{s}");
    assert!(!s.contains("STIMULATING"), "{s}");
    // Its own record, beside the session's.
    let t0 = Instant::now();
    let probe = loop {
        let found = std::fs::read_dir(rec.path())
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| *p != session && p.join("probe.csv").exists());
        if let Some(p) = found
            && let Ok(text) = std::fs::read_to_string(p.join("summary.json"))
            && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text)
            && v["status"] == "completed"
        {
            break (p, v);
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no probe record");
        std::thread::sleep(Duration::from_millis(100));
    };
    let (dir, v) = probe;
    let p = &v["probes"][0];
    assert_eq!(p["when"], "alone", "{v}");
    assert_eq!(p["file"], "probe.csv", "{v}");
    assert!(p["rmse_deg"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(v["iterations_completed"], 0, "{v}");
    // The output stayed off: every pulse width in the file is 0.
    let csv = std::fs::read_to_string(dir.join("probe.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let pw = header.iter().position(|h| *h == "pulse_width_us").unwrap();
    let rows: Vec<f64> = lines
        .map(|l| l.split(',').nth(pw).unwrap().parse().unwrap())
        .collect();
    assert!(rows.len() > 1000 && rows.iter().all(|&u| u == 0.0));
    let s = t.wait_for(
        "the probe's error on screen",
        Duration::from_secs(30),
        |s| s.contains("RMSE") && s.contains("probe.csv"),
    );
    assert!(s.contains("Probe (output off) · done"), "{s}");
    quit(&t);
}
