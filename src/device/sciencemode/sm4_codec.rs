//! ScienceMode 4 (RehaMove3, P24) framing and the mid-level commands, see
//! docs/STIMULATORS.md.
//!
//! Frame: `F0 | 81 len_hi^55 | 81 len_lo^55 | 81 crc_hi^55 | 81 crc_lo^55 | header(2) |
//! payload | 0F`; `len` is the whole stuffed frame, the CRC-16/XMODEM covers the stuffed
//! header and payload. The header packs a 6-bit packet number and a 10-bit command.
//! The decoder reads by position and never panics on any input.

pub const START: u8 = 0xF0;
pub const STOP: u8 = 0x0F;
pub const STUFF: u8 = 0x81;
pub const KEY: u8 = 0x55;
/// Longest frame the decoder accepts (the largest mid-level update is < 600 bytes).
pub const MAX_FRAME: usize = 1024;

pub mod cmd {
    pub const ML_INIT: u16 = 30;
    pub const ML_INIT_ACK: u16 = 31;
    pub const ML_UPDATE: u16 = 32;
    pub const ML_UPDATE_ACK: u16 = 33;
    pub const ML_STOP: u16 = 34;
    pub const ML_STOP_ACK: u16 = 35;
    pub const ML_GET_CURRENT_DATA: u16 = 36;
    pub const ML_GET_CURRENT_DATA_ACK: u16 = 37;
    pub const LL_STOP: u16 = 4;
    pub const LL_STOP_ACK: u16 = 5;
    pub const GET_VERSION_MAIN: u16 = 50;
    pub const GET_VERSION_MAIN_ACK: u16 = 51;
    pub const GET_DEVICE_ID: u16 = 52;
    pub const GET_DEVICE_ID_ACK: u16 = 53;
    pub const RESET: u16 = 58;
    pub const RESET_ACK: u16 = 59;
    pub const GET_STIM_STATUS: u16 = 62;
    pub const GET_STIM_STATUS_ACK: u16 = 63;
    /// Sent by the device on an error not tied to one command.
    pub const GENERAL_ERROR: u16 = 66;
    /// Sent by the device (packet number echoed) for a command number it does not know.
    pub const UNKNOWN_COMMAND: u16 = 67;
    pub const GET_EXTENDED_VERSION: u16 = 68;
    pub const GET_EXTENDED_VERSION_ACK: u16 = 69;
}

/// Ack result codes (first payload byte).
pub mod result {
    pub const OK: u8 = 0;
    pub const TRANSFER: u8 = 1;
    pub const PARAMETER: u8 = 2;
    pub const PROTOCOL_VERSION: u8 = 3;
    pub const STIM_TIMEOUT: u8 = 4;
    pub const NOT_INITIALISED: u8 = 7;
    pub const HIGH_VOLTAGE: u8 = 8;
    pub const ELECTRODE: u8 = 10;
    pub const INVALID_COMMAND: u8 = 11;
    pub const PULSE_TIMEOUT: u8 = 16;
    pub const BUSY: u8 = 21;
    pub const PULSE_LOW_CURRENT: u8 = 28;
}

/// Ml_Get_Current_Data selection for the channel states.
pub const SELECT_CHANNEL_STATES: u8 = 4;

pub fn result_reason(code: u8) -> String {
    match code {
        result::OK => "ok".into(),
        result::TRANSFER => "transfer error".into(),
        result::PARAMETER => "parameter error".into(),
        result::PROTOCOL_VERSION => "protocol version not supported".into(),
        result::STIM_TIMEOUT => "internal stimulation timeout".into(),
        result::NOT_INITIALISED => "mid level not initialised".into(),
        result::HIGH_VOLTAGE => "high-voltage error".into(),
        result::ELECTRODE => "electrode error (electrode fallen off)".into(),
        result::INVALID_COMMAND => "invalid command".into(),
        result::BUSY => "busy".into(),
        result::PULSE_TIMEOUT => "pulse timeout (period cannot be achieved)".into(),
        result::PULSE_LOW_CURRENT => "pulse low current (current cannot be reached)".into(),
        c => format!("result code {c}"),
    }
}

/// One channel's state in Ml_Get_Current_Data_Ack.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChannelState {
    Ok,
    ElectrodeError,
    TimeoutError,
    LowCurrentError,
    Unknown(u8),
}

