//! One measurement update, the same for every aid source (paper §5.1, after Stengel 1994):
//!
//! ```text
//! S = R + C P Cᵀ                 innovation covariance
//! K = P Cᵀ S⁻¹                   gain
//! X = X + K (Y − Ŷ)
//! P = (I − K C) P (I − K C)ᵀ + K R Kᵀ        Joseph form
//! ```
//!
//! Each source has its own C and R and is fused separately (sequential updates). Before fusing, the
//! innovation is gated: its normalised squared size `νᵀ S⁻¹ ν` follows a χ² law with as many degrees of
//! freedom as the measurement has components, and a value beyond the configured gate (a χ² quantile)
//! means the measurement and the estimate disagree more than their covariances allow — a glitch, a
//! stuck sensor, or a diverging filter. It is rejected and counted, never fused.
//!
//! # A vector measurement as scalar updates, each in O(N²)
//!
//! Every aid's R is diagonal (σ² I: its components' noises are independent), so the M components of
//! a measurement can be fused one after the other as scalar measurements: with the same C (the
//! Jacobian at the prior, **not relinearised** between components) and each component's innovation
//! corrected for the state change of the components before it (νₘ − cₘ ΔX), the sequence is
//! algebraically the vector update above — same X⁺, same P⁺ (the standard sequential-processing
//! identity; tests: P to 2e-14 of the dense Joseph form on random SPD P, X⁺ and the NIS to 4e-11).
//! The gate still sees the whole vector: S = C P Cᵀ + R is formed first (over C's non-zero columns),
//! `νᵀ S⁻¹ ν` (from S = L D Lᵀ, whose dₘ are the components' s) compared with the M-degree quantile,
//! and only then are the components fused.
//!
//! The gate also hands back each component's ν_m² / S_mm (S's diagonal, the prior's): what the
//! filter's test ratios are made of (`crate::filter::TestRatios`). By Cauchy–Schwarz
//! ν_m² / S_mm ≤ νᵀ S⁻¹ ν, so a component beyond the gate's quantile means a refused sample.
//!
//! One scalar component (row c, noise r, P symmetric) is the Joseph form with K a column k:
//!
//! ```text
//! p = P cᵀ,   s = c p + r,   k = p / s
//! A  = (I − k c) P = P − k pᵀ                                 (rank 1)
//! P⁺ = A (I − k c)ᵀ + r k kᵀ = A + (r k − A cᵀ) kᵀ                (rank 1)
//! ```
//!
//! P cᵀ and A cᵀ are sums over the non-zero entries of c only (the gyro, barometer and GPS position
//! have one per row, the magnetometer four, the accelerometer six in flight), so a component costs
//! one pass over P's upper triangle (2 multiply-adds an entry) plus 2 nnz(c) N, instead of the 4 N³
//! of the dense products.
//!
//! Numerically this is the factored Joseph form, not the "expanded" P − K C P − P Cᵀ Kᵀ + K S Kᵀ:
//!
//! * K is never replaced by its optimal value inside the formula (as the short form (I − KC) P
//!   does), so a K off by δK (round-off in s) moves P⁺ by δK s δKᵀ only, second order.
//! * A cᵀ is computed from the rounded entries of A. In exact arithmetic A cᵀ = r k and the second
//!   correction vanishes (P⁺ = A, the short form); in floating point d = r k − A cᵀ is the round-off
//!   left in A along the measured direction, which the right factor (I − k c)ᵀ removes, as the dense
//!   product (I − KC) P (I − KC)ᵀ does. The expanded
//!   form, which adds terms of the size of P that cancel down to P⁺, failed the ill-conditioned test
//!   below (prior 10⁶, noise 10⁻¹², 2000 updates: P⁺ indefinite); this form passes it.
//!
//! **Symmetry** is by construction: P⁺ is computed column by column from row 0 to the diagonal and
//! the upper triangle mirrored onto the lower one (P is exactly symmetric between steps, so only its
//! upper triangle and the columns of C are read); no averaging is needed.
//! **Positive definiteness** is kept three ways: the Joseph form (a sum of two positive semi-definite
//! terms, so round-off cannot make P indefinite as `(I − KC) P` can), a refused update when a
//! component's s is not positive (or S is not positive definite, or the result is not finite: the
//! prior is then left as it was, see [`CovPair`]), and bounds on the diagonal
//! ([`bound_diagonal`]: a floor keeps every state correctable, a ceiling keeps an unobserved state
//! from growing without limit).

use nalgebra::{SMatrix, SVector};

/// Number of filter states.
pub const N: usize = 23;

/// The filter's covariance.
pub type Cov = SMatrix<f64, N, N>;
/// The filter's state vector.
pub type Vector = SVector<f64, N>;

/// What happened to a measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// Fused; the normalised innovation squared.
    Fused {
        /// νᵀ S⁻¹ ν.
        nis: f64,
    },
    /// Rejected by the innovation gate.
    Gated {
        /// νᵀ S⁻¹ ν.
        nis: f64,
    },
    /// Not fused because an input or the result was not finite, or S was not positive definite.
    Invalid,
}

/// One row of C as its non-zero entries (column, value), in column order.
struct SparseRow {
    len: usize,
    col: [usize; N],
    val: [f64; N],
}

impl SparseRow {
    fn new<const M: usize>(c: &SMatrix<f64, M, N>, m: usize) -> Self {
        let mut row = Self {
            len: 0,
            col: [0; N],
            val: [0.0; N],
        };
        for j in 0..N {
            let v = c[(m, j)];
            if v != 0.0 {
                row.col[row.len] = j;
                row.val[row.len] = v;
                row.len += 1;
            }
        }
        row
    }

    fn entries(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.col[..self.len]
            .iter()
            .copied()
            .zip(self.val[..self.len].iter().copied())
    }

    /// c · v.
    fn dot(&self, v: &[f64]) -> f64 {
        self.entries().map(|(j, c)| c * v[j]).sum()
    }

