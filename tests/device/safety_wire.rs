//! Faults injected on the wire between `fes-ilc run --device serial:…` and `fes-ilc
//! emulate` by a rewriting pty proxy: the host must put a
//! STOP on the wire, record why and leave the board at zero. Each test prints the time
//! from the fault to the STOP (`--nocapture`).

use fes_ilc::device::DeviceFault;
use fes_ilc::device::fsp::{Frame, Msg, state_code};
use fes_ilc::session::events::StopCause;
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use fes_ilc::session::sensor_watch::SensorFault;
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::common;
use common::proxy::{Proxy, ProxyLog, Rewrite};
use common::*;

/// Run one 2-iteration session through a proxy with `rewrite`; returns the stop cause,
/// stderr and the fault → STOP time.
fn session_with(rewrite: Rewrite) -> (StopCause, String, Duration) {
    session_with_args(rewrite, &[])
}

/// [`session_with`], with `extra` arguments for `fes-ilc run`.
fn session_with_args(rewrite: Rewrite, extra: &[&str]) -> (StopCause, String, Duration) {
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let proxy = Proxy::spawn(&emu.path, rewrite);
    let records = tmp.path().join("records");
    let mut run = spawn_run(&proxy.path, &records, "2", extra);
    let st = wait_exit(&mut run, Duration::from_secs(40)).expect("run ends");
    let (out, err) = output_of(run);
    assert_eq!(st.code(), Some(2), "stopped, not completed: {err}\n{out}");
    let log = proxy.log.lock().unwrap();
    let fault_at = log.fault_at.expect("the fault was injected");
    let stop_at = log
        .first_stop_after(fault_at)
        .expect("a STOP after the fault");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Stopped);
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["completed"], false);
    // Board at zero output afterwards.
    let line = wait_status(&emu.status, Duration::from_secs(1), |pw, st| {
        pw == 0 && st != "armed"
    });
    assert!(line.is_some(), "{:?}", read_status(&emu.status));
    (
        rec.summary.stops[0].cause.clone(),
        err,
        stop_at.duration_since(fault_at),
    )
}

/// Rewrite the first ACK that reports stimulation (> 50 µs) with `f`.
fn rewrite_first_stimulating_ack(f: impl Fn(&mut u8, &mut Vec<u16>) + Send + 'static) -> Rewrite {
    let mut done = false;
    Box::new(move |frame: &mut Frame, _: &ProxyLog| {
        if let Msg::Ack {
            state,
            applied_pw_us,
            ..
        } = &mut frame.msg
            && !done
            && applied_pw_us[0] > 50
        {
            done = true;
            f(state, applied_pw_us);
            return true;
        }
        false
    })
}

#[test]
fn ack_reporting_a_wider_pulse_than_commanded_stops_at_once() {
    let _g = serial_lock();
    let (cause, err, dt) = session_with(rewrite_first_stimulating_ack(|_, pw| pw[0] = 999));
    match &cause {
        StopCause::Device {
            fault: DeviceFault::AppliedMismatch { applied_us, .. },
        } => assert_eq!(*applied_us, 999),
        other => panic!("{other:?}"),
    }
    assert!(err.contains("999 µs applied"), "{err}");
    assert!(dt < Duration::from_millis(20), "{dt:?}");
    eprintln!("ACK 999 µs → STOP on the wire after {dt:?}");
}

#[test]
fn ack_reporting_idle_or_faulted_while_armed_stops_at_once() {
    let _g = serial_lock();
    for bad in [state_code::IDLE, state_code::FAULTED] {
        let (cause, err, dt) = session_with(rewrite_first_stimulating_ack(move |st, _| *st = bad));
        match &cause {
            StopCause::Device {
                fault: DeviceFault::StateMismatch { state, .. },
            } => assert_eq!(*state, bad),
            other => panic!("{other:?}"),
        }
        assert!(err.contains("expects it armed"), "{err}");
        assert!(dt < Duration::from_millis(20), "{dt:?}");
        eprintln!("ACK state {bad} while armed → STOP on the wire after {dt:?}");
    }
}

