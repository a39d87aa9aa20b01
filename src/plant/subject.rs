//! Subject parameter sets: the four built-in subjects of docs/SUBJECT.md and TOML subject files.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Names of the built-in subjects, in docs/SUBJECT.md order.
pub const BUILTIN_SUBJECTS: [&str; 4] = ["unimpaired-1", "unimpaired-2", "stroke-1", "stroke-2"];

/// Every parameter of the simulated arm (docs/SUBJECT.md table). Units are in the field names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubjectParams {
    pub name: String,
    /// Forearm + hand mass (kg).
    pub mass_kg: f64,
    /// Centre-of-mass distance from the elbow (m).
    pub com_m: f64,
    /// Inertia about the elbow (kg·m²).
    pub inertia_kgm2: f64,
    /// Passive stiffness when θ < θ₀ (flexors stretched), N·m/rad.
    pub stiffness_ext_nm_per_rad: f64,
    /// Passive stiffness when θ ≥ θ₀, N·m/rad.
    pub stiffness_flex_nm_per_rad: f64,
    /// Passive spring neutral angle θ₀ (rad).
    pub neutral_rad: f64,
    /// Viscous damping B (N·m·s/rad).
    pub damping_nms_per_rad: f64,
    /// Joint-limit spring at extension: k1 (N·m), k2 (1/rad).
    pub ext_limit_k1_nm: f64,
    pub ext_limit_k2_per_rad: f64,
    /// Joint-limit spring at flexion: k3 (N·m), k4 (1/rad).
    pub flex_limit_k3_nm: f64,
    pub flex_limit_k4_per_rad: f64,
    /// Maximum flexion θ_max (rad).
    pub theta_max_rad: f64,
    /// Recruitment: pulse width at 5 % of c1 (µs).
    pub u_dead_us: f64,
    /// Recruitment: pulse width at 95 % of c1 (µs).
    pub u_sat_us: f64,
    /// Maximum FES torque c1 (N·m).
    pub c1_nm: f64,
    /// Activation dynamics natural frequency ωₙ (rad/s).
    pub lad_wn_rad_s: f64,
    /// Torque–angle optimum θ_opt (rad) and width w_l (rad).
    pub theta_opt_rad: f64,
    pub width_rad: f64,
    /// Torque–velocity slope c_v (s/rad).
    pub c_v_s_per_rad: f64,
    /// Spasticity gain G_s (N·m·s/rad) and velocity threshold v_th (rad/s).
    pub spasticity_nms_per_rad: f64,
    pub spasticity_vth_rad_s: f64,
    /// Fatigue and recovery time constants (s) and minimum fitness φ_min.
    pub t_fat_s: f64,
    pub t_rec_s: f64,
    pub phi_min: f64,
    /// Voluntary effort (a simulation assumption, docs/SUBJECT.md): while the person is
    /// shown a target, their own torque is this fraction of what following it needs
    /// (0: no voluntary effort, the default; 1: they follow it unaided).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub voluntary_fraction: f64,
    /// How long the person's own torque lags the target (s).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub voluntary_delay_s: f64,
    /// Amplitude of the tremor on the person's own torque (N·m) while they try …
    #[serde(default, skip_serializing_if = "is_zero")]
    pub tremor_nm: f64,
    /// … and its frequency (Hz).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub tremor_hz: f64,
    /// Slow recovery (an assumption): the voluntary fraction grows by this much with
    /// every earlier session of the profile, up to 1 ([`SubjectParams::after_sessions`]).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub voluntary_recovery_per_session: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

#[derive(Debug, thiserror::Error)]
pub enum SubjectError {
    #[error(
        "unknown subject '{0}' (built-in: unimpaired-1, unimpaired-2, stroke-1, stroke-2, or a .toml file)"
    )]
    Unknown(String),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: field '{field}': {message}")]
    Invalid {
        path: String,
        field: String,
        message: String,
    },
}

