//! From a sensor frame to the filter's inputs: SI units, and every measurement's time on the IMU
//! clock.
//!
//! Time of a measurement = IMU time of the frame's IMU message (TimerTicks made continuous and smooth
//! by [`TimeBase`]) + the sensor's offset from the frame (MCU clock, scaled to IMU seconds) − the
//! sensor's pure delay (§3.1.2: internal filtering and conversion inside the sensor; configuration).
//! Only samples flagged *fresh* become measurements (a repeat would be fused twice), and only *valid*
//! ones (a stale sample is not news).
//!
//! Converting a frame allocates nothing: its aids are a fixed-capacity [`FrameAids`].

use heli_ekf::filter::{Aid, TimedAid};
use heli_ekf::process::ImuSample;
use heli_ekf::site::GpsTime;
use heli_protocol::{Fresh, Mode, MuxId, SensorFrame, Status};
use heli_sensors::gx1::{GainScales, Gx1Message0C, TickPeriod};
use heli_sensors::hmr2300::counts_to_tesla;
use heli_sensors::ms5534::{self, Calibration};
use heli_sensors::ubx::flags;
use nalgebra::Vector3;

use crate::timebase::TimeBase;

pub use heli_config::{MagCalibration, SensorDelays};

/// Settings of the measurement layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasureConfig {
    /// IMU gain scales used until (or unless) the MCU reports the unit's own.
    pub gains: GainScales,
    /// The IMU's tick period.
    pub tick_period: TickPeriod,
    /// Pure delays.
    pub delays: SensorDelays,
    /// Reference pressure of the barometric altitude, Pa (standard atmosphere).
    pub baro_reference_pa: f64,
    /// Landing-switch bits that mean "on the ground" when any is closed.
    pub ground_switch_mask: u8,
    /// The magnetometer's calibration, applied to every sample.
    pub mag_calibration: MagCalibration,
}

impl Default for MeasureConfig {
    fn default() -> Self {
        Self {
            gains: GainScales::default(),
            tick_period: TickPeriod::DEFAULT,
            delays: SensorDelays::default(),
            baro_reference_pa: 101_325.0,
            ground_switch_mask: 0x0F,
            mag_calibration: MagCalibration::default(),
        }
    }
}

/// Aids one frame can carry: one sample per aid source (magnetometer, barometer, GPS).
pub const FRAME_AIDS: usize = 3;

/// A frame's aids, in a fixed-capacity vector (no allocation per frame); derefs to `&[TimedAid]`.
pub type FrameAids = heapless::Vec<TimedAid, FRAME_AIDS>;

/// Adds an aid; each source adds at most one per frame, so there is always room.
fn push(aids: &mut FrameAids, aid: TimedAid) {
    let room = aids.push(aid).is_ok();
    debug_assert!(room, "more than {FRAME_AIDS} aids in a frame");
}

/// What one frame gives the filter.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameInput {
    /// The frame's sequence number.
    pub seq: u8,
    /// IMU time of the frame, s since the first frame.
    pub t_s: f64,
    /// The IMU sample (absent when the MCU sent a frame on its own clock, IMU silent).
    pub imu: Option<ImuSample>,
    /// Time of the IMU sample (t_s − the IMU's pure delay).
    pub imu_t_s: f64,
    /// The other sensors' new measurements, each with its time.
    pub aids: FrameAids,
    /// Landing switches say on the ground.
    pub on_ground: bool,
    /// The pilot's captured PWM widths, µs (0 = no signal).
    pub pilot_pwm_us: [u16; 6],
    /// The MCU's mode.
    pub mode: Mode,
    /// An IMU message was lost before this frame.
    pub imu_gap: bool,
}

