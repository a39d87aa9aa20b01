//! Host driver ↔ board over a real pseudo-terminal (no mocks): the emulator core served
//! on a pty master, or a scripted fake board on the master for wire-level checks.

use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fes_ilc::device::emulator::{BoardState, EmulatorConfig, EmulatorCore, PtyEmulator};
use fes_ilc::device::fsp::{Accept, Frame, FrameDecoder, Msg};
use fes_ilc::device::fsp::{FspConfig, FspStimulator};
use fes_ilc::device::goniometer_stream::GoniometerStream;
use fes_ilc::device::{
    AngleSensor, ArmSettings, DeviceError, DeviceFault, OutputState, Stimulator,
};
use serialport::{SerialPort, TTYPort};

const ARM: ArmSettings = ArmSettings {
    max_pw_us: 400,
    watchdog_ms: 100,
};

/// `status()` until `pred` holds (that status) or `timeout` passes (`None`).
fn poll_until<S>(
    timeout: Duration,
    status: impl FnMut() -> S,
    mut pred: impl FnMut(&S) -> bool,
) -> Option<S> {
    fes_ilc::device::clock::poll_until(timeout, status, &mut pred)
}

fn emulator() -> PtyEmulator {
    let core = EmulatorCore::with_subject("stroke-1", 3, EmulatorConfig::default()).unwrap();
    PtyEmulator::spawn(core).unwrap()
}

fn connected(emu: &PtyEmulator) -> FspStimulator {
    let mut s = FspStimulator::open(emu.path()).unwrap();
    let info = s.connect().unwrap();
    assert_eq!(info.protocol, 1);
    assert_eq!(info.n_channels, 1);
    assert_eq!(info.hard_max_pw_us, 1000);
    assert!(info.firmware.starts_with("emu-"));
    s
}

