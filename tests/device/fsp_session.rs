//! End to end: a full 10-iteration session of the real session engine against the
//! FSP/1 emulator over a pty, in real time (short 1 s trials, 0.2 s rests).

use std::time::{Duration, Instant};

use fes_ilc::control::pdilc::Pdilc;
use fes_ilc::device::emulator::{BoardState, EmulatorConfig, EmulatorCore, PtyEmulator};
use fes_ilc::device::fsp::FspStimulator;
use fes_ilc::device::{AngleSensor, Clock, Stimulator};
use fes_ilc::session::engine::{Devices, SessionConfig, SessionEngine};
use fes_ilc::session::events::SessionEvent;
use fes_ilc::session::safety::EmergencyStop;

struct WallClock(Instant);
impl Clock for WallClock {
    fn now(&self) -> Duration {
        self.0.elapsed()
    }
    fn wait_until(&mut self, t: Duration) {
        let now = self.0.elapsed();
        if t > now {
            std::thread::sleep(t - now);
        }
    }
}

#[test]
fn ten_iteration_session_through_the_emulator() {
    // A real-time session: not beside this binary's other real-time rigs.
    let _g = crate::common::serial_lock();
    let core = EmulatorCore::with_subject("stroke-1", 11, EmulatorConfig::default()).unwrap();
    let emu = PtyEmulator::spawn(core).unwrap();
    let mut stim = FspStimulator::open(emu.path()).unwrap();
    let mut sensor = stim.angle_sensor();
    stim.connect().unwrap();
    let _ = sensor.drain();
    // Zero on the relaxed arm, as the zeroing step does: a trial starts only from rest.
    std::thread::sleep(Duration::from_millis(300));
    let rest = sensor.drain().unwrap();
    assert!(!rest.is_empty(), "the board streams angles");
    let zero_offset_rad = rest.iter().map(|s| s.angle_rad).sum::<f64>() / rest.len() as f64;
    let mut devices = Devices {
        stimulator: Box::new(stim),
        sensor: Box::new(sensor),
        clock: Box::new(WallClock(Instant::now())),
    };
    let n = 100;
    let cfg = SessionConfig {
        iterations: 10,
        trial_samples: n,
        rest_s: 0.2,
        zero_offset_rad,
        ..SessionConfig::default()
    };
    let mut events: Vec<SessionEvent> = Vec::new();
    let mut ctl = Pdilc::new(2.0, 0.0, vec![150.0; n]);
    let out = SessionEngine::new(cfg, EmergencyStop::new(), &mut events)
        .run(&mut devices, &mut ctl)
        .unwrap();
    assert!(out.completed(), "stopped: {:?}", out.stopped);
    assert_eq!(out.iterations.len(), 10);
    let st = emu
        .wait_for(Duration::from_millis(300), |s| s.applied_pw_us == 0)
        .expect("zero output after the session");
    assert_ne!(st.state, BoardState::Armed, "{}", st.line());
    assert_eq!(st.bad_frames, 0);
    drop(devices);
}
