//! The 116-byte MCU → board sensor frame (paper §3: "a 116 byte message containing all of the onboard
//! measurements and their associated timestamps").

use nom::bytes::complete::take;
use nom::number::complete::{le_i16, le_i32, le_u16, le_u32, u8 as byte};
use nom::{IResult, Parser};

use crate::layout::*;
use crate::wire::{check_envelope, Writer};
use crate::{FrameError, Mode, MuxSlot, SENSOR_FRAME_VERSION};

/// Length of the sensor frame in bytes.
pub const SENSOR_FRAME_LEN: usize = 116;
/// First two bytes of every sensor frame.
pub const SENSOR_SYNC: [u8; 2] = [0xA5, 0x5A];
/// Length of the verbatim 3DM-GX1 0x0C reply the frame carries.
pub const IMU_MESSAGE_LEN: usize = 31;

/// Status flags (sensor frame byte 4, bits 2-7; bits 0-1 hold the [`Mode`]). Unknown bits are kept
/// as received, so a frame re-encodes to the same bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Status(pub u8);

impl Status {
    /// At least one IMU message was lost (bad checksum, TimerTicks gap) since the previous frame.
    pub const IMU_GAP: u8 = 1 << 2;
    /// The MS5534 calibration words W1..W4 were read successfully (the mux slot carries them).
    pub const BARO_CALIBRATED: u8 = 1 << 3;
    /// Mask of the bits this type owns (the mode owns bits 0-1).
    pub const MASK: u8 = 0xFC;

    /// Whether every bit of `flag` is set.
    pub const fn contains(self, flag: u8) -> bool {
        self.0 & flag == flag
    }
}

/// Per-aid freshness (sensor frame byte 5). *Fresh*: a new message completed since the previous
/// frame, so this frame is the first to carry it. *Valid*: the sensor's latest message is younger than
/// its timeout (the sensor is alive). A valid but not fresh sample is a repeat; an invalid one is stale
/// and must not be fused. Bits 3 and 7 are reserved and kept as received.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Fresh(pub u8);

impl Fresh {
    /// A new magnetometer sample since the previous frame.
    pub const MAG_FRESH: u8 = 1 << 0;
    /// A new barometer D1/D2 pair since the previous frame.
    pub const BARO_FRESH: u8 = 1 << 1;
    /// A new GPS solution since the previous frame.
    pub const GPS_FRESH: u8 = 1 << 2;
    /// The magnetometer is alive.
    pub const MAG_VALID: u8 = 1 << 4;
    /// The barometer is alive.
    pub const BARO_VALID: u8 = 1 << 5;
    /// The GPS is alive.
    pub const GPS_VALID: u8 = 1 << 6;

    /// Whether every bit of `flag` is set.
    pub const fn contains(self, flag: u8) -> bool {
        self.0 & flag == flag
    }
}

/// The latest HMR2300 sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct MagField {
    /// X, Y, Z in the device's raw counts (15000 counts per gauss).
    pub counts: [i16; 3],
    /// Time of the sample's first byte at the MCU minus time of the IMU message's first byte, µs.
    /// Negative: the sample is older than the IMU message.
    pub offset_us: i32,
}

/// The latest MS5534 read-out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct BaroField {
    /// D1, the raw pressure word.
    pub d1: u16,
    /// D2, the raw temperature word.
    pub d2: u16,
    /// Time the D1 conversion was read out minus time of the IMU message's first byte, µs.
    pub offset_us: i32,
}

/// The latest u-blox NAV-SOL solution, in the receiver's own integer units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct GpsField {
    /// ECEF X, Y, Z, cm.
    pub ecef_cm: [i32; 3],
    /// ECEF velocity X, Y, Z, cm/s.
    pub ecef_vel_cmps: [i32; 3],
    /// Position accuracy estimate, cm (NAV-SOL's u32, saturated at 65535).
    pub p_acc_cm: u16,
    /// Speed accuracy estimate, cm/s (saturated at 65535).
    pub s_acc_cmps: u16,
    /// gpsFix: 0 none, 1 dead reckoning, 2 2D, 3 3D, 4 GPS+DR, 5 time only.
    pub fix: u8,
    /// NAV-SOL flags: 0x01 gpsFixOK, 0x02 diffSoln, 0x04 wknSet, 0x08 towSet.
    pub flags: u8,
    /// Satellites used.
    pub num_sv: u8,
    /// GPS time of week of the solution, ms.
    pub itow_ms: u32,
    /// Time of the NAV-SOL message's first byte minus time of the IMU message's first byte, µs.
    pub offset_us: i32,
}

