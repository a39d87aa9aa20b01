//! The clean-room ScienceMode 4 device (RehaMove3 mid level), from the description, and
//! the RehaMove3 driver against it.

use super::*;
use fes_ilc::device::sciencemode::StimParams;
use fes_ilc::device::sciencemode::sm4_driver::RehaMove3;

/// CRC-16 poly 0x1021, init 0, MSB first (the shared bitwise one, not the crate's).
pub(super) fn sm4_crc(bytes: &[u8]) -> u16 {
    common::fsp_wire::crc16_1021(0, bytes)
}

pub(super) fn sm4_frame(number: u8, command: u16, payload: &[u8]) -> Vec<u8> {
    let mut raw = vec![(number << 2) | ((command >> 8) as u8 & 3), command as u8];
    raw.extend_from_slice(payload);
    let body = escape(&raw);
    let total = (body.len() + 10) as u16;
    let crc = sm4_crc(&body);
    let mut out = vec![F0];
    for b in [(total >> 8) as u8, total as u8, (crc >> 8) as u8, crc as u8] {
        out.extend([ESC, b ^ XOR]);
    }
    out.extend(&body);
    out.push(F_STOP);
    out
}

/// A received host frame, unstuffed: (packet number, command, data).
type Sm4Pkt = (u8, u16, Vec<u8>);

/// SM4 receiver: by position (F0, 4 escaped length/CRC bytes, total length).
#[derive(Default)]
pub(super) struct Sm4Rx {
    buf: Vec<u8>,
    bad: u32,
}

impl Sm4Rx {
    pub(super) fn feed(&mut self, bytes: &[u8]) -> Vec<Sm4Pkt> {
        let mut out = vec![];
        self.buf.extend_from_slice(bytes);
        loop {
            if !at_start_byte(&mut self.buf, 9) {
                return out;
            }
            if [1, 3, 5, 7].iter().any(|&i| self.buf[i] != ESC) {
                self.bad += 1;
                self.buf.remove(0);
                continue;
            }
            let total = (((self.buf[2] ^ XOR) as usize) << 8) | (self.buf[4] ^ XOR) as usize;
            let crc = (((self.buf[6] ^ XOR) as u16) << 8) | (self.buf[8] ^ XOR) as u16;
            if !(12..=2048).contains(&total) {
                self.bad += 1;
                self.buf.remove(0);
                continue;
            }
            if self.buf.len() < total {
                return out;
            }
            let frame: Vec<u8> = self.buf.drain(..total).collect();
            let body = &frame[9..total - 1];
            match unescape(body) {
                Some(raw)
                    if frame[total - 1] == F_STOP && sm4_crc(body) == crc && raw.len() >= 2 =>
                {
                    out.push((
                        raw[0] >> 2,
                        (((raw[0] & 3) as u16) << 8) | raw[1] as u16,
                        raw[2..].to_vec(),
                    ))
                }
                _ => self.bad += 1,
            }
        }
    }
}

// ---------------------------------------------------------------------------------
// ScienceMode 4 device (RehaMove3 mid level), from the description
// ---------------------------------------------------------------------------------

#[derive(Default)]
struct Sm4Options {
    /// Ml_Init's ack waits for the high voltage (2 × 40 ms).
    init_delay_ms: u64,
    /// Unsolicited packets between replies (a Get_Battery_Status_Ack-like 55, ignored).
    chatter: bool,
    /// A command it does not know gets no answer at all (instead of UnknownCommand).
    silent_on_unknown: bool,
}

struct Sm4Dev {
    o: Sm4Options,
    rx: Sm4Rx,
    initialised: bool,
    running: bool,
    /// (phase width µs, current mA) on the configured channel, 0 when off.
    out: (u16, f64),
    channel: Option<u8>,
    widths: Vec<u16>,
    got: Vec<Sm4Pkt>,
    last_keepalive: Instant,
    keepalive_expired: u32,
    rejected: Vec<String>,
    /// Channel-state nibble to report for the running channel (0 ok).
    channel_error: u8,
    /// Replies held back until the given time (Ml_Init delay).
    later: Vec<(Instant, Vec<u8>)>,
    last_chatter: Instant,
    /// The general layer, where this device answers it (None: UnknownCommand).
    general: Option<Sm4General>,
}

