//! Desired elbow trajectories y_d(t), in radians, sampled at t = 1 … N (y_k = [y(1) … y(N)]).

use crate::numfmt::Num;
use serde::{Deserialize, Serialize};

/// A desired trajectory. Textual form (command line, profiles): `bell[:A_DEG[:C_S[:SIGMA_S]]]`,
/// `sine[:A_DEG]` (raised sine: one smooth rise and fall over the trial),
/// `plateau[:A_DEG[:RISE_S[:HOLD_S]]]` (rise, hold, fall, centred in the trial),
/// `two-peaks[:A_DEG]` (two movements in one trial), `csv:PATH`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Trajectory {
    /// Gaussian membership curve A·exp(−(t−c)²/(2σ²)) (the paper's default).
    Bell {
        amplitude_deg: f64,
        center_s: f64,
        sigma_s: f64,
    },
    /// A·(1 − cos(2πt/T))/2 over the trial (T = trial length).
    RaisedSine { amplitude_deg: f64 },
    /// A half-cosine rise over `rise_s`, a hold of `hold_s` at A, the mirrored fall,
    /// centred in the trial: a hold asks the muscle for a sustained contraction.
    Plateau {
        amplitude_deg: f64,
        rise_s: f64,
        hold_s: f64,
    },
    /// Two bells of height A at a third and two thirds of the trial (σ = T/14), the
    /// arm nearly down between them: two movements in one trial.
    TwoPeaks { amplitude_deg: f64 },
    /// Degrees, one value per line (or `t_s,angle_deg` rows), resampled to the trial.
    Csv { path: String },
}

#[derive(Debug, thiserror::Error)]
pub enum TrajectoryError {
    #[error(
        "bad trajectory '{0}': expected bell[:A_DEG[:C_S[:SIGMA_S]]], sine[:A_DEG], plateau[:A_DEG[:RISE_S[:HOLD_S]]], two-peaks[:A_DEG] or csv:PATH"
    )]
    Syntax(String),
    #[error("trajectory amplitude {}° is outside 0–150°", Num(*.0))]
    Amplitude(f64),
    /// A bell's centre or width that is not a finite number in its range.
    #[error("trajectory {name} {} s is outside {range} s", Num(*value))]
    Parameter {
        name: &'static str,
        value: f64,
        range: &'static str,
    },
    #[error("{path}:{line}: {message}")]
    Csv {
        path: String,
        line: usize,
        message: String,
    },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

impl Default for Trajectory {
    fn default() -> Self {
        Trajectory::Bell {
            amplitude_deg: 50.0,
            center_s: 12.0,
            sigma_s: 3.5,
        }
    }
}

impl std::str::FromStr for Trajectory {
    type Err = TrajectoryError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || TrajectoryError::Syntax(s.to_string());
        let (kind, rest) = s.split_once(':').unwrap_or((s, ""));
        let nums = |rest: &str| -> Result<Vec<f64>, TrajectoryError> {
            if rest.is_empty() {
                return Ok(vec![]);
            }
            rest.split(':')
                .map(|x| x.trim().parse::<f64>().map_err(|_| bad()))
                .collect()
        };
        let t = match kind {
            "bell" => {
                let n = nums(rest)?;
                if n.len() > 3 {
                    return Err(bad());
                }
                Trajectory::Bell {
                    amplitude_deg: n.first().copied().unwrap_or(50.0),
                    center_s: n.get(1).copied().unwrap_or(12.0),
                    sigma_s: n.get(2).copied().unwrap_or(3.5),
                }
            }
            "sine" | "raised-sine" => {
                let n = nums(rest)?;
                if n.len() > 1 {
                    return Err(bad());
                }
                Trajectory::RaisedSine {
                    amplitude_deg: n.first().copied().unwrap_or(50.0),
                }
            }
            "plateau" | "hold" => {
                let n = nums(rest)?;
                if n.len() > 3 {
                    return Err(bad());
                }
                Trajectory::Plateau {
                    amplitude_deg: n.first().copied().unwrap_or(50.0),
                    rise_s: n.get(1).copied().unwrap_or(6.0),
                    hold_s: n.get(2).copied().unwrap_or(6.0),
                }
            }
            "two-peaks" | "twopeaks" => {
                let n = nums(rest)?;
                if n.len() > 1 {
                    return Err(bad());
                }
                Trajectory::TwoPeaks {
                    amplitude_deg: n.first().copied().unwrap_or(50.0),
                }
            }
            "csv" if !rest.is_empty() => Trajectory::Csv {
                path: rest.to_string(),
            },
            _ => return Err(bad()),
        };
        t.check()?;
        Ok(t)
    }
}

