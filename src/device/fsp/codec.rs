//! The FSP/1 codec (docs/PROTOCOL.md): typed frames, the wire encoding and a streaming
//! decoder.
//!
//! Wire format: each frame is `type:u8, seq:u8, body…, crc:u16` (CRC-16/CCITT-FALSE over
//! type, seq and body, little-endian), COBS-encoded and terminated by one 0x00 byte.
//! All integers are little-endian.
//!
//! The decoder ([`FrameDecoder`]) accepts arbitrary byte chunks, returns whole frames,
//! drops and counts corrupt ones (bad COBS, bad CRC, unknown type, wrong body length,
//! oversize) and never panics. Its buffer is bounded by [`MAX_ENCODED_LEN`].

use crc::{CRC_16_IBM_3740, Crc};

/// Protocol version this host and the emulator speak.
pub const PROTOCOL_VERSION: u8 = 1;
/// Largest decoded frame (type + seq + body + crc) accepted, in bytes.
pub const MAX_FRAME_LEN: usize = 64;
/// Largest COBS-encoded frame (without the delimiter) the decoder buffers.
pub const MAX_ENCODED_LEN: usize = MAX_FRAME_LEN + MAX_FRAME_LEN / 254 + 2;
/// Most channels a SET / ACK may carry.
pub const MAX_CHANNELS: usize = 16;

/// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR).
pub const CRC16: Crc<u16> = Crc::<u16>::new(&CRC_16_IBM_3740);

/// Frame type codes.
pub mod ty {
    pub const HELLO: u8 = 0x01;
    pub const ARM: u8 = 0x02;
    pub const SET: u8 = 0x03;
    pub const STOP: u8 = 0x04;
    pub const PING: u8 = 0x05;
    pub const INFO: u8 = 0x81;
    pub const ACK: u8 = 0x82;
    pub const FAULT: u8 = 0x83;
    pub const ANGLE: u8 = 0x84;
}

/// FAULT codes.
pub mod fault_code {
    pub const WATCHDOG: u8 = 1;
    pub const BAD_FRAMES: u8 = 2;
    pub const STOP_BUTTON: u8 = 3;
    pub const OVER_LIMIT: u8 = 4;
}

/// ACK state codes.
pub mod state_code {
    pub const IDLE: u8 = 0;
    pub const ARMED: u8 = 1;
    pub const FAULTED: u8 = 2;
}

/// A frame's payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Msg {
    // host → device
    Hello {
        proto: u8,
    },
    Arm {
        max_pw_us: u16,
        watchdog_ms: u16,
    },
    /// One pulse width per channel.
    Set {
        pw_us: Vec<u16>,
    },
    Stop,
    Ping,
    // device → host
    Info {
        proto: u8,
        n_channels: u8,
        hard_max_pw_us: u16,
        pulse_hz: u8,
        firmware: String,
    },
    Ack {
        seq_acked: u8,
        /// 0 idle, 1 armed, 2 stopped-by-fault ([`state_code`]).
        state: u8,
        applied_pw_us: Vec<u16>,
    },
    Fault {
        /// [`fault_code`]; unknown codes are passed through.
        code: u8,
        detail: u16,
    },
    Angle {
        t_ms: u32,
        angle_cdeg: i16,
    },
}

impl Msg {
    pub fn type_code(&self) -> u8 {
        match self {
            Msg::Hello { .. } => ty::HELLO,
            Msg::Arm { .. } => ty::ARM,
            Msg::Set { .. } => ty::SET,
            Msg::Stop => ty::STOP,
            Msg::Ping => ty::PING,
            Msg::Info { .. } => ty::INFO,
            Msg::Ack { .. } => ty::ACK,
            Msg::Fault { .. } => ty::FAULT,
            Msg::Angle { .. } => ty::ANGLE,
        }
    }

    /// True for frames the host sends (types 0x01–0x05).
    pub fn is_host_to_device(&self) -> bool {
        self.type_code() < 0x80
    }
}

/// One FSP/1 frame: sequence number and payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub seq: u8,
    pub msg: Msg,
}

impl Frame {
    pub fn new(seq: u8, msg: Msg) -> Self {
        Self { seq, msg }
    }

