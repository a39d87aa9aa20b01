//! Zeroing and the electrode check against the simulated subject.

use fes_ilc::control::Limiter;
use fes_ilc::device::{AngleSample, AngleSensor, Clock, DeviceError, Devices, SimRig};
use fes_ilc::plant::{SimConfig, SubjectParams};
use fes_ilc::profile::{ElectrodeCheckEntry, Verdict};
use fes_ilc::session::electrode_check::{
    CheckConfig, ElectrodeCheckError, ElectrodeCheckResult, check_electrodes,
};
use fes_ilc::session::sensor_watch::SensorFault;
use fes_ilc::session::zeroing::{ZeroingConfig, ZeroingError, zero_sensor};
use fes_ilc::session::{EmergencyStop, SessionConfig, SessionEngine, SessionEvent, StopCause};
use std::time::Duration;

fn rig(subject: &str, seed: u64) -> SimRig {
    SimRig::new(
        SubjectParams::builtin(subject).unwrap(),
        SimConfig::default(),
        seed,
    )
}

#[test]
fn zeroing_finds_the_offset() {
    for seed in 1..=5 {
        let rig = rig("stroke-1", seed);
        let mut clock = rig.clock();
        // Let the relaxed arm settle first.
        clock.wait_until(Duration::from_secs(1));
        let expected = rig.with_arm(|a| a.true_angle() + a.goniometer_offset_rad());
        let z = zero_sensor(&mut rig.sensor(), &mut clock, &ZeroingConfig::default()).unwrap();
        let err_deg = (z.offset_rad - expected).to_degrees();
        assert!(err_deg.abs() < 0.1, "seed {seed}: off by {err_deg}°");
        // The 2.5° goniometer offset is what the relaxed reading adds to the true angle.
        let relaxed = rig.with_arm(|a| a.true_angle());
        assert!(((z.offset_rad - relaxed).to_degrees() - 2.5).abs() < 0.1);
        assert!(z.rate_hz > 99.0 && z.rate_hz < 101.0, "{}", z.rate_hz);
        assert!(z.samples >= 200);
        assert!(z.timestamp.ends_with('Z') && z.timestamp.len() == 20);
        assert_eq!(rig.applied_pw_us(), 0.0);
    }
}

#[test]
fn zeroing_rejects_a_silent_sensor() {
    let rig = rig("stroke-1", 2);
    rig.set_sensor_alive(false);
    let e = zero_sensor(
        &mut rig.sensor(),
        &mut rig.clock(),
        &ZeroingConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(e, ZeroingError::Rate { samples: 0, .. }), "{e}");
}

#[test]
fn zeroing_rejects_a_nan_angle() {
    let params = SubjectParams {
        neutral_rad: f64::NAN,
        ..SubjectParams::builtin("stroke-1").unwrap()
    };
    let rig = SimRig::new(params, SimConfig::ideal(), 1);
    let e = zero_sensor(
        &mut rig.sensor(),
        &mut rig.clock(),
        &ZeroingConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(e, ZeroingError::Sensor(_)), "{e}");
    assert!(e.to_string().contains("not a finite number"), "{e}");
}

#[test]
fn zeroing_rejects_a_moving_arm() {
    let rig = rig("unimpaired-1", 3);
    // Stimulate the arm behind the zeroing's back: it flexes during the capture.
    rig.with_arm(|a| a.command(300.0));
    let e = zero_sensor(
        &mut rig.sensor(),
        &mut rig.clock(),
        &ZeroingConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(e, ZeroingError::Moved { .. }), "{e}");
}

#[test]
fn zeroing_rejects_a_short_capture() {
    let rig = rig("stroke-1", 4);
    let cfg = ZeroingConfig {
        duration_s: 1.0,
        ..ZeroingConfig::default()
    };
    assert!(matches!(
        zero_sensor(&mut rig.sensor(), &mut rig.clock(), &cfg),
        Err(ZeroingError::Config(_))
    ));
}

/// The rig's devices, connected.
fn devices(rig: &SimRig, sensor: Box<dyn AngleSensor>, clock: Box<dyn Clock>) -> Devices {
    let mut d = Devices {
        stimulator: Box::new(rig.stimulator()),
        sensor,
        clock,
    };
    d.stimulator.connect().unwrap();
    d
}

