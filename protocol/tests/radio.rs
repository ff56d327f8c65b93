//! DOWNLINK and UPLINK radio frames and the [`LinkDecoder`] that finds them beside the fixed frames:
//! round trips, truncation, corruption, oversize, and a hostile payload that never yields a fixed frame.

mod common;

use common::*;
use heli_protocol::*;
use proptest::prelude::*;

/// Ground-link bytes cut into as many stuffed radio frames as they need.
fn frames_of(mut bytes: &[u8]) -> Vec<RadioFrame> {
    let mut out = Vec::new();
    while !bytes.is_empty() {
        let mut f = RadioFrame::new();
        let taken = f.stuff(bytes);
        assert!(taken > 0, "a frame always takes at least one byte");
        bytes = &bytes[taken..];
        out.push(f);
    }
    out
}

fn wire(frames: &[RadioFrame], sync: [u8; 2]) -> Vec<u8> {
    let mut out = Vec::new();
    for f in frames {
        let mut buf = [0u8; RADIO_FRAME_MAX];
        let n = f.encode(sync, &mut buf);
        assert_eq!(n, f.wire_len());
        out.extend_from_slice(&buf[..n]);
    }
    out
}

#[derive(Debug, Default)]
struct Seen<F> {
    frames: Vec<F>,
    radio: Vec<u8>,
    radio_frames: usize,
    errors: usize,
    radio_errors: usize,
}

fn decode<F: LinkFrame>(dec: &mut LinkDecoder<F>, chunks: &[&[u8]]) -> Seen<F> {
    let mut seen = Seen {
        frames: Vec::new(),
        radio: Vec::new(),
        radio_frames: 0,
        errors: 0,
        radio_errors: 0,
    };
    for chunk in chunks {
        dec.feed(chunk, |e| match e {
            LinkEvent::Frame(f) => seen.frames.push(f),
            LinkEvent::FrameError(_) => seen.errors += 1,
            LinkEvent::Radio(r) => {
                let mut out = [0u8; RADIO_PAYLOAD_MAX];
                let n = r.unstuff(&mut out).expect("a decoded frame unstuffs");
                seen.radio.extend_from_slice(&out[..n]);
                seen.radio_frames += 1;
            }
            LinkEvent::RadioError(_) => seen.radio_errors += 1,
        });
    }
    seen
}

fn assert_accounting<F: LinkFrame>(dec: &LinkDecoder<F>) {
    let s = dec.stats();
    assert_eq!(
        s.bytes_in as usize,
        s.frames as usize * F::LEN
            + s.radio_bytes as usize
            + s.bytes_dropped as usize
            + dec.buffered()
    );
}

#[test]
fn downlink_frame_bytes_sit_at_the_documented_offsets() {
    let mut f = RadioFrame::new();
    assert_eq!(f.stuff(&[0xFD, 0xA5, 0x01]), 3);
    let mut buf = [0u8; RADIO_FRAME_MAX];
    let n = f.encode(DOWNLINK_SYNC, &mut buf);
    assert_eq!(n, 10);
    // sync, version 1, length 4 (0xA5 escaped), payload, CRC-16/IBM-3740 little-endian.
    assert_eq!(&buf[..8], &[0x96, 0x69, 0x01, 0x04, 0xFD, 0x7D, 0x85, 0x01]);
    let crc = crc16(&buf[..8]).to_le_bytes();
    assert_eq!(&buf[8..10], &crc);
    // From an independent bit-by-bit CRC-16/IBM-3740 in Python over the 8 bytes above.
    assert_eq!(&buf[8..10], &[0x6E, 0xED]);
}

#[test]
fn an_empty_frame_is_six_bytes_and_round_trips() {
    let f = RadioFrame::new();
    let bytes = wire(&[f], UPLINK_SYNC);
    assert_eq!(bytes.len(), RADIO_OVERHEAD);
    let mut dec = LinkDecoder::<SensorFrame>::new(UPLINK_SYNC);
    let seen = decode(&mut dec, &[&bytes]);
    assert_eq!(seen.radio_frames, 1);
    assert!(seen.radio.is_empty());
}

#[test]
fn stuffing_never_leaves_a_fixed_frames_first_byte_in_a_payload() {
    let all: Vec<u8> = (0..=255u8).collect();
    for f in frames_of(&all) {
        assert!(f.payload().len() <= RADIO_PAYLOAD_MAX);
        let mut escaped = false;
        for &b in f.payload() {
            if !escaped {
                assert_ne!(b, SENSOR_SYNC[0]);
                assert_ne!(b, COMMAND_SYNC[0]);
            }
            escaped = !escaped && b == ESCAPE;
        }
        assert!(!escaped, "a frame never ends inside an escape");
    }
}