impl std::fmt::Display for Trajectory {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Trajectory::Bell {
                amplitude_deg,
                center_s,
                sigma_s,
            } => {
                if (*center_s, *sigma_s) == (12.0, 3.5) {
                    write!(f, "bell:{amplitude_deg}")
                } else {
                    write!(f, "bell:{amplitude_deg}:{center_s}:{sigma_s}")
                }
            }
            Trajectory::RaisedSine { amplitude_deg } => write!(f, "sine:{amplitude_deg}"),
            Trajectory::Plateau {
                amplitude_deg,
                rise_s,
                hold_s,
            } => {
                if (*rise_s, *hold_s) == (6.0, 6.0) {
                    write!(f, "plateau:{amplitude_deg}")
                } else {
                    write!(f, "plateau:{amplitude_deg}:{rise_s}:{hold_s}")
                }
            }
            Trajectory::TwoPeaks { amplitude_deg } => write!(f, "two-peaks:{amplitude_deg}"),
            Trajectory::Csv { path } => write!(f, "csv:{path}"),
        }
    }
}

impl Trajectory {
    /// Every parameter finite and in range: a NaN centre or width would give a
    /// trajectory of NaN that no metric or stop could make sense of.
    pub fn check(&self) -> Result<(), TrajectoryError> {
        let amplitude = |a: f64| {
            if (0.0..=150.0).contains(&a) {
                Ok(())
            } else {
                Err(TrajectoryError::Amplitude(a))
            }
        };
        match self {
            Trajectory::Bell {
                amplitude_deg,
                center_s,
                sigma_s,
            } => {
                amplitude(*amplitude_deg)?;
                // The longest trial is 600 s: the peak lies within it.
                if !(0.0..=600.0).contains(center_s) {
                    return Err(TrajectoryError::Parameter {
                        name: "centre",
                        value: *center_s,
                        range: "0–600",
                    });
                }
                if !(*sigma_s > 0.0 && *sigma_s <= 600.0) {
                    return Err(TrajectoryError::Parameter {
                        name: "width (sigma)",
                        value: *sigma_s,
                        range: "(0, 600]",
                    });
                }
            }
            Trajectory::RaisedSine { amplitude_deg } | Trajectory::TwoPeaks { amplitude_deg } => {
                amplitude(*amplitude_deg)?
            }
            Trajectory::Plateau {
                amplitude_deg,
                rise_s,
                hold_s,
            } => {
                amplitude(*amplitude_deg)?;
                if !(*rise_s > 0.0 && *rise_s <= 300.0) {
                    return Err(TrajectoryError::Parameter {
                        name: "rise",
                        value: *rise_s,
                        range: "(0, 300]",
                    });
                }
                if !(0.0..=600.0).contains(hold_s) {
                    return Err(TrajectoryError::Parameter {
                        name: "hold",
                        value: *hold_s,
                        range: "0–600",
                    });
                }
            }
            Trajectory::Csv { .. } => {}
        }
        Ok(())
    }

    /// The trajectory can be sampled: for `csv:` the file exists and holds a usable
    /// trajectory (checked up front, before anything runs or is saved).
    pub fn check_readable(&self) -> Result<(), TrajectoryError> {
        self.check()?;
        if let Trajectory::Csv { .. } = self {
            self.sample(2, 0.01)?;
        }
        Ok(())
    }