impl ChannelState {
    pub fn from_nibble(n: u8) -> Self {
        match n & 0x0F {
            0 => ChannelState::Ok,
            1 => ChannelState::ElectrodeError,
            2 => ChannelState::TimeoutError,
            3 => ChannelState::LowCurrentError,
            x => ChannelState::Unknown(x),
        }
    }
    pub fn nibble(self) -> u8 {
        match self {
            ChannelState::Ok => 0,
            ChannelState::ElectrodeError => 1,
            ChannelState::TimeoutError => 2,
            ChannelState::LowCurrentError => 3,
            ChannelState::Unknown(x) => x & 0x0F,
        }
    }
    pub fn reason(self) -> String {
        match self {
            ChannelState::Ok => "ok".into(),
            ChannelState::ElectrodeError => "electrode error (the electrode has fallen off)".into(),
            ChannelState::TimeoutError => "timeout error (the period cannot be achieved)".into(),
            ChannelState::LowCurrentError => {
                "low-current error (the current cannot be reached)".into()
            }
            ChannelState::Unknown(x) => format!("unknown channel state {x}"),
        }
    }
}

/// CRC-16/XMODEM (poly 0x1021, init 0, no reflection, no final XOR).
const CRC16: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_XMODEM);

/// The frame's CRC-16/XMODEM.
pub fn crc16(bytes: &[u8]) -> u16 {
    CRC16.checksum(bytes)
}

fn stuff_into(bytes: &[u8], out: &mut Vec<u8>) {
    for &b in bytes {
        if b == START || b == STOP || b == STUFF {
            out.push(STUFF);
            out.push(b ^ KEY);
        } else {
            out.push(b);
        }
    }
}

/// One packet: 6-bit number, 10-bit command, unstuffed payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    pub number: u8,
    pub command: u16,
    pub payload: Vec<u8>,
}

impl Packet {
    pub fn new(number: u8, command: u16, payload: Vec<u8>) -> Self {
        Self {
            number: number & 0x3F,
            command: command & 0x3FF,
            payload,
        }
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut body = Vec::with_capacity(self.payload.len() + 4);
        let header = [
            (self.number << 2) | ((self.command >> 8) & 3) as u8,
            self.command as u8,
        ];
        stuff_into(&header, &mut body);
        stuff_into(&self.payload, &mut body);
        let len = (body.len() + 10) as u16;
        let crc = crc16(&body);
        let mut out = Vec::with_capacity(len as usize);
        out.push(START);
        for b in [(len >> 8) as u8, len as u8, (crc >> 8) as u8, crc as u8] {
            out.push(STUFF);
            out.push(b ^ KEY);
        }
        out.extend(&body);
        out.push(STOP);
        out
    }

    pub fn result(&self) -> Option<u8> {
        self.payload.first().copied()
    }
}

/// One point of a mid-level waveform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// 0–4095 µs (below 10 is sent as 10).
    pub time_us: u16,
    /// −150…+150 mA in 0.5 mA steps.
    pub current_ma: f64,
    pub interpolation: u8,
}

impl Point {
    pub fn new(time_us: u16, current_ma: f64) -> Self {
        Self {
            time_us,
            current_ma,
            interpolation: 0,
        }
    }

    pub fn bytes(&self) -> [u8; 4] {
        let t = self.time_us.clamp(10, 4095);
        let c = (2.0 * self.current_ma.clamp(-150.0, 150.0) + 300.0).round() as u16;
        [
            (t >> 4) as u8,
            (((t << 4) & 0xF0) as u8) | ((c >> 6) & 0x0F) as u8,
            ((c << 2) & 0xFC) as u8,
            (self.interpolation << 5) & 0x60,
        ]
    }

    pub fn parse(b: &[u8]) -> Self {
        let t = ((b[0] as u16) << 4) | (b[1] as u16 >> 4);
        let c = (((b[1] & 0x0F) as u16) << 6) | (b[2] as u16 >> 2);
        Self {
            time_us: t,
            current_ma: (c as f64 - 300.0) / 2.0,
            interpolation: (b[3] >> 5) & 3,
        }
    }
}

/// The pulse of one channel in Ml_Update.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelConfig {
    pub ramp: u8,
    /// Pulse period (ms, 0.5 ms steps).
    pub period_ms: f64,
    pub points: Vec<Point>,
}

