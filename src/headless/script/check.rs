//! The checks that need the profile, made before `--check` says ok and before any step
//! runs: every session has a model and a zero offset, its trajectory fits the profile's
//! range of motion and its longest rest is not below its rest.

use super::format::{Script, ScriptStep, invalid};
use crate::profile::Profile;
use crate::signal::Trajectory;

impl Script {
    /// Checks that need the profile: a session has a model and a zero offset.
    pub(super) fn check_against(&self, profile: &Profile) -> anyhow::Result<()> {
        let mut have_model = profile.model.is_some();
        let mut have_zero = profile.zero.is_some();
        for (step, line) in &self.steps {
            match step {
                ScriptStep::Zero { .. } => have_zero = true,
                ScriptStep::ModelFile { .. } | ScriptStep::ModelPretrain { .. } => {
                    have_model = true
                }
                ScriptStep::Session(s) => {
                    if !have_model {
                        return Err(invalid(
                            &self.origin,
                            *line,
                            Some("kind"),
                            format!(
                                "this session needs a model: profile '{}' has none, add a model step before it",
                                profile.id
                            ),
                        ));
                    }
                    if !have_zero {
                        return Err(invalid(
                            &self.origin,
                            *line,
                            Some("kind"),
                            format!(
                                "this session needs a zero offset: profile '{}' was never zeroed, add a zero step before it",
                                profile.id
                            ),
                        ));
                    }
                    let traj = s
                        .trajectory
                        .clone()
                        .unwrap_or_else(|| profile.session.trajectory.clone());
                    if s.trajectory.is_some()
                        && let Ok(t) = traj.parse::<Trajectory>()
                        && let Err(e) = t.check_readable()
                    {
                        return Err(invalid(
                            &self.origin,
                            s.trajectory_line.unwrap_or(*line),
                            Some("trajectory"),
                            e.to_string(),
                        ));
                    }
                    // A longest rest below the session's rest would silently become
                    // the rest: refused with the range instead.
                    let rest_s = s.rest_s.unwrap_or(profile.session.rest_s);
                    if let Some(m) = s.max_rest_s
                        && m < rest_s
                    {
                        return Err(invalid(
                            &self.origin,
                            s.max_rest_line.unwrap_or(*line),
                            Some("max_rest_s"),
                            format!(
                                "{m} must be from rest_s ({rest_s} s{}) to {} s",
                                if s.rest_s.is_none() {
                                    ", the profile's"
                                } else {
                                    ""
                                },
                                crate::limits::MAX_REST_S
                            ),
                        ));
                    }
                    let r = &profile.range_of_motion;
                    if let Ok(t) = traj.parse::<Trajectory>()
                        && let Err(m) = t.check_within(r.min_deg, r.max_deg)
                    {
                        return Err(invalid(
                            &self.origin,
                            s.trajectory_line.unwrap_or(*line),
                            Some("trajectory"),
                            m,
                        ));
                    }
                }
                ScriptStep::ElectrodeCheck { .. } => {}
            }
        }
        Ok(())
    }
}