impl GpsField {
    /// NAV-SOL carries accuracies as u32; the frame has room for u16. Anything above 655 m is
    /// useless for navigation, so saturating loses nothing a filter would use.
    pub fn saturate_acc(value: u32) -> u16 {
        u16::try_from(value).unwrap_or(u16::MAX)
    }
}

/// Pilot PWM input channels, in frame order (names after the paper's control symbols).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum PwmChannel {
    /// Lateral cyclic, δ_lat.
    DeltaLat = 0,
    /// Longitudinal cyclic, δ_lon.
    DeltaLon = 1,
    /// Collective, δ_col.
    DeltaCol = 2,
    /// Tail rotor (pedals), δ_ped.
    DeltaPed = 3,
    /// Engine throttle.
    Throttle = 4,
    /// The pilot's mode switch (manual / autonomous).
    ModeSwitch = 5,
}

/// Number of captured pilot PWM channels.
pub const PWM_CHANNELS: usize = 6;

/// One decoded sensor frame. `encode` and `decode` are exact inverses for every value of every field
/// (the protocol version is implied: it is always [`SENSOR_FRAME_VERSION`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SensorFrame {
    /// Frame sequence counter, +1 per frame sent, wrapping at 256. A gap means frames were lost.
    pub seq: u8,
    /// Who commands the servos now.
    pub mode: Mode,
    /// Status flags.
    pub status: Status,
    /// Fresh/valid flags of the magnetometer, barometer and GPS.
    pub fresh: Fresh,
    /// The 3DM-GX1 0x0C reply exactly as received (big-endian inside, checksum included).
    pub imu_message: [u8; IMU_MESSAGE_LEN],
    /// The MCU's free-running µs clock at the IMU message's first byte (wraps after 71.6 min).
    pub imu_mcu_time_us: u32,
    /// Magnetometer.
    pub mag: MagField,
    /// Barometer.
    pub baro: BaroField,
    /// GPS.
    pub gps: GpsField,
    /// Landing-gear switches: bit k set when switch k (0..3) is closed (weight on that skid).
    pub switches: u8,
    /// Captured pilot PWM widths, µs, in [`PwmChannel`] order; 0 when the channel has no signal.
    pub pwm_us: [u16; PWM_CHANNELS],
    /// The multiplexed slow-data slot.
    pub mux: MuxSlot,
}

impl Default for SensorFrame {
    fn default() -> Self {
        Self {
            seq: 0,
            mode: Mode::Manual,
            status: Status::default(),
            fresh: Fresh::default(),
            imu_message: [0; IMU_MESSAGE_LEN],
            imu_mcu_time_us: 0,
            mag: MagField::default(),
            baro: BaroField::default(),
            gps: GpsField::default(),
            switches: 0,
            pwm_us: [0; PWM_CHANNELS],
            mux: MuxSlot::default(),
        }
    }
}

impl SensorFrame {
    /// Encodes the frame, CRC included.
    pub fn encode(&self) -> [u8; SENSOR_FRAME_LEN] {
        let mut out = [0u8; SENSOR_FRAME_LEN];
        self.encode_into(&mut out);
        out
    }

    /// Encodes the frame into `out` (e.g. the MCU's transmit buffer), CRC included.
    pub fn encode_into(&self, out: &mut [u8; SENSOR_FRAME_LEN]) {
        let mut w = Writer::new(out);
        w.bytes(S_SYNC, &SENSOR_SYNC);
        w.u8(S_VERSION, SENSOR_FRAME_VERSION);
        w.u8(S_SEQ, self.seq);
        w.u8(S_STATUS, (self.status.0 & Status::MASK) | self.mode as u8);
        w.u8(S_FRESH, self.fresh.0);
        w.bytes(S_IMU_MESSAGE, &self.imu_message);
        w.u32(S_IMU_MCU_TIME, self.imu_mcu_time_us);
        w.i16s(S_MAG_COUNTS, &self.mag.counts);
        w.i32(S_MAG_OFFSET, self.mag.offset_us);
        w.u16(S_BARO_D1, self.baro.d1);
        w.u16(S_BARO_D2, self.baro.d2);
        w.i32(S_BARO_OFFSET, self.baro.offset_us);
        w.i32s(S_GPS_ECEF, &self.gps.ecef_cm);
        w.i32s(S_GPS_ECEF_VEL, &self.gps.ecef_vel_cmps);
        w.u16(S_GPS_PACC, self.gps.p_acc_cm);
        w.u16(S_GPS_SACC, self.gps.s_acc_cmps);
        w.u8(S_GPS_FIX, self.gps.fix);
        w.u8(S_GPS_FLAGS, self.gps.flags);
        w.u8(S_GPS_NUM_SV, self.gps.num_sv);
        w.u32(S_GPS_ITOW, self.gps.itow_ms);
        w.i32(S_GPS_OFFSET, self.gps.offset_us);
        w.u8(S_SWITCHES, self.switches);
        w.u16s(S_PWM, &self.pwm_us);
        w.u8(S_MUX_ID, self.mux.id);
        w.u16(S_MUX_VALUE, self.mux.value);
        let (head, _) = out.split_at(S_CRC);
        let crc = crate::crc16(head);
        Writer::new(out).u16(S_CRC, crc);
    }

