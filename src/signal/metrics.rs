//! Tracking metrics (docs/METHOD.md).

use serde::{Deserialize, Serialize};

/// Metrics of one iteration (trial), from e = y_d − y.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    /// 1-based iteration number.
    pub iteration: usize,
    pub mse_rad2: f64,
    pub rmse_rad: f64,
    pub rmse_deg: f64,
    pub max_abs_error_rad: f64,
    pub max_abs_error_deg: f64,
    /// ‖e_k‖₂ / ‖y_d‖₂ (dimensionless), the error measure of the FES-ILC literature;
    /// NaN when the desired trajectory is unknown or zero (records written before it
    /// existed read as NaN).
    #[serde(default = "nan", with = "nan_as_null")]
    pub normalised_error: f64,
}

pub fn nan() -> f64 {
    f64::NAN
}

/// JSON has no NaN: write it as `null` and read `null` back as NaN.
pub mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};
    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        if x.is_finite() {
            s.serialize_f64(*x)
        } else {
            s.serialize_none()
        }
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// ‖e‖₂ / ‖y_d‖₂, NaN for a zero desired trajectory.
pub fn normalised_error(desired: &[f64], error: &[f64]) -> f64 {
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let d = norm(desired);
    if d > 0.0 { norm(error) / d } else { f64::NAN }
}

impl IterationMetrics {
    /// Metrics from the error alone (the normalised error needs `y_d`: NaN here).
    pub fn from_error(iteration: usize, error_rad: &[f64]) -> Self {
        let n = error_rad.len().max(1) as f64;
        let mse = error_rad.iter().map(|e| e * e).sum::<f64>() / n;
        let max = error_rad.iter().fold(0.0f64, |m, e| m.max(e.abs()));
        Self {
            iteration,
            mse_rad2: mse,
            rmse_rad: mse.sqrt(),
            rmse_deg: mse.sqrt().to_degrees(),
            max_abs_error_rad: max,
            max_abs_error_deg: max.to_degrees(),
            normalised_error: f64::NAN,
        }
    }

    pub fn from_tracking(iteration: usize, desired: &[f64], measured: &[f64]) -> Self {
        let e: Vec<f64> = desired.iter().zip(measured).map(|(d, y)| d - y).collect();
        Self {
            normalised_error: normalised_error(desired, &e),
            ..Self::from_error(iteration, &e)
        }
    }
}

/// Session summary (paper Tables 3–5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionSummary {
    pub iterations: usize,
    /// Mean of per-iteration RMSE over all iterations (Table 3).
    pub mean_rmse_deg: f64,
    /// RMSE of the final iteration (Table 4).
    pub final_rmse_deg: f64,
    pub best_rmse_deg: f64,
    pub best_iteration: usize,
    /// First iteration whose MSE ≤ 20 % of the session's maximum MSE (Table 5),
    /// counted from that maximum on: a session whose error only grew (a diverging
    /// controller) did not converge, however small its first error was.
    pub convergence_iteration: Option<usize>,
}

impl SessionSummary {
    pub fn from_iterations(its: &[IterationMetrics]) -> Option<Self> {
        let last = its.last()?;
        let peak = its.iter().enumerate().fold(
            0,
            |p, (k, i)| if i.mse_rad2 > its[p].mse_rad2 { k } else { p },
        );
        let max_mse = its[peak].mse_rad2;
        let best = its
            .iter()
            .min_by(|a, b| a.rmse_deg.total_cmp(&b.rmse_deg))?;
        Some(Self {
            iterations: its.len(),
            mean_rmse_deg: its.iter().map(|i| i.rmse_deg).sum::<f64>() / its.len() as f64,
            final_rmse_deg: last.rmse_deg,
            best_rmse_deg: best.rmse_deg,
            best_iteration: best.iteration,
            convergence_iteration: its[peak..]
                .iter()
                .find(|i| i.mse_rad2 <= 0.2 * max_mse)
                .map(|i| i.iteration),
        })
    }

    /// The convergence as a phrase every front end prints the same way:
    /// "converged at iteration 4" or "did not converge".
    pub fn convergence_text(&self) -> String {
        match self.convergence_iteration {
            Some(i) => format!("converged at iteration {i}"),
            None => "did not converge".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_and_convergence() {
        let m = IterationMetrics::from_error(1, &[0.1, -0.1, 0.2, 0.0]);
        assert!((m.mse_rad2 - 0.015).abs() < 1e-15);
        assert!((m.max_abs_error_rad - 0.2).abs() < 1e-15);
        let its: Vec<_> = [1.0, 0.5, 0.25, 0.15, 0.1]
            .iter()
            .enumerate()
            .map(|(i, &s)| IterationMetrics::from_error(i + 1, &[s, s]))
            .collect();
        let s = SessionSummary::from_iterations(&its).unwrap();
        // MSEs 1, .25, .0625, .0225, .01: first ≤ 0.2 is iteration 3.
        assert_eq!(s.convergence_iteration, Some(3));
        assert_eq!(s.convergence_text(), "converged at iteration 3");
        assert_eq!(s.best_iteration, 5);
    }

    #[test]
    fn a_diverging_session_has_not_converged() {
        // The error grows every trial (pdilc on a fatiguing subject): the first trial is
        // ≤ 20 % of the last one's MSE, but nothing was learnt.
        let its: Vec<_> = [0.1, 0.2, 0.3, 0.45]
            .iter()
            .enumerate()
            .map(|(i, &s)| IterationMetrics::from_error(i + 1, &[s, s]))
            .collect();
        let s = SessionSummary::from_iterations(&its).unwrap();
        assert_eq!(s.convergence_iteration, None);
        assert_eq!(s.convergence_text(), "did not converge");
        // Up first, then down: converged after the peak.
        let its: Vec<_> = [0.5, 1.0, 0.6, 0.3]
            .iter()
            .enumerate()
            .map(|(i, &s)| IterationMetrics::from_error(i + 1, &[s, s]))
            .collect();
        let s = SessionSummary::from_iterations(&its).unwrap();
        assert_eq!(s.convergence_iteration, Some(4));
    }

    #[test]
    fn normalised_error_is_error_norm_over_desired_norm() {
        let m = IterationMetrics::from_tracking(1, &[3.0, 4.0], &[3.0, 3.0]);
        assert!((m.normalised_error - 0.2).abs() < 1e-15);
        assert!(
            IterationMetrics::from_tracking(1, &[0.0], &[0.1])
                .normalised_error
                .is_nan()
        );
    }
}