impl ChannelConfig {
    /// A charge-balanced biphasic pulse: +I for `width_us`, `gap_us` at 0 (none if 0),
    /// −I for `width_us`.
    pub fn biphasic(current_ma: f64, width_us: u16, gap_us: u16, period_ms: f64) -> Self {
        let mut points = vec![Point::new(width_us, current_ma)];
        if gap_us > 0 {
            points.push(Point::new(gap_us, 0.0));
        }
        points.push(Point::new(width_us, -current_ma));
        Self {
            ramp: 0,
            period_ms,
            points,
        }
    }

    /// Net charge of the pulse (µs·mA); zero for a balanced pulse.
    pub fn net_charge(&self) -> f64 {
        self.points
            .iter()
            .map(|p| p.time_us.clamp(10, 4095) as f64 * p.current_ma)
            .sum()
    }
}

/// Ml_Update payload: enable bitmask (bit i = channel i), then per enabled channel in
/// increasing order its header and points.
pub fn ml_update_payload(channels: &[(u8, ChannelConfig)]) -> Vec<u8> {
    let mut sorted: Vec<&(u8, ChannelConfig)> = channels.iter().filter(|c| c.0 < 8).collect();
    sorted.sort_by_key(|c| c.0);
    let mask = sorted.iter().fold(0u8, |m, c| m | (1 << c.0));
    let mut out = vec![mask];
    for (_, c) in sorted {
        let n = c.points.len().clamp(1, 16);
        let p = ((c.period_ms * 2.0).round() as u32).clamp(1, 32766);
        out.push((((n - 1) as u8) << 4) | (c.ramp & 0x0F));
        out.push(((p << 1) >> 8) as u8);
        out.push(((p << 1) & 0xFE) as u8);
        for pt in c.points.iter().take(n) {
            out.extend(pt.bytes());
        }
    }
    out
}

pub fn parse_ml_update(payload: &[u8]) -> Option<Vec<(u8, ChannelConfig)>> {
    let (&mask, mut rest) = payload.split_first()?;
    let mut out = vec![];
    for ch in 0..8u8 {
        if mask & (1 << ch) == 0 {
            continue;
        }
        if rest.len() < 3 {
            return None;
        }
        let n = (rest[0] >> 4) as usize + 1;
        let ramp = rest[0] & 0x0F;
        let p = ((((rest[1] as u32) << 8) | rest[2] as u32) >> 1) as f64;
        rest = &rest[3..];
        if rest.len() < 4 * n {
            return None;
        }
        let points = rest[..4 * n].chunks_exact(4).map(Point::parse).collect();
        rest = &rest[4 * n..];
        out.push((
            ch,
            ChannelConfig {
                ramp,
                period_ms: p / 2.0,
                points,
            },
        ));
    }
    rest.is_empty().then_some(out)
}

/// The channel-state reply of Ml_Get_Current_Data (selection 4).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelStates {
    pub result: u8,
    /// Bit i = channel i running.
    pub running: u8,
    pub states: [ChannelState; 8],
}

impl ChannelStates {
    pub fn payload(&self) -> Vec<u8> {
        let mut out = vec![self.result, SELECT_CHANNEL_STATES, self.running];
        for k in 0..4 {
            out.push(self.states[2 * k].nibble() | (self.states[2 * k + 1].nibble() << 4));
        }
        out
    }

    pub fn parse(p: &[u8]) -> Option<Self> {
        if p.len() < 7 || p[1] != SELECT_CHANNEL_STATES {
            return None;
        }
        let mut states = [ChannelState::Ok; 8];
        for k in 0..4 {
            states[2 * k] = ChannelState::from_nibble(p[3 + k]);
            states[2 * k + 1] = ChannelState::from_nibble(p[3 + k] >> 4);
        }
        Some(Self {
            result: p[0],
            running: p[2],
            states,
        })
    }
}

/// Why a frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Corrupt {
    Checksum { number: u8, command: u16 },
    Framing,
}

/// Streaming decoder (both directions).
#[derive(Debug, Clone, Default)]
pub struct Decoder {
    /// Bytes of the current frame from the start byte on (stuffed, as received).
    buf: Vec<u8>,
    want: usize,
    corrupt: u64,
    packets: u64,
}

