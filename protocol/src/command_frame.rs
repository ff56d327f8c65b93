//! The board → MCU command frame: the servo pulse widths answering one sensor frame.

use nom::bytes::complete::take;
use nom::number::complete::{le_u16, le_u32, u8 as byte};
use nom::{IResult, Parser};

use crate::layout::*;
use crate::wire::{check_envelope, Writer};
use crate::{FrameError, Mode, COMMAND_FRAME_VERSION};

/// Length of the command frame in bytes.
pub const COMMAND_FRAME_LEN: usize = 21;
/// First two bytes of every command frame (different from the sensor frame's, so a frame echoed back
/// by a miswired link is never taken for a command).
pub const COMMAND_SYNC: [u8; 2] = [0xC3, 0x3C];
/// Number of servo outputs.
pub const SERVO_CHANNELS: usize = 5;

/// Servo outputs, in frame order (the paper's control symbols).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum ServoChannel {
    /// Lateral cyclic, δ_lat.
    DeltaLat = 0,
    /// Longitudinal cyclic, δ_lon.
    DeltaLon = 1,
    /// Collective, δ_col.
    DeltaCol = 2,
    /// Tail rotor, δ_ped.
    DeltaPed = 3,
    /// Engine throttle.
    Throttle = 4,
}

/// One decoded command frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CommandFrame {
    /// `seq` of the sensor frame this command answers.
    pub seq: u8,
    /// `imu_mcu_time_us` of the sensor frame this command answers, echoed unchanged. With `seq` it
    /// names the frame; the MCU applies the command only if it sent that frame at most its
    /// configured age ago (40 ms), on its own clock, so a command that waited in a stalled board's
    /// buffers is refused however the 8-bit `seq` has wrapped meanwhile.
    pub frame_time_us: u32,
    /// The mode the board asks for: `Autonomous` to fly these widths, `Manual` or `Failsafe` to hand
    /// the servos to the pilot.
    pub mode: Mode,
    /// Servo pulse widths, µs, in [`ServoChannel`] order. The MCU clamps them to its configured limits.
    pub servo_us: [u16; SERVO_CHANNELS],
}

impl CommandFrame {
    /// Encodes the frame, CRC included.
    pub fn encode(&self) -> [u8; COMMAND_FRAME_LEN] {
        let mut out = [0u8; COMMAND_FRAME_LEN];
        let mut w = Writer::new(&mut out);
        w.bytes(C_SYNC, &COMMAND_SYNC);
        w.u8(C_VERSION, COMMAND_FRAME_VERSION);
        w.u8(C_SEQ, self.seq);
        w.u32(C_FRAME_TIME, self.frame_time_us);
        w.u8(C_MODE, self.mode as u8);
        w.u16s(C_SERVO, &self.servo_us);
        let (head, _) = out.split_at(C_CRC);
        let crc = crate::crc16(head);
        Writer::new(&mut out).u16(C_CRC, crc);
        out
    }

    /// Decodes one frame from exactly [`COMMAND_FRAME_LEN`] bytes (length, sync, version, CRC, mode).
    pub fn decode(frame: &[u8]) -> Result<Self, FrameError> {
        check_envelope(
            frame,
            COMMAND_FRAME_LEN,
            COMMAND_SYNC,
            COMMAND_FRAME_VERSION,
        )?;
        let (_, (seq, frame_time_us, mode, servo_us)) =
            fields(frame).map_err(|_| FrameError::Length {
                expected: COMMAND_FRAME_LEN,
                found: frame.len(),
            })?;
        let mode = Mode::from_wire(mode).ok_or(FrameError::Mode { found: mode })?;
        Ok(Self {
            seq,
            frame_time_us,
            mode,
            servo_us,
        })
    }
}

type Fields = (u8, u32, u8, [u16; SERVO_CHANNELS]);

fn fields(input: &[u8]) -> IResult<&[u8], Fields> {
    let (input, (_sync, _version, seq, frame_time_us, mode)) =
        (take(2usize), byte, byte, le_u32, byte).parse(input)?;
    let (input, (s0, s1, s2, s3, s4, _crc)) =
        (le_u16, le_u16, le_u16, le_u16, le_u16, le_u16).parse(input)?;
    Ok((input, (seq, frame_time_us, mode, [s0, s1, s2, s3, s4])))
}
