//! The truth: the helicopter model family of `heli-model` with its **own** parameters (a fixed,
//! seed-derived perturbation of [`Parameters::paper_airframe`]), servos, the tail gyro, wind and
//! turbulence entering as a drag force and torque, and the landing-gear contact.
//!
//! Integration: [`heli_model::rk4_step`] at [`TruthConfig::rate_hz`] (default 1 kHz; a
//! [`Truth::step`] longer than one period is split into equal sub-steps).
//!
//! Per sub-step, in this order:
//! 1. servos: commanded width → first-order lag (τ) with a rate limit, per channel; the pedal
//!    command goes through the tail gyro first ([`TailGyro`]: 2 Hz low-pass on the order plus the
//!    yaw-rate feedforward, §4.5) and its output drives the tail servo, whose position is δ_ped;
//! 2. wind: the air velocity (mean + Dryden gust) at the current height; the body's velocity
//!    relative to the air gives the quadratic fuselage drag F and the torque r_cp × F, written into
//!    the unknown-force and unknown-torque states (held there, not left to decay);
//! 3. ground: on the ground, lift-off when the flight-mode vertical acceleration points up (thrust
//!    above weight); in flight, touchdown when the CG reaches the gear height while descending;
//! 4. RK4 with the model's `on_ground` mode.

use heli_model::{state, trim, Controls, Parameters, State23, TailGyro};
use nalgebra::{UnitQuaternion, Vector3};

use crate::rng::Rng;
use crate::wind::{drag_force, Wind, WindConfig};

/// Relative (or, for `x_h_m`, absolute) half-widths of the uniform perturbation of each parameter.
/// A parameter p becomes p·(1 + tol·u), u uniform in [−1, 1], one u per parameter from the seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances {
    /// Mass, relative. Default 0.05 (fuel, payload, batteries).
    pub mass: f64,
    /// Each diagonal inertia, relative (independently). Default 0.10 (CATIA vs real).
    pub inertia: f64,
    /// Hub height h, relative. Default 0.10.
    pub h: f64,
    /// CG offset x_h, absolute \[m\]. Default 0.005 (5 mm of 19 mm).
    pub x_h_m: f64,
    /// Rotor speed ω, relative. Default 0.05 (governor setting).
    pub omega: f64,
    /// Hub stiffness k_β, relative. Default 0.15.
    pub k_beta: f64,
    /// Flapping time constant τ_f, relative. Default 0.15.
    pub tau_f: f64,
    /// Bell-bar time constant τ_s, relative. Default 0.15.
    pub tau_s: f64,
    /// Lock number γ and blade inertia I_β, relative. Default 0.10.
    pub gamma_i_beta: f64,
    /// Rotor inertia C_r, relative. Default 0.15.
    pub c_r: f64,
    /// Cyclic gains A_lon, B_lat, C_lon, D_lat and mixer gains K_c, K_d, relative. Default 0.10.
    pub cyclic_gains: f64,
    /// Collective effectiveness Z_col, relative. Default 0.15 (derived, not identified).
    pub z_col: f64,
    /// Hover collective Col_s, relative. Default 0.05 (identified in the paper).
    pub col_s: f64,
    /// Ground-effect collective Col_GE and length Z_GE, relative. Default 0.10.
    pub ground_effect: f64,
    /// Tail effectiveness Y_ped, relative. Default 0.10.
    pub y_ped: f64,
    /// Hover pedal δ_peds, relative. Default 0.15.
    pub delta_peds: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self {
            mass: 0.05,
            inertia: 0.10,
            h: 0.10,
            x_h_m: 0.005,
            omega: 0.05,
            k_beta: 0.15,
            tau_f: 0.15,
            tau_s: 0.15,
            gamma_i_beta: 0.10,
            c_r: 0.15,
            cyclic_gains: 0.10,
            z_col: 0.15,
            col_s: 0.05,
            ground_effect: 0.10,
            y_ped: 0.10,
            delta_peds: 0.15,
        }
    }
}

impl Tolerances {
    /// No perturbation at all (truth = the paper airframe).
    pub fn none() -> Self {
        Self {
            mass: 0.0,
            inertia: 0.0,
            h: 0.0,
            x_h_m: 0.0,
            omega: 0.0,
            k_beta: 0.0,
            tau_f: 0.0,
            tau_s: 0.0,
            gamma_i_beta: 0.0,
            c_r: 0.0,
            cyclic_gains: 0.0,
            z_col: 0.0,
            col_s: 0.0,
            ground_effect: 0.0,
            y_ped: 0.0,
            delta_peds: 0.0,
        }
    }
}