    /// P cᵀ: Σⱼ cⱼ P[:, j] (contiguous columns; P symmetric, so this is also c P).
    fn times(&self, p: &Cov) -> [f64; N] {
        let mut out = [0.0; N];
        for (j, c) in self.entries() {
            for (o, v) in out.iter_mut().zip(&p.data.0[j]) {
                *o += c * v;
            }
        }
        out
    }
}

/// Fuses one measurement with innovation `nu = Y − Ŷ`, Jacobian `c` and diagonal noise covariance
/// `diag(r)` into (`x`, `p`), unless its normalised innovation squared exceeds `gate` (use
/// `f64::INFINITY` for no gate). `p` must be symmetric (only its upper triangle and the columns
/// where `c` is not zero are read). The components are fused as sequential scalar updates
/// (module documentation). On anything but `Fused`, `x` and `p` are untouched.
pub fn fuse<const M: usize>(
    x: &mut Vector,
    p: &mut Cov,
    nu: &SVector<f64, M>,
    c: &SMatrix<f64, M, N>,
    r: &SVector<f64, M>,
    gate: f64,
) -> Outcome {
    // The prior is copied, the posterior written over `p`, and the copy put back unless fused.
    let prior = *p;
    let (out, _) = update(x, &prior, p, nu, c, r, gate);
    if !matches!(out, Outcome::Fused { .. }) {
        *p = prior;
    }
    out
}

/// Two covariance buffers: the current covariance and a scratch one.
///
/// An update reads the prior from one and writes the posterior into the other, which then becomes
/// the current one ([`fuse_buffered`]). A refused update therefore leaves the current covariance as
/// it was, without the 4 kB copy [`fuse`] takes to be able to restore it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CovPair {
    bufs: [Cov; 2],
    current: usize,
}

impl CovPair {
    /// `p` as the current covariance.
    pub fn new(p: Cov) -> Self {
        Self {
            bufs: [p, p],
            current: 0,
        }
    }

    /// The current covariance.
    pub fn current(&self) -> &Cov {
        &self.bufs[self.current & 1]
    }

    /// The current covariance, to change in place (predictions, projections, bounds).
    pub fn current_mut(&mut self) -> &mut Cov {
        &mut self.bufs[self.current & 1]
    }

    /// Makes `p` the current covariance.
    pub fn set(&mut self, p: &Cov) {
        *self.current_mut() = *p;
    }

    /// The current covariance and the scratch one.
    fn split(&mut self) -> (&Cov, &mut Cov) {
        let [a, b] = &mut self.bufs;
        if self.current & 1 == 0 {
            (a, b)
        } else {
            (b, a)
        }
    }
}

/// [`fuse`] with the covariance in a [`CovPair`]: the posterior is written into the scratch
/// buffer, which becomes the current one when the measurement is fused. No copy of P is taken.
/// Also returns each component's ν_m² / S_mm when the gate formed S (fused or gated; `None` when
/// the measurement was refused before: non-finite inputs, S not positive definite).
pub fn fuse_buffered<const M: usize>(
    x: &mut Vector,
    p: &mut CovPair,
    nu: &SVector<f64, M>,
    c: &SMatrix<f64, M, N>,
    r: &SVector<f64, M>,
    gate: f64,
) -> (Outcome, Option<SVector<f64, M>>) {
    let (prior, posterior) = p.split();
    let (out, components) = update(x, prior, posterior, nu, c, r, gate);
    if matches!(out, Outcome::Fused { .. }) {
        p.current ^= 1;
    }
    (out, components)
}

/// The update of [`fuse`] from `prior` into `posterior`: `prior` is only read; `posterior` is
/// wholly written when the measurement is fused, and may be partly written otherwise. `x` is
/// restored on anything but `Fused`. With the outcome, each component's ν_m² / S_mm once S is
/// formed and positive definite.
fn update<const M: usize>(
    x: &mut Vector,
    prior: &Cov,
    posterior: &mut Cov,
    nu: &SVector<f64, M>,
    c: &SMatrix<f64, M, N>,
    r: &SVector<f64, M>,
    gate: f64,
) -> (Outcome, Option<SVector<f64, M>>) {
    if !(all_finite(nu.as_slice()) && all_finite(c.as_slice()) && all_finite(r.as_slice())) {
        return (Outcome::Invalid, None);
    }
    let rows: [SparseRow; M] = core::array::from_fn(|m| SparseRow::new(c, m));
    // The gate on the whole vector: S = C P Cᵀ + R over C's non-zero columns.
    let pct: [[f64; N]; M] = core::array::from_fn(|m| rows[m].times(prior));
    let s = SMatrix::<f64, M, M>::from_fn(|m, n| {
        rows[m.max(n)].dot(&pct[m.min(n)]) + if m == n { r[m] } else { 0.0 }
    });
    let Some(nis) = normalised_innovation_squared(&s, nu) else {
        return (Outcome::Invalid, None);
    };
    // S positive definite: every S_mm > 0.
    let components = Some(SVector::<f64, M>::from_fn(|m, _| nu[m] * nu[m] / s[(m, m)]));
    if nis > gate {
        return (Outcome::Gated { nis }, components);
    }
    // The prior stays as it is: nothing to restore if a component or the result is unusable.
    let x0 = *x;
    if sequential(x, prior, posterior, &x0, &rows, &pct[0], nu, r) {
        (Outcome::Fused { nis }, components)
    } else {
        *x = x0;
        (Outcome::Invalid, None)
    }
}

