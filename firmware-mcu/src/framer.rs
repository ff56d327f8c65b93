//! Interrupt-side message framing for the sensor UARTs.
//!
//! The paper's rule (§3.1.1): the handler "gets the data and stores the timestamp (for the first
//! byte of data of each message only)", then returns; validation happens in the main loop. To know
//! which byte is a first byte, and when a message is complete so that it can flip the Fig. 4 buffer,
//! the handler needs just enough framing, and no more:
//!
//! * **Line silence.** Every sensor here sends its messages as bursts with idle time between them
//!   (the IMU's 31 bytes take 8.1 ms of its 13.3 ms period; the magnetometer's 7 bytes 3.6 ms of
//!   6.5 ms). A byte that arrives more than `gap_us` after the previous one starts a new message, and
//!   an incomplete message before it is dropped as truncated. This is what re-aligns the framing after
//!   garbage, whatever the garbage was.
//! * **Length.** Per format: a fixed length chosen by the first byte (3DM-GX1 replies: 0x0C → 31
//!   bytes, 0x28 and 0x10 → 7), a fixed length (HMR2300: 7), or the length field of the header
//!   (UBX). A message is published the moment its last byte arrives, so the main loop is not delayed
//!   by the gap timeout.
//!
//! Per byte the handler does: one timer read (by the caller), one comparison, one byte store, and at a
//! message's end the publication — constant time, no loops.

use crate::handoff::Producer;
use core::sync::atomic::{AtomicU32, Ordering};

/// How a format delimits its messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framing {
    /// The first byte selects the length; a first byte not in the table is dropped.
    ByFirstByte(&'static [(u8, u16)]),
    /// Every message has this length.
    Fixed(u16),
    /// u-blox UBX: `B5 62`, class, id, little-endian payload length, payload, 2 checksum bytes.
    Ubx,
}

/// 3DM-GX1 replies the firmware uses: the 0x0C stream, EEPROM reads and the continuous-mode echo.
pub const GX1_FRAMING: Framing = Framing::ByFirstByte(&[(0x0C, 31), (0x28, 7), (0x10, 7)]);
/// HMR2300 binary samples.
pub const HMR2300_FRAMING: Framing = Framing::Fixed(7);
/// u-blox UBX frames.
pub const UBX_FRAMING: Framing = Framing::Ubx;

/// What the handler did with a byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOutcome {
    /// Stored as part of a message.
    Stored,
    /// The byte completed a message of this length, now published.
    Published(u16),
    /// The byte could not start a message and was dropped.
    Dropped,
    /// The message being received was longer than the buffer (UBX length field) and was dropped.
    Oversized,
}

/// Counters the handler keeps and the main loop reads (single writer: plain load + store).
#[derive(Debug, Default)]
pub struct RxCounters {
    /// Bytes that could not start a message, or belonged to a dropped one.
    pub bytes_dropped: AtomicU32,
    /// Messages cut short by line silence.
    pub truncated: AtomicU32,
    /// Messages longer than the buffer.
    pub oversized: AtomicU32,
    /// Messages published.
    pub published: AtomicU32,
}

impl RxCounters {
    /// Zeroed counters (usable in a `static`).
    pub const fn new() -> Self {
        Self {
            bytes_dropped: AtomicU32::new(0),
            truncated: AtomicU32::new(0),
            oversized: AtomicU32::new(0),
            published: AtomicU32::new(0),
        }
    }

    fn add(counter: &AtomicU32, n: u32) {
        counter.store(
            counter.load(Ordering::Relaxed).wrapping_add(n),
            Ordering::Relaxed,
        );
    }

    /// A consistent-enough copy for reporting (each counter is read atomically).
    pub fn snapshot(&self) -> RxCountersSnapshot {
        RxCountersSnapshot {
            bytes_dropped: self.bytes_dropped.load(Ordering::Relaxed),
            truncated: self.truncated.load(Ordering::Relaxed),
            oversized: self.oversized.load(Ordering::Relaxed),
            published: self.published.load(Ordering::Relaxed),
        }
    }
}

