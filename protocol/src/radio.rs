//! The ground-station radio's bytes on the link: DOWNLINK (board → MCU) and UPLINK (MCU → board)
//! frames, and [`LinkDecoder`], which finds them beside the fixed frames of the same direction.
//!
//! A radio frame is `sync(2) version(1) len(1) payload(len) crc(2)` with `len ≤`
//! [`RADIO_PAYLOAD_MAX`]. The payload is the ground link's bytes (MAVLink, but nothing here decodes
//! it), **byte-stuffed** so that it never holds a byte that starts a sensor or command frame
//! (`A5`, `C3`) nor the escape itself ([`ESCAPE`]): such a byte `b` travels as `ESCAPE, b ^ 0x20`.
//! Why: a frame whose payload a stranger's radio chose must never yield a sensor frame or a command,
//! not even after a line error makes a receiver rescan the payload for a sync marker. With the
//! stuffing, a fixed frame can start only where the sender put one (docs/protocol.md, "Radio
//! frames").

use crate::wire::check_envelope;
use crate::{FrameError, LinkFrame, COMMAND_SYNC, MAX_FRAME_LEN, SENSOR_SYNC};

/// Most payload bytes (stuffed, as on the wire) in one radio frame: 64 keeps a downlink frame at
/// 70 bytes (3.0 ms at 230400 baud), so a command never waits more than that behind one, and one
/// frame per 75 Hz period carries 4 800 B/s, the daemon's default MAVLink stream.
pub const RADIO_PAYLOAD_MAX: usize = 64;
/// Bytes of a radio frame around its payload: sync, version, length, CRC.
pub const RADIO_OVERHEAD: usize = 6;
/// The longest radio frame on the wire.
pub const RADIO_FRAME_MAX: usize = RADIO_PAYLOAD_MAX + RADIO_OVERHEAD;
/// Sync of a DOWNLINK frame (board → MCU: the daemon's MAVLink for the radio).
pub const DOWNLINK_SYNC: [u8; 2] = [0x96, 0x69];
/// Sync of an UPLINK frame (MCU → board: what the radio received).
pub const UPLINK_SYNC: [u8; 2] = [0xE1, 0x1E];
/// Version of both radio frames' layout.
pub const RADIO_FRAME_VERSION: u8 = 1;
/// The stuffing escape: `ESCAPE, b ^ 0x20` stands for a reserved byte `b`.
pub const ESCAPE: u8 = 0x7D;
/// XOR applied to an escaped byte.
const ESCAPE_XOR: u8 = 0x20;

/// Whether a ground-link byte must be escaped in a radio payload.
pub const fn is_reserved(byte: u8) -> bool {
    byte == SENSOR_SYNC[0] || byte == COMMAND_SYNC[0] || byte == ESCAPE
}

/// One radio frame's payload, stuffed (as it travels). Built by [`RadioFrame::stuff`], read back
/// by [`RadioFrame::unstuff`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RadioFrame {
    len: u8,
    payload: [u8; RADIO_PAYLOAD_MAX],
}

impl Default for RadioFrame {
    fn default() -> Self {
        Self::new()
    }
}

impl RadioFrame {
    /// An empty frame.
    pub const fn new() -> Self {
        Self {
            len: 0,
            payload: [0; RADIO_PAYLOAD_MAX],
        }
    }

    /// The stuffed payload.
    pub fn payload(&self) -> &[u8] {
        self.payload.get(..usize::from(self.len)).unwrap_or(&[])
    }

    /// Whether the frame carries nothing.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Bytes of this frame on the wire.
    pub fn wire_len(&self) -> usize {
        usize::from(self.len) + RADIO_OVERHEAD
    }

    /// Appends as many of `bytes` (ground-link bytes) as fit, stuffed; returns how many were taken.
    /// A reserved byte that no longer fits whole (2 bytes) is left for the next frame.
    pub fn stuff(&mut self, bytes: &[u8]) -> usize {
        let mut taken = 0;
        for &b in bytes {
            let room = RADIO_PAYLOAD_MAX - usize::from(self.len);
            if is_reserved(b) {
                if room < 2 {
                    break;
                }
                self.put(ESCAPE);
                self.put(b ^ ESCAPE_XOR);
            } else {
                if room < 1 {
                    break;
                }
                self.put(b);
            }
            taken += 1;
        }
        taken
    }

