//! `fes-ilc identify`: repeated identification as in the paper's Table 2, or
//! identification from a recorded CSV data set.

use crate::model::Lad;
use crate::model::identify::{Identified, IdentifyConfig, Irc, IrcKind, identify, split_by_signal};
use crate::model::pretrain::{PretrainConfig, identify_all, simulate_subject};
use crate::model::{ModelError, Trial};
use crate::plant::SubjectParams;
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone, clap::Args)]
pub struct IdentifyArgs {
    /// Number of repeated identifications (each with a fresh data set).
    #[arg(long, default_value_t = 10)]
    pub repeats: usize,
    /// Seed of the simulated data and the training (results are reproducible from it).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated subject (built-in name or TOML file).
    #[arg(long, default_value = crate::plant::DEFAULT_SUBJECT)]
    pub subject: String,
    /// Signals per repeat.
    #[arg(long, default_value_t = 200)]
    pub signals: usize,
    /// Length of each signal (s).
    #[arg(long, default_value_t = crate::signal::DEFAULT_TRIAL_SECONDS)]
    pub signal_seconds: f64,
    /// Identify from a long-format CSV (columns signal,u_us,y_rad[,split]) instead.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// With --data: save the identified model here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite `--out` if it exists (never the `--data` file).
    #[arg(long)]
    pub force: bool,
    /// Accuracy ε of the recursion (rad²): stop once the test e_MSE is at or below it.
    /// Default: 1e-3 for the repeated identification (Table 2); none with --data, which
    /// recurses while a recursion still improves the test e_MSE.
    #[arg(long)]
    pub epsilon: Option<f64>,
    /// One JSON object per line; the last line is the summary.
    #[arg(long)]
    pub json: bool,
}

/// Accuracy ε of the repeated identification (rad², the Table 2 criterion).
pub const TABLE2_EPSILON_RAD2: f64 = 1e-3;

/// Recursion cap of `identify --data`: it stops earlier once a recursion gains less
/// than `IdentifyConfig::min_gain`.
pub const DATA_MAX_RECURSIONS: usize = 8;

/// Which part of the split a CSV signal belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplitTag {
    Train,
    Test,
}

/// A loaded data set: trials in order of first appearance, with optional split tags.
#[derive(Debug, Clone)]
pub struct CsvData {
    pub names: Vec<String>,
    pub trials: Vec<Trial>,
    pub split: Option<Vec<SplitTag>>,
}

/// Load a long-format CSV: `signal`, `u_us`, `y_rad`, optional `split` (train/test).
pub fn load_csv(path: &Path) -> Result<CsvData, ModelError> {
    let p = path.display().to_string();
    let err = |line: usize, msg: String| ModelError::Data {
        path: p.clone(),
        line,
        msg,
    };
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| err(0, format!("cannot open: {e}")))?;
    let headers = rdr
        .headers()
        .map_err(|e| err(1, crate::model::csv_message(&e, &[])))?
        .clone();
    let col = |name: &str| headers.iter().position(|h| h.eq_ignore_ascii_case(name));
    let (Some(cs), Some(cu), Some(cy)) = (col("signal"), col("u_us"), col("y_rad")) else {
        return Err(err(
            1,
            format!(
                "header must have columns signal,u_us,y_rad[,split]; found '{}'",
                headers.iter().collect::<Vec<_>>().join(",")
            ),
        ));
    };
    let csplit = col("split");
    let mut names: Vec<String> = Vec::new();
    let mut index = std::collections::HashMap::new();
    let mut trials: Vec<Trial> = Vec::new();
    let mut tags: Vec<Option<SplitTag>> = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| {
            let line = e.position().map(|p| p.line() as usize).unwrap_or(0);
            err(line, crate::model::csv_message(&e, &[]))
        })?;
        let line = rec.position().map(|p| p.line() as usize).unwrap_or(0);
        let field = |c: usize, what: &str| {
            rec.get(c)
                .ok_or_else(|| err(line, format!("missing {what}")))
        };
        let sig = field(cs, "signal")?.to_string();
        let num = |c: usize, what: &str| -> Result<f64, ModelError> {
            let s = field(c, what)?;
            let v: f64 = s
                .parse()
                .map_err(|_| err(line, format!("{what} {s:?} is not a number")))?;
            if !v.is_finite() {
                return Err(err(line, format!("{what} is not finite")));
            }
            Ok(v)
        };
        let u = num(cu, "u_us")?;
        if !(0.0..=crate::limits::hard_max_pw_us()).contains(&u) {
            return Err(err(
                line,
                format!(
                    "u_us {} outside 0…{} µs",
                    crate::numfmt::Num(u),
                    crate::limits::HARD_MAX_PW_US
                ),
            ));
        }
        let y = num(cy, "y_rad")?;
        let tag = match csplit {
            Some(c) => match field(c, "split")?.to_ascii_lowercase().as_str() {
                "train" => Some(SplitTag::Train),
                "test" => Some(SplitTag::Test),
                other => {
                    return Err(err(
                        line,
                        format!("split {other:?} must be \"train\" or \"test\""),
                    ));
                }
            },
            None => None,
        };
        let i = *index.entry(sig.clone()).or_insert_with(|| {
            names.push(sig.clone());
            trials.push(Trial {
                u_us: vec![],
                y_rad: vec![],
            });
            tags.push(tag);
            trials.len() - 1
        });
        if tags[i] != tag {
            return Err(err(line, format!("signal {sig:?} changes its split")));
        }
        trials[i].u_us.push(u);
        trials[i].y_rad.push(y);
    }
    if trials.len() < 3 {
        return Err(err(
            0,
            format!("need at least 3 signals, found {}", trials.len()),
        ));
    }
    let split = if csplit.is_some() {
        Some(
            tags.into_iter()
                .map(|t| t.unwrap_or(SplitTag::Train))
                .collect(),
        )
    } else {
        None
    };
    Ok(CsvData {
        names,
        trials,
        split,
    })
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return f64::NAN;
    }
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn emit(json: bool, v: serde_json::Value) {
    if json {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "{v}");
        let _ = out.flush();
    }
}