/// A copy of [`RxCounters`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RxCountersSnapshot {
    /// See [`RxCounters::bytes_dropped`].
    pub bytes_dropped: u32,
    /// See [`RxCounters::truncated`].
    pub truncated: u32,
    /// See [`RxCounters::oversized`].
    pub oversized: u32,
    /// See [`RxCounters::published`].
    pub published: u32,
}

/// The receive state of one UART, owned by its interrupt handler.
pub struct UartFramer<'a, const N: usize> {
    producer: Producer<'a, N>,
    counters: &'a RxCounters,
    framing: Framing,
    gap_us: u32,
    /// Time from a byte's start bit at the pin to its receive interrupt (10 bit times at 8N1),
    /// subtracted from the interrupt's clock reading so the timestamp is the first byte's arrival.
    byte_time_us: u32,
    /// Bytes of the current message stored so far (0: between messages).
    pos: u16,
    /// Length of the current message once known (0: not yet).
    expected: u16,
    /// Set while skipping the rest of an oversized message until the line goes silent.
    skipping: bool,
    /// Low byte of a UBX payload length, between header bytes 4 and 5.
    ubx_len_lo: u8,
    t_first_us: u32,
    t_last_us: u32,
}

impl<'a, const N: usize> UartFramer<'a, N> {
    /// A framer writing into `producer`. `gap_us`: line silence that separates messages — more than
    /// two byte times and less than the sensor's idle time between messages. `N` must fit a u16.
    pub fn new(
        producer: Producer<'a, N>,
        counters: &'a RxCounters,
        framing: Framing,
        gap_us: u32,
    ) -> Self {
        Self {
            producer,
            counters,
            framing,
            gap_us,
            byte_time_us: 0,
            pos: 0,
            expected: 0,
            skipping: false,
            ubx_len_lo: 0,
            t_first_us: 0,
            t_last_us: 0,
        }
    }

    /// A framer for a line at `baud` (8N1): a message ends after 3 byte times of silence, and first-byte
    /// times are corrected for the byte's own reception time.
    pub fn for_baud(
        producer: Producer<'a, N>,
        counters: &'a RxCounters,
        framing: Framing,
        baud: u32,
    ) -> Self {
        let mut framer = Self::new(producer, counters, framing, 0);
        framer.set_baud(baud);
        framer
    }

    /// Changes the silence threshold (after a baud-rate change).
    pub fn set_gap_us(&mut self, gap_us: u32) {
        self.gap_us = gap_us;
    }

    /// Sets the line's timing explicitly: the first-byte correction (one character time, µs; 0 for
    /// none) and the silence threshold, for a board whose thresholds are not the default 3 bytes.
    pub fn set_line_timing(&mut self, byte_time_us: u32, gap_us: u32) {
        self.byte_time_us = byte_time_us;
        self.gap_us = gap_us;
    }

    /// Adapts the silence threshold (3 byte times) and the reception-time correction to a new baud rate.
    pub fn set_baud(&mut self, baud: u32) {
        let byte_time_us = 10_000_000 / baud.max(1);
        self.byte_time_us = byte_time_us;
        self.gap_us = 3 * byte_time_us;
    }