/// What a device answering the general layer reports (ScienceMode 4 description:
/// GetDeviceId 52/53, Reset 58/59, GetStimStatus 62/63, GetExtendedVersion 68/69).
struct Sm4General {
    /// Ten ASCII characters.
    id: &'static [u8; 10],
    firmware: [u8; 3],
    sciencemode: [u8; 3],
}

impl Sm4Dev {
    fn new(o: Sm4Options) -> Self {
        Self {
            o,
            rx: Sm4Rx::default(),
            initialised: false,
            running: false,
            out: (0, 0.0),
            channel: None,
            widths: vec![],
            got: vec![],
            last_keepalive: Instant::now(),
            keepalive_expired: 0,
            rejected: vec![],
            channel_error: 0,
            later: vec![],
            last_chatter: Instant::now(),
            general: None,
        }
    }

    /// The same device answering the general layer, `left_running`: with the mid level
    /// an earlier host initialised and left stimulating at 200 µs, 24 mA on channel 2.
    fn with_general(mut self, g: Sm4General, left_running: bool) -> Self {
        self.general = Some(g);
        if left_running {
            self.initialised = true;
            self.running = true;
            self.channel = Some(1);
            self.out = (200, 24.0);
        }
        self
    }

    fn count(&self, command: u16) -> usize {
        self.got.iter().filter(|p| p.1 == command).count()
    }

    /// Position of the first packet with `command` received.
    fn first(&self, command: u16) -> Option<usize> {
        self.got.iter().position(|p| p.1 == command)
    }

    fn general_reply(&mut self, n: u8, c: u16) -> Vec<u8> {
        let g = self.general.as_ref().unwrap();
        match c {
            52 => {
                let mut p = vec![0];
                p.extend(g.id);
                sm4_frame(n, 53, &p)
            }
            68 => {
                let mut p = vec![0];
                p.extend(g.firmware);
                p.extend(g.sciencemode);
                p.extend([0, 0, 0, 0, 0, 0]); // no firmware hash
                sm4_frame(n, 69, &p)
            }
            62 => {
                let status = match (self.initialised, self.running) {
                    (false, _) => 0,
                    (true, false) => 2,
                    (true, true) => 3,
                };
                // High voltage 150 V while the mid level is initialised, else off.
                let hv = if self.initialised { 6 } else { 1 };
                sm4_frame(n, 63, &[0, status, hv])
            }
            _ => {
                self.off();
                self.initialised = false;
                sm4_frame(n, 59, &[0])
            }
        }
    }

    fn off(&mut self) {
        self.running = false;
        self.out = (0, 0.0);
    }

