//! `fes-ilc records list [DIR] | show DIR | export DIR --out FILE.csv|--mat | export
//! --bids DIR` (docs/FORMATS.md).

use crate::files::atomic_write;
use crate::session::record::history::HistoryRow;
use crate::session::record::{SessionRecord, list_records};
use crate::workflow::Folder;
use anyhow::Context;
use clap::{Args, Subcommand};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct RecordsArgs {
    #[command(subcommand)]
    pub command: RecordsCommand,
}

#[derive(Debug, Subcommand)]
pub enum RecordsCommand {
    /// List session records (default: the records directory).
    List {
        /// Records directory to list instead of the default one.
        #[arg(value_name = "DIR")]
        dir: Option<PathBuf>,
    },
    /// Show one record: configuration, status, per-iteration metrics, stops.
    Show {
        /// A record name as `records list` prints it, or a record folder.
        #[arg(value_name = "RECORD")]
        dir: PathBuf,
    },
    /// Export one record as a single tidy CSV (every sample with its iteration's metrics),
    /// as a MATLAB file (`--mat`), records as a BIDS motion dataset (`--bids DIR`), or
    /// with `--profile ID` alone a whole programme as one CSV (one row per session).
    #[command(group(clap::ArgGroup::new("lab_format").args(["bids", "mat"])))]
    Export {
        /// A record name as `records list` prints it, or a record folder (not with
        /// `--bids`, nor with `--mat` into a folder).
        #[arg(value_name = "RECORD")]
        dir: Option<PathBuf>,
        /// The file to write (FILE.csv; FILE.mat with `--mat` and a RECORD; with `--mat`
        /// and no RECORD, the folder that gets one .mat per session).
        #[arg(long, value_name = "FILE.csv")]
        out: Option<PathBuf>,
        /// Overwrite FILE.csv if it exists (never a file inside the record); with
        /// `--bids`, write into a folder that is not empty.
        #[arg(long)]
        force: bool,
        /// Write the records as a BIDS motion dataset into DIR: one sub- per subject,
        /// one ses- per session, one run- per trial (docs/FORMATS.md).
        #[arg(long, value_name = "DIR")]
        bids: Option<PathBuf>,
        /// Write MATLAB files: one struct `session` per record with the samples,
        /// per-iteration metrics, configuration and events (docs/FORMATS.md).
        #[arg(long)]
        mat: bool,
        /// With `--bids` or `--mat` into a folder: only this profile's sessions; alone,
        /// every session of this profile as one session-level CSV (the columns of
        /// `records history`; default ID-sessions.csv in the records directory).
        #[arg(long, value_name = "ID")]
        profile: Option<String>,
    },
    /// A patient's history: one row per session of the profile, newest first, with the
    /// stimulation dose.
    History {
        /// The profile (subject) id.
        #[arg(value_name = "ID")]
        id: String,
        /// The rows as JSON (the field names of summary.json) instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Write a profile's progress across sessions as an SVG picture: error and dose per
    /// session against the day of the programme.
    Progress {
        /// The profile (subject) id.
        #[arg(value_name = "ID")]
        id: String,
        /// The SVG to write (default: ID-progress.svg in the records directory, replaced
        /// each time).
        #[arg(long, value_name = "FILE.svg")]
        out: Option<PathBuf>,
        /// Overwrite an --out file that exists.
        #[arg(long)]
        force: bool,
    },
    /// Write report.svg into the record folder (sessions write it when they end).
    Report {
        /// A record name as `records list` prints it, or a record folder.
        #[arg(value_name = "RECORD")]
        dir: PathBuf,
    },
}

/// Run a `records` subcommand in the records folder (`--records DIR`, resolved).
pub fn run(args: &RecordsArgs, records: &Folder) -> anyhow::Result<()> {
    match &args.command {
        RecordsCommand::List { dir } => {
            let root = match dir {
                Some(d) => d.clone(),
                None => records.dir()?.to_path_buf(),
            };
            let recs = list_records(&root).with_context(|| root.display().to_string())?;
            if recs.is_empty() {
                println!("no session records in {}", root.display());
                return Ok(());
            }
            println!("session records in {}", root.display());
            // The names below are found by `records show NAME` in this directory.
            let show = match dir {
                Some(d) => format!("fes-ilc records show --records {} NAME", d.display()),
                None => "fes-ilc records show NAME".to_string(),
            };
            println!(
                "{:<40} {:<12} {:<10} {:>5} {:>10}",
                "record", "status", "controller", "iter", "final °"
            );
            for d in recs {
                let name = d
                    .file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .to_string();
                match load(&d) {
                    Ok(r) => println!(
                        "{:<40} {:<12} {:<10} {:>5} {:>10}",
                        name,
                        r.status.to_string(),
                        r.config.controller,
                        format!("{}/{}", r.iterations.len(), r.config.iterations),
                        r.session_summary()
                            .map_or("-".into(), |s| format!("{:.2}", s.final_rmse_deg))
                    ),
                    Err(e) => println!("{name:<40} UNREADABLE: {e}"),
                }
            }
            println!("one record in full: {show}");
        }
        RecordsCommand::Show { dir } => {
            let r = load(&find_record(dir, records)?)?;
            let c = &r.config;
            println!("record      {}", r.dir.display());
            println!("status      {}", r.status);
            println!("subject     {}   device {}", c.subject_id, c.device);
            println!(
                "controller  {}   trajectory {}   iterations {}/{}   trial {} s   rest {}",
                c.controller,
                c.trajectory,
                r.iterations.len(),
                c.iterations,
                c.trial_s,
                match c.max_rest_s {
                    Some(m) if m > c.rest_s => format!("{}–{m} s", c.rest_s),
                    _ => format!("{} s", c.rest_s),
                }
            );
            println!(
                "started     {}   software {}   seed {}",
                c.started,
                c.software_version,
                c.seed.map_or("-".into(), |s| s.to_string())
            );
            // The calibration trial's samples are in their own file: counted too.
            let cal = std::fs::read_to_string(r.dir.join(crate::session::record::CALIBRATION_FILE))
                .map_or(0, |t| t.lines().count().saturating_sub(1));
            match cal {
                0 => println!("samples     {}", r.samples.len()),
                n => println!(
                    "samples     {} (and {n} of the calibration trial)",
                    r.samples.len()
                ),
            }
            println!();
            println!(
                "{:>4} {:>12} {:>10} {:>12} {:>11}",
                "it.", "MSE rad²", "RMSE °", "max |e| °", "‖e‖/‖y_d‖"
            );
            for i in &r.iterations {
                println!(
                    "{:>4} {:>12.6} {:>10.3} {:>12.3} {:>11}",
                    i.iteration,
                    i.mse_rad2,
                    i.rmse_deg,
                    i.max_abs_error_deg,
                    if i.normalised_error.is_finite() {
                        format!("{:.4}", i.normalised_error)
                    } else {
                        "-".into()
                    }
                );
            }
            if let Some(s) = r.session_summary() {
                println!();
                println!(
                    "mean RMSE {:.3}°   final RMSE {:.3}°   best {:.3}° (it. {})   {}",
                    s.mean_rmse_deg,
                    s.final_rmse_deg,
                    s.best_rmse_deg,
                    s.best_iteration,
                    s.convergence_text()
                );
            }
            if let Some(f) = &r.summary.fatigue {
                println!("{} — {}", f.message, f.advice);
            }
            if let Some(t) = super::run::rests_text(&r.summary.rest_changes) {
                println!("{t}");
            }
            for line in crate::report::safety_lines(&r) {
                println!("{line}");
            }
            for s in &r.summary.stops {
                println!("STOP at {:.2} s: {}", s.t_s, s.message);
            }
        }
        RecordsCommand::Export {
            profile: Some(id),
            out,
            force,
            bids: None,
            mat: false,
            dir: None,
        } => {
            let root = records.dir()?.to_path_buf();
            let rows = subject_history(&root, id)?;
            let out = programme_output(out.as_deref(), *force, &root, id, "sessions.csv")?;
            crate::session::record::history::write_csv(id, &rows, &out)
                .with_context(|| out.display().to_string())?;
            println!("wrote {} ({} sessions)", out.display(), rows.len());
        }
        RecordsCommand::Export {
            dir,
            out,
            force,
            bids,
            mat,
            profile,
        } => export(
            ExportRequest {
                record: dir.as_deref(),
                out: out.as_deref(),
                force: *force,
                bids: bids.as_deref(),
                mat: *mat,
                profile: profile.as_deref(),
            },
            records,
        )?,
        RecordsCommand::History { id, json } => {
            let root = records.dir()?.to_path_buf();
            let rows = subject_history(&root, id)?;
            if *json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                print!("{}", history_table(id, &root, &rows));
            }
        }
        RecordsCommand::Progress { id, out, force } => {
            let root = records.dir()?.to_path_buf();
            let rows = subject_history(&root, id)?;
            let out = programme_output(out.as_deref(), *force, &root, id, "progress.svg")?;
            crate::report::progress::write_progress_svg(id, &rows, &out)?;
            println!("wrote {} ({} sessions)", out.display(), rows.len());
        }
        RecordsCommand::Report { dir } => {
            let dir = find_record(dir, records)?;
            load(&dir)?;
            let p = crate::report::write_svg_report(&dir)?;
            println!("wrote {}", p.display());
        }
    }
    Ok(())
}

