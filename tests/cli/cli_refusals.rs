//! Bad input refused up front with one clear line (docs/SAFETY.md, docs/FORMATS.md):
//! non-finite trajectory parameters and ε, damaged model files, CSV errors in words, no
//! message printed twice, no "line 0".

use std::path::Path;
use std::process::{Command, Output};

fn fes(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .args(args)
        .current_dir(dir)
        .env("FES_ILC_MODELS", dir.join("models"))
        .env("FES_ILC_PROFILES", dir.join("profiles"))
        .env("FES_ILC_RECORDS", dir.join("records"))
        .output()
        .unwrap()
}

/// Exit 2 with a one-line error containing every one of `words`; returns it.
fn refused(args: &[&str], dir: &Path, words: &[&str]) -> String {
    let out = fes(args, dir);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    for w in words {
        assert!(err.contains(w), "{args:?}: '{w}' missing in: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    assert!(!err.contains("line 0"), "{err}");
    err
}

#[test]
fn non_finite_or_out_of_range_trajectories_are_refused() {
    let d = tempfile::tempdir().unwrap();
    for (t, w) in [
        ("bell:50:nan", "centre NaN s"),
        ("bell:50:-3", "centre -3 s"),
        ("bell:50:12:inf", "width (sigma) inf s"),
        ("bell:1e300", "amplitude 1e300°"),
    ] {
        let err = refused(&["run", "--trajectory", t], d.path(), &[w]);
        assert!(err.len() < 300, "{err}");
    }
}

#[test]
fn identify_refuses_a_non_finite_or_non_positive_epsilon() {
    let d = tempfile::tempdir().unwrap();
    for e in ["nan", "0", "-1e-3", "inf"] {
        refused(
            &["identify", "--signals", "4", &format!("--epsilon={e}")],
            d.path(),
            &["--epsilon", "must be a positive number"],
        );
    }
}

#[test]
fn a_damaged_model_file_is_refused_before_the_session() {
    let d = tempfile::tempdir().unwrap();
    // A model edited to u_max_us = -1 used to load and panic in the controller (exit 101).
    use fes_ilc::model::hammerstein::{HammersteinModel, Provenance};
    use fes_ilc::model::{Lad, Mlp, PolyIrc};
    let m = HammersteinModel::from_parts(
        Lad::critically_damped(0.97),
        Mlp::new(4, 6, (0.0, 500.0), (0.3, 0.2), 1),
        Mlp::new(4, 6, (0.0, 1.0), (200.0, 100.0), 2),
        PolyIrc::linear(0.002, 500.0),
        Lad::critically_damped(0.97),
        0.01,
        500.0,
        Provenance {
            config: serde_json::json!({}),
            seed: 1,
            subjects: vec![],
            crate_version: "test".into(),
            e_mse_rad2: 1e-3,
            poly_e_mse_rad2: 1e-2,
            recursions: 1,
            poly_recursions: 1,
        },
    );
    let p = d.path().join("m.json");
    m.save(&p).unwrap();
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    v["u_max_us"] = (-1.0).into();
    v.as_object_mut().unwrap().remove("sha256");
    std::fs::write(&p, v.to_string()).unwrap();
    let err = refused(
        &[
            "run",
            "--model",
            "m.json",
            "--iterations",
            "1",
            "--trial-s",
            "1",
        ],
        d.path(),
        &["model file m.json", "u_max_us = -1"],
    );
    assert_eq!(err.lines().count(), 1, "{err}");
}

#[test]
fn csv_errors_are_in_words_without_debug_forms() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    std::fs::write(p.join("h.csv"), "signal,u_us\n").unwrap();
    let err = refused(
        &["identify", "--data", "h.csv"],
        p,
        &["h.csv, line 1", "found 'signal,u_us'"],
    );
    assert!(!err.contains("StringRecord"), "{err}");
    std::fs::write(p.join("u.csv"), "signal,u_us,y_rad\na,1,2,3\n").unwrap();
    let err = refused(
        &["identify", "--data", "u.csv"],
        p,
        &["u.csv, line 2", "4 fields where the header has 3"],
    );
    assert!(!err.contains("CSV error: record"), "{err}");
    refused(
        &["identify", "--data", "missing.csv"],
        p,
        &["data file missing.csv: cannot open"],
    );
}

#[test]
fn an_error_that_shows_its_cause_is_not_printed_twice() {
    let d = tempfile::tempdir().unwrap();
    let err = refused(
        &["run", "--subject", "missing.toml"],
        d.path(),
        &["missing.toml"],
    );
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
}

#[test]
fn a_separate_angle_sensor_is_refused_with_the_simulated_device() {
    let d = tempfile::tempdir().unwrap();
    for angle in ["bogus", "serial:/dev/ttyUSB1"] {
        refused(
            &["run", "--angle", angle],
            d.path(),
            &["--angle", "has its own angle sensor"],
        );
    }
    refused(
        &["run", "--device", "serial:/dev/null", "--angle", "bogus"],
        d.path(),
        &["--angle 'bogus': expected serial:PATH[,BAUD]"],
    );
    // The same rule for a profile.
    let out = fes(&["profile", "new", "S-1"], d.path());
    assert!(out.status.success());
    refused(
        &[
            "profile",
            "edit",
            "S-1",
            "--set",
            "device.angle=serial:/dev/ttyUSB1",
        ],
        d.path(),
        &["device.angle", "has its own angle sensor"],
    );
}

#[test]
fn run_refuses_out_of_range_numbers_before_anything_stimulates() {
    let d = tempfile::tempdir().unwrap();
    // (arguments, words of the one-line error)
    let cases: &[(&[&str], &[&str])] = &[
        // The overshoot guard cannot be switched off nor made meaningless.
        (
            &["--overshoot-margin-deg", "1e9"],
            &["--overshoot-margin-deg", "outside 2–30°"],
        ),
        (
            &["--overshoot-margin-deg=-5"],
            &["--overshoot-margin-deg", "outside 2–30°"],
        ),
        (
            &["--overshoot-margin-deg", "nan"],
            &["--overshoot-margin-deg", "NaN°"],
        ),
        (
            &["--overshoot-margin-deg", "inf"],
            &["--overshoot-margin-deg", "outside 2–30°"],
        ),
        (
            &["--overshoot-margin-deg", "1"],
            &["--overshoot-margin-deg", "outside 2–30°"],
        ),
        // 0 µs used to give a "completed" session without stimulation.
        (
            &["--max-pw-us", "0"],
            &["--max-pw-us 0", "outside 1–1000 µs"],
        ),
        (
            &["--max-pw-us", "0.4"],
            &["--max-pw-us 0.4", "outside 1–1000 µs"],
        ),
        // Beyond the range of motion: refused, not ended by a range stop.
        (
            &["--trajectory", "bell:150"],
            &[
                "--trajectory bell:150 reaches 150°",
                "range_of_motion.max_deg (134.8°)",
            ],
        ),
        // A real stimulator without a profile gets the new-person limits (−10…90°).
        (
            &[
                "--device",
                "serial:/dev/fes-ilc-no-such-port",
                "--trajectory",
                "bell:100",
            ],
            &["reaches 100°", "range_of_motion.max_deg (90°)"],
        ),
        (
            &[
                "--device",
                "rehastim2:/dev/fes-ilc-no-such-port",
                "--current-ma",
                "20",
                "--trajectory",
                "sine:95",
            ],
            &["reaches 95°", "range_of_motion.max_deg (90°)"],
        ),
    ];
    for (args, words) in cases {
        let mut a = vec!["run"];
        a.extend_from_slice(args);
        let err = refused(&a, d.path(), words);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
    // No pretraining was started for any of them (refused before the model step).
    assert!(!d.path().join("models").exists());
}

#[test]
fn a_csv_trajectory_beyond_the_range_of_motion_is_refused() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("t.csv"), "0\n60\n140\n20\n").unwrap();
    refused(
        &["run", "--trajectory", "csv:t.csv"],
        d.path(),
        &["csv:t.csv reaches 140°", "(134.8°)"],
    );
    // … and on a profile: the edit is refused and the file kept.
    assert!(fes(&["profile", "new", "S-1"], d.path()).status.success());
    refused(
        &[
            "profile",
            "edit",
            "S-1",
            "--set",
            "session.trajectory=csv:t.csv",
        ],
        d.path(),
        &[
            "session.trajectory",
            "reaches 140°",
            "range_of_motion.max_deg (120°)",
        ],
    );
}