/// Keep SETs flowing every 10 ms for `d`.
fn drive(s: &mut FspStimulator, pw: u16, d: Duration) {
    let t0 = Instant::now();
    while t0.elapsed() < d {
        s.set_pulse_width(pw).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn handshake_arm_set_ack_and_angles() {
    let emu = emulator();
    let mut s = connected(&emu);
    assert!(s.describe().contains("FSP/1"));
    s.arm(ARM).unwrap();
    assert_eq!(s.output_state(), OutputState::Armed);
    assert_eq!(s.applied_pw_us(), 0, "armed but nothing set: zero output");
    let mut angle = s.angle_sensor();
    drive(&mut s, 300, Duration::from_millis(300));
    assert!(s.wait_for_ack_state(OutputState::Armed, 300, Duration::from_millis(200)));
    let st = emu
        .wait_for(Duration::from_millis(200), |st| st.applied_pw_us == 300)
        .expect("emulator applies 300 µs");
    assert_eq!(st.state, BoardState::Armed);
    let ls = s.link_stats();
    assert!(ls.acks_received >= 25, "{ls:?}");
    assert_eq!(ls.acks_lost, 0, "{ls:?}");
    assert_eq!(ls.bad_frames, 0);
    assert!(s.take_fault().is_none());
    // ANGLE frames at ~100 Hz since the host's first frame.
    let samples = angle.drain().unwrap();
    assert!(samples.len() >= 20, "{} samples", samples.len());
    for w in samples.windows(2) {
        let dt = w[1].t_s - w[0].t_s;
        assert!((dt - 0.01).abs() < 1e-9, "ANGLE period {dt}");
    }
    assert!(samples.iter().all(|a| a.angle_rad.abs() < 3.0));
    s.stop().unwrap();
    assert_eq!(s.output_state(), OutputState::Idle);
    assert_eq!(s.applied_pw_us(), 0);
    emu.wait_for(Duration::from_millis(200), |st| {
        st.applied_pw_us == 0 && st.state == BoardState::Idle
    })
    .unwrap();
    // PING while idle keeps the link alive and is ACKed.
    let before = s.link_stats().acks_received;
    s.keep_alive().unwrap();
    let acks = poll_until(
        Duration::from_secs(1),
        || s.link_stats().acks_received,
        |&n| n > before,
    );
    assert_eq!(acks, Some(before + 1));
}

#[test]
fn watchdog_when_host_goes_silent() {
    let emu = emulator();
    let mut s = connected(&emu);
    s.arm(ARM).unwrap();
    drive(&mut s, 300, Duration::from_millis(100));
    emu.wait_for(Duration::from_millis(200), |st| st.applied_pw_us == 300)
        .unwrap();
    // Host goes silent. (The 100 ms to the millisecond is the core's unit test; over a
    // pty the board's loop may run late on a loaded machine.)
    let st = emu
        .wait_for(Duration::from_secs(2), |st| st.applied_pw_us == 0)
        .expect("watchdog zeroes output");
    assert_eq!(st.state, BoardState::Faulted);
    assert_eq!(st.last_fault, "watchdog");
    let fault = poll_until(Duration::from_secs(1), || s.take_fault(), |f| f.is_some());
    assert_eq!(fault.flatten(), Some(DeviceFault::Watchdog { detail: 100 }));
    assert_eq!(s.output_state(), OutputState::Faulted);
    assert_eq!(s.applied_pw_us(), 0);
    // After a silence longer than the watchdog the host sends STOP, never the SET. (The
    // board's fault arrives at about the watchdog itself; wait until clearly past it.)
    std::thread::sleep(Duration::from_millis(50));
    let err = s.set_pulse_width(300).unwrap_err();
    assert!(
        matches!(
            err,
            DeviceError::Fault(DeviceFault::HostStalled {
                watchdog_ms: 100,
                ..
            })
        ),
        "{err}"
    );
    let off = poll_until(
        Duration::from_secs(1),
        || emu.status().applied_pw_us,
        |pw| *pw == 0,
    );
    assert_eq!(off, Some(0), "the board's output after the host stalled");
    assert_eq!(s.output_state(), OutputState::Faulted);
    s.arm(ARM).unwrap();
    assert_eq!(s.output_state(), OutputState::Armed);
}

#[test]
fn over_limit_is_clamped_and_faulted() {
    let emu = emulator();
    let mut s = connected(&emu);
    s.arm(ARM).unwrap();
    s.set_pulse_width(900).unwrap();
    assert!(s.wait_for_ack_state(OutputState::Armed, 400, Duration::from_millis(200)));
    let fault = poll_until(Duration::from_secs(1), || s.take_fault(), |f| f.is_some());
    assert_eq!(
        fault.flatten(),
        Some(DeviceFault::OverLimit { requested_us: 900 })
    );
    assert_eq!(emu.status().applied_pw_us, 400);
    assert_eq!(emu.status().last_fault, "over_limit");
    s.stop().unwrap();
}

#[test]
fn closing_the_emulator_is_reported_as_disconnected() {
    let emu = emulator();
    let mut s = connected(&emu);
    let mut angle = s.angle_sensor();
    s.arm(ARM).unwrap();
    emu.shutdown().unwrap();
    let f = poll_until(Duration::from_secs(2), || s.take_fault(), |f| f.is_some())
        .flatten()
        .expect("a fault");
    let DeviceFault::Disconnected(why) = &f else {
        panic!("expected Disconnected, got {f:?}")
    };
    assert!(why.contains("closed the connection"), "{why}");
    assert!(f.to_string().starts_with("device disconnected:"), "{f}");
    let err = s.set_pulse_width(100).unwrap_err();
    assert!(
        matches!(err, DeviceError::Fault(DeviceFault::Disconnected(_))),
        "{err}"
    );
    assert!(angle.drain().is_err() || angle.drain().is_err());
}

// ---- a scripted board on a raw pty master: what exactly goes over the wire ----

struct FakeBoard {
    seen: Arc<Mutex<Vec<(Instant, Frame)>>>,
    quit: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FakeBoard {
    /// `reply(frame) -> bytes to send back`.
    fn spawn(
        mut master: TTYPort,
        mut reply: impl FnMut(&Frame) -> Vec<u8> + Send + 'static,
    ) -> Self {
        master.set_timeout(Duration::from_millis(2)).unwrap();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let quit = Arc::new(AtomicBool::new(false));
        let (s2, q2) = (seen.clone(), quit.clone());
        let thread = std::thread::spawn(move || {
            let mut dec = FrameDecoder::new(Accept::FromHost);
            let mut buf = [0u8; 256];
            while !q2.load(Ordering::SeqCst) {
                if let Ok(n) = master.read(&mut buf) {
                    for f in dec.push(&buf[..n]) {
                        let out = reply(&f);
                        if !out.is_empty() {
                            let _ = master.write_all(&out);
                        }
                        s2.lock().unwrap().push((Instant::now(), f));
                    }
                }
            }
        });
        Self {
            seen,
            quit,
            thread: Some(thread),
        }
    }
    fn frames(&self) -> Vec<Frame> {
        self.seen
            .lock()
            .unwrap()
            .iter()
            .map(|x| x.1.clone())
            .collect()
    }
    fn wait_for(&self, timeout: Duration, pred: impl Fn(&Frame) -> bool) -> Option<Instant> {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Some(x) = self.seen.lock().unwrap().iter().find(|x| pred(&x.1)) {
                return Some(x.0);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        None
    }
}

impl Drop for FakeBoard {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn info(seq: u8, proto: u8) -> Vec<u8> {
    Frame::new(
        seq,
        Msg::Info {
            proto,
            n_channels: 1,
            hard_max_pw_us: 1000,
            pulse_hz: 40,
            firmware: "fake".into(),
        },
    )
    .encode()
}

fn ack(seq: u8, state: u8, pw: u16) -> Vec<u8> {
    Frame::new(
        seq,
        Msg::Ack {
            seq_acked: seq,
            state,
            applied_pw_us: vec![pw],
        },
    )
    .encode()
}

/// A well-behaved board (optionally never ACKing SETs).
fn good_board(master: TTYPort, ack_sets: bool) -> FakeBoard {
    let mut armed = false;
    FakeBoard::spawn(master, move |f| match &f.msg {
        Msg::Hello { .. } => info(f.seq, 1),
        Msg::Arm { .. } => {
            armed = true;
            ack(f.seq, 1, 0)
        }
        Msg::Set { pw_us } if ack_sets => ack(f.seq, armed as u8, if armed { pw_us[0] } else { 0 }),
        Msg::Set { .. } => vec![],
        Msg::Stop => {
            armed = false;
            ack(f.seq, 0, 0)
        }
        Msg::Ping => ack(f.seq, armed as u8, 0),
        _ => vec![],
    })
}

fn host_on(slave: TTYPort) -> FspStimulator {
    FspStimulator::from_port(Box::new(slave), "serial:pty", FspConfig::default()).unwrap()
}

#[test]
fn golden_host_frames_on_the_wire() {
    let (master, slave) = TTYPort::pair().unwrap();
    let board = good_board(master, true);
    let mut s = host_on(slave);
    s.connect().unwrap();
    s.arm(ARM).unwrap();
    s.set_pulse_width(300).unwrap();
    std::thread::sleep(Duration::from_millis(30));
    s.stop().unwrap();
    s.keep_alive().unwrap();
    let g = fes_ilc::device::fsp::golden_frames();
    let got = poll_until(Duration::from_secs(1), || board.frames(), |f| f.len() >= 5)
        .expect("five frames on the wire");
    // The host's first five frames are exactly the golden HELLO, ARM, SET, STOP, PING.
    for i in 0..5 {
        assert_eq!(got[i], g[i].1, "frame {i}: {}", g[i].0);
    }
}

#[test]
fn stop_handle_from_another_thread_puts_stop_on_the_wire() {
    let (master, slave) = TTYPort::pair().unwrap();
    // A second handle on the slave keeps the pty from hanging up when the host drops
    // its port: Linux may discard what a closing slave wrote last before the master
    // reads it, and a late board thread would then miss the drop's STOP.
    let _held = slave.name().map(|path| {
        use std::os::unix::fs::OpenOptionsExt;
        std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NOCTTY)
            .open(path)
    });
    let board = good_board(master, true);
    let mut s = host_on(slave);
    s.connect().unwrap();
    s.arm(ARM).unwrap();
    s.set_pulse_width(300).unwrap();
    let h = s.stop_handle();
    let t0 = Instant::now();
    std::thread::spawn(move || h()).join().unwrap();
    let at = board
        .wait_for(Duration::from_millis(500), |f| f.msg == Msg::Stop)
        .expect("STOP on the wire");
    assert!(at.duration_since(t0) < Duration::from_millis(50));
    assert!(s.wait_for_ack_state(OutputState::Idle, 0, Duration::from_millis(200)));
    // Drop sends STOP too.
    let n_stops = board.frames().iter().filter(|f| f.msg == Msg::Stop).count();
    drop(s);
    let stops = poll_until(
        Duration::from_secs(1),
        || board.frames().iter().filter(|f| f.msg == Msg::Stop).count(),
        |&n| n > n_stops,
    );
    assert_eq!(stops, Some(n_stops + 1));
}

#[test]
fn stop_handle_never_panics_after_disconnect() {
    let (master, slave) = TTYPort::pair().unwrap();
    let board = good_board(master, true);
    let mut s = host_on(slave);
    s.connect().unwrap();
    let h = s.stop_handle();
    drop(board); // the master closes
    let fault = poll_until(Duration::from_secs(1), || s.take_fault(), |f| f.is_some());
    assert!(
        matches!(fault.flatten(), Some(DeviceFault::Disconnected(_))),
        "the host saw the board go"
    );
    let t0 = Instant::now();
    h();
    h();
    assert!(t0.elapsed() < Duration::from_millis(100));
}

#[test]
fn lost_acks_in_a_row_raise_a_fault() {
    let (master, slave) = TTYPort::pair().unwrap();
    let _board = good_board(master, false);
    let mut s = host_on(slave);
    s.connect().unwrap();
    s.arm(ARM).unwrap();
    assert!(s.take_fault().is_none());
    for _ in 0..10 {
        s.set_pulse_width(100).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let ls = poll_until(
        Duration::from_secs(1),
        || s.link_stats(),
        |ls| ls.acks_lost >= 10,
    )
    .unwrap_or_else(|| s.link_stats());
    assert_eq!(ls.acks_lost, 10, "{ls:?}");
    assert_eq!(s.take_fault(), Some(DeviceFault::LostAcks { in_a_row: 5 }));
    assert!(s.take_fault().is_none(), "reported once per streak");
}

#[test]
fn late_and_skipped_acks_are_counted() {
    let (master, slave) = TTYPort::pair().unwrap();
    // ACK every SET except seq 3 (skipped); seq 5's ACK comes 80 ms late.
    let pending = Arc::new(Mutex::new(None::<u8>));
    let p2 = pending.clone();
    let _board = FakeBoard::spawn(master, move |f| match &f.msg {
        Msg::Hello { .. } => info(f.seq, 1),
        Msg::Arm { .. } => ack(f.seq, 1, 0),
        Msg::Set { .. } if f.seq == 3 => vec![],
        Msg::Set { .. } if f.seq == 5 => {
            *p2.lock().unwrap() = Some(f.seq);
            vec![]
        }
        Msg::Set { pw_us } => {
            let mut out = Vec::new();
            if f.seq == 12
                && let Some(late) = p2.lock().unwrap().take()
            {
                out.extend(ack(late, 1, pw_us[0]));
            }
            out.extend(ack(f.seq, 1, pw_us[0]));
            out
        }
        _ => vec![],
    });
    let mut s = host_on(slave);
    s.connect().unwrap(); // seq 0
    s.arm(ARM).unwrap(); // seq 1
    for _ in 2..14 {
        s.set_pulse_width(200).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let ls = poll_until(
        Duration::from_secs(1),
        || s.link_stats(),
        |ls| ls.acks_lost >= 2 && ls.acks_late >= 1,
    )
    .unwrap_or_else(|| s.link_stats());
    assert_eq!(ls.acks_lost, 2, "{ls:?}");
    assert_eq!(ls.acks_late, 1, "{ls:?}");
    assert!(
        s.take_fault().is_none(),
        "2 isolated losses are not a fault"
    );
}

#[test]
fn unknown_protocol_version_is_refused() {
    let (master, slave) = TTYPort::pair().unwrap();
    let _board = FakeBoard::spawn(master, |f| match &f.msg {
        Msg::Hello { .. } => info(f.seq, 2),
        _ => vec![],
    });
    let mut s = host_on(slave);
    let err = s.connect().unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, DeviceError::Protocol(_)), "{msg}");
    assert!(msg.contains("FSP/2") && msg.contains("FSP/1"), "{msg}");
}

#[test]
fn silent_device_times_out_with_a_clear_message() {
    let (master, slave) = TTYPort::pair().unwrap();
    let _board = FakeBoard::spawn(master, |_| vec![]);
    let cfg = FspConfig {
        hello_timeout: Duration::from_millis(50),
        ..FspConfig::default()
    };
    let mut s = FspStimulator::from_port(Box::new(slave), "serial:pty", cfg).unwrap();
    let err = s.connect().unwrap_err();
    assert!(matches!(err, DeviceError::Timeout(_)));
    assert!(err.to_string().contains("no INFO reply to HELLO"), "{err}");
}

#[test]
fn goniometer_text_stream_over_pty() {
    let (mut master, slave) = TTYPort::pair().unwrap();
    let mut g = GoniometerStream::from_port(Box::new(slave), "serial:pty,115200").unwrap();
    master
        .write_all(b"0,10.5\n10,11.0\nnot a line\n20,11")
        .unwrap();
    std::thread::sleep(Duration::from_millis(30));
    master.write_all(b".5\r\n").unwrap();
    std::thread::sleep(Duration::from_millis(30));
    let v = g.drain().unwrap();
    assert_eq!(v.len(), 3);
    assert!((v[2].t_s - 0.02).abs() < 1e-12);
    assert!((v[2].angle_rad - 11.5f64.to_radians()).abs() < 1e-12);
    let st = g.stats();
    assert_eq!(st.samples, 3);
    assert_eq!(st.malformed_lines, 1);
    assert!(st.longest_gap_ms >= 20.0, "{st:?}");
    assert_eq!(st.samples_per_s, 3.0);
    drop(master);
    let gone = poll_until(Duration::from_secs(1), || g.drain(), |r| r.is_err());
    assert!(
        matches!(
            gone,
            Some(Err(DeviceError::Fault(DeviceFault::Disconnected(_))))
        ),
        "{gone:?}"
    );
}

#[test]
fn emulator_counts_corrupt_frames_over_the_pty() {
    let emu = emulator();
    let mut port = serialport::new(emu.path(), 115200)
        .timeout(Duration::from_millis(20))
        .open()
        .unwrap();
    let g = fes_ilc::device::fsp::golden_frames();
    let mut bad = g[2].2.clone();
    bad[3] ^= 0x01; // 2C → 2D: CRC mismatch (not a new delimiter)
    for _ in 0..3 {
        port.write_all(&bad).unwrap();
    }
    port.write_all(&g[1].2).unwrap();
    let st = emu
        .wait_for(Duration::from_millis(300), |st| {
            st.bad_frames == 3 && st.state == BoardState::Armed
        })
        .unwrap_or_else(|| panic!("3 bad frames counted, ARM obeyed: {}", emu.status().line()));
    assert_eq!(st.applied_pw_us, 0);
}