/// The true parameters: `nominal` perturbed by `tol`, deterministically for `seed`. The draw order is
/// fixed (one uniform per field, in declaration order), so a seed always gives the same airframe.
pub fn perturbed_parameters(nominal: &Parameters, tol: &Tolerances, seed: u64) -> Parameters {
    let mut rng = Rng::stream(seed, 0x5452_5554);
    let mut f = |v: f64, t: f64| v * (1.0 + t * rng.uniform_in(-1.0, 1.0));
    let mut p = *nominal;
    p.mass = f(p.mass, tol.mass);
    for i in 0..3 {
        p.inertia[(i, i)] = f(p.inertia[(i, i)], tol.inertia);
    }
    p.h = f(p.h, tol.h);
    p.omega = f(p.omega, tol.omega);
    p.k_beta = f(p.k_beta, tol.k_beta);
    p.tau_f = f(p.tau_f, tol.tau_f);
    p.tau_s = f(p.tau_s, tol.tau_s);
    p.gamma = f(p.gamma, tol.gamma_i_beta);
    p.i_beta = f(p.i_beta, tol.gamma_i_beta);
    p.c_r = f(p.c_r, tol.c_r);
    p.a_lon = f(p.a_lon, tol.cyclic_gains);
    p.b_lat = f(p.b_lat, tol.cyclic_gains);
    p.c_lon = f(p.c_lon, tol.cyclic_gains);
    p.d_lat = f(p.d_lat, tol.cyclic_gains);
    p.k_c = f(p.k_c, tol.cyclic_gains);
    p.k_d = f(p.k_d, tol.cyclic_gains);
    p.z_col = f(p.z_col, tol.z_col);
    p.col_s = f(p.col_s, tol.col_s);
    p.col_ge = f(p.col_ge, tol.ground_effect);
    p.z_ge = f(p.z_ge, tol.ground_effect);
    p.y_ped = f(p.y_ped, tol.y_ped);
    p.delta_peds = f(p.delta_peds, tol.delta_peds);
    // Absolute perturbation of the CG offset.
    p.x_h += tol.x_h_m * rng.uniform_in(-1.0, 1.0);
    p
}

/// Servo model, the same for every channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoConfig {
    /// First-order lag time constant \[s\]. Default 0.05.
    pub tau_s: f64,
    /// Rate limit \[µs/s\] of the output width. Default 5000 (≈ 0.12 s per 60° for a ≈ 90°/1000 µs
    /// servo: a standard analogue servo).
    pub rate_limit_us_per_s: f64,
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self {
            tau_s: 0.05,
            rate_limit_us_per_s: 5000.0,
        }
    }
}

/// One servo: first-order lag (discretised exactly) followed by a rate limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Servo {
    /// Settings.
    pub config: ServoConfig,
    /// Actual output width \[µs\].
    pub position_us: f64,
}

impl Servo {
    /// A servo at `position_us`.
    pub fn new(config: ServoConfig, position_us: f64) -> Self {
        Self {
            config,
            position_us,
        }
    }
    /// Advances by `dt` \[s\] towards `command_us`; returns the new position.
    pub fn step(&mut self, command_us: f64, dt: f64) -> f64 {
        if dt > 0.0 && command_us.is_finite() {
            let alpha = 1.0 - (-dt / self.config.tau_s).exp();
            let max = self.config.rate_limit_us_per_s * dt;
            self.position_us += (alpha * (command_us - self.position_us)).clamp(-max, max);
        }
        self.position_us
    }
}

/// How the truth starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Initial {
    /// At rest on the gear, level, at NED (north, east) with heading `yaw_rad`; servos at the given
    /// widths (default: collective at its neutral, everything else neutral).
    OnGround {
        /// North, east of the CG \[m\].
        north_east_m: [f64; 2],
        /// Heading ψ \[rad\].
        yaw_rad: f64,
    },
    /// In hover trim (true parameters, calm air) at `position_ned` with heading `yaw_rad`; servos and
    /// the tail gyro at their trim values.
    Hover {
        /// NED position of the CG \[m\] (z negative above the ground).
        position_ned: [f64; 3],
        /// Heading ψ \[rad\].
        yaw_rad: f64,
    },
}

