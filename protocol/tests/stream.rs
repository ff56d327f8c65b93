//! The streaming decoder: every intact frame comes out, whatever surrounds it and however it is split.

mod common;

use common::*;
use heli_protocol::*;
use proptest::prelude::*;

fn decode_all<F: LinkFrame>(
    dec: &mut StreamDecoder<F>,
    chunks: &[&[u8]],
) -> (Vec<F>, Vec<FrameError>) {
    let (mut frames, mut errors) = (Vec::new(), Vec::new());
    for chunk in chunks {
        for event in dec.feed(chunk) {
            match event {
                Ok(f) => frames.push(f),
                Err(e) => errors.push(e),
            }
        }
    }
    (frames, errors)
}

fn assert_accounting<F: LinkFrame>(dec: &StreamDecoder<F>, len: usize) {
    let s = dec.stats();
    assert_eq!(
        s.bytes_in as usize,
        s.frames as usize * len + s.bytes_dropped as usize + dec.buffered()
    );
}

#[test]
fn every_split_point_of_two_frames_yields_both() {
    let a = distinct_sensor_frame(1);
    let b = distinct_sensor_frame(2);
    let mut stream = a.encode().to_vec();
    stream.extend_from_slice(&b.encode());
    for split in 0..=stream.len() {
        let mut dec = StreamDecoder::<SensorFrame>::new();
        let (frames, errors) = decode_all(&mut dec, &[&stream[..split], &stream[split..]]);
        assert_eq!(frames, vec![a, b], "split at {split}");
        assert!(errors.is_empty());
        assert_eq!(dec.stats().bytes_dropped, 0);
    }
}

#[test]
fn a_truncated_frame_of_any_length_never_costs_the_next_one() {
    let a = distinct_sensor_frame(1).encode();
    let b = distinct_sensor_frame(2);
    for cut in 1..SENSOR_FRAME_LEN {
        let mut stream = a[..cut].to_vec();
        stream.extend_from_slice(&b.encode());
        let mut dec = StreamDecoder::<SensorFrame>::new();
        let (frames, _errors) = decode_all(&mut dec, &[&stream]);
        assert_eq!(frames, vec![b], "first frame cut to {cut} bytes");
        assert_eq!(dec.stats().bytes_dropped as usize, cut);
        assert_accounting(&dec, SENSOR_FRAME_LEN);
    }
}

#[test]
fn every_single_bit_flip_is_rejected_and_the_next_frame_survives() {
    let a = distinct_sensor_frame(1).encode();
    let b = distinct_sensor_frame(2);
    for bit in 0..SENSOR_FRAME_LEN * 8 {
        let mut stream = a.to_vec();
        stream[bit / 8] ^= 1 << (bit % 8);
        stream.extend_from_slice(&b.encode());
        let mut dec = StreamDecoder::<SensorFrame>::new();
        let (frames, errors) = decode_all(&mut dec, &[&stream]);
        assert_eq!(frames, vec![b], "bit {bit} flipped");
        // Flips in the sync bytes are silent garbage; everything else is a reported rejection.
        if bit >= 16 {
            assert_eq!(errors.len(), 1, "bit {bit}: {errors:?}");
        }
        assert_accounting(&dec, SENSOR_FRAME_LEN);
    }
}

#[test]
fn garbage_that_mimics_a_frame_start_is_rescanned() {
    // A5 5A 01 then junk: a candidate that will fail its CRC, with a real frame starting inside it.
    let b = distinct_sensor_frame(9);
    let mut stream = vec![0xA5, 0x5A, 0x01, 0x33, 0xA5, 0xA5, 0x5A];
    stream.extend_from_slice(&b.encode());
    let mut dec = StreamDecoder::<SensorFrame>::new();
    let (frames, errors) = decode_all(&mut dec, &[&stream]);
    assert_eq!(frames, vec![b]);
    assert_eq!(errors.len(), 1);
    assert_eq!(dec.stats().crc_errors, 1);
}

#[test]
fn a_bad_version_is_reported_at_its_third_byte() {
    let mut dec = StreamDecoder::<SensorFrame>::new();
    let events: Vec<_> = dec.feed(&[0xA5, 0x5A, 0x07]).collect();
    assert_eq!(events, vec![Err(FrameError::Version { found: 7 })]);
    assert_eq!(dec.stats().version_errors, 1);
    assert_eq!(dec.buffered(), 0);
}

#[test]
fn command_frames_resync_the_same_way() {
    let cmds: Vec<_> = (0..5u8)
        .map(|k| CommandFrame {
            seq: k,
            frame_time_us: u32::from(k) * 13_333,
            mode: Mode::Autonomous,
            servo_us: [1500 + k as u16; 5],
        })
        .collect();
    let mut stream = Vec::new();
    for c in &cmds {
        stream.extend_from_slice(&[0xC3, 0x00, 0xC3, 0x3C]);
        stream.extend_from_slice(&c.encode());
    }
    let mut dec = StreamDecoder::<CommandFrame>::new();
    let (frames, _) = decode_all(&mut dec, &[&stream]);
    assert_eq!(frames, cmds);
    assert_accounting(&dec, COMMAND_FRAME_LEN);
}

/// Garbage that contains no 0xA5 cannot start a candidate, so the output must be exactly the frames.
fn clean_garbage() -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(
        any::<u8>().prop_filter("no sync byte", |b| *b != 0xA5),
        0..40,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn frames_between_garbage_split_anywhere_all_come_out(
        items in proptest::collection::vec((sensor_frame(), clean_garbage()), 1..6),
        cuts in proptest::collection::vec(any::<prop::sample::Index>(), 0..8),
    ) {
        let mut stream = Vec::new();
        for (f, junk) in &items {
            stream.extend_from_slice(junk);
            stream.extend_from_slice(&f.encode());
        }
        let mut points: Vec<usize> = cuts.iter().map(|i| i.index(stream.len() + 1)).collect();
        points.push(0);
        points.push(stream.len());
        points.sort_unstable();
        let chunks: Vec<&[u8]> = points.windows(2).map(|w| &stream[w[0]..w[1]]).collect();
        let mut dec = StreamDecoder::<SensorFrame>::new();
        let (frames, errors) = decode_all(&mut dec, &chunks);
        let expected: Vec<_> = items.iter().map(|(f, _)| *f).collect();
        prop_assert_eq!(frames, expected);
        prop_assert!(errors.is_empty());
        assert_accounting(&dec, SENSOR_FRAME_LEN);
    }

    #[test]
    fn arbitrary_garbage_never_hides_a_frame(
        items in proptest::collection::vec((sensor_frame(), proptest::collection::vec(any::<u8>(), 0..200)), 1..5),
    ) {
        // Garbage may end in a partial sync marker that swallows the frame's first bytes into a
        // candidate; the rescan must still find the frame. So: every frame comes out, in order.
        let mut stream = Vec::new();
        for (f, junk) in &items {
            stream.extend_from_slice(junk);
            stream.extend_from_slice(&f.encode());
        }
        let mut dec = StreamDecoder::<SensorFrame>::new();
        let (frames, _) = decode_all(&mut dec, &[&stream]);
        let mut it = frames.iter();
        for (f, _) in &items {
            prop_assert!(it.any(|g| g == f), "frame seq {} lost", f.seq);
        }
        assert_accounting(&dec, SENSOR_FRAME_LEN);
    }
}