    /// Parse one Ml_Update: the single enabled channel's biphasic pulse.
    fn update(&mut self, d: &[u8]) -> u8 {
        let Some((&mask, mut rest)) = d.split_first() else {
            return 2;
        };
        let mut firsts = vec![];
        for ch in 0..8u8 {
            if mask & (1 << ch) == 0 {
                continue;
            }
            if rest.len() < 3 {
                return 2;
            }
            let n = (rest[0] >> 4) as usize + 1;
            let period_half_ms = (((rest[1] as u16) << 8) | rest[2] as u16) >> 1;
            let period_ms = period_half_ms as f64 / 2.0;
            if rest[2] & 1 != 0 || !(0.5..=16383.0).contains(&period_ms) {
                self.rejected.push(format!("period {rest:?}"));
                return 2;
            }
            rest = &rest[3..];
            if rest.len() < 4 * n {
                return 2;
            }
            let mut charge = 0.0;
            let mut pts = vec![];
            for p in rest[..4 * n].chunks(4) {
                let t = ((p[0] as u16) << 4) | (p[1] >> 4) as u16;
                let c = (((p[1] & 0x0F) as u16) << 6) | (p[2] >> 2) as u16;
                let ma = (c as f64 - 300.0) / 2.0;
                if !(-150.0..=150.0).contains(&ma) || t > 4095 {
                    return 2;
                }
                charge += t.max(10) as f64 * ma;
                pts.push((t, ma));
            }
            rest = &rest[4 * n..];
            if charge.abs() > 1e-6 {
                self.rejected.push(format!("unbalanced pulse {pts:?}"));
            }
            firsts.push((ch, pts[0]));
            let _ = period_ms;
        }
        if !rest.is_empty() || firsts.len() != 1 {
            self.rejected.push(format!("Ml_Update {d:?}"));
            return 2;
        }
        let (ch, (t, ma)) = firsts[0];
        self.channel = Some(ch);
        self.running = true;
        self.last_keepalive = Instant::now();
        self.out = if ma == 0.0 { (0, 0.0) } else { (t, ma) };
        if ma != 0.0 {
            self.widths.push(t);
        }
        0
    }
}

impl Model for Sm4Dev {
    fn bytes_in(&mut self, bytes: &[u8], now: Instant) -> Vec<Vec<u8>> {
        let mut out = vec![];
        for (n, c, d) in self.rx.feed(bytes) {
            self.got.push((n, c, d.clone()));
            let reply = match c {
                30 => {
                    if d.len() != 1 {
                        sm4_frame(n, 31, &[2])
                    } else {
                        self.initialised = true;
                        let f = sm4_frame(n, 31, &[0]);
                        if self.o.init_delay_ms > 0 {
                            self.later
                                .push((now + Duration::from_millis(self.o.init_delay_ms), f));
                            continue;
                        }
                        f
                    }
                }
                32 => {
                    let r = if self.initialised { self.update(&d) } else { 7 };
                    sm4_frame(n, 33, &[r])
                }
                34 => {
                    self.off();
                    self.initialised = false;
                    sm4_frame(n, 35, &[0])
                }
                36 => {
                    self.last_keepalive = now;
                    if d.first() != Some(&4) {
                        sm4_frame(n, 37, &[2])
                    } else {
                        let ch = self.channel.unwrap_or(0);
                        let mut states = [0u8; 4];
                        if self.running {
                            states[(ch / 2) as usize] |= self.channel_error << (4 * (ch % 2));
                        }
                        let run = if self.running { 1u8 << ch } else { 0 };
                        let mut p = vec![0, 4, run];
                        p.extend(states);
                        if self.channel_error != 0 {
                            self.off();
                        }
                        sm4_frame(n, 37, &p)
                    }
                }
                52 | 58 | 62 | 68 if self.general.is_some() => self.general_reply(n, c),
                _ if self.o.silent_on_unknown => continue,
                _ => sm4_frame(n, 67, &[]),
            };
            out.push(reply);
        }
        out
    }

    fn tick(&mut self, now: Instant) -> Vec<Vec<u8>> {
        let mut out = vec![];
        if self.running && now.duration_since(self.last_keepalive) > Duration::from_secs(2) {
            self.keepalive_expired += 1;
            self.off();
        }
        let (due, keep): (Vec<_>, Vec<_>) = self.later.drain(..).partition(|(t, _)| *t <= now);
        self.later = keep;
        out.extend(due.into_iter().map(|(_, f)| f));
        if self.o.chatter && now.duration_since(self.last_chatter) >= Duration::from_millis(50) {
            self.last_chatter = now;
            // A battery-status ack nobody asked for, packet number 63.
            out.push(sm4_frame(63, 55, &[0, 0x0F, 0xF0]));
        }
        out
    }
}

fn sm4_params() -> StimParams {
    StimParams {
        current_ma: 24.0,
        frequency_hz: 40.0,
        channel: 2,
    }
}

