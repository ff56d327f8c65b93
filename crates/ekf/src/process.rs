//! Prediction (paper §5.1): the state through the process model, the covariance through its
//! linearisation.
//!
//! ```text
//! X_p = X_e + F(X_e, U) Ts
//! P_p = (I + A Ts) P_e (I + A Ts)ᵀ + Q Ts + (A Q + Q Aᵀ) Ts²/2 + A Q Aᵀ Ts³/3
//! ```
//!
//! The Q terms are the exact second-order expansion of ∫ e^{Aτ} Q e^{Aᵀτ} dτ over the step for a
//! continuous white process noise of spectral density Q.
//!
//! Two process models share the 23-state vector, so they run on the same data and are compared side
//! by side:
//!
//! * [`ProcessModel::Helicopter`] — the paper's: F is the flight-dynamics model driven by the servo
//!   commands; the IMU is a *measurement* (specific force and angular rate predicted by the model).
//! * [`ProcessModel::Kinematic`] — the classic strapdown INS the paper argues against: the IMU is the
//!   *input* (V̇ = f + Rᵀg − Ω×V, q̇ = ½ q ⊗ Ω with the measured f and Ω), the rate states follow the
//!   gyro, and the rotor and unknown-force states, which nothing observes, decay to zero. The IMU's
//!   noise enters the covariance through G = ∂F/∂(f, Ω) as Q_imu = G diag(σ_f², σ_Ω²) Gᵀ.

use heli_model::generated::{
    inertia_is_diagonal, A_PATTERN_FLIGHT, A_PATTERN_FLIGHT_DIAGONAL_INERTIA, A_PATTERN_GROUND,
};
use heli_model::real::{Dual, Real};
use heli_model::state::{self as s, State23, N_STATES};
use heli_model::{Controls, Parameters};
use nalgebra::{SMatrix, SVector, Vector3};

use crate::update::{Cov, Vector, N};

/// Which process model drives the prediction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcessModel {
    /// The helicopter's flight-dynamics model, driven by the controls (the paper's filter).
    Helicopter,
    /// Strapdown inertial navigation driven by the IMU (the baseline).
    Kinematic,
}

/// One IMU sample in SI units, body axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Specific force, m/s².
    pub f_b_mps2: Vector3<f64>,
    /// Angular rate, rad/s.
    pub omega_b_radps: Vector3<f64>,
}

/// Noise of the IMU as the kinematic model's input (white, per axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuInputNoise {
    /// Accelerometer noise density, m/s²/√Hz.
    pub accel_density: f64,
    /// Gyro noise density, rad/s/√Hz.
    pub gyro_density: f64,
}

/// The kinematic model's F, generic so that its Jacobians come out of dual numbers.
fn kinematic_derivative<T: Real>(
    x: &[T; N_STATES],
    f_b: &[T; 3],
    omega: &[T; 3],
    g: f64,
    tau_decay_s: f64,
) -> [T; N_STATES] {
    let zero = T::cst(0.0);
    let mut out = [zero; N_STATES];
    let q = [x[s::Q0], x[s::Q1], x[s::Q2], x[s::Q3]];
    let rot = heli_model::terms::rotation_body_to_ned(&q);
    let vel = [x[s::U], x[s::V], x[s::W]];
    let x_dot = heli_model::terms::position_rate(&rot, &vel);
    // Rᵀ g: gravity (0, 0, g) in NED, expressed in body axes.
    let g_b = [rot[2][0] * g, rot[2][1] * g, rot[2][2] * g];
    let wxv = heli_model::terms::cross(omega, &vel);
    let q_dot = heli_model::terms::quaternion_rate(&q, omega);
    for i in 0..3 {
        out[s::X + i] = x_dot[i];
        out[s::U + i] = f_b[i] + g_b[i] - wxv[i];
        // The rate states track the gyro (a fast first-order follower so that they stay observable
        // in the output, not a dynamic of the model).
        out[s::P + i] = (omega[i] - x[s::P + i]) / 0.02;
    }
    out[s::Q0..s::Q0 + 4].copy_from_slice(&q_dot);
    for i in s::A..N_STATES {
        out[i] = -x[i] / tau_decay_s;
    }
    out
}

/// Everything the prediction needs besides the state.
#[derive(Debug, Clone, Copy)]
pub struct Inputs<'a> {
    /// Servo commands in effect over the step.
    pub controls: Controls,
    /// Landing switches closed.
    pub on_ground: bool,
    /// The IMU sample at the start of the step (the kinematic model's input).
    pub imu: Option<ImuSample>,
    /// Model parameters.
    pub params: &'a Parameters,
}

/// The kinematic model's IMU sample (a level, still reading without one).
fn imu_or_still(inputs: &Inputs<'_>) -> ([f64; 3], [f64; 3]) {
    let imu = inputs.imu.unwrap_or(ImuSample {
        f_b_mps2: Vector3::new(0.0, 0.0, -inputs.params.g),
        omega_b_radps: Vector3::zeros(),
    });
    let (f, w) = (imu.f_b_mps2, imu.omega_b_radps);
    ([f.x, f.y, f.z], [w.x, w.y, w.z])
}

/// Time constant of the kinematic model's decay of the states nothing observes, s.
const KINEMATIC_DECAY_S: f64 = 1.0;

/// F(X, U) alone, in plain f64 (a few per cent of the cost of F with A by dual numbers).
pub fn derivative(model: ProcessModel, x: &State23, inputs: &Inputs<'_>) -> Vector {
    match model {
        ProcessModel::Helicopter => {
            heli_model::derivative(x, &inputs.controls, inputs.params, inputs.on_ground)
        }
        ProcessModel::Kinematic => {
            let (fb, om) = imu_or_still(inputs);
            let xa: [f64; N_STATES] = core::array::from_fn(|i| x.0[i]);
            let f = kinematic_derivative(&xa, &fb, &om, inputs.params.g, KINEMATIC_DECAY_S);
            SVector::from(f)
        }
    }
}

