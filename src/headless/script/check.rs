//! The checks that need the profile, made before `--check` says ok and before any step
//! runs: every session has a model and a zero offset, and its trajectory fits the profile.

use super::format::{Script, Step, invalid};
use crate::profile::Profile;
use crate::signal::Trajectory;

impl Script {
    /// Checks that need the profile: a session has a model and a zero offset.
    pub(super) fn check_against(&self, profile: &Profile) -> anyhow::Result<()> {
        let mut have_model = profile.model.is_some();
        let mut have_zero = profile.zero.is_some();
        for (step, line) in &self.steps {
            match step {
                Step::Zero { .. } => have_zero = true,
                Step::ModelFile { .. } | Step::ModelPretrain { .. } => have_model = true,
                Step::Session(s) => {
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
                    if let Ok(
                        Trajectory::Bell { amplitude_deg, .. }
                        | Trajectory::RaisedSine { amplitude_deg },
                    ) = traj.parse::<Trajectory>()
                        && amplitude_deg > profile.range_of_motion.max_deg
                    {
                        return Err(invalid(
                            &self.origin,
                            s.trajectory_line.unwrap_or(*line),
                            Some("trajectory"),
                            format!(
                                "amplitude {amplitude_deg}° is above the profile's range_of_motion.max_deg ({}°)",
                                profile.range_of_motion.max_deg
                            ),
                        ));
                    }
                }
                Step::ElectrodeCheck { .. } => {}
            }
        }
        Ok(())
    }
}
