//! Tests of the main loop, driving it through the same channels the interrupt handlers fill.

extern crate std;
use std::boxed::Box;
use std::vec::Vec;

use heli_protocol::{CommandFrame, Fresh, Mode, MuxId, SensorFrame, Status, MUX_CYCLE};
use heli_sensors::gx1::Gx1Message0C;
use heli_sensors::hmr2300::Hmr2300Sample;
use heli_sensors::ubx::{GpsFix, NavSol, UbxPayload};

use super::*;
use crate::handoff::Producer;

const DATASHEET_W: [u16; 4] = [46940, 40217, 25172, 47212];

/// The channels and the producers the interrupt handlers would own.
struct Rig {
    ch: &'static Channels,
    imu: Producer<'static, IMU_BUF>,
    gps: Producer<'static, GPS_BUF>,
    mag: Producer<'static, MAG_BUF>,
    baro: Producer<'static, 4>,
    pwm: Vec<Producer<'static, 2>>,
    mcu: Mcu,
    ticks: u16,
}

fn publish<const N: usize>(p: &mut Producer<'static, N>, bytes: &[u8], t_us: u32) {
    for (k, b) in bytes.iter().enumerate() {
        p.write(k, *b);
    }
    p.publish(bytes.len(), t_us);
}

impl Rig {
    fn new() -> Self {
        let ch: &'static Channels = Box::leak(Box::new(Channels::new()));
        let mut mcu = Mcu::new(Config::default());
        mcu.set_baro_calibration(DATASHEET_W);
        Self {
            ch,
            imu: ch.imu.producer().expect("imu"),
            gps: ch.gps.producer().expect("gps"),
            mag: ch.mag.producer().expect("mag"),
            baro: ch.baro.producer().expect("baro"),
            pwm: ch.pwm.iter().map(|b| b.producer().expect("pwm")).collect(),
            mcu,
            ticks: 100,
        }
    }

    /// An IMU message whose first byte arrived at `t_us`, ticks advancing by one period.
    fn imu(&mut self, t_us: u32) -> Option<SensorFrame> {
        self.ticks = self.ticks.wrapping_add(2);
        let m = Gx1Message0C {
            accel: [0, 0, -3855],
            timer_ticks: self.ticks,
            ..Default::default()
        };
        publish(&mut self.imu, &m.encode(), t_us);
        self.service(t_us + 8_100)
    }

    fn service(&mut self, now_us: u32) -> Option<SensorFrame> {
        self.mcu
            .service(self.ch, now_us)
            .map(|bytes| SensorFrame::decode(&bytes).expect("the MCU's frames decode"))
    }

    fn mag(&mut self, counts: [i16; 3], t_us: u32) {
        let s = Hmr2300Sample {
            x: counts[0],
            y: counts[1],
            z: counts[2],
        };
        publish(&mut self.mag, &s.encode(), t_us);
    }

    fn gps(&mut self, t_us: u32) {
        let sol = NavSol {
            itow_ms: 1000,
            ftow_ns: 0,
            week: 2000,
            gps_fix: GpsFix::Fix3D,
            flags: 0x0D,
            ecef_cm: [420_000_000, 17_000_000, 470_000_000],
            p_acc_cm: 70_000,
            ecef_vel_cmps: [1, -2, 3],
            s_acc_cmps: 40,
            pdop: 150,
            reserved1: 0,
            num_sv: 7,
            reserved2: 0,
        };
        let mut out = [0u8; 64];
        let n = sol.encode_frame(&mut out).expect("fits");
        publish(&mut self.gps, &out[..n], t_us);
    }

    fn pwm(&mut self, channel: usize, width: u16, t_us: u32) {
        publish(&mut self.pwm[channel], &width.to_le_bytes(), t_us);
    }

    /// The board's answer to frame `f`, validated at `now_us`.
    fn command(&mut self, f: &SensorFrame, mode: Mode, servo_us: [u16; 5], now_us: u32) {
        self.mcu.on_link_bytes(
            &CommandFrame {
                seq: f.seq,
                frame_time_us: f.imu_mcu_time_us,
                mode,
                servo_us,
            }
            .encode(),
            now_us,
        );
    }
}

