//! The assembled Hammerstein model used by the controllers (docs/METHOD.md, docs/FORMATS.md).
//!
//! Units: u in µs; w (the NN1 output, "LAD input units") is defined by a unit-DC-gain
//! LAD, so w is the static angle (rad) the input would hold and
//! `lad().simulate(&irc(u))` predicts y(1..N) in rad.

use super::lad::Lad;
use super::mlp::Mlp;
use super::poly::PolyIrc;
use super::{ModelError, mse};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// Version of the model file format; bump on incompatible changes.
pub const MODEL_FORMAT_VERSION: u32 = 1;

/// The field of a model file holding the sha256 of the rest ([`HammersteinModel::content_hash`]).
pub const HASH_FIELD: &str = "sha256";

/// Where a model came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// The pretraining configuration (JSON of [`super::pretrain::PretrainConfig`]).
    pub config: serde_json::Value,
    pub seed: u64,
    pub subjects: Vec<String>,
    pub crate_version: String,
    /// Test e_MSE (rad²) of the NN and polynomial models after identification.
    pub e_mse_rad2: f64,
    pub poly_e_mse_rad2: f64,
    pub recursions: usize,
    pub poly_recursions: usize,
}

/// LAD + NN1 (IRC) + NN2 (inverse IRC) + the polynomial baseline with its own LAD.
/// Unknown fields are refused: a misspelt or foreign field must not be silently ignored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HammersteinModel {
    pub format_version: u32,
    /// Sample period (s) the model was identified at.
    pub ts_s: f64,
    /// Largest pulse width in the identification data (µs): the operating range.
    pub u_max_us: f64,
    lad: Lad,
    nn1: Mlp,
    nn2: Mlp,
    poly: PolyIrc,
    poly_lad: Lad,
    pub provenance: Provenance,
    /// Number of online updates applied since pretraining.
    pub online_updates: u64,
    /// Set once the model was fitted to one person by a calibration trial: a session
    /// starting from it skips calibration (docs/METHOD.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<super::refine::CalibrationFit>,
    /// The arm's passive response as the calibration saw it (or as the last new-day
    /// check confirmed or shifted it), kept beside the networks the online updates go
    /// on adapting: the new-day check compares the day's ramp with it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub passive: Option<PassiveReference>,
}

/// What set a model's [`PassiveReference`] last.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceSource {
    /// The calibration trial fitted it.
    Calibrated,
    /// A new-day check found the arm as it predicts.
    Checked,
    /// A new-day check shifted it (the recruitment warp).
    Adapted,
}

impl std::fmt::Display for ReferenceSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ReferenceSource::Calibrated => "calibrated",
            ReferenceSource::Checked => "checked",
            ReferenceSource::Adapted => "adapted",
        })
    }
}

/// The passive reference (docs/METHOD.md, "A new day"). The calibration ramp shows the
/// person no target, so the model it fits is the arm's response to stimulation alone;
/// the trials show the target, and a person who helps makes the online updates learn a
/// stronger arm. The check's ramp shows no target either: it is compared with this.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PassiveReference {
    lad: Lad,
    nn1: Mlp,
    /// What set it last, and when (RFC 3339, UTC).
    pub source: ReferenceSource,
    pub at: String,
}

pub use super::refine::ONLINE_REFINE;

/// What [`HammersteinModel::refine_on_trial`] did: epochs run and the trial's
/// prediction MSE (rad²) before and after.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    pub nn1_epochs: usize,
    pub nn2_epochs: usize,
    pub mse_before: f64,
    pub mse_after: f64,
}

/// What [`HammersteinModel::update_online`] did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnlineUpdate {
    pub millis: f64,
    /// Free-run prediction MSE on the trial before and after the update (rad²).
    pub mse_before_rad2: f64,
    pub mse_after_rad2: f64,
    pub nn1_epochs: usize,
    pub nn2_epochs: usize,
}

impl HammersteinModel {
    #[allow(clippy::too_many_arguments)]
    pub fn from_parts(
        lad: Lad,
        nn1: Mlp,
        nn2: Mlp,
        poly: PolyIrc,
        poly_lad: Lad,
        ts_s: f64,
        u_max_us: f64,
        provenance: Provenance,
    ) -> Self {
        Self {
            format_version: MODEL_FORMAT_VERSION,
            ts_s,
            u_max_us,
            lad,
            nn1,
            nn2,
            poly,
            poly_lad,
            provenance,
            online_updates: 0,
            calibration: None,
            passive: None,
        }
    }

