//! Tests of the servo hand-off: a simulated board — the servo compare registers, the main loop at
//! 1 kHz (`Mcu::servo_outputs`, then the write), the 1 kHz failover interrupt, the pilot's receiver
//! and the navigation board's commands — in which the main loop can be made to stall.

extern crate std;
use std::boxed::Box;
use std::vec::Vec;

use heli_protocol::{CommandFrame, Mode, SensorFrame};
use heli_sensors::gx1::Gx1Message0C;

use super::*;
use crate::handoff::Producer;
use crate::mcu::{Mcu, IMU_BUF};

const PILOT: [u16; 5] = [1100, 1200, 1300, 1400, 1450];
const COMMAND: [u16; 5] = [1700, 1750, 1800, 1850, 1900];
/// The main loop's servo update and the failover interrupt both run every millisecond.
const TICK_US: u32 = 1_000;
const IMU_PERIOD_US: u32 = 13_333;
const RC_FRAME_US: u32 = 20_000;
/// The navigation board's answer time.
const ANSWER_US: u32 = 3_000;

fn publish<const N: usize>(p: &mut Producer<'static, N>, bytes: &[u8], t_us: u32) {
    for (k, b) in bytes.iter().enumerate() {
        p.write(k, *b);
    }
    p.publish(bytes.len(), t_us);
}

/// The board around the core.
struct Board {
    ch: &'static Channels,
    imu: Producer<'static, IMU_BUF>,
    pwm: Vec<Producer<'static, 2>>,
    mcu: Mcu,
    failover: Failover,
    /// With `false`, the board as it was before finding 7: no failover interrupt.
    failover_wired: bool,
    /// What the timers output (the compare registers), µs; 0 = no pulse.
    servos: [u16; 5],
    /// The main loop runs at or after this time only (a stall until then); `u32::MAX`: never again.
    main_loop_stalled_until: u32,
    pilot_on: bool,
    ticks: u16,
    /// Command bytes on their way to (or waiting in the queue of) the MCU, with their arrival time.
    link: Vec<(u32, Vec<u8>)>,
    /// With `false`, the main loop feeds the bytes queued during a stall to the core (the board before
    /// `Failover::input_is_stale`).
    drop_after_stall: bool,
    now: u32,
}

impl Board {
    fn new() -> Self {
        let ch: &'static Channels = Box::leak(Box::new(Channels::new()));
        let config = Config::default();
        Self {
            ch,
            imu: ch.imu.producer().expect("imu"),
            pwm: ch.pwm.iter().map(|b| b.producer().expect("pwm")).collect(),
            mcu: Mcu::new(config),
            failover: Failover::new(&config, TICK_US),
            failover_wired: true,
            servos: [0; 5],
            main_loop_stalled_until: 0,
            pilot_on: true,
            ticks: 0,
            link: Vec::new(),
            drop_after_stall: true,
            now: 0,
        }
    }

    fn main_loop_runs(&self) -> bool {
        self.main_loop_stalled_until != u32::MAX && self.now >= self.main_loop_stalled_until
    }

    /// The world up to `until`, in 1 ms steps: the pilot's pulses (mode switch at 1900 µs: autonomous
    /// allowed), an IMU message every 13.3 ms, the main loop and the failover interrupt every
    /// millisecond; with `commands`, the navigation board answers each frame 3 ms after it was sent.
    fn run_until(&mut self, until: u32, commands: bool) {
        while self.now < until {
            self.now += TICK_US;
            let t = self.now;
            if self.pilot_on && t.is_multiple_of(RC_FRAME_US) {
                for (k, w) in PILOT.iter().chain([1900].iter()).enumerate() {
                    publish(&mut self.pwm[k], &w.to_le_bytes(), t - 1_500);
                }
            }
            if t % IMU_PERIOD_US < TICK_US {
                self.ticks = self.ticks.wrapping_add(2);
                let m = Gx1Message0C {
                    timer_ticks: self.ticks,
                    ..Default::default()
                };
                publish(&mut self.imu, &m.encode(), t);
            }
            if self.main_loop_runs() {
                // The board's main loop: the queued command bytes first (dropped after a stall:
                // their age is unknown), then the core's service, then the servo write.
                let stale = self.drop_after_stall && self.failover.input_is_stale();
                let (arrived, later): (Vec<_>, Vec<_>) =
                    self.link.drain(..).partition(|(at, _)| *at <= t);
                self.link = later;
                for (_, bytes) in arrived {
                    if !stale {
                        self.mcu.on_link_bytes(&bytes, t);
                    }
                }
                if let Some(bytes) = self.mcu.service(self.ch, t) {
                    let f = SensorFrame::decode(&bytes).expect("the MCU's frames decode");
                    if commands {
                        let cmd = CommandFrame {
                            seq: f.seq,
                            frame_time_us: f.imu_mcu_time_us,
                            mode: Mode::Autonomous,
                            servo_us: COMMAND,
                        };
                        self.link.push((t + ANSWER_US, cmd.encode().to_vec()));
                    }
                }
                let out = self.mcu.servo_outputs(self.ch, t);
                self.servos = out.widths_us;
                self.failover.main_loop_wrote(t);
            }
            if self.failover_wired {
                if let Some(w) = self.failover.on_tick(self.ch, t) {
                    self.servos = w;
                }
            }
        }
    }

