//! The hover controller: LQR design at start-up, then per-cycle gated state feedback with
//! saturation and rate limits, and an on-ground mode.

use heli_model::controls::{Controls, COL, LAT, LON, N_CONTROLS, PED, THROTTLE};
use heli_model::state::State23;
use heli_model::trim::{hover_trim, HoverTrim, TrimError};
use heli_model::Parameters;
use nalgebra::{DMatrix, SMatrix, SVector, Vector3};

use crate::config::{ActuatorModel, Limits, Weights};
use crate::hover::{
    error_state, linearise, reduced, HoverModel, HoverPoint, INPUT_CHANNELS, N_ACTUATOR, N_FULL,
    N_INPUTS, N_REDUCED,
};
use crate::linalg::{discretise_zoh, lqr_gain, solve_dare, spectral_radius, LinalgError};

/// True when `v` is above `max` or NaN (the envelope test; NaN never passes).
fn exceeds(v: f64, max: f64) -> bool {
    v.is_nan() || v > max
}

/// Controller period used for the design \[s\] (the 75 Hz main loop of the paper, §5.1).
pub const DESIGN_TS_S: f64 = 1.0 / 75.0;

/// Why the controller could not be built.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ControlError {
    /// No hover trim (invalid parameters, singular or non-converging trim).
    Trim(TrimError),
    /// The hover point is not finite.
    InvalidHoverPoint,
    /// The weights are unusable (message says which rule).
    InvalidWeights(&'static str),
    /// The limits are unusable (message says which rule).
    InvalidLimits(&'static str),
    /// The actuator model is unusable (message says which rule).
    InvalidActuators(&'static str),
    /// Discretisation, Riccati or eigenvalue computation failed (e.g. the DARE did not converge
    /// because the weights leave a mode undetectable).
    Linalg(LinalgError),
    /// The DARE converged but A_d − B_d K is not strictly stable (a mode on or outside the unit
    /// circle is uncontrollable, or unweighted and marginal).
    NotStabilising {
        /// ρ(A_d − B_d K).
        spectral_radius: f64,
    },
}

impl core::fmt::Display for ControlError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ControlError::Trim(e) => write!(f, "hover trim failed: {e}"),
            ControlError::InvalidHoverPoint => write!(f, "hover point is not finite"),
            ControlError::InvalidWeights(m) => write!(f, "invalid weights: {m}"),
            ControlError::InvalidLimits(m) => write!(f, "invalid limits: {m}"),
            ControlError::InvalidActuators(m) => write!(f, "invalid actuator model: {m}"),
            ControlError::Linalg(e) => write!(f, "LQR design failed: {e}"),
            ControlError::NotStabilising { spectral_radius } => write!(
                f,
                "LQR gain does not stabilise the model (spectral radius {spectral_radius})"
            ),
        }
    }
}

impl std::error::Error for ControlError {}

impl From<LinalgError> for ControlError {
    fn from(e: LinalgError) -> Self {
        ControlError::Linalg(e)
    }
}

/// Why the controller refuses to command and asks for the failsafe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FailsafeReason {
    /// The caller flagged the estimate unhealthy (e.g. EKF divergence, stale sensors).
    Unhealthy,
    /// The estimate contains NaN or ∞.
    NonFiniteEstimate,
    /// The estimate's quaternion norm is outside [0.5, 2] (not an attitude).
    InvalidQuaternion,
    /// `dt_s` is negative or not finite.
    InvalidTimeStep,
    /// Distance from the hover point beyond the envelope \[m\].
    PositionEnvelope(f64),
    /// Tilt beyond the envelope \[rad\].
    TiltEnvelope(f64),
    /// Speed beyond the envelope [m/s].
    SpeedEnvelope(f64),
    /// Body rate beyond the envelope [rad/s].
    RateEnvelope(f64),
    /// The gain product K·x is not finite.
    NonFiniteCommand,
}