/// Where a programme-wide file goes: `--out` (checked against overwriting), else
/// `ID-SUFFIX` in the records directory (replaced each time).
fn programme_output(
    out: Option<&Path>,
    force: bool,
    root: &Path,
    id: &str,
    suffix: &str,
) -> anyhow::Result<PathBuf> {
    match out {
        Some(o) => {
            super::overwrite::check_output(o, &[], &[], force)?;
            Ok(o.to_path_buf())
        }
        None => Ok(root.join(format!("{id}-{suffix}"))),
    }
}

/// The sessions of profile `id`, newest first; none is an error that says where it looked.
fn subject_history(root: &Path, id: &str) -> anyhow::Result<Vec<HistoryRow>> {
    crate::profile::check_id(id).map_err(|m| anyhow::anyhow!("profile id {m}"))?;
    let rows = crate::session::record::history::history(root, id)?;
    if rows.is_empty() {
        anyhow::bail!(
            "no sessions of '{id}' in {} (`fes-ilc records list` shows the records)",
            root.display()
        );
    }
    Ok(rows)
}

/// `records history` as a table, newest first.
pub fn history_table(id: &str, root: &Path, rows: &[HistoryRow]) -> String {
    use std::fmt::Write as _;
    let opt = |x: Option<f64>, digits: usize| x.map_or("-".into(), |v| format!("{v:.digits$}"));
    let mut s = String::new();
    let _ = writeln!(
        s,
        "history of {id}: {} session(s) in {}, newest first",
        rows.len(),
        root.display()
    );
    let _ = writeln!(
        s,
        "{:<17} {:>3} {:<24} {:<8} {:>5} {:<22} {:<10} {:<17} {:>6} {:>6} {:>6} {:>4} {:>11} {:>7} {:>7} {:>9} {:>8} {:>5}  fatigue",
        "started (UTC)",
        "day",
        "protocol / trajectory",
        "ctrl",
        "tri.",
        "status",
        "model",
        "new-day check",
        "final°",
        "best°",
        "‖e‖",
        "conv",
        "probe b/a°",
        "pulses",
        "stim s",
        "mean/max",
        "µC",
        "guard"
    );
    for r in rows {
        let status = match &r.stop_cause {
            Some(c) if r.status != crate::session::record::RecordStatus::Completed => {
                format!("{} ({c})", r.status)
            }
            _ => r.status.to_string(),
        };
        let _ = writeln!(
            s,
            "{:<17} {:>3} {:<24} {:<8} {:>5} {:<22} {:<10} {:<17} {:>6} {:>6} {:>6} {:>4} {:>11} {:>7} {:>7.1} {:>9} {:>8} {:>5}  {}",
            r.started.get(..16).unwrap_or(&r.started).replace('T', " "),
            r.programme_day,
            match &r.protocol {
                Some(p) => format!("{p} / {}", r.trajectory),
                None => r.trajectory.clone(),
            },
            r.controller,
            format!("{}/{}", r.trials_completed, r.trials_planned),
            status,
            r.model.map_or("-".into(), |m| m.to_string()),
            day_check_cell(r.day_check.as_ref()),
            opt(r.final_rmse_deg, 2),
            opt(r.best_rmse_deg, 2),
            opt(r.final_normalised_error, 3),
            r.convergence_iteration
                .map_or("-".into(), |i| i.to_string()),
            format!(
                "{}/{}",
                opt(r.probe_before_rmse_deg, 1),
                opt(r.probe_after_rmse_deg, 1)
            ),
            r.dose.pulses,
            r.dose.stimulation_s,
            format!(
                "{:.0}/{:.0}",
                r.dose.mean_pulse_width_us, r.dose.max_pulse_width_us
            ),
            opt(r.dose.charge_uc, 1),
            r.guard_episodes,
            r.fatigue.as_deref().unwrap_or("-")
        );
    }
    s
}

