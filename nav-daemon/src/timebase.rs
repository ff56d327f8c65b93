//! The time axis of the estimator: the IMU's TimerTicks, made continuous and precise.
//!
//! The paper takes the IMU as the reference clock (§3.1): every frame carries the IMU message with its
//! 16-bit TimerTicks, and the MCU's µs time of that message beside it. TimerTicks alone are not enough
//! for the filter: a tick is 6.5536 ms — half an IMU period — so raw tick times would make the
//! prediction step alternate between 6.6 and 19.7 ms; and the counter wraps every 429.5 s.
//!
//! So the time base fits the straight line *IMU time = α + β · MCU time* through every IMU message by
//! least squares with exponential forgetting (time constant [`TimeBase::WINDOW`] messages). Its slope β
//! is the MCU crystal's rate against the IMU's. The time of each IMU message is then the previous one
//! plus β times the MCU clock's step (µs-precise, so the prediction's Ts is smooth), pulled gently
//! towards the fitted line (gain 1/k, at least 1/[`TimeBase::TRACK`]) so that it stays locked to the
//! ticks without jumping. The MCU clock also tells how many times TimerTicks wrapped across a gap.
//!
//! Every time the estimator uses is `imu_time(mcu_us)`: the IMU message's own time, plus β times the
//! MCU-clock offset of the sensor from the frame.
//!
//! **Clock jumps.** Between two IMU messages both clocks say how long passed: the MCU clock exactly
//! (modulo its 71.6 min wrap), TimerTicks to the tick modulo 429.5 s. On a healthy link they agree
//! to a few ticks ([`TimeBase::JUMP_TOLERANCE_TICKS`] plus the crystals' drift), and the MCU clock never
//! steps by half its range or more (that is the clock going back). When they disagree one
//! clock jumped: the MCU rebooted (its clock restarts at 0), a glitch moved it back or forward, or the
//! IMU restarted its counter. One message cannot say which, so the time base takes the *least*
//! elapsed time either clock allows, re-anchors both clocks there, and counts a jump
//! ([`TimeBase::jumps`]). A jump is therefore never read as elapsed time: an MCU clock that goes
//! back 1 s (a u32 wrap read naively: 4295 s forward) moves the time axis by one IMU period.
//! Note that 2³² µs is exactly ten TimerTicks wraps, so an MCU jump of a whole multiple of 429.5 s
//! is the one jump no comparison of the two clocks can see.

/// A continuous, smoothed IMU clock.
#[derive(Debug, Clone)]
pub struct TimeBase {
    tick_s: f64,
    /// Last IMU message: raw ticks and MCU time.
    last: Option<(u16, u32)>,
    /// Unwrapped totals since the first message.
    ticks_total: u64,
    mcu_total_us: u64,
    /// IMU time of the last message, s since the first, and the number of messages.
    t_last_s: f64,
    count: u64,
    /// Least-squares state, in seconds since the first message: sums with forgetting.
    fit: Fit,
    /// Messages whose two clocks disagreed (see the module's *Clock jumps*).
    jumps: u64,
}

/// Weight of the slope's prior (β = 1), as a spread of MCU times, s².
const PRIOR_S2: f64 = 4.0;

#[derive(Debug, Clone, Copy, Default)]
struct Fit {
    w: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
}

impl Fit {
    fn add(&mut self, x: f64, y: f64, forget: f64) {
        self.w = self.w * forget + 1.0;
        self.sx = self.sx * forget + x;
        self.sy = self.sy * forget + y;
        self.sxx = self.sxx * forget + x * x;
        self.sxy = self.sxy * forget + x * y;
    }

    /// (α, β) of y = α + β x. The slope is pulled towards 1 by a prior worth [`PRIOR_S2`] s² of
    /// spread: with a few seconds of points the tick quantisation would make the slope wander by
    /// thousands of ppm, while crystals are within ±100 ppm of each other; the prior fades as the
    /// points spread, without a jump.
    fn line(&self) -> (f64, f64) {
        if self.w <= 0.0 {
            return (0.0, 1.0);
        }
        let (mx, my) = (self.sx / self.w, self.sy / self.w);
        let var = self.sxx / self.w - mx * mx;
        let cov = self.sxy / self.w - mx * my;
        let beta = (cov + PRIOR_S2) / (var + PRIOR_S2);
        (my - beta * mx, beta)
    }
}

