//! The filter: initialisation, the 75 Hz IMU-synchronous step, and the fusion of time-stamped aids
//! against the state *at their time*.
//!
//! # Delayed measurements: rewind and replay
//!
//! Every measurement carries its own time: the IMU message's time plus the sensor's offset from the
//! frame plus its configured pure delay (§3.1.2). Those are in the past — a GPS solution is typically
//! 100-300 ms old when its frame arrives. Fusing it against the current state would pull the estimate
//! towards where the helicopter *was*, a lag bias proportional to speed × latency.
//!
//! So the filter keeps a short history (configurable, 0.6 s by default) of its steps: the state and
//! covariance after each IMU update, the inputs over the interval that followed, and the aids whose
//! time falls in that interval. A late aid is inserted into the interval it belongs to, and the filter
//! replays from there: predict to the aid's time, fuse it, predict on, re-fuse the IMU and any later
//! aids in time order, up to now. The result is exactly the EKF that would have run had every
//! measurement arrived on time; the cost is a few replayed steps per GPS solution (15 at 200 ms), which
//! is far less than the 13.3 ms budget. An aid older than the history is dropped and counted.
//!
//! An aid that falls in the *newest* interval — the magnetometer's, a few ms old, in every frame —
//! needs no rewind: [`Filter::step`] files the frame's aids before it integrates that interval, so
//! the interval is integrated once, in time order (predict to the aid, fuse it, predict on to the
//! frame's time, fuse the IMU). That is the same computation, bit for bit, as filing the aid after
//! the step and replaying the interval, without the first pass (tests: a twin filter fed each
//! sample one frame late agrees exactly). An interval split by an aid is linearised once: its
//! sub-steps hold the A of the first ([`Linearisation`]), in the replay as on the way.
//!
//! # No allocation in steady state
//!
//! Once initialised, [`Filter::step`] allocates and frees nothing: the history is a ring of
//! [`Filter::history_capacity`] nodes reserved at construction (the oldest node's slot is rewritten
//! in place to make room: never grown, nothing moved), each node's aids are a fixed-capacity
//! vector of [`NODE_AIDS`], and the replay walks the history by index (no node is copied). When a
//! node's aids are full, the aid that arrives is dropped and counted as `too_old` (as an aid older
//! than the history is) — never a panic.

use heli_model::state::{self as s, State23};
use heli_model::{Controls, Parameters};
use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};

use crate::aids::{self, Source};
pub use crate::baro_watch::BaroStuckStats;
use crate::baro_watch::{BaroRun, Verdict};
use crate::geodesy::{ecef_to_geodetic, LocalNed};
pub use crate::heading::MagReference;
use crate::heading::{rotate_heading, FrameFieldMean, ALIGN_SIGMA_RAD};
use crate::notch::ImuNotches;
use crate::process::{
    self, advance, ImuInputNoise, ImuSample, Inputs, Linearisation, ProcessModel,
};
pub use crate::ratios::{RatioAid, TestRatios};
pub use crate::recovery::{AidComplaint, ReinitReason, ReinitStats};
use crate::recovery::{AidWatch, REINIT_MIN_IMU_SAMPLES};
use crate::ring::Ring;
use crate::site::{self, GpsTime, SiteError, SiteField};
use crate::update::{
    all_finite, bound_diagonal, chi2_quantile, fuse_buffered, project_unit_quaternion, Cov,
    CovPair, Outcome, Vector,
};

/// Gate probabilities the filter takes (the configuration loader's rule for `[gates]` too): from
/// 0.5 (a gate that refuses half of good data is no gate) to 1 − 10⁻⁹ (beyond it the χ² quantile
/// accepts anything).
pub const GATE_PROBABILITY: core::ops::RangeInclusive<f64> = 0.5..=0.999_999_999;
/// Notch centres the filter takes, Hz (the loader's rule for `imu.notches[i].centre_hz`).
pub const NOTCH_CENTRE_HZ: core::ops::RangeInclusive<f64> = 0.5..=1000.0;
/// Notch −3 dB bandwidths the filter takes, Hz (the loader's rule for
/// `imu.notches[i].bandwidth_hz`), and below half the IMU rate.
pub const NOTCH_BANDWIDTH_HZ: core::ops::RangeInclusive<f64> = 0.1..=1000.0;

/// Why [`Filter::retune`] refused (and changed nothing).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TuneError {
    /// A gate's probability outside [`GATE_PROBABILITY`] (or not finite).
    Gate {
        /// Whose gate.
        source: Source,
        /// The probability given.
        probability: f64,
    },
    /// Not as many notches as the filter runs: a retune moves them, it neither adds nor removes.
    NotchCount {
        /// Notches the filter runs.
        running: usize,
        /// Notches given.
        given: usize,
    },
    /// A notch's centre outside [`NOTCH_CENTRE_HZ`].
    NotchCentre {
        /// Which notch.
        index: usize,
        /// The centre given, Hz.
        centre_hz: f64,
    },
    /// A notch's bandwidth outside [`NOTCH_BANDWIDTH_HZ`] or not below half the IMU rate.
    NotchBandwidth {
        /// Which notch.
        index: usize,
        /// The bandwidth given, Hz.
        bandwidth_hz: f64,
        /// Half the IMU rate, Hz.
        nyquist_hz: f64,
    },
}

impl core::fmt::Display for TuneError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let range = |r: &core::ops::RangeInclusive<f64>| format!("{} to {}", r.start(), r.end());
        match *self {
            Self::Gate {
                source,
                probability,
            } => write!(
                f,
                "gate {}: {probability} is not a probability from {}",
                source.name(),
                range(&GATE_PROBABILITY)
            ),
            Self::NotchCount { running, given } => write!(
                f,
                "{given} notches given, the filter runs {running} (a retune moves notches, it neither adds nor removes one)"
            ),
            Self::NotchCentre { index, centre_hz } => write!(
                f,
                "notch {index}: centre {centre_hz} Hz is not from {} Hz",
                range(&NOTCH_CENTRE_HZ)
            ),
            Self::NotchBandwidth {
                index,
                bandwidth_hz,
                nyquist_hz,
            } => write!(
                f,
                "notch {index}: bandwidth {bandwidth_hz} Hz is not from {} Hz and below {nyquist_hz} Hz",
                range(&NOTCH_BANDWIDTH_HZ)
            ),
        }
    }
}

impl std::error::Error for TuneError {}

/// A notch on the IMU channels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NotchConfig {
    /// Centre, Hz (folded to its alias if above Nyquist).
    pub centre_hz: f64,
    /// −3 dB bandwidth, Hz.
    pub bandwidth_hz: f64,
}

/// The filter's settings (all SI; standard deviations are 1σ).
#[derive(Debug, Clone, PartialEq)]
pub struct EkfConfig {
    /// Which process model predicts.
    pub process_model: ProcessModel,
    /// The airframe.
    pub params: Parameters,
    /// Process-noise spectral density per state (its square root per √s, in the state's unit).
    pub q_sigma: Vector,
    /// Initial standard deviation per state.
    pub p0_sigma: Vector,
    /// Floor of each state's standard deviation (keeps every state correctable).
    pub p_min_sigma: Vector,
    /// Ceiling of each state's standard deviation (keeps unobserved states bounded).
    pub p_max_sigma: Vector,
    /// IMU noise as the kinematic model's input.
    pub imu_input_noise: ImuInputNoise,
    /// Accelerometer measurement noise, m/s² (vibration included).
    pub accel_sigma_mps2: f64,
    /// Gyro measurement noise, rad/s.
    pub gyro_sigma_radps: f64,
    /// Magnetometer measurement noise, T.
    pub mag_sigma_t: f64,
    /// Barometer altitude noise, m (white: each read-out's own).
    pub baro_sigma_m: f64,
    /// The barometer's error that no averaging removes over a flight, m (1σ): its zero's
    /// quantisation, the weather's pressure change. Reported, not fused ([`Filter::ned_sigmas`]).
    pub baro_drift_sigma_m: f64,
    /// Smallest GPS position noise used (the receiver's pAcc is used when larger), m.
    pub gps_pos_sigma_min_m: f64,
    /// Smallest GPS velocity noise used (sAcc when larger), m/s.
    pub gps_vel_sigma_min_mps: f64,
    /// GPS fixes with pAcc above this are not used, m.
    pub gps_max_p_acc_m: f64,
    /// Innovation gate: χ² probability (e.g. 0.999), per source in [`Source::ALL`] order.
    pub gate_probability: [f64; 6],
    /// How far back late aids are fused, s.
    pub history_s: f64,
    /// The earth's field the magnetometer is measured against (and the heading aligned on).
    pub mag_reference: MagReference,
    /// Notches applied to the six IMU channels.
    pub notches: Vec<NotchConfig>,
    /// IMU sample rate, Hz (for the notches).
    pub imu_rate_hz: f64,
    /// IMU samples averaged for the initial attitude (a single sample carries the vibration: 0.4
    /// m/s² of 25 Hz residual is 2.5° of tilt). 38 ≈ 0.5 s at 75 Hz.
    pub init_samples: usize,
    /// Longest an aid's samples may all be refused (gated, invalid, too old), or every aid go
    /// unfused, before the estimate is unhealthy; also the longest the covariance may stand
    /// still, s ([`crate::recovery`]).
    pub max_aid_silence_s: f64,
    /// An estimate unhealthy for longer than this (having been healthy), with GPS fixes arriving,
    /// is re-initialised at the next usable fix, s ([`crate::recovery`]).
    pub reinit_after_unhealthy_s: f64,
}