    /// Steady-state angle (rad) a constant pulse width `u_us` would hold (the LAD has
    /// unit DC gain, so this is NN1's static curve).
    pub fn static_angle(&self, u_us: f64) -> f64 {
        self.nn1
            .run(&[u_us; super::mlp::TAPS + 1])
            .last()
            .copied()
            .unwrap_or(0.0)
    }

    /// The same model in another arm's pulse-width coordinates: NN1 sees
    /// u_ref = (u − b)/a and NN2's output is mapped back by u = a·u_ref + b.
    pub fn warped_input(&self, a: f64, b_us: f64) -> Self {
        let mut m = self.clone();
        m.nn1.in_offset = a * self.nn1.in_offset + b_us;
        m.nn1.in_scale = a * self.nn1.in_scale;
        m.nn2.out_offset = a * self.nn2.out_offset + b_us;
        m.nn2.out_scale = a * self.nn2.out_scale;
        m.u_max_us = (a * self.u_max_us + b_us).clamp(1.0, crate::limits::hard_max_pw_us());
        if let (Some(r), Some(from)) = (m.passive.as_mut(), self.passive.as_ref()) {
            r.nn1.in_offset = a * from.nn1.in_offset + b_us;
            r.nn1.in_scale = a * from.nn1.in_scale;
        }
        m
    }

    /// This model's networks as the arm's passive reference, set by `source` at `at`
    /// (RFC 3339): after a calibration, whose model is the passive arm.
    pub fn with_passive_reference(mut self, source: ReferenceSource, at: String) -> Self {
        self.passive = Some(PassiveReference {
            lad: self.lad.clone(),
            nn1: self.nn1.clone(),
            source,
            at,
        });
        self
    }

    /// `reference`'s networks (LAD and NN1) as this model's passive reference, set by
    /// `source` at `at` (RFC 3339): a calibrated model whose reference was fitted to
    /// the rested arm's ramp.
    pub fn with_passive_reference_of(
        mut self,
        reference: &HammersteinModel,
        source: ReferenceSource,
        at: String,
    ) -> Self {
        self.passive = Some(PassiveReference {
            lad: reference.lad.clone(),
            nn1: reference.nn1.clone(),
            source,
            at,
        });
        self
    }

    /// This model without its passive reference (its own networks only).
    pub fn passive_free(&self) -> HammersteinModel {
        let mut m = self.clone();
        m.passive = None;
        m
    }

    /// The passive reference re-stamped: a new-day check confirmed (or shifted) it at
    /// `at`. Without a reference, the model's own networks become it.
    pub fn reference_checked(mut self, source: ReferenceSource, at: String) -> Self {
        match self.passive.as_mut() {
            Some(r) => {
                r.source = source;
                r.at = at;
                self
            }
            None => self.with_passive_reference(source, at),
        }
    }

    /// The model that predicts the passive arm: the reference's networks with this
    /// model's calibration record and range (the model itself for a model without one,
    /// e.g. a file from before references were kept). Its online updates are not in it.
    pub fn passive_model(&self) -> HammersteinModel {
        let mut m = self.clone();
        if let Some(r) = self.passive.as_ref() {
            m.lad = r.lad.clone();
            m.nn1 = r.nn1.clone();
        }
        m.passive = None;
        m
    }

    /// The same static curve with the dynamics of `lad` (any DC gain g): the LAD is kept
    /// at unit DC gain and g moves into NN1's output (and NN2's input) scale. None if
    /// g is not a finite positive number.
    pub fn with_dynamics(&self, lad: &Lad) -> Option<Self> {
        let (unit, g) = lad.with_unit_dc_gain();
        if !(g.is_finite() && g > 0.0) {
            return None;
        }
        let mut m = self.clone();
        m.lad = unit;
        m.nn1.out_offset *= g;
        m.nn1.out_scale *= g;
        m.nn2.in_offset *= g;
        m.nn2.in_scale *= g;
        Some(m)
    }

