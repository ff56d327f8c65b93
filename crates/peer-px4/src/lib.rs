//! PX4's EKF2 as the peer of our model-aided filter: the same decoded measurements, the filter most
//! small autopilots fly.
//!
//! [`Px4Peer::on_frame`] takes what the daemon's measurement layer made of one sensor frame (a
//! [`FrameInput`]: the IMU sample on the IMU time axis, and each aid with its own time, already
//! corrected for the sensor's pure delay) and hands it to EKF2 (v1.16 sources, vendored by the `ekf2`
//! crate, through FFI):
//!
//! | ours | EKF2 |
//! |---|---|
//! | IMU specific force f_b (m/s²), rate ω_b (rad/s), after the same notches | Δv = f_b·Δt, Δθ = ω_b·Δt, Δt = time since the previous IMU sample |
//! | magnetometer, body axes, T | gauss (× 10⁴) |
//! | barometric altitude, m | `hgt`, m (the height reference) |
//! | GPS ECEF position and velocity, pAcc, sAcc, gpsFixOK | latitude, longitude, height; NED velocity at the fix; hacc = vacc = pAcc; sacc; fix 3 or 0 |
//!
//! Times: the first IMU sample's time is EKF2's 1 s (it wants a positive clock); every sample keeps
//! its offset from it, in µs. Our times are delay-corrected already, so EKF2's own delay parameters
//! are 0 and its fusion horizon (`delay_max_ms`) is set to cover the GPS latency.
//!
//! What is *not* EKF2's stock configuration, and why ([`PeerConfig`]):
//! * the prediction interval is the IMU's 13.3 ms (75 Hz; the stock 10 ms expects ≥ 100 Hz IMUs);
//! * the magnetic declination is the site's, given by the caller (no world-magnetic-model lookup:
//!   the simulated site's field is not the WMM's), and the field-strength/inclination checks are off
//!   for the same reason;
//! * the landing switches are EKF2's land detector: on the ground it is told it is not in air and
//!   at rest (`set_in_air_status`, `set_vehicle_at_rest`), which is when it learns the gyro biases
//!   (its zero-gyro update). Without that, a 0.01 rad/s gyro bias turns its heading by 0.4°/s in a
//!   steady hover: its three-axis magnetometer fusion, at the stock 0.05 G noise, lets the earth
//!   field states rotate with the error;
//! * the satellite-count and PDOP checks are off: the 116-byte frame carries numSV but not PDOP, and
//!   [`FrameInput`]'s GPS aid carries neither, so EKF2 is handed placeholders (10 satellites, PDOP 1)
//!   that must not decide anything.
//!
//! * the GNSS accuracy requirements are those a PX4 user sets for a u-blox TIM-LS class receiver
//!   ([`GnssRequirements::TIM_LS`]): `EKF2_REQ_EPH` 5 → 10 m, `EKF2_REQ_EPV` 8 → 15 m,
//!   `EKF2_REQ_SACC` 1 m/s (stock). Such a receiver reports pAcc 4.7-6 m in open sky (the real
//!   recording of issue 11; the simulated one 4.4 m), a 3-D 1σ figure, which we hand EKF2 as both
//!   hacc and vacc (NAV-SOL has no separate horizontal and vertical accuracies). Above the stock 5 m
//!   EKF2 refuses every fix and flies unaided, drifting hundreds of metres, which is no comparison;
//!   a user of such a receiver raises the requirements above what it reports, with margin, and so do
//!   we. Fixes are still weighted by their own pAcc (EKF2 takes max(hacc, `EKF2_GPS_P_NOISE`)), so
//!   the looser check does not make a poor fix count more.
//!
//! Everything else — noises, gates, the 10 s GPS health time, bias learning, the drift checks on
//! the ground — is EKF2's stock tuning (PX4 v1.16 defaults): the peer as most small autopilots fly
//! it. EKF2 allocates its ring buffers on first use (and through the global allocator); that is
//! the peer's business, not the daemon's (which never links this crate).

#![deny(missing_docs)]

use ekf2::types::{BaroSample, GnssSample, ImuSample, MagSample};
use ekf2::{Ekf, EkfConfig as Px4Timing, EkfError, HeightReference, MagCheckControl};
use ekf2::{GnssCheckControl, MagDeclinationControl};
use heli_ekf::filter::{Aid, EkfConfig, NotchConfig};
use heli_ekf::geodesy::LocalNed;
use heli_ekf::geodesy::{ecef_to_geodetic, ecef_to_ned_rotation, geodetic_to_ecef, Geodetic};
use heli_ekf::notch::ImuNotches;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use nav_daemon::measure::FrameInput;