#[test]
fn each_sensor_is_timestamped_relative_to_the_imu_message() {
    let mut rig = Rig::new();
    rig.mag([3000, -20, 6000], 96_350);
    rig.gps(20_000);
    publish(&mut rig.baro, &[0x4C, 0x40, 0xD0, 0x6C], 59_000);
    let f = rig.imu(100_000).expect("a frame per valid IMU message");
    assert_eq!(f.imu_mcu_time_us, 100_000);
    assert_eq!(f.mag.counts, [3000, -20, 6000]);
    assert_eq!(f.mag.offset_us, -3650);
    assert_eq!(
        (f.baro.d1, f.baro.d2, f.baro.offset_us),
        (16460, 27856, -41_000)
    );
    assert_eq!(f.gps.ecef_cm, [420_000_000, 17_000_000, 470_000_000]);
    assert_eq!(f.gps.p_acc_cm, u16::MAX, "700 m accuracy saturates");
    assert_eq!(
        (f.gps.fix, f.gps.flags, f.gps.num_sv, f.gps.offset_us),
        (3, 0x0D, 7, -80_000)
    );
    assert!(f
        .fresh
        .contains(Fresh::MAG_FRESH | Fresh::BARO_FRESH | Fresh::GPS_FRESH));
    assert!(f
        .fresh
        .contains(Fresh::MAG_VALID | Fresh::BARO_VALID | Fresh::GPS_VALID));
    assert!(f.status.contains(Status::BARO_CALIBRATED));
    assert_eq!(f.imu_message, {
        let m = Gx1Message0C {
            accel: [0, 0, -3855],
            timer_ticks: 102,
            ..Default::default()
        };
        m.encode()
    });
}

#[test]
fn repeats_are_not_fresh_and_old_samples_go_stale() {
    let mut rig = Rig::new();
    rig.mag([1, 2, 3], 1_000);
    let first = rig.imu(5_000).expect("frame");
    assert!(first.fresh.contains(Fresh::MAG_FRESH | Fresh::MAG_VALID));
    let second = rig.imu(18_333).expect("frame");
    assert!(
        !second.fresh.contains(Fresh::MAG_FRESH),
        "same sample again"
    );
    assert!(
        second.fresh.contains(Fresh::MAG_VALID),
        "27 ms old: still valid"
    );
    assert_eq!(
        second.mag.offset_us,
        1_000 - 18_333,
        "offset from the new IMU message"
    );
    let later = rig.imu(60_000).expect("frame");
    assert!(!later.fresh.contains(Fresh::MAG_VALID), "67 ms old: stale");
    assert!(!later.fresh.contains(Fresh::GPS_VALID), "never received");
}

#[test]
fn a_bad_imu_checksum_sends_nothing_and_flags_the_gap() {
    let mut rig = Rig::new();
    rig.imu(0).expect("frame");
    let mut bad = Gx1Message0C::default().encode();
    bad[30] ^= 1;
    publish(&mut rig.imu, &bad, 13_333);
    assert!(rig.service(21_000).is_none());
    assert_eq!(rig.mcu.health().imu_checksum_errors, 1);
    rig.ticks = rig.ticks.wrapping_add(2); // the lost message's ticks
    let f = rig.imu(26_666).expect("frame");
    assert!(f.status.contains(Status::IMU_GAP));
    assert_eq!(
        rig.mcu.health().imu_missed,
        1,
        "the TimerTicks jumped two periods"
    );
    let g = rig.imu(40_000).expect("frame");
    assert!(
        !g.status.contains(Status::IMU_GAP),
        "the flag is for one frame"
    );
}

#[test]
fn every_frame_gets_the_next_sequence_number_and_mux_value() {
    let mut rig = Rig::new();
    let frames: Vec<SensorFrame> = (0..30u32).filter_map(|k| rig.imu(k * 13_333)).collect();
    assert_eq!(frames.len(), 30);
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.seq, k as u8);
        assert_eq!(f.mux.kind(), Some(MUX_CYCLE[k % MUX_CYCLE.len()]));
    }
    assert_eq!(frames[0].mux.value, DATASHEET_W[0]);
    assert_eq!(frames[3].mux.value, DATASHEET_W[3]);
    let fw = frames
        .iter()
        .find(|f| f.mux.kind() == Some(MuxId::FirmwareVersion))
        .expect("in cycle");
    assert_eq!(fw.mux.value, 0x0001);
}

#[test]
fn corrupt_sensor_messages_are_counted_and_the_last_good_sample_kept() {
    let mut rig = Rig::new();
    rig.mag([10, 20, 30], 1_000);
    rig.gps(1_000);
    rig.imu(5_000).expect("frame");
    publish(&mut rig.mag, &[0, 10, 0, 20, 0, 30, 0x0A], 6_000); // terminator wrong
    publish(
        &mut rig.mag,
        &Hmr2300Sample {
            x: 31_000,
            y: 0,
            z: 0,
        }
        .encode(),
        12_000,
    ); // beyond ±2 G
    let mut gps = [0u8; 64];
    let n = NavSol {
        ..decode_nav_sol_default()
    }
    .encode_frame(&mut gps)
    .expect("fits");
    gps[n - 1] ^= 0xFF;
    publish(&mut rig.gps, &gps[..n], 7_000);
    publish(&mut rig.baro, &[0xFF, 0xFF, 0xD0, 0x6C], 8_000); // D1 stuck at 0xFFFF
    let f = rig.imu(18_333).expect("frame");
    let h = rig.mcu.health();
    assert_eq!(
        (
            h.mag_frame_errors,
            h.gps_checksum_errors,
            h.baro_range_errors
        ),
        (1, 1, 1),
        "the second mag sample replaced the first unread"
    );
    assert_eq!(f.mag.counts, [10, 20, 30], "last good sample kept");
    assert_eq!(f.gps.offset_us, 1_000 - 18_333);
}

