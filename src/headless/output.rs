//! Output of the computing subcommands: a readable table, or with `--json` one JSON
//! object per line as work progresses, the last line a summary (docs/FORMATS.md).

use serde_json::Value;
use std::io::Write;

#[derive(Debug, Clone, Copy)]
pub struct Reporter {
    pub json: bool,
}

impl Reporter {
    pub fn new(json: bool) -> Self {
        Self { json }
    }

    /// A progress object (JSON mode) or nothing (text mode prints its own lines).
    pub fn progress(&self, v: Value) {
        if self.json {
            let mut out = std::io::stdout().lock();
            let _ = writeln!(out, "{v}");
            let _ = out.flush();
        }
    }

    /// The last line of a JSON run.
    pub fn summary(&self, v: Value) {
        if self.json {
            let mut out = std::io::stdout().lock();
            let _ = writeln!(out, "{v}");
            let _ = out.flush();
        }
    }

    /// A human line (text mode only), to stderr so stdout stays clean for tables.
    pub fn note(&self, s: &str) {
        if !self.json {
            eprintln!("{s}");
        }
    }
}

/// An error and its causes on one line, as `a: b: c`. A cause whose text an earlier
/// part already shows (an error type that prints its source itself) is left out, so no
/// message is printed twice.
pub fn one_line(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let part = cause.to_string().replace('\n', " ");
        if out.contains(part.trim()) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(part.trim());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::one_line;

    #[derive(Debug, thiserror::Error)]
    #[error("{path}: {source}")]
    struct Shows {
        path: String,
        source: std::io::Error,
    }

    #[test]
    fn a_cause_already_shown_is_not_repeated() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = anyhow::Error::new(Shows {
            path: "x.csv".into(),
            source: io,
        })
        .context("trajectory");
        assert_eq!(one_line(&e), "trajectory: x.csv: no such file");
        let e = anyhow::anyhow!("inner\nsecond line").context("outer");
        assert_eq!(one_line(&e), "outer: inner second line");
    }
}
