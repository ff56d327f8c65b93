//! A virtual STM32F405 that runs the real firmware core (`firmware-mcu`) on the host.
//!
//! The board image calls the core from interrupt handlers and a low-priority main-loop task; this
//! crate calls the very same functions in the same order, from a discrete-event simulation of what
//! the hardware does:
//!
//! * **UART reception.** Bytes injected on a sensor port go out "on the wire" back to back at the
//!   line's baud rate (8N1: 10 bit times per byte); each byte raises its receive interrupt when its
//!   stop bit is in. The MCU's UART runs at the speed the firmware's start-up set
//!   ([`HarnessConfig::startup`], [`HarnessConfig::uart_baud`]); when that is not the line's speed,
//!   the UART samples the line's bits at its own speed, as the hardware does: a start bit on each
//!   falling edge, data and stop bits in the middle of its own bit times, and a stop bit read as 0 is
//!   a framing error (the byte is dropped and counted, as the board's handler does). A receiver
//!   configured for the wrong speed therefore sees garbage and framing errors, not the sensor's bytes.
//! * **Interrupt entry and priorities.** A handler starts after a random latency (uniform in
//!   [`HarnessConfig::isr_latency_ns`]) and never before the handler of equal or higher priority that
//!   is running has finished; it runs for [`HarnessConfig::isr_duration_ns`]. The three sensor UARTs
//!   share the highest priority (as on the board), so they delay each other; the main loop runs at the
//!   lowest and is preempted by all of them.
//! * **The µs clock.** The MCU reads a 32-bit 1 MHz timer whose crystal is off by
//!   [`HarnessConfig::clock_drift_ppm`] and which started at an arbitrary value.
//! * **PWM capture** latches edge times in hardware (no latency); switch edges are read by their
//!   interrupt (latency applies); the barometer is a simulated MS5534 on the SPI bus, read by the 20 Hz
//!   timer task.
//! * **The link to the board.** Sensor frames leave at the link's baud rate, byte by byte with their
//!   true times ([`LinkByte`]); command bytes sent by the board arrive the same way and are drained by
//!   the main loop, woken by a complete command frame (as the board's link handler does) and every
//!   millisecond (the board's periodic task) so that the 40 ms failsafe acts when nothing arrives.
//!
//! Time is `u64` nanoseconds of "true" time from the start of the run. Everything is deterministic
//! for a given seed.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, VecDeque};

use firmware_mcu::baro::{BaroScheduler, BaroStart, Ms5534Bus};
use firmware_mcu::framer::{UartFramer, GX1_FRAMING, HMR2300_FRAMING, UBX_FRAMING};
use firmware_mcu::inputs::{PwmCapture, SwitchCapture};
use firmware_mcu::mcu::{Channels, Config, Mcu, ServoOutputs, GPS_BUF, IMU_BUF, MAG_BUF};
/// The firmware's start-up configuration ([`HarnessConfig::startup`]), re-exported for the harness's users.
pub use firmware_mcu::startup::StartupConfig;
use heli_protocol::PWM_CHANNELS;
use heli_sensors::ms5534;

/// A sensor UART of the MCU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SensorPort {
    /// USART2, 3DM-GX1.
    Imu,
    /// USART3, u-blox.
    Gps,
    /// UART4, HMR2300.
    Mag,
}

/// Settings of the virtual MCU.
#[derive(Debug, Clone, Copy)]
pub struct HarnessConfig {
    /// Seed of the latency jitter.
    pub seed: u64,
    /// MCU crystal error in ppm (a real one: ±50).
    pub clock_drift_ppm: f64,
    /// MCU clock reading at true time 0, µs (exercise the 32-bit wrap-around by starting near it).
    pub clock_start_us: u32,
    /// Interrupt entry latency, uniform in [min, max] ns (Cortex-M4: 12 cycles = 71 ns at 168 MHz,
    /// plus flash wait states and any masked section).
    pub isr_latency_ns: (u64, u64),
    /// How long a UART receive handler runs, ns.
    pub isr_duration_ns: u64,
    /// How long the main loop takes from wake-up to a frame ready to send, ns.
    pub main_loop_ns: u64,
    /// The IMU line's speed: what the 3DM-GX1 transmits at, bit/s.
    pub imu_baud: u32,
    /// The GPS line's speed: what the u-blox transmits at.
    pub gps_baud: u32,
    /// The magnetometer line's speed: what the HMR2300 transmits at.
    pub mag_baud: u32,
    /// Link baud (both directions).
    pub link_baud: u32,
    /// Barometer calibration words the simulated MS5534 returns.
    pub baro_words: [u16; 4],
    /// The firmware's main-loop configuration.
    pub mcu: Config,
    /// The firmware's sensor start-up configuration: the speeds its start-up sets the sensor UARTs to
    /// ([`HarnessConfig::uart_baud`]). The virtual MCU does not play the start-up's command exchange
    /// (the simulated sensors stream from the start, as configured); it takes the UARTs at the speeds
    /// the sequence ends with.
    pub startup: StartupConfig,
}