/// Consecutive bit-identical barometer read-outs (D1 and D2) in flight from which the measurement
/// layer counts the barometer as stuck by its raw words: 5 s at the firmware's 18 Hz pressure rate
/// (`firmware_mcu::baro`: of its 20 Hz ticks, one in ten converts D2, which therefore repeats
/// between its own 2 Hz conversions; D1 carries the test). The filter applies the same rule to the
/// read-outs' altitudes, and a sooner one where the estimate says the height changed
/// (`heli_ekf::baro_watch`): it decides what is fused.
///
/// *Why it is needed*: the MCU reads the MS5534 by commanding a conversion and clocking out the
/// result; a device that stopped converting (or a bus that returns the last latched words) yields
/// read-outs that are well-formed, in range and fresh, only frozen. No innovation gate sees them:
/// the filter's own height follows the frozen one, which is wrong by every metre climbed since it
/// froze.
///
/// *Why the read-outs are passed on*: the filter, which has the vertical motion, declares such a
/// run sooner when the helicopter climbs or descends, and takes back the frozen read-outs it
/// already fused (its history); it needs to see them for that, and to see the first different one
/// that ends the episode. This watch counts ([`MeasureStats::baro_stuck`]) what the raw words say,
/// for the health line and the reports.
pub const BARO_STUCK_SAMPLES: u32 = heli_ekf::baro_watch::BARO_STUCK_READOUTS;

/// What the measurement layer refused to pass on, and why (the daemon reports these; the MCU's own
/// counters are in the frames' multiplexed slot).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MeasureStats {
    /// Frames without a valid IMU message.
    pub imu_missing: u64,
    /// Fresh barometer read-outs dropped because the calibration words W1..W4 have not all arrived.
    pub baro_uncalibrated: u64,
    /// Fresh barometer read-outs `ms5534::measure` refused (stuck 0x0000/0xFFFF word, temperature or
    /// pressure outside the sensor's range).
    pub baro_rejected: u64,
    /// Fresh barometer read-outs of a run of [`BARO_STUCK_SAMPLES`] or more identical raw words in
    /// flight, from the one that completed it (passed on: the filter, which ran the same rule on
    /// them and a sooner one, excludes them: `heli_ekf::filter::BaroStuckStats`).
    pub baro_stuck: u64,
    /// Times the raw words were found stuck.
    pub baro_stuck_episodes: u64,
    /// IMU messages at which the MCU clock and the IMU's TimerTicks disagreed: an MCU reboot or
    /// clock jump, re-anchored (`timebase`'s *Clock jumps*), never read as elapsed time.
    pub mcu_time_jumps: u64,
}

impl core::fmt::Display for MeasureStats {
    /// The counters as the daemon's and the simulator's summaries print them.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{} frames without IMU; {} MCU clock jumps; barometer {} before calibration, {} out of range, {} stuck ({} episodes)",
            self.imu_missing,
            self.mcu_time_jumps,
            self.baro_uncalibrated,
            self.baro_rejected,
            self.baro_stuck,
            self.baro_stuck_episodes
        )
    }
}

/// Watches the barometer's raw read-outs for a frozen device ([`BARO_STUCK_SAMPLES`]).
#[derive(Debug, Clone, Copy, Default)]
struct BaroWatch {
    last: Option<(u16, u16)>,
    /// Consecutive read-outs in flight equal to `last` (0 on the ground).
    run: u32,
    stuck: bool,
}

impl BaroWatch {
    /// Takes one fresh read-out; whether its raw words are stuck. Counts a new episode in `stats`. Only
    /// read-outs in flight count: a barometer frozen before the lift-off is declared after
    /// [`BARO_STUCK_SAMPLES`] read-outs in flight, like one that froze in flight. A declared episode
    /// lasts, on the ground as well, until a different read-out arrives.
    fn watch(&mut self, words: (u16, u16), on_ground: bool, stats: &mut MeasureStats) -> bool {
        let same = self.last == Some(words);
        self.last = Some(words);
        if !same {
            self.stuck = false;
        }
        self.run = match (on_ground, same) {
            (true, _) => 0,
            (false, true) => self.run.saturating_add(1),
            (false, false) => 1,
        };
        if !self.stuck && self.run >= BARO_STUCK_SAMPLES {
            self.stuck = true;
            stats.baro_stuck_episodes += 1;
        }
        if self.stuck {
            stats.baro_stuck += 1;
        }
        self.stuck
    }
}