fn sm4_session(o: Sm4Options, style: Style) -> Device<Sm4Dev> {
    let dev = Device::spawn(Sm4Dev::new(o), style);
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    assert_eq!(stim.connect().unwrap().protocol, 4);
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &RAMP, &|pw| dev.with(|d| d.out == (pw, 24.0)));
    stim.set_pulse_width(0).unwrap();
    dev.wait_for("0 mA on the device", |d| d.out.1 == 0.0);
    stim.stop().unwrap();
    dev.wait_for("Ml_Stop on the wire", |d| d.count(34) >= 2);
    dev.with(|d| {
        assert!(!d.running, "stimulation stopped");
        assert!(d.rejected.is_empty(), "device rejected: {:?}", d.rejected);
        assert_eq!(d.rx.bad, 0, "corrupt frames from the host");
        assert_eq!(d.keepalive_expired, 0);
        assert_eq!(d.channel, Some(1), "profile channel 2 is bit 1");
        for w in RAMP {
            assert!(
                d.widths.contains(&w),
                "{w} µs never on the wire: {:?}",
                d.widths
            );
        }
        assert!(d.widths.iter().all(|w| RAMP.contains(w)), "{:?}", d.widths);
    });
    drop(stim);
    dev
}

#[test]
fn sm4_plain_session_completes_with_the_commanded_widths() {
    sm4_session(Sm4Options::default(), Style::default());
}

#[test]
fn sm4_late_dribbled_replies_slow_high_voltage_and_chatter() {
    let o = Sm4Options {
        init_delay_ms: 80,
        chatter: true,
        ..Default::default()
    };
    let style = Style {
        delay: Duration::from_millis(60),
        dribble: true,
    };
    sm4_session(o, style);
}

#[test]
fn sm4_channel_error_ends_with_the_reason_and_the_stop_still_goes_out() {
    let dev = Device::spawn(Sm4Dev::new(Sm4Options::default()), Style::default());
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[200], &|pw| dev.with(|d| d.out == (pw, 24.0)));
    dev.with(|d| d.channel_error = 1);
    assert_electrode_fault(&mut stim, 200);
    assert_eq!(stim.applied_pw_us(), 0);
    let stops = dev.with(|d| d.count(34));
    stim.stop().unwrap();
    dev.wait_for("Ml_Stop after the error", |d| d.count(34) > stops);
    drop(stim);
}

#[test]
fn sm4_stop_handle_puts_the_stop_on_the_wire() {
    let dev = Device::spawn(Sm4Dev::new(Sm4Options::default()), Style::default());
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    stim.connect().unwrap();
    stim.arm(arm()).unwrap();
    run_ramp(&mut stim, &[300], &|pw| dev.with(|d| d.out == (pw, 24.0)));
    let stops = dev.with(|d| d.count(34));
    (stim.stop_handle())();
    dev.wait_for("Ml_Stop from the stop handle", |d| {
        d.count(34) > stops && !d.running
    });
    drop(stim);
}

#[test]
fn sm4_a_device_silent_on_the_general_layer_is_driven_with_its_id_unknown() {
    // One device answers GetStimStatus, GetDeviceId and GetExtendedVersion with
    // UnknownCommand, the other not at all: both are driven, their id shown as unknown.
    for silent in [false, true] {
        let o = Sm4Options {
            silent_on_unknown: silent,
            ..Default::default()
        };
        let style = Style {
            delay: Duration::from_millis(60),
            dribble: true,
        };
        let dev = Device::spawn(Sm4Dev::new(o), style);
        let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
        let info = stim.connect().unwrap();
        assert!(
            info.identity
                .contains(&("device_id".into(), "unknown".into())),
            "{:?}",
            info.identity
        );
        assert!(
            info.notes
                .iter()
                .any(|n| n.starts_with("device id unknown")),
            "{:?}",
            info.notes
        );
        assert!(!info.stopped_left_over);
        assert!(info.firmware.contains("id unknown"), "{}", info.firmware);
        stim.arm(arm()).unwrap();
        run_ramp(&mut stim, &[120, 300], &|pw| {
            dev.with(|d| d.out == (pw, 24.0))
        });
        stim.stop().unwrap();
        dev.wait_for("stopped", |d| !d.running && !d.initialised);
        dev.with(|d| {
            assert!(d.rejected.is_empty(), "{:?}", d.rejected);
            assert_eq!(d.rx.bad, 0);
        });
    }
}

