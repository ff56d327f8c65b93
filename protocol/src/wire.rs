//! Little-endian field writing at fixed offsets (the encoders' half of the layout contract).
//!
//! Offsets come from [`crate::layout`]; every frame buffer is a fixed array whose length matches the
//! layout, so the `get_mut` below always succeeds. It is still checked (not indexed) because this crate
//! forbids panicking indexing: a layout mistake shows up as a failing round-trip test, not a panic.

pub(crate) struct Writer<'a> {
    buf: &'a mut [u8],
}

impl<'a> Writer<'a> {
    pub(crate) fn new(buf: &'a mut [u8]) -> Self {
        Self { buf }
    }

    pub(crate) fn bytes(&mut self, offset: usize, value: &[u8]) {
        if let Some(dst) = self.buf.get_mut(offset..offset.saturating_add(value.len())) {
            dst.copy_from_slice(value);
        }
    }

    pub(crate) fn u8(&mut self, offset: usize, value: u8) {
        self.bytes(offset, &[value]);
    }

    pub(crate) fn u16(&mut self, offset: usize, value: u16) {
        self.bytes(offset, &value.to_le_bytes());
    }

    pub(crate) fn u32(&mut self, offset: usize, value: u32) {
        self.bytes(offset, &value.to_le_bytes());
    }

    pub(crate) fn i32(&mut self, offset: usize, value: i32) {
        self.bytes(offset, &value.to_le_bytes());
    }

    pub(crate) fn u16s(&mut self, offset: usize, values: &[u16]) {
        for (k, v) in values.iter().enumerate() {
            self.u16(offset + 2 * k, *v);
        }
    }

    pub(crate) fn i16s(&mut self, offset: usize, values: &[i16]) {
        for (k, v) in values.iter().enumerate() {
            self.bytes(offset + 2 * k, &v.to_le_bytes());
        }
    }

    pub(crate) fn i32s(&mut self, offset: usize, values: &[i32]) {
        for (k, v) in values.iter().enumerate() {
            self.i32(offset + 4 * k, *v);
        }
    }
}

/// Reads the little-endian CRC stored in the last two bytes of `frame` and compares it with the CRC of
/// everything before it. Also checks sync and version, in wire order, so the cheapest test fails first.
pub(crate) fn check_envelope(
    frame: &[u8],
    expected_len: usize,
    sync: [u8; 2],
    expected_version: u8,
) -> Result<(), crate::FrameError> {
    use crate::FrameError;
    if frame.len() != expected_len {
        return Err(FrameError::Length {
            expected: expected_len,
            found: frame.len(),
        });
    }
    let (head, crc_bytes) = frame.split_at(expected_len.saturating_sub(2));
    match head {
        [s0, s1, version, ..] => {
            if [*s0, *s1] != sync {
                return Err(FrameError::Sync { found: [*s0, *s1] });
            }
            if *version != expected_version {
                return Err(FrameError::Version { found: *version });
            }
        }
        _ => {
            return Err(FrameError::Length {
                expected: expected_len,
                found: frame.len(),
            })
        }
    }
    let carried = match crc_bytes {
        [lo, hi] => u16::from_le_bytes([*lo, *hi]),
        _ => {
            return Err(FrameError::Length {
                expected: expected_len,
                found: frame.len(),
            })
        }
    };
    let computed = crate::crc16(head);
    if computed != carried {
        return Err(FrameError::Crc { computed, carried });
    }
    Ok(())
}
