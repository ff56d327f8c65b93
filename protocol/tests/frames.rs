//! Sensor and command frames: exact bytes, round trips, typed errors, and the docs table contract.

mod common;

use common::*;
use heli_protocol::layout::{self, Field};
use heli_protocol::*;
use proptest::prelude::*;

#[test]
fn sensor_frame_bytes_sit_at_the_documented_offsets() {
    let f = distinct_sensor_frame(0x2A);
    let b = f.encode();
    assert_eq!(b.len(), 116);
    assert_eq!(&b[0..2], &[0xA5, 0x5A]);
    assert_eq!(b[2], 1);
    assert_eq!(b[3], 0x2A);
    assert_eq!(
        b[4], 0b0000_1001,
        "mode Autonomous (1) | BARO_CALIBRATED (bit 3)"
    );
    assert_eq!(b[5], 0x51);
    assert_eq!(&b[6..37], &f.imu_message);
    assert_eq!(&b[37..41], &[0x01, 0x02, 0x03, 0x04], "little-endian u32");
    assert_eq!(&b[41..47], &[0xFE, 0xFF, 0xB8, 0x0B, 0xD0, 0x8A]);
    assert_eq!(&b[47..51], &(-3650i32).to_le_bytes());
    assert_eq!(&b[51..55], &[0x4C, 0x40, 0xD0, 0x6C]);
    assert_eq!(&b[55..59], &(-41_000i32).to_le_bytes());
    assert_eq!(&b[59..63], &420_000_000i32.to_le_bytes());
    assert_eq!(&b[71..75], &(-120i32).to_le_bytes());
    assert_eq!(&b[83..87], &[250, 0, 40, 0]);
    assert_eq!(&b[87..90], &[3, 0x0D, 9]);
    assert_eq!(&b[90..94], &123_456_000u32.to_le_bytes());
    assert_eq!(&b[94..98], &(-180_250i32).to_le_bytes());
    assert_eq!(b[98], 0b0011);
    assert_eq!(&b[99..101], &1500u16.to_le_bytes());
    assert_eq!(&b[109..111], &1900u16.to_le_bytes());
    assert_eq!(b[111], 0x00);
    assert_eq!(&b[112..114], &46940u16.to_le_bytes());
    assert_eq!(u16::from_le_bytes([b[114], b[115]]), crc16(&b[..114]));
    assert_eq!(SensorFrame::decode(&b), Ok(f));
}

#[test]
fn command_frame_bytes_sit_at_the_documented_offsets() {
    let c = CommandFrame {
        seq: 7,
        frame_time_us: 0x0102_0304,
        mode: Mode::Autonomous,
        servo_us: [1500, 1400, 1600, 1450, 1700],
    };
    let b = c.encode();
    assert_eq!(b.len(), 21);
    assert_eq!(&b[..4], &[0xC3, 0x3C, 2, 7], "sync, version 2, seq");
    assert_eq!(&b[4..8], &[0x04, 0x03, 0x02, 0x01], "little-endian u32");
    assert_eq!(b[8], 1, "mode");
    assert_eq!(&b[9..11], &1500u16.to_le_bytes());
    assert_eq!(&b[17..19], &1700u16.to_le_bytes());
    assert_eq!(u16::from_le_bytes([b[19], b[20]]), crc16(&b[..19]));
    assert_eq!(CommandFrame::decode(&b), Ok(c));
}

#[test]
fn decode_reports_each_fault_with_its_own_error() {
    let good = distinct_sensor_frame(1).encode();
    assert_eq!(
        SensorFrame::decode(&good[..115]),
        Err(FrameError::Length {
            expected: 116,
            found: 115
        })
    );
    let mut bad = good;
    bad[0] = 0x00;
    assert_eq!(
        SensorFrame::decode(&bad),
        Err(FrameError::Sync {
            found: [0x00, 0x5A]
        })
    );
    let mut bad = good;
    bad[2] = 2;
    assert_eq!(
        SensorFrame::decode(&bad),
        Err(FrameError::Version { found: 2 })
    );
    let mut bad = good;
    bad[60] ^= 0x10;
    assert!(matches!(
        SensorFrame::decode(&bad),
        Err(FrameError::Crc { .. })
    ));
    // A frame with a correct CRC around an impossible mode (3).
    let mut bad = good;
    bad[4] |= 0x03;
    let crc = crc16(&bad[..114]).to_le_bytes();
    bad[114..].copy_from_slice(&crc);
    assert_eq!(
        SensorFrame::decode(&bad),
        Err(FrameError::Mode { found: 3 })
    );
    // A sensor frame is never taken for a command frame and vice versa.
    let cmd = CommandFrame {
        seq: 1,
        frame_time_us: 0,
        mode: Mode::Manual,
        servo_us: [0; 5],
    }
    .encode();
    assert!(matches!(
        SensorFrame::decode(&cmd),
        Err(FrameError::Length { .. })
    ));
    assert!(matches!(
        CommandFrame::decode(&good[..21]),
        Err(FrameError::Sync { .. })
    ));
}

#[test]
fn accuracies_saturate_instead_of_wrapping() {
    assert_eq!(GpsField::saturate_acc(250), 250);
    assert_eq!(GpsField::saturate_acc(70_000), u16::MAX);
}