/// One aid, converted to SI by the caller (the frame decoder), with its time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Aid {
    /// Magnetometer, body axes, T.
    Mag(Vector3<f64>),
    /// Barometric altitude (ISA, against a fixed reference pressure), m, up.
    Baro(f64),
    /// A GPS solution: ECEF position and velocity with the receiver's accuracy estimates.
    Gps {
        /// ECEF position, m.
        ecef_m: Vector3<f64>,
        /// ECEF velocity, m/s.
        ecef_vel_mps: Vector3<f64>,
        /// Position accuracy, m.
        p_acc_m: f64,
        /// Speed accuracy, m/s.
        s_acc_mps: f64,
        /// A 3D fix with gpsFixOK.
        fix_ok: bool,
        /// The solution's GPS time, when the receiver knows it (week and time of week set): the date
        /// the World Magnetic Model is evaluated on.
        time: Option<GpsTime>,
    },
}

/// An aid and its time on the filter's time axis, s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedAid {
    /// Time of the measurement, s.
    pub t_s: f64,
    /// The measurement.
    pub aid: Aid,
}

/// Per-source counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SourceStats {
    /// Fused.
    pub fused: u64,
    /// Rejected by the innovation gate.
    pub gated: u64,
    /// Refused: non-finite, singular.
    pub invalid: u64,
    /// Older than the history.
    pub too_old: u64,
}

/// Aids one history node (one IMU interval, 13.3 ms at 75 Hz) holds. A frame carries at most one
/// sample per aid source (magnetometer, barometer, GPS: 3), and a source's samples are one frame
/// period apart, so with timing jitter an interval receives at most about two of each (6); 8 leaves
/// room. A ninth is dropped and counted as `too_old`.
pub const NODE_AIDS: usize = 8;

/// Nodes the history holds beyond `history_s × imu_rate_hz` (steps closer than the nominal period,
/// the node at the history's boundary).
const HISTORY_MARGIN_NODES: usize = 8;

/// One step of the history.
#[derive(Debug)]
struct Node {
    t_s: f64,
    /// State and covariance after the IMU update at `t_s`, before the aids of the interval.
    x: State23,
    p: Cov,
    /// Inputs in effect from `t_s` to the next node.
    controls: Controls,
    on_ground: bool,
    /// The (notched) IMU sample at `t_s`.
    imu: Option<ImuSample>,
    /// Aids with `t_s <= t < next.t_s`, in time order, with the outcome of their last fusion and,
    /// for a barometer read-out, its place in its run of identical read-outs (1 for the others).
    aids: heapless::Vec<(TimedAid, Outcomes, u32), NODE_AIDS>,
    /// Outcome of the IMU update at `t_s` (accelerometer, gyro).
    imu_outcomes: Outcomes,
}

impl Node {
    /// A slot's content before its first use.
    fn blank() -> Self {
        Self {
            t_s: f64::NAN,
            x: State23::default(),
            p: Cov::zeros(),
            controls: Controls::default(),
            on_ground: false,
            imu: None,
            aids: heapless::Vec::new(),
            imu_outcomes: [None, None],
        }
    }
}

/// What became of one measurement's parts (a GPS solution has two: position and velocity). Kept with
/// the measurement so that a replay replaces, not adds to, its count.
type Outcomes = [Option<(Source, Outcome)>; 2];

/// The estimate being updated: the state and its covariance (in two buffers, so that an update
/// writes the posterior into the spare one and a refused update leaves the prior in place).
struct Estimate {
    x: State23,
    p: CovPair,
}

/// What the updates need besides the estimate: the configuration, the variance bounds, and the
/// references the aids are measured against. Kept apart from the estimate so that an update borrows
/// both at once, and works on the filter's own estimate in place.
struct Aiding {
    cfg: EkfConfig,
    p_min: Vector,
    p_max: Vector,
    gps_frame: Option<LocalNed>,
    baro_reference_m: Option<f64>,
    /// The field the magnetometer is fused against: set when the heading is aligned on it (none
    /// before: no magnetometer sample is fused while the heading is unknown).
    mag_reference: Option<Vector3<f64>>,
    /// Per-axis variance of the last fused fix's correlated error, m² ([`Filter::ned_sigmas`]).
    gps_correlated_var_m2: f64,
    /// The barometer has been fused (its drift then bounds the height's accuracy).
    baro_fused: bool,
    /// The barometer is declared stuck now ([`crate::baro_watch`]): the height rests on the GPS.
    baro_stuck: bool,
    /// The GPS height's offset from the barometric one, learnt ([`GpsVerticalOffset`]).
    gps_down_offset: GpsVerticalOffset,
    /// Each aid's last tested sample's test ratio ([`crate::ratios`]): written where the gate
    /// tests, read by nothing in the filter.
    ratios: TestRatios,
}

/// The GPS's vertical zero against the barometer's, learnt: the mean of (GPS down − estimated
/// down) over the fixes filed while the barometer is fused and not stuck (the first fix excepted:
/// the local frame is placed so that it lands on the estimate), as a running mean up to
/// [`GPS_OFFSET_MAX_FIXES`] fixes and an exponential one after. Subtracted from every fix's down
/// coordinate, so that the GPS height agrees with the barometric one on average and one fix's
/// error (the first's, several metres) is not a permanent offset between them.
#[derive(Debug, Clone, Copy, Default)]
struct GpsVerticalOffset {
    mean_m: f64,
    /// Fixes averaged (capped at [`GPS_OFFSET_MAX_FIXES`]).
    n: u32,
    /// Time of the first and the last fix averaged, s.
    span_s: Option<(f64, f64)>,
}

/// Fixes after which the GPS vertical offset's mean becomes an exponential one (5 min at 4 Hz):
/// it then follows the barometer's slow drift against the GPS with a 5 min time constant.
pub const GPS_OFFSET_MAX_FIXES: u32 = 1200;

/// Correlation time assumed for the GPS position error, s (the receiver's error is correlated over
/// tens of seconds; the simulator's: 30 s): a mean over T seconds of fixes has σ² ≈ σ²·τ/T.
pub const GPS_ERROR_CORRELATION_S: f64 = 30.0;

impl GpsVerticalOffset {
    fn add(&mut self, sample_m: f64, t_s: f64) {
        if !sample_m.is_finite() || !t_s.is_finite() {
            return;
        }
        self.n = (self.n + 1).min(GPS_OFFSET_MAX_FIXES);
        self.mean_m += (sample_m - self.mean_m) / f64::from(self.n);
        self.span_s = Some(self.span_s.map_or((t_s, t_s), |(a, _)| (a, t_s)));
    }

    /// Variance of the learnt offset over that of one fix's vertical error: 1 with nothing learnt
    /// (the first fix's own error is the zero), τ/T after T seconds of learning.
    fn variance_ratio(&self) -> f64 {
        match self.span_s {
            Some((a, b)) if b > a => (GPS_ERROR_CORRELATION_S / (b - a)).min(1.0),
            _ => 1.0,
        }
    }
}

/// pAcc² over one horizontal axis's error variance: pAcc is a 3D figure, σ_v = 1.5 σ_h.
const GPS_ACCURACY_PER_HORIZONTAL_AXIS2: f64 = 2.0 + 1.5 * 1.5;

/// How the heading was found, and what is known of the site's field.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeadingStatus {
    /// The field the heading will be aligned on, once known (WMM at the first fix, or configured).
    pub site_field: Option<SiteField>,
    /// The heading offset applied at the alignment, rad (`None`: not aligned yet).
    pub aligned_by_rad: Option<f64>,
    /// Filter time of the alignment, s.
    pub aligned_at_s: Option<f64>,
    /// GPS fixes whose position or time the magnetic model could not use.
    pub wmm_errors: u64,
    /// The last such error.
    pub last_wmm_error: Option<SiteError>,
}

/// The estimator.
pub struct Filter {
    aiding: Aiding,
    q_density: Vector,
    est: Estimate,
    /// [`Self::history_capacity`] nodes reserved at construction; never grows, nodes are
    /// rewritten in place.
    history: Ring<Node>,
    stats: [SourceStats; 6],
    /// Barometer readings on the gear before the first lift-off: their sum and count.
    baro_on_ground: (f64, u32),
    /// The landing switches have opened at least once since initialisation.
    lifted_off: bool,
    notches: ImuNotches,
    non_finite_resets: u64,
    /// Sums of the samples collected before initialisation: (count, Σf, Σω, Σmag, mag count).
    init: (usize, Vector3<f64>, Vector3<f64>, Vector3<f64>, usize),
    /// The last raw gyro sample and how many consecutive samples repeated it exactly.
    gyro_repeat: (Vector3<f64>, u32),
    /// Times the gyro was declared stuck.
    gyro_failures: u64,
    /// The linearisation of the interval being integrated (held in place: 9 kB).
    lin: Linearisation,
    /// The measured field in the filter's frame, while the heading is unknown.
    frame_field: FrameFieldMean,
    heading: HeadingStatus,
    /// The run of identical barometer read-outs ([`crate::baro_watch`]).
    baro_run: BaroRun,
    baro_stuck_stats: BaroStuckStats,
    /// When each aid was last fused and refused ([`crate::recovery`]).
    aid_watch: AidWatch,
    /// The covariance's diagonal after the previous step, and the time it last changed, s.
    p_diagonal: (Vector, f64),
    /// Why the estimate waits for a re-initialisation, if it does.
    reinit_pending: Option<ReinitReason>,
    /// Since when the estimate has been unhealthy with the aids refused or the covariance still,
    /// having been healthy (`None`: not so, or never healthy yet).
    unhealthy_since_s: Option<f64>,
    /// The estimate has been healthy since the last (re-)initialisation.
    been_healthy: bool,
    /// Time of the last usable GPS fix filed, s.
    last_usable_fix_s: Option<f64>,
    reinit_stats: ReinitStats,
}