impl HarnessConfig {
    /// The speed the firmware's start-up leaves `port`'s UART at: `startup.imu_baud`,
    /// `startup.gps_baud` (the u-blox sequence sends no CFG-PRT: the receiver stays at the speed it
    /// is found at), and for the magnetometer the speed of the HMR2300 sequence's last step (19200:
    /// the sequence switches the device there with `*99!BR=F`).
    pub fn uart_baud(&self, port: SensorPort) -> u32 {
        match port {
            SensorPort::Imu => self.startup.imu_baud,
            SensorPort::Gps => self.startup.gps_baud,
            SensorPort::Mag => heli_sensors::hmr2300::startup_binary_154_continuous(
                self.startup.mag_device,
                self.startup.mag_current_baud,
            )
            .last()
            .map_or(19_200, |step| step.baud.bps()),
        }
    }

    /// The line's speed of `port`.
    pub fn line_baud(&self, port: SensorPort) -> u32 {
        match port {
            SensorPort::Imu => self.imu_baud,
            SensorPort::Gps => self.gps_baud,
            SensorPort::Mag => self.mag_baud,
        }
    }
}

impl Default for HarnessConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            clock_drift_ppm: 37.0,
            clock_start_us: u32::MAX - 5_000_000, // wraps 5 s into the run
            isr_latency_ns: (70, 2_000),
            isr_duration_ns: 1_500,
            main_loop_ns: 150_000,
            imu_baud: 38_400,
            gps_baud: 9_600,
            mag_baud: 19_200,
            link_baud: 230_400,
            baro_words: [46940, 40217, 25172, 47212],
            mcu: Config::default(),
            startup: StartupConfig::DEFAULT,
        }
    }
}

/// One byte the MCU sent to the board, with the true time its stop bit ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkByte {
    /// True time, ns.
    pub t_ns: u64,
    /// The byte.
    pub byte: u8,
}

/// A servo output change, with its true time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServoChange {
    /// True time, ns.
    pub t_ns: u64,
    /// What the firmware applied.
    pub outputs: ServoOutputs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Event {
    /// A byte's stop bit is in: its receive interrupt is requested.
    SensorByte(SensorPort, u8),
    /// A character whose stop bit the UART read as 0: its interrupt reports a framing error.
    SensorFramingError(SensorPort),
    /// A byte from the board arrived on the link.
    LinkRx(u8),
    /// A PWM input edge, latched by the timer.
    PwmEdge(usize, bool),
    /// The switch pins changed.
    Switches(u8),
    /// The 20 Hz barometer task.
    BaroTick,
    /// The 1 kHz periodic main-loop run.
    Periodic,
    /// The main loop, pended by the IMU handler.
    MainLoop,
    /// The link transmitter finished the frame in progress.
    TxDone,
    /// A byte from the ground station's radio arrived on the radio UART.
    RadioRx(u8),
}

/// The radio UART's speed (the firmware's default, docs/firmware.md "Radio").
pub const RADIO_BAUD: u32 = 57_600;

/// A simulated MS5534 on the SPI bus: returns the calibration words and the latest D1/D2 samples.
struct FakeBaroBus {
    words: [u16; 4],
    samples: VecDeque<(u64, u16, u16)>,
    now_ns: u64,
    last: Option<ms5534::Command>,
    d: (u16, u16),
}

impl FakeBaroBus {
    fn current(&mut self) -> (u16, u16) {
        while let Some(&(t, d1, d2)) = self.samples.front() {
            if t > self.now_ns {
                break;
            }
            self.d = (d1, d2);
            self.samples.pop_front();
        }
        self.d
    }
}

