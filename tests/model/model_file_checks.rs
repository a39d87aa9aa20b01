//! A model file is checked field by field on load (docs/FORMATS.md, "Models"): an
//! edited or damaged file is refused with the file and the field named, never loaded
//! to panic or stimulate with nonsense later.

use fes_ilc::model::hammerstein::{HammersteinModel, Provenance};
use fes_ilc::model::{Lad, Mlp, PolyIrc};
use serde_json::{Value, json};
use std::path::Path;

fn model() -> HammersteinModel {
    let nn1 = Mlp::new(4, 6, (0.0, 500.0), (0.3, 0.2), 1);
    let nn2 = Mlp::new(4, 6, (0.0, 1.0), (200.0, 100.0), 2);
    let prov = Provenance {
        config: json!({}),
        seed: 1,
        subjects: vec!["unimpaired-1".into()],
        crate_version: "test".into(),
        e_mse_rad2: 1e-3,
        poly_e_mse_rad2: 1e-2,
        recursions: 1,
        poly_recursions: 1,
    };
    HammersteinModel::from_parts(
        Lad::critically_damped(0.97),
        nn1,
        nn2,
        PolyIrc::linear(0.002, 500.0),
        Lad::critically_damped(0.97),
        0.01,
        500.0,
        prov,
    )
}

/// Save the good model, apply `edit` to its JSON, write it back and load it.
fn load_edited(dir: &Path, edit: impl FnOnce(&mut Value)) -> Result<HammersteinModel, String> {
    let p = dir.join("m.json");
    model().save(&p).unwrap();
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    HammersteinModel::load(&p).map_err(|e| e.to_string())
}

fn refused(edit: impl FnOnce(&mut Value), field: &str) {
    let dir = tempfile::tempdir().unwrap();
    let err = load_edited(dir.path(), edit).expect_err("an invalid model file was loaded");
    assert!(err.contains("m.json"), "the file is not named: {err}");
    assert!(err.contains(field), "the field {field} is not named: {err}");
}

#[test]
fn the_unedited_model_loads() {
    let dir = tempfile::tempdir().unwrap();
    let m = load_edited(dir.path(), |_| {}).unwrap();
    assert_eq!(m, model());
}

#[test]
fn negative_or_oversized_u_max_is_refused() {
    refused(|v| v["u_max_us"] = json!(-1.0), "u_max_us");
    refused(|v| v["u_max_us"] = json!(0.0), "u_max_us");
    refused(|v| v["u_max_us"] = json!(1e300), "u_max_us = 1e300");
}

#[test]
fn a_sample_period_other_than_the_plants_is_refused() {
    refused(|v| v["ts_s"] = json!(0.0), "ts_s");
    refused(|v| v["ts_s"] = json!(0.02), "ts_s = 0.02");
}

#[test]
fn unknown_fields_are_refused() {
    refused(|v| v["extra"] = json!(3), "extra");
    refused(|v| v["lad"]["c"] = json!([1.0]), "`c`");
    refused(|v| v["nn1"]["bias"] = json!(0.0), "bias");
    refused(|v| v["provenance"]["note"] = json!("x"), "note");
}

#[test]
fn an_unstable_lad_is_refused() {
    // Double pole at z = 1.05: outside the unit circle.
    refused(|v| v["lad"]["a"] = json!([-2.1, 1.1025]), "lad is unstable");
    refused(
        |v| v["poly_lad"]["a"] = json!([-2.0, 1.0]),
        "poly_lad is unstable",
    );
}

#[test]
fn bad_network_and_polynomial_fields_are_refused() {
    refused(|v| v["nn1"]["in_scale"] = json!(0.0), "nn1.in_scale");
    refused(|v| v["nn2"]["n_in"] = json!(3), "nn2.n_in");
    refused(|v| v["poly"]["u_scale"] = json!(-5.0), "poly.u_scale");
    refused(
        |v| {
            v["poly"]["coef"]
                .as_array_mut()
                .unwrap()
                .pop()
                .map(|_| ())
                .unwrap()
        },
        "poly.coef",
    );
    // JSON has no NaN; an overflowing literal is how a non-finite weight arrives.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.json");
    model().save(&p).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    let mut v: Value = serde_json::from_str(&text).unwrap();
    let w = v["nn1"]["params"][0].as_f64().unwrap();
    v["nn1"]["params"][0] = json!(w);
    let edited = serde_json::to_string_pretty(&v)
        .unwrap()
        .replacen(&format!("{w}"), "1e999", 1);
    std::fs::write(&p, edited).unwrap();
    let err = HammersteinModel::load(&p).unwrap_err().to_string();
    assert!(err.contains("m.json"), "{err}");
}

#[test]
fn a_model_changed_after_saving_fails_its_hash() {
    let dir = tempfile::tempdir().unwrap();
    let err = load_edited(dir.path(), |v| {
        let w = v["nn1"]["params"][0].as_f64().unwrap();
        v["nn1"]["params"][0] = json!(w + 1e-6);
    })
    .expect_err("an edited model file was loaded");
    assert!(err.contains("m.json") && err.contains("sha256"), "{err}");
    assert!(err.contains("changed after it was saved"), "{err}");
}

#[test]
fn the_saved_hash_is_the_content_hash_and_files_without_one_still_load() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.json");
    let m = model();
    m.save(&p).unwrap();
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    assert_eq!(v["sha256"], json!(m.content_hash()));
    // Files saved before the field existed: loaded, nothing to compare.
    let loaded = load_edited(dir.path(), |v| {
        v.as_object_mut().unwrap().remove("sha256");
    })
    .unwrap();
    assert_eq!(loaded.content_hash(), m.content_hash());
}