    /// Decodes one frame from exactly [`SENSOR_FRAME_LEN`] bytes: checks length, sync, version, CRC
    /// and the mode field, in that order, and returns the first failure.
    pub fn decode(frame: &[u8]) -> Result<Self, FrameError> {
        check_envelope(frame, SENSOR_FRAME_LEN, SENSOR_SYNC, SENSOR_FRAME_VERSION)?;
        let (_, (status, parsed)) = fields(frame).map_err(|_| FrameError::Length {
            expected: SENSOR_FRAME_LEN,
            found: frame.len(),
        })?;
        let mode_bits = status & !Status::MASK;
        let mode = Mode::from_wire(mode_bits).ok_or(FrameError::Mode { found: mode_bits })?;
        Ok(Self { mode, ..parsed })
    }
}

type Parsed<'a, T> = IResult<&'a [u8], T>;

fn array<const N: usize>(input: &[u8]) -> Parsed<'_, [u8; N]> {
    let (rest, bytes) = take(N).parse(input)?;
    let array = <[u8; N]>::try_from(bytes)
        .map_err(|_| nom::Err::Error(nom::error::Error::new(input, nom::error::ErrorKind::Eof)))?;
    Ok((rest, array))
}

fn i16x3(input: &[u8]) -> Parsed<'_, [i16; 3]> {
    let (rest, (x, y, z)) = (le_i16, le_i16, le_i16).parse(input)?;
    Ok((rest, [x, y, z]))
}

fn i32x3(input: &[u8]) -> Parsed<'_, [i32; 3]> {
    let (rest, (x, y, z)) = (le_i32, le_i32, le_i32).parse(input)?;
    Ok((rest, [x, y, z]))
}

/// Parses the fields in wire order (the order of [`crate::layout::SENSOR_FRAME_FIELDS`]). Returns the
/// raw status byte beside the frame, whose mode the caller validates.
fn fields(input: &[u8]) -> Parsed<'_, (u8, SensorFrame)> {
    let (input, (_sync, _version, seq, status, fresh)) =
        (take(2usize), byte, byte, byte, byte).parse(input)?;
    let (input, (imu_message, imu_mcu_time_us)) =
        (array::<IMU_MESSAGE_LEN>, le_u32).parse(input)?;
    let (input, (mag_counts, mag_offset_us)) = (i16x3, le_i32).parse(input)?;
    let (input, (d1, d2, baro_offset_us)) = (le_u16, le_u16, le_i32).parse(input)?;
    let (input, (ecef_cm, ecef_vel_cmps, p_acc_cm, s_acc_cmps)) =
        (i32x3, i32x3, le_u16, le_u16).parse(input)?;
    let (input, (fix, flags, num_sv, itow_ms, gps_offset_us)) =
        (byte, byte, byte, le_u32, le_i32).parse(input)?;
    let (input, (switches, p0, p1, p2, p3, p4, p5)) =
        (byte, le_u16, le_u16, le_u16, le_u16, le_u16, le_u16).parse(input)?;
    let (input, (mux_id, mux_value, _crc)) = (byte, le_u16, le_u16).parse(input)?;
    let frame = SensorFrame {
        seq,
        mode: Mode::Manual, // replaced by the caller once validated
        status: Status(status & Status::MASK),
        fresh: Fresh(fresh),
        imu_message,
        imu_mcu_time_us,
        mag: MagField {
            counts: mag_counts,
            offset_us: mag_offset_us,
        },
        baro: BaroField {
            d1,
            d2,
            offset_us: baro_offset_us,
        },
        gps: GpsField {
            ecef_cm,
            ecef_vel_cmps,
            p_acc_cm,
            s_acc_cmps,
            fix,
            flags,
            num_sv,
            itow_ms,
            offset_us: gps_offset_us,
        },
        switches,
        pwm_us: [p0, p1, p2, p3, p4, p5],
        mux: MuxSlot {
            id: mux_id,
            value: mux_value,
        },
    };
    Ok((input, (status, frame)))
}
