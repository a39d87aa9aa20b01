//! `fes-ilc run --device rehastim2:PTY|rehamove:PTY --angle serial:PTY2 --current-ma 40`
//! against the ScienceMode emulators (run in this process on two ptys, so the moment a
//! stop command reaches the wire is known): recorded sessions, every stop path putting
//! the protocol's stop command on the wire, the device watchdog under a stopped host,
//! and injected device errors ending the session with the device's reason.

use fes_ilc::device::sciencemode::emu::{EmuStatus, EmulatedRig, Injection, ThreadedEmulator};
use fes_ilc::device::sciencemode::sm2_emulator::Sm2Device;
use fes_ilc::device::sciencemode::sm4_emulator::Sm4Device;
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common;
use common::*;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Proto {
    Sm2,
    Sm4,
}

impl Proto {
    fn device(self, path: &str) -> String {
        match self {
            Proto::Sm2 => format!("rehastim2:{path}"),
            Proto::Sm4 => format!("rehamove:{path}"),
        }
    }
    fn emulator(self) -> ThreadedEmulator {
        let core: Box<dyn fes_ilc::device::sciencemode::emu::DeviceCore> = match self {
            // The slowest replies the protocol description allows (10–24 ms).
            Proto::Sm2 => Box::new(Sm2Device::new().with_latency(Duration::from_millis(24))),
            Proto::Sm4 => Box::new(Sm4Device::new()),
        };
        ThreadedEmulator::spawn(EmulatedRig::new(core, "stroke-1", 3).unwrap()).unwrap()
    }
    /// The device's documented watchdog.
    fn watchdog(self) -> Duration {
        match self {
            Proto::Sm2 => Duration::from_millis(1200),
            Proto::Sm4 => Duration::from_millis(2000),
        }
    }
}

fn spawn_sm_run(p: Proto, emu: &ThreadedEmulator, record: &Path, iterations: &str) -> Child {
    spawn_sm_run_calibrating(p, emu, record, iterations, "never")
}

