//! Profiles: the examples validate; bad files give one-line errors naming file, line and
//! field, a non-zero exit, and stay untouched.

use fes_ilc::profile::{Profile, ProfileStore};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_fes-ilc");

fn run(dir: &Path, args: &[&str]) -> Output {
    Command::new(BIN)
        .arg("--profiles")
        .arg(dir)
        .args(args)
        .env_remove("FES_ILC_PROFILES")
        .output()
        .unwrap()
}

fn examples() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("profiles")
}

#[test]
fn profile_examples_validate() {
    let ids = [
        ("unimpaired-1", "SIM-U1"),
        ("unimpaired-2", "SIM-U2"),
        ("stroke-1", "SIM-S1"),
        ("stroke-2", "SIM-S2"),
    ];
    for (file, id) in ids {
        let p = Profile::load(&examples().join(format!("{file}.toml"))).unwrap();
        assert_eq!(p.id, id);
        assert_eq!(p.device.stimulator, format!("sim:{file}"));
        assert_eq!(p.session.iterations, 10);
        assert!(p.stimulation.max_pw_us <= 1000);
        // The store finds them by id although the files are named after the subject.
        assert_eq!(ProfileStore::new(examples()).load(id).unwrap(), p);
    }
}

const GOOD: &str = r#"schema_version = 1
id = "S-017"
arm = "left"

[device]
stimulator = "sim:stroke-1"

[stimulation]
max_pw_us = 600
rate_limit_us_per_sample = 20.0

[range_of_motion]
min_deg = -10.0
max_deg = 110.0

[controller]
name = "npoilc"

[session]
trajectory = "bell:50"
iterations = 10
trial_s = 24.0
rest_s = 15.0
"#;

/// Write `text` as S-017.toml, run `profile show`, check the error and that the file is
/// unchanged.
fn expect_error(text: &str, line: usize, field: &str, words: &str) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("S-017.toml");
    std::fs::write(&path, text).unwrap();
    let mtime = std::fs::metadata(&path).unwrap().modified().unwrap();
    for args in [
        &["profile", "show", "S-017"][..],
        &["profile", "edit", "S-017", "--set", "arm=right"][..],
    ] {
        let out = run(dir.path(), args);
        let err = String::from_utf8(out.stderr).unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        let want = format!("{}:{line}: field '{field}'", path.display());
        assert!(err.contains(&want), "want '{want}' in: {err}");
        assert!(err.contains(words), "want '{words}' in: {err}");
    }
    assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
    assert_eq!(std::fs::metadata(&path).unwrap().modified().unwrap(), mtime);
    assert!(!dir.path().join("S-017.toml.bak").exists());
}

#[test]
fn profile_good_text_parses() {
    Profile::parse(GOOD, "S-017.toml").unwrap();
}

#[test]
fn profile_wrong_type_names_line_and_field() {
    let text = GOOD.replace("max_pw_us = 600", "max_pw_us = \"lots\"");
    expect_error(&text, 9, "max_pw_us", "invalid type");
}

#[test]
fn profile_unknown_field_names_line_and_field() {
    let text = GOOD.replace("[range_of_motion]\n", "[range_of_motion]\nmax_speed = 3\n");
    expect_error(&text, 13, "max_speed", "unknown field");
}

#[test]
fn profile_above_hard_limit_names_line_and_field() {
    let text = GOOD.replace("max_pw_us = 600", "max_pw_us = 1200");
    expect_error(
        &text,
        9,
        "max_pw_us",
        "1200 is above the 1000 µs hard limit",
    );
}

#[test]
fn profile_missing_field_names_section() {
    let text = GOOD.replace("rest_s = 15.0\n", "");
    expect_error(&text, 19, "rest_s", "missing field");
}

#[test]
fn profile_bad_value_in_section() {
    let text = GOOD.replace("arm = \"left\"", "arm = \"middle\"");
    expect_error(&text, 3, "arm", "unknown variant");
}

#[test]
fn profile_missing_file_is_one_line_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = run(dir.path(), &["profile", "show", "S-404"]);
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(err.trim_end().lines().count(), 1);
    assert!(err.contains("S-404") && err.contains("not found"), "{err}");
    // A missing file is never created with defaults.
    assert!(!dir.path().join("S-404.toml").exists());
}