/// The new-day check in a few characters: decision, threshold and gain shift.
pub fn day_check_cell(c: Option<&crate::session::day_check::DayCheck>) -> String {
    let pc = |v: Option<f64>| v.map_or("?".into(), |v| format!("{:+.0}", 100.0 * v));
    c.map_or("-".into(), |c| {
        if c.decision == crate::session::day_check::DayDecision::SameDay {
            return c.decision.to_string();
        }
        format!(
            "{} {}/{}%",
            c.decision,
            pc(c.threshold_shift),
            pc(c.gain_shift)
        )
    })
}

/// What `records export` was asked for.
struct ExportRequest<'a> {
    record: Option<&'a Path>,
    out: Option<&'a Path>,
    force: bool,
    bids: Option<&'a Path>,
    mat: bool,
    profile: Option<&'a str>,
}

fn export(q: ExportRequest<'_>, records: &Folder) -> anyhow::Result<()> {
    if let Some(root) = q.bids {
        anyhow::ensure!(
            q.record.is_none() && q.out.is_none(),
            "--bids DIR exports every record (or one profile's, --profile ID): give no RECORD and no --out"
        );
        let non_empty = std::fs::read_dir(root).is_ok_and(|mut d| d.next().is_some());
        anyhow::ensure!(
            !non_empty || q.force,
            "{} is not empty: choose a new folder, or --force to write into it",
            root.display()
        );
        let recs = lab_records(records, q.profile)?;
        let s = crate::lab::bids::export(&recs, root)?;
        println!(
            "wrote the BIDS dataset {} ({} subject(s), {} session(s), {} run(s))",
            root.display(),
            s.subjects,
            s.sessions,
            s.runs
        );
        return Ok(());
    }
    let Some(out) = q.out else {
        anyhow::bail!("give the file to write with --out (or --bids DIR)");
    };
    match (q.record, q.mat) {
        (Some(given), mat) => {
            anyhow::ensure!(
                q.profile.is_none() || !mat,
                "--profile selects records for a folder: give no RECORD with it"
            );
            let dir = find_record(given, records)?;
            super::overwrite::check_output(out, &[], &[&dir], q.force)?;
            let r = load(&dir)?;
            if mat {
                crate::lab::mat::export(&r, out)?;
                println!("wrote {} ({} samples)", out.display(), r.samples.len());
            } else {
                let n = export_csv(&r, out)?;
                println!("wrote {} ({n} rows)", out.display());
            }
        }
        (None, true) => {
            let recs = lab_records(records, q.profile)?;
            std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
            for r in &recs {
                let name = r.dir.file_name().unwrap_or_default().to_string_lossy();
                let file = out.join(format!("{name}.mat"));
                super::overwrite::check_output(&file, &[], &[&r.dir], q.force)?;
                crate::lab::mat::export(r, &file)?;
                println!("wrote {}", file.display());
            }
        }
        (None, false) => anyhow::bail!("name the record to export (`fes-ilc records list`)"),
    }
    Ok(())
}