impl SubjectParams {
    /// A built-in subject by name.
    pub fn builtin(name: &str) -> Option<SubjectParams> {
        let base = SubjectParams {
            name: name.to_string(),
            mass_kg: 1.89,
            com_m: 0.173,
            inertia_kgm2: 0.088,
            stiffness_ext_nm_per_rad: 1.0,
            stiffness_flex_nm_per_rad: 1.0,
            neutral_rad: 0.35,
            damping_nms_per_rad: 0.30,
            ext_limit_k1_nm: 2.0,
            ext_limit_k2_per_rad: 10.0,
            flex_limit_k3_nm: 2.0,
            flex_limit_k4_per_rad: 10.0,
            theta_max_rad: 2.44,
            u_dead_us: 120.0,
            u_sat_us: 450.0,
            c1_nm: 9.0,
            lad_wn_rad_s: 10.0,
            theta_opt_rad: 1.57,
            width_rad: 2.2,
            c_v_s_per_rad: 0.10,
            spasticity_nms_per_rad: 0.0,
            spasticity_vth_rad_s: 0.0,
            t_fat_s: 60.0,
            t_rec_s: 60.0,
            phi_min: 0.4,
            voluntary_fraction: 0.0,
            voluntary_delay_s: 0.0,
            tremor_nm: 0.0,
            tremor_hz: 0.0,
            voluntary_recovery_per_session: 0.0,
        };
        Some(match name {
            "unimpaired-1" => base,
            "unimpaired-2" => SubjectParams {
                mass_kg: 1.24,
                com_m: 0.158,
                inertia_kgm2: 0.048,
                stiffness_ext_nm_per_rad: 0.6,
                stiffness_flex_nm_per_rad: 0.6,
                damping_nms_per_rad: 0.25,
                u_dead_us: 100.0,
                u_sat_us: 400.0,
                c1_nm: 6.0,
                lad_wn_rad_s: 11.0,
                ..base
            },
            "stroke-1" => SubjectParams {
                mass_kg: 2.02,
                com_m: 0.170,
                inertia_kgm2: 0.090,
                stiffness_ext_nm_per_rad: 3.0,
                stiffness_flex_nm_per_rad: 1.0,
                neutral_rad: 0.52,
                damping_nms_per_rad: 0.35,
                theta_max_rad: 2.2,
                u_dead_us: 150.0,
                u_sat_us: 500.0,
                c1_nm: 6.0,
                lad_wn_rad_s: 6.0,
                c_v_s_per_rad: 0.15,
                spasticity_nms_per_rad: 0.3,
                spasticity_vth_rad_s: 0.5,
                t_fat_s: 40.0,
                t_rec_s: 80.0,
                phi_min: 0.3,
                ..base
            },
            "stroke-2" => SubjectParams {
                mass_kg: 1.41,
                com_m: 0.153,
                inertia_kgm2: 0.051,
                stiffness_ext_nm_per_rad: 4.0,
                stiffness_flex_nm_per_rad: 0.8,
                neutral_rad: 0.61,
                damping_nms_per_rad: 0.45,
                theta_max_rad: 2.1,
                u_dead_us: 180.0,
                u_sat_us: 600.0,
                c1_nm: 5.0,
                lad_wn_rad_s: 5.0,
                c_v_s_per_rad: 0.15,
                spasticity_nms_per_rad: 0.6,
                spasticity_vth_rad_s: 0.3,
                t_fat_s: 30.0,
                t_rec_s: 90.0,
                phi_min: 0.3,
                ..base
            },
            _ => return None,
        })
    }

    /// This person after `sessions` earlier sessions: the voluntary fraction grown by
    /// the simulated recovery (never above 1). Without recovery, unchanged.
    pub fn after_sessions(&self, sessions: usize) -> SubjectParams {
        let mut p = self.clone();
        if p.voluntary_recovery_per_session > 0.0 {
            p.voluntary_fraction = (p.voluntary_fraction
                + p.voluntary_recovery_per_session * sessions as f64)
                .min(1.0);
        }
        p
    }

    /// Whether the person adds torque of their own when shown a target.
    pub fn voluntary(&self) -> bool {
        self.voluntary_fraction > 0.0 || self.tremor_nm > 0.0
    }

    /// A built-in name, or a path to a TOML subject file.
    pub fn resolve(spec: &str) -> Result<SubjectParams, SubjectError> {
        Self::resolve_day(spec).map(|(p, _)| p)
    }

    /// [`Self::resolve`], with the day's change a subject file applied (zero without one).
    pub fn resolve_day(spec: &str) -> Result<(SubjectParams, super::DayShift), SubjectError> {
        if let Some(p) = Self::builtin(spec) {
            return Ok((p, super::DayShift::default()));
        }
        let path = super::shipped::locate(spec);
        if spec.ends_with(".toml") || path.exists() {
            let p = path.display().to_string();
            let text = std::fs::read_to_string(&path).map_err(|source| SubjectError::Io {
                path: p.clone(),
                source,
            })?;
            return Self::parse_day(&text, &p);
        }
        Err(SubjectError::Unknown(spec.to_string()))
    }