/// The linearisation the covariance prediction uses over one IMU interval: A = ∂F/∂X with the
/// pattern of its non-zero entries and, for the kinematic model, the IMU-noise density G Q_imu Gᵀ
/// (the helicopter model's Q is diagonal and has no such part).
///
/// The paper's discrete prediction linearises once per sampling period Ts, at X_e. When an aid
/// falls inside the interval (the magnetometer's sample, 4 ms before the IMU's, in every frame) the
/// interval is integrated in two sub-steps, and both use the A of the interval's first one: the
/// state is advanced with F at each sub-step's start, the covariance with A held — the paper's own
/// approximation, a linearisation per Ts, kept when the interval is split. A held sub-step costs F
/// alone. The helicopter model's A comes from code generated from its equations
/// (`heli_model::generated`: the dual numbers' A to 1e-12, in a sixth of their instructions), the
/// kinematic model's from 23-partial duals.
pub struct Linearisation {
    a: Cov,
    /// The model whose A `a` holds: the generated helicopter A writes only its structural
    /// pattern, so a matrix another model wrote is zeroed first.
    a_model: Option<ProcessModel>,
    /// A's non-zeros found in its values (kinematic model, a given A).
    rows: SparsePattern,
    /// The generated code's structural pattern of the current mode (helicopter model), used
    /// instead of `rows`: known at compile time, so nothing is scanned.
    fixed_rows: Option<&'static SparsePattern>,
    /// The dense part of Q (G Q_imu Gᵀ), used when `dense_q`.
    q_imu: Cov,
    dense_q: bool,
    /// Whether this holds the current interval's linearisation (cleared at an interval's start).
    held: bool,
    /// Linearisations computed so far (A evaluations).
    refreshes: u64,
}

impl Linearisation {
    /// An empty one (A = 0, nothing held), to be filled by [`Self::refresh`].
    pub fn empty() -> Self {
        Self {
            a: Cov::zeros(),
            a_model: None,
            rows: SparsePattern {
                len: [0; N],
                col: [[0; N]; N],
            },
            fixed_rows: None,
            q_imu: Cov::zeros(),
            dense_q: false,
            held: false,
            refreshes: 0,
        }
    }

    /// A given matrix (and an optional dense part of Q) as a linearisation.
    pub fn new(a: Cov, q_extra: Option<Cov>) -> Self {
        let mut out = Self::empty();
        out.a = a;
        out.rows.refresh(&out.a);
        if let Some(q) = q_extra {
            out.q_imu = q;
            out.dense_q = true;
        }
        out.held = true;
        out
    }

    /// F and the linearisation at `x` (one dual-number evaluation gives both).
    pub fn at(
        model: ProcessModel,
        x: &State23,
        inputs: &Inputs<'_>,
        imu_noise: &ImuInputNoise,
    ) -> (Vector, Self) {
        let mut out = Self::empty();
        let f = out.refresh(model, x, inputs, imu_noise);
        (f, out)
    }

    /// Linearises at `x` in place and returns F there; the result is then held.
    pub fn refresh(
        &mut self,
        model: ProcessModel,
        x: &State23,
        inputs: &Inputs<'_>,
        imu_noise: &ImuInputNoise,
    ) -> Vector {
        let f = match model {
            ProcessModel::Helicopter => {
                self.dense_q = false;
                // The generated code leaves A's structural zeros as it finds them: zero (a fresh
                // or a helicopter A) or zeroed here.
                if self.a_model != Some(ProcessModel::Helicopter) {
                    self.a = Cov::zeros();
                }
                heli_model::generated::derivative_and_jacobian_into(
                    x,
                    &inputs.controls,
                    inputs.params,
                    inputs.on_ground,
                    &mut self.a,
                )
            }
            ProcessModel::Kinematic => {
                let (fb, om) = imu_or_still(inputs);
                let (g, tau) = (inputs.params.g, KINEMATIC_DECAY_S);
                // A: duals over the state.
                let xd: [Dual<N_STATES>; N_STATES] = core::array::from_fn(|i| Dual::var(x.0[i], i));
                let fd = kinematic_derivative(&xd, &fb.map(Dual::cst), &om.map(Dual::cst), g, tau);
                heli_model::partials_into(&fd, &mut self.a);
                // G = ∂F/∂(f, Ω): duals over the six IMU inputs.
                let xc: [Dual<6>; N_STATES] = core::array::from_fn(|i| Dual::cst(x.0[i]));
                let fbd: [Dual<6>; 3] = core::array::from_fn(|i| Dual::var(fb[i], i));
                let omd: [Dual<6>; 3] = core::array::from_fn(|i| Dual::var(om[i], 3 + i));
                let gd = kinematic_derivative(&xc, &fbd, &omd, g, tau);
                let g = SMatrix::<f64, N, 6>::from_fn(|i, j| gd[i].du[j]);
                let mut noise = SMatrix::<f64, 6, 6>::zeros();
                for k in 0..3 {
                    noise[(k, k)] = imu_noise.accel_density.powi(2);
                    noise[(3 + k, 3 + k)] = imu_noise.gyro_density.powi(2);
                }
                self.q_imu = g * noise * g.transpose();
                self.dense_q = true;
                SVector::from_fn(|i, _| fd[i].re)
            }
        };
        self.a_model = Some(model);
        self.fixed_rows = match model {
            ProcessModel::Helicopter if inputs.on_ground => Some(&GROUND_ROWS),
            ProcessModel::Helicopter if inertia_is_diagonal(inputs.params) => {
                Some(&FLIGHT_DIAGONAL_INERTIA_ROWS)
            }
            ProcessModel::Helicopter => Some(&FLIGHT_ROWS),
            ProcessModel::Kinematic => {
                self.rows.refresh(&self.a);
                None
            }
        };
        self.held = true;
        self.refreshes += 1;
        f
    }

    /// How many times [`Self::refresh`] has run (A evaluated).
    pub fn refreshes(&self) -> u64 {
        self.refreshes
    }

