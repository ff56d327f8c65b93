//! Whole-model tests: trim, ground effect, Jacobians against finite differences, RK4 order,
//! conservation and free-fall sanity checks, on-ground mode, non-finite inputs.

use nalgebra::{Matrix3, SVector, UnitQuaternion, Vector3};
use proptest::prelude::*;

use crate::state::*;
use crate::trim::{hover_trim, TrimError};
use crate::*;

fn params() -> Parameters {
    Parameters::paper_airframe()
}

/// A state built from 23 numbers in [−1, 1], scaled to the flight envelope. The quaternion is
/// deliberately left non-unit (norm 0.8…1.2) since the EKF carries such quaternions.
pub(crate) fn scaled_state(r: &[f64; N_STATES]) -> State23 {
    let mut s = State23::default();
    s[X] = 20.0 * r[X];
    s[Y] = 20.0 * r[Y];
    s[Z] = -2.5 + 2.6 * r[Z]; // −5.1 … +0.1 m: through the ground-effect region
    for i in block::VELOCITY {
        s[i] = 8.0 * r[i];
    }
    let q = UnitQuaternion::from_euler_angles(0.6 * r[Q0], 0.6 * r[Q1], 3.1 * r[Q2]);
    let k = 1.0 + 0.2 * r[Q3];
    s[Q0] = k * q.w;
    s[Q1] = k * q.i;
    s[Q2] = k * q.j;
    s[Q3] = k * q.k;
    for i in block::RATES {
        s[i] = 2.0 * r[i];
    }
    for i in [A, B, C, D] {
        s[i] = 0.1 * r[i];
    }
    for i in block::UNKNOWN_FORCE {
        s[i] = 5.0 * r[i];
    }
    for i in block::UNKNOWN_TORQUE {
        s[i] = 1.0 * r[i];
    }
    s
}

pub(crate) fn scaled_controls(r: &[f64; 5]) -> Controls {
    Controls::from_array([
        400.0 * r[0],
        400.0 * r[1],
        600.0 + 300.0 * r[2],
        100.0 + 300.0 * r[3],
        400.0 * r[4],
    ])
}

/// Central finite-difference Jacobian of F w.r.t. the state, step hⱼ = 1e−6·max(1, |xⱼ|).
fn fd_jacobian(x: &State23, u: &Controls, p: &Parameters, on_ground: bool) -> StateJacobian {
    let mut a = StateJacobian::zeros();
    for j in 0..N_STATES {
        let h = 1e-6 * x[j].abs().max(1.0);
        let (mut xp, mut xm) = (*x, *x);
        xp[j] += h;
        xm[j] -= h;
        let col = (derivative(&xp, u, p, on_ground) - derivative(&xm, u, p, on_ground)) / (2.0 * h);
        a.set_column(j, &col);
    }
    a
}

fn fd_input_jacobian(x: &State23, u: &Controls, p: &Parameters, on_ground: bool) -> InputJacobian {
    let mut b = InputJacobian::zeros();
    let u0 = u.to_array();
    for j in 0..N_CONTROLS {
        let h = 1e-6 * u0[j].abs().max(1.0);
        let (mut up, mut um) = (u0, u0);
        up[j] += h;
        um[j] -= h;
        let col = (derivative(x, &Controls::from_array(up), p, on_ground)
            - derivative(x, &Controls::from_array(um), p, on_ground))
            / (2.0 * h);
        b.set_column(j, &col);
    }
    b
}

/// Worst |exact − fd| / (1 + |exact|) over a matrix.
fn worst_mixed_error<const C: usize>(
    exact: &SMatrix<f64, N_STATES, C>,
    fd: &SMatrix<f64, N_STATES, C>,
) -> f64 {
    exact
        .zip_map(fd, |e, f| (e - f).abs() / (1.0 + e.abs()))
        .max()
}
use nalgebra::SMatrix;

