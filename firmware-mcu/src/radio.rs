//! The ground station's telemetry radio: a relay, not a MAVLink node.
//!
//! The daemon's MAVLink bytes arrive in DOWNLINK frames (docs/protocol.md, "Radio frames") and go
//! to the radio UART's transmit ring undecoded; the radio's received bytes go up in UPLINK frames,
//! at most one per sensor frame and after it. The one MAVLink message the MCU writes itself is
//! the HEARTBEAT it sends at 1 Hz while the daemon is silent, so a ground station sees a
//! helicopter in failsafe (pilot pass-through) rather than a lost link, with the system and
//! component ids of the daemon's own stream: read from the headers of the messages it relays
//! ([`HeaderPeek`]: MAVLink 2 header bytes 5 and 6, nothing decoded), the configured ones until a
//! message has been seen. Nothing here can reach a
//! command, a sensor frame or the main loop's timing: the rings are bounded, overflow is dropped
//! and counted, and the uplink is built from whatever is already in the ring.

use heapless::Deque;
use heli_protocol::{RadioFrame, RADIO_FRAME_MAX, UPLINK_SYNC};

/// Radio transmit ring, bytes: 512 hold two periods of the daemon's downlink at its most (two
/// frames of 64 per sensor frame) while the 57600-baud radio sends 77 bytes per period.
pub const RADIO_TX_RING: usize = 512;
/// Radio receive ring, bytes: 256 hold 44 ms of a 57600-baud radio, three IMU periods, more than
/// the uplink's one frame per period leaves behind of a ground station's bursts.
pub const RADIO_RX_RING: usize = 256;
/// The MCU's own HEARTBEAT: MAVLink 2, 9-byte payload, 21 bytes on the radio.
pub const HEARTBEAT_LEN: usize = 21;
/// Period of the MCU's own heartbeat, µs (MAVLink's 1 Hz).
pub const HEARTBEAT_PERIOD_US: u32 = 1_000_000;

/// MAVLink HEARTBEAT's id and CRC_EXTRA (common.xml: the seed of its field list's hash).
const HEARTBEAT_MSG_ID: u32 = 0;
const HEARTBEAT_CRC_EXTRA: u8 = 50;
/// MAV_TYPE_HELICOPTER.
const MAV_TYPE_HELICOPTER: u8 = 4;
/// MAV_AUTOPILOT_GENERIC, as the daemon reports.
const MAV_AUTOPILOT_GENERIC: u8 = 0;
/// MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED: the pilot flies.
const BASE_MODE_PILOT: u8 = 0x01 | 0x40;
/// MAV_MODE_FLAG_SAFETY_ARMED: in the air (no skid switch closed), as the daemon reports.
const BASE_MODE_ARMED: u8 = 0x80;
/// MAV_STATE_CRITICAL: what the daemon reports in failsafe.
const MAV_STATE_CRITICAL: u8 = 5;
/// Our custom mode for failsafe (crates/telemetry's `FlightMode::Failsafe`).
const CUSTOM_MODE_FAILSAFE: u32 = 2;

/// MAVLink 2's start byte.
const MAVLINK2_STX: u8 = 0xFD;
/// MAVLink 2 incompat_flags: signed (13 signature bytes follow the CRC); the only flag defined.
const IFLAG_SIGNED: u8 = 0x01;
/// A MAVLink 2 message's bytes beside its payload: 10 header, 2 CRC.
const MAVLINK2_OVERHEAD: u16 = 12;
/// A signature's bytes.
const MAVLINK2_SIGNATURE: u16 = 13;

/// Where the relayed stream is within its current MAVLink 2 message, to read each message's
/// system and component ids (header bytes 5 and 6 after the start byte) without decoding it: the
/// start byte, the payload length (byte 1) and the signed flag (byte 2) give where the next
/// message starts. A stream entered in the middle (the MCU's boot, a lost DOWNLINK frame, a byte
/// where a start was due) is hunted for a start byte, and the message found so is not believed
/// (a 0xFD inside a payload looks like a start): only a message that begins exactly where a whole
/// one ended gives its ids. No CRC is checked (that needs each message's CRC_EXTRA: decoding);
/// the link's own CRC has checked every DOWNLINK frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HeaderPeek {
    /// Bytes of the current message seen (0: a start is due, or hunted).
    at: u16,
    /// The current message's length, start byte to CRC or signature, once its byte 1 is seen.
    total: u16,
    /// The current message's system and component ids, once seen.
    ids: (u8, u8),
    /// The current message began where a whole one ended.
    framed: bool,
}

