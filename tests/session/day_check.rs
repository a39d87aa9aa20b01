//! The new-day check through `run`: a person calibrated on day 1 comes back with the
//! electrodes placed anew. With the arm as it was, the saved model is reused; with a
//! large shift of threshold and gain (the subject file's `[day_change]`), the session
//! calibrates again before trial 1. The decision and its numbers are in the JSON
//! output, in `summary.json` and in `records history`.

use crate::common;
use common::{bin, run_ok, small_model};
use std::path::{Path, PathBuf};

/// The shipped heavy-stiff arm, with the day's change appended.
fn subject(dir: &Path, name: &str, day_change: &str) -> PathBuf {
    let base = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/subjects/heavy-stiff.toml"
    ))
    .unwrap();
    let path = dir.join(name);
    std::fs::write(&path, format!("{base}\n{day_change}")).unwrap();
    path
}

fn run(dir: &Path, subject: &Path, model: &Path, extra: &[&str]) -> serde_json::Value {
    run_lines(dir, subject, model, extra).pop().unwrap()
}

/// Every JSON line of a run (the last is its summary).
fn run_lines(dir: &Path, subject: &Path, model: &Path, extra: &[&str]) -> Vec<serde_json::Value> {
    let out = run_ok(
        bin()
            .env("FES_ILC_MODELS", dir)
            .arg("--records")
            .arg(dir.join("records"))
            .args(["run", "--json", "--seed", "2", "--subject-id", "P-day"])
            .arg("--subject")
            .arg(subject)
            .arg("--model")
            .arg(model)
            .arg("--record")
            .arg(dir.join("records"))
            .args(extra),
    );
    let text = String::from_utf8(out.stdout).unwrap();
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn summary(v: &serde_json::Value) -> serde_json::Value {
    let dir = PathBuf::from(v["record"].as_str().unwrap());
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn a_new_day_reuses_an_unchanged_arm_and_recalibrates_after_a_large_shift() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let saved = dir.join("person.json");
    let day1 = subject(dir, "day1.toml", "");
    let first = run(
        dir,
        &day1,
        &small_model(),
        &["--iterations", "3", "--save-model", saved.to_str().unwrap()],
    );
    assert!(
        first["calibration"].is_object(),
        "day 1 calibrates: {first}"
    );
    assert!(
        first["day_check"].is_null(),
        "no check before a calibration"
    );

    // Day 2, the arm as it was: the check runs, and the saved model is used as it is.
    // (All of it runs today: `always` stands in for the electrodes placed anew.)
    let same = run(
        dir,
        &day1,
        &saved,
        &["--iterations", "1", "--day-check", "always"],
    );
    let c = &same["day_check"];
    assert_eq!(c["decision"], "reuse", "{c}");
    assert!(same["calibration"].is_null(), "{same}");
    let shift = c["threshold_shift"].as_f64().unwrap();
    assert!(shift.abs() <= 0.04, "{c}");
    let s = summary(&same);
    assert_eq!(s["day_check"]["decision"], "reuse");
    assert_eq!(s["model"], "reused");
    // The check stimulated (its samples are in day_check.csv) and counts in the dose.
    let rec = PathBuf::from(same["record"].as_str().unwrap());
    let check_rows = std::fs::read_to_string(rec.join("day_check.csv"))
        .unwrap()
        .lines()
        .count();
    assert!(check_rows > 300, "{check_rows} check samples");
    assert!(!rec.join("calibration.csv").exists());
    assert!(c["stimulation_s"].as_f64().unwrap() > 2.0, "{c}");

    // Day 3: the electrodes 20 % higher in threshold and 25 % weaker.
    let moved = subject(
        dir,
        "day3.toml",
        "[day_change]\nthreshold_shift = 0.20\ngain_shift = -0.25\n",
    );
    let lines = run_lines(
        dir,
        &moved,
        &saved,
        &["--iterations", "1", "--day-check", "always"],
    );
    // Before trial 1 the run says what stimulates: the check's ramp (not called a
    // calibration), its decision, then the calibration it asked for.
    let at = |event: &str, stage: Option<&str>| {
        lines
            .iter()
            .position(|v| v["event"] == event && stage.is_none_or(|s| v["stage"] == s))
            .unwrap_or_else(|| panic!("no {event} {stage:?} line"))
    };
    let check = at("day_check", Some("started"));
    let decided = at("day_checked", None);
    let calibration = at("calibration", Some("started"));
    assert!(
        check < decided && decided < calibration && calibration < at("iteration", None),
        "{lines:?}"
    );
    let far = lines.last().unwrap().clone();
    let c = &far["day_check"];
    assert_eq!(c["decision"], "recalibrate", "{c}");
    assert!(
        c["measured_threshold_us"].as_f64().unwrap()
            > 1.12 * c["predicted_threshold_us"].as_f64().unwrap(),
        "{c}"
    );
    assert!(far["calibration"].is_object(), "calibrated again: {far}");
    let s = summary(&far);
    assert_eq!(s["day_check"]["decision"], "recalibrate");
    assert_eq!(s["model"], "calibrated");

    // The history shows each session's check.
    let out = run_ok(
        bin()
            .arg("--records")
            .arg(dir.join("records"))
            .args(["records", "history", "P-day", "--json"]),
    );
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let decisions: Vec<&serde_json::Value> =
        rows.iter().map(|r| &r["day_check"]["decision"]).collect();
    assert_eq!(
        decisions,
        [
            &serde_json::json!("recalibrate"),
            &serde_json::json!("reuse"),
            &serde_json::Value::Null
        ]
    );
    let text = String::from_utf8(
        run_ok(
            bin()
                .arg("--records")
                .arg(dir.join("records"))
                .args(["records", "history", "P-day"]),
        )
        .stdout,
    )
    .unwrap();
    assert!(text.contains("recalibrate +"), "{text}");
}

#[test]
fn a_subject_files_day_change_moves_threshold_and_gain() {
    let p = |extra: &str| {
        fes_ilc::plant::SubjectParams::parse(&format!("base = \"stroke-1\"\n{extra}"), "x.toml")
            .unwrap()
    };
    let base = p("");
    let moved = p("[day_change]\nthreshold_shift = 0.2\ngain_shift = -0.25\n");
    assert!((moved.u_dead_us - 1.2 * base.u_dead_us).abs() < 1e-9);
    assert!((moved.u_sat_us - 1.2 * base.u_sat_us).abs() < 1e-9);
    assert!((moved.c1_nm - 0.75 * base.c1_nm).abs() < 1e-9);
    // A seed draws the day within ±20 % / ±25 %, the same each time.
    let a = p("[day_change]\nseed = 4\n");
    assert_eq!(a, p("[day_change]\nseed = 4\n"));
    assert_ne!(a, p("[day_change]\nseed = 5\n"));
    let r = a.u_dead_us / base.u_dead_us - 1.0;
    assert!(r.abs() <= 0.2 + 1e-12 && r != 0.0, "{r}");
    let e = fes_ilc::plant::SubjectParams::parse(
        "base = \"stroke-1\"\n[day_change]\nthreshold = 2.0\n",
        "x.toml",
    )
    .unwrap_err();
    assert!(e.to_string().contains("day_change.threshold"), "{e}");
}

/// The shipped stroke arm with voluntary effort (a simulation assumption, docs/SUBJECT.md):
/// shown the target, the person adds a share of the torque the movement needs.
fn helping(dir: &Path, name: &str, day_change: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(
        &path,
        format!(
            "base = \"stroke-1\"\nname = \"helping\"\nvoluntary_fraction = 0.4\nvoluntary_delay_s = 0.1\n{day_change}"
        ),
    )
    .unwrap();
    path
}

#[test]
fn a_model_adapted_while_the_person_helped_is_checked_against_the_passive_arm() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let saved = dir.join("person.json");
    let arm = helping(dir, "arm.toml", "");
    let first = run(
        dir,
        &arm,
        &small_model(),
        &["--iterations", "4", "--save-model", saved.to_str().unwrap()],
    );
    assert!(first["calibration"].is_object(), "{first}");
    // The saved model keeps the calibration's passive networks beside the adapted ones.
    let m = fes_ilc::model::HammersteinModel::load(&saved).unwrap();
    let r = m.passive.as_ref().expect("a passive reference");
    assert_eq!(r.source, fes_ilc::model::ReferenceSource::Calibrated);
    let u: Vec<f64> = (0..1500).map(|k| (k as f64 * 0.25).min(300.0)).collect();
    let (adapted, passive) = (m.predict(&u), m.passive_model().predict(&u));
    let gap = adapted
        .iter()
        .zip(&passive)
        .map(|(a, p)| (a - p).abs())
        .fold(0.0, f64::max)
        .to_degrees();
    assert!(
        gap > 2.0,
        "the trials' updates learnt the helped arm ({gap:.1}°)"
    );

    // The next day, electrodes where they were: the check's ramp (no target shown)
    // meets the passive arm the reference predicts, so the model is not thrown away.
    let next = run(
        dir,
        &arm,
        &saved,
        &["--iterations", "1", "--day-check", "always"],
    );
    let c = &next["day_check"];
    assert_ne!(c["decision"], "recalibrate", "{c}");
    assert!(next["calibration"].is_null(), "{next}");
    for f in ["threshold_shift", "gain_shift"] {
        let v = c[f].as_f64().unwrap();
        assert!(v.abs() <= 0.10, "{f} {v}: {c}");
    }
    assert_eq!(c["reference_source"], "calibrated", "{c}");

    // A real shift is still found on the same model: 20 % higher, 25 % weaker.
    let moved = helping(
        dir,
        "moved.toml",
        "[day_change]\nthreshold_shift = 0.20\ngain_shift = -0.25\n",
    );
    let far = run(
        dir,
        &moved,
        &saved,
        &[
            "--iterations",
            "1",
            "--day-check",
            "always",
            "--unreachable",
            "scale",
        ],
    );
    assert_eq!(far["day_check"]["decision"], "recalibrate", "{far}");
}

