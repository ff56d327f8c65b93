//! Streaming decoder: frames out of a byte stream split anywhere, with garbage in it.
//!
//! The decoder keeps at most one candidate frame. A candidate starts at a sync marker; its third byte
//! must be the frame's version; once it has the frame's full length the CRC decides. When a candidate
//! fails, the decoder does **not** throw the buffered bytes away: it rescans them after the failed
//! start for the next possible sync marker, because the frame that follows a truncated one begins
//! inside the rejected candidate. That is what makes "garbage, then an intact frame" always yield the
//! intact frame (tested exhaustively over every split point and truncation length).
//!
//! Cost: one byte copy per pushed byte in the common case; on a rejected candidate, one scan and one
//! move of at most 115 bytes. No allocation, no panic, O(1) memory ([`MAX_FRAME_LEN`] bytes).

use core::marker::PhantomData;

use crate::{CommandFrame, FrameError, SensorFrame, COMMAND_FRAME_LEN, COMMAND_SYNC};
use crate::{COMMAND_FRAME_VERSION, SENSOR_FRAME_LEN, SENSOR_FRAME_VERSION, SENSOR_SYNC};

/// The longest frame on the link: the decoder's buffer size.
pub const MAX_FRAME_LEN: usize = SENSOR_FRAME_LEN;

/// A fixed-length frame with a 2-byte sync marker, a version byte and a trailing CRC.
pub trait LinkFrame: Sized {
    /// Frame length in bytes (at most [`MAX_FRAME_LEN`]).
    const LEN: usize;
    /// The first two bytes.
    const SYNC: [u8; 2];
    /// The third byte: the layout's version.
    const VERSION: u8;
    /// Decodes exactly `LEN` bytes.
    fn decode(frame: &[u8]) -> Result<Self, FrameError>;
}

impl LinkFrame for SensorFrame {
    const LEN: usize = SENSOR_FRAME_LEN;
    const SYNC: [u8; 2] = SENSOR_SYNC;
    const VERSION: u8 = SENSOR_FRAME_VERSION;
    fn decode(frame: &[u8]) -> Result<Self, FrameError> {
        SensorFrame::decode(frame)
    }
}

impl LinkFrame for CommandFrame {
    const LEN: usize = COMMAND_FRAME_LEN;
    const SYNC: [u8; 2] = COMMAND_SYNC;
    const VERSION: u8 = COMMAND_FRAME_VERSION;
    fn decode(frame: &[u8]) -> Result<Self, FrameError> {
        CommandFrame::decode(frame)
    }
}

/// What a [`StreamDecoder`] has seen. Counters wrap at 2^32.
///
/// Invariant (checked by the fuzz target): `bytes_in == frames * LEN + bytes_dropped + buffered()`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecoderStats {
    /// Bytes pushed.
    pub bytes_in: u32,
    /// Frames decoded.
    pub frames: u32,
    /// Bytes discarded: garbage between frames and the bytes of rejected candidates.
    pub bytes_dropped: u32,
    /// Candidates rejected for their CRC.
    pub crc_errors: u32,
    /// Candidates rejected for their version byte.
    pub version_errors: u32,
    /// Candidates whose CRC matched but whose mode field is not a mode.
    pub mode_errors: u32,
}

/// Finds frames of type `F` in a byte stream. See the module documentation for the algorithm.
#[derive(Debug, Clone)]
pub struct StreamDecoder<F> {
    buf: [u8; MAX_FRAME_LEN],
    len: usize,
    stats: DecoderStats,
    frame: PhantomData<F>,
}

impl<F: LinkFrame> Default for StreamDecoder<F> {
    fn default() -> Self {
        Self::new()
    }
}

