//! Pretraining progress that moves with the work: `run --json` streams
//! `{"event":"pretrain","stage":"progress","fraction":…}` lines while the model is
//! pretrained — forward only, through the identification (not parked at 10 %), ending
//! at 1 before the first trial. The same events drive the TUI's Model bar.

use crate::common;
use common::{bin, run_ok};
use serde_json::Value;

#[test]
fn json_progress_moves_through_the_identification_and_reaches_one() {
    let models = tempfile::tempdir().unwrap();
    let out = run_ok(
        bin()
            .args([
                "run",
                "--json",
                "--pretrain-signals",
                "60",
                "--iterations",
                "1",
            ])
            .args(["--trial-s", "2", "--rest-s", "0"])
            .arg("--models")
            .arg(models.path()),
    );
    let lines: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let first_trial = lines
        .iter()
        .position(|l| l["event"] == "iteration")
        .unwrap();
    let progress: Vec<(usize, f64)> = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| l["event"] == "pretrain" && l["stage"] == "progress")
        .map(|(i, l)| (i, l["fraction"].as_f64().unwrap()))
        .collect();
    let f: Vec<f64> = progress.iter().map(|p| p.1).collect();
    assert!(f.len() >= 5, "{f:?}");
    assert!(f.windows(2).all(|w| w[1] > w[0]), "not forward only: {f:?}");
    assert_eq!(*f.last().unwrap(), 1.0, "{f:?}");
    assert!(progress.iter().all(|p| p.0 < first_trial));
    // It moves while the networks are identified, not only at the stage ends.
    let during = f.iter().filter(|x| **x > 0.1 && **x < 0.9).count();
    assert!(during >= 3, "{f:?}");
    assert!(lines.iter().any(|l| {
        l["stage"] == "progress"
            && l["work"]
                .as_str()
                .is_some_and(|w| w.contains("identification"))
    }));
}

/// `fes-ilc pretrain` shows its progress too: plain lines on stderr when stderr is not a
/// terminal (a pipe here), ending at 100 %, with stdout keeping only the results; with
/// `--json`, progress lines like `run`'s on stdout, ending at 1, before the summary.
#[test]
fn pretrain_shows_progress_on_stderr_and_in_json() {
    let d = tempfile::tempdir().unwrap();
    let pretrain = |json: bool, out: &str| {
        let mut cmd = bin();
        cmd.env("FES_ILC_MODELS", d.path())
            .args(["pretrain", "--signals", "20", "--signal-seconds", "5"])
            .args(["--subjects", "stroke-1", "--out"])
            .arg(d.path().join(out));
        if json {
            cmd.arg("--json");
        }
        let o = run_ok(&mut cmd);
        (
            String::from_utf8_lossy(&o.stdout).into_owned(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };

    let (stdout, stderr) = pretrain(false, "a.json");
    let pct: Vec<u32> = stderr
        .lines()
        .filter_map(|l| l.strip_prefix("pretraining "))
        .map(|l| l.split('%').next().unwrap().trim().parse().unwrap())
        .collect();
    assert!(!pct.is_empty(), "no progress on stderr:\n{stderr}");
    assert!(pct.windows(2).all(|w| w[1] > w[0]), "{pct:?}\n{stderr}");
    assert_eq!(pct.last(), Some(&100), "{stderr}");
    // No terminal: no redrawn line (carriage returns, escapes).
    assert!(
        !stderr.contains('\r') && !stderr.contains('\x1b'),
        "{stderr:?}"
    );
    assert!(stdout.starts_with("pretrained on "), "{stdout}");
    assert!(!stdout.contains('%'), "progress on stdout:\n{stdout}");

    let (stdout, stderr) = pretrain(true, "b.json");
    let lines: Vec<Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let f: Vec<f64> = lines
        .iter()
        .filter(|l| l["event"] == "pretrain" && l["stage"] == "progress")
        .map(|l| {
            assert!(l["work"].is_string(), "{l}");
            l["fraction"].as_f64().unwrap()
        })
        .collect();
    assert!(f.windows(2).all(|w| w[1] > w[0]), "{f:?}");
    assert_eq!(f.last(), Some(&1.0), "{stdout}");
    assert_eq!(lines.last().unwrap()["event"], "summary", "{stdout}");
    assert!(!stderr.contains("pretraining"), "{stderr}");
}