    fn put(&mut self, b: u8) {
        if let Some(slot) = self.payload.get_mut(usize::from(self.len)) {
            *slot = b;
            self.len += 1;
        }
    }

    /// The ground-link bytes, unstuffed, into `out`; returns how many were written. A payload that
    /// ends in an escape or escapes a byte that needs none is [`FrameError::Stuffing`] (no sender of
    /// ours writes one: its CRC passed, so it was built that way).
    pub fn unstuff(&self, out: &mut [u8; RADIO_PAYLOAD_MAX]) -> Result<usize, FrameError> {
        let mut n = 0;
        let mut escaped = false;
        for &b in self.payload() {
            let value = if escaped {
                escaped = false;
                let v = b ^ ESCAPE_XOR;
                if !is_reserved(v) {
                    return Err(FrameError::Stuffing);
                }
                v
            } else if b == ESCAPE {
                escaped = true;
                continue;
            } else if is_reserved(b) {
                return Err(FrameError::Stuffing);
            } else {
                b
            };
            if let Some(slot) = out.get_mut(n) {
                *slot = value;
                n += 1;
            }
        }
        if escaped {
            return Err(FrameError::Stuffing);
        }
        Ok(n)
    }

    /// Encodes the frame with `sync` ([`DOWNLINK_SYNC`] or [`UPLINK_SYNC`]) into `out`; returns its
    /// length ([`wire_len`](Self::wire_len)).
    pub fn encode(&self, sync: [u8; 2], out: &mut [u8; RADIO_FRAME_MAX]) -> usize {
        let n = usize::from(self.len);
        let [s0, s1] = sync;
        let head = [s0, s1, RADIO_FRAME_VERSION, self.len];
        if let Some(dst) = out.get_mut(..4) {
            dst.copy_from_slice(&head);
        }
        if let Some(dst) = out.get_mut(4..4 + n) {
            dst.copy_from_slice(self.payload());
        }
        let crc = crate::crc16(out.get(..4 + n).unwrap_or(&[]));
        if let Some(dst) = out.get_mut(4 + n..6 + n) {
            dst.copy_from_slice(&crc.to_le_bytes());
        }
        n + RADIO_OVERHEAD
    }

    /// Decodes one whole frame with `sync` (length, sync, version, length byte, CRC, stuffing).
    pub fn decode(frame: &[u8], sync: [u8; 2]) -> Result<Self, FrameError> {
        let declared = match frame.get(3) {
            Some(&n) => usize::from(n),
            None => {
                return Err(FrameError::Length {
                    expected: RADIO_OVERHEAD,
                    found: frame.len(),
                })
            }
        };
        if declared > RADIO_PAYLOAD_MAX {
            return Err(FrameError::PayloadLength {
                found: declared as u8,
            });
        }
        check_envelope(frame, declared + RADIO_OVERHEAD, sync, RADIO_FRAME_VERSION)?;
        let mut f = Self::new();
        if let Some(payload) = frame.get(4..4 + declared) {
            for &b in payload {
                f.put(b);
            }
        }
        let mut scratch = [0u8; RADIO_PAYLOAD_MAX];
        f.unstuff(&mut scratch)?;
        Ok(f)
    }
}

/// What a [`LinkDecoder`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkEvent<F> {
    /// A fixed frame (sensor or command) of this direction.
    Frame(F),
    /// A rejected fixed-frame candidate.
    FrameError(FrameError),
    /// A radio frame (its payload still stuffed; [`RadioFrame::unstuff`] gives the bytes).
    Radio(RadioFrame),
    /// A rejected radio-frame candidate: costs the ground link only.
    RadioError(FrameError),
}

