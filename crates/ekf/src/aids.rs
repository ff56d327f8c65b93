//! The measurement models, one per aid source (paper §5.1: `Y_IMU = [F − g; Ω; M]`,
//! `Y_GPS = [X; V]`, plus the barometer).
//!
//! Each model is a function of the state written once, over dual numbers, so that its prediction Ŷ
//! and its Jacobian C = ∂h/∂X come out of one evaluation, exact to rounding.

use heli_model::real::{Dual, Real};
use heli_model::state::{self as s, State23, N_STATES};
use heli_model::{Controls, Parameters};
use nalgebra::{SMatrix, SVector, Vector3};

/// The aid sources, for counters and configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Source {
    /// Accelerometer (specific force predicted by the flight-dynamics model).
    Accel,
    /// Gyro (body rates).
    Gyro,
    /// Magnetometer (the earth's field in body axes).
    Mag,
    /// Barometer (altitude above the reference).
    Baro,
    /// GPS position (local NED).
    GpsPos,
    /// GPS velocity (NED).
    GpsVel,
}

impl Source {
    /// Every source, in counter order.
    pub const ALL: [Source; 6] = [
        Source::Accel,
        Source::Gyro,
        Source::Mag,
        Source::Baro,
        Source::GpsPos,
        Source::GpsVel,
    ];

    /// Index into per-source arrays.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Name used in logs and CSV headers.
    pub const fn name(self) -> &'static str {
        match self {
            Source::Accel => "accel",
            Source::Gyro => "gyro",
            Source::Mag => "mag",
            Source::Baro => "baro",
            Source::GpsPos => "gps_pos",
            Source::GpsVel => "gps_vel",
        }
    }
}

/// The state as constants, except the `seeds`: the k-th of them carries partial k.
///
/// A measurement depends on a few states only. Duals over those alone give the same value and the
/// same partials for them, bit for bit (a dual's partials are computed lane by lane, each from the
/// values and its own lane), and an exact zero for the others — at a fraction of the cost of 23
/// partials. Each function below names the states its prediction depends on; the tests check the
/// lists against full 23-partial Jacobians.
fn seeded<const K: usize>(x: &State23, seeds: &[usize; K]) -> [Dual<K>; N_STATES] {
    let mut xd: [Dual<K>; N_STATES] = core::array::from_fn(|i| Dual::cst(x.0[i]));
    for (k, &i) in seeds.iter().enumerate() {
        if let Some(v) = xd.get_mut(i) {
            *v = Dual::var(x.0[i], k);
        }
    }
    xd
}

/// Ŷ and C from outputs over [`seeded`] duals: partial k is column `seeds[k]`, the others are zero.
fn split<const K: usize, const M: usize>(
    h: [Dual<K>; M],
    seeds: &[usize; K],
) -> (SVector<f64, M>, SMatrix<f64, M, N_STATES>) {
    let mut c = SMatrix::<f64, M, N_STATES>::zeros();
    for (m, hm) in h.iter().enumerate() {
        for (k, &j) in seeds.iter().enumerate() {
            if j < N_STATES {
                c[(m, j)] = hm.du[k];
            }
        }
    }
    (SVector::from_fn(|i, _| h[i].re), c)
}

fn rotation<const K: usize>(x: &[Dual<K>; N_STATES]) -> [[Dual<K>; 3]; 3] {
    heli_model::terms::rotation_body_to_ned(&[x[s::Q0], x[s::Q1], x[s::Q2], x[s::Q3]])
}

/// The states the specific force depends on in flight: it is the non-gravitational force over m,
/// f = (R_aero + F_tail + F_u)/m, with the thrust's ground effect (z) and the flapping (a, b); the
/// Ω × V and gravity terms of f = V̇ + Ω × V − Rᵀg cancel (their 23-partial Jacobian columns are
/// rounding residues, below 2e-14 of the largest entry).
const ACCEL_STATES_IN_FLIGHT: [usize; 6] = [s::Z, s::A, s::B, s::FUX, s::FUY, s::FUZ];
/// On the ground V̇ = −V/τ_g, so f = −V/τ_g + Ω × V − Rᵀg: the velocity, the attitude and the rates.
const ACCEL_STATES_ON_GROUND: [usize; 10] = [
    s::U,
    s::V,
    s::W,
    s::Q0,
    s::Q1,
    s::Q2,
    s::Q3,
    s::P,
    s::QR,
    s::R,
];
const QUATERNION: [usize; 4] = [s::Q0, s::Q1, s::Q2, s::Q3];

fn specific_force<const K: usize>(
    x: &State23,
    u: &Controls,
    p: &Parameters,
    on_ground: bool,
    seeds: &[usize; K],
) -> (SVector<f64, 3>, SMatrix<f64, 3, N_STATES>) {
    let xd = seeded(x, seeds);
    let ua = u.to_array().map(Dual::cst);
    let f = heli_model::model::specific_force_generic(&xd, &ua, p, on_ground);
    split(f, seeds)
}

