//! `firmware-board`: the STM32F405 image of the navigation MCU (RTIC 2). Brings up clocks and every
//! peripheral and drives the target-independent core (`firmware-mcu`): the interrupt handlers feed
//! its framers and captures, which publish into [`CHANNELS`] (the lock-free Fig. 4 double buffers);
//! the main loop runs `Mcu::service` and sends the 116-byte frames. Task and priority table:
//! `docs/firmware.md`.
#![no_std]
#![no_main]
#![deny(unsafe_code, missing_docs)]

// defmt transport: RTT on hardware (read by probe-rs), semihosting under QEMU.
#[cfg(not(feature = "emulator"))]
use defmt_rtt as _;
#[cfg(feature = "emulator")]
use defmt_semihosting as _;

use firmware_mcu::mcu::Channels;

/// Panics: logs where (not the message: formatting it would link `core::fmt`, ~1.7 KB of flash),
/// then `udf`, a HardFault (probe-rs reports it and stops, as panic-probe did).
#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    cortex_m::interrupt::disable();
    match info.location() {
        Some(l) => defmt::error!("panic at {=str}:{=u32}", l.file(), l.line()),
        None => defmt::error!("panic"),
    }
    cortex_m::asm::udf()
}

defmt::timestamp!("{=u32:us}", firmware_board::now_us());

/// Everything the interrupt handlers publish and the main loop reads: one Fig. 4 double buffer per
/// source. Each handler owns the producer of its own buffer (an RTIC `#[local]` resource); the main
/// loop only reads, so no lock is ever taken on it.
static CHANNELS: Channels = Channels::new();

/// The RTIC application. Priorities (1 lowest … 4 highest): sensor UART RX 4, pilot PWM capture 3,
/// board link RX/TX, radio RX/TX and gear switches 2, main loop, its 1 kHz tick and the barometer 1.
#[rtic::app(device = stm32f4xx_hal::pac, peripherals = true, dispatchers = [SPI3, SDIO])]
mod app {
    use core::sync::atomic::Ordering;

    use super::CHANNELS;
    use firmware_board::{board::*, clocks, now_us, stats};
    use firmware_mcu::{
        baro::{BaroScheduler, BaroStart},
        failover::{Failover, ResetCause, WATCHDOG},
        framer::{ByteOutcome, UartFramer, GX1_FRAMING, HMR2300_FRAMING, UBX_FRAMING},
        inputs::{PwmCapture, SwitchCapture},
        mcu::{Config, Mcu, GPS_BUF, IMU_BUF, MAG_BUF},
        startup::{Action, Port, SensorReport, SensorState, Startup, StartupConfig},
    };
    use heapless::spsc::{Consumer, Producer, Queue};
    use heli_protocol::{Mode, RADIO_FRAME_MAX};
    use rtic_monotonics::systick::prelude::*;
    use stm32f4xx_hal::{
        pac::{self, Interrupt},
        prelude::*,
        rcc::Rcc,
        serial::{self, Rx},
    };

    systick_monotonic!(Mono, 1_000);

    /// The spare interrupt the main loop is bound to: pending it (from the IMU handler on a complete
    /// message, the link handler on a complete command, or the 1 kHz tick) runs the main loop once
    /// more; pending it while it runs makes it run again right after, so no wake-up is ever lost.
    const MAIN_LOOP_IRQ: Interrupt = Interrupt::CAN1_TX;
    /// Command-link receive queue: 255 bytes (heapless keeps one slot free), 11 ms at 230400 baud:
    /// a command and two DOWNLINK frames (21 + 2 × 70 B) a period; the main loop drains it at least
    /// every millisecond.
    const LINK_QUEUE: usize = 256;
    /// Radio receive queue (UART5 handler → main loop → the core's radio ring): 63 bytes, 11 ms at
    /// 57600 baud; the main loop drains it at least every millisecond.
    const RADIO_QUEUE: usize = 64;
    /// Barometer schedule period (20 Hz).
    const BARO_TICK_MS: u32 = 50;
    /// D2 (temperature) every 10th barometer tick.
    const BARO_D2_EVERY: u8 = 10;
    /// Calibration read attempts at start-up.
    const BARO_ATTEMPTS: u8 = 3;
    /// Health log period, µs.
    const LOG_PERIOD_US: u32 = 1_000_000;

