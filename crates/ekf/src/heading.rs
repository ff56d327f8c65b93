//! Where the heading comes from: the magnetometer measured against the earth's field at the site.
//!
//! The accelerometer gives the tilt at initialisation; the heading needs a reference, the field's
//! direction in NED ([`MagReference`]). Until the reference is known the filter runs with the
//! heading it has (0 at initialisation, carried by the gyros), fuses no magnetometer sample, and
//! says it is not healthy. It keeps, meanwhile, the mean of the measured field *rotated into its own
//! frame* ([`FrameFieldMean`]): whatever the helicopter does, that frame differs from NED by one
//! rotation about the vertical, δ, so the mean is R_z(−δ)·m_NED and δ is the angle between the
//! reference's horizontal direction and the mean's. When the reference arrives (the WMM at the
//! first GPS fix, or a configured field at once) the whole estimate — and every state in the
//! history — is turned by δ about the vertical ([`rotate_heading`]), its heading variance set to
//! what the alignment knows, and from then on the magnetometer is fused.
//!
//! This works on the skids (the usual case) and in the air (a filter restarted in flight), at any
//! heading: the mean is taken in the filter's frame, not the body's.

use heli_model::state::{self as s, State23};
use nalgebra::{UnitQuaternion, Vector3};

use crate::update::{project_unit_quaternion, Cov};

/// The earth's field the magnetometer is measured against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MagReference {
    /// The World Magnetic Model at the first good GPS fix, on the fix's date (the default). The
    /// heading is unknown, and the filter unhealthy, until that fix.
    Wmm,
    /// A configured field in NED, T (a site surveyed once; flights without GPS).
    Fixed(Vector3<f64>),
    /// The field measured at initialisation, its horizontal part taken as north: the heading at
    /// power-up becomes 0. Only for bench tests of a helicopter that never flies on its heading
    /// (explicit opt-in: the daemon warns).
    Learn,
}

/// Samples the frame-field mean needs before it aligns the heading (≈ 0.2 s of HMR2300 samples).
pub const ALIGN_MIN_SAMPLES: u32 = 30;

/// The mean's window, samples (≈ 1 s at 154 Hz): a running mean up to here, then exponential, so
/// that a slow drift of the unaided heading does not smear it.
const MEAN_WINDOW: u32 = 150;

/// A heading known by alignment alone (before any magnetometer update) is known to this, rad, on top
/// of the reference's own uncertainty: the tilt's error at initialisation (≈ 0.3°) times the field's
/// inclination, the magnetometer's noise in the mean.
pub const ALIGN_SIGMA_RAD: f64 = 0.026; // 1.5°

/// The measured field, rotated into the filter's frame by the estimate's attitude, averaged.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameFieldMean {
    mean: Vector3<f64>,
    n: u32,
}

impl FrameFieldMean {
    /// Adds one sample (body axes, T) at attitude `q` (body → frame).
    pub fn add(&mut self, q: &UnitQuaternion<f64>, m_b: &Vector3<f64>) {
        let m = q * m_b;
        if !(m.iter().all(|v| v.is_finite())) {
            return;
        }
        self.n = (self.n + 1).min(MEAN_WINDOW);
        self.mean += (m - self.mean) / f64::from(self.n);
    }

    /// A mean of `n` samples (at most the window) all equal to `m_b` at attitude `q`: the
    /// initialisation's averaged field, which counts as that many samples.
    pub fn seeded(q: &UnitQuaternion<f64>, m_b: &Vector3<f64>, n: u32) -> Self {
        let m = q * m_b;
        match m.iter().all(|v| v.is_finite()) && n > 0 {
            true => Self {
                mean: m,
                n: n.min(MEAN_WINDOW),
            },
            false => Self::default(),
        }
    }

    /// Samples in the mean (at most the window).
    pub fn samples(&self) -> u32 {
        self.n
    }

    /// The rotation δ about the vertical that takes the filter's frame to NED, given the reference
    /// field in NED; `None` without enough samples or a horizontal field to measure.
    pub fn heading_offset(&self, reference_ned: &Vector3<f64>) -> Option<f64> {
        let h = self.mean.xy().norm();
        let ok = self.n >= ALIGN_MIN_SAMPLES && h > 0.1 * self.mean.norm() && h.is_finite();
        let r = reference_ned.xy();
        (ok && r.norm() > 0.0).then(|| wrap(r.y.atan2(r.x) - self.mean.y.atan2(self.mean.x)))
    }
}

/// An angle in (−π, π].
pub fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(core::f64::consts::TAU);
    if w > core::f64::consts::PI {
        w - core::f64::consts::TAU
    } else {
        w
    }
}