    /// The lowest and highest angle the trajectory asks for (°): 0 and the amplitude
    /// for a bell or raised sine, the file's extremes for `csv:` (resampling only
    /// interpolates between its values).
    pub fn extent_deg(&self) -> Result<(f64, f64), TrajectoryError> {
        self.check()?;
        Ok(match self {
            Trajectory::Bell { amplitude_deg, .. }
            | Trajectory::RaisedSine { amplitude_deg }
            | Trajectory::Plateau { amplitude_deg, .. }
            | Trajectory::TwoPeaks { amplitude_deg } => (0.0, *amplitude_deg),
            Trajectory::Csv { path } => {
                let v = read_csv_degrees(path)?;
                v.iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
                        (lo.min(x), hi.max(x))
                    })
            }
        })
    }

    /// Refuse a trajectory that leaves the range of motion `min_deg`…`max_deg` (°): the
    /// one check every front end and the session step use, before anything stimulates
    /// (docs/SAFETY.md, "Range of motion"). The message names the trajectory.
    pub fn check_within(&self, min_deg: f64, max_deg: f64) -> Result<(), String> {
        let (lo, hi) = self
            .extent_deg()
            .map_err(|e| format!("trajectory {self}: {e}"))?;
        let deg = |x: f64| Num((x * 10.0).round() / 10.0);
        if hi > max_deg {
            return Err(format!(
                "trajectory {self} reaches {}°, above the profile's range_of_motion.max_deg ({}°)",
                Num(hi),
                deg(max_deg)
            ));
        }
        if lo < min_deg {
            return Err(format!(
                "trajectory {self} goes down to {}°, below the profile's range_of_motion.min_deg ({}°)",
                Num(lo),
                deg(min_deg)
            ));
        }
        Ok(())
    }

    /// y_d(1) … y_d(n) in radians for sample period `ts`.
    pub fn sample(&self, n: usize, ts: f64) -> Result<Vec<f64>, TrajectoryError> {
        // Also for trajectories that did not come through `parse` (records, serde).
        self.check()?;
        let t_end = n as f64 * ts;
        Ok(match self {
            Trajectory::Bell {
                amplitude_deg,
                center_s,
                sigma_s,
            } => (1..=n)
                .map(|i| {
                    let t = i as f64 * ts;
                    amplitude_deg.to_radians()
                        * (-(t - center_s).powi(2) / (2.0 * sigma_s * sigma_s)).exp()
                })
                .collect(),
            Trajectory::RaisedSine { amplitude_deg } => (1..=n)
                .map(|i| {
                    let t = i as f64 * ts;
                    amplitude_deg.to_radians()
                        * 0.5
                        * (1.0 - (2.0 * std::f64::consts::PI * t / t_end).cos())
                })
                .collect(),
            Trajectory::Plateau {
                amplitude_deg,
                rise_s,
                hold_s,
            } => {
                let a = amplitude_deg.to_radians();
                let start = ((t_end - (2.0 * rise_s + hold_s)) / 2.0).max(0.0);
                let ramp = |x: f64| 0.5 * (1.0 - (std::f64::consts::PI * x.clamp(0.0, 1.0)).cos());
                (1..=n)
                    .map(|i| {
                        let t = i as f64 * ts - start;
                        let fall = t - rise_s - hold_s;
                        a * if fall > 0.0 {
                            1.0 - ramp(fall / rise_s)
                        } else {
                            ramp(t / rise_s)
                        }
                    })
                    .collect()
            }
            Trajectory::TwoPeaks { amplitude_deg } => {
                let a = amplitude_deg.to_radians();
                let sigma = t_end / 14.0;
                let bell = |t: f64, c: f64| (-(t - c).powi(2) / (2.0 * sigma * sigma)).exp();
                (1..=n)
                    .map(|i| {
                        let t = i as f64 * ts;
                        a * (bell(t, t_end / 3.0) + bell(t, 2.0 * t_end / 3.0))
                    })
                    .collect()
            }
            Trajectory::Csv { path } => {
                let values = read_csv_degrees(path)?;
                resample(&values, n)
                    .into_iter()
                    .map(f64::to_radians)
                    .collect()
            }
        })
    }
}

/// Read one angle (degrees) per row; a row `t,angle` takes its last column.
fn read_csv_degrees(path: &str) -> Result<Vec<f64>, TrajectoryError> {
    let text = std::fs::read_to_string(path).map_err(|source| TrajectoryError::Io {
        path: path.to_string(),
        source,
    })?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let last = line.rsplit(',').next().unwrap_or("").trim();
        match last.parse::<f64>() {
            Ok(v) if v.is_finite() && (-10.0..=150.0).contains(&v) => out.push(v),
            Ok(v) => {
                return Err(TrajectoryError::Csv {
                    path: path.into(),
                    line: i + 1,
                    message: format!("angle {v}° outside −10…150°"),
                });
            }
            Err(_) if out.is_empty() && i == 0 => continue, // header
            Err(_) => {
                return Err(TrajectoryError::Csv {
                    path: path.into(),
                    line: i + 1,
                    message: format!("'{last}' is not a number"),
                });
            }
        }
    }
    if out.len() < 2 {
        return Err(TrajectoryError::Csv {
            path: path.into(),
            line: 1,
            message: "needs at least two samples".into(),
        });
    }
    Ok(out)
}