/// What a [`LinkDecoder`] has seen. Counters wrap at 2^32.
///
/// Invariant: `bytes_in == frames * F::LEN + radio_bytes + bytes_dropped + buffered()`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    /// Bytes pushed.
    pub bytes_in: u32,
    /// Fixed frames decoded.
    pub frames: u32,
    /// Bytes discarded: garbage between frames and the bytes of rejected candidates of either kind.
    pub bytes_dropped: u32,
    /// Fixed candidates rejected for their CRC.
    pub crc_errors: u32,
    /// Fixed candidates rejected for their version byte.
    pub version_errors: u32,
    /// Fixed candidates whose CRC matched but whose mode field is not a mode.
    pub mode_errors: u32,
    /// Radio frames decoded.
    pub radio_frames: u32,
    /// Bytes of the radio frames decoded (overhead included).
    pub radio_bytes: u32,
    /// Radio candidates rejected (version, length, CRC, stuffing).
    pub radio_errors: u32,
}

enum Step<F> {
    NeedMore,
    Resynced,
    Event(LinkEvent<F>),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Fixed,
    Radio,
}

/// Finds the fixed frames `F` of one direction and that direction's radio frames in one byte
/// stream, with [`crate::StreamDecoder`]'s rules (docs/protocol.md, "Receiving"): hunt for either
/// sync, check the version (and a radio frame's length byte), decide at the full length, and after
/// a rejected candidate rescan its bytes from the second one for either kind. No allocation, no
/// panic, [`MAX_FRAME_LEN`] bytes of buffer.
#[derive(Debug, Clone)]
pub struct LinkDecoder<F> {
    buf: [u8; MAX_FRAME_LEN],
    len: usize,
    radio_sync: [u8; 2],
    stats: LinkStats,
    frame: core::marker::PhantomData<F>,
}

impl<F: LinkFrame> LinkDecoder<F> {
    /// A decoder for `F` and the radio frames with `radio_sync` ([`DOWNLINK_SYNC`] on the MCU,
    /// [`UPLINK_SYNC`] on the board).
    pub const fn new(radio_sync: [u8; 2]) -> Self {
        Self {
            buf: [0; MAX_FRAME_LEN],
            len: 0,
            radio_sync,
            stats: LinkStats {
                bytes_in: 0,
                frames: 0,
                bytes_dropped: 0,
                crc_errors: 0,
                version_errors: 0,
                mode_errors: 0,
                radio_frames: 0,
                radio_bytes: 0,
                radio_errors: 0,
            },
            frame: core::marker::PhantomData,
        }
    }

    /// Counters since construction.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    /// Bytes held as the start of a candidate.
    pub fn buffered(&self) -> usize {
        self.len
    }

    fn candidate(&self) -> &[u8] {
        self.buf.get(..self.len).unwrap_or(&[])
    }

    fn kind_of(&self, bytes: &[u8]) -> Option<Kind> {
        let fixed = [F::SYNC[0], F::SYNC[1], F::VERSION];
        let radio = [self.radio_sync[0], self.radio_sync[1], RADIO_FRAME_VERSION];
        let matches = |e: &[u8; 3]| bytes.iter().zip(e.iter()).all(|(b, e)| b == e);
        if matches(&fixed) {
            Some(Kind::Fixed)
        } else if matches(&radio) {
            Some(Kind::Radio)
        } else {
            None
        }
    }

    /// Feeds one byte; calls `on_event` for every candidate this byte completed or revealed as bad,
    /// and for every one a rescan then found complete in the buffer (a frame that began inside a
    /// rejected candidate is delivered as soon as its last byte is in, never a byte later).
    pub fn push(&mut self, byte: u8, on_event: &mut impl FnMut(LinkEvent<F>)) {
        self.stats.bytes_in = self.stats.bytes_in.wrapping_add(1);
        let Some(slot) = self.buf.get_mut(self.len) else {
            // Unreachable: every step below keeps len < MAX_FRAME_LEN. Recover anyway.
            self.discard(self.len);
            return;
        };
        *slot = byte;
        self.len += 1;
        // Each step that does not wait for more bytes removes at least one byte: this ends.
        while self.len > 0 {
            match self.step() {
                Step::NeedMore => break,
                Step::Resynced => {}
                Step::Event(e) => on_event(e),
            }
        }
    }

    /// Feeds a chunk; calls `on_event` for every event, in order.
    pub fn feed(&mut self, chunk: &[u8], mut on_event: impl FnMut(LinkEvent<F>)) {
        for &b in chunk {
            self.push(b, &mut on_event);
        }
    }

