//! A session record as one MATLAB file (docs/FORMATS.md, "MATLAB export"): a struct
//! `session` with the samples and per-iteration metrics as column vectors (the CSV
//! files' columns, same names), the configuration, the stops and every event.
//!
//! Written with `matrw` (MAT version 7, compressed). The file is checked by reading it back before
//! it replaces anything: the crate's writer does not report every I/O error.

use crate::session::record::{IterationRow, SampleRow, SessionRecord};
use matrw::{CellArray, MatFile, MatVariable, MatlabType, NumericArray};
use std::path::Path;

/// A column vector (n × 1), as MATLAB keeps one variable of a table.
fn column(v: Vec<f64>) -> MatVariable {
    let n = v.len();
    match NumericArray::new(vec![n, 1], MatlabType::from(v), None) {
        Ok(a) => MatVariable::NumericArray(a),
        Err(_) => unreachable!("{n} values fill an {n} × 1 array"),
    }
}

/// Text as MATLAB chars. matrw 0.1.4 writes a character beyond ASCII as several, which
/// breaks the file, so the few such characters fes-ilc writes are spelled out and any
/// other becomes `\u{…}`.
fn ascii(t: &str) -> String {
    let mut out = String::with_capacity(t.len());
    for c in t.chars() {
        match c {
            c if c.is_ascii() => out.push(c),
            '°' => out.push_str(" deg"),
            'µ' | 'μ' => out.push('u'),
            '×' => out.push('x'),
            '–' | '—' | '→' => out.push('-'),
            '·' => out.push('.'),
            c => out.push_str(&format!("\\u{{{:04x}}}", u32::from(c))),
        }
    }
    out
}

/// One JSON value as ASCII text that parses to the same value (escapes beyond ASCII).
fn json_ascii(v: &serde_json::Value) -> String {
    let mut out = String::new();
    for c in v.to_string().chars() {
        if c.is_ascii() {
            out.push(c);
        } else {
            let mut units = [0u16; 2];
            for u in c.encode_utf16(&mut units) {
                out.push_str(&format!("\\u{u:04x}"));
            }
        }
    }
    out
}

fn text(t: &str) -> MatVariable {
    MatVariable::from(ascii(t).as_str())
}

/// A column cell array of texts.
fn texts(v: impl IntoIterator<Item = String>) -> MatVariable {
    let cells: Vec<MatVariable> = v
        .into_iter()
        .map(|t| MatVariable::from(t.as_str()))
        .collect();
    let n = cells.len();
    match CellArray::new(vec![n, 1], cells) {
        Ok(c) => MatVariable::CellArray(c),
        Err(_) => unreachable!("{n} cells fill an {n} × 1 cell array"),
    }
}

/// A scalar struct with these fields, in order.
fn structure(fields: Vec<(&str, MatVariable)>) -> MatVariable {
    let mut s = matrw::matvar!({});
    if let MatVariable::Structure(st) = &mut s {
        for (name, value) in fields {
            st.value.insert(name.to_string(), value);
        }
    }
    s
}

fn samples(s: &[SampleRow]) -> MatVariable {
    let col = |f: fn(&SampleRow) -> f64| column(s.iter().map(f).collect());
    structure(vec![
        ("iteration", col(|x| x.iteration as f64)),
        ("k", col(|x| x.k as f64)),
        ("t_s", col(|x| x.t_s)),
        ("desired_deg", col(|x| x.desired_deg)),
        ("angle_deg", col(|x| x.angle_deg)),
        ("pulse_width_us", col(|x| x.pulse_width_us)),
        ("control_signal", col(|x| x.control_signal)),
    ])
}

fn iterations(it: &[IterationRow]) -> MatVariable {
    let col = |f: fn(&IterationRow) -> f64| column(it.iter().map(f).collect());
    structure(vec![
        ("iteration", col(|x| x.iteration as f64)),
        ("t_s", col(|x| x.t_s)),
        ("mse_rad2", col(|x| x.mse_rad2)),
        ("rmse_rad", col(|x| x.rmse_rad)),
        ("rmse_deg", col(|x| x.rmse_deg)),
        ("max_abs_error_rad", col(|x| x.max_abs_error_rad)),
        ("max_abs_error_deg", col(|x| x.max_abs_error_deg)),
        ("normalised_error", col(|x| x.normalised_error)),
    ])
}

