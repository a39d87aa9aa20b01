//! The simulated subject as a device (docs/DESIGN.md: `sim[:SUBJECT]`, the default).
//!
//! One [`SimRig`] owns the simulated arm; it hands out a stimulator, an angle sensor
//! and a clock that share it. The clock advances the arm as fast as the CPU allows; a
//! front end that shows the session in real time paces it from outside (the workflow's
//! paced clock).

use super::{
    AngleSample, AngleSensor, ArmSettings, Clock, DeviceError, DeviceFault, DeviceInfo,
    OutputState, Stimulator, StopHandle,
};
use crate::plant::{SimConfig, SimulatedArm, SubjectParams};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// Goniometer sample period of the simulated sensor.
const SAMPLE_PERIOD: Duration = Duration::from_millis(10);

#[derive(Debug)]
struct Inner {
    arm: SimulatedArm,
    /// Rig time: how far the arm has been advanced.
    t: Duration,
    pending: Vec<AngleSample>,
    state: OutputState,
    max_pw_us: u16,
    /// When false the sensor is silent (to test the supervisor's silence check).
    sensor_alive: bool,
    fault: Option<DeviceFault>,
}

/// Shared simulated subject behind the device traits.
#[derive(Debug, Clone)]
pub struct SimRig {
    inner: Arc<Mutex<Inner>>,
    name: String,
}

fn lock(m: &Mutex<Inner>) -> MutexGuard<'_, Inner> {
    // A panic elsewhere must not stop us from stopping stimulation.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl SimRig {
    pub fn new(params: SubjectParams, config: SimConfig, seed: u64) -> Self {
        let name = params.name.clone();
        Self {
            inner: Arc::new(Mutex::new(Inner {
                arm: SimulatedArm::new(params, config, seed),
                t: Duration::ZERO,
                pending: Vec::new(),
                state: OutputState::Idle,
                max_pw_us: 0,
                sensor_alive: true,
                fault: None,
            })),
            name,
        }
    }

    pub fn stimulator(&self) -> SimStimulator {
        SimStimulator { rig: self.clone() }
    }
    pub fn sensor(&self) -> SimAngleSensor {
        SimAngleSensor { rig: self.clone() }
    }
    /// The rig's clock: session time advances the arm as fast as the CPU allows.
    pub fn clock(&self) -> SimClock {
        SimClock { rig: self.clone() }
    }

    /// Run `f` on the simulated arm (tests, electrode moves, fatigue inspection).
    pub fn with_arm<R>(&self, f: impl FnOnce(&mut SimulatedArm) -> R) -> R {
        f(&mut lock(&self.inner).arm)
    }
    /// Silence or revive the simulated goniometer.
    pub fn set_sensor_alive(&self, alive: bool) {
        lock(&self.inner).sensor_alive = alive;
    }
    /// Inject a device fault (tests of the supervisor).
    #[cfg(test)]
    pub(crate) fn inject_fault(&self, fault: DeviceFault) {
        let mut g = lock(&self.inner);
        g.arm.cut_output();
        g.state = OutputState::Faulted;
        g.fault = Some(fault);
    }
    /// Pulse width the simulated stimulator is applying now (µs).
    pub fn applied_pw_us(&self) -> f64 {
        lock(&self.inner).arm.applied_pw_us()
    }

    fn advance_to(&self, target: Duration) {
        let mut g = lock(&self.inner);
        while g.t + SAMPLE_PERIOD <= target {
            g.arm.advance(SAMPLE_PERIOD.as_secs_f64());
            g.t += SAMPLE_PERIOD;
            let t_s = g.t.as_secs_f64();
            if g.sensor_alive
                && let Some(angle_rad) = g.arm.read_goniometer()
            {
                g.pending.push(AngleSample { t_s, angle_rad });
            }
        }
    }
}

pub struct SimStimulator {
    rig: SimRig,
}

