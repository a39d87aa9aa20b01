//! Crash safety of session records (docs/FORMATS.md): `kill -9` a real-time `fes-ilc run` (over
//! serial, against `fes-ilc emulate`) in the middle of a trial; the record left behind
//! parses, reads as interrupted, and lacks at most 100 ms of samples before the kill.

#![allow(dead_code)] // helpers shared (by copy) with run_serial_session.rs

use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::io::{Read, Seek};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use crate::common;
use common::*;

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
        let out = run_ok(
            Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
                .args(["records", "show"])
                .arg(&dir),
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