/// The components one by one into `x` and, from `prior`, into `p` (the first component reads
/// `prior` and writes `p`, the others work on `p` in place), with the same C (not relinearised);
/// `x0` is the prior state, `pc0` = P c₀ᵀ. False if a component's s is not positive or the result
/// not finite (`p` is then partly written; `prior` is never).
#[allow(clippy::too_many_arguments)]
fn sequential<const M: usize>(
    x: &mut Vector,
    prior: &Cov,
    p: &mut Cov,
    x0: &Vector,
    rows: &[SparseRow; M],
    pc0: &[f64; N],
    nu: &SVector<f64, M>,
    r: &SVector<f64, M>,
) -> bool {
    for (m, row) in rows.iter().enumerate() {
        if m > 0 {
            // The components write P's upper triangle only, mirrored once after the last: this
            // one reads whole columns of P only in its own C columns, so those are completed from
            // the upper triangle first (exact copies: the same values as a full mirror gives).
            complete_columns(p, row);
        }
        let pc = if m == 0 { *pc0 } else { row.times(p) };
        let s = row.dot(&pc) + r[m];
        if !(s > 0.0 && s.is_finite()) {
            return false;
        }
        // Innovation of this component against the state the components before it moved.
        let moved: f64 = row.entries().map(|(j, c)| c * (x[j] - x0[j])).sum();
        let nu_m = nu[m] - moved;
        let k: [f64; N] = core::array::from_fn(|i| pc[i] / s);
        for (xi, ki) in x.iter_mut().zip(&k) {
            *xi += ki * nu_m;
        }
        if m == 0 {
            joseph_scalar(Some(prior), p, row, &pc, &k, r[m]);
        } else {
            joseph_scalar(None, p, row, &pc, &k, r[m]);
        }
    }
    mirror_upper(&mut p.data.0);
    all_finite(x.as_slice()) && all_finite(p.as_slice())
}

/// νᵀ S⁻¹ ν through S = L D Lᵀ (L unit lower triangular): Σ yₘ²/dₘ with L y = ν — the innovations
/// and variances the sequential updates see, in exact arithmetic. `None` unless every dₘ is positive
/// (S positive definite) and the result finite.
fn normalised_innovation_squared<const M: usize>(
    s: &SMatrix<f64, M, M>,
    nu: &SVector<f64, M>,
) -> Option<f64> {
    let mut l = SMatrix::<f64, M, M>::identity();
    let mut d = [0.0; M];
    for m in 0..M {
        for i in m..M {
            let mut v = s[(i, m)];
            for k in 0..m {
                v -= l[(i, k)] * l[(m, k)] * d[k];
            }
            if i == m {
                d[m] = v;
            } else {
                l[(i, m)] = v / d[m];
            }
        }
        if d[m].is_nan() || d[m] <= 0.0 {
            return None;
        }
    }
    let mut nis = 0.0;
    let mut y = [0.0; M];
    for m in 0..M {
        let mut v = nu[m];
        for k in 0..m {
            v -= l[(m, k)] * y[k];
        }
        y[m] = v;
        nis += v * v / d[m];
    }
    nis.is_finite().then_some(nis)
}

/// The scalar Joseph form in place (module documentation): A = P − k pcᵀ, then
/// P⁺ = A − (A cᵀ) kᵀ + r k kᵀ = A + (r k − A cᵀ) kᵀ; column by column, the rows from 0 to the
/// diagonal; the lower triangle is left stale (the caller mirrors it once per measurement).
///
/// In exact arithmetic A cᵀ = r k (so the second correction vanishes: P⁺ = A, the short form);
/// d = r k − A cᵀ, computed from the rounded entries of A, is the round-off that the Joseph form's
/// right factor (I − k c)ᵀ removes.
///
/// From `prior` into `p` when `prior` is given (every entry of `p` is written), else in place.
fn joseph_scalar(
    prior: Option<&Cov>,
    p: &mut Cov,
    row: &SparseRow,
    pc: &[f64; N],
    k: &[f64; N],
    r: f64,
) {
    // d = r k − A cᵀ, A cᵀ from the rounded entries of A in C's columns.
    let mut ac = [0.0; N];
    let source = prior.unwrap_or(p);
    for (j, c) in row.entries() {
        let pcj = pc[j];
        for ((a, v), ki) in ac.iter_mut().zip(&source.data.0[j]).zip(k) {
            *a += c * (v - ki * pcj);
        }
    }
    let d: [f64; N] = core::array::from_fn(|i| r * k[i] - ac[i]);
    let cols = &mut p.data.0;
    match prior {
        Some(prior) => {
            for (j, (col, src)) in cols.iter_mut().zip(&prior.data.0).enumerate() {
                let (pcj, kj) = (pc[j], k[j]);
                let l = j + 1;
                let entries = col[..l].iter_mut().zip(&src[..l]);
                for ((v, a), (ki, di)) in entries.zip(k[..l].iter().zip(&d[..l])) {
                    *v = (a - ki * pcj) + di * kj;
                }
            }
        }
        None => {
            for (j, col) in cols.iter_mut().enumerate() {
                let (pcj, kj) = (pc[j], k[j]);
                let l = j + 1;
                for ((v, ki), di) in col[..l].iter_mut().zip(&k[..l]).zip(&d[..l]) {
                    *v = (*v - ki * pcj) + di * kj;
                }
            }
        }
    }
}

/// Completes the lower part of `row`'s columns of P from its upper triangle (P\[i]\[j] = P\[j]\[i]
/// for i > j).
fn complete_columns(p: &mut Cov, row: &SparseRow) {
    let cols = &mut p.data.0;
    for (j, _) in row.entries() {
        let (left, later) = cols.split_at_mut(j + 1);
        if let Some(col) = left.last_mut() {
            for (v, later_col) in col.iter_mut().skip(j + 1).zip(later.iter()) {
                *v = later_col[j];
            }
        }
    }
}

/// Copies the upper triangle of a matrix stored as columns onto its lower triangle.
fn mirror_upper(cols: &mut [[f64; N]; N]) {
    for j in 1..N {
        let (before, from_j) = cols.split_at_mut(j);
        if let Some(col) = from_j.first() {
            for (i, earlier) in before.iter_mut().enumerate() {
                earlier[j] = col[i];
            }
        }
    }
}