/// Identification from a CSV file; returns the summary object.
pub fn run_data(
    path: &Path,
    out: Option<&Path>,
    seed: u64,
    epsilon_rad2: f64,
    json: bool,
) -> anyhow::Result<serde_json::Value> {
    let t0 = Instant::now();
    let data = load_csv(path)?;
    let load_seconds = t0.elapsed().as_secs_f64();
    let samples: usize = data.trials.iter().map(|t| t.u_us.len()).sum();
    let cfg = IdentifyConfig {
        seed,
        epsilon_rad2,
        max_recursions: DATA_MAX_RECURSIONS,
        ..IdentifyConfig::default()
    };
    let ts = crate::signal::TS_S;
    let (model, nn, poly, n_train, n_test) = match &data.split {
        None => {
            let (tr, _va, te) = split_by_signal(data.trials.len(), seed);
            let (m, nn, poly) = identify_all(
                &data.trials,
                &[],
                &cfg,
                ts,
                json!({"data": path.display().to_string()}),
                vec![],
                &mut |e| emit(json, serde_json::to_value(&e).unwrap_or_default()),
            )?;
            (m, nn, poly, tr.len(), te.len())
        }
        Some(tags) => {
            let train_all: Vec<&Trial> = data
                .trials
                .iter()
                .zip(tags)
                .filter(|(_, t)| **t == SplitTag::Train)
                .map(|(t, _)| t)
                .collect();
            let test: Vec<&Trial> = data
                .trials
                .iter()
                .zip(tags)
                .filter(|(_, t)| **t == SplitTag::Test)
                .map(|(t, _)| t)
                .collect();
            if train_all.len() < 2 || test.is_empty() {
                anyhow::bail!(
                    "{}: need at least 2 train and 1 test signal",
                    path.display()
                );
            }
            // Hold out 15/85 of the training signals for early stopping.
            let owned: Vec<Trial> = train_all.iter().map(|t| (*t).clone()).collect();
            let (m, nn, poly) = identify_all_with_val(&owned, &test, &cfg, ts, path, json)?;
            (m, nn, poly, train_all.len(), test.len())
        }
    };
    if let Some(o) = out {
        model.save(o)?;
    }
    Ok(json!({
        "event": "summary",
        "data": path.display().to_string(),
        "signals": data.trials.len(),
        "train_signals": n_train,
        "test_signals": n_test,
        "samples": samples,
        "recursions": nn.recursions(),
        "e_mse_rad2": nn.e_mse_rad2,
        "poly_recursions": poly.recursions(),
        "poly_e_mse_rad2": poly.e_mse_rad2,
        "lad_poles": nn.reports.last().map(|r| r.poles.clone()),
        "lad": lad_json(&nn.lad),
        "recruitment_curve": curve_json(&nn.irc, model.u_max_us),
        "poly_lad": lad_json(&poly.lad),
        "poly_recruitment_curve": curve_json(&poly.irc, model.u_max_us),
        "load_seconds": load_seconds,
        "stage_seconds": stage_totals(&nn, &poly),
        "seconds": t0.elapsed().as_secs_f64(),
    }))
}