/// The satellite count and PDOP handed to EKF2, whose checks on them are disabled (see the crate
/// documentation).
const PLACEHOLDER_NSATS: u8 = 10;
const PLACEHOLDER_PDOP: f32 = 1.0;

/// EKF2's clock value of the first IMU sample, µs.
const CLOCK_START_US: f64 = 1e6;

/// How the peer is set up.
#[derive(Debug, Clone, PartialEq)]
pub struct PeerConfig {
    /// IMU sample rate, Hz: EKF2's prediction interval.
    pub imu_rate_hz: f64,
    /// Notches on the six IMU channels (the same as our filter's).
    pub notches: Vec<NotchConfig>,
    /// Magnetic declination at the site, degrees east of true north.
    pub mag_declination_deg: f64,
    /// EKF2's fusion horizon, ms: must exceed the oldest aid's age (GPS latency + a frame).
    pub delay_max_ms: f64,
    /// The accuracies a fix must report to be used (`EKF2_REQ_*`).
    pub gnss: GnssRequirements,
}

/// EKF2's GNSS quality requirements: a fix reporting worse accuracies is not used (`EKF2_REQ_EPH`,
/// `EKF2_REQ_EPV`, `EKF2_REQ_SACC`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssRequirements {
    /// Largest horizontal accuracy (hacc, 1σ) accepted, m: `EKF2_REQ_EPH`.
    pub eph_m: f64,
    /// Largest vertical accuracy (vacc) accepted, m: `EKF2_REQ_EPV`.
    pub epv_m: f64,
    /// Largest speed accuracy (sacc) accepted, m/s: `EKF2_REQ_SACC`.
    pub sacc_mps: f64,
}

impl GnssRequirements {
    /// PX4 v1.16's defaults: 5 m, 8 m, 1 m/s.
    pub const PX4_DEFAULT: Self = Self {
        eph_m: 5.0,
        epv_m: 8.0,
        sacc_mps: 1.0,
    };

    /// What a PX4 user sets for a u-blox TIM-LS class receiver, whose 3-D pAcc (handed as hacc and
    /// vacc) is 4.4-6 m: 10 m, 15 m, 1 m/s (crate documentation).
    pub const TIM_LS: Self = Self {
        eph_m: 10.0,
        epv_m: 15.0,
        sacc_mps: 1.0,
    };
}

impl PeerConfig {
    /// The peer of our filter configured as `ekf`: its IMU rate and notches, a declination of
    /// `mag_declination_deg`, a 250 ms fusion horizon, the GNSS requirements of a TIM-LS class
    /// receiver (this helicopter's).
    pub fn like(ekf: &EkfConfig, mag_declination_deg: f64) -> Self {
        Self {
            imu_rate_hz: ekf.imu_rate_hz,
            notches: ekf.notches.clone(),
            mag_declination_deg,
            delay_max_ms: 250.0,
            gnss: GnssRequirements::TIM_LS,
        }
    }
}

/// Why the peer could not start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerError {
    /// EKF2 could not allocate its instance.
    Allocation,
    /// The configuration is out of range (named field).
    Config(&'static str),
}

impl std::fmt::Display for PeerError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Allocation => write!(f, "PX4 EKF2 could not allocate its instance"),
            Self::Config(field) => write!(f, "peer configuration: {field} out of range"),
        }
    }
}

impl std::error::Error for PeerError {}

impl From<EkfError> for PeerError {
    fn from(_: EkfError) -> Self {
        Self::Allocation
    }
}

/// Samples handed to EKF2, per source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PeerStats {
    /// IMU samples.
    pub imu: u64,
    /// Magnetometer samples.
    pub mag: u64,
    /// Barometer samples.
    pub baro: u64,
    /// GPS solutions.
    pub gps: u64,
    /// Aids dropped because they precede the first IMU sample.
    pub before_start: u64,
    /// Calls of `update()` that ran a filter step.
    pub updates: u64,
}

