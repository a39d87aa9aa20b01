//! New subjects (docs/METHOD.md, docs/SAFETY.md): the overshoot guard under a controller
//! that overshoots on purpose, calibration on a very-low-threshold arm, and a second
//! session that starts from the calibrated model without calibrating again.

use crate::common;

use common::{bin, json_lines, run_ok, small_model};
use fes_ilc::control::{ControlUpdate, IterativeController, Limiter, TrialData};
use fes_ilc::device::SimRig;
use fes_ilc::model::hammerstein::HammersteinModel;
use fes_ilc::plant::{SimConfig, SubjectParams};
use fes_ilc::session::calibration::{CalibrationConfig, calibrate};
use fes_ilc::session::{Devices, EmergencyStop, SessionConfig, SessionEngine, SessionEvent};
use fes_ilc::signal::Trajectory;

const VERY_LOW: &str = include_str!("../../assets/subjects/very-low-threshold-light.toml");

/// The sensor zeroed on the relaxed arm, as every session begins (nothing stimulated).
fn zero(dev: &mut Devices) -> f64 {
    fes_ilc::session::zeroing::zero_sensor(
        dev.sensor.as_mut(),
        dev.clock.as_mut(),
        &fes_ilc::session::zeroing::ZeroingConfig::default(),
    )
    .unwrap()
    .offset_rad
}

fn devices(p: &SubjectParams, seed: u64) -> Devices {
    let rig = SimRig::new(
        p.clone(),
        SimConfig {
            offset_deg: 0.0,
            ..SimConfig::default()
        },
        seed,
    );
    Devices {
        stimulator: Box::new(rig.stimulator()),
        sensor: Box::new(rig.sensor()),
        clock: Box::new(rig.clock()),
    }
}

/// Asks for the saturation width the whole trial: far above a 20° bell on any arm.
struct Overshooting(f64);
impl IterativeController for Overshooting {
    fn name(&self) -> &str {
        "overshooting"
    }
    fn describe(&self) -> String {
        "test".into()
    }
    fn first(&mut self, d: &[f64]) -> ControlUpdate {
        ControlUpdate {
            u_us: vec![self.0; d.len()],
            control_signal: vec![0.0; d.len()],
            beta: None,
            note: String::new(),
        }
    }
    fn next(&mut self, t: &TrialData<'_>) -> ControlUpdate {
        self.first(t.desired_rad)
    }
}

fn overshoot_session(margin_deg: f64) -> (Vec<SessionEvent>, usize) {
    let p = SubjectParams::builtin("unimpaired-1").unwrap();
    let mut dev = devices(&p, 3);
    let cfg = SessionConfig {
        zero_offset_rad: zero(&mut dev),
        iterations: 2,
        trial_samples: 1200,
        rest_s: 1.0,
        trajectory: "bell:20:6:1.5".parse::<Trajectory>().unwrap(),
        limiter: Limiter::new(550.0, 20.0),
        rom_max_deg: 175.0,
        overshoot_margin_deg: margin_deg,
        ..SessionConfig::default()
    };
    let mut events = Vec::new();
    let mut engine = SessionEngine::new(cfg, EmergencyStop::new(), &mut events);
    // As every session with a new person: the calibration first (the guard then works
    // in this arm's recruitment coordinates).
    dev.stimulator.connect().unwrap();
    calibrate(
        &mut engine,
        &mut dev,
        &prior(),
        20f64.to_radians(),
        &CalibrationConfig::default(),
    )
    .unwrap();
    let out = engine.run(&mut dev, &mut Overshooting(450.0)).unwrap();
    let episodes = out.overshoot_guard_episodes;
    assert!(out.completed(), "{:?}", out.stopped);
    drop(engine);
    let trials: Vec<SessionEvent> = events
        .into_iter()
        .skip_while(|e| !matches!(e, SessionEvent::Calibrated { .. }))
        .collect();
    (trials, episodes)
}

