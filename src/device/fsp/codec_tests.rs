use super::*;

#[test]
fn crc_check_value() {
    assert_eq!(CRC16.checksum(b"123456789"), 0x29B1);
}

#[test]
fn golden_encode() {
    for (name, frame, wire) in golden_frames() {
        assert_eq!(frame.encode(), wire, "encode {name}");
    }
}

#[test]
fn golden_decode_whole_and_bytewise() {
    for (name, frame, wire) in golden_frames() {
        assert_eq!(Frame::decode(&wire).unwrap(), frame, "decode {name}");
        let mut d = FrameDecoder::new(Accept::Any);
        let mut got = Vec::new();
        for b in &wire {
            got.extend(d.push(std::slice::from_ref(b)));
        }
        assert_eq!(got, vec![frame.clone()], "bytewise {name}");
        assert_eq!(d.stats().bad_frames, 0);
    }
}

#[test]
fn golden_stream_concatenated() {
    let all: Vec<u8> = golden_frames().into_iter().flat_map(|g| g.2).collect();
    let mut d = FrameDecoder::new(Accept::Any);
    let got = d.push(&all);
    assert_eq!(got.len(), 9);
    let mut host = FrameDecoder::new(Accept::FromDevice);
    assert_eq!(host.push(&all).len(), 4);
    assert_eq!(host.stats().wrong_direction, 5);
}

#[test]
fn corrupt_frames_counted_and_resync() {
    let set = golden_frames()[2].2.clone();
    let mut bad = set.clone();
    bad[3] ^= 0x10;
    let mut d = FrameDecoder::new(Accept::FromHost);
    let mut stream = bad.clone();
    stream.extend_from_slice(&set);
    let got = d.push(&stream);
    assert_eq!(got.len(), 1);
    assert_eq!(d.stats().bad_crc, 1);
    // Oversize garbage is bounded and counted once.
    let junk = vec![0x55u8; 10_000];
    d.push(&junk);
    assert!(d.pending_len() <= MAX_ENCODED_LEN);
    let got = d.push(&set);
    assert_eq!(got.len(), 0, "the delimiter ends the oversize run");
    assert_eq!(d.stats().oversize, 1);
    assert_eq!(d.push(&set).len(), 1);
}

#[test]
fn wrong_body_length_rejected() {
    // PING with a body byte but a valid CRC.
    let mut raw = vec![ty::PING, 7, 0xAA];
    let c = CRC16.checksum(&raw);
    raw.extend_from_slice(&c.to_le_bytes());
    let mut wire = cobs::encode_vec(&raw);
    wire.push(0);
    assert_eq!(Frame::decode(&wire), Err(FrameError::BodyLength(ty::PING)));
}
