//! Who drives the servos when the main loop cannot: reset, boot and a stalled main loop (issue 12,
//! finding 7).
//!
//! The servo outputs are timer PWM channels whose compare registers hold a width until someone
//! writes another: a main loop that hangs would keep the last widths — an autonomous command —
//! for ever. Two independent guards:
//!
//! * **Interrupt-level pilot pass-through** ([`Failover`]): a 1 kHz timer interrupt above the main
//!   loop (the board's `failover` task, priority 3) looks at when the main loop last wrote the
//!   servos. From reset until the main loop's first write ([`ServoOwner::Boot`]), and whenever the
//!   main loop has not written them for longer than the failsafe time ([`ServoOwner::Stalled`],
//!   `Config::command_timeout_us`, 40 ms: the same time after which lost commands hand the servos to
//!   the pilot), the interrupt itself writes the pilot's latest captured widths, clamped and with the
//!   same neutral as the main loop's pass-through. The main loop takes the servos back with its next
//!   write (its own mode decision then applies: pass-through, or a command accepted within 40 ms;
//!   the command bytes queued during the stall are dropped, [`Failover::input_is_stale`]).
//! * **Independent watchdog** ([`WATCHDOG`]): the IWDG runs from the 32 kHz LSI, independent of every
//!   clock and interrupt, and only the main loop reloads it. A main loop hung for longer than its
//!   period — or starved by an interrupt storm, which would starve the failover interrupt as well if
//!   it is above priority 3 — resets the MCU, and the boot starts in pass-through again.
//!
//! The board reads the reset's cause from RCC_CSR ([`ResetCause::from_rcc_csr`]) and reports it.
//!
//! Everything here is plain logic on `&mut self`: the board keeps the [`Failover`] in the same RTIC
//! resource lock as the servo registers, so a decision and the write it leads to are never split.

use heli_protocol::SERVO_CHANNELS;

use crate::mcu::{Channels, Config};

/// Who writes the servo compare registers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServoOwner {
    /// From reset until the main loop's first servo write: the interrupt level, pilot pass-through.
    Boot,
    /// The main loop, with its own mode decision.
    MainLoop,
    /// The main loop has not written the servos for longer than the stall limit: the interrupt
    /// level, pilot pass-through, until the main loop writes them again.
    Stalled,
}

/// The interrupt-level half of the servo hand-off. See the module documentation.
#[derive(Debug, Clone)]
pub struct Failover {
    stall_limit_us: u32,
    /// Ticks that must have watched a silence before it is a stall: a quarter of the stall limit's
    /// (10 at 1 ms).
    watch_ticks: u32,
    servo_min_us: [u16; SERVO_CHANNELS],
    servo_max_us: [u16; SERVO_CHANNELS],
    servo_neutral_us: [u16; SERVO_CHANNELS],
    owner: ServoOwner,
    main_wrote_us: u32,
    /// Ticks since the main loop's last write.
    silent_ticks: u32,
    takeovers: u32,
    longest_gap_us: u32,
}

impl Failover {
    /// The hand-off for the main loop's configuration, ticked every `tick_us`: the stall limit is
    /// its command timeout (the failsafe time), the pass-through uses its servo limits and neutral
    /// widths.
    pub const fn new(config: &Config, tick_us: u32) -> Self {
        Self {
            stall_limit_us: config.command_timeout_us,
            watch_ticks: config.command_timeout_us / if tick_us == 0 { 1 } else { tick_us } / 4,
            servo_min_us: config.servo_min_us,
            servo_max_us: config.servo_max_us,
            servo_neutral_us: config.servo_neutral_us,
            owner: ServoOwner::Boot,
            main_wrote_us: 0,
            silent_ticks: 0,
            takeovers: 0,
            longest_gap_us: 0,
        }
    }

    /// Who writes the servos now.
    pub fn owner(&self) -> ServoOwner {
        self.owner
    }

    /// Times the interrupt level took the servos from a stalled main loop (the boot is not counted).
    pub fn takeovers(&self) -> u32 {
        self.takeovers
    }

    /// The longest interval between two main-loop servo writes so far, µs (a stall that has not
    /// ended yet is not in it): the figure the watchdog period is chosen against.
    pub fn longest_gap_us(&self) -> u32 {
        self.longest_gap_us
    }