/// Linear resampling of `v` to `n` points spanning the same interval.
fn resample(v: &[f64], n: usize) -> Vec<f64> {
    if v.len() == n {
        return v.to_vec();
    }
    (0..n)
        .map(|i| {
            let x = i as f64 * (v.len() - 1) as f64 / (n.max(2) - 1) as f64;
            let j = (x.floor() as usize).min(v.len() - 2);
            let f = x - j as f64;
            v[j] * (1.0 - f) + v[j + 1] * f
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plateau_holds_its_angle_and_two_peaks_come_down_between_them() {
        let ts = 0.01;
        let n = 2400;
        let p: Trajectory = "plateau:60:6:6".parse().unwrap();
        let y: Vec<f64> = p
            .sample(n, ts)
            .unwrap()
            .iter()
            .map(|r| r.to_degrees())
            .collect();
        // 3 s lead, 6 s rise, 6 s hold (9–15 s), 6 s fall, 3 s tail.
        for (i, v) in y.iter().enumerate() {
            let t = (i + 1) as f64 * ts;
            if (9.05..=14.95).contains(&t) {
                assert!((v - 60.0).abs() < 1e-6, "hold at {t} s: {v}");
            }
            if !(2.95..=21.05).contains(&t) {
                assert!(v.abs() < 1e-6, "rest at {t} s: {v}");
            }
        }
        assert!(y.windows(2).all(|w| (w[1] - w[0]).abs() < 0.2), "smooth");
        let two: Trajectory = "two-peaks:45".parse().unwrap();
        let y: Vec<f64> = two
            .sample(n, ts)
            .unwrap()
            .iter()
            .map(|r| r.to_degrees())
            .collect();
        let (first, second) = y.split_at(n / 2);
        let max = |v: &[f64]| v.iter().cloned().fold(f64::MIN, f64::max);
        assert!((max(first) - 45.0).abs() < 0.01 && (max(second) - 45.0).abs() < 0.01);
        assert!(
            y[n / 2] < 0.2 * 45.0,
            "down between the peaks: {}",
            y[n / 2]
        );
        assert_eq!(two.extent_deg().unwrap(), (0.0, 45.0));
        assert!("plateau:60:0".parse::<Trajectory>().is_err());
        assert!("plateau:60:6:-1".parse::<Trajectory>().is_err());
        assert!("two-peaks:45:3".parse::<Trajectory>().is_err());
    }

    #[test]
    fn parses_and_prints() {
        for s in [
            "bell:50",
            "bell:35",
            "sine:50",
            "bell:40:10:3",
            "plateau:60",
            "plateau:60:4:8",
            "two-peaks:45",
        ] {
            let t: Trajectory = s.parse().unwrap();
            assert_eq!(t.to_string(), s);
        }
        assert!("bell:500".parse::<Trajectory>().is_err());
        assert!("wave".parse::<Trajectory>().is_err());
    }

    #[test]
    fn non_finite_or_out_of_range_parameters_are_refused() {
        for s in [
            "bell:50:nan",
            "bell:50:inf",
            "bell:50:-3",
            "bell:50:12:nan",
            "bell:50:12:0",
            "bell:50:12:1e300",
            "bell:nan",
            "sine:nan",
            "sine:-1",
        ] {
            let e = s.parse::<Trajectory>().expect_err(s).to_string();
            assert!(!e.contains("bad trajectory '"), "{s}: {e}");
        }
        let e = "bell:50:nan".parse::<Trajectory>().unwrap_err().to_string();
        assert_eq!(e, "trajectory centre NaN s is outside 0–600 s");
        let e = "bell:1e300".parse::<Trajectory>().unwrap_err().to_string();
        assert_eq!(e, "trajectory amplitude 1e300° is outside 0–150°");
        // A trajectory built without parsing (a record, a profile through serde).
        let t = Trajectory::Bell {
            amplitude_deg: 50.0,
            center_s: f64::NAN,
            sigma_s: 3.5,
        };
        assert!(t.sample(10, 0.01).is_err());
    }

    #[test]
    fn bell_peaks_at_center() {
        let y = Trajectory::default().sample(2400, 0.01).unwrap();
        let (imax, ymax) = y
            .iter()
            .enumerate()
            .fold((0, 0.0), |a, (i, &v)| if v > a.1 { (i, v) } else { a });
        assert_eq!(imax + 1, 1200);
        assert!((ymax - 50f64.to_radians()).abs() < 1e-12);
        assert!(y[0] < 0.01);
    }
}
