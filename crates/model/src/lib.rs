//! Flight-dynamics model of the small autonomous helicopter of Bristeau, Dorveaux, Vissière &
//! Petit, "Hardware and software architecture for state estimation on an experimental low-cost
//! small-scaled helicopter", Control Engineering Practice 2010 (§4, §5).
//!
//! * [`state`]: the 23 filter states, named once ([`State23`], `pub const` indices).
//! * [`Controls`]: δ_lat, δ_lon, δ_col, δ_ped, throttle as PWM offsets \[µs\].
//! * [`Parameters`]: every constant with unit and source ([`Parameters::paper_airframe`]).
//! * [`terms`]: one function per paper equation, generic over [`Real`].
//! * [`derivative`] = F(X, U); [`jacobian`] = A = ∂F/∂X; [`input_jacobian`] = B = ∂F/∂U — exact
//!   (forward-mode [`Dual`] numbers through the same code, no finite differences);
//!   [`generated`]: F and A from code generated from the same equations (sympy), the EKF's path;
//!   [`rk4_step`] for the truth simulator; [`trim::hover_trim`] for equilibria.
//!
//! Pure library: no I/O, no heap allocation in F, A, B or RK4 (static nalgebra sizes).
//! Behaviour on non-finite inputs: NaN/∞ propagate to the outputs; no function panics on any
//! input. See `docs/estimator.md` for the equations as implemented.
#![deny(missing_docs)]

pub mod controls;
pub mod generated;
pub mod model;
pub mod params;
pub mod real;
pub mod state;
pub mod terms;
pub mod trim;

use nalgebra::{SMatrix, SVector, Vector3};

pub use controls::{Controls, PedalInput, TailGyro, N_CONTROLS};
pub use params::{ParamError, Parameters};
pub use real::{Dual, Real};
pub use state::{State23, N_STATES};

/// The state derivative F(X, U) ∈ ℝ²³.
pub type StateDerivative = SVector<f64, N_STATES>;
/// A = ∂F/∂X, 23×23.
pub type StateJacobian = SMatrix<f64, N_STATES, N_STATES>;
/// B = ∂F/∂U, 23×5.
pub type InputJacobian = SMatrix<f64, N_STATES, N_CONTROLS>;

#[inline(always)]
fn x_array(x: &State23) -> [f64; N_STATES] {
    core::array::from_fn(|i| x.0[i])
}

/// F(X, U): the time derivative of the state (paper §5.1, Ẋ = F(X, U)).
/// `on_ground`: landing switches closed (see [`model::derivative_generic`]).
pub fn derivative(x: &State23, u: &Controls, p: &Parameters, on_ground: bool) -> StateDerivative {
    let f = model::derivative_generic(&x_array(x), &u.to_array(), p, on_ground);
    SVector::from(f)
}

/// F and A = ∂F/∂X at (X, U) from one dual-number evaluation (the EKF prediction needs both).
pub fn derivative_and_jacobian(
    x: &State23,
    u: &Controls,
    p: &Parameters,
    on_ground: bool,
) -> (StateDerivative, StateJacobian) {
    let mut a = StateJacobian::zeros();
    let f = derivative_and_jacobian_into(x, u, p, on_ground, &mut a);
    (f, a)
}

/// [`derivative_and_jacobian`] writing A into `a` (the filter keeps A in place: no 4 kB temporary
/// to copy at every prediction). Returns F.
pub fn derivative_and_jacobian_into(
    x: &State23,
    u: &Controls,
    p: &Parameters,
    on_ground: bool,
    a: &mut StateJacobian,
) -> StateDerivative {
    let xd: [Dual<N_STATES>; N_STATES] = core::array::from_fn(|i| Dual::var(x.0[i], i));
    let ua = u.to_array();
    let ud: [Dual<N_STATES>; N_CONTROLS] = core::array::from_fn(|i| Dual::cst(ua[i]));
    let fd = model::derivative_generic(&xd, &ud, p, on_ground);
    partials_into(&fd, a);
    SVector::from_fn(|i, _| fd[i].re)
}

/// Writes the partials of 23 dual numbers seeded on the 23 states (`Dual::var(x_i, i)`) into `a`:
/// a_ij = ∂f_i/∂x_j. Column-major: column j of `a` is the j-th partial of every component.
pub fn partials_into(fd: &[Dual<N_STATES>; N_STATES], a: &mut StateJacobian) {
    for (j, column) in a.data.0.iter_mut().enumerate() {
        for (v, fi) in column.iter_mut().zip(fd) {
            *v = fi.du[j];
        }
    }
}

/// A = ∂F/∂X (23×23), exact to rounding (forward-mode duals through [`derivative`]'s code).
/// On the ground the control-dependent terms vanish, as in F.
pub fn jacobian(x: &State23, u: &Controls, p: &Parameters, on_ground: bool) -> StateJacobian {
    derivative_and_jacobian(x, u, p, on_ground).1
}

/// B = ∂F/∂U (23×5, columns in [`controls`] channel order), exact to rounding. Zero on the ground
/// and in the throttle column (ω is a parameter).
pub fn input_jacobian(x: &State23, u: &Controls, p: &Parameters, on_ground: bool) -> InputJacobian {
    let xd: [Dual<N_CONTROLS>; N_STATES] = core::array::from_fn(|i| Dual::cst(x.0[i]));
    let ua = u.to_array();
    let ud: [Dual<N_CONTROLS>; N_CONTROLS] = core::array::from_fn(|i| Dual::var(ua[i], i));
    let fd = model::derivative_generic(&xd, &ud, p, on_ground);
    SMatrix::from_fn(|i, j| fd[i].du[j])
}

/// Specific force at the CG in body axes [m/s²] (ideal accelerometer: non-gravitational force / m).
pub fn specific_force(x: &State23, u: &Controls, p: &Parameters, on_ground: bool) -> Vector3<f64> {
    let f = model::specific_force_generic(&x_array(x), &u.to_array(), p, on_ground);
    Vector3::new(f[0], f[1], f[2])
}

/// One classical Runge-Kutta 4 step of length `dt` \[s\] with controls held constant, followed by
/// renormalisation of the quaternion (skipped if its norm is zero or not finite).
pub fn rk4_step(x: &State23, u: &Controls, p: &Parameters, dt: f64, on_ground: bool) -> State23 {
    let x0 = x.0;
    let k1 = derivative(x, u, p, on_ground);
    let k2 = derivative(&State23(x0 + k1 * (0.5 * dt)), u, p, on_ground);
    let k3 = derivative(&State23(x0 + k2 * (0.5 * dt)), u, p, on_ground);
    let k4 = derivative(&State23(x0 + k3 * dt), u, p, on_ground);
    let mut out = State23(x0 + (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0));
    out.normalize_quaternion();
    out
}

#[cfg(test)]
mod tests;