/// Consecutive bit-identical gyro samples after which the gyro is declared stuck (0.2 s at 75 Hz):
/// a working 16-bit gyro never repeats all three axes exactly that often, its noise alone spans
/// several counts.
pub const GYRO_STUCK_SAMPLES: u32 = 15;

impl Filter {
    /// A filter waiting for its first IMU sample.
    pub fn new(cfg: EkfConfig) -> Self {
        let sq = |v: &Vector| v.map(|s| s * s);
        let notches = ImuNotches::new(&cfg.notches, cfg.imu_rate_hz);
        let history_cap = Self::history_capacity(&cfg);
        Self {
            q_density: sq(&cfg.q_sigma),
            est: Estimate {
                x: State23::default(),
                p: CovPair::new(Cov::from_diagonal(&sq(&cfg.p0_sigma))),
            },
            history: Ring::new(history_cap, Node::blank),
            stats: [SourceStats::default(); 6],
            baro_on_ground: (0.0, 0),
            lifted_off: false,
            notches,
            non_finite_resets: 0,
            init: (0, Vector3::zeros(), Vector3::zeros(), Vector3::zeros(), 0),
            gyro_repeat: (Vector3::repeat(f64::NAN), 0),
            gyro_failures: 0,
            lin: Linearisation::empty(),
            frame_field: FrameFieldMean::default(),
            baro_run: BaroRun::default(),
            baro_stuck_stats: BaroStuckStats::default(),
            aid_watch: AidWatch::default(),
            p_diagonal: (Vector::zeros(), f64::NAN),
            reinit_pending: None,
            unhealthy_since_s: None,
            been_healthy: false,
            last_usable_fix_s: None,
            reinit_stats: ReinitStats::default(),
            heading: HeadingStatus {
                site_field: match cfg.mag_reference {
                    MagReference::Fixed(field_ned_t) => Some(SiteField {
                        field_ned_t,
                        declination_sigma_rad: 0.0,
                        inclination_sigma_rad: 0.0,
                        date_clamped: false,
                    }),
                    _ => None,
                },
                ..HeadingStatus::default()
            },
            aiding: Aiding {
                p_min: sq(&cfg.p_min_sigma),
                p_max: sq(&cfg.p_max_sigma),
                gps_frame: None,
                baro_reference_m: None,
                mag_reference: None,
                gps_correlated_var_m2: 0.0,
                baro_fused: false,
                baro_stuck: false,
                gps_down_offset: GpsVerticalOffset::default(),
                ratios: TestRatios::default(),
                cfg,
            },
        }
    }

    /// Nodes the history holds for this configuration: `history_s × imu_rate_hz` (rounded up) plus a
    /// margin of `HISTORY_MARGIN_NODES` (8); 0.6 s at 75 Hz: 53. When it is full the oldest node is
    /// dropped even if it is younger than `history_s` (only when steps come faster than `imu_rate_hz`).
    pub fn history_capacity(cfg: &EkfConfig) -> usize {
        let nominal = cfg.history_s * cfg.imu_rate_hz;
        let nominal = if nominal.is_finite() && nominal > 0.0 {
            // The configuration bounds history_s (10 s); this bound only keeps a hand-built
            // configuration from reserving the whole memory (65 536 nodes: 14 min at 75 Hz).
            nominal.ceil().min(65_536.0) as usize
        } else {
            0
        };
        nominal + HISTORY_MARGIN_NODES
    }

    /// The current estimate (after every aid fused so far).
    pub fn state(&self) -> &State23 {
        &self.est.x
    }

    /// Its covariance.
    pub fn covariance(&self) -> &Cov {
        self.est.p.current()
    }

    /// Whether the filter has been initialised (first IMU sample seen).
    pub fn initialized(&self) -> bool {
        !self.history.is_empty()
    }

    /// Time of the last step, s.
    pub fn time_s(&self) -> Option<f64> {
        self.history.back().map(|n| n.t_s)
    }

    /// Counters per source, in [`Source::ALL`] order.
    pub fn stats(&self) -> &[SourceStats; 6] {
        &self.stats
    }

    /// Each aid's last tested sample's innovation test ratio, as PX4's EKF2 defines it
    /// ([`crate::ratios`]): above 1, that sample was refused by the gate. After a replay, the
    /// newest sample's as re-tested against the replayed estimate.
    pub fn test_ratios(&self) -> &TestRatios {
        &self.aiding.ratios
    }

    /// Whether the gyro is stuck now (its last [`GYRO_STUCK_SAMPLES`] samples were identical): it is
    /// then not fused, and the helicopter model carries the rates (paper §5.3.1).
    pub fn gyro_stuck(&self) -> bool {
        self.gyro_repeat.1 >= GYRO_STUCK_SAMPLES
    }

    /// Times the gyro was declared stuck.
    pub fn gyro_failures(&self) -> u64 {
        self.gyro_failures
    }

    /// Whether the barometer is declared stuck now ([`crate::baro_watch`]): its read-outs are not
    /// fused until a different one arrives, and the height rests on the GPS.
    pub fn baro_stuck(&self) -> bool {
        self.baro_run.stuck
    }

    /// What the filter did about stuck barometer read-outs.
    pub fn baro_stuck_stats(&self) -> &BaroStuckStats {
        &self.baro_stuck_stats
    }

    /// The GPS height's learnt offset from the barometric one (subtracted from each fix's down
    /// coordinate), m, and the fixes it was learnt from.
    pub fn gps_down_offset(&self) -> (f64, u32) {
        let o = &self.aiding.gps_down_offset;
        (o.mean_m, o.n)
    }

    /// Declares the barometer stuck from `t_s` on, for a detector outside the filter: every
    /// barometer read-out in the history at or after `t_s` is taken back (the filter replays from
    /// the earliest one, their counts moved to [`BaroStuckStats::excluded`]), and none is fused
    /// until a read-out different from the last one arrives. Returns how many were taken back
    /// (read-outs older than the history cannot be). The filter runs its own detector on every
    /// read-out; this is for one that sees what it cannot (the raw words, say).
    pub fn reject_baro_since(&mut self, t_s: f64) -> u64 {
        if !t_s.is_finite() || self.baro_run.value.is_nan() {
            return 0;
        }
        let before = self.baro_stuck_stats.taken_back;
        if !self.baro_run.stuck {
            self.baro_run.stuck = true;
            self.aiding.baro_stuck = true;
            self.baro_stuck_stats.episodes += 1;
            self.baro_stuck_stats.last_run_start_s = Some(t_s);
            self.baro_stuck_stats.last_declared_s = self.time_s();
        }
        if let Some(k) = self.take_back_baro(t_s, None) {
            self.replay_from(k);
        }
        self.baro_stuck_stats.taken_back - before
    }

    /// Takes new innovation gates (χ² probability per source, [`Source::ALL`] order) and moves
    /// the IMU notches (as many as it runs, in order) while it runs: both checked first, as the
    /// configuration loader checks them ([`GATE_PROBABILITY`], [`NOTCH_CENTRE_HZ`],
    /// [`NOTCH_BANDWIDTH_HZ`]), then both taken, or nothing and why. The next sample meets the new
    /// gate; the notches keep their past samples ([`crate::notch::Notch::retuned`]). Allocates
    /// nothing. Samples already in the history keep the outcome of their last test until a
    /// replay tests them again.
    pub fn retune(
        &mut self,
        gate_probability: &[f64; 6],
        notches: &[NotchConfig],
    ) -> Result<(), TuneError> {
        for (source, &probability) in Source::ALL.iter().zip(gate_probability) {
            if !GATE_PROBABILITY.contains(&probability) {
                return Err(TuneError::Gate {
                    source: *source,
                    probability,
                });
            }
        }
        let running = self.notches.len();
        if notches.len() != running {
            return Err(TuneError::NotchCount {
                running,
                given: notches.len(),
            });
        }
        let rate_hz = self.aiding.cfg.imu_rate_hz;
        let nyquist_hz = rate_hz / 2.0;
        for (index, n) in notches.iter().enumerate() {
            if !NOTCH_CENTRE_HZ.contains(&n.centre_hz) {
                return Err(TuneError::NotchCentre {
                    index,
                    centre_hz: n.centre_hz,
                });
            }
            if !(NOTCH_BANDWIDTH_HZ.contains(&n.bandwidth_hz) && n.bandwidth_hz < nyquist_hz) {
                return Err(TuneError::NotchBandwidth {
                    index,
                    bandwidth_hz: n.bandwidth_hz,
                    nyquist_hz,
                });
            }
        }
        // Checked: both taken (the counts are equal, so neither can refuse now).
        let cfg = &mut self.aiding.cfg;
        cfg.gate_probability = *gate_probability;
        if self.notches.retune(notches, rate_hz) && cfg.notches.len() == notches.len() {
            cfg.notches.copy_from_slice(notches);
        }
        Ok(())
    }

