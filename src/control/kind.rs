//! The controllers a user can choose (command line, profiles, scripts), by name.

use serde::{Deserialize, Serialize};

/// One of the iterative controllers of [`super::factory::build`].
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    clap::ValueEnum,
    Serialize,
    Deserialize,
)]
#[serde(try_from = "String", into = "&'static str")]
#[clap(rename_all = "kebab-case")]
pub enum ControllerKind {
    // Norm-optimal ILC, robustified.
    Noilc,
    // Newton-type POILC on the NN1/NN2 model, robustified.
    Npoilc,
    // Newton-type POILC as published (no robustification).
    NpoilcPaper,
    // POILC on the polynomial recruitment model.
    Ppoilc,
    // PD-type ILC.
    Pdilc,
}

impl ControllerKind {
    /// Every controller, in the order the command line lists them.
    pub const ALL: [Self; 5] = [
        Self::Npoilc,
        Self::NpoilcPaper,
        Self::Ppoilc,
        Self::Pdilc,
        Self::Noilc,
    ];

    /// The name on the command line, in profiles and in records.
    pub fn name(self) -> &'static str {
        match self {
            Self::Noilc => "noilc",
            Self::Npoilc => "npoilc",
            Self::NpoilcPaper => "npoilc-paper",
            Self::Ppoilc => "ppoilc",
            Self::Pdilc => "pdilc",
        }
    }

    /// Whether it works on the polynomial recruitment model.
    pub fn is_polynomial(self) -> bool {
        self == Self::Ppoilc
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(self.name())
    }
}

impl From<ControllerKind> for &'static str {
    fn from(k: ControllerKind) -> &'static str {
        k.name()
    }
}

impl TryFrom<String> for ControllerKind {
    type Error = UnknownController;
    fn try_from(s: String) -> Result<Self, UnknownController> {
        s.parse()
    }
}

/// Compare with the name (`kind == "npoilc"`).
impl PartialEq<&str> for ControllerKind {
    fn eq(&self, other: &&str) -> bool {
        self.name() == *other
    }
}

/// A name that is none of [`ControllerKind::ALL`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown controller '{0}' (choose from: {list})", list = ControllerKind::ALL.map(ControllerKind::name).join(", "))]
pub struct UnknownController(pub String);

impl std::str::FromStr for ControllerKind {
    type Err = UnknownController;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownController(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_clap_serde_and_from_str() {
        use clap::ValueEnum;
        for k in ControllerKind::ALL {
            assert_eq!(k.name().parse::<ControllerKind>(), Ok(k));
            assert_eq!(k.to_possible_value().unwrap().get_name(), k.name());
            let json = serde_json::to_string(&k).unwrap();
            assert_eq!(json, format!("\"{}\"", k.name()));
        }
        assert_eq!(
            ControllerKind::value_variants().len(),
            ControllerKind::ALL.len()
        );
        let e = "magic".parse::<ControllerKind>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown controller 'magic' (choose from: npoilc, npoilc-paper, ppoilc, pdilc, noilc)"
        );
    }
}