/// The measurement layer's state: time base and the slow data of the multiplexed slot.
pub struct Measure {
    cfg: MeasureConfig,
    timebase: TimeBase,
    gains: GainScales,
    baro_words: [Option<u16>; 4],
    calibration: Option<Calibration>,
    baro_watch: BaroWatch,
    stats: MeasureStats,
    /// The GPS week from the multiplexed slot (0 there: not known).
    gps_week: Option<u16>,
    /// The latest valid barometer read-out (the ground station's SCALED_PRESSURE).
    last_baro: Option<ms5534::Reading>,
}

impl Measure {
    /// A measurement layer with this configuration.
    pub fn new(cfg: MeasureConfig) -> Self {
        Self {
            timebase: TimeBase::new(cfg.tick_period.as_us() * 1e-6),
            gains: cfg.gains,
            baro_words: [None; 4],
            calibration: None,
            baro_watch: BaroWatch::default(),
            stats: MeasureStats::default(),
            gps_week: None,
            last_baro: None,
            cfg,
        }
    }

    /// What was refused, and why.
    pub fn stats(&self) -> MeasureStats {
        MeasureStats {
            mcu_time_jumps: self.timebase.jumps(),
            ..self.stats
        }
    }

    /// Whether the barometer's raw words are stuck now (its last [`BARO_STUCK_SAMPLES`] read-outs in
    /// flight were identical), until a different one arrives. (The filter's own verdict, sooner in
    /// a climb: `Filter::baro_stuck`.)
    pub fn baro_stuck(&self) -> bool {
        self.baro_watch.stuck
    }

    /// The latest valid barometer read-out (pressure and temperature).
    pub fn last_baro(&self) -> Option<ms5534::Reading> {
        self.last_baro
    }

    /// The time base (rate of the MCU clock against the IMU's, for reports).
    pub fn timebase(&self) -> &TimeBase {
        &self.timebase
    }

    fn take_mux(&mut self, frame: &SensorFrame) {
        let v = frame.mux.value;
        let word = |k: usize, words: &mut [Option<u16>; 4]| words[k] = Some(v);
        match frame.mux.kind() {
            Some(MuxId::BaroW1) => word(0, &mut self.baro_words),
            Some(MuxId::BaroW2) => word(1, &mut self.baro_words),
            Some(MuxId::BaroW3) => word(2, &mut self.baro_words),
            Some(MuxId::BaroW4) => word(3, &mut self.baro_words),
            Some(MuxId::ImuGyroGainScale) if v != 0 => self.gains.gyro = v,
            Some(MuxId::ImuAccelGainScale) if v != 0 => self.gains.accel = v,
            Some(MuxId::ImuMagGainScale) if v != 0 => self.gains.mag = v,
            Some(MuxId::GpsWeek) if v != 0 => self.gps_week = Some(v),
            _ => {}
        }
        if self.calibration.is_none() {
            if let [Some(a), Some(b), Some(c), Some(d)] = self.baro_words {
                self.calibration = Calibration::from_words([a, b, c, d]).ok();
            }
        }
    }