#[test]
fn profile_syntax_error_names_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("S-017.toml");
    let text = GOOD.replace("iterations = 10", "iterations = = 10");
    std::fs::write(&path, &text).unwrap();
    let out = run(dir.path(), &["profile", "show", "S-017"]);
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains(&format!("{}:21:", path.display())), "{err}");
    assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
}

#[test]
fn profile_lifecycle_new_edit_show_delete() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("profiles");
    let out = run(
        &d,
        &[
            "profile",
            "new",
            "S-001",
            "--subject",
            "stroke-2",
            "--arm",
            "right",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let path = d.join("S-001.toml");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(
            std::fs::metadata(&path).unwrap().permissions().mode() & 0o777,
            0o600
        );
        assert_eq!(
            std::fs::metadata(&d).unwrap().permissions().mode() & 0o777,
            0o700
        );
    }
    // Creating it again fails and leaves it alone.
    let before = std::fs::read(&path).unwrap();
    let out = run(&d, &["profile", "new", "S-001"]);
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(std::fs::read(&path).unwrap(), before);

    let out = run(
        &d,
        &[
            "profile",
            "edit",
            "S-001",
            "--set",
            "stimulation.max_pw_us=650",
            "--set",
            "session.trajectory=bell:40",
            "--set",
            "controller.gains.kp_us_per_deg=0.5",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let p = Profile::load(&path).unwrap();
    assert_eq!(p.stimulation.max_pw_us, 650);
    assert_eq!(p.session.trajectory, "bell:40");
    assert_eq!(p.controller.gains["kp_us_per_deg"], 0.5);
    assert_eq!(std::fs::read(d.join("S-001.toml.bak")).unwrap(), before);

    // A bad edit changes nothing.
    let good = std::fs::read(&path).unwrap();
    let out = run(
        &d,
        &[
            "profile",
            "edit",
            "S-001",
            "--set",
            "stimulation.max_pw_us=1001",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("max_pw_us") && err.contains("1000 µs hard limit"),
        "{err}"
    );
    assert_eq!(std::fs::read(&path).unwrap(), good);

    let out = run(&d, &["profile", "show", "S-001"]);
    assert!(
        String::from_utf8(out.stdout)
            .unwrap()
            .contains("max_pw_us = 650")
    );
    let out = run(&d, &["profile", "list"]);
    assert!(String::from_utf8(out.stdout).unwrap().contains("S-001"));

    // Delete needs --yes when not interactive.
    let out = Command::new(BIN)
        .arg("--profiles")
        .arg(&d)
        .args(["profile", "delete", "S-001"])
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(path.exists());
    let out = run(&d, &["profile", "delete", "S-001", "--yes"]);
    assert!(out.status.success());
    assert!(!path.exists());
}

#[test]
fn profile_newer_schema_is_refused() {
    let text = GOOD.replace("schema_version = 1", "schema_version = 2");
    let e = Profile::parse(&text, "S-017.toml").unwrap_err().to_string();
    assert!(e.starts_with("S-017.toml:1: field 'schema_version'"), "{e}");
    assert!(e.contains("newer"), "{e}");
}

#[test]
fn profile_env_var_sets_the_directory() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(BIN)
        .args(["profile", "new", "S-002"])
        .env("FES_ILC_PROFILES", dir.path())
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(dir.path().join("S-002.toml").exists());
}

#[test]
fn duplicate_profile_ids_are_refused_everywhere() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let text = std::fs::read_to_string(examples().join("stroke-1.toml")).unwrap();
    std::fs::write(
        d.join("low.toml"),
        text.replace("max_pw_us = 600", "max_pw_us = 300"),
    )
    .unwrap();
    std::fs::write(
        d.join("high.toml"),
        text.replace("max_pw_us = 600", "max_pw_us = 900"),
    )
    .unwrap();
    let out = run(d, &["profile", "show", "SIM-S1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("used by 2 files"), "{err}");
    assert!(
        err.contains("high.toml") && err.contains("low.toml"),
        "{err}"
    );
    // The listing shows both, each with the error; the store refuses to load either.
    let store = ProfileStore::new(d);
    let listed = store.list().unwrap();
    assert_eq!(listed.len(), 2);
    assert!(listed.iter().all(|l| l.profile.is_err()), "{listed:?}");
    assert!(store.load("SIM-S1").is_err());
    let out = run(d, &["profile", "list"]);
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(text.contains("used by 2 files"), "{text}");
}

/// A profile whose file name differs from its id (a file renamed by hand, the repo's
/// examples named after their subject) can be edited in place: by its id, including a
/// new id; by its file name the error says which id to use.
#[test]
fn a_profile_named_otherwise_than_its_id_is_edited_in_place() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("profiles");
    assert!(run(&d, &["profile", "new", "S-1"]).status.success());
    std::fs::rename(d.join("S-1.toml"), d.join("arm-left.toml")).unwrap();

    let out = run(&d, &["profile", "edit", "S-1", "--set", "arm=right"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(d.join("arm-left.toml")).unwrap();
    assert!(text.contains("arm = \"right\""), "{text}");

    // By the file name: refused, naming the file and the id to use.
    let out = run(&d, &["profile", "edit", "arm-left", "--set", "arm=left"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("arm-left.toml holds profile 'S-1'"), "{err}");
    assert!(err.contains("use 'S-1'"), "{err}");

    // A new id goes into the same file; the name is kept, nothing else is created.
    let out = run(&d, &["profile", "edit", "S-1", "--set", "id=S-2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(d.join("arm-left.toml")).unwrap();
    assert!(text.contains("id = \"S-2\""), "{text}");
    assert!(!d.join("S-2.toml").exists() && !d.join("S-1.toml").exists());
    let out = run(&d, &["profile", "show", "S-2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // An id another file already uses is refused, both files unchanged.
    assert!(run(&d, &["profile", "new", "S-3"]).status.success());
    let before = std::fs::read(d.join("arm-left.toml")).unwrap();
    let out = run(&d, &["profile", "edit", "S-2", "--set", "id=S-3"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("S-3") && err.contains("already exists"),
        "{err}"
    );
    assert_eq!(std::fs::read(d.join("arm-left.toml")).unwrap(), before);
}

#[test]
fn profile_unknown_controller_names_line_and_field() {
    let text = GOOD.replace("name = \"npoilc\"", "name = \"magic\"");
    expect_error(&text, 17, "name", "unknown controller 'magic'");
}

#[test]
fn profile_unknown_gain_key_names_line_and_field() {
    let text = GOOD.replace(
        "name = \"npoilc\"\n",
        "name = \"npoilc\"\ngains = { kp = 0.5 }\n",
    );
    expect_error(&text, 18, "kp", "unknown gain 'kp'");
}

/// A `csv:` trajectory whose file is missing is reported by `show`, refused by `edit`
/// (nothing saved) and by `script --check`, before any step writes into the profile.
#[test]
fn a_missing_csv_trajectory_is_refused_up_front() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let text = GOOD.replace("bell:50", "csv:/nonexistent/traj.csv");
    let path = d.join("S-017.toml");
    std::fs::write(&path, &text).unwrap();
    for args in [
        &["profile", "show", "S-017"][..],
        &["profile", "edit", "S-017", "--set", "arm=right"][..],
    ] {
        let out = run(d, args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains("session.trajectory") && err.contains("/nonexistent/traj.csv"),
            "{err}"
        );
    }
    assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
    // Fixing it with edit works (the file can still be loaded).
    let out = run(
        d,
        &[
            "profile",
            "edit",
            "S-017",
            "--set",
            "session.trajectory=bell:40",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::write(&path, &text).unwrap();
    let script = d.join("s.toml");
    std::fs::write(
        &script,
        "profile = \"S-017\"\n[[step]]\nkind = \"zero\"\n[[step]]\nkind = \"model\"\nsignals = 4\n[[step]]\nkind = \"session\"\n",
    )
    .unwrap();
    let out = Command::new(BIN)
        .arg("--profiles")
        .arg(d)
        .arg("--records")
        .arg(d.join("records"))
        .args(["script", script.to_str().unwrap(), "--check"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("/nonexistent/traj.csv"), "{err}");
    assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
}

/// `profile edit --set device.stimulator=…` applies the same device-change rule as the
/// TUI: a simulated arm's limits never follow the profile onto a person.
#[test]
fn a_device_edit_moves_the_limits_like_the_tui() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ok = |args: &[&str]| {
        let out = run(dir, args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let refused = |args: &[&str], words: &[&str]| {
        let out = run(dir, args);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        for w in words {
            assert!(err.contains(w), "'{w}' missing in: {err}");
        }
    };
    let load = |id: &str| ProfileStore::new(dir).load(id).unwrap();
    ok(&["profile", "new", "S-1", "--subject", "stroke-1"]);
    assert_eq!(load("S-1").stimulation.max_pw_us, 600);
    let said = ok(&[
        "profile",
        "edit",
        "S-1",
        "--set",
        "device.stimulator=serial:/dev/ttyUSB0",
    ]);
    let p = load("S-1");
    assert_eq!(p.stimulation.max_pw_us, 400, "{said}");
    assert_eq!(
        (p.range_of_motion.min_deg, p.range_of_motion.max_deg),
        (-10.0, 90.0)
    );
    assert!(said.contains("max_pw_us 600 → 400 µs"), "{said}");
    // Hand-set limits of a simulated arm do not follow either.
    ok(&["profile", "new", "S-2", "--subject", "stroke-1"]);
    ok(&[
        "profile",
        "edit",
        "S-2",
        "--set",
        "stimulation.max_pw_us=700",
        "--set",
        "range_of_motion.max_deg=125",
    ]);
    ok(&[
        "profile",
        "edit",
        "S-2",
        "--set",
        "device.stimulator=serial:/dev/ttyUSB0",
    ]);
    let p = load("S-2");
    assert_eq!(
        (p.stimulation.max_pw_us, p.range_of_motion.max_deg),
        (400, 90.0)
    );
    // A RehaStim2 needs a current, and its 500 µs maximum holds.
    ok(&["profile", "new", "S-3", "--subject", "stroke-1"]);
    let before = std::fs::read(dir.join("S-3.toml")).unwrap();
    refused(
        &[
            "profile",
            "edit",
            "S-3",
            "--set",
            "device.stimulator=rehastim2:/dev/ttyUSB0",
        ],
        &["stimulation.current_ma", "RehaStim2 needs a current"],
    );
    assert_eq!(
        std::fs::read(dir.join("S-3.toml")).unwrap(),
        before,
        "nothing saved"
    );
    ok(&[
        "profile",
        "edit",
        "S-3",
        "--set",
        "device.stimulator=rehastim2:/dev/ttyUSB0",
        "--set",
        "stimulation.current_ma=30",
    ]);
    let p = load("S-3");
    assert!(
        p.stimulation.max_pw_us <= 500,
        "{}",
        p.stimulation.max_pw_us
    );
    assert_eq!(p.stimulation.current_ma, Some(30.0));
    ok(&[
        "profile",
        "edit",
        "S-3",
        "--set",
        "stimulation.max_pw_us=480",
    ]);
    ok(&[
        "profile",
        "edit",
        "S-3",
        "--set",
        "device.stimulator=rehamove:/dev/ttyUSB1",
    ]);
    assert_eq!(
        load("S-3").stimulation.max_pw_us,
        480,
        "hand-set on hardware stays"
    );
    // A trajectory that no longer fits the new range refuses the move.
    ok(&["profile", "new", "S-4", "--subject", "stroke-1"]);
    ok(&[
        "profile",
        "edit",
        "S-4",
        "--set",
        "session.trajectory=bell:100",
    ]);
    refused(
        &[
            "profile",
            "edit",
            "S-4",
            "--set",
            "device.stimulator=serial:/dev/ttyUSB0",
        ],
        &[
            "session.trajectory",
            "reaches 100°",
            "(90°)",
            "after moving to serial:/dev/ttyUSB0",
        ],
    );
}
