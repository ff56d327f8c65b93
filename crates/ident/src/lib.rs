//! Identification of the helicopter model from flight logs (paper §3.1.2, §4, §5.2; issue 13).
//!
//! The filter is only as good as its model's parameters, and those are the user's airframe's, not
//! the paper file's. This crate takes what a flight log gives per IMU frame — the specific force
//! and rates the IMU measured, the widths the servos followed, the height and attitude a
//! model-free (kinematic) filter estimated — and fits the model's equations to it by **equation
//! error least squares**: each equation of the model that is linear in its parameters once the
//! states are known becomes a regression, solved in closed form, with an interval from the
//! residuals. The filter does not depend on this crate; the daemon's `identify` command wires it
//! in (`nav-daemon/src/identify.rs`). The method and its maths: `docs/identification.md`.
//!
//! Every fit checks first that the flight excites what it asks for, and refuses with a
//! [`Refusal`] that says what the flight lacks, rather than returning noise.
//!
//! Identified so far: the vertical channel, Eq. (8) — `Z_col`, `Col_s`, `Col_GE`, `Z_GE` and the
//! collective's sense ([`vertical`]); the magnetometer's hard iron, and its soft and hard iron
//! together, from the rotations ([`mag`]); the cyclic map A_lon, B_lat, C_lon, D_lat, K_c, K_d,
//! the time constants τ_f, τ_s, the cyclic channels' senses and Y_ped from the accelerometers
//! ([`rotor`], Eqs. 2–4; lags and profile likelihood in [`lag`]); the pedal's sense, δ_peds and
//! the tail gyro's cut-off and feedforward from the yaw equation ([`tail`]); each sensor's pure
//! delay against the IMU ([`delay`]); the IMU's biases on the skids ([`bias`]); and what the
//! model still misses ([`residual`]).

#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod bias;
pub mod delay;
pub mod lag;
pub mod mag;
pub mod residual;
pub mod rotor;
pub mod stats;
pub mod tail;
pub mod vertical;

use nalgebra::Vector3;

/// One IMU frame of a flight, as the identification uses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time, s.
    pub t_s: f64,
    /// Weight on the skids (any landing-gear switch closed).
    pub on_ground: bool,
    /// Height of the CG above its height on the gear, m (−(z − z_ground), NED z estimated).
    pub height_m: f64,
    /// The estimate's own 1σ of the height, m.
    pub height_sd_m: f64,
    /// Roll and pitch, rad (estimated).
    pub roll_pitch_rad: (f64, f64),
    /// Specific force the accelerometers measured, body axes, m/s².
    pub specific_force_b_mps2: Vector3<f64>,
    /// Angular rates the gyros measured, body axes, rad/s.
    pub rates_b_radps: Vector3<f64>,
    /// Velocity, body axes, m/s (estimated).
    pub velocity_b_mps: Vector3<f64>,
    /// The widths the servos followed over the frame, µs (lat, lon, col, ped, throttle).
    pub servo_us: [f64; 5],
    /// A new magnetometer sample in the frame, T, body axes, calibrated by the base configuration.
    pub mag_b_t: Option<Vector3<f64>>,
}

/// A parameter's value and its 95 % interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The fitted value.
    pub value: f64,
    /// 95 % interval, low.
    pub lo: f64,
    /// 95 % interval, high.
    pub hi: f64,
}

impl Estimate {
    /// A value with a symmetric interval of `half` on each side.
    pub fn symmetric(value: f64, half: f64) -> Self {
        Self {
            value,
            lo: value - half,
            hi: value + half,
        }
    }

    /// Whether `x` lies in the interval.
    pub fn contains(&self, x: f64) -> bool {
        (self.lo..=self.hi).contains(&x)
    }
}

/// Why a parameter was not identified: what the flight lacks.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// The parameters not identified (configuration keys).
    pub keys: Vec<&'static str>,
    /// What the flight would need.
    pub why: String,
}

impl core::fmt::Display for Refusal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}: not identified: {}", self.keys.join(", "), self.why)
    }
}