/// Points of the recruitment curve in the summary (0 … u_max inclusive).
pub const CURVE_POINTS: usize = 51;

/// The fitted LAD as the summary reports it: coefficients, poles, DC gain.
pub fn lad_json(l: &Lad) -> serde_json::Value {
    let c = |v: &[f64], i: usize| v.get(i).copied();
    json!({
        "a1": c(&l.a, 0),
        "a2": c(&l.a, 1),
        "b1": c(&l.b, 0),
        "b2": c(&l.b, 1),
        "poles": l.poles().iter().map(|p| [p.re, p.im]).collect::<Vec<_>>(),
        "dc_gain": l.dc_gain(),
    })
}

/// The static recruitment curve on an even grid of pulse widths (µs → rad of static
/// angle), for plotting the fit.
pub fn curve_json(irc: &Irc, u_max_us: f64) -> serde_json::Value {
    let u: Vec<f64> = (0..CURVE_POINTS)
        .map(|i| u_max_us * i as f64 / (CURVE_POINTS - 1) as f64)
        .collect();
    let w = irc.static_curve(&u);
    json!({"u_us": u, "w_rad": w})
}

/// Where the time of both identifications went, summed over recursions (s).
fn stage_totals(nn: &Identified, poly: &Identified) -> serde_json::Value {
    let sum = |f: fn(&crate::model::identify::StageSeconds) -> f64| -> f64 {
        nn.reports
            .iter()
            .chain(&poly.reports)
            .map(|r| f(&r.stage_seconds))
            .sum()
    };
    json!({
        "lad_fit": sum(|s| s.lad_fit),
        "inverse": sum(|s| s.inverse),
        "irc_fit": sum(|s| s.irc_fit),
        "output_error": sum(|s| s.output_error),
        "lad_refit": sum(|s| s.lad_refit),
    })
}

fn identify_all_with_val(
    train: &[Trial],
    test: &[&Trial],
    cfg: &IdentifyConfig,
    ts: f64,
    path: &Path,
    json: bool,
) -> anyhow::Result<(
    crate::model::HammersteinModel,
    crate::model::identify::Identified,
    crate::model::identify::Identified,
)> {
    // identify_all splits 7:1.5:1.5 internally; with an explicit test set the split's
    // own test part is simply unused for e_MSE (the given test trials are).
    let (m, nn, poly) = identify_all(
        train,
        test,
        cfg,
        ts,
        json!({"data": path.display().to_string()}),
        vec![],
        &mut |e| emit(json, serde_json::to_value(&e).unwrap_or_default()),
    )?;
    Ok((m, nn, poly))
}

/// Argument checks made before any data is read or simulated.
pub fn check_args(args: &IdentifyArgs) -> anyhow::Result<()> {
    if let Some(e) = args.epsilon {
        // A NaN ε would never be reached (every comparison false) and ε ≤ 0 cannot be.
        anyhow::ensure!(
            e.is_finite() && e > 0.0,
            "--epsilon {} must be a positive number (rad²), e.g. 1e-3",
            crate::numfmt::Num(e)
        );
    }
    Ok(())
}

