//! The electrode check step: the threshold ramp of [`check_electrodes`] as a trial of
//! the session engine on the bench's devices (every stop path of a trial, the bench's
//! emergency stop), compared with and appended to the profile's electrode-check history.

use super::{Bench, ElectrodeEvent, Sink, WorkflowError, WorkflowEvent};
use crate::control::Limiter;
use crate::device::sciencemode::SM4_ELECTRODE_DETECT_MIN_MA;
use crate::profile::Profile;
use crate::session::electrode_check::{
    CheckConfig, ElectrodeCheckError, ElectrodeCheckResult, check_electrodes,
};
use crate::session::events::FnSink;
use crate::session::sensor_watch::FrozenRule;
use crate::session::{SessionConfig, SessionEngine, SessionEvent};

/// What a front end may choose about the check; the rest comes from the profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckPlan {
    pub ramp_us_per_s: f64,
    /// Ramp cap (µs); never above the bench's ceiling ([`Bench::max_pw_us`]). `None`:
    /// the ceiling.
    pub cap_us: Option<u16>,
}

impl Default for CheckPlan {
    fn default() -> Self {
        Self {
            ramp_us_per_s: CheckConfig::default().ramp_us_per_s,
            cap_us: None,
        }
    }
}

/// Run the check on the session engine (every stop path of a trial in force). A check
/// cut short (emergency stop, sensor fault, device fault, range of motion) is reported
/// as [`ElectrodeEvent::Stopped`] and returned as [`WorkflowError::Stopped`]; a finished
/// check (any verdict, "no response" included) is written into the profile.
pub fn electrode_check_step(
    bench: &mut Bench,
    plan: &CheckPlan,
    sink: Sink<'_>,
) -> Result<ElectrodeCheckResult, WorkflowError> {
    let Some(zero) = bench.zero() else {
        return Err(WorkflowError::Order("zero the sensor first"));
    };
    let max = bench.max_pw_us();
    let p = &bench.profile;
    let cc = CheckConfig {
        ramp_us_per_s: plan.ramp_us_per_s,
        cap_us: plan.cap_us.unwrap_or(max).min(max),
        max_angle_deg: 30.0f64.min(p.range_of_motion.max_deg),
        history: p.electrode_checks.clone(),
        ..CheckConfig::default()
    };
    let sc = SessionConfig {
        limiter: Limiter::new(f64::from(cc.cap_us), p.stimulation.rate_limit_us_per_sample),
        rom_min_deg: p.range_of_motion.min_deg,
        rom_max_deg: p.range_of_motion.max_deg,
        zero_offset_rad: zero.offset_rad,
        frozen: FrozenRule::for_electrode_check(p),
        ..SessionConfig::default()
    };
    sink(WorkflowEvent::Electrodes(ElectrodeEvent::Started {
        ramp_us_per_s: cc.ramp_us_per_s,
        cap_us: cc.cap_us as f64,
        warning: detection_warning(p),
    }));
    let estop = bench.estop.clone();
    let d = bench.devices()?;
    let mut progress = RampProgress::default();
    let r = {
        let _stimulating = estop.stimulating();
        let mut events = FnSink(|ev: SessionEvent| progress.report(&ev, &mut *sink));
        let mut engine = SessionEngine::new(sc, estop.clone(), &mut events);
        check_electrodes(&mut engine, d, &cc)
    };
    let r = match r {
        Ok(r) => r,
        Err(ElectrodeCheckError::Stopped(cause)) => {
            sink(WorkflowEvent::Electrodes(ElectrodeEvent::Stopped {
                cause: cause.clone(),
            }));
            return Err(WorkflowError::Stopped(cause));
        }
        Err(e) => return Err(e.into()),
    };
    let history = r.history.as_ref().map(|h| {
        h.warning.clone().unwrap_or_else(|| match h.change_us {
            Some(c) => threshold_change_text(c, &h.previous_timestamp),
            None => format!("no response, as on {}", h.previous_timestamp),
        })
    });
    // Stored before it is announced, as the zero offset is.
    bench.profile.push_electrode_check(r.to_entry());
    let saved = bench.save_profile(sink);
    sink(WorkflowEvent::Electrodes(ElectrodeEvent::Done {
        threshold_us: r.threshold_us,
        gain_deg_per_100us: r.gain_deg_per_100us,
        verdict: r.verdict,
        advice: r.advice.clone(),
        history,
    }));
    saved?;
    Ok(r)
}

