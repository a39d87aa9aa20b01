//! A patient's history from the records: `records history`, `records progress` and
//! `records export --profile` over a completed and a stopped session of one person, with
//! the dose checked by hand against the samples.

use crate::common;
use common::{bin, run_ok, small_model};
use std::path::Path;

fn session(records: &Path, extra: &[&str]) -> std::process::Output {
    bin()
        .args(["run", "--json", "--iterations", "1"])
        .args(["--subject", "tests/fixtures/contracture.toml"])
        .args(["--trajectory", "bell:70"])
        .arg("--model")
        .arg(small_model())
        .arg("--record")
        .arg(records)
        .args(extra)
        .output()
        .unwrap()
}

/// Samples with a non-zero width in the record's calibration and trial files.
fn widths_sent(record: &Path) -> Vec<f64> {
    let mut v = Vec::new();
    for f in ["calibration.csv", "samples.csv"] {
        let Ok(mut r) = csv::Reader::from_path(record.join(f)) else {
            continue;
        };
        let col = r
            .headers()
            .unwrap()
            .iter()
            .position(|h| h == "pulse_width_us")
            .unwrap();
        for row in r.records() {
            let w: f64 = row.unwrap()[col].parse().unwrap();
            if w > 0.0 {
                v.push(w);
            }
        }
    }
    v
}

#[test]
fn a_patients_sessions_are_listed_newest_first_with_the_dose_they_received() {
    let dir = tempfile::tempdir().unwrap();
    let records = dir.path();
    // Day 1: the target kept (completed); then a session stopped before trial 1.
    let kept = session(records, &["--unreachable", "keep"]);
    assert!(
        kept.status.success(),
        "{}",
        String::from_utf8_lossy(&kept.stderr)
    );
    let stopped = session(records, &[]);
    assert_eq!(stopped.status.code(), Some(2));
    let first = std::fs::read_dir(records)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.join("summary.json").is_file())
        .unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(first.join("summary.json")).unwrap())
            .unwrap();
    let id = summary["subject_id"].as_str().unwrap().to_string();

    let out = run_ok(
        bin()
            .arg("--records")
            .arg(records)
            .args(["records", "history", &id, "--json"]),
    );
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rows.len(), 2, "{rows:?}");
    let (newest, oldest) = (&rows[0], &rows[1]);
    assert_eq!(newest["status"], "stopped", "{newest}");
    assert_eq!(newest["trials_completed"], 0);
    assert_eq!(oldest["status"], "completed", "{oldest}");
    assert_eq!(oldest["trials_completed"], 1);
    // The calibration stimulated in both: a stopped session's dose counts too.
    for r in &rows {
        assert!(r["dose"]["pulses"].as_u64().unwrap() > 0, "{r}");
    }
    // The dose by hand: every 10 ms sample with a width sends 0.4 pulses at 40 Hz.
    let rec = records.join(oldest["record"].as_str().unwrap());
    let w = widths_sent(&rec);
    let dose = &oldest["dose"];
    let pulses = (w.len() as f64 * 0.4).round() as u64;
    assert_eq!(dose["pulses"].as_u64().unwrap(), pulses, "{dose}");
    let stim_s = w.len() as f64 * 0.01;
    assert!((dose["stimulation_s"].as_f64().unwrap() - stim_s).abs() < 1e-6);
    let max = w.iter().cloned().fold(0.0, f64::max);
    assert_eq!(dose["max_pulse_width_us"].as_f64().unwrap(), max);
    let mean = w.iter().sum::<f64>() / w.len() as f64;
    assert!((dose["mean_pulse_width_us"].as_f64().unwrap() - mean).abs() < 0.01);
    // The table says the same, newest first.
    let table = run_ok(
        bin()
            .arg("--records")
            .arg(records)
            .args(["records", "history", &id]),
    );
    let text = String::from_utf8_lossy(&table.stdout);
    let (s, c) = (
        text.find("stopped").unwrap(),
        text.find("completed").unwrap(),
    );
    assert!(s < c, "{text}");

    // The programme as one CSV and as a picture.
    let csv_out = dir.path().join("programme.csv");
    run_ok(
        bin()
            .arg("--records")
            .arg(records)
            .args(["records", "export", "--profile", &id, "--out"])
            .arg(&csv_out),
    );
    let mut r = csv::Reader::from_path(&csv_out).unwrap();
    assert_eq!(&r.headers().unwrap()[0], "subject_id");
    assert_eq!(r.records().count(), 2);
    let svg = dir.path().join("progress.svg");
    run_ok(
        bin()
            .arg("--records")
            .arg(records)
            .args(["records", "progress", &id, "--out"])
            .arg(&svg),
    );
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    // An id without sessions is an error that says where it looked.
    let none = bin()
        .arg("--records")
        .arg(records)
        .args(["records", "history", "nobody"])
        .output()
        .unwrap();
    assert!(!none.status.success());
    assert!(String::from_utf8_lossy(&none.stderr).contains("no sessions of 'nobody'"));
}