/// One cycle's output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ControlOutput {
    /// Send this command. `controls` are the model's δ (PWM offsets from
    /// `Parameters::pwm_neutral_us`, after saturation and rate limits); `pwm_us` are the same
    /// widths rounded to the nearest µs.
    Command {
        /// δ per channel [µs offset].
        controls: Controls,
        /// PWM widths \[µs\], channel order lat, lon, col, ped, throttle.
        pwm_us: [u16; N_CONTROLS],
    },
    /// Do not command; hand over to the failsafe (MCU / safety pilot).
    RequestFailsafe(FailsafeReason),
}

/// What the last [`HoverController::command`] did (for logging and tests).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Diagnostics {
    /// Per channel: the requested width was outside [min, max] (the output is clipped).
    pub saturated: [bool; N_CONTROLS],
    /// Per channel: the output was slowed by the rate limit.
    pub rate_limited: [bool; N_CONTROLS],
    /// The on-ground command was output.
    pub on_ground: bool,
    /// The reduced error state used (zero on the ground or on failsafe).
    pub error_state: [f64; N_REDUCED],
    /// The unlimited PWM widths the LQR asked for \[µs\].
    pub requested_pwm_us: [f64; N_CONTROLS],
    /// The actuator states the controller carries, δ \[µs offset\]: servo positions lat, lon,
    /// col, ped and the tail gyro's low-pass (see [`ActuatorModel`]).
    pub actuator_us: [f64; N_ACTUATOR],
}

/// The LQR design at the hover point.
#[derive(Clone, Debug, PartialEq)]
pub struct LqrDesign {
    /// Continuous reduced model (16 states, inputs the model's δ).
    pub model: HoverModel,
    /// The actuator dynamics included in the design.
    pub actuators: ActuatorModel,
    /// The design states, in design order, as indices of the full state vector ([`N_FULL`],
    /// [`reduced`]): the 16 physical states, then the integrators (with integral action), then
    /// the actuator states that the actuator model has.
    pub states: Vec<usize>,
    /// Discrete design model A_d (n×n, n = `states.len()`).
    pub a_d: DMatrix<f64>,
    /// Discrete design model B_d (n×4), inputs the commands (servo inputs; the pedal order).
    pub b_d: DMatrix<f64>,
    /// Q (n×n, diagonal).
    pub q: DMatrix<f64>,
    /// R (4×4, diagonal).
    pub r: DMatrix<f64>,
    /// Stabilising DARE solution P (n×n).
    pub p: DMatrix<f64>,
    /// K (4×n) for δu = −K x.
    pub k: DMatrix<f64>,
    /// Doubling iterations used by the DARE.
    pub dare_iterations: usize,
    /// Relative Riccati residual.
    pub dare_residual: f64,
    /// ρ(A_d − B_d K).
    pub spectral_radius: f64,
}

impl LqrDesign {
    /// True when the design includes the three position integrators.
    pub fn has_integral(&self) -> bool {
        self.states.contains(&reduced::IX)
    }
}

/// Servo-position state of each controller input (lat, lon, col, ped).
const SERVO_STATES: [usize; N_INPUTS] = [
    reduced::SERVO_LAT,
    reduced::SERVO_LON,
    reduced::SERVO_COL,
    reduced::SERVO_PED,
];