/// [`spawn_sm_run`] with `--calibrate calibrate`.
fn spawn_sm_run_calibrating(
    p: Proto,
    emu: &ThreadedEmulator,
    record: &Path,
    iterations: &str,
    calibrate: &str,
) -> Child {
    Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
        .args(["run", "--subject", "stroke-1", "--controller", "npoilc"])
        .args([
            "--trajectory",
            "bell:30:1:0.4",
            "--trial-s",
            "2",
            "--rest-s",
            "0.5",
        ])
        .args(["--iterations", iterations])
        .arg("--device")
        .arg(p.device(&emu.stim_path))
        .arg("--angle")
        .arg(format!("serial:{}", emu.angle_path))
        .args(["--current-ma", "40"])
        .arg("--model")
        .arg(small_model())
        .arg("--record")
        .arg(record)
        .arg("--json")
        // A real stimulator is a new person, calibrated first (~45 s); most tests here
        // are about the link.
        .args(["--calibrate", calibrate])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Wait until the host's trial stimulates. A host that exits first, or never gets
/// there, is an error carrying its own output (not just a timeout).
fn wait_stimulating(emu: &ThreadedEmulator, run: &mut Child) -> Result<EmuStatus, String> {
    let t0 = Instant::now();
    loop {
        if let Some(st) = emu.wait_for(Duration::from_millis(50), |s| s.stimulating && s.pw_us > 20)
        {
            return Ok(st);
        }
        let exited = run.try_wait().unwrap();
        if exited.is_some() || t0.elapsed() > Duration::from_secs(30) {
            let _ = run.kill();
            let _ = run.wait();
            let mut err = String::new();
            if let Some(mut e) = run.stderr.take() {
                use std::io::Read;
                let _ = e.read_to_string(&mut err);
            }
            let host = match exited {
                Some(s) => format!("exited with {s}"),
                None => format!("still running after {:?}", t0.elapsed()),
            };
            return Err(format!(
                "the trial never stimulated (host {host}; emulator {}); host stderr:\n{err}",
                emu.status().line()
            ));
        }
    }
}

/// Sessions tried before a setup failure fails the test (see [`start_stimulating`]).
const SETUP_ATTEMPTS: usize = 5;

/// Whether a session ended before its first trial because zeroing saw the goniometer
/// stream late: on a loaded machine the emulator (a thread of this test) or the host
/// is descheduled for hundreds of milliseconds, and zeroing rightly refuses a sensor
/// that falls silent. That is the precondition of the tests below, not their subject.
fn zeroing_refused_under_load(stderr: &str) -> bool {
    stderr.contains("sensor zeroing failed")
        && (stderr.contains("without a sensor sample") || stderr.contains("sensor rate"))
}

/// A session against a fresh emulator that reached stimulation in its first trial.
struct Stimulating {
    _tmp: tempfile::TempDir,
    emu: ThreadedEmulator,
    run: Child,
    records: std::path::PathBuf,
    before: EmuStatus,
}

/// Start a 3-iteration session and wait for its first stimulation. Only a session that
/// zeroing refused under load is started again (at most [`SETUP_ATTEMPTS`] times, each
/// retry logged); anything else that keeps the trial from stimulating fails at once.
fn start_stimulating(p: Proto, what: &str) -> Stimulating {
    for attempt in 1..=SETUP_ATTEMPTS {
        let tmp = tempfile::tempdir().unwrap();
        let emu = p.emulator();
        let records = tmp.path().join("records");
        let mut run = spawn_sm_run(p, &emu, &records, "3");
        match wait_stimulating(&emu, &mut run) {
            Ok(before) => {
                return Stimulating {
                    _tmp: tmp,
                    emu,
                    run,
                    records,
                    before,
                };
            }
            Err(why) if attempt < SETUP_ATTEMPTS && zeroing_refused_under_load(&why) => {
                eprintln!("{p:?} {what}: attempt {attempt} not started, zeroing refused: {why}");
            }
            Err(why) => panic!("{p:?} {what}: {why}"),
        }
    }
    unreachable!("the last attempt returns or panics")
}

/// Wait for a stop frame after `before` and the output to be off; the trigger→stop time.
fn stop_after(emu: &ThreadedEmulator, before: &EmuStatus, t0: Instant, what: &str) -> Duration {
    let st = emu
        .wait_for(Duration::from_secs(3), |s| {
            s.stop_frames > before.stop_frames && !s.stimulating
        })
        .unwrap_or_else(|| {
            panic!(
                "{what}: a stop command on the wire ({})",
                emu.status().line()
            )
        });
    st.last_stop_frame_at.unwrap().saturating_duration_since(t0)
}

fn completes_and_is_recorded(p: Proto) {
    let _g = serial_lock();
    let Stimulating {
        _tmp: _dir,
        emu,
        mut run,
        records,
        ..
    } = start_stimulating(p, "complete");
    let st = wait_exit(&mut run, Duration::from_secs(40)).expect("session ends in time");
    let (out, err) = output_of(run);
    assert!(st.success(), "{p:?}: {err}");
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["completed"], true, "{out}");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed);
    assert_eq!(rec.config.device, p.device(&emu.stim_path));
    let stim = rec.config.extra["stimulation"].as_table().unwrap();
    assert_eq!(stim["current_ma"].as_float(), Some(40.0));
    assert_eq!(stim["frequency_hz"].as_float(), Some(40.0));
    assert_eq!(stim["channel"].as_integer(), Some(1));
    assert_eq!(rec.iterations.len(), 3);
    assert_eq!(rec.samples.len(), 3 * 200);
    let peak = rec
        .samples
        .iter()
        .map(|s| s.pulse_width_us)
        .fold(0.0, f64::max);
    assert!(peak > 50.0, "the session stimulated: peak {peak} µs");
    assert!(
        peak <= 500.0,
        "the device range caps the limiter: {peak} µs"
    );
    let st = emu.status();
    assert!(!st.stimulating, "{}", st.line());
    assert!(
        st.stop_frames >= 3,
        "a stop after every trial: {}",
        st.line()
    );
    assert_eq!(st.watchdog_stops, 0, "{}", st.line());
    eprintln!("{p:?}: 3 × 200 samples, peak {peak:.0} µs, {}", st.line());
}

#[test]
fn rehastim2_session_completes_and_is_recorded() {
    completes_and_is_recorded(Proto::Sm2);
}

#[test]
fn rehamove_session_completes_and_is_recorded() {
    completes_and_is_recorded(Proto::Sm4);
}

