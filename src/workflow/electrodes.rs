//! The electrode check step: the threshold ramp of [`check_electrodes`] on the bench's
//! devices, stopped by the bench's emergency stop, compared with and appended to the
//! profile's electrode-check history.

use super::{Bench, ElectrodeEvent, Sink, WorkflowError, WorkflowEvent};
use crate::device::sciencemode::SM4_ELECTRODE_DETECT_MIN_MA;
use crate::device::{
    AngleSample, AngleSensor, ArmSettings, DeviceError, DeviceFault, DeviceInfo, OutputState,
    Stimulator, StopHandle,
};
use crate::profile::Profile;
use crate::session::StopCause;
use crate::session::electrode_check::{
    CheckConfig, ElectrodeCheckError, ElectrodeCheckResult, check_electrodes,
};
use std::sync::{Arc, Mutex};

/// What a front end may choose about the check; the rest comes from the profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckPlan {
    pub ramp_us_per_s: f64,
    /// Ramp cap (µs); never above the profile's maximum. `None`: the profile's maximum.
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

/// Run the check. A check cut short (emergency stop, sensor silence, device fault) is
/// reported as [`ElectrodeEvent::Stopped`] and returned as [`WorkflowError::Stopped`];
/// a finished check (any verdict, "no response" included) is written into the profile.
pub fn electrode_check_step(
    bench: &mut Bench,
    plan: &CheckPlan,
    sink: Sink<'_>,
) -> Result<ElectrodeCheckResult, WorkflowError> {
    let Some(zero) = bench.zero() else {
        return Err(WorkflowError::Order("zero the sensor first"));
    };
    let max = bench.profile.stimulation.max_pw_us;
    let cc = CheckConfig {
        ramp_us_per_s: plan.ramp_us_per_s,
        cap_us: plan.cap_us.unwrap_or(max).min(max),
        max_angle_deg: 30.0f64.min(bench.profile.range_of_motion.max_deg),
        history: bench.profile.electrode_checks.clone(),
        frozen: crate::session::sensor_watch::FrozenRule::for_electrode_check(&bench.profile),
        ..CheckConfig::default()
    };
    sink(WorkflowEvent::Electrodes(ElectrodeEvent::Started {
        ramp_us_per_s: cc.ramp_us_per_s,
        cap_us: cc.cap_us as f64,
        warning: detection_warning(&bench.profile),
    }));
    let estop = bench.estop.clone();
    let state = Arc::new(Mutex::new(RampState::default()));
    let d = bench.devices()?;
    let r = {
        let _stimulating = estop.stimulating();
        let mut stim = StimTap {
            inner: d.stimulator.as_mut(),
            state: state.clone(),
        };
        let mut sensor = RampTap {
            inner: d.sensor.as_mut(),
            sink: &mut *sink,
            state,
            zero_rad: zero.offset_rad,
        };
        check_electrodes(
            &mut stim,
            &mut sensor,
            d.clock.as_mut(),
            &cc,
            zero.offset_rad,
            estop.flag(),
        )
    };
    let _ = d.stimulator.stop();
    let r = match r {
        Ok(r) => r,
        Err(e) => {
            let cause = match e {
                ElectrodeCheckError::Stopped { .. } => estop.cause().unwrap_or(StopCause::Operator),
                ElectrodeCheckError::SensorSilence { silent_ms } => {
                    StopCause::SensorSilence { silent_ms }
                }
                ElectrodeCheckError::Fault(fault) => StopCause::Device { fault },
                ElectrodeCheckError::Sensor(fault) => StopCause::Sensor { fault },
                ElectrodeCheckError::Stalled {
                    stalled_ms,
                    limit_ms,
                } => StopCause::Stalled {
                    stalled_ms,
                    limit_ms,
                },
                other => return Err(other.into()),
            };
            sink(WorkflowEvent::Electrodes(ElectrodeEvent::Stopped {
                cause: cause.clone(),
            }));
            return Err(WorkflowError::Stopped(cause));
        }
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
    (profile.device.stimulator.starts_with("rehamove:") && current < SM4_ELECTRODE_DETECT_MIN_MA)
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

/// The pulse width last commanded (shared by [`StimTap`] and [`RampTap`]).
#[derive(Default)]
struct RampState {
    pw_us: f64,
    peak_us: f64,
    t0: Option<f64>,
    drains: usize,
}

/// Notes every commanded pulse width for the progress events; passes everything on.
struct StimTap<'a> {
    inner: &'a mut dyn Stimulator,
    state: Arc<Mutex<RampState>>,
}

impl Stimulator for StimTap<'_> {
    fn connect(&mut self) -> Result<DeviceInfo, DeviceError> {
        self.inner.connect()
    }
    fn arm(&mut self, settings: ArmSettings) -> Result<(), DeviceError> {
        self.inner.arm(settings)
    }
    fn set_pulse_width(&mut self, pw_us: u16) -> Result<(), DeviceError> {
        {
            let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
            s.pw_us = pw_us as f64;
            s.peak_us = s.peak_us.max(pw_us as f64);
        }
        self.inner.set_pulse_width(pw_us)
    }
    fn keep_alive(&mut self) -> Result<(), DeviceError> {
        self.inner.keep_alive()
    }
    fn stop(&mut self) -> Result<(), DeviceError> {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).pw_us = 0.0;
        self.inner.stop()
    }
    fn applied_pw_us(&self) -> u16 {
        self.inner.applied_pw_us()
    }
    fn output_state(&self) -> OutputState {
        self.inner.output_state()
    }
    fn take_fault(&mut self) -> Option<DeviceFault> {
        self.inner.take_fault()
    }
    fn stop_handle(&self) -> StopHandle {
        self.inner.stop_handle()
    }
    fn has_watchdog(&self) -> bool {
        self.inner.has_watchdog()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

/// Reports a sample of the ramp (zeroed angle, pulse width) every fifth drain (50 ms).
struct RampTap<'a, 's> {
    inner: &'a mut dyn AngleSensor,
    sink: &'a mut (dyn FnMut(WorkflowEvent) + Send + 's),
    state: Arc<Mutex<RampState>>,
    zero_rad: f64,
}

impl AngleSensor for RampTap<'_, '_> {
    fn drain(&mut self) -> Result<Vec<AngleSample>, DeviceError> {
        let batch = self.inner.drain()?;
        let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
        s.drains += 1;
        if let Some(last) = batch.last()
            && s.drains > 1
        {
            let t0 = *s.t0.get_or_insert(last.t_s);
            if s.drains.is_multiple_of(5) {
                (self.sink)(WorkflowEvent::Electrodes(ElectrodeEvent::Sample {
                    t_s: last.t_s - t0,
                    angle_deg: (last.angle_rad - self.zero_rad).to_degrees(),
                    pw_us: s.pw_us,
                    ramping_up: s.pw_us >= s.peak_us,
                }));
            }
        }
        Ok(batch)
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

#[cfg(test)]
mod tests {
    use super::{detection_warning, threshold_change_text};
    use crate::profile::Profile;

    fn profile(stimulator: &str, current_ma: Option<f64>) -> Profile {
        let mut p = Profile::new_sim("P-1", "stroke-1", crate::profile::ArmSide::Right).unwrap();
        p.device.stimulator = stimulator.into();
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