/// The continuous model with the actuator dynamics: states the 16 physical ones followed by the
/// actuator states of `act` (returned as indices of the full vector, [`reduced`]); inputs the
/// commands (lat, lon, col servo inputs and the pedal order), as µs offsets.
///
/// Each servo is δ̇ = (input − δ)/τ; the tail gyro's low-pass is ḟ = 2πf_c (order − f), and f is
/// the tail servo's input (or δ_ped itself without a servo model). The physical states see the
/// last stage of each chain through the model's B.
pub fn actuated_model(
    model: &HoverModel,
    act: &ActuatorModel,
) -> (DMatrix<f64>, DMatrix<f64>, Vec<usize>) {
    let mut states: Vec<usize> = (0..N_REDUCED).collect();
    if act.servo_tau_s.is_some() {
        states.extend(SERVO_STATES);
    }
    if act.tail_gyro_cutoff_hz.is_some() {
        states.push(reduced::GYRO);
    }
    let n = states.len();
    let at = |slot: usize| states.iter().position(|s| *s == slot);
    let mut f = DMatrix::<f64>::zeros(n, n);
    let mut g = DMatrix::<f64>::zeros(n, N_INPUTS);
    f.view_mut((0, 0), (N_REDUCED, N_REDUCED))
        .copy_from(&model.a);
    let gyro = at(reduced::GYRO);
    if let (Some(i), Some(fc)) = (gyro, act.tail_gyro_cutoff_hz) {
        let w = core::f64::consts::TAU * fc;
        f[(i, i)] = -w;
        g[(i, 3)] = w;
    }
    for c in 0..N_INPUTS {
        // What feeds the channel's servo (or δ itself): the command, or the gyro's low-pass.
        let feed = if c == 3 { gyro } else { None };
        let b = model.b.column(c);
        match (act.servo_tau_s, at(SERVO_STATES[c])) {
            (Some(tau), Some(i)) => {
                f[(i, i)] = -1.0 / tau;
                match feed {
                    Some(j) => f[(i, j)] = 1.0 / tau,
                    None => g[(i, c)] = 1.0 / tau,
                }
                let mut col = f.view_mut((0, i), (N_REDUCED, 1));
                col += b;
            }
            _ => match feed {
                Some(j) => {
                    let mut col = f.view_mut((0, j), (N_REDUCED, 1));
                    col += b;
                }
                None => {
                    let mut col = g.view_mut((0, c), (N_REDUCED, 1));
                    col += b;
                }
            },
        }
    }
    (f, g, states)
}

/// Computes the trim and the LQR design at `hover` (no limits involved), with the default
/// [`ActuatorModel`].
pub fn design(
    params: &Parameters,
    weights: &Weights,
    hover: &HoverPoint,
) -> Result<(HoverTrim, LqrDesign), ControlError> {
    design_with_actuators(params, weights, &ActuatorModel::default(), hover)
}

/// Computes the trim and the LQR design at `hover` with the actuator dynamics `actuators`.
pub fn design_with_actuators(
    params: &Parameters,
    weights: &Weights,
    actuators: &ActuatorModel,
    hover: &HoverPoint,
) -> Result<(HoverTrim, LqrDesign), ControlError> {
    if !(hover.position_ned.iter().all(|v| v.is_finite()) && hover.yaw_rad.is_finite()) {
        return Err(ControlError::InvalidHoverPoint);
    }
    weights.validate().map_err(ControlError::InvalidWeights)?;
    actuators
        .validate()
        .map_err(ControlError::InvalidActuators)?;
    let trim = hover_trim(params, hover.position_ned, hover.yaw_rad).map_err(ControlError::Trim)?;
    let model = linearise(params, &trim, hover.yaw_rad);
    let (fc, gc, cont) = actuated_model(&model, actuators);
    let (adc, bdc) = discretise_zoh(&fc, &gc, DESIGN_TS_S)?;
    // Design order: physical states, integrators, actuator states.
    let mut states: Vec<usize> = (0..N_REDUCED).collect();
    if weights.integral.is_some() {
        states.extend([reduced::IX, reduced::IY, reduced::IZ]);
    }
    states.extend(cont.iter().copied().filter(|s| *s >= N_REDUCED));
    let n = states.len();
    let at = |slot: usize| states.iter().position(|s| *s == slot).unwrap_or(0);
    let mut a_d = DMatrix::<f64>::zeros(n, n);
    let mut b_d = DMatrix::<f64>::zeros(n, N_INPUTS);
    for (ci, si) in cont.iter().enumerate() {
        for (cj, sj) in cont.iter().enumerate() {
            a_d[(at(*si), at(*sj))] = adc[(ci, cj)];
        }
        for k in 0..N_INPUTS {
            b_d[(at(*si), k)] = bdc[(ci, k)];
        }
    }
    if weights.integral.is_some() {
        // ξ_{k+1} = ξ_k + Ts·e_p,k, exactly as HoverController::command integrates.
        for k in 0..3 {
            a_d[(at(reduced::IX + k), reduced::EX + k)] = DESIGN_TS_S;
            a_d[(at(reduced::IX + k), at(reduced::IX + k))] = 1.0;
        }
    }
    // The actuator states are not weighted: they are stable, and the cost is on what they move.
    let mut qd = weights.q_diagonal();
    qd.resize(n, 0.0);
    let q = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(qd));
    let r = DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&weights.input));
    let sol = solve_dare(&a_d, &b_d, &q, &r)?;
    let k = lqr_gain(&a_d, &b_d, &r, &sol.p)?;
    let rho = spectral_radius(&(&a_d - &b_d * &k))?;
    if rho.is_nan() || rho >= 1.0 - 1e-9 {
        return Err(ControlError::NotStabilising {
            spectral_radius: rho,
        });
    }
    Ok((
        trim,
        LqrDesign {
            model,
            actuators: *actuators,
            states,
            a_d,
            b_d,
            q,
            r,
            p: sol.p,
            k,
            dare_iterations: sol.iterations,
            dare_residual: sol.residual,
            spectral_radius: rho,
        },
    ))
}