    /// Runs to `until` and returns the first time at which the servos output `widths` (or `None`).
    fn first_time_servos_are(
        &mut self,
        widths: [u16; 5],
        until: u32,
        commands: bool,
    ) -> Option<u32> {
        while self.now < until {
            self.run_until(self.now + TICK_US, commands);
            if self.servos == widths {
                return Some(self.now);
            }
        }
        None
    }
}

#[test]
fn a_stalled_main_loop_hands_the_servos_to_the_pilot_within_the_failsafe_time() {
    for wired in [true, false] {
        let mut b = Board::new();
        b.failover_wired = wired;
        b.run_until(500_000, true);
        assert_eq!(b.servos, COMMAND, "autonomous flight before the stall");
        assert_eq!(b.failover.owner(), ServoOwner::MainLoop);
        // The main loop hangs right after its write at 500 ms; the commands keep coming but no one
        // reads them.
        let stall_at = b.now;
        b.main_loop_stalled_until = u32::MAX;
        let handed = b.first_time_servos_are(PILOT, stall_at + 1_000_000, true);
        if !wired {
            // The old board: the timers keep the last command's widths for as long as it hangs.
            assert_eq!(
                handed, None,
                "without the failover the servos hold the command"
            );
            assert_eq!(b.servos, COMMAND);
            continue;
        }
        let handed = handed.expect("the pilot gets the servos back") - stall_at;
        assert!(
            handed > 40_000 && handed <= 40_000 + TICK_US,
            "handed over {handed} µs after the main loop's last write (failsafe time 40 ms + one tick)"
        );
        assert_eq!(b.failover.owner(), ServoOwner::Stalled);
        assert_eq!(b.failover.takeovers(), 1);
        // The pilot keeps flying them: his new inputs go through the interrupt level.
        let t = b.now + 1;
        for (k, w) in [1500u16, 1510, 1520, 1530, 1540].iter().enumerate() {
            publish(&mut b.pwm[k], &w.to_le_bytes(), t);
        }
        b.pilot_on = false;
        b.run_until(b.now + TICK_US, true);
        assert_eq!(b.servos, [1500, 1510, 1520, 1530, 1540]);
        b.run_until(b.now + 200_000, true);
        assert_eq!(b.failover.takeovers(), 1, "one stall, one takeover");
    }
}

#[test]
fn from_reset_the_servos_are_in_pass_through_before_the_main_loop_runs() {
    let mut b = Board::new();
    b.main_loop_stalled_until = u32::MAX; // the main loop has not started yet (init, or hung at once)
    b.pilot_on = false;
    b.run_until(TICK_US, false);
    assert_eq!(b.failover.owner(), ServoOwner::Boot);
    assert_eq!(
        b.servos, [0; 5],
        "no pilot pulse captured yet: neutral (no pulse)"
    );
    b.pilot_on = true;
    let first = b
        .first_time_servos_are(PILOT, 100_000, false)
        .expect("pass-through");
    assert_eq!(
        first, RC_FRAME_US,
        "the tick that follows the first captured pulses"
    );
    assert_eq!(b.failover.takeovers(), 0, "the boot is not a takeover");
    // The main loop starts: it owns the servos, and with no commands it passes the pilot through.
    b.main_loop_stalled_until = 0;
    b.run_until(b.now + TICK_US, false);
    assert_eq!(b.failover.owner(), ServoOwner::MainLoop);
    assert_eq!(b.servos, PILOT);
    assert_eq!(b.mcu.mode(), Mode::Failsafe);
}

#[test]
fn the_main_loop_takes_the_servos_back_and_its_own_failsafe_applies() {
    let mut b = Board::new();
    b.run_until(300_000, true);
    assert_eq!(b.servos, COMMAND);
    b.main_loop_stalled_until = b.now + 100_000; // a 100 ms stall, then it runs again
    b.run_until(b.now + 60_000, true);
    assert_eq!(
        b.servos, PILOT,
        "the interrupt level flies the pilot's widths"
    );
    b.run_until(b.now + 40_000 + TICK_US, false);
    // The main loop is back, but no command was accepted for 40 ms: its own failsafe passes the
    // pilot through; it owns the servos again.
    assert_eq!(b.failover.owner(), ServoOwner::MainLoop);
    assert_eq!(b.mcu.mode(), Mode::Failsafe);
    assert_eq!(b.servos, PILOT);
    assert!(
        (100_000..=101_000).contains(&b.failover.longest_gap_us()),
        "the stall is the longest gap: {} µs",
        b.failover.longest_gap_us()
    );
    // Fresh commands fly again.
    b.run_until(b.now + 50_000, true);
    assert_eq!(b.servos, COMMAND);
    assert_eq!(b.failover.takeovers(), 1);
}