    /// The handler's whole job for one received byte, which arrived at `t_us` on the MCU clock.
    pub fn on_byte(&mut self, byte: u8, t_us: u32) -> ByteOutcome {
        let silent = t_us.wrapping_sub(self.t_last_us) > self.gap_us;
        self.t_last_us = t_us;
        if silent {
            if self.pos > 0 {
                RxCounters::add(&self.counters.truncated, 1);
                RxCounters::add(&self.counters.bytes_dropped, u32::from(self.pos));
                self.pos = 0;
            }
            self.skipping = false;
        }
        if self.skipping {
            RxCounters::add(&self.counters.bytes_dropped, 1);
            return ByteOutcome::Dropped;
        }
        if self.framing == Framing::Ubx {
            match self.pos {
                // Not a UBX header after all: drop the false B5; this byte may start one itself.
                1 if byte != 0x62 => {
                    RxCounters::add(&self.counters.bytes_dropped, 1);
                    self.pos = 0;
                }
                4 => self.ubx_len_lo = byte,
                5 => {
                    let total = 8 + (usize::from(byte) << 8 | usize::from(self.ubx_len_lo));
                    if total > N {
                        RxCounters::add(&self.counters.oversized, 1);
                        RxCounters::add(&self.counters.bytes_dropped, u32::from(self.pos) + 1);
                        self.pos = 0;
                        self.skipping = true;
                        return ByteOutcome::Oversized;
                    }
                    // total <= N <= u16::MAX (checked at construction).
                    self.expected = total as u16;
                }
                _ => {}
            }
        }
        if self.pos == 0 {
            match self.first_byte_length(byte) {
                Some(expected) => {
                    self.expected = expected;
                    self.t_first_us = t_us.wrapping_sub(self.byte_time_us);
                }
                None => {
                    RxCounters::add(&self.counters.bytes_dropped, 1);
                    return ByteOutcome::Dropped;
                }
            }
        }
        self.producer.write(usize::from(self.pos), byte);
        self.pos += 1;
        if self.expected != 0 && self.pos >= self.expected {
            let len = self.pos;
            self.producer.publish(usize::from(len), self.t_first_us);
            RxCounters::add(&self.counters.published, 1);
            self.pos = 0;
            return ByteOutcome::Published(len);
        }
        ByteOutcome::Stored
    }