/// Settings of the truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthConfig {
    /// Seed of the parameter perturbation and the turbulence.
    pub seed: u64,
    /// Nominal parameters (what the filter is told). Default [`Parameters::paper_airframe`].
    pub nominal: Parameters,
    /// Perturbation half-widths. Default [`Tolerances::default`].
    pub tolerances: Tolerances,
    /// Integration rate \[Hz\] (≥ 500). Default 1000.
    pub rate_hz: f64,
    /// Servos. Default [`ServoConfig::default`].
    pub servo: ServoConfig,
    /// Tail gyro cut-off \[Hz\]. Default 2 (§4.5).
    pub tail_gyro_cutoff_hz: f64,
    /// Tail gyro yaw-rate feedforward [µs per rad/s]. Default 60 (with N_ped ≈ −0.032 N·m/µs and
    /// I_zz 0.28 kg·m², a yaw-rate time constant of ≈ 0.15 s; positive opposes r since N_ped < 0).
    pub tail_gyro_rate_gain: f64,
    /// Wind and drag. Default [`WindConfig::default`] (20 km/h from the west, Dryden on).
    pub wind: WindConfig,
    /// Initial condition. Default on the ground at the origin, heading north.
    pub initial: Initial,
}

impl Default for TruthConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            nominal: Parameters::paper_airframe(),
            tolerances: Tolerances::default(),
            rate_hz: 1000.0,
            servo: ServoConfig::default(),
            tail_gyro_cutoff_hz: 2.0,
            tail_gyro_rate_gain: 60.0,
            wind: WindConfig::default(),
            initial: Initial::OnGround {
                north_east_m: [0.0, 0.0],
                yaw_rad: 0.0,
            },
        }
    }
}

/// Why the truth could not be built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TruthError {
    /// The truth rate is below 500 Hz or not finite.
    Rate(f64),
    /// The perturbed parameters have no hover trim (or are invalid).
    Trim(trim::TrimError),
}

impl core::fmt::Display for TruthError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            TruthError::Rate(r) => write!(f, "truth rate {r} Hz: must be at least 500 Hz"),
            TruthError::Trim(e) => write!(f, "truth parameters: {e}"),
        }
    }
}

impl std::error::Error for TruthError {}

/// The true helicopter.
#[derive(Debug, Clone)]
pub struct Truth {
    config: TruthConfig,
    p: Parameters,
    x: State23,
    on_ground: bool,
    servos: [Servo; 5],
    gyro: TailGyro,
    wind: Wind,
    air_ned: Vector3<f64>,
    controls: Controls,
    specific_force: Vector3<f64>,
    t_ns: u64,
    trim_pwm: [f64; 5],
}

