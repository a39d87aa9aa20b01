//! Golden frames (docs/PROTOCOL.md) both ways through a real pty pair, and a fuzz of the host's
//! and the board's decoders with random and mutated byte streams.
//!
//! Fuzz size: `FSP_FUZZ_STREAMS` (default 200 000 per decoder), e.g. a million per decoder:
//! `FSP_FUZZ_STREAMS=1000000 cargo test --release --test device fsp_golden::fuzz -- --nocapture`.

use std::io::{Read, Write};
use std::time::Duration;

use fes_ilc::device::emulator::{BoardState, EmulatorConfig, EmulatorCore};
use fes_ilc::device::fsp::{Accept, CRC16, Frame, FrameDecoder, Msg, golden_frames};
use proptest::prelude::*;
use serialport::{SerialPort, TTYPort};

fn read_exact_timeout(p: &mut TTYPort, n: usize) -> Vec<u8> {
    let mut out = Vec::new();
    let mut buf = [0u8; 64];
    let t0 = std::time::Instant::now();
    while out.len() < n && t0.elapsed() < Duration::from_secs(2) {
        if let Ok(k) = p.read(&mut buf) {
            out.extend_from_slice(&buf[..k]);
        }
    }
    out
}

#[test]
fn golden_frames_both_ways_through_a_pty() {
    let (mut master, mut slave) = TTYPort::pair().unwrap();
    master.set_timeout(Duration::from_millis(20)).unwrap();
    slave.set_timeout(Duration::from_millis(20)).unwrap();
    for (name, frame, wire) in golden_frames() {
        // encode → wire → exact bytes on the other side
        slave.write_all(&frame.encode()).unwrap();
        let got = read_exact_timeout(&mut master, wire.len());
        assert_eq!(got, wire, "{name}: host→pty bytes");
        // golden bytes → wire → decoder → the typed frame
        master.write_all(&wire).unwrap();
        let got = read_exact_timeout(&mut slave, wire.len());
        let frames = FrameDecoder::new(Accept::Any).push(&got);
        assert_eq!(frames, vec![frame], "{name}: pty→decoder");
    }
}

#[test]
fn emulator_answers_golden_set_with_golden_ack() {
    let g = golden_frames();
    let mut core = EmulatorCore::new(None, EmulatorConfig::default());
    core.feed(&g[1].2); // ARM 400/100
    assert_eq!(core.feed(&g[2].2), g[5].2); // SET 300 → ACK seq 2 armed 300
}

// ---------------------------------------------------------------------------------
// Fuzz

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn byte(&mut self) -> u8 {
        self.next() as u8
    }
}

#[derive(Default, Debug)]
struct FuzzReport {
    streams: u64,
    bytes: u64,
    segments: u64,
    bad_counted: u64,
    /// Mutated segments that still carry a valid CRC (and so may legitimately act).
    crc_collisions: u64,
    bitflip_accepted: u64,
}

/// Independent oracle: is this delimited segment a CRC-valid frame? (cobs + crc only)
fn oracle_crc_valid(seg: &[u8]) -> bool {
    let Ok(raw) = cobs::decode_vec(seg) else {
        return false;
    };
    raw.len() >= 4 && {
        let (d, c) = raw.split_at(raw.len() - 2);
        CRC16.checksum(d) == u16::from_le_bytes([c[0], c[1]])
    }
}

enum Mutation {
    BitFlips,
    Truncate,
    Insert,
    Random,
    Splice,
}

/// A mutated stream that is not byte-identical to any valid pool frame (flips that
/// cancel out, or a splice at matching offsets, are drawn again).
fn mutated_stream(rng: &mut Rng, pool: &[Vec<u8>]) -> (Vec<u8>, Mutation) {
    loop {
        let (s, m) = mutate_once(rng, pool);
        if !pool.contains(&s) {
            return (s, m);
        }
    }
}