/// Once the host stimulates, rewrite every ANGLE frame with `f(t_ms, cdeg, n)` (`n` =
/// frames rewritten so far).
fn rewrite_angles_while_stimulating(
    mut f: impl FnMut(&mut u32, &mut i16, u32) + Send + 'static,
) -> Rewrite {
    let mut n = 0;
    Box::new(move |frame: &mut Frame, log: &ProxyLog| {
        if let Msg::Angle { t_ms, angle_cdeg } = &mut frame.msg
            && log.widest_set_us > 50
        {
            f(t_ms, angle_cdeg, n);
            n += 1;
            return true;
        }
        false
    })
}

#[test]
fn stuck_board_clock_with_a_constant_angle_stops() {
    let _g = serial_lock();
    let mut frozen: Option<(u32, i16)> = None;
    let (cause, _err, dt) = session_with(rewrite_angles_while_stimulating(move |t, a, _| {
        let (t0, a0) = *frozen.get_or_insert((*t, *a));
        *t = t0;
        *a = a0;
    }));
    assert!(
        matches!(
            cause,
            StopCause::Sensor {
                fault: SensorFault::ClockStuck { .. }
            }
        ),
        "{cause:?}"
    );
    // Stuck once the clock has not advanced for more than the 50 ms silence limit.
    assert!(dt < Duration::from_millis(100), "{dt:?}");
    eprintln!("stuck board clock → STOP on the wire after {dt:?}");
}

#[test]
fn board_clock_running_backwards_stops() {
    let _g = serial_lock();
    let mut base: Option<u32> = None;
    let (cause, _err, dt) = session_with(rewrite_angles_while_stimulating(move |t, _, n| {
        let b = *base.get_or_insert(*t);
        *t = b - 20 * (n + 1);
    }));
    assert!(
        matches!(
            cause,
            StopCause::Sensor {
                fault: SensorFault::ClockBackwards { .. }
            }
        ),
        "{cause:?}"
    );
    assert!(dt < Duration::from_millis(40), "{dt:?}");
    eprintln!("board clock running backwards → STOP on the wire after {dt:?}");
}

/// The board clock keeps running but the angle stays where it was while the host
/// raises the pulse width: a sensor no longer following the arm (docs/SAFETY.md,
/// "Frozen angle"). The fault → STOP time includes the detection window: the pulse
/// width has to rise more than 100 µs above the 200 µs motor threshold first, so the
/// trial is a 50° bell (the 30° bell of the other tests peaks at 292 µs on stroke-1
/// and is not caught: see docs/SAFETY.md).
#[test]
fn frozen_angle_with_a_running_board_clock_stops() {
    let _g = serial_lock();
    let mut frozen: Option<i16> = None;
    let (cause, err, dt) = session_with_args(
        rewrite_angles_while_stimulating(move |_, a, _| {
            *a = *frozen.get_or_insert(*a);
        }),
        &["--trajectory", "bell:50:1:0.4"],
    );
    match &cause {
        StopCause::Sensor {
            fault:
                SensorFault::Frozen {
                    range_deg,
                    pw_change_us,
                    ..
                },
        } => {
            assert!(*range_deg < 0.1, "{cause:?}");
            assert!(*pw_change_us > 100.0, "{cause:?}");
        }
        other => panic!("{other:?}"),
    }
    assert!(err.contains("angle frozen"), "{err}");
    // The window must fill (1 s) and the width rise 100 µs above the threshold: within
    // the first 2 s trial.
    assert!(dt < Duration::from_secs(2), "{dt:?}");
    eprintln!("frozen angle (board clock running) → STOP on the wire after {dt:?}");
}

/// A `t_ms,angle_deg` goniometer on its own pty at 100 Hz; after `repeat` is set every
/// line carries the same timestamp. Returns the path and when the first repeat went out.
fn goniometer(
    repeat: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
) -> (String, Arc<std::sync::Mutex<Option<Instant>>>) {
    goniometer_with_clock(repeat, stop, 10)
}