impl Ms5534Bus for FakeBaroBus {
    fn command(&mut self, command: ms5534::Command) {
        self.last = Some(command);
    }

    fn read_word(&mut self, _extra_clock: bool) -> u16 {
        let w = self.words;
        match self.last {
            Some(c) if c == ms5534::CMD_READ_W1 => w[0],
            Some(c) if c == ms5534::CMD_READ_W2 => w[1],
            Some(c) if c == ms5534::CMD_READ_W3 => w[2],
            Some(c) if c == ms5534::CMD_READ_W4 => w[3],
            Some(c) if c == ms5534::CMD_START_D1 => self.current().0,
            Some(c) if c == ms5534::CMD_START_D2 => self.current().1,
            _ => 0xFFFF,
        }
    }
}

/// A small deterministic generator (SplitMix64) for the latency jitter.
struct Jitter(u64);

impl Jitter {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn uniform(&mut self, (lo, hi): (u64, u64)) -> u64 {
        lo + self.next() % (hi.saturating_sub(lo) + 1)
    }
}

/// The virtual MCU.
pub struct VirtualMcu {
    config: HarnessConfig,
    now_ns: u64,
    events: BinaryHeap<Reverse<(u64, u64, Event)>>,
    next_event_id: u64,
    jitter: Jitter,
    /// End of the handler of the highest priority that is running (sensor UARTs).
    sensor_isr_busy_until_ns: u64,
    /// When each sensor wire is busy: chunk start → end, ns. A chunk that would overlap another is
    /// moved to just after it (a UART sends one byte at a time), whatever order chunks are injected in.
    wires: [Wire; 3],
    link_to_mcu: Wire,
    channels: &'static Channels,
    imu: UartFramer<'static, IMU_BUF>,
    gps: UartFramer<'static, GPS_BUF>,
    mag: UartFramer<'static, MAG_BUF>,
    pwm: Vec<PwmCapture<'static>>,
    switches: SwitchCapture<'static>,
    baro: BaroScheduler<'static>,
    baro_bus: FakeBaroBus,
    mcu: Mcu,
    link_rx: VecDeque<u8>,
    tx_busy: bool,
    sent: Vec<LinkByte>,
    servo_log: Vec<ServoChange>,
    main_loop_pending: bool,
    frames_sent: u64,
    /// A logic analyser on the link's receive line: which command frames the main loop consumed when.
    observed_commands: heli_protocol::StreamDecoder<heli_protocol::CommandFrame>,
    /// The link handler's spotter: a byte that completes a command frame pends the main loop (as the
    /// board's `CommandSpotter` does), so a command is applied within microseconds, not at the next
    /// 1 ms tick.
    link_spotter: heli_protocol::StreamDecoder<heli_protocol::CommandFrame>,
    command_log: Vec<AppliedCommand>,
    /// Per sensor UART: when its receiver, after a character read at a speed other than the line's,
    /// hunts for the next start bit again.
    rx_hunting_from_ns: [u64; 3],
    /// Per sensor UART: framing errors.
    framing_errors: [u32; 3],
    /// The radio's receive line (bytes from the ground, one at a time at [`RADIO_BAUD`]).
    radio_in: Wire,
    /// When the radio UART's transmitter is free again.
    radio_tx_free_ns: u64,
    /// Bytes the radio UART sent to the ground, with the times their stop bits ended.
    radio_out: Vec<LinkByte>,
}

/// A valid command frame the MCU's main loop consumed, and when (its servo outputs are updated in the
/// same run of the main loop).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AppliedCommand {
    /// True time of the main-loop run, ns.
    pub t_ns: u64,
    /// The frame.
    pub command: heli_protocol::CommandFrame,
}