pub fn run(args: IdentifyArgs) -> anyhow::Result<()> {
    check_args(&args)?;
    if let Some(path) = &args.data {
        if let Some(o) = &args.out {
            super::overwrite::check_output(o, &[path], &[], args.force)?;
        }
        let s = run_data(
            path,
            args.out.as_deref(),
            args.seed,
            args.epsilon.unwrap_or(0.0),
            args.json,
        )?;
        if args.json {
            println!("{s}");
        } else {
            println!(
                "{}: {} signals, {} samples; NN test e_MSE {:.3e} rad² ({} recursion(s)), poly {:.3e} rad²; {:.1} s",
                path.display(),
                s["signals"],
                s["samples"],
                s["e_mse_rad2"].as_f64().unwrap_or(f64::NAN),
                s["recursions"],
                s["poly_e_mse_rad2"].as_f64().unwrap_or(f64::NAN),
                s["seconds"].as_f64().unwrap_or(f64::NAN)
            );
        }
        return Ok(());
    }
    if args.repeats == 0 {
        anyhow::bail!("--repeats must be at least 1");
    }
    let t0 = Instant::now();
    let epsilon = args.epsilon.unwrap_or(TABLE2_EPSILON_RAD2);
    let params = SubjectParams::resolve(&args.subject)?;
    let cfg0 = PretrainConfig {
        signals: args.signals,
        signal_seconds: args.signal_seconds,
        subjects: vec![args.subject.clone()],
        ..PretrainConfig::default()
    };
    if !args.json {
        println!(
            "{:>6} | {:>10} {:>14} | {:>10} {:>14}",
            "repeat", "NN recurs.", "NN e_MSE rad²", "poly rec.", "poly e_MSE"
        );
    }
    let mut nn_mse = Vec::new();
    let mut poly_mse = Vec::new();
    let mut max_rec = 0;
    for r in 0..args.repeats {
        let tr = Instant::now();
        let seed = args.seed.wrapping_add(r as u64 * 1009);
        let cfg = PretrainConfig {
            seed,
            identify: IdentifyConfig {
                seed,
                epsilon_rad2: epsilon,
                ..IdentifyConfig::default()
            },
            ..cfg0.clone()
        };
        let d = simulate_subject(&cfg, 0, &params);
        let (a, va, _) = split_by_signal(d.trials.len(), seed);
        let train: Vec<&Trial> = a.iter().map(|&i| &d.trials[i]).collect();
        let val: Vec<&Trial> = va.iter().map(|&i| &d.trials[i]).collect();
        let test = [&d.test];
        let nn = identify(&train, &val, &test, IrcKind::Nn, &cfg.identify, &mut |_| {})?;
        let poly = identify(
            &train,
            &val,
            &test,
            IrcKind::Poly,
            &cfg.identify,
            &mut |_| {},
        )?;
        max_rec = max_rec.max(nn.recursions());
        nn_mse.push(nn.e_mse_rad2);
        poly_mse.push(poly.e_mse_rad2);
        let line = json!({
            "event": "repeat",
            "repeat": r + 1,
            "seed": seed,
            "recursions": nn.recursions(),
            "e_mse_rad2": nn.e_mse_rad2,
            "e_mse_per_recursion_rad2": nn.reports.iter().map(|x| x.e_mse_rad2).collect::<Vec<_>>(),
            "poly_recursions": poly.recursions(),
            "poly_e_mse_rad2": poly.e_mse_rad2,
            "lad_poles": nn.reports.last().map(|x| x.poles.clone()),
            "seconds": tr.elapsed().as_secs_f64(),
        });
        if args.json {
            emit(true, line);
        } else {
            println!(
                "{:>6} | {:>10} {:>14.3e} | {:>10} {:>14.3e}",
                r + 1,
                nn.recursions(),
                nn.e_mse_rad2,
                poly.recursions(),
                poly.e_mse_rad2
            );
        }
    }
    let eps = epsilon;
    let max_nn = nn_mse.iter().copied().fold(0.0f64, f64::max);
    let summary = json!({
        "event": "summary",
        "subject": args.subject,
        "repeats": args.repeats,
        "signals": args.signals,
        "max_recursions": max_rec,
        "median_e_mse_rad2": median(&mut nn_mse.clone()),
        "max_e_mse_rad2": max_nn,
        "median_poly_e_mse_rad2": median(&mut poly_mse.clone()),
        "max_poly_e_mse_rad2": poly_mse.iter().copied().fold(0.0f64, f64::max),
        "all_within_epsilon": max_nn <= eps,
        "epsilon_rad2": eps,
        "seconds": t0.elapsed().as_secs_f64(),
    });
    if args.json {
        println!("{summary}");
    } else {
        println!(
            "median e_MSE: NN {:.3e} rad², poly {:.3e} rad²; max NN {:.3e}; max recursions {}; {:.1} s",
            summary["median_e_mse_rad2"].as_f64().unwrap_or(f64::NAN),
            summary["median_poly_e_mse_rad2"]
                .as_f64()
                .unwrap_or(f64::NAN),
            max_nn,
            max_rec,
            summary["seconds"].as_f64().unwrap_or(f64::NAN)
        );
    }
    Ok(())
}