/// The records an export of many takes: every readable record with samples (only
/// `profile`'s, if given), saying on stderr which it leaves out and why.
fn lab_records(records: &Folder, profile: Option<&str>) -> anyhow::Result<Vec<SessionRecord>> {
    let root = records.dir()?.to_path_buf();
    let mut out = Vec::new();
    for d in list_records(&root).with_context(|| root.display().to_string())? {
        let r = match load(&d) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("fes-ilc: note: left out {}: {e}", d.display());
                continue;
            }
        };
        if profile.is_some_and(|p| p != r.config.subject_id) {
            continue;
        }
        if r.status == crate::session::record::RecordStatus::Running {
            eprintln!(
                "fes-ilc: note: left out {}: its session is still running",
                d.display()
            );
            continue;
        }
        if r.samples.is_empty() {
            eprintln!("fes-ilc: note: left out {}: no trial sample", d.display());
            continue;
        }
        out.push(r);
    }
    anyhow::ensure!(
        !out.is_empty(),
        "no session record to export in {}{}",
        root.display(),
        profile.map_or(String::new(), |p| format!(" for profile {p}"))
    );
    Ok(out)
}

/// Read a record, first taking over the stale lock of a writer that died (saying so on
/// stderr), so a crashed session's folder reads as interrupted and is left clean.
fn load(dir: &Path) -> Result<SessionRecord, crate::session::record::RecordError> {
    match crate::session::record_lock::take_over_stale(dir) {
        Ok(Some(t)) => eprintln!("fes-ilc: note: {}: {t}", dir.display()),
        Ok(None) => {}
        Err(e) => eprintln!(
            "fes-ilc: note: {}: a stale writer lock could not be taken over: {e}",
            dir.display()
        ),
    }
    SessionRecord::load(dir)
}

