//! Rest adaptation (docs/METHOD.md, "Rest adaptation"): a new arm whose muscle tires
//! faster than 15 s of rest restores it needs more pulse width every trial until the
//! input sits at the maximum and the arm falls short. Through the real `run` path
//! (calibration, first trial from below, fatigue and noise on): the session lengthens
//! its rests and the final trials track; with the rests held fixed they do not.

use crate::common;

use common::{bin, only_record, run_ok};
use std::path::PathBuf;

/// The population prior `run` uses for a person it has never seen (pretrained by the
/// first run, cached between test runs).
fn models() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("models-prior")
}
use serde_json::Value;

/// `run --json` on the moderate-stroke arm (threshold 200 µs, saturation 650 µs, slow
/// activation) following sine:50 for 10 trials; the summary line and the record dir.
fn moderate_stroke_sine(extra: &[&str]) -> (Value, Vec<Value>, tempfile::TempDir) {
    let records = tempfile::tempdir().unwrap();
    let subject = format!(
        "{}/assets/subjects/moderate-stroke.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let out = run_ok(
        bin()
            .env("FES_ILC_MODELS", models())
            .args(["run", "--subject", &subject, "--trajectory", "sine:50"])
            .args(["--json", "--seed", "2"])
            .arg("--record")
            .arg(records.path())
            .args(extra),
    );
    let lines: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    (lines.last().unwrap().clone(), lines, records)
}

fn rmse(summary: &Value) -> Vec<f64> {
    summary["rmse_deg"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Highest recorded angle above the desired peak (°), calibration included.
fn highest_above_peak(records: &tempfile::TempDir) -> f64 {
    let dir = only_record(records.path());
    let mut peak: f64 = 0.0;
    let mut highest = f64::NEG_INFINITY;
    for file in ["samples.csv", "calibration.csv"] {
        let text = std::fs::read_to_string(dir.join(file)).unwrap();
        for line in text.lines().skip(1) {
            let f: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            if file == "samples.csv" {
                peak = peak.max(f[3]);
            }
            highest = highest.max(f[4]);
        }
    }
    highest - peak
}

#[test]
fn a_tiring_new_arm_gets_longer_rests_and_tracks_to_the_end() {
    let (adaptive, lines, records) = moderate_stroke_sine(&[]);
    let changes = adaptive["rest_changes"].as_array().unwrap();
    assert!(!changes.is_empty(), "{adaptive}");
    // Lengthened step by step, never beyond three times the 15 s rest.
    let to: Vec<f64> = changes
        .iter()
        .map(|c| c["to_s"].as_f64().unwrap())
        .collect();
    assert!(to.windows(2).all(|w| w[1] > w[0]) && to[0] > 15.0, "{to:?}");
    assert!(*to.last().unwrap() <= 45.0, "{to:?}");
    // Each one was announced as it happened, with its reason.
    let said = lines
        .iter()
        .filter(|l| l["event"] == "rest_lengthened")
        .count();
    assert_eq!(said, changes.len());
    assert!(
        changes.iter().all(|c| c["reason"].is_string()),
        "{changes:?}"
    );
    let r = rmse(&adaptive);
    let (last, best) = (
        r[r.len() - 1],
        r.iter().cloned().fold(f64::INFINITY, f64::min),
    );
    assert!(last <= 1.0, "final {last:.2}° {r:?}");
    assert!(
        last <= 1.25 * best,
        "final {last:.2}° vs best {best:.2}° {r:?}"
    );
    // The arm, stronger after the longer rests, is never driven far past the target.
    let above = highest_above_peak(&records);
    assert!(above <= 10.0, "{above:.1}° above the desired peak");
    // The record keeps the changes and the longest rest the session could reach.
    let dir = only_record(records.path());
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(
        summary["rest_changes"].as_array().unwrap().len(),
        changes.len()
    );
    let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(config.contains("max_rest_s = 45.0"), "{config}");
    // `records show` tells a later reader why the session took longer.
    let show = run_ok(bin().args(["records", "show"]).arg(&dir));
    let show = String::from_utf8(show.stdout).unwrap();
    assert!(
        show.contains("rest 15–45 s") && show.contains("rests lengthened 15 → "),
        "{show}"
    );

    // Held at 15 s the same arm ends the session short at the maximum.
    let (fixed, _, _) = moderate_stroke_sine(&["--max-rest-s", "15"]);
    assert!(
        fixed["rest_changes"].as_array().unwrap().is_empty(),
        "{fixed}"
    );
    let rf = rmse(&fixed);
    assert!(
        rf[rf.len() - 1] > last + 0.5,
        "fixed rests {rf:?} vs lengthened {r:?}"
    );
}

/// `run --json` on the built-in stroke-1 arm with its own pretrained model, sine:50.
fn stroke_1_sine(extra: &[&str]) -> Value {
    let out = run_ok(
        bin()
            .env(
                "FES_ILC_MODELS",
                PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("models-stroke-1"),
            )
            .args(["run", "--subject", "stroke-1", "--trajectory", "sine:50"])
            .args(["--json", "--seed", "2"])
            .args(extra),
    );
    let text = String::from_utf8(out.stdout).unwrap();
    serde_json::from_str(text.lines().last().unwrap()).unwrap()
}

/// Past the muscle's saturation (stroke-1: 500 µs, session maximum 600 µs) more pulse
/// width buys no force: the input climbs far below the maximum while the arm stays
/// short at the peak. The session must read that as a spent muscle and rest it.
#[test]
fn a_muscle_that_no_longer_answers_more_input_gets_a_longer_rest() {
    let adaptive = stroke_1_sine(&[]);
    let changes = adaptive["rest_changes"].as_array().unwrap();
    assert!(
        changes.iter().any(|c| c["reason"] == "unanswered"),
        "{adaptive}"
    );
    let r = rmse(&adaptive);
    let last = r[r.len() - 1];
    assert!(last <= 1.0, "final {last:.2}° {r:?}");
    let fixed = stroke_1_sine(&["--max-rest-s", "15"]);
    let rf = rmse(&fixed);
    assert!(
        rf[rf.len() - 1] > last + 0.5,
        "fixed rests {rf:?} vs lengthened {r:?}"
    );
}

#[test]
fn a_longest_rest_below_the_rest_is_refused() {
    let out = bin()
        .args(["run", "--rest-s", "20", "--max-rest-s", "10"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--max-rest-s 10"), "{err}");
}