impl HeaderPeek {
    /// One relayed byte; the ids of the message it ends, if that message is believed.
    pub fn feed(&mut self, b: u8) -> Option<(u8, u8)> {
        match self.at {
            0 if b != MAVLINK2_STX => {
                self.framed = false;
                return None;
            }
            1 => self.total = MAVLINK2_OVERHEAD + u16::from(b),
            2 if b & !IFLAG_SIGNED != 0 => {
                // No MAVLink 2 message: hunt again (this byte is no start either).
                self.lost();
                return None;
            }
            2 if b & IFLAG_SIGNED != 0 => self.total += MAVLINK2_SIGNATURE,
            5 => self.ids.0 = b,
            6 => self.ids.1 = b,
            _ => {}
        }
        self.at += 1;
        if self.at < MAVLINK2_OVERHEAD || self.at < self.total {
            return None;
        }
        self.at = 0;
        let believed = core::mem::replace(&mut self.framed, true);
        believed.then_some(self.ids)
    }

    /// Bytes of the stream were lost: hunt for the next start.
    pub fn lost(&mut self) {
        self.at = 0;
        self.framed = false;
    }
}

/// CRC-16/MCRF4XX (MAVLink's X.25 checksum: poly 0x1021 reflected, init 0xFFFF, no final XOR),
/// one byte at a time as the MAVLink reference `crc_accumulate` does.
pub fn crc_accumulate(crc: u16, byte: u8) -> u16 {
    let mut tmp = byte ^ (crc & 0xFF) as u8;
    tmp ^= tmp << 4;
    let tmp = u16::from(tmp);
    (crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)
}

/// The MCU's HEARTBEAT: MAV_TYPE_HELICOPTER, failsafe (custom mode 2, MAV_STATE_CRITICAL, pilot
/// inputs), armed when `in_air`, from `system_id`/`component_id` with MAVLink sequence `seq`.
pub fn encode_heartbeat(
    system_id: u8,
    component_id: u8,
    seq: u8,
    in_air: bool,
) -> [u8; HEARTBEAT_LEN] {
    let mut out = [0u8; HEARTBEAT_LEN];
    let [c0, c1, c2, c3] = CUSTOM_MODE_FAILSAFE.to_le_bytes();
    let [m0, m1, m2, _] = HEARTBEAT_MSG_ID.to_le_bytes();
    let base_mode = BASE_MODE_PILOT | if in_air { BASE_MODE_ARMED } else { 0 };
    // STX, len, incompat, compat, seq, sysid, compid, msgid (3 LE); payload in MAVLink's field
    // order (largest type first): custom_mode u32, type, autopilot, base_mode, system_status,
    // mavlink_version. Its last byte (3) is not zero, so MAVLink 2's truncation leaves all 9.
    let body = [
        0xFD,
        9,
        0,
        0,
        seq,
        system_id,
        component_id,
        m0,
        m1,
        m2,
        c0,
        c1,
        c2,
        c3,
        MAV_TYPE_HELICOPTER,
        MAV_AUTOPILOT_GENERIC,
        base_mode,
        MAV_STATE_CRITICAL,
        3,
    ];
    let mut crc = 0xFFFF;
    for &b in body.iter().skip(1) {
        crc = crc_accumulate(crc, b);
    }
    crc = crc_accumulate(crc, HEARTBEAT_CRC_EXTRA);
    let (head, tail) = out.split_at_mut(body.len());
    head.copy_from_slice(&body);
    tail.copy_from_slice(&crc.to_le_bytes());
    out
}

/// The radio's counters (wrapping).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RadioStats {
    /// Ground-link bytes relayed from DOWNLINK frames into the transmit ring.
    pub downlink_bytes: u32,
    /// DOWNLINK bytes dropped because the transmit ring was full.
    pub tx_dropped: u32,
    /// DOWNLINK candidates rejected (CRC, version, length, stuffing): cost the ground link only.
    pub downlink_errors: u32,
    /// Bytes the radio received (into the receive ring).
    pub rx_bytes: u32,
    /// Received bytes dropped because the receive ring was full (the uplink's bound per period).
    pub rx_dropped: u32,
    /// UPLINK frames built.
    pub uplink_frames: u32,
    /// The MCU's own heartbeats queued (the daemon silent).
    pub heartbeats: u32,
}

/// The relay's state (owned by [`crate::mcu::Mcu`]).
pub struct Radio {
    tx: Deque<u8, RADIO_TX_RING>,
    rx: Deque<u8, RADIO_RX_RING>,
    stats: RadioStats,
    /// An uplink frame may follow the sensor frame just built (one per sensor frame).
    uplink_due: bool,
    next_heartbeat_us: Option<u32>,
    heartbeat_seq: u8,
    /// The relayed stream's place in its messages.
    peek: HeaderPeek,
    /// The daemon's system and component ids, from the last believed message it relayed.
    daemon_ids: Option<(u8, u8)>,
}

impl Default for Radio {
    fn default() -> Self {
        Self::new()
    }
}

impl Radio {
    /// Empty rings.
    pub const fn new() -> Self {
        Self {
            tx: Deque::new(),
            rx: Deque::new(),
            stats: RadioStats {
                downlink_bytes: 0,
                tx_dropped: 0,
                downlink_errors: 0,
                rx_bytes: 0,
                rx_dropped: 0,
                uplink_frames: 0,
                heartbeats: 0,
            },
            uplink_due: false,
            next_heartbeat_us: None,
            heartbeat_seq: 0,
            peek: HeaderPeek {
                at: 0,
                total: 0,
                ids: (0, 0),
                framed: false,
            },
            daemon_ids: None,
        }
    }