    /// At the start of a main-loop run: the interrupt level took the servos from it since its last
    /// write, so what waited meanwhile — command bytes above all — is of unknown age. The board drops
    /// the queued command bytes then: a command in the queue may answer the last frame sent before
    /// the stall (the frame sequence did not move), and would be accepted as new; dropping it keeps
    /// the pilot flying until a command answers a frame sent after the stall.
    pub fn input_is_stale(&self) -> bool {
        self.owner == ServoOwner::Stalled
    }

    /// When the main loop last wrote the servos, µs (0 before its first write).
    pub fn main_loop_wrote_at_us(&self) -> u32 {
        self.main_wrote_us
    }

    /// The main loop has just written the servos at `now_us` (call it with the write, under the same
    /// lock): it owns them again.
    pub fn main_loop_wrote(&mut self, now_us: u32) {
        if self.owner != ServoOwner::Boot {
            let gap = now_us.wrapping_sub(self.main_wrote_us);
            self.longest_gap_us = self.longest_gap_us.max(gap);
        }
        self.main_wrote_us = now_us;
        self.silent_ticks = 0;
        self.owner = ServoOwner::MainLoop;
    }

    /// The interrupt-level tick at `now_us`: the widths to write into the servo compare registers
    /// when the interrupt level owns the servos (boot, or a main loop silent for longer than the
    /// stall limit), `None` while the main loop does.
    ///
    /// Stalled means both: more than the stall limit since the main loop's last write, **and** more
    /// ticks in that silence than a quarter of the limit holds (10 at 1 ms). The ticks are the
    /// evidence that the MCU ran meanwhile: when the whole MCU stood still — a debugger halt, an
    /// interrupt storm above the failover's priority, an emulator's host stall or semihosting call
    /// — the clock moved but no tick ran, and that time says nothing about the main loop, which gets
    /// those ticks to write first. On time (40 ticks in 40 ms) the time binds: the hand-off comes
    /// 40-41 ms after the last write; a quarter, not all 40, so that a tick source slower than
    /// nominal (QEMU 7.2's TIM5 model delivers 350-470 of its 1000 updates a second) still hands over
    /// near the 40 ms.
    pub fn on_tick(&mut self, ch: &Channels, now_us: u32) -> Option<[u16; SERVO_CHANNELS]> {
        if self.owner == ServoOwner::MainLoop {
            self.silent_ticks = self.silent_ticks.saturating_add(1);
            if self.silent_ticks <= self.watch_ticks
                || now_us.wrapping_sub(self.main_wrote_us) <= self.stall_limit_us
            {
                return None;
            }
            self.owner = ServoOwner::Stalled;
            self.takeovers = self.takeovers.wrapping_add(1);
        }
        Some(self.pass_through(ch))
    }

    /// The pilot's latest valid widths (the capture publishes only valid pulses), the neutral width
    /// where a channel never had one, clamped like the main loop's pass-through (0 stays "no pulse").
    pub fn pass_through(&self, ch: &Channels) -> [u16; SERVO_CHANNELS] {
        let mut widths = self.servo_neutral_us;
        let limits = self.servo_min_us.iter().zip(self.servo_max_us.iter());
        for ((w, buffer), (&lo, &hi)) in widths.iter_mut().zip(ch.pwm.iter()).zip(limits) {
            if let Ok(m) = buffer.latest() {
                if let [lo, hi] = *m.bytes() {
                    *w = u16::from_le_bytes([lo, hi]);
                }
            }
            if *w != 0 {
                *w = (*w).clamp(lo, hi.max(lo));
            }
        }
        widths
    }
}

/// An IWDG setting: the prescaler register (divider 4 << `pr`) and the reload value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WatchdogSetting {
    /// IWDG_PR, 0..=6: the LSI is divided by 4 << `pr`.
    pub pr: u8,
    /// IWDG_RLR, 0..=4095: the counter counts down from it.
    pub reload: u16,
}

/// Slowest LSI of an STM32F405 (datasheet, LSI characteristics: 17-47 kHz, typical 32 kHz).
pub const LSI_MIN_HZ: u32 = 17_000;
/// Typical LSI.
pub const LSI_TYP_HZ: u32 = 32_000;
/// Fastest LSI.
pub const LSI_MAX_HZ: u32 = 47_000;