impl Truth {
    /// Builds the truth (true parameters drawn from the seed).
    pub fn new(config: TruthConfig) -> Result<Self, TruthError> {
        if !(config.rate_hz.is_finite() && config.rate_hz >= 500.0) {
            return Err(TruthError::Rate(config.rate_hz));
        }
        let p = perturbed_parameters(&config.nominal, &config.tolerances, config.seed);
        // The hover trim out of ground effect also validates the parameters.
        let hover = trim::hover_trim(&p, Vector3::new(0.0, 0.0, p.z_ground - 20.0), 0.0)
            .map_err(TruthError::Trim)?;
        let trim_pwm = hover.controls.to_pwm_us(&p);
        let neutral = p.pwm_neutral_us;
        let (x, on_ground, widths, gyro_filtered) = match config.initial {
            Initial::OnGround {
                north_east_m,
                yaw_rad,
            } => {
                let mut x = State23(nalgebra::SVector::zeros());
                x.0[state::X] = north_east_m[0];
                x.0[state::Y] = north_east_m[1];
                x.0[state::Z] = p.z_ground;
                x.set_quaternion(UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad));
                (x, true, neutral, 0.0)
            }
            Initial::Hover {
                position_ned,
                yaw_rad,
            } => {
                let h = trim::hover_trim(&p, Vector3::from(position_ned), yaw_rad)
                    .map_err(TruthError::Trim)?;
                let w = h.controls.to_pwm_us(&p);
                (h.state, false, w, h.controls.delta_ped)
            }
        };
        let servos = widths.map(|w| Servo::new(config.servo, w));
        let mut gyro = TailGyro::new(config.tail_gyro_cutoff_hz, config.tail_gyro_rate_gain);
        gyro.filtered = gyro_filtered;
        let controls = Controls::from_pwm_us(widths, &p);
        let mut t = Self {
            config,
            p,
            x,
            on_ground,
            servos,
            gyro,
            wind: Wind::new(config.wind, config.seed),
            air_ned: config.wind.mean_ned(),
            controls,
            specific_force: Vector3::zeros(),
            t_ns: 0,
            trim_pwm,
        };
        t.specific_force = heli_model::specific_force(&t.x, &t.controls, &t.p, t.on_ground);
        Ok(t)
    }

    /// Advances the truth by `dt` \[s\] with the commanded servo widths \[µs\] (lat, lon, col, ped,
    /// throttle) held. The pedal width is the tail gyro's input. Split into sub-steps of at most
    /// 1/rate_hz. Non-positive or non-finite `dt` does nothing.
    pub fn step(&mut self, dt: f64, commanded_pwm_us: [f64; 5]) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let n = (dt * self.config.rate_hz - 1e-9).ceil().max(1.0) as usize;
        let h = dt / n as f64;
        for _ in 0..n {
            self.substep(h, &commanded_pwm_us);
        }
        self.t_ns += (dt * 1e9).round() as u64;
    }

    fn substep(&mut self, h: f64, cmd: &[f64; 5]) {
        use heli_model::controls::{COL, LAT, LON, PED, THROTTLE};
        let mut actual = [0.0; 5];
        for k in [LAT, LON, COL, THROTTLE] {
            actual[k] = self.servos[k].step(cmd[k], h);
        }
        let order = self.p.delta_of_pwm(PED, cmd[PED]);
        let gyro_out = self.gyro.step(order, self.x.0[state::R], h);
        actual[PED] = self.servos[PED].step(self.p.pwm_of_delta(PED, gyro_out), h);
        self.controls = Controls::from_pwm_us(actual, &self.p);

        // Wind → drag force and torque, held in the unknown-input states.
        let height = self.height_above_ground();
        self.air_ned = self.wind.step(h, height);
        self.apply_wind();

        // Ground contact.
        if self.on_ground {
            let f = heli_model::derivative(&self.x, &self.controls, &self.p, false);
            let q = self.x.quaternion();
            let w_x_v = self.x.rates().cross(&self.x.velocity_body());
            let a_body = Vector3::new(f[state::U], f[state::V], f[state::W]) + w_x_v;
            if (q * a_body).z < 0.0 {
                self.on_ground = false;
            }
        }
        self.x = heli_model::rk4_step(&self.x, &self.controls, &self.p, h, self.on_ground);
        if self.on_ground {
            self.hold_on_ground(h);
        } else if self.x.0[state::Z] >= self.p.z_ground && self.velocity_ned().z >= 0.0 {
            // Touchdown: the gear stops the descent.
            self.on_ground = true;
            let q = self.x.quaternion();
            let mut v = q * self.x.velocity_body();
            v.z = 0.0;
            self.x.set_velocity_body(q.inverse() * v);
            self.hold_on_ground(h);
        }
        self.apply_wind();
        self.specific_force =
            heli_model::specific_force(&self.x, &self.controls, &self.p, self.on_ground);
    }

    /// On the gear: CG at the gear height, attitude relaxing to level (heading kept) with the model's
    /// τ_ground.
    fn hold_on_ground(&mut self, h: f64) {
        self.x.0[state::Z] = self.p.z_ground;
        let q = self.x.quaternion();
        let (_, _, yaw) = q.euler_angles();
        let level = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        let s = 1.0 - (-h / self.p.tau_ground).exp();
        let q = q.slerp(&level, s);
        self.x.set_quaternion(q);
    }

    fn apply_wind(&mut self) {
        let q = self.x.quaternion();
        let v_air = self.x.velocity_body() - q.inverse() * self.air_ned;
        let f = drag_force(&self.config.wind, &v_air);
        let r = Vector3::from(self.config.wind.centre_of_pressure_m);
        let g = r.cross(&f);
        for i in 0..3 {
            self.x.0[state::FUX + i] = f[i];
            self.x.0[state::GUX + i] = g[i];
        }
    }

    /// The full true state (unknown-force/torque states = the wind's drag force and torque).
    pub fn state(&self) -> &State23 {
        &self.x
    }
    /// The true parameters. For tests and logs only: the filter must be given the nominal ones.
    pub fn parameters(&self) -> &Parameters {
        &self.p
    }
    /// The settings.
    pub fn config(&self) -> &TruthConfig {
        &self.config
    }
    /// True time since the start \[ns\].
    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }
    /// True time since the start \[s\].
    pub fn time_s(&self) -> f64 {
        self.t_ns as f64 * 1e-9
    }
    /// NED position of the CG \[m\].
    pub fn position_ned(&self) -> Vector3<f64> {
        self.x.position()
    }
    /// Velocity relative to the ground in NED \[m/s\].
    pub fn velocity_ned(&self) -> Vector3<f64> {
        self.x.quaternion() * self.x.velocity_body()
    }
    /// Attitude body → NED.
    pub fn attitude(&self) -> UnitQuaternion<f64> {
        self.x.quaternion()
    }
    /// Body rates p, q, r \[rad/s\].
    pub fn body_rates(&self) -> Vector3<f64> {
        self.x.rates()
    }
    /// Specific force at the IMU \[m/s²\], body axes. The IMU is taken at the CG (no lever arm).
    pub fn specific_force_imu(&self) -> Vector3<f64> {
        self.specific_force
    }
    /// Height of the CG above its resting height on the gear \[m\] (0 on the ground).
    pub fn height_above_ground(&self) -> f64 {
        self.p.z_ground - self.x.0[state::Z]
    }
    /// The gear carries the helicopter (landing switches closed).
    pub fn on_ground(&self) -> bool {
        self.on_ground
    }
    /// The controls actually applied (servo outputs, δ_ped after the tail gyro and servo).
    pub fn controls(&self) -> Controls {
        self.controls
    }
    /// The servo output widths \[µs\] (lat, lon, col, ped, throttle).
    pub fn servo_pwm_us(&self) -> [f64; 5] {
        self.servos.map(|s| s.position_us)
    }
    /// Air velocity (mean wind + gust) in NED \[m/s\].
    pub fn air_velocity_ned(&self) -> Vector3<f64> {
        self.air_ned
    }
    /// Drag force on the body from the relative wind \[N\], body axes.
    pub fn wind_force_body(&self) -> Vector3<f64> {
        self.x.unknown_force()
    }
    /// Commanded widths \[µs\] that hold the true hover trim out of ground effect in calm air (for
    /// tests; a controller must find its own).
    pub fn hover_trim_pwm_us(&self) -> [f64; 5] {
        self.trim_pwm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn calm(initial: Initial) -> TruthConfig {
        TruthConfig {
            wind: WindConfig::calm(),
            initial,
            ..TruthConfig::default()
        }
    }

    #[test]
    fn perturbation_is_within_tolerance_and_seeded() {
        let nom = Parameters::paper_airframe();
        let tol = Tolerances::default();
        let a = perturbed_parameters(&nom, &tol, 5);
        assert_eq!(a, perturbed_parameters(&nom, &tol, 5));
        assert_ne!(a, perturbed_parameters(&nom, &tol, 6));
        assert!(a != nom);
        assert!((a.mass / nom.mass - 1.0).abs() <= tol.mass);
        assert!((a.z_col / nom.z_col - 1.0).abs() <= tol.z_col);
        assert!((a.col_s / nom.col_s - 1.0).abs() <= tol.col_s);
        assert!((a.inertia[(2, 2)] / nom.inertia[(2, 2)] - 1.0).abs() <= tol.inertia);
        assert!((a.x_h - nom.x_h).abs() <= tol.x_h_m);
        assert_eq!(
            perturbed_parameters(&nom, &Tolerances::none(), 5),
            nom,
            "zero tolerances give the nominal airframe"
        );
    }

    #[test]
    fn hover_trim_holds_in_calm_air_with_the_true_parameters() {
        let pos = [0.0, 0.0, -20.0];
        let mut t = Truth::new(calm(Initial::Hover {
            position_ned: pos,
            yaw_rad: 0.3,
        }))
        .unwrap();
        assert!(t.parameters() != &Parameters::paper_airframe());
        let cmd = t.hover_trim_pwm_us();
        for _ in 0..10_000 {
            t.step(0.001, cmd);
        }
        // 10 s open loop around an unstable equilibrium: the drift comes only from rounding.
        let d = (t.position_ned() - Vector3::from(pos)).norm();
        println!(
            "hover trim, 10 s open loop: drift {d:.2e} m, speed {:.2e} m/s",
            t.velocity_ned().norm()
        );
        assert!(d < 1e-6, "drift {d} m");
        assert!(t.velocity_ned().norm() < 1e-6);
        assert!(!t.on_ground());
        assert!((t.specific_force_imu().norm() - t.parameters().g).abs() < 1e-6);
    }

    #[test]
    fn wind_force_for_20_kmh_is_half_rho_v2_s() {
        let mut cfg = calm(Initial::Hover {
            position_ned: [0.0, 0.0, -20.0],
            yaw_rad: 0.0,
        });
        cfg.wind = WindConfig {
            turbulence: false,
            from_deg: 0.0, // from the north: air moving south, body at rest faces north
            ..WindConfig::default()
        };
        let mut t = Truth::new(cfg).unwrap();
        let cmd = t.hover_trim_pwm_us();
        t.step(0.001, cmd);
        let f = t.wind_force_body();
        let v = 20.0 / 3.6;
        // Head wind on Sx: the body moves forward through the air, the drag pushes it back (−x).
        let expected = -0.5 * 1.225 * v * v * 0.1;
        // The attitude at trim is within a few degrees of level, which spreads a little onto y, z.
        assert!(
            (f.x - expected).abs() / expected < 0.01,
            "{f} vs {expected}"
        );
        assert!((expected + 1.890).abs() < 0.001);
        // Side wind on Sy: heading east, wind from the north is from the left.
        cfg.initial = Initial::Hover {
            position_ned: [0.0, 0.0, -20.0],
            yaw_rad: core::f64::consts::FRAC_PI_2,
        };
        let mut t = Truth::new(cfg).unwrap();
        t.step(0.001, cmd);
        let fy = t.wind_force_body().y;
        let expected_y = 0.5 * 1.225 * v * v * 0.22;
        assert!(
            (fy - expected_y).abs() / expected_y < 0.02,
            "{fy} vs {expected_y}"
        );
    }

    #[test]
    fn ground_contact_take_off_and_landing() {
        let mut t = Truth::new(calm(Initial::OnGround {
            north_east_m: [1.0, 2.0],
            yaw_rad: 0.5,
        }))
        .unwrap();
        let trim = t.hover_trim_pwm_us();
        let neutral = t.parameters().pwm_neutral_us;
        // Idle collective: stays on the gear, the accelerometer reads −g on z.
        for _ in 0..1000 {
            t.step(0.001, neutral);
        }
        assert!(t.on_ground());
        assert_eq!(t.height_above_ground(), 0.0);
        assert!((t.specific_force_imu() - Vector3::new(0.0, 0.0, -t.parameters().g)).norm() < 1e-9);
        // More collective than hover: lifts off and climbs.
        let mut up = trim;
        up[2] += 60.0;
        for _ in 0..1000 {
            t.step(0.001, up);
        }
        assert!(!t.on_ground());
        let h = t.height_above_ground();
        assert!(h > 0.3, "height {h}");
        // Less collective: descends and lands, comes to rest on the gear.
        // (−300 µs: more than the ground effect's Z_col·Col_GE can hold up.)
        let mut down = trim;
        down[2] -= 300.0;
        let mut landed = false;
        for _ in 0..5000 {
            t.step(0.001, down);
            if t.on_ground() {
                landed = true;
                break;
            }
        }
        assert!(
            landed,
            "height {} attitude {:?}",
            t.height_above_ground(),
            t.attitude().euler_angles()
        );
        for _ in 0..2000 {
            t.step(0.001, neutral);
        }
        assert!(t.on_ground() && t.height_above_ground() == 0.0);
        assert!(t.velocity_ned().norm() < 0.01);
        let (r, p, _) = t.attitude().euler_angles();
        assert!(r.abs() < 1e-3 && p.abs() < 1e-3);
    }

    #[test]
    fn servo_lags_and_is_rate_limited() {
        let mut s = Servo::new(ServoConfig::default(), 1500.0);
        // 10 µs step: lag only, 1 − e⁻¹ after τ.
        for _ in 0..50 {
            s.step(1510.0, 0.001);
        }
        assert!((s.position_us - 1500.0 - 10.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-9);
        // 500 µs step: rate limited to 5 µs per ms at first.
        let mut s = Servo::new(ServoConfig::default(), 1000.0);
        s.step(1500.0, 0.001);
        assert!((s.position_us - 1005.0).abs() < 1e-12);
    }
}
