//! ScienceMode 2 and 4 codecs: every packet round-trips (proptest), and a million
//! mutated and random frames go into each decoder — and into each emulated device —
//! without a panic, with every intact frame still decoded exactly.

use fes_ilc::device::sciencemode::emu::DeviceCore;
use fes_ilc::device::sciencemode::sm2_codec as sm2;
use fes_ilc::device::sciencemode::sm2_emulator::Sm2Device;
use fes_ilc::device::sciencemode::sm4_codec as sm4;
use fes_ilc::device::sciencemode::sm4_emulator::Sm4Device;
use proptest::prelude::*;
use std::time::Duration;

/// xorshift64*: deterministic, dependency-free.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
    fn some_bytes(&mut self, max: u64) -> Vec<u8> {
        let n = self.below(max) as usize;
        self.bytes(n)
    }
    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
}

/// A frame mutated one of several ways (0 = intact).
fn mutate(rng: &mut Rng, mut f: Vec<u8>) -> (u64, Vec<u8>) {
    let kind = rng.below(6);
    match kind {
        1 => {
            for _ in 0..1 + rng.below(3) {
                let i = rng.below(f.len() as u64) as usize;
                f[i] ^= 1 << rng.below(8);
            }
        }
        2 => f.truncate(rng.below(f.len() as u64) as usize),
        3 => {
            let i = rng.below(f.len() as u64) as usize;
            let junk = rng.some_bytes(8);
            f.splice(i..i, junk);
        }
        4 => f = rng.some_bytes(40),
        5 => {
            // Special bytes only: the worst case for stuffing and position parsing.
            let specials = [0xF0, 0x0F, 0x81, 0x55, 0xA5, 0x5A];
            f = (0..1 + rng.below(30))
                .map(|_| specials[rng.below(6) as usize])
                .collect();
        }
        _ => {}
    }
    (kind, f)
}

#[derive(Debug, Default)]
struct Tally {
    frames: u64,
    intact_decoded: u64,
    mutated_not_misread: u64,
    /// A mutated frame decoded as a packet other than the one sent (a checksum miss).
    mutated_accepted: u64,
}

fn fuzz_sm2(n: u64, seed: u64) -> Tally {
    let mut rng = Rng(seed);
    let mut stream = sm2::Decoder::new();
    let mut dev = Sm2Device::new();
    let mut out = Vec::new();
    let mut t = Tally::default();
    for i in 0..n {
        let p = sm2::Packet::new(rng.next() as u8, rng.next() as u8, rng.some_bytes(24));
        let (kind, f) = mutate(&mut rng, p.encode());
        let mut fresh = sm2::Decoder::new();
        let mut got = vec![];
        fresh.push(&f, |r| got.push(r));
        if kind == 0 {
            assert_eq!(got, vec![Ok(p.clone())]);
            t.intact_decoded += 1;
        } else if got.iter().any(|r| matches!(r, Ok(q) if *q != p)) {
            t.mutated_accepted += 1;
        } else {
            t.mutated_not_misread += 1;
        }
        stream.push(&f, |_| {});
        out.clear();
        dev.feed(Duration::from_millis(i), &f, &mut out);
        dev.tick(Duration::from_millis(i), &mut out);
        t.frames += 1;
    }
    t
}

fn fuzz_sm4(n: u64, seed: u64) -> Tally {
    let mut rng = Rng(seed);
    let mut stream = sm4::Decoder::new();
    let mut dev = Sm4Device::new();
    let mut out = Vec::new();
    let mut t = Tally::default();
    for i in 0..n {
        // Mid-level commands most of the time, so the device logic is exercised.
        let command = if rng.below(2) == 0 {
            30 + rng.below(8) as u16
        } else {
            rng.below(1024) as u16
        };
        let p = sm4::Packet::new(rng.below(64) as u8, command, rng.some_bytes(40));
        let (kind, f) = mutate(&mut rng, p.encode());
        let mut fresh = sm4::Decoder::new();
        let mut got = vec![];
        fresh.push(&f, |r| got.push(r));
        if kind == 0 {
            assert_eq!(got, vec![Ok(p.clone())]);
            t.intact_decoded += 1;
        } else if got.iter().any(|r| matches!(r, Ok(q) if *q != p)) {
            t.mutated_accepted += 1;
        } else {
            t.mutated_not_misread += 1;
        }
        stream.push(&f, |_| {});
        out.clear();
        dev.feed(Duration::from_millis(i), &f, &mut out);
        dev.tick(Duration::from_millis(i), &mut out);
        t.frames += 1;
    }
    t
}