    /// Refine NN1 (output error through the LAD) and then NN2 on one trial, anchored to
    /// `anchor`'s parameters; NN1 is kept only if the prediction error did not grow.
    /// Returns the epochs run and the prediction error before and after.
    pub fn refine_on_trial(
        &mut self,
        u: &[f64],
        y: &[f64],
        anchor: &HammersteinModel,
        o: &super::refine::RefineOptions,
    ) -> Refined {
        let n = u.len().min(y.len());
        let (u, y) = (&u[..n], &y[..n]);
        let before = mse(&self.predict(u), y);
        let unchanged = |nn1_epochs| Refined {
            nn1_epochs,
            nn2_epochs: 0,
            mse_before: before,
            mse_after: before,
        };
        if n < 8 || !before.is_finite() {
            return unchanged(0);
        }
        let rho = o.nn1_rho_per_sample * n as f64;
        let mut nn1 = self.nn1.clone();
        let anchor_p = if anchor.nn1.params.len() == nn1.params.len() {
            anchor.nn1.params.clone()
        } else {
            nn1.params.clone()
        };
        let rep = nn1.train_oe(
            &self.lad,
            &[(u, y)],
            &[],
            &super::refine::lm(o.nn1_epochs),
            Some((&anchor_p, rho)),
        );
        // NN1 runs once: its output gives the new prediction error and NN2's samples.
        let w = nn1.run(u);
        let after = mse(&self.lad.simulate(&w), y);
        if !(after.is_finite() && after <= before) {
            // Not kept: the model predicts as before.
            return unchanged(rep.epochs);
        }
        self.nn1 = nn1;
        let s = self.nn2.samples(&[(&w, u)], n, 0);
        let anchor2 = if anchor.nn2.params.len() == self.nn2.params.len() {
            anchor.nn2.params.clone()
        } else {
            self.nn2.params.clone()
        };
        let rep2 = self.nn2.train_lm(
            &s,
            None,
            &super::refine::lm(o.nn2_epochs),
            Some((&anchor2, o.nn2_rho_per_sample * n as f64)),
        );
        Refined {
            nn1_epochs: rep.epochs,
            nn2_epochs: rep2.epochs,
            mse_before: before,
            mse_after: after,
        }
    }

    /// NN1 over a sequence: w(t) from u(t), …, u(t−3) (zero before the start).
    pub fn irc(&self, u_us: &[f64]) -> Vec<f64> {
        self.nn1.run(u_us)
    }

    /// NN2 over a sequence: u (µs) from p(t), …, p(t−3), clamped to [0, u_max_us].
    pub fn inverse_irc(&self, p: &[f64]) -> Vec<f64> {
        self.nn2
            .run(p)
            .into_iter()
            .map(|u| u.clamp(0.0, self.u_max_us))
            .collect()
    }

    /// The polynomial IRC (PPOILC baseline); pair it with [`Self::poly_lad`].
    pub fn poly_irc(&self, u_us: &[f64]) -> Vec<f64> {
        self.poly.run(u_us)
    }

    /// Numerical inverse of the polynomial IRC on its monotone branch (µs, ≥ 0).
    pub fn poly_inverse(&self, p: &[f64]) -> Vec<f64> {
        p.iter().map(|&v| self.poly.inverse(v).max(0.0)).collect()
    }

    /// The LAD identified together with NN1.
    pub fn lad(&self) -> &Lad {
        &self.lad
    }

    /// The LAD identified together with the polynomial IRC.
    pub fn poly_lad(&self) -> &Lad {
        &self.poly_lad
    }

    pub fn nn1(&self) -> &Mlp {
        &self.nn1
    }
    pub fn nn2(&self) -> &Mlp {
        &self.nn2
    }
    pub fn poly(&self) -> &PolyIrc {
        &self.poly
    }

    /// Predicted y(1..N) in rad for u(0..N−1).
    pub fn predict(&self, u_us: &[f64]) -> Vec<f64> {
        self.lad.simulate(&self.irc(u_us))
    }

    /// Predicted y(1..N) of the polynomial model.
    pub fn predict_poly(&self, u_us: &[f64]) -> Vec<f64> {
        self.poly_lad.simulate(&self.poly_irc(u_us))
    }