const P24: Sm4General = Sm4General {
    id: b"P24-000123",
    firmware: [1, 3, 0],
    sciencemode: [4, 0, 2],
};

#[test]
fn sm4_general_layer_a_mid_level_left_running_is_stopped_before_init() {
    let dev = Device::spawn(
        Sm4Dev::new(Sm4Options::default()).with_general(P24, true),
        Style {
            delay: Duration::from_millis(60),
            dribble: true,
        },
    );
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    let info = stim.connect().unwrap();
    let id = |k: &str| {
        info.identity
            .iter()
            .find(|(key, _)| key == k)
            .map(|(_, v)| v.clone())
    };
    assert_eq!(id("device_id").as_deref(), Some("P24-000123"));
    assert_eq!(id("firmware").as_deref(), Some("1.3.0"));
    assert_eq!(id("sciencemode_version").as_deref(), Some("4.0.2"));
    assert_eq!(
        id("stim_status_at_connect").as_deref(),
        Some("mid level running")
    );
    assert!(info.firmware.contains("P24-000123"), "{}", info.firmware);
    assert!(
        info.notes
            .iter()
            .any(|n| n.contains("mid level running") && n.contains("stopped it (Ml_Stop)")),
        "{:?}",
        info.notes
    );
    dev.with(|d| {
        assert!(!d.running, "the earlier session's stimulation is off");
        assert!(d.first(34).is_some() && d.first(30).is_none());
        assert_eq!(d.first(62), Some(0), "the stim status is asked first");
    });
    stim.arm(arm()).unwrap();
    dev.with(|d| assert!(d.first(34) < d.first(30), "Ml_Stop before Ml_Init"));
    run_ramp(&mut stim, &[120, 300], &|pw| {
        dev.with(|d| d.out == (pw, 24.0))
    });
    stim.stop().unwrap();
    dev.wait_for("stopped", |d| !d.running && !d.initialised);
    dev.with(|d| assert!(d.rejected.is_empty(), "{:?}", d.rejected));
}

#[test]
fn sm4_general_layer_a_device_idle_is_not_stopped_and_another_protocol_is_refused() {
    // Nothing initialised: no stop needed, the general answers prove the link.
    let dev = Device::spawn(
        Sm4Dev::new(Sm4Options::default()).with_general(P24, false),
        Style::default(),
    );
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    let info = stim.connect().unwrap();
    assert!(info.notes.is_empty(), "{:?}", info.notes);
    dev.with(|d| assert_eq!(d.count(34), 0));
    drop(stim);

    // A device that reports another ScienceMode version is not driven.
    let other = Sm4General {
        sciencemode: [3, 1, 0],
        ..P24
    };
    let dev = Device::spawn(
        Sm4Dev::new(Sm4Options::default()).with_general(other, false),
        Style::default(),
    );
    let mut stim = RehaMove3::open(&dev.path, sm4_params()).unwrap();
    let err = stim.connect().unwrap_err().to_string();
    assert!(err.contains("ScienceMode 3.1.0"), "{err}");
    assert!(stim.arm(arm()).is_err(), "no arm after a refused connect");
    dev.with(|d| assert_eq!(d.count(30), 0, "never initialised"));
}

#[test]
fn sm4_slow_high_voltage_switch_on() {
    let o = Sm4Options {
        init_delay_ms: 250,
        chatter: false,
        ..Default::default()
    };
    sm4_session(o, Style::default());
}
