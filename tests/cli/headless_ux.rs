//! Headless commands as a new operator meets them.

use crate::common;
use common::{bin, run_ok, tiny_model};
use serde_json::Value;
use std::path::Path;

fn json_lines(stdout: &[u8]) -> Vec<Value> {
    String::from_utf8_lossy(stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

fn is_empty_dir(d: &Path) -> bool {
    std::fs::read_dir(d).map_or(true, |mut r| r.next().is_none())
}

#[test]
fn bad_arguments_are_refused_before_any_pretraining() {
    let cases: [(&[&str], &str); 5] = [
        (
            &["--controller", "npilc"],
            "invalid value 'npilc' for '--controller",
        ),
        (&["--max-pw-us", "5000"], "--max-pw-us 5000"),
        (&["--iterations", "0"], "--iterations 0"),
        (&["--device", "bluetooth:x"], "bad device 'bluetooth:x'"),
        (&["--device", "sim:nobody"], "nobody"),
    ];
    for (args, msg) in cases {
        let models = tempfile::tempdir().unwrap();
        let out = bin()
            .args(["run", "--pretrain-signals", "20", "--json"])
            .arg("--models")
            .arg(models.path())
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(msg), "{args:?}: {err}");
        assert!(out.stdout.is_empty(), "{args:?}: printed before the error");
        // The old order pretrained (and cached a model) before checking.
        assert!(is_empty_dir(models.path()), "{args:?}: pretrained first");
    }
}

#[test]
fn json_run_reports_pretraining_progress_and_models_go_to_the_models_folder() {
    let models = tempfile::tempdir().unwrap();
    let out = run_ok(
        bin()
            .env_remove("FES_ILC_MODELS")
            .args([
                "run",
                "--json",
                "--pretrain-signals",
                "12",
                "--iterations",
                "1",
            ])
            .args(["--trial-s", "2", "--rest-s", "0"])
            .arg("--models")
            .arg(models.path()),
    );
    let lines = json_lines(&out.stdout);
    assert_eq!(lines[0]["event"], "pretrain", "{lines:?}");
    assert_eq!(lines[0]["stage"], "started", "{lines:?}");
    let first_iteration = lines
        .iter()
        .position(|l| l["event"] == "iteration")
        .unwrap();
    let stages: Vec<&str> = lines[..first_iteration]
        .iter()
        .filter(|l| l["event"] == "pretrain")
        .filter_map(|l| l["stage"].as_str())
        .collect();
    assert!(stages.contains(&"simulated"), "{stages:?}");
    assert!(stages.contains(&"recursion"), "{stages:?}");
    // The model was cached in --models DIR, private like other health data.
    let files: Vec<_> = std::fs::read_dir(models.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&files[0]).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{:?}", files[0]);
    }
}

