//! NPOILC and PPOILC: POILC cascaded with an inverse recruitment map taken from the
//! identified Hammerstein model (SPEC §4.5, §4.7), with the online model update (§4.6).

use super::{ArxFilter, InputMap};
use crate::model::Lad;
use crate::model::hammerstein::HammersteinModel;

/// Which recruitment curve of the model the controller inverts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IrcKind {
    /// NN1 / NN2 (NPOILC).
    Network,
    /// 5th-order polynomial and its monotone inverse (PPOILC).
    Polynomial,
}

/// The model as an [`InputMap`], updated online from every trial.
pub struct ModelMap {
    pub model: HammersteinModel,
    anchor: HammersteinModel,
    kind: IrcKind,
    online: bool,
}

impl ModelMap {
    pub fn new(model: HammersteinModel, kind: IrcKind, online: bool) -> Self {
        Self {
            anchor: model.clone(),
            model,
            kind,
            online,
        }
    }
}

pub fn arx_of(lad: &Lad) -> ArxFilter {
    ArxFilter::new(lad.a.clone(), lad.b.clone())
}

impl InputMap for ModelMap {
    fn forward(&self, u_us: &[f64]) -> Vec<f64> {
        match self.kind {
            IrcKind::Network => self.model.irc(u_us),
            IrcKind::Polynomial => self.model.poly_irc(u_us),
        }
    }
    fn inverse(&self, p: &[f64]) -> Vec<f64> {
        match self.kind {
            IrcKind::Network => self.model.inverse_irc(p),
            IrcKind::Polynomial => self.model.poly_inverse(p),
        }
    }
    fn lad(&self) -> ArxFilter {
        match self.kind {
            IrcKind::Network => arx_of(self.model.lad()),
            IrcKind::Polynomial => arx_of(self.model.poly_lad()),
        }
    }
    fn update(&mut self, applied_us: &[f64], measured_rad: &[f64]) -> Option<String> {
        if !self.online || self.kind != IrcKind::Network {
            return None;
        }
        let r = self
            .model
            .update_online(applied_us, measured_rad, &self.anchor);
        Some(format!(
            "NN1/NN2 online update {:.1} ms: prediction MSE {:.2e} → {:.2e} rad²",
            r.millis, r.mse_before_rad2, r.mse_after_rad2
        ))
    }
}
