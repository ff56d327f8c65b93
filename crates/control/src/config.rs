//! Configuration: LQR weights and actuator/envelope limits, with their defaults and validation.

use heli_model::controls::N_CONTROLS;

/// LQR weights: the diagonal of Q (per reduced state, in named groups) and of R (per input).
///
/// The defaults follow Bryson's rule, Q_ii = 1/x_max², R_jj = 1/u_max², with the "acceptable
/// excursions" given on each field. See `docs/control.md` for the reasons.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights {
    /// Position error, heading frame x, y and down [1/m²]. Default 1/(0.7 m)² horizontally,
    /// 1/(0.5 m)² vertically.
    pub position: [f64; 3],
    /// Body velocity u, v, w [1/(m/s)²]. Default 1/(1 m/s)².
    pub velocity: [f64; 3],
    /// Attitude error roll, pitch, yaw [1/rad²]. Default 1/(0.2 rad)² for roll and pitch (they
    /// are the means of moving horizontally), 1/(0.1 rad)² for yaw.
    pub attitude: [f64; 3],
    /// Body rates p, q, r [1/(rad/s)²]. Default 1/(1 rad/s)².
    pub rates: [f64; 3],
    /// Rotor states a, b, c, d [1/rad²]. Default 0: they are fast, stable and not measured
    /// directly; weighting them only slows the attitude loop.
    pub rotor: [f64; 4],
    /// Integral of the position error (x, y, down) [1/(m·s)²], or `None` for no integral action
    /// (a 16-state design whose gains on the integrators are zero). Default
    /// `Some` 1/(2 m·s)² horizontally and 1/(1 m·s)² vertically. Every entry must be > 0 when
    /// enabled: an unweighted integrator is an undetectable mode on the unit circle.
    pub integral: Option<[f64; 3]>,
    /// Inputs δ_lat, δ_lon, δ_col, δ_ped [1/µs²]. Default 1/(150 µs)² on the cyclic,
    /// 1/(100 µs)² on the collective and the pedal.
    pub input: [f64; 4],
}

fn bryson(x: f64) -> f64 {
    1.0 / (x * x)
}

impl Default for Weights {
    fn default() -> Self {
        Self {
            position: [bryson(0.7), bryson(0.7), bryson(0.5)],
            velocity: [bryson(1.0); 3],
            attitude: [bryson(0.2), bryson(0.2), bryson(0.1)],
            rates: [bryson(1.0); 3],
            rotor: [0.0; 4],
            integral: Some([bryson(2.0), bryson(2.0), bryson(1.0)]),
            input: [bryson(150.0), bryson(150.0), bryson(100.0), bryson(100.0)],
        }
    }
}

impl Weights {
    /// The Q diagonal in reduced-state order (16 or 19 entries).
    pub fn q_diagonal(&self) -> Vec<f64> {
        let mut d = Vec::with_capacity(19);
        d.extend_from_slice(&self.position);
        d.extend_from_slice(&self.velocity);
        d.extend_from_slice(&self.attitude);
        d.extend_from_slice(&self.rates);
        d.extend_from_slice(&self.rotor);
        if let Some(i) = self.integral {
            d.extend_from_slice(&i);
        }
        d
    }

    /// Checks Q ≥ 0 and finite, integral weights > 0 when enabled, R > 0 and finite.
    pub fn validate(&self) -> Result<(), &'static str> {
        if !self.q_diagonal().iter().all(|v| v.is_finite() && *v >= 0.0) {
            return Err("Q weights must be finite and >= 0");
        }
        if let Some(i) = self.integral {
            if !i.iter().all(|v| *v > 0.0) {
                return Err("integral weights must be > 0 when integral action is enabled");
            }
        }
        if !self.input.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err("R weights must be finite and > 0");
        }
        Ok(())
    }
}

/// The actuator dynamics between the controller's output and the model's δ, which the LQR design
/// includes (see `docs/control.md`, "Actuator dynamics").
///
/// The model's inputs are the servo *positions* (and, for the pedal, the tail gyro's *output*,
/// §4.5), but the controller commands the servo *inputs* (the gyro's *order*). A design that
/// ignores the lag between the two puts the phase margin of the yaw loop below zero: the 2 Hz tail
/// gyro and a 50 ms servo make the LQR's yaw loop oscillate at about 2 Hz. With the lags in the
/// design model, the controller carries their states (computed from its own outputs; nothing is
/// measured) and the gain accounts for them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuatorModel {
    /// First-order time constant of the servos on lat, lon, col and ped \[s\], or `None` for
    /// servos that follow their input at once. Default 50 ms: an ordinary analogue servo
    /// (≈ 0.12 s per 60°); assumed, to identify.
    pub servo_tau_s: Option<f64>,
    /// Cut-off of the tail gyro's low-pass on the pedal order \[Hz\], or `None` for a pedal that
    /// drives the tail servo directly. Default 2 Hz (paper §4.5: "a 2 Hz low pass filter on the
    /// pilot's orders with a feedforward on the tail rate-gyroscope"). The gyro's rate feedforward
    /// is left out of the design: its gain is not published, it only adds yaw damping, and the
    /// design is checked against 0 … 120 µs/(rad/s) of it.
    pub tail_gyro_cutoff_hz: Option<f64>,
}

impl Default for ActuatorModel {
    fn default() -> Self {
        Self {
            servo_tau_s: Some(0.05),
            tail_gyro_cutoff_hz: Some(2.0),
        }
    }
}