#[test]
fn a_second_session_the_same_day_skips_the_check_unless_asked() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let saved = dir.join("person.json");
    let arm = subject(dir, "arm.toml", "");
    run(
        dir,
        &arm,
        &small_model(),
        &["--iterations", "2", "--save-model", saved.to_str().unwrap()],
    );
    // Calibrated earlier today: the electrodes were not moved, nothing is ramped.
    let lines = run_lines(
        dir,
        &arm,
        &saved,
        &["--iterations", "1", "--save-model", saved.to_str().unwrap()],
    );
    assert!(
        !lines
            .iter()
            .any(|v| v["event"] == "day_check" && v["stage"] == "started"),
        "{lines:?}"
    );
    let line = lines
        .iter()
        .find(|v| v["event"] == "day_checked")
        .expect("the decision is shown");
    let message = line["message"].as_str().unwrap();
    assert!(
        message.contains("model calibrated today at") && message.contains("electrodes not moved"),
        "{message}"
    );
    let out = lines.last().unwrap();
    assert_eq!(out["day_check"]["decision"], "same_day", "{out}");
    assert!(out["calibration"].is_null(), "{out}");
    let rec = PathBuf::from(out["record"].as_str().unwrap());
    assert!(!rec.join("day_check.csv").exists());
    let s = summary(out);
    assert_eq!(s["day_check"]["decision"], "same_day");
    assert_eq!(s["model"], "reused");

    // The operator moved the electrodes: asked for, the check runs …
    let forced = run(
        dir,
        &arm,
        &saved,
        &[
            "--iterations",
            "1",
            "--day-check",
            "always",
            "--save-model",
            saved.to_str().unwrap(),
        ],
    );
    let c = &forced["day_check"];
    assert!(c["samples"].as_u64().unwrap() > 300, "{c}");
    assert_ne!(c["decision"], "same_day");
    // … and a session after it is skipped again, as checked.
    let after = run(dir, &arm, &saved, &["--iterations", "1"]);
    let c = &after["day_check"];
    assert_eq!(c["decision"], "same_day", "{c}");
    assert!(c["reason"].as_str().unwrap().contains("today at"), "{c}");
    // The history says so too.
    let text = String::from_utf8(
        run_ok(
            bin()
                .arg("--records")
                .arg(dir.join("records"))
                .args(["records", "history", "P-day"]),
        )
        .stdout,
    )
    .unwrap();
    assert!(text.contains("same day"), "{text}");
}