#[test]
fn a_slow_main_loop_under_the_limit_keeps_the_servos() {
    let mut b = Board::new();
    b.run_until(200_000, true);
    for _ in 0..5 {
        b.main_loop_stalled_until = b.now + 39_000; // 39 ms without a write, below the 40 ms limit
        b.run_until(b.now + 40_000, true);
        assert_eq!(b.failover.owner(), ServoOwner::MainLoop);
        assert_eq!(b.servos, COMMAND);
    }
    assert_eq!(b.failover.takeovers(), 0);
}

#[test]
fn pass_through_is_clamped_and_neutral_where_a_channel_never_had_a_pulse() {
    let ch: &'static Channels = Box::leak(Box::new(Channels::new()));
    let config = Config {
        servo_neutral_us: [0, 0, 0, 1500, 1000],
        ..Config::default()
    };
    let mut f = Failover::new(&config, TICK_US);
    let mut p: Vec<Producer<'static, 2>> =
        ch.pwm.iter().map(|b| b.producer().expect("pwm")).collect();
    publish(&mut p[0], &900u16.to_le_bytes(), 5);
    publish(&mut p[1], &2150u16.to_le_bytes(), 5);
    publish(&mut p[2], &1234u16.to_le_bytes(), 5);
    assert_eq!(f.on_tick(ch, 10), Some([1000, 2000, 1234, 1500, 1000]));
}

#[test]
fn the_stall_limit_holds_across_the_clock_wrap() {
    let ch: &'static Channels = Box::leak(Box::new(Channels::new()));
    let mut f = Failover::new(&Config::default(), TICK_US);
    let t0 = u32::MAX - 10_000;
    assert_eq!(f.on_tick(ch, t0), Some([0; 5]), "boot: pass-through");
    f.main_loop_wrote(t0);
    for k in 1..=40 {
        assert_eq!(f.on_tick(ch, t0.wrapping_add(k * TICK_US)), None);
    }
    assert_eq!(f.on_tick(ch, t0.wrapping_add(40_001)), Some([0; 5]));
    assert_eq!(f.takeovers(), 1);
    f.main_loop_wrote(t0.wrapping_add(45_000));
    assert_eq!(f.longest_gap_us(), 45_000);
    assert_eq!(f.on_tick(ch, t0.wrapping_add(46_000)), None);
}

#[test]
fn the_watchdog_period_sits_between_the_failsafe_time_and_what_a_helicopter_tolerates() {
    assert_eq!(WATCHDOG.divider(), 4);
    assert_eq!(WATCHDOG.period_us(LSI_TYP_HZ), 100_000);
    assert_eq!(WATCHDOG.period_us(LSI_MAX_HZ), 68_085);
    assert_eq!(WATCHDOG.period_us(LSI_MIN_HZ), 188_235);
    let failsafe = Config::default().command_timeout_us;
    // Even at the fastest LSI the interrupt-level hand-off (40 ms + 1 ms tick) acts before the reset.
    assert!(WATCHDOG.period_us(LSI_MAX_HZ) > failsafe + TICK_US + 20_000);
    // Even at the slowest, a dead MCU is back in pass-through within 0.2 s (+ its boot).
    assert!(WATCHDOG.period_us(LSI_MIN_HZ) < 200_000);
    // The register ranges: the largest setting is 32.8 s at 32 kHz.
    let max = WatchdogSetting {
        pr: 9,
        reload: 0xFFFF,
    };
    assert_eq!(max.divider(), 256);
    assert_eq!(max.period_us(LSI_TYP_HZ), 32_768_000);
    assert_eq!(WATCHDOG.period_us(0), 3_200_000_000);
}

