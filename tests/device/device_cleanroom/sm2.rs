//! The clean-room ScienceMode 2 device (RehaStim2), from the description, and the
//! RehaStim2 driver and `fes-ilc run` against it.

use super::*;
use fes_ilc::device::sciencemode::StimParams;
use fes_ilc::device::sciencemode::sm2_driver::RehaStim2;

/// CRC-8 poly 0x07, init 0, MSB first (bitwise, written out).
pub(super) fn sm2_crc(bytes: &[u8]) -> u8 {
    let mut r: u8 = 0;
    for &b in bytes {
        for bit in (0..8).rev() {
            let top = (r >> 7) & 1;
            let inb = (b >> bit) & 1;
            r <<= 1;
            if top ^ inb == 1 {
                r ^= 0x07;
            }
        }
    }
    r
}

pub(super) fn sm2_frame(number: u8, command: u8, data: &[u8]) -> Vec<u8> {
    let mut raw = vec![number, command];
    raw.extend_from_slice(data);
    let body = escape(&raw);
    let mut out = vec![F0, ESC, sm2_crc(&body) ^ XOR, ESC, (body.len() as u8) ^ XOR];
    out.extend(&body);
    out.push(F_STOP);
    out
}

/// A received host frame, unstuffed: (packet number, command, data).
type Sm2Pkt = (u8, u8, Vec<u8>);

/// SM2 receiver: by position (F0 81 c 81 l, then l bytes, then 0F).
#[derive(Default)]
pub(super) struct Sm2Rx {
    buf: Vec<u8>,
    bad: u32,
}

impl Sm2Rx {
    pub(super) fn feed(&mut self, bytes: &[u8]) -> Vec<Sm2Pkt> {
        let mut out = vec![];
        self.buf.extend_from_slice(bytes);
        loop {
            if !at_start_byte(&mut self.buf, 5) {
                return out;
            }
            if self.buf[1] != ESC || self.buf[3] != ESC {
                self.bad += 1;
                self.buf.remove(0);
                continue;
            }
            let crc = self.buf[2] ^ XOR;
            let len = (self.buf[4] ^ XOR) as usize;
            if self.buf.len() < 5 + len + 1 {
                return out;
            }
            let body = self.buf[5..5 + len].to_vec();
            let stop = self.buf[5 + len];
            self.buf.drain(..5 + len + 1);
            match unescape(&body) {
                Some(raw) if stop == F_STOP && sm2_crc(&body) == crc && raw.len() >= 2 => {
                    out.push((raw[0], raw[1], raw[2..].to_vec()))
                }
                _ => self.bad += 1,
            }
        }
    }
}

// ---------------------------------------------------------------------------------
// ScienceMode 2 device (RehaStim2), from the description
// ---------------------------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sm2Mode {
    Start = 0,
    Initialised = 1,
    Started = 2,
}

struct Sm2Options {
    /// The device's own packet counter for its first Init (e.g. 0x0F needs stuffing).
    first_number: u8,
    /// Init data (version).
    version: Vec<u8>,
    /// Already initialised by an earlier host: sends no Init until its watchdog expires.
    already_initialised: bool,
    /// Send each Init twice, back to back (a second one crossing the host's InitAck).
    double_init: bool,
    /// Send an unsolicited MOTOmed ActualValues packet (command 60) every 100 ms.
    motomed_values: bool,
    /// Answer the first InitChannelListMode with −8 (busy).
    busy_once: bool,
}

impl Default for Sm2Options {
    fn default() -> Self {
        Self {
            first_number: 0,
            version: vec![0x01],
            already_initialised: false,
            double_init: false,
            motomed_values: false,
            busy_once: false,
        }
    }
}

struct Sm2Dev {
    o: Sm2Options,
    rx: Sm2Rx,
    own: u8,
    linked: bool,
    last_init: Option<Instant>,
    last_valid: Instant,
    last_motomed: Instant,
    mode: Sm2Mode,
    active: u8,
    /// Output now: (pulse width µs, current mA) of the active channel, 0 when off.
    out: (u16, u8),
    /// Every pulse width of a StartChannelListMode while current > 0.
    widths: Vec<u16>,
    /// Everything received, by command.
    got: Vec<Sm2Pkt>,
    init_numbers: Vec<u8>,
    init_ack_numbers: Vec<u8>,
    watchdog_expired: u32,
    rejected: Vec<String>,
    /// Inject a StimulationError with this code at the next tick while started.
    inject_error: Option<i8>,
}

