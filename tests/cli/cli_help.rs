//! Help texts: every argument described, one default controller
//! stated once, examples, negative numbers reach the range checks.

use crate::common;
use common::bin;

fn walk(cmd: &clap::Command, path: &str, out: &mut Vec<String>) {
    for a in cmd.get_arguments() {
        let id = a.get_id().as_str();
        if id == "help" || id == "version" {
            continue;
        }
        if a.get_help().is_none() && a.get_long_help().is_none() {
            out.push(format!("{path} {id}"));
        }
    }
    for s in cmd.get_subcommands() {
        if s.get_name() == "help" {
            continue;
        }
        walk(s, &format!("{path} {}", s.get_name()), out);
    }
}

#[test]
fn every_argument_of_every_command_has_a_description() {
    let mut missing = vec![];
    let mut cmd = fes_ilc::cli::command();
    cmd.build();
    walk(&cmd, "fes-ilc", &mut missing);
    assert!(missing.is_empty(), "arguments without help: {missing:#?}");
}

fn help(args: &[&str]) -> String {
    let out = bin().args(args).arg("--help").output().unwrap();
    assert!(out.status.success());
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn the_default_controller_is_stated_once_and_is_the_profiles_default() {
    let d = fes_ilc::control::factory::DEFAULT_CONTROLLER;
    for args in [&[][..], &["run"], &["demo"]] {
        let h = help(args);
        // The --controller entry: its first line and the lines up to the next option.
        let mut lines = h.lines().skip_while(|l| !l.contains("--controller <"));
        let first = lines
            .next()
            .unwrap_or_else(|| panic!("{args:?}: no --controller in\n{h}"));
        let line: String = std::iter::once(first)
            .chain(lines.take_while(|l| !l.trim_start().starts_with('-')))
            .collect::<Vec<_>>()
            .join("\n");
        assert_eq!(line.matches("default").count(), 1, "{args:?}: {line}");
        assert!(
            line.contains(&format!("[default: {d}]")),
            "{args:?}: {line}"
        );
    }
    // The prose of the top-level help names the same default.
    let top = help(&[]);
    let default_named = format!("{} by default", d.name().to_uppercase());
    let default_named_paren = format!("{}) by default", d.name().to_uppercase());
    assert!(
        top.contains(&default_named) || top.contains(&default_named_paren),
        "the top-level help does not say {default_named}:\n{top}"
    );
    for other in ["NOILC", "NPOILC", "PPOILC", "PDILC"] {
        if other != d.name().to_uppercase() {
            assert!(
                !top.contains(&format!("{other} by default"))
                    && !top.contains(&format!("({other}) by default")),
                "the top-level help names {other} as the default:\n{top}"
            );
        }
    }
    let p = fes_ilc::profile::Profile::new_sim("S-1", "stroke-1", fes_ilc::profile::ArmSide::Left)
        .unwrap();
    assert_eq!(
        p.controller.name,
        d.name(),
        "a new profile uses another default"
    );
}

#[test]
fn top_level_and_run_help_have_examples_and_say_the_app_opens_alone() {
    let top = help(&[]);
    assert!(top.contains("Examples:"), "{top}");
    assert!(top.contains("without a subcommand opens the app"), "{top}");
    assert!(top.contains("--models <DIR>"), "{top}");
    let run = help(&["run"]);
    assert!(run.contains("Examples:"), "{run}");
    assert!(run.contains("--models <DIR>"), "{run}");
}

#[test]
fn a_negative_number_gets_the_range_message() {
    let out = bin()
        .args([
            "run",
            "--rest-s",
            "-5",
            "--model",
            "/nonexistent/model.json",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--rest-s -5 is outside 0–3600 s"), "{err}");
    assert!(!err.contains("unexpected argument"), "{err}");
}