/// (iteration, desired, angle, width) of every trial sample.
fn samples(events: &[SessionEvent]) -> Vec<(usize, f64, f64, f64)> {
    events
        .iter()
        .filter_map(|e| match e {
            SessionEvent::Sample {
                iteration,
                desired_rad,
                angle_rad,
                pulse_width_us,
                ..
            } => Some((
                *iteration,
                desired_rad.to_degrees(),
                angle_rad.to_degrees(),
                *pulse_width_us,
            )),
            _ => None,
        })
        .collect()
}

#[test]
fn overshoot_guard_cuts_an_overshooting_controller_back() {
    let (guarded, episodes) = overshoot_session(10.0);
    let (unguarded, _) = overshoot_session(30.0);
    let worst = |s: &[(usize, f64, f64, f64)]| {
        s.iter()
            .map(|(_, d, y, _)| y - d)
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let g = samples(&guarded);
    let u = samples(&unguarded);
    assert!(episodes >= 2, "the guard fired {episodes} times");
    let logged = guarded
        .iter()
        .filter(|e| matches!(e, SessionEvent::OvershootGuard { .. }))
        .count();
    assert_eq!(logged, episodes, "every episode is an event");
    // With the widest margin the guard allows, the controller shows how far it goes.
    assert!(worst(&u) > 20.0, "the controller overshoots: {}", worst(&u));
    assert!(worst(&u) <= 33.0, "within that margin + 3°: {}", worst(&u));
    // The guard's bound (docs/SAFETY.md): never more than margin + 3° above desired.
    assert!(worst(&g) <= 13.0, "guarded excess {}", worst(&g));
    // While over the margin the width never increases from one sample to the next.
    for w in g.windows(2) {
        let ((i0, d0, y0, u0), (i1, _, _, u1)) = (w[0], w[1]);
        if i0 == i1 && y0 - d0 > 10.0 {
            assert!(
                u1 <= u0,
                "width rose from {u0} to {u1} while {:.1}° over",
                y0 - d0
            );
        }
    }
}

fn prior() -> HammersteinModel {
    HammersteinModel::load(small_model()).unwrap()
}

#[test]
fn calibration_on_a_very_low_threshold_arm_stays_within_the_margin() {
    let p = SubjectParams::parse(VERY_LOW, "very-low-threshold-light.toml").unwrap();
    let prior = prior();
    for (seed, peak_deg) in [(1, 50.0), (2, 30.0)] {
        let mut dev = devices(&p, seed);
        let cfg = SessionConfig {
            zero_offset_rad: zero(&mut dev),
            limiter: Limiter::new(p.u_sat_us + 100.0, 20.0),
            rom_max_deg: p.theta_max_rad.to_degrees() - 5.0,
            ..SessionConfig::default()
        };
        let margin = cfg.overshoot_margin_deg;
        let mut events = Vec::new();
        let mut engine = SessionEngine::new(cfg, EmergencyStop::new(), &mut events);
        dev.stimulator.connect().unwrap();
        let (model, report) = calibrate(
            &mut engine,
            &mut dev,
            &prior,
            f64::to_radians(peak_deg),
            &CalibrationConfig::default(),
        )
        .unwrap();
        drop(engine);
        let s = samples(&events);
        assert!(s.len() > 1000 && s.iter().all(|x| x.0 == 0));
        let top = s.iter().map(|x| x.2).fold(f64::NEG_INFINITY, f64::max);
        assert!(top <= peak_deg + margin, "calibration reached {top:.1}°");
        assert!(top >= 0.6 * peak_deg, "calibration explored only {top:.1}°");
        assert!(report.fit.e_mse_rad2 < report.fit.prior_e_mse_rad2);
        assert!(report.fit.stimulation_s > 10.0);
        assert_eq!(model.calibration.as_ref(), Some(&report.fit));
        // Then the arm rests as between trials before the first one.
        let calibrated_t = events
            .iter()
            .find_map(|e| match e {
                SessionEvent::Calibrated { t_s, .. } => Some(*t_s),
                _ => None,
            })
            .expect("a calibrated event");
        let rest_end = events
            .iter()
            .filter_map(|e| match e {
                SessionEvent::Resting {
                    iteration: 0, t_s, ..
                } => Some(*t_s),
                _ => None,
            })
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(
            rest_end - calibrated_t >= SessionConfig::default().rest_s - 1.0 - 1e-9,
            "rested {:.1} s after the calibration",
            rest_end - calibrated_t
        );
    }
}

#[test]
fn a_second_session_starts_from_the_saved_model_without_calibrating() {
    let dir = tempfile::tempdir().unwrap();
    let subject = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/subjects/moderate-stroke.toml"
    );
    let saved = dir.path().join("person.json");
    let run = |records: &str, model: &std::path::Path, save: bool| {
        let mut c = bin();
        c.env("FES_ILC_MODELS", dir.path())
            .args([
                "run",
                "--subject",
                subject,
                "--iterations",
                "1",
                "--trial-s",
                "8",
            ])
            .args(["--rest-s", "0", "--json", "--model"])
            .arg(model)
            .arg("--record")
            .arg(dir.path().join(records));
        if save {
            c.arg("--save-model").arg(&saved);
        }
        let out = run_ok(&mut c);
        let last = String::from_utf8(out.stdout).unwrap();
        let v: serde_json::Value = serde_json::from_str(last.lines().last().unwrap()).unwrap();
        let rec = std::path::PathBuf::from(v["record"].as_str().unwrap());
        (v, rec)
    };
    let (first, rec1) = run("r1", &small_model(), true);
    assert!(first["calibration"]["e_mse_rad2"].as_f64().unwrap() > 0.0);
    let cal = std::fs::read_to_string(rec1.join("calibration.csv")).unwrap();
    let samples = std::fs::read_to_string(rec1.join("samples.csv")).unwrap();
    assert_eq!(cal.lines().next(), samples.lines().next(), "same columns");
    assert!(cal.lines().count() > 1000);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec1.join("summary.json")).unwrap()).unwrap();
    assert!(summary["calibration"]["stimulation_s"].as_f64().unwrap() > 0.0);
    let m = HammersteinModel::load(&saved).unwrap();
    assert!(
        m.calibration.is_some(),
        "the saved model remembers its calibration"
    );

    let (second, rec2) = run("r2", &saved, false);
    assert!(second["calibration"].is_null(), "{second}");
    assert!(!rec2.join("calibration.csv").exists());
    assert!(second["final_rmse_deg"].as_f64().is_some());
}

