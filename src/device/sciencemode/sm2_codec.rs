//! ScienceMode 2 (RehaStim2) framing and commands, see docs/STIMULATORS.md.
//!
//! Frame: `F0 | 81 | CRC^55 | 81 | LEN^55 | packet_no | command | data… | 0F`. Every
//! special byte (F0, 0F, 81) after the start byte is sent as `81, b^55`; CRC-8/SMBUS and
//! LEN cover the *stuffed* bytes between LEN and the stop byte. The decoder reads a frame
//! by position (a stuffed CRC or LEN byte may itself look like a start or stop byte) and
//! never panics on any input.

pub const START: u8 = 0xF0;
pub const STOP: u8 = 0x0F;
pub const STUFF: u8 = 0x81;
pub const KEY: u8 = 0x55;

/// Command numbers.
pub mod cmd {
    pub const INIT: u8 = 1;
    pub const INIT_ACK: u8 = 2;
    pub const UNKNOWN_COMMAND: u8 = 3;
    pub const WATCHDOG: u8 = 4;
    pub const GET_STIMULATION_MODE: u8 = 10;
    pub const GET_STIMULATION_MODE_ACK: u8 = 11;
    pub const INIT_CHANNEL_LIST_MODE: u8 = 30;
    pub const INIT_CHANNEL_LIST_MODE_ACK: u8 = 31;
    pub const START_CHANNEL_LIST_MODE: u8 = 32;
    pub const START_CHANNEL_LIST_MODE_ACK: u8 = 33;
    pub const STOP_CHANNEL_LIST_MODE: u8 = 34;
    pub const STOP_CHANNEL_LIST_MODE_ACK: u8 = 35;
    pub const SINGLE_PULSE: u8 = 36;
    pub const SINGLE_PULSE_ACK: u8 = 37;
    pub const STIMULATION_ERROR: u8 = 38;
}

/// Stimulation modes reported by GetStimulationModeAck.
pub mod mode {
    pub const START: u8 = 0;
    pub const INITIALISED: u8 = 1;
    pub const STARTED: u8 = 2;
}

/// The device's reason for a StimulationError code.
pub fn stimulation_error_reason(code: i8) -> String {
    match code {
        -1 => "emergency switch pressed or not connected".into(),
        -2 => "electrode error (skin resistance out of range, no pulse)".into(),
        -3 => "stimulation module error".into(),
        c => format!("unknown stimulation error {c}"),
    }
}

/// CRC-8, polynomial 0x07, init 0, no reflection (CRC-8/SMBUS).
const CRC8: crc::Crc<u8> = crc::Crc::<u8>::new(&crc::CRC_8_SMBUS);

/// The frame's CRC-8/SMBUS.
pub fn crc8(bytes: &[u8]) -> u8 {
    CRC8.checksum(bytes)
}

fn is_special(b: u8) -> bool {
    b == START || b == STOP || b == STUFF
}

fn stuff_into(bytes: &[u8], out: &mut Vec<u8>) {
    for &b in bytes {
        if is_special(b) {
            out.push(STUFF);
            out.push(b ^ KEY);
        } else {
            out.push(b);
        }
    }
}

/// One packet: number, command and (unstuffed) data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    pub number: u8,
    pub command: u8,
    pub data: Vec<u8>,
}

impl Packet {
    pub fn new(number: u8, command: u8, data: Vec<u8>) -> Self {
        Self {
            number,
            command,
            data,
        }
    }

    /// The bytes on the wire. The stuffed body is at most 255 bytes (every command
    /// here is far shorter; longer data is truncated rather than mis-framed).
    pub fn encode(&self) -> Vec<u8> {
        let mut body = Vec::with_capacity(self.data.len() + 4);
        stuff_into(&[self.number, self.command], &mut body);
        for &b in &self.data {
            if body.len() + if is_special(b) { 2 } else { 1 } > 255 {
                break;
            }
            stuff_into(&[b], &mut body);
        }
        let mut out = Vec::with_capacity(body.len() + 6);
        out.extend([
            START,
            STUFF,
            crc8(&body) ^ KEY,
            STUFF,
            body.len() as u8 ^ KEY,
        ]);
        out.extend(&body);
        out.push(STOP);
        out
    }

    /// The first data byte as a signed result (acks), if any.
    pub fn result(&self) -> Option<i8> {
        self.data.first().map(|b| *b as i8)
    }
}