impl VirtualMcu {
    /// A powered-up MCU at true time 0: barometer calibrated, servos following the pilot.
    pub fn new(config: HarnessConfig) -> Self {
        let channels: &'static Channels = Box::leak(Box::new(Channels::new()));
        let take = "a fresh Channels has every producer";
        let mut baro = BaroScheduler::new(channels.baro.producer().expect(take), 10);
        let mut baro_bus = FakeBaroBus {
            words: config.baro_words,
            samples: VecDeque::new(),
            now_ns: 0,
            last: None,
            d: (0, 0),
        };
        let mut mcu = Mcu::new(config.mcu);
        match baro.start(&mut baro_bus, 3) {
            BaroStart::Calibrated(words) => mcu.set_baro_calibration(words),
            BaroStart::Absent => mcu.set_sensors_absent(1 << 3),
        }
        let mut vm = Self {
            now_ns: 0,
            events: BinaryHeap::new(),
            next_event_id: 0,
            jitter: Jitter(config.seed),
            sensor_isr_busy_until_ns: 0,
            wires: [Wire::default(), Wire::default(), Wire::default()],
            link_to_mcu: Wire::default(),
            imu: UartFramer::for_baud(
                channels.imu.producer().expect(take),
                &channels.imu_rx,
                GX1_FRAMING,
                config.uart_baud(SensorPort::Imu),
            ),
            gps: UartFramer::for_baud(
                channels.gps.producer().expect(take),
                &channels.gps_rx,
                UBX_FRAMING,
                config.uart_baud(SensorPort::Gps),
            ),
            mag: UartFramer::for_baud(
                channels.mag.producer().expect(take),
                &channels.mag_rx,
                HMR2300_FRAMING,
                config.uart_baud(SensorPort::Mag),
            ),
            pwm: channels
                .pwm
                .iter()
                .map(|b| PwmCapture::new(b.producer().expect(take)))
                .collect(),
            switches: SwitchCapture::new(channels.switches.producer().expect(take)),
            baro,
            baro_bus,
            mcu,
            channels,
            config,
            link_rx: VecDeque::new(),
            tx_busy: false,
            sent: Vec::new(),
            servo_log: Vec::new(),
            main_loop_pending: false,
            frames_sent: 0,
            observed_commands: heli_protocol::StreamDecoder::new(),
            link_spotter: heli_protocol::StreamDecoder::new(),
            command_log: Vec::new(),
            rx_hunting_from_ns: [0; 3],
            framing_errors: [0; 3],
            radio_in: Wire::default(),
            radio_tx_free_ns: 0,
            radio_out: Vec::new(),
        };
        vm.schedule(50_000_000, Event::BaroTick);
        vm.schedule(1_000_000, Event::Periodic);
        vm
    }

    /// True time now, ns.
    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    /// What the MCU's µs clock reads at true time `t_ns`.
    pub fn mcu_clock_us(&self, t_ns: u64) -> u32 {
        let us = t_ns as f64 * (1.0 + self.config.clock_drift_ppm * 1e-6) / 1000.0;
        self.config.clock_start_us.wrapping_add(us as u64 as u32)
    }

    /// The true time at which the MCU's µs clock read `mcu_us`, taking the reading nearest to true
    /// time `near_ns` (the clock wraps every 71.6 min; a reading within ±35 min of `near_ns` is
    /// unambiguous). Inverts [`VirtualMcu::mcu_clock_us`] to within a µs.
    pub fn true_ns_of_mcu_us(&self, mcu_us: u32, near_ns: u64) -> u64 {
        let ahead_us = mcu_us.wrapping_sub(self.mcu_clock_us(near_ns)) as i32;
        let dt_ns = f64::from(ahead_us) * 1000.0 / (1.0 + self.config.clock_drift_ppm * 1e-6);
        (near_ns as f64 + dt_ns).round().max(0.0) as u64
    }

    /// The firmware's main-loop state (health counters, mode).
    pub fn mcu(&self) -> &Mcu {
        &self.mcu
    }

    /// Sensor frames the MCU has started sending.
    pub fn frames_sent(&self) -> u64 {
        self.frames_sent
    }

    /// Bytes whose start bit leaves the sensor at `t_ns`, back to back at the line's baud rate (a
    /// chunk injected while the previous one is still on the wire follows it). At a UART speed other
    /// than the line's, the UART receives what its own sampling makes of the bits (module docs).
    pub fn inject(&mut self, port: SensorPort, t_ns: u64, bytes: &[u8]) {
        let line_baud = self.config.line_baud(port);
        let uart_baud = self.config.uart_baud(port);
        let byte_ns = byte_time_ns(line_baud);
        let start = self.wires[port as usize].reserve(t_ns, bytes.len() as u64 * byte_ns);
        if line_baud == uart_baud {
            for (k, &b) in bytes.iter().enumerate() {
                self.schedule(start + (k as u64 + 1) * byte_ns, Event::SensorByte(port, b));
            }
            return;
        }
        let hunting = &mut self.rx_hunting_from_ns[port as usize];
        let received = sample_at_other_speed(start, bytes, line_baud, uart_baud, hunting);
        for (t, character) in received {
            let event = match character {
                Ok(b) => Event::SensorByte(port, b),
                Err(FramingError) => Event::SensorFramingError(port),
            };
            self.schedule(t, event);
        }
    }

