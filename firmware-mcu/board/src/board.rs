//! Peripheral drivers of the board: what the core sees of the hardware. Pin map and interrupt
//! priorities: `docs/firmware.md`. Nothing here makes a decision; every handler-side method
//! reads the hardware, timestamps, and returns.

use core::sync::atomic::{AtomicU32, Ordering};

use firmware_mcu::baro::Ms5534Bus;
use heli_sensors::ms5534::Command;
use stm32f4xx_hal::{
    gpio::{Alternate, AnyPin, Edge, ExtiPin, Input, Pin, PushPull},
    pac,
    pacext::uart::UartRB,
    prelude::*,
    rcc::{self, Rcc},
    serial::{self, Event as SerialEvent, Serial, Tx, TxISR, TxListen},
    syscfg::SysCfg,
    timer::{PwmChannel, PwmHzManager, PwmManager},
    Listen, ReadFlags,
};

use crate::clocks;
use crate::stats;

// ---------------------------------------------------------------------------------------------
// µs clock (TIM2)
// ---------------------------------------------------------------------------------------------

/// Proof that TIM2 runs as the free-running 1 MHz counter.
pub struct UsClock {
    _tim: pac::TIM2,
}

impl UsClock {
    /// Starts TIM2 (32-bit) counting up at [`clocks::US_CLOCK_HZ`], ARR = 0xFFFF_FFFF, no interrupt.
    /// The prescaler is [`clocks::TIM2_PSC`] (differs between QEMU and hardware).
    pub fn start(tim: pac::TIM2, rcc: &mut Rcc) -> Self {
        <pac::TIM2 as rcc::Enable>::enable(rcc);
        <pac::TIM2 as rcc::Reset>::reset(rcc);
        tim.psc().write(|w| w.psc().set(clocks::TIM2_PSC));
        tim.arr().write(|w| w.arr().set(u32::MAX));
        tim.egr().write(|w| w.ug().set_bit()); // load PSC now
        tim.cr1().write(|w| w.cen().set_bit());
        Self { _tim: tim }
    }
}

/// The MCU's µs clock: TIM2's counter, wraps every 71.6 min. Callable from any priority (a single
/// 32-bit register read, no lock). Reads 0 before [`UsClock::start`].
#[allow(unsafe_code)]
#[inline(always)]
pub fn now_us() -> u32 {
    // SAFETY: a read of TIM2_CNT has no side effect. TIM2 is owned by `UsClock`, which only writes
    // its configuration once, in `init`, before any interrupt is enabled; nothing else touches it.
    unsafe { (*pac::TIM2::ptr()).cnt().read().bits() }
}

// ---------------------------------------------------------------------------------------------
// Sensor UARTs (IMU USART2, GPS USART3, magnetometer UART4)
// ---------------------------------------------------------------------------------------------

/// A receive-interrupt driven sensor port, 8N1, with a small non-blocking transmit buffer for the
/// start-up commands (emptied by the TXE interrupt, or at once while the data register is free).
pub struct SensorUart<U: serial::Instance> {
    serial: Option<Serial<U>>,
    baud: u32,
    tx_buf: [u8; SENSOR_TX_CAPACITY],
    tx_len: u8,
    tx_pos: u8,
}

/// Largest command [`SensorUart::send`] takes (the longest start-up command, UBX CFG-RATE, is 14
/// bytes; the HMR2300 commands are at most 9).
pub const SENSOR_TX_CAPACITY: usize = 16;

/// The port is still sending the previous command, or the command is longer than
/// [`SENSOR_TX_CAPACITY`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TxBusy;

/// Lowest and highest baud rate [`SensorUart::set_baud`] accepts.
pub const BAUD_RANGE: core::ops::RangeInclusive<u32> = 1_200..=921_600;

impl<U: serial::Instance> SensorUart<U> {
    /// Configures the port at `baud` 8N1 and enables its RXNE interrupt (the NVIC line is
    /// unmasked by RTIC).
    pub fn new(
        uart: U,
        pins: (impl Into<U::Tx<PushPull>>, impl Into<U::Rx<PushPull>>),
        baud: u32,
        rcc: &mut Rcc,
    ) -> Self {
        let Ok(mut s) = Serial::new(uart, pins, Self::config(baud), rcc) else {
            panic!("sensor UART baud rate");
        };
        s.listen(SerialEvent::RxNotEmpty);
        Self {
            serial: Some(s),
            baud,
            tx_buf: [0; SENSOR_TX_CAPACITY],
            tx_len: 0,
            tx_pos: 0,
        }
    }

    fn config(baud: u32) -> serial::Config {
        serial::Config::default()
            .baudrate(baud.bps())
            .wordlength_8()
            .parity_none()
            .stopbits(serial::config::StopBits::STOP1)
    }

    /// Current baud rate.
    pub fn baud(&self) -> u32 {
        self.baud
    }