fn decode_nav_sol_default() -> NavSol {
    NavSol {
        itow_ms: 0,
        ftow_ns: 0,
        week: 0,
        gps_fix: GpsFix::NoFix,
        flags: 0,
        ecef_cm: [0; 3],
        p_acc_cm: 0,
        ecef_vel_cmps: [0; 3],
        s_acc_cmps: 0,
        pdop: 0,
        reserved1: 0,
        num_sv: 0,
        reserved2: 0,
    }
}

#[test]
fn commands_fly_the_servos_until_they_stop_for_40_ms() {
    let mut rig = Rig::new();
    for k in 0..5 {
        rig.pwm(k, 1400 + 10 * k as u16, 0);
    }
    rig.pwm(5, 1900, 0); // mode switch: autonomous allowed
    let f = rig.imu(0).expect("frame");
    assert_eq!(f.mode, Mode::Failsafe, "no command yet: the pilot flies");
    let out = rig.mcu.servo_outputs(rig.ch, 1_000);
    assert_eq!(out.mode, Mode::Failsafe);
    assert_eq!(
        out.widths_us,
        [1400, 1410, 1420, 1430, 1440],
        "pass-through"
    );
    rig.command(&f, Mode::Autonomous, [1500, 1600, 2500, 900, 1700], 10_000);
    let out = rig.mcu.servo_outputs(rig.ch, 10_000);
    assert_eq!(out.mode, Mode::Autonomous);
    assert_eq!(
        out.widths_us,
        [1500, 1600, 2000, 1000, 1700],
        "clamped to the limits"
    );
    assert_eq!(
        rig.mcu.servo_outputs(rig.ch, 50_000).mode,
        Mode::Autonomous,
        "40 ms after: still fine"
    );
    let out = rig.mcu.servo_outputs(rig.ch, 50_001);
    assert_eq!(
        out.mode,
        Mode::Failsafe,
        "more than 40 ms without a command"
    );
    assert_eq!(out.widths_us, [1400, 1410, 1420, 1430, 1440]);
    assert_eq!(rig.mcu.health().failsafe_entries, 1);
}

#[test]
fn the_pilot_switch_overrides_the_board() {
    let mut rig = Rig::new();
    rig.pwm(5, 1100, 0); // manual
    rig.pwm(0, 1234, 0);
    let f = rig.imu(0).expect("frame");
    rig.command(&f, Mode::Autonomous, [1500; 5], 1_000);
    let out = rig.mcu.servo_outputs(rig.ch, 2_000);
    assert_eq!(out.mode, Mode::Manual);
    assert_eq!(out.widths_us[0], 1234);
    assert_eq!(
        rig.imu(13_333).expect("frame").mode,
        Mode::Manual,
        "the frame reports it"
    );
}

#[test]
fn the_board_can_ask_for_failsafe() {
    let mut rig = Rig::new();
    let f = rig.imu(0).expect("frame");
    rig.command(&f, Mode::Failsafe, [1500; 5], 1_000);
    assert_eq!(rig.mcu.servo_outputs(rig.ch, 2_000).mode, Mode::Failsafe);
}

#[test]
fn stale_and_corrupt_commands_are_rejected_and_counted() {
    let mut rig = Rig::new();
    let frames: Vec<SensorFrame> = (0..10u32)
        .map(|k| rig.imu(k * 13_333).expect("frame"))
        .collect();
    let last = frames[9];
    rig.command(&frames[4], Mode::Autonomous, [1500; 5], 128_100);
    assert_eq!(
        rig.mcu.health().commands_rejected,
        1,
        "answers a frame 5 periods (66.7 ms) old"
    );
    let mut bad = CommandFrame {
        seq: last.seq,
        frame_time_us: last.imu_mcu_time_us,
        mode: Mode::Autonomous,
        servo_us: [1500; 5],
    }
    .encode();
    bad[10] ^= 0x40;
    rig.mcu.on_link_bytes(&bad, 200_000);
    assert_eq!(rig.mcu.health().commands_rejected, 2);
    assert_eq!(
        rig.mcu.servo_outputs(rig.ch, 200_001).mode,
        Mode::Failsafe,
        "neither was applied"
    );
}