    /// Framing errors the UART of `port` has seen (characters whose stop bit read 0; only a UART at
    /// another speed than its line's makes them here).
    pub fn framing_errors(&self, port: SensorPort) -> u32 {
        self.framing_errors[port as usize]
    }

    /// The firmware's receive counters of `port` (messages published, bytes dropped, truncated).
    pub fn rx_counters(&self, port: SensorPort) -> firmware_mcu::framer::RxCountersSnapshot {
        match port {
            SensorPort::Imu => self.channels.imu_rx.snapshot(),
            SensorPort::Gps => self.channels.gps_rx.snapshot(),
            SensorPort::Mag => self.channels.mag_rx.snapshot(),
        }
    }

    /// A pilot PWM pulse on `channel` rising at `t_ns`.
    pub fn inject_pwm(&mut self, channel: usize, t_ns: u64, width_us: u16) {
        self.schedule(t_ns, Event::PwmEdge(channel, true));
        self.schedule(
            t_ns + u64::from(width_us) * 1000,
            Event::PwmEdge(channel, false),
        );
    }

    /// The landing-gear switches change to `closed` at `t_ns`.
    pub fn inject_switches(&mut self, t_ns: u64, closed: u8) {
        self.schedule(t_ns, Event::Switches(closed));
    }

    /// From `t_ns` on, the barometer's conversions return `d1`, `d2`. Samples must come in time order.
    pub fn inject_baro(&mut self, t_ns: u64, d1: u16, d2: u16) {
        self.baro_bus.samples.push_back((t_ns, d1, d2));
    }

    /// Bytes the board sends to the MCU, the first one starting at `t_ns`.
    pub fn send_to_mcu(&mut self, t_ns: u64, bytes: &[u8]) {
        let byte_ns = byte_time_ns(self.config.link_baud);
        let start = self.link_to_mcu.reserve(t_ns, bytes.len() as u64 * byte_ns);
        for (k, &b) in bytes.iter().enumerate() {
            self.schedule(start + (k as u64 + 1) * byte_ns, Event::LinkRx(b));
        }
    }

    /// The ground station's radio sends `bytes` from `t_ns` (at [`RADIO_BAUD`], after whatever
    /// it is still sending): they reach the MCU's radio receive ring one by one.
    pub fn inject_radio(&mut self, t_ns: u64, bytes: &[u8]) {
        let byte_ns = byte_time_ns(RADIO_BAUD);
        let start = self.radio_in.reserve(t_ns, bytes.len() as u64 * byte_ns);
        for (k, &b) in bytes.iter().enumerate() {
            self.schedule(start + (k as u64 + 1) * byte_ns, Event::RadioRx(b));
        }
    }

    /// Bytes the MCU's radio UART sent to the ground up to now, with times (drained): the
    /// daemon's DOWNLINK payloads and the MCU's own heartbeat.
    pub fn take_radio_out(&mut self) -> Vec<LinkByte> {
        let split = self.radio_out.partition_point(|b| b.t_ns <= self.now_ns);
        self.radio_out.drain(..split).collect()
    }

    /// Advances the simulation to `t_ns`; returns the bytes the MCU sent to the board meanwhile.
    pub fn run_until(&mut self, t_ns: u64) -> Vec<LinkByte> {
        while let Some(Reverse((t, _, event))) = self.events.peek().copied() {
            if t > t_ns {
                break;
            }
            self.events.pop();
            self.now_ns = t;
            self.handle(event);
        }
        self.now_ns = t_ns;
        let mut out = Vec::new();
        let split = self.sent.partition_point(|b| b.t_ns <= t_ns);
        out.extend(self.sent.drain(..split));
        out
    }