    /// Re-configures the baud rate at run time (start-up `Action::SetBaud`: magnetometer
    /// 9600 ↔ 19200): UE off, BRR, UE on (16× oversampling, BRR = pclk / baud rounded, as the HAL
    /// computes it). A byte being received is lost, and one being sent would be garbled, so the
    /// caller waits for [`SensorUart::tx_complete`] first; the current speed is a no-op. Short:
    /// call it under the port's lock. The port's handler adapts its framer's gap at its next byte.
    pub fn set_baud(&mut self, baud: u32, rcc: &Rcc) -> Result<(), serial::config::InvalidConfig> {
        if baud == self.baud {
            return Ok(());
        }
        let pclk = <U as rcc::BusClock>::clock(&rcc.clocks).raw();
        if !BAUD_RANGE.contains(&baud) || pclk / 16 < baud {
            return Err(serial::config::InvalidConfig);
        }
        let div = (pclk + baud / 2) / baud;
        #[allow(unsafe_code)]
        // SAFETY: `self.serial` owns the peripheral and `&mut self` is exclusive (the port's
        // handler takes the same lock); only CR1.UE and BRR are written, as `Serial::new` does.
        let rb = unsafe { &*<U as stm32f4xx_hal::Ptr>::PTR };
        rb.cr1().modify(|_, w| w.ue().clear_bit());
        #[allow(unsafe_code)]
        // SAFETY: any 16-bit value is a valid BRR (div < 2^16: pclk / 1200 for pclk ≤ 42 MHz).
        rb.brr().write(|w| unsafe { w.bits(div as u16) });
        rb.cr1().modify(|_, w| w.ue().set_bit());
        self.baud = baud;
        Ok(())
    }

    /// Called from the port's interrupt handler: the received byte and the µs time read on entry
    /// (`None` if the interrupt had no byte). Receive errors (overrun, framing, noise, parity) are
    /// counted in `errors` (the core's `Channels::uart_overruns`) and in [`stats::UART_ERRORS`], and
    /// the byte is dropped.
    /// The same interrupt also moves the next byte(s) of a command being sent.
    #[inline(always)]
    pub fn on_interrupt(&mut self, errors: &AtomicU32) -> Option<(u8, u32)> {
        let t = now_us();
        let s = self.serial.as_mut()?;
        let rx = loop {
            match s.read() {
                Ok(b) => break Some((b, t)),
                Err(nb::Error::WouldBlock) => break None,
                Err(nb::Error::Other(_)) => count_rx_error(errors),
            }
        };
        if self.tx_pos < self.tx_len {
            self.pump_tx();
        }
        rx
    }

    /// Queues one command and returns at once: the bytes go out while the data register is free
    /// (all of them under QEMU, whose USART transmits synchronously and never raises TXE), the rest
    /// from the TXE interrupt. `Err(TxBusy)` while the previous command is still in the buffer.
    pub fn send(&mut self, bytes: &[u8]) -> Result<(), TxBusy> {
        if self.tx_pos < self.tx_len {
            return Err(TxBusy);
        }
        self.tx_buf
            .get_mut(..bytes.len())
            .ok_or(TxBusy)?
            .copy_from_slice(bytes);
        self.tx_len = bytes.len() as u8;
        self.tx_pos = 0;
        self.pump_tx();
        Ok(())
    }

    /// Writes bytes while the data register is empty; listens to TXE while some are left.
    fn pump_tx(&mut self) {
        let Some(s) = self.serial.as_mut() else {
            return;
        };
        while let Some(&b) = self.tx_buf.get(usize::from(self.tx_pos)) {
            if self.tx_pos >= self.tx_len || !s.is_tx_empty() || s.write(b).is_err() {
                break;
            }
            self.tx_pos += 1;
        }
        if self.tx_pos < self.tx_len {
            s.listen(SerialEvent::TxEmpty);
        } else {
            s.unlisten(SerialEvent::TxEmpty);
        }
    }

    /// The buffer can take the next command ([`SensorUart::send`] will not be busy).
    pub fn tx_idle(&self) -> bool {
        self.tx_pos >= self.tx_len
    }

    /// Everything sent has left the shift register (buffer empty and the TC flag set): a speed change
    /// may follow.
    pub fn tx_complete(&self) -> bool {
        self.tx_idle()
            && self
                .serial
                .as_ref()
                .is_some_and(|s| s.flags().contains(serial::Flag::TransmissionComplete))
    }
}

/// Start-up actions queued for one sensor port, performed in order by [`Outbox::run`]: a command
/// goes out once the previous one has left the buffer, a speed change once everything before it has
/// left the shift register (TC). Deep enough for what one `Startup::poll` burst gives a port (a
/// `SetBaud` and a command).
pub struct Outbox {
    ops: heapless::Deque<Op, OUTBOX_DEPTH>,
}

/// Actions an [`Outbox`] holds.
pub const OUTBOX_DEPTH: usize = 4;

enum Op {
    Send {
        len: u8,
        bytes: [u8; SENSOR_TX_CAPACITY],
    },
    Baud(u32),
}

/// The [`Outbox`] is full, or the command longer than [`SENSOR_TX_CAPACITY`]: the action is dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutboxFull;

impl Outbox {
    /// Empty.
    pub const fn new() -> Self {
        Self {
            ops: heapless::Deque::new(),
        }
    }

    /// Nothing left to do.
    pub fn is_empty(&self) -> bool {
        self.ops.is_empty()
    }

