//! Pretraining progress that moves with the work (issue 14 item 9): `run --json` streams
//! `{"event":"pretrain","stage":"progress","fraction":…}` lines while the model is
//! pretrained — forward only, through the identification (not parked at 10 %), ending
//! at 1 before the first trial. The same events drive the TUI's Model bar.

mod common;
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