    /// Load a subject file. The file may start from a built-in with `base = "stroke-1"`
    /// and override fields; without `base` every field must be given.
    pub fn load(path: &Path) -> Result<SubjectParams, SubjectError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| SubjectError::Io {
            path: p.clone(),
            source,
        })?;
        Self::parse(&text, &p)
    }

    /// Parse subject TOML text; `origin` names the file in errors. A `[day_change]`
    /// table is applied: the arm as it is on that day (docs/SUBJECT.md).
    pub fn parse(text: &str, origin: &str) -> Result<SubjectParams, SubjectError> {
        Self::parse_day(text, origin).map(|(p, _)| p)
    }

    /// [`Self::parse`], with the day's change the file applied (zero without one).
    pub fn parse_day(
        text: &str,
        origin: &str,
    ) -> Result<(SubjectParams, super::DayShift), SubjectError> {
        let perr = |e: toml::de::Error| SubjectError::Parse {
            path: origin.to_string(),
            message: one_line(&e),
        };
        let mut table: toml::Table = text.parse().map_err(perr)?;
        let day: super::DayChange = match table.remove("day_change") {
            Some(v) => v.try_into().map_err(perr)?,
            None => super::DayChange::default(),
        };
        day.validate()
            .map_err(|(field, message)| SubjectError::Invalid {
                path: origin.to_string(),
                field,
                message,
            })?;
        if let Some(base) = table.remove("base") {
            let base_name = base.as_str().ok_or_else(|| SubjectError::Invalid {
                path: origin.to_string(),
                field: "base".into(),
                message: "must be a built-in subject name".into(),
            })?;
            let base = Self::builtin(base_name).ok_or_else(|| SubjectError::Invalid {
                path: origin.to_string(),
                field: "base".into(),
                message: format!("unknown built-in subject '{base_name}'"),
            })?;
            let mut merged = toml::Table::try_from(&base).expect("params serialize");
            for (k, v) in table {
                merged.insert(k, v);
            }
            table = merged;
        }
        let mut params: SubjectParams = toml::Value::Table(table).try_into().map_err(perr)?;
        let shift = day.shift();
        shift.apply(&mut params);
        params
            .validate()
            .map_err(|(field, message)| SubjectError::Invalid {
                path: origin.to_string(),
                field,
                message,
            })?;
        Ok((params, shift))
    }

    /// Physical plausibility checks; returns (field, message) of the first failure.
    pub fn validate(&self) -> Result<(), (String, String)> {
        // Every number must be finite: a NaN (e.g. `neutral_rad = nan`) would pass the
        // range checks below and give NaN angles.
        let all = [
            ("mass_kg", self.mass_kg),
            ("com_m", self.com_m),
            ("inertia_kgm2", self.inertia_kgm2),
            ("stiffness_ext_nm_per_rad", self.stiffness_ext_nm_per_rad),
            ("stiffness_flex_nm_per_rad", self.stiffness_flex_nm_per_rad),
            ("neutral_rad", self.neutral_rad),
            ("damping_nms_per_rad", self.damping_nms_per_rad),
            ("ext_limit_k1_nm", self.ext_limit_k1_nm),
            ("ext_limit_k2_per_rad", self.ext_limit_k2_per_rad),
            ("flex_limit_k3_nm", self.flex_limit_k3_nm),
            ("flex_limit_k4_per_rad", self.flex_limit_k4_per_rad),
            ("theta_max_rad", self.theta_max_rad),
            ("u_dead_us", self.u_dead_us),
            ("u_sat_us", self.u_sat_us),
            ("c1_nm", self.c1_nm),
            ("lad_wn_rad_s", self.lad_wn_rad_s),
            ("theta_opt_rad", self.theta_opt_rad),
            ("width_rad", self.width_rad),
            ("c_v_s_per_rad", self.c_v_s_per_rad),
            ("spasticity_nms_per_rad", self.spasticity_nms_per_rad),
            ("spasticity_vth_rad_s", self.spasticity_vth_rad_s),
            ("t_fat_s", self.t_fat_s),
            ("t_rec_s", self.t_rec_s),
            ("phi_min", self.phi_min),
            ("voluntary_fraction", self.voluntary_fraction),
            ("voluntary_delay_s", self.voluntary_delay_s),
            ("tremor_nm", self.tremor_nm),
            ("tremor_hz", self.tremor_hz),
            (
                "voluntary_recovery_per_session",
                self.voluntary_recovery_per_session,
            ),
        ];
        for (f, v) in all {
            if !v.is_finite() {
                return Err((f.into(), format!("must be a finite number, got {v}")));
            }
        }
        let positive = [
            ("mass_kg", self.mass_kg),
            ("com_m", self.com_m),
            ("inertia_kgm2", self.inertia_kgm2),
            ("damping_nms_per_rad", self.damping_nms_per_rad),
            ("u_dead_us", self.u_dead_us),
            ("c1_nm", self.c1_nm),
            ("lad_wn_rad_s", self.lad_wn_rad_s),
            ("width_rad", self.width_rad),
            ("t_fat_s", self.t_fat_s),
            ("t_rec_s", self.t_rec_s),
            ("theta_max_rad", self.theta_max_rad),
        ];
        for (f, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err((f.into(), format!("must be a positive number, got {v}")));
            }
        }
        if !(self.u_sat_us > self.u_dead_us * 1.05 && self.u_sat_us / self.u_dead_us < 50.0) {
            return Err((
                "u_sat_us".into(),
                "must be above u_dead_us (and below 50× it)".into(),
            ));
        }
        if self.u_sat_us > crate::limits::hard_max_pw_us() {
            return Err((
                "u_sat_us".into(),
                format!("must be at most {} µs", crate::limits::HARD_MAX_PW_US),
            ));
        }
        if !(0.0..=1.0).contains(&self.voluntary_fraction) {
            return Err(("voluntary_fraction".into(), "must be in [0, 1]".into()));
        }
        if !(0.0..=2.0).contains(&self.voluntary_delay_s) {
            return Err(("voluntary_delay_s".into(), "must be in [0, 2] s".into()));
        }
        if !(0.0..=0.5).contains(&self.voluntary_recovery_per_session) {
            return Err((
                "voluntary_recovery_per_session".into(),
                "must be in [0, 0.5]".into(),
            ));
        }
        if !(0.0..=self.c1_nm).contains(&self.tremor_nm) {
            return Err(("tremor_nm".into(), "must be in [0, c1_nm] N·m".into()));
        }
        if self.tremor_nm > 0.0 && !(self.tremor_hz > 0.0 && self.tremor_hz <= 20.0) {
            return Err((
                "tremor_hz".into(),
                "must be in (0, 20] Hz when tremor_nm is set".into(),
            ));
        }
        if !(0.0..1.0).contains(&self.phi_min) {
            return Err(("phi_min".into(), "must be in [0, 1)".into()));
        }
        for (f, v) in [
            ("stiffness_ext_nm_per_rad", self.stiffness_ext_nm_per_rad),
            ("stiffness_flex_nm_per_rad", self.stiffness_flex_nm_per_rad),
            ("spasticity_nms_per_rad", self.spasticity_nms_per_rad),
            ("c_v_s_per_rad", self.c_v_s_per_rad),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((f.into(), format!("must be ≥ 0, got {v}")));
            }
        }
        Ok(())
    }
}

