//! The radio UART of the virtual MCU as a byte pipe: the board's DOWNLINK bytes reach the ground,
//! the ground's bytes come up in UPLINK frames beside untouched sensor frames, and with the board
//! silent the ground hears the MCU's own heartbeat once a second.

mod common;

use common::*;
use heli_protocol::{
    CommandFrame, LinkDecoder, LinkEvent, Mode, RadioFrame, SensorFrame, DOWNLINK_SYNC,
    RADIO_FRAME_MAX, RADIO_PAYLOAD_MAX, UPLINK_SYNC,
};
use heli_vmcu::{HarnessConfig, VirtualMcu};

const MS: u64 = 1_000_000;

fn downlink(bytes: &[u8]) -> Vec<u8> {
    let mut f = RadioFrame::new();
    assert_eq!(f.stuff(bytes), bytes.len(), "one frame");
    let mut buf = [0u8; RADIO_FRAME_MAX];
    let n = f.encode(DOWNLINK_SYNC, &mut buf);
    buf[..n].to_vec()
}

/// Every 21-byte MAVLink 2 HEARTBEAT from the MCU in `bytes` (STX FD, length 9, message id 0),
/// with the time of its first byte.
fn heartbeats(bytes: &[(u64, u8)]) -> Vec<(u64, [u8; 21])> {
    let mut out = Vec::new();
    let mut k = 0;
    while k + 21 <= bytes.len() {
        let w: Vec<u8> = bytes[k..k + 21].iter().map(|b| b.1).collect();
        if w[0] == 0xFD && w[1] == 9 && w[7..10] == [0, 0, 0] {
            out.push((bytes[k].0, w.try_into().expect("21")));
            k += 21;
        } else {
            k += 1;
        }
    }
    out
}

#[test]
fn the_radio_relays_both_ways_and_heartbeats_when_the_board_stops() {
    let mut vm = VirtualMcu::new(HarnessConfig::default());
    inject_all(&mut vm, 5);
    let stop_ns = 2_500 * MS;
    let (noise_from, noise_to) = (500 * MS, 1_500 * MS);
    let mut decoder = LinkDecoder::<SensorFrame>::new(UPLINK_SYNC);
    let (mut frames, mut up, mut sent_down, mut garbage) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut radio: Vec<(u64, u8)> = Vec::new();
    let mut x = 0x2545_F491u32;
    let mut t = 0;
    while t < 5_000 * MS {
        t += MS;
        if (noise_from..noise_to).contains(&t) && t % (10 * MS) == 0 {
            // 40 bytes every 10 ms: 4 000 B/s, under the uplink's 4 800, lookalikes included.
            let mut g: Vec<u8> = (0..32)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 17;
                    x ^= x << 5;
                    x as u8
                })
                .collect();
            g.extend_from_slice(&[0xA5, 0x5A, 0x01, 0x7D, 0xC3, 0x3C, 0x02, 0xE1]);
            vm.inject_radio(t, &g);
            garbage.extend_from_slice(&g);
        }
        let bytes: Vec<u8> = vm.run_until(t).iter().map(|b| b.byte).collect();
        let mut events = Vec::new();
        decoder.feed(&bytes, |e| events.push(e));
        for e in events {
            match e {
                LinkEvent::Frame(f) => {
                    if t < stop_ns {
                        let cmd = CommandFrame {
                            seq: f.seq,
                            frame_time_us: f.imu_mcu_time_us,
                            mode: Mode::Autonomous,
                            servo_us: [1500; 5],
                        };
                        let payload = format!("daemon says {} ", f.seq).into_bytes();
                        let mut out = cmd.encode().to_vec();
                        out.extend_from_slice(&downlink(&payload));
                        vm.send_to_mcu(t + 2 * MS, &out);
                        sent_down.extend_from_slice(&payload);
                    }
                    frames.push((t, f));
                }
                LinkEvent::Radio(r) => {
                    let mut b = [0u8; RADIO_PAYLOAD_MAX];
                    let n = r.unstuff(&mut b).expect("unstuffs");
                    up.extend_from_slice(&b[..n]);
                }
                other => panic!("the board saw {other:?}"),
            }
        }
        radio.extend(vm.take_radio_out().iter().map(|b| (b.t_ns, b.byte)));
    }
    // Sensor frames: none lost, garbage or not.
    for w in frames.windows(2) {
        assert_eq!(
            w[1].1.seq,
            w[0].1.seq.wrapping_add(1),
            "a frame lost at {} ns",
            w[1].0
        );
    }
    assert!(frames.len() >= 370, "{} frames in 5 s", frames.len());
    // Up: the ground's bytes, all of them, in order.
    assert_eq!(up, garbage);
    // Down: after the boot heartbeat, exactly the board's payloads until it stopped.
    let bytes: Vec<u8> = radio.iter().map(|b| b.1).collect();
    let text_at = bytes
        .windows(11)
        .position(|w| w == b"daemon says")
        .expect("the board's bytes reached the radio");
    let stop_at = radio
        .iter()
        .position(|b| b.0 > stop_ns + 20 * MS)
        .expect("bytes after the stop");
    let during = &bytes[text_at..stop_at];
    assert!(
        sent_down.starts_with(during) || during.starts_with(&sent_down),
        "down bytes verbatim"
    );
    assert!(
        during.len() + 100 >= sent_down.len(),
        "{} of {}",
        during.len(),
        sent_down.len()
    );
    assert!(vm.mcu().config().command_timeout_us == 40_000);
    // The board silent: the MCU's own heartbeat, within 40 ms + a period, then once a second.
    let hb: Vec<(u64, [u8; 21])> = heartbeats(&radio[stop_at..]);
    assert!(hb.len() >= 2, "{} heartbeats after the stop", hb.len());
    assert!(
        hb[0].0 - stop_ns < 100 * MS,
        "first {} ms after the stop",
        (hb[0].0 - stop_ns) / MS
    );
    let gap = hb[1].0 - hb[0].0;
    assert!((990 * MS..1_020 * MS).contains(&gap), "{gap} ns apart");
    for (_, h) in &hb {
        assert_eq!(h[14], 4, "MAV_TYPE_HELICOPTER");
        assert_eq!(h[10..14], 2u32.to_le_bytes(), "custom mode 2: failsafe");
        assert_eq!(h[17], 5, "MAV_STATE_CRITICAL");
    }
    assert_eq!(
        heartbeats(&radio[text_at..stop_at]).len(),
        0,
        "no MCU heartbeat while the board speaks"
    );
    assert_eq!(vm.mcu().health().commands_rejected, 0);
}
