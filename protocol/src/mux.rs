//! The sensor frame's multiplexed slot: slow data, one 16-bit value per frame.
//!
//! Values that change rarely (the barometer's calibration words, the IMU's gain scales, the firmware
//! version) or only matter as trends (error counters) share one 3-byte slot. The MCU cycles through
//! [`MUX_CYCLE`], one id per frame, so at 75 Hz every value is refreshed every
//! `MUX_CYCLE.len() / 75` s (0.31 s). Counters are the low 16 bits of the MCU's 32-bit counters: a
//! receiver takes differences modulo 2^16 between two sightings (less than 65536 events per 0.31 s).

/// What a multiplexed value means. The wire value is the discriminant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MuxId {
    /// MS5534 calibration word W1.
    BaroW1 = 0x00,
    /// MS5534 calibration word W2.
    BaroW2 = 0x01,
    /// MS5534 calibration word W3.
    BaroW3 = 0x02,
    /// MS5534 calibration word W4.
    BaroW4 = 0x03,
    /// Firmware version, major in the high byte, minor in the low byte.
    FirmwareVersion = 0x04,
    /// 3DM-GX1 GyroGainScale as read from its EEPROM at start-up (0: not read, use the configured one).
    ImuGyroGainScale = 0x05,
    /// 3DM-GX1 AccelGainScale as read at start-up (0: not read).
    ImuAccelGainScale = 0x06,
    /// 3DM-GX1 MagGainScale as read at start-up (0: not read).
    ImuMagGainScale = 0x07,
    /// Sensors that did not answer at start-up: bit 0 IMU, 1 GPS, 2 magnetometer, 3 barometer.
    SensorsAbsent = 0x08,
    /// GPS week number of the latest NAV-SOL whose week was set (wknSet), continuous since
    /// 1980-01-06; 0: not known yet. With the frame's iTOW it dates the fix (the daemon evaluates
    /// the World Magnetic Model on that date).
    GpsWeek = 0x09,
    /// IMU messages that failed their checksum.
    ImuChecksumErrors = 0x10,
    /// Bytes the IMU receiver discarded while resynchronising.
    ImuBytesDropped = 0x11,
    /// IMU messages expected (TimerTicks gap or timeout) but not received.
    ImuMissedMessages = 0x12,
    /// UBX frames that failed their Fletcher checksum.
    GpsChecksumErrors = 0x13,
    /// Bytes the GPS receiver discarded.
    GpsBytesDropped = 0x14,
    /// HMR2300 samples with a wrong length or terminator.
    MagFrameErrors = 0x15,
    /// Bytes the magnetometer receiver discarded.
    MagBytesDropped = 0x16,
    /// MS5534 read-outs outside the sensor's range.
    BaroRangeErrors = 0x17,
    /// UART receive overruns, all ports.
    UartOverruns = 0x18,
    /// Command frames rejected (CRC, version, mode, stale: answering no frame sent in the last
    /// 40 ms, by its echoed `seq` and `imu_mcu_time_us`).
    CommandsRejected = 0x19,
    /// Bytes the command-link receiver discarded.
    LinkBytesDropped = 0x1A,
    /// Times the MCU entered failsafe.
    FailsafeEntries = 0x1B,
    /// Sensor frames not sent because the previous one was still being transmitted.
    FramesNotSent = 0x1C,
}

/// The order in which the MCU sends the multiplexed values, one per frame.
pub const MUX_CYCLE: [MuxId; 23] = [
    MuxId::BaroW1,
    MuxId::BaroW2,
    MuxId::BaroW3,
    MuxId::BaroW4,
    MuxId::FirmwareVersion,
    MuxId::ImuGyroGainScale,
    MuxId::ImuAccelGainScale,
    MuxId::ImuMagGainScale,
    MuxId::SensorsAbsent,
    MuxId::GpsWeek,
    MuxId::ImuChecksumErrors,
    MuxId::ImuBytesDropped,
    MuxId::ImuMissedMessages,
    MuxId::GpsChecksumErrors,
    MuxId::GpsBytesDropped,
    MuxId::MagFrameErrors,
    MuxId::MagBytesDropped,
    MuxId::BaroRangeErrors,
    MuxId::UartOverruns,
    MuxId::CommandsRejected,
    MuxId::LinkBytesDropped,
    MuxId::FailsafeEntries,
    MuxId::FramesNotSent,
];

impl MuxId {
    /// The id with this wire value, if the protocol defines one.
    pub const fn from_wire(value: u8) -> Option<Self> {
        use MuxId::*;
        Some(match value {
            0x00 => BaroW1,
            0x01 => BaroW2,
            0x02 => BaroW3,
            0x03 => BaroW4,
            0x04 => FirmwareVersion,
            0x05 => ImuGyroGainScale,
            0x06 => ImuAccelGainScale,
            0x07 => ImuMagGainScale,
            0x08 => SensorsAbsent,
            0x09 => GpsWeek,
            0x10 => ImuChecksumErrors,
            0x11 => ImuBytesDropped,
            0x12 => ImuMissedMessages,
            0x13 => GpsChecksumErrors,
            0x14 => GpsBytesDropped,
            0x15 => MagFrameErrors,
            0x16 => MagBytesDropped,
            0x17 => BaroRangeErrors,
            0x18 => UartOverruns,
            0x19 => CommandsRejected,
            0x1A => LinkBytesDropped,
            0x1B => FailsafeEntries,
            0x1C => FramesNotSent,
            _ => return None,
        })
    }
}

/// The slot as carried: a raw id (possibly one this build does not know) and its value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct MuxSlot {
    /// Wire id; see [`MuxId`].
    pub id: u8,
    /// The value.
    pub value: u16,
}

impl MuxSlot {
    /// A slot for a known id.
    pub const fn new(id: MuxId, value: u16) -> Self {
        Self {
            id: id as u8,
            value,
        }
    }

    /// What the slot carries, or `None` for an id this build does not know (newer firmware): a receiver
    /// ignores such a value rather than rejecting the frame.
    pub fn kind(&self) -> Option<MuxId> {
        MuxId::from_wire(self.id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_id_is_in_the_cycle_once_and_maps_back() {
        for (k, id) in MUX_CYCLE.iter().enumerate() {
            assert_eq!(MuxId::from_wire(*id as u8), Some(*id));
            assert!(
                !MUX_CYCLE[k + 1..].contains(id),
                "{id:?} twice in MUX_CYCLE"
            );
        }
        for value in 0..=u8::MAX {
            if let Some(id) = MuxId::from_wire(value) {
                assert_eq!(id as u8, value);
                assert!(MUX_CYCLE.contains(&id), "{id:?} is never sent");
            }
        }
        assert_eq!(MuxSlot { id: 0x7F, value: 1 }.kind(), None);
    }
}
