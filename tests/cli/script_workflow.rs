//! `fes-ilc script`: the example scripts end to end on the simulated subject, and bad
//! scripts rejected with one line naming file, line and field before anything is written.

use fes_ilc::model::hammerstein::HammersteinModel;
use fes_ilc::profile::{Profile, Verdict};
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::common;
use common::*;

fn scripts_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/scripts")
}

fn script(profiles: &Path, records: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .arg("--profiles")
        .arg(profiles)
        .arg("--records")
        .arg(records)
        .arg("script")
        .args(args)
        .env("FES_ILC_MODELS", models_dir())
        .output()
        .unwrap()
}

fn json_lines(out: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}")))
        .collect()
}

#[test]
fn quick_sim_script_updates_the_profile_and_records_the_session() {
    let tmp = tempfile::tempdir().unwrap();
    let (profiles, records) = (tmp.path().join("profiles"), tmp.path().join("records"));
    let file = scripts_dir().join("quick-sim.toml");
    let out = script(&profiles, &records, &[file.to_str().unwrap(), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines = json_lines(&out);
    let summary = lines.last().unwrap();
    assert_eq!(summary["event"], "summary");
    assert_eq!(summary["completed"], true);
    assert_eq!(summary["steps_completed"], 4);
    let iterations: Vec<_> = lines.iter().filter(|l| l["event"] == "iteration").collect();
    assert_eq!(iterations.len(), 10);

    // The profile holds every result.
    let p = Profile::load(&profiles.join("SIM-U1.toml")).unwrap();
    let z = p.zero.as_ref().expect("zero offset stored");
    assert!(
        z.offset_deg.abs() < 30.0 && z.timestamp.ends_with('Z'),
        "{z:?}"
    );
    assert_eq!(p.electrode_checks.len(), 1);
    assert_eq!(p.electrode_checks[0].verdict, Verdict::Good);
    assert!(p.electrode_checks[0].threshold_us.is_some());
    let m = p.model.as_ref().expect("model reference");
    assert_eq!(
        HammersteinModel::load(&m.path).unwrap().content_hash(),
        m.sha256
    );
    let dir = PathBuf::from(&p.last_session.as_ref().unwrap().path);
    assert_eq!(summary["last_session"], dir.display().to_string());

    // The record: 10 × 2400 samples, metrics as recomputed from samples.csv.
    let rec = SessionRecord::load(&dir).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed);
    assert_eq!(rec.config.subject_id, "SIM-U1");
    assert_eq!(rec.config.profile.as_ref().unwrap().id, "SIM-U1");
    assert_eq!(rec.samples.len(), 10 * 2400);
    assert_eq!(rec.iterations.len(), 10);
    assert!(dir.join("report.svg").is_file());
    for row in &rec.iterations {
        let s: Vec<_> = rec
            .samples
            .iter()
            .filter(|s| s.iteration == row.iteration)
            .collect();
        assert_eq!(s.len(), 2400);
        assert!(s.iter().enumerate().all(|(i, s)| s.k == i + 1));
        let e: Vec<f64> = s
            .iter()
            .map(|s| (s.desired_deg - s.angle_deg).to_radians())
            .collect();
        let mse = e.iter().map(|e| e * e).sum::<f64>() / e.len() as f64;
        let max = e.iter().fold(0.0f64, |a, e| a.max(e.abs()));
        assert!(
            (mse - row.mse_rad2).abs() <= 1e-9 * row.mse_rad2.max(1e-12),
            "{mse} {row:?}"
        );
        assert!((mse.sqrt() - row.rmse_rad).abs() < 1e-9, "{row:?}");
        assert!(
            (mse.sqrt().to_degrees() - row.rmse_deg).abs() < 1e-7,
            "{row:?}"
        );
        assert!((max - row.max_abs_error_rad).abs() < 1e-9, "{row:?}");
        assert!(
            s.iter()
                .all(|s| s.pulse_width_us >= 0.0 && s.pulse_width_us <= 550.0)
        );
    }
    let final_rmse = summary["steps"][3]["final_rmse_deg"].as_f64().unwrap();
    assert_eq!(final_rmse, rec.iterations[9].rmse_deg);
    eprintln!(
        "quick-sim: offset {:.2}°, threshold {:?} µs, final RMSE {final_rmse:.2}°, {} samples",
        z.offset_deg,
        p.electrode_checks[0].threshold_us,
        rec.samples.len()
    );

    // A second run appends to the electrode-check history and keeps a backup.
    let out = script(&profiles, &records, &[file.to_str().unwrap(), "--json"]);
    assert!(out.status.success());
    let p2 = Profile::load(&profiles.join("SIM-U1.toml")).unwrap();
    assert_eq!(p2.electrode_checks.len(), 2);
    assert_ne!(p2.last_session, p.last_session);
    assert!(profiles.join("SIM-U1.toml.bak").is_file());
}

#[test]
fn example_scripts_check() {
    let tmp = tempfile::tempdir().unwrap();
    let mut n = 0;
    for e in std::fs::read_dir(scripts_dir()).unwrap() {
        let path = e.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("toml") {
            continue;
        }
        let out = script(
            &tmp.path().join("p"),
            &tmp.path().join("r"),
            &[path.to_str().unwrap(), "--check"],
        );
        assert!(
            out.status.success(),
            "{}: {}",
            path.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        n += 1;
    }
    assert!(n >= 2);
    assert!(!tmp.path().join("p").exists() && !tmp.path().join("r").exists());
}

/// Every entry: (script text, expected line, field, part of the message).
const BAD: &[(&str, usize, &str, &str)] = &[
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"zero\"\n[[step]]\nkind = \"session\"\ncontroller = \"magic\"\n",
        6,
        "controller",
        "unknown controller 'magic'",
    ),
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"zeroing\"\n",
        3,
        "kind",
        "unknown step kind 'zeroing'",
    ),
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"zero\"\n\n[[step]]\nkind = \"session\"\nitertions = 5\n",
        7,
        "itertions",
        "unknown field",
    ),
    (
        "profile = \"SIM-U1\"\nprofle = 3\n[[step]]\nkind = \"zero\"\n",
        2,
        "profle",
        "unknown field",
    ),
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"zero\"\nsignals = 60\n",
        4,
        "signals",
        "does not apply to a 'zero' step",
    ),
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"session\"\ntrajectory = \"wobble:3\"\n",
        4,
        "trajectory",
        "",
    ),
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"session\"\niterations = 0\n",
        4,
        "iterations",
        "0 is outside 1–100",
    ),
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"session\"\nrest_s = 20.0\nmax_rest_s = 10.0\n",
        5,
        "max_rest_s",
        "must not be below rest_s",
    ),
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"model\"\npath = \"no-such-model.json\"\n",
        4,
        "path",
        "not found",
    ),
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"model\"\n",
        3,
        "path",
        "needs path",
    ),
    (
        "profile = \"NEW-1\"\n[[step]]\nkind = \"zero\"\n",
        1,
        "profile",
        "not found",
    ),
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"session\"\ncontroller = \"pdilc\"\n",
        3,
        "kind",
        "needs a model",
    ),
    (
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"zero\"\n[[step]]\nkind = \"model\"\nsignals = 60\n[[step]]\nkind = \"session\"\ntrajectory = \"bell:150\"\n",
        9,
        "trajectory",
        "above the profile's range_of_motion",
    ),
    (
        // A csv trajectory is checked against the range of motion like a bell.
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"zero\"\n[[step]]\nkind = \"model\"\nsignals = 60\n[[step]]\nkind = \"session\"\ntrajectory = \"csv:tests/fixtures/beyond-rom.csv\"\n",
        9,
        "trajectory",
        "reaches 130°, above the profile's range_of_motion.max_deg (120°)",
    ),
    (
        // A longest rest below the profile's rest used to become the rest silently.
        "profile = \"SIM-U1\"\n[[step]]\nkind = \"zero\"\n[[step]]\nkind = \"model\"\nsignals = 60\n[[step]]\nkind = \"session\"\nmax_rest_s = 1\n",
        9,
        "max_rest_s",
        "1 must be from rest_s (15 s, the profile's) to 3600 s",
    ),
];

