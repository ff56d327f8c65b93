//! Controls U and their mapping from the MCU's captured PWM widths.
//!
//! The model's controls are **PWM offsets in µs**: `δ = s·(pwm_us − neutral_us)`, per channel, with
//! the neutral widths (the trims) in [`crate::Parameters::pwm_neutral_us`] and s = −1 on a channel
//! whose servo is mounted the other way round ([`crate::Parameters::pwm_reversed`], PX4's
//! `PWM_MAIN_REVn`, ArduPilot's `SERVOn_REVERSED`): the model's δ always has the paper's sense
//! (positive δ_lat rolls right, positive δ_col climbs …), whatever the wiring. The MCU passes the
//! pilot's widths to the servos unchanged, so one convention serves the pilot's inputs and the
//! servo outputs alike. This is the unit of the paper's
//! identified constants (Col_s = 610, Col_GE = 180 are "controls in the MCU's PWM units", §5.2.3),
//! so those constants enter the equations unchanged. Channel order follows
//! `heli_protocol::PwmChannel` (lat, lon, col, ped, throttle).

use nalgebra::SVector;

/// Number of control inputs in U.
pub const N_CONTROLS: usize = 5;

/// Index of δ_lat in the control vector.
pub const LAT: usize = 0;
/// Index of δ_lon in the control vector.
pub const LON: usize = 1;
/// Index of δ_col in the control vector.
pub const COL: usize = 2;
/// Index of δ_ped in the control vector.
pub const PED: usize = 3;
/// Index of the throttle in the control vector.
pub const THROTTLE: usize = 4;

/// Control inputs U, each a PWM offset from its neutral width \[µs\].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Controls {
    /// Lateral cyclic δ_lat [µs offset]; positive → positive lateral flapping b (right roll)
    /// for positive B_lat, D_lat.
    pub delta_lat: f64,
    /// Longitudinal cyclic δ_lon [µs offset]; positive → positive longitudinal flapping a
    /// (thrust tilted aft, nose-up) for positive A_lon, C_lon.
    pub delta_lon: f64,
    /// Collective δ_col [µs offset]; the paper's hover value Col_s = 610 is in this unit.
    pub delta_col: f64,
    /// Tail-rotor pitch δ_ped [µs offset], the **output of the tail gyro** (paper §4.5: "the input
    /// to the system is δ_ped the output signal of the tail gyroscope").
    pub delta_ped: f64,
    /// Engine throttle [µs offset]. Not used by F: the paper's engine governor/throttle curve keeps
    /// ω constant (§5.2.4), so ω is a parameter. Carried for logging and the controller.
    pub throttle: f64,
}

impl Controls {
    /// Model controls from captured PWM widths \[µs\] in channel order (lat, lon, col, ped,
    /// throttle): `δ_k = s_k·(pwm_us[k] − neutral_us[k])` with the airframe's conventions.
    pub fn from_pwm_us(pwm_us: [f64; N_CONTROLS], airframe: &crate::Parameters) -> Self {
        Self::from_array(core::array::from_fn(|k| {
            airframe.delta_of_pwm(k, pwm_us[k])
        }))
    }
    /// The PWM widths \[µs\] that produce these controls (inverse of [`Controls::from_pwm_us`]).
    pub fn to_pwm_us(&self, airframe: &crate::Parameters) -> [f64; N_CONTROLS] {
        let d = self.to_array();
        core::array::from_fn(|k| airframe.pwm_of_delta(k, d[k]))
    }
    /// As an array in channel order.
    pub fn to_array(&self) -> [f64; N_CONTROLS] {
        [
            self.delta_lat,
            self.delta_lon,
            self.delta_col,
            self.delta_ped,
            self.throttle,
        ]
    }
    /// From an array in channel order.
    pub fn from_array(a: [f64; N_CONTROLS]) -> Self {
        Self {
            delta_lat: a[LAT],
            delta_lon: a[LON],
            delta_col: a[COL],
            delta_ped: a[PED],
            throttle: a[THROTTLE],
        }
    }
    /// As a vector (for `B·U` products in the controller).
    pub fn to_vector(&self) -> SVector<f64, N_CONTROLS> {
        SVector::from(self.to_array())
    }
    /// From a vector in channel order.
    pub fn from_vector(v: &SVector<f64, N_CONTROLS>) -> Self {
        Self::from_array([v[LAT], v[LON], v[COL], v[PED], v[THROTTLE]])
    }
}