/// The hover controller. Build once with [`HoverController::new`], then call
/// [`HoverController::command`] every control cycle.
#[derive(Clone, Debug)]
pub struct HoverController {
    params: Parameters,
    hover: HoverPoint,
    limits: Limits,
    trim: HoverTrim,
    design: LqrDesign,
    /// K on the full state vector ([`N_FULL`]; zero columns for the states the design lacks).
    gain: SMatrix<f64, N_INPUTS, N_FULL>,
    integrator: Vector3<f64>,
    /// The actuator states, δ [µs offset] (servo lat, lon, col, ped; tail gyro low-pass),
    /// propagated from the controller's own outputs.
    actuator: [f64; N_ACTUATOR],
    last_pwm: [f64; N_CONTROLS],
    on_ground: bool,
    diagnostics: Diagnostics,
}

impl HoverController {
    /// Trims the model at `hover_point`, linearises, discretises at [`DESIGN_TS_S`] and solves
    /// the LQR, with the default [`ActuatorModel`]. The rate limiter starts from the trim command
    /// (see [`HoverController::seed_output`]); the landing switches start open (in flight).
    pub fn new(
        params: Parameters,
        weights: Weights,
        limits: Limits,
        hover_point: HoverPoint,
    ) -> Result<Self, ControlError> {
        Self::with_actuators(
            params,
            weights,
            ActuatorModel::default(),
            limits,
            hover_point,
        )
    }

    /// As [`HoverController::new`], with the actuator dynamics `actuators` in the design.
    pub fn with_actuators(
        params: Parameters,
        weights: Weights,
        actuators: ActuatorModel,
        limits: Limits,
        hover_point: HoverPoint,
    ) -> Result<Self, ControlError> {
        limits.validate().map_err(ControlError::InvalidLimits)?;
        let (trim, design) = design_with_actuators(&params, &weights, &actuators, &hover_point)?;
        let mut gain = SMatrix::<f64, N_INPUTS, N_FULL>::zeros();
        for i in 0..N_INPUTS {
            for (j, slot) in design.states.iter().enumerate() {
                gain[(i, *slot)] = design.k[(i, j)];
            }
        }
        let t = trim.controls;
        let actuator = [
            t.delta_lat,
            t.delta_lon,
            t.delta_col,
            t.delta_ped,
            t.delta_ped,
        ];
        let mut last_pwm = trim.controls.to_pwm_us(&params);
        last_pwm[THROTTLE] = limits.throttle_flight_us;
        for (k, v) in last_pwm.iter_mut().enumerate() {
            *v = v.clamp(limits.pwm_min_us[k], limits.pwm_max_us[k]);
        }
        Ok(Self {
            params,
            hover: hover_point,
            limits,
            trim,
            design,
            gain,
            integrator: Vector3::zeros(),
            actuator,
            last_pwm,
            on_ground: false,
            diagnostics: Diagnostics::default(),
        })
    }

