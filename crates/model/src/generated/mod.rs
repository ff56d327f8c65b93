//! F(X, U) and A = ∂F/∂X from straight-line code generated from the equations
//! (`codegen/jacobian.py`, sympy with common-subexpression elimination; the output is the committed
//! `jacobian.rs`), the way PX4's EKF2 commits its SymForce output.
//!
//! Why: the dual-number path ([`crate::derivative_and_jacobian`]) carries 23 partials through
//! every operation of F, most of them zero (A has 122 structural non-zeros of 529 in flight, 110
//! with a diagonal inertia, 69 on the ground); the generated code computes only the non-zero
//! entries, each from shared subexpressions. It is the EKF's prediction path; the dual numbers
//! stay the reference (the tests here hold the two to 1e-12) and serve the trim, B and the
//! controller.
//!
//! Re-generate after changing `terms.rs` or `model.rs`: restate the change in
//! `codegen/jacobian.py`, run `python3 crates/model/codegen/jacobian.py`, and the tests below
//! compare the result with the duals.

#[rustfmt::skip]
mod jacobian;

pub use jacobian::{
    A_PATTERN, A_PATTERN_FLIGHT, A_PATTERN_FLIGHT_DIAGONAL_INERTIA, A_PATTERN_GROUND,
};

use crate::controls::{COL, LAT, LON, PED};
use crate::model::inertia_inverse;
use crate::{Controls, Parameters, State23, StateDerivative, StateJacobian, N_STATES};

/// The parameters as the generated code reads them: the fields of [`Parameters`] it uses, and the
/// quantities the model computes from them ([`Parameters::flap_coupling`], the main-rotor torque,
/// I⁻¹), computed once per call as the dual path does.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Constants {
    pub g: f64,
    pub mass: f64,
    pub h: f64,
    pub x_h: f64,
    pub omega: f64,
    pub c_r: f64,
    pub k_beta: f64,
    pub tau_f: f64,
    pub flap_coupling: f64,
    pub tau_s: f64,
    pub a_lon: f64,
    pub b_lat: f64,
    pub c_lon: f64,
    pub d_lat: f64,
    pub k_c: f64,
    pub k_d: f64,
    pub z_col: f64,
    pub col_s: f64,
    pub col_ge: f64,
    pub z_ge: f64,
    pub z_ground: f64,
    pub y_ped: f64,
    pub l_ped: f64,
    pub h_tail: f64,
    /// z component of [`crate::terms::main_rotor_torque`], −N_ped δ_peds [N·m].
    pub main_rotor_torque_z: f64,
    pub tau_force: f64,
    pub tau_torque: f64,
    pub tau_ground: f64,
    /// I, row-major (`[row][col]`).
    pub inertia: [[f64; 3]; 3],
    /// I⁻¹ (all NaN for a singular I, as in the dual path), row-major.
    pub inertia_inv: [[f64; 3]; 3],
    /// [`inertia_is_diagonal`]: the flight code may take its diagonal-inertia variant.
    pub diagonal_inertia: bool,
}

impl Constants {
    #[inline(always)]
    fn new(p: &Parameters) -> Self {
        let inv = inertia_inverse(p);
        let rows = |m: &nalgebra::Matrix3<f64>| -> [[f64; 3]; 3] {
            core::array::from_fn(|i| core::array::from_fn(|j| m[(i, j)]))
        };
        Self {
            g: p.g,
            mass: p.mass,
            h: p.h,
            x_h: p.x_h,
            omega: p.omega,
            c_r: p.c_r,
            k_beta: p.k_beta,
            tau_f: p.tau_f,
            flap_coupling: p.flap_coupling(),
            tau_s: p.tau_s,
            a_lon: p.a_lon,
            b_lat: p.b_lat,
            c_lon: p.c_lon,
            d_lat: p.d_lat,
            k_c: p.k_c,
            k_d: p.k_d,
            z_col: p.z_col,
            col_s: p.col_s,
            col_ge: p.col_ge,
            z_ge: p.z_ge,
            z_ground: p.z_ground,
            y_ped: p.y_ped,
            l_ped: p.l_ped,
            h_tail: p.h_tail,
            main_rotor_torque_z: -p.n_ped() * p.delta_peds,
            tau_force: p.tau_force,
            tau_torque: p.tau_torque,
            tau_ground: p.tau_ground,
            inertia: rows(&p.inertia),
            inertia_inv: rows(&inv),
            diagonal_inertia: inertia_is_diagonal(p),
        }
    }
}

/// Whether the inertia's off-diagonal entries are all zero (the shipped airframes'): then I⁻¹ is
/// diagonal too, and in flight the generated code takes its variant without the products of
/// I's and I⁻¹'s off-diagonal zeros, whose A has [`A_PATTERN_FLIGHT_DIAGONAL_INERTIA`]'s 110
/// non-zeros instead of [`A_PATTERN_FLIGHT`]'s 122 (Γ_u then reaches only its own axis' rate).
pub fn inertia_is_diagonal(p: &Parameters) -> bool {
    let i = &p.inertia;
    [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]
        .iter()
        .all(|&e| i[e] == 0.0)
}

/// The structural non-zeros of the A that [`derivative_and_jacobian_into`] computes for these
/// parameters and mode, column-major.
pub fn pattern(p: &Parameters, on_ground: bool) -> &'static [(u8, u8)] {
    match (on_ground, inertia_is_diagonal(p)) {
        (true, _) => &A_PATTERN_GROUND,
        (false, true) => &A_PATTERN_FLIGHT_DIAGONAL_INERTIA,
        (false, false) => &A_PATTERN_FLIGHT,
    }
}

/// F and A = ∂F/∂X at (X, U) from the generated code, A written into `a`; returns F.
///
/// Only the entries of [`A_PATTERN`] (A's structural non-zeros in either mode) are written, those
/// that are structurally zero in the current mode as 0; **every other entry of `a` must already be
/// zero** — a matrix from `StateJacobian::zeros()` or one this function filled (so the filter,
/// which keeps A in place, writes 125 entries per linearisation, not 529). Equal to
/// [`crate::derivative_and_jacobian`] to rounding (tested to 1e-12 relative); for a degenerate
/// diagonal inertia (a zero or non-finite moment, which [`Parameters::validate`] rejects) the rate
/// rows are NaN as there, but the cross entries the diagonal variant drops are 0.
#[inline]
pub fn derivative_and_jacobian_into(
    x: &State23,
    u: &Controls,
    p: &Parameters,
    on_ground: bool,
    a: &mut StateJacobian,
) -> StateDerivative {
    let xa: [f64; N_STATES] = core::array::from_fn(|i| x.0[i]);
    let ua = u.to_array();
    let ua = [ua[LAT], ua[LON], ua[COL], ua[PED]];
    let k = Constants::new(p);
    let mut f = [0.0; N_STATES];
    match (on_ground, k.diagonal_inertia) {
        (true, _) => jacobian::ground(&xa, &ua, &k, &mut f, &mut a.data.0),
        (false, true) => jacobian::flight_diagonal_inertia(&xa, &ua, &k, &mut f, &mut a.data.0),
        (false, false) => jacobian::flight(&xa, &ua, &k, &mut f, &mut a.data.0),
    }
    StateDerivative::from(f)
}

/// [`derivative_and_jacobian_into`] into a fresh matrix: (F, A).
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

#[cfg(test)]
mod tests;