/// The parameters of InitChannelListMode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelListInit {
    pub low_freq_factor: u8,
    /// Bit 0 = channel 1.
    pub active_channels: u8,
    pub low_freq_channels: u8,
    /// Inter-pulse interval code c: t2 = 1.5 + 0.5·c ms.
    pub inter_pulse_code: u8,
    /// Main interval code c: t1 = 1 + 0.5·c ms (0–2048).
    pub main_code: u16,
    /// 0 fixed interval, 1 as fast as possible.
    pub execution: u8,
}

/// Firmware minimum of the main and inter-pulse intervals (ms).
pub const MIN_INTERVAL_MS: f64 = 8.0;

impl ChannelListInit {
    /// One channel (1–8) at `frequency_hz` (1–50), fixed interval, the inter-pulse
    /// interval at the firmware minimum (unused with single pulses).
    pub fn single_channel(channel: u8, frequency_hz: f64) -> Self {
        Self {
            low_freq_factor: 0,
            active_channels: 1 << (channel.clamp(1, 8) - 1),
            low_freq_channels: 0,
            inter_pulse_code: inter_pulse_code(MIN_INTERVAL_MS),
            main_code: main_interval_code(frequency_hz),
            execution: 0,
        }
    }

    pub fn data(&self) -> Vec<u8> {
        vec![
            self.low_freq_factor,
            self.active_channels,
            self.low_freq_channels,
            self.inter_pulse_code,
            (self.main_code >> 8) as u8,
            self.main_code as u8,
            self.execution,
        ]
    }

    pub fn parse(data: &[u8]) -> Option<Self> {
        if data.len() != 7 {
            return None;
        }
        Some(Self {
            low_freq_factor: data[0],
            active_channels: data[1],
            low_freq_channels: data[2],
            inter_pulse_code: data[3],
            main_code: u16::from_be_bytes([data[4], data[5]]),
            execution: data[6],
        })
    }

    /// Main interval t1 in ms.
    pub fn main_interval_ms(&self) -> f64 {
        1.0 + 0.5 * self.main_code as f64
    }

    pub fn inter_pulse_ms(&self) -> f64 {
        1.5 + 0.5 * self.inter_pulse_code as f64
    }
}

/// Main interval code for a pulse frequency: t1 = 1000/f ms = 1 + 0.5·c (40 Hz → 48).
pub fn main_interval_code(frequency_hz: f64) -> u16 {
    let t1 = 1000.0 / frequency_hz.clamp(0.5, 125.0);
    ((t1 - 1.0) / 0.5).round().clamp(0.0, 2048.0) as u16
}

/// Inter-pulse interval code for t2 ms (t2 = 1.5 + 0.5·c).
pub fn inter_pulse_code(t2_ms: f64) -> u8 {
    ((t2_ms - 1.5) / 0.5).round().clamp(0.0, 255.0) as u8
}

/// One channel's values in StartChannelListMode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelPulse {
    /// 0 single, 1 doublet, 2 triplet.
    pub mode: u8,
    pub pulse_width_us: u16,
    pub current_ma: u8,
}

impl ChannelPulse {
    pub fn single(pulse_width_us: u16, current_ma: u8) -> Self {
        Self {
            mode: 0,
            pulse_width_us,
            current_ma,
        }
    }
}

/// StartChannelListMode data: one entry per active channel, in increasing order.
pub fn start_data(channels: &[ChannelPulse]) -> Vec<u8> {
    channels
        .iter()
        .flat_map(|c| {
            let [hi, lo] = c.pulse_width_us.to_be_bytes();
            [c.mode, hi, lo, c.current_ma]
        })
        .collect()
}

pub fn parse_start_data(data: &[u8]) -> Option<Vec<ChannelPulse>> {
    if data.is_empty() || !data.len().is_multiple_of(4) {
        return None;
    }
    Some(
        data.chunks_exact(4)
            .map(|c| ChannelPulse {
                mode: c[0],
                pulse_width_us: u16::from_be_bytes([c[1], c[2]]),
                current_ma: c[3],
            })
            .collect(),
    )
}

/// Why a frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Corrupt {
    /// Checksum mismatch; number and command as far as they could be read.
    Checksum {
        number: Option<u8>,
        command: Option<u8>,
    },
    /// Missing stuffing, stop byte or a body too short for number and command.
    Framing,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    CrcEsc,
    Crc,
    LenEsc,
    Len,
    Body,
    Stop,
}