impl Decoder {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn corrupt_frames(&self) -> u64 {
        self.corrupt
    }

    pub fn packets(&self) -> u64 {
        self.packets
    }

    pub fn push(&mut self, bytes: &[u8], mut f: impl FnMut(Result<Packet, Corrupt>)) {
        for &b in bytes {
            self.step(b, &mut f);
        }
    }

    fn fail(&mut self, f: &mut impl FnMut(Result<Packet, Corrupt>), restart: bool) {
        self.corrupt += 1;
        self.buf.clear();
        self.want = 0;
        if restart {
            self.buf.push(START);
        }
        f(Err(Corrupt::Framing));
    }

    fn step(&mut self, b: u8, f: &mut impl FnMut(Result<Packet, Corrupt>)) {
        let i = self.buf.len();
        match i {
            0 => {
                if b == START {
                    self.buf.push(b);
                }
            }
            // Escape positions of the four stuffed length / CRC bytes.
            1 | 3 | 5 | 7 => {
                if b == STUFF {
                    self.buf.push(b);
                } else {
                    self.fail(f, b == START);
                }
            }
            2 | 4 | 6 | 8 => {
                self.buf.push(b ^ KEY);
                if i == 4 {
                    let len = ((self.buf[2] as usize) << 8) | self.buf[4] as usize;
                    if !(12..=MAX_FRAME).contains(&len) {
                        self.fail(f, false);
                        return;
                    }
                    self.want = len;
                }
            }
            _ => {
                if i + 1 == self.want {
                    if b == STOP {
                        self.finish(f);
                    } else {
                        self.fail(f, b == START);
                    }
                } else if b == START {
                    self.fail(f, true);
                } else {
                    self.buf.push(b);
                }
            }
        }
    }

