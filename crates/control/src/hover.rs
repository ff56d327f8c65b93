//! The linearised hover model: the 16 reduced error states, the maps between them and the 23
//! model states, and the reduced (A, B) at the hover trim.
//!
//! Reduced state x_r (indices in [`reduced`]):
//!
//! | idx | symbol | meaning | unit |
//! |---|---|---|---|
//! | 0–2 | e_p | position error p − p_ref, in the **heading frame** (NED rotated by the yaw ψ: x along the nose's horizontal projection, y to its right, z down) | m |
//! | 3–5 | V | body velocity (trim: 0) | m/s |
//! | 6–8 | δθ | attitude error 2·vec(q_trim⁻¹ ⊗ q), body axes of the trim attitude | rad |
//! | 9–11 | Ω | body rates (trim: 0) | rad/s |
//! | 12–15 | a, b, c, d | rotor states minus their trim values | rad |
//!
//! The design appends the integrators (16–18) and the actuator states (19–23: the four servo
//! positions and the tail gyro's low-pass, µs; see [`crate::ActuatorModel`]).
//!
//! Linearisation: x_full = x_trim + G x_r and x_r = E (x_full − x_trim) to first order, with
//! E G = I₁₆. A_r = E A G and B_r = E B (first four columns), where A, B are heli-model's exact
//! Jacobians at the trim. For the attitude, q = q_t ⊗ (1, δθ/2) gives ∂q/∂δθ = ½ L(q_t)[:, 1..4]
//! (L(q) is the left-multiplication matrix) and δθ = 2·vec(q_t* ⊗ q) gives
//! ∂δθ/∂q = 2 L(q_t*)[1..4, :]. E annihilates q_t itself (the norm direction), so the unit-norm
//! constraint is handled exactly: only the three tangent directions enter the model.

use heli_model::controls::{COL, LAT, LON, PED};
use heli_model::state::{self as st, State23};
use heli_model::trim::HoverTrim;
use heli_model::{input_jacobian, jacobian, Parameters};
use nalgebra::{DMatrix, Matrix3, Quaternion, SVector, UnitQuaternion, Vector3};

/// Indices of the reduced error state.
pub mod reduced {
    /// Position error, heading frame x.
    pub const EX: usize = 0;
    /// Position error, heading frame y.
    pub const EY: usize = 1;
    /// Position error, down.
    pub const EZ: usize = 2;
    /// Body velocity u.
    pub const U: usize = 3;
    /// Body velocity v.
    pub const V: usize = 4;
    /// Body velocity w.
    pub const W: usize = 5;
    /// Attitude error about body x (roll).
    pub const ROLL: usize = 6;
    /// Attitude error about body y (pitch).
    pub const PITCH: usize = 7;
    /// Attitude error about body z (yaw).
    pub const YAW: usize = 8;
    /// Roll rate p.
    pub const P: usize = 9;
    /// Pitch rate q.
    pub const Q: usize = 10;
    /// Yaw rate r.
    pub const R: usize = 11;
    /// Main-rotor flapping a − a_trim.
    pub const A: usize = 12;
    /// Main-rotor flapping b − b_trim.
    pub const B: usize = 13;
    /// Bell bar c − c_trim.
    pub const C: usize = 14;
    /// Bell bar d − d_trim.
    pub const D: usize = 15;
    /// Integral of the position error (heading frame), x, when integral action is enabled.
    pub const IX: usize = 16;
    /// Integral of the position error, y.
    pub const IY: usize = 17;
    /// Integral of the position error, z.
    pub const IZ: usize = 18;
    /// Lateral-cyclic servo position δ_lat − δ_lat,trim (with a servo model).
    pub const SERVO_LAT: usize = 19;
    /// Longitudinal-cyclic servo position δ_lon − δ_lon,trim.
    pub const SERVO_LON: usize = 20;
    /// Collective servo position δ_col − δ_col,trim.
    pub const SERVO_COL: usize = 21;
    /// Tail servo position δ_ped − δ_ped,trim (the model's δ_ped).
    pub const SERVO_PED: usize = 22;
    /// Tail gyro low-pass output (the order, filtered) minus δ_ped,trim (with a tail-gyro model).
    pub const GYRO: usize = 23;
}

/// Number of reduced physical states.
pub const N_REDUCED: usize = 16;
/// Number of states with the three position integrators.
pub const N_AUGMENTED: usize = 19;
/// Number of actuator states (four servos and the tail gyro's low-pass).
pub const N_ACTUATOR: usize = 5;
/// Every state the gain can act on: the physical states, the integrators and the actuator states
/// (indices in [`reduced`]); a design uses a subset, and the gain's other columns are zero.
pub const N_FULL: usize = N_AUGMENTED + N_ACTUATOR;
/// Number of controller inputs (δ_lat, δ_lon, δ_col, δ_ped).
pub const N_INPUTS: usize = 4;
/// Model-control indices of the controller inputs, in order.
pub const INPUT_CHANNELS: [usize; N_INPUTS] = [LAT, LON, COL, PED];

/// The hover point: where and with which heading to hover.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HoverPoint {
    /// Position of the CG, NED \[m\] (z negative above the origin).
    pub position_ned: Vector3<f64>,
    /// Heading ψ \[rad\].
    pub yaw_rad: f64,
}