/// Accelerometer: the specific force the model predicts at the CG, body axes, m/s².
pub fn accel(
    x: &State23,
    u: &Controls,
    p: &Parameters,
    on_ground: bool,
) -> (SVector<f64, 3>, SMatrix<f64, 3, N_STATES>) {
    if on_ground {
        specific_force(x, u, p, on_ground, &ACCEL_STATES_ON_GROUND)
    } else {
        specific_force(x, u, p, on_ground, &ACCEL_STATES_IN_FLIGHT)
    }
}

/// Gyro: the body rates.
pub fn gyro(x: &State23) -> (SVector<f64, 3>, SMatrix<f64, 3, N_STATES>) {
    let seeds = [s::P, s::QR, s::R];
    let xd = seeded(x, &seeds);
    split([xd[s::P], xd[s::QR], xd[s::R]], &seeds)
}

/// Magnetometer: the earth's field `m_ned` expressed in body axes, Rᵀ m.
pub fn mag(x: &State23, m_ned: &Vector3<f64>) -> (SVector<f64, 3>, SMatrix<f64, 3, N_STATES>) {
    let xd = seeded(x, &QUATERNION);
    let r = rotation(&xd);
    split(
        core::array::from_fn(|i| r[0][i] * m_ned.x + r[1][i] * m_ned.y + r[2][i] * m_ned.z),
        &QUATERNION,
    )
}

/// Barometer: altitude above the reference, up, m (= −z in NED).
pub fn baro(x: &State23) -> (SVector<f64, 1>, SMatrix<f64, 1, N_STATES>) {
    let seeds = [s::Z];
    let xd = seeded(x, &seeds);
    split([-xd[s::Z]], &seeds)
}

/// GPS position: the NED position.
pub fn gps_pos(x: &State23) -> (SVector<f64, 3>, SMatrix<f64, 3, N_STATES>) {
    let seeds = [s::X, s::Y, s::Z];
    let xd = seeded(x, &seeds);
    split([xd[s::X], xd[s::Y], xd[s::Z]], &seeds)
}

