//! The three front ends run one workflow engine: the same subject, seed, model and steps
//! (zeroing → model → session) through `fes-ilc run`, `fes-ilc script` and the TUI's
//! command-driven workflow (driven headless here) give the same record layout, the same
//! samples, keep the adapted model and write `report.svg`.

use fes_ilc::model::hammerstein::HammersteinModel;
use fes_ilc::plant::SubjectParams;
use fes_ilc::session::EmergencyStop;
use fes_ilc::session::record::{SessionRecord, list_records};
use fes_ilc::workflow::{self, WorkflowCommand, WorkflowConfig, WorkflowEvent, WorkflowStep};
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::common;
use common::*;

const SEED: &str = "7";
const CONTROLLER: &str = "npoilc";
const TRAJECTORY: &str = "bell:30:2:0.6";
const ITERATIONS: usize = 3;
const TRIAL_S: f64 = 4.0;

fn the_record(root: &Path) -> PathBuf {
    let v = list_records(root).unwrap();
    assert_eq!(v.len(), 1, "{v:?}");
    v[0].clone()
}

fn via_run(tmp: &Path, model: &Path) -> PathBuf {
    let records = tmp.join("run-records");
    run_ok(
        bin()
            .env("FES_ILC_MODELS", tmp.join("models"))
            .args([
                "run",
                "--subject",
                "unimpaired-1",
                "--controller",
                CONTROLLER,
            ])
            .args([
                "--trajectory",
                TRAJECTORY,
                "--iterations",
                &ITERATIONS.to_string(),
            ])
            .args(["--trial-s", &TRIAL_S.to_string(), "--rest-s", "0"])
            .args(["--seed", SEED, "--json", "--model"])
            .arg(model)
            .arg("--record")
            .arg(&records),
    );
    the_record(&records)
}

fn via_script(tmp: &Path, model: &Path) -> PathBuf {
    let records = tmp.join("script-records");
    let file = tmp.join("workflow.toml");
    std::fs::write(
        &file,
        format!(
            "profile = \"SIM-U1\"\nsubject = \"unimpaired-1\"\nseed = {SEED}\n\
             [[step]]\nkind = \"zero\"\n\
             [[step]]\nkind = \"model\"\npath = {model:?}\n\
             [[step]]\nkind = \"session\"\ncontroller = \"{CONTROLLER}\"\n\
             trajectory = \"{TRAJECTORY}\"\niterations = {ITERATIONS}\ntrial_s = {TRIAL_S}\n\
             rest_s = 0.0\n"
        ),
    )
    .unwrap();
    run_ok(
        bin()
            .env("FES_ILC_MODELS", tmp.join("models"))
            .arg("--profiles")
            .arg(tmp.join("profiles"))
            .arg("--records")
            .arg(&records)
            .arg("script")
            .arg(&file)
            .arg("--json"),
    );
    the_record(&records)
}

fn via_tui_workflow(tmp: &Path, model: &Path) -> PathBuf {
    let records = tmp.join("tui-records");
    let mut c = WorkflowConfig::new(SubjectParams::builtin("unimpaired-1").unwrap());
    c.speed = None;
    c.seed = SEED.parse().unwrap();
    c.controller = CONTROLLER.parse().unwrap();
    c.trajectory = TRAJECTORY.parse().unwrap();
    c.iterations = ITERATIONS;
    c.trial_s = TRIAL_S;
    c.rest_s = 0.0;
    c.model_path = Some(model.to_path_buf());
    c.models_dir = Some(tmp.join("models"));
    c.records = Some(records.clone());
    let w = workflow::spawn(c, EmergencyStop::new()).unwrap();
    for step in [
        WorkflowStep::Zeroing,
        WorkflowStep::Model,
        WorkflowStep::Session,
    ] {
        w.commands.send(WorkflowCommand::Start(step)).unwrap();
        loop {
            match w.events.recv_timeout(Duration::from_secs(120)).unwrap() {
                WorkflowEvent::StepFinished { step: s, ok } if s == step => {
                    assert!(ok, "{step:?} failed");
                    break;
                }
                WorkflowEvent::Error(e) => panic!("{step:?}: {e}"),
                _ => {}
            }
        }
    }
    w.commands.send(WorkflowCommand::Quit).unwrap();
    the_record(&records)
}

/// The record's files, and the kinds of its events in order.
fn layout(dir: &Path) -> (Vec<String>, Vec<String>) {
    let mut files: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect();
    files.sort();
    let kinds = std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["event"].as_str().unwrap_or("?").to_string()
        })
        .collect();
    (files, kinds)
}