    /// Queues a command.
    pub fn push_send(&mut self, bytes: &[u8]) -> Result<(), OutboxFull> {
        let mut buf = [0u8; SENSOR_TX_CAPACITY];
        buf.get_mut(..bytes.len())
            .ok_or(OutboxFull)?
            .copy_from_slice(bytes);
        self.ops
            .push_back(Op::Send {
                len: bytes.len() as u8,
                bytes: buf,
            })
            .map_err(|_| OutboxFull)
    }

    /// Queues a speed change.
    pub fn push_baud(&mut self, baud: u32) -> Result<(), OutboxFull> {
        self.ops.push_back(Op::Baud(baud)).map_err(|_| OutboxFull)
    }

    /// Performs what can be performed now (call under the port's lock). Returns the baud rate it
    /// set, if any (a rejected rate is logged and skipped).
    pub fn run<U: serial::Instance>(&mut self, uart: &mut SensorUart<U>, rcc: &Rcc) -> Option<u32> {
        let mut set = None;
        loop {
            match self.ops.front() {
                Some(Op::Send { len, bytes }) if uart.tx_idle() => {
                    let _ = uart.send(bytes.get(..usize::from(*len)).unwrap_or(&[]));
                }
                Some(&Op::Baud(baud)) if uart.tx_complete() => match uart.set_baud(baud, rcc) {
                    Ok(()) => set = Some(baud),
                    Err(_) => defmt::warn!("startup: baud {=u32} rejected", baud),
                },
                _ => return set,
            }
            self.ops.pop_front();
        }
    }
}

impl Default for Outbox {
    fn default() -> Self {
        Self::new()
    }
}

/// Counts one UART receive error (several handlers at different priorities add to the same counter,
/// hence a read-modify-write that cannot lose an increment).
#[inline(always)]
pub fn count_rx_error(errors: &AtomicU32) {
    errors.fetch_add(1, Ordering::Relaxed);
    stats::UART_ERRORS.inc();
}

/// Line silence that separates two messages at `baud` (8N1, 10 bits a byte): three byte times —
/// more than the 2 byte times a sender may pause inside a message, less than the idle time between
/// messages of the GPS and the magnetometer (9600: 3125 µs; 19200: 1562 µs; 115200: 260 µs).
/// Never below [`clocks::UART_GAP_MIN_US`] (0 on hardware; QEMU does not pace bytes at the baud
/// rate).
pub const fn gap_us_for_baud(baud: u32) -> u32 {
    max_u32(
        30_000_000 / if baud == 0 { 1 } else { baud },
        clocks::UART_GAP_MIN_US,
    )
}

/// IMU silence threshold at 38400 baud (260 µs a byte): 600 µs, 2.3 byte times; the 3DM-GX1 is idle
/// 5.2 ms of its 13.3 ms period. Never below [`clocks::UART_GAP_MIN_US`].
pub const IMU_GAP_US: u32 = imu_gap_us_for_baud(38_400);

/// The framers' first-byte correction at `baud`: one character time (10 bit times), µs; 0 where the
/// line has no character time ([`clocks::CORRECT_RECEPTION_TIME`]).
pub const fn byte_time_us_for_baud(baud: u32) -> u32 {
    if clocks::CORRECT_RECEPTION_TIME {
        10_000_000 / if baud == 0 { 1 } else { baud }
    } else {
        0
    }
}

/// IMU silence threshold at `baud`: 2.3 byte times (600 µs at 38400), never below
/// [`clocks::UART_GAP_MIN_US`].
pub const fn imu_gap_us_for_baud(baud: u32) -> u32 {
    max_u32(
        23_040_000 / if baud == 0 { 1 } else { baud },
        clocks::UART_GAP_MIN_US,
    )
}

const fn max_u32(a: u32, b: u32) -> u32 {
    if a > b {
        a
    } else {
        b
    }
}

// ---------------------------------------------------------------------------------------------
// Board link (USART1): RXNE interrupt + TXE-interrupt driven transmit buffer
// ---------------------------------------------------------------------------------------------

/// Largest transmission [`LinkTx::send`] takes: the 116-byte sensor frame and the UPLINK frame that
/// follows it (≤ `heli_protocol::RADIO_FRAME_MAX`, 70 bytes) in one go.
pub const LINK_TX_CAPACITY: usize = 192;

/// The previous frame is still being sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, defmt::Format)]
pub struct LinkBusy;

/// Spots the end of a command frame in the received byte stream, so that the USART1 handler wakes
/// the main loop once per command instead of once per byte: `C3 3C` then 19 more bytes. A false
/// sync only delays the wake-up to the main loop's next periodic run (≤ 1 ms); the frame itself is
/// validated by the core.
#[derive(Debug, Default)]
pub struct CommandSpotter {
    pos: u8,
}

impl CommandSpotter {
    /// Between frames.
    pub const fn new() -> Self {
        Self { pos: 0 }
    }

    /// Feeds one byte; true when it completes a candidate command frame.
    #[inline(always)]
    pub fn push(&mut self, byte: u8) -> bool {
        const LEN: u8 = heli_protocol::COMMAND_FRAME_LEN as u8;
        let [s0, s1] = heli_protocol::COMMAND_SYNC;
        self.pos = match (self.pos, byte) {
            (0, b) if b == s0 => 1,
            (0, _) => 0,
            (1, b) if b == s1 => 2,
            (1, b) if b == s0 => 1,
            (1, _) => 0,
            (p, _) => p + 1,
        };
        if self.pos >= LEN {
            self.pos = 0;
            return true;
        }
        false
    }
}