/// EKF2's estimate, in its own frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerEstimate {
    /// Local NED position about EKF2's origin, m (vertical: above its start, the barometer's).
    pub position_ned_m: Vector3<f64>,
    /// ECEF position, m, once EKF2 has a global origin.
    pub ecef_m: Option<Vector3<f64>>,
    /// NED velocity, m/s.
    pub velocity_ned_mps: Vector3<f64>,
    /// Attitude, body to NED.
    pub attitude: UnitQuaternion<f64>,
    /// Body rates: the notched gyro minus EKF2's gyro bias, rad/s.
    pub rates_radps: Vector3<f64>,
    /// EKF2's verdicts.
    pub attitude_valid: bool,
    /// Local position valid (EKF2's `local_position_valid`).
    pub position_valid: bool,
    /// EKF2's control-status bits (`ekf2::ControlStatus`: which aids it fuses, tilt/yaw alignment,
    /// in air, dead reckoning …), for diagnosis.
    pub control_status: u64,
}

impl PeerEstimate {
    /// Position in `frame` horizontally (EKF2's global position, when it has one; else its local
    /// one), and EKF2's local vertical (height above the start).
    pub fn position_in(&self, frame: &LocalNed) -> Vector3<f64> {
        let h = self
            .ecef_m
            .map_or(self.position_ned_m, |e| frame.position(e));
        Vector3::new(h.x, h.y, self.position_ned_m.z)
    }
}

/// PX4's EKF2 fed frame by frame.
pub struct Px4Peer {
    ekf: Ekf<'static>,
    notches: ImuNotches,
    nominal_dt_s: f64,
    t0_s: Option<f64>,
    last_imu_t_s: f64,
    gyro_radps: Vector3<f64>,
    stats: PeerStats,
}