    /// Whether it holds a linearisation (of the current interval, if cleared at its start).
    pub fn held(&self) -> bool {
        self.held
    }

    /// Forgets the linearisation (a new interval starts).
    pub fn clear(&mut self) {
        self.held = false;
    }

    /// The dense part of Q (kinematic model), if any.
    fn q_extra(&self) -> Option<&Cov> {
        self.dense_q.then_some(&self.q_imu)
    }
}

/// Predicts (x, p) over `dt_s` with process-noise density `q` (diagonal, per state), linearising
/// at `x` (a whole interval in one step).
pub fn predict(
    model: ProcessModel,
    x: &mut State23,
    p: &mut Cov,
    q_diag: &Vector,
    imu_noise: &ImuInputNoise,
    inputs: &Inputs<'_>,
    dt_s: f64,
) {
    if !(dt_s > 0.0 && dt_s.is_finite()) {
        return;
    }
    let mut lin = Linearisation::empty();
    let f = lin.refresh(model, x, inputs, imu_noise);
    advance(x, p, &f, &lin, q_diag, dt_s);
}

/// One (sub-)step: X ← X + F Ts with the given F (at X), P through the given linearisation.
pub fn advance(
    x: &mut State23,
    p: &mut Cov,
    f: &Vector,
    lin: &Linearisation,
    q_diag: &Vector,
    dt_s: f64,
) {
    if !(dt_s > 0.0 && dt_s.is_finite()) {
        return;
    }
    x.0 += f * dt_s;
    x.normalize_quaternion();
    propagate(p, lin, q_diag, dt_s);
}

/// A matrix as its columns (nalgebra's storage is column-major: `m.data.0[j]` is column j).
type Columns = [[f64; N]; N];

