//! Outputs never replace inputs or record files, existing files only with `--force`, and
//! model files are private.

use std::path::Path;

use crate::common;
use common::*;

fn stderr_of(cmd: &mut std::process::Command) -> (bool, String) {
    let out = cmd.output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[cfg(unix)]
fn mode(p: &Path) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p).unwrap().permissions().mode() & 0o777
}

#[test]
fn identify_refuses_to_write_the_model_over_its_data() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data.csv");
    std::fs::write(&data, "signal,u_us,y_rad\n").unwrap();
    let (ok, err) = stderr_of(
        bin()
            .args(["identify", "--data"])
            .arg(&data)
            .arg("--out")
            .arg(&data),
    );
    assert!(!ok);
    assert!(err.contains("it is the input"), "{err}");
    assert_eq!(
        std::fs::read_to_string(&data).unwrap(),
        "signal,u_us,y_rad\n"
    );
}

#[test]
fn pretrain_refuses_an_existing_out_without_force_and_writes_0600() {
    let d = tempfile::tempdir().unwrap();
    let model = tiny_model(d.path(), "stroke-1");
    #[cfg(unix)]
    assert_eq!(mode(&model), 0o600);
    let before = std::fs::read(&model).unwrap();
    let (ok, err) = stderr_of(
        bin()
            .env("FES_ILC_MODELS", d.path())
            .args(["pretrain", "--signals", "20", "--signal-seconds", "5"])
            .args(["--subjects", "stroke-1", "--out"])
            .arg(&model),
    );
    assert!(!ok);
    assert!(err.contains("--force"), "{err}");
    assert_eq!(std::fs::read(&model).unwrap(), before);
    run_ok(
        bin()
            .env("FES_ILC_MODELS", d.path())
            .args(["pretrain", "--signals", "20", "--signal-seconds", "5"])
            .args(["--subjects", "stroke-1", "--force", "--out"])
            .arg(&model),
    );
    let leftovers: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn records_export_never_writes_into_the_record() {
    let d = tempfile::tempdir().unwrap();
    let records = d.path().join("records");
    run_ok(
        bin()
            .args(["run", "--subject", "stroke-1", "--iterations", "1"])
            .args(["--trial-s", "1", "--rest-s", "0", "--model"])
            .arg(small_model())
            .arg("--record")
            .arg(&records),
    );
    let rec = only_record(&records);
    let samples = rec.join("samples.csv");
    let before = std::fs::read(&samples).unwrap();
    let (ok, err) = stderr_of(
        bin()
            .args(["records", "export"])
            .arg(&rec)
            .arg("--out")
            .arg(&samples)
            .arg("--force"),
    );
    assert!(!ok);
    assert!(err.contains("inside the record"), "{err}");
    assert_eq!(std::fs::read(&samples).unwrap(), before);
    fes_ilc::session::record::SessionRecord::load(&rec).unwrap();
    // Outside the record: fine once, then only with --force.
    let out = d.path().join("export.csv");
    let export = |force: bool| {
        let mut c = bin();
        c.args(["records", "export"])
            .arg(&rec)
            .arg("--out")
            .arg(&out);
        if force {
            c.arg("--force");
        }
        stderr_of(&mut c)
    };
    assert!(export(false).0);
    let (ok, err) = export(false);
    assert!(!ok && err.contains("--force"), "{err}");
    assert!(export(true).0);
    #[cfg(unix)]
    if rec.join("model.json").exists() {
        assert_eq!(mode(&rec.join("model.json")), 0o600);
    }
}