    /// The decoded (pre-COBS) bytes: type, seq, body, crc (LE).
    pub fn to_raw(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(16);
        b.push(self.msg.type_code());
        b.push(self.seq);
        match &self.msg {
            Msg::Hello { proto } => b.push(*proto),
            Msg::Arm {
                max_pw_us,
                watchdog_ms,
            } => {
                b.extend_from_slice(&max_pw_us.to_le_bytes());
                b.extend_from_slice(&watchdog_ms.to_le_bytes());
            }
            Msg::Set { pw_us } => {
                for p in pw_us.iter().take(MAX_CHANNELS) {
                    b.extend_from_slice(&p.to_le_bytes());
                }
            }
            Msg::Stop | Msg::Ping => {}
            Msg::Info {
                proto,
                n_channels,
                hard_max_pw_us,
                pulse_hz,
                firmware,
            } => {
                b.push(*proto);
                b.push(*n_channels);
                b.extend_from_slice(&hard_max_pw_us.to_le_bytes());
                b.push(*pulse_hz);
                // Truncate on a char boundary so the frame stays within MAX_FRAME_LEN.
                let room = MAX_FRAME_LEN - 2 - 5 - 2;
                let mut end = firmware.len().min(room);
                while !firmware.is_char_boundary(end) {
                    end -= 1;
                }
                b.extend_from_slice(&firmware.as_bytes()[..end]);
            }
            Msg::Ack {
                seq_acked,
                state,
                applied_pw_us,
            } => {
                b.push(*seq_acked);
                b.push(*state);
                for p in applied_pw_us.iter().take(MAX_CHANNELS) {
                    b.extend_from_slice(&p.to_le_bytes());
                }
            }
            Msg::Fault { code, detail } => {
                b.push(*code);
                b.extend_from_slice(&detail.to_le_bytes());
            }
            Msg::Angle { t_ms, angle_cdeg } => {
                b.extend_from_slice(&t_ms.to_le_bytes());
                b.extend_from_slice(&angle_cdeg.to_le_bytes());
            }
        }
        let crc = CRC16.checksum(&b);
        b.extend_from_slice(&crc.to_le_bytes());
        b
    }

    /// Bytes on the wire: COBS-encoded, with the trailing 0x00 delimiter.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = cobs::encode_vec(&self.to_raw());
        out.push(0x00);
        out
    }

    /// Parse decoded (pre-COBS) bytes, checking the CRC and the body length.
    pub fn from_raw(raw: &[u8]) -> Result<Frame, FrameError> {
        if raw.len() < 4 {
            return Err(FrameError::TooShort);
        }
        if raw.len() > MAX_FRAME_LEN {
            return Err(FrameError::TooLong);
        }
        let (data, crc_bytes) = raw.split_at(raw.len() - 2);
        let want = u16::from_le_bytes([crc_bytes[0], crc_bytes[1]]);
        if CRC16.checksum(data) != want {
            return Err(FrameError::Crc);
        }
        let t = data[0];
        let seq = data[1];
        let body = &data[2..];
        let u16_at = |i: usize| u16::from_le_bytes([body[i], body[i + 1]]);
        let len_is = |n: usize| {
            if body.len() == n {
                Ok(())
            } else {
                Err(FrameError::BodyLength(t))
            }
        };
        let u16_list = |b: &[u8]| -> Result<Vec<u16>, FrameError> {
            if b.is_empty() || !b.len().is_multiple_of(2) || b.len() / 2 > MAX_CHANNELS {
                return Err(FrameError::BodyLength(t));
            }
            Ok(b.chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect())
        };
        let msg = match t {
            ty::HELLO => {
                len_is(1)?;
                Msg::Hello { proto: body[0] }
            }
            ty::ARM => {
                len_is(4)?;
                Msg::Arm {
                    max_pw_us: u16_at(0),
                    watchdog_ms: u16_at(2),
                }
            }
            ty::SET => Msg::Set {
                pw_us: u16_list(body)?,
            },
            ty::STOP => {
                len_is(0)?;
                Msg::Stop
            }
            ty::PING => {
                len_is(0)?;
                Msg::Ping
            }
            ty::INFO => {
                if body.len() < 5 {
                    return Err(FrameError::BodyLength(t));
                }
                let firmware = std::str::from_utf8(&body[5..])
                    .map_err(|_| FrameError::BadUtf8)?
                    .to_string();
                Msg::Info {
                    proto: body[0],
                    n_channels: body[1],
                    hard_max_pw_us: u16_at(2),
                    pulse_hz: body[4],
                    firmware,
                }
            }
            ty::ACK => {
                if body.len() < 2 {
                    return Err(FrameError::BodyLength(t));
                }
                Msg::Ack {
                    seq_acked: body[0],
                    state: body[1],
                    applied_pw_us: u16_list(&body[2..])?,
                }
            }
            ty::FAULT => {
                len_is(3)?;
                Msg::Fault {
                    code: body[0],
                    detail: u16_at(1),
                }
            }
            ty::ANGLE => {
                len_is(6)?;
                Msg::Angle {
                    t_ms: u32::from_le_bytes([body[0], body[1], body[2], body[3]]),
                    angle_cdeg: i16::from_le_bytes([body[4], body[5]]),
                }
            }
            other => return Err(FrameError::UnknownType(other)),
        };
        Ok(Frame { seq, msg })
    }

    /// Decode one wire frame (COBS bytes, with or without the trailing 0x00).
    pub fn decode(wire: &[u8]) -> Result<Frame, FrameError> {
        let wire = wire.strip_suffix(&[0u8]).unwrap_or(wire);
        if wire.contains(&0) {
            return Err(FrameError::Cobs);
        }
        if wire.len() > MAX_ENCODED_LEN {
            return Err(FrameError::TooLong);
        }
        let raw = cobs::decode_vec(wire).map_err(|_| FrameError::Cobs)?;
        Frame::from_raw(&raw)
    }
}