#[test]
fn a_recorded_run_leaves_a_report_and_records_are_found_by_their_listed_name() {
    let tmp = tempfile::tempdir().unwrap();
    let model = tiny_model(tmp.path(), "unimpaired-1");
    let root = tmp.path().join("records");
    let out = run_ok(
        bin()
            .args([
                "run",
                "--json",
                "--iterations",
                "2",
                "--trial-s",
                "3",
                "--rest-s",
                "0",
            ])
            .arg("--model")
            .arg(&model)
            .arg("--records")
            .arg(&root),
    );
    let lines = json_lines(&out.stdout);
    // ‖e‖/‖y_d‖ per iteration in the JSON.
    let its: Vec<&Value> = lines.iter().filter(|l| l["event"] == "iteration").collect();
    assert_eq!(its.len(), 2);
    for it in &its {
        let n = it["normalised_error"].as_f64().unwrap();
        assert!(n > 0.0 && n < 2.0, "{it}");
    }
    let summary = lines.last().unwrap();
    assert_eq!(summary["normalised_error"].as_array().unwrap().len(), 2);
    // report.svg is written when the session ends, and named in the summary.
    let dir = Path::new(summary["record"].as_str().unwrap()).to_path_buf();
    let report = dir.join("report.svg");
    assert_eq!(summary["report"].as_str(), Some(report.to_str().unwrap()));
    let svg = std::fs::read_to_string(&report).unwrap();
    for needle in ["session duration", "stimulation time", "‖e‖/‖y_d‖"] {
        assert!(svg.contains(needle), "report lacks {needle}");
    }
    // records.csv: the normalised error column.
    let iters = std::fs::read_to_string(dir.join("iterations.csv")).unwrap();
    assert!(iters.lines().next().unwrap().ends_with(",normalised_error"));

    // `records list` prints names; show/export/report take them.
    let list = run_ok(bin().args(["records", "list"]).arg("--records").arg(&root));
    let name = dir.file_name().unwrap().to_str().unwrap();
    assert!(String::from_utf8_lossy(&list.stdout).contains(name));
    let show = run_ok(
        bin()
            .args(["records", "show", name])
            .arg("--records")
            .arg(&root),
    );
    assert!(String::from_utf8_lossy(&show.stdout).contains("‖e‖/‖y_d‖"));
    std::fs::remove_file(&report).unwrap();
    run_ok(
        bin()
            .args(["records", "report", name])
            .arg("--records")
            .arg(&root),
    );
    assert!(report.is_file());
    let csv = tmp.path().join("export.csv");
    run_ok(
        bin()
            .args(["records", "export", name, "--out"])
            .arg(&csv)
            .arg("--records")
            .arg(&root),
    );
    // Trial-relative time: 0 at each trial's start, while t_s runs on.
    let mut rdr = csv::Reader::from_path(&csv).unwrap();
    let h = rdr.headers().unwrap().clone();
    let col = |n: &str| h.iter().position(|x| x == n).unwrap();
    let (it, t, tt, ne) = (
        col("iteration"),
        col("t_s"),
        col("trial_t_s"),
        col("iteration_normalised_error"),
    );
    let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
    let second = rows.iter().find(|r| &r[it] == "2").unwrap();
    assert_eq!(second[tt].parse::<f64>().unwrap(), 0.0);
    assert!(second[t].parse::<f64>().unwrap() > 2.9);
    assert!(second[ne].parse::<f64>().unwrap() > 0.0);
    // A name that is not there says where it looked.
    let out = bin()
        .args(["records", "show", "no-such-record"])
        .arg("--records")
        .arg(&root)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("records list"), "{err}");
}

#[test]
fn records_written_before_the_normalised_error_still_load() {
    let tmp = tempfile::tempdir().unwrap();
    let model = tiny_model(tmp.path(), "unimpaired-1");
    let root = tmp.path().join("records");
    run_ok(
        bin()
            .args([
                "run",
                "--json",
                "--iterations",
                "1",
                "--trial-s",
                "2",
                "--rest-s",
                "0",
            ])
            .arg("--model")
            .arg(&model)
            .arg("--records")
            .arg(&root),
    );
    let dir = common::only_record(&root);
    let p = dir.join("iterations.csv");
    let old: String = std::fs::read_to_string(&p)
        .unwrap()
        .lines()
        .map(|l| format!("{}\n", &l[..l.rfind(',').unwrap()]))
        .collect();
    std::fs::write(&p, old).unwrap();
    let r = fes_ilc::session::record::SessionRecord::load(&dir).unwrap();
    assert_eq!(r.iterations.len(), 1);
    assert!(r.iterations[0].normalised_error.is_nan());
    assert!(r.iterations[0].rmse_deg > 0.0);
}

#[test]
fn a_text_run_states_its_convergence_as_a_sentence() {
    let tmp = tempfile::tempdir().unwrap();
    let model = tiny_model(tmp.path(), "unimpaired-1");
    let out = run_ok(
        bin()
            .args([
                "run",
                "--iterations",
                "2",
                "--trial-s",
                "3",
                "--rest-s",
                "0",
            ])
            .arg("--model")
            .arg(&model)
            .arg("--records")
            .arg(tmp.path().join("records")),
    );
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(
        s.contains("converged at iteration") || s.contains("did not converge"),
        "{s}"
    );
    assert!(!s.contains("convergence not converged"), "{s}");
}