    /// Command frames the main loop consumed so far, with times (drained).
    pub fn take_command_log(&mut self) -> Vec<AppliedCommand> {
        std::mem::take(&mut self.command_log)
    }

    /// Servo output changes so far (drained).
    pub fn take_servo_log(&mut self) -> Vec<ServoChange> {
        std::mem::take(&mut self.servo_log)
    }

    fn schedule(&mut self, t_ns: u64, event: Event) {
        self.next_event_id += 1;
        self.events.push(Reverse((t_ns, self.next_event_id, event)));
    }

    /// When a handler requested at `t_ns` runs: after its entry latency, and after any running
    /// handler of equal or higher priority.
    fn sensor_isr_start(&mut self, t_ns: u64) -> u64 {
        let start = (t_ns + self.jitter.uniform(self.config.isr_latency_ns))
            .max(self.sensor_isr_busy_until_ns);
        self.sensor_isr_busy_until_ns = start + self.config.isr_duration_ns;
        start
    }

    fn handle(&mut self, event: Event) {
        match event {
            Event::SensorByte(port, byte) => {
                let start = self.sensor_isr_start(self.now_ns);
                let t_us = self.mcu_clock_us(start);
                let outcome = match port {
                    SensorPort::Imu => self.imu.on_byte(byte, t_us),
                    SensorPort::Gps => self.gps.on_byte(byte, t_us),
                    SensorPort::Mag => self.mag.on_byte(byte, t_us),
                };
                let published = matches!(outcome, firmware_mcu::framer::ByteOutcome::Published(_));
                if port == SensorPort::Imu && published && !self.main_loop_pending {
                    // The handler pends the main-loop task; it runs once the handlers are done.
                    self.main_loop_pending = true;
                    let wake = start + self.config.isr_duration_ns;
                    self.schedule(wake + self.config.main_loop_ns, Event::MainLoop);
                }
            }
            Event::SensorFramingError(port) => {
                // The handler runs, reads the error flags, counts and drops the byte (board.rs).
                self.sensor_isr_start(self.now_ns);
                self.framing_errors[port as usize] += 1;
                let overruns = &self.channels.uart_overruns;
                overruns.store(
                    overruns.load(std::sync::atomic::Ordering::Relaxed) + 1,
                    std::sync::atomic::Ordering::Relaxed,
                );
            }
            Event::LinkRx(byte) => {
                self.link_rx.push_back(byte);
                if matches!(self.link_spotter.push(byte), Some(Ok(_))) && !self.main_loop_pending {
                    self.main_loop_pending = true;
                    let wake = self.now_ns + self.config.isr_duration_ns;
                    self.schedule(wake, Event::MainLoop);
                }
            }
            Event::PwmEdge(channel, rising) => {
                let t_us = self.mcu_clock_us(self.now_ns);
                if let Some(capture) = self.pwm.get_mut(channel) {
                    capture.on_edge(rising, t_us);
                }
            }
            Event::Switches(closed) => {
                let start = self.now_ns + self.jitter.uniform(self.config.isr_latency_ns);
                let t_us = self.mcu_clock_us(start);
                self.switches.on_change(closed, t_us);
            }
            Event::BaroTick => {
                self.baro_bus.now_ns = self.now_ns;
                let t_us = self.mcu_clock_us(self.now_ns);
                self.baro.on_tick(&mut self.baro_bus, t_us);
                self.schedule(self.now_ns + 50_000_000, Event::BaroTick);
            }
            Event::Periodic => {
                self.main_loop();
                self.schedule(self.now_ns + 1_000_000, Event::Periodic);
            }
            Event::MainLoop => {
                self.main_loop_pending = false;
                self.main_loop();
            }
            Event::TxDone => self.tx_busy = false,
            Event::RadioRx(b) => self.mcu.radio().on_rx_bytes(&[b]),
        }
    }