/// [`goniometer`] whose clock ticks every `tick_ms` (lines still go out every 10 ms, so
/// with 16 ms about every other timestamp repeats).
fn goniometer_with_clock(
    repeat: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    tick_ms: u64,
) -> (String, Arc<std::sync::Mutex<Option<Instant>>>) {
    let mut pty = fes_ilc::device::emulator::EmulatorPty::open().unwrap();
    let path = pty.path.clone();
    let first = Arc::new(std::sync::Mutex::new(None));
    let first2 = first.clone();
    std::thread::spawn(move || {
        let t0 = Instant::now();
        let mut k: u64 = 0;
        let mut stuck: Option<u64> = None;
        while !stop.load(Ordering::SeqCst) {
            k += 1;
            let due = t0 + Duration::from_millis(10 * k);
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
            let mut t_ms = 10 * k / tick_ms * tick_ms;
            if repeat.load(Ordering::SeqCst) {
                t_ms = *stuck.get_or_insert(t_ms - 10);
                first2.lock().unwrap().get_or_insert_with(Instant::now);
            }
            let deg = 0.2 * (k as f64 * 0.7).sin();
            let _ = writeln!(pty.master, "{t_ms},{deg:.3}");
            if k > 2 {
                drop(pty.slave.take());
            }
        }
    });
    (path, first)
}

#[test]
fn repeated_goniometer_timestamps_stop() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let proxy = Proxy::spawn(&emu.path, Box::new(|_: &mut Frame, _: &ProxyLog| false));
    let (repeat, stop) = (
        Arc::new(AtomicBool::new(false)),
        Arc::new(AtomicBool::new(false)),
    );
    let (gonio, first_repeat) = goniometer(repeat.clone(), stop.clone());
    let records = tmp.path().join("records");
    let angle = format!("serial:{gonio}");
    let mut run = spawn_run(&proxy.path, &records, "2", &["--angle", &angle]);
    wait_status(&emu.status, Duration::from_secs(30), |pw, st| {
        st == "armed" && pw > 50
    })
    .expect("the trial stimulates");
    repeat.store(true, Ordering::SeqCst);
    let st = wait_exit(&mut run, Duration::from_secs(30)).expect("run ends");
    stop.store(true, Ordering::SeqCst);
    let (_out, err) = output_of(run);
    assert_eq!(st.code(), Some(2), "{err}");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert!(
        matches!(
            rec.summary.stops[0].cause,
            StopCause::Sensor {
                fault: SensorFault::ClockStuck { .. }
            }
        ),
        "{:?}",
        rec.summary.stops[0].cause
    );
    let fault_at = first_repeat
        .lock()
        .unwrap()
        .expect("a repeated timestamp was sent");
    let stop_at = proxy
        .log
        .lock()
        .unwrap()
        .first_stop_after(fault_at)
        .unwrap();
    let dt = stop_at.duration_since(fault_at);
    // Stuck once the clock has not advanced for more than the 50 ms silence limit.
    assert!(dt < Duration::from_millis(100), "{dt:?}");
    eprintln!("goniometer clock stopped → STOP on the wire after {dt:?}");
}

/// A goniometer whose clock ticks every 16 ms repeats about every other timestamp:
/// that is a coarse clock, not a stuck one (docs/FORMATS.md), and the session completes.
#[test]
fn a_goniometer_clock_ticking_every_16_ms_is_not_stuck() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let (repeat, stop) = (
        Arc::new(AtomicBool::new(false)),
        Arc::new(AtomicBool::new(false)),
    );
    let (gonio, _) = goniometer_with_clock(repeat, stop.clone(), 16);
    let records = tmp.path().join("records");
    let angle = format!("serial:{gonio}");
    let mut run = spawn_run(&emu.path, &records, "2", &["--angle", &angle]);
    let st = wait_exit(&mut run, Duration::from_secs(40)).expect("run ends");
    stop.store(true, Ordering::SeqCst);
    let (_out, err) = output_of(run);
    assert!(st.success(), "{err}");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed, "{err}");
}