/// Whether every value is finite (v · 0 is 0 for a finite v and NaN otherwise; four lanes).
pub fn all_finite(v: &[f64]) -> bool {
    let mut acc = [0.0f64; 4];
    let chunks = v.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            *a += x * 0.0;
        }
    }
    for x in rest {
        acc[0] += x * 0.0;
    }
    acc.iter().sum::<f64>() == 0.0
}

/// P ← (P + Pᵀ)/2.
pub fn symmetrize(p: &mut Cov) {
    for i in 0..N {
        for j in (i + 1)..N {
            let m = 0.5 * (p[(i, j)] + p[(j, i)]);
            p[(i, j)] = m;
            p[(j, i)] = m;
        }
    }
}

/// Keeps every variance in [`min`, `max`] (per state). A variance raised to its floor or lowered to its
/// ceiling scales its row and column so the correlations stay valid (|ρ| ≤ 1).
pub fn bound_diagonal(p: &mut Cov, min: &Vector, max: &Vector) {
    for i in 0..N {
        let v = p[(i, i)];
        let target = v.clamp(min[i], max[i].max(min[i]));
        if target != v && v > 0.0 {
            let scale = (target / v).sqrt();
            for j in 0..N {
                if j != i {
                    p[(i, j)] *= scale;
                    p[(j, i)] *= scale;
                }
            }
            p[(i, i)] = target;
        } else if v <= 0.0 || !v.is_finite() {
            // Lost positivity (should not happen with the Joseph form): decorrelate and restart.
            for j in 0..N {
                p[(i, j)] = 0.0;
                p[(j, i)] = 0.0;
            }
            p[(i, i)] = min[i].max(f64::MIN_POSITIVE);
        }
    }
}

/// Removes the covariance along the quaternion's own direction.
///
/// The attitude is a unit quaternion stored as four numbers; every measurement and the model use
/// q/|q|, so nothing observes |q|, and process noise on the four components would grow its variance
/// without bound (a filter that looks ever less sure of its attitude while it is not). After each
/// prediction and update the quaternion is renormalised and P is projected onto the tangent space:
/// P ← T P Tᵀ with T the identity except B = I₄ − u uᵀ on the quaternion block (u = q/|q|).
///
/// With P symmetric and w = P[:, q] u (a column, four axpys), T P Tᵀ changes the quaternion's rows
/// and columns only: P[q, j] − u wⱼ outside the block (mirrored into the columns), and
/// P_qq − u w_qᵀ − w_q uᵀ + (uᵀ w_q) u uᵀ on it (its upper triangle, mirrored) — about 12 N operations
/// instead of two N³ products.
pub fn project_unit_quaternion(p: &mut Cov, q0: usize, q: &[f64; 4]) {
    let n = (q.iter().map(|v| v * v).sum::<f64>()).sqrt();
    if !(n > 0.0 && n.is_finite()) || q0 + 4 > N {
        return;
    }
    let u = q.map(|v| v / n);
    let mut w = [0.0; N]; // P[:, q] u
    {
        let ps = p.as_slice();
        for (k, uk) in u.iter().enumerate() {
            let col = &ps[(q0 + k) * N..(q0 + k + 1) * N];
            for (wi, v) in w.iter_mut().zip(col) {
                *wi += uk * v;
            }
        }
    }
    let alpha: f64 = (0..4).map(|k| u[k] * w[q0 + k]).sum();
    for j in (0..N).filter(|j| !(q0..q0 + 4).contains(j)) {
        for (i, ui) in u.iter().enumerate() {
            let v = p[(q0 + i, j)] - ui * w[j];
            p[(q0 + i, j)] = v;
            p[(j, q0 + i)] = v;
        }
    }
    for j in 0..4 {
        for i in 0..=j {
            let v =
                ((p[(q0 + i, q0 + j)] - u[i] * w[q0 + j]) - w[q0 + i] * u[j]) + alpha * u[i] * u[j];
            p[(q0 + i, q0 + j)] = v;
            p[(q0 + j, q0 + i)] = v;
        }
    }
}