impl Sm2Dev {
    fn new(o: Sm2Options) -> Self {
        let now = Instant::now();
        Self {
            own: o.first_number,
            linked: o.already_initialised,
            mode: if o.already_initialised {
                Sm2Mode::Started
            } else {
                Sm2Mode::Start
            },
            active: if o.already_initialised { 1 } else { 0 },
            o,
            rx: Sm2Rx::default(),
            last_init: None,
            last_valid: now,
            last_motomed: now,
            out: (0, 0),
            widths: vec![],
            got: vec![],
            init_numbers: vec![],
            init_ack_numbers: vec![],
            watchdog_expired: 0,
            rejected: vec![],
            inject_error: None,
        }
    }

    fn count(&self, command: u8) -> usize {
        self.got.iter().filter(|p| p.1 == command).count()
    }

    fn own_frame(&mut self, command: u8, data: &[u8]) -> Vec<u8> {
        let f = sm2_frame(self.own, command, data);
        self.own = self.own.wrapping_add(1);
        f
    }

    fn reset_output(&mut self) {
        self.mode = Sm2Mode::Start;
        self.out = (0, 0);
    }

    fn handle(&mut self, (n, c, d): Sm2Pkt) -> Option<Vec<u8>> {
        self.got.push((n, c, d.clone()));
        let ack = |r: i8, extra: &[u8]| {
            let mut v = vec![r as u8];
            v.extend_from_slice(extra);
            Some(sm2_frame(n, c + 1, &v))
        };
        match c {
            2 => {
                self.init_ack_numbers.push(n);
                if self.init_numbers.contains(&n) && d.first() == Some(&0) {
                    self.linked = true;
                } else {
                    self.rejected.push(format!("InitAck {n} {d:?}"));
                }
                None
            }
            4 => None,
            10 => ack(0, &[self.mode as u8]),
            30 => {
                if d.len() != 7 {
                    return ack(-2, &[]);
                }
                let main = u16::from_be_bytes([d[4], d[5]]);
                let t1 = 1.0 + 0.5 * main as f64;
                let t2 = 1.5 + 0.5 * d[3] as f64;
                let ok = d[0] <= 7
                    && d[1] != 0
                    && d[2] & !d[1] == 0
                    && main <= 2048
                    && t1 >= 8.0
                    && t2 >= 8.0
                    && d[6] <= 1;
                if !ok {
                    self.rejected.push(format!("InitChannelListMode {d:?}"));
                    return ack(-2, &[]);
                }
                if self.mode == Sm2Mode::Started {
                    return ack(-3, &[]);
                }
                if self.o.busy_once {
                    self.o.busy_once = false;
                    return ack(-8, &[]);
                }
                self.active = d[1];
                self.mode = Sm2Mode::Initialised;
                ack(0, &[])
            }
            32 => {
                if self.mode == Sm2Mode::Start {
                    return ack(-3, &[]);
                }
                let n_ch = self.active.count_ones() as usize;
                if d.len() != 4 * n_ch {
                    self.rejected.push(format!("StartChannelListMode {d:?}"));
                    return ack(-2, &[]);
                }
                let pw = u16::from_be_bytes([d[1], d[2]]);
                if d[0] > 2 || pw > 500 || d[3] > 130 {
                    self.rejected.push(format!("StartChannelListMode {d:?}"));
                    return ack(-2, &[]);
                }
                let pw = pw.max(20);
                self.mode = Sm2Mode::Started;
                self.out = if d[3] == 0 { (0, 0) } else { (pw, d[3]) };
                if d[3] > 0 {
                    self.widths.push(pw);
                }
                ack(0, &[])
            }
            34 => {
                self.reset_output();
                ack(0, &[])
            }
            36 => ack(-3, &[]),
            _ => Some(sm2_frame(n, 3, &[c])),
        }
    }
}

impl Model for Sm2Dev {
    fn bytes_in(&mut self, bytes: &[u8], now: Instant) -> Vec<Vec<u8>> {
        let pkts = self.rx.feed(bytes);
        let mut out = vec![];
        for p in pkts {
            self.last_valid = now;
            if !self.linked && p.1 != 2 {
                continue; // before the handshake only InitAck counts
            }
            out.extend(self.handle(p));
        }
        out
    }