    /// The gates and notches in force ([`Self::retune`] changes them; the rest of the
    /// configuration is the one the filter was made with).
    pub fn tuning(&self) -> (&[f64; 6], &[NotchConfig]) {
        let cfg = &self.aiding.cfg;
        (&cfg.gate_probability, &cfg.notches)
    }

    /// Times A = ∂F/∂X has been evaluated: once per integrated IMU interval (an interval split by
    /// an aid holds its A: [`Linearisation`]), replayed intervals included.
    pub fn linearisations(&self) -> u64 {
        self.lin.refreshes()
    }

    /// Times the estimate went non-finite and was re-initialised.
    pub fn non_finite_resets(&self) -> u64 {
        self.non_finite_resets
    }

    /// The local NED frame (origin at the first good GPS fix), once there is one.
    pub fn gps_frame(&self) -> Option<&LocalNed> {
        self.aiding.gps_frame.as_ref()
    }

    /// The estimate's standard deviations in NED (position, velocity, attitude), with what the
    /// filter cannot see added to the position's: the aids' correlated errors.
    ///
    /// *Why.* The filter fuses every GPS fix and barometer read-out as if its error were new; the
    /// receiver's error is correlated over tens of seconds and the barometer's drift over the
    /// flight, so its covariance shrinks below what the aids are worth and the true error leaves
    /// its 2σ most of the time (29 % coverage horizontally in a simulated hover). Modelling those
    /// errors as states would add states the paper's filter does not have; raising the variance
    /// itself (a floor) keeps the 2σ honest but raises the gain and lets more white noise through
    /// (5 % worse horizontally). So the *reported* σ is that of a consider filter: P plus the
    /// variance of the unestimated correlated errors (GPS: the horizontal share of the last fused
    /// fix's pAcc; barometer: `baro_drift_sigma_m`, once fused), and the gains stay the filter's.
    /// Without a working barometer (none fused yet, or declared stuck) the height is the GPS's:
    /// its vertical correlated error (1.5 × the horizontal share) is added, with that of the zero
    /// it is measured from ([`Filter::gps_down_offset`]: τ/T of it after T s of learning against
    /// the barometer, τ = [`GPS_ERROR_CORRELATION_S`]; all of it when nothing was learnt).
    pub fn ned_sigmas(&self) -> crate::uncertainty::NedSigmas {
        let mut sig = crate::uncertainty::ned_sigmas(&self.est.x, self.est.p.current());
        let a = &self.aiding;
        for k in 0..2 {
            sig.position_m[k] = sig.position_m[k].hypot(a.gps_correlated_var_m2.sqrt());
        }
        if a.baro_fused && !a.baro_stuck {
            sig.position_m[2] = sig.position_m[2].hypot(a.cfg.baro_drift_sigma_m);
        } else {
            // The height rests on the GPS: its vertical correlated error (1.5 × the horizontal
            // share), now and in the zero it is measured from (the learnt offset's mean, or the
            // first fix's own error when nothing was learnt).
            let v = a.gps_correlated_var_m2 * 1.5 * 1.5;
            let zero = a.gps_down_offset.variance_ratio();
            sig.position_m[2] = (sig.position_m[2].powi(2) + v * (1.0 + zero)).sqrt();
        }
        sig
    }

    /// Whether the heading is known: aligned on the site's field (or, with [`MagReference::Learn`],
    /// taken as 0 at initialisation).
    pub fn heading_known(&self) -> bool {
        self.aiding.mag_reference.is_some()
    }

    /// The heading's source and the site's field.
    pub fn heading_status(&self) -> &HeadingStatus {
        &self.heading
    }

    /// Whether the estimate is fit to fly on: finite, its heading known, its attitude and velocity
    /// uncertainty small, and — for the kinematic model, whose attitude is the gyros' integral — the
    /// gyros alive (a stuck or dead gyro integrates a constant rate: the attitude is then fiction,
    /// whatever its covariance says; the helicopter model carries the rates instead, §5.3.1); not
    /// stale (waiting for a re-initialisation after a frame gap); its aids being fused and its
    /// covariance moving ([`Self::aid_complaint`], [`crate::recovery`]).
    pub fn healthy(&self) -> bool {
        let p = self.est.p.current();
        let finite = all_finite(self.est.x.0.as_slice()) && all_finite(p.as_slice());
        let gyro_needed = self.aiding.cfg.process_model == ProcessModel::Kinematic;
        finite
            && self.initialized()
            && self.heading_known()
            && !(gyro_needed && self.gyro_stuck())
            && (s::Q0..=s::Q3).all(|i| p[(i, i)] < 0.01)
            && (s::U..=s::W).all(|i| p[(i, i)] < 4.0)
            && self.reinit_pending != Some(ReinitReason::FrameGap)
            && self.aid_complaint().is_none()
            && self.covariance_moves()
    }

    /// What the aids say against the estimate now, if anything: an aid whose samples have all
    /// been refused for longer than `max_aid_silence_s`, or none fused for that long.
    pub fn aid_complaint(&self) -> Option<AidComplaint> {
        let now = self.time_s()?;
        self.aid_watch
            .complaint(now, self.aiding.cfg.max_aid_silence_s)
    }

    /// Whether the aids contradict the estimate (an aid's samples all refused for longer than
    /// `max_aid_silence_s`) or its covariance stands still: what a re-initialisation from the aids
    /// can cure ([`crate::recovery`]).
    pub fn contradicted(&self) -> bool {
        matches!(self.aid_complaint(), Some(AidComplaint::Refused(_))) || !self.covariance_moves()
    }

    /// Whether the covariance's diagonal changed within the last `max_aid_silence_s`.
    pub fn covariance_moves(&self) -> bool {
        let (_, moved_s) = self.p_diagonal;
        match self.time_s() {
            Some(now) => now - moved_s <= self.aiding.cfg.max_aid_silence_s,
            None => false,
        }
    }

    /// What the filter did to recover ([`crate::recovery`]).
    pub fn reinit_stats(&self) -> &ReinitStats {
        &self.reinit_stats
    }

    /// Why the estimate waits for a re-initialisation, if it does.
    pub fn reinit_pending(&self) -> Option<ReinitReason> {
        self.reinit_pending
    }

    /// One IMU-synchronous step at `t_s`: predicts from the previous step with the inputs applied
    /// since then (`controls`, `on_ground`), fuses the IMU sample (helicopter model), then fuses
    /// `aids`, each against the state at its own time.
    pub fn step(
        &mut self,
        t_s: f64,
        controls: Controls,
        on_ground: bool,
        imu: Option<ImuSample>,
        aids: &[TimedAid],
    ) {
        if let Some(m) = &imu {
            let (last, n) = &mut self.gyro_repeat;
            if m.omega_b_radps == *last {
                *n = n.saturating_add(1);
                if *n == GYRO_STUCK_SAMPLES {
                    self.gyro_failures += 1;
                }
            } else {
                *last = m.omega_b_radps;
                *n = 0;
            }
        }
        let imu = imu.map(|m| self.notches.apply(m));
        if !self.initialized() {
            let Some(sample) = imu else { return };
            let (n, f, w, m, nm) = &mut self.init;
            *n += 1;
            *f += sample.f_b_mps2;
            *w += sample.omega_b_radps;
            for a in aids {
                if let Aid::Mag(mag) = a.aid {
                    *m += mag;
                    *nm += 1;
                }
            }
            if *n < self.aiding.cfg.init_samples.max(1) {
                return;
            }
            let mean = ImuSample {
                f_b_mps2: *f / *n as f64,
                omega_b_radps: *w / *n as f64,
            };
            let mag = (*nm > 0).then(|| TimedAid {
                t_s,
                aid: Aid::Mag(*m / *nm as f64),
            });
            self.initialize(t_s, &mean, mag.as_slice(), on_ground);
            self.push_node(t_s, controls, on_ground, Some(sample));
            self.aid_watch.restart(t_s);
            self.p_diagonal = (self.est.p.current().diagonal(), t_s);
            self.add_aids(aids.iter());
            return;
        }
        if self
            .time_s()
            .is_some_and(|t_prev| t_s - t_prev > self.aiding.cfg.history_s)
        {
            // Frames stopped for longer than the history: the estimate is not carried across the
            // gap but marked stale until a re-initialisation ([`crate::recovery`]); the history
            // starts again from here.
            self.reinit_stats.frame_gaps += 1;
            self.reinit_pending = Some(ReinitReason::FrameGap);
            self.history.clear();
        }
        if let Some(t_prev) = self.time_s() {
            let (x, p) = (&self.est.x, self.est.p.current());
            self.baro_run.advance(x, p, t_s - t_prev);
        }
        if let Some(last) = self.history.back_mut() {
            // The inputs reported now are the ones applied over the interval just ended.
            last.controls = controls;
            last.on_ground = on_ground;
        }
        self.lifted_off |= !on_ground;
        if !self.heading_known() {
            self.align_heading(t_s, aids);
        }
        // Aids measured before t_s are filed into their intervals *before* the newest interval is
        // integrated: one in the newest interval (the magnetometer's, a few ms old) is then fused
        // on the way, in time order (predict to it, fuse it, predict on to t_s, fuse the IMU),
        // and the interval is integrated once; an older one rewinds and replays from its interval.
        // Only nodes that survive this step's push are filed into (as before, when aids were filed
        // after the push).
        let kept_from = self.nodes_dropped_by_push(t_s);
        let before_now = |a: &&TimedAid| a.t_s < t_s;
        let earliest = self.file_aids(aids.iter().filter(before_now), t_s, kept_from);
        // The newest interval's linearisation, from its first sub-step (in the replay, if any).
        self.lin.clear();
        // The estimate is updated in place (the replay, if any, leaves it at its end).
        let from_t = match earliest {
            Some(k) => self.replay_from(k),
            None => self.history.back().map_or(t_s, |n| {
                n.aids.last().map_or(n.t_s, |(a, _, _)| a.t_s.max(n.t_s))
            }),
        };
        if let Some(last) = self.history.back() {
            let (cfg, q, est) = (&self.aiding.cfg, &self.q_density, &mut self.est);
            let (x, p) = (&mut est.x, est.p.current_mut());
            Self::predict_node(cfg, q, &mut self.lin, x, p, last, from_t, t_s);
        }
        let gyro_stuck = self.gyro_stuck();
        let outcomes = match imu {
            Some(sample) => {
                let est = &mut self.est;
                self.aiding
                    .fuse_imu(est, &sample, &controls, on_ground, gyro_stuck)
            }
            None => [None, None],
        };
        self.record(&[None, None], &outcomes);
        self.push_node(t_s, controls, on_ground, imu);
        if let Some(node) = self.history.back_mut() {
            node.imu_outcomes = outcomes;
        }
        // The others (at or after t_s): at the new node, fused after its IMU update.
        self.add_aids(aids.iter().filter(|a| !before_now(a)));
        self.guard(t_s);
        self.watch_covariance(t_s);
        self.watch_health(t_s, aids);
    }

