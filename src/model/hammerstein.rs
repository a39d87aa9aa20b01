//! The assembled Hammerstein model used by the controllers (docs/METHOD.md, docs/FORMATS.md).
//!
//! Units: u in µs; w (the NN1 output, "LAD input units") is defined by a unit-DC-gain
//! LAD, so w is the static angle (rad) the input would hold and
//! `lad().simulate(&irc(u))` predicts y(1..N) in rad.

use super::identify::Irc;
use super::lad::Lad;
use super::mlp::{LmOptions, Mlp};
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
        let n = u_us.len().min(y_rad.len());
        let (u, y) = (&u_us[..n], &y_rad[..n]);
        let before = mse(&self.predict(u), y);
        // The model changes only if NN1's update is kept; until then it predicts as before.
        let mut after = before;
        let mut nn1_epochs = 0;
        let mut nn2_epochs = 0;
        if n >= 8 && before.is_finite() {
            // ρ scaled with N: a parameter change of 1 costs as much as 1e-4 rad² MSE.
            let rho = 1e-4 * n as f64;
            let opts = LmOptions {
                max_epochs: 4,
                ..LmOptions::default()
            };
            let mut nn1 = self.nn1.clone();
            let anchor_p = if anchor.nn1.params.len() == nn1.params.len() {
                anchor.nn1.params.clone()
            } else {
                nn1.params.clone()
            };
            let rep = nn1.train_oe(&self.lad, &[(u, y)], &[], &opts, Some((&anchor_p, rho)));
            nn1_epochs = rep.epochs;
            let w = nn1.run(u);
            let with_nn1 = mse(&self.lad.simulate(&w), y);
            if with_nn1.is_finite() && with_nn1 <= before {
                self.nn1 = nn1;
                after = with_nn1;
                let s = self.nn2.samples(&[(&w, u)], n, 0);
                let anchor2 = if anchor.nn2.params.len() == self.nn2.params.len() {
                    anchor.nn2.params.clone()
                } else {
                    self.nn2.params.clone()
                };
                let rho2 = 1e-3 * n as f64;
                let rep2 = self.nn2.train_lm(
                    &s,
                    None,
                    &LmOptions {
                        max_epochs: 3,
                        ..LmOptions::default()
                    },
                    Some((&anchor2, rho2)),
                );
                nn2_epochs = rep2.epochs;
            }
        }
        self.online_updates += 1;
        OnlineUpdate {
            millis: t0.elapsed().as_secs_f64() * 1e3,
            mse_before_rad2: before,
            mse_after_rad2: after,
            nn1_epochs,
            nn2_epochs,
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
        super::validate::model(self)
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

    /// The NN model as an [`Irc`] (for test error computations).
    pub fn nn_irc(&self) -> Irc {
        Irc::Nn(self.nn1.clone())
    }
}