#[test]
fn decode_reports_oversize_bad_stuffing_and_crc() {
    // A length byte above 64 is refused at once, and the decoder resyncs on the next frame.
    let cmd = CommandFrame {
        seq: 3,
        frame_time_us: 9,
        mode: Mode::Autonomous,
        servo_us: [1500; 5],
    };
    let mut stream = vec![0x96, 0x69, 0x01, 65];
    stream.extend_from_slice(&cmd.encode());
    let mut dec = LinkDecoder::<CommandFrame>::new(DOWNLINK_SYNC);
    let seen = decode(&mut dec, &[&stream]);
    assert_eq!(seen.frames, vec![cmd]);
    assert_eq!(seen.radio_errors, 1);
    assert_eq!(
        RadioFrame::decode(&[0x96, 0x69, 0x01, 65], DOWNLINK_SYNC),
        Err(FrameError::PayloadLength { found: 65 })
    );
    // A CRC-valid frame with an unescaped reserved byte or a dangling escape is refused.
    for payload in [&[0xA5u8][..], &[0x41, 0x7D], &[0x7D, 0x61]] {
        let mut raw = vec![0x96, 0x69, 0x01, payload.len() as u8];
        raw.extend_from_slice(payload);
        let crc = crc16(&raw).to_le_bytes();
        raw.extend_from_slice(&crc);
        assert_eq!(
            RadioFrame::decode(&raw, DOWNLINK_SYNC),
            Err(FrameError::Stuffing),
            "{payload:02x?}"
        );
    }
    // The other direction's sync is not this direction's frame.
    let bytes = wire(&frames_of(b"hello"), UPLINK_SYNC);
    assert!(matches!(
        RadioFrame::decode(&bytes, DOWNLINK_SYNC),
        Err(FrameError::Sync { .. })
    ));
}

#[test]
fn a_truncated_radio_frame_of_any_length_never_costs_the_next_commands() {
    let cmd = CommandFrame {
        seq: 200,
        frame_time_us: 0xDEAD_BEEF,
        mode: Mode::Autonomous,
        servo_us: [1100, 1200, 1300, 1400, 1500],
    };
    let radio = wire(&frames_of(&[0x55; 64]), DOWNLINK_SYNC);
    for cut in 1..radio.len() {
        // The truncated candidate waits for its declared length, so the command behind it comes out
        // once that many bytes have followed (here with the next period's command, as on the link).
        let next = CommandFrame { seq: 201, ..cmd };
        let mut stream = radio[..cut].to_vec();
        stream.extend_from_slice(&cmd.encode());
        stream.extend_from_slice(&next.encode());
        stream.extend_from_slice(&next.encode());
        stream.extend_from_slice(&next.encode());
        let mut dec = LinkDecoder::<CommandFrame>::new(DOWNLINK_SYNC);
        let seen = decode(&mut dec, &[&stream]);
        assert_eq!(seen.frames, vec![cmd, next, next, next], "cut at {cut}");
        assert_eq!(
            dec.buffered(),
            0,
            "each came out at its last byte at the latest"
        );
        assert_accounting(&dec);
        // Without the radio frame's header in front, a command is out at its own last byte.
        if cut < 4 {
            let mut alone = radio[..cut].to_vec();
            alone.extend_from_slice(&cmd.encode());
            let mut dec = LinkDecoder::<CommandFrame>::new(DOWNLINK_SYNC);
            assert_eq!(
                decode(&mut dec, &[&alone]).frames,
                vec![cmd],
                "cut at {cut}"
            );
        }
    }
}

#[test]
fn a_truncated_command_never_costs_the_next_radio_frame() {
    let cmd = CommandFrame {
        seq: 1,
        frame_time_us: 2,
        mode: Mode::Manual,
        servo_us: [1500; 5],
    };
    let radio = wire(&frames_of(b"MAVLink bytes"), DOWNLINK_SYNC);
    for cut in 1..COMMAND_FRAME_LEN {
        let mut stream = cmd.encode()[..cut].to_vec();
        stream.extend_from_slice(&radio);
        let mut dec = LinkDecoder::<CommandFrame>::new(DOWNLINK_SYNC);
        let seen = decode(&mut dec, &[&stream]);
        assert_eq!(seen.radio, b"MAVLink bytes", "cut at {cut}");
        assert_accounting(&dec);
    }
}

#[test]
fn every_single_bit_flip_of_a_radio_frame_costs_it_alone() {
    let a = distinct_sensor_frame(7);
    let radio = wire(&frames_of(b"0123456789abcdef"), UPLINK_SYNC);
    for bit in 0..radio.len() * 8 {
        let mut bad = radio.clone();
        bad[bit / 8] ^= 1 << (bit % 8);
        let mut stream = bad;
        stream.extend_from_slice(&a.encode());
        let mut dec = LinkDecoder::<SensorFrame>::new(UPLINK_SYNC);
        let seen = decode(&mut dec, &[&stream]);
        assert_eq!(seen.frames, vec![a], "bit {bit}");
        assert!(
            seen.radio.is_empty(),
            "bit {bit}: the damaged frame is refused"
        );
        assert_accounting(&dec);
    }
}