/// Upper χ² quantiles used as innovation gates, by degrees of freedom 1..6 and probability.
/// (Values from the χ² distribution; e.g. 99.9 % for 3 degrees of freedom is 16.27.)
pub fn chi2_quantile(dof: usize, probability: f64) -> f64 {
    // dof:               1      2      3      4      5      6
    const P99: [f64; 6] = [6.63, 9.21, 11.34, 13.28, 15.09, 16.81];
    const P999: [f64; 6] = [10.83, 13.82, 16.27, 18.47, 20.52, 22.46];
    const P9999: [f64; 6] = [15.14, 18.42, 21.11, 23.51, 25.74, 27.86];
    let table = if probability >= 0.9999 {
        &P9999
    } else if probability >= 0.999 {
        &P999
    } else {
        &P99
    };
    table
        .get(dof.clamp(1, 6) - 1)
        .copied()
        .unwrap_or(f64::INFINITY)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::Vector1;

    /// A small deterministic generator (xorshift64*), uniform in [-1, 1).
    pub(crate) struct Rng(pub u64);

    impl Rng {
        pub(crate) fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let r = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
            (r >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }

        /// A random symmetric positive definite matrix, its scales spread over ±`decades`.
        pub(crate) fn spd(&mut self, decades: f64) -> Cov {
            let l = Cov::from_fn(|_, _| self.next());
            let d = Cov::from_diagonal(&Vector::from_fn(|_, _| 10f64.powf(decades * self.next())));
            let mut p = d * (l * l.transpose() + Cov::identity()) * d;
            symmetrize(&mut p);
            p
        }
    }

    /// The dense reference of [`fuse`]: the Joseph form as written, with N×N×N products.
    pub(crate) fn dense_fuse<const M: usize>(
        x: &mut Vector,
        p: &mut Cov,
        nu: &SVector<f64, M>,
        c: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
        gate: f64,
    ) -> Outcome {
        let pct = *p * c.transpose();
        let s = c * pct + r;
        let Some(s_inv) = s.try_inverse() else {
            return Outcome::Invalid;
        };
        let nis = (nu.transpose() * s_inv * nu)[(0, 0)];
        if nis > gate {
            return Outcome::Gated { nis };
        }
        let k = pct * s_inv;
        *x += k * nu;
        let i_kc = Cov::identity() - k * c;
        let mut new_p = i_kc * *p * i_kc.transpose() + k * r * k.transpose();
        symmetrize(&mut new_p);
        *p = new_p;
        Outcome::Fused { nis }
    }

    /// The dense reference of [`project_unit_quaternion`]: T P Tᵀ as written.
    pub(crate) fn dense_project(p: &mut Cov, q0: usize, q: &[f64; 4]) {
        let n = (q.iter().map(|v| v * v).sum::<f64>()).sqrt();
        let u = q.map(|v| v / n);
        let mut t = Cov::identity();
        for i in 0..4 {
            for j in 0..4 {
                t[(q0 + i, q0 + j)] -= u[i] * u[j];
            }
        }
        let mut projected = t * *p * t.transpose();
        symmetrize(&mut projected);
        *p = projected;
    }

    /// max |a − b| / max |b|: the difference relative to the matrix's size.
    pub(crate) fn rel(a: &Cov, b: &Cov) -> f64 {
        (a - b).abs().max() / b.abs().max()
    }

    /// A random C whose non-zero entries lie in `cols` (and not all of them in every row).
    fn random_c<const M: usize>(rng: &mut Rng, cols: &[usize]) -> SMatrix<f64, M, N> {
        let mut c = SMatrix::<f64, M, N>::zeros();
        for m in 0..M {
            for &j in cols {
                if rng.next() > -0.6 {
                    c[(m, j)] = rng.next() * 3.0;
                }
            }
        }
        c
    }

    /// The previous production update, kept as a reference: the vector Joseph form with S⁻¹
    /// explicit, evaluated as two rank-M corrections Y = P − K (P Cᵀ)ᵀ, P⁺ = Y − (Y Cᵀ) Kᵀ + (K R) Kᵀ
    /// over C's non-zero columns (any R).
    pub(crate) fn vector_fuse<const M: usize>(
        x: &mut Vector,
        p: &mut Cov,
        nu: &SVector<f64, M>,
        c: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
        gate: f64,
    ) -> Outcome {
        if !(nu.iter().all(|v| v.is_finite())
            && c.iter().all(|v| v.is_finite())
            && r.iter().all(|v| v.is_finite()))
        {
            return Outcome::Invalid;
        }
        // The columns of C that carry something: P Cᵀ, C P Cᵀ and Y Cᵀ need only those.
        let mut cols = [0usize; N];
        let mut nz = 0;
        for j in 0..N {
            if (0..M).any(|m| c[(m, j)] != 0.0) {
                cols[nz] = j;
                nz += 1;
            }
        }
        let cols = &cols[..nz];
        let times_ct = |a: &Cov| {
            let mut out = SMatrix::<f64, N, M>::zeros();
            for m in 0..M {
                for &j in cols {
                    let cmj = c[(m, j)];
                    if cmj != 0.0 {
                        for i in 0..N {
                            out[(i, m)] += a[(i, j)] * cmj;
                        }
                    }
                }
            }
            out
        };
        let pct = times_ct(p);
        let mut s = *r;
        for m in 0..M {
            for n in 0..M {
                s[(m, n)] += cols.iter().map(|&j| c[(m, j)] * pct[(j, n)]).sum::<f64>();
            }
        }
        let Some(s_inv) = s.try_inverse() else {
            return Outcome::Invalid;
        };
        let nis = (nu.transpose() * s_inv * nu)[(0, 0)];
        if !nis.is_finite() || nis < 0.0 {
            return Outcome::Invalid;
        }
        if nis > gate {
            return Outcome::Gated { nis };
        }
        let k = pct * s_inv;
        let new_x = *x + k * nu;
        // The Joseph form as two rank-M corrections (module documentation, (2)):
        // Y = (I − KC) P = P − K (PCᵀ)ᵀ, then P⁺ = Y (I − KC)ᵀ + K R Kᵀ = Y − (Y Cᵀ) Kᵀ + (K R) Kᵀ.
        let mut y = *p;
        for j in 0..N {
            for i in 0..N {
                let mut d = 0.0;
                for m in 0..M {
                    d += k[(i, m)] * pct[(j, m)];
                }
                y[(i, j)] -= d;
            }
        }
        let yct = times_ct(&y);
        let kr = k * r;
        let mut new_p = y;
        for j in 0..N {
            for i in 0..N {
                let (mut d, mut e) = (0.0, 0.0);
                for m in 0..M {
                    d += yct[(i, m)] * k[(j, m)];
                    e += kr[(i, m)] * k[(j, m)];
                }
                new_p[(i, j)] = (y[(i, j)] - d) + e;
            }
        }
        symmetrize(&mut new_p);
        if !(new_x.iter().all(|v| v.is_finite()) && new_p.iter().all(|v| v.is_finite())) {
            return Outcome::Invalid;
        }
        *x = new_x;
        *p = new_p;
        Outcome::Fused { nis }
    }

    /// A random case: SPD P (scales over ±2 decades), C with non-zeros in `cols`, diagonal R
    /// (±2 decades), innovation and state.
    #[allow(clippy::type_complexity)]
    fn random_case<const M: usize>(
        rng: &mut Rng,
        cols: &[usize],
    ) -> (
        Cov,
        SMatrix<f64, M, N>,
        SVector<f64, M>,
        SVector<f64, M>,
        Vector,
    ) {
        let p0 = rng.spd(2.0);
        let c = random_c::<M>(rng, cols);
        let r = SVector::<f64, M>::from_fn(|_, _| 10f64.powf(2.0 * rng.next()));
        let nu = SVector::<f64, M>::from_fn(|_, _| rng.next());
        let x0 = Vector::from_fn(|_, _| rng.next());
        (p0, c, r, nu, x0)
    }

    /// The largest relative difference (P, x, NIS) of the rank-M and dense updates on a random case.
    fn compare_fuse<const M: usize>(rng: &mut Rng, cols: &[usize]) -> f64 {
        let (p0, c, r, nu, x0) = random_case::<M>(rng, cols);
        let r = SMatrix::<f64, M, M>::from_diagonal(&r);
        let (mut x_fast, mut p_fast) = (x0, p0);
        let (mut x_ref, mut p_ref) = (x0, p0);
        let fast = vector_fuse(&mut x_fast, &mut p_fast, &nu, &c, &r, f64::INFINITY);
        let reference = dense_fuse(&mut x_ref, &mut p_ref, &nu, &c, &r, f64::INFINITY);
        let (Outcome::Fused { nis: a }, Outcome::Fused { nis: b }) = (fast, reference) else {
            panic!("{fast:?} {reference:?}");
        };
        assert_eq!(p_fast, p_fast.transpose());
        let dx = (x_fast - x_ref).abs().max() / (x_ref - x0).abs().max().max(1e-300);
        rel(&p_fast, &p_ref).max(dx).max((a - b).abs() / b)
    }

    #[test]
    fn the_fast_joseph_form_equals_the_dense_one_on_random_spd_p_and_sparse_c() {
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        let mut worst: f64 = 0.0;
        for trial in 0..300 {
            // Column sets like the aids': 1 (baro), 3 (gyro, GPS), 4 (mag), most (accel), all.
            let n = [1, 3, 4, 12, 20, 23][trial % 6];
            let start = trial % (N - n + 1);
            let cols: Vec<usize> = (start..start + n).collect();
            worst = worst
                .max(compare_fuse::<1>(&mut rng, &cols))
                .max(compare_fuse::<2>(&mut rng, &cols))
                .max(compare_fuse::<3>(&mut rng, &cols));
        }
        assert!(worst < 1e-12, "{worst:e}");
    }

    /// The dense Joseph form with S solved accurately (the explicit S⁻¹ of [`dense_fuse`], then two
    /// steps of iterative refinement for S⁻¹ ν): x⁺ and νᵀ S⁻¹ ν without the explicit inverse's
    /// error, which reaches 1e-8 on the ill-conditioned cases (cond S ≈ 1e8) of the random set.
    fn refined_dense_fuse<const M: usize>(
        x: &mut Vector,
        p: &mut Cov,
        nu: &SVector<f64, M>,
        c: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
    ) -> f64 {
        let (x0, p0) = (*x, *p);
        dense_fuse(x, p, nu, c, r, f64::INFINITY);
        let pct = p0 * c.transpose();
        let s = c * pct + r;
        let s_inv = s.try_inverse().expect("S invertible");
        let mut y = s_inv * nu;
        for _ in 0..2 {
            y += s_inv * (nu - s * y);
        }
        *x = x0 + pct * y;
        nu.dot(&y)
    }

    /// The sequential scalar updates (the filter's [`fuse`]) against the dense Joseph form and the
    /// previous rank-M update, for diagonal R, on the same random cases as above: P to 1e-12 of its
    /// size (observed 2e-14), x⁺ and the NIS to 1e-9 relative (observed 4e-11) against the
    /// accurately solved dense form.
    #[test]
    fn the_sequential_scalar_updates_equal_the_dense_joseph_form_for_diagonal_r() {
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        let (mut worst_p, mut worst_x): (f64, f64) = (0.0, 0.0);
        fn one<const M: usize>(rng: &mut Rng, cols: &[usize]) -> (f64, f64) {
            let (p0, c, r, nu, x0) = random_case::<M>(rng, cols);
            let r_matrix = SMatrix::<f64, M, M>::from_diagonal(&r);
            let (mut x_seq, mut p_seq) = (x0, p0);
            let (mut x_ref, mut p_ref) = (x0, p0);
            let (mut x_vec, mut p_vec) = (x0, p0);
            let Outcome::Fused { nis } = fuse(&mut x_seq, &mut p_seq, &nu, &c, &r, f64::INFINITY)
            else {
                panic!("not fused");
            };
            let nis_ref = refined_dense_fuse(&mut x_ref, &mut p_ref, &nu, &c, &r_matrix);
            vector_fuse(&mut x_vec, &mut p_vec, &nu, &c, &r_matrix, f64::INFINITY);
            assert_eq!(p_seq, p_seq.transpose(), "symmetric by construction");
            let dx = (x_seq - x_ref).abs().max() / (x_ref - x0).abs().max().max(1e-300);
            let dp = rel(&p_seq, &p_ref).max(rel(&p_seq, &p_vec));
            (dp, dx.max((nis - nis_ref).abs() / nis_ref))
        }
        for trial in 0..300 {
            let n = [1, 3, 4, 12, 20, 23][trial % 6];
            let start = trial % (N - n + 1);
            let cols: Vec<usize> = (start..start + n).collect();
            for (p, x) in [
                one::<1>(&mut rng, &cols),
                one::<2>(&mut rng, &cols),
                one::<3>(&mut rng, &cols),
            ] {
                worst_p = worst_p.max(p);
                worst_x = worst_x.max(x);
            }
        }
        println!("sequential vs dense: P {worst_p:e}, x and NIS {worst_x:e}");
        assert!(worst_p < 1e-12, "P: {worst_p:e}");
        assert!(worst_x < 1e-9, "x, NIS: {worst_x:e}");
    }

    #[test]
    fn the_sparse_projection_equals_the_dense_one() {
        let mut rng = Rng(42);
        for _ in 0..200 {
            let p0 = rng.spd(2.0);
            let q = [rng.next(), rng.next(), rng.next(), rng.next()];
            let (mut fast, mut reference) = (p0, p0);
            project_unit_quaternion(&mut fast, 6, &q);
            dense_project(&mut reference, 6, &q);
            assert!(
                rel(&fast, &reference) < 1e-12,
                "{:e}",
                rel(&fast, &reference)
            );
            assert_eq!(fast, fast.transpose());
        }
    }

    fn scalar_c(state: usize) -> SMatrix<f64, 1, N> {
        let mut c = SMatrix::<f64, 1, N>::zeros();
        c[(0, state)] = 1.0;
        c
    }

    #[test]
    fn a_scalar_update_matches_the_textbook_formula() {
        // Prior variance 4, measurement variance 1: gain 0.8, posterior variance 0.8.
        let mut x = Vector::zeros();
        let mut p = Cov::identity() * 4.0;
        let out = fuse(
            &mut x,
            &mut p,
            &Vector1::new(2.0),
            &scalar_c(3),
            &Vector1::new(1.0),
            f64::INFINITY,
        );
        assert_eq!(out, Outcome::Fused { nis: 0.8 });
        assert!((x[3] - 1.6).abs() < 1e-12);
        assert!((p[(3, 3)] - 0.8).abs() < 1e-12);
        assert_eq!(p[(4, 4)], 4.0, "uncorrelated states untouched");
    }

    /// The components' ν_m² / S_mm come with the outcome, gated or fused: for a scalar the NIS
    /// itself; for a vector never above it (Cauchy–Schwarz: what makes a test ratio above 1 a
    /// refused sample), on random SPD P and correlated S.
    #[test]
    fn each_components_normalised_innovation_comes_with_the_outcome_and_bounds_the_nis() {
        let mut pair = CovPair::new(Cov::identity() * 4.0);
        let mut x = Vector::zeros();
        let (out, components) = fuse_buffered(
            &mut x,
            &mut pair,
            &Vector1::new(2.0),
            &scalar_c(3),
            &Vector1::new(1.0),
            0.5,
        );
        assert_eq!(out, Outcome::Gated { nis: 0.8 });
        assert_eq!(components, Some(Vector1::new(0.8)));
        let mut rng = Rng(5);
        for _ in 0..200 {
            let (p0, c, r, nu, x0) = random_case::<3>(&mut rng, &[0, 1, 2, 6, 7, 8, 9]);
            let (mut x, mut pair) = (x0, CovPair::new(p0));
            let (out, components) = fuse_buffered(&mut x, &mut pair, &nu, &c, &r, f64::INFINITY);
            let (Outcome::Fused { nis }, Some(components)) = (out, components) else {
                panic!("{out:?}");
            };
            let s = c * p0 * c.transpose() + SMatrix::<f64, 3, 3>::from_diagonal(&r);
            for m in 0..3 {
                let expected = nu[m] * nu[m] / s[(m, m)];
                assert!((components[m] - expected).abs() <= 1e-12 * expected.max(1e-300));
                assert!(components[m] <= nis * (1.0 + 1e-12), "{components} {nis}");
            }
        }
        let (p0, c, r, _, x0) = random_case::<3>(&mut rng, &[0, 1, 2]);
        let nan = SVector::<f64, 3>::new(f64::NAN, 0.0, 0.0);
        let (mut x, mut pair) = (x0, CovPair::new(p0));
        assert_eq!(
            fuse_buffered(&mut x, &mut pair, &nan, &c, &r, 1.0),
            (Outcome::Invalid, None)
        );
    }

    #[test]
    fn correlated_states_are_corrected_through_the_covariance() {
        let mut x = Vector::zeros();
        let mut p = Cov::identity();
        p[(0, 1)] = 0.5;
        p[(1, 0)] = 0.5;
        fuse(
            &mut x,
            &mut p,
            &Vector1::new(1.0),
            &scalar_c(0),
            &Vector1::new(1.0),
            f64::INFINITY,
        );
        assert!(
            (x[1] - 0.25).abs() < 1e-12,
            "state 1 moves with state 0: {}",
            x[1]
        );
    }

    #[test]
    fn an_outlier_is_gated_and_changes_nothing() {
        let mut x = Vector::zeros();
        let mut p = Cov::identity();
        let before = (x, p);
        let out = fuse(
            &mut x,
            &mut p,
            &Vector1::new(10.0),
            &scalar_c(0),
            &Vector1::new(1.0),
            chi2_quantile(1, 0.999),
        );
        assert_eq!(out, Outcome::Gated { nis: 50.0 });
        assert_eq!((x, p), before);
    }

    #[test]
    fn the_buffered_update_equals_the_copying_one_and_a_refused_one_leaves_the_prior() {
        let bits = |p: &Cov| p.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let mut rng = Rng(21);
        for _ in 0..50 {
            let (p0, c, r, nu, x0) = random_case::<3>(&mut rng, &[0, 4, 7, 8, 15, 22]);
            let (mut x, mut p) = (x0, p0);
            let (mut xb, mut pair) = (x0, CovPair::new(p0));
            let a = fuse(&mut x, &mut p, &nu, &c, &r, f64::INFINITY);
            let b = fuse_buffered(&mut xb, &mut pair, &nu, &c, &r, f64::INFINITY).0;
            assert!(matches!(a, Outcome::Fused { .. }));
            assert_eq!((a, x), (b, xb));
            assert_eq!(
                bits(&p),
                bits(pair.current()),
                "the same posterior, bit for bit"
            );
            // The next update reads the posterior: the buffers swapped roles.
            let (mut x2, mut p2) = (x, p);
            let a = fuse(&mut x2, &mut p2, &nu, &c, &r, f64::INFINITY);
            let b = fuse_buffered(&mut xb, &mut pair, &nu, &c, &r, f64::INFINITY).0;
            assert_eq!((a, x2), (b, xb));
            assert_eq!(bits(&p2), bits(pair.current()));
        }
        // A NaN outside C's columns passes the gate (S does not read it), so the components are
        // fused and write the scratch buffer; the non-finite result is refused, and the current
        // covariance is the prior, bit for bit.
        let (mut p0, c, r, nu, x0) = random_case::<3>(&mut rng, &[0, 4, 7]);
        p0[(12, 13)] = f64::NAN;
        p0[(13, 12)] = f64::NAN;
        let (mut x, mut pair) = (x0, CovPair::new(p0));
        let before = bits(pair.current());
        assert_eq!(
            fuse_buffered(&mut x, &mut pair, &nu, &c, &r, f64::INFINITY),
            (Outcome::Invalid, None)
        );
        assert_eq!(bits(pair.current()), before);
        assert_eq!(x, x0);
        let mut p = p0;
        assert_eq!(
            fuse(&mut x, &mut p, &nu, &c, &r, f64::INFINITY),
            Outcome::Invalid
        );
        assert_eq!(bits(&p), before);
    }

    #[test]
    fn non_finite_inputs_are_refused() {
        let mut x = Vector::zeros();
        let mut p = Cov::identity();
        assert_eq!(
            fuse(
                &mut x,
                &mut p,
                &Vector1::new(f64::NAN),
                &scalar_c(0),
                &Vector1::new(1.0),
                1e9
            ),
            Outcome::Invalid
        );
        assert_eq!(
            fuse(
                &mut x,
                &mut p,
                &Vector1::new(1.0),
                &scalar_c(0),
                &Vector1::new(f64::INFINITY),
                1e9
            ),
            Outcome::Invalid
        );
        assert_eq!(x, Vector::zeros());
    }

    #[test]
    fn joseph_form_keeps_p_symmetric_positive_definite_over_many_updates() {
        let mut x = Vector::zeros();
        let mut p = Cov::identity() * 1e6;
        // Nearly perfect measurements of a few combinations: the ill-conditioned case where the
        // simple (I − KC)P form loses positivity in floating point.
        for k in 0..2000 {
            let mut c = SMatrix::<f64, 1, N>::zeros();
            c[(0, k % N)] = 1.0;
            c[(0, (k * 7 + 3) % N)] = 1e-3;
            fuse(
                &mut x,
                &mut p,
                &Vector1::new(0.0),
                &c,
                &Vector1::new(1e-12),
                f64::INFINITY,
            );
        }
        assert_eq!(p, p.transpose());
        assert!(p.cholesky().is_some(), "P stays positive definite");
    }

    #[test]
    fn p_stays_positive_definite_over_thousands_of_mixed_updates_with_projection_and_bounds() {
        // The filter's own sequence: 3-component updates with C like the aids', the quaternion
        // projection and the bounds, measurement noise from 1e-9 to 1e-3, 5000 times.
        let mut rng = Rng(7);
        let mut x = Vector::zeros();
        x[6] = 1.0;
        let mut p = Cov::identity() * 1e4;
        let (lo, hi) = (Vector::repeat(1e-8), Vector::repeat(1e8));
        for k in 0..5000 {
            let n = [3, 4, 12, 23][k % 4];
            let start = (k * 5) % (N - n + 1);
            let cols: Vec<usize> = (start..start + n).collect();
            let c = random_c::<3>(&mut rng, &cols);
            let r = SVector::<f64, 3>::repeat(10f64.powf(-6.0 + 3.0 * rng.next()));
            let nu = SVector::<f64, 3>::from_fn(|_, _| 1e-3 * rng.next());
            if matches!(
                fuse(&mut x, &mut p, &nu, &c, &r, f64::INFINITY),
                Outcome::Fused { .. }
            ) {
                let q = [x[6], x[7], x[8], x[9]];
                project_unit_quaternion(&mut p, 6, &q);
                bound_diagonal(&mut p, &lo, &hi);
            }
            // Some process noise so that the covariance keeps moving (and the direction the
            // projection emptied is positive again).
            for i in 0..N {
                p[(i, i)] += 1e-6;
            }
            assert_eq!(p, p.transpose());
            assert!(
                p.cholesky().is_some(),
                "P lost positive definiteness at {k}"
            );
        }
    }

    #[test]
    fn the_quaternion_norm_direction_carries_no_variance_after_projection() {
        let mut p = Cov::identity() * 0.01;
        let q = [0.9, 0.3, -0.2, 0.25];
        project_unit_quaternion(&mut p, 6, &q);
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let u = SVector::<f64, 4>::from_iterator(q.iter().map(|v| v / n));
        let block = p.fixed_view::<4, 4>(6, 6).into_owned();
        assert!(
            (u.transpose() * block * u)[(0, 0)].abs() < 1e-15,
            "variance along q"
        );
        // The three tangent directions keep theirs, and the other states are untouched.
        assert!((block.trace() - 0.03).abs() < 1e-12);
        assert_eq!(p[(0, 0)], 0.01);
    }

    #[test]
    fn all_finite_finds_any_nan_or_infinity() {
        let mut v = [1.0, -2.0, 0.0, -0.0, 1e308, f64::MIN_POSITIVE, 3.0];
        assert!(all_finite(&v));
        assert!(all_finite(&[]));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for i in 0..v.len() {
                let keep = v[i];
                v[i] = bad;
                assert!(!all_finite(&v), "{bad} at {i}");
                v[i] = keep;
            }
        }
    }

    #[test]
    fn bounds_keep_correlations_valid() {
        // Variances 1e-8 and 1 with correlation 0.9; the first is raised to its floor 1e-6.
        let mut p = Cov::identity();
        p[(0, 0)] = 1e-8;
        p[(0, 1)] = 0.9e-4;
        p[(1, 0)] = 0.9e-4;
        bound_diagonal(&mut p, &Vector::repeat(1e-6), &Vector::repeat(1e3));
        assert!((p[(0, 0)] - 1e-6).abs() < 1e-18);
        let rho = p[(0, 1)] / (p[(0, 0)] * p[(1, 1)]).sqrt();
        assert!((rho - 0.9).abs() < 1e-12, "ρ = {rho}");
        assert!(p.cholesky().is_some());
    }
}