#[test]
fn signals_put_the_stop_command_on_the_wire() {
    let _g = serial_lock();
    for p in [Proto::Sm2, Proto::Sm4] {
        for (sig, name) in [
            (libc::SIGINT, "SIGINT"),
            (libc::SIGTERM, "SIGTERM"),
            (libc::SIGHUP, "SIGHUP"),
        ] {
            let Stimulating {
                emu,
                mut run,
                records,
                before,
                _tmp: _dir,
                ..
            } = start_stimulating(p, name);
            unsafe { libc::kill(run.id() as i32, sig) };
            let t0 = Instant::now();
            let dt = stop_after(&emu, &before, t0, name);
            assert!(dt < Duration::from_millis(500), "{p:?} {name}: {dt:?}");
            eprintln!(
                "{p:?} {name} → stop frame: {:.1} ms",
                dt.as_secs_f64() * 1e3
            );
            wait_exit(&mut run, Duration::from_secs(10)).expect("the host exits");
            let rec = SessionRecord::load(&only_record(&records)).unwrap();
            assert_eq!(rec.status, RecordStatus::Stopped, "{p:?} {name}");
            assert!(
                rec.summary.stops.iter().any(|s| s.message.contains(name)),
                "{p:?} {name}: {:?}",
                rec.summary.stops
            );
        }
    }
}

#[test]
fn sensor_silence_and_a_mute_device_put_the_stop_command_on_the_wire() {
    let _g = serial_lock();
    for p in [Proto::Sm2, Proto::Sm4] {
        for what in ["sensor silence", "device mute"] {
            let Stimulating {
                emu,
                mut run,
                records,
                before,
                _tmp: _dir,
                ..
            } = start_stimulating(p, what);
            let t0 = Instant::now();
            if what == "sensor silence" {
                emu.silence_angle();
            } else {
                emu.inject(Injection::Mute);
            }
            let dt = stop_after(&emu, &before, t0, what);
            assert!(dt < Duration::from_millis(1000), "{p:?} {what}: {dt:?}");
            eprintln!(
                "{p:?} {what} → stop frame: {:.1} ms",
                dt.as_secs_f64() * 1e3
            );
            wait_exit(&mut run, Duration::from_secs(10)).expect("the host exits");
            let (_, err) = output_of(run);
            let rec = SessionRecord::load(&only_record(&records)).unwrap();
            assert_eq!(rec.status, RecordStatus::Stopped, "{p:?} {what}: {err}");
            let msg = &rec.summary.stops[0].message;
            let want = if what == "sensor silence" {
                "sensor"
            } else {
                "acknowledgements lost"
            };
            assert!(msg.contains(want), "{p:?} {what}: {msg}");
        }
    }
}

#[test]
fn unplugged_device_stops_the_session() {
    let _g = serial_lock();
    for p in [Proto::Sm2, Proto::Sm4] {
        let Stimulating {
            emu,
            mut run,
            records,
            _tmp: _dir,
            ..
        } = start_stimulating(p, "unplug");
        let t0 = Instant::now();
        emu.shutdown().unwrap();
        let st = wait_exit(&mut run, Duration::from_secs(10)).expect("the host exits");
        let dt = t0.elapsed();
        assert!(!st.success());
        let rec = SessionRecord::load(&only_record(&records)).unwrap();
        assert_eq!(rec.status, RecordStatus::Stopped);
        let msg = &rec.summary.stops[0].message;
        assert!(
            msg.contains("disconnected") || msg.contains("closed") || msg.contains("sensor"),
            "{p:?}: {msg}"
        );
        eprintln!(
            "{p:?} unplugged → host exited in {:.0} ms: {msg}",
            dt.as_secs_f64() * 1e3
        );
    }
}

#[test]
fn a_stopped_host_lets_the_device_watchdog_stop_stimulation() {
    let _g = serial_lock();
    for p in [Proto::Sm2, Proto::Sm4] {
        let Stimulating {
            emu,
            mut run,
            before,
            _tmp: _dir,
            ..
        } = start_stimulating(p, "SIGSTOP");
        unsafe { libc::kill(run.id() as i32, libc::SIGSTOP) };
        let t0 = Instant::now();
        let st = emu
            .wait_for(p.watchdog() + Duration::from_secs(2), |s| {
                s.watchdog_stops > before.watchdog_stops
            })
            .unwrap_or_else(|| {
                panic!("{p:?}: the device watchdog stops ({})", emu.status().line())
            });
        let dt = st.last_output_off_at.unwrap().saturating_duration_since(t0);
        assert!(!st.stimulating);
        assert_eq!(
            st.stop_frames, before.stop_frames,
            "no stop from a stopped host"
        );
        // From the host's last packet (a healthy host sends at least every 500 ms) to
        // the device's documented limit, plus scheduling slack.
        assert!(
            dt >= p.watchdog() - Duration::from_millis(500)
                && dt < p.watchdog() + Duration::from_millis(300),
            "{p:?}: watchdog after {dt:?}"
        );
        eprintln!(
            "{p:?} SIGSTOP → device watchdog stop: {:.0} ms",
            dt.as_secs_f64() * 1e3
        );
        unsafe { libc::kill(run.id() as i32, libc::SIGKILL) };
        let _ = run.wait();
    }
}