    /// Notes whether the covariance's diagonal changed in this step.
    fn watch_covariance(&mut self, t_s: f64) {
        let diagonal = self.est.p.current().diagonal();
        if diagonal != self.p_diagonal.0 {
            self.p_diagonal = (diagonal, t_s);
        }
    }

    /// Keeps the time the estimate has been unhealthy, and re-initialises it at a usable GPS fix
    /// among `aids` when it waits for one ([`crate::recovery`]).
    fn watch_health(&mut self, t_s: f64, aids: &[TimedAid]) {
        if self.healthy() {
            self.been_healthy = true;
            self.unhealthy_since_s = None;
            if self.reinit_pending == Some(ReinitReason::Unhealthy) {
                self.reinit_pending = None;
            }
        } else if !self.contradicted() {
            // Unfit for what the aids cannot tell (their absence, a dead gyro, an honest large
            // σ): a re-initialisation from them would know no more.
            self.unhealthy_since_s = None;
        } else if self.been_healthy {
            let since = *self.unhealthy_since_s.get_or_insert(t_s);
            if t_s - since > self.aiding.cfg.reinit_after_unhealthy_s
                && self.reinit_pending.is_none()
            {
                self.reinit_pending = Some(ReinitReason::Unhealthy);
            }
        }
        let max_gps = self.aiding.cfg.gps_max_p_acc_m;
        let usable = |a: &&TimedAid| match a.aid {
            Aid::Gps {
                ecef_m,
                ecef_vel_mps,
                p_acc_m,
                s_acc_mps,
                fix_ok,
                ..
            } => {
                fix_ok
                    && p_acc_m <= max_gps
                    && s_acc_mps.is_finite()
                    && a.t_s.is_finite()
                    && all_finite(ecef_m.as_slice())
                    && all_finite(ecef_vel_mps.as_slice())
            }
            _ => false,
        };
        let Some(fix) = aids.iter().rfind(usable) else {
            return;
        };
        // Fixes are flowing: the previous usable one came within the aids' silence.
        let flowing = self
            .last_usable_fix_s
            .is_some_and(|t| fix.t_s - t <= self.aiding.cfg.max_aid_silence_s);
        self.last_usable_fix_s = Some(fix.t_s);
        let reason = match self.reinit_pending {
            Some(ReinitReason::FrameGap) => ReinitReason::FrameGap,
            Some(ReinitReason::Unhealthy) if flowing => ReinitReason::Unhealthy,
            _ => return,
        };
        if self.reinitialize_from_fix(t_s, fix) {
            let st = &mut self.reinit_stats;
            match reason {
                ReinitReason::FrameGap => st.after_gap += 1,
                ReinitReason::Unhealthy => st.after_unhealthy += 1,
            }
            st.last = Some((t_s, reason));
            self.reinit_pending = None;
            self.unhealthy_since_s = None;
        }
    }

    /// Re-initialises the estimate at `t_s` from the GPS fix `fix`, the accelerometer, gyro and
    /// magnetometer samples in the history and the heading's reference
    /// ([`crate::recovery`]); `false` (nothing changed) when those are not there yet.
    fn reinitialize_from_fix(&mut self, t_s: f64, fix: &TimedAid) -> bool {
        let Aid::Gps {
            ecef_m,
            ecef_vel_mps,
            p_acc_m,
            s_acc_mps,
            ..
        } = fix.aid
        else {
            return false;
        };
        let (Some(frame), Some(reference)) = (self.aiding.gps_frame, self.aiding.mag_reference)
        else {
            return false;
        };
        let (mut n, mut f, mut w) = (0usize, Vector3::zeros(), Vector3::zeros());
        for node in self.history.iter() {
            if let Some(imu) = node.imu {
                n += 1;
                f += imu.f_b_mps2;
                w += imu.omega_b_radps;
            }
        }
        if n < REINIT_MIN_IMU_SAMPLES {
            return false;
        }
        let (f, w) = (f / n as f64, w / n as f64);
        let roll = (-f.y).atan2(-f.z);
        let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
        let tilt = UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
        let mut field = FrameFieldMean::default();
        for node in self.history.iter() {
            for (a, _, _) in &node.aids {
                if let Aid::Mag(m_b) = a.aid {
                    field.add(&tilt, &m_b);
                }
            }
        }
        let Some(delta) = field.heading_offset(&reference) else {
            return false;
        };
        let Some(newest) = self.history.back() else {
            return false;
        };
        let (controls, on_ground, imu) = (newest.controls, newest.on_ground, newest.imu);
        let age_s = (t_s - fix.t_s).max(0.0);
        let vel = frame.velocity(ecef_vel_mps);
        let mut pos = frame.position(ecef_m) + vel * age_s;
        pos.z -= self.aiding.gps_down_offset.mean_m;
        let cfg = &self.aiding.cfg;
        let sp = p_acc_m.max(cfg.gps_pos_sigma_min_m);
        let sv = s_acc_mps.max(cfg.gps_vel_sigma_min_mps);
        let mut p = Cov::from_diagonal(&cfg.p0_sigma.map(|v| v * v));
        for i in s::X..s::X + 3 {
            p[(i, i)] = sp * sp + (sv * age_s).powi(2);
        }
        // The height: the barometer's newest read-out in the history, when the barometer is the
        // height's reference (fused, not stuck): the frame's zero is its reference, and a fix's
        // vertical error (metres) would put the helicopter under the ground.
        let a = &self.aiding;
        let baro = self
            .history
            .iter()
            .flat_map(|node| node.aids.iter())
            .filter_map(|(aid, _, _)| match aid.aid {
                Aid::Baro(alt_m) if alt_m.is_finite() => Some(alt_m),
                _ => None,
            })
            .next_back();
        if let (Some(alt_m), Some(reference), true) =
            (baro, a.baro_reference_m, a.baro_fused && !a.baro_stuck)
        {
            pos.z = -(alt_m - reference);
            p[(s::Z, s::Z)] = cfg.baro_sigma_m.powi(2);
        }
        for i in s::U..s::U + 3 {
            p[(i, i)] += sv * sv;
        }
        let mut x = State23::default();
        x.set_quaternion(tilt);
        // The heading's error: the alignment's, the reference's, and the tilt's error carried into
        // it by the field's inclination (the field's horizontal part is measured in the frame of
        // a tilt known to the tilt's σ: tan(inclination) × the tilt's error, up to 5 × it).
        let tilt_sigma_rad = 2.0 * cfg.p0_sigma[s::Q1];
        let tan_inclination = (reference.z / reference.xy().norm()).abs().min(5.0);
        let sigma = ALIGN_SIGMA_RAD
            .hypot(
                self.heading
                    .site_field
                    .map_or(0.0, |field| field.declination_sigma_rad),
            )
            .hypot(tilt_sigma_rad * tan_inclination);
        rotate_heading(&mut x, &mut p, delta, sigma);
        x.set_position(pos);
        x.set_velocity_body(x.quaternion().inverse() * vel);
        x.set_rates(w);
        if on_ground {
            // On the gear, at rest (as the initialisation has it).
            for i in [s::U, s::V, s::W, s::P, s::QR, s::R] {
                p[(i, i)] = p[(i, i)].min(0.01);
            }
        }
        bound_diagonal(&mut p, &self.aiding.p_min, &self.aiding.p_max);
        if !(all_finite(x.0.as_slice()) && all_finite(p.as_slice())) {
            return false;
        }
        self.est.x = x;
        self.est.p.set(&p);
        self.history.clear();
        self.lin.clear();
        self.push_node(t_s, controls, on_ground, imu);
        self.aid_watch.restart(t_s);
        self.p_diagonal = (p.diagonal(), t_s);
        true
    }

