//! Controllers by name (command line, profiles, scripts).

use super::IterativeController;
use super::input_map::{InputMap, ModelMap, Robust, RobustMap};
use super::noilc::Noilc;
use super::pdilc::Pdilc;
use super::poilc::{Npoilc, Poilc, PoilcOptions, first_lad_input};
use crate::model::IrcKind;
use crate::model::hammerstein::HammersteinModel;

use super::kind::ControllerKind;
pub use super::kind::UnknownController;

/// The controller `run`, the TUI, demo and new profiles use unless told otherwise: the
/// paper's method, robustified (docs/METHOD.md, "Why NPOILC is the default").
pub const DEFAULT_CONTROLLER: ControllerKind = ControllerKind::Npoilc;

/// Gains and options a profile may set.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerGains {
    pub kp_us_per_deg: f64,
    pub kd_us_per_deg: f64,
    /// Q-filter cutoff of the robustified model-based controllers (Hz).
    pub q_cutoff_hz: f64,
    /// w_β of the robustified POILC, relative to ‖G·e‖² of a 1° error (dimensionless).
    pub w_beta: f64,
    /// Input weight of NOILC relative to ‖G‖².
    pub noilc_weight: f64,
    /// Update NN1/NN2 from every trial (docs/METHOD.md).
    pub online_update: bool,
}

impl Default for ControllerGains {
    fn default() -> Self {
        Self {
            kp_us_per_deg: 12.0,
            kd_us_per_deg: 550.0,
            q_cutoff_hz: 1.0,
            w_beta: 0.0,
            noilc_weight: 0.01,
            online_update: true,
        }
    }
}

/// The keys of [`ControllerGains`] a profile's `controller.gains` may set.
pub const GAIN_KEYS: [&str; 5] = [
    "kp_us_per_deg",
    "kd_us_per_deg",
    "q_cutoff_hz",
    "w_beta",
    "noilc_weight",
];

/// Build controller `kind` on `model` for sample period `ts`.
pub fn build(
    kind: ControllerKind,
    model: &HammersteinModel,
    gains: &ControllerGains,
    ts: f64,
) -> Box<dyn IterativeController> {
    let robust = PoilcOptions {
        w_beta: gains.w_beta,
        q_cutoff_hz: Some(gains.q_cutoff_hz),
        ts,
        invert_first: true,
        direction: super::poilc::ROBUST_DIRECTION,
        step_share: super::poilc::ROBUST_STEP_SHARE,
    };
    match kind {
        ControllerKind::Npoilc => Box::new(Npoilc::new("npoilc", robust_map(model, gains), robust)),
        ControllerKind::NpoilcPaper => Box::new(Poilc::new(
            "npoilc-paper",
            ModelMap::new(model.clone(), IrcKind::Nn, gains.online_update),
            PoilcOptions::paper(ts),
        )),
        ControllerKind::Ppoilc => Box::new(Poilc::new(
            "ppoilc",
            ModelMap::new(model.clone(), IrcKind::Poly, false),
            robust,
        )),
        ControllerKind::Noilc => Box::new(Noilc::new(
            "noilc",
            robust_map(model, gains),
            gains.noilc_weight,
            Some(gains.q_cutoff_hz),
            ts,
        )),
        ControllerKind::Pdilc => {
            let map = ModelMap::new(model.clone(), IrcKind::Nn, false);
            Box::new(PdilcFromModel {
                inner: Pdilc::new(gains.kp_us_per_deg, gains.kd_us_per_deg, Vec::new()),
                map,
            })
        }
    }
}

/// NN1/NN2 with every robustification of [`Robust`] on.
fn robust_map(model: &HammersteinModel, gains: &ControllerGains) -> RobustMap {
    RobustMap::new(
        ModelMap::new(model.clone(), IrcKind::Nn, gains.online_update),
        Robust {
            static_inverse: true,
            // Off: refitted per trial (even with unit DC gain) the LAD made the unimpaired
            // subjects creep; the online NN1 update and the drift compensation suffice.
            refit_lad: false,
            explore_limit: true,
            fatigue_drift: true,
        },
        crate::limits::hard_max_pw_us(),
    )
}

/// PDILC whose first input comes from the model, like the others' (a fair start).
struct PdilcFromModel {
    inner: Pdilc,
    map: ModelMap,
}

impl IterativeController for PdilcFromModel {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn describe(&self) -> String {
        format!(
            "{}; u₁ from the model's static inverse",
            self.inner.describe()
        )
    }
    fn first(&mut self, desired: &[f64]) -> super::ControlUpdate {
        let u1 = self.map.inverse(&first_lad_input(&self.map.lad(), desired));
        self.inner.set_first_input(u1);
        self.inner.first(desired)
    }
    fn next(&mut self, t: &super::TrialData<'_>) -> super::ControlUpdate {
        self.inner.next(t)
    }
}
