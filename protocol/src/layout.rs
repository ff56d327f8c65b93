//! Byte offsets of both frames: the single source of the layout.
//!
//! The encoders write at these offsets; the decoders read fields in this order; and a test compares
//! [`SENSOR_FRAME_FIELDS`] and [`COMMAND_FRAME_FIELDS`] with the tables in `docs/protocol.md`, so the
//! document cannot drift from the code. All multi-byte fields are little-endian except inside the
//! verbatim 3DM-GX1 message, which stays big-endian as the IMU sent it.

/// One field of a frame: where it starts and how many bytes it takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// The name used in `docs/protocol.md`.
    pub name: &'static str,
    /// Offset of the first byte from the start of the frame.
    pub offset: usize,
    /// Size in bytes.
    pub size: usize,
}

/// Sensor frame: sync marker `A5 5A`.
pub const S_SYNC: usize = 0;
/// Sensor frame: protocol version.
pub const S_VERSION: usize = 2;
/// Sensor frame: sequence counter (wraps at 256).
pub const S_SEQ: usize = 3;
/// Sensor frame: mode (bits 0-1) and status flags.
pub const S_STATUS: usize = 4;
/// Sensor frame: fresh (bits 0-2) and valid (bits 4-6) flags of magnetometer, barometer, GPS.
pub const S_FRESH: usize = 5;
/// Sensor frame: the verbatim 31-byte 3DM-GX1 0x0C reply.
pub const S_IMU_MESSAGE: usize = 6;
/// Sensor frame: MCU µs clock at the IMU message's first byte.
pub const S_IMU_MCU_TIME: usize = 37;
/// Sensor frame: HMR2300 X, Y, Z raw counts (i16 each).
pub const S_MAG_COUNTS: usize = 41;
/// Sensor frame: magnetometer sample's offset from the IMU message, µs.
pub const S_MAG_OFFSET: usize = 47;
/// Sensor frame: MS5534 D1 (pressure) word.
pub const S_BARO_D1: usize = 51;
/// Sensor frame: MS5534 D2 (temperature) word.
pub const S_BARO_D2: usize = 53;
/// Sensor frame: barometer D1 read-out's offset from the IMU message, µs.
pub const S_BARO_OFFSET: usize = 55;
/// Sensor frame: NAV-SOL ecefX, ecefY, ecefZ, cm.
pub const S_GPS_ECEF: usize = 59;
/// Sensor frame: NAV-SOL ecefVX, ecefVY, ecefVZ, cm/s.
pub const S_GPS_ECEF_VEL: usize = 71;
/// Sensor frame: NAV-SOL pAcc, cm, saturated to u16.
pub const S_GPS_PACC: usize = 83;
/// Sensor frame: NAV-SOL sAcc, cm/s, saturated to u16.
pub const S_GPS_SACC: usize = 85;
/// Sensor frame: NAV-SOL gpsFix.
pub const S_GPS_FIX: usize = 87;
/// Sensor frame: NAV-SOL flags.
pub const S_GPS_FLAGS: usize = 88;
/// Sensor frame: NAV-SOL numSV.
pub const S_GPS_NUM_SV: usize = 89;
/// Sensor frame: NAV-SOL iTOW, ms.
pub const S_GPS_ITOW: usize = 90;
/// Sensor frame: GPS message's offset from the IMU message, µs.
pub const S_GPS_OFFSET: usize = 94;
/// Sensor frame: landing-gear switch states.
pub const S_SWITCHES: usize = 98;
/// Sensor frame: 6 captured pilot PWM widths, µs.
pub const S_PWM: usize = 99;
/// Sensor frame: multiplexed slot id.
pub const S_MUX_ID: usize = 111;
/// Sensor frame: multiplexed slot value.
pub const S_MUX_VALUE: usize = 112;
/// Sensor frame: CRC-16 over bytes 0..114.
pub const S_CRC: usize = 114;