    /// One run of the main-loop task: commands, frame, servos.
    fn main_loop(&mut self) {
        let now_us = self.mcu_clock_us(self.now_ns);
        if !self.link_rx.is_empty() {
            let bytes: Vec<u8> = self.link_rx.drain(..).collect();
            self.mcu.on_link_bytes(&bytes, now_us);
            let t_ns = self.now_ns;
            for command in self.observed_commands.feed(&bytes).filter_map(Result::ok) {
                self.command_log.push(AppliedCommand { t_ns, command });
            }
        }
        if let Some(frame) = self.mcu.service(self.channels, now_us) {
            // The sensor frame, then (same transmission) at most one UPLINK frame.
            let mut bytes = frame.to_vec();
            let mut up = [0u8; heli_protocol::RADIO_FRAME_MAX];
            let n = self.mcu.radio().uplink_frame(&mut up);
            bytes.extend_from_slice(up.get(..n).unwrap_or(&[]));
            self.transmit(&bytes);
        }
        // The radio UART's interrupt: keeps its transmitter busy for the next millisecond from
        // the ring (the main loop runs at least every millisecond).
        let radio_ns = byte_time_ns(RADIO_BAUD);
        while self.radio_tx_free_ns < self.now_ns + 1_000_000 {
            let mut b = [0u8; 1];
            if self.mcu.radio().take_tx(&mut b) == 0 {
                break;
            }
            let start = self.radio_tx_free_ns.max(self.now_ns);
            self.radio_tx_free_ns = start + radio_ns;
            self.radio_out.push(LinkByte {
                t_ns: self.radio_tx_free_ns,
                byte: b[0],
            });
        }
        let outputs = self.mcu.servo_outputs(self.channels, now_us);
        if self.servo_log.last().is_none_or(|c| c.outputs != outputs) {
            self.servo_log.push(ServoChange {
                t_ns: self.now_ns,
                outputs,
            });
        }
    }

    /// Starts sending a frame without blocking (the board's TX interrupt drains a buffer).
    fn transmit(&mut self, frame: &[u8]) {
        if self.tx_busy {
            self.mcu.note_frame_not_sent();
            return;
        }
        self.tx_busy = true;
        self.frames_sent += 1;
        let byte_ns = byte_time_ns(self.config.link_baud);
        for (k, &byte) in frame.iter().enumerate() {
            self.sent.push(LinkByte {
                t_ns: self.now_ns + (k as u64 + 1) * byte_ns,
                byte,
            });
        }
        self.schedule(self.now_ns + frame.len() as u64 * byte_ns, Event::TxDone);
    }
}

/// The busy intervals of one serial line.
#[derive(Default)]
struct Wire {
    busy: BTreeMap<u64, u64>,
}

impl Wire {
    /// Books `duration_ns` of the line from `t_ns`, or from the end of whatever is already sent
    /// there; returns the start.
    fn reserve(&mut self, t_ns: u64, duration_ns: u64) -> u64 {
        let mut start = t_ns;
        loop {
            let before = self
                .busy
                .range(..=start)
                .next_back()
                .filter(|(_, end)| **end > start);
            let inside = self.busy.range(start..start + duration_ns.max(1)).next();
            match before.or(inside) {
                Some((_, end)) => start = *end,
                None => break,
            }
        }
        self.busy.insert(start, start + duration_ns);
        start
    }
}

/// A character whose stop bit was read as 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct FramingError;

/// What a UART at `uart_baud` receives of `bytes` sent back to back at `line_baud` (8N1) from
/// `start_ns`: each character with the time its interrupt is requested (the end of its stop bit as the
/// UART times it). `hunting_from_ns` is when the receiver looks for a start bit again after its
/// previous character, updated. The line is idle (1) outside the chunk.
fn sample_at_other_speed(
    start_ns: u64,
    bytes: &[u8],
    line_baud: u32,
    uart_baud: u32,
    hunting_from_ns: &mut u64,
) -> Vec<(u64, Result<u8, FramingError>)> {
    let line_bit = 1e9 / f64::from(line_baud.max(1));
    let uart_bit = 1e9 / f64::from(uart_baud.max(1));
    let start = start_ns as f64;
    let bits = bytes.len() * 10;
    // The line's level in bit `k` of the chunk (k < 0 or past the end: idle).
    let level = |k: i64| -> bool {
        let Ok(k) = usize::try_from(k) else {
            return true;
        };
        match (bytes.get(k / 10), k % 10) {
            (None, _) => true,
            (Some(_), 0) => false,
            (Some(b), j @ 1..=8) => (b >> (j - 1)) & 1 == 1,
            (Some(_), _) => true,
        }
    };
    let level_at = |t: f64| level(((t - start) / line_bit).floor() as i64);
    let mut out = Vec::new();
    let mut hunt = (*hunting_from_ns as f64).max(start);
    // Falling edges are at bit boundaries k whose bit k-1 is 1 and bit k is 0.
    let mut k = ((hunt - start) / line_bit).ceil().max(0.0) as i64;
    while (k as usize) < bits {
        let falling = level(k - 1) && !level(k);
        if !falling {
            k += 1;
            continue;
        }
        let edge = start + k as f64 * line_bit;
        let sample = |m: u32| level_at(edge + (f64::from(m) + 0.5) * uart_bit);
        if sample(0) {
            // A glitch, not a start bit: hunt on.
            k += 1;
            continue;
        }
        let byte = (1..=8u32).fold(0u8, |b, m| b | (u8::from(sample(m)) << (m - 1)));
        let character = if sample(9) {
            Ok(byte)
        } else {
            Err(FramingError)
        };
        out.push(((edge + 10.0 * uart_bit).round() as u64, character));
        hunt = edge + 9.5 * uart_bit;
        // Past this edge whatever the rounding.
        k = (((hunt - start) / line_bit).ceil() as i64).max(k + 1);
    }
    *hunting_from_ns = hunt.round() as u64;
    out
}

