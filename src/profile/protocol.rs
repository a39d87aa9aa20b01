//! Session protocols (docs/FORMATS.md, "Protocols"): a named session shape — the
//! trajectory, how many repetitions of how long, the rest, and when the unassisted
//! probe trials run. Two ship with fes-ilc (`paper`, `southampton`); a user's own live
//! in the profiles folder's `protocols/NAME.toml` or in any file.

use crate::signal::Trajectory;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// When a session runs probes (a profile's or a protocol's `probes`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ProbePolicy {
    #[default]
    None,
    Before,
    After,
    Both,
}

impl ProbePolicy {
    pub fn before(self) -> bool {
        matches!(self, ProbePolicy::Before | ProbePolicy::Both)
    }
    pub fn after(self) -> bool {
        matches!(self, ProbePolicy::After | ProbePolicy::Both)
    }
}

impl std::fmt::Display for ProbePolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ProbePolicy::None => "none",
            ProbePolicy::Before => "before",
            ProbePolicy::After => "after",
            ProbePolicy::Both => "both",
        })
    }
}

impl std::str::FromStr for ProbePolicy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(ProbePolicy::None),
            "before" => Ok(ProbePolicy::Before),
            "after" => Ok(ProbePolicy::After),
            "both" => Ok(ProbePolicy::Both),
            _ => Err(format!(
                "probes '{s}': expected none, before, after or both"
            )),
        }
    }
}

/// The protocols that ship with fes-ilc (name, TOML text).
pub const SHIPPED: [(&str, &str); 2] = [
    ("paper", include_str!("../../assets/protocols/paper.toml")),
    (
        "southampton",
        include_str!("../../assets/protocols/southampton.toml"),
    ),
];

/// A protocol file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Protocol {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Trajectory spec (`bell:50`, `sine:40`, `csv:PATH`).
    pub trajectory: String,
    /// Stimulated ILC trials per session.
    pub repetitions: usize,
    pub trial_s: f64,
    pub rest_s: f64,
    /// The longest the rests may lengthen to (default: three times `rest_s`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_rest_s: Option<f64>,
    /// Unassisted probe trials: `none`, `before`, `after` or `both`.
    #[serde(default)]
    pub probes: ProbePolicy,
}

impl Protocol {
    /// A shipped protocol by name.
    pub fn shipped(name: &str) -> Option<Protocol> {
        SHIPPED
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, text)| Self::parse(text, n).expect("shipped protocols parse"))
    }

    /// `spec` as a file (it ends in `.toml` or names an existing file), else a name in
    /// `profiles_dir/protocols/NAME.toml`, else a shipped protocol.
    pub fn resolve(spec: &str, profiles_dir: Option<&Path>) -> Result<Protocol, String> {
        let path = Path::new(spec);
        if spec.ends_with(".toml") || path.is_file() {
            return Self::load(path);
        }
        if let Some(p) = profiles_dir.map(|d| user_path(d, spec))
            && p.is_file()
        {
            return Self::load(&p);
        }
        Self::shipped(spec).ok_or_else(|| {
            let names: Vec<&str> = SHIPPED.iter().map(|(n, _)| *n).collect();
            format!(
                "unknown protocol '{spec}' (shipped: {}; or PROFILES/protocols/NAME.toml, or a .toml file)",
                names.join(", ")
            )
        })
    }

    pub fn load(path: &Path) -> Result<Protocol, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("protocol {}: {e}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parse and check protocol TOML; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Protocol, String> {
        let p: Protocol = toml::from_str(text).map_err(|e| {
            let line = e.span().map_or(0, |s| {
                text[..s.start.min(text.len())].matches('\n').count() + 1
            });
            format!("{origin}:{line}: {}", e.message().trim())
        })?;
        p.check()
            .map_err(|(f, m)| format!("{origin}: field '{f}': {m}"))?;
        Ok(p)
    }

    fn check(&self) -> Result<(), (&'static str, String)> {
        if self.name.trim().is_empty() {
            return Err(("name", "must not be empty".into()));
        }
        self.trajectory
            .parse::<Trajectory>()
            .map_err(|e| ("trajectory", e.to_string()))?;
        use crate::limits::{check_iterations, check_max_rest_s, check_rest_s, check_trial_s};
        check_iterations(self.repetitions).map_err(|m| ("repetitions", m))?;
        check_trial_s(self.trial_s).map_err(|m| ("trial_s", m))?;
        check_rest_s(self.rest_s).map_err(|m| ("rest_s", m))?;
        if let Some(m) = self.max_rest_s {
            check_max_rest_s(m, self.rest_s, "rest_s").map_err(|m| ("max_rest_s", m))?;
        }
        Ok(())
    }

    /// The longest rest of a session on this protocol (s).
    pub fn longest_rest_s(&self) -> f64 {
        self.max_rest_s
            .unwrap_or(self.rest_s * crate::limits::DEFAULT_MAX_REST_FACTOR)
            .max(self.rest_s)
    }
}

/// Where a user's protocol NAME lives in a profiles folder.
pub fn user_path(profiles_dir: &Path, name: &str) -> PathBuf {
    profiles_dir.join("protocols").join(format!("{name}.toml"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_protocols_are_the_papers_and_southamptons() {
        let p = Protocol::shipped("paper").unwrap();
        assert_eq!(
            (
                p.trajectory.as_str(),
                p.repetitions,
                p.trial_s,
                p.rest_s,
                p.probes
            ),
            ("bell:50", 10, 24.0, 15.0, ProbePolicy::None)
        );
        let s = Protocol::shipped("southampton").unwrap();
        assert_eq!((s.repetitions, s.probes), (6, ProbePolicy::Both));
    }

    #[test]
    fn a_users_protocol_is_found_in_the_profiles_folder_and_checked() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(d.path().join("protocols")).unwrap();
        std::fs::write(
            user_path(d.path(), "short"),
            "name = \"short\"\ntrajectory = \"sine:40\"\nrepetitions = 3\ntrial_s = 10.0\nrest_s = 5.0\nprobes = \"after\"\n",
        )
        .unwrap();
        let p = Protocol::resolve("short", Some(d.path())).unwrap();
        assert_eq!((p.repetitions, p.probes), (3, ProbePolicy::After));
        let e = Protocol::resolve("nothing", Some(d.path())).unwrap_err();
        assert!(e.contains("southampton"), "{e}");
        let e = Protocol::parse(
            "name = \"x\"\ntrajectory = \"bell:50\"\nrepetitions = 0\ntrial_s = 10.0\nrest_s = 5.0\n",
            "x.toml",
        )
        .unwrap_err();
        assert!(e.contains("repetitions"), "{e}");
        let e = Protocol::parse(
            "name = \"x\"\ntrajectory = \"bell:50\"\nrepetitions = 2\ntrial_s = 10.0\nrest_s = 5.0\nprobes = \"sometimes\"\n",
            "x.toml",
        )
        .unwrap_err();
        assert!(e.contains("x.toml:6"), "{e}");
    }
}