/// What the session ran with (`config.toml`), the numbers as numbers (NaN where none).
fn config(r: &SessionRecord) -> MatVariable {
    let c = &r.config;
    let p = c.profile.as_ref();
    let num = |x: Option<f64>| MatVariable::from(x.unwrap_or(f64::NAN));
    structure(vec![
        ("subject_id", text(&c.subject_id)),
        ("device", text(&c.device)),
        ("controller", text(&c.controller)),
        ("trajectory", text(&c.trajectory)),
        ("iterations", num(Some(c.iterations as f64))),
        ("trial_s", num(Some(c.trial_s))),
        ("rest_s", num(Some(c.rest_s))),
        ("max_rest_s", num(c.max_rest_s)),
        ("seed", num(c.seed.map(|s| s as f64))),
        ("started", text(&c.started)),
        ("software_version", text(&c.software_version)),
        (
            "model_sha256",
            text(c.model_sha256.as_deref().unwrap_or("")),
        ),
        (
            "max_pw_us",
            num(p.map(|p| f64::from(p.stimulation.max_pw_us))),
        ),
        (
            "rate_limit_us_per_sample",
            num(p.map(|p| p.stimulation.rate_limit_us_per_sample)),
        ),
        ("rom_min_deg", num(p.map(|p| p.range_of_motion.min_deg))),
        ("rom_max_deg", num(p.map(|p| p.range_of_motion.max_deg))),
        ("current_ma", num(p.and_then(|p| p.stimulation.current_ma))),
        // The whole `config.toml`, for what has no field of its own.
        ("toml", text(&toml::to_string(c).unwrap_or_default())),
    ])
}

/// Events in order: their session time, kind, and the whole event as JSON text.
fn events(r: &SessionRecord) -> MatVariable {
    let e = &r.events;
    structure(vec![
        (
            "t_s",
            column(
                e.iter()
                    .map(|e| e["t_s"].as_f64().unwrap_or(f64::NAN))
                    .collect(),
            ),
        ),
        (
            "event",
            texts(e.iter().map(|e| ascii(e["event"].as_str().unwrap_or("")))),
        ),
        ("json", texts(e.iter().map(json_ascii))),
    ])
}

fn file(r: &SessionRecord) -> MatFile {
    let session = structure(vec![
        ("status", text(&r.status.to_string())),
        ("samples", samples(&r.samples)),
        ("iterations", iterations(&r.iterations)),
        ("config", config(r)),
        ("events", events(r)),
        (
            "stops",
            texts(
                r.summary
                    .stops
                    .iter()
                    .map(|s| ascii(&format!("{:.2} s: {}", s.t_s, s.message))),
            ),
        ),
    ]);
    let mut f = MatFile::new();
    f.insert("session", session);
    f
}

/// Write the record as `out` (replaced atomically, mode 0600).
pub fn export(r: &SessionRecord, out: &Path) -> anyhow::Result<()> {
    let mat = file(r);
    let dir = match out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".fes-ilc-")
        .suffix(".mat")
        .tempfile_in(dir)?;
    let tmp_path = tmp
        .path()
        .to_str()
        .ok_or_else(|| anyhow::anyhow!("{}: the folder's name is not UTF-8", dir.display()))?;
    matrw::save_matfile_v7(tmp_path, mat, true)
        .map_err(|e| anyhow::anyhow!("{}: {e:?}", out.display()))?;
    let bytes = std::fs::read(tmp.path())?;
    let back = matrw::load_matfile_from_u8(&bytes).map_err(|e| {
        anyhow::anyhow!(
            "{}: the written file does not read back ({e:?})",
            out.display()
        )
    })?;
    anyhow::ensure!(
        back.contains("session"),
        "{}: the written file does not read back",
        out.display()
    );
    crate::files::atomic_write(out, &bytes, false)
        .map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    Ok(())
}
