//! Fatigue made visible: the stroke-1 sine session, whose input
//! climbs to the maximum pulse width while the arm falls short, reports it once — in
//! `run --json`, in the text output and in the record's summary — and a well-tracked
//! session (unimpaired-1 bell:50) or the same arm without fatigue does not.

use crate::common;
use common::{bin, only_record, run_ok};
use serde_json::Value;
use std::path::PathBuf;
use tempfile::TempDir;

/// Full-size models, pretrained once per subject and kept between test runs.
fn models() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("models-fatigue")
}

fn run_json(subject: &str, trajectory: &str, extra: &[&str]) -> (Vec<Value>, TempDir) {
    let records = tempfile::tempdir().unwrap();
    let out = run_ok(
        bin()
            .args([
                "run",
                "--json",
                "--subject",
                subject,
                "--trajectory",
                trajectory,
            ])
            .arg("--models")
            .arg(models())
            .arg("--record")
            .arg(records.path())
            .args(extra),
    );
    let lines = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    (lines, records)
}

fn summary_json(records: &TempDir) -> Value {
    let dir = only_record(records.path());
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn a_fatiguing_session_says_so_once_with_advice_in_json_and_the_record() {
    // stroke-1 on a 65° sine tires faster than longer rests can answer (at 50° the
    // lengthened rests let it recover and end at 0.6°: nothing to suspect there).
    let (lines, records) = run_json("stroke-1", "sine:65", &[]);
    let found: Vec<&Value> = lines
        .iter()
        .filter(|l| l["event"] == "fatigue_suspected")
        .collect();
    assert_eq!(found.len(), 1, "{lines:?}");
    let f = found[0];
    let it = f["iteration"].as_u64().unwrap();
    assert!((2..=10).contains(&it), "{f}");
    assert!(
        f["message"].as_str().unwrap().contains("fatigue suspected"),
        "{f}"
    );
    // The session lengthens its own rests (up to 3 × 15 s): the advice says so rather
    // than telling the operator to do what is already being done.
    let advice = f["advice"].as_str().unwrap();
    assert!(
        advice.contains("lengthens its rests itself (up to 45 s)")
            && !advice.contains("rest longer"),
        "{f}"
    );
    assert_eq!(f["longest_rest_s"], 45.0, "{f}");
    assert_eq!(f["max_pw_us"], 600.0, "{f}");
    // Reported after its trial's iteration line.
    let pos = |p: &dyn Fn(&Value) -> bool| lines.iter().position(p).unwrap();
    assert!(
        pos(&|l| l["event"] == "fatigue_suspected")
            > pos(&|l| l["event"] == "iteration" && l["iteration"] == it)
    );
    let summary = lines.last().unwrap();
    assert_eq!(summary["fatigue"]["iteration"], it, "{summary}");
    let rec = summary_json(&records);
    assert_eq!(rec["fatigue"]["iteration"], it, "{rec}");
    assert_eq!(rec["fatigue"]["advice"], f["advice"], "{rec}");
}

#[test]
fn with_fixed_rests_the_advice_is_to_rest_longer() {
    let (lines, _records) = run_json("stroke-1", "sine:50", &["--max-rest-s", "15"]);
    let f = lines
        .iter()
        .find(|l| l["event"] == "fatigue_suspected")
        .unwrap_or_else(|| panic!("{lines:?}"));
    assert!(
        f["advice"].as_str().unwrap().starts_with("rest longer"),
        "{f}"
    );
    assert!(f.get("longest_rest_s").is_none(), "{f}");
}

#[test]
fn a_well_tracked_session_and_an_arm_without_fatigue_report_none() {
    for (subject, trajectory, extra) in [
        ("unimpaired-1", "bell:50", &[][..]),
        ("stroke-1", "sine:50", &["--no-fatigue"][..]),
    ] {
        let (lines, records) = run_json(subject, trajectory, extra);
        assert!(
            !lines.iter().any(|l| l["event"] == "fatigue_suspected"),
            "{subject} {trajectory} {extra:?}: {lines:?}"
        );
        assert!(lines.last().unwrap()["fatigue"].is_null());
        assert!(summary_json(&records).get("fatigue").is_none());
    }
}

#[test]
fn the_text_output_prints_the_finding_and_its_advice() {
    let out = run_ok(
        bin()
            .args(["run", "--subject", "stroke-1", "--trajectory", "sine:50"])
            .args(["--max-rest-s", "15"])
            .arg("--models")
            .arg(models()),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let n = text.matches("fatigue suspected after trial").count();
    // Once where it happened, once in the closing lines.
    assert_eq!(n, 2, "{text}");
    assert!(text.contains("or stop for today"), "{text}");
}
