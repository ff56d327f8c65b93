//! Fuzz invariant of the radio frames and of [`LinkDecoder`], the decoder that finds them beside
//! the fixed frames of the same direction (docs/protocol.md, "Radio frames").

use core::fmt::Debug;

use heli_protocol::{
    CommandFrame, LinkDecoder, LinkEvent, LinkFrame, RadioFrame, SensorFrame, DOWNLINK_SYNC,
    RADIO_FRAME_MAX, RADIO_PAYLOAD_MAX, UPLINK_SYNC,
};

/// Both directions: the MCU's decoder (command frames and DOWNLINK frames) and the board's (sensor
/// frames and UPLINK frames) on `data`, and the stuffing round trip of `data` as ground-link bytes.
pub fn check(data: &[u8]) {
    check_direction::<CommandFrame>(data, DOWNLINK_SYNC, |f| f.encode().to_vec());
    check_direction::<SensorFrame>(data, UPLINK_SYNC, |f| f.encode().to_vec());
    check_stuffing(data);
}

fn radio_bytes(frame: &RadioFrame, sync: [u8; 2]) -> Vec<u8> {
    let mut out = [0u8; RADIO_FRAME_MAX];
    let n = frame.encode(sync, &mut out);
    out[..n].to_vec()
}

/// Feeds `data` to [`RadioFrame::decode`] and, in one chunk and in two (split at a point chosen by
/// the data), to a [`LinkDecoder`]. Asserts: a decoded radio frame re-encodes to its bytes; chunking
/// does not change the events; every fixed or radio frame yielded is in the input, re-encodes to
/// the bytes it came from and (radio) unstuffs and restuffs to the same payload; every byte is
/// accounted for (`LinkStats`' invariant).
fn check_direction<F>(data: &[u8], sync: [u8; 2], encode: impl Fn(&F) -> Vec<u8>)
where
    F: LinkFrame + PartialEq + Debug,
{
    if let Ok(frame) = RadioFrame::decode(data, sync) {
        assert_eq!(
            radio_bytes(&frame, sync),
            data,
            "RadioFrame::decode accepted bytes that do not re-encode"
        );
    }
    let split = data
        .get(1)
        .map_or(0, |b| usize::from(*b) % (data.len() + 1));
    let (a, b) = data.split_at(split);
    let mut whole = LinkDecoder::<F>::new(sync);
    let mut parts = LinkDecoder::<F>::new(sync);
    let mut from_whole = Vec::new();
    whole.feed(data, |e| from_whole.push(e));
    let mut from_parts = Vec::new();
    parts.feed(a, |e| from_parts.push(e));
    parts.feed(b, |e| from_parts.push(e));
    assert_eq!(
        from_whole, from_parts,
        "chunking changed the decoder's output"
    );
    let mut radio_total = 0usize;
    for event in &from_whole {
        let bytes = match event {
            LinkEvent::Frame(f) => encode(f),
            LinkEvent::Radio(r) => {
                let mut plain = [0u8; RADIO_PAYLOAD_MAX];
                let n = r
                    .unstuff(&mut plain)
                    .expect("a radio frame the decoder accepted unstuffs");
                let mut again = RadioFrame::new();
                assert_eq!(again.stuff(&plain[..n]), n, "restuffing took every byte");
                assert_eq!(again.payload(), r.payload(), "stuffing is not unique");
                let b = radio_bytes(r, sync);
                radio_total += b.len();
                b
            }
            LinkEvent::FrameError(_) | LinkEvent::RadioError(_) => continue,
        };
        assert!(
            data.windows(bytes.len()).any(|w| w == bytes),
            "decoded a frame not in the input"
        );
    }
    let s = whole.stats();
    assert_eq!(s.bytes_in as usize, data.len());
    assert_eq!(s.radio_bytes as usize, radio_total);
    assert_eq!(
        s.bytes_in as usize,
        s.frames as usize * F::LEN
            + s.radio_bytes as usize
            + s.bytes_dropped as usize
            + whole.buffered(),
        "bytes not accounted for"
    );
}

/// `data` as ground-link bytes: stuffed into frames (each taking what fits), encoded back to back
/// and decoded by the MCU's decoder, gives exactly `data` back, one radio frame per frame sent and
/// no command frame, whatever the bytes (a stranger's radio chooses them).
fn check_stuffing(data: &[u8]) {
    let mut wire = Vec::new();
    let mut sent = 0usize;
    let mut rest = data;
    while !rest.is_empty() {
        let mut f = RadioFrame::new();
        let taken = f.stuff(rest);
        assert!(taken > 0, "an empty frame took nothing");
        rest = &rest[taken..];
        wire.extend_from_slice(&radio_bytes(&f, DOWNLINK_SYNC));
        sent += 1;
    }
    let mut decoder = LinkDecoder::<CommandFrame>::new(DOWNLINK_SYNC);
    let mut back = Vec::new();
    let mut frames = 0usize;
    decoder.feed(&wire, |e| match e {
        LinkEvent::Radio(r) => {
            let mut plain = [0u8; RADIO_PAYLOAD_MAX];
            let n = r.unstuff(&mut plain).expect("our own frame unstuffs");
            back.extend_from_slice(&plain[..n]);
            frames += 1;
        }
        other => panic!("ground-link bytes gave {other:?}"),
    });
    assert_eq!(back, data, "the round trip changed the bytes");
    assert_eq!(frames, sent);
}