    /// Attitude from the accelerometer (gravity), the heading 0 until it is aligned on the site's
    /// field ([`Self::align_heading`]); at rest, on the spot.
    fn initialize(&mut self, _t_s: f64, imu: &ImuSample, aids: &[TimedAid], on_ground: bool) {
        let f = imu.f_b_mps2;
        let roll = (-f.y).atan2(-f.z);
        let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
        let mag_b = aids.iter().find_map(|a| match a.aid {
            Aid::Mag(m) => Some(m),
            _ => None,
        });
        let q = UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
        // The heading: 0 until the alignment turns it ([`Self::align_heading`]); with the field
        // learned, 0 for good (the field measured now is north).
        self.aiding.mag_reference = None;
        if let (MagReference::Learn, Some(m_b)) = (self.aiding.cfg.mag_reference, mag_b) {
            if self.heading.site_field.is_none() {
                self.heading.site_field = Some(SiteField {
                    field_ned_t: q * m_b,
                    declination_sigma_rad: 0.0,
                    inclination_sigma_rad: 0.0,
                    date_clamped: false,
                });
            }
        }
        // The initial mean counts as the first samples of the frame field (a configured field
        // aligns at the first step).
        self.frame_field = mag_b.map_or_else(FrameFieldMean::default, |m_b| {
            FrameFieldMean::seeded(&q, &m_b, crate::heading::ALIGN_MIN_SAMPLES)
        });
        let x = &mut self.est.x;
        *x = State23::default();
        x.set_quaternion(q);
        x.set_rates(imu.omega_b_radps);
        if on_ground {
            for i in [s::U, s::V, s::W, s::P, s::QR, s::R] {
                let p = self.est.p.current_mut();
                p[(i, i)] = p[(i, i)].min(0.01);
            }
        }
    }

    /// While the heading is unknown: averages this frame's magnetometer samples in the filter's
    /// frame, looks the site's field up at the first good GPS fix (WMM), and once both are there
    /// turns the estimate and its history onto the true heading ([`crate::heading`]).
    fn align_heading(&mut self, t_s: f64, aids: &[TimedAid]) {
        let q = self.est.x.quaternion();
        for a in aids {
            match a.aid {
                Aid::Mag(m_b) => self.frame_field.add(&q, &m_b),
                Aid::Gps {
                    ecef_m,
                    p_acc_m,
                    fix_ok,
                    time,
                    ..
                } if self.heading.site_field.is_none()
                    && self.aiding.cfg.mag_reference == MagReference::Wmm
                    && fix_ok
                    && p_acc_m <= self.aiding.cfg.gps_max_p_acc_m =>
                {
                    let found = time
                        .ok_or(SiteError::InvalidTime)
                        .and_then(|when| site::wmm(ecef_to_geodetic(ecef_m), when));
                    match found {
                        Ok(field) => self.heading.site_field = Some(field),
                        Err(e) => {
                            self.heading.wmm_errors += 1;
                            self.heading.last_wmm_error = Some(e);
                        }
                    }
                }
                _ => {}
            }
        }
        let Some(field) = self.heading.site_field else {
            return;
        };
        let Some(delta) = self.frame_field.heading_offset(&field.field_ned_t) else {
            return;
        };
        let sigma = ALIGN_SIGMA_RAD.hypot(field.declination_sigma_rad);
        rotate_heading(&mut self.est.x, self.est.p.current_mut(), delta, sigma);
        for k in 0..self.history.len() {
            let node = &mut self.history[k];
            rotate_heading(&mut node.x, &mut node.p, delta, sigma);
        }
        self.aiding.mag_reference = Some(field.field_ned_t);
        self.heading.aligned_by_rad = Some(delta);
        self.heading.aligned_at_s = Some(t_s);
    }

    fn push_node(&mut self, t_s: f64, controls: Controls, on_ground: bool, imu: Option<ImuSample>) {
        // Full: the oldest node's slot is rewritten (the ring never grows, nothing is moved).
        if let Some(node) = self.history.push_back_slot() {
            node.t_s = t_s;
            node.x = self.est.x;
            node.p = *self.est.p.current();
            node.controls = controls;
            node.on_ground = on_ground;
            node.imu = imu;
            node.aids.clear();
            node.imu_outcomes = [None, None];
        }
        while self
            .history
            .front()
            .is_some_and(|n| t_s - n.t_s > self.aiding.cfg.history_s)
            && self.history.len() > 1
        {
            self.history.pop_front();
        }
    }

