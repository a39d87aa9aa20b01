//! `fes-ilc compare` text report: 100 columns, integer convergence,
//! a diverging controller reported as not converged.

use clap::Parser;
use fes_ilc::control::ControllerKind;
use fes_ilc::headless::compare::{CaseResult, CompareArgs, TEXT_WIDTH, tables};
use fes_ilc::signal::{IterationMetrics, SessionSummary};

#[derive(Parser)]
struct W {
    #[command(flatten)]
    a: CompareArgs,
}

/// A case whose per-iteration RMSE is `rmse` (degrees), summarised like a session.
fn case(controller: ControllerKind, subject: &str, trajectory: &str, rmse: &[f64]) -> CaseResult {
    let its: Vec<IterationMetrics> = rmse
        .iter()
        .enumerate()
        .map(|(i, r)| IterationMetrics::from_error(i + 1, &[r.to_radians()]))
        .collect();
    let s = SessionSummary::from_iterations(&its).unwrap();
    CaseResult {
        controller,
        subject: subject.into(),
        trajectory: trajectory.into(),
        iterations: its.len(),
        completed: true,
        stopped: None,
        final_rmse_deg: Some(s.final_rmse_deg),
        mean_rmse_deg: Some(s.mean_rmse_deg),
        best_rmse_deg: Some(s.best_rmse_deg),
        convergence_iteration: s.convergence_iteration,
        rmse_deg: rmse.to_vec(),
        update_ms_max: 20.0,
        seconds: 1.0,
    }
}

fn all_cases(a: &CompareArgs) -> Vec<CaseResult> {
    let mut v = vec![];
    for c in &a.controllers {
        for s in &a.subjects {
            for t in &a.trajectories {
                let rmse: &[f64] = if *c == ControllerKind::Pdilc {
                    // Diverging: the error grows every trial (27° at the end).
                    &[6.0, 9.0, 14.0, 20.0, 27.0]
                } else {
                    &[12.0, 5.0, 3.0, 2.5, 2.4]
                };
                v.push(case(*c, s, &t.to_string(), rmse));
            }
        }
    }
    let last = v.len() - 1;
    v[last].completed = false;
    v[last].stopped = Some(
        "range of motion: the angle 121.3° left the profile's range −10…110° for 3 samples \
         in a row (stimulation stopped at once)"
            .into(),
    );
    v
}

#[test]
fn every_line_fits_100_columns_with_all_controllers_subjects_and_trajectories() {
    let a = W::parse_from(["compare"]).a;
    let text = tables(&a, &all_cases(&a));
    for l in text.lines() {
        assert!(
            l.chars().count() <= TEXT_WIDTH,
            "{} columns: {l}\n{text}",
            l.chars().count()
        );
    }
    // Every case is still there: 5 controllers × 3 trajectories rows, 4 subject columns.
    assert!(text.contains("npoilc-paper bell:35"), "{text}");
    assert!(text.contains("s2 = stroke-2"), "{text}");
}

#[test]
fn convergence_is_an_integer_and_a_diverging_controller_has_not_converged() {
    let a = W::parse_from(["compare"]).a;
    let text = tables(&a, &all_cases(&a));
    let t5 = text.split("Table 5").nth(1).unwrap();
    let row = |prefix: &str| {
        t5.lines()
            .find(|l| l.starts_with(prefix))
            .unwrap_or_else(|| panic!("no {prefix} row in {t5}"))
            .to_string()
    };
    // 144, 25, 9, 6.25, 5.76 → peak at 1, first ≤ 28.8 is iteration 2: "2", not "2.0".
    let npoilc = row("npoilc       bell:50");
    let cells: Vec<&str> = npoilc.split_whitespace().collect();
    assert_eq!(&cells[2..6], &["2", "2", "2", "2"], "{npoilc}");
    let pdilc = row("pdilc        bell:50");
    let cells: Vec<&str> = pdilc.split_whitespace().collect();
    assert_eq!(&cells[2..7], &["—", "—", "—", "—", "—"], "{pdilc}");
    assert!(t5.contains("not converged"), "{t5}");
}