impl ActuatorModel {
    /// No actuator dynamics: the command is the model's δ (the design before the actuator states
    /// were added; for tests against an ideal plant).
    pub const IDEAL: Self = Self {
        servo_tau_s: None,
        tail_gyro_cutoff_hz: None,
    };

    /// Checks that every time constant and cut-off given is finite and > 0.
    pub fn validate(&self) -> Result<(), &'static str> {
        for v in [self.servo_tau_s, self.tail_gyro_cutoff_hz]
            .into_iter()
            .flatten()
        {
            if !(v.is_finite() && v > 0.0) {
                return Err("actuator time constants and cut-offs must be finite and > 0");
            }
        }
        Ok(())
    }
}

/// Actuator limits, the sanity-gate envelope, and the two fixed commands (flight throttle and
/// the on-ground idle command). PWM widths in µs, channel order lat, lon, col, ped, throttle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Minimum PWM width per channel \[µs\]. Default [1000, 1000, 1000, 1000, 1000].
    pub pwm_min_us: [f64; N_CONTROLS],
    /// Maximum PWM width per channel \[µs\]. Default [2000; 5].
    pub pwm_max_us: [f64; N_CONTROLS],
    /// Maximum slew per channel [µs/s]. Default 4000 on lat, lon, col and ped (a 1000 µs
    /// full-range swing in 0.25 s, slower than a standard servo's ≈ 0.2 s/60° so the servo never
    /// lags), 500 on the throttle (engine spool-up).
    pub rate_us_per_s: [f64; N_CONTROLS],
    /// Envelope: maximum distance from the hover point \[m\]. Default 20.
    pub max_position_error_m: f64,
    /// Envelope: maximum tilt of the body z axis from the vertical \[rad\]. Default 30°.
    pub max_tilt_rad: f64,
    /// Envelope: maximum speed [m/s]. Default 10.
    pub max_speed_m_s: f64,
    /// Envelope: maximum |Ω| [rad/s]. Default 3 (≈ 170°/s).
    pub max_rate_rad_s: f64,
    /// Anti-windup clamp on each position-error integrator [m·s]. Default 20.
    pub integral_limit_m_s: f64,
    /// Throttle in flight \[µs\]: constant, the engine governor / throttle curve holds ω (the
    /// model has ω as a parameter and no throttle input). Default 1800.
    pub throttle_flight_us: f64,
    /// The command held on the ground (landing switches closed) \[µs\]: cyclic and pedal neutral,
    /// collective low, throttle idle. Default [1500, 1500, 1000, 1500, 1100].
    pub ground_pwm_us: [f64; N_CONTROLS],
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            pwm_min_us: [1000.0; N_CONTROLS],
            pwm_max_us: [2000.0; N_CONTROLS],
            rate_us_per_s: [4000.0, 4000.0, 4000.0, 4000.0, 500.0],
            max_position_error_m: 20.0,
            max_tilt_rad: 30f64.to_radians(),
            max_speed_m_s: 10.0,
            max_rate_rad_s: 3.0,
            integral_limit_m_s: 20.0,
            throttle_flight_us: 1800.0,
            ground_pwm_us: [1500.0, 1500.0, 1000.0, 1500.0, 1100.0],
        }
    }
}

impl Limits {
    /// These limits with the fixed commands (on the ground, the flight throttle) carried over to
    /// `airframe`'s trims and senses: the defaults are the paper airframe's widths (collective
    /// 100 µs above its neutral, throttle at idle, 700 µs above it in flight), kept as controls.
    pub fn for_airframe(self, airframe: &heli_model::Parameters) -> Self {
        use heli_model::controls::THROTTLE;
        let paper = heli_model::Parameters::paper_airframe();
        let carry = |k: usize, w: f64| airframe.pwm_of_delta(k, paper.delta_of_pwm(k, w));
        Self {
            ground_pwm_us: core::array::from_fn(|k| carry(k, self.ground_pwm_us[k])),
            throttle_flight_us: carry(THROTTLE, self.throttle_flight_us),
            ..self
        }
    }

    /// Checks that every value is finite, 0 ≤ min < max ≤ 65535, rates and envelopes > 0, and
    /// the fixed commands lie within [min, max].
    pub fn validate(&self) -> Result<(), &'static str> {
        for k in 0..N_CONTROLS {
            let (lo, hi) = (self.pwm_min_us[k], self.pwm_max_us[k]);
            if !(lo.is_finite() && hi.is_finite() && lo >= 0.0 && lo < hi && hi <= 65535.0) {
                return Err("PWM limits must satisfy 0 <= min < max <= 65535");
            }
            if !(self.rate_us_per_s[k].is_finite() && self.rate_us_per_s[k] > 0.0) {
                return Err("rate limits must be finite and > 0");
            }
            let g = self.ground_pwm_us[k];
            if !(g >= lo && g <= hi) {
                return Err("on-ground command must lie within the PWM limits");
            }
        }
        let t = self.throttle_flight_us;
        if !(t >= self.pwm_min_us[4] && t <= self.pwm_max_us[4]) {
            return Err("flight throttle must lie within the throttle PWM limits");
        }
        for v in [
            self.max_position_error_m,
            self.max_tilt_rad,
            self.max_speed_m_s,
            self.max_rate_rad_s,
            self.integral_limit_m_s,
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err("envelope limits must be finite and > 0");
            }
        }
        Ok(())
    }
}