    /// The daemon's system and component ids as its relayed messages name them (`None`: no
    /// message believed yet): the MCU's own heartbeat's.
    pub fn daemon_ids(&self) -> Option<(u8, u8)> {
        self.daemon_ids
    }

    /// The counters.
    pub fn stats(&self) -> RadioStats {
        self.stats
    }

    /// Queues ground-link bytes for the radio; what does not fit is dropped and counted.
    pub(crate) fn relay_down(&mut self, bytes: &[u8]) {
        for &b in bytes {
            if let Some(ids) = self.peek.feed(b) {
                self.daemon_ids = Some(ids);
            }
            if self.tx.push_back(b).is_ok() {
                self.stats.downlink_bytes = self.stats.downlink_bytes.wrapping_add(1);
            } else {
                self.stats.tx_dropped = self.stats.tx_dropped.wrapping_add(1);
            }
        }
    }

    pub(crate) fn note_downlink_error(&mut self) {
        self.peek.lost();
        self.stats.downlink_errors = self.stats.downlink_errors.wrapping_add(1);
    }

    /// Moves up to `out.len()` bytes from the transmit ring to the radio UART; returns how many.
    pub fn take_tx(&mut self, out: &mut [u8]) -> usize {
        let mut n = 0;
        for slot in out.iter_mut() {
            match self.tx.pop_front() {
                Some(b) => {
                    *slot = b;
                    n += 1;
                }
                None => break,
            }
        }
        n
    }

    /// Bytes waiting for the radio UART.
    pub fn tx_pending(&self) -> usize {
        self.tx.len()
    }

    /// Bytes the radio received; what does not fit is dropped and counted.
    pub fn on_rx_bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            if self.rx.push_back(b).is_ok() {
                self.stats.rx_bytes = self.stats.rx_bytes.wrapping_add(1);
            } else {
                self.stats.rx_dropped = self.stats.rx_dropped.wrapping_add(1);
            }
        }
    }

    pub(crate) fn sensor_frame_built(&mut self) {
        self.uplink_due = true;
    }

    /// After a sensor frame: the UPLINK frame of what the radio received, if any, into `out`;
    /// returns its length (0: nothing to send, or already sent one for this sensor frame).
    pub fn uplink_frame(&mut self, out: &mut [u8; RADIO_FRAME_MAX]) -> usize {
        if !core::mem::take(&mut self.uplink_due) || self.rx.is_empty() {
            return 0;
        }
        let mut frame = RadioFrame::new();
        // Stuff from the ring's front without taking more than fits (a reserved byte is 2).
        let (a, b) = self.rx.as_slices();
        let taken_a = frame.stuff(a);
        let taken_b = if taken_a == a.len() {
            frame.stuff(b)
        } else {
            0
        };
        for _ in 0..taken_a + taken_b {
            self.rx.pop_front();
        }
        self.stats.uplink_frames = self.stats.uplink_frames.wrapping_add(1);
        frame.encode(UPLINK_SYNC, out)
    }

    /// With the daemon silent, the MCU's own heartbeat every [`HEARTBEAT_PERIOD_US`]; a heartbeat
    /// is queued whole or not at all. `silent` false re-arms it for the next silence (first one at
    /// once). Its ids are the daemon's ([`Self::daemon_ids`]), `default_ids` until it has named
    /// them.
    pub(crate) fn heartbeat(
        &mut self,
        silent: bool,
        now_us: u32,
        default_ids: (u8, u8),
        in_air: bool,
    ) {
        if !silent {
            self.next_heartbeat_us = None;
            return;
        }
        let due = *self.next_heartbeat_us.get_or_insert(now_us);
        if (now_us.wrapping_sub(due) as i32) < 0 {
            return;
        }
        self.next_heartbeat_us = Some(due.wrapping_add(HEARTBEAT_PERIOD_US));
        if (now_us.wrapping_sub(due)) >= HEARTBEAT_PERIOD_US {
            self.next_heartbeat_us = Some(now_us.wrapping_add(HEARTBEAT_PERIOD_US));
        }
        if RADIO_TX_RING - self.tx.len() < HEARTBEAT_LEN {
            self.stats.tx_dropped = self.stats.tx_dropped.wrapping_add(HEARTBEAT_LEN as u32);
            return;
        }
        let (sys, comp) = self.daemon_ids.unwrap_or(default_ids);
        let hb = encode_heartbeat(sys, comp, self.heartbeat_seq, in_air);
        self.heartbeat_seq = self.heartbeat_seq.wrapping_add(1);
        for b in hb {
            let _ = self.tx.push_back(b);
        }
        self.stats.heartbeats = self.stats.heartbeats.wrapping_add(1);
    }
}