/// One ANGLE frame 100° off mid-trial is a glitch: dropped (never recorded, the guard
/// never sees it), reported, and the session completes.
#[test]
fn one_impossible_angle_is_dropped_as_a_glitch() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let mut done = false;
    let proxy = Proxy::spawn(
        &emu.path,
        Box::new(move |frame: &mut Frame, log: &ProxyLog| {
            if let Msg::Angle { angle_cdeg, .. } = &mut frame.msg
                && !done
                && log.widest_set_us > 150
            {
                done = true;
                *angle_cdeg = angle_cdeg.saturating_add(10_000);
                return true;
            }
            false
        }),
    );
    let records = tmp.path().join("records");
    let mut run = spawn_run(&proxy.path, &records, "2", &[]);
    let st = wait_exit(&mut run, Duration::from_secs(40)).expect("run ends");
    let (out, err) = output_of(run);
    assert!(st.success(), "{err}");
    assert!(
        proxy.log.lock().unwrap().fault_at.is_some(),
        "the spike was sent"
    );
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed);
    let top = rec
        .samples
        .iter()
        .map(|s| s.angle_deg)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(top < 60.0, "the spike was recorded: {top:.1}°");
    assert_eq!(rec.summary.overshoot_guard_episodes, 0);
    assert!(out.contains("\"sensor_glitch\""), "reported: {out}");
}

#[test]
fn suspended_host_sends_only_stop_after_resume_and_records_the_stall() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let proxy = Proxy::spawn(&emu.path, Box::new(|_: &mut Frame, _: &ProxyLog| false));
    let records = tmp.path().join("records");
    let mut run = spawn_run(&proxy.path, &records, "2", &[]);
    wait_status(&emu.status, Duration::from_secs(30), |pw, st| {
        st == "armed" && pw > 50
    })
    .expect("the trial stimulates");
    let pid = run.id() as i32;
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_secs(1));
    let t_cont = Instant::now();
    unsafe { libc::kill(pid, libc::SIGCONT) };
    let st = wait_exit(&mut run, Duration::from_secs(30)).expect("run ends");
    let (_out, err) = output_of(run);
    assert_eq!(st.code(), Some(2), "{err}");
    let log = proxy.log.lock().unwrap();
    let stale: Vec<u16> = log
        .sets_after(t_cont)
        .into_iter()
        .filter(|&p| p > 0)
        .collect();
    assert!(
        stale.is_empty(),
        "non-zero SETs after the resume: {stale:?}"
    );
    let stop_at = log.first_stop_after(t_cont).expect("STOP after the resume");
    let dt = stop_at.duration_since(t_cont);
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    match &rec.summary.stops[0].cause {
        StopCause::Stalled { stalled_ms, .. } => assert!(*stalled_ms > 500.0, "{stalled_ms}"),
        other => panic!("the stall is the cause, not {other:?}"),
    }
    assert!(err.contains("stalled"), "{err}");
    assert!(dt < Duration::from_millis(50), "{dt:?}");
    eprintln!("1 s SIGSTOP: SIGCONT → STOP on the wire after {dt:?}, no SET after the resume");
}

#[test]
fn a_board_whose_hard_maximum_is_below_the_profile_limit_is_honoured_up_front() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator_with(tmp.path(), &["--hard-max-us", "100"]);
    let proxy = Proxy::spawn(&emu.path, Box::new(|_: &mut Frame, _: &ProxyLog| false));
    let records = tmp.path().join("records");
    let mut run = spawn_run(&proxy.path, &records, "1", &[]);
    let st = wait_exit(&mut run, Duration::from_secs(30)).expect("run ends");
    let (_out, err) = output_of(run);
    assert!(st.success(), "{err}");
    assert!(
        err.contains("allows at most 100 µs") && err.contains("lowered from"),
        "said up front: {err}"
    );
    let log = proxy.log.lock().unwrap();
    for (_, f) in &log.host_frames {
        match &f.msg {
            Msg::Arm { max_pw_us, .. } => assert!(*max_pw_us <= 100, "{f:?}"),
            Msg::Set { pw_us } => assert!(pw_us[0] <= 100, "{f:?}"),
            _ => {}
        }
    }
    let (_, _, line) = read_status(&emu.status).unwrap();
    assert!(
        line.contains("last_fault=none"),
        "no over-limit fault: {line}"
    );
}