/// A record folder from what the operator typed: a path to a record, or a name as
/// `records list` prints it (looked up in the records directory).
pub fn find_record(given: &Path, records: &Folder) -> anyhow::Result<PathBuf> {
    if given.join("summary.json").is_file() {
        return Ok(given.to_path_buf());
    }
    let is_name = given.components().count() == 1 && !given.is_absolute();
    if is_name {
        let root = records.dir()?.to_path_buf();
        let p = root.join(given);
        if p.join("summary.json").is_file() {
            return Ok(p);
        }
        anyhow::bail!(
            "no session record '{}' in {} (`fes-ilc records list` shows the names)",
            given.display(),
            root.display()
        );
    }
    anyhow::bail!(
        "{}: not a fes-ilc session record (no summary.json)",
        given.display()
    )
}

/// Header of the tidy export.
/// `t_s` is session time; `trial_t_s` = (k − 1)·Ts is the time within the trial (0 at
/// each trial's first sample, the time of its y_d value), the axis to overlay iterations on.
pub const EXPORT_HEADER: &str = "subject_id,controller,trajectory,iteration,k,t_s,trial_t_s,desired_deg,angle_deg,error_deg,pulse_width_us,control_signal,iteration_mse_rad2,iteration_rmse_deg,iteration_max_abs_error_deg,iteration_normalised_error";

/// One tidy CSV: a row per sample, with its iteration's metrics repeated (empty for an
/// unfinished iteration). Written atomically, mode 0600. Returns the number of rows.
pub fn export_csv(r: &SessionRecord, out: &Path) -> anyhow::Result<usize> {
    let metrics: HashMap<usize, _> = r.iterations.iter().map(|i| (i.iteration, *i)).collect();
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(EXPORT_HEADER.split(','))?;
    let f = |x: f64| {
        if x.is_finite() {
            format!("{x}")
        } else {
            String::new()
        }
    };
    for s in &r.samples {
        let m = metrics.get(&s.iteration);
        w.write_record([
            r.config.subject_id.clone(),
            r.config.controller.clone(),
            r.config.trajectory.clone(),
            s.iteration.to_string(),
            s.k.to_string(),
            f(s.t_s),
            f(s.k.saturating_sub(1) as f64 * crate::signal::TS_S),
            f(s.desired_deg),
            f(s.angle_deg),
            f(s.desired_deg - s.angle_deg),
            f(s.pulse_width_us),
            f(s.control_signal),
            m.map_or(String::new(), |m| f(m.mse_rad2)),
            m.map_or(String::new(), |m| f(m.rmse_deg)),
            m.map_or(String::new(), |m| f(m.max_abs_error_deg)),
            m.map_or(String::new(), |m| f(m.normalised_error)),
        ])?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?;
    atomic_write(out, &bytes, false).with_context(|| out.display().to_string())?;
    Ok(r.samples.len())
}