/// What the profile's stimulator cannot report during the check at the profile's
/// current: a RehaMove3 (ScienceMode 4) detects electrode errors only from
/// [`SM4_ELECTRODE_DETECT_MIN_MA`] up (docs/STIMULATORS.md), so below it a detached
/// electrode shows only as a missing angle response.
pub fn detection_warning(profile: &Profile) -> Option<String> {
    let current = profile.stimulation.current_ma?;
    let sm4 =
        profile.sciencemode_protocol() == Some(crate::device::sciencemode::Protocol::ScienceMode4);
    (sm4 && current < SM4_ELECTRODE_DETECT_MIN_MA)
        .then(|| {
            format!(
                "at {current} mA the RehaMove3 cannot detect electrode errors (it needs at least {SM4_ELECTRODE_DETECT_MIN_MA} mA): a loose or detached electrode shows only as a weak or missing angle response"
            )
        })
}

/// "threshold +12 µs vs last check (…)"; rounded first, so a change of −0.3 µs reads
/// "unchanged", never "-0 µs".
pub fn threshold_change_text(change_us: f64, previous: &str) -> String {
    let c = change_us.round();
    if c == 0.0 {
        format!("threshold unchanged vs last check ({previous})")
    } else {
        format!("threshold {c:+.0} µs vs last check ({previous})")
    }
}

/// The ramp's progress for the front ends, from the engine's events: a sample (zeroed
/// angle, width sent) every fifth tick (50 ms), and the wait for the arm to relax.
#[derive(Default)]
struct RampProgress {
    t0_s: Option<f64>,
    peak_us: f64,
}

impl RampProgress {
    fn report(&mut self, ev: &SessionEvent, sink: Sink<'_>) {
        match ev {
            SessionEvent::Sample {
                k,
                t_s,
                angle_rad,
                pulse_width_us,
                ..
            } => {
                let t0 = *self.t0_s.get_or_insert(*t_s);
                self.peak_us = self.peak_us.max(*pulse_width_us);
                if k % 5 == 0 {
                    sink(WorkflowEvent::Electrodes(ElectrodeEvent::Sample {
                        t_s: t_s - t0,
                        angle_deg: angle_rad.to_degrees(),
                        pw_us: *pulse_width_us,
                        // Whole µs dither by 1 around the slow ramp.
                        ramping_up: *pulse_width_us + 1.0 >= self.peak_us,
                    }));
                }
            }
            SessionEvent::WaitingForRelax { angle_rad, .. } => {
                sink(WorkflowEvent::Electrodes(ElectrodeEvent::WaitingForRelax {
                    angle_deg: angle_rad.to_degrees(),
                }))
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{detection_warning, threshold_change_text};
    use crate::profile::Profile;

    fn profile(stimulator: &str, current_ma: Option<f64>) -> Profile {
        let mut p = Profile::new_sim("P-1", "stroke-1", crate::profile::ArmSide::Right).unwrap();
        p.device.stimulator = stimulator.parse().unwrap();
        p.stimulation.current_ma = current_ma;
        p
    }

    #[test]
    fn a_rehamove_below_15_ma_warns_that_it_cannot_detect_electrode_errors() {
        let w = detection_warning(&profile("rehamove:/dev/ttyUSB0", Some(12.0)))
            .expect("a warning below 15 mA");
        assert!(w.contains("12 mA"), "{w}");
        assert!(w.contains("cannot detect electrode errors"), "{w}");
        assert!(w.contains("15 mA"), "{w}");
        for (dev, ma) in [
            ("rehamove:/dev/ttyUSB0", Some(15.0)),
            ("rehamove:/dev/ttyUSB0", Some(40.0)),
            ("rehastim2:/dev/ttyUSB0", Some(12.0)),
            ("serial:/dev/ttyUSB0", None),
        ] {
            assert_eq!(detection_warning(&profile(dev, ma)), None, "{dev} {ma:?}");
        }
    }

    #[test]
    fn threshold_change_never_reads_minus_zero() {
        assert_eq!(
            threshold_change_text(-0.3, "t"),
            "threshold unchanged vs last check (t)"
        );
        assert_eq!(
            threshold_change_text(11.6, "t"),
            "threshold +12 µs vs last check (t)"
        );
        assert_eq!(
            threshold_change_text(-8.0, "t"),
            "threshold -8 µs vs last check (t)"
        );
    }
}
