use super::*;
use crate::control::ControlUpdate;
use crate::device::SimRig;
use crate::plant::{SimConfig, SubjectParams};

/// A controller that doubles its input every iteration: diverges on purpose.
struct Diverging;
impl IterativeController for Diverging {
    fn name(&self) -> &str {
        "diverging"
    }
    fn describe(&self) -> String {
        "test".into()
    }
    fn first(&mut self, d: &[f64]) -> ControlUpdate {
        ControlUpdate {
            u_us: vec![300.0; d.len()],
            control_signal: vec![0.0; d.len()],
            beta: None,
            note: String::new(),
        }
    }
    fn next(&mut self, t: &TrialData<'_>) -> ControlUpdate {
        let u: Vec<f64> = t
            .applied_us
            .iter()
            .enumerate()
            .map(|(i, u)| if i % 2 == 0 { u * 4.0 + 1e4 } else { -1e4 })
            .collect();
        ControlUpdate {
            control_signal: u.clone(),
            u_us: u,
            beta: None,
            note: String::new(),
        }
    }
}

fn rig(seed: u64) -> (SimRig, Devices) {
    let rig = SimRig::new(
        SubjectParams::builtin("stroke-1").unwrap(),
        SimConfig {
            offset_deg: 0.0,
            ..SimConfig::default()
        },
        seed,
    );
    let d = Devices {
        stimulator: Box::new(rig.stimulator()),
        sensor: Box::new(rig.sensor()),
        clock: Box::new(rig.clock()),
    };
    (rig, d)
}

/// The zero a zeroing would find: stroke-1's relaxed arm (offset-free goniometer).
/// Whether any sample was recorded (a step that stopped before it stimulated has none).
fn any_sample(events: &[SessionEvent]) -> bool {
    events
        .iter()
        .any(|e| matches!(e, SessionEvent::Sample { .. }))
}

fn relaxed_zero() -> f64 {
    relaxed_zero_of("stroke-1")
}

fn relaxed_zero_of(subject: &str) -> f64 {
    let arm = crate::plant::SimulatedArm::new(
        SubjectParams::builtin(subject).unwrap(),
        SimConfig::ideal(),
        1,
    );
    arm.true_angle()
}

fn cfg() -> SessionConfig {
    SessionConfig {
        zero_offset_rad: relaxed_zero(),
        iterations: 3,
        trial_samples: 400,
        rest_s: 2.0,
        rom_max_deg: 170.0,
        ..SessionConfig::default()
    }
}

#[test]
fn limiter_holds_under_a_diverging_controller() {
    let (_rig, mut dev) = rig(1);
    let mut events = Vec::new();
    let c = cfg();
    let out = SessionEngine::new(c.clone(), EmergencyStop::new(), &mut events)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    assert_eq!(out.iterations.len(), 3, "{:?}", out.stopped);
    let mut prev: Option<(usize, f64)> = None;
    let mut samples = 0;
    let guarded: Vec<usize> = events
        .iter()
        .filter_map(|e| match e {
            SessionEvent::OvershootGuard { iteration, .. } => Some(*iteration),
            _ => None,
        })
        .collect();
    for ev in &events {
        if let SessionEvent::Sample {
            iteration,
            pulse_width_us,
            ..
        } = ev
        {
            samples += 1;
            assert!(*pulse_width_us <= c.limiter.max_pw_us && *pulse_width_us >= 0.0);
            let p = match prev {
                Some((i, p)) if i == *iteration => p,
                _ => 0.0,
            };
            // Never a rise above the rate limit; a faster fall only as the guard's switch-off.
            assert!(pulse_width_us - p <= c.limiter.max_step_us + 1e-9);
            if p - pulse_width_us > c.limiter.max_step_us + 1e-9 {
                assert!(guarded.contains(iteration), "fall without a guard cut");
            }
            prev = Some((*iteration, *pulse_width_us));
        }
    }
    assert_eq!(samples, 3 * 400);
}

#[test]
fn emergency_stop_mid_trial_zeroes_output() {
    let (rig, mut dev) = rig(2);
    let estop = EmergencyStop::new();
    let e2 = estop.clone();
    let mut seen = 0usize;
    let mut sink = crate::session::events::FnSink(|ev: SessionEvent| {
        if let SessionEvent::Sample {
            iteration: 2,
            k: 150,
            ..
        } = ev
        {
            e2.trigger(StopCause::Operator);
        }
        seen += 1;
    });
    let out = SessionEngine::new(cfg(), estop, &mut sink)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    assert_eq!(out.stopped, Some(StopCause::Operator));
    assert_eq!(out.iterations.len(), 1);
    assert_eq!(rig.applied_pw_us(), 0.0);
}