/// Why a frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("bad COBS encoding")]
    Cobs,
    #[error("frame too short")]
    TooShort,
    #[error("frame too long")]
    TooLong,
    #[error("CRC mismatch")]
    Crc,
    #[error("unknown frame type 0x{0:02X}")]
    UnknownType(u8),
    #[error("wrong body length for frame type 0x{0:02X}")]
    BodyLength(u8),
    #[error("firmware version is not UTF-8")]
    BadUtf8,
}

/// Counters kept by a [`FrameDecoder`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct DecoderStats {
    /// Frames decoded and accepted.
    pub frames: u64,
    /// Frames dropped (every reason below).
    pub bad_frames: u64,
    pub bad_cobs: u64,
    pub bad_crc: u64,
    /// Unknown type, wrong body length, bad UTF-8, too short.
    pub bad_content: u64,
    /// Longer than [`MAX_ENCODED_LEN`] before a delimiter.
    pub oversize: u64,
    /// Frames of the wrong direction (e.g. a SET arriving at the host).
    pub wrong_direction: u64,
}

/// Which frames a decoder accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Accept {
    /// Device → host frames only (INFO, ACK, FAULT, ANGLE): the host's decoder.
    FromDevice,
    /// Host → device frames only (HELLO, ARM, SET, STOP, PING): the board's decoder.
    FromHost,
    Any,
}

/// Streaming FSP/1 decoder: feed arbitrary chunks, get whole frames.
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    overflow: bool,
    accept: Accept,
    stats: DecoderStats,
    last_error: Option<FrameError>,
}

impl FrameDecoder {
    pub fn new(accept: Accept) -> Self {
        Self {
            buf: Vec::with_capacity(MAX_ENCODED_LEN),
            overflow: false,
            accept,
            stats: DecoderStats::default(),
            last_error: None,
        }
    }

    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Why the last dropped frame was dropped.
    pub fn last_error(&self) -> Option<FrameError> {
        self.last_error
    }

    /// Bytes buffered waiting for a delimiter.
    pub fn pending_len(&self) -> usize {
        self.buf.len()
    }

    /// Feed bytes; call `on_frame` for every good frame, in order.
    pub fn push_with(&mut self, bytes: &[u8], mut on_frame: impl FnMut(Frame)) {
        for &b in bytes {
            if b != 0 {
                if self.overflow {
                    continue;
                }
                if self.buf.len() >= MAX_ENCODED_LEN {
                    self.overflow = true;
                    self.buf.clear();
                    continue;
                }
                self.buf.push(b);
                continue;
            }
            // Delimiter.
            if self.overflow {
                self.overflow = false;
                self.drop_frame(FrameError::TooLong);
                continue;
            }
            if self.buf.is_empty() {
                // Idle delimiters (resynchronisation) are not frames.
                continue;
            }
            let result = Frame::decode(&self.buf);
            self.buf.clear();
            match result {
                Ok(frame) => {
                    let ok = match self.accept {
                        Accept::Any => true,
                        Accept::FromHost => frame.msg.is_host_to_device(),
                        Accept::FromDevice => !frame.msg.is_host_to_device(),
                    };
                    if ok {
                        self.stats.frames += 1;
                        on_frame(frame);
                    } else {
                        self.stats.wrong_direction += 1;
                        self.drop_frame(FrameError::UnknownType(frame.msg.type_code()));
                    }
                }
                Err(e) => self.drop_frame(e),
            }
        }
    }