/// The IMU time of one message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuTime {
    /// Smoothed IMU time, s since the first message.
    pub t_s: f64,
    /// The raw (quantised) tick time, s since the first message.
    pub raw_tick_s: f64,
    /// Number of TimerTicks wraps crossed so far.
    pub wraps: u64,
}

impl TimeBase {
    /// Forgetting time constant, in IMU messages (40 s at 75 Hz).
    pub const WINDOW: f64 = 3000.0;
    /// Slowest pull towards the fitted line, in messages (13 s at 75 Hz).
    pub const TRACK: u64 = 1000;

    /// A time base for an IMU whose tick lasts `tick_s` seconds (6.5536 ms by default).
    pub fn new(tick_s: f64) -> Self {
        Self {
            tick_s,
            last: None,
            ticks_total: 0,
            mcu_total_us: 0,
            t_last_s: 0.0,
            count: 0,
            fit: Fit::default(),
            jumps: 0,
        }
    }

    /// How far the two clocks may disagree between consecutive IMU messages before it is a jump:
    /// the tick's quantisation at both ends plus the first-byte stamp's jitter, in ticks.
    pub const JUMP_TOLERANCE_TICKS: f64 = 3.0;
    /// …plus the crystals' rate difference over the interval (both within ±100 ppm of nominal).
    pub const JUMP_TOLERANCE_RATE: f64 = 300e-6;

    /// IMU messages at which the MCU clock and TimerTicks disagreed (a jump, re-anchored).
    pub fn jumps(&self) -> u64 {
        self.jumps
    }

    /// MCU clock rate against the IMU's: IMU seconds per MCU second.
    pub fn rate(&self) -> f64 {
        self.fit.line().1
    }

    /// Feeds one valid IMU message's TimerTicks and MCU µs time; returns its IMU time.
    pub fn on_imu(&mut self, ticks: u16, mcu_us: u32) -> ImuTime {
        let mut step_us = 0;
        if let Some((last_ticks, last_mcu)) = self.last {
            let mcu_delta_us = u64::from(mcu_us.wrapping_sub(last_mcu));
            // The MCU clock (wraps after 71 min) says how much time passed; TimerTicks say it to the
            // tick modulo 65536 ticks. Take the number of wraps that makes them agree.
            let expected_ticks = mcu_delta_us as f64 * 1e-6 / self.tick_s;
            let delta16 = f64::from(ticks.wrapping_sub(last_ticks));
            let wraps = ((expected_ticks - delta16) / 65536.0).round().max(0.0);
            let tick_delta = delta16 + 65536.0 * wraps;
            let tolerance = Self::JUMP_TOLERANCE_TICKS + Self::JUMP_TOLERANCE_RATE * expected_ticks;
            // A step of half the MCU clock's range or more is the clock going back (or a silence
            // of 35.8 min, which the filter could not bridge anyway).
            let backwards = mcu_delta_us >= 1 << 31;
            if !backwards && (expected_ticks - tick_delta).abs() <= tolerance {
                self.ticks_total += tick_delta as u64;
                step_us = mcu_delta_us;
            } else {
                // A jump: the least elapsed time either clock allows (TimerTicks without a wrap, or
                // the MCU clock), on both clocks.
                self.jumps += 1;
                let ticks_us = (delta16 * self.tick_s * 1e6 / self.rate()).round() as u64;
                step_us = ticks_us.min(mcu_delta_us);
                self.ticks_total +=
                    (step_us as f64 * 1e-6 * self.rate() / self.tick_s).round() as u64;
            }
            self.mcu_total_us += step_us;
        }
        self.last = Some((ticks, mcu_us));
        let x = self.mcu_total_us as f64 * 1e-6;
        let y = self.ticks_total as f64 * self.tick_s;
        // The tick counts whole ticks, so the tick time lags the true time by half a tick on average.
        self.fit
            .add(x, y + 0.5 * self.tick_s, 1.0 - 1.0 / Self::WINDOW);
        let (alpha, beta) = self.fit.line();
        self.count += 1;
        let predicted = self.t_last_s + beta * step_us as f64 * 1e-6;
        let gain = 1.0 / self.count.min(Self::TRACK) as f64;
        self.t_last_s = predicted + gain * (alpha + beta * x - predicted);
        ImuTime {
            t_s: self.t_last_s,
            raw_tick_s: y,
            wraps: self.ticks_total / 65536,
        }
    }