    /// Resources shared between priorities.
    #[shared]
    struct Shared {
        /// IMU port: its handler receives (and empties the transmit buffer); the main loop sends the
        /// start-up commands and sets the speed.
        imu: SensorUart<pac::USART2>,
        /// GPS port: as the IMU.
        gps: SensorUart<pac::USART3>,
        /// Magnetometer port: as the GPS (9600 → 19200).
        mag: SensorUart<pac::UART4>,
        /// Link transmit buffer: filled by the main loop, emptied by the USART1 handler.
        link_tx: LinkTx,
        /// Radio transmit buffer: topped up by the main loop from the core's radio ring, emptied
        /// by the UART5 handler.
        radio_tx: RadioTx,
        /// Servo outputs: written by the main loop, and by the failover task while the main loop
        /// has not started or has stalled. Always locked together with `failover`.
        servos: Servos,
        /// Who writes the servos (`firmware_mcu::failover`): the main loop marks each write, the
        /// failover task decides from that whether to pass the pilot through itself.
        failover: Failover,
    }

    /// Resources owned by one task.
    #[local]
    struct Local {
        imu_framer: UartFramer<'static, IMU_BUF>,
        gps_framer: UartFramer<'static, GPS_BUF>,
        mag_framer: UartFramer<'static, MAG_BUF>,
        link_rx: Rx<pac::USART1>,
        link_in: Producer<'static, u8>,
        link_out: Consumer<'static, u8>,
        radio_rx: Rx<pac::UART5>,
        radio_in: Producer<'static, u8>,
        radio_out: Consumer<'static, u8>,
        pwm_a: PwmCaptureA,
        pwm_a_in: [PwmCapture<'static>; 4],
        pwm_b: PwmCaptureB,
        pwm_b_in: [PwmCapture<'static>; 2],
        switches: Switches,
        switch_capture: SwitchCapture<'static>,
        baro: Baro,
        baro_schedule: BaroScheduler<'static>,
        mcu: Mcu,
        startup: Startup,
        /// `SensorsAbsent` bits known before the sequencer ends (the barometer's, bit 3).
        absent_at_boot: u8,
        rcc: Rcc,
        _us_clock: UsClock,
        failover_tick: FailoverTick,
        /// Fed by the main loop only.
        watchdog: Watchdog,
    }

    /// Producers of the Fig. 4 buffers: each is taken once, here, and moved into its handler.
    /// (`panic!` with a literal, not `expect`: an `expect` message is formatted through
    /// `core::fmt`, which then stays linked.)
    macro_rules! producer {
        ($buffer:expr) => {
            match $buffer.producer() {
                Some(p) => p,
                None => panic!("each producer is taken once"),
            }
        };
    }

    #[init(local = [
        link_queue: Queue<u8, LINK_QUEUE> = Queue::new(),
        radio_queue: Queue<u8, RADIO_QUEUE> = Queue::new(),
    ])]
    fn init(cx: init::Context) -> (Shared, Local) {
        let mut dp = cx.device;
        let reset_flags = take_reset_flags(&dp.RCC);
        let mut rcc = dp.RCC.freeze(clocks::rcc_config());
        let us_clock = UsClock::start(dp.TIM2, &mut rcc);
        Mono::start(cx.core.SYST, clocks::SYSTICK_HZ);

        let gpioa = dp.GPIOA.split(&mut rcc);
        let gpiob = dp.GPIOB.split(&mut rcc);
        let gpioc = dp.GPIOC.split(&mut rcc);
        let gpiod = dp.GPIOD.split(&mut rcc);

        // Servos first (issue 12, finding 7): from reset until here their pins float (GPIO reset
        // state, input); from here the timers drive them, in pilot pass-through (the failover's boot
        // state: no pulse until a pilot pulse is captured). TIM8 CH1-4 (PC6-PC9) + TIM13 CH1 (PA6),
        // 50 Hz, 1 µs ticks.
        let (tim8, (s1, s2, s3, s4)) = dp.TIM8.pwm::<1_000_000>(20.millis(), &mut rcc);
        let (tim13, (s5,)) = dp.TIM13.pwm::<1_000_000>(20.millis(), &mut rcc);
        let config = Config::default();
        let servos = Servos::new(
            tim8,
            tim13,
            (
                s1.with(gpioc.pc6),
                s2.with(gpioc.pc7),
                s3.with(gpioc.pc8),
                s4.with(gpioc.pc9),
                s5.with(gpioa.pa6),
            ),
            // The pass-through before any pilot pulse is captured (none can be before init
            // returns): the neutral widths, 0 = no pulse.
            config.servo_neutral_us,
        );
        let failover = Failover::new(&config, FAILOVER_TICK_US);
        let servos_at_us = now_us();
        // The 1 kHz interrupt that keeps the pass-through going until the main loop writes the
        // servos, and takes them back whenever it stops for longer than the failsafe time.
        let failover_tick = FailoverTick::start(dp.TIM5, &mut rcc);

        // Board link, USART1 PA9/PA10, 230400 8N1. The receive queue is split here; its storage is
        // an `#[init]` local (`&'static mut`), so the two halves are 'static without unsafe.
        let Ok(mut link) = dp.USART1.serial::<u8>(
            (gpioa.pa9, gpioa.pa10),
            serial::Config::default().baudrate(230_400.bps()),
            &mut rcc,
        ) else {
            panic!("link baud rate");
        };
        link.listen(serial::Event::RxNotEmpty);
        let (link_tx, link_rx) = link.split();
        let (link_in, link_out) = cx.local.link_queue.split();

        // Telemetry radio, UART5 PC12 TX / PD2 RX (AF8), 57600 8N1: the core's radio rings, through
        // a receive queue and a transmit buffer of the board's (docs/firmware.md, "Radio").
        let Ok(mut radio) = dp.UART5.serial::<u8>(
            (gpioc.pc12, gpiod.pd2),
            serial::Config::default().baudrate(RADIO_BAUD.bps()),
            &mut rcc,
        ) else {
            panic!("radio baud rate");
        };
        radio.listen(serial::Event::RxNotEmpty);
        let (radio_tx, radio_rx) = radio.split();
        let (radio_in, radio_out) = cx.local.radio_queue.split();

        // Sensors: ports and their framers (gap thresholds: board::IMU_GAP_US, gap_us_for_baud).
        let imu = SensorUart::new(dp.USART2, (gpioa.pa2, gpioa.pa3), 38_400, &mut rcc);
        let gps = SensorUart::new(dp.USART3, (gpiob.pb10, gpiob.pb11), 9_600, &mut rcc);
        let mag = SensorUart::new(dp.UART4, (gpioa.pa0, gpioa.pa1), 9_600, &mut rcc);
        let imu_framer = UartFramer::new(
            producer!(CHANNELS.imu),
            &CHANNELS.imu_rx,
            GX1_FRAMING,
            IMU_GAP_US,
        );
        let gps_framer = UartFramer::new(
            producer!(CHANNELS.gps),
            &CHANNELS.gps_rx,
            UBX_FRAMING,
            gap_us_for_baud(gps.baud()),
        );
        let mag_framer = UartFramer::new(
            producer!(CHANNELS.mag),
            &CHANNELS.mag_rx,
            HMR2300_FRAMING,
            gap_us_for_baud(mag.baud()),
        );

        // Pilot PWM inputs: TIM3 CH1-4 (PB4, PB5, PB0, PB1), TIM4 CH1-2 (PB6, PB7), AF2.
        // PB4 leaves reset as NJTRST (AF0); SWD does not need it.
        let pwm_a = PwmCaptureA::new(
            dp.TIM3,
            [
                gpiob.pb4.into_alternate::<2>().erase(),
                gpiob.pb5.into_alternate::<2>().erase(),
                gpiob.pb0.into_alternate::<2>().erase(),
                gpiob.pb1.into_alternate::<2>().erase(),
            ],
            &mut rcc,
        );
        let pwm_b = PwmCaptureB::new(
            dp.TIM4,
            [
                gpiob.pb6.into_alternate::<2>().erase(),
                gpiob.pb7.into_alternate::<2>().erase(),
            ],
            &mut rcc,
        );
        let [p0, p1, p2, p3, p4, p5] = &CHANNELS.pwm;
        let pwm_a_in = [
            PwmCapture::new(producer!(p0)),
            PwmCapture::new(producer!(p1)),
            PwmCapture::new(producer!(p2)),
            PwmCapture::new(producer!(p3)),
        ];
        let pwm_b_in = [
            PwmCapture::new(producer!(p4)),
            PwmCapture::new(producer!(p5)),
        ];

        // Barometer: SPI2 PB13/PB14/PB15, MCLK TIM10 CH1 PB8. Reset + W1..W4 now (blocking, ~1 ms
        // per attempt), conversions from the 20 Hz task.
        let mut baro = Baro::new(
            dp.SPI2,
            (gpiob.pb13, gpiob.pb14, gpiob.pb15),
            dp.TIM10,
            gpiob.pb8,
            &mut rcc,
        );
        let mut baro_schedule = BaroScheduler::new(producer!(CHANNELS.baro), BARO_D2_EVERY);
        let baro_start = baro_schedule.start(&mut baro, BARO_ATTEMPTS);

        // Landing-gear switches PC10, PC11, PB12, PC13 (EXTI10-13), both edges; the state at boot
        // is published once so the frame reports it (after the core's debounce) without waiting
        // for an edge.
        let mut syscfg = dp.SYSCFG.constrain(&mut rcc);
        let switches = Switches::new(
            (gpioc.pc10, gpioc.pc11, gpiob.pb12, gpioc.pc13),
            &mut syscfg,
            &mut dp.EXTI,
        );
        let mut switch_capture = SwitchCapture::new(producer!(CHANNELS.switches));
        let closed = switches.read();
        switch_capture.on_change(closed, now_us());
        stats::SWITCHES.store(u32::from(closed), Ordering::Relaxed);

        // The core's main loop. The barometer's presence is known now; the UART sensors' once the
        // start-up sequencer (run by the main loop) is done.
        let mut mcu = Mcu::new(config);
        let absent_at_boot = match baro_start {
            BaroStart::Calibrated(words) => {
                mcu.set_baro_calibration(words);
                0
            }
            BaroStart::Absent => 1 << 3,
        };
        mcu.set_sensors_absent(absent_at_boot);

        let c = &rcc.clocks;
        defmt::info!(
            "boot: firmware-board {=str} emulator={=bool} sysclk={=u32} hclk={=u32} pclk1={=u32} pclk2={=u32} timclk1={=u32} timclk2={=u32} Hz, TIM2 PSC={=u16}, baro SCLK={=u32} Hz",
            env!("CARGO_PKG_VERSION"),
            clocks::EMULATOR,
            c.sysclk().raw(),
            c.hclk().raw(),
            c.pclk1().raw(),
            c.pclk2().raw(),
            c.timclk1().raw(),
            c.timclk2().raw(),
            clocks::TIM2_PSC,
            baro.sclk_hz,
        );
        match baro_start {
            BaroStart::Calibrated(w) => defmt::info!("baro: calibrated W={=[?]}", w),
            BaroStart::Absent => defmt::warn!("baro: absent (no plausible W1..W4)"),
        }

        // The cause's name is not formatted here (a string table in flash): the flags are decoded
        // by `ResetCause::from_rcc_csr` and docs/firmware.md. Watchdog period: `WATCHDOG`, 100 ms.
        defmt::info!(
            "reset: RCC_CSR={=u32:#010x} watchdog reset={=bool}; servo timers running at {=u32} us, pass-through until the main loop's first write",
            reset_flags,
            ResetCause::from_rcc_csr(reset_flags) == ResetCause::IndependentWatchdog,
            servos_at_us,
        );
        // Last in init: from here only the main loop's runs hold the reset off.
        let watchdog = Watchdog::start(dp.IWDG, &dp.DBGMCU, WATCHDOG);

        tick::spawn().ok();
        baro_tick::spawn().ok();
        #[cfg(feature = "emulator")]
        emulator_idle::spawn().ok();

        (
            Shared {
                imu,
                gps,
                mag,
                link_tx: LinkTx::new(link_tx),
                radio_tx: RadioTx::new(radio_tx),
                servos,
                failover,
            },
            Local {
                imu_framer,
                gps_framer,
                mag_framer,
                link_rx,
                link_in,
                link_out,
                radio_rx,
                radio_in,
                radio_out,
                pwm_a,
                pwm_a_in,
                pwm_b,
                pwm_b_in,
                switches,
                switch_capture,
                baro,
                baro_schedule,
                mcu,
                startup: Startup::new(StartupConfig::DEFAULT),
                absent_at_boot,
                rcc,
                _us_clock: us_clock,
                failover_tick,
                watchdog,
            },
        )
    }

    // --- priority 4: sensor UART RX (timestamp accuracy) ---------------------------------------

    /// IMU byte: read it and the µs clock (once), frame it into the IMU buffer; a complete message
    /// wakes the main loop, which sends its frame. Also sends the rest of a start-up command (TXE).
    /// (The lock is free: no task above this priority shares the port.)
    #[task(binds = USART2, priority = 4, shared = [imu], local = [imu_framer, baud: u32 = 0])]
    fn imu_rx(mut cx: imu_rx::Context) {
        let (rx, baud) = cx
            .shared
            .imu
            .lock(|u| (u.on_interrupt(&CHANNELS.uart_overruns), u.baud()));
        if let Some((b, t)) = rx {
            if baud != *cx.local.baud {
                *cx.local.baud = baud;
                cx.local
                    .imu_framer
                    .set_line_timing(byte_time_us_for_baud(baud), imu_gap_us_for_baud(baud));
            }
            stats::IMU_BYTES.inc();
            stats::IMU_LAST.set(b, t);
            if let ByteOutcome::Published(_) = cx.local.imu_framer.on_byte(b, t) {
                rtic::pend(MAIN_LOOP_IRQ);
            }
        }
    }

    /// GPS byte: framed as UBX; the silence threshold follows the port's current baud rate.
    #[task(binds = USART3, priority = 4, shared = [gps], local = [gps_framer, baud: u32 = 0])]
    fn gps_rx(mut cx: gps_rx::Context) {
        let (rx, baud) = cx
            .shared
            .gps
            .lock(|g| (g.on_interrupt(&CHANNELS.uart_overruns), g.baud()));
        if let Some((b, t)) = rx {
            if baud != *cx.local.baud {
                *cx.local.baud = baud;
                cx.local
                    .gps_framer
                    .set_line_timing(byte_time_us_for_baud(baud), gap_us_for_baud(baud));
            }
            stats::GPS_BYTES.inc();
            cx.local.gps_framer.on_byte(b, t);
        }
    }

    /// Magnetometer byte: HMR2300 7-byte samples; the threshold follows the baud rate.
    #[task(binds = UART4, priority = 4, shared = [mag], local = [mag_framer, baud: u32 = 0])]
    fn mag_rx(mut cx: mag_rx::Context) {
        let (rx, baud) = cx
            .shared
            .mag
            .lock(|m| (m.on_interrupt(&CHANNELS.uart_overruns), m.baud()));
        if let Some((b, t)) = rx {
            if baud != *cx.local.baud {
                *cx.local.baud = baud;
                cx.local
                    .mag_framer
                    .set_line_timing(byte_time_us_for_baud(baud), gap_us_for_baud(baud));
            }
            stats::MAG_BYTES.inc();
            cx.local.mag_framer.on_byte(b, t);
        }
    }

    // --- priority 3: pilot PWM capture ------------------------------------------------------

    /// TIM3 capture: pilot channels 0-3 (δ_lat, δ_lon, δ_col, δ_ped).
    #[task(binds = TIM3, priority = 3, local = [pwm_a, pwm_a_in])]
    fn pwm_a(cx: pwm_a::Context) {
        let edges = cx.local.pwm_a.on_capture();
        for (capture, edge) in cx.local.pwm_a_in.iter_mut().zip(edges) {
            if let Some(e) = edge {
                capture.on_edge(e.rising, e.t_us);
            }
        }
    }

    /// TIM4 capture: pilot channels 4-5 (throttle, mode switch).
    #[task(binds = TIM4, priority = 3, local = [pwm_b, pwm_b_in])]
    fn pwm_b(cx: pwm_b::Context) {
        let edges = cx.local.pwm_b.on_capture();
        for (capture, edge) in cx.local.pwm_b_in.iter_mut().zip(edges) {
            if let Some(e) = edge {
                capture.on_edge(e.rising, e.t_us);
            }
        }
    }

    /// TIM5, 1 kHz: the interrupt-level half of the servo hand-off (`firmware_mcu::failover`). From
    /// reset until the main loop's first servo write, and whenever the main loop has not written them
    /// for longer than the failsafe time (40 ms), it writes the pilot's latest widths itself. Above
    /// the main loop, below the sensor timestamps; an interrupt storm at priority 4 stops it too,
    /// and then the watchdog resets the MCU.
    #[task(binds = TIM5, priority = 3, shared = [servos, failover], local = [failover_tick])]
    fn failover(cx: failover::Context) {
        cx.local.failover_tick.on_interrupt();
        (cx.shared.servos, cx.shared.failover).lock(|s, f| {
            let (before, now) = (f.takeovers(), now_us());
            if let Some(widths) = f.on_tick(&CHANNELS, now) {
                s.set_servo_us(widths);
                // Logged here: a hung main loop prints no health line any more.
                if f.takeovers() != before {
                    defmt::warn!(
                        "failover: main loop silent since {=u32} us, servos to the pilot {=[?]} (takeover {=u32})",
                        f.main_loop_wrote_at_us(),
                        widths,
                        f.takeovers(),
                    );
                }
            }
        });
    }

    // --- priority 2: board link, gear switches ----------------------------------------------

    /// USART1: command bytes in (RXNE) to the queue, frame bytes out (TXE). A byte that completes
    /// a candidate command frame wakes the main loop.
    #[task(binds = USART1, priority = 2, shared = [link_tx], local = [link_rx, link_in, spotter: CommandSpotter = CommandSpotter::new()])]
    fn link(mut cx: link::Context) {
        loop {
            match cx.local.link_rx.read() {
                Ok(b) => {
                    stats::LINK_RX_BYTES.inc();
                    if cx.local.link_in.enqueue(b).is_err() {
                        stats::LINK_RX_OVERFLOW.inc();
                    }
                    if cx.local.spotter.push(b) {
                        rtic::pend(MAIN_LOOP_IRQ);
                    }
                }
                Err(nb::Error::WouldBlock) => break,
                Err(nb::Error::Other(_)) => count_rx_error(&CHANNELS.uart_overruns),
            }
        }
        cx.shared.link_tx.lock(|tx| tx.on_interrupt());
    }

    /// UART5: radio bytes in (RXNE) to the queue the main loop empties into the core's radio ring,
    /// radio bytes out (TXE). Nothing here wakes the main loop: the radio waits for its 1 kHz tick.
    #[task(binds = UART5, priority = 2, shared = [radio_tx], local = [radio_rx, radio_in])]
    fn radio(mut cx: radio::Context) {
        loop {
            match cx.local.radio_rx.read() {
                Ok(b) => {
                    stats::RADIO_RX_BYTES.inc();
                    if cx.local.radio_in.enqueue(b).is_err() {
                        stats::RADIO_RX_OVERFLOW.inc();
                    }
                }
                Err(nb::Error::WouldBlock) => break,
                Err(nb::Error::Other(_)) => stats::RADIO_RX_ERRORS.inc(),
            }
        }
        cx.shared.radio_tx.lock(|tx| tx.on_interrupt());
    }

    /// Landing-gear switch edge: the new mask, timestamped, into the switch buffer.
    #[task(binds = EXTI15_10, priority = 2, local = [switches, switch_capture])]
    fn switches(cx: switches::Context) {
        let t = now_us();
        let mask = cx.local.switches.on_interrupt();
        cx.local.switch_capture.on_change(mask, t);
        stats::SWITCHES.store(u32::from(mask), Ordering::Relaxed);
    }

    // --- priority 1: main loop and its timers -------------------------------------------------

    /// The main loop (the paper's, §3.1.1): drains the command queue into the core, runs
    /// `Mcu::service` (validation, offsets, the 116-byte frame) and hands a frame to the link (or
    /// counts it not sent), applies the servo outputs, and logs health once a second. Runs when
    /// pended: IMU message, command frame, 1 kHz tick.
    #[task(binds = CAN1_TX, priority = 1, shared = [link_tx, radio_tx, servos, failover, imu, gps, mag], local = [
        mcu, startup, absent_at_boot, link_out, radio_out, rcc, watchdog,
        outbox: [Outbox; 3] = [const { Outbox::new() }; 3],
        seen: [u32; 3] = [0; 3],
        startup_done: bool = false,
        frames_sent: u32 = 0,
        next_log_us: u32 = 0,
        log_n: u32 = 0,
    ])]
    fn main_loop(mut cx: main_loop::Context) {
        let mcu = cx.local.mcu;
        // Back from a stall the failover took the servos over: the bytes queued meanwhile are of
        // unknown age (`Failover::input_is_stale`), dropped; the pilot keeps the servos until a
        // command answers a frame sent from now on.
        let stale = cx.shared.failover.lock(|f| f.input_is_stale());
        let mut chunk = [0u8; 32];
        loop {
            let mut n = 0;
            for slot in chunk.iter_mut() {
                match cx.local.link_out.dequeue() {
                    Some(b) => {
                        *slot = b;
                        n += 1;
                    }
                    None => break,
                }
            }
            if n == 0 {
                break;
            }
            if !stale {
                mcu.on_link_bytes(chunk.get(..n).unwrap_or(&[]), now_us());
            }
        }

        // The radio's received bytes into the core's ring (they go up after the next sensor frame).
        loop {
            let mut n = 0;
            for slot in chunk.iter_mut() {
                match cx.local.radio_out.dequeue() {
                    Some(b) => {
                        *slot = b;
                        n += 1;
                    }
                    None => break,
                }
            }
            if n == 0 {
                break;
            }
            mcu.radio().on_rx_bytes(chunk.get(..n).unwrap_or(&[]));
        }

        if !*cx.local.startup_done {
            let startup = &mut *cx.local.startup;
            let [imu_box, gps_box, mag_box] = &mut *cx.local.outbox;
            let now = now_us();
            // Every message the framers published since the last run (the double buffers keep
            // only the latest: start-up replies come one per command, far apart).
            let [imu_seen, gps_seen, mag_seen] = &mut *cx.local.seen;
            if CHANNELS.imu.generation() != *imu_seen {
                if let Ok(m) = CHANNELS.imu.latest() {
                    *imu_seen = m.generation;
                    startup.on_message(Port::Imu, m.bytes(), now);
                }
            }
            if CHANNELS.gps.generation() != *gps_seen {
                if let Ok(m) = CHANNELS.gps.latest() {
                    *gps_seen = m.generation;
                    startup.on_message(Port::Gps, m.bytes(), now);
                }
            }
            if CHANNELS.mag.generation() != *mag_seen {
                if let Ok(m) = CHANNELS.mag.latest() {
                    *mag_seen = m.generation;
                    startup.on_message(Port::Mag, m.bytes(), now);
                }
            }
            while let Some(action) = startup.poll(now) {
                let (port, queued) = match action {
                    Action::Send { port, bytes } => (port, Ok(bytes)),
                    Action::SetBaud { port, baud } => (port, Err(baud)),
                };
                let outbox = match port {
                    Port::Imu => &mut *imu_box,
                    Port::Gps => &mut *gps_box,
                    Port::Mag => &mut *mag_box,
                };
                let pushed = match queued {
                    Ok(bytes) => outbox.push_send(bytes),
                    Err(baud) => outbox.push_baud(baud),
                };
                if pushed.is_err() {
                    defmt::warn!("startup: outbox full, action dropped");
                }
            }
            let rcc = &*cx.local.rcc;
            cx.shared.imu.lock(|u| imu_box.run(u, rcc));
            cx.shared.gps.lock(|u| gps_box.run(u, rcc));
            cx.shared.mag.lock(|u| mag_box.run(u, rcc));
            if startup.is_done() && imu_box.is_empty() && gps_box.is_empty() && mag_box.is_empty() {
                *cx.local.startup_done = true;
                let absent = startup.absent() | *cx.local.absent_at_boot;
                let gains = startup.imu_gains();
                mcu.set_sensors_absent(absent);
                mcu.set_imu_gains(gains);
                let r = startup.events();
                defmt::info!(
                    "startup: done, absent={=u8:#06b} imu gains={=[?]} (read {=u8:#05b}) gps acked={=u8:#010b} naks={=u8} mag at {=u32} bd",
                    absent,
                    gains,
                    r.imu_gains_read,
                    r.gps_acked,
                    r.gps_naks,
                    r.mag_found_at.map_or(0, |b| b.bps()),
                );
                log_sensor("imu", &r.imu);
                log_sensor("gps", &r.gps);
                log_sensor("mag", &r.mag);
            }
        }

        if let Some(frame) = mcu.service(&CHANNELS, now_us()) {
            // The UPLINK frame is built only when the sensor frame can go (outside the lock: only
            // the main loop starts a send, so the link stays free meanwhile); it follows the
            // sensor frame in the same transmission.
            let sent = if cx.shared.link_tx.lock(|tx| tx.busy()) {
                Err(LinkBusy)
            } else {
                let mut up = [0u8; RADIO_FRAME_MAX];
                let n = mcu.radio().uplink_frame(&mut up);
                let uplink = up.get(..n).unwrap_or(&[]);
                cx.shared.link_tx.lock(|tx| tx.send(&frame, uplink))
            };
            match sent {
                Ok(()) => *cx.local.frames_sent = cx.local.frames_sent.wrapping_add(1),
                Err(LinkBusy) => mcu.note_frame_not_sent(),
            }
        }
        // The radio UART: its buffer topped up from the core's ring (relayed DOWNLINK bytes and
        // the MCU's own heartbeat).
        let room = cx.shared.radio_tx.lock(|tx| tx.room());
        if room > 0 && mcu.radio().tx_pending() > 0 {
            let mut out = [0u8; RADIO_TX_BUF];
            let n = mcu.radio().take_tx(out.get_mut(..room).unwrap_or(&mut []));
            cx.shared
                .radio_tx
                .lock(|tx| tx.push(out.get(..n).unwrap_or(&[])));
        }
        let out = mcu.servo_outputs(&CHANNELS, now_us());
        // Test images only (feature `stall-test`): the main loop hangs 2 s after boot, to watch
        // the failover take the servos in QEMU (docs/firmware.md, *Reset, boot and a stalled main loop*).
        #[cfg(feature = "stall-test")]
        if now_us() > 2_000_000 {
            defmt::warn!("stall-test: main loop hangs now");
            loop {
                cortex_m::asm::nop();
            }
        }
        let (takeovers, longest_gap_us) =
            (&mut cx.shared.servos, &mut cx.shared.failover).lock(|s, f| {
                s.set_servo_us(out.widths_us);
                f.main_loop_wrote(now_us());
                (f.takeovers(), f.longest_gap_us())
            });
        // The only place the watchdog is fed: a hung or starved main loop resets the MCU.
        cx.local.watchdog.feed();

        let now = now_us();
        if (now.wrapping_sub(*cx.local.next_log_us) as i32) >= 0 {
            *cx.local.next_log_us = now.wrapping_add(LOG_PERIOD_US);
            let gps_baud = cx.shared.gps.lock(|g| g.baud());
            let mag_baud = cx.shared.mag.lock(|m| m.baud());
            let h = mcu.health();
            let mode = match mcu.mode() {
                Mode::Manual => "manual",
                Mode::Autonomous => "auto",
                Mode::Failsafe => "failsafe",
            };
            defmt::info!(
                "health {=u32}: frames sent={=u32} not_sent={=u32} mode={=str} servos={=[?]} | imu cksum={=u32} missed={=u32} gps cksum={=u32} mag err={=u32} baro range={=u32} cmd rejected={=u32} failsafe entries={=u32} uart err={=u32} | main loop gap max={=u32} us takeovers={=u32}",
                *cx.local.log_n,
                *cx.local.frames_sent,
                h.frames_not_sent,
                mode,
                out.widths_us,
                h.imu_checksum_errors,
                h.imu_missed,
                h.gps_checksum_errors,
                h.mag_frame_errors,
                h.baro_range_errors,
                h.commands_rejected,
                h.failsafe_entries,
                CHANNELS.uart_overruns.load(Ordering::Relaxed),
                longest_gap_us,
                takeovers,
            );
            let (imu, gps, mag) = (
                CHANNELS.imu_rx.snapshot(),
                CHANNELS.gps_rx.snapshot(),
                CHANNELS.mag_rx.snapshot(),
            );
            defmt::info!(
                "bytes imu={=u32} (msgs {=u32} dropped {=u32} truncated {=u32}) gps={=u32}@{=u32} (msgs {=u32} dropped {=u32} truncated {=u32}) mag={=u32}@{=u32} (msgs {=u32} dropped {=u32} truncated {=u32}) link rx={=u32} tx={=u32} overflow={=u32} | pwm pulses={=u32} switches={=u32:#06b}",
                stats::IMU_BYTES.get(),
                imu.published,
                imu.bytes_dropped,
                imu.truncated,
                stats::GPS_BYTES.get(),
                gps_baud,
                gps.published,
                gps.bytes_dropped,
                gps.truncated,
                stats::MAG_BYTES.get(),
                mag_baud,
                mag.published,
                mag.bytes_dropped,
                mag.truncated,
                stats::LINK_RX_BYTES.get(),
                stats::LINK_TX_BYTES.get(),
                stats::LINK_RX_OVERFLOW.get(),
                stats::PWM_PULSES.get(),
                stats::SWITCHES.load(Ordering::Relaxed),
            );
            let r = mcu.radio().stats();
            defmt::info!(
                "radio rx={=u32} (queue overflow {=u32} errors {=u32} ring dropped {=u32}) uplink frames={=u32} | downlink={=u32} (errors {=u32} dropped {=u32}) tx={=u32} heartbeats={=u32}",
                stats::RADIO_RX_BYTES.get(),
                stats::RADIO_RX_OVERFLOW.get(),
                stats::RADIO_RX_ERRORS.get(),
                r.rx_dropped,
                r.uplink_frames,
                r.downlink_bytes,
                r.downlink_errors,
                r.tx_dropped,
                stats::RADIO_TX_BYTES.get(),
                r.heartbeats,
            );
            *cx.local.log_n = cx.local.log_n.wrapping_add(1);
        }
    }

    /// One sensor's line of the start-up report.
    fn log_sensor(name: &str, r: &SensorReport) {
        let state = match r.state {
            SensorState::Pending => "pending",
            SensorState::Configured => "configured",
            SensorState::Unconfigured => "unconfigured",
            SensorState::Absent => "ABSENT",
        };
        defmt::info!(
            "startup: {=str} {=str} after {=u32} us, attempts={=u8} sent={=u16} rejected={=u16}",
            name,
            state,
            r.decided_after_us.unwrap_or(0),
            r.attempts,
            r.commands_sent,
            r.replies_rejected,
        );
    }

    /// 1 kHz: runs the main loop even when nothing arrives, so the IMU heartbeat frames and the
    /// 40 ms command failsafe act on time.
    #[task(priority = 1)]
    async fn tick(_cx: tick::Context) {
        let mut next = Mono::now();
        loop {
            rtic::pend(MAIN_LOOP_IRQ);
            next += 1.millis();
            Mono::delay_until(next).await;
        }
    }

    /// Emulator only: the idle loop sleeps (WFI) until the next interrupt. RTIC's default idle is a
    /// busy `loop {}`; under QEMU that keeps a host core busy (the vCPU thread never halts), which on
    /// a loaded CI host delays everything else the test needs (see docs/firmware.md, *QEMU timing*).
    /// A priority-0 task runs in thread mode, below every interrupt; the hardware image has no such
    /// task and keeps RTIC's idle unchanged.
    #[cfg(feature = "emulator")]
    #[task(priority = 0)]
    async fn emulator_idle(_cx: emulator_idle::Context) {
        loop {
            cortex_m::asm::wfi();
        }
    }

    /// 20 Hz barometer schedule: reads the conversion the previous tick started (D1 published with
    /// its read-out time), starts the next. ~4 SPI words, blocking (~0.2 ms on hardware).
    #[task(priority = 1, local = [baro, baro_schedule])]
    async fn baro_tick(cx: baro_tick::Context) {
        let mut next = Mono::now();
        loop {
            cx.local.baro_schedule.on_tick(cx.local.baro, now_us());
            next += BARO_TICK_MS.millis();
            Mono::delay_until(next).await;
        }
    }
}