#[test]
fn bad_scripts_fail_with_one_line_and_touch_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let profiles = tmp.path().join("profiles");
    let records = tmp.path().join("records");
    std::fs::create_dir_all(&profiles).unwrap();
    let example =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("profiles/unimpaired-1.toml");
    std::fs::copy(&example, profiles.join("SIM-U1.toml")).unwrap();
    let before = std::fs::read(profiles.join("SIM-U1.toml")).unwrap();
    for (i, (text, line, field, msg)) in BAD.iter().enumerate() {
        let file = tmp.path().join(format!("bad{i}.toml"));
        std::fs::write(&file, text).unwrap();
        let out = script(&profiles, &records, &[file.to_str().unwrap(), "--json"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{i}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{i}: {err}");
        let want = format!("{}:{line}: field '{field}': ", file.display());
        assert!(err.contains(&want), "{i}: want {want:?} in {err}");
        assert!(err.contains(msg), "{i}: want {msg:?} in {err}");
        assert!(out.stdout.is_empty(), "{i}");
        assert_eq!(std::fs::read(profiles.join("SIM-U1.toml")).unwrap(), before);
        assert_eq!(std::fs::read_dir(&profiles).unwrap().count(), 1, "{i}");
        assert!(!records.exists(), "{i}");
    }
}

#[test]
fn a_failing_step_keeps_earlier_results_and_exits_non_zero() {
    // An electrode check capped at 20 µs finds no response: the zero offset measured
    // before it is saved, the check is recorded, the session never starts.
    let tmp = tempfile::tempdir().unwrap();
    let (profiles, records) = (tmp.path().join("profiles"), tmp.path().join("records"));
    let file = tmp.path().join("cap.toml");
    std::fs::write(
        &file,
        "profile = \"SIM-U2\"\nsubject = \"unimpaired-2\"\n[[step]]\nkind = \"zero\"\n\
         [[step]]\nkind = \"electrode_check\"\ncap_us = 20\n[[step]]\nkind = \"model\"\n\
         signals = 60\nsubjects = [\"unimpaired-1\"]\n[[step]]\nkind = \"session\"\n",
    )
    .unwrap();
    let out = script(&profiles, &records, &[file.to_str().unwrap(), "--json"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains(":6: step 2 (electrode_check)"), "{err}");
    assert!(err.contains("no response"), "{err}");
    let summary = json_lines(&out).pop().unwrap();
    assert_eq!(summary["completed"], false);
    assert_eq!(summary["steps_completed"], 1);
    let p = Profile::load(&profiles.join("SIM-U2.toml")).unwrap();
    assert!(p.zero.is_some());
    assert_eq!(p.electrode_checks.len(), 1);
    assert_eq!(p.electrode_checks[0].verdict, Verdict::NoResponse);
    assert!(p.model.is_none() && p.last_session.is_none());
    assert!(!records.exists());
}