    /// IMU time of an MCU clock reading close to the last IMU message (within ±35 min).
    pub fn imu_time(&self, mcu_us: u32) -> f64 {
        let Some((_, last_mcu)) = self.last else {
            return 0.0;
        };
        let since_last_us = mcu_us.wrapping_sub(last_mcu) as i32;
        self.t_last_s + self.rate() * f64::from(since_last_us) * 1e-6
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TICK_S: f64 = 0.0065536;

    /// IMU messages at 75 Hz; the MCU crystal off by `ppm`; the IMU clock is true time.
    fn feed(tb: &mut TimeBase, seconds: f64, ppm: f64, mcu_start_us: u32) -> Vec<(f64, ImuTime)> {
        let mut out = Vec::new();
        let n = (seconds * 75.0) as u64;
        for k in 0..n {
            let t = k as f64 / 75.0;
            let ticks = ((t / TICK_S).floor() as u64 & 0xFFFF) as u16;
            let mcu = mcu_start_us.wrapping_add((t * 1e6 * (1.0 + ppm * 1e-6)) as u64 as u32);
            out.push((t, tb.on_imu(ticks, mcu)));
        }
        out
    }

    #[test]
    fn smoothed_time_tracks_the_imu_clock_far_inside_a_tick() {
        let mut tb = TimeBase::new(TICK_S);
        let out = feed(&mut tb, 120.0, 43.0, 123_456);
        let worst = |from: f64| {
            out.iter()
                .filter(|(t, _)| *t > from)
                .map(|(t, it)| (it.t_s - t).abs())
                .fold(0.0, f64::max)
        };
        let steps = |from: f64| {
            out.windows(2)
                .filter(|w| w[0].0 > from)
                .map(|w| ((w[1].1.t_s - w[0].1.t_s) - 1.0 / 75.0).abs())
                .fold(0.0, f64::max)
        };
        println!(
            "time base: worst |error| after 5 s {:.1} µs, after 30 s {:.1} µs; worst step error after 5 s {:.2} µs, after 30 s {:.2} µs",
            worst(5.0) * 1e6, worst(30.0) * 1e6, steps(5.0) * 1e6, steps(30.0) * 1e6
        );
        // A tick is 6554 µs: the line is good to a small fraction of it, and its steps (the
        // prediction's Ts) to a few µs.
        assert!(
            worst(30.0) < 200e-6,
            "worst error after 30 s: {:e} s",
            worst(30.0)
        );
        assert!(
            steps(30.0) < 5e-6,
            "worst step error after 30 s: {:e} s",
            steps(30.0)
        );
        assert!(
            ((tb.rate() - 1.0) / 1e-6 + 43.0).abs() < 2.0,
            "rate {:e}",
            tb.rate() - 1.0
        );
        // The raw ticks are up to a whole tick late; the smoothed time is not.
        let raw_worst = out
            .iter()
            .map(|(t, it)| (it.raw_tick_s - t).abs())
            .fold(0.0, f64::max);
        assert!(raw_worst > 0.006);
    }

    #[test]
    fn ticks_wrap_after_429_s_without_a_jump() {
        let mut tb = TimeBase::new(TICK_S);
        let out = feed(&mut tb, 500.0, -20.0, u32::MAX - 1_000_000);
        let (t, last) = out.last().copied().expect("messages");
        assert_eq!(last.wraps, 1);
        assert!((last.t_s - t).abs() < 50e-6);
        for w in out.windows(2) {
            let error = (w[1].1.t_s - w[0].1.t_s - 1.0 / 75.0).abs();
            // While the line settles (first seconds) a step may be off by tens of µs; then by ~1 µs.
            let bound = if w[0].0 < 5.0 { 100e-6 } else { 5e-6 };
            assert!(error < bound, "step off by {error:e} s at {} s", w[0].0);
        }
    }

    /// Feeds `seconds` of messages at 75 Hz from IMU time `t0_s`, the MCU clock reading
    /// `mcu_at(t)` at IMU time `t`.
    fn feed_from(
        tb: &mut TimeBase,
        t0_s: f64,
        seconds: f64,
        mcu_at: impl Fn(f64) -> u32,
    ) -> Vec<(f64, ImuTime)> {
        let n = (seconds * 75.0) as u64;
        (0..n)
            .map(|k| {
                let t = t0_s + k as f64 / 75.0;
                let ticks = ((t / TICK_S).floor() as u64 & 0xFFFF) as u16;
                (t, tb.on_imu(ticks, mcu_at(t)))
            })
            .collect()
    }

    /// Issue 12, finding 6: the MCU clock going back 1 s, forward 1 s, or restarting at 0 (a reboot)
    /// moved the time axis by ~4295 s (a u32 wrap read as elapsed time) or 1 s. Each is now one jump,
    /// and the time axis stays on the IMU's clock within the fit's precision.
    #[test]
    fn mcu_clock_jumps_are_re_anchored_not_read_as_time() {
        let jumps: [(&str, i64); 4] = [
            ("back 1 s", -1_000_000),
            ("forward 1 s", 1_000_000),
            ("back 10 min", -600_000_000),
            ("reboot", i64::MIN),
        ];
        for (name, jump_us) in jumps {
            let mut tb = TimeBase::new(TICK_S);
            let base = 3_000_000_000u32;
            feed_from(&mut tb, 0.0, 60.0, |t| base.wrapping_add((t * 1e6) as u32));
            let mcu_after = |t: f64| -> u32 {
                let us = (t * 1e6) as i64;
                if jump_us == i64::MIN {
                    // Rebooted at t = 60 s: the clock restarts at 0 (plus its boot time, 5 ms).
                    (us - 60_000_000 + 5_000) as u32
                } else {
                    (i64::from(base) + us + jump_us) as u32
                }
            };
            let out = feed_from(&mut tb, 60.0, 30.0, mcu_after);
            assert_eq!(tb.jumps(), 1, "{name}: one jump counted");
            for (t, it) in &out {
                assert!(
                    (it.t_s - t).abs() < 1e-3,
                    "{name}: IMU time {} s at true {t} s",
                    it.t_s
                );
            }
            // Sensor offsets from the new MCU clock keep working.
            let (t, _) = out[out.len() - 1];
            let probe = tb.imu_time(mcu_after(t).wrapping_sub(20_000));
            assert!((probe - (t - 0.02)).abs() < 1e-3, "{name}: {probe} vs {t}");
        }
    }

    #[test]
    fn steady_clocks_never_count_a_jump() {
        let mut tb = TimeBase::new(TICK_S);
        feed(&mut tb, 600.0, 95.0, u32::MAX - 5_000_000);
        feed_from(&mut tb, 600.0, 1.0, |t| {
            (u32::MAX - 5_000_000).wrapping_add((t * 1e6 * (1.0 + 95e-6)) as u32)
        });
        assert_eq!(tb.jumps(), 0);
    }

    #[test]
    fn a_long_silence_is_bridged_by_the_mcu_clock() {
        let mut tb = TimeBase::new(TICK_S);
        feed(&mut tb, 10.0, 0.0, 0);
        // 600 s of IMU silence (more than one TimerTicks wrap), then messages again.
        let t = 610.0;
        let ticks = ((t / TICK_S).floor() as u64 & 0xFFFF) as u16;
        let it = tb.on_imu(ticks, (t * 1e6) as u32);
        assert!((it.t_s - t).abs() < 1e-3, "{} vs {t}", it.t_s);
        assert_eq!(it.wraps, 1);
        assert_eq!(tb.jumps(), 0, "a silence both clocks measured is no jump");
    }
}
