//! `fes-ilc compare --json`: the summary has every controller × subject × trajectory case
//! with the per-case fields (small model, short trials, so it stays fast).

use crate::common;
use common::{bin, run_ok, tiny_model};
use serde_json::Value;

#[test]
fn compare_summary_has_all_60_cases() {
    let dir = tempfile::tempdir().unwrap();
    let model = tiny_model(dir.path(), "unimpaired-1");
    let out = run_ok(
        bin()
            .env("FES_ILC_MODELS", dir.path())
            .args([
                "compare",
                "--json",
                "--iterations",
                "3",
                "--trial-s",
                "4",
                "--model",
            ])
            .arg(&model),
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("every line is JSON"))
        .collect();
    let summary = lines.last().unwrap();
    assert_eq!(summary["event"], "summary");
    assert_eq!(lines.len(), 61, "60 progress lines + the summary");
    assert!(summary["default_controller"].is_string());
    let cases = summary["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 60);
    let mut seen = std::collections::BTreeSet::new();
    for c in cases {
        for k in ["controller", "subject", "trajectory"] {
            assert!(c[k].is_string(), "{k} in {c}");
        }
        for k in ["final_rmse_deg", "mean_rmse_deg", "best_rmse_deg"] {
            assert!(
                c[k].is_number() || !c["completed"].as_bool().unwrap(),
                "{k} in {c}"
            );
        }
        assert!(c.get("convergence_iteration").is_some(), "{c}");
        seen.insert((
            c["controller"].as_str().unwrap().to_string(),
            c["subject"].as_str().unwrap().to_string(),
            c["trajectory"].as_str().unwrap().to_string(),
        ));
    }
    assert_eq!(seen.len(), 60, "every case exactly once");
    for t in ["bell:50", "bell:35", "sine:50"] {
        assert!(seen.iter().any(|(_, _, tt)| tt == t));
    }
    assert!(summary["paper_5_healthy_humans"]["npoilc"]["final_rmse_deg"] == 4.87);
}