/// The check as a trial of a session engine limited to its cap, with `zero_rad` and
/// `estop`; returns the result and the engine's events.
fn run_check(
    d: &mut Devices,
    cfg: &CheckConfig,
    zero_rad: f64,
    estop: &EmergencyStop,
) -> (
    Result<ElectrodeCheckResult, ElectrodeCheckError>,
    Vec<SessionEvent>,
) {
    let sc = SessionConfig {
        limiter: Limiter::new(f64::from(cfg.cap_us), 20.0),
        rom_min_deg: -10.0,
        rom_max_deg: 90.0,
        zero_offset_rad: zero_rad,
        ..SessionConfig::default()
    };
    let mut events = Vec::new();
    let r = check_electrodes(
        &mut SessionEngine::new(sc, estop.clone(), &mut events),
        d,
        cfg,
    );
    (r, events)
}

/// Zero, then check; returns the result and the rig.
fn check_on(subject: &str, q: f64, seed: u64, cfg: &CheckConfig) -> (ElectrodeCheckResult, SimRig) {
    let rig = rig(subject, seed);
    rig.with_arm(|a| a.set_electrode_quality(q));
    let mut clock = rig.clock();
    let mut sensor = rig.sensor();
    let z = zero_sensor(&mut sensor, &mut clock, &ZeroingConfig::default()).unwrap();
    let mut d = devices(&rig, Box::new(sensor), Box::new(clock));
    let (r, _) = run_check(&mut d, cfg, z.offset_rad, &EmergencyStop::new());
    (r.unwrap(), rig)
}

/// Pulse width at which the plant's static angle is `rise_deg` above relaxed.
fn plant_threshold(rig: &SimRig, rise_deg: f64) -> f64 {
    rig.with_arm(|a| {
        let relaxed = a.relaxed_equilibrium();
        (0..1000)
            .map(|p| p as f64)
            .find(|&p| (a.static_angle_for_pw(p) - relaxed).to_degrees() >= rise_deg)
            .unwrap()
    })
}

#[test]
fn good_placement_is_good_with_the_plant_threshold() {
    let (r, rig) = check_on("stroke-1", 1.0, 5, &CheckConfig::default());
    let plant = plant_threshold(&rig, 3.0);
    let t = r.threshold_us.unwrap();
    eprintln!("{r:#?} plant {plant}");
    assert_eq!(r.verdict, Verdict::Good, "{r:#?}");
    assert!(
        (t - plant).abs() < 0.15 * plant,
        "threshold {t} vs plant {plant}"
    );
    assert!(r.gain_deg_per_100us.unwrap() > 8.0);
    assert_eq!(rig.applied_pw_us(), 0.0);
    assert!(r.history.is_none());
}

#[test]
fn poor_placement_is_weak_or_higher() {
    let (good, _) = check_on("stroke-1", 1.0, 6, &CheckConfig::default());
    let (poor, rig) = check_on("stroke-1", 0.3, 6, &CheckConfig::default());
    eprintln!("{poor:#?}");
    // This plant recruits near threshold even with a poor placement, but the response
    // saturates low: the verdict says weak (or the threshold is clearly higher).
    let higher = poor
        .threshold_us
        .is_none_or(|t| t > 1.4 * good.threshold_us.unwrap());
    assert!(poor.verdict == Verdict::Weak || higher, "{poor:#?}");
    assert_eq!(good.verdict, Verdict::Good);
    assert!(poor.gain_deg_per_100us.unwrap_or(0.0) < good.gain_deg_per_100us.unwrap());
    assert!(poor.advice.contains("muscle belly"));
    assert_eq!(rig.applied_pw_us(), 0.0);
}

#[test]
fn no_response_when_capped_low() {
    let cfg = CheckConfig {
        cap_us: 80,
        ..CheckConfig::default()
    };
    let (r, rig) = check_on("stroke-1", 1.0, 7, &cfg);
    assert_eq!(r.verdict, Verdict::NoResponse);
    assert!(r.threshold_us.is_none());
    assert!(r.peak_pw_us <= 80.0);
    assert!(r.advice.contains("contact"));
    assert_eq!(rig.applied_pw_us(), 0.0);
}

#[test]
fn history_flags_a_moved_electrode() {
    let (first, _) = check_on("stroke-1", 1.0, 8, &CheckConfig::default());
    let cfg = CheckConfig {
        history: vec![first.to_entry()],
        ..CheckConfig::default()
    };
    let (same, _) = check_on("stroke-1", 1.0, 9, &cfg);
    let h = same.history.unwrap();
    assert!(h.warning.is_none(), "{h:?}");
    // Moved off the muscle belly: the response turns weak.
    let (moved, _) = check_on("stroke-1", 0.3, 9, &cfg);
    let h = moved.history.clone().unwrap();
    assert!(
        h.warning.unwrap().contains("electrode moved?"),
        "{moved:#?}"
    );
    // Far-off history entry.
    let cfg = CheckConfig {
        history: vec![ElectrodeCheckEntry {
            timestamp: "2026-01-01T00:00:00Z".into(),
            verdict: Verdict::Good,
            threshold_us: Some(300.0),
            gain_deg_per_100us: None,
            note: None,
        }],
        ..CheckConfig::default()
    };
    let (r, _) = check_on("stroke-1", 1.0, 10, &cfg);
    assert!(r.history.unwrap().warning.is_some());
}