/// The tail-gyro loop as identified in the paper (§4.5): "a 2 Hz low pass filter on the pilot's
/// orders with a feedforward on the tail rate-gyroscope". It is **not** part of F (the model's
/// input δ_ped is the gyro's output); the truth simulator uses it to turn pilot/controller pedal
/// orders into δ_ped:
///
/// δ_ped = LPF_fc(δ_ped,order) + K_r·r,   LPF: τ ẏ + y = u, τ = 1/(2π f_c).
///
/// The low-pass is discretised exactly for a constant input over the step (zero-order hold).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TailGyro {
    /// Cut-off frequency f_c \[Hz\] (paper: 2 Hz).
    pub cutoff_hz: f64,
    /// Rate feedforward gain K_r [µs per rad/s] (to identify; sign such that it opposes r).
    pub rate_gain: f64,
    /// Low-pass state \[µs\].
    pub filtered: f64,
}

impl TailGyro {
    /// A tail gyro at rest (filter state 0).
    pub fn new(cutoff_hz: f64, rate_gain: f64) -> Self {
        Self {
            cutoff_hz,
            rate_gain,
            filtered: 0.0,
        }
    }
    /// Advances the filter by `dt` \[s\] with pedal order `order` [µs offset] and measured yaw rate
    /// `r` [rad/s]; returns δ_ped [µs offset]. Non-positive `dt` leaves the filter state unchanged.
    pub fn step(&mut self, order: f64, r: f64, dt: f64) -> f64 {
        if dt > 0.0 {
            let alpha = 1.0 - (-2.0 * core::f64::consts::PI * self.cutoff_hz * dt).exp();
            self.filtered += alpha * (order - self.filtered);
        }
        self.filtered + self.rate_gain * r
    }
}

/// What the pedal width drives: the tail servo itself, or a tail gyro (heading-hold or rate gyro)
/// whose output drives the servo (paper §4.5: a 2 Hz low-pass on the pilot's order plus a
/// feedforward of the yaw rate). The model's δ_ped is the servo's; with a tail gyro the width the
/// MCU captures or the daemon commands is the gyro's *input*, and the gyro's output is what the
/// model needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PedalInput {
    /// The width is the tail servo's position.
    TailServo,
    /// The width is a tail gyro's order.
    TailGyro {
        /// Its low-pass cut-off \[Hz\].
        cutoff_hz: f64,
        /// Its yaw-rate feedforward [µs per rad/s].
        rate_gain: f64,
    },
}

impl PedalInput {
    /// The paper's: a tail gyro with a 2 Hz low-pass and a 60 µs/(rad/s) rate feedforward (the
    /// gain is not published: assumed, to identify).
    pub const PAPER: Self = Self::TailGyro {
        cutoff_hz: 2.0,
        rate_gain: 60.0,
    };

    /// A replica of the gyro, at rest, if there is one.
    pub fn gyro(&self) -> Option<TailGyro> {
        match *self {
            Self::TailServo => None,
            Self::TailGyro {
                cutoff_hz,
                rate_gain,
            } => Some(TailGyro::new(cutoff_hz, rate_gain)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pwm_mapping_round_trips() {
        let mut p = crate::Parameters::paper_airframe();
        p.pwm_neutral_us = [1500.0, 1500.0, 900.0, 1500.0, 1100.0];
        let c = Controls::from_pwm_us([1520.0, 1480.0, 1510.0, 1600.0, 1900.0], &p);
        // δ = pwm − neutral: 1510 − 900 = 610 = Col_s (hover collective of the paper).
        assert_eq!(
            c,
            Controls {
                delta_lat: 20.0,
                delta_lon: -20.0,
                delta_col: 610.0,
                delta_ped: 100.0,
                throttle: 800.0
            }
        );
        assert_eq!(c.to_pwm_us(&p), [1520.0, 1480.0, 1510.0, 1600.0, 1900.0]);
        assert_eq!(Controls::from_vector(&c.to_vector()), c);
        // A reversed pedal: the same δ is the width mirrored about the neutral.
        p.pwm_reversed[PED] = true;
        let r = Controls::from_pwm_us([1520.0, 1480.0, 1510.0, 1400.0, 1900.0], &p);
        assert_eq!(r, c);
        assert_eq!(r.to_pwm_us(&p), [1520.0, 1480.0, 1510.0, 1400.0, 1900.0]);
    }

    #[test]
    fn tail_gyro_is_a_2hz_first_order_lag() {
        // After one time constant τ = 1/(2π·2) ≈ 0.0796 s the step response is 1 − e⁻¹ ≈ 0.632.
        let mut g = TailGyro::new(2.0, 0.0);
        let tau = 1.0 / (2.0 * core::f64::consts::PI * 2.0);
        let n = 1000;
        let mut y = 0.0;
        for _ in 0..n {
            y = g.step(100.0, 0.0, tau / n as f64);
        }
        assert!((y - 100.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-9);
        // Feedforward adds K_r·r directly.
        let mut g = TailGyro::new(2.0, -50.0);
        assert_eq!(g.step(0.0, 0.5, 0.01), -25.0);
        assert_eq!(g.step(10.0, 0.0, 0.0), 0.0);
    }
}