/// Time of one 8N1 character at `baud`, ns.
pub fn byte_time_ns(baud: u32) -> u64 {
    10_000_000_000 / u64::from(baud.max(1))
}

/// Number of pilot PWM inputs.
pub const PWM_INPUTS: usize = PWM_CHANNELS;

#[cfg(test)]
mod tests {
    use super::*;

    fn received(bytes: &[u8], line: u32, uart: u32) -> Vec<Result<u8, FramingError>> {
        let mut hunting = 0;
        sample_at_other_speed(1_000_000, bytes, line, uart, &mut hunting)
            .into_iter()
            .map(|(_, c)| c)
            .collect()
    }

    #[test]
    fn a_uart_within_its_tolerance_reads_the_bytes() {
        // 2 % slow: the middle of the stop bit is still inside it.
        let bytes = [0xB5, 0x62, 0x01, 0x06, 0x34, 0x00, 0xFF, 0x00];
        let ok: Vec<_> = bytes.iter().map(|b| Ok(*b)).collect();
        assert_eq!(received(&bytes, 9600, 9408), ok);
    }

    #[test]
    fn a_uart_at_the_wrong_speed_sees_garbage_and_framing_errors() {
        let nav_sol: Vec<u8> = (0..60u8).map(|k| k.wrapping_mul(37) ^ 0xB5).collect();
        // A 115200 line at a 9600 UART: one sampled character per 12 line characters at most, and
        // the bytes are not the sent ones.
        let slow = received(&nav_sol, 115_200, 9600);
        assert!(slow.len() < 10, "{slow:?}");
        assert!(slow.iter().any(|c| c.is_err()), "{slow:?}");
        // A 9600 line at a 115200 UART: each line bit lasts 12 UART bits; every start bit is a
        // character whose stop bit falls inside a data bit of the line or not, never the byte sent.
        let fast = received(&nav_sol, 9600, 115_200);
        assert!(!fast.is_empty());
        let sent: Vec<_> = nav_sol.iter().map(|b| Ok(*b)).collect();
        assert_ne!(fast, sent);
        assert!(fast.iter().any(|c| c.is_err()), "{fast:?}");
    }

    #[test]
    fn the_mcu_clock_is_inverted_across_its_wrap() {
        let vm = VirtualMcu::new(HarnessConfig::default());
        // The default clock wraps 5 s into the run.
        for t in [
            0,
            1_000_000,
            4_999_999_000,
            5_000_001_000,
            3_600_000_000_000,
        ] {
            let back = vm.true_ns_of_mcu_us(vm.mcu_clock_us(t), t + 20_000_000);
            assert!(back.abs_diff(t) <= 1_000, "{t} -> {back}");
        }
    }

    #[test]
    fn the_interrupt_comes_at_the_end_of_the_stop_bit_of_the_uart() {
        let mut hunting = 0;
        let out = sample_at_other_speed(0, &[0x55], 9600, 9500, &mut hunting);
        assert_eq!(out, vec![(1_052_632, Ok(0x55))]);
        assert_eq!(hunting, 1_000_000);
    }
}
