//! The serial link between the MCU and the navigation board.
//!
//! Two frames cross the link (full byte tables in `docs/protocol.md`; a test checks the table against
//! [`layout`]):
//!
//! * MCU → board, one [`SensorFrame`] of exactly [`SENSOR_FRAME_LEN`] = 116 bytes per valid IMU message
//!   (75 Hz). The IMU drives everything (paper §2.2): the frame carries the verbatim 3DM-GX1 reply, whose
//!   TimerTicks are the reference clock, plus the latest sample of every other sensor with its reception
//!   time as a signed offset from the IMU message (paper §3.1).
//! * board → MCU, at most one [`CommandFrame`] per sensor frame it answers, with the servo pulse
//!   widths and the answered frame's `seq` and `imu_mcu_time_us`, by which the MCU refuses a command
//!   answering a frame older than its configured age (40 ms) however long the board was stalled.
//!
//! * both ways, the ground station's radio bytes in [`RadioFrame`]s (DOWNLINK board → MCU, UPLINK
//!   MCU → board), byte-stuffed so a payload never holds a fixed frame; a [`LinkDecoder`] finds them
//!   beside the direction's fixed frames.
//!
//! The fixed frames are encoded into fixed arrays and decoded by a [`StreamDecoder`] that accepts byte chunks split
//! anywhere, resynchronises after garbage without losing the next intact frame, and counts what it
//! dropped. Nothing here allocates or panics on input; `no_std` so the firmware uses the same code.
#![no_std]
#![deny(missing_docs, unsafe_code)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

mod command_frame;
mod crc16;
mod error;
pub mod layout;
mod mux;
mod radio;
mod sensor_frame;
mod stream;
mod wire;

pub use command_frame::{
    CommandFrame, ServoChannel, COMMAND_FRAME_LEN, COMMAND_SYNC, SERVO_CHANNELS,
};
pub use crc16::{crc16, LINK_CRC};
pub use error::FrameError;
pub use mux::{MuxId, MuxSlot, MUX_CYCLE};
pub use radio::{
    is_reserved, LinkDecoder, LinkEvent, LinkStats, RadioFrame, DOWNLINK_SYNC, ESCAPE,
    RADIO_FRAME_MAX, RADIO_FRAME_VERSION, RADIO_OVERHEAD, RADIO_PAYLOAD_MAX, UPLINK_SYNC,
};
pub use sensor_frame::{
    BaroField, Fresh, GpsField, MagField, PwmChannel, SensorFrame, Status, IMU_MESSAGE_LEN,
    PWM_CHANNELS, SENSOR_FRAME_LEN, SENSOR_SYNC,
};
pub use stream::{DecoderStats, Feed, LinkFrame, StreamDecoder, MAX_FRAME_LEN};

/// Version of the sensor frame's layout: its third byte. A receiver rejects other versions.
pub const SENSOR_FRAME_VERSION: u8 = 1;
/// Version of the command frame's layout: its third byte. 2 since the frame echoes the answered
/// frame's `imu_mcu_time_us` (21 bytes; version 1 was 17 bytes without it), so an MCU and a board of
/// different layouts reject each other's commands as version errors instead of misreading them.
pub const COMMAND_FRAME_VERSION: u8 = 2;

/// Who commands the servos. Carried by both frames (2 bits in the sensor frame's status byte).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Mode {
    /// The servos follow the pilot's captured PWM inputs because the pilot's mode switch asks for it
    /// (sensor frame), or because the board asks for pass-through (command frame).
    Manual = 0,
    /// The servos follow the board's command frames.
    Autonomous = 1,
    /// Pass-through forced by the MCU (no valid command for 3 frame periods, 40 ms), or requested by the
    /// board when its estimate is not fit to fly on (command frame).
    Failsafe = 2,
}

impl Mode {
    /// Its name in logs and CSV files: `manual`, `autonomous`, `failsafe`.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Manual => "manual",
            Self::Autonomous => "autonomous",
            Self::Failsafe => "failsafe",
        }
    }

    /// The mode with this wire value, if there is one (3 is not a mode).
    pub const fn from_wire(value: u8) -> Option<Self> {
        match value {
            0 => Some(Self::Manual),
            1 => Some(Self::Autonomous),
            2 => Some(Self::Failsafe),
            _ => None,
        }
    }
}