// Tolerance for the finite-difference checks. Central differences with h = 1e−6·max(1,|x|) have
// truncation error h²|F'''|/6 (F''' ≲ 10³ here → ≲ 10⁻⁹) and rounding error ≈ ε|F|/h
// (|F| ≲ 10³ → ≈ 2·10⁻⁷). The duals are exact to rounding, so any modelling/AD error shows up as an
// O(1) relative discrepancy; 2e−6 in the mixed abs/rel metric separates the two by 5 orders.
const FD_TOL: f64 = 2e-6;

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, .. ProptestConfig::default() })]

    /// A = ∂F/∂X matches central finite differences at random states, in flight and on ground.
    #[test]
    fn jacobian_matches_finite_differences(
        r in prop::array::uniform23(-1.0f64..1.0),
        c in prop::array::uniform5(-1.0f64..1.0),
        on_ground in any::<bool>(),
    ) {
        let p = params();
        let x = scaled_state(&r);
        let u = scaled_controls(&c);
        let (f, a) = derivative_and_jacobian(&x, &u, &p, on_ground);
        prop_assert_eq!(f, derivative(&x, &u, &p, on_ground));
        prop_assert_eq!(a, jacobian(&x, &u, &p, on_ground));
        let err = worst_mixed_error(&a, &fd_jacobian(&x, &u, &p, on_ground));
        prop_assert!(err < FD_TOL, "worst A error {err:e}");
    }

    /// B = ∂F/∂U matches central finite differences.
    #[test]
    fn input_jacobian_matches_finite_differences(
        r in prop::array::uniform23(-1.0f64..1.0),
        c in prop::array::uniform5(-1.0f64..1.0),
    ) {
        let p = params();
        let x = scaled_state(&r);
        let u = scaled_controls(&c);
        let b = input_jacobian(&x, &u, &p, false);
        let err = worst_mixed_error(&b, &fd_input_jacobian(&x, &u, &p, false));
        prop_assert!(err < FD_TOL, "worst B error {err:e}");
        // Throttle has no effect (ω is a parameter); on the ground nothing has.
        prop_assert!(b.column(controls::THROTTLE).iter().all(|v| *v == 0.0));
        prop_assert!(input_jacobian(&x, &u, &p, true).iter().all(|v| *v == 0.0));
    }

    /// F is finite everywhere in the envelope (and beyond), and RK4 keeps |q| = 1.
    #[test]
    fn derivative_is_finite_and_rk4_normalises(
        r in prop::array::uniform23(-3.0f64..3.0),
        c in prop::array::uniform5(-3.0f64..3.0),
        on_ground in any::<bool>(),
    ) {
        let p = params();
        let x = scaled_state(&r);
        let u = scaled_controls(&c);
        prop_assert!(derivative(&x, &u, &p, on_ground).iter().all(|v| v.is_finite()));
        let x1 = rk4_step(&x, &u, &p, 0.002, on_ground);
        prop_assert!(x1.is_finite());
        prop_assert!((x1.quaternion_raw().norm() - 1.0).abs() < 1e-14);
    }
}