    /// Looks at the candidate from its first byte: drops what cannot start a frame, reports a bad
    /// version or length byte, decides a complete candidate.
    fn step(&mut self) -> Step<F> {
        let c = self.candidate();
        let kind = self.kind_of(c.get(..2.min(c.len())).unwrap_or(&[]));
        let Some(kind) = kind else {
            self.resync();
            return Step::Resynced;
        };
        let version = match kind {
            Kind::Fixed => F::VERSION,
            Kind::Radio => RADIO_FRAME_VERSION,
        };
        if let Some(&found) = c.get(2) {
            if found != version {
                self.resync();
                let e = FrameError::Version { found };
                return Step::Event(match kind {
                    Kind::Fixed => {
                        self.stats.version_errors = self.stats.version_errors.wrapping_add(1);
                        LinkEvent::FrameError(e)
                    }
                    Kind::Radio => {
                        self.stats.radio_errors = self.stats.radio_errors.wrapping_add(1);
                        LinkEvent::RadioError(e)
                    }
                });
            }
        }
        let total = match kind {
            Kind::Fixed => F::LEN,
            Kind::Radio => match c.get(3) {
                None => return Step::NeedMore,
                Some(&n) if usize::from(n) > RADIO_PAYLOAD_MAX => {
                    self.stats.radio_errors = self.stats.radio_errors.wrapping_add(1);
                    self.resync();
                    return Step::Event(LinkEvent::RadioError(FrameError::PayloadLength {
                        found: n,
                    }));
                }
                Some(&n) => usize::from(n) + RADIO_OVERHEAD,
            },
        };
        if self.len < total {
            return Step::NeedMore;
        }
        Step::Event(match kind {
            Kind::Fixed => self.decide_fixed(total),
            Kind::Radio => self.decide_radio(total),
        })
    }

    fn decide_fixed(&mut self, total: usize) -> LinkEvent<F> {
        match F::decode(self.candidate().get(..total).unwrap_or(&[])) {
            Ok(f) => {
                self.stats.frames = self.stats.frames.wrapping_add(1);
                self.consume(total);
                LinkEvent::Frame(f)
            }
            Err(e) => {
                let counter = match e {
                    FrameError::Mode { .. } => &mut self.stats.mode_errors,
                    FrameError::Version { .. } => &mut self.stats.version_errors,
                    _ => &mut self.stats.crc_errors,
                };
                *counter = counter.wrapping_add(1);
                self.resync();
                LinkEvent::FrameError(e)
            }
        }
    }

    fn decide_radio(&mut self, total: usize) -> LinkEvent<F> {
        match RadioFrame::decode(
            self.candidate().get(..total).unwrap_or(&[]),
            self.radio_sync,
        ) {
            Ok(f) => {
                self.stats.radio_frames = self.stats.radio_frames.wrapping_add(1);
                // total <= RADIO_FRAME_MAX: the cast is exact.
                self.stats.radio_bytes = self.stats.radio_bytes.wrapping_add(total as u32);
                self.consume(total);
                LinkEvent::Radio(f)
            }
            Err(e) => {
                self.stats.radio_errors = self.stats.radio_errors.wrapping_add(1);
                self.resync();
                LinkEvent::RadioError(e)
            }
        }
    }

    /// Removes a decoded frame's bytes (not counted as dropped).
    fn consume(&mut self, count: usize) {
        let count = count.min(self.len);
        self.buf.copy_within(count..self.len, 0);
        self.len -= count;
    }

    /// Drops the candidate's first byte, then every byte up to the next one that could start a
    /// frame of either kind.
    fn resync(&mut self) {
        let candidate = self.candidate();
        let start = (1..candidate.len())
            .find(|&i| {
                candidate.get(i..).is_some_and(|rest| {
                    self.kind_of(rest.get(..3.min(rest.len())).unwrap_or(&[]))
                        .is_some()
                })
            })
            .unwrap_or(candidate.len());
        self.discard(start);
    }

    fn discard(&mut self, count: usize) {
        let count = count.min(self.len);
        self.buf.copy_within(count..self.len, 0);
        self.len -= count;
        self.stats.bytes_dropped = self.stats.bytes_dropped.wrapping_add(count as u32);
    }
}
