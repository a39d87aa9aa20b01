//! FSP/1 framing written from docs/PROTOCOL.md alone — CRC-16/CCITT-FALSE, COBS and the
//! 0x00 delimiter — for the tests that talk to a board without the crate's codec (the
//! reference firmware in simavr, the clean-room board), so a misreading of the
//! protocol shared by the crate's host and emulator cannot pass them unseen.

/// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR), bitwise.
pub fn crc16(bytes: &[u8]) -> u16 {
    crc16_1021(0xFFFF, bytes)
}

/// CRC-16 with poly 0x1021 from `init`, MSB first, no reflection, no final XOR, bitwise
/// (written out; ScienceMode 4 uses it from 0).
pub fn crc16_1021(init: u16, bytes: &[u8]) -> u16 {
    let mut r: u16 = init;
    for &b in bytes {
        for bit in (0..8).rev() {
            let top = (r >> 15) & 1;
            let inb = ((b >> bit) & 1) as u16;
            r <<= 1;
            if top ^ inb == 1 {
                r ^= 0x1021;
            }
        }
    }
    r
}

/// COBS without the delimiter.
pub fn cobs_encode(data: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8];
    let mut code_at = 0;
    let mut run = 1u8;
    for &b in data {
        if b == 0 {
            out[code_at] = run;
            code_at = out.len();
            out.push(0);
            run = 1;
        } else {
            out.push(b);
            run += 1;
            if run == 0xFF {
                out[code_at] = run;
                code_at = out.len();
                out.push(0);
                run = 1;
            }
        }
    }
    out[code_at] = run;
    out
}

/// The bytes of one COBS frame (delimiter removed); `None` when malformed.
pub fn cobs_decode(enc: &[u8]) -> Option<Vec<u8>> {
    let mut out = vec![];
    let mut i = 0;
    while i < enc.len() {
        let code = enc[i] as usize;
        if code == 0 || i + code > enc.len() {
            return None;
        }
        out.extend_from_slice(&enc[i + 1..i + code]);
        i += code;
        if code < 0xFF && i < enc.len() {
            out.push(0);
        }
    }
    Some(out)
}

/// A whole wire frame: COBS(type, seq, body, CRC-16 LE) followed by 0x00.
pub fn frame(kind: u8, seq: u8, body: &[u8]) -> Vec<u8> {
    let mut d = vec![kind, seq];
    d.extend_from_slice(body);
    let c = crc16(&d);
    d.extend(c.to_le_bytes());
    let mut out = cobs_encode(&d);
    out.push(0);
    out
}