/// GPS velocity: the NED velocity R V.
pub fn gps_vel(x: &State23) -> (SVector<f64, 3>, SMatrix<f64, 3, N_STATES>) {
    let seeds = [s::U, s::V, s::W, s::Q0, s::Q1, s::Q2, s::Q3];
    let xd = seeded(x, &seeds);
    let r = rotation(&xd);
    let v = [xd[s::U], xd[s::V], xd[s::W]];
    split(heli_model::terms::position_rate(&r, &v), &seeds)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    /// Central finite differences of a measurement function.
    fn numeric<const M: usize>(
        x: &State23,
        h: impl Fn(&State23) -> SVector<f64, M>,
    ) -> SMatrix<f64, M, N_STATES> {
        let mut c = SMatrix::<f64, M, N_STATES>::zeros();
        for j in 0..N_STATES {
            let e = 1e-6 * (1.0 + x.0[j].abs());
            let (mut a, mut b) = (*x, *x);
            a.0[j] += e;
            b.0[j] -= e;
            c.set_column(j, &((h(&a) - h(&b)) / (2.0 * e)));
        }
        c
    }

    fn state() -> State23 {
        let mut x = State23::default();
        x.set_quaternion(UnitQuaternion::from_euler_angles(0.1, -0.2, 1.3));
        x.set_velocity_body(Vector3::new(3.0, -1.0, 0.5));
        x.set_rates(Vector3::new(0.1, 0.2, -0.3));
        x.set_position(Vector3::new(5.0, 6.0, -7.0));
        x.0[s::A] = 0.02;
        x.0[s::B] = -0.01;
        x
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let x = state();
        let m = Vector3::new(2.1e-5, 0.0, 4.2e-5);
        let p = Parameters::paper_airframe();
        let u = Controls::default();
        let close = |a: &dyn Fn() -> f64, what: &str| assert!(a() < 1e-5, "{what}: {}", a());
        close(
            &|| (mag(&x, &m).1 - numeric(&x, |x| mag(x, &m).0)).abs().max() / 4.2e-5,
            "mag",
        );
        close(
            &|| (gps_vel(&x).1 - numeric(&x, |x| gps_vel(x).0)).abs().max(),
            "gps_vel",
        );
        close(
            &|| {
                (accel(&x, &u, &p, false).1 - numeric(&x, |x| accel(x, &u, &p, false).0))
                    .abs()
                    .max()
                    / 10.0
            },
            "accel",
        );
        assert_eq!(gps_pos(&x).1[(2, s::Z)], 1.0);
        assert_eq!(baro(&x).1[(0, s::Z)], -1.0);
        assert_eq!(gyro(&x).1[(1, s::QR)], 1.0);
    }

    /// Ŷ and C with 23 partials, the reference of the seeded evaluations.
    fn full<const M: usize>(
        x: &State23,
        h: impl Fn(&[Dual<N_STATES>; N_STATES]) -> [Dual<N_STATES>; M],
    ) -> (SVector<f64, M>, SMatrix<f64, M, N_STATES>) {
        let xd: [Dual<N_STATES>; N_STATES] = core::array::from_fn(|i| Dual::var(x.0[i], i));
        let y = h(&xd);
        (
            SVector::from_fn(|i, _| y[i].re),
            SMatrix::from_fn(|i, j| y[i].du[j]),
        )
    }

    /// The states each measurement is evaluated over are all it depends on: at random states
    /// (both modes, random controls) the prediction and the Jacobian's columns for those states are
    /// the 23-partial ones bit for bit, and the 23-partial Jacobian's other columns are rounding
    /// residues (≤ 1e-13 of its largest entry) where the seeded one has exact zeros.
    #[test]
    fn seeded_jacobians_equal_the_full_ones() {
        let mut rng = crate::update::tests::Rng(0xACCE1);
        let p = Parameters::paper_airframe();
        let m_ned = Vector3::new(2.1e-5, 0.3e-5, 4.2e-5);
        let mut worst_residue: f64 = 0.0;
        for case in 0..400 {
            let mut x = State23::default();
            for (i, v) in x.0.iter_mut().enumerate() {
                let scale = [
                    30.0, 30.0, 10.0, 10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0,
                ]
                .get(i)
                .copied()
                .unwrap_or(if i < s::FUX { 0.1 } else { 5.0 });
                *v = scale * rng.next();
            }
            x.0[s::Z] = 0.5 * rng.next() - 2.0 * (rng.next() + 1.0); // the ground-effect region too
            let u = Controls::from_array(core::array::from_fn(|_| 300.0 * rng.next()));
            let on_ground = case % 3 == 0;
            let check = |name: &str,
                         (y, c): (SVector<f64, 3>, SMatrix<f64, 3, N_STATES>),
                         (y_ref, c_ref): (SVector<f64, 3>, SMatrix<f64, 3, N_STATES>)|
             -> f64 {
                assert_eq!(y, y_ref, "{name}: the prediction");
                let scale = c_ref.abs().max().max(1e-300);
                let mut residue: f64 = 0.0;
                for j in 0..N_STATES {
                    if c.column(j).iter().all(|v| *v == 0.0) {
                        residue = residue.max(c_ref.column(j).abs().max() / scale);
                    } else {
                        assert_eq!(c.column(j), c_ref.column(j), "{name}: column {j}");
                    }
                }
                assert!(
                    residue <= 1e-13,
                    "{name}: a dropped column carries {residue:e}"
                );
                residue
            };
            let ua = u.to_array().map(Dual::cst);
            worst_residue = worst_residue.max(check(
                "accel",
                accel(&x, &u, &p, on_ground),
                full(&x, |xd| {
                    heli_model::model::specific_force_generic(xd, &ua, &p, on_ground)
                }),
            ));
            check(
                "mag",
                mag(&x, &m_ned),
                full(&x, |xd| {
                    let r = rotation(xd);
                    core::array::from_fn(|i| {
                        r[0][i] * m_ned.x + r[1][i] * m_ned.y + r[2][i] * m_ned.z
                    })
                }),
            );
            check(
                "gps_vel",
                gps_vel(&x),
                full(&x, |xd| {
                    let v = [xd[s::U], xd[s::V], xd[s::W]];
                    heli_model::terms::position_rate(&rotation(xd), &v)
                }),
            );
            check(
                "gps_pos",
                gps_pos(&x),
                full(&x, |xd| [xd[s::X], xd[s::Y], xd[s::Z]]),
            );
            check(
                "gyro",
                gyro(&x),
                full(&x, |xd| [xd[s::P], xd[s::QR], xd[s::R]]),
            );
            let (y, c) = baro(&x);
            assert_eq!(y[0], -x.0[s::Z]);
            assert_eq!(c, full(&x, |xd| [-xd[s::Z]]).1);
        }
        println!("largest dropped accelerometer partial: {worst_residue:e} of the largest");
    }

    #[test]
    fn level_and_north_the_field_is_seen_unrotated() {
        let mut x = State23::default();
        x.set_quaternion(UnitQuaternion::identity());
        let m = Vector3::new(2e-5, 0.0, 4e-5);
        assert!((mag(&x, &m).0 - m).norm() < 1e-18);
        // Heading east (yaw +90°): the north field comes in from the body's left (−y).
        x.set_quaternion(UnitQuaternion::from_euler_angles(
            0.0,
            0.0,
            core::f64::consts::FRAC_PI_2,
        ));
        let seen = mag(&x, &m).0;
        assert!(
            (seen - Vector3::new(0.0, -2e-5, 4e-5)).norm() < 1e-12,
            "{seen}"
        );
    }
}