fn one_line(e: &toml::de::Error) -> String {
    e.message().trim().replace('\n', " ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_validate() {
        for n in BUILTIN_SUBJECTS {
            SubjectParams::builtin(n).unwrap().validate().unwrap();
        }
    }

    #[test]
    fn file_with_base_overrides() {
        let p = SubjectParams::parse("base = \"stroke-1\"\nname = \"x\"\nc1_nm = 7.5\n", "x.toml")
            .unwrap();
        assert_eq!(p.c1_nm, 7.5);
        assert_eq!(p.lad_wn_rad_s, 6.0);
    }

    #[test]
    fn non_finite_values_are_refused_with_their_field() {
        for (field, v) in [
            ("neutral_rad", "nan"),
            ("theta_opt_rad", "inf"),
            ("ext_limit_k1_nm", "-inf"),
        ] {
            let e =
                SubjectParams::parse(&format!("base = \"stroke-1\"\n{field} = {v}\n"), "x.toml")
                    .unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains(field) && msg.contains("finite"), "{msg}");
        }
    }

    #[test]
    fn unknown_field_is_named() {
        let e = SubjectParams::parse("base = \"stroke-1\"\nc1 = 7.5\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("c1"), "{e}");
        let e =
            SubjectParams::parse("base = \"stroke-1\"\nu_sat_us = 1500.0\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("u_sat_us"), "{e}");
    }
}