fn mutate_once(rng: &mut Rng, pool: &[Vec<u8>]) -> (Vec<u8>, Mutation) {
    let m = match rng.below(5) {
        0 => Mutation::BitFlips,
        1 => Mutation::Truncate,
        2 => Mutation::Insert,
        3 => Mutation::Random,
        _ => Mutation::Splice,
    };
    let mut s = pool[rng.below(pool.len())].clone();
    match m {
        Mutation::BitFlips => {
            // 1–3 bit flips in the frame body (not the final delimiter)
            for _ in 0..1 + rng.below(3) {
                let i = rng.below(s.len() - 1);
                s[i] ^= 1 << rng.below(8);
            }
        }
        Mutation::Truncate => {
            let cut = 1 + rng.below(s.len() - 2);
            s.truncate(cut);
            s.push(0);
        }
        Mutation::Insert => {
            for _ in 0..1 + rng.below(3) {
                let i = rng.below(s.len() - 1);
                let b = rng.byte();
                s.insert(i, b);
            }
        }
        Mutation::Random => {
            let n = 1 + rng.below(40);
            s = (0..n).map(|_| rng.byte()).collect();
            s.push(0);
        }
        Mutation::Splice => {
            let other = &pool[rng.below(pool.len())];
            let a = rng.below(s.len() - 1);
            let b = rng.below(other.len() - 1);
            s.truncate(a);
            s.extend_from_slice(&other[b..]);
        }
    }
    (s, m)
}

fn segments(stream: &[u8]) -> Vec<&[u8]> {
    stream
        .split(|b| *b == 0)
        .filter(|s| !s.is_empty())
        .collect()
}

/// The board's decoder (the whole emulator core): corrupt frames never change output.
fn fuzz_emulator(n: u64, seed: u64) -> FuzzReport {
    let g = golden_frames();
    let host_pool: Vec<Vec<u8>> = g
        .iter()
        .filter(|x| x.1.msg.is_host_to_device())
        .map(|x| x.2.clone())
        .chain([
            Frame::new(77, Msg::Set { pw_us: vec![900] }).encode(),
            Frame::new(78, Msg::Set { pw_us: vec![0] }).encode(),
            Frame::new(
                79,
                Msg::Arm {
                    max_pw_us: 1000,
                    watchdog_ms: 50,
                },
            )
            .encode(),
        ])
        .collect();
    let mut rng = Rng(seed);
    let mut core = EmulatorCore::new(None, EmulatorConfig::default());
    let arm_set = |core: &mut EmulatorCore| {
        core.feed(&g[1].2);
        core.feed(&g[2].2);
        assert_eq!(core.applied_pw_us(), 300);
    };
    arm_set(&mut core);
    let mut r = FuzzReport::default();
    for _ in 0..n {
        let (mut s, m) = mutated_stream(&mut rng, &host_pool);
        s.push(0); // flush any partial frame
        let segs = segments(&s);
        let collisions = segs.iter().filter(|x| oracle_crc_valid(x)).count() as u64;
        let (pw0, st0, bad0) = (core.applied_pw_us(), core.state(), core.bad_frames());
        core.feed(&s);
        r.streams += 1;
        r.bytes += s.len() as u64;
        r.segments += segs.len() as u64;
        r.bad_counted += core.bad_frames() - bad0;
        if collisions == 0 {
            assert_eq!(
                core.applied_pw_us(),
                pw0,
                "corrupt stream changed output: {s:02X?}"
            );
            assert_eq!(core.state(), st0, "corrupt stream changed state: {s:02X?}");
            assert_eq!(core.bad_frames() - bad0, segs.len() as u64, "{s:02X?}");
        } else {
            r.crc_collisions += collisions;
            if matches!(m, Mutation::BitFlips) {
                eprintln!("bitflip accepted: {s:02X?}");
                r.bitflip_accepted += 1;
            }
        }
        if core.state() != BoardState::Armed || core.applied_pw_us() != 300 {
            arm_set(&mut core);
        }
    }
    r
}

/// The host's decoder: exactly the CRC-valid device frames come out, the rest is counted.
fn fuzz_host(n: u64, seed: u64) -> FuzzReport {
    let g = golden_frames();
    let pool: Vec<Vec<u8>> = g
        .iter()
        .filter(|x| !x.1.msg.is_host_to_device())
        .map(|x| x.2.clone())
        .collect();
    let mut rng = Rng(seed);
    let mut dec = FrameDecoder::new(Accept::FromDevice);
    let mut r = FuzzReport::default();
    for _ in 0..n {
        let (mut s, m) = mutated_stream(&mut rng, &pool);
        s.push(0);
        let segs = segments(&s);
        let valid: Vec<Frame> = segs
            .iter()
            .filter(|x| oracle_crc_valid(x))
            .filter_map(|x| Frame::decode(x).ok())
            .filter(|f| !f.msg.is_host_to_device())
            .collect();
        let before = dec.stats();
        let got = dec.push(&s);
        let after = dec.stats();
        r.streams += 1;
        r.bytes += s.len() as u64;
        r.segments += segs.len() as u64;
        r.bad_counted += after.bad_frames - before.bad_frames;
        assert_eq!(got, valid, "{s:02X?}");
        assert_eq!(
            (after.frames - before.frames) + (after.bad_frames - before.bad_frames),
            segs.len() as u64
        );
        let collisions = segs.iter().filter(|x| oracle_crc_valid(x)).count() as u64;
        r.crc_collisions += collisions;
        if collisions > 0 && matches!(m, Mutation::BitFlips) {
            r.bitflip_accepted += 1;
        }
        assert!(dec.pending_len() == 0);
    }
    r
}