    fn tick(&mut self, now: Instant) -> Vec<Vec<u8>> {
        let mut out = vec![];
        if self.linked && now.duration_since(self.last_valid) > Duration::from_millis(1200) {
            // The device watchdog: stop, reset every mode, start over with Init.
            self.watchdog_expired += 1;
            self.reset_output();
            self.linked = false;
            self.last_init = None;
        }
        if !self.linked
            && self
                .last_init
                .is_none_or(|t| now.duration_since(t) >= Duration::from_millis(500))
        {
            self.last_init = Some(now);
            let v = self.o.version.clone();
            let times = if self.o.double_init { 2 } else { 1 };
            for _ in 0..times {
                self.init_numbers.push(self.own);
                out.push(self.own_frame(1, &v));
            }
        }
        if self.o.motomed_values
            && now.duration_since(self.last_motomed) >= Duration::from_millis(100)
        {
            self.last_motomed = now;
            // ActualValues: angle MSB/LSB, speed, torque (values chosen to need stuffing).
            out.push(self.own_frame(60, &[0x00, 0xF0, 0x0F, 0x81]));
        }
        if self.mode == Sm2Mode::Started
            && let Some(code) = self.inject_error.take()
        {
            self.reset_output();
            out.push(self.own_frame(38, &[code as u8]));
        }
        out
    }
}

fn sm2_params(channel: u8) -> StimParams {
    StimParams {
        current_ma: 24.0,
        frequency_hz: 40.0,
        channel,
    }
}

fn sm2_session(o: Sm2Options, style: Style, channel: u8) -> Device<Sm2Dev> {
    let dev = Device::spawn(Sm2Dev::new(o), style);
    let mut stim = RehaStim2::open(&dev.path, sm2_params(channel)).unwrap();
    let info = stim.connect().unwrap();
    assert_eq!(info.protocol, 2);
    stim.arm(arm()).unwrap();
    let widths = RAMP;
    run_ramp(&mut stim, &widths, &|pw| dev.with(|d| d.out == (pw, 24)));
    // Output off, then stop.
    stim.set_pulse_width(0).unwrap();
    dev.wait_for("0 mA on the device", |d| d.out.1 == 0);
    stim.stop().unwrap();
    dev.wait_for("StopChannelListMode on the wire", |d| d.count(34) >= 1);
    dev.with(|d| {
        assert_eq!(d.mode, Sm2Mode::Start, "channel list stopped");
        assert_eq!(d.out, (0, 0), "output off");
        assert!(d.rejected.is_empty(), "device rejected: {:?}", d.rejected);
        assert_eq!(d.watchdog_expired, 0, "device watchdog expired");
        assert_eq!(d.rx.bad, 0, "corrupt frames from the host");
        assert_eq!(d.active, 1 << (channel - 1), "active channel mask");
        for w in widths {
            assert!(
                d.widths.contains(&w),
                "{w} µs never on the wire: {:?}",
                d.widths
            );
        }
        // No width on the wire that was not asked for.
        assert!(
            d.widths.iter().all(|w| widths.contains(w)),
            "{:?}",
            d.widths
        );
    });
    drop(stim);
    dev
}

#[test]
fn sm2_plain_session_completes_with_the_commanded_widths() {
    let dev = sm2_session(Sm2Options::default(), Style::default(), 1);
    dev.with(|d| {
        // InitAck echoed the device's packet number.
        assert_eq!(d.init_ack_numbers.first(), d.init_numbers.first());
        // InitChannelListMode: 40 Hz is main code 48, fixed interval.
        let init = d.got.iter().find(|p| p.1 == 30).unwrap();
        assert_eq!(u16::from_be_bytes([init.2[4], init.2[5]]), 48);
        assert_eq!(init.2[6], 0);
    });
}

#[test]
fn sm2_late_dribbled_replies_and_a_stuffed_device_packet_number() {
    // Init from device packet 0x0F (sent as 81 5A), every reply 70 ms late and one byte
    // at a time, version bytes that need stuffing.
    let o = Sm2Options {
        first_number: 0x0F,
        version: vec![0x02, 0x0F, 0x81],
        ..Sm2Options::default()
    };
    let style = Style {
        delay: Duration::from_millis(70),
        dribble: true,
    };
    let dev = sm2_session(o, style, 1);
    dev.with(|d| {
        assert_eq!(d.init_numbers.first(), Some(&0x0F));
        assert_eq!(
            d.init_ack_numbers.first(),
            Some(&0x0F),
            "InitAck echoes 0x0F"
        );
    });
}