#[test]
fn injected_device_errors_stop_the_session_with_the_device_reason() {
    let _g = serial_lock();
    for (p, what, want) in [
        (
            Proto::Sm2,
            Injection::KillSwitch,
            "stimulation error -1: emergency switch",
        ),
        (
            Proto::Sm2,
            Injection::Electrode,
            "stimulation error -2: electrode error",
        ),
        (Proto::Sm4, Injection::Electrode, "electrode error"),
    ] {
        let Stimulating {
            emu,
            mut run,
            records,
            before,
            _tmp: _dir,
            ..
        } = start_stimulating(p, want);
        emu.inject(what);
        let t0 = Instant::now();
        let dt = stop_after(&emu, &before, t0, want);
        let st = wait_exit(&mut run, Duration::from_secs(10)).expect("the host exits");
        let (out, err) = output_of(run);
        assert!(!st.success());
        assert!(err.contains(want), "{p:?} {what:?} on screen: {err}");
        let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
        assert!(
            summary["stopped"].as_str().unwrap().contains(want),
            "{summary}"
        );
        let rec = SessionRecord::load(&only_record(&records)).unwrap();
        assert_eq!(rec.status, RecordStatus::Stopped);
        assert!(
            rec.summary.stops[0].message.contains(want),
            "{:?}",
            rec.summary.stops
        );
        eprintln!(
            "{p:?} {what:?} → host stop frame after {:.1} ms: {}",
            dt.as_secs_f64() * 1e3,
            rec.summary.stops[0].message
        );
    }
}

/// The goniometer stream freezes (its clock keeps running) while the calibration ramps
/// past 121 µs: the calibration stops (it used to ramp on to the device's 500 µs).
/// Prints the time from the freeze to the stop command and the widest output after it.
#[test]
fn a_frozen_goniometer_in_the_calibration_stops_the_ramp_on_a_rehastim2() {
    let _g = serial_lock();
    let p = Proto::Sm2;
    let tmp = tempfile::tempdir().unwrap();
    let emu = p.emulator();
    let records = tmp.path().join("records");
    let mut run = spawn_sm_run_calibrating(p, &emu, &records, "1", "always");
    let before = emu
        .wait_for(Duration::from_secs(60), |s| s.stimulating && s.pw_us > 121)
        .unwrap_or_else(|| panic!("the calibration ramps past 121 µs: {}", emu.status().line()));
    emu.freeze_angle();
    let frozen_at = Instant::now();
    let mut top = 0u16;
    let st = loop {
        let s = emu.status();
        if s.stimulating {
            top = top.max(s.pw_us);
        }
        if let Some(st) = run.try_wait().unwrap() {
            break st;
        }
        assert!(frozen_at.elapsed() < Duration::from_secs(60), "run ends");
        std::thread::sleep(Duration::from_millis(2));
    };
    let (_out, err) = output_of(run);
    assert_eq!(st.code(), Some(2), "stopped: {err}");
    let dt = stop_after(&emu, &before, frozen_at, "frozen goniometer");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    let cause = &rec.summary.stops[0].cause;
    assert!(
        matches!(
            cause,
            fes_ilc::session::events::StopCause::Sensor {
                fault: fes_ilc::session::sensor_watch::SensorFault::Frozen { .. }
                    | fes_ilc::session::sensor_watch::SensorFault::NoResponse { .. }
            }
        ),
        "{cause:?}"
    );
    assert!(top <= 360, "{top} µs after the freeze");
    eprintln!(
        "RehaStim2 calibration, goniometer frozen at {} µs → stop command after {dt:.2?}, widest output after the freeze {top} µs: {}",
        before.pw_us, rec.summary.stops[0].message
    );
}