/// The script format in docs/FORMATS.md is one a newcomer can copy: its example passes
/// `script --check` as written.
#[test]
fn the_documented_script_example_passes_the_check() {
    let doc =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/FORMATS.md")).unwrap();
    let section = &doc[doc.find("## Scripts").expect("a Scripts section")..];
    let start = section.find("```toml\n").expect("a TOML example") + 8;
    let example = &section[start..start + section[start..].find("```").unwrap()];
    for kind in ["zero", "electrode_check", "model", "session"] {
        assert!(example.contains(&format!("kind = \"{kind}\"")), "{kind}");
    }
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("s.toml");
    std::fs::write(&file, example).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .arg("--profiles")
        .arg(tmp.path().join("p"))
        .arg("--records")
        .arg(tmp.path().join("r"))
        .args(["script", "--check"])
        .arg(&file)
        .env("FES_ILC_MODELS", tmp.path().join("m"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A headless session on a new person says what it does before iteration 1: the
/// zeroing, the calibration trial (start, progress, fit), and that the model fits this
/// arm poorly before calibration (its test error far above 1e-3 rad²).
/// A session that uses the poor model as it is gets the warning:
/// [`a_poor_model_used_without_calibration_is_flagged`].
/// `fes-ilc run --json` on moderate-stroke with the shipped pretrained model (a prior for
/// this arm), one iteration, `extra` arguments; its JSON lines.
fn run_moderate_stroke_json(models: &Path, extra: &[&str]) -> Vec<Value> {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "run",
            "--subject",
            "assets/subjects/moderate-stroke.toml",
            "--model",
            "pretrained-model.json",
            "--iterations",
            "1",
            "--json",
        ])
        .args(extra)
        .env("FES_ILC_MODELS", models)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    json_lines(&out.stdout)
}

#[test]
fn run_json_reports_zeroing_calibration_and_a_poor_model() {
    let tmp = tempfile::tempdir().unwrap();
    let record = tmp.path().join("r");
    let lines = run_moderate_stroke_json(
        &tmp.path().join("m"),
        &["--record", record.to_str().unwrap()],
    );
    let has = |event: &str, stage: Option<&str>| {
        lines
            .iter()
            .position(|v| v["event"] == event && stage.is_none_or(|s| v["stage"] == s))
    };
    let zero = has("zeroing", None).expect("a zeroing line");
    let started = has("calibration", Some("started")).expect("calibration started");
    let progress = has("calibration", Some("progress")).expect("calibration progress");
    let fitted = has("calibration", Some("fitted")).expect("calibration fitted");
    let first = has("iteration", None).expect("iteration 1");
    assert!(zero < started && started < progress && progress < fitted && fitted < first);
    // The prior fits this arm poorly, and the calibration says by how much; a session
    // that calibrates is not warned about a fit it is about to correct.
    let prior = lines[fitted]["prior_e_mse_rad2"].as_f64().unwrap();
    let fit = lines[fitted]["e_mse_rad2"].as_f64().unwrap();
    assert!(prior > 1e-2 && fit < prior, "{}", lines[fitted]);
    assert_eq!(
        has("warning", None),
        None,
        "{:?}",
        has("warning", None).map(|i| &lines[i])
    );
    // Session time starts at 0 with the session.
    assert!(
        lines[started]["t_s"].as_f64().unwrap() < 5.0,
        "{}",
        lines[started]
    );
}

/// `--calibrate never` on a model that fits the arm poorly: the operator is warned, with
/// the number, before the first trial, and told that the overshoot guard then knows no
/// recruitment curve of the person.
#[test]
fn a_poor_model_used_without_calibration_is_flagged() {
    let tmp = tempfile::tempdir().unwrap();
    let lines = run_moderate_stroke_json(&tmp.path().join("m"), &["--calibrate", "never"]);
    let at = |event: &str| lines.iter().position(|v| v["event"] == event);
    let warning = at("warning").expect("a poor-model warning");
    let message = lines[warning]["message"].as_str().unwrap();
    assert!(
        message.contains("1e-3") && message.contains("without calibrating"),
        "{message}"
    );
    let first = at("iteration").expect("iteration 1");
    assert!(warning < first);
    let guard = lines[..first]
        .iter()
        .filter(|l| l["event"] == "warning")
        .filter_map(|l| l["message"].as_str())
        .find(|m| m.contains("overshoot guard"));
    assert!(
        guard.is_some_and(|m| m.contains("margin + 3°")),
        "{:?}",
        &lines[..first]
    );
}