#[test]
fn streams_without_radio_frames_decode_as_the_stream_decoder_does() {
    let frames: Vec<SensorFrame> = (0..4).map(distinct_sensor_frame).collect();
    let mut stream = vec![0xA5, 0x00, 0x13];
    for f in &frames {
        stream.extend_from_slice(&f.encode()[..60]);
        stream.extend_from_slice(&f.encode());
    }
    let mut old = StreamDecoder::<SensorFrame>::new();
    let old_frames: Vec<SensorFrame> = old.feed(&stream).filter_map(Result::ok).collect();
    let mut dec = LinkDecoder::<SensorFrame>::new(UPLINK_SYNC);
    let seen = decode(&mut dec, &[&stream]);
    assert_eq!(seen.frames, old_frames);
    assert_eq!(seen.frames, frames);
    let (a, b) = (old.stats(), dec.stats());
    assert_eq!(
        (
            a.bytes_in,
            a.frames,
            a.bytes_dropped,
            a.crc_errors,
            a.version_errors
        ),
        (
            b.bytes_in,
            b.frames,
            b.bytes_dropped,
            b.crc_errors,
            b.version_errors
        )
    );
}

proptest! {
    #[test]
    fn ground_bytes_round_trip_between_sensor_frames_split_anywhere(
        ground in proptest::collection::vec(any::<u8>(), 0..400),
        sensor in proptest::collection::vec(sensor_frame(), 1..4),
        split in proptest::collection::vec(1usize..90, 0..40),
    ) {
        // Interleave: each sensor frame is followed by radio frames, as the MCU sends them.
        let radio = frames_of(&ground);
        let per = radio.len().div_ceil(sensor.len()).max(1);
        let mut stream = Vec::new();
        for (k, s) in sensor.iter().enumerate() {
            stream.extend_from_slice(&s.encode());
            let chunk: Vec<RadioFrame> = radio.iter().skip(k * per).take(per).copied().collect();
            stream.extend_from_slice(&wire(&chunk, UPLINK_SYNC));
        }
        let mut chunks: Vec<&[u8]> = Vec::new();
        let mut rest = &stream[..];
        for s in split {
            if rest.is_empty() { break; }
            let (a, b) = rest.split_at(s.min(rest.len()));
            chunks.push(a);
            rest = b;
        }
        chunks.push(rest);
        let mut dec = LinkDecoder::<SensorFrame>::new(UPLINK_SYNC);
        let seen = decode(&mut dec, &chunks);
        prop_assert_eq!(seen.frames, sensor);
        prop_assert_eq!(seen.radio, ground);
        prop_assert_eq!(seen.errors + seen.radio_errors, 0);
        assert_accounting(&dec);
    }

    /// A stranger's radio sends sensor frames and command frames as its "MAVLink"; the link adds
    /// line errors anywhere. The daemon's decoder must never take one of them for a frame of ours.
    #[test]
    fn a_hostile_uplink_with_line_errors_never_yields_a_fixed_frame(
        fakes in proptest::collection::vec(sensor_frame(), 1..4),
        noise in proptest::collection::vec((any::<u16>(), any::<u8>()), 0..12),
    ) {
        let mut ground = Vec::new();
        for f in &fakes {
            ground.extend_from_slice(&f.encode());
            ground.extend_from_slice(&CommandFrame { seq: 1, frame_time_us: 2, mode: Mode::Autonomous, servo_us: [1500; 5] }.encode());
        }
        let mut stream = wire(&frames_of(&ground), UPLINK_SYNC);
        for (pos, bits) in noise {
            let n = stream.len();
            stream[usize::from(pos) % n] ^= bits;
        }
        let mut dec = LinkDecoder::<SensorFrame>::new(UPLINK_SYNC);
        let seen = decode(&mut dec, &[&stream]);
        prop_assert!(seen.frames.is_empty());
        let mut cmd = LinkDecoder::<CommandFrame>::new(UPLINK_SYNC);
        prop_assert!(decode(&mut cmd, &[&stream]).frames.is_empty());
        assert_accounting(&dec);
    }

    #[test]
    fn arbitrary_bytes_never_panic_and_keep_the_accounting(
        bytes in proptest::collection::vec(any::<u8>(), 0..600),
    ) {
        let mut dec = LinkDecoder::<CommandFrame>::new(DOWNLINK_SYNC);
        let _ = decode(&mut dec, &[&bytes]);
        assert_accounting(&dec);
        for sync in [DOWNLINK_SYNC, UPLINK_SYNC] {
            let _ = RadioFrame::decode(&bytes, sync);
        }
    }
}