#[test]
fn jacobian_has_the_structure_of_the_equations() {
    // Spot checks of A entries that can be read off the equations at the default state
    // (level, at rest, z = 0, no controls):
    let p = params();
    let x = State23::default();
    let u = Controls::default();
    let a = jacobian(&x, &u, &p, false);
    // ∂ȧ/∂a = −1/τ_f = −10; ∂ȧ/∂b = AB/τ_f; ∂ȧ/∂c = A_lon K_c/τ_f = 2e−4·4000/0.1 = 8; ∂ȧ/∂q = −1.
    assert!((a[(A, A)] + 10.0).abs() < 1e-12);
    assert!((a[(A, B)] - p.flap_coupling() / 0.1).abs() < 1e-12);
    assert!((a[(A, C)] - 8.0).abs() < 1e-12);
    assert!((a[(A, QR)] + 1.0).abs() < 1e-12);
    // ∂ċ/∂c = −1/τ_s; ∂Ḟ_u/∂F_u = −1/τ_u.
    assert!((a[(C, C)] + 1.0 / 0.34).abs() < 1e-12);
    assert!((a[(FUX, FUX)] + 1.0).abs() < 1e-15 && (a[(GUZ, GUZ)] + 1.0).abs() < 1e-15);
    // ∂u̇/∂F_u,x = 1/m; ∂ṗ/∂Γ_u,x = 1/I_xx.
    assert!((a[(U, FUX)] - 1.0 / 8.8).abs() < 1e-15);
    assert!((a[(P, GUX)] - 1.0 / 0.18).abs() < 1e-12);
    // ∂ẇ/∂z: −T_z'/m = −Z_col·Col_GE/Z_GE · e⁰ = −(g/3)/0.5 = −6.54 (ground effect).
    assert!((a[(W, Z)] + p.g / 3.0 / 0.5).abs() < 1e-12);
    // ∂q̇/∂a: (hT + k_β + 0)/I_yy with T = m(g + Z_col(0 − 610 + 180)) at this (unflyable) point.
    let t = terms::thrust(0.0, 0.0, &p);
    assert!((a[(QR, A)] - (p.h * t + p.k_beta) / 0.34).abs() < 1e-9);
    // Kinematics: ∂ẋ/∂u = 1, ∂q̇₁/∂p = ½.
    assert!((a[(X, U)] - 1.0).abs() < 1e-15 && (a[(Q1, P)] - 0.5).abs() < 1e-15);
}

#[test]
fn vertical_balance_out_of_ground_effect_at_col_s() {
    // Level, a = b = 0, δ_ped = 0, 40 m up (e^(−80) ≈ 10⁻³⁵): T = m(g + Z_col(δ_col − Col_s)).
    // The δ_col that balances gravity is Col_s = 610 and then ẇ = g − T/m = 0 exactly,
    // u̇ = v̇ = 0 (no tilt, no tail force).
    let p = params();
    let mut x = State23::default();
    x[Z] = -40.0;
    let u = Controls {
        delta_col: 610.0,
        ..Controls::default()
    };
    let f = derivative(&x, &u, &p, false);
    assert!(
        f[U].abs() < 1e-15 && f[V].abs() < 1e-15 && f[W].abs() < 1e-12,
        "{f}"
    );
    // 10 µs more collective climbs at Z_col·10 = 0.1817 m/s² (ẇ negative: up).
    let f = derivative(
        &x,
        &Controls {
            delta_col: 620.0,
            ..u
        },
        &p,
        false,
    );
    assert!((f[W] + 10.0 * p.z_col).abs() < 1e-12);
}

#[test]
fn hover_trim_balances_everything() {
    let p = params();
    let t = hover_trim(&p, Vector3::new(3.0, -2.0, -30.0), 0.7).expect("trim");
    let f = derivative(&t.state, &t.controls, &p, false);
    for i in [U, V, W, P, QR, R, A, B, C, D] {
        assert!(f[i].abs() < 1e-10, "F[{i}] = {:e}", f[i]);
    }
    // Out of ground effect the collective is Col_s up to the tilt: T cos φ cos θ ≈ m g,
    // the tilts are small (CG offset and tail force) so δ_col − Col_s is a few µs.
    assert!(
        (t.controls.delta_col - p.col_s).abs() < 5.0,
        "{:?}",
        t.controls
    );
    assert!((t.controls.delta_ped - p.delta_peds).abs() < 5.0);
    let (roll, pitch) = t.roll_pitch;
    assert!(roll.abs() < 0.1 && pitch.abs() < 0.1);
    assert!(t.iterations < 10);
    assert!((t.state.euler_angles().2 - 0.7).abs() < 1e-12);
    // Flapping trims the 1.9 cm CG offset: hTa + k_β a + x_h T ≈ 0 → a ≈ −x_h T/(hT + k_β) < 0.
    let tt = terms::thrust(t.controls.delta_col, -30.0, &p);
    assert!((t.state[A] + p.x_h * tt / (p.h * tt + p.k_beta)).abs() < 2e-3);
    // The accelerometer reads −g along the thrust axis: |f| = g, mostly −z.
    let sf = specific_force(&t.state, &t.controls, &p, false);
    assert!((sf.norm() - p.g).abs() < 1e-9 && sf.z < -0.99 * p.g);
    // A trimmed hover stays put under RK4 (1 s at 500 Hz).
    let mut x = t.state;
    for _ in 0..500 {
        x = rk4_step(&x, &t.controls, &p, 0.002, false);
    }
    assert!((x.position() - t.state.position()).norm() < 1e-8);
}