/// The built-in stroke arm (fatigue on: the calibration's 20–40 s of stimulation tire
/// it), with the day's change appended.
fn tiring(dir: &Path, name: &str, day_change: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(
        &path,
        format!("base = \"stroke-1\"\nname = \"tiring\"\n{day_change}"),
    )
    .unwrap();
    path
}

fn shifts(c: &serde_json::Value) -> (f64, f64) {
    (
        c["threshold_shift"].as_f64().unwrap(),
        c["gain_shift"].as_f64().unwrap(),
    )
}

#[test]
fn the_check_measures_the_rested_arm_against_a_rested_reference() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (saved, again) = (dir.join("person.json"), dir.join("again.json"));
    let with = |a: &[&str], b: &[&str]| -> Vec<String> {
        a.iter().chain(b).map(|s| s.to_string()).collect()
    };
    let scale = ["--unreachable", "scale", "--day-check", "always"];
    let run = |subject: &Path, model: &Path, extra: Vec<String>| {
        let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
        run(dir, subject, model, &extra)
    };
    let day1 = tiring(dir, "day1.toml", "");
    let first = run(
        &day1,
        &small_model(),
        with(
            &["--iterations", "1", "--save-model", saved.to_str().unwrap()],
            &scale[..2],
        ),
    );
    assert!(first["calibration"].is_object(), "{first}");

    // The next day, the electrodes where they were: next to no change is read (the
    // ramp's noise and the model's dynamics leave a few per cent).
    let same = run(&day1, &saved, with(&["--iterations", "1"], &scale));
    let c = &same["day_check"];
    let (t, g) = shifts(c);
    assert_ne!(c["decision"], "recalibrate", "{c}");
    assert!(
        t.abs() <= 0.05 && g.abs() <= 0.08,
        "unchanged arm read {t:+.3} / {g:+.3}: {c}"
    );

    // Moved far: calibrated again, after the check's ramp has tired the arm. The day
    // after, on the same placement, that calibration's reference reads no change.
    let moved = tiring(
        dir,
        "moved.toml",
        "[day_change]\nthreshold_shift = 0.175\ngain_shift = -0.24\n",
    );
    let far = run(
        &moved,
        &saved,
        with(
            &["--iterations", "1", "--save-model", again.to_str().unwrap()],
            &scale,
        ),
    );
    assert_eq!(far["day_check"]["decision"], "recalibrate", "{far}");
    let next = run(&moved, &again, with(&["--iterations", "1"], &scale));
    let c = &next["day_check"];
    let (t, g) = shifts(c);
    assert_eq!(c["decision"], "reuse", "{c}");
    assert!(
        t.abs() <= 0.03 && g.abs() <= 0.05,
        "after a recalibration: {t:+.3} / {g:+.3}: {c}"
    );
}

