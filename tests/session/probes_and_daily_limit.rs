//! Unassisted probe trials (output off, the person follows the target alone) and the
//! daily stimulation limit counted from today's records.

use crate::common;
use common::{bin, run_ok, small_model};
use std::path::{Path, PathBuf};

fn records_in(root: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(root)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("summary.json").is_file())
        .collect();
    v.sort();
    v
}

fn summary(record: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(record.join("summary.json")).unwrap()).unwrap()
}

/// Every `pulse_width_us` of a record CSV, and its header.
fn widths(file: &Path) -> (String, Vec<f64>) {
    let mut r = csv::Reader::from_path(file).unwrap();
    let header = r.headers().unwrap().iter().collect::<Vec<_>>().join(",");
    let col = r
        .headers()
        .unwrap()
        .iter()
        .position(|h| h == "pulse_width_us")
        .unwrap();
    let w = r
        .records()
        .map(|row| row.unwrap()[col].parse().unwrap())
        .collect();
    (header, w)
}

fn probe_session(dir: &Path, fraction: f64) -> PathBuf {
    let subject = dir.join(format!("person-{fraction}.toml"));
    std::fs::write(
        &subject,
        format!("base = \"unimpaired-1\"\nname = \"p\"\nvoluntary_fraction = {fraction}\n"),
    )
    .unwrap();
    let records = dir.join(format!("records-{fraction}"));
    run_ok(
        bin()
            .args(["run", "--json", "--iterations", "1", "--probes", "both"])
            .args(["--calibrate", "never", "--trajectory", "bell:40"])
            .arg("--subject")
            .arg(&subject)
            .args(["--subject-id", "PROBE-1"])
            .arg("--model")
            .arg(small_model())
            .arg("--record")
            .arg(&records),
    );
    let recs = records_in(&records);
    assert_eq!(recs.len(), 1);
    recs[0].clone()
}

#[test]
fn probes_before_and_after_run_with_the_output_off_and_measure_the_persons_own_tracking() {
    let dir = tempfile::tempdir().unwrap();
    let passive = probe_session(dir.path(), 0.0);
    let active = probe_session(dir.path(), 0.8);
    let samples_header = widths(&passive.join("samples.csv")).0;
    let mut rmse = Vec::new();
    for rec in [&passive, &active] {
        for f in ["probe-before.csv", "probe-after.csv"] {
            let (header, w) = widths(&rec.join(f));
            assert_eq!(header, samples_header, "{f}: the trial files' columns");
            assert_eq!(w.len(), 2400, "{f}: a whole 24 s trial");
            assert!(w.iter().all(|x| *x == 0.0), "{f}: pulse width 0 throughout");
        }
        let s = summary(rec);
        let probes = s["probes"].as_array().unwrap();
        assert_eq!(probes.len(), 2, "{s}");
        assert_eq!(probes[0]["when"], "before");
        assert_eq!(probes[1]["when"], "after");
        assert_eq!(probes[1]["file"], "probe-after.csv");
        rmse.push(probes[0]["rmse_deg"].as_f64().unwrap());
    }
    // Without voluntary effort the arm stays put: the error is the target's own RMS
    // (bell:40 over 24 s, about 16°); 80 % of the torque it needs gets most of the way.
    assert!(rmse[0] > 12.0, "passive probe RMSE {}", rmse[0]);
    assert!(
        rmse[1] < 0.5 * rmse[0],
        "active {} vs passive {}",
        rmse[1],
        rmse[0]
    );

    // The history shows both probe errors of the session.
    let out = run_ok(
        bin()
            .arg("--records")
            .arg(dir.path().join("records-0.8"))
            .args(["records", "history", "PROBE-1", "--json"]),
    );
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    assert!((rows[0]["probe_before_rmse_deg"].as_f64().unwrap() - rmse[1]).abs() < 1e-9);
    assert!(rows[0]["probe_after_rmse_deg"].as_f64().is_some());
}

fn write_limited_profile(profiles: &Path, limit_s: f64) {
    let mut p = fes_ilc::profile::Profile::new_sim(
        "LIM-1",
        "unimpaired-1",
        fes_ilc::profile::ArmSide::Right,
    )
    .unwrap();
    p.stimulation.daily_limit_s = Some(limit_s);
    let store = fes_ilc::profile::ProfileStore::new(profiles);
    store.save(&p).unwrap();
}

fn limited_script(dir: &Path) -> PathBuf {
    let file = dir.join("day.toml");
    std::fs::write(
        &file,
        format!(
            "profile = \"LIM-1\"\n\
             [[step]]\nkind = \"zero\"\n\
             [[step]]\nkind = \"model\"\npath = {:?}\n\
             [[step]]\nkind = \"session\"\ntrajectory = \"bell:40\"\niterations = 4\n\
             trial_s = 24.0\nrest_s = 2.0\ncalibrate = \"never\"\n",
            small_model()
        ),
    )
    .unwrap();
    file
}

#[test]
fn the_daily_limit_stops_a_session_at_it_counts_that_session_and_refuses_the_next() {
    let dir = tempfile::tempdir().unwrap();
    let (profiles, records) = (dir.path().join("profiles"), dir.path().join("records"));
    std::fs::create_dir_all(&profiles).unwrap();
    write_limited_profile(&profiles, 25.0);
    let script = limited_script(dir.path());
    let script_run = || {
        bin()
            .arg("--profiles")
            .arg(&profiles)
            .arg("--records")
            .arg(&records)
            .arg("script")
            .arg(&script)
            .output()
            .unwrap()
    };
    // Four 24 s trials would stimulate for far more than 25 s: stopped at the limit.
    let first = script_run();
    assert!(!first.status.success());
    let err = String::from_utf8_lossy(&first.stderr);
    assert!(err.contains("daily stimulation limit reached"), "{err}");
    let recs = records_in(&records);
    assert_eq!(recs.len(), 1);
    let s = summary(&recs[0]);
    assert_eq!(s["status"], "stopped", "{s}");
    assert_eq!(s["stops"][0]["cause"]["cause"], "daily_limit", "{s}");
    let stim = s["dose"]["stimulation_s"].as_f64().unwrap();
    // At the limit, plus at most the ramp-down after it (0.3 s).
    assert!((25.0..=25.5).contains(&stim), "stimulated {stim} s");
    assert!(s["iterations_completed"].as_u64().unwrap() < 4);
    // The samples up to the stop are kept: the dose counted is the one they hold.
    let (_, w) = widths(&recs[0].join("samples.csv"));
    let on = w.iter().filter(|x| **x > 0.0).count() as f64 * 0.01;
    assert!((on - stim).abs() < 1e-6, "samples {on} s vs dose {stim} s");

    // Today's records now hold the limit: the next session is refused before anything
    // opens, and no record is written.
    let second = script_run();
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        err.contains("daily stimulation limit reached") && err.contains("of the 25 s allowed"),
        "{err}"
    );
    assert_eq!(records_in(&records).len(), 1, "no new record");

    // A higher limit lets a session run again on the same day, within what is left.
    write_limited_profile(&profiles, 30.0);
    let third = script_run();
    assert!(!third.status.success());
    let recs = records_in(&records);
    assert_eq!(recs.len(), 2);
    let stim2 = summary(&recs[1])["dose"]["stimulation_s"].as_f64().unwrap();
    assert!(
        (30.0 - stim - 0.01..=30.5 - stim).contains(&stim2),
        "second session {stim2} s after {stim} s"
    );
}