/// Turns the estimate by `delta_rad` about the vertical (NED down: a heading change of `delta_rad`),
/// and its covariance with it; then sets the heading's variance to `sigma_rad²`, uncorrelated with
/// the other states (what the alignment knows is independent of what the filter knew).
///
/// The quaternion q (body → NED) becomes q_δ ⊗ q, a linear map L(q_δ) of the four components, so
/// the covariance becomes T P Tᵀ with T = L(q_δ) on the quaternion block. The heading direction in
/// quaternion space is g = ∂(R_z(ε) ⊗ q)/∂ε = ½ (−q3, −q2, q1, q0); the variance along g is
/// removed (the projection the filter uses for the norm) and σ² g gᵀ added.
pub fn rotate_heading(x: &mut State23, p: &mut Cov, delta_rad: f64, sigma_rad: f64) {
    let (sn, c) = (0.5 * delta_rad).sin_cos();
    // L(q_δ) for q_δ = (c, 0, 0, sn): rows give (w, x, y, z) of q_δ ⊗ q.
    let l = [
        [c, 0.0, 0.0, -sn],
        [0.0, c, -sn, 0.0],
        [0.0, sn, c, 0.0],
        [sn, 0.0, 0.0, c],
    ];
    let q0 = s::Q0;
    let q: [f64; 4] = core::array::from_fn(|k| x.0[q0 + k]);
    for (i, row) in l.iter().enumerate() {
        x.0[q0 + i] = (0..4).map(|k| row[k] * q[k]).sum();
    }
    // Rows, then columns, of the quaternion block: P ← T P Tᵀ.
    for j in 0..s::N_STATES {
        let col: [f64; 4] = core::array::from_fn(|k| p[(q0 + k, j)]);
        for (i, row) in l.iter().enumerate() {
            p[(q0 + i, j)] = (0..4).map(|k| row[k] * col[k]).sum();
        }
    }
    for i in 0..s::N_STATES {
        let r: [f64; 4] = core::array::from_fn(|k| p[(i, q0 + k)]);
        for (j, row) in l.iter().enumerate() {
            p[(i, q0 + j)] = (0..4).map(|k| row[k] * r[k]).sum();
        }
    }
    let q: [f64; 4] = core::array::from_fn(|k| x.0[q0 + k]);
    let g = [-0.5 * q[3], -0.5 * q[2], 0.5 * q[1], 0.5 * q[0]];
    project_unit_quaternion(p, q0, &g);
    let var = sigma_rad * sigma_rad;
    for i in 0..4 {
        for j in 0..4 {
            p[(q0 + i, q0 + j)] += var * g[i] * g[j];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(roll: f64, pitch: f64, yaw: f64) -> State23 {
        let mut x = State23::default();
        x.set_quaternion(UnitQuaternion::from_euler_angles(roll, pitch, yaw));
        x
    }

    #[test]
    fn the_offset_is_found_at_any_heading_and_tilt() {
        let field = Vector3::new(2.1e-5, -0.4e-5, 4.2e-5);
        for k in 0..36 {
            let true_yaw = f64::from(k) * 10f64.to_radians();
            let believed = 0.3; // the filter's heading, wrong by `true_yaw − 0.3`
            let (roll, pitch) = (0.05 * f64::from(k % 5), -0.04 * f64::from(k % 3));
            let truth = UnitQuaternion::from_euler_angles(roll, pitch, true_yaw);
            let filter = UnitQuaternion::from_euler_angles(roll, pitch, believed);
            let m_b = truth.inverse() * field;
            let mut mean = FrameFieldMean::default();
            assert_eq!(mean.heading_offset(&field), None);
            for _ in 0..ALIGN_MIN_SAMPLES {
                mean.add(&filter, &m_b);
            }
            let delta = mean.heading_offset(&field).expect("enough samples");
            assert!(
                wrap(delta - (true_yaw - believed)).abs() < 1e-9,
                "{k}: {delta}"
            );
        }
    }

    #[test]
    fn rotating_turns_the_heading_and_sets_its_variance() {
        let mut x = state(0.1, -0.2, 0.4);
        let mut p = Cov::from_diagonal_element(0.04);
        rotate_heading(&mut x, &mut p, 2.0, 0.01);
        let (roll, pitch, yaw) = x.quaternion().euler_angles();
        assert!((roll - 0.1).abs() < 1e-12 && (pitch + 0.2).abs() < 1e-12);
        assert!((wrap(yaw - 2.4)).abs() < 1e-12, "{yaw}");
        // The heading's variance, gᵀ P g / |g|⁴ (|g|² = ¼), is σ².
        let q = x.quaternion_raw();
        let g = [-0.5 * q.k, -0.5 * q.j, 0.5 * q.i, 0.5 * q.w];
        let along: f64 = (0..4)
            .flat_map(|i| (0..4).map(move |j| (i, j)))
            .map(|(i, j)| g[i] * p[(s::Q0 + i, s::Q0 + j)] * g[j])
            .sum::<f64>()
            / 0.0625;
        assert!((along - 1e-4).abs() < 1e-12, "{along}");
        // Symmetric, and nothing outside the quaternion block touched.
        assert!((p - p.transpose()).amax() < 1e-15);
        assert_eq!(p[(s::X, s::X)], 0.04);
        assert_eq!(p[(s::X, s::Q0)], 0.0);
    }

    #[test]
    fn wrap_keeps_angles_in_half_open_pi() {
        assert!((wrap(3.0 * core::f64::consts::PI) - core::f64::consts::PI).abs() < 1e-12);
        assert!((wrap(-0.1) + 0.1).abs() < 1e-15);
        assert!((wrap(7.0) - (7.0 - core::f64::consts::TAU)).abs() < 1e-12);
    }
}