/// Issue 12, finding 1: a board stalled for 3.4 s answers frames 256, 257, 258 frames old whose 8-bit
/// `seq` is that of the last 3 frames sent; the old `seq`-age check (`(last − seq) mod 256 < 3`)
/// took them for current. The echoed IMU time and the MCU's record of what it sent refuse them, and
/// count them, however `seq` wrapped.
#[test]
fn a_command_answering_a_frame_256_or_more_frames_old_is_refused_however_seq_wrapped() {
    let mut rig = Rig::new();
    rig.pwm(5, 1900, 0); // mode switch: autonomous allowed
    let frames: Vec<SensorFrame> = (0..600u32)
        .map(|k| rig.imu(k * 13_333).expect("a frame per IMU message"))
        .collect();
    let last = *frames.last().expect("frames");
    let now = last.imu_mcu_time_us + 9_000; // just after the newest frame went out
    for age in [256usize, 257, 258, 259, 300, 512, 513, 514] {
        let old = frames[frames.len() - 1 - age];
        if age <= 258 || (512..=514).contains(&age) {
            assert!(
                last.seq.wrapping_sub(old.seq) < 3,
                "{age}: the old check would have applied it"
            );
        }
        let rejected = rig.mcu.health().commands_rejected;
        rig.command(&old, Mode::Autonomous, [1600; 5], now);
        assert_eq!(
            rig.mcu.health().commands_rejected,
            rejected + 1,
            "a command answering a frame {age} frames ({} ms) old is counted",
            age as u32 * 13_333 / 1000
        );
        assert_eq!(rig.mcu.last_command(), None, "{age}: and not applied");
    }
    // Nor is the old frame's seq with the new frame's time, or the other way round: the pair names it.
    let wrapped = frames[frames.len() - 1 - 256];
    assert_eq!(wrapped.seq, last.seq);
    for (seq, frame_time_us) in [
        (frames[frames.len() - 2].seq, last.imu_mcu_time_us),
        (last.seq, wrapped.imu_mcu_time_us),
        (last.seq, last.imu_mcu_time_us + 1),
    ] {
        rig.mcu.on_link_bytes(
            &CommandFrame {
                seq,
                frame_time_us,
                mode: Mode::Autonomous,
                servo_us: [1600; 5],
            }
            .encode(),
            now,
        );
        assert_eq!(rig.mcu.last_command(), None, "{seq} {frame_time_us}");
    }
    assert_eq!(rig.mcu.health().commands_rejected, 11);
    assert_eq!(rig.mcu.servo_outputs(rig.ch, now).mode, Mode::Failsafe);
    // The answer to the newest frame is applied.
    rig.command(&last, Mode::Autonomous, [1600; 5], now);
    assert_eq!(
        rig.mcu.last_command().map(|(c, t)| (c.seq, t)),
        Some((last.seq, now))
    );
    assert_eq!(rig.mcu.servo_outputs(rig.ch, now).mode, Mode::Autonomous);
    assert_eq!(rig.mcu.health().commands_rejected, 11);
}

/// The age is time on the MCU's clock from the answered frame's IMU message: 40 ms is applied,
/// 40 ms + 1 µs is not, whatever the number of frames in between (also across the clock's wrap).
#[test]
fn a_command_is_applied_up_to_40_ms_after_its_frame_and_not_after() {
    for start in [0u32, u32::MAX - 20_000] {
        for (age_us, applied) in [(9_000u32, true), (40_000, true), (40_001, false)] {
            let mut rig = Rig::new();
            let f = rig.imu(start).expect("frame");
            let now = start.wrapping_add(age_us);
            rig.command(&f, Mode::Autonomous, [1500; 5], now);
            assert_eq!(
                rig.mcu.last_command().is_some(),
                applied,
                "start {start}, {age_us} µs"
            );
            assert_eq!(rig.mcu.health().commands_rejected, u32::from(!applied));
        }
    }
    // Three frames back (the old check refused it) is applied when it is within 40 ms: frames that
    // came in a burst after an IMU gap.
    let mut rig = Rig::new();
    let burst: Vec<SensorFrame> = (0..4u32)
        .map(|k| rig.imu(100_000 + k * 8_200).expect("frame"))
        .collect();
    rig.command(&burst[0], Mode::Autonomous, [1500; 5], 135_000);
    assert!(rig.mcu.last_command().is_some());
}