impl Px4Peer {
    /// A fresh EKF2 configured as `cfg` says.
    pub fn new(cfg: &PeerConfig) -> Result<Self, PeerError> {
        if !(cfg.imu_rate_hz.is_finite() && (10.0..=2000.0).contains(&cfg.imu_rate_hz)) {
            return Err(PeerError::Config("imu_rate_hz"));
        }
        if !(cfg.delay_max_ms.is_finite() && (0.0..=1000.0).contains(&cfg.delay_max_ms)) {
            return Err(PeerError::Config("delay_max_ms"));
        }
        if !cfg.mag_declination_deg.is_finite() {
            return Err(PeerError::Config("mag_declination_deg"));
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        for (v, field) in [
            (cfg.gnss.eph_m, "gnss.eph_m"),
            (cfg.gnss.epv_m, "gnss.epv_m"),
            (cfg.gnss.sacc_mps, "gnss.sacc_mps"),
        ] {
            if !positive(v) {
                return Err(PeerError::Config(field));
            }
        }
        let predict_interval_us = (1e6 / cfg.imu_rate_hz).round() as i32;
        let mut ekf = Ekf::with_config(Px4Timing {
            predict_interval_us,
            delay_max_ms: cfg.delay_max_ms as f32,
        })?;
        {
            let mut p = ekf.params_mut();
            p.set_hgt_ref(HeightReference::Baro);
            // Our aid times are delay-corrected already.
            p.set_gps_delay_ms(0.0);
            p.set_mag_delay_ms(0.0);
            p.set_baro_delay_ms(0.0);
            // EKF2 reads EKF2_MAG_DECL only with SAVE_GEO_DECL set (`Ekf::getMagDeclination`);
            // with no bit at all it uses a declination of 0, which this peer did, unseen, while
            // every simulated flight had none. The value is the caller's (the WMM2025 at the site:
            // what EKF2's own lookup gives, without its 10° grid).
            p.set_mag_decl_type(MagDeclinationControl::SAVE_GEO_DECL);
            p.set_mag_declination_deg(cfg.mag_declination_deg as f32);
            p.set_mag_check_mask(MagCheckControl::empty());
            let checks = GnssCheckControl::all() - GnssCheckControl::NSATS - GnssCheckControl::PDOP;
            p.set_gps_check_control(checks);
            p.set_required_eph_m(cfg.gnss.eph_m as f32);
            p.set_required_epv_m(cfg.gnss.epv_m as f32);
            p.set_required_sacc_m_s(cfg.gnss.sacc_mps as f32);
        }
        let notches = ImuNotches::new(&cfg.notches, cfg.imu_rate_hz);
        Ok(Self {
            ekf,
            notches,
            nominal_dt_s: 1.0 / cfg.imu_rate_hz,
            t0_s: None,
            last_imu_t_s: 0.0,
            gyro_radps: Vector3::zeros(),
            stats: PeerStats::default(),
        })
    }

    /// What has been handed over so far.
    pub fn stats(&self) -> PeerStats {
        self.stats
    }

    /// EKF2's clock for our time `t_s`, µs; `None` before the first IMU sample.
    fn clock_us(&self, t_s: f64) -> Option<u64> {
        let us = (t_s - self.t0_s?) * 1e6 + CLOCK_START_US;
        (us.is_finite() && us >= 0.0).then_some(us as u64)
    }

    /// Hands one frame's measurements to EKF2 and runs its update. Returns whether EKF2 ran a
    /// filter step (it waits for its IMU down-sampler and its initial alignment).
    pub fn on_frame(&mut self, input: &FrameInput) -> bool {
        if let Some(imu) = &input.imu {
            self.t0_s.get_or_insert(input.imu_t_s);
            let dt_s = if input.imu_t_s > self.last_imu_t_s && self.stats.imu > 0 {
                input.imu_t_s - self.last_imu_t_s
            } else {
                self.nominal_dt_s
            };
            self.last_imu_t_s = input.imu_t_s;
            let notched = self.notches.apply(*imu);
            self.gyro_radps = notched.omega_b_radps;
            let delta = |v: Vector3<f64>| (v * dt_s).map(|d| d as f32).into();
            let time_us = self
                .clock_us(input.imu_t_s)
                .unwrap_or(CLOCK_START_US as u64);
            self.ekf.set_imu_data(&ImuSample::new(
                time_us,
                delta(notched.omega_b_radps),
                delta(notched.f_b_mps2),
                dt_s as f32,
                dt_s as f32,
            ));
            self.ekf.set_in_air_status(!input.on_ground);
            self.ekf.set_vehicle_at_rest(input.on_ground);
            self.stats.imu += 1;
        }
        for timed in &input.aids {
            let Some(time_us) = self.clock_us(timed.t_s) else {
                self.stats.before_start += 1;
                continue;
            };
            match timed.aid {
                Aid::Mag(m_t) => {
                    let g = (m_t * 1e4).map(|v| v as f32);
                    self.ekf
                        .set_mag_data(&MagSample::new(time_us, [g.x, g.y, g.z]));
                    self.stats.mag += 1;
                }
                Aid::Baro(alt_m) => {
                    self.ekf
                        .set_baro_data(&BaroSample::new(time_us, alt_m as f32));
                    self.stats.baro += 1;
                }
                Aid::Gps {
                    ecef_m,
                    ecef_vel_mps,
                    p_acc_m,
                    s_acc_mps,
                    fix_ok,
                    time: _,
                } => {
                    let g = ecef_to_geodetic(ecef_m);
                    let v = ecef_to_ned_rotation(g.lat_rad, g.lon_rad) * ecef_vel_mps;
                    self.ekf.set_gps_data(&GnssSample::new(
                        time_us,
                        g.lat_rad.to_degrees(),
                        g.lon_rad.to_degrees(),
                        g.h_m as f32,
                        [v.x as f32, v.y as f32, v.z as f32],
                        p_acc_m as f32,
                        p_acc_m as f32,
                        s_acc_mps as f32,
                        PLACEHOLDER_PDOP,
                        if fix_ok { 3 } else { 0 },
                        PLACEHOLDER_NSATS,
                    ));
                    self.stats.gps += 1;
                }
            }
        }
        let stepped = self.ekf.update();
        self.stats.updates += u64::from(stepped);
        stepped
    }

    /// EKF2's current estimate.
    pub fn estimate(&self) -> PeerEstimate {
        let v3 = |a: [f32; 3]| Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2]));
        let [w, x, y, z] = self.ekf.quaternion().map(f64::from);
        let ecef_m = self.ekf.global_origin_valid().then(|| {
            let (lat_deg, lon_deg, alt_m) = self.ekf.lat_lon_alt();
            geodetic_to_ecef(Geodetic {
                lat_rad: lat_deg.to_radians(),
                lon_rad: lon_deg.to_radians(),
                h_m: f64::from(alt_m),
            })
        });
        PeerEstimate {
            position_ned_m: v3(self.ekf.position_ned()),
            ecef_m,
            velocity_ned_mps: v3(self.ekf.velocity_ned()),
            attitude: UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
            rates_radps: self.gyro_radps - v3(self.ekf.gyro_bias()),
            attitude_valid: self.ekf.attitude_valid(),
            position_valid: self.ekf.local_position_valid(),
            control_status: self.ekf.control_status_raw(),
        }
    }
}

#[cfg(test)]
mod tests;
