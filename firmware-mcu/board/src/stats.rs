//! Byte and event counters shared between the interrupt handlers and the 1 Hz health log.
//! Plain atomics: a handler adds one in a few cycles, without a lock.

use core::sync::atomic::{AtomicU32, Ordering};

/// A monotonically increasing event counter.
pub struct Counter(AtomicU32);

impl Counter {
    /// A counter at zero.
    pub const fn new() -> Self {
        Self(AtomicU32::new(0))
    }
    /// Adds one.
    #[inline(always)]
    pub fn inc(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
    /// Current value.
    pub fn get(&self) -> u32 {
        self.0.load(Ordering::Relaxed)
    }
}

impl Default for Counter {
    fn default() -> Self {
        Self::new()
    }
}

/// Bytes received from the IMU (USART2).
pub static IMU_BYTES: Counter = Counter::new();
/// Bytes received from the GPS (USART3).
pub static GPS_BYTES: Counter = Counter::new();
/// Bytes received from the magnetometer (UART4).
pub static MAG_BYTES: Counter = Counter::new();
/// Bytes received on the board link (USART1).
pub static LINK_RX_BYTES: Counter = Counter::new();
/// Bytes sent on the board link (USART1).
pub static LINK_TX_BYTES: Counter = Counter::new();
/// Command-link bytes lost because the receive queue was full.
pub static LINK_RX_OVERFLOW: Counter = Counter::new();
/// UART receive errors (overrun, framing, noise, parity), all ports.
pub static UART_ERRORS: Counter = Counter::new();
/// Pilot PWM pulses measured, all channels.
pub static PWM_PULSES: Counter = Counter::new();
/// Landing-gear switch edges.
pub static SWITCH_EDGES: Counter = Counter::new();
/// Bytes received from the telemetry radio (UART5).
pub static RADIO_RX_BYTES: Counter = Counter::new();
/// Bytes sent to the telemetry radio (UART5).
pub static RADIO_TX_BYTES: Counter = Counter::new();
/// Radio bytes lost because the board's receive queue was full (the core's ring counts its own).
pub static RADIO_RX_OVERFLOW: Counter = Counter::new();
/// Radio receive errors (overrun, framing, noise, parity): kept apart from the sensors' count in the
/// frame, so a noisy radio never looks like a failing sensor port.
pub static RADIO_RX_ERRORS: Counter = Counter::new();

/// The last byte a handler read and its µs timestamp (for the bring-up log only).
pub struct LastByte {
    byte: AtomicU32,
    t_us: AtomicU32,
}

impl LastByte {
    /// Nothing received yet (byte reads as 0x100).
    pub const fn new() -> Self {
        Self {
            byte: AtomicU32::new(0x100),
            t_us: AtomicU32::new(0),
        }
    }
    /// Records a byte.
    #[inline(always)]
    pub fn set(&self, byte: u8, t_us: u32) {
        self.t_us.store(t_us, Ordering::Relaxed);
        self.byte.store(u32::from(byte), Ordering::Relaxed);
    }
    /// `(byte, t_us)`; byte is 0x100 while nothing was received.
    pub fn get(&self) -> (u32, u32) {
        (
            self.byte.load(Ordering::Relaxed),
            self.t_us.load(Ordering::Relaxed),
        )
    }
}

impl Default for LastByte {
    fn default() -> Self {
        Self::new()
    }
}

/// Last byte received from the IMU.
pub static IMU_LAST: LastByte = LastByte::new();
/// Landing-gear switch mask after the last edge (bit k = switch k closed).
pub static SWITCHES: AtomicU32 = AtomicU32::new(0);