#[test]
fn the_reset_cause_prefers_the_most_specific_flag() {
    use ResetCause::*;
    // A watchdog reset pulls NRST too (PINRSTF): it is still a watchdog reset.
    assert_eq!(
        ResetCause::from_rcc_csr((1 << 29) | (1 << 26)),
        IndependentWatchdog
    );
    // Power-on sets PORRSTF, BORRSTF and PINRSTF.
    assert_eq!(
        ResetCause::from_rcc_csr((1 << 27) | (1 << 25) | (1 << 26)),
        PowerOn
    );
    assert_eq!(ResetCause::from_rcc_csr((1 << 25) | (1 << 26)), Brownout);
    assert_eq!(ResetCause::from_rcc_csr(1 << 26), Pin);
    assert_eq!(ResetCause::from_rcc_csr((1 << 28) | (1 << 26)), Software);
    assert_eq!(ResetCause::from_rcc_csr(1 << 30), WindowWatchdog);
    assert_eq!(ResetCause::from_rcc_csr(1 << 31), LowPower);
    assert_eq!(ResetCause::from_rcc_csr(0x0E00_0000 | 0x03), PowerOn);
    assert_eq!(
        ResetCause::from_rcc_csr(0x0000_0003),
        Unknown,
        "LSI bits only"
    );
    assert_eq!(IndependentWatchdog.name(), "watchdog (IWDG)");
}

#[test]
fn after_a_stall_only_a_command_answering_a_new_frame_flies_again() {
    for drop in [true, false] {
        let mut b = Board::new();
        b.drop_after_stall = drop;
        b.run_until(300_000, true);
        assert_eq!(b.servos, COMMAND);
        // A frame goes out, the main loop hangs 1 ms later; the board's answer to that frame
        // arrives during the 100 ms stall and waits in the queue.
        while b.link.is_empty() {
            b.run_until(b.now + TICK_US, true);
        }
        b.main_loop_stalled_until = b.now + 100_000;
        b.run_until(b.now + 99_000, true);
        assert_eq!(b.servos, PILOT);
        assert!(!b.link.is_empty(), "an answer waits for the main loop");
        b.run_until(b.now + TICK_US, true); // the main loop runs again
        if drop {
            assert_eq!(
                b.servos, PILOT,
                "the answer queued during the stall is of unknown age: dropped"
            );
            let back = b
                .first_time_servos_are(COMMAND, b.now + 100_000, true)
                .expect("a fresh command flies again");
            assert!(back - b.main_loop_stalled_until <= IMU_PERIOD_US + ANSWER_US + TICK_US);
        } else {
            // Without the drop, the queued answer still answers the last frame sent (the sequence
            // did not move during the stall), which the 8-bit sequence check took as new, 100 ms
            // late; the freshness check by the frame's time (the echoed `frame_time_us`, 40 ms)
            // refuses it on its own: each defence suffices.
            assert_eq!(
                b.servos, PILOT,
                "a 100 ms old command is refused by its frame's time"
            );
        }
    }
}

#[test]
fn a_frozen_mcu_is_not_a_stalled_main_loop() {
    let ch: &'static Channels = Box::leak(Box::new(Channels::new()));
    let mut f = Failover::new(&Config::default(), TICK_US);
    let mut t = 0;
    while t < 100_000 {
        t += TICK_US;
        f.main_loop_wrote(t);
        assert_eq!(f.on_tick(ch, t), None);
    }
    // Nothing ran for 45 ms (a debugger halt, a storm at priority 4, a host stall or a semihosting
    // call of the emulator): the interrupt level did not watch the main loop, so it is not stalled.
    t += 45_000;
    assert_eq!(
        f.on_tick(ch, t),
        None,
        "the interrupt level stood still too"
    );
    t += TICK_US;
    f.main_loop_wrote(t);
    assert_eq!(f.on_tick(ch, t), None);
    // A 20 ms freeze inside a silence of the main loop: the silence was watched by enough ticks
    // (12 so far, one at the write itself), so the hand-off comes after 40 ms as usual.
    for _ in 0..10 {
        t += TICK_US;
        assert_eq!(f.on_tick(ch, t), None);
    }
    t += 20_000;
    assert_eq!(f.on_tick(ch, t), None);
    for _ in 0..10 {
        t += TICK_US;
        assert_eq!(f.on_tick(ch, t), None, "40 ms not yet over");
    }
    t += TICK_US;
    assert_eq!(f.on_tick(ch, t), Some([0; 5]), "41 ms");
    assert_eq!(f.takeovers(), 1);
    // A freeze longer than the limit right after a write: the time is over, but only two ticks
    // watched; the main loop gets 9 more to write.
    t += TICK_US;
    f.main_loop_wrote(t);
    assert_eq!(f.on_tick(ch, t), None);
    t += 45_000;
    assert_eq!(f.on_tick(ch, t), None);
    for _ in 0..8 {
        t += TICK_US;
        assert_eq!(
            f.on_tick(ch, t),
            None,
            "fewer than 11 ticks watched the silence"
        );
    }
    t += TICK_US;
    assert_eq!(f.on_tick(ch, t), Some([0; 5]), "the 11th tick");
    assert_eq!(f.takeovers(), 2);
}