#[test]
fn hover_trim_in_ground_effect_needs_less_collective() {
    let p = params();
    let oge = hover_trim(&p, Vector3::new(0.0, 0.0, -30.0), 0.0).expect("trim");
    let ige = hover_trim(&p, Vector3::new(0.0, 0.0, -0.2), 0.0).expect("trim");
    // Eq. 8: the difference is Col_GE·e^(−0.2/0.5) = 180·0.67032 = 120.66 µs (tilts are equal).
    let d = oge.controls.delta_col - ige.controls.delta_col;
    assert!((d - 180.0 * (-0.4f64).exp()).abs() < 1e-6, "{d}");
    let mut bad = p;
    bad.mass = 0.0;
    assert!(matches!(
        hover_trim(&bad, Vector3::zeros(), 0.0),
        Err(TrimError::Parameters(_))
    ));
}

#[test]
fn ground_effect_increases_thrust_near_the_ground_only() {
    // Fixed collective: thrust strictly decreases with height above ground and is equal to the
    // out-of-ground-effect thrust, to 5·10⁻⁵·(g/3) relative, from 10·Z_GE up.
    let p = params();
    let oge = p.mass * p.g; // δ_col = Col_s
    let heights = [0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0];
    let thrusts: Vec<f64> = heights
        .iter()
        .map(|h| terms::thrust(610.0, -h, &p))
        .collect();
    for w in thrusts.windows(2) {
        assert!(w[0] > w[1]);
    }
    assert!(thrusts.iter().all(|t| *t > oge));
    // Below Z_GE the extra thrust exceeds e⁻¹ of its ground value; at Z_GE it is exactly e⁻¹.
    let extra = |h: f64| terms::thrust(610.0, -h, &p) - oge;
    assert!((extra(0.0) - p.mass * p.g / 3.0).abs() < 1e-9);
    assert!((extra(0.5) / extra(0.0) - (-1.0f64).exp()).abs() < 1e-12);
    assert!(extra(0.25) > extra(0.5) && extra(0.5) > extra(1.0));
    for h in [5.0, 10.0, 50.0] {
        assert!(
            extra(h) / oge < 5e-5 / 3.0 * 1.0001,
            "h = {h}: {}",
            extra(h) / oge
        );
    }
    // A raised ground level shifts the law with it.
    let mut q = p;
    q.z_ground = -3.0;
    assert!((terms::thrust(610.0, -3.0, &q) - terms::thrust(610.0, 0.0, &p)).abs() < 1e-12);
}