impl<F: LinkFrame> StreamDecoder<F> {
    /// An empty decoder.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_FRAME_LEN],
            len: 0,
            stats: DecoderStats {
                bytes_in: 0,
                frames: 0,
                bytes_dropped: 0,
                crc_errors: 0,
                version_errors: 0,
                mode_errors: 0,
            },
            frame: PhantomData,
        }
    }

    /// Counters since construction.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Bytes held as the start of a candidate frame.
    pub fn buffered(&self) -> usize {
        self.len
    }

    /// Feeds one byte. Returns a frame when this byte completed one, an error when it completed (or, for
    /// a bad version byte, revealed) a bad candidate, and `None` otherwise. Garbage outside candidates
    /// is only counted in [`DecoderStats::bytes_dropped`].
    pub fn push(&mut self, byte: u8) -> Option<Result<F, FrameError>> {
        self.stats.bytes_in = self.stats.bytes_in.wrapping_add(1);
        let Some(slot) = self.buf.get_mut(self.len) else {
            // Unreachable: a candidate is decided at F::LEN <= MAX_FRAME_LEN bytes. Recover anyway.
            self.discard(self.len);
            return None;
        };
        *slot = byte;
        self.len += 1;
        match self.len {
            1 | 2 if !could_start::<F>(self.candidate()) => {
                self.resync();
                None
            }
            3 if byte != F::VERSION => {
                self.stats.version_errors = self.stats.version_errors.wrapping_add(1);
                self.resync();
                Some(Err(FrameError::Version { found: byte }))
            }
            n if n < F::LEN => None,
            _ => Some(self.decide()),
        }
    }

    /// Feeds a chunk; the returned iterator yields what [`push`](Self::push) would, byte by byte. Bytes
    /// not consumed when the iterator is dropped are not fed.
    pub fn feed<'a>(&'a mut self, chunk: &'a [u8]) -> Feed<'a, F> {
        Feed {
            decoder: self,
            rest: chunk,
        }
    }

    fn candidate(&self) -> &[u8] {
        self.buf.get(..self.len).unwrap_or(&[])
    }

    fn decide(&mut self) -> Result<F, FrameError> {
        let result = F::decode(self.candidate());
        match result {
            Ok(_) => {
                self.stats.frames = self.stats.frames.wrapping_add(1);
                self.len = 0;
            }
            Err(e) => {
                let counter = match e {
                    FrameError::Crc { .. } => &mut self.stats.crc_errors,
                    FrameError::Mode { .. } => &mut self.stats.mode_errors,
                    // Sync, version and length were checked while the candidate grew.
                    FrameError::Version { .. } => &mut self.stats.version_errors,
                    FrameError::Sync { .. }
                    | FrameError::Length { .. }
                    | FrameError::PayloadLength { .. }
                    | FrameError::Stuffing => &mut self.stats.crc_errors,
                };
                *counter = counter.wrapping_add(1);
                self.resync();
            }
        }
        result
    }

    /// Drops the candidate's first byte, then every byte up to the next one that could start a frame.
    fn resync(&mut self) {
        let candidate = self.candidate();
        let start = (1..candidate.len())
            .find(|&i| candidate.get(i..).is_some_and(could_start::<F>))
            .unwrap_or(candidate.len());
        self.discard(start);
    }

    fn discard(&mut self, count: usize) {
        let count = count.min(self.len);
        self.buf.copy_within(count..self.len, 0);
        self.len -= count;
        // count <= MAX_FRAME_LEN, so the cast is exact.
        self.stats.bytes_dropped = self.stats.bytes_dropped.wrapping_add(count as u32);
    }
}

/// Whether `bytes` (at most the first three are looked at) can be the start of a frame of type `F`.
fn could_start<F: LinkFrame>(bytes: &[u8]) -> bool {
    let expected = [F::SYNC[0], F::SYNC[1], F::VERSION];
    bytes.iter().zip(expected.iter()).all(|(b, e)| b == e)
}

/// Iterator returned by [`StreamDecoder::feed`].
pub struct Feed<'a, F> {
    decoder: &'a mut StreamDecoder<F>,
    rest: &'a [u8],
}

impl<F: LinkFrame> Iterator for Feed<'_, F> {
    type Item = Result<F, FrameError>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some((&byte, rest)) = self.rest.split_first() {
            self.rest = rest;
            if let Some(event) = self.decoder.push(byte) {
                return Some(event);
            }
        }
        None
    }
}
