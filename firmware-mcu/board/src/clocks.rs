//! Clock tree and timer bases: the ONLY place where the hardware and the QEMU (`emulator`) builds
//! differ in configuration. (The other difference, the defmt transport, is one `use` in `main.rs`.)
//!
//! | constant | hardware | emulator (QEMU 7.2 `netduinoplus2`) |
//! |---|---|---|
//! | [`rcc_config`] | HSE 8 MHz → PLL, SYSCLK 168 MHz, APB1 42 MHz, APB2 84 MHz | HSI 16 MHz, no PLL (QEMU has no RCC model: polling HSERDY/PLLRDY hangs) |
//! | [`TIM2_PSC`], [`FAILOVER_TICK_PSC`] (TIM5) | 83 (APB1 timer clock 84 MHz → 1 MHz) | 999 (QEMU's timers count at 1 GHz whatever the RCC says) |
//! | [`SYSTICK_HZ`] | 168 MHz (core clock) | 168 MHz (QEMU's fixed SysTick reference) |
//! | [`UART_GAP_MIN_US`] | 0 | 4000 (QEMU hands a guest UART the next byte from its I/O loop, not at the baud rate) |

use stm32f4xx_hal::rcc::Config;

/// True in the QEMU build.
pub const EMULATOR: bool = cfg!(feature = "emulator");

/// External crystal of the board (typical F405 flight-controller boards carry an 8 MHz one).
pub const HSE_HZ: u32 = 8_000_000;

/// Core clock on hardware.
pub const SYSCLK_HZ: u32 = 168_000_000;

/// Frequency of the free-running microsecond counter (TIM2); the timestamps of the link protocol.
pub const US_CLOCK_HZ: u32 = 1_000_000;

/// TIM2 prescaler giving [`US_CLOCK_HZ`]: hardware, APB1 timer clock 84 MHz / (83 + 1).
#[cfg(not(feature = "emulator"))]
pub const TIM2_PSC: u16 = 83;
/// TIM2 prescaler giving [`US_CLOCK_HZ`]: QEMU counts at 1 GHz / (999 + 1).
#[cfg(feature = "emulator")]
pub const TIM2_PSC: u16 = 999;

/// TIM5 prescaler of the failover tick (`board::FailoverTick`): 1 MHz from the same APB1 timer clock
/// as TIM2, so the same divider in both builds.
pub const FAILOVER_TICK_PSC: u16 = TIM2_PSC;

/// Input clock of SysTick (the RTIC monotonic), configured as the processor clock.
/// Hardware: SYSCLK. QEMU 7.2: a fixed 168 MHz reference whatever the (unmodelled) RCC says.
pub const SYSTICK_HZ: u32 = 168_000_000;

/// Floor of the sensor framers' line-silence threshold (`board::gap_us_for_baud`, `IMU_GAP_US`).
/// Hardware: none, the thresholds follow the baud rate. QEMU: its USART model delivers a received
/// byte whenever its I/O loop gets to it after the guest read the previous one, so bytes sent back to
/// back over TCP arrive with gaps of up to milliseconds; 4 ms stays below the 13.3 ms IMU period.
#[cfg(not(feature = "emulator"))]
pub const UART_GAP_MIN_US: u32 = 0;
/// See the hardware definition: QEMU's UARTs are not paced by the baud rate.
#[cfg(feature = "emulator")]
pub const UART_GAP_MIN_US: u32 = 4_000;

/// Whether a framer corrects a message's first-byte time for the byte's own reception time (one
/// character, 10 bit times at 8N1: the RXNE interrupt fires at the stop bit, the message started at
/// the start bit). Hardware: yes. QEMU: no, its USART hands a byte over when it arrives on the socket,
/// with no character time to subtract.
pub const CORRECT_RECEPTION_TIME: bool = cfg!(not(feature = "emulator"));

/// RCC configuration: hardware, HSE 8 MHz → PLL → 168 MHz, APB1 /4 (42 MHz), APB2 /2 (84 MHz).
#[cfg(not(feature = "emulator"))]
pub fn rcc_config() -> Config {
    Config::hse(stm32f4xx_hal::time::Hertz::from_raw(HSE_HZ))
        .sysclk(stm32f4xx_hal::time::Hertz::from_raw(SYSCLK_HZ))
        .hclk(stm32f4xx_hal::time::Hertz::from_raw(SYSCLK_HZ))
        .pclk1(stm32f4xx_hal::time::Hertz::from_raw(SYSCLK_HZ / 4))
        .pclk2(stm32f4xx_hal::time::Hertz::from_raw(SYSCLK_HZ / 2))
}

/// RCC configuration: QEMU, the reset state (HSI 16 MHz): no ready-bit polling.
#[cfg(feature = "emulator")]
pub fn rcc_config() -> Config {
    Config::hsi()
}