/// `run` on a real stimulator without a profile: the new-person limits and a person's
/// id, not the simulated healthy arm's 550 µs, −15…134.8° and `SIM-unimpaired-1`.
#[test]
fn run_on_hardware_uses_the_new_person_limits() {
    use clap::Parser;
    use fes_ilc::headless::run::{RunArgs, run_profile};
    use fes_ilc::limits::{NEW_PERSON_MAX_PW_US, NEW_PERSON_ROM_MAX_DEG, NEW_PERSON_ROM_MIN_DEG};
    #[derive(Parser)]
    struct W {
        #[command(flatten)]
        a: RunArgs,
    }
    let profile = |args: &[&str]| {
        let a = W::parse_from(std::iter::once("run").chain(args.iter().copied())).a;
        let (params, _) = a.validate().unwrap();
        run_profile(&a, &params).unwrap()
    };
    for (dev, max) in [
        ("serial:/dev/ttyUSB0", NEW_PERSON_MAX_PW_US),
        ("rehastim2:/dev/ttyUSB0", NEW_PERSON_MAX_PW_US.min(500)),
        ("rehamove:/dev/ttyUSB0", NEW_PERSON_MAX_PW_US.min(500)),
    ] {
        let p = profile(&["--device", dev]);
        assert_eq!(p.stimulation.max_pw_us, max, "{dev}");
        assert_eq!(p.range_of_motion.min_deg, NEW_PERSON_ROM_MIN_DEG, "{dev}");
        assert_eq!(p.range_of_motion.max_deg, NEW_PERSON_ROM_MAX_DEG, "{dev}");
        assert!(!p.id.starts_with("SIM"), "{dev}: {}", p.id);
    }
    // An explicit maximum and id are the operator's.
    let p = profile(&[
        "--device",
        "serial:/dev/ttyUSB0",
        "--max-pw-us",
        "300",
        "--subject-id",
        "P-7",
    ]);
    assert_eq!((p.stimulation.max_pw_us, p.id.as_str()), (300, "P-7"));
    // The simulated subject keeps its own limits.
    let p = profile(&[]);
    assert_eq!(
        (p.stimulation.max_pw_us, p.id.as_str()),
        (550, "SIM-unimpaired-1")
    );
}

