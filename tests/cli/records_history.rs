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