    /// Converts one frame.
    pub fn frame(&mut self, frame: &SensorFrame) -> FrameInput {
        self.take_mux(frame);
        let imu = Gx1Message0C::decode(&frame.imu_message).ok();
        let t_s = match &imu {
            Some(m) => {
                self.timebase
                    .on_imu(m.timer_ticks, frame.imu_mcu_time_us)
                    .t_s
            }
            None => {
                self.stats.imu_missing += 1;
                self.timebase.imu_time(frame.imu_mcu_time_us)
            }
        };
        let at = |offset_us: i32, delay_s: f64| {
            self.timebase
                .imu_time(frame.imu_mcu_time_us.wrapping_add(offset_us as u32))
                - delay_s
        };
        let d = self.cfg.delays;
        let on_ground = frame.switches & self.cfg.ground_switch_mask != 0;
        let mut aids = FrameAids::new();
        let new = |fresh: u8, valid: u8| frame.fresh.contains(fresh | valid);
        if new(Fresh::MAG_FRESH, Fresh::MAG_VALID) {
            let raw = Vector3::from(frame.mag.counts.map(counts_to_tesla));
            let m = self.cfg.mag_calibration.apply(raw);
            push(
                &mut aids,
                TimedAid {
                    t_s: at(frame.mag.offset_us, d.mag_s),
                    aid: Aid::Mag(m),
                },
            );
        }
        if new(Fresh::BARO_FRESH, Fresh::BARO_VALID) {
            let (d1, d2) = (frame.baro.d1, frame.baro.d2);
            let reading = match &self.calibration {
                None => {
                    self.stats.baro_uncalibrated += 1;
                    None
                }
                Some(cal) => match ms5534::measure(cal, d1, d2, &ms5534::Limits::OPERATING) {
                    Ok(reading) => Some(reading),
                    Err(_) => {
                        self.stats.baro_rejected += 1;
                        None
                    }
                },
            };
            // Only valid read-outs reach the watch, which counts; the filter decides
            // (`heli_ekf::baro_watch`).
            if reading.is_some() {
                self.last_baro = reading;
                self.baro_watch.watch((d1, d2), on_ground, &mut self.stats);
            }
            let alt = reading
                .and_then(|r| ms5534::altitude_m(r.pressure_pa(), self.cfg.baro_reference_pa));
            if let Some(alt) = alt {
                push(
                    &mut aids,
                    TimedAid {
                        t_s: at(frame.baro.offset_us, d.baro_s),
                        aid: Aid::Baro(alt),
                    },
                );
            }
        }
        if new(Fresh::GPS_FRESH, Fresh::GPS_VALID) {
            let g = &frame.gps;
            let cm = |v: [i32; 3]| {
                Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])) * 0.01
            };
            push(
                &mut aids,
                TimedAid {
                    t_s: at(g.offset_us, d.gps_s),
                    aid: Aid::Gps {
                        ecef_m: cm(g.ecef_cm),
                        ecef_vel_mps: cm(g.ecef_vel_cmps),
                        p_acc_m: f64::from(g.p_acc_cm) * 0.01,
                        s_acc_mps: f64::from(g.s_acc_cmps) * 0.01,
                        fix_ok: g.fix == 3 && g.flags & flags::GPS_FIX_OK != 0,
                        time: self
                            .gps_week
                            .filter(|_| {
                                let set = flags::WKN_SET | flags::TOW_SET;
                                g.flags & set == set
                            })
                            .map(|week| GpsTime {
                                week,
                                tow_s: f64::from(g.itow_ms) * 1e-3,
                            }),
                    },
                },
            );
        }
        let imu = imu.map(|m| {
            let si = m.to_si(&self.gains);
            ImuSample {
                f_b_mps2: Vector3::from(si.accel_mps2),
                omega_b_radps: Vector3::from(si.rate_radps),
            }
        });
        FrameInput {
            seq: frame.seq,
            t_s,
            imu,
            imu_t_s: t_s - d.imu_s,
            aids,
            on_ground,
            pilot_pwm_us: frame.pwm_us,
            mode: frame.mode,
            imu_gap: frame.status.contains(Status::IMU_GAP),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use heli_protocol::StreamDecoder;

    const SAMPLE: &[u8] = include_bytes!("../../tests/data/sample-link.bin");

    #[test]
    fn the_sample_stream_converts_with_consistent_times() {
        let mut decoder = StreamDecoder::<SensorFrame>::new();
        let mut measure = Measure::new(MeasureConfig::default());
        let inputs: Vec<FrameInput> = decoder
            .feed(SAMPLE)
            .filter_map(Result::ok)
            .map(|f| measure.frame(&f))
            .collect();
        assert_eq!(inputs.len(), 148);
        // The sample stands still on its skids: 1 g up on the accelerometer, on the ground.
        let imu = inputs[10].imu.expect("IMU");
        assert!((imu.f_b_mps2.z + 9.81).abs() < 0.05, "{}", imu.f_b_mps2);
        assert!(inputs.iter().all(|i| i.on_ground));
        // Times advance by one IMU period, also across the lost frames (two periods there).
        for w in inputs.windows(2) {
            let dt = w[1].t_s - w[0].t_s;
            let periods = (dt * 75.0).round();
            assert!(
                (1.0..=2.0).contains(&periods) && (dt - periods / 75.0).abs() < 0.004,
                "dt {dt}"
            );
        }
        // Every aid is in the past of its frame, by at most one GPS period plus its delay.
        for i in &inputs {
            for a in &i.aids {
                assert!(
                    a.t_s <= i.t_s + 1e-9 && a.t_s > i.t_s - 0.4,
                    "{} vs {}",
                    a.t_s,
                    i.t_s
                );
            }
        }
        let baro = inputs
            .iter()
            .flat_map(|i| &i.aids)
            .filter(|a| matches!(a.aid, Aid::Baro(_)))
            .count();
        let gps = inputs
            .iter()
            .flat_map(|i| &i.aids)
            .filter(|a| matches!(a.aid, Aid::Gps { .. }))
            .count();
        assert!(
            baro >= 30,
            "barometer once calibrated (after the 4 W words): {baro}"
        );
        assert!((7..=9).contains(&gps), "4 Hz over 2 s: {gps}");
        // A working barometer on the skids: nothing refused, not stuck.
        let stats = measure.stats();
        assert_eq!(
            (
                stats.baro_rejected,
                stats.baro_stuck,
                stats.baro_stuck_episodes
            ),
            (0, 0, 0)
        );
        assert!(!measure.baro_stuck());
    }

    /// Issue 12, finding 6: one valid-CRC frame whose MCU time went back 1 s moved the time axis
    /// ~4295 s forward for good. Now the frame's IMU time is one period after its predecessor's, the
    /// stream goes on as before, and the jump is counted.
    #[test]
    fn a_frame_whose_mcu_time_goes_back_keeps_the_time_axis() {
        let mut decoder = StreamDecoder::<SensorFrame>::new();
        let frames: Vec<SensorFrame> = decoder.feed(SAMPLE).filter_map(Result::ok).collect();
        let mut measure = Measure::new(MeasureConfig::default());
        let mut times = Vec::new();
        for (k, f) in frames.iter().enumerate() {
            let mut f = *f;
            // From frame 60 on, the MCU clock reads 1 s less (a glitch, or a reboot's new origin).
            if k >= 60 {
                f.imu_mcu_time_us = f.imu_mcu_time_us.wrapping_sub(1_000_000);
            }
            times.push(measure.frame(&f).t_s);
        }
        for w in times.windows(2) {
            let dt = w[1] - w[0];
            assert!(dt > 0.0 && dt < 2.5 / 75.0, "time step {dt} s");
        }
        assert_eq!(measure.stats().mcu_time_jumps, 1);
    }

    #[test]
    fn frozen_read_outs_in_flight_are_counted_stuck_and_still_passed_to_the_filter() {
        let mut decoder = StreamDecoder::<SensorFrame>::new();
        let mut measure = Measure::new(MeasureConfig::default());
        let frames: Vec<SensorFrame> = decoder.feed(SAMPLE).filter_map(Result::ok).collect();
        for f in &frames {
            measure.frame(f); // the calibration words arrive
        }
        let mut frozen = frames
            .iter()
            .rev()
            .find(|f| f.fresh.contains(Fresh::BARO_FRESH | Fresh::BARO_VALID))
            .cloned()
            .expect("a barometer read-out");
        frozen.switches = 0; // in flight
        let n = BARO_STUCK_SAMPLES + 20;
        let passed = (0..n)
            .filter(|_| {
                let input = measure.frame(&frozen);
                input.aids.iter().any(|a| matches!(a.aid, Aid::Baro(_)))
            })
            .count();
        // Every read-out reaches the filter (which decides); the raw words count as stuck from the
        // 90th on.
        assert_eq!(passed, n as usize);
        let st = measure.stats();
        assert_eq!((st.baro_stuck, st.baro_stuck_episodes), (21, 1), "{st:?}");
        assert!(measure.baro_stuck());
    }

    /// Feeds `n` read-outs to `watch`; how many it did not find stuck.
    fn feed(
        watch: &mut BaroWatch,
        stats: &mut MeasureStats,
        words: impl Fn(u32) -> (u16, u16),
        n: u32,
        on_ground: bool,
    ) -> u32 {
        (0..n)
            .map(|k| u32::from(!watch.watch(words(k), on_ground, stats)))
            .sum()
    }

    #[test]
    fn a_frozen_barometer_in_flight_is_declared_stuck_until_a_new_read_out() {
        let (mut w, mut st) = (BaroWatch::default(), MeasureStats::default());
        let frozen = |_| (30_000, 28_000);
        // The first BARO_STUCK_SAMPLES - 1 identical read-outs still pass: nothing tells them from a
        // calm sensor.
        assert_eq!(
            feed(&mut w, &mut st, frozen, BARO_STUCK_SAMPLES - 1, false),
            BARO_STUCK_SAMPLES - 1
        );
        assert!(!w.stuck);
        assert_eq!(feed(&mut w, &mut st, frozen, 50, false), 0);
        assert!(w.stuck);
        assert_eq!((st.baro_stuck, st.baro_stuck_episodes), (50, 1));
        // One different read-out ends the episode; it is fused, and so are the next ones.
        assert!(!w.watch((30_001, 28_000), false, &mut st));
        assert!(!w.stuck);
        assert_eq!(
            feed(
                &mut w,
                &mut st,
                |k| (30_000 + (k % 2) as u16, 28_000),
                500,
                false
            ),
            500
        );
        // Frozen again: a second episode.
        assert_eq!(
            feed(&mut w, &mut st, frozen, BARO_STUCK_SAMPLES + 9, false),
            BARO_STUCK_SAMPLES - 1
        );
        assert_eq!((st.baro_stuck, st.baro_stuck_episodes), (60, 2));
    }

    #[test]
    fn a_still_barometer_on_the_ground_is_not_declared_stuck_and_counts_from_the_lift_off() {
        let (mut w, mut st) = (BaroWatch::default(), MeasureStats::default());
        let frozen = |_| (30_000, 28_000);
        assert_eq!(feed(&mut w, &mut st, frozen, 1000, true), 1000);
        assert_eq!(st, MeasureStats::default());
        // Still frozen after the lift-off: declared after BARO_STUCK_SAMPLES read-outs in flight.
        assert_eq!(
            feed(&mut w, &mut st, frozen, BARO_STUCK_SAMPLES - 1, false),
            BARO_STUCK_SAMPLES - 1
        );
        assert_eq!(st.baro_stuck_episodes, 0);
        assert!(w.watch((30_000, 28_000), false, &mut st));
        assert_eq!((st.baro_stuck, st.baro_stuck_episodes), (1, 1));
        // Back on the ground, still frozen: the episode goes on (the device has not recovered).
        assert!(w.watch((30_000, 28_000), true, &mut st));
    }

    #[test]
    fn a_noisy_barometer_is_never_declared_stuck() {
        // D1 jittering over three counts (a 6 Pa noise on 9 Pa counts), D2 constant: runs of equal
        // words stay short.
        let (mut w, mut st) = (BaroWatch::default(), MeasureStats::default());
        let mut x: u32 = 12_345;
        let mut jitter = move |_: u32| {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            (30_000 + ((x >> 16) % 3) as u16, 28_000)
        };
        let admitted: u32 = (0..20_000)
            .map(|k| u32::from(!w.watch(jitter(k), false, &mut st)))
            .sum();
        assert_eq!(admitted, 20_000);
        assert_eq!(st, MeasureStats::default());
    }
}