/// The rig's sensor with its samples spoiled from sensor time `from_s` on.
#[derive(Debug, Clone, Copy)]
enum Spoil {
    Nan,
    /// The angle keeps the value it had at `from_s`.
    Frozen,
    /// The timestamps keep the value they had at `from_s`.
    StuckClock,
    /// The angle sinks at this rate (°/s).
    Sinking(f64),
    /// Every angle this much higher (°): an arm held flexed.
    Raised(f64),
}

struct Spoiled {
    inner: Box<dyn AngleSensor>,
    from_s: f64,
    how: Spoil,
    held: Option<AngleSample>,
}

impl AngleSensor for Spoiled {
    fn drain(&mut self) -> Result<Vec<AngleSample>, DeviceError> {
        let mut batch = self.inner.drain()?;
        for s in batch.iter_mut().filter(|s| s.t_s >= self.from_s) {
            let held = *self.held.get_or_insert(*s);
            match self.how {
                Spoil::Nan => s.angle_rad = f64::NAN,
                Spoil::Frozen => s.angle_rad = held.angle_rad,
                Spoil::StuckClock => s.t_s = held.t_s,
                Spoil::Sinking(r) => s.angle_rad -= ((s.t_s - self.from_s) * r).to_radians(),
                Spoil::Raised(d) => s.angle_rad += d.to_radians(),
            }
        }
        Ok(batch)
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

/// What a spoiled check did: how it ended, the widths it sent (time s, µs) and the rig.
struct Spoilt {
    result: Result<ElectrodeCheckResult, ElectrodeCheckError>,
    widths: Vec<(f64, f64)>,
    rig: SimRig,
    from_s: f64,
}

/// Zero stroke-1, then run the check with the sensor spoiled `after_s` into it.
fn check_spoiled(how: Spoil, after_s: f64, estop: &EmergencyStop) -> Spoilt {
    let rig = rig("stroke-1", 21);
    let mut clock = rig.clock();
    let mut sensor = rig.sensor();
    let z = zero_sensor(&mut sensor, &mut clock, &ZeroingConfig::default()).unwrap();
    let from_s = clock.now().as_secs_f64() + after_s;
    let spoiled = Spoiled {
        inner: Box::new(sensor),
        from_s,
        how,
        held: None,
    };
    let mut d = devices(&rig, Box::new(spoiled), Box::new(clock));
    let (result, events) = run_check(&mut d, &CheckConfig::default(), z.offset_rad, estop);
    let widths = events
        .iter()
        .filter_map(|e| match e {
            SessionEvent::Sample {
                t_s,
                pulse_width_us,
                ..
            } => Some((*t_s, *pulse_width_us)),
            _ => None,
        })
        .collect();
    Spoilt {
        result,
        widths,
        rig,
        from_s,
    }
}

/// The stop a spoiled check ended with; the output is 0 afterwards.
fn stop_of(s: &Spoilt) -> StopCause {
    assert_eq!(s.rig.applied_pw_us(), 0.0, "output left on");
    match &s.result {
        Err(ElectrodeCheckError::Stopped(cause)) => cause.clone(),
        other => panic!("the check must stop, not {other:?}"),
    }
}

#[test]
fn a_nan_angle_stops_the_check_at_once() {
    let s = check_spoiled(Spoil::Nan, 3.0, &EmergencyStop::new());
    let cause = stop_of(&s);
    assert!(
        matches!(
            cause,
            StopCause::Sensor {
                fault: SensorFault::NotFinite { .. }
            }
        ),
        "{cause:?}"
    );
    // Stimulating when it came (the ramp had begun), and nothing sent after it.
    let last = s.widths.last().unwrap();
    assert!(last.1 > 0.0 && last.1 < 60.0, "{last:?}");
    assert!(
        last.0 <= s.from_s + 0.02,
        "a sample after the NaN: {last:?}"
    );
}

#[test]
fn a_frozen_angle_stops_the_check_before_its_cap() {
    let s = check_spoiled(Spoil::Frozen, 3.0, &EmergencyStop::new());
    let cause = stop_of(&s);
    assert!(
        matches!(
            cause,
            StopCause::Sensor {
                fault: SensorFault::Frozen { .. }
            }
        ),
        "{cause:?}"
    );
    // The assumed threshold (200 µs) + its margin, plus the second it must last.
    let top = s.widths.iter().map(|w| w.1).fold(0.0, f64::max);
    assert!(
        top > 250.0 && top < 400.0,
        "highest width {top} µs (cap 600)"
    );
}

#[test]
fn a_stuck_sensor_clock_stops_the_check() {
    let s = check_spoiled(Spoil::StuckClock, 3.0, &EmergencyStop::new());
    let cause = stop_of(&s);
    assert!(
        matches!(
            cause,
            StopCause::Sensor {
                fault: SensorFault::ClockStuck { .. }
            }
        ),
        "{cause:?}"
    );
    // Caught within the silence limit (50 ms) of the clock stopping.
    let last = s.widths.last().unwrap();
    assert!(last.0 - s.from_s < 0.08, "{last:?}");
}

#[test]
fn an_angle_leaving_the_range_of_motion_stops_the_check() {
    // The engine's range of motion (−10…90° here) holds in the check as in a trial.
    let s = check_spoiled(Spoil::Sinking(5.0), 3.0, &EmergencyStop::new());
    match stop_of(&s) {
        StopCause::RangeOfMotion { angle_deg, .. } => {
            assert!(angle_deg < -10.0 && angle_deg > -10.5, "{angle_deg}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn an_arm_not_at_rest_is_never_stimulated_by_the_check() {
    // Held 20° above its zero from the start: the check waits, stimulating nothing.
    let s = check_spoiled(Spoil::Raised(20.0), 0.0, &EmergencyStop::new());
    match stop_of(&s) {
        StopCause::NotRelaxed {
            angle_deg,
            waited_s,
        } => {
            assert!((angle_deg - 20.0).abs() < 2.0, "{angle_deg}");
            assert!(waited_s >= 30.0, "{waited_s}");
        }
        other => panic!("{other:?}"),
    }
    assert!(s.widths.is_empty(), "stimulated: {:?}", s.widths.first());
}

/// A clock that triggers the emergency stop at a given time.
struct StoppingClock {
    inner: fes_ilc::device::SimClock,
    at: Duration,
    estop: EmergencyStop,
}
impl Clock for StoppingClock {
    fn now(&self) -> Duration {
        self.inner.now()
    }
    fn wait_until(&mut self, t: Duration) {
        self.inner.wait_until(t);
        if self.inner.now() >= self.at && !self.estop.is_triggered() {
            self.estop.trigger(StopCause::Operator);
        }
    }
}

#[test]
fn the_emergency_stop_stops_the_ramp_at_once() {
    let rig = rig("stroke-1", 11);
    let mut clock = rig.clock();
    let mut sensor = rig.sensor();
    let z = zero_sensor(&mut sensor, &mut clock, &ZeroingConfig::default()).unwrap();
    let estop = EmergencyStop::new();
    // Baseline 1 s, then the ramp: 5 s in, the pulse width is ~80 µs.
    let at = clock.now() + Duration::from_secs(5);
    let stopping = StoppingClock {
        inner: clock,
        at,
        estop: estop.clone(),
    };
    let mut d = devices(&rig, Box::new(sensor), Box::new(stopping));
    let (r, events) = run_check(&mut d, &CheckConfig::default(), z.offset_rad, &estop);
    assert!(
        matches!(r, Err(ElectrodeCheckError::Stopped(StopCause::Operator))),
        "{r:?}"
    );
    let last = events
        .iter()
        .rev()
        .find_map(|e| match e {
            SessionEvent::Sample {
                t_s,
                pulse_width_us,
                ..
            } => Some((*t_s, *pulse_width_us)),
            _ => None,
        })
        .unwrap();
    assert!(last.1 > 50.0 && last.1 < 100.0, "{last:?}");
    assert!(last.0 <= at.as_secs_f64() + 0.011, "{last:?}");
    assert_eq!(rig.applied_pw_us(), 0.0);
    assert_eq!(d.stimulator.applied_pw_us(), 0);
    // Stays at 0 afterwards.
    d.clock.wait_until(at + Duration::from_secs(1));
    assert_eq!(rig.applied_pw_us(), 0.0);
}

#[test]
fn silent_sensor_stops_the_check() {
    let rig = rig("stroke-1", 12);
    rig.set_sensor_alive(false);
    let mut d = devices(&rig, Box::new(rig.sensor()), Box::new(rig.clock()));
    let (r, events) = run_check(&mut d, &CheckConfig::default(), 0.0, &EmergencyStop::new());
    assert!(
        matches!(
            r,
            Err(ElectrodeCheckError::Stopped(
                StopCause::SensorSilence { .. }
            ))
        ),
        "{r:?}"
    );
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, SessionEvent::Sample { .. }))
    );
    assert_eq!(rig.applied_pw_us(), 0.0);
}
