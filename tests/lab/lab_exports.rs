//! What a lab's pipeline loads as it is: one profile's three sessions as a BIDS motion
//! dataset that the official validator accepts, and a MATLAB file that
//! `scipy.io.loadmat` reads with the values of the record's CSV files.

use fes_ilc::session::record::{SessionRecord, list_records};
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common;
use crate::common::lab_tools;
use common::*;

/// One short simulated session (2 trials of 1 s) recorded under `records`.
fn session(records: &Path, seed: &str, extra: &[&str]) {
    run_ok(
        bin()
            .args(["run", "--subject", "stroke-1", "--iterations", "2"])
            .args(["--trial-s", "1", "--rest-s", "0", "--seed", seed])
            .arg("--model")
            .arg(small_model())
            .arg("--record")
            .arg(records)
            .args(extra),
    );
}

fn records_with_ids(records: &Path) -> Vec<(String, PathBuf)> {
    list_records(records)
        .unwrap()
        .into_iter()
        .map(|d| (SessionRecord::load(&d).unwrap().config.subject_id, d))
        .collect()
}

fn read_tsv(p: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .map(|l| l.split('\t').map(str::to_string).collect())
        .collect()
}

/// Three sessions of one profile exported as one BIDS dataset, checked file by file;
/// returns the folder and the dataset in it.
fn bids_dataset_of_three_sessions() -> (tempfile::TempDir, std::path::PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let records = tmp.path().join("records");
    for seed in ["1", "2", "3"] {
        session(&records, seed, &[]);
    }
    // Another subject's session, which `--profile` leaves out.
    session(&records, "4", &["--subject-id", "P-other"]);
    let bids = tmp.path().join("bids");
    let out = run_ok(
        bin()
            .arg("--records")
            .arg(&records)
            .args(["records", "export", "--profile", "SIM-stroke-1", "--bids"])
            .arg(&bids),
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("1 subject(s), 3 session(s), 6 run(s)"),
        "{said}"
    );

    // One subject, its sessions in the order they ran, one run per trial.
    let participants = read_tsv(&bids.join("participants.tsv"));
    assert_eq!(participants[0][..2], ["participant_id", "fes_ilc_id"]);
    assert_eq!(participants.len(), 2, "{participants:?}");
    assert_eq!(participants[1][..2], ["sub-SIMstroke1", "SIM-stroke-1"]);
    let mut mine: Vec<SessionRecord> = records_with_ids(&records)
        .into_iter()
        .filter(|(id, _)| id == "SIM-stroke-1")
        .map(|(_, d)| SessionRecord::load(&d).unwrap())
        .collect();
    mine.sort_by(|a, b| a.config.started.cmp(&b.config.started));
    assert_eq!(mine.len(), 3);
    let sub = bids.join("sub-SIMstroke1");
    // The subject's sessions with their stimulation, in the order they ran.
    let sessions = read_tsv(&sub.join("sub-SIMstroke1_sessions.tsv"));
    assert_eq!(sessions.len(), 4, "{sessions:?}");
    let col = |name: &str| sessions[0].iter().position(|c| c == name).unwrap();
    for (n, rec) in mine.iter().enumerate() {
        let row = &sessions[n + 1];
        assert_eq!(row[0], format!("ses-{}", n + 1));
        assert_eq!(
            row[col("fes_ilc_record")],
            rec.dir.file_name().unwrap().to_string_lossy()
        );
        assert_eq!(row[col("controller")], rec.config.controller);
        let max_pw = rec.config.profile.as_ref().unwrap().stimulation.max_pw_us;
        assert_eq!(row[col("max_pw_us")], max_pw.to_string());
    }
    for (n, rec) in mine.iter().enumerate() {
        let ses = format!("ses-{}", n + 1);
        let scans = read_tsv(
            &sub.join(&ses)
                .join(format!("sub-SIMstroke1_{ses}_scans.tsv")),
        );
        assert_eq!(
            scans[0],
            [
                "filename",
                "acq_time",
                "iteration",
                "rmse_deg",
                "max_abs_error_deg",
                "normalised_error"
            ]
        );
        assert_eq!(scans.len(), 3, "two runs in {ses}: {scans:?}");
        for (run, scan) in (1..=2usize).zip(&scans[1..]) {
            let stem = format!("sub-SIMstroke1_{ses}_task-fesilc_tracksys-simulated_run-{run}");
            let motion = read_tsv(
                &sub.join(&ses)
                    .join("motion")
                    .join(format!("{stem}_motion.tsv")),
            );
            let rows: Vec<_> = rec.samples.iter().filter(|s| s.iteration == run).collect();
            assert_eq!(motion.len(), rows.len(), "{stem}");
            // The samples as recorded: measured, desired, pulse width, control signal.
            for (m, s) in motion.iter().zip(&rows) {
                let v: Vec<f64> = m.iter().map(|x| x.parse().unwrap()).collect();
                assert_eq!(
                    v,
                    [
                        s.angle_deg,
                        s.desired_deg,
                        s.pulse_width_us,
                        s.control_signal
                    ],
                    "{stem}"
                );
            }
            let channels = read_tsv(
                &sub.join(&ses)
                    .join("motion")
                    .join(format!("{stem}_channels.tsv")),
            );
            let names: Vec<&str> = channels[1..].iter().map(|c| c[0].as_str()).collect();
            assert_eq!(
                names,
                [
                    "measured_angle",
                    "desired_angle",
                    "pulse_width",
                    "control_signal"
                ]
            );
            let sidecar: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(
                    sub.join(&ses)
                        .join("motion")
                        .join(format!("{stem}_motion.json")),
                )
                .unwrap(),
            )
            .unwrap();
            assert_eq!(sidecar["SamplingFrequency"], 100.0);
            assert_eq!(sidecar["TaskName"], "fesilc");
            assert_eq!(
                sidecar["ManufacturersModelName"],
                rec.config.device.as_str()
            );
            // The trial's tracking error is in scans.tsv.
            let m = rec.iterations.iter().find(|m| m.iteration == run).unwrap();
            assert_eq!(scan[2], run.to_string());
            assert_eq!(scan[3].parse::<f64>().unwrap(), m.rmse_deg);
        }
    }
    assert!(
        !bids.join("sub-Pother").exists(),
        "--profile keeps one subject"
    );

    // A second export into the same folder is refused unless forced.
    let again = bin()
        .arg("--records")
        .arg(&records)
        .args(["records", "export", "--bids"])
        .arg(&bids)
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("--force"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    (tmp, bids)
}