/// Transmit side of the board link: one frame buffer, emptied by the TXE interrupt.
pub struct LinkTx {
    tx: Tx<pac::USART1>,
    buf: [u8; LINK_TX_CAPACITY],
    len: usize,
    pos: usize,
}

impl LinkTx {
    /// Wraps the USART1 transmitter.
    pub fn new(tx: Tx<pac::USART1>) -> Self {
        Self {
            tx,
            buf: [0; LINK_TX_CAPACITY],
            len: 0,
            pos: 0,
        }
    }

    /// True while a frame is being sent.
    pub fn busy(&self) -> bool {
        self.pos < self.len
    }

    /// Queues one sensor frame and the UPLINK frame after it (empty: none; together ≤
    /// [`LINK_TX_CAPACITY`] bytes, what is longer is truncated) and returns at once; the USART1
    /// interrupt sends them back to back. `Err(LinkBusy)` if the previous one is not out yet.
    pub fn send(&mut self, frame: &[u8], uplink: &[u8]) -> Result<(), LinkBusy> {
        if self.busy() {
            return Err(LinkBusy);
        }
        let mut n = 0;
        for part in [frame, uplink] {
            let take = part.len().min(LINK_TX_CAPACITY - n);
            if let (Some(dst), Some(src)) = (self.buf.get_mut(n..n + take), part.get(..take)) {
                dst.copy_from_slice(src);
            }
            n += take;
        }
        self.len = n;
        self.pos = 0;
        // Start at once, then let the TXE interrupt send the rest.
        self.pump();
        if self.busy() {
            self.tx.listen();
        }
        Ok(())
    }

    /// Writes bytes while the data register is empty: one or two on hardware (TXE comes back when
    /// a byte moves to the shift register), the whole frame under QEMU, whose USART transmits
    /// synchronously and never raises the TXE interrupt.
    #[inline(always)]
    fn pump(&mut self) {
        while let Some(&b) = self.buf.get(self.pos) {
            if self.pos >= self.len || !self.tx.is_tx_empty() || self.tx.write(b).is_err() {
                break;
            }
            self.pos += 1;
            stats::LINK_TX_BYTES.inc();
        }
    }