/// The watchdog the board starts: divider 4, reload 799 — 100 ms at the typical 32 kHz LSI, 68 ms at
/// its fastest (47 kHz), 188 ms at its slowest (17 kHz). Its shortest period is 1.7 × the failsafe
/// time (the interrupt-level pass-through acts first when only the main loop is stuck) and about 60 ×
/// the main loop's 1 ms schedule; its longest is what a stuck interrupt storm costs before the reset.
pub const WATCHDOG: WatchdogSetting = WatchdogSetting { pr: 0, reload: 799 };

impl WatchdogSetting {
    /// The LSI divider, 4..=256.
    pub const fn divider(&self) -> u32 {
        4 << if self.pr > 6 { 6 } else { self.pr }
    }

    /// Time from the last reload to the reset at an LSI of `lsi_hz`, µs.
    pub const fn period_us(&self, lsi_hz: u32) -> u32 {
        let lsi = if lsi_hz == 0 { 1 } else { lsi_hz } as u64;
        let reload = if self.reload > 0x0FFF {
            0x0FFF
        } else {
            self.reload
        } as u64;
        ((reload + 1) * self.divider() as u64 * 1_000_000 / lsi) as u32
    }
}

/// Why the MCU last reset, from the RCC_CSR flags (RM0090 §7.3.21). Several flags can be set
/// together — every reset pulls NRST, so a watchdog reset also sets PINRSTF, and a power-on sets
/// PORRSTF, BORRSTF and PINRSTF — so the most specific one wins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetCause {
    /// IWDGRSTF: the independent watchdog expired (the main loop stopped feeding it).
    IndependentWatchdog,
    /// WWDGRSTF (the window watchdog is not used).
    WindowWatchdog,
    /// LPWRRSTF: entering standby or stop with the option bytes asking for a reset.
    LowPower,
    /// SFTRSTF: SCB AIRCR SYSRESETREQ (a debugger, or a software reset).
    Software,
    /// PORRSTF: power on.
    PowerOn,
    /// BORRSTF without PORRSTF: the supply dipped below the brown-out threshold.
    Brownout,
    /// PINRSTF alone: the NRST pin (reset button, a debugger's hardware reset).
    Pin,
    /// No flag (the flags were cleared, or an emulator without an RCC model, which reads 0).
    Unknown,
}

impl ResetCause {
    /// RCC_CSR flag bits.
    const LPWRRSTF: u32 = 1 << 31;
    const WWDGRSTF: u32 = 1 << 30;
    const IWDGRSTF: u32 = 1 << 29;
    const SFTRSTF: u32 = 1 << 28;
    const PORRSTF: u32 = 1 << 27;
    const PINRSTF: u32 = 1 << 26;
    const BORRSTF: u32 = 1 << 25;

    /// The cause from RCC_CSR as read at boot (before RMVF clears the flags).
    pub const fn from_rcc_csr(csr: u32) -> Self {
        if csr & Self::IWDGRSTF != 0 {
            Self::IndependentWatchdog
        } else if csr & Self::WWDGRSTF != 0 {
            Self::WindowWatchdog
        } else if csr & Self::LPWRRSTF != 0 {
            Self::LowPower
        } else if csr & Self::SFTRSTF != 0 {
            Self::Software
        } else if csr & Self::PORRSTF != 0 {
            Self::PowerOn
        } else if csr & Self::BORRSTF != 0 {
            Self::Brownout
        } else if csr & Self::PINRSTF != 0 {
            Self::Pin
        } else {
            Self::Unknown
        }
    }

    /// A short name for the log.
    pub const fn name(self) -> &'static str {
        match self {
            Self::IndependentWatchdog => "watchdog (IWDG)",
            Self::WindowWatchdog => "window watchdog",
            Self::LowPower => "low power",
            Self::Software => "software",
            Self::PowerOn => "power-on",
            Self::Brownout => "brown-out",
            Self::Pin => "NRST pin",
            Self::Unknown => "unknown (no flag)",
        }
    }
}

#[cfg(test)]
#[path = "failover_tests.rs"]
mod tests;