    /// The LQR design (model, gains, P, spectral radius).
    pub fn design(&self) -> &LqrDesign {
        &self.design
    }
    /// The hover trim used as the linearisation point and feedforward.
    pub fn trim(&self) -> &HoverTrim {
        &self.trim
    }
    /// The hover point.
    pub fn hover_point(&self) -> &HoverPoint {
        &self.hover
    }
    /// The limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }
    /// K on the full state vector [e_p, V, δθ, Ω, a, b, c, d, ξ, servo lat, lon, col, ped,
    /// gyro] (indices in [`reduced`]; zero columns for the states the design lacks).
    pub fn gain(&self) -> &SMatrix<f64, N_INPUTS, N_FULL> {
        &self.gain
    }
    /// The actuator states the controller carries, δ \[µs offset\] (servo lat, lon, col, ped;
    /// tail gyro low-pass).
    pub fn actuator_us(&self) -> [f64; N_ACTUATOR] {
        self.actuator
    }
    /// The position-error integrator ξ (heading frame) [m·s].
    pub fn integrator(&self) -> Vector3<f64> {
        self.integrator
    }
    /// What the last `command` did.
    pub fn diagnostics(&self) -> &Diagnostics {
        &self.diagnostics
    }
    /// The last PWM widths output (the rate limiter's reference) \[µs\].
    pub fn last_pwm_us(&self) -> [f64; N_CONTROLS] {
        self.last_pwm
    }

    /// Landing switches: `true` when on the ground. While set, `command` outputs the configured
    /// idle command instead of the LQR and keeps the integrator at zero.
    pub fn set_on_ground(&mut self, on_ground: bool) {
        self.on_ground = on_ground;
        if on_ground {
            self.integrator = Vector3::zeros();
        }
    }

    /// Sets the rate limiter's reference to the servo widths actually applied (e.g. the
    /// safety pilot's captured PWM at hand-over), and the actuator states to those widths held
    /// (servos at rest). Values are clipped to the limits; non-finite values keep the previous
    /// reference.
    pub fn seed_output(&mut self, pwm_us: [f64; N_CONTROLS]) {
        for (k, v) in pwm_us.iter().enumerate() {
            if v.is_finite() {
                self.last_pwm[k] = v.clamp(self.limits.pwm_min_us[k], self.limits.pwm_max_us[k]);
            }
        }
        let p = &self.params;
        for (i, ch) in INPUT_CHANNELS.iter().enumerate() {
            self.actuator[i] = p.delta_of_pwm(*ch, self.last_pwm[*ch]);
        }
        self.actuator[4] = p.delta_of_pwm(PED, self.last_pwm[PED]);
    }

    /// Advances the actuator states by `dt_s` with the last output held (the exact solution of
    /// the first-order lags of [`ActuatorModel`]; states the model lacks follow the output).
    fn propagate_actuators(&mut self, dt_s: f64) {
        let p = &self.params;
        let u: [f64; N_INPUTS] = core::array::from_fn(|i| {
            let ch = INPUT_CHANNELS[i];
            p.delta_of_pwm(ch, self.last_pwm[ch])
        });
        let m = self.design.actuators;
        let lag = |x: f64, target: f64, rate: f64| target + (x - target) * (-rate * dt_s).exp();
        // Tail gyro low-pass, and the tail servo that follows it: for a constant order u,
        // e_f = f − u decays as e^{−ωt} and e_s = s − u as
        // e_s0·e^{−at} + e_f0·a/(a − ω)·(e^{−ωt} − e^{−at}) (a = 1/τ; a·t·e^{−at} when a = ω).
        let f0 = self.actuator[4];
        match m.tail_gyro_cutoff_hz {
            Some(fc) => {
                let w = core::f64::consts::TAU * fc;
                self.actuator[4] = lag(f0, u[3], w);
                if let Some(tau) = m.servo_tau_s {
                    let a = 1.0 / tau;
                    let (ef0, es0) = (f0 - u[3], self.actuator[3] - u[3]);
                    let (ew, ea) = ((-w * dt_s).exp(), (-a * dt_s).exp());
                    let cross = if (a - w).abs() > 1e-9 * a {
                        a / (a - w) * (ew - ea)
                    } else {
                        a * dt_s * ea
                    };
                    self.actuator[3] = u[3] + es0 * ea + ef0 * cross;
                } else {
                    self.actuator[3] = self.actuator[4];
                }
            }
            None => {
                self.actuator[4] = u[3];
                self.actuator[3] = match m.servo_tau_s {
                    Some(tau) => lag(self.actuator[3], u[3], 1.0 / tau),
                    None => u[3],
                };
            }
        }
        for (a, ui) in self.actuator.iter_mut().zip(u).take(3) {
            *a = match m.servo_tau_s {
                Some(tau) => lag(*a, ui, 1.0 / tau),
                None => ui,
            };
        }
    }

