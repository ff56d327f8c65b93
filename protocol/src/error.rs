//! Why a frame was rejected.

/// A rejected frame. Every variant is counted by the [`crate::StreamDecoder`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// A slice handed to `decode` does not have the frame's fixed length.
    Length {
        /// The frame's length.
        expected: usize,
        /// The slice's length.
        found: usize,
    },
    /// The first two bytes are not the frame's sync marker.
    Sync {
        /// What the first two bytes were.
        found: [u8; 2],
    },
    /// The version byte is not the frame's ([`crate::SENSOR_FRAME_VERSION`],
    /// [`crate::COMMAND_FRAME_VERSION`]).
    Version {
        /// The version byte received.
        found: u8,
    },
    /// The CRC over the frame does not match the one it carries.
    Crc {
        /// CRC computed over the received bytes.
        computed: u16,
        /// CRC carried in the frame.
        carried: u16,
    },
    /// The CRC matched but the mode field holds 3, which is not a [`crate::Mode`].
    Mode {
        /// The 2-bit (sensor frame) or 8-bit (command frame) mode value received.
        found: u8,
    },
    /// A radio frame's length byte exceeds [`crate::RADIO_PAYLOAD_MAX`].
    PayloadLength {
        /// The length byte received.
        found: u8,
    },
    /// A radio frame's CRC matched but its payload is not validly stuffed (an escape at its end, a
    /// reserved byte unescaped, or an escape of a byte that needs none).
    Stuffing,
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Length { expected, found } => {
                write!(f, "frame length {found} bytes, expected {expected}")
            }
            Self::Sync { found } => write!(f, "bad sync {:02x} {:02x}", found[0], found[1]),
            Self::Version { found } => write!(f, "unsupported protocol version {found}"),
            Self::Crc { computed, carried } => {
                write!(
                    f,
                    "CRC mismatch: computed {computed:#06x}, frame carries {carried:#06x}"
                )
            }
            Self::Mode { found } => write!(f, "invalid mode value {found}"),
            Self::PayloadLength { found } => write!(f, "radio payload length {found} too long"),
            Self::Stuffing => write!(f, "radio payload badly stuffed"),
        }
    }
}