    /// docs/METHOD.md: update NN1 by output-error LM on this trial through the LAD, with a
    /// penalty ρ‖θ − θ_anchor‖² toward `anchor`'s NN1 so pretraining is not forgotten;
    /// then refit NN2 on (NN1(u) → u) of this trial, anchored the same way.
    pub fn update_online(
        &mut self,
        u_us: &[f64],
        y_rad: &[f64],
        anchor: &HammersteinModel,
    ) -> OnlineUpdate {
        if rayon::current_thread_index().is_none() {
            // One hop into the thread pool for the whole update: its parallel steps then
            // split work from a worker instead of each one blocking the caller.
            return rayon::scope(|_| self.update_online(u_us, y_rad, anchor));
        }
        let t0 = Instant::now();
        let r = self.refine_on_trial(u_us, y_rad, anchor, &ONLINE_REFINE);
        self.online_updates += 1;
        OnlineUpdate {
            millis: t0.elapsed().as_secs_f64() * 1e3,
            mse_before_rad2: r.mse_before,
            mse_after_rad2: r.mse_after,
            nn1_epochs: r.nn1_epochs,
            nn2_epochs: r.nn2_epochs,
        }
    }

    /// Save as JSON (written to a temporary file, then renamed), with its
    /// [`Self::content_hash`] in a `sha256` field so [`Self::load`] can tell a file
    /// that was changed after it was saved.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), ModelError> {
        let path = path.as_ref();
        let err = |msg: String| ModelError::File {
            path: path.display().to_string(),
            msg,
        };
        let mut v = serde_json::to_value(self).map_err(|e| err(e.to_string()))?;
        if let Some(o) = v.as_object_mut() {
            o.insert(HASH_FIELD.into(), self.content_hash().into());
        }
        let json = serde_json::to_vec_pretty(&v).map_err(|e| err(e.to_string()))?;
        // A model is fitted to a person's arm: health data, private (0600) like records.
        crate::files::atomic_write(path, &json, false)
            .map_err(|e| err(format!("cannot write: {e}")))
    }

    /// Load a model saved by [`Self::save`]; corrupt or incompatible files are errors
    /// naming the file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let err = |msg: String| ModelError::File {
            path: path.display().to_string(),
            msg,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(format!("cannot read: {e}")))?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| err(format!("not a model file (invalid JSON: {e})")))?;
        let version = v.get("format_version").and_then(|x| x.as_u64());
        match version {
            Some(x) if x == MODEL_FORMAT_VERSION as u64 => {}
            Some(x) => {
                return Err(err(format!(
                    "model format version {x} is not supported (this build reads version {MODEL_FORMAT_VERSION}); re-run `fes-ilc pretrain`"
                )));
            }
            None => return Err(err("not a model file (no format_version)".into())),
        }
        let mut v = v;
        let recorded = v.as_object_mut().and_then(|o| o.remove(HASH_FIELD));
        let m: HammersteinModel =
            serde_json::from_value(v).map_err(|e| err(format!("corrupt model file: {e}")))?;
        m.validate().map_err(err)?;
        // Files written before the field existed carry no hash: nothing to compare.
        if let Some(r) = recorded {
            let actual = m.content_hash();
            if r.as_str() != Some(actual.as_str()) {
                return Err(err(format!(
                    "its content (sha256 {}…) does not match the sha256 recorded in it ({}…): the file was changed after it was saved; re-create it with `fes-ilc pretrain` or `identify --out`",
                    &actual[..12],
                    r.as_str().map_or("not a string", |h| &h[..h.len().min(12)])
                )));
            }
        }
        Ok(m)
    }

    /// Every field a controller relies on, checked on load (docs/FORMATS.md, "Models"):
    /// an edited or damaged file is refused naming the field instead of panicking or
    /// stimulating with nonsense later.
    fn validate(&self) -> Result<(), String> {
        super::validate::model(&super::validate::ModelParts {
            ts_s: self.ts_s,
            u_max_us: self.u_max_us,
            lad: &self.lad,
            poly_lad: &self.poly_lad,
            nn1: &self.nn1,
            nn2: &self.nn2,
            poly: &self.poly,
            passive: self.passive.as_ref().map(|r| (&r.lad, &r.nn1)),
        })
    }

    /// sha256 (hex) of the serialized model.
    pub fn content_hash(&self) -> String {
        use sha2::{Digest, Sha256};
        let bytes = serde_json::to_vec(self).unwrap_or_default();
        Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}