#[test]
fn a_profile_with_three_sessions_is_one_bids_dataset() {
    bids_dataset_of_three_sessions();
}

#[test]
#[ignore = "needs bids-validator"]
fn the_bids_validator_finds_no_error_in_the_dataset() {
    let (_tmp, bids) = bids_dataset_of_three_sessions();
    let validator = lab_tools::bids_validator();
    let v = Command::new(&validator)
        .arg(&bids)
        .args(["--json", "--ignoreNiftiHeaders"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&v.stdout);
    let report: serde_json::Value = serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!(
            "validator output ({e}): {text}\n{}",
            String::from_utf8_lossy(&v.stderr)
        )
    });
    let errors = report["issues"]["errors"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let warnings = report["issues"]["warnings"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let keys: Vec<&str> = warnings.iter().filter_map(|w| w["key"].as_str()).collect();
    eprintln!(
        "bids-validator: {} error(s), {} warning(s) {keys:?}; summary {}",
        errors.len(),
        warnings.len(),
        report["summary"]
    );
    assert!(errors.is_empty(), "validator errors: {errors:#?}");
    assert!(v.status.success(), "validator exit {:?}: {text}", v.status);
}

/// One session exported as a .mat file (and a folder of them), read back here;
/// returns the folder, the file and the record.
fn a_mat_file_of_one_session() -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let records = tmp.path().join("records");
    session(&records, "5", &[]);
    let rec = only_record(&records);
    let mat = tmp.path().join("session.mat");
    let out = run_ok(
        bin()
            .args(["records", "export"])
            .arg(&rec)
            .arg("--mat")
            .arg("--out")
            .arg(&mat),
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("samples"));
    // The file reads back as one struct `session` with the samples in it.
    let back = matrw::load_matfile(mat.to_str().unwrap()).unwrap();
    assert!(back.contains("session"));
    // One .mat per session into a folder.
    let folder = tmp.path().join("mats");
    run_ok(
        bin()
            .arg("--records")
            .arg(&records)
            .args(["records", "export", "--mat", "--out"])
            .arg(&folder),
    );
    let name = rec.file_name().unwrap().to_string_lossy().to_string();
    let one = matrw::load_matfile(folder.join(format!("{name}.mat")).to_str().unwrap()).unwrap();
    assert!(one.contains("session"), "the folder holds {name}.mat");
    (tmp, mat, rec)
}

#[test]
fn a_mat_file_holds_the_session() {
    a_mat_file_of_one_session();
}

#[test]
#[ignore = "needs scipy"]
fn a_mat_file_loads_in_scipy_with_the_values_of_the_csv() {
    let (_tmp, mat, rec) = a_mat_file_of_one_session();
    let py = lab_tools::python_with("scipy.io");
    let check = Command::new(py)
        .arg(lab_tools::script("mat_check.py"))
        .arg(&mat)
        .arg(&rec)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&check.stdout);
    assert!(
        check.status.success(),
        "scipy: {said}{}",
        String::from_utf8_lossy(&check.stderr)
    );
    eprintln!("scipy.io.loadmat: {said}");
}