    /// Clears the position integrator.
    pub fn reset_integrator(&mut self) {
        self.integrator = Vector3::zeros();
    }

    /// One control cycle. `estimate`: the navigation state; `healthy`: the caller's verdict on
    /// it; `dt_s`: time since the previous call \[s\] (rate limits, integrator, actuator states).
    ///
    /// Order: the sanity gate (health, finiteness, quaternion, time step), then the actuator
    /// states advance by `dt_s` with the last output held, then the on-ground mode, then the
    /// envelope, then δ = δ_trim − K x, a finiteness check, rate limits and saturation. A
    /// failsafe request leaves the integrator and the rate-limiter reference untouched and is not
    /// latched: the caller owns the failsafe logic, and should [`HoverController::seed_output`]
    /// the widths the servos hold when it gives the controller the servos back.
    pub fn command(&mut self, estimate: &State23, healthy: bool, dt_s: f64) -> ControlOutput {
        self.diagnostics = Diagnostics {
            on_ground: self.on_ground,
            ..Diagnostics::default()
        };
        if !healthy {
            return ControlOutput::RequestFailsafe(FailsafeReason::Unhealthy);
        }
        if !estimate.is_finite() {
            return ControlOutput::RequestFailsafe(FailsafeReason::NonFiniteEstimate);
        }
        let qn = estimate.quaternion_raw().norm();
        if !(0.5..=2.0).contains(&qn) {
            return ControlOutput::RequestFailsafe(FailsafeReason::InvalidQuaternion);
        }
        if !(dt_s.is_finite() && dt_s >= 0.0) {
            return ControlOutput::RequestFailsafe(FailsafeReason::InvalidTimeStep);
        }
        // The servos moved towards the last output since the previous call.
        self.propagate_actuators(dt_s);
        self.diagnostics.actuator_us = self.actuator;
        if self.on_ground {
            self.integrator = Vector3::zeros();
            let target = self.limits.ground_pwm_us;
            self.diagnostics.requested_pwm_us = target;
            return self.limit_and_emit(target, dt_s);
        }
        if let Some(reason) = self.envelope(estimate) {
            return ControlOutput::RequestFailsafe(reason);
        }
        let x16 = error_state(estimate, &self.trim.state, &self.hover);
        let mut x = SVector::<f64, N_FULL>::zeros();
        x.fixed_rows_mut::<N_REDUCED>(0).copy_from(&x16);
        x.fixed_rows_mut::<3>(reduced::IX)
            .copy_from(&self.integrator);
        let t = &self.trim.controls;
        let trim_act = [
            t.delta_lat,
            t.delta_lon,
            t.delta_col,
            t.delta_ped,
            t.delta_ped,
        ];
        for (k, trim_k) in trim_act.iter().enumerate() {
            x[reduced::SERVO_LAT + k] = self.actuator[k] - trim_k;
        }
        let du = self.gain * x;
        let mut target = self.trim.controls.to_pwm_us(&self.params);
        let trim_delta = self.trim.controls.to_array();
        for (i, ch) in INPUT_CHANNELS.iter().enumerate() {
            target[*ch] = self.params.pwm_of_delta(*ch, trim_delta[*ch] - du[i]);
        }
        target[THROTTLE] = self.limits.throttle_flight_us;
        if !target.iter().all(|v| v.is_finite()) {
            return ControlOutput::RequestFailsafe(FailsafeReason::NonFiniteCommand);
        }
        self.diagnostics.error_state = core::array::from_fn(|i| x16[i]);
        self.diagnostics.requested_pwm_us = target;
        let out = self.limit_and_emit(target, dt_s);
        // Conditional integration (anti-windup): only while the attitude/thrust channels are
        // free, and clamped.
        let d = &self.diagnostics;
        let limited = [LAT, LON, COL, PED]
            .iter()
            .any(|&c| d.saturated[c] || d.rate_limited[c]);
        if self.design.has_integral() && !limited {
            let lim = self.limits.integral_limit_m_s;
            let ep = x16.fixed_rows::<3>(reduced::EX).into_owned();
            self.integrator = (self.integrator + ep * dt_s).map(|v| v.clamp(-lim, lim));
        }
        out
    }