/// Rotation about NED z by ψ (heading frame → NED).
pub fn yaw_rotation(yaw: f64) -> Matrix3<f64> {
    let (s, c) = yaw.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Left-multiplication matrix L(q): q ⊗ p = L(q) p, scalar first.
fn left_mult(q: &Quaternion<f64>) -> nalgebra::Matrix4<f64> {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    nalgebra::Matrix4::new(
        w, -x, -y, -z, //
        x, w, -z, y, //
        y, z, w, -x, //
        z, -y, x, w,
    )
}

/// G (23×16): reduced → full perturbation at the trim (see the module doc).
pub fn expansion_matrix(trim: &State23, yaw: f64) -> DMatrix<f64> {
    let mut g = DMatrix::<f64>::zeros(st::N_STATES, N_REDUCED);
    g.view_mut((st::X, reduced::EX), (3, 3))
        .copy_from(&yaw_rotation(yaw));
    for k in 0..3 {
        g[(st::U + k, reduced::U + k)] = 1.0;
        g[(st::P + k, reduced::P + k)] = 1.0;
    }
    for k in 0..4 {
        g[(st::A + k, reduced::A + k)] = 1.0;
    }
    let l = left_mult(&trim.quaternion().into_inner());
    for i in 0..4 {
        for j in 0..3 {
            g[(st::Q0 + i, reduced::ROLL + j)] = 0.5 * l[(i, j + 1)];
        }
    }
    g
}

/// E (16×23): full perturbation → reduced, the left inverse of [`expansion_matrix`].
pub fn reduction_matrix(trim: &State23, yaw: f64) -> DMatrix<f64> {
    let mut e = DMatrix::<f64>::zeros(N_REDUCED, st::N_STATES);
    e.view_mut((reduced::EX, st::X), (3, 3))
        .copy_from(&yaw_rotation(yaw).transpose());
    for k in 0..3 {
        e[(reduced::U + k, st::U + k)] = 1.0;
        e[(reduced::P + k, st::P + k)] = 1.0;
    }
    for k in 0..4 {
        e[(reduced::A + k, st::A + k)] = 1.0;
    }
    let l = left_mult(&trim.quaternion().into_inner().conjugate());
    for i in 0..3 {
        for j in 0..4 {
            e[(reduced::ROLL + i, st::Q0 + j)] = 2.0 * l[(i + 1, j)];
        }
    }
    e
}

/// The continuous-time reduced hover model ẋ_r = A_r x_r + B_r δu.
#[derive(Clone, Debug, PartialEq)]
pub struct HoverModel {
    /// A_r (16×16).
    pub a: DMatrix<f64>,
    /// B_r (16×4), columns δ_lat, δ_lon, δ_col, δ_ped.
    pub b: DMatrix<f64>,
    /// B_w (16×3): the response to the model's unknown body force F_u (not used by the LQR;
    /// used by the tests to predict the steady-state error under a constant force).
    pub b_force: DMatrix<f64>,
}

/// Linearises heli-model at the trim (in flight) and reduces it to the 16 hover states.
pub fn linearise(p: &Parameters, trim: &HoverTrim, yaw: f64) -> HoverModel {
    let a_full = jacobian(&trim.state, &trim.controls, p, false);
    let b_full = input_jacobian(&trim.state, &trim.controls, p, false);
    let a_full = DMatrix::from_fn(st::N_STATES, st::N_STATES, |i, j| a_full[(i, j)]);
    let b_full = DMatrix::from_fn(st::N_STATES, N_INPUTS, |i, j| {
        b_full[(i, INPUT_CHANNELS[j])]
    });
    let g = expansion_matrix(&trim.state, yaw);
    let e = reduction_matrix(&trim.state, yaw);
    let a = &e * &a_full * &g;
    let b = &e * &b_full;
    let b_force = &e * a_full.columns(st::FUX, 3);
    HoverModel { a, b, b_force }
}

/// The reduced error state of an estimate (nonlinear version of E(x − x_trim)): position error in
/// the heading frame of the estimate's own yaw, attitude error 2·vec(q_t⁻¹ ⊗ q) on the short
/// side (scalar part ≥ 0). Non-finite estimates give non-finite components.
pub fn error_state(
    estimate: &State23,
    trim: &State23,
    hover: &HoverPoint,
) -> SVector<f64, N_REDUCED> {
    let q = estimate.quaternion();
    let (_, _, yaw) = q.euler_angles();
    let ep = yaw_rotation(yaw).transpose() * (estimate.position() - hover.position_ned);
    let mut dq = trim.quaternion().inverse() * q;
    if dq.w < 0.0 {
        dq = UnitQuaternion::new_unchecked(-dq.into_inner());
    }
    let dtheta = dq.into_inner().imag() * 2.0;
    let mut x = SVector::<f64, N_REDUCED>::zeros();
    x.fixed_rows_mut::<3>(reduced::EX).copy_from(&ep);
    x.fixed_rows_mut::<3>(reduced::U)
        .copy_from(&(estimate.velocity_body() - trim.velocity_body()));
    x.fixed_rows_mut::<3>(reduced::ROLL).copy_from(&dtheta);
    x.fixed_rows_mut::<3>(reduced::P)
        .copy_from(&(estimate.rates() - trim.rates()));
    for k in 0..4 {
        x[reduced::A + k] = estimate[st::A + k] - trim[st::A + k];
    }
    x
}
