//! Zeroing and the electrode check against the simulated subject.

use fes_ilc::device::{Clock, SimRig, Stimulator};
use fes_ilc::plant::{SimConfig, SubjectParams};
use fes_ilc::profile::{ElectrodeCheckEntry, Verdict};
use fes_ilc::session::electrode_check::{CheckConfig, ElectrodeCheckError, check_electrodes};
use fes_ilc::session::zeroing::{ZeroingConfig, ZeroingError, zero_sensor};
use std::sync::atomic::AtomicBool;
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
        let mut clock = rig.clock(None);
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
        &mut rig.clock(None),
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
        &mut rig.clock(None),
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
        &mut rig.clock(None),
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
        zero_sensor(&mut rig.sensor(), &mut rig.clock(None), &cfg),
        Err(ZeroingError::Config(_))
    ));
}

/// Zero, then check; returns the result and the rig.
fn check_on(
    subject: &str,
    q: f64,
    seed: u64,
    cfg: &CheckConfig,
) -> (
    fes_ilc::session::electrode_check::ElectrodeCheckResult,
    SimRig,
) {
    let rig = rig(subject, seed);
    rig.with_arm(|a| a.set_electrode_quality(q));
    let mut clock = rig.clock(None);
    let mut sensor = rig.sensor();
    let z = zero_sensor(&mut sensor, &mut clock, &ZeroingConfig::default()).unwrap();
    let mut stim = rig.stimulator();
    stim.connect().unwrap();
    let stop = AtomicBool::new(false);
    let r = check_electrodes(&mut stim, &mut sensor, &mut clock, cfg, z.offset_rad, &stop).unwrap();
    (r, rig)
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

/// A clock that raises the stop flag at a given time.
struct StoppingClock<'a> {
    inner: fes_ilc::device::SimClock,
    at: Duration,
    flag: &'a AtomicBool,
}
impl Clock for StoppingClock<'_> {
    fn now(&self) -> Duration {
        self.inner.now()
    }
    fn wait_until(&mut self, t: Duration) {
        self.inner.wait_until(t);
        if self.inner.now() >= self.at {
            self.flag.store(true, std::sync::atomic::Ordering::SeqCst);
        }
    }
}

#[test]
fn stop_flag_stops_the_ramp_at_once() {
    let rig = rig("stroke-1", 11);
    let mut sensor = rig.sensor();
    let mut stim = rig.stimulator();
    stim.connect().unwrap();
    let flag = AtomicBool::new(false);
    // Baseline 1 s, then the ramp: at 5 s the pulse width is ~80 µs.
    let mut clock = StoppingClock {
        inner: rig.clock(None),
        at: Duration::from_secs(5),
        flag: &flag,
    };
    let e = check_electrodes(
        &mut stim,
        &mut sensor,
        &mut clock,
        &CheckConfig::default(),
        0.0,
        &flag,
    )
    .unwrap_err();
    match e {
        ElectrodeCheckError::Stopped { pw_us } => assert!(pw_us > 50.0 && pw_us < 100.0, "{pw_us}"),
        e => panic!("{e}"),
    }
    assert_eq!(rig.applied_pw_us(), 0.0);
    assert_eq!(stim.applied_pw_us(), 0);
    // Stays at 0 afterwards.
    clock.inner.wait_until(Duration::from_secs(6));
    assert_eq!(rig.applied_pw_us(), 0.0);
}

#[test]
fn silent_sensor_stops_the_check() {
    let rig = rig("stroke-1", 12);
    rig.set_sensor_alive(false);
    let mut stim = rig.stimulator();
    let flag = AtomicBool::new(false);
    let e = check_electrodes(
        &mut stim,
        &mut rig.sensor(),
        &mut rig.clock(None),
        &CheckConfig::default(),
        0.0,
        &flag,
    )
    .unwrap_err();
    assert!(
        matches!(e, ElectrodeCheckError::SensorSilence { .. }),
        "{e}"
    );
    assert_eq!(rig.applied_pw_us(), 0.0);
}