#[test]
fn a_reuse_decided_before_a_stop_is_kept_with_the_model() {
    use clap::Parser;
    use fes_ilc::session::{EmergencyStop, SessionEvent, StopCause};
    use fes_ilc::workflow::WorkflowEvent;
    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        run: fes_ilc::headless::run::RunArgs,
    }
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let saved = dir.join("person.json");
    let arm = subject(dir, "arm.toml", "");
    run(
        dir,
        &arm,
        &small_model(),
        &["--iterations", "1", "--save-model", saved.to_str().unwrap()],
    );
    let model = fes_ilc::model::HammersteinModel::load(&saved).unwrap();
    let calibrated_at = model.passive.as_ref().unwrap().at.clone();
    // The check decides; the operator stops in the rest before trial 1.
    let records = dir.join("stopped");
    let w = Wrap::parse_from([
        "x",
        "--subject",
        arm.to_str().unwrap(),
        "--day-check",
        "always",
        "--iterations",
        "2",
        "--seed",
        "2",
        "--record",
        records.to_str().unwrap(),
    ]);
    let params = fes_ilc::plant::SubjectParams::resolve(arm.to_str().unwrap()).unwrap();
    let estop = EmergencyStop::new();
    let stopper = estop.clone();
    let done = fes_ilc::headless::run::run_session_with(
        &w.run,
        &params,
        &model,
        &w.run.gains(),
        &mut move |ev| {
            if let WorkflowEvent::Session(SessionEvent::DayChecked { .. }) = ev {
                stopper.trigger(StopCause::Operator);
            }
        },
        &estop,
    )
    .unwrap();
    assert!(done.outcome.iterations.is_empty(), "stopped before trial 1");
    let c = done
        .outcome
        .day_check
        .as_ref()
        .expect("the decision is kept");
    assert_eq!(
        c.decision,
        fes_ilc::session::day_check::DayDecision::Reuse,
        "{c:?}"
    );
    assert!(done.adapted, "the confirmed model is kept");
    // The record's model carries the reference as checked, stamped at the check: a
    // later session today is not checked again.
    let kept = fes_ilc::model::HammersteinModel::load(
        done.record_dir.as_ref().unwrap().join("model.json"),
    )
    .unwrap();
    let r = kept.passive.as_ref().unwrap();
    assert_eq!(r.source, fes_ilc::model::ReferenceSource::Checked);
    assert!(r.at >= calibrated_at, "{} vs {calibrated_at}", r.at);
    let s = summary(&serde_json::json!({"record": done.record_dir.unwrap()}));
    assert_eq!(s["day_check"]["decision"], "reuse", "{s}");
}