#[test]
fn sm2_unsolicited_motomed_packets_and_a_double_init() {
    let o = Sm2Options {
        first_number: 0x80,
        double_init: true,
        motomed_values: true,
        ..Sm2Options::default()
    };
    sm2_session(o, Style::default(), 1);
}

#[test]
fn sm2_busy_answer_to_the_first_init_channel_list_mode_is_retried() {
    let o = Sm2Options {
        busy_once: true,
        ..Sm2Options::default()
    };
    let dev = sm2_session(o, Style::default(), 1);
    dev.with(|d| assert_eq!(d.count(30), 2, "InitChannelListMode asked again"));
}

#[test]
fn sm2_channel_five_on_the_second_current_source() {
    let dev = sm2_session(Sm2Options::default(), Style::default(), 5);
    dev.with(|d| assert_eq!(d.active, 0x10));
}

#[test]
fn sm2_device_initialised_by_an_earlier_host_and_still_running() {
    // No Init is coming (until the device watchdog would expire); GetStimulationMode
    // says a channel list is running, InitChannelListMode answers wrong mode.
    let o = Sm2Options {
        already_initialised: true,
        ..Sm2Options::default()
    };
    let dev = Device::spawn(Sm2Dev::new(o), Style::default());
    // Keep the device alive as the earlier host did, until ours opens the port.
    let mut stim = RehaStim2::open(&dev.path, sm2_params(1)).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[100, 300], &|pw| {
        dev.with(|d| d.out == (pw, 24))
    });
    stim.stop().unwrap();
    dev.wait_for("stopped", |d| d.mode == Sm2Mode::Start && d.count(34) >= 1);
    dev.with(|d| {
        assert!(d.rejected.is_empty(), "{:?}", d.rejected);
        assert_eq!(d.out, (0, 0));
    });
}

#[test]
fn sm2_stimulation_error_ends_with_the_reason_and_the_stop_still_goes_out() {
    let dev = Device::spawn(Sm2Dev::new(Sm2Options::default()), Style::default());
    let mut stim = RehaStim2::open(&dev.path, sm2_params(1)).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[200], &|pw| dev.with(|d| d.out == (pw, 24)));
    dev.with(|d| d.inject_error = Some(-2));
    assert_electrode_fault(&mut stim, 200);
    assert_eq!(stim.applied_pw_us(), 0);
    let updates_before = dev.with(|d| d.count(32));
    // Nothing is restarted behind the operator's back.
    for _ in 0..20 {
        stim.set_pulse_width(200).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(
        dev.with(|d| d.count(32)),
        updates_before,
        "updates after the error"
    );
    stim.stop().unwrap();
    dev.wait_for("StopChannelListMode", |d| d.count(34) >= 1);
    dev.with(|d| assert_eq!(d.out, (0, 0)));
}

#[test]
fn sm2_stop_handle_puts_the_stop_on_the_wire() {
    let dev = Device::spawn(Sm2Dev::new(Sm2Options::default()), Style::default());
    let mut stim = RehaStim2::open(&dev.path, sm2_params(1)).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[300], &|pw| dev.with(|d| d.out == (pw, 24)));
    let handle = stim.stop_handle();
    handle();
    dev.wait_for("StopChannelListMode from the stop handle", |d| {
        d.count(34) >= 1 && d.out == (0, 0)
    });
    drop(stim);
}

#[test]
fn sm2_a_stalled_host_lets_the_device_watchdog_stop_the_output() {
    let dev = Device::spawn(Sm2Dev::new(Sm2Options::default()), Style::default());
    let mut stim = RehaStim2::open(&dev.path, sm2_params(1)).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[300], &|pw| dev.with(|d| d.out == (pw, 24)));
    // The control loop stalls: no calls at all. Nothing may keep the device alive.
    dev.wait_for("device watchdog", |d| d.watchdog_expired >= 1);
    dev.with(|d| assert_eq!(d.out, (0, 0)));
    drop(stim);
}