    fn finish(&mut self, f: &mut impl FnMut(Result<Packet, Corrupt>)) {
        let crc = ((self.buf[6] as u16) << 8) | self.buf[8] as u16;
        let body = &self.buf[9..];
        let ok = crc16(body) == crc;
        let raw = unstuff(body);
        self.buf.clear();
        self.want = 0;
        match raw {
            Some(raw) if raw.len() >= 2 => {
                let number = raw[0] >> 2;
                let command = (((raw[0] & 3) as u16) << 8) | raw[1] as u16;
                if ok {
                    self.packets += 1;
                    f(Ok(Packet::new(number, command, raw[2..].to_vec())));
                } else {
                    self.corrupt += 1;
                    f(Err(Corrupt::Checksum { number, command }));
                }
            }
            _ => {
                self.corrupt += 1;
                f(Err(Corrupt::Framing));
            }
        }
    }
}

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

    #[test]
    fn crc_check_value() {
        // The catalogue's check value of CRC-16/XMODEM.
        assert_eq!(crc16(b"123456789"), 0x31C3);
    }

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
        let three = ChannelConfig::biphasic(20.0, 250, 100, 25.0);
        let two = ChannelConfig::biphasic(20.0, 250, 0, 25.0);
        let cases = vec![
            (
                Packet::new(0, cmd::ML_INIT, vec![1]),
                "F0 81 55 81 58 81 65 81 08 00 1E 01 0F",
            ),
            (
                Packet::new(1, cmd::ML_UPDATE, ml_update_payload(&[(0, three.clone())])),
                "F0 81 55 81 4B 81 9F 81 6F 04 20 01 20 00 64 81 5A A5 50 00 06 44 B0 00 81 5A A4 10 00 0F",
            ),
            (
                Packet::new(2, cmd::ML_UPDATE, ml_update_payload(&[(0, two.clone())])),
                "F0 81 55 81 4F 81 B0 81 C9 08 20 01 10 00 64 81 5A A5 50 00 81 5A A4 10 00 0F",
            ),
            (
                Packet::new(3, cmd::ML_GET_CURRENT_DATA, vec![SELECT_CHANNEL_STATES]),
                "F0 81 55 81 58 81 AA 81 92 0C 24 04 0F",
            ),
            (
                Packet::new(4, cmd::ML_STOP, vec![]),
                "F0 81 55 81 59 81 52 81 06 10 22 0F",
            ),
        ];
        for (p, want) in cases {
            assert_eq!(p.encode(), hex(want), "{p:?}");
            assert_eq!(decode_one(&hex(want)), p);
        }
        let back = parse_ml_update(&ml_update_payload(&[(0, three.clone())])).unwrap();
        assert_eq!(back, vec![(0, three.clone())]);
        assert_eq!(three.net_charge(), 0.0);
    }

    /// The general layer's golden frames of docs/STIMULATORS.md (as science_mode_4's
    /// encoder builds them), byte for byte, and back.
    #[test]
    fn general_layer_golden_frames() {
        use super::super::sm4_general::{
            ExtendedVersion, HighVoltage, StimStatus, StimStatusReply, Version, device_id_payload,
        };
        let version = ExtendedVersion {
            result: 0,
            firmware: Version::new(1, 2, 3),
            sciencemode: Version::new(4, 0, 1),
            hash: 0x1234_ABCD,
            hash_type: 1,
            hash_valid: true,
        };
        let status = StimStatusReply {
            result: 0,
            status: StimStatus::MidLevelRunning,
            high_voltage: HighVoltage::V150,
        };
        let cases = vec![
            (
                Packet::new(1, cmd::GET_DEVICE_ID, vec![]),
                "F0 81 55 81 59 81 EF 81 46 04 34 0F",
            ),
            (
                Packet::new(2, cmd::GET_EXTENDED_VERSION, vec![]),
                "F0 81 55 81 59 81 D4 81 BC 08 44 0F",
            ),
            (
                Packet::new(3, cmd::GET_STIM_STATUS, vec![]),
                "F0 81 55 81 59 81 C7 81 A5 0C 3E 0F",
            ),
            (
                Packet::new(4, cmd::RESET, vec![]),
                "F0 81 55 81 59 81 C1 81 3F 10 3A 0F",
            ),
            (
                Packet::new(
                    1,
                    cmd::GET_DEVICE_ID_ACK,
                    device_id_payload(0, "FESILC-EMU"),
                ),
                "F0 81 55 81 42 81 CC 81 34 04 35 00 46 45 53 49 4C 43 2D 45 4D 55 0F",
            ),
            (
                Packet::new(2, cmd::GET_EXTENDED_VERSION_ACK, version.payload()),
                "F0 81 55 81 4C 81 4E 81 1F 08 45 00 01 02 03 04 00 01 12 34 AB CD 01 01 0F",
            ),
            (
                Packet::new(3, cmd::GET_STIM_STATUS_ACK, status.payload()),
                "F0 81 55 81 5A 81 13 81 EC 0C 3F 00 03 06 0F",
            ),
            (
                Packet::new(4, cmd::RESET_ACK, vec![result::OK]),
                "F0 81 55 81 58 81 CF 81 59 10 3B 00 0F",
            ),
            (
                Packet::new(5, cmd::UNKNOWN_COMMAND, vec![result::INVALID_COMMAND]),
                "F0 81 55 81 58 81 23 81 02 14 43 0B 0F",
            ),
            (
                Packet::new(6, cmd::GENERAL_ERROR, vec![result::TRANSFER]),
                "F0 81 55 81 58 81 C4 81 18 18 42 01 0F",
            ),
        ];
        for (p, want) in cases {
            assert_eq!(p.encode(), hex(want), "{p:?}");
            assert_eq!(decode_one(&hex(want)), p);
        }
    }

    #[test]
    fn channel_states_round_trip() {
        let mut states = [ChannelState::Ok; 8];
        states[0] = ChannelState::ElectrodeError;
        states[3] = ChannelState::LowCurrentError;
        let s = ChannelStates {
            result: 0,
            running: 0b10,
            states,
        };
        assert_eq!(ChannelStates::parse(&s.payload()), Some(s));
    }

    #[test]
    fn every_packet_number_and_a_bad_crc() {
        for n in 0..64 {
            let p = Packet::new(n, cmd::ML_STOP, vec![]);
            assert_eq!(decode_one(&p.encode()), p);
        }
        let mut f = Packet::new(5, cmd::ML_UPDATE, vec![1, 2, 3]).encode();
        let last = f.len() - 2;
        f[last] ^= 0x40;
        let mut d = Decoder::new();
        let mut got = vec![];
        d.push(&f, |p| got.push(p));
        assert_eq!(
            got,
            vec![Err(Corrupt::Checksum {
                number: 5,
                command: cmd::ML_UPDATE
            })]
        );
    }
}