#[test]
fn a_flood_of_garbage_on_the_link_changes_nothing_but_counters() {
    let mut rig = Rig::new();
    let f = rig.imu(0).expect("frame");
    rig.command(&f, Mode::Autonomous, [1600; 5], 1_000);
    let junk: Vec<u8> = (0..20_000u32)
        .map(|k| (k.wrapping_mul(2_654_435_761) >> 24) as u8)
        .collect();
    for chunk in junk.chunks(97) {
        rig.mcu.on_link_bytes(chunk, 2_000);
    }
    let out = rig.mcu.servo_outputs(rig.ch, 3_000);
    assert_eq!((out.mode, out.widths_us), (Mode::Autonomous, [1600; 5]));
    let f = (1..=22u32)
        .filter_map(|k| rig.imu(k * 13_333))
        .find(|f| f.mux.kind() == Some(MuxId::LinkBytesDropped));
    assert!(f.expect("in the cycle").mux.value > 19_000);
}

#[test]
fn a_silent_imu_still_gets_frames_out_on_the_mcu_clock() {
    let mut rig = Rig::new();
    rig.imu(0).expect("frame");
    assert!(rig.service(30_000).is_none(), "within the IMU timeout");
    let hb = rig.service(40_001).expect("heartbeat frame after 40 ms");
    assert!(hb.status.contains(Status::IMU_GAP));
    assert_eq!(hb.imu_message, [0; 31]);
    assert!(rig.service(45_000).is_none());
    assert!(rig.service(53_400).is_some(), "then every IMU period");
}

#[test]
fn switches_are_reported_once_stable() {
    let mut rig = Rig::new();
    let mut sw = rig.ch.switches.producer().expect("switches");
    publish(&mut sw, &[0b0011], 1_000);
    assert_eq!(
        rig.imu(10_000).expect("frame").switches,
        0,
        "9 ms: bouncing may not be over"
    );
    assert_eq!(rig.imu(23_333).expect("frame").switches, 0b0011);
}

#[test]
fn heartbeats_keep_75_hz_when_polled_at_1_khz() {
    let mut rig = Rig::new();
    rig.imu(0).expect("frame");
    let heartbeats = (1..=2_000u32)
        .filter(|ms| rig.service(ms * 1_000 + 300).is_some())
        .count();
    // Due from 40 ms, then every 13 333 µs: 148 in the remaining 1.96 s.
    assert_eq!(heartbeats, 148);
}

#[test]
fn no_pulse_until_a_channel_has_had_a_signal() {
    let mut rig = Rig::new();
    rig.pwm(2, 1300, 0);
    let out = rig.mcu.servo_outputs(rig.ch, 1_000);
    assert_eq!(out.widths_us, [0, 0, 1300, 0, 0]);
}

// ---- The radio relay (issue 14) ----

use crate::radio::{self, RADIO_RX_RING, RADIO_TX_RING};
use heli_protocol::{
    LinkDecoder, LinkEvent, RadioFrame, DOWNLINK_SYNC, RADIO_FRAME_MAX, RADIO_PAYLOAD_MAX,
    UPLINK_SYNC,
};

/// DOWNLINK frames carrying `bytes`, as the daemon writes them.
fn downlink(mut bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while !bytes.is_empty() {
        let mut f = RadioFrame::new();
        let n = f.stuff(bytes);
        bytes = &bytes[n..];
        let mut buf = [0u8; RADIO_FRAME_MAX];
        let len = f.encode(DOWNLINK_SYNC, &mut buf);
        out.extend_from_slice(&buf[..len]);
    }
    out
}

fn drain_tx(rig: &mut Rig) -> Vec<u8> {
    let mut out = Vec::new();
    let mut buf = [0u8; 64];
    loop {
        let n = rig.mcu.radio().take_tx(&mut buf);
        if n == 0 {
            return out;
        }
        out.extend_from_slice(&buf[..n]);
    }
}

/// MAVLink messages parsed (by the `mavlink` crate) out of radio bytes.
fn mavlink_messages(
    bytes: &[u8],
) -> Vec<(mavlink::MavHeader, mavlink::dialects::common::MavMessage)> {
    let mut reader = mavlink::MavlinkReader::new(bytes);
    let mut out = Vec::new();
    while let Ok(m) =
        reader.read_message::<mavlink::dialects::common::MavMessage>(mavlink::MavlinkVersion::V2)
    {
        out.push(m);
    }
    out
}

#[test]
fn mcrf4xx_check_value_is_the_catalogued_one() {
    let crc = b"123456789"
        .iter()
        .fold(0xFFFF, |c, &b| radio::crc_accumulate(c, b));
    assert_eq!(crc, 0x6F91, "CRC-16/MCRF4XX check value");
}