/// `emulate --protocol` is checked by the argument parser: a wrong name is refused with
/// the names it takes, before any pty is opened.
#[test]
fn emulate_refuses_an_unknown_protocol_with_the_ones_it_knows() {
    let d = tempfile::tempdir().unwrap();
    for p in ["sciencemode3", "FSP/1", ""] {
        refused(
            &["emulate", "--protocol", p],
            d.path(),
            &["--protocol", "fsp1", "sciencemode2", "sciencemode4"],
        );
    }
}

/// A rest of 20 minutes is one a profile, `run`, a script step and a protocol all take;
/// one of more than an hour all refuse, in the same words (they had three limits: 600 s
/// for `run`, scripts and protocols, 3600 s for profiles).
#[test]
fn every_front_end_takes_the_same_session_bounds() {
    use clap::Parser;
    use fes_ilc::headless::run::RunArgs;
    use fes_ilc::headless::script::Script;
    use fes_ilc::profile::Profile;
    use fes_ilc::profile::protocol::Protocol;
    #[derive(Parser)]
    struct W {
        #[command(flatten)]
        a: RunArgs,
    }
    let profile = |rest: &str| {
        let mut p = Profile::new_sim("S-1", "stroke-1", fes_ilc::profile::ArmSide::Left).unwrap();
        p.set("session.rest_s", rest)
            .map(|_| ())
            .map_err(|e| e.to_string())
    };
    let run = |rest: &str| {
        let a = W::parse_from(["run", "--rest-s", rest]).a;
        a.validate().map(|_| ()).map_err(|e| e.to_string())
    };
    let script = |rest: &str| {
        let text = format!("profile = \"S-1\"\n[[step]]\nkind = \"session\"\nrest_s = {rest}\n");
        Script::parse(&text, "s.toml", Path::new("."))
            .map(|_| ())
            .map_err(|e| e.to_string())
    };
    let protocol = |rest: &str| {
        let text = format!(
            "name = \"long\"\ntrajectory = \"bell:50\"\nrepetitions = 3\ntrial_s = 24.0\nrest_s = {rest}\n"
        );
        Protocol::parse(&text, "long.toml").map(|_| ())
    };
    for (what, check) in [
        ("profile", &profile as &dyn Fn(&str) -> Result<(), String>),
        ("run", &run),
        ("script", &script),
        ("protocol", &protocol),
    ] {
        assert_eq!(check("1200.0"), Ok(()), "{what}: a 20-minute rest");
        let e = check("4000.0").expect_err(what);
        assert!(e.contains("4000 is outside 0–3600 s"), "{what}: {e}");
    }
}