proptest! {
    #[test]
    fn sensor_frame_round_trips(f in sensor_frame()) {
        let bytes = f.encode();
        prop_assert_eq!(SensorFrame::decode(&bytes), Ok(f));
        // encode_into writes the same bytes into a caller's buffer.
        let mut out = [0xEEu8; SENSOR_FRAME_LEN];
        f.encode_into(&mut out);
        prop_assert_eq!(out, bytes);
    }

    #[test]
    fn command_frame_round_trips(c in command_frame()) {
        prop_assert_eq!(CommandFrame::decode(&c.encode()), Ok(c));
    }

    #[test]
    fn decode_never_panics_and_accepts_only_what_reencodes(bytes in proptest::collection::vec(any::<u8>(), 0..140)) {
        if let Ok(f) = SensorFrame::decode(&bytes) {
            prop_assert_eq!(&f.encode()[..], &bytes[..]);
        }
        if let Ok(c) = CommandFrame::decode(&bytes) {
            prop_assert_eq!(&c.encode()[..], &bytes[..]);
        }
    }
}

/// Reads the byte table under `heading` in docs/protocol.md: rows `| offset | size | ... | name | ...`
/// whose first cell is a number, the field name being the first cell in backquotes.
fn doc_table(heading: &str) -> Vec<Field> {
    let doc = include_str!("../../docs/protocol.md");
    let section = doc
        .split("\n## ")
        .find(|s| s.starts_with(heading))
        .unwrap_or_else(|| panic!("docs/protocol.md has no section '## {heading}'"));
    section
        .lines()
        .filter_map(|line| {
            let cells: Vec<&str> = line
                .trim()
                .trim_matches('|')
                .split('|')
                .map(str::trim)
                .collect();
            let offset = cells.first()?.parse::<usize>().ok()?;
            let size = cells.get(1)?.parse::<usize>().ok()?;
            let name = cells
                .iter()
                .find_map(|c| c.strip_prefix('`')?.strip_suffix('`'))?;
            let name: &'static str = Box::leak(name.to_owned().into_boxed_str());
            Some(Field { name, offset, size })
        })
        .collect()
}

#[test]
fn docs_sensor_frame_table_matches_the_code() {
    assert_eq!(doc_table("Sensor frame"), layout::SENSOR_FRAME_FIELDS);
}

#[test]
fn docs_command_frame_table_matches_the_code() {
    assert_eq!(doc_table("Command frame"), layout::COMMAND_FRAME_FIELDS);
}

#[test]
fn docs_mux_table_matches_the_code() {
    let doc = include_str!("../../docs/protocol.md");
    let section = doc
        .split("\n## ")
        .find(|s| s.starts_with("Multiplexed slot"))
        .expect("mux section");
    let mut ids = Vec::new();
    for line in section.lines() {
        let cells: Vec<&str> = line
            .trim()
            .trim_matches('|')
            .split('|')
            .map(str::trim)
            .collect();
        if let Some(hex) = cells.first().and_then(|c| c.strip_prefix("0x")) {
            let id = u8::from_str_radix(hex, 16).expect("hex id");
            let name = cells
                .get(1)
                .and_then(|c| c.strip_prefix('`')?.strip_suffix('`'))
                .expect("name");
            let known =
                MuxId::from_wire(id).unwrap_or_else(|| panic!("doc lists unknown id {id:#04x}"));
            assert_eq!(format!("{known:?}"), name, "id {id:#04x}");
            ids.push(known);
        }
    }
    assert_eq!(ids, MUX_CYCLE, "the doc lists every id, in cycle order");
}

#[test]
fn a_command_frame_from_an_independent_encoder_decodes() {
    // Made by Python's standard library, not our encoder:
    // body = bytes([0xC3, 0x3C, 2, 7]) + struct.pack('<I', 0x12345678) + bytes([1])
    //        + struct.pack('<5H', 1500, 1400, 1600, 1450, 1700)
    // frame = body + struct.pack('<H', binascii.crc_hqx(body, 0xFFFF))
    let bytes = [
        0xC3, 0x3C, 0x02, 0x07, 0x78, 0x56, 0x34, 0x12, 0x01, 0xDC, 0x05, 0x78, 0x05, 0x40, 0x06,
        0xAA, 0x05, 0xA4, 0x06, 0xAF, 0x08,
    ];
    let c = CommandFrame::decode(&bytes).expect("independently encoded frame decodes");
    assert_eq!(
        c,
        CommandFrame {
            seq: 7,
            frame_time_us: 0x1234_5678,
            mode: Mode::Autonomous,
            servo_us: [1500, 1400, 1600, 1450, 1700]
        }
    );
    // The 17-byte version-1 frame (before the echoed time) is refused for its version.
    let v1 = [
        0xC3, 0x3C, 0x01, 0x07, 0x01, 0xDC, 0x05, 0x78, 0x05, 0x40, 0x06, 0xAA, 0x05, 0xA4, 0x06,
        0xD5, 0x31,
    ];
    let mut dec = StreamDecoder::<CommandFrame>::new();
    assert_eq!(
        dec.feed(&v1).collect::<Vec<_>>(),
        [Err(FrameError::Version { found: 1 })]
    );
}