/// Streaming decoder (either direction: every command has the same frame).
#[derive(Debug, Clone)]
pub struct Decoder {
    state: State,
    crc: u8,
    len: usize,
    body: Vec<u8>,
    packets: u64,
    corrupt: u64,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    pub fn new() -> Self {
        Self {
            state: State::Idle,
            crc: 0,
            len: 0,
            body: Vec::with_capacity(64),
            packets: 0,
            corrupt: 0,
        }
    }

    /// Frames dropped so far (bad checksum, framing).
    pub fn corrupt_frames(&self) -> u64 {
        self.corrupt
    }

    pub fn packets(&self) -> u64 {
        self.packets
    }

    /// Feed bytes; `f` gets every packet or corrupt frame, in order.
    pub fn push(&mut self, bytes: &[u8], mut f: impl FnMut(Result<Packet, Corrupt>)) {
        for &b in bytes {
            self.step(b, &mut f);
        }
    }

    fn fail(&mut self, why: Corrupt, f: &mut impl FnMut(Result<Packet, Corrupt>)) {
        self.corrupt += 1;
        self.state = State::Idle;
        f(Err(why));
    }

    fn step(&mut self, b: u8, f: &mut impl FnMut(Result<Packet, Corrupt>)) {
        match self.state {
            State::Idle => {
                if b == START {
                    self.state = State::CrcEsc;
                }
            }
            State::CrcEsc | State::LenEsc => {
                if b == STUFF {
                    self.state = if self.state == State::CrcEsc {
                        State::Crc
                    } else {
                        State::Len
                    };
                } else if b == START {
                    // A second start byte discards what came before.
                    self.fail(Corrupt::Framing, f);
                    self.state = State::CrcEsc;
                } else {
                    self.fail(Corrupt::Framing, f);
                }
            }
            State::Crc => {
                self.crc = b ^ KEY;
                self.state = State::LenEsc;
            }
            State::Len => {
                self.len = (b ^ KEY) as usize;
                self.body.clear();
                self.state = if self.len == 0 {
                    State::Stop
                } else {
                    State::Body
                };
            }
            State::Body => {
                if b == START {
                    self.fail(Corrupt::Framing, f);
                    self.state = State::CrcEsc;
                    return;
                }
                self.body.push(b);
                if self.body.len() == self.len {
                    self.state = State::Stop;
                }
            }
            State::Stop => {
                if b == STOP {
                    self.finish(f);
                } else if b == START {
                    self.fail(Corrupt::Framing, f);
                    self.state = State::CrcEsc;
                } else {
                    self.fail(Corrupt::Framing, f);
                }
            }
        }
    }

    fn finish(&mut self, f: &mut impl FnMut(Result<Packet, Corrupt>)) {
        self.state = State::Idle;
        let raw = unstuff(&self.body);
        let ok_crc = crc8(&self.body) == self.crc;
        match (ok_crc, raw) {
            (true, Some(raw)) if raw.len() >= 2 => {
                self.packets += 1;
                f(Ok(Packet::new(raw[0], raw[1], raw[2..].to_vec())));
            }
            (false, raw) => {
                let raw = raw.unwrap_or_default();
                self.corrupt += 1;
                f(Err(Corrupt::Checksum {
                    number: raw.first().copied(),
                    command: raw.get(1).copied(),
                }));
            }
            _ => {
                self.corrupt += 1;
                f(Err(Corrupt::Framing));
            }
        }
    }
}