#[test]
fn run_script_and_the_tui_workflow_write_the_same_session() {
    let tmp = tempfile::tempdir().unwrap();
    let model = tiny_model(tmp.path(), "unimpaired-1");
    let start = HammersteinModel::load(&model).unwrap();
    let dirs = [
        via_run(tmp.path(), &model),
        via_script(tmp.path(), &model),
        via_tui_workflow(tmp.path(), &model),
    ];
    let recs: Vec<SessionRecord> = dirs
        .iter()
        .map(|d| SessionRecord::load(d).unwrap())
        .collect();

    // One record layout: the same files and the same sequence of event kinds, the zero
    // offset logged once under one name.
    let layouts: Vec<_> = dirs.iter().map(|d| layout(d)).collect();
    for (d, l) in dirs.iter().zip(&layouts) {
        assert_eq!(
            l,
            &layouts[0],
            "{} differs from {}",
            d.display(),
            dirs[0].display()
        );
        assert!(
            l.0.contains(&"report.svg".to_string()),
            "{}: no report",
            d.display()
        );
        assert!(
            l.0.contains(&"model.json".to_string()),
            "{}: no model",
            d.display()
        );
        assert_eq!(
            l.1.iter().filter(|k| *k == "zero_offset").count(),
            1,
            "{l:?}"
        );
        assert_eq!(
            l.1.first().map(String::as_str),
            Some("zero_offset"),
            "{l:?}"
        );
    }

    // The same seed gives the same samples, sample for sample.
    assert_eq!(
        recs[0].samples.len(),
        ITERATIONS * (TRIAL_S * 100.0) as usize
    );
    for (d, r) in dirs.iter().zip(&recs) {
        assert_eq!(r.samples, recs[0].samples, "{}", d.display());
        assert_eq!(r.iterations, recs[0].iterations, "{}", d.display());
        assert_eq!(r.config.seed, Some(7));
        assert_eq!(
            r.config.model_sha256.as_deref(),
            Some(start.content_hash().as_str())
        );
    }
    assert!(
        recs[0].samples.iter().any(|s| s.pulse_width_us > 50.0),
        "the sessions stimulated"
    );

    // Each kept the model as the online updates left it, and they agree.
    let kept: Vec<HammersteinModel> = dirs
        .iter()
        .map(|d| HammersteinModel::load(d.join("model.json")).unwrap())
        .collect();
    for m in &kept {
        assert!(m.online_updates > start.online_updates);
        assert_eq!(m.content_hash(), kept[0].content_hash());
    }
    // The stored profile of the script points at it.
    let p = fes_ilc::profile::Profile::load(&tmp.path().join("profiles/SIM-U1.toml")).unwrap();
    assert_eq!(p.model.unwrap().sha256, kept[1].content_hash());
}

/// The JSON lines of a session's events, as (event, field names) in order; the lines a
/// script adds around its steps and the model step's notes left out, a script line's
/// `step` too.
fn event_lines(out: &std::process::Output) -> Vec<(String, Vec<String>)> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| {
            ![
                "step_started",
                "step_done",
                "summary",
                "pretrain",
                "warning",
            ]
            .contains(&v["event"].as_str().unwrap_or("?"))
        })
        .map(|v| {
            let o = v.as_object().unwrap();
            let keys = o.keys().filter(|k| *k != "step").cloned().collect();
            (o["event"].as_str().unwrap().to_string(), keys)
        })
        .collect()
}

/// `run --json` and `script --json` print the same lines for the same session (the
/// script's with their step): the zeroing, every iteration and every model update.
#[test]
fn run_and_script_print_the_same_event_lines() {
    let tmp = tempfile::tempdir().unwrap();
    let model = tiny_model(tmp.path(), "unimpaired-1");
    let it = ITERATIONS.to_string();
    let trial = TRIAL_S.to_string();
    let run = run_ok(
        bin()
            .env("FES_ILC_MODELS", tmp.path().join("models"))
            .args([
                "run",
                "--subject",
                "unimpaired-1",
                "--controller",
                CONTROLLER,
            ])
            .args(["--trajectory", TRAJECTORY, "--iterations", &it])
            .args([
                "--trial-s",
                &trial,
                "--rest-s",
                "0",
                "--seed",
                SEED,
                "--json",
            ])
            .arg("--model")
            .arg(&model),
    );
    let file = tmp.path().join("lines.toml");
    std::fs::write(
        &file,
        format!(
            "profile = \"SIM-U1\"\nsubject = \"unimpaired-1\"\nseed = {SEED}\n\
             [[step]]\nkind = \"zero\"\n\
             [[step]]\nkind = \"model\"\npath = {model:?}\n\
             [[step]]\nkind = \"session\"\ncontroller = \"{CONTROLLER}\"\n\
             trajectory = \"{TRAJECTORY}\"\niterations = {ITERATIONS}\ntrial_s = {TRIAL_S}\n\
             rest_s = 0.0\n"
        ),
    )
    .unwrap();
    let script = run_ok(
        bin()
            .env("FES_ILC_MODELS", tmp.path().join("models"))
            .arg("--profiles")
            .arg(tmp.path().join("profiles"))
            .arg("--records")
            .arg(tmp.path().join("script-records"))
            .arg("script")
            .arg(&file)
            .arg("--json"),
    );
    let (r, s) = (event_lines(&run), event_lines(&script));
    for kind in ["zeroing", "iteration", "model_updated"] {
        assert!(r.iter().any(|(k, _)| k == kind), "run: no {kind} in {r:?}");
    }
    assert_eq!(r, s, "run's lines, then the script's");
}