#[test]
fn a_million_frames_into_each_decoder_and_device() {
    let t0 = std::time::Instant::now();
    let a = fuzz_sm2(1_000_000, 0x5C1E_0002);
    let b = fuzz_sm4(1_000_000, 0x5C1E_0004);
    eprintln!("ScienceMode 2: {a:?}");
    eprintln!("ScienceMode 4: {b:?}");
    eprintln!("2 × 1 000 000 frames in {:?}", t0.elapsed());
    assert_eq!(a.frames, 1_000_000);
    assert_eq!(b.frames, 1_000_000);
    assert!(a.intact_decoded > 100_000 && b.intact_decoded > 100_000);
    // Checksums catch nearly every mutation.
    assert!(a.mutated_accepted * 50 < a.mutated_not_misread, "{a:?}");
    assert!(b.mutated_accepted * 1000 < b.mutated_not_misread, "{b:?}");
}

#[test]
fn a_long_garbage_stream_leaves_the_decoders_usable() {
    let mut rng = Rng(7);
    let junk = rng.bytes(1_000_000);
    let mut d2 = sm2::Decoder::new();
    let mut d4 = sm4::Decoder::new();
    d2.push(&junk, |_| {});
    d4.push(&junk, |_| {});
    // A stop byte, then a frame: decoded whatever state the junk left.
    let p2 = sm2::Packet::new(5, sm2::cmd::STOP_CHANNEL_LIST_MODE, vec![]);
    let p4 = sm4::Packet::new(4, sm4::cmd::ML_STOP, vec![]);
    let mut got2 = vec![];
    d2.push(&[0x0F, 0x00], |_| {});
    d2.push(&p2.encode(), |r| got2.extend(r.ok()));
    let mut got4 = vec![];
    // At most MAX_FRAME bytes can still be owed to a frame in progress.
    d4.push(&vec![0x00; sm4::MAX_FRAME], |_| {});
    d4.push(&p4.encode(), |r| got4.extend(r.ok()));
    assert_eq!(got2, vec![p2]);
    assert_eq!(got4, vec![p4]);
}

proptest! {
    #[test]
    fn sm2_packets_round_trip(number: u8, command: u8, data in prop::collection::vec(any::<u8>(), 0..100)) {
        let p = sm2::Packet::new(number, command, data);
        let mut d = sm2::Decoder::new();
        let mut got = vec![];
        d.push(&p.encode(), |r| got.push(r));
        prop_assert_eq!(got, vec![Ok(p)]);
    }

    #[test]
    fn sm4_packets_round_trip(number in 0u8..64, command in 0u16..1024, payload in prop::collection::vec(any::<u8>(), 0..300)) {
        let p = sm4::Packet::new(number, command, payload);
        let mut d = sm4::Decoder::new();
        let mut got = vec![];
        d.push(&p.encode(), |r| got.push(r));
        prop_assert_eq!(got, vec![Ok(p)]);
    }

    #[test]
    fn sm4_biphasic_pulses_are_charge_balanced_and_round_trip(
        current in 0.5f64..150.0, width in 10u16..=500, gap in prop_oneof![Just(0u16), 10u16..200], hz in 1.0f64..50.0
    ) {
        let current = (current * 2.0).round() / 2.0;
        let c = sm4::ChannelConfig::biphasic(current, width, gap, (2000.0 / hz).round() / 2.0);
        prop_assert!(c.net_charge().abs() < 1e-9);
        let back = sm4::parse_ml_update(&sm4::ml_update_payload(&[(2, c.clone())])).unwrap();
        prop_assert_eq!(back, vec![(2, c)]);
    }
}