    /// Predicts from `from_s` to `to_s` within `node`'s interval. `lin` is the interval's
    /// linearisation: cleared at the interval's start, it is computed at the first sub-step and
    /// held for the others ([`Linearisation`]), so an interval split by an aid evaluates A once.
    /// (A function of the fields it uses, so that the caller can lend `self.lin` beside them.)
    #[allow(clippy::too_many_arguments)]
    fn predict_node(
        cfg: &EkfConfig,
        q_density: &Vector,
        lin: &mut Linearisation,
        x: &mut State23,
        p: &mut Cov,
        node: &Node,
        from_s: f64,
        to_s: f64,
    ) {
        let dt_s = to_s - from_s;
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return;
        }
        let model = cfg.process_model;
        let inputs = Inputs {
            controls: node.controls,
            on_ground: node.on_ground,
            imu: node.imu,
            params: &cfg.params,
        };
        let f = if lin.held() {
            process::derivative(model, x, &inputs)
        } else {
            lin.refresh(model, x, &inputs, &cfg.imu_input_noise)
        };
        advance(x, p, &f, lin, q_density, dt_s);
    }

    /// Replaces a measurement's previous outcomes (if it was fused before a replay) by its new ones.
    fn record(&mut self, old: &Outcomes, new: &Outcomes) {
        for (entries, delta) in [(old, -1i64), (new, 1i64)] {
            for (source, outcome) in entries.iter().flatten() {
                let st = &mut self.stats[source.index()];
                let counter = match outcome {
                    Outcome::Fused { .. } => &mut st.fused,
                    Outcome::Gated { .. } => &mut st.gated,
                    Outcome::Invalid => &mut st.invalid,
                };
                *counter = counter.saturating_add_signed(delta);
            }
        }
    }

    /// How many of the oldest nodes [`Self::push_node`] at `t_s` will drop (the ring full, then
    /// the nodes older than `history_s`).
    fn nodes_dropped_by_push(&self, t_s: f64) -> usize {
        let mut n = usize::from(self.history.len() >= self.history.capacity());
        while self
            .history
            .get(n)
            .is_some_and(|node| t_s - node.t_s > self.aiding.cfg.history_s)
        {
            n += 1;
        }
        n
    }

    /// Files each aid into the interval of its time and replays from the earliest one touched.
    fn add_aids<'a>(&mut self, new: impl Iterator<Item = &'a TimedAid>) {
        let Some(now) = self.history.back().map(|n| n.t_s) else {
            return;
        };
        if let Some(k) = self.file_aids(new, now, 0) {
            self.replay_from(k);
        }
    }

    /// Files each aid (its time clamped to `now`) into the interval it falls in, among the nodes
    /// from `kept_from` on; returns the earliest node touched. An aid that finds no interval (or a
    /// full one) is counted as too old.
    fn file_aids<'a>(
        &mut self,
        new: impl Iterator<Item = &'a TimedAid>,
        now: f64,
        kept_from: usize,
    ) -> Option<usize> {
        let mut earliest: Option<usize> = None;
        for aid in new {
            if !aid.t_s.is_finite() {
                continue;
            }
            let t = aid.t_s.min(now);
            let found = self.history.iter().rposition(|n| n.t_s <= t);
            let mut repeats = 1;
            match aid.aid {
                Aid::Baro(alt_m) => {
                    let on_ground = found
                        .and_then(|k| self.history.get(k))
                        .is_none_or(|n| n.on_ground);
                    match self.watch_baro(alt_m, t, on_ground) {
                        Verdict::Fuse => repeats = self.baro_run.count.max(1),
                        Verdict::Exclude => continue,
                        Verdict::Declare => {
                            if let Some(k) = self.declare_baro_stuck(t) {
                                earliest = Some(earliest.map_or(k, |e| e.min(k)));
                            }
                            continue;
                        }
                    }
                }
                Aid::Gps {
                    ecef_m,
                    p_acc_m,
                    fix_ok,
                    ..
                } => {
                    if let Some(k) = found.filter(|&k| k >= kept_from) {
                        self.learn_gps_offset(ecef_m, p_acc_m, fix_ok, t, k);
                    }
                }
                Aid::Mag(_) => {}
            }
            let filed = found.filter(|&k| k >= kept_from).filter(|&k| {
                let node = &mut self.history[k];
                let at = node.aids.partition_point(|(a, _, _)| a.t_s <= t);
                let entry = (
                    TimedAid {
                        t_s: t,
                        aid: aid.aid,
                    },
                    [None, None],
                    repeats,
                );
                node.aids.insert(at, entry).is_ok() // full: dropped, as too old
            });
            let Some(k) = filed else {
                let source = match aid.aid {
                    Aid::Mag(_) => Source::Mag,
                    Aid::Baro(_) => Source::Baro,
                    Aid::Gps { .. } => Source::GpsPos,
                };
                self.stats[source.index()].too_old += 1;
                self.aid_watch.refused(source, t);
                if source == Source::GpsPos {
                    self.aid_watch.refused(Source::GpsVel, t);
                }
                continue;
            };
            if let Aid::Baro(alt_m) = aid.aid {
                self.refine_baro_reference(alt_m, k);
            }
            earliest = Some(earliest.map_or(k, |e| e.min(k)));
        }
        earliest
    }

    /// Passes one barometer read-out through the stuck watch; counts what it excludes.
    fn watch_baro(&mut self, alt_m: f64, t_s: f64, on_ground: bool) -> Verdict {
        let verdict = self.baro_run.observe(alt_m, t_s, on_ground);
        self.aiding.baro_stuck = self.baro_run.stuck;
        if verdict != Verdict::Fuse {
            self.baro_stuck_stats.excluded += 1;
        }
        verdict
    }

    /// The run of identical read-outs is a frozen barometer (declared at the read-out at `t_s`):
    /// takes back its read-outs in the history; where the run began before the history, raises
    /// the height's variance at the replay's start by the estimated displacement over the part
    /// that cannot be taken back. Returns the node to replay from.
    fn declare_baro_stuck(&mut self, t_s: f64) -> Option<usize> {
        let run = self.baro_run;
        let st = &mut self.baro_stuck_stats;
        st.episodes += 1;
        st.last_run_start_s = Some(run.first_t_s);
        st.last_declared_s = Some(t_s);
        let before = st.taken_back;
        let k = self.take_back_baro(run.first_t_s, Some(run.value));
        let found = self.baro_stuck_stats.taken_back - before;
        // The run's read-outs before this one that the history no longer holds (were fused).
        let beyond = u64::from(run.count.saturating_sub(1)).saturating_sub(found);
        self.baro_stuck_stats.beyond_history += beyond;
        let k = k.unwrap_or(0);
        if beyond > 0 {
            // What the vertical motion since node k accounts for of the run's; the rest happened
            // before it, while the frozen read-outs still held the height.
            let mut within = 0.0;
            for i in k..self.history.len() {
                let node = &self.history[i];
                let t_next = self.history.get(i + 1).map_or(t_s, |n| n.t_s);
                let (v_d, _) = crate::baro_watch::vertical_velocity(&node.x, &node.p);
                let dt = t_next - node.t_s;
                if v_d.is_finite() && dt.is_finite() && dt > 0.0 {
                    within += v_d * dt;
                }
            }
            let missed = run.motion_m - within;
            if let Some(node) = self.history.get_mut(k) {
                if missed.is_finite() {
                    node.p[(s::Z, s::Z)] += missed * missed;
                }
            }
        }
        (!self.history.is_empty()).then_some(k)
    }

    /// Removes from the history every barometer read-out at or after `from_t_s` (equal to `value`
    /// when given), its outcome taken out of the counters; returns the earliest node touched.
    fn take_back_baro(&mut self, from_t_s: f64, value: Option<f64>) -> Option<usize> {
        let mut earliest = None;
        for k in 0..self.history.len() {
            let mut j = 0;
            while j < self.history[k].aids.len() {
                let (a, out, _) = self.history[k].aids[j];
                let frozen = match a.aid {
                    Aid::Baro(v) => {
                        a.t_s >= from_t_s && value.is_none_or(|x| x.to_bits() == v.to_bits())
                    }
                    _ => false,
                };
                if !frozen {
                    j += 1;
                    continue;
                }
                self.history[k].aids.remove(j);
                self.record(&out, &[None, None]);
                let st = &mut self.baro_stuck_stats;
                st.taken_back += 1;
                st.excluded += 1;
                earliest.get_or_insert(k);
            }
        }
        earliest
    }

    /// Learns the GPS's vertical offset from a fix filed into node `k` while the barometer is
    /// fused and not stuck ([`GpsVerticalOffset`]).
    fn learn_gps_offset(
        &mut self,
        ecef_m: Vector3<f64>,
        p_acc_m: f64,
        fix_ok: bool,
        t: f64,
        k: usize,
    ) {
        // Not from a stale estimate (waiting for its re-initialisation after a frame gap).
        if self.reinit_pending == Some(ReinitReason::FrameGap) {
            return;
        }
        let a = &mut self.aiding;
        let accurate = p_acc_m <= a.cfg.gps_max_p_acc_m; // false for NaN
        if !a.baro_fused || a.baro_stuck || !fix_ok || !accurate {
            return;
        }
        let (Some(frame), Some(node)) = (a.gps_frame, self.history.get(k)) else {
            return;
        };
        let sample = frame.position(ecef_m).z - node.x.0[s::Z];
        // A glitch (gated by the filter) is not learnt from.
        let o = &mut a.gps_down_offset;
        let sigma = p_acc_m.max(a.cfg.gps_pos_sigma_min_m);
        if o.n >= 4 && (sample - o.mean_m).abs() > 5.0 * sigma {
            return;
        }
        o.add(sample, t);
    }

    /// The barometer's vertical reference is the ground's altitude (the frame's z = 0 is the
    /// take-off point): on the gear before the first lift-off, every reading filed (into node `k`)
    /// refines it as the mean of the readings so far, so that the MS5534's 0.1 mbar (0.84 m)
    /// quantisation and its noise average out instead of one reading setting the zero for the whole
    /// flight. From the lift-off on the reference stays. (Started in the air, the first reading is
    /// made the current height estimate instead: `fuse_aid`.)
    fn refine_baro_reference(&mut self, alt_m: f64, k: usize) {
        let Some(node) = self.history.get(k) else {
            return;
        };
        if self.lifted_off || !node.on_ground || !alt_m.is_finite() {
            return;
        }
        let (sum, n) = &mut self.baro_on_ground;
        *sum += alt_m;
        *n += 1;
        self.aiding.baro_reference_m = Some(*sum / f64::from(*n));
    }

    /// Re-runs the filter from node `k` through the newest node's aids with every input and
    /// measurement of the history, in the estimate itself (which it starts from node `k`'s state
    /// and covariance); returns the estimate's time (the newest node's last aid, or the node
    /// itself), and leaves in `self.lin` the newest interval's linearisation (if its integration
    /// has started).
    fn replay_from(&mut self, k: usize) -> f64 {
        let Some(start) = self.history.get(k) else {
            return self.time_s().unwrap_or(0.0);
        };
        self.est.x = start.x;
        self.est.p.set(&start.p);
        let last = self.history.len() - 1;
        let mut t = start.t_s;
        let gyro_stuck = self.gyro_stuck();
        // By index, the nodes in place (a node is several kB): nothing here is copied or allocated
        // but the state and covariance each replayed node records.
        for i in k..=last {
            t = self.history[i].t_s;
            self.lin.clear(); // a new interval: linearised at its first sub-step
            for j in 0..self.history[i].aids.len() {
                let (aid, old, repeats) = self.history[i].aids[j];
                let (cfg, q, node) = (&self.aiding.cfg, &self.q_density, &self.history[i]);
                let (x, p) = (&mut self.est.x, self.est.p.current_mut());
                Self::predict_node(cfg, q, &mut self.lin, x, p, node, t, aid.t_s);
                t = aid.t_s;
                let new = self.aiding.fuse_aid(&mut self.est, &aid.aid, repeats);
                self.record(&old, &new);
                for (source, outcome) in new.iter().flatten() {
                    match outcome {
                        Outcome::Fused { .. } => self.aid_watch.fused(*source, aid.t_s),
                        _ => self.aid_watch.refused(*source, aid.t_s),
                    }
                }
                self.history[i].aids[j].1 = new;
            }
            if i < last {
                let (controls, on_ground) = (self.history[i].controls, self.history[i].on_ground);
                let next = &self.history[i + 1];
                let (next_t, next_imu, old) = (next.t_s, next.imu, next.imu_outcomes);
                let (cfg, q, node) = (&self.aiding.cfg, &self.q_density, &self.history[i]);
                let (x, p) = (&mut self.est.x, self.est.p.current_mut());
                Self::predict_node(cfg, q, &mut self.lin, x, p, node, t, next_t);
                if let Some(imu) = next_imu {
                    let est = &mut self.est;
                    let new = self
                        .aiding
                        .fuse_imu(est, &imu, &controls, on_ground, gyro_stuck);
                    self.record(&old, &new);
                    self.history[i + 1].imu_outcomes = new;
                }
                let next = &mut self.history[i + 1];
                next.x = self.est.x;
                next.p = *self.est.p.current();
            }
        }
        t
    }

    /// A non-finite estimate is never used: re-initialise from the last IMU sample.
    fn guard(&mut self, t_s: f64) {
        let p = self.est.p.current();
        if all_finite(self.est.x.0.as_slice()) && all_finite(p.as_slice()) {
            return;
        }
        self.non_finite_resets += 1;
        let imu = self.history.back().and_then(|n| n.imu);
        let sq = |v: &Vector| v.map(|s| s * s);
        let p0 = Cov::from_diagonal(&sq(&self.aiding.cfg.p0_sigma));
        self.est.p.set(&p0);
        self.history.clear();
        if let Some(sample) = imu {
            self.initialize(t_s, &sample, &[], false);
            self.push_node(t_s, Controls::default(), false, Some(sample));
        }
        self.aid_watch.restart(t_s);
    }
}