/// `run`, the app and `demo` share their session options: each refuses a bad one in
/// the same words, before a terminal, a model or a device is touched.
#[test]
fn run_the_app_and_demo_refuse_a_bad_session_option_in_the_same_words() {
    let d = tempfile::tempdir().unwrap();
    for (flag, value, words) in [
        ("--iterations", "0", "1–100"),
        ("--trial-s", "0", "s"),
        ("--rest-s", "4000", "0–3600 s"),
        ("--trajectory", "csv:missing.csv", "missing.csv"),
    ] {
        let said: Vec<String> = [&["run"][..], &["demo"], &[]]
            .iter()
            .map(|front| {
                let args: Vec<&str> = front.iter().copied().chain([flag, value]).collect();
                refused(&args, d.path(), &[flag, words])
            })
            .collect();
        assert_eq!(said[0], said[1], "run and demo, {flag} {value}");
        assert_eq!(said[0], said[2], "run and the app, {flag} {value}");
    }
}

/// A bad angle sensor reads the same in a profile as with `--angle`: one parser of the
/// text, which also checks the baud rate (before, a baud rate that was no number passed
/// both and failed only when the port opened, after the model was ready).
#[test]
fn a_bad_angle_spec_reads_the_same_in_a_profile_and_with_angle() {
    let d = tempfile::tempdir().unwrap();
    assert!(fes(&["profile", "new", "S-1"], d.path()).status.success());
    let out = fes(
        &[
            "profile",
            "edit",
            "S-1",
            "--set",
            "device.stimulator=serial:/dev/ttyUSB0",
        ],
        d.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let file = d.path().join("profiles/S-1.toml");
    let saved = std::fs::read_to_string(&file).unwrap();
    for (angle, says) in [
        ("serial:/dev/ttyUSB1,fast", "bad baud rate 'fast'"),
        ("usb:/dev/ttyUSB1", "expected serial:PATH[,BAUD]"),
        ("lsl:imu:0", "channels are numbered from 1"),
    ] {
        let words = format!("'{angle}': {says}");
        refused(
            &["run", "--device", "serial:/dev/null", "--angle", angle],
            d.path(),
            &["--angle", &words],
        );
        refused(
            &[
                "profile",
                "edit",
                "S-1",
                "--set",
                &format!("device.angle={angle}"),
            ],
            d.path(),
            &["device.angle", &words],
        );
        // The same text written into the file by hand.
        let text = saved.replace(
            "stimulator = \"serial:/dev/ttyUSB0\"",
            &format!("stimulator = \"serial:/dev/ttyUSB0\"\nangle = \"{angle}\""),
        );
        assert_ne!(text, saved);
        std::fs::write(&file, text).unwrap();
        refused(&["profile", "show", "S-1"], d.path(), &["angle", &words]);
        std::fs::write(&file, &saved).unwrap();
    }
    // A good one is kept as typed.
    let out = fes(
        &[
            "profile",
            "edit",
            "S-1",
            "--set",
            "device.angle=serial:/dev/ttyUSB1,9600",
        ],
        d.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(
        text.contains("angle = \"serial:/dev/ttyUSB1,9600\""),
        "{text}"
    );
}
