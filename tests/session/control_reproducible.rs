//! A headless session is reproducible from its seed: the same JSON twice (timings aside).

use crate::common;
use common::{bin, run_ok, tiny_model};
use serde_json::Value;

/// The session's JSON lines without the wall-clock fields.
fn session(model: &std::path::Path, controller: &str, seed: &str) -> Vec<Value> {
    let out = run_ok(
        bin()
            .args(["run", "--json", "--iterations", "3", "--trial-s", "4"])
            .args([
                "--subject",
                "stroke-1",
                "--controller",
                controller,
                "--seed",
                seed,
            ])
            .arg("--model")
            .arg(model),
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            if let Some(o) = v.as_object_mut() {
                for k in ["seconds", "update_ms_max", "update_ms", "note"] {
                    o.remove(k);
                }
                // The calibration's fit time is wall clock too.
                if let Some(c) = o.get_mut("calibration").and_then(Value::as_object_mut) {
                    c.remove("fit_ms");
                }
            }
            v
        })
        .collect()
}

#[test]
fn session_is_reproducible_from_its_seed() {
    let dir = tempfile::tempdir().unwrap();
    let model = tiny_model(dir.path(), "unimpaired-1");
    for c in ["npoilc", "noilc"] {
        let a = session(&model, c, "7");
        let b = session(&model, c, "7");
        assert_eq!(a, b, "{c}: same seed, same session");
        assert_eq!(a.last().unwrap()["event"], "summary");
        let other = session(&model, c, "8");
        assert_ne!(
            a.last().unwrap()["mse_rad2"],
            other.last().unwrap()["mse_rad2"],
            "{c}: the seed matters"
        );
    }
}

#[test]
fn the_adapted_model_is_saved_and_starts_the_next_session() {
    use fes_ilc::model::HammersteinModel;
    let dir = tempfile::tempdir().unwrap();
    let model = tiny_model(dir.path(), "stroke-1");
    let adapted = dir.path().join("adapted.json");
    let records = dir.path().join("records");
    run_ok(
        bin()
            .args(["run", "--json", "--iterations", "2", "--trial-s", "4"])
            .args(["--subject", "stroke-1", "--controller", "noilc", "--model"])
            .arg(&model)
            .arg("--save-model")
            .arg(&adapted)
            .arg("--record")
            .arg(&records),
    );
    let before = HammersteinModel::load(&model).unwrap();
    let after = HammersteinModel::load(&adapted).unwrap();
    assert!(
        after.online_updates > before.online_updates,
        "the session updated it"
    );
    assert_ne!(after.content_hash(), before.content_hash());
    // The record keeps the same model, so nothing learned is lost with the file.
    let rec = fes_ilc::session::record::list_records(&records).unwrap();
    assert_eq!(rec.len(), 1);
    let kept = HammersteinModel::load(rec[0].join("model.json")).unwrap();
    assert_eq!(kept.content_hash(), after.content_hash());
    // And it loads as the model of the next session.
    run_ok(
        bin()
            .args(["run", "--json", "--iterations", "1", "--trial-s", "4"])
            .args(["--subject", "stroke-1", "--model"])
            .arg(&adapted),
    );
}