impl EkfConfig {
    /// Tuning for the paper's airframe and sensor grades (3DM-GX1, TIM-LS, HMR2300, MS5534), with the
    /// given process model. Every value is configuration (`config/*.toml`); these are starting points.
    pub fn paper_defaults(process_model: ProcessModel) -> Self {
        let mut q = Vector::zeros();
        let mut p0 = Vector::zeros();
        let mut pmax = Vector::zeros();
        for (range, q_sigma, p0_sigma, max_sigma) in [
            // Tuned over the simulator's family (docs/estimator.md, "Tuning and accuracy"): the
            // velocity, attitude and rates as low as keeps the true error inside 2σ 90-99 % of the
            // time (at 0.5, 0.05, 2 the attitude's σ was 5° against a true 0.5°: 100 % inside, and
            // the GPS velocity could not tell the tilt, which the heading then inherited through
            // the field's inclination); at attitude 0.005 the filter is overconfident.
            (s::X..s::X + 3, 0.01, 10.0, 1e4),
            (s::U..s::U + 3, 0.1, 1.0, 100.0),
            (s::Q0..s::Q0 + 4, 0.007, 0.05, 1.0),
            (s::P..s::P + 3, 0.5, 0.1, 10.0),
            (s::A..s::A + 4, 0.05, 0.05, 1.0),
            (s::FUX..s::FUX + 3, 5.0, 5.0, 100.0),
            (s::GUX..s::GUX + 3, 2.0, 1.0, 20.0),
        ] {
            for i in range {
                q[i] = q_sigma;
                p0[i] = p0_sigma;
                pmax[i] = max_sigma;
            }
        }
        Self {
            process_model,
            params: Parameters::paper_airframe(),
            q_sigma: q,
            p0_sigma: p0,
            p_min_sigma: Vector::from_element(1e-4),
            p_max_sigma: pmax,
            imu_input_noise: ImuInputNoise {
                accel_density: 0.05,
                gyro_density: 0.02,
            },
            accel_sigma_mps2: 0.5,
            gyro_sigma_radps: 0.02,
            mag_sigma_t: 5e-7,
            baro_sigma_m: 0.5,
            // The MS5534's 0.1 mbar steps (0.84 m) make a zero uniform within ±0.42 m (0.24 m
            // 1σ); the weather moves the pressure by up to ~1 hPa/h (0.14 m/min): 0.3 m over a
            // few minutes' flight.
            baro_drift_sigma_m: 0.4,
            gps_pos_sigma_min_m: 1.5,
            gps_vel_sigma_min_mps: 0.2,
            gps_max_p_acc_m: 20.0,
            gate_probability: [0.9999; 6],
            history_s: 0.6,
            mag_reference: MagReference::Wmm,
            // The main rotor's 25 Hz line (§4.2) that the damper suspension leaves.
            notches: vec![NotchConfig {
                centre_hz: 25.0,
                bandwidth_hz: 4.0,
            }],
            imu_rate_hz: 75.0,
            init_samples: 38,
            max_aid_silence_s: 1.5,
            reinit_after_unhealthy_s: 3.0,
        }
    }
}

impl Aiding {
    fn gate(&self, source: Source, dof: usize) -> f64 {
        chi2_quantile(
            dof,
            self.cfg
                .gate_probability
                .get(source.index())
                .copied()
                .unwrap_or(0.999),
        )
    }

    /// The IMU sample as the helicopter model's measurement: the accelerometer, then the gyro
    /// (unless it is stuck).
    fn fuse_imu(
        &mut self,
        est: &mut Estimate,
        imu: &ImuSample,
        controls: &Controls,
        on_ground: bool,
        gyro_stuck: bool,
    ) -> Outcomes {
        if self.cfg.process_model != ProcessModel::Helicopter {
            return [None, None]; // the kinematic model takes the IMU as its input
        }
        let (y, c) = aids::accel(&est.x, controls, &self.cfg.params, on_ground);
        let r = Vector3::repeat(self.cfg.accel_sigma_mps2.powi(2));
        let accel = self.fuse3(est, &(imu.f_b_mps2 - y), &c, &r, Source::Accel);
        if gyro_stuck {
            return [Some((Source::Accel, accel)), None];
        }
        let (y, c) = aids::gyro(&est.x);
        let r = Vector3::repeat(self.cfg.gyro_sigma_radps.powi(2));
        let gyro = self.fuse3(est, &(imu.omega_b_radps - y), &c, &r, Source::Gyro);
        [Some((Source::Accel, accel)), Some((Source::Gyro, gyro))]
    }

    fn fuse3(
        &mut self,
        est: &mut Estimate,
        nu: &Vector3<f64>,
        c: &SMatrix<f64, 3, 23>,
        r: &Vector3<f64>,
        source: Source,
    ) -> Outcome {
        let out = self.fuse_gated(est, nu, c, r, source);
        if matches!(out, Outcome::Fused { .. }) {
            est.x.normalize_quaternion();
            let p = est.p.current_mut();
            project_quaternion(&est.x, p);
            bound_diagonal(p, &self.p_min, &self.p_max);
        }
        out
    }

    /// [`fuse_buffered`] against `source`'s gate, its test ratio recorded: the one place every
    /// aid's sample meets its gate.
    fn fuse_gated<const M: usize>(
        &mut self,
        est: &mut Estimate,
        nu: &SVector<f64, M>,
        c: &SMatrix<f64, M, 23>,
        r: &SVector<f64, M>,
        source: Source,
    ) -> Outcome {
        let gate = self.gate(source, M);
        let (out, components) = fuse_buffered(&mut est.x.0, &mut est.p, nu, c, r, gate);
        if let Some(components) = components {
            self.ratios.record(source, &components, gate);
        }
        out
    }

    /// Fuses one aid into the estimate at the state's current time. `repeats`: a barometer
    /// read-out's place in its run of identical read-outs (1: it differs from the one before).
    fn fuse_aid(&mut self, est: &mut Estimate, aid: &Aid, repeats: u32) -> Outcomes {
        let x = &est.x;
        match *aid {
            Aid::Mag(m_b) => {
                let Some(reference) = self.mag_reference else {
                    return [None, None];
                };
                let (y, c) = aids::mag(x, &reference);
                let r = Vector3::repeat(self.cfg.mag_sigma_t.powi(2));
                [
                    Some((
                        Source::Mag,
                        self.fuse3(est, &(m_b - y), &c, &r, Source::Mag),
                    )),
                    None,
                ]
            }
            Aid::Baro(alt_m) => {
                // The reference makes the first reading the current altitude estimate.
                let reference = *self.baro_reference_m.get_or_insert(alt_m + x.0[s::Z]);
                let (y, c) = aids::baro(x);
                let nu = SVector::<f64, 1>::new(alt_m - reference - y[0]);
                // Beyond 1 s of identical read-outs, the k-th weighs 18/k: a repeated value repeats
                // its quantisation error (a calm device's, or a frozen one's), it is not new
                // information. A working MS5534 in flight repeats for up to ~1 s (15 read-outs
                // seen in the simulator), which keeps its full weight; a frozen run then does not
                // pin the height against what the model and the GPS say while the stuck watch
                // gathers its evidence ([`crate::baro_watch`]).
                let repeats = f64::from(repeats.max(1));
                let min = f64::from(crate::baro_watch::BARO_STUCK_MIN_READOUTS);
                let r = SVector::<f64, 1>::new(
                    self.cfg.baro_sigma_m.powi(2) * (repeats / min).max(1.0),
                );
                let out = self.fuse_gated(est, &nu, &c, &r, Source::Baro);
                if matches!(out, Outcome::Fused { .. }) {
                    bound_diagonal(est.p.current_mut(), &self.p_min, &self.p_max);
                    self.baro_fused = true;
                }
                [Some((Source::Baro, out)), None]
            }
            Aid::Gps {
                ecef_m,
                ecef_vel_mps,
                p_acc_m,
                s_acc_mps,
                fix_ok,
                time: _,
            } => {
                let accurate = p_acc_m <= self.cfg.gps_max_p_acc_m; // false for NaN
                if !fix_ok || !accurate {
                    return [None, None];
                }
                // The local frame's origin: chosen so that the first fix lands on the current
                // position estimate (at start-up, 0: the take-off point).
                if self.gps_frame.is_none() {
                    let first = LocalNed::new(ecef_m);
                    self.gps_frame = Some(LocalNed::new(first.to_ecef(-x.position())));
                }
                let Some(frame) = self.gps_frame else {
                    return [None, None];
                };
                let x = &est.x;
                let mut pos = frame.position(ecef_m);
                pos.z -= self.gps_down_offset.mean_m;
                let vel = frame.velocity(ecef_vel_mps);
                let sp = p_acc_m.max(self.cfg.gps_pos_sigma_min_m);
                let sv = s_acc_mps.max(self.cfg.gps_vel_sigma_min_mps);
                let (y, c) = aids::gps_pos(x);
                let r = Vector3::repeat(sp * sp);
                let pos_out = self.fuse3(est, &(pos - y), &c, &r, Source::GpsPos);
                if matches!(pos_out, Outcome::Fused { .. }) {
                    // The receiver's error is correlated over tens of seconds: what the fixes
                    // cannot average out, the horizontal share of its 3D accuracy (vertical σ
                    // 1.5 × horizontal, typical geometry: pAcc² = (2 + 1.5²) σ_h²).
                    self.gps_correlated_var_m2 = p_acc_m.max(self.cfg.gps_pos_sigma_min_m).powi(2)
                        / GPS_ACCURACY_PER_HORIZONTAL_AXIS2;
                }
                let (y, c) = aids::gps_vel(&est.x);
                let r = Vector3::repeat(sv * sv);
                let vel_out = self.fuse3(est, &(vel - y), &c, &r, Source::GpsVel);
                [
                    Some((Source::GpsPos, pos_out)),
                    Some((Source::GpsVel, vel_out)),
                ]
            }
        }
    }
}

fn project_quaternion(x: &State23, p: &mut Cov) {
    let q = [x.0[s::Q0], x.0[s::Q1], x.0[s::Q2], x.0[s::Q3]];
    project_unit_quaternion(p, s::Q0, &q);
}

#[cfg(test)]
#[path = "filter_tests.rs"]
mod tests;
