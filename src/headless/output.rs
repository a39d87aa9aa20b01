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