/// Undo stuffing (whatever follows 0x81 is un-keyed); `None` if the body ends in 0x81.
fn unstuff(body: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(body.len());
    let mut it = body.iter();
    while let Some(&b) = it.next() {
        if b == STUFF {
            out.push(*it.next()? ^ KEY);
        } else {
            out.push(b);
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|h| u8::from_str_radix(h, 16).unwrap())
            .collect()
    }

    fn decode_one(bytes: &[u8]) -> Packet {
        let mut d = Decoder::new();
        let mut got = vec![];
        d.push(bytes, |p| got.push(p));
        assert_eq!(got.len(), 1, "{got:?}");
        got.pop().unwrap().unwrap()
    }

    /// The test vectors of docs/STIMULATORS.md, byte for byte, and back.
    #[test]
    fn golden_frames_encode_and_decode() {
        let init40 = ChannelListInit {
            low_freq_factor: 0,
            active_channels: 1,
            low_freq_channels: 0,
            inter_pulse_code: 1,
            main_code: main_interval_code(40.0),
            execution: 0,
        };
        assert_eq!(init40.main_code, 48);
        let cases: Vec<(Packet, &str)> = vec![
            (
                Packet::new(0, cmd::WATCHDOG, vec![]),
                "F0 81 49 81 57 00 04 0F",
            ),
            (
                Packet::new(0, cmd::INIT_ACK, vec![0]),
                "F0 81 7F 81 56 00 02 00 0F",
            ),
            (
                Packet::new(2, cmd::INIT_CHANNEL_LIST_MODE, init40.data()),
                "F0 81 A4 81 5C 02 1E 00 01 00 01 00 30 00 0F",
            ),
            (
                Packet::new(
                    3,
                    cmd::START_CHANNEL_LIST_MODE,
                    start_data(&[ChannelPulse::single(250, 20)]),
                ),
                "F0 81 B0 81 53 03 20 00 00 FA 14 0F",
            ),
            (
                Packet::new(
                    4,
                    cmd::START_CHANNEL_LIST_MODE,
                    start_data(&[ChannelPulse::single(250, 0)]),
                ),
                "F0 81 03 81 53 04 20 00 00 FA 00 0F",
            ),
            (
                Packet::new(5, cmd::STOP_CHANNEL_LIST_MODE, vec![]),
                "F0 81 FA 81 57 05 22 0F",
            ),
            (
                Packet::new(0, cmd::INIT_CHANNEL_LIST_MODE, init40.data()),
                "F0 81 56 81 5C 00 1E 00 01 00 01 00 30 00 0F",
            ),
            (
                Packet::new(
                    1,
                    cmd::START_CHANNEL_LIST_MODE,
                    start_data(&[ChannelPulse::single(250, 20)]),
                ),
                "F0 81 E2 81 53 01 20 00 00 FA 14 0F",
            ),
            (
                Packet::new(
                    7,
                    cmd::START_CHANNEL_LIST_MODE,
                    start_data(&[ChannelPulse::single(240, 20)]),
                ),
                "F0 81 28 81 52 07 20 00 00 81 A5 14 0F",
            ),
            (
                Packet::new(15, cmd::WATCHDOG, vec![]),
                "F0 81 A7 81 56 81 5A 04 0F",
            ),
        ];
        for (p, want) in cases {
            assert_eq!(p.encode(), hex(want), "{p:?}");
            assert_eq!(decode_one(&hex(want)), p);
        }
        let d = ChannelListInit::parse(&init40.data()).unwrap();
        assert_eq!(d, init40);
        assert_eq!(d.main_interval_ms(), 25.0);
    }

    #[test]
    fn crc_check_value() {
        assert_eq!(crc8(b"123456789"), 0xF4);
    }

    #[test]
    fn corrupt_checksum_is_reported_with_number_and_command() {
        let mut f = Packet::new(9, cmd::START_CHANNEL_LIST_MODE, vec![0, 0, 100, 20]).encode();
        f[2] ^= 0x01;
        let mut d = Decoder::new();
        let mut got = vec![];
        d.push(&f, |p| got.push(p));
        assert_eq!(
            got,
            vec![Err(Corrupt::Checksum {
                number: Some(9),
                command: Some(cmd::START_CHANNEL_LIST_MODE)
            })]
        );
        // …and the decoder recovers on the next frame.
        got.clear();
        d.push(&Packet::new(1, cmd::WATCHDOG, vec![]).encode(), |p| {
            got.push(p)
        });
        assert_eq!(got, vec![Ok(Packet::new(1, cmd::WATCHDOG, vec![]))]);
    }

    #[test]
    fn second_start_byte_restarts_the_frame() {
        let good = Packet::new(4, cmd::STOP_CHANNEL_LIST_MODE, vec![]).encode();
        let mut bytes = vec![START, STUFF, 0x12, STUFF, 0x5C, 0x01];
        bytes.extend(&good);
        let mut d = Decoder::new();
        let mut got = vec![];
        d.push(&bytes, |p| got.push(p));
        assert_eq!(got.last(), Some(&Ok(Packet::new(4, 34, vec![]))));
    }

    #[test]
    fn crc_or_len_that_looks_like_a_special_byte_is_read_by_position() {
        // CRC 0xA5 → sent as F0; LEN 0x5A is impossible, so craft a CRC that stuffs to 0F.
        for n in 0..=255u8 {
            let p = Packet::new(n, cmd::WATCHDOG, vec![]);
            assert_eq!(decode_one(&p.encode()), p, "packet {n}");
        }
    }
}