impl Stimulator for SimStimulator {
    fn connect(&mut self) -> Result<DeviceInfo, DeviceError> {
        Ok(DeviceInfo {
            protocol: 1,
            n_channels: 1,
            hard_max_pw_us: 1000,
            pulse_hz: 40,
            firmware: "sim".into(),
            ..DeviceInfo::default()
        })
    }
    fn arm(&mut self, settings: ArmSettings) -> Result<(), DeviceError> {
        let mut g = lock(&self.rig.inner);
        g.max_pw_us = settings.max_pw_us.min(crate::limits::HARD_MAX_PW_US);
        g.state = OutputState::Armed;
        g.fault = None;
        g.arm.command(0.0);
        Ok(())
    }
    fn set_pulse_width(&mut self, pw_us: u16) -> Result<(), DeviceError> {
        let mut g = lock(&self.rig.inner);
        match g.state {
            OutputState::Armed => {
                let pw = pw_us.min(g.max_pw_us);
                g.arm.command(pw as f64);
                if pw_us > g.max_pw_us {
                    g.fault = Some(DeviceFault::OverLimit {
                        requested_us: pw_us,
                    });
                }
                Ok(())
            }
            // Like the firmware: output stays zero unless armed.
            _ => {
                g.arm.command(0.0);
                Ok(())
            }
        }
    }
    fn keep_alive(&mut self) -> Result<(), DeviceError> {
        Ok(())
    }
    fn stop(&mut self) -> Result<(), DeviceError> {
        (self.stop_handle())();
        Ok(())
    }
    fn applied_pw_us(&self) -> u16 {
        lock(&self.rig.inner).arm.applied_pw_us().round() as u16
    }
    fn output_state(&self) -> OutputState {
        lock(&self.rig.inner).state
    }
    fn take_fault(&mut self) -> Option<DeviceFault> {
        lock(&self.rig.inner).fault.take()
    }
    fn stop_handle(&self) -> StopHandle {
        let inner = self.rig.inner.clone();
        Arc::new(move || {
            let mut g = lock(&inner);
            g.arm.cut_output();
            if g.state == OutputState::Armed {
                g.state = OutputState::Idle;
            }
        })
    }
    fn has_watchdog(&self) -> bool {
        false
    }
    fn show_target(&mut self, desired: Option<Arc<Vec<f64>>>) {
        lock(&self.rig.inner)
            .arm
            .show_target(desired, SAMPLE_PERIOD.as_secs_f64());
    }
    fn describe(&self) -> String {
        format!("sim:{}", self.rig.name)
    }
}

pub struct SimAngleSensor {
    rig: SimRig,
}

impl AngleSensor for SimAngleSensor {
    fn drain(&mut self) -> Result<Vec<AngleSample>, DeviceError> {
        Ok(std::mem::take(&mut lock(&self.rig.inner).pending))
    }
    fn describe(&self) -> String {
        format!("sim:{} goniometer", self.rig.name)
    }
}

pub struct SimClock {
    rig: SimRig,
}

impl Clock for SimClock {
    fn now(&self) -> Duration {
        lock(&self.rig.inner).t
    }
    fn wait_until(&mut self, t: Duration) {
        self.rig.advance_to(t);
    }
    /// Never late: session time is simulated, not real.
    fn late_by(&self, _deadline: Duration) -> Duration {
        Duration::ZERO
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_is_zero_unless_armed_and_clamped_to_max() {
        let rig = SimRig::new(
            SubjectParams::builtin("stroke-1").unwrap(),
            SimConfig::ideal(),
            1,
        );
        let mut stim = rig.stimulator();
        let mut clock = rig.clock();
        stim.set_pulse_width(300).unwrap();
        clock.wait_until(Duration::from_millis(50));
        assert_eq!(rig.applied_pw_us(), 0.0);
        stim.arm(ArmSettings {
            max_pw_us: 250,
            watchdog_ms: 100,
        })
        .unwrap();
        stim.set_pulse_width(300).unwrap();
        clock.wait_until(Duration::from_millis(100));
        assert_eq!(rig.applied_pw_us(), 250.0);
        assert!(matches!(
            stim.take_fault(),
            Some(DeviceFault::OverLimit { requested_us: 300 })
        ));
        (stim.stop_handle())();
        clock.wait_until(Duration::from_millis(150));
        assert_eq!(rig.applied_pw_us(), 0.0);
        assert_eq!(stim.output_state(), OutputState::Idle);
        // 15 samples at 100 Hz in 150 ms.
        assert_eq!(rig.sensor().drain().unwrap().len(), 15);
    }
}
