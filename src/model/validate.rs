//! Checks of a loaded model file, field by field (docs/FORMATS.md, "Models"). Every
//! error names the field, so an operator can see what was edited or damaged. The checks
//! take the model's parts, not the model, so the model can call them without the two
//! modules using each other.

use super::lad::Lad;
use super::mlp::{Mlp, TAPS};
use super::poly::{POLY_DEGREE, PolyIrc};
use crate::numfmt::Num;

/// The fields of a model file the checks read (field names as in the file).
pub struct ModelParts<'a> {
    pub ts_s: f64,
    pub u_max_us: f64,
    pub lad: &'a Lad,
    pub poly_lad: &'a Lad,
    pub nn1: &'a Mlp,
    pub nn2: &'a Mlp,
    pub poly: &'a PolyIrc,
    /// The passive reference's LAD and NN1, when the model keeps one.
    pub passive: Option<(&'a Lad, &'a Mlp)>,
}

/// The whole model: sample period, operating range, both LADs, both networks, the
/// polynomial IRC.
pub fn model(m: &ModelParts<'_>) -> Result<(), String> {
    let ts = crate::signal::TS_S;
    if !m.ts_s.is_finite() || (m.ts_s - ts).abs() > 1e-9 {
        return Err(format!(
            "ts_s = {} s is not the controllers' sample period {ts} s: the model was identified at another rate",
            Num(m.ts_s)
        ));
    }
    let hard = crate::limits::hard_max_pw_us();
    if !(m.u_max_us.is_finite() && m.u_max_us > 0.0 && m.u_max_us <= hard) {
        return Err(format!(
            "u_max_us = {} is outside (0, {hard}] µs",
            Num(m.u_max_us)
        ));
    }
    lad("lad", m.lad)?;
    lad("poly_lad", m.poly_lad)?;
    mlp("nn1", m.nn1)?;
    mlp("nn2", m.nn2)?;
    if let Some((l, n)) = m.passive {
        lad("passive.lad", l)?;
        mlp("passive.nn1", n)?;
        if n.params.len() != m.nn1.params.len() {
            return Err(format!(
                "passive.nn1 has {} parameters, nn1 {}: not the same network",
                n.params.len(),
                m.nn1.params.len()
            ));
        }
    }
    poly("poly", m.poly)
}

fn finite_all(field: &str, v: &[f64]) -> Result<(), String> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(format!("{field}[{i}] is not a finite number")),
        None => Ok(()),
    }
}

fn finite(field: &str, x: f64) -> Result<(), String> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(format!("{field} = {} is not a finite number", Num(x)))
    }
}

/// Finite, non-empty coefficients and poles strictly inside the unit circle: an
/// unstable LAD predicts an angle that grows without bound and the controllers would
/// invert it into runaway pulse widths.
fn lad(field: &str, l: &Lad) -> Result<(), String> {
    if l.a.is_empty() || l.b.is_empty() {
        return Err(format!(
            "{field}: empty coefficients (a and b must not be empty)"
        ));
    }
    finite_all(&format!("{field}.a"), &l.a)?;
    finite_all(&format!("{field}.b"), &l.b)?;
    let r = l.poles().iter().map(|p| p.norm()).fold(0.0, f64::max);
    if r.is_nan() || r >= 1.0 {
        return Err(format!(
            "{field} is unstable: a pole of magnitude {:.4} is not inside the unit circle",
            r
        ));
    }
    Ok(())
}

fn mlp(field: &str, n: &Mlp) -> Result<(), String> {
    if n.n_in != TAPS {
        return Err(format!("{field}.n_in = {} must be {TAPS}", n.n_in));
    }
    if n.n_hidden == 0 || n.n_hidden > 64 {
        return Err(format!("{field}.n_hidden = {} is outside 1–64", n.n_hidden));
    }
    let want = n.n_hidden * (n.n_in + 2) + 1;
    if n.params.len() != want {
        return Err(format!(
            "{field}.params has {} values, the network size needs {want}",
            n.params.len()
        ));
    }
    finite_all(&format!("{field}.params"), &n.params)?;
    finite(&format!("{field}.in_offset"), n.in_offset)?;
    finite(&format!("{field}.out_offset"), n.out_offset)?;
    for (name, x) in [("in_scale", n.in_scale), ("out_scale", n.out_scale)] {
        if !(x.is_finite() && x != 0.0) {
            return Err(format!(
                "{field}.{name} = {} must be finite and non-zero",
                Num(x)
            ));
        }
    }
    Ok(())
}

fn poly(field: &str, p: &PolyIrc) -> Result<(), String> {
    if p.coef.len() != POLY_DEGREE + 1 {
        return Err(format!(
            "{field}.coef has {} values, a degree-{POLY_DEGREE} polynomial needs {}",
            p.coef.len(),
            POLY_DEGREE + 1
        ));
    }
    finite_all(&format!("{field}.coef"), &p.coef)?;
    if !(p.u_scale.is_finite() && p.u_scale > 0.0) {
        return Err(format!("{field}.u_scale = {} must be > 0", Num(p.u_scale)));
    }
    finite(&format!("{field}.branch_lo_us"), p.branch_lo_us)?;
    finite(&format!("{field}.branch_hi_us"), p.branch_hi_us)?;
    if p.branch_lo_us > p.branch_hi_us {
        return Err(format!(
            "{field}.branch_lo_us {} is above branch_hi_us {}",
            Num(p.branch_lo_us),
            Num(p.branch_hi_us)
        ));
    }
    Ok(())
}