#[test]
fn the_mcus_heartbeat_is_the_mavlink_crates_heartbeat_byte_for_byte() {
    use mavlink::dialects::common::{
        MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
    };
    for (sys, comp, seq, in_air) in [
        (1u8, 1u8, 0u8, false),
        (42, 190, 255, true),
        (7, 1, 9, true),
    ] {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED;
        if in_air {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 2,
            mavtype: MavType::MAV_TYPE_HELICOPTER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
            base_mode: base,
            system_status: MavState::MAV_STATE_CRITICAL,
            mavlink_version: 3,
        });
        let header = mavlink::MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: seq,
        };
        let mut expected = Vec::new();
        mavlink::write_v2_msg(&mut expected, header, &msg).expect("encodes");
        let ours = radio::encode_heartbeat(sys, comp, seq, in_air);
        assert_eq!(
            ours.as_slice(),
            expected.as_slice(),
            "sys {sys} comp {comp} seq {seq}"
        );
        let parsed = mavlink_messages(&ours);
        assert_eq!(parsed.len(), 1);
        assert_eq!(parsed[0].1, msg);
    }
}

#[test]
fn downlink_bytes_reach_the_radio_verbatim_beside_commands() {
    let mut rig = Rig::new();
    let f = rig.imu(10_000).expect("frame");
    let boot = drain_tx(&mut rig);
    assert_eq!(
        mavlink_messages(&boot).len(),
        1,
        "the MCU's own heartbeat: silent since boot"
    );
    // Every byte value, the reserved ones included, in frames around a command.
    let ground: Vec<u8> = (0..=255u8).chain(0..=255u8).collect();
    let (a, b) = (downlink(&ground[..170]), downlink(&ground[170..]));
    let cmd = CommandFrame {
        seq: f.seq,
        frame_time_us: f.imu_mcu_time_us,
        mode: Mode::Autonomous,
        servo_us: [1500; 5],
    };
    let mut stream = a;
    stream.extend_from_slice(&cmd.encode());
    stream.extend_from_slice(&b);
    // Split anywhere, as a UART hands bytes to the main loop.
    for chunk in stream.chunks(7) {
        rig.mcu.on_link_bytes(chunk, 20_000);
    }
    assert_eq!(rig.mcu.last_command().map(|c| c.0), Some(cmd));
    assert_eq!(rig.mcu.health().commands_rejected, 0);
    assert_eq!(drain_tx(&mut rig), ground);
    let s = rig.mcu.radio().stats();
    assert_eq!(
        (s.downlink_bytes, s.tx_dropped, s.downlink_errors),
        (512, 0, 0)
    );
}

#[test]
fn a_full_radio_ring_drops_and_counts_and_a_corrupt_downlink_is_no_rejected_command() {
    let mut rig = Rig::new();
    let ground = std::vec![0x41u8; RADIO_TX_RING + 100];
    rig.mcu.on_link_bytes(&downlink(&ground), 1_000);
    let s = rig.mcu.radio().stats();
    assert_eq!(s.downlink_bytes as usize, RADIO_TX_RING);
    assert_eq!(s.tx_dropped, 100);
    // A corrupted DOWNLINK frame is the ground link's loss only.
    let mut bad = downlink(b"hello");
    bad[6] ^= 0x01;
    rig.mcu.on_link_bytes(&bad, 2_000);
    assert_eq!(rig.mcu.radio().stats().downlink_errors, 1);
    assert_eq!(rig.mcu.health().commands_rejected, 0);
}

/// A radio receiving more garbage than 57600 baud can deliver: each sensor frame is followed by at
/// most one UPLINK frame, which carries the radio's bytes in order; the ring's overflow is dropped
/// and counted.
#[test]
fn radio_bytes_go_up_one_frame_per_sensor_frame_in_order() {
    let mut noisy = Rig::new();
    let mut decoder = LinkDecoder::<SensorFrame>::new(UPLINK_SYNC);
    let mut got = Vec::new();
    let mut sent = Vec::new();
    let mut x = 0x1234_5678u32;
    for k in 0..60u32 {
        let t = 10_000 + k * 13_333;
        // 100 bytes of garbage per period (more than 57600 baud delivers), the reserved ones too.
        let garbage: Vec<u8> = (0..100)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                if x.is_multiple_of(5) {
                    0xA5
                } else {
                    (x >> 8) as u8
                }
            })
            .collect();
        noisy.mcu.radio().on_rx_bytes(&garbage);
        sent.extend_from_slice(&garbage);
        assert!(noisy.imu(t).is_some());
        let mut up = [0u8; RADIO_FRAME_MAX];
        let n = noisy.mcu.radio().uplink_frame(&mut up);
        assert!(n <= RADIO_FRAME_MAX);
        assert_eq!(
            noisy.mcu.radio().uplink_frame(&mut up),
            0,
            "one per sensor frame"
        );
        decoder.feed(&up[..n], |e| {
            if let LinkEvent::Radio(r) = e {
                let mut out = [0u8; RADIO_PAYLOAD_MAX];
                let m = r.unstuff(&mut out).expect("unstuffs");
                got.extend_from_slice(&out[..m]);
            } else {
                panic!("unexpected {e:?}");
            }
        });
    }
    let s = noisy.mcu.radio().stats();
    assert!(s.rx_dropped > 0, "100 B per period overflow the bound");
    assert_eq!(s.rx_bytes + s.rx_dropped, sent.len() as u32);
    assert!(
        got.len() >= 60 * 32,
        "at least 32 bytes a period even all escaped: {}",
        got.len()
    );
    // What came up is a prefix-preserving subsequence: the kept bytes in their order.
    let mut it = sent.iter();
    assert!(got.iter().all(|g| it.any(|s| s == g)));
    const { assert!(RADIO_RX_RING >= 2 * RADIO_PAYLOAD_MAX) };
}