#[test]
fn silent_sensor_stops_the_trial() {
    let (rig, mut dev) = rig(3);
    let r2 = rig.clone();
    let mut sink = crate::session::events::FnSink(move |ev: SessionEvent| {
        if let SessionEvent::Sample { k: 100, .. } = ev {
            r2.set_sensor_alive(false);
        }
    });
    let out = SessionEngine::new(cfg(), EmergencyStop::new(), &mut sink)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    match out.stopped {
        Some(StopCause::SensorSilence { silent_ms }) => {
            assert!(silent_ms > 50.0 && silent_ms <= 70.0, "{silent_ms}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(rig.applied_pw_us(), 0.0);
}

#[test]
fn range_of_motion_stops_the_trial() {
    let (rig, mut dev) = rig(4);
    // The guard would hold the arm below 20° here; this test is about the ROM stop.
    // 5° above the relaxed arm: the first trial's 300 µs lifts it past that.
    let c = SessionConfig {
        rom_max_deg: 5.0,
        overshoot_margin_deg: 45.0,
        ..cfg()
    };
    let out = SessionEngine::new(c, EmergencyStop::new(), &mut NullSinkForTest)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    assert!(
        matches!(out.stopped, Some(StopCause::RangeOfMotion { .. })),
        "{:?}",
        out.stopped
    );
    assert_eq!(rig.applied_pw_us(), 0.0);
}

#[test]
fn device_fault_stops_the_trial() {
    let (rig, mut dev) = rig(5);
    let r2 = rig.clone();
    let mut sink = crate::session::events::FnSink(move |ev: SessionEvent| {
        if let SessionEvent::Sample { k: 50, .. } = ev {
            r2.inject_fault(DeviceFault::StopButton);
        }
    });
    let out = SessionEngine::new(cfg(), EmergencyStop::new(), &mut sink)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    assert_eq!(
        out.stopped,
        Some(StopCause::Device {
            fault: DeviceFault::StopButton
        })
    );
}

#[test]
fn pause_holds_after_the_rest_until_cleared() {
    let (rig, mut dev) = rig(6);
    let pause = Arc::new(AtomicBool::new(true));
    let p2 = pause.clone();
    let mut kinds = Vec::new();
    let mut sink = crate::session::events::FnSink(|ev: SessionEvent| match ev {
        SessionEvent::Paused { iteration, .. } => {
            kinds.push(format!("paused {iteration}"));
            p2.store(false, Ordering::SeqCst);
        }
        SessionEvent::Resumed { iteration, .. } => kinds.push(format!("resumed {iteration}")),
        SessionEvent::TrialStarted { iteration, .. } => kinds.push(format!("trial {iteration}")),
        _ => {}
    });
    let out = SessionEngine::new(cfg(), EmergencyStop::new(), &mut sink)
        .with_pause(pause)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    assert!(out.completed());
    assert_eq!(
        kinds,
        ["trial 1", "paused 1", "resumed 1", "trial 2", "trial 3"]
    );
    assert_eq!(rig.applied_pw_us(), 0.0);
}

/// A simulated clock whose wall time jumps `stall` ahead at `at` (a suspended host).
struct StallingClock {
    inner: Box<dyn Clock>,
    at: Duration,
    stall: Duration,
}
impl Clock for StallingClock {
    fn now(&self) -> Duration {
        self.inner.now()
    }
    fn wait_until(&mut self, t: Duration) {
        self.inner.wait_until(t)
    }
    fn late_by(&self, deadline: Duration) -> Duration {
        if self.inner.now() >= self.at {
            (self.at + self.stall).saturating_sub(deadline)
        } else {
            Duration::ZERO
        }
    }
}

#[test]
fn a_loop_that_missed_its_deadline_by_more_than_the_stall_limit_stops() {
    let (rig, mut dev) = rig(7);
    dev.clock = Box::new(StallingClock {
        inner: dev.clock,
        at: Duration::from_millis(1500),
        stall: Duration::from_secs(1),
    });
    let mut events = Vec::new();
    let out = SessionEngine::new(cfg(), EmergencyStop::new(), &mut events)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    match out.stopped {
        Some(StopCause::Stalled {
            stalled_ms,
            limit_ms,
        }) => {
            assert!(stalled_ms > 900.0 && stalled_ms <= 1000.0, "{stalled_ms}");
            // The simulated stimulator has no watchdog: the simulation's own limit.
            assert_eq!(limit_ms, f64::from(crate::limits::SIM_STALL_LIMIT_MS));
        }
        other => panic!("{other:?}"),
    }
    // No sample after the stall: the last one is at the stall itself.
    let last_t = events
        .iter()
        .filter_map(|e| match e {
            SessionEvent::Sample { t_s, .. } => Some(*t_s),
            _ => None,
        })
        .fold(0.0, f64::max);
    assert!(last_t < 1.5, "{last_t}");
    assert_eq!(rig.applied_pw_us(), 0.0);
}

#[test]
fn a_nan_angle_stops_before_the_range_of_motion_check() {
    let params = SubjectParams {
        neutral_rad: f64::NAN,
        ..SubjectParams::builtin("stroke-1").unwrap()
    };
    let rig = SimRig::new(params, SimConfig::ideal(), 1);
    let mut dev = Devices {
        stimulator: Box::new(rig.stimulator()),
        sensor: Box::new(rig.sensor()),
        clock: Box::new(rig.clock()),
    };
    let mut events = Vec::new();
    let out = SessionEngine::new(cfg(), EmergencyStop::new(), &mut events)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    assert!(
        matches!(
            out.stopped,
            Some(StopCause::Sensor {
                fault: crate::session::sensor_watch::SensorFault::NotFinite { .. }
            })
        ),
        "{:?}",
        out.stopped
    );
    assert!(!any_sample(&events), "no sample recorded");
}

#[test]
fn a_noiseless_healthy_arm_is_not_taken_for_a_frozen_sensor() {
    // Ideal sensor (no noise): the arm sits still at trial start while the pulse
    // width rises to the motor threshold; the session must complete.
    let rig = SimRig::new(
        SubjectParams::builtin("stroke-2").unwrap(),
        SimConfig::ideal(),
        1,
    );
    let mut dev = Devices {
        stimulator: Box::new(rig.stimulator()),
        sensor: Box::new(rig.sensor()),
        clock: Box::new(rig.clock()),
    };
    let c = SessionConfig {
        zero_offset_rad: relaxed_zero_of("stroke-2"),
        ..cfg()
    };
    let out = SessionEngine::new(c, EmergencyStop::new(), &mut NullSinkForTest)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    assert!(out.completed(), "{:?}", out.stopped);
}

struct NullSinkForTest;
impl EventSink for NullSinkForTest {
    fn emit(&mut self, _: SessionEvent) {}
}

/// Asks for the session's maximum over the whole trial: a muscle that needs all of it.
struct AtTheLimit;
impl IterativeController for AtTheLimit {
    fn name(&self) -> &str {
        "at-the-limit"
    }
    fn describe(&self) -> String {
        "test".into()
    }
    fn first(&mut self, d: &[f64]) -> ControlUpdate {
        ControlUpdate {
            u_us: vec![1e4; d.len()],
            control_signal: vec![0.0; d.len()],
            beta: None,
            note: String::new(),
        }
    }
    fn next(&mut self, t: &TrialData<'_>) -> ControlUpdate {
        self.first(t.desired_rad)
    }
}

/// (rest after trial i, measured between its end and the next start, s) and the changes.
fn rests_of(c: SessionConfig) -> (Vec<f64>, Vec<crate::session::rest::RestChange>) {
    let (_rig, mut dev) = rig(9);
    let mut events = Vec::new();
    let out = SessionEngine::new(c, EmergencyStop::new(), &mut events)
        .run(&mut dev, &mut AtTheLimit)
        .unwrap();
    assert!(out.completed());
    let (mut ends, mut starts) = (vec![], vec![]);
    for ev in &events {
        match ev {
            SessionEvent::TrialEnded { t_s, .. } => ends.push(*t_s),
            SessionEvent::TrialStarted { t_s, .. } => starts.push(*t_s),
            _ => {}
        }
    }
    let rests = ends.iter().zip(&starts[1..]).map(|(e, s)| s - e).collect();
    (rests, out.rest_changes)
}

#[test]
fn a_trial_at_the_limit_lengthens_the_following_rests_up_to_the_longest() {
    // A 50° desired peak the stroke-1 arm cannot follow at 120 µs: every trial sits at
    // the maximum with the arm short.
    let c = SessionConfig {
        iterations: 6,
        trial_samples: 2400,
        rest_s: 10.0,
        max_rest_s: 30.0,
        limiter: crate::control::Limiter::new(120.0, 40.0),
        ..cfg()
    };
    let (rests, changes) = rests_of(c.clone());
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 0.05);
    // +5 s (half the rest, at least 5 s) after every trial at the limit, but none before
    // the last two trials (nothing left to learn the rested muscle with).
    assert!(close(&rests, &[15.0, 20.0, 25.0, 25.0, 25.0]), "{rests:?}");
    assert_eq!(changes.len(), 3, "{changes:?}");
    assert_eq!(changes.last().map(|c| c.iteration), Some(3), "{changes:?}");
    // Capped at the longest rest.
    let (capped, _) = rests_of(SessionConfig {
        max_rest_s: 20.0,
        ..c.clone()
    });
    assert!(
        close(&capped, &[15.0, 20.0, 20.0, 20.0, 20.0]),
        "{capped:?}"
    );
    assert!(matches!(
        changes[0].reason,
        crate::session::rest::RestReason::AtLimit { .. }
    ));
    // Fixed rests when the longest is the rest itself (as `compare` runs the paper).
    let (fixed, none) = rests_of(SessionConfig {
        max_rest_s: 10.0,
        ..c
    });
    assert!(close(&fixed, &[10.0; 5]), "{fixed:?}");
    assert!(none.is_empty());
}

/// The arm left in mid-air (stimulation just cut at ~40°): the next trial waits, with
/// nothing stimulated, until the arm is back at rest near its zero, and says so.
#[test]
fn a_trial_waits_for_the_arm_to_relax_before_it_stimulates() {
    let (rig, mut dev) = rig(3);
    dev.stimulator
        .arm(ArmSettings {
            max_pw_us: 600,
            watchdog_ms: 100,
        })
        .unwrap();
    dev.stimulator.set_pulse_width(400).unwrap();
    dev.clock.wait_until(Duration::from_secs(3));
    dev.stimulator.stop().unwrap();
    let lifted = rig.with_arm(|a| a.true_angle()).to_degrees();
    assert!(lifted > 20.0, "the arm was lifted ({lifted:.1}°)");
    let mut events = Vec::new();
    let c = SessionConfig {
        iterations: 1,
        ..cfg()
    };
    let out = SessionEngine::new(c, EmergencyStop::new(), &mut events)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    assert!(out.completed(), "{:?}", out.stopped);
    let waits: Vec<f64> = events
        .iter()
        .filter_map(|e| match e {
            SessionEvent::WaitingForRelax { angle_rad, .. } => Some(angle_rad.to_degrees()),
            _ => None,
        })
        .collect();
    assert!(
        waits.first().is_some_and(|a| *a > 15.0),
        "the wait was announced with the arm's angle: {waits:?}"
    );
    let first = events.iter().find_map(|e| match e {
        SessionEvent::Sample { angle_rad, .. } => Some(angle_rad.to_degrees()),
        _ => None,
    });
    let first = first.expect("the trial ran");
    assert!(
        first.abs() < crate::limits::RELAXED_MAX_DEG + 1.0,
        "the trial started from rest, not from mid-air: first sample {first:.1}°"
    );
}

/// An arm that never comes down (held up, contracture, a wrong zero) stops the step
/// after the timeout instead of stimulating from mid-air.
#[test]
fn an_arm_that_does_not_relax_stops_the_trial_without_stimulating() {
    let (_rig, mut dev) = rig(4);
    let mut events = Vec::new();
    let c = SessionConfig {
        iterations: 1,
        // The relaxed arm reads 20° with this zero: it never reaches "near its zero".
        zero_offset_rad: relaxed_zero() - 20f64.to_radians(),
        ..cfg()
    };
    let out = SessionEngine::new(c, EmergencyStop::new(), &mut events)
        .run(&mut dev, &mut Diverging)
        .unwrap();
    assert!(
        matches!(out.stopped, Some(StopCause::NotRelaxed { angle_deg, .. }) if angle_deg > 15.0),
        "{:?}",
        out.stopped
    );
    assert!(!any_sample(&events), "nothing was stimulated");
}