#[test]
fn free_fall_with_zero_thrust_accelerates_at_g_in_ned() {
    // δ_col with T = 0 far from the ground: g + Z_col(δ − Col_s) = 0 → δ = 610 − 540 = 70.
    // Tilted, rotating, flapping: with T = 0 and δ_ped = 0 the only force is gravity, so
    // d(RV)/dt = R(Ω×V + V̇) = R Rᵀ g = [0, 0, g] whatever the rotation.
    let p = params();
    let mut x = scaled_state(&[
        0.1, 0.2, 0.0, 0.3, -0.2, 0.5, 0.7, -0.4, 0.2, 0.0, 0.3, -0.5, 0.8, 0.2, -0.1, 0.3, 0.4,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    ]);
    x[Z] = -500.0;
    x.normalize_quaternion();
    let u = Controls {
        delta_col: p.col_s - p.g / p.z_col,
        ..Controls::default()
    };
    assert!(terms::thrust(u.delta_col, x[Z], &p).abs() < 1e-12);
    let f = derivative(&x, &u, &p, false);
    let vdot = Vector3::new(f[U], f[V], f[W]);
    let acc_ned = x.quaternion() * (vdot + x.rates().cross(&x.velocity_body()));
    assert!(
        (acc_ned - Vector3::new(0.0, 0.0, p.g)).norm() < 1e-12,
        "{acc_ned}"
    );
    // Integrated: after 1 s, ΔX = V₀t + ½gt² e_z and V_ned = V₀ + g t e_z, to RK4 accuracy: the
    // body frame rotates at ~1.7 rad/s, so V_body and R are each integrated with an O(dt⁴) error
    // (≈ 1.5·10⁻⁹ m/s observed at dt = 1 ms); 1e−7 leaves margin.
    let v0 = x.velocity_ned();
    let x0 = x.position();
    let mut s = x;
    for _ in 0..1000 {
        s = rk4_step(&s, &u, &p, 0.001, false);
    }
    let expect = x0 + v0 + Vector3::new(0.0, 0.0, 0.5 * p.g);
    assert!(
        (s.position() - expect).norm() < 1e-7,
        "{}",
        s.position() - expect
    );
    assert!((s.velocity_ned() - v0 - Vector3::new(0.0, 0.0, p.g)).norm() < 1e-7);
    // Specific force in free fall is zero.
    assert!(specific_force(&x, &u, &p, false).norm() < 1e-12);
}

#[test]
fn torque_free_rigid_body_conserves_energy_and_angular_momentum() {
    // Zero thrust, no hub spring, no rotor gyro, no tail, no main-rotor torque: Γ = 0, so
    // E = ½ΩᵀIΩ and the NED angular momentum R·IΩ are invariants (non-diagonal inertia).
    let mut p = params();
    p.k_beta = 0.0;
    p.c_r = 0.0;
    p.delta_peds = 0.0;
    p.inertia = Matrix3::new(0.18, 0.0, -0.02, 0.0, 0.34, 0.0, -0.02, 0.0, 0.28);
    assert_eq!(p.validate(), Ok(()));
    let u = Controls {
        delta_col: p.col_s - p.g / p.z_col,
        ..Controls::default()
    };
    let mut x = State23::new(
        Vector3::new(0.0, 0.0, -500.0),
        Vector3::zeros(),
        UnitQuaternion::from_euler_angles(0.2, 0.1, -0.3),
        Vector3::new(1.0, 0.3, 2.5), // near the intermediate axis: a demanding case
    );
    let energy = |s: &State23| 0.5 * s.rates().dot(&(p.inertia * s.rates()));
    let momentum = |s: &State23| s.quaternion() * (p.inertia * s.rates());
    let (e0, h0) = (energy(&x), momentum(&x));
    for _ in 0..2000 {
        x = rk4_step(&x, &u, &p, 0.001, false);
    }
    assert!(
        (energy(&x) - e0).abs() / e0 < 1e-9,
        "{}",
        (energy(&x) - e0) / e0
    );
    assert!((momentum(&x) - h0).norm() / h0.norm() < 1e-9);
}

#[test]
fn rk4_is_fourth_order_and_keeps_the_quaternion_unit() {
    // From a perturbed hover with cyclic/pedal inputs, 0.5 s: global error ∝ dt⁴, so halving dt
    // divides it by ≈ 16. Reference: dt = 1/12800 s.
    let p = params();
    let t = hover_trim(&p, Vector3::new(0.0, 0.0, -1.0), 0.0).expect("trim");
    let mut x0 = t.state;
    x0.set_rates(Vector3::new(0.4, -0.3, 0.6));
    x0.set_velocity_body(Vector3::new(2.0, -1.0, 0.5));
    x0.set_unknown_force(Vector3::new(1.0, -2.0, 0.5));
    let u = Controls {
        delta_lat: 30.0,
        delta_lon: -40.0,
        delta_ped: 150.0,
        ..t.controls
    };
    let run = |n: usize| {
        let dt = 0.5 / n as f64;
        let mut x = x0;
        for _ in 0..n {
            x = rk4_step(&x, &u, &p, dt, false);
        }
        x
    };
    let reference = run(6400);
    let errs: Vec<f64> = [25usize, 50, 100, 200]
        .iter()
        .map(|n| (run(*n).0 - reference.0).norm())
        .collect();
    for w in errs.windows(2) {
        let ratio = w[0] / w[1];
        assert!((12.0..20.0).contains(&ratio), "error ratios {errs:?}");
    }
    // 10 s at 500 Hz: the quaternion stays unit to rounding.
    let mut x = x0;
    for _ in 0..5000 {
        x = rk4_step(&x, &u, &p, 0.002, false);
        assert!((x.quaternion_raw().norm() - 1.0).abs() < 1e-14);
    }
}