#[test]
fn garbage_on_the_radio_changes_no_sensor_frame() {
    let mut quiet = Rig::new();
    let mut noisy = Rig::new();
    for k in 0..40u32 {
        let t = 10_000 + k * 13_333;
        noisy
            .mcu
            .radio()
            .on_rx_bytes(&[0xA5, 0x5A, 0x01, 0xC3, 0x3C, 0x02, 0x7D, 0xFF]);
        let a = quiet.imu(t).expect("frame");
        let b = noisy.imu(t).expect("frame");
        assert_eq!(a, b, "period {k}");
        let mut up = [0u8; RADIO_FRAME_MAX];
        assert!(noisy.mcu.radio().uplink_frame(&mut up) > 0);
        assert_eq!(quiet.mcu.health(), noisy.mcu.health());
    }
}

#[test]
fn the_mcu_heartbeats_at_1_hz_only_while_the_daemon_is_silent() {
    let mut rig = Rig::new();
    // From boot the daemon is silent: heartbeats at once, then every second.
    let mut t = 10_000u32;
    let mut beats = Vec::new();
    while t < 3_000_000 {
        rig.imu(t);
        let bytes = drain_tx(&mut rig);
        for (h, m) in mavlink_messages(&bytes) {
            beats.push((t, h, m));
        }
        t += 13_333;
    }
    assert_eq!(beats.len(), 3, "0, 1, 2 s");
    for (k, (_, h, m)) in beats.iter().enumerate() {
        assert_eq!((h.system_id, h.component_id, h.sequence), (1, 1, k as u8));
        let mavlink::dialects::common::MavMessage::HEARTBEAT(hb) = m else {
            panic!("{m:?}")
        };
        assert_eq!(hb.custom_mode, 2);
        assert_eq!(
            hb.mavtype,
            mavlink::dialects::common::MavType::MAV_TYPE_HELICOPTER
        );
        assert_eq!(
            hb.system_status,
            mavlink::dialects::common::MavState::MAV_STATE_CRITICAL
        );
    }
    let gap = beats[1].0 - beats[0].0;
    assert!((1_000_000..1_000_000 + 13_334).contains(&gap), "{gap}");
    // The daemon answers every frame with a command and some MAVLink: the MCU keeps quiet and
    // relays the daemon's bytes only.
    let daemon_hb = [
        0xFDu8, 9, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0, 4, 0, 0, 3, 3, 0x11, 0x22,
    ];
    let end = t + 3_000_000;
    while t < end {
        let f = rig.imu(t).expect("frame");
        rig.command(&f, Mode::Autonomous, [1500; 5], t + 9_000);
        rig.mcu.on_link_bytes(&downlink(&daemon_hb), t + 9_100);
        let bytes = drain_tx(&mut rig);
        assert_eq!(bytes, daemon_hb, "only the daemon's bytes at {t}");
        t += 13_333;
    }
    assert_eq!(rig.mcu.radio().stats().heartbeats, 3);
    // The daemon dies: after the failsafe's 40 ms the MCU heartbeats again, at 1 Hz.
    let died = t;
    let mut first = None;
    let mut count = 0;
    while t < died + 2_500_000 {
        rig.imu(t);
        if !mavlink_messages(&drain_tx(&mut rig)).is_empty() {
            first.get_or_insert(t);
            count += 1;
        }
        t += 13_333;
    }
    let first = first.expect("heartbeat after the kill");
    assert!(
        first - died <= 40_000 + 2 * 13_333 + 8_100,
        "{} µs",
        first - died
    );
    assert_eq!(count, 3, "at once, 1 s and 2 s after");
    assert_eq!(rig.mcu.mode(), Mode::Failsafe);
}