/// y += a x over a whole column (a fixed length, so the loop is unrolled and vectorised).
#[inline(always)]
fn axpy(y: &mut [f64; N], a: f64, x: &[f64; N]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// The pattern of A's non-zero entries: per row, the columns of its non-zeros in column order (the
/// values are read from A).
struct SparsePattern {
    len: [usize; N],
    col: [[u8; N]; N],
}

/// The helicopter model's A in flight (a general inertia, a diagonal one) and on the ground: the
/// generated code's structural non-zeros (`heli_model::generated::pattern`). An entry of these
/// that is zero at a state adds a product 0·x, nothing (A and P are finite, which the filter
/// checks): the same values as the pattern of non-zeros found at run time, without scanning A.
static FLIGHT_ROWS: SparsePattern = SparsePattern::of(&A_PATTERN_FLIGHT);
static FLIGHT_DIAGONAL_INERTIA_ROWS: SparsePattern =
    SparsePattern::of(&A_PATTERN_FLIGHT_DIAGONAL_INERTIA);
static GROUND_ROWS: SparsePattern = SparsePattern::of(&A_PATTERN_GROUND);

impl SparsePattern {
    /// The rows of a list of (row, column) entries in column-major order (at compile time).
    const fn of(entries: &[(u8, u8)]) -> Self {
        let mut out = Self {
            len: [0; N],
            col: [[0; N]; N],
        };
        let mut k = 0;
        while k < entries.len() {
            let (i, j) = entries[k];
            let i = i as usize;
            out.col[i][out.len[i]] = j;
            out.len[i] += 1;
            k += 1;
        }
        out
    }

    fn refresh(&mut self, a: &Cov) {
        let out = self;
        out.len = [0; N];
        // Column-major storage: scanning it column by column fills each row in column order. A
        // bit mask of each column's non-zero rows first (branch-free), then its set bits.
        for (j, column) in a.data.0.iter().enumerate() {
            let mut mask = 0u32;
            for (i, v) in column.iter().enumerate() {
                mask |= u32::from(*v != 0.0) << i;
            }
            while mask != 0 {
                let i = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                if let (Some(n), Some(cols)) = (out.len.get_mut(i), out.col.get_mut(i)) {
                    cols[*n] = j as u8;
                    *n += 1;
                }
            }
        }
    }
}

impl Linearisation {
    /// Row i's non-zero entries (column k, a_ik).
    #[inline(always)]
    fn row(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let a = &self.a.data.0;
        let rows = self.fixed_rows.unwrap_or(&self.rows);
        rows.col[i][..rows.len[i]].iter().map(move |&k| {
            let k = usize::from(k);
            (k, a[k][i])
        })
    }

    /// M Aᵀ as columns: column j is Σₖ a_jk M[:, k] (one column axpy per non-zero of row j).
    ///
    /// Each column is zeroed and summed on its own (184 bytes, a few vector stores) rather than the
    /// whole 4 kB matrix zero-filled first (libc's `memset`, `rep stos`): the same operations on
    /// every entry, so the result is bit-identical.
    fn times_transpose(&self, m: &Columns) -> Columns {
        core::array::from_fn(|j| {
            let mut dst = [0.0; N];
            for (k, a) in self.row(j) {
                axpy(&mut dst, a, &m[k]);
            }
            dst
        })
    }
}

/// [`propagate`] with a given A and optional dense part of Q (finds A's pattern first).
pub fn propagate_covariance(
    p: &mut Cov,
    a: &Cov,
    q_diag: &Vector,
    q_extra: Option<&Cov>,
    dt_s: f64,
) {
    propagate(p, &Linearisation::new(*a, q_extra.copied()), q_diag, dt_s);
}

/// The paper's covariance prediction, in place,
/// `P ← (I + A Ts) P (I + A Ts)ᵀ + Q Ts + (A Q + Q Aᵀ) Ts²/2 + A Q Aᵀ Ts³/3`,
/// with Q = diag(`q_diag`) + the linearisation's dense part (the helicopter model's Q is diagonal;
/// the kinematic one adds the IMU's noise through G), evaluated through the sparsity of A: the
/// generated code's structural pattern for the helicopter model, found at run time otherwise.
///
/// With W = P Aᵀ and U = Q Aᵀ (P and Q symmetric), the sum is regrouped as
///
/// ```text
/// P⁺ = Y + Yᵀ,   Y = P/2 + Ts Q/2 + Ts W₂ + (Ts²/2) (A Z)ᵀ,   W₂ = W + (Ts/2) U,   Z = W + (Ts/3) U
/// ```
///
/// (Φ P Φᵀ = P + Ts (A P + P Aᵀ) + Ts² A P Aᵀ, and A Z = A P Aᵀ + (Ts/3) A Q Aᵀ, symmetric), the
/// same value to rounding. A is kept as the lists of its non-zero entries per row, and both
/// products are sums of whole-column axpys, one per non-zero: W's column j is Σₖ a_jk P[:, k], and
/// row j of A Z is Σₖ a_jk Z[k, :] (Z stored transposed). U is sparse for a diagonal Q (entry (k, j)
/// is q_k a_jk) and N × nnz otherwise. The last pass writes Y + Yᵀ into both triangles, so P stays
/// exactly symmetric (and the rounding of A Z is symmetrised). At hover 41 of A's 529 entries are
/// non-zero, about 110 in flight: 2 N × nnz ≈ 5 000 multiply-adds instead of 4 N³ ≈ 49 000.
pub fn propagate(p: &mut Cov, lin: &Linearisation, q_diag: &Vector, dt_s: f64) {
    let q_extra = lin.q_extra();
    let (h2, h3) = (dt_s / 2.0, dt_s / 3.0);
    // w[j] = column j of W; zt[k] = row k of Z (Z transposed, so that a row of A Z is a sum of
    // contiguous rows).
    let mut w = lin.times_transpose(&p.data.0);
    // Every entry written once (no zero-fill first).
    let mut zt: Columns = core::array::from_fn(|k| core::array::from_fn(|j| w[j][k]));
    match q_extra {
        None => {
            for j in 0..N {
                for (k, a) in lin.row(j) {
                    let u = q_diag[k] * a; // U_kj
                    zt[k][j] += h3 * u;
                    w[j][k] += h2 * u;
                }
            }
        }
        Some(q) => {
            let mut u = lin.times_transpose(&q.data.0); // u[j] = column j of U
            for (j, uj) in u.iter_mut().enumerate() {
                for (k, a) in lin.row(j) {
                    uj[k] += q_diag[k] * a;
                }
            }
            for (j, (wj, uj)) in w.iter_mut().zip(&u).enumerate() {
                for (k, (wk, uk)) in wj.iter_mut().zip(uj).enumerate() {
                    zt[k][j] += h3 * uk;
                    *wk += h2 * uk;
                }
            }
        }
    }
    let half_ts2 = dt_s * dt_s / 2.0;
    let cols = &mut p.data.0;
    for (j, (col, wj)) in cols.iter_mut().zip(&w).enumerate() {
        let mut az = [0.0; N]; // row j of A Z
        for (k, a) in lin.row(j) {
            axpy(&mut az, a, &zt[k]);
        }
        for ((v, wi), azi) in col.iter_mut().zip(wj).zip(&az) {
            *v = 0.5 * *v + (dt_s * wi + half_ts2 * azi);
        }
        if let Some(q) = q_extra {
            axpy(col, h2, &q.data.0[j]);
        }
        col[j] += h2 * q_diag[j];
    }
    // P⁺ = Y + Yᵀ.
    for j in 0..N {
        let (before, from_j) = cols.split_at_mut(j);
        if let Some(col) = from_j.first_mut() {
            for (i, earlier) in before.iter_mut().enumerate() {
                let v = col[i] + earlier[j];
                col[i] = v;
                earlier[j] = v;
            }
            col[j] *= 2.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::update::tests::{dense_fuse, dense_project, rel, Rng};
    use crate::update::{bound_diagonal, fuse, project_unit_quaternion, Outcome};
    use nalgebra::UnitQuaternion;

    /// The dense reference of [`propagate_covariance`]: the paper's formula as written.
    fn dense_propagate(p: &Cov, a: &Cov, q: &Cov, dt_s: f64) -> Cov {
        let phi = Cov::identity() + a * dt_s;
        let aq = a * q;
        let mut new_p = phi * *p * phi.transpose()
            + q * dt_s
            + (aq + aq.transpose()) * (dt_s * dt_s / 2.0)
            + aq * a.transpose() * (dt_s * dt_s * dt_s / 3.0);
        crate::update::symmetrize(&mut new_p);
        new_p
    }

    /// [`propagate_covariance`] on a copy.
    fn sparse_propagate(
        p: &Cov,
        a: &Cov,
        q_diag: &Vector,
        q_extra: Option<&Cov>,
        dt_s: f64,
    ) -> Cov {
        let mut out = *p;
        propagate_covariance(&mut out, a, q_diag, q_extra, dt_s);
        out
    }

    fn sparse_random(rng: &mut Rng, density: f64, scale: f64) -> Cov {
        Cov::from_fn(|_, _| {
            if rng.next() < 2.0 * density - 1.0 {
                scale * rng.next()
            } else {
                0.0
            }
        })
    }

    #[test]
    fn the_sparse_prediction_equals_the_dense_formula_on_random_spd_p_and_sparse_a() {
        let mut rng = Rng(0x1234_5678);
        for trial in 0..300 {
            let p = rng.spd(2.0);
            let a = sparse_random(&mut rng, [0.05, 0.3, 0.6, 1.0][trial % 4], 20.0);
            // Diagonal Q (the helicopter model), diagonal plus a dense PSD part (kinematic), or
            // the whole Q as the dense part.
            let q_diag = Vector::from_fn(|_, _| 1.0 + rng.next());
            let g = sparse_random(&mut rng, 0.3, 1.0);
            let extra = g * g.transpose();
            let (fast_diag, fast_extra) = match trial % 3 {
                0 => (q_diag, None),
                1 => (q_diag, Some(extra)),
                _ => (Vector::zeros(), Some(Cov::from_diagonal(&q_diag) + extra)),
            };
            let q = Cov::from_diagonal(&q_diag) + if trial % 3 == 0 { Cov::zeros() } else { extra };
            let dt = 1.0 / 75.0;
            let fast = sparse_propagate(&p, &a, &fast_diag, fast_extra.as_ref(), dt);
            let reference = dense_propagate(&p, &a, &q, dt);
            assert!(
                rel(&fast, &reference) < 1e-12,
                "{:e}",
                rel(&fast, &reference)
            );
            assert_eq!(fast, fast.transpose());
        }
    }

    /// M Aᵀ as the zero-filled version computed it: a zeroed matrix, then one axpy per non-zero.
    fn zero_filled_times_transpose(lin: &Linearisation, m: &Columns) -> Columns {
        let mut out = [[0.0; N]; N];
        for (j, dst) in out.iter_mut().enumerate() {
            for (k, a) in lin.row(j) {
                axpy(dst, a, &m[k]);
            }
        }
        out
    }

    fn bits(m: &Columns) -> Vec<u64> {
        m.iter().flatten().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn the_products_without_zero_fill_are_bit_identical_to_the_zero_filled_ones() {
        let mut rng = Rng(0xB17);
        let params = Parameters::paper_airframe();
        for trial in 0..200 {
            // Random sparse A with empty rows, and entries of M that are ±0 or tiny, where a
            // changed order or a dropped zero would show (in the sign of a zero, too).
            let mut a = sparse_random(&mut rng, [0.05, 0.2, 0.5][trial % 3], 10.0);
            if trial % 2 == 0 {
                a.row_mut(trial % N).fill(0.0);
            }
            let m: Columns = core::array::from_fn(|_| {
                core::array::from_fn(|_| match rng.next() {
                    r if r < -0.8 => -0.0,
                    r if r < -0.6 => 0.0,
                    r => r * 1e-300,
                })
            });
            let lin = Linearisation::new(a, None);
            let (fast, reference) = (
                lin.times_transpose(&m),
                zero_filled_times_transpose(&lin, &m),
            );
            assert_eq!(bits(&fast), bits(&reference), "trial {trial}");
        }
        // The models' own A at hover and at a perturbed state.
        let imu = ImuSample {
            f_b_mps2: Vector3::new(0.3, -0.2, -9.7),
            omega_b_radps: Vector3::new(0.1, -0.05, 0.2),
        };
        let noise = ImuInputNoise {
            accel_density: 0.05,
            gyro_density: 0.003,
        };
        for model in [ProcessModel::Helicopter, ProcessModel::Kinematic] {
            for on_ground in [false, true] {
                let mut x = hover_state();
                x.0 += Vector::from_fn(|_, _| 0.1 * rng.next());
                x.normalize_quaternion();
                let inputs = Inputs {
                    controls: Controls::default(),
                    on_ground,
                    imu: Some(imu),
                    params: &params,
                };
                let (_, lin) = Linearisation::at(model, &x, &inputs, &noise);
                let p = rng.spd(3.0);
                let (fast, reference) = (
                    lin.times_transpose(&p.data.0),
                    zero_filled_times_transpose(&lin, &p.data.0),
                );
                assert_eq!(bits(&fast), bits(&reference), "{model:?}, {on_ground}");
            }
        }
    }

    type Block = (core::ops::Range<usize>, core::ops::Range<usize>);

    /// A's structurally non-zero blocks, from the equations (`docs/estimator.md`, "Prediction"):
    /// (rows, columns), the derivatives of the row states depending on the column states.
    /// Everything outside them is zero at every state, control and IMU sample.
    fn structural_blocks(model: ProcessModel, on_ground: bool) -> Vec<Block> {
        use heli_model::state::block::*;
        let z = s::Z..s::Z + 1;
        let diagonal = |r: core::ops::Range<usize>| r.map(|i| (i..i + 1, i..i + 1));
        // Ẋ = R(q) V (both models, both modes).
        let mut out = vec![(POSITION, VELOCITY), (POSITION, QUATERNION)];
        match model {
            ProcessModel::Helicopter => {
                // q̇ = ½ q ⊗ Ω.
                out.extend([(QUATERNION, QUATERNION), (QUATERNION, RATES)]);
                if on_ground {
                    // V̇ = −V/τ, Ω̇ = −Ω/τ.
                    out.extend(diagonal(VELOCITY).chain(diagonal(RATES)));
                } else {
                    // Eq. 1: V̇ = −Ω×V + (R_aero(T(z), a, b) + F_tail + m Rᵀg + F_u)/m (the
                    // ground effect makes T depend on z); Ω̇ = I⁻¹(Γ − Ω×IΩ) with
                    // Γ = M_aero(T(z), a, b) + M_β(a, b) + M_gyro(p, q) + M_tail + Q_mr + Γ_u.
                    for cols in [z.clone(), VELOCITY, QUATERNION, RATES, FLAPPING] {
                        out.push((VELOCITY, cols));
                    }
                    out.extend(diagonal(UNKNOWN_FORCE).map(|(c, _)| (c.start - 14..c.end - 14, c)));
                    for cols in [z, RATES, FLAPPING] {
                        out.push((RATES, cols));
                    }
                    out.extend(
                        diagonal(UNKNOWN_TORQUE).map(|(c, _)| (c.start - 10..c.end - 10, c)),
                    );
                }
                // Eqs. 2-4: flapping through the Bell mixer (c, d), the Bell bar.
                for cols in [RATES, FLAPPING, BELL_BAR] {
                    out.push((FLAPPING, cols));
                }
                out.extend([(BELL_BAR, RATES), (BELL_BAR, BELL_BAR)]);
                out.extend(diagonal(UNKNOWN_FORCE).chain(diagonal(UNKNOWN_TORQUE)));
            }
            ProcessModel::Kinematic => {
                // V̇ = f + Rᵀg − Ω×V with the measured f and Ω; q̇ = ½ q ⊗ Ω_measured.
                out.extend([
                    (VELOCITY, VELOCITY),
                    (VELOCITY, QUATERNION),
                    (QUATERNION, QUATERNION),
                ]);
                // The rates follow the gyro, the rest decays.
                out.extend(diagonal(s::P..N));
            }
        }
        out
    }

    #[test]
    fn a_is_zero_outside_its_structural_pattern_at_random_states_and_controls() {
        let mut rng = Rng(0x5EED);
        let params = Parameters::paper_airframe();
        let noise = ImuInputNoise {
            accel_density: 0.05,
            gyro_density: 0.003,
        };
        for model in [ProcessModel::Helicopter, ProcessModel::Kinematic] {
            for on_ground in [false, true] {
                let blocks = structural_blocks(model, on_ground);
                let mut pattern = [[false; N]; N];
                for (rows, cols) in &blocks {
                    for i in rows.clone() {
                        for j in cols.clone() {
                            pattern[i][j] = true;
                        }
                    }
                }
                let mut seen = [[false; N]; N];
                for _ in 0..200 {
                    let mut x = hover_state();
                    x.0 += Vector::from_fn(|_, _| rng.next());
                    x.normalize_quaternion();
                    let controls = Controls {
                        delta_lat: 200.0 * rng.next(),
                        delta_lon: 200.0 * rng.next(),
                        delta_col: 200.0 * rng.next(),
                        delta_ped: 200.0 * rng.next(),
                        throttle: 200.0 * rng.next(),
                    };
                    let imu = ImuSample {
                        f_b_mps2: Vector3::new(rng.next(), rng.next(), -9.8 + rng.next()),
                        omega_b_radps: Vector3::new(rng.next(), rng.next(), rng.next()),
                    };
                    let inputs = Inputs {
                        controls,
                        on_ground,
                        imu: Some(imu),
                        params: &params,
                    };
                    let (_, lin) = Linearisation::at(model, &x, &inputs, &noise);
                    for (i, row) in seen.iter_mut().enumerate() {
                        for (j, v) in row.iter_mut().enumerate() {
                            let a = lin.a[(i, j)];
                            assert!(a.is_finite());
                            if a != 0.0 {
                                assert!(
                                    pattern[i][j],
                                    "{model:?}, on ground {on_ground}: a[{i}][{j}] = {a}"
                                );
                                *v = true;
                            }
                        }
                    }
                }
                let count = |m: &[[bool; N]; N]| m.iter().flatten().filter(|b| **b).count();
                println!(
                    "{model:?}, on ground {on_ground}: {} structural non-zeros, {} seen",
                    count(&pattern),
                    count(&seen)
                );
                for i in 0..N {
                    let row: String = (0..N)
                        .map(|j| match (pattern[i][j], seen[i][j]) {
                            (true, true) => '#',
                            (true, false) => 'o',
                            _ => '.',
                        })
                        .collect();
                    println!("{i:2} {row}");
                }
                // The blocks are the structure, not a loose bound: each has a non-zero somewhere
                // (within a block some entries are zero by the equations, e.g. u̇ does not depend
                // on u; the run-time pattern skips those too).
                for (rows, cols) in &blocks {
                    let hit = rows.clone().any(|i| cols.clone().any(|j| seen[i][j]));
                    assert!(
                        hit,
                        "{model:?}, {on_ground}: block {rows:?} x {cols:?} all zero"
                    );
                }
            }
        }
    }

    #[test]
    fn the_generated_pattern_lies_in_the_documented_blocks_and_fills_each() {
        // heli_model::generated writes A's symbolic structural non-zeros only: they must lie in
        // the blocks docs/estimator.md documents (above), and every block must hold one. With a
        // non-diagonal inertia Γ_u reaches every rate through I⁻¹ (the blocks above give its own
        // axis only: the shipped airframes' I is diagonal).
        use heli_model::state::block::{RATES, UNKNOWN_TORQUE};
        for (on_ground, full_inertia, pattern) in [
            (false, true, &A_PATTERN_FLIGHT[..]),
            (false, false, &A_PATTERN_FLIGHT_DIAGONAL_INERTIA[..]),
            (true, false, &A_PATTERN_GROUND[..]),
        ] {
            let mut blocks = structural_blocks(ProcessModel::Helicopter, on_ground);
            if full_inertia {
                blocks.push((RATES, UNKNOWN_TORQUE));
            }
            let inside =
                |i: usize, j: usize| blocks.iter().any(|(r, c)| r.contains(&i) && c.contains(&j));
            for &(i, j) in pattern {
                let (i, j) = (usize::from(i), usize::from(j));
                assert!(
                    inside(i, j),
                    "on ground {on_ground}: ({i}, {j}) outside the blocks"
                );
            }
            for (rows, cols) in &blocks {
                let hit = pattern.iter().any(|&(i, j)| {
                    rows.contains(&usize::from(i)) && cols.contains(&usize::from(j))
                });
                assert!(
                    hit,
                    "on ground {on_ground}: block {rows:?} x {cols:?} empty"
                );
            }
        }
    }

    #[test]
    fn the_helicopter_linearisation_is_the_dual_numbers_a_across_modes_and_models() {
        // The prediction's A (generated code, written in place over the previous interval's) equals
        // the model's dual-number A to 1e-12 relative, whatever the linearisation held before:
        // the other mode's A, or the kinematic model's, whose entries outside the helicopter's
        // pattern must not survive; with the paper's diagonal inertia and a non-diagonal one.
        let mut rng = Rng(0xA11CE);
        let mut tilted = Parameters::paper_airframe();
        tilted.inertia[(0, 2)] = 0.02;
        tilted.inertia[(2, 0)] = 0.02;
        let airframes = [Parameters::paper_airframe(), tilted];
        let noise = ImuInputNoise {
            accel_density: 0.05,
            gyro_density: 0.003,
        };
        let mut lin = Linearisation::empty();
        let models = [ProcessModel::Helicopter, ProcessModel::Kinematic];
        for k in 0..400 {
            let mut x = hover_state();
            x.0 += Vector::from_fn(|_, _| rng.next());
            let controls = Controls {
                delta_lat: 200.0 * rng.next(),
                delta_lon: 200.0 * rng.next(),
                delta_col: 600.0 + 200.0 * rng.next(),
                delta_ped: 200.0 * rng.next(),
                throttle: 0.0,
            };
            let imu = ImuSample {
                f_b_mps2: Vector3::new(rng.next(), rng.next(), -9.8 + rng.next()),
                omega_b_radps: Vector3::new(rng.next(), rng.next(), rng.next()),
            };
            let on_ground = rng.next() < 0.0;
            let params = &airframes[usize::from(k % 5 == 2)];
            let inputs = Inputs {
                controls,
                on_ground,
                imu: Some(imu),
                params,
            };
            let model = models[usize::from(k % 7 == 3)];
            let f = lin.refresh(model, &x, &inputs, &noise);
            if model == ProcessModel::Helicopter {
                let (f_ref, a_ref) =
                    heli_model::derivative_and_jacobian(&x, &controls, params, on_ground);
                let mixed = |a: f64, b: f64| (a - b).abs() / (1.0 + b.abs());
                let err = lin
                    .a
                    .zip_map(&a_ref, mixed)
                    .max()
                    .max(f.zip_map(&f_ref, mixed).max());
                assert!(err <= 1e-12, "{k}: on ground {on_ground}: {err:e}");
                // The covariance prediction through the fixed pattern gives the values of the one
                // through the non-zeros found in A (== also equates the zeros' signs).
                let p = rng.spd(2.0);
                let q_diag = Vector::from_fn(|_, _| 1.0 + rng.next());
                let (mut fixed, mut found) = (p, p);
                propagate(&mut fixed, &lin, &q_diag, 1.0 / 75.0);
                propagate_covariance(&mut found, &lin.a, &q_diag, None, 1.0 / 75.0);
                assert!(fixed == found, "{k}: on ground {on_ground}");
            }
        }
    }

    fn a_at_hover(on_ground: bool) -> Cov {
        let params = Parameters::paper_airframe();
        let x = hover_state();
        heli_model::derivative_and_jacobian(&x, &Controls::default(), &params, on_ground).1
    }

    #[test]
    fn the_sparse_prediction_equals_the_dense_formula_with_the_models_jacobians() {
        let mut rng = Rng(99);
        let params = Parameters::paper_airframe();
        let noise = ImuInputNoise {
            accel_density: 0.05,
            gyro_density: 0.003,
        };
        let imu = ImuSample {
            f_b_mps2: Vector3::new(0.3, -0.2, -9.7),
            omega_b_radps: Vector3::new(0.1, -0.05, 0.2),
        };
        for model in [ProcessModel::Helicopter, ProcessModel::Kinematic] {
            for on_ground in [false, true] {
                let inputs = Inputs {
                    controls: Controls::default(),
                    on_ground,
                    imu: Some(imu),
                    params: &params,
                };
                let (_, lin) = Linearisation::at(model, &hover_state(), &inputs, &noise);
                let (a, q_imu) = (lin.a, lin.q_extra().copied());
                let q_diag = Vector::repeat(0.25);
                let q = Cov::from_diagonal(&q_diag) + q_imu.unwrap_or_else(Cov::zeros);
                let p = rng.spd(3.0);
                let fast = sparse_propagate(&p, &a, &q_diag, q_imu.as_ref(), 1.0 / 75.0);
                let reference = dense_propagate(&p, &a, &q, 1.0 / 75.0);
                assert!(
                    rel(&fast, &reference) < 1e-12,
                    "{model:?}: {:e}",
                    rel(&fast, &reference)
                );
            }
        }
        // The pattern that makes it pay (`cargo test -- --nocapture` prints it).
        let a = a_at_hover(false);
        let mut nnz = 0;
        for i in 0..N {
            let row: String = (0..N)
                .map(|j| if a[(i, j)] != 0.0 { '#' } else { '.' })
                .collect();
            nnz += row.matches('#').count();
            println!("{i:2} {row}");
        }
        println!("A at hover: {nnz} of {} entries non-zero", N * N);
        assert!(nnz < N * N / 2, "{nnz}");
    }

    /// The fast and dense covariance pipelines side by side over many filter steps: prediction
    /// with the model's A, then the updates the filter runs (accel-like C over most states, gyro,
    /// magnetometer-like C over the quaternion), projection and bounds. Both run along the same state
    /// trajectory (the fast one's) so that the comparison measures the covariance arithmetic, not
    /// the flight dynamics' sensitivity to the state.
    #[test]
    fn fast_and_dense_covariances_agree_over_thousands_of_steps() {
        let params = Parameters::paper_airframe();
        let mut rng = Rng(5);
        let noise = ImuInputNoise {
            accel_density: 0.0,
            gyro_density: 0.0,
        };
        let inputs = Inputs {
            controls: Controls::default(),
            on_ground: false,
            imu: None,
            params: &params,
        };
        let q = Vector::from_fn(|i, _| [0.01, 0.25, 0.0025, 4.0, 0.0025, 25.0, 4.0][block(i)]);
        let (lo, hi) = (Vector::repeat(1e-8), Vector::repeat(1e8));
        let mut x = hover_state();
        let (mut pf, mut pr) = (Cov::identity(), Cov::identity());
        let mut worst: f64 = 0.0;
        for k in 0..3000 {
            let (_, lin) = Linearisation::at(ProcessModel::Helicopter, &x, &inputs, &noise);
            let a = lin.a;
            predict(
                ProcessModel::Helicopter,
                &mut x,
                &mut pf,
                &q,
                &noise,
                &inputs,
                1.0 / 75.0,
            );
            pr = dense_propagate(&pr, &a, &Cov::from_diagonal(&q), 1.0 / 75.0);
            worst = worst.max(rel(&pf, &pr));
            let sources = [
                (0.5, s::U..s::GUZ + 1),
                (0.02, s::P..s::R + 1),
                (0.1, s::Q0..s::Q3 + 1),
            ];
            for (sigma, cols) in sources {
                let mut c = SMatrix::<f64, 3, N>::zeros();
                for row in 0..3 {
                    for j in cols.clone() {
                        c[(row, j)] = if sigma == 0.02 {
                            f64::from(u8::from(j - s::P == row))
                        } else {
                            rng.next()
                        };
                    }
                }
                let r = SMatrix::<f64, 3, 3>::identity() * sigma * sigma;
                let nu = SVector::<f64, 3>::from_fn(|_, _| sigma * rng.next());
                let (mut xf, mut xr) = (x.0, x.0);
                let a = fuse(&mut xf, &mut pf, &nu, &c, &r.diagonal(), f64::INFINITY);
                let b = dense_fuse(&mut xr, &mut pr, &nu, &c, &r, f64::INFINITY);
                assert!(matches!(
                    (a, b),
                    (Outcome::Fused { .. }, Outcome::Fused { .. })
                ));
                worst = worst.max((xf - xr).abs().max() / (xr - x.0).abs().max());
                x.0 = xf;
                x.normalize_quaternion();
                let quat = [x.0[6], x.0[7], x.0[8], x.0[9]];
                project_unit_quaternion(&mut pf, s::Q0, &quat);
                dense_project(&mut pr, s::Q0, &quat);
                bound_diagonal(&mut pf, &lo, &hi);
                bound_diagonal(&mut pr, &lo, &hi);
                worst = worst.max(rel(&pf, &pr));
            }
            assert!(worst < 1e-9, "step {k}: {worst:e}");
            // Keep the trajectory near hover (the test is about the covariance, not the flight).
            if k % 75 == 74 {
                x = hover_state();
            }
        }
        println!("largest relative difference over 3000 steps: {worst:e}");
    }

    fn block(i: usize) -> usize {
        [
            0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 6, 6, 6,
        ][i]
    }

    fn hover_state() -> State23 {
        let mut x = State23::default();
        x.set_quaternion(UnitQuaternion::identity());
        x.set_position(Vector3::new(0.0, 0.0, -10.0));
        x
    }

    #[test]
    fn kinematic_prediction_integrates_the_imu() {
        let params = Parameters::paper_airframe();
        let mut x = hover_state();
        let mut p = Cov::zeros();
        // Level, accelerometer reading 1 m/s² forward on top of the reaction to gravity.
        let imu = ImuSample {
            f_b_mps2: Vector3::new(1.0, 0.0, -params.g),
            omega_b_radps: Vector3::zeros(),
        };
        let inputs = Inputs {
            controls: Controls::default(),
            on_ground: false,
            imu: Some(imu),
            params: &params,
        };
        let noise = ImuInputNoise {
            accel_density: 0.05,
            gyro_density: 0.002,
        };
        for _ in 0..75 {
            predict(
                ProcessModel::Kinematic,
                &mut x,
                &mut p,
                &Vector::zeros(),
                &noise,
                &inputs,
                1.0 / 75.0,
            );
        }
        assert!(
            (x.velocity_body().x - 1.0).abs() < 1e-9,
            "{}",
            x.velocity_body()
        );
        assert!(
            (x.position().x - 0.5).abs() < 0.01,
            "x = ½ a t²: {}",
            x.position()
        );
        assert!(
            x.velocity_body().z.abs() < 1e-9,
            "gravity balanced by the specific force"
        );
        // Accelerometer noise alone: σ_f² t = 0.0025 m²/s² after 1 s; gyro noise tilts the attitude
        // by σ_Ω² t and leaks gravity into the velocity: g² σ_Ω² t³/3 = 1.28e-4. Total 2.628e-3.
        let expected = 0.05f64.powi(2) + params.g.powi(2) * 0.002f64.powi(2) / 3.0;
        assert!(
            (p[(s::U, s::U)] - expected).abs() < 0.05 * expected,
            "{} vs {expected}",
            p[(s::U, s::U)]
        );
    }

    #[test]
    fn covariance_grows_by_q_without_dynamics_coupling() {
        let params = Parameters::paper_airframe();
        let mut x = hover_state();
        let mut p = Cov::zeros();
        let q = Vector::from_element(0.5);
        let inputs = Inputs {
            controls: Controls::default(),
            on_ground: true,
            imu: None,
            params: &params,
        };
        let noise = ImuInputNoise {
            accel_density: 0.0,
            gyro_density: 0.0,
        };
        predict(
            ProcessModel::Helicopter,
            &mut x,
            &mut p,
            &q,
            &noise,
            &inputs,
            0.01,
        );
        // The unknown forces are pure Gauss-Markov: P = Q Ts − (2/τ) Q Ts²/2 + … for one step.
        let i = s::FUX;
        let tau = params.tau_force;
        let expected =
            0.5 * 0.01 - (0.5 / tau) * 0.01 * 0.01 + 0.5 / (tau * tau) * 0.01f64.powi(3) / 3.0;
        assert!(
            (p[(i, i)] - expected).abs() < 1e-12,
            "{} vs {expected}",
            p[(i, i)]
        );
        assert_eq!(p, p.transpose());
    }

    #[test]
    fn a_non_finite_step_is_ignored() {
        let params = Parameters::paper_airframe();
        let mut x = hover_state();
        let mut p = Cov::identity();
        let before = (x, p);
        let inputs = Inputs {
            controls: Controls::default(),
            on_ground: false,
            imu: None,
            params: &params,
        };
        let noise = ImuInputNoise {
            accel_density: 0.0,
            gyro_density: 0.0,
        };
        predict(
            ProcessModel::Helicopter,
            &mut x,
            &mut p,
            &Vector::zeros(),
            &noise,
            &inputs,
            f64::NAN,
        );
        assert_eq!((x, p), before);
    }
}