    /// The envelope part of the sanity gate (estimate known finite).
    fn envelope(&self, estimate: &State23) -> Option<FailsafeReason> {
        let l = &self.limits;
        let dist = (estimate.position() - self.hover.position_ned).norm();
        if exceeds(dist, l.max_position_error_m) {
            return Some(FailsafeReason::PositionEnvelope(dist));
        }
        let q = estimate.quaternion();
        // Body z axis in NED: third column of R(q); tilt = angle to the NED down axis.
        let cos_tilt = (1.0 - 2.0 * (q.i * q.i + q.j * q.j)).clamp(-1.0, 1.0);
        let tilt = cos_tilt.acos();
        if exceeds(tilt, l.max_tilt_rad) {
            return Some(FailsafeReason::TiltEnvelope(tilt));
        }
        let speed = estimate.velocity_body().norm();
        if exceeds(speed, l.max_speed_m_s) {
            return Some(FailsafeReason::SpeedEnvelope(speed));
        }
        let rate = estimate.rates().norm();
        if exceeds(rate, l.max_rate_rad_s) {
            return Some(FailsafeReason::RateEnvelope(rate));
        }
        None
    }

    /// Rate limit from the last output, then saturate; record and emit.
    fn limit_and_emit(&mut self, target: [f64; N_CONTROLS], dt_s: f64) -> ControlOutput {
        let l = &self.limits;
        let mut pwm = [0.0; N_CONTROLS];
        for k in 0..N_CONTROLS {
            let step = l.rate_us_per_s[k] * dt_s;
            let lo = self.last_pwm[k] - step;
            let hi = self.last_pwm[k] + step;
            let mut v = target[k];
            if v < lo || v > hi {
                v = v.clamp(lo, hi);
                self.diagnostics.rate_limited[k] = true;
            }
            if target[k] < l.pwm_min_us[k] || target[k] > l.pwm_max_us[k] {
                self.diagnostics.saturated[k] = true;
            }
            v = v.clamp(l.pwm_min_us[k], l.pwm_max_us[k]);
            pwm[k] = v;
        }
        self.last_pwm = pwm;
        let controls = Controls::from_pwm_us(pwm, &self.params);
        // In [0, 65535] by Limits::validate, so the cast is exact after rounding.
        let pwm_us = core::array::from_fn(|k| pwm[k].round() as u16);
        ControlOutput::Command { controls, pwm_us }
    }
}

#[cfg(test)]
impl HoverController {
    /// Test hook: corrupt the gain to exercise the non-finite-product gate.
    pub(crate) fn gain_mut(&mut self) -> &mut SMatrix<f64, N_INPUTS, N_FULL> {
        &mut self.gain
    }
}
