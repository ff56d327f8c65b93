//! The cases `benches/filter.rs` times and `examples/callgrind.rs` counts, defined once so that the
//! instruction counts and the timings are of the same computation.

use heli_ekf::filter::{Aid, EkfConfig, Filter, TimedAid};
use heli_ekf::process::{ImuSample, ProcessModel};
use heli_ekf::update::{
    bound_diagonal, chi2_quantile, fuse, project_unit_quaternion, Cov, Outcome, Vector,
};
use heli_model::state::{self as s, State23};
use heli_model::Controls;
use nalgebra::{SMatrix, SVector, Vector3};

/// The earth field the cases' magnetometer measures, T (NED).
pub const MAG_NED: Vector3<f64> = Vector3::new(2e-5, 0.0, 4e-5);

/// A level, still IMU sample.
pub fn imu() -> ImuSample {
    ImuSample {
        f_b_mps2: Vector3::new(0.0, 0.0, -9.81),
        omega_b_radps: Vector3::zeros(),
    }
}

/// A filter after 200 steps of still IMU samples with a fresh magnetometer sample each, and the
/// time of its next step.
pub fn warmed(model: ProcessModel) -> (Filter, f64) {
    let mut f = Filter::new(EkfConfig::paper_defaults(model));
    let mut t = 0.0;
    for _ in 0..200 {
        let mag = [TimedAid {
            t_s: t - 0.004,
            aid: Aid::Mag(MAG_NED),
        }];
        f.step(t, Controls::default(), false, Some(imu()), &mag);
        t += 1.0 / 75.0;
    }
    (f, t)
}

/// One aid's update as the filter runs it: fuse, then renormalise, project and bound.
pub fn update<const M: usize>(
    x: &mut State23,
    p: &mut Cov,
    (y, c): (SVector<f64, M>, SMatrix<f64, M, 23>),
    meas: SVector<f64, M>,
    sigma: f64,
    bounds: &(Vector, Vector),
) -> Outcome {
    let r = SVector::<f64, M>::repeat(sigma * sigma);
    let out = fuse(&mut x.0, p, &(meas - y), &c, &r, chi2_quantile(M, 0.9999));
    if matches!(out, Outcome::Fused { .. }) {
        x.normalize_quaternion();
        let q = [x.0[s::Q0], x.0[s::Q1], x.0[s::Q2], x.0[s::Q3]];
        project_unit_quaternion(p, s::Q0, &q);
        bound_diagonal(p, &bounds.0, &bounds.1);
    }
    out
}