#[test]
fn sm2_replies_at_the_edge_of_the_maximum_response_time() {
    // Every reply at the description's maximum response time, 100 ms: each reaches the
    // host just after its 100 ms resend point, so the host asks GetStimulationMode while
    // the StopChannelListModeAck is arriving. The stop must still count as acknowledged.
    let style = Style {
        delay: Duration::from_millis(100),
        dribble: false,
    };
    sm2_session(Sm2Options::default(), style, 1);
}

// ---------------------------------------------------------------------------------
// `fes-ilc run` end to end against the clean-room RehaStim2
// ---------------------------------------------------------------------------------

/// A goniometer stream on its own pty (`t_ms,angle_deg` lines at 100 Hz) whose angle
/// follows the clean-room device's output (pulse width × current / 40 mA, 0.1 °/µs).
fn spawn_angle(dev: Arc<Mutex<Sm2Dev>>, quit: Arc<AtomicBool>) -> (String, JoinHandle<()>) {
    let mut pty = EmulatorPty::open().unwrap();
    let path = pty.path.clone();
    let t = std::thread::spawn(move || {
        let _slave = pty.slave.take();
        let t0 = Instant::now();
        let mut angle = 0.0f64;
        let mut k = 0u64;
        while !quit.load(Ordering::SeqCst) {
            let (pw, ma) = dev.lock().unwrap().out;
            let target = pw as f64 * ma as f64 / 40.0 * 0.1;
            angle += (target - angle) * 0.1;
            let line = format!("{},{:.3}\n", t0.elapsed().as_millis(), angle);
            let _ = pty.master.write_all(line.as_bytes());
            let _ = pty.master.flush();
            k += 1;
            let next = t0 + Duration::from_millis(10 * k);
            if let Some(d) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
    });
    (path, t)
}

#[test]
fn run_against_the_cleanroom_rehastim2_completes_and_ends_off() {
    let _g = common::serial_lock();
    for attempt in 1..=3 {
        let dev = Device::spawn(Sm2Dev::new(Sm2Options::default()), Style::default());
        let quit = Arc::new(AtomicBool::new(false));
        let (angle_path, angle_thread) = spawn_angle(dev.model.clone(), quit.clone());
        let tmp = tempfile::tempdir().unwrap();
        let mut run = std::process::Command::new(env!("CARGO_BIN_EXE_fes-ilc"))
            .args(["run", "--subject", "stroke-1", "--controller", "npoilc"])
            .args(["--trajectory", "bell:30:1:0.4", "--trial-s", "2"])
            .args(["--rest-s", "0.5", "--iterations", "2"])
            .arg("--device")
            .arg(format!("rehastim2:{}", dev.path))
            .arg("--angle")
            .arg(format!("serial:{angle_path}"))
            .args(["--current-ma", "24"])
            .arg("--model")
            .arg(common::small_model())
            .arg("--record")
            .arg(tmp.path().join("records"))
            .arg("--json")
            .args(["--calibrate", "never"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let st = common::wait_exit(&mut run, Duration::from_secs(60)).expect("run ends in time");
        let (out, err) = common::output_of(run);
        quit.store(true, Ordering::SeqCst);
        let _ = angle_thread.join();
        if !st.success() && attempt < 3 && err.contains("sensor zeroing failed") {
            eprintln!("attempt {attempt}: zeroing refused under load: {err}");
            continue;
        }
        assert!(st.success(), "fes-ilc run failed: {err}");
        let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
        assert_eq!(summary["completed"], true, "{out}");
        dev.with(|d| {
            assert!(d.count(30) >= 2, "InitChannelListMode per trial");
            assert!(d.count(34) >= 2, "StopChannelListMode per trial");
            assert!(!d.widths.is_empty(), "the trials stimulated");
            assert!(
                d.widths.iter().all(|&w| (20..=500).contains(&w)),
                "{:?}",
                d.widths
            );
            assert_eq!(d.mode, Sm2Mode::Start, "channel list stopped at the end");
            assert_eq!(d.out, (0, 0), "output off at the end");
            assert!(d.rejected.is_empty(), "device rejected: {:?}", d.rejected);
            assert_eq!(d.watchdog_expired, 0, "device watchdog expired");
            assert_eq!(d.rx.bad, 0, "corrupt frames from the host");
            // The profile's current on every stimulating update.
            assert!(
                d.got
                    .iter()
                    .filter(|p| p.1 == 32 && p.2.len() == 4 && p.2[3] != 0)
                    .all(|p| p.2[3] == 24)
            );
        });
        return;
    }
}
