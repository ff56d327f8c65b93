//! Strategies shared by the protocol's property tests.
#![allow(dead_code)]

use heli_protocol::*;
use proptest::prelude::*;

pub fn mode() -> impl Strategy<Value = Mode> {
    prop_oneof![
        Just(Mode::Manual),
        Just(Mode::Autonomous),
        Just(Mode::Failsafe)
    ]
}

prop_compose! {
    pub fn gps()(ecef_cm in any::<[i32; 3]>(), ecef_vel_cmps in any::<[i32; 3]>(),
                 p_acc_cm in any::<u16>(), s_acc_cmps in any::<u16>(), fix in any::<u8>(),
                 flags in any::<u8>(), num_sv in any::<u8>(), itow_ms in any::<u32>(),
                 offset_us in any::<i32>()) -> GpsField {
        GpsField { ecef_cm, ecef_vel_cmps, p_acc_cm, s_acc_cmps, fix, flags, num_sv, itow_ms, offset_us }
    }
}

prop_compose! {
    pub fn sensor_frame()(seq in any::<u8>(), mode in mode(), status in any::<u8>(), fresh in any::<u8>(),
                          imu_message in any::<[u8; 31]>(), imu_mcu_time_us in any::<u32>(),
                          mag_counts in any::<[i16; 3]>(), mag_offset_us in any::<i32>(),
                          d1 in any::<u16>(), d2 in any::<u16>(), baro_offset_us in any::<i32>(),
                          gps in gps(), switches in any::<u8>(), pwm_us in any::<[u16; 6]>(),
                          mux_id in any::<u8>(), mux_value in any::<u16>()) -> SensorFrame {
        SensorFrame {
            seq, mode, status: Status(status & Status::MASK), fresh: Fresh(fresh), imu_message,
            imu_mcu_time_us, mag: MagField { counts: mag_counts, offset_us: mag_offset_us },
            baro: BaroField { d1, d2, offset_us: baro_offset_us }, gps, switches, pwm_us,
            mux: MuxSlot { id: mux_id, value: mux_value },
        }
    }
}

prop_compose! {
    pub fn command_frame()(seq in any::<u8>(), frame_time_us in any::<u32>(), mode in mode(), servo_us in any::<[u16; 5]>()) -> CommandFrame {
        CommandFrame { seq, frame_time_us, mode, servo_us }
    }
}

/// A frame whose every field differs, for tests that look at offsets.
pub fn distinct_sensor_frame(seq: u8) -> SensorFrame {
    let mut imu_message = [0u8; 31];
    for (k, b) in imu_message.iter_mut().enumerate() {
        *b = 0x80 + k as u8;
    }
    SensorFrame {
        seq,
        mode: Mode::Autonomous,
        status: Status(Status::BARO_CALIBRATED),
        fresh: Fresh(Fresh::MAG_FRESH | Fresh::MAG_VALID | Fresh::GPS_VALID),
        imu_message,
        imu_mcu_time_us: 0x0403_0201,
        mag: MagField {
            counts: [-2, 3000, -30000],
            offset_us: -3650,
        },
        baro: BaroField {
            d1: 16460,
            d2: 27856,
            offset_us: -41_000,
        },
        gps: GpsField {
            ecef_cm: [420_000_000, 17_000_000, 470_000_000],
            ecef_vel_cmps: [-120, 35, 7],
            p_acc_cm: 250,
            s_acc_cmps: 40,
            fix: 3,
            flags: 0x0D,
            num_sv: 9,
            itow_ms: 123_456_000,
            offset_us: -180_250,
        },
        switches: 0b0011,
        pwm_us: [1500, 1510, 1420, 1490, 1800, 1900],
        mux: MuxSlot::new(MuxId::BaroW1, 46940),
    }
}