    /// Called from the USART1 handler: sends the next byte(s) if the data register is empty.
    #[inline(always)]
    pub fn on_interrupt(&mut self) {
        self.pump();
        if !self.busy() {
            self.tx.unlisten();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Telemetry radio (UART5): RXNE interrupt + TXE-interrupt driven transmit buffer
// ---------------------------------------------------------------------------------------------

/// The radio's line speed (a SiK / 3DR telemetry radio's default), 8N1.
pub const RADIO_BAUD: u32 = 57_600;

/// Radio transmit buffer, bytes: the main loop tops it up from the core's radio ring
/// (`Radio::take_tx`) at least every millisecond, while the radio sends 5.8 bytes a millisecond, so
/// 64 bytes (11 ms of the line) keep the transmitter busy through a main loop delayed by a long
/// barometer transfer or a start-up burst.
pub const RADIO_TX_BUF: usize = 64;

/// Transmit side of the radio UART: a small ring, emptied by the TXE interrupt.
pub struct RadioTx {
    tx: Tx<pac::UART5>,
    buf: heapless::Deque<u8, RADIO_TX_BUF>,
}

impl RadioTx {
    /// Wraps the UART5 transmitter.
    pub fn new(tx: Tx<pac::UART5>) -> Self {
        Self {
            tx,
            buf: heapless::Deque::new(),
        }
    }

    /// Bytes [`RadioTx::push`] takes now.
    pub fn room(&self) -> usize {
        RADIO_TX_BUF - self.buf.len()
    }

    /// Queues bytes (what exceeds [`RadioTx::room`] is not taken: the caller asks first) and starts
    /// sending at once; the TXE interrupt sends the rest.
    pub fn push(&mut self, bytes: &[u8]) {
        for &b in bytes {
            if self.buf.push_back(b).is_err() {
                break;
            }
        }
        self.pump();
        if !self.buf.is_empty() {
            self.tx.listen();
        }
    }

    /// Writes bytes while the data register is empty (everything at once under QEMU, whose UART
    /// transmits synchronously).
    #[inline(always)]
    fn pump(&mut self) {
        while let Some(&b) = self.buf.front() {
            if !self.tx.is_tx_empty() || self.tx.write(b).is_err() {
                break;
            }
            self.buf.pop_front();
            stats::RADIO_TX_BYTES.inc();
        }
    }

    /// Called from the UART5 handler: sends the next byte(s) if the data register is empty.
    #[inline(always)]
    pub fn on_interrupt(&mut self) {
        self.pump();
        if self.buf.is_empty() {
            self.tx.unlisten();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Pilot PWM inputs: timer input capture, one edge at a time
// ---------------------------------------------------------------------------------------------

/// One captured edge of a pilot PWM input, on the TIM2 µs clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PwmEdge {
    /// Rising (start of the pulse) or falling (end).
    pub rising: bool,
    /// Time of the edge on the [`now_us`] clock.
    pub t_us: u32,
}

/// Maps 16-bit input-capture values of a 1 MHz timer onto the 32-bit TIM2 µs clock.
///
/// * Rising edge: `t = now_us() - (CNT - CCR)` (16-bit wrapping), with `now_us()` and the timer's
///   `CNT` read back to back on handler entry. `CNT - CCR` is the edge's age (the handler runs within
///   µs of the edge, far below the 65.5 ms wrap). Both counters are prescaled to 1 MHz from the same
///   APB1 timer clock, so the only error is their constant sub-µs phase: ≤ 1 µs on the absolute time.
/// * Falling edge: `t = t_rise + (CCR_fall - CCR_rise)`, so the width handed to the core is exactly the
///   hardware capture difference (no interrupt latency, no ±1 µs of the mapping).
#[derive(Debug, Clone, Copy, Default)]
pub struct CaptureClock {
    rise_ccr: u16,
    rise_us: u32,
}

impl CaptureClock {
    /// The µs time of a captured edge; `now_us`/`cnt` were read on handler entry.
    #[inline(always)]
    pub fn edge_time(&mut self, rising: bool, ccr: u16, cnt: u16, now_us: u32) -> u32 {
        if rising {
            self.rise_ccr = ccr;
            self.rise_us = now_us.wrapping_sub(u32::from(cnt.wrapping_sub(ccr)));
            self.rise_us
        } else {
            self.rise_us
                .wrapping_add(u32::from(ccr.wrapping_sub(self.rise_ccr)))
        }
    }
}

macro_rules! pwm_capture {
    ($name:ident, $TIM:ty, $n:literal) => {
        /// Input capture on the first channels of one 16-bit timer, free-running at 1 µs, driven at
        /// register level (the timer's `CNT` must be readable from the handler; the HAL's capture
        /// manager hides it). Each channel first captures the rising edge, then flips to the falling
        /// edge: the capture is always of the edge asked for, so the state never loses sync.
        pub struct $name {
            tim: $TIM,
            _pins: [AnyPin<Alternate<2>>; $n],
            high: [bool; $n],
            clock: [CaptureClock; $n],
        }

        impl $name {
            /// Starts the timer at 1 MHz (prescaler from the APB1 timer clock), ARR = 0xFFFF, channels
            /// 1..=N as inputs on TIx (AF2 pins), rising edge, capture interrupts enabled.
            pub fn new(tim: $TIM, pins: [AnyPin<Alternate<2>>; $n], rcc: &mut Rcc) -> Self {
                <$TIM as rcc::Enable>::enable(rcc);
                <$TIM as rcc::Reset>::reset(rcc);
                let psc = (rcc.clocks.timclk1().raw() / clocks::US_CLOCK_HZ).saturating_sub(1);
                tim.psc().write(|w| w.psc().set(psc as u16));
                tim.arr().write(|w| w.arr().set(0xFFFF));
                tim.ccmr1_input().write(|w| {
                    w.cc1s().ti1();
                    w.cc2s().ti2()
                });
                if $n > 2 {
                    tim.ccmr2_input().write(|w| {
                        w.cc3s().ti3();
                        w.cc4s().ti4()
                    });
                }
                tim.ccer().write(|w| {
                    for k in 0..$n {
                        w.ccp(k).clear_bit();
                        w.ccnp(k).clear_bit();
                        w.cce(k).set_bit();
                    }
                    w
                });
                tim.egr().write(|w| w.ug().set_bit());
                tim.sr().write(|w| clear_all_flags(w));
                tim.dier().write(|w| {
                    for k in 0..$n {
                        w.ccie(k).set_bit();
                    }
                    w
                });
                tim.cr1().write(|w| w.cen().set_bit());
                Self {
                    tim,
                    _pins: pins,
                    high: [false; $n],
                    clock: [CaptureClock::default(); $n],
                }
            }

            /// Called from the timer's interrupt handler: the edge each channel captured since the last
            /// call (at most one per channel), mapped to the µs clock (see [`CaptureClock`]).
            #[inline(always)]
            pub fn on_capture(&mut self) -> [Option<PwmEdge>; $n] {
                let now = now_us();
                let cnt = self.tim.cnt().read().cnt().bits() as u16;
                let sr = self.tim.sr().read();
                let mut out = [None; $n];
                for (k, (edge, (high, clock))) in out
                    .iter_mut()
                    .zip(self.high.iter_mut().zip(self.clock.iter_mut()))
                    .enumerate()
                {
                    if sr.ccif(k as u8).bit_is_clear() {
                        continue;
                    }
                    // Reading CCRx clears CCxIF.
                    let ccr = self.tim.ccr(k).read().ccr().bits() as u16;
                    let rising = !*high;
                    *edge = Some(PwmEdge {
                        rising,
                        t_us: clock.edge_time(rising, ccr, cnt, now),
                    });
                    *high = rising;
                    self.tim.ccer().modify(|_, w| w.ccp(k as u8).bit(rising));
                    if !rising {
                        stats::PWM_PULSES.inc();
                    }
                }
                // Over-captures (an edge lost while the handler was late): clear, the channel stays
                // on the polarity it asked for.
                self.tim.sr().write(|w| {
                    for k in 0..$n {
                        w.ccof(k).clear();
                    }
                    w
                });
                out
            }
        }
    };
}

/// Clears every interrupt flag of a TIM3/TIM4 status register (rc_w0 bits: 0 clears, 1 keeps).
fn clear_all_flags(w: &mut pac::tim3::sr::W) -> &mut pac::tim3::sr::W {
    w.uif().clear();
    for k in 0..4 {
        w.ccif(k).clear();
        w.ccof(k).clear();
    }
    w
}

pwm_capture!(PwmCaptureA, pac::TIM3, 4);
pwm_capture!(PwmCaptureB, pac::TIM4, 2);

// ---------------------------------------------------------------------------------------------
// Servo outputs: TIM8 CH1-4 + TIM13 CH1, 50 Hz, 1 µs
// ---------------------------------------------------------------------------------------------

/// Servo period in µs (50 Hz).
pub const SERVO_PERIOD_US: u16 = 20_000;

/// TIM8 CH1-4 (PC6-PC9) and TIM13 CH1 (PA6), with their pins.
pub type ServoChannels = (
    PwmChannel<pac::TIM8, 0>,
    PwmChannel<pac::TIM8, 1>,
    PwmChannel<pac::TIM8, 2>,
    PwmChannel<pac::TIM8, 3>,
    PwmChannel<pac::TIM13, 0>,
);

/// The five servo outputs, in the protocol's order δ_lat, δ_lon, δ_col, δ_ped, throttle.
pub struct Servos {
    _tim8: PwmManager<pac::TIM8, 1_000_000>,
    _tim13: PwmManager<pac::TIM13, 1_000_000>,
    ch: ServoChannels,
}

impl Servos {
    /// Wraps the started timers and channels; the outputs start at `initial_us` (the pass-through
    /// before any pilot pulse: the neutral widths, 0 = no pulse: the line stays low).
    pub fn new(
        tim8: PwmManager<pac::TIM8, 1_000_000>,
        tim13: PwmManager<pac::TIM13, 1_000_000>,
        ch: ServoChannels,
        initial_us: [u16; 5],
    ) -> Self {
        let mut s = Self {
            _tim8: tim8,
            _tim13: tim13,
            ch,
        };
        s.set_servo_us(initial_us);
        s.ch.0.enable();
        s.ch.1.enable();
        s.ch.2.enable();
        s.ch.3.enable();
        s.ch.4.enable();
        // TIM8 is an advanced timer: its outputs are driven only while BDTR.MOE is set, and the HAL
        // sets only AOE (MOE at the next update event, 20 ms after the start; until then the four
        // pins float). Set it now, so the lines are driven low (no pulse) from here.
        #[allow(unsafe_code)]
        // SAFETY: one read-modify-write of TIM8_BDTR in init, before any interrupt is enabled; TIM8
        // is owned by `self` (through the HAL's `PwmManager`), nothing else touches it.
        unsafe { &*pac::TIM8::ptr() }
            .bdtr()
            .modify(|_, w| w.moe().set_bit());
        s
    }

    /// Sets the five pulse widths in µs (clamped to the period; 0 = no pulse). Takes effect at
    /// the next period (preloaded compare registers). Called from the main loop and the failover
    /// task; one out-of-line copy for both.
    #[inline(never)]
    pub fn set_servo_us(&mut self, us: [u16; 5]) {
        let c = |v: u16| v.min(SERVO_PERIOD_US);
        self.ch.0.set_duty(c(us[0]));
        self.ch.1.set_duty(c(us[1]));
        self.ch.2.set_duty(c(us[2]));
        self.ch.3.set_duty(c(us[3]));
        self.ch.4.set_duty(c(us[4]));
    }
}

// ---------------------------------------------------------------------------------------------
// Failover tick (TIM5), independent watchdog (IWDG), reset cause (RCC_CSR): issue 12, finding 7
// ---------------------------------------------------------------------------------------------

/// Period of the failover interrupt, µs: the granularity of the interrupt-level pass-through
/// (`firmware_mcu::failover::Failover::on_tick`), the same as the main loop's 1 kHz servo update.
pub const FAILOVER_TICK_US: u32 = 1_000;

/// TIM5 (32-bit, APB1, no pins used) as a 1 kHz update interrupt: the failover task's clock. A timer
/// of its own, not the RTIC monotonic: the check must run at a priority above the main loop and be
/// independent of the async executor that the main loop's own tick runs in.
pub struct FailoverTick {
    tim: pac::TIM5,
}

impl FailoverTick {
    /// Counts at 1 MHz ([`clocks::FAILOVER_TICK_PSC`]) and interrupts every [`FAILOVER_TICK_US`].
    pub fn start(tim: pac::TIM5, rcc: &mut Rcc) -> Self {
        <pac::TIM5 as rcc::Enable>::enable(rcc);
        <pac::TIM5 as rcc::Reset>::reset(rcc);
        tim.psc().write(|w| w.psc().set(clocks::FAILOVER_TICK_PSC));
        tim.arr().write(|w| w.arr().set(FAILOVER_TICK_US - 1));
        tim.egr().write(|w| w.ug().set_bit()); // load PSC now
        tim.sr().write(|w| w.uif().clear());
        tim.dier().write(|w| w.uie().set_bit());
        tim.cr1().write(|w| w.cen().set_bit());
        Self { tim }
    }

    /// Called from the TIM5 handler: acknowledges the update interrupt.
    #[inline(always)]
    pub fn on_interrupt(&mut self) {
        self.tim.sr().write(|w| w.uif().clear());
    }
}

/// The independent watchdog, once started: it cannot be stopped, only reloaded ([`Watchdog::feed`],
/// from the main loop only). It runs from the LSI, so no clock failure or interrupt storm stops it.
pub struct Watchdog {
    iwdg: pac::IWDG,
}

impl Watchdog {
    /// Starts the IWDG with `setting` (`firmware_mcu::failover::WATCHDOG`), frozen while a debugger
    /// halts the core (DBGMCU_APB1_FZ.DBG_IWDG_STOP), so a breakpoint does not reset the board.
    pub fn start(
        iwdg: pac::IWDG,
        dbgmcu: &pac::DBGMCU,
        setting: firmware_mcu::failover::WatchdogSetting,
    ) -> Self {
        dbgmcu.apb1_fz().modify(|_, w| w.dbg_iwdg_stop().set_bit());
        iwdg.kr().write(|w| w.key().unlock());
        iwdg.pr().write(|w| w.pr().set(setting.pr.min(6)));
        iwdg.rlr().write(|w| w.rl().set(setting.reload.min(0x0FFF)));
        // PR/RLR reach the LSI domain within a few LSI cycles; the start does not wait for them
        // (SR.PVU/RVU): the reset values (÷4, 4095: 512 ms) apply meanwhile, never a shorter period.
        iwdg.kr().write(|w| w.key().start());
        Self { iwdg }
    }

    /// Reloads the counter: the main loop, once per run.
    #[inline(always)]
    pub fn feed(&mut self) {
        self.iwdg.kr().write(|w| w.key().feed());
    }
}

/// RCC_CSR as the reset left it, then cleared (RMVF) so that the next boot sees only its own cause.
/// Call before anything could reset the MCU again. QEMU 7.2 has no RCC model: 0 (cause unknown).
pub fn take_reset_flags(rcc: &pac::RCC) -> u32 {
    let csr = rcc.csr().read().bits();
    rcc.csr().modify(|_, w| w.rmvf().set_bit());
    csr
}

// ---------------------------------------------------------------------------------------------
// Barometer MS5534: SPI2 (3-wire: SCLK, DIN = MOSI, DOUT = MISO) + MCLK 32.768 kHz on TIM10 CH1
// ---------------------------------------------------------------------------------------------

/// Highest SCLK the MS5534 takes is 500 kHz; the board uses the fastest SPI2 divider below it.
pub const BARO_SCLK_MAX_HZ: u32 = 500_000;

/// MCLK frequency of the MS5534.
pub const BARO_MCLK_HZ: u32 = 32_768;

/// SPI2 driven directly (the HAL's `Spi` cannot change CPHA at run time): 16-bit frames, MSB
/// first, CPOL = 0. Commands go out in mode 0 (the MS5534 latches DIN on the SCLK rising edge);
/// read-outs use mode 1 (it changes DOUT on the rising edge, we sample on the falling one:
/// Intersema AN510).
pub struct Baro {
    spi: pac::SPI2,
    _pins: (
        Pin<'B', 13, stm32f4xx_hal::gpio::Alternate<5>>,
        Pin<'B', 14, stm32f4xx_hal::gpio::Alternate<5>>,
        Pin<'B', 15, stm32f4xx_hal::gpio::Alternate<5>>,
    ),
    _mclk_tim: PwmHzManager<pac::TIM10>,
    _mclk: PwmChannel<pac::TIM10, 0>,
    /// SCLK frequency actually configured.
    pub sclk_hz: u32,
}

impl Baro {
    /// Sets up SPI2 on PB13/PB14/PB15 (AF5) and the MCLK output (TIM10 CH1 on PB8).
    pub fn new(
        spi: pac::SPI2,
        pins: (Pin<'B', 13>, Pin<'B', 14>, Pin<'B', 15>),
        mclk_tim: pac::TIM10,
        mclk_pin: Pin<'B', 8>,
        rcc: &mut Rcc,
    ) -> Self {
        let (mut mgr, (ch1,)) = mclk_tim.pwm_hz(BARO_MCLK_HZ.Hz(), rcc);
        let mut mclk = ch1.with(mclk_pin);
        mclk.set_duty(mclk.get_max_duty() / 2);
        mclk.enable();
        mgr.set_period(BARO_MCLK_HZ.Hz());

        <pac::SPI2 as rcc::Enable>::enable(rcc);
        <pac::SPI2 as rcc::Reset>::reset(rcc);
        let pclk1 = rcc.clocks.pclk1().raw();
        // BR = n divides by 2^(n+1); pick the smallest n with pclk1 / 2^(n+1) <= 500 kHz.
        let mut br = 0u8;
        while br < 7 && pclk1 >> (br + 1) > BARO_SCLK_MAX_HZ {
            br += 1;
        }
        let sclk_hz = pclk1 >> (br + 1);
        spi.cr2().write(|w| w.ssoe().clear_bit());
        spi.cr1().write(|w| {
            w.mstr().set_bit();
            w.br().set(br);
            w.cpol().clear_bit();
            w.cpha().clear_bit();
            w.lsbfirst().clear_bit();
            w.ssm().set_bit();
            w.ssi().set_bit();
            w.dff().set_bit(); // 16-bit frames
            w.spe().set_bit()
        });
        let pins = (
            pins.0.into_alternate(),
            pins.1.into_alternate(),
            pins.2.into_alternate(),
        );
        Self {
            spi,
            _pins: pins,
            _mclk_tim: mgr,
            _mclk: mclk,
            sclk_hz,
        }
    }

    fn set_read_phase(&mut self, read: bool) {
        if self.spi.cr1().read().cpha().bit_is_set() != read {
            while self.spi.sr().read().bsy().bit_is_set() {}
            self.spi.cr1().modify(|_, w| w.spe().clear_bit());
            self.spi.cr1().modify(|_, w| w.cpha().bit(read));
            self.spi.cr1().modify(|_, w| w.spe().set_bit());
        }
    }

    fn transfer(&mut self, word: u16) -> u16 {
        while self.spi.sr().read().txe().bit_is_clear() {}
        self.spi.dr().write(|w| w.dr().set(word));
        while self.spi.sr().read().rxne().bit_is_clear() {}
        self.spi.dr().read().dr().bits()
    }

    /// Clocks out 16 command bits, MSB first, in mode 0 (commands are zero-padded; ~50 µs).
    pub fn write_word(&mut self, word: u16) {
        self.set_read_phase(false);
        let _ = self.transfer(word);
    }

    /// Clocks in one 16-bit word, MSB first, in mode 1 (~50 µs).
    pub fn read_word(&mut self) -> u16 {
        self.set_read_phase(true);
        self.transfer(0)
    }

    /// The MS5534 reset sequence (21 bits 1010…1010 0000 0, zero-padded to 32).
    pub fn reset(&mut self) {
        self.write_word(0x1555);
        self.write_word(0x4000);
    }
}

/// The core's barometer schedule drives the MS5534 through SPI2 in whole 16-bit frames.
///
/// * A command of `len` ≤ 16 bits goes out as one frame, ≤ 32 bits (reset, 21) as two, **left**-padded
///   with zeros: the sensor ignores zeros before a command's start bits, and the command's last bit
///   is the last SCLK of the frame, so a following read-out frame is aligned on the response.
/// * `read_word(extra_clock)`: one 16-bit mode-1 frame. The extra SCLK the datasheet asks for after
///   a W read is supplied by the leading zero bits of the next command (every command is shorter than
///   16 bits, except the reset, which has 11 leading zeros), so nothing is sent for it here.
impl Ms5534Bus for Baro {
    fn command(&mut self, command: Command) {
        if command.len > 16 {
            self.write_word((command.bits >> 16) as u16);
        }
        self.write_word(command.bits as u16);
    }

    fn read_word(&mut self, _extra_clock: bool) -> u16 {
        Baro::read_word(self)
    }
}

// ---------------------------------------------------------------------------------------------
// Landing-gear switches: PC10, PC11, PB12, PC13, pull-up, closed = low, EXTI on both edges (EXTI15_10)
// ---------------------------------------------------------------------------------------------

/// The four landing-gear switches.
pub struct Switches {
    pins: (
        Pin<'C', 10, Input>,
        Pin<'C', 11, Input>,
        Pin<'B', 12, Input>,
        Pin<'C', 13, Input>,
    ),
}

impl Switches {
    /// Inputs with pull-ups, EXTI10..13 on both edges. Switch 2 is on PB12 (PC12 is the radio's
    /// UART5 TX); it keeps EXTI line 12, so the one EXTI15_10 handler still serves all four.
    pub fn new(
        pins: (Pin<'C', 10>, Pin<'C', 11>, Pin<'B', 12>, Pin<'C', 13>),
        syscfg: &mut SysCfg,
        exti: &mut pac::EXTI,
    ) -> Self {
        let mut p = (
            pins.0.into_pull_up_input(),
            pins.1.into_pull_up_input(),
            pins.2.into_pull_up_input(),
            pins.3.into_pull_up_input(),
        );
        macro_rules! exti {
            ($p:expr) => {
                $p.make_interrupt_source(syscfg);
                $p.trigger_on_edge(exti, Edge::RisingFalling);
                $p.enable_interrupt(exti);
            };
        }
        exti!(p.0);
        exti!(p.1);
        exti!(p.2);
        exti!(p.3);
        Self { pins: p }
    }

    /// Bit k set when switch k is closed (input low).
    pub fn read(&self) -> u8 {
        u8::from(self.pins.0.is_low())
            | u8::from(self.pins.1.is_low()) << 1
            | u8::from(self.pins.2.is_low()) << 2
            | u8::from(self.pins.3.is_low()) << 3
    }

    /// Called from EXTI15_10: clears the pending bits, returns the switch mask.
    #[inline(always)]
    pub fn on_interrupt(&mut self) -> u8 {
        self.pins.0.clear_interrupt_pending_bit();
        self.pins.1.clear_interrupt_pending_bit();
        self.pins.2.clear_interrupt_pending_bit();
        self.pins.3.clear_interrupt_pending_bit();
        stats::SWITCH_EDGES.inc();
        self.read()
    }
}