fn fuzz_n() -> u64 {
    std::env::var("FSP_FUZZ_STREAMS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(200_000)
}

fn run_fuzz(n: u64) {
    let t0 = std::time::Instant::now();
    let e = fuzz_emulator(n, 0x5EED_0001);
    let h = fuzz_host(n, 0x5EED_0002);
    eprintln!("fuzz emulator decoder: {e:?}");
    eprintln!("fuzz host decoder:     {h:?}");
    eprintln!("fuzz total {:?}", t0.elapsed());
    // CRC-16/CCITT has Hamming distance 4 at these lengths: 1–3 bit flips never pass.
    // (A flipped byte can become a delimiter and split a frame; still caught.)
    assert_eq!(e.bitflip_accepted, 0);
    assert_eq!(h.bitflip_accepted, 0);
    assert!(e.bad_counted > n / 2 && h.bad_counted > n / 2);
}

#[test]
fn fuzz_decoders_default() {
    run_fuzz(fuzz_n());
}

#[test]
fn oversize_garbage_without_delimiters_is_bounded() {
    let mut core = EmulatorCore::new(None, EmulatorConfig::default());
    let g = golden_frames();
    core.feed(&g[1].2);
    core.feed(&g[2].2);
    let junk: Vec<u8> = (0..1_000_000u32).map(|i| (i % 255 + 1) as u8).collect();
    core.feed(&junk);
    core.feed(&[0]);
    assert_eq!(core.applied_pw_us(), 300);
    assert_eq!(core.bad_frames(), 1);
    assert_eq!(core.decoder_stats().oversize, 1);
}

fn any_msg() -> impl Strategy<Value = Msg> {
    prop_oneof![
        any::<u8>().prop_map(|proto| Msg::Hello { proto }),
        (any::<u16>(), any::<u16>()).prop_map(|(a, b)| Msg::Arm {
            max_pw_us: a,
            watchdog_ms: b
        }),
        prop::collection::vec(any::<u16>(), 1..=16).prop_map(|pw_us| Msg::Set { pw_us }),
        Just(Msg::Stop),
        Just(Msg::Ping),
        (
            any::<u8>(),
            any::<u8>(),
            any::<u16>(),
            any::<u8>(),
            "[ -~]{0,40}"
        )
            .prop_map(|(proto, n_channels, hard_max_pw_us, pulse_hz, firmware)| {
                Msg::Info {
                    proto,
                    n_channels,
                    hard_max_pw_us,
                    pulse_hz,
                    firmware,
                }
            }),
        (
            any::<u8>(),
            any::<u8>(),
            prop::collection::vec(any::<u16>(), 1..=16)
        )
            .prop_map(|(seq_acked, state, applied_pw_us)| Msg::Ack {
                seq_acked,
                state,
                applied_pw_us
            }),
        (any::<u8>(), any::<u16>()).prop_map(|(code, detail)| Msg::Fault { code, detail }),
        (any::<u32>(), any::<i16>()).prop_map(|(t_ms, angle_cdeg)| Msg::Angle { t_ms, angle_cdeg }),
    ]
}

proptest! {
    #[test]
    fn encode_decode_roundtrip(seq in any::<u8>(), msg in any_msg(), split in 0usize..64) {
        let f = Frame::new(seq, msg);
        let wire = f.encode();
        prop_assert_eq!(wire.iter().filter(|b| **b == 0).count(), 1);
        prop_assert_eq!(*wire.last().unwrap(), 0);
        let mut d = FrameDecoder::new(Accept::Any);
        let k = split.min(wire.len());
        let mut got = d.push(&wire[..k]);
        got.extend(d.push(&wire[k..]));
        prop_assert_eq!(got, vec![f]);
    }
}