    /// The message length a first byte announces (UBX: a placeholder until the length field), or
    /// `None` when the byte cannot start a message.
    fn first_byte_length(&self, byte: u8) -> Option<u16> {
        let len = match self.framing {
            Framing::ByFirstByte(table) => table
                .iter()
                .find(|(b, _)| *b == byte)
                .map(|(_, len)| *len)?,
            Framing::Fixed(len) => len,
            // The length is known once the header's length field is in (byte 5).
            Framing::Ubx if byte == 0xB5 => 0,
            Framing::Ubx => return None,
        };
        (usize::from(len) <= N).then_some(len)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec::Vec;

    use super::*;
    use crate::handoff::DoubleBuffer;

    /// Feeds `(byte, t_us)` pairs and collects every published message as (bytes, t_first_us).
    fn run<const N: usize>(
        framing: Framing,
        gap_us: u32,
        input: &[(u8, u32)],
    ) -> (Vec<(Vec<u8>, u32)>, RxCountersSnapshot) {
        let buffer = DoubleBuffer::<N>::new();
        let counters = RxCounters::new();
        let mut framer = UartFramer::new(
            buffer.producer().expect("producer"),
            &counters,
            framing,
            gap_us,
        );
        let mut out = Vec::new();
        for &(b, t) in input {
            if let ByteOutcome::Published(_) = framer.on_byte(b, t) {
                let m = buffer.latest().expect("just published");
                out.push((m.bytes().to_vec(), m.t_first_us));
            }
        }
        (out, counters.snapshot())
    }

    /// Bytes sent back to back from `t0` at `byte_us` per byte.
    fn burst(bytes: &[u8], t0: u32, byte_us: u32) -> Vec<(u8, u32)> {
        bytes
            .iter()
            .enumerate()
            .map(|(k, b)| (*b, t0.wrapping_add(k as u32 * byte_us)))
            .collect()
    }

    fn imu_message(tag: u8) -> Vec<u8> {
        let mut m = std::vec![0x0C];
        m.extend(std::iter::repeat_n(tag, 30));
        m
    }

    #[test]
    fn imu_messages_are_published_at_their_last_byte_with_their_first_byte_time() {
        let mut input = burst(&imu_message(1), 1000, 260);
        input.extend(burst(&imu_message(2), 14_333, 260));
        let (out, c) = run::<32>(GX1_FRAMING, 600, &input);
        assert_eq!(
            out,
            std::vec![(imu_message(1), 1000), (imu_message(2), 14_333)]
        );
        assert_eq!(c.published, 2);
        assert_eq!(c.bytes_dropped, 0);
    }

    #[test]
    fn garbage_before_a_message_is_dropped_and_silence_realigns() {
        // A burst of junk that happens to start with 0x0C takes 31 bytes of junk+message, but the
        // silence before the next message realigns the framer on that message's first byte.
        let mut junk = std::vec![0x0C, 0x55, 0x66];
        junk.extend(imu_message(1));
        let mut input = burst(&junk, 0, 260);
        input.extend(burst(&imu_message(2), 20_000, 260));
        let (out, c) = run::<32>(GX1_FRAMING, 600, &input);
        assert_eq!(
            out.len(),
            2,
            "one misaligned (checksum will reject it), then the real one"
        );
        assert_eq!(out[1], (imu_message(2), 20_000));
        assert_eq!(
            c.bytes_dropped, 3,
            "the 3 leftover bytes of the first burst cannot start a message"
        );
    }

    #[test]
    fn a_truncated_message_is_counted_and_the_next_survives() {
        let mut input = burst(&imu_message(1)[..20], 0, 260);
        input.extend(burst(&imu_message(2), 13_333, 260));
        let (out, c) = run::<32>(GX1_FRAMING, 600, &input);
        assert_eq!(out, std::vec![(imu_message(2), 13_333)]);
        assert_eq!((c.truncated, c.bytes_dropped), (1, 20));
    }

    #[test]
    fn bytes_that_cannot_start_a_message_are_dropped() {
        let input = burst(&[0x00, 0xFF, 0x42], 0, 260);
        let (out, c) = run::<32>(GX1_FRAMING, 600, &input);
        assert!(out.is_empty());
        assert_eq!(c.bytes_dropped, 3);
    }

    #[test]
    fn eeprom_replies_are_framed_by_their_first_byte() {
        let reply = [0x28, 0x03, 0xE8, 0x00, 0x10, 0x04, 0x23];
        let (out, _) = run::<32>(GX1_FRAMING, 600, &burst(&reply, 50, 260));
        assert_eq!(out, std::vec![(reply.to_vec(), 50)]);
    }

    fn ubx(class: u8, id: u8, payload: &[u8]) -> Vec<u8> {
        let mut f = std::vec![
            0xB5,
            0x62,
            class,
            id,
            payload.len() as u8,
            (payload.len() >> 8) as u8
        ];
        f.extend_from_slice(payload);
        f.extend_from_slice(&[0xAA, 0xBB]); // checksum is the main loop's business
        f
    }

    #[test]
    fn ubx_frames_back_to_back_are_split_on_their_length_fields() {
        let a = ubx(0x05, 0x01, &[0x06, 0x08]);
        let b = ubx(0x01, 0x06, &[7; 52]);
        let mut bytes = a.clone();
        bytes.extend(&b);
        let (out, c) = run::<64>(UBX_FRAMING, 3000, &burst(&bytes, 0, 1042));
        assert_eq!(out, std::vec![(a, 0), (b, 10 * 1042)]);
        assert_eq!(c.bytes_dropped, 0);
    }

    #[test]
    fn an_oversized_ubx_frame_is_skipped_until_silence() {
        let big = ubx(0x01, 0x06, &[1; 100]);
        let small = ubx(0x01, 0x06, &[2; 52]);
        let mut input = burst(&big, 0, 100);
        input.extend(burst(&small, 50_000, 100));
        let (out, c) = run::<64>(UBX_FRAMING, 3000, &input);
        assert_eq!(out, std::vec![(small, 50_000)]);
        assert_eq!(c.oversized, 1);
        assert_eq!(c.bytes_dropped as usize, big.len());
    }

    #[test]
    fn a_false_ubx_sync_does_not_hide_the_real_one() {
        let f = ubx(0x05, 0x01, &[0x06, 0x08]);
        let mut bytes = std::vec![0xB5, 0xB5];
        bytes.extend_from_slice(&f[1..]);
        let (out, c) = run::<64>(UBX_FRAMING, 3000, &burst(&bytes, 0, 100));
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].0, f);
        assert_eq!(out[0].1, 100, "the time of the real B5");
        assert_eq!(c.bytes_dropped, 1);
    }

    #[test]
    fn a_magnetometer_stream_realigns_on_the_gap_after_an_inserted_byte() {
        let sample = |k: u8| std::vec![k, 0x0D, k, 0x0D, k, 0x0D, 0x0D]; // data bytes equal to CR
        let mut input = Vec::new();
        for k in 0..4u32 {
            let mut s = sample(k as u8 + 1);
            if k == 1 {
                s.insert(3, 0xEE); // one byte of noise mid-sample
            }
            input.extend(burst(&s, k * 6494, 521));
        }
        let (out, c) = run::<8>(HMR2300_FRAMING, 1500, &input);
        let good = out
            .iter()
            .filter(|(b, _)| (1..=4).any(|k| *b == sample(k)))
            .count();
        assert_eq!(
            out.len(),
            4,
            "sample 2 comes out misaligned (the main loop rejects it)"
        );
        assert_eq!(good, 3);
        assert_eq!(out[2], (sample(3), 2 * 6494));
        assert_eq!(c.truncated, 1);
    }

    #[test]
    fn for_baud_stamps_the_start_bit_of_the_first_byte() {
        // At 38400 baud a byte takes 260 µs; its interrupt comes at the end of the byte.
        let buffer = DoubleBuffer::<32>::new();
        let counters = RxCounters::new();
        let mut framer = UartFramer::for_baud(
            buffer.producer().expect("producer"),
            &counters,
            GX1_FRAMING,
            38_400,
        );
        for (k, b) in imu_message(1).iter().enumerate() {
            framer.on_byte(*b, 10_260 + 260 * k as u32);
        }
        assert_eq!(buffer.latest().expect("published").t_first_us, 10_000);
    }

    #[test]
    fn explicit_line_timing_sets_the_correction_and_the_threshold_apart() {
        // The board's thresholds are its own (2.3 bytes for the IMU) and its correction one byte: a
        // byte that comes 2 byte times after the previous one does not split the message.
        let buffer = DoubleBuffer::<32>::new();
        let counters = RxCounters::new();
        let mut framer = UartFramer::new(
            buffer.producer().expect("producer"),
            &counters,
            GX1_FRAMING,
            0,
        );
        framer.set_line_timing(260, 600);
        let msg = imu_message(1);
        for (k, b) in msg.iter().enumerate() {
            let late = if k >= 10 { 260 } else { 0 };
            framer.on_byte(*b, 10_260 + 260 * k as u32 + late);
        }
        assert_eq!(buffer.latest().expect("published").t_first_us, 10_000);
        framer.set_line_timing(0, 600);
        for (k, b) in msg.iter().enumerate() {
            framer.on_byte(*b, 50_000 + 260 * k as u32);
        }
        assert_eq!(buffer.latest().expect("published").t_first_us, 50_000);
        assert_eq!(counters.snapshot().truncated, 0);
    }

    #[test]
    fn time_wraps_around_without_a_false_gap() {
        let input = burst(&imu_message(9), u32::MAX - 1000, 260);
        let (out, _) = run::<32>(GX1_FRAMING, 600, &input);
        assert_eq!(out, std::vec![(imu_message(9), u32::MAX - 1000)]);
    }
}