/// The sensor frame, field by field, in wire order.
pub const SENSOR_FRAME_FIELDS: &[Field] = &[
    Field {
        name: "sync",
        offset: S_SYNC,
        size: 2,
    },
    Field {
        name: "version",
        offset: S_VERSION,
        size: 1,
    },
    Field {
        name: "seq",
        offset: S_SEQ,
        size: 1,
    },
    Field {
        name: "status",
        offset: S_STATUS,
        size: 1,
    },
    Field {
        name: "fresh",
        offset: S_FRESH,
        size: 1,
    },
    Field {
        name: "imu_message",
        offset: S_IMU_MESSAGE,
        size: 31,
    },
    Field {
        name: "imu_mcu_time_us",
        offset: S_IMU_MCU_TIME,
        size: 4,
    },
    Field {
        name: "mag_counts",
        offset: S_MAG_COUNTS,
        size: 6,
    },
    Field {
        name: "mag_offset_us",
        offset: S_MAG_OFFSET,
        size: 4,
    },
    Field {
        name: "baro_d1",
        offset: S_BARO_D1,
        size: 2,
    },
    Field {
        name: "baro_d2",
        offset: S_BARO_D2,
        size: 2,
    },
    Field {
        name: "baro_offset_us",
        offset: S_BARO_OFFSET,
        size: 4,
    },
    Field {
        name: "gps_ecef_cm",
        offset: S_GPS_ECEF,
        size: 12,
    },
    Field {
        name: "gps_ecef_vel_cmps",
        offset: S_GPS_ECEF_VEL,
        size: 12,
    },
    Field {
        name: "gps_p_acc_cm",
        offset: S_GPS_PACC,
        size: 2,
    },
    Field {
        name: "gps_s_acc_cmps",
        offset: S_GPS_SACC,
        size: 2,
    },
    Field {
        name: "gps_fix",
        offset: S_GPS_FIX,
        size: 1,
    },
    Field {
        name: "gps_flags",
        offset: S_GPS_FLAGS,
        size: 1,
    },
    Field {
        name: "gps_num_sv",
        offset: S_GPS_NUM_SV,
        size: 1,
    },
    Field {
        name: "gps_itow_ms",
        offset: S_GPS_ITOW,
        size: 4,
    },
    Field {
        name: "gps_offset_us",
        offset: S_GPS_OFFSET,
        size: 4,
    },
    Field {
        name: "switches",
        offset: S_SWITCHES,
        size: 1,
    },
    Field {
        name: "pwm_us",
        offset: S_PWM,
        size: 12,
    },
    Field {
        name: "mux_id",
        offset: S_MUX_ID,
        size: 1,
    },
    Field {
        name: "mux_value",
        offset: S_MUX_VALUE,
        size: 2,
    },
    Field {
        name: "crc",
        offset: S_CRC,
        size: 2,
    },
];

/// Command frame: sync marker `C3 3C`.
pub const C_SYNC: usize = 0;
/// Command frame: layout version ([`crate::COMMAND_FRAME_VERSION`]).
pub const C_VERSION: usize = 2;
/// Command frame: sequence counter of the sensor frame this command answers.
pub const C_SEQ: usize = 3;
/// Command frame: `imu_mcu_time_us` of the sensor frame this command answers (u32).
pub const C_FRAME_TIME: usize = 4;
/// Command frame: requested [`crate::Mode`].
pub const C_MODE: usize = 8;
/// Command frame: 5 servo pulse widths, µs, in [`crate::ServoChannel`] order.
pub const C_SERVO: usize = 9;
/// Command frame: CRC-16 over bytes 0..19.
pub const C_CRC: usize = 19;

/// The command frame, field by field, in wire order.
pub const COMMAND_FRAME_FIELDS: &[Field] = &[
    Field {
        name: "sync",
        offset: C_SYNC,
        size: 2,
    },
    Field {
        name: "version",
        offset: C_VERSION,
        size: 1,
    },
    Field {
        name: "seq",
        offset: C_SEQ,
        size: 1,
    },
    Field {
        name: "frame_time_us",
        offset: C_FRAME_TIME,
        size: 4,
    },
    Field {
        name: "mode",
        offset: C_MODE,
        size: 1,
    },
    Field {
        name: "servo_us",
        offset: C_SERVO,
        size: 10,
    },
    Field {
        name: "crc",
        offset: C_CRC,
        size: 2,
    },
];

#[cfg(test)]
mod tests {
    use super::*;

    fn contiguous(fields: &[Field], total: usize) {
        let mut next = 0;
        for f in fields {
            assert_eq!(
                f.offset, next,
                "field {} starts at {}, expected {next}",
                f.name, f.offset
            );
            next += f.size;
        }
        assert_eq!(next, total);
    }

    #[test]
    fn sensor_frame_fields_tile_exactly_116_bytes() {
        contiguous(SENSOR_FRAME_FIELDS, crate::SENSOR_FRAME_LEN);
        assert_eq!(crate::SENSOR_FRAME_LEN, 116);
    }

    #[test]
    fn command_frame_fields_tile_exactly_21_bytes() {
        contiguous(COMMAND_FRAME_FIELDS, crate::COMMAND_FRAME_LEN);
        assert_eq!(crate::COMMAND_FRAME_LEN, 21);
    }
}