/// The daemon's stream as the `mavlink` crate writes it: `n` ATTITUDE messages from `sys`/`comp`
/// whose payloads are all start bytes (0xFDFDFDFD is a finite f32).
fn daemon_stream(sys: u8, comp: u8, n: u8) -> Vec<u8> {
    use mavlink::dialects::common::{MavMessage, ATTITUDE_DATA};
    let fd = f32::from_bits(0xFDFD_FDFD);
    let mut out = Vec::new();
    for seq in 0..n {
        let header = mavlink::MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: seq,
        };
        let msg = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 0xFDFD_FDFD,
            roll: fd,
            pitch: fd,
            yaw: fd,
            rollspeed: fd,
            pitchspeed: fd,
            yawspeed: fd,
        });
        mavlink::write_v2_msg(&mut out, header, &msg).expect("encodes");
    }
    out
}

/// The MCU's own heartbeat takes the ids of the daemon's stream from the headers it relays, 1/1
/// until then: a stream from 42/190, payloads full of start bytes, entered mid-message and with a
/// DOWNLINK frame lost on the way, names 42/190 and never anything else; the heartbeat once the
/// daemon is silent carries them, and the bytes are relayed as they came.
#[test]
fn the_mcus_heartbeat_takes_the_ids_of_the_daemons_stream() {
    let mut rig = Rig::new();
    rig.imu(10_000).expect("frame");
    let boot = mavlink_messages(&drain_tx(&mut rig));
    assert_eq!(boot.len(), 1);
    assert_eq!((boot[0].0.system_id, boot[0].0.component_id), (1, 1));
    let stream = daemon_stream(42, 190, 30);
    // Entered 17 bytes into a message; frames of 40 bytes, the fifth corrupted.
    let mut t_us = 20_000;
    for (k, piece) in stream[17..].chunks(40).enumerate() {
        let mut frames = downlink(piece);
        if k == 4 {
            frames[6] ^= 0x01;
        }
        rig.mcu.on_link_bytes(&frames, t_us);
        rig.service(t_us); // the main loop: the daemon heard, the MCU's heartbeat re-armed
        t_us += 100;
        let ids = rig.mcu.radio().daemon_ids();
        assert!(
            ids.is_none() || ids == Some((42, 190)),
            "{ids:?} after frame {k}"
        );
    }
    assert_eq!(rig.mcu.radio().stats().downlink_errors, 1);
    assert_eq!(rig.mcu.radio().daemon_ids(), Some((42, 190)));
    drain_tx(&mut rig);
    rig.service(t_us + 50_000);
    let silent = mavlink_messages(&drain_tx(&mut rig));
    assert_eq!(silent.len(), 1, "the heartbeat");
    let (h, msg) = &silent[0];
    assert!(matches!(
        msg,
        mavlink::dialects::common::MavMessage::HEARTBEAT(_)
    ));
    assert_eq!((h.system_id, h.component_id), (42, 190));
}

/// The header peek alone: a signed message's 13 signature bytes are skipped (the next start is
/// where it is), a stream's first message (maybe found by a hunt) is not believed, and a byte
/// where a start was due sends it hunting again.
#[test]
fn the_header_peek_follows_message_boundaries() {
    let mut peek = radio::HeaderPeek::default();
    let feed = |peek: &mut radio::HeaderPeek, bytes: &[u8]| -> Vec<(u8, u8)> {
        bytes.iter().filter_map(|&b| peek.feed(b)).collect()
    };
    let mut signed = daemon_stream(7, 9, 1);
    signed[2] = 0x01;
    signed.extend_from_slice(&[0xFD; 13]);
    let mut stream = signed.clone();
    stream.extend_from_slice(&daemon_stream(42, 190, 2));
    assert_eq!(feed(&mut peek, &stream), std::vec![(42, 190), (42, 190)]);
    // After a signed one, framed: believed at once.
    let mut again = signed;
    again.extend_from_slice(&daemon_stream(3, 4, 1));
    assert_eq!(feed(&mut peek, &again), std::vec![(7, 9), (3, 4)]);
    // A stray byte where a start is due: the next message is found, not believed.
    let mut stray = std::vec![0x00];
    stray.extend_from_slice(&daemon_stream(5, 6, 2));
    assert_eq!(feed(&mut peek, &stray), std::vec![(5, 6)]);
    // Unknown incompat flags: no MAVLink 2 message.
    let mut odd = daemon_stream(8, 8, 1);
    odd[2] = 0x02;
    peek.lost();
    let mut s = daemon_stream(1, 2, 1);
    s.extend_from_slice(&odd);
    s.extend_from_slice(&daemon_stream(9, 9, 2));
    assert!(!feed(&mut peek, &s).contains(&(8, 8)));
}