/// A simulated programme runs all its days on one real day: each session's subject file
/// names the programme day it stands for (`[day_change] day`), and the records and the
/// history show that day, not "day 1" for every session.
#[test]
fn a_simulated_programmes_sessions_carry_their_programme_days() {
    let dir = tempfile::tempdir().unwrap();
    let (profiles, records) = (dir.path().join("profiles"), dir.path().join("records"));
    std::fs::create_dir_all(&profiles).unwrap();
    let arm = dir.path().join("arm.toml");
    let place = |day: u32| {
        std::fs::write(
            &arm,
            format!("base = \"unimpaired-1\"\n[day_change]\nseed = {day}\nday = {day}\n"),
        )
        .unwrap();
    };
    place(1);
    let p = fes_ilc::profile::Profile::new_sim(
        "DAYS-1",
        arm.to_str().unwrap(),
        fes_ilc::profile::ArmSide::Right,
    )
    .unwrap();
    fes_ilc::profile::ProfileStore::new(&profiles)
        .save(&p)
        .unwrap();
    let script = dir.path().join("day.toml");
    std::fs::write(
        &script,
        format!(
            "profile = \"DAYS-1\"\n\
             [[step]]\nkind = \"zero\"\n\
             [[step]]\nkind = \"model\"\npath = {:?}\n\
             [[step]]\nkind = \"session\"\ntrajectory = \"bell:30\"\niterations = 1\n\
             trial_s = 8.0\nrest_s = 1.0\ncalibrate = \"never\"\n",
            small_model()
        ),
    )
    .unwrap();
    // Monday, Wednesday and the next Monday of the programme.
    for day in [1, 3, 8] {
        place(day);
        run_ok(
            bin()
                .arg("--profiles")
                .arg(&profiles)
                .arg("--records")
                .arg(&records)
                .arg("script")
                .arg(&script),
        );
    }
    let out = run_ok(
        bin()
            .arg("--records")
            .arg(&records)
            .args(["records", "history", "DAYS-1", "--json"]),
    );
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let days: Vec<i64> = rows
        .iter()
        .map(|r| r["programme_day"].as_i64().unwrap())
        .collect();
    assert_eq!(days, [8, 3, 1], "newest first: {rows:?}");
    // The summary keeps the day too, and the real start time stays the real one.
    let rec = records.join(rows[0]["record"].as_str().unwrap());
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["programme_day"], 8, "{s}");
    assert_eq!(s["simulated_day"], 8, "{s}");
    let started = rows[0]["started"].as_str().unwrap();
    assert_eq!(&started[..10], &rows[2]["started"].as_str().unwrap()[..10]);
    // The table shows the days (its day column).
    let table = run_ok(
        bin()
            .arg("--records")
            .arg(&records)
            .args(["records", "history", "DAYS-1"]),
    );
    let text = String::from_utf8_lossy(&table.stdout);
    let day_col: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("bell:30"))
        .map(|l| l.split_whitespace().nth(2).unwrap())
        .collect();
    assert_eq!(day_col, ["8", "3", "1"], "{text}");
}
