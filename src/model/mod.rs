//! Hammerstein model of the stimulated arm and its identification (docs/METHOD.md).
//!
//! * [`lad`]: the linear activation dynamics (2nd-order ARX, relative degree 1), LS fit
//!   with output-error refinement, lifted Markov parameters, regularized inverse.
//! * [`mlp`]: the 4-tap, 6-sigmoid networks NN1 (IRC) and NN2 (inverse IRC), trained by
//!   Levenberg–Marquardt.
//! * [`poly`]: 5th-order polynomial IRC (PPOILC baseline) and its monotone inverse.
//! * [`identify`]: the recursive identification of docs/METHOD.md (paper Table 1).
//! * [`pretrain`]: the pretraining data set of docs/METHOD.md and the full pretraining run.
//! * [`population`]: the arms the population prior is pretrained on, and its reference
//!   pulse-width coordinates.
//! * [`hammerstein`]: the assembled model used by the controllers.

pub mod cache;
pub mod calibrate;
pub mod hammerstein;
pub mod identify;
pub mod lad;
pub(crate) mod lm;
pub mod mlp;
pub mod poly;
pub mod population;
pub mod pretrain;
pub mod pretrain_progress;
pub mod refine;
mod validate;

pub use hammerstein::{HammersteinModel, OnlineUpdate, PassiveReference, ReferenceSource};
pub use identify::IrcKind;
pub use lad::Lad;
pub use mlp::Mlp;
pub use poly::PolyIrc;

/// Errors of the model layer.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model file {path}: {msg}")]
    File { path: String, msg: String },
    /// `line` 0: the whole file (it could not be opened).
    #[error("data file {path}{}: {msg}", at_line(*line))]
    Data {
        path: String,
        line: usize,
        msg: String,
    },
    #[error("{0}")]
    Invalid(String),
}

/// ", line N", or nothing for line 0 (no particular line).
fn at_line(line: usize) -> String {
    if line == 0 {
        String::new()
    } else {
        format!(", line {line}")
    }
}

/// A CSV reader's error in words, without the reader's own position prefix (the caller
/// names the file and line) or the Debug form of a record; `columns` names the fields.
pub fn csv_message(e: &csv::Error, columns: &[&str]) -> String {
    match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("{len} fields where the header has {expected_len}"),
        csv::ErrorKind::Deserialize { err, .. } => {
            let kind = err.kind().to_string();
            match err.field().and_then(|f| columns.get(f as usize)) {
                Some(c) => format!("column '{c}': {kind}"),
                None => kind,
            }
        }
        csv::ErrorKind::Utf8 { .. } => "not valid UTF-8 text".into(),
        csv::ErrorKind::Io(io) => io.to_string(),
        _ => e.to_string(),
    }
}

/// One recorded trial: u(0..N−1) in µs and y(1..N) in rad (zeroed).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Trial {
    pub u_us: Vec<f64>,
    pub y_rad: Vec<f64>,
}

/// Mean squared error between two equally long sequences.
pub fn mse(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    if n == 0 {
        return 0.0;
    }
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / n as f64
}