#[test]
fn sensitive_new_arms_settle_within_a_degree_through_run() {
    // Steep recruitment curves (low threshold, strong or stiff): the ILC used to settle
    // 1–1.6° off there, against the gap between NN2 and the curve the anti-windup maps
    // the applied input through. Through the real `run` path: calibration, first trial
    // from below, fatigue and noise on, seed fixed.
    let dir = tempfile::tempdir().unwrap();
    for (name, trajectory) in [
        ("low-threshold-strong", "bell:50"),
        ("heavy-stiff", "sine:50"),
    ] {
        let subject = format!("{}/assets/subjects/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        let out = run_ok(
            bin()
                .env("FES_ILC_MODELS", dir.path())
                .args(["run", "--subject", &subject, "--trajectory", trajectory])
                .args(["--iterations", "6", "--seed", "3", "--json", "--model"])
                .arg(small_model()),
        );
        let text = String::from_utf8(out.stdout).unwrap();
        let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
        assert!(v["calibration"].is_object(), "{name}: not calibrated");
        let rmse: Vec<f64> = v["rmse_deg"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let last = rmse[rmse.len() - 1];
        assert!(last <= 0.6, "{name} {trajectory}: {rmse:?}");
        // Settled, not drifting: the last three trials are all as good.
        assert!(
            rmse[3..].iter().all(|r| *r <= 0.6),
            "{name} {trajectory}: {rmse:?}"
        );
    }
}

#[test]
fn a_steep_arm_is_calibrated_up_to_its_peak_and_the_first_trials_stay_near_it() {
    // A strong biceps on a slack elbow: near 50° a few µs move the arm by degrees, and
    // its angle still rises fast when the calibration ramp's prediction first reaches
    // the peak. Ending the ramp there left the fit 7° short of the peak, and the first
    // trial, extrapolating, went 9–10° past it with the guard firing. Through `run` with
    // the population prior, as for any new person.
    let records = tempfile::tempdir().unwrap();
    let subject = format!(
        "{}/assets/subjects/steep-slack.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let models = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("models-prior");
    let out = run_ok(
        bin()
            .env("FES_ILC_MODELS", &models)
            .args(["run", "--subject", &subject, "--trajectory", "sine:50"])
            .args(["--iterations", "3", "--seed", "1", "--json", "--record"])
            .arg(records.path()),
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert!(v["calibration"].is_object(), "not calibrated: {v}");
    let dir = common::only_record(records.path());
    let highest = |file: &str| {
        let text = std::fs::read_to_string(dir.join(file)).unwrap();
        text.lines()
            .skip(1)
            .map(|l| l.split(',').nth(4).unwrap().parse::<f64>().unwrap())
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let calibration = highest("calibration.csv");
    let trials = highest("samples.csv");
    assert!(
        (46.5..=52.0).contains(&calibration),
        "calibration reached {calibration:.1}° for a 50° peak"
    );
    assert!(trials <= 55.0, "trials reached {trials:.1}° for a 50° peak");
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    assert!(
        !events.contains("\"overshoot_guard\""),
        "the guard fired:\n{events}"
    );
}

/// A switch-like arm: 200 µs twitch to 270 µs full force, strong (not shipped).
const SWITCH_LIKE: &str = r#"
name = "switch-like"
base = "unimpaired-1"
u_dead_us = 200.0
u_sat_us = 270.0
c1_nm = 9.0
"#;

/// Highest (angle − desired angle) of every recorded sample, calibration included.
fn highest_above_desired(dir: &std::path::Path) -> f64 {
    ["calibration.csv", "samples.csv"]
        .iter()
        .filter_map(|f| std::fs::read_to_string(dir.join(f)).ok())
        .flat_map(|text| {
            text.lines()
                .skip(1)
                .map(|l| {
                    let c: Vec<f64> = l.split(',').map(|x| x.parse().unwrap_or(0.0)).collect();
                    c[4] - c[3]
                })
                .collect::<Vec<_>>()
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

#[test]
fn a_switch_like_arm_at_70_degrees_never_goes_past_the_guard() {
    // The guard used to wait for the angle to pass the margin and then cut 10 % of the
    // width every 0.25 s: on this arm 90 % of the width is still nearly full force, and
    // the arm swung to 132° for a 70° target (sine, NOILC) and 102° (bell, NPOILC).
    let tmp = tempfile::tempdir().unwrap();
    let subject = tmp.path().join("switch-like.toml");
    std::fs::write(&subject, SWITCH_LIKE).unwrap();
    let models = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("models-prior");
    let margin = fes_ilc::limits::DEFAULT_OVERSHOOT_MARGIN_DEG;
    for (trajectory, controller) in [("sine:70", "noilc"), ("bell:70", "npoilc")] {
        let records = tmp.path().join(format!("{controller}-records"));
        let out = run_ok(
            bin()
                .env("FES_ILC_MODELS", &models)
                .args(["run", "--subject"])
                .arg(&subject)
                .args(["--trajectory", trajectory, "--controller", controller])
                .args(["--iterations", "10", "--seed", "1", "--json", "--record"])
                .arg(&records),
        );
        let text = String::from_utf8(out.stdout).unwrap();
        let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
        assert_eq!(v["completed"], true, "{trajectory} {controller}: {v}");
        let dir = common::only_record(&records);
        let above = highest_above_desired(&dir);
        assert!(
            above <= margin + 3.0,
            "{trajectory} {controller}: {above:.1}° above the desired angle"
        );
    }
}

/// Two steep, strong arms of the kind the guard has to catch (twitch to full force in
/// 56 and 90 µs), not shipped.
const STEEP_ARMS: [(&str, &str); 2] = [
    (
        "sine:70",
        r#"
name = "steep-56"
base = "stroke-1"
u_dead_us = 146.2
u_sat_us = 202.1
c1_nm = 11.64
lad_wn_rad_s = 6.9
damping_nms_per_rad = 1.19
"#,
    ),
    (
        "bell:70",
        r#"
name = "steep-90"
base = "stroke-1"
u_dead_us = 277.7
u_sat_us = 367.9
c1_nm = 12.66
lad_wn_rad_s = 5.1
damping_nms_per_rad = 0.93
"#,
    ),
];

#[test]
fn guard_cuts_on_a_steep_arm_do_not_lock_the_learning_into_a_cycle() {
    // A steep arm switched off near its peak falls tens of degrees and climbs back for
    // seconds. The ILC used to read that fall as its own undershoot, push harder, be
    // cut again: these sessions ended at 23.8° and 19.1° with 81 and 21 guard episodes.
    let tmp = tempfile::tempdir().unwrap();
    let models = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("models-prior");
    let margin = fes_ilc::limits::DEFAULT_OVERSHOOT_MARGIN_DEG;
    for (i, (trajectory, arm)) in STEEP_ARMS.iter().enumerate() {
        let subject = tmp.path().join(format!("steep-{i}.toml"));
        std::fs::write(&subject, arm).unwrap();
        let records = tmp.path().join(format!("records-{i}"));
        let out = run_ok(
            bin()
                .env("FES_ILC_MODELS", &models)
                .args(["run", "--subject"])
                .arg(&subject)
                .args(["--trajectory", trajectory, "--controller", "noilc"])
                .args(["--iterations", "10", "--seed", "1", "--json", "--record"])
                .arg(&records),
        );
        let text = String::from_utf8(out.stdout).unwrap();
        let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
        assert_eq!(v["completed"], true, "{trajectory}: {v}");
        let last = v["final_rmse_deg"].as_f64().unwrap();
        let best = v["best_rmse_deg"].as_f64().unwrap();
        assert!(
            last <= 2.0 && last <= 1.25 * best,
            "{trajectory}: final {last:.2}°, best {best:.2}°: {v}"
        );
        let above = highest_above_desired(&common::only_record(&records));
        assert!(above <= margin + 3.0, "{trajectory}: {above:.1}° above");
    }
}

#[test]
fn npoilc_converges_on_a_plateau_on_a_steep_arm() {
    // A 6 s hold at 60° on the 90 µs arm. NPOILC stepped along the error itself, which
    // is a descent direction only if the arm has no lag the model lacks: it diverged
    // from 10.7° to 17.3° (NOILC on the same arm: 0.53°).
    let tmp = tempfile::tempdir().unwrap();
    let models = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("models-prior");
    let subject = tmp.path().join("steep-90.toml");
    std::fs::write(&subject, STEEP_ARMS[1].1).unwrap();
    let records = tmp.path().join("records");
    let out = run_ok(
        bin()
            .env("FES_ILC_MODELS", &models)
            .args(["run", "--subject"])
            .arg(&subject)
            .args(["--trajectory", "plateau:60", "--controller", "npoilc"])
            .args(["--iterations", "10", "--seed", "1", "--json", "--record"])
            .arg(&records),
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(v["completed"], true, "{v}");
    let last = v["final_rmse_deg"].as_f64().unwrap();
    let best = v["best_rmse_deg"].as_f64().unwrap();
    assert!(
        last <= 2.0 && last <= 1.25 * best,
        "final {last:.2}°, best {best:.2}°: {v}"
    );
    let above = highest_above_desired(&common::only_record(&records));
    assert!(
        above <= fes_ilc::limits::DEFAULT_OVERSHOOT_MARGIN_DEG + 3.0,
        "{above:.1}° above"
    );
}

/// `run` on an arm whose contracture stops flexion near 20°, asked for a 70° bell.
fn run_contracture(extra: &[&str]) -> (std::process::Output, Vec<serde_json::Value>) {
    let records = tempfile::tempdir().unwrap();
    let out = bin()
        .args(["run", "--json", "--iterations", "3"])
        .args(["--subject", "tests/fixtures/contracture.toml"])
        .args(["--trajectory", "bell:70"])
        .arg("--model")
        .arg(small_model())
        .arg("--record")
        .arg(records.path())
        .args(extra)
        .output()
        .unwrap();
    let lines = json_lines(&out);
    (out, lines)
}

/// A target out of the arm's reach is found by the calibration and said before trial 1,
/// with the numbers; by default nothing more is stimulated (exit 2). Kept, it is never
/// called fatigue; scaled, the session tracks what the arm can do.
#[test]
fn an_unreachable_target_is_found_before_trial_1_and_never_called_fatigue() {
    let (out, lines) = run_contracture(&[]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let said = lines
        .iter()
        .find(|l| l["event"] == "target_unreachable")
        .unwrap_or_else(|| panic!("{lines:?}"));
    let t = &said["target"];
    assert_eq!(t["reachable"], false);
    assert_eq!(t["action"], "stop");
    let reached = t["reachable_deg"].as_f64().unwrap();
    assert!(reached < 40.0, "{t}");
    let msg = said["message"].as_str().unwrap();
    assert!(
        msg.contains("target 70°") && msg.contains("reached"),
        "{msg}"
    );
    assert!(
        !lines.iter().any(|l| l["event"] == "iteration"),
        "no trial ran"
    );

    // The ramp stalled with width left: the reach probe ran, up to the maximum, and
    // found no more reach (a truly weak arm stays out of reach).
    let summary = lines.last().unwrap();
    let probe = &summary["calibration"]["reach_probe"];
    assert_eq!(probe["reached_target"], false, "{summary}");
    assert!(probe["reached_deg"].as_f64().unwrap() < 40.0, "{summary}");

    let (out, lines) = run_contracture(&["--unreachable", "keep"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = lines.last().unwrap();
    assert_eq!(summary["target"]["action"], "keep", "{summary}");
    assert!(summary["fatigue"].is_null(), "{summary}");
    assert!(!lines.iter().any(|l| l["event"] == "fatigue_suspected"));

    let (out, lines) = run_contracture(&["--unreachable", "scale"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = lines.last().unwrap();
    let scale = summary["target"]["scale"].as_f64().unwrap();
    assert!(scale > 0.1 && scale < 0.6, "{summary}");
    let final_rmse = summary["final_rmse_deg"].as_f64().unwrap();
    assert!(final_rmse < 2.0, "the scaled target is tracked: {summary}");
}

/// A patient comes back and the therapist raises the target. The model calibrated on the
/// first day only saw the arm up to that day's peak, so the second session calibrates
/// again: the target out of reach is said before trial 1 with the numbers, instead of ten
/// trials at the maximum reported as fatigue. The first day's target again reuses the
/// model.
#[test]
fn a_raised_target_on_a_calibrated_model_is_checked_for_reach_before_trial_1() {
    let tmp = tempfile::tempdir().unwrap();
    let saved = tmp.path().join("day-1.json");
    let session = |trajectory: &str, model: &std::path::Path, save: bool| {
        let mut cmd = bin();
        cmd.args(["run", "--json", "--iterations", "1"])
            .args(["--subject", "tests/fixtures/contracture.toml"])
            .args(["--trajectory", trajectory])
            .arg("--model")
            .arg(model)
            .arg("--record")
            .arg(tmp.path().join("records"));
        if save {
            cmd.arg("--save-model").arg(&saved);
        }
        let out = cmd.output().unwrap();
        let lines = json_lines(&out);
        (out, lines)
    };
    let calibrations = |lines: &[serde_json::Value]| {
        lines
            .iter()
            .filter(|l| l["event"] == "calibration" && l["stage"] == "started")
            .count()
    };

    let (out, lines) = session("bell:15", &small_model(), true);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(calibrations(&lines), 1);
    let day_1 = lines.last().unwrap()["calibration"]["peak_angle_deg"]
        .as_f64()
        .unwrap();
    assert!(day_1 < 16.0, "the ramp stops at the day's peak: {day_1}");

    let (out, lines) = session("bell:70", &saved, false);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let why = lines
        .iter()
        .find(|l| l["event"] == "warning")
        .unwrap_or_else(|| panic!("the operator is told why: {lines:?}"));
    let why = why["message"].as_str().unwrap();
    assert!(
        why.contains("calibrates again") && why.contains("70.0°"),
        "{why}"
    );
    assert_eq!(calibrations(&lines), 1, "calibrated again");
    let said = lines
        .iter()
        .find(|l| l["event"] == "target_unreachable")
        .unwrap_or_else(|| panic!("{lines:?}"));
    assert!(
        said["target"]["reachable_deg"].as_f64().unwrap() < 40.0,
        "{said}"
    );
    assert!(
        !lines.iter().any(|l| l["event"] == "iteration"),
        "no trial ran"
    );
    assert!(!lines.iter().any(|l| l["event"] == "fatigue_suspected"));

    let (out, lines) = session("bell:15", &saved, false);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        calibrations(&lines),
        0,
        "the first day's target reuses the model"
    );
}

/// A target the calibration found out of reach stays out of reach with the saved model:
/// the next session asking for it is told before trial 1 from the saved reach, with
/// nothing stimulated, and the operator's `scale` scales it as the first day did,
/// instead of ten trials at the maximum reported as fatigue.
#[test]
fn an_out_of_reach_target_is_said_again_from_the_saved_model_without_stimulating() {
    let tmp = tempfile::tempdir().unwrap();
    let saved = tmp.path().join("day-1.json");
    let session = |model: &std::path::Path, extra: &[&str]| {
        let out = bin()
            .args(["run", "--json", "--iterations", "1"])
            .args(["--subject", "tests/fixtures/contracture.toml"])
            .args(["--trajectory", "bell:70"])
            .arg("--model")
            .arg(model)
            .arg("--record")
            .arg(tmp.path().join("records"))
            .args(extra)
            .output()
            .unwrap();
        let lines = json_lines(&out);
        (out, lines)
    };
    let said = |lines: &[serde_json::Value]| {
        lines
            .iter()
            .find(|l| l["event"] == "target_unreachable")
            .unwrap_or_else(|| panic!("the operator is told: {lines:?}"))["target"]
            .clone()
    };
    let saved_arg = saved.to_str().unwrap();
    let (out, lines) = session(
        &small_model(),
        &["--unreachable", "scale", "--save-model", saved_arg],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let day_1 = said(&lines);
    assert_eq!(
        day_1["from_saved_model"],
        serde_json::Value::Null,
        "{day_1}"
    );

    let (out, lines) = session(&saved, &[]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let again = said(&lines);
    assert_eq!(again["from_saved_model"], true, "{again}");
    assert_eq!(again["reachable_deg"], day_1["reachable_deg"], "{again}");
    assert!(
        !lines
            .iter()
            .any(|l| l["event"] == "calibration" || l["event"] == "iteration"),
        "nothing stimulated: {lines:?}"
    );
    let record = std::path::Path::new(lines.last().unwrap()["record"].as_str().unwrap());
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(record.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["dose"]["pulses"], 0, "{summary}");

    let (out, lines) = session(&saved, &["--unreachable", "scale"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = lines.last().unwrap();
    assert_eq!(summary["target"]["scale"], day_1["scale"], "{summary}");
    assert!(summary["fatigue"].is_null(), "{summary}");
    assert!(
        summary["final_rmse_deg"].as_f64().unwrap() < 3.0,
        "the scaled target is tracked: {summary}"
    );
}

/// A calibrated model is judged by its fit to the person, not by the test error of the
/// prior it came from (a population prior's is high by design): reused, it raises no
/// "fits this arm poorly" warning that the operator would learn to ignore.
#[test]
fn a_calibrated_model_is_reused_without_the_priors_poor_fit_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let saved = tmp.path().join("day-1.json");
    let session = |model: &std::path::Path, save: bool| {
        let mut cmd = bin();
        cmd.args(["run", "--json", "--iterations", "1"])
            .args(["--subject", "assets/subjects/moderate-stroke.toml"])
            .arg("--model")
            .arg(model);
        if save {
            cmd.arg("--save-model").arg(&saved);
        }
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        json_lines(&out)
    };
    session(&small_model(), true);
    // The prior's own test error, as a population prior over diverse arms has it.
    let mut m = HammersteinModel::load(&saved).unwrap();
    m.provenance.e_mse_rad2 = 0.05;
    m.save(&saved).unwrap();

    let lines = session(&saved, false);
    assert!(
        !lines.iter().any(|l| l["event"] == "calibration"),
        "the calibrated model is reused"
    );
    let poor: Vec<_> = lines
        .iter()
        .filter(|l| l["event"] == "warning")
        .filter(|l| l["message"].as_str().unwrap_or("").contains("poorly"))
        .collect();
    assert!(poor.is_empty(), "{poor:?}");
}

/// An arm that tires on the calibration's slow ramp stalls there with width left, far
/// below a peak it can reach: the short reach probe after a rest finds the target within
/// reach, so the session runs its trials instead of stopping as out of reach.
#[test]
fn a_ramp_that_stalls_from_fatigue_is_followed_by_a_reach_probe_that_finds_the_target() {
    let records = tempfile::tempdir().unwrap();
    let out = bin()
        .args(["run", "--json", "--iterations", "1"])
        .args(["--subject", "tests/fixtures/tiring-near-top.toml"])
        .args(["--trajectory", "bell:50"])
        .arg("--model")
        .arg(small_model())
        .arg("--record")
        .arg(records.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines = json_lines(&out);
    let summary = lines.last().unwrap();
    let cal = &summary["calibration"];
    assert_eq!(cal["reached_peak"], false, "the ramp stalls: {summary}");
    assert!(cal["peak_angle_deg"].as_f64().unwrap() < 45.0, "{summary}");
    let max = cal["max_pw_us"].as_f64().unwrap();
    assert!(cal["top_us"].as_f64().unwrap() < max - 100.0, "{summary}");
    let probe = &cal["reach_probe"];
    assert_eq!(probe["reached_target"], true, "{summary}");
    let t = &summary["target"];
    assert_eq!(t["reachable"], true, "{summary}");
    assert_eq!(t["source"], "reach_probe", "{summary}");
    assert!(t["reachable_deg"].as_f64().unwrap() >= 47.0, "{summary}");
    assert_eq!(summary["iterations"], 1, "{summary}");
    assert_eq!(summary["completed"], true, "{summary}");
    // The probe stays under the guard: nothing far past the peak in the calibration.
    let cal_csv = std::fs::read_dir(records.path())
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path()
        .join("calibration.csv");
    let mut r = csv::Reader::from_path(cal_csv).unwrap();
    let highest = r
        .records()
        .map(|x| x.unwrap()[4].parse::<f64>().unwrap())
        .fold(f64::MIN, f64::max);
    assert!(highest <= 53.0, "calibration reached {highest:.1}°");
}