#[test]
fn on_ground_controls_have_no_effect_and_motion_dies_out() {
    let p = params();
    let mut x = State23::default();
    x.set_velocity_body(Vector3::new(1.0, -0.5, 0.2));
    x.set_rates(Vector3::new(0.3, 0.1, -0.2));
    x[A] = 0.05;
    x[FUX] = 2.0;
    let f0 = derivative(&x, &Controls::default(), &p, true);
    let f1 = derivative(
        &x,
        &Controls::from_array([300.0, -300.0, 900.0, 400.0, 500.0]),
        &p,
        true,
    );
    assert_eq!(f0, f1);
    // V̇ = −V/τ_ground = −10 V; Ω̇ = −10 Ω; Gauss-Markov unchanged.
    assert!((f0[U] + 10.0).abs() < 1e-12 && (f0[P] + 3.0).abs() < 1e-12);
    assert!((f0[FUX] + 2.0).abs() < 1e-15);
    // After 10 s everything but position and attitude is gone (slowest mode: Bell bar, τ_s = 0.34 s,
    // e^(−10/0.34) ≈ 10⁻¹³); at rest it is an equilibrium.
    let mut s = x;
    for _ in 0..5000 {
        s = rk4_step(&s, &Controls::default(), &p, 0.002, true);
    }
    assert!(
        s.velocity_body().norm() < 1e-11 && s.rates().norm() < 1e-11 && s[A].abs() < 1e-11,
        "{:?} {:?} {:?}",
        s.velocity_body(),
        s.rates(),
        s.flapping()
    );
    let rest = State23::default();
    assert!(derivative(&rest, &Controls::default(), &p, true)
        .iter()
        .all(|v| *v == 0.0));
    // The accelerometer on the ground at rest reads the gear's reaction, −g e_z.
    let sf = specific_force(&rest, &Controls::default(), &p, true);
    assert!((sf - Vector3::new(0.0, 0.0, -p.g)).norm() < 1e-15);
}

#[test]
fn non_finite_inputs_propagate_without_panicking() {
    let p = params();
    let u = Controls::default();
    let mut x = State23::default();
    x[U] = f64::NAN;
    assert!(derivative(&x, &u, &p, false)[X].is_nan());
    let _ = jacobian(&x, &u, &p, false);
    let _ = input_jacobian(&x, &u, &p, false);
    let _ = rk4_step(&x, &u, &p, 0.01, false);
    // Zero quaternion: NaN rotation, no panic.
    let mut z = State23::default();
    z[Q0] = 0.0;
    assert!(derivative(&z, &u, &p, false)[X].is_nan() || derivative(&z, &u, &p, false)[U].is_nan());
    let _ = rk4_step(&z, &u, &p, 0.01, false);
    // Infinite control, singular inertia.
    let _ = derivative(
        &State23::default(),
        &Controls {
            delta_col: f64::INFINITY,
            ..u
        },
        &p,
        false,
    );
    let mut s = p;
    s.inertia = Matrix3::zeros();
    assert!(derivative(&State23::default(), &u, &s, false)[P].is_nan());
    assert!(hover_trim(&s, Vector3::zeros(), 0.0).is_err());
    let _ = SVector::<f64, 3>::zeros();
}