    /// Feed bytes; return the good frames they completed.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Frame> {
        let mut out = Vec::new();
        self.push_with(bytes, |f| out.push(f));
        out
    }

    fn drop_frame(&mut self, e: FrameError) {
        self.stats.bad_frames += 1;
        match e {
            FrameError::Cobs => self.stats.bad_cobs += 1,
            FrameError::Crc => self.stats.bad_crc += 1,
            FrameError::TooLong => self.stats.oversize += 1,
            FrameError::TooShort
            | FrameError::UnknownType(_)
            | FrameError::BodyLength(_)
            | FrameError::BadUtf8 => self.stats.bad_content += 1,
        }
        self.last_error = Some(e);
    }
}

/// The golden frames of docs/PROTOCOL.md: (name, frame, wire bytes).
pub fn golden_frames() -> Vec<(&'static str, Frame, Vec<u8>)> {
    let f = Frame::new;
    vec![
        (
            "HELLO seq 0, proto 1",
            f(0, Msg::Hello { proto: 1 }),
            vec![0x02, 0x01, 0x04, 0x01, 0x8D, 0xEB, 0x00],
        ),
        (
            "ARM seq 1, max 400 us, watchdog 100 ms",
            f(
                1,
                Msg::Arm {
                    max_pw_us: 400,
                    watchdog_ms: 100,
                },
            ),
            vec![0x06, 0x02, 0x01, 0x90, 0x01, 0x64, 0x03, 0x40, 0x19, 0x00],
        ),
        (
            "SET seq 2, 300 us",
            f(2, Msg::Set { pw_us: vec![300] }),
            vec![0x07, 0x03, 0x02, 0x2C, 0x01, 0xD6, 0x22, 0x00],
        ),
        (
            "STOP seq 3",
            f(3, Msg::Stop),
            vec![0x05, 0x04, 0x03, 0xA8, 0xE1, 0x00],
        ),
        (
            "PING seq 4",
            f(4, Msg::Ping),
            vec![0x05, 0x05, 0x04, 0x7E, 0xA2, 0x00],
        ),
        (
            "ACK seq 2, acked 2, armed, 300 us",
            f(
                2,
                Msg::Ack {
                    seq_acked: 2,
                    state: state_code::ARMED,
                    applied_pw_us: vec![300],
                },
            ),
            vec![0x09, 0x82, 0x02, 0x02, 0x01, 0x2C, 0x01, 0x01, 0x9C, 0x00],
        ),
        (
            "FAULT seq 9, watchdog, detail 100",
            f(
                9,
                Msg::Fault {
                    code: fault_code::WATCHDOG,
                    detail: 100,
                },
            ),
            vec![0x05, 0x83, 0x09, 0x01, 0x64, 0x03, 0xA7, 0xDE, 0x00],
        ),
        (
            "ANGLE seq 5, t 1000 ms, 12.34 deg",
            f(
                5,
                Msg::Angle {
                    t_ms: 1000,
                    angle_cdeg: 1234,
                },
            ),
            vec![
                0x05, 0x84, 0x05, 0xE8, 0x03, 0x01, 0x05, 0xD2, 0x04, 0x1C, 0xE1, 0x00,
            ],
        ),
        (
            "INFO seq 0, proto 1, 1 channel, 1000 us, 40 Hz, \"1.0\"",
            f(
                0,
                Msg::Info {
                    proto: 1,
                    n_channels: 1,
                    hard_max_pw_us: 1000,
                    pulse_hz: 40,
                    firmware: "1.0".into(),
                },
            ),
            vec![
                0x02, 0x81, 0x0B, 0x01, 0x01, 0xE8, 0x03, 0x28, 0x31, 0x2E, 0x30, 0xF0, 0xAE, 0x00,
            ],
        ),
    ]
}

#[cfg(test)]
#[path = "codec_tests.rs"]
mod tests;
