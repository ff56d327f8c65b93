//! What the filter believes of its own errors, in the quantities a user checks: position and
//! velocity in NED, and the attitude error as a small rotation in NED (tilt about north and east,
//! heading about down).
//!
//! The state carries the velocity in body axes and the attitude as a quaternion, so their
//! covariance is not directly that of the NED velocity or of an angle. Each quantity y = h(x) gets
//! its covariance by linear propagation, J P Jᵀ with J = ∂h/∂x taken by central differences over
//! the states it depends on (the velocity through R(q)·V, the attitude through the rotation
//! between the perturbed and the nominal quaternion). `heli-report` compares these σ with the true
//! errors (2σ coverage, NEES).

use heli_model::state::{self as s, State23};
use nalgebra::{SMatrix, UnitQuaternion, Vector3};

use crate::update::Cov;

/// Standard deviations in NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NedSigmas {
    /// Position, north / east / down, m.
    pub position_m: [f64; 3],
    /// Velocity, north / east / down, m/s.
    pub velocity_mps: [f64; 3],
    /// Attitude error as a rotation about north / east / down, rad (the third is the heading's).
    pub attitude_rad: [f64; 3],
}

/// The attitude error of `q` against `reference` as a rotation vector in NED:
/// q = exp(δθ/2) ⊗ reference.
pub fn attitude_error_ned(
    q: &UnitQuaternion<f64>,
    reference: &UnitQuaternion<f64>,
) -> Vector3<f64> {
    (q * reference.inverse()).scaled_axis()
}

/// The σ of the NED quantities for the estimate `x` with covariance `p`.
pub fn ned_sigmas(x: &State23, p: &Cov) -> NedSigmas {
    let diag = |i: usize| p[(i, i)].max(0.0).sqrt();
    let q0 = x.quaternion();
    // Columns: U, V, W, Q0..Q3 (the states both depend on).
    let idx = [s::U, s::V, s::W, s::Q0, s::Q1, s::Q2, s::Q3];
    let mut jv = SMatrix::<f64, 3, 7>::zeros();
    let mut ja = SMatrix::<f64, 3, 7>::zeros();
    for (c, &i) in idx.iter().enumerate() {
        let h = 1e-6 * x.0[i].abs().max(1.0);
        let (mut plus, mut minus) = (*x, *x);
        plus.0[i] += h;
        minus.0[i] -= h;
        let dv = (plus.velocity_ned() - minus.velocity_ned()) / (2.0 * h);
        let da = (attitude_error_ned(&plus.quaternion(), &q0)
            - attitude_error_ned(&minus.quaternion(), &q0))
            / (2.0 * h);
        jv.set_column(c, &dv);
        ja.set_column(c, &da);
    }
    let sub = SMatrix::<f64, 7, 7>::from_fn(|r, c| p[(idx[r], idx[c])]);
    let cv = jv * sub * jv.transpose();
    let ca = ja * sub * ja.transpose();
    let sd = |m: &nalgebra::Matrix3<f64>, k: usize| m[(k, k)].max(0.0).sqrt();
    NedSigmas {
        position_m: [diag(s::X), diag(s::Y), diag(s::Z)],
        velocity_mps: [sd(&cv, 0), sd(&cv, 1), sd(&cv, 2)],
        attitude_rad: [sd(&ca, 0), sd(&ca, 1), sd(&ca, 2)],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_heading_variance_shows_as_the_down_rotation_and_moves_the_velocity_sideways() {
        // Flying north at 10 m/s, level; the heading known to 0.01 rad and nothing else uncertain.
        let mut x = State23::default();
        x.set_quaternion(UnitQuaternion::from_euler_angles(0.0, 0.0, 0.0));
        x.set_velocity_body(Vector3::new(10.0, 0.0, 0.0));
        let mut p = Cov::zeros();
        let mut rotated = x;
        crate::heading::rotate_heading(&mut rotated, &mut p, 0.0, 0.01);
        let sig = ned_sigmas(&rotated, &p);
        assert!(sig.attitude_rad[0] < 1e-9 && sig.attitude_rad[1] < 1e-9);
        assert!((sig.attitude_rad[2] - 0.01).abs() < 1e-8, "{sig:?}");
        // A heading error of δψ turns the velocity by δψ: 0.1 m/s east, none north.
        assert!((sig.velocity_mps[1] - 0.1).abs() < 1e-7, "{sig:?}");
        assert!(sig.velocity_mps[0] < 1e-7, "{sig:?}");
    }

    #[test]
    fn body_velocity_variance_turns_with_the_heading() {
        let mut x = State23::default();
        x.set_quaternion(UnitQuaternion::from_euler_angles(
            0.0,
            0.0,
            core::f64::consts::FRAC_PI_2,
        ));
        let mut p = Cov::zeros();
        p[(s::U, s::U)] = 4.0; // forward, which is east at a heading of 90°
        let sig = ned_sigmas(&x, &p);
        assert!(
            (sig.velocity_mps[1] - 2.0).abs() < 1e-6 && sig.velocity_mps[0] < 1e-6,
            "{sig:?}"
        );
        assert_eq!(sig.position_m, [0.0; 3]);
    }

    #[test]
    fn the_attitude_error_is_the_rotation_between() {
        let a = UnitQuaternion::from_euler_angles(0.1, -0.2, 2.0);
        let b = UnitQuaternion::from_euler_angles(0.1, -0.2, 2.03);
        let e = attitude_error_ned(&b, &a);
        assert!((e - Vector3::new(0.0, 0.0, 0.03)).norm() < 1e-12, "{e}");
    }
}
