//! Each sensor's pure delay relative to the IMU (paper §3.1.2), by cross-correlation in fast moves.
//!
//! A sensor that measured at t − d what its time stamp says is t shows the IMU's motion d late.
//! So for each candidate d the sensor's samples y_k (at their stamps t_k) are compared with what
//! the IMU says the same quantity did at t_k − d, r(t_k − d): the GPS velocity with the IMU's
//! specific force integrated (rotated to NED, gravity added); the barometer's height with the
//! vertical acceleration integrated twice; the magnetometer's field in body axes with the field
//! turned by the gyros' integrated rotation ([`body_field`]). Integrated IMU signals drift (bias, unknown initial velocity), and the sensors have
//! slow errors of their own (GPS velocity errors correlated over seconds, the barometer's drift),
//! so both sides go through the same high-pass L (each sample minus the mean of the samples within
//! ±`window_s` of it, on the sensor's own sample times): a constant and a linear drift vanish and
//! the delay does not change, because L acts the same on both. The delay minimises
//!
//! ```text
//! S(d) = Σ_k |L(y)_k − L(r(· − d))_k|²
//! ```
//!
//! found on a grid, refined by a parabola and a Gauss-Newton step. Its interval is the
//! least-squares one of a one-parameter fit, var(d) = σ² (1 + ρ)/(1 − ρ) / Σ_k |J_k|², with
//! J_k = ∂e_k/∂d the high-passed rate of the reference (the residuals' lag-one autocorrelation ρ
//! inflates it, `stats`). That formula also says what the flight needs: the interval's half-width
//! is 1.96 σ / (|J|_rms √n_eff), so a delay is refused (a [`Refusal`] saying the rate needed) when
//! the reference's high-passed rate is too small for the half-width the key needs ([`DelaySpec`]),
//! or when the best delay lies at the end of the searched range. The range reaches below 0: the
//! delay is relative to the IMU's, which has one of its own (the paper found its IMU later than
//! its magnetometer), and a truth near 0 must not sit on the range's end.

use nalgebra::{DMatrix, UnitQuaternion, Vector3};

use crate::{Estimate, Refusal};

/// What one delay fit searches and requires.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DelaySpec {
    /// The configuration key.
    pub key: &'static str,
    /// Searched range, s.
    pub range_s: (f64, f64),
    /// Grid step, s.
    pub step_s: f64,
    /// Half-width of the high-pass's window, s.
    pub window_s: f64,
    /// Largest 95 % half-width worth writing, s: beyond it the delay is refused.
    pub max_half_s: f64,
    /// The sensor's quantity and unit, for the report.
    pub quantity: &'static str,
    /// The unit of the reference's rate (quantity per second).
    pub rate_unit: &'static str,
    /// What moves excite it.
    pub moves: &'static str,
    /// Fit a linear map A with the delay, L(y) ≈ A·L(r(· − d)): for the magnetometer, whose
    /// soft iron and calibration errors mix the axes (a cross-coupling against a rotation's
    /// quadrature components biases a unit-gain fit by milliseconds).
    pub fit_gain: bool,
}

/// The GPS velocity against the IMU-integrated velocity.
pub const GPS: DelaySpec = DelaySpec {
    key: "delays.gps_s",
    range_s: (-0.05, 0.4),
    step_s: 0.005,
    window_s: 2.0,
    max_half_s: 0.02,
    quantity: "velocity",
    rate_unit: "m/s²",
    moves: "stops and starts, stick doublets: the velocity changing by 1 m/s or more within a second, on any axis",
    fit_gain: false,
};

/// The barometer's height against the IMU's vertical acceleration integrated twice.
pub const BARO: DelaySpec = DelaySpec {
    key: "delays.baro_s",
    range_s: (-0.05, 0.25),
    step_s: 0.005,
    window_s: 2.0,
    max_half_s: 0.02,
    quantity: "height",
    rate_unit: "m/s",
    moves: "fast climbs and descents: collective doublets moving the height by a metre or more within a second or two",
    fit_gain: false,
};

/// The magnetometer's field in body axes against the earth's field turned by the gyros
/// ([`body_field`]).
pub const MAG: DelaySpec = DelaySpec {
    key: "delays.mag_s",
    range_s: (-0.03, 0.06),
    step_s: 0.001,
    window_s: 1.0,
    max_half_s: 0.004,
    quantity: "body-frame field",
    rate_unit: "µT/s",
    moves: "quick rotations: pedal doublets, roll and pitch doublets, starts and stops of a pirouette, at 30 °/s or more",
    fit_gain: true,
};

/// A delay's fit.
#[derive(Debug, Clone, PartialEq)]
pub struct DelayFit {
    /// The delay, s, with its 95 % interval.
    pub delay_s: Estimate,
    /// Sensor samples used.
    pub samples: usize,
    /// Residual 1σ after the high-pass, in the quantity's unit.
    pub residual_sd: f64,
    /// The reference's high-passed rate, RMS (what the flight gave), quantity/s.
    pub rate_rms: f64,
    /// The residuals' lag-one autocorrelation.
    pub rho: f64,
}

/// One IMU frame, what the delay fits integrate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuFrame {
    /// Time of the IMU sample (the reference), s.
    pub t_s: f64,
    /// Specific force, body axes, m/s².
    pub f_b_mps2: Vector3<f64>,
    /// Rates, body axes, rad/s.
    pub omega_b_radps: Vector3<f64>,
    /// Attitude, body → NED (estimated).
    pub q_bn: UnitQuaternion<f64>,
}

/// A reference signal on the IMU's frames, cut into segments at gaps (no interpolation across).
#[derive(Debug, Clone, Default)]
pub struct Reference<const M: usize> {
    t_s: Vec<f64>,
    v: Vec<[f64; M]>,
    segment: Vec<usize>,
}

/// IMU frames further apart than this start a new segment, s.
pub const MAX_GAP_S: f64 = 0.1;

impl<const M: usize> Reference<M> {
    /// From samples in time order; a gap over [`MAX_GAP_S`] starts a segment.
    pub fn new(samples: Vec<(f64, [f64; M])>) -> Self {
        let mut r = Self::default();
        let mut seg = 0;
        for (t, v) in samples {
            if let Some(&last) = r.t_s.last() {
                if t.partial_cmp(&last) != Some(core::cmp::Ordering::Greater) {
                    continue;
                }
                if t - last > MAX_GAP_S {
                    seg += 1;
                }
            }
            r.t_s.push(t);
            r.v.push(v);
            r.segment.push(seg);
        }
        r
    }

    /// The segment holding the whole of [a, b], if one does.
    fn segment_of(&self, a: f64, b: f64) -> Option<usize> {
        let i = self.t_s.partition_point(|&t| t <= a).checked_sub(1)?;
        let j = self.t_s.partition_point(|&t| t < b);
        (j < self.t_s.len() && self.segment[i] == self.segment[j]).then_some(self.segment[i])
    }

    /// Linear interpolation at `t` (inside a segment; the caller checked).
    fn at(&self, t: f64) -> [f64; M] {
        let j = self
            .t_s
            .partition_point(|&x| x < t)
            .clamp(1, self.t_s.len() - 1);
        let (t0, t1) = (self.t_s[j - 1], self.t_s[j]);
        let a = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        core::array::from_fn(|m| self.v[j - 1][m] + a * (self.v[j][m] - self.v[j - 1][m]))
    }
}

/// The IMU-integrated NED velocity, m/s (from 0 at each segment's start): the specific force
/// rotated by the estimated attitude, gravity added, trapezoidal.
pub fn integrated_velocity(imu: &[ImuFrame], g_mps2: f64) -> Reference<3> {
    let gravity = Vector3::new(0.0, 0.0, g_mps2);
    let mut out = Vec::with_capacity(imu.len());
    let mut v = Vector3::zeros();
    let mut last: Option<(f64, Vector3<f64>)> = None;
    for f in imu {
        let a = f.q_bn * f.f_b_mps2 + gravity;
        if !a.iter().all(|x| x.is_finite()) {
            continue;
        }
        match last {
            Some((t0, a0)) if f.t_s - t0 <= MAX_GAP_S && f.t_s > t0 => {
                v += 0.5 * (a + a0) * (f.t_s - t0)
            }
            _ => v = Vector3::zeros(),
        }
        last = Some((f.t_s, a));
        out.push((f.t_s, v.into()));
    }
    Reference::new(out)
}

/// The IMU-integrated height (up), m: the vertical acceleration integrated twice, from 0 at each
/// segment's start (a bias and the unknown initial velocity are drifts the high-pass removes).
pub fn integrated_height(imu: &[ImuFrame], g_mps2: f64) -> Reference<1> {
    let v = integrated_velocity(imu, g_mps2);
    let mut out = Vec::with_capacity(v.t_s.len());
    let mut h = 0.0;
    for k in 0..v.t_s.len() {
        if k > 0 && v.segment[k] == v.segment[k - 1] {
            // Up is −down.
            h -= 0.5 * (v.v[k][2] + v.v[k - 1][2]) * (v.t_s[k] - v.t_s[k - 1]);
        } else {
            h = 0.0;
        }
        out.push((v.t_s[k], [h]));
    }
    Reference::new(out)
}

/// Length of the stretches over which [`body_field`] integrates the gyros alone, s.
pub const ANCHOR_S: f64 = 4.0;

/// The field the magnetometer would see if it had no delay, µT: over each [`ANCHOR_S`] stretch
/// (a segment of its own), the body's rotation since the stretch's start, ΔR(t), from the **gyros
/// alone**, applied to the stretch's mean field in its starting body axes, m̄ = mean ΔR(t_k)·m_k:
/// r(t) = ΔR(t)ᵀ·m̄. No estimated attitude enters (a filter's attitude follows the magnetometer
/// being timed, so its fast part would carry the magnetometer's delay); over 4 s a gyro bias turns
/// ΔR by milliradians, a slow error the high-pass removes. Every rotation moves it, not only the
/// yaw.
pub fn body_field(imu: &[ImuFrame], mag: &[(f64, [f64; 3])]) -> Reference<3> {
    let mut t_s = Vec::new();
    let mut rot: Vec<UnitQuaternion<f64>> = Vec::new();
    let mut segment = Vec::new();
    let mut seg = 0usize;
    let mut q = UnitQuaternion::identity();
    let mut start: Option<f64> = None;
    let mut last: Option<(f64, Vector3<f64>)> = None;
    for f in imu {
        if !f.omega_b_radps.iter().all(|x| x.is_finite()) {
            continue;
        }
        let restart = match (start, last) {
            (Some(t0), Some((tl, _))) => {
                f.t_s - t0 >= ANCHOR_S || f.t_s - tl > MAX_GAP_S || f.t_s <= tl
            }
            _ => true,
        };
        if restart {
            if start.is_some() {
                seg += 1;
            }
            start = Some(f.t_s);
            q = UnitQuaternion::identity();
        } else if let Some((tl, w0)) = last {
            // The body turns by the mean rate over the step.
            q *= UnitQuaternion::from_scaled_axis(0.5 * (w0 + f.omega_b_radps) * (f.t_s - tl));
        }
        last = Some((f.t_s, f.omega_b_radps));
        t_s.push(f.t_s);
        rot.push(q);
        segment.push(seg);
    }
    // Each stretch's mean field in its starting body axes.
    let mut mean = vec![(Vector3::zeros(), 0usize); seg + 1];
    for &(t, m) in mag {
        let k = t_s.partition_point(|&x| x < t);
        if k == 0 || k >= t_s.len() || segment[k] != segment[k - 1] {
            continue;
        }
        let a = ((t - t_s[k - 1]) / (t_s[k] - t_s[k - 1])).clamp(0.0, 1.0);
        let v = rot[k - 1].slerp(&rot[k], a) * Vector3::from(m);
        if v.iter().all(|x| x.is_finite()) {
            mean[segment[k]].0 += v;
            mean[segment[k]].1 += 1;
        }
    }
    let mut r = Reference::default();
    for k in 0..t_s.len() {
        let (sum, n) = mean[segment[k]];
        if n == 0 {
            continue;
        }
        r.t_s.push(t_s[k]);
        r.v.push((rot[k].inverse() * (sum / n as f64)).into());
        r.segment.push(segment[k]);
    }
    r
}

/// The high-pass's windows: for each sample, the index range of the samples of its segment within
/// ±`window_s`.
fn windows(t: &[f64], seg: &[usize], window_s: f64) -> Vec<(usize, usize)> {
    let n = t.len();
    let (mut lo, mut hi) = (0usize, 0usize);
    (0..n)
        .map(|k| {
            while t[lo] < t[k] - window_s || seg[lo] != seg[k] {
                lo += 1;
            }
            while hi < n && t[hi] <= t[k] + window_s && seg[hi] == seg[k] {
                hi += 1;
            }
            (lo, hi.max(k + 1))
        })
        .collect()
}

/// L(x): each sample minus its window's mean, per component.
fn high_pass<const M: usize>(x: &[[f64; M]], win: &[(usize, usize)]) -> Vec<[f64; M]> {
    let mut prefix = vec![[0.0; M]; x.len() + 1];
    for (k, v) in x.iter().enumerate() {
        prefix[k + 1] = core::array::from_fn(|m| prefix[k][m] + v[m]);
    }
    x.iter()
        .zip(win)
        .map(|(v, &(lo, hi))| {
            let n = (hi - lo) as f64;
            core::array::from_fn(|m| v[m] - (prefix[hi][m] - prefix[lo][m]) / n)
        })
        .collect()
}

/// Fits the delay of `measured` (sensor samples at their stamps, time order) against `reference`.
pub fn fit<const M: usize>(
    measured: &[(f64, [f64; M])],
    reference: &Reference<M>,
    spec: &DelaySpec,
) -> Result<DelayFit, Refusal> {
    let refusal = |why: String| Refusal {
        keys: vec![spec.key],
        why,
    };
    let (d0, d1) = spec.range_s;
    // Samples whose reference exists over the whole range, each with its segment.
    let (mut t, mut y, mut seg) = (Vec::new(), Vec::new(), Vec::new());
    for &(tk, yk) in measured {
        if !(tk.is_finite() && yk.iter().all(|v| v.is_finite())) {
            continue;
        }
        if let Some(s) = reference.segment_of(tk - d1, tk - d0) {
            t.push(tk);
            y.push(yk);
            seg.push(s);
        }
    }
    if t.len() < 50 {
        return Err(refusal(format!(
            "{} {} samples inside the IMU's record; the delay needs 50",
            t.len(),
            spec.quantity
        )));
    }
    let win = windows(&t, &seg, spec.window_s);
    // Only samples whose window reaches ±¾ window_s at least (a 4 Hz GPS's reaches ±1.75 s of ±2): on a one-sided window the mean does
    // not remove a linear drift, and the integrated references drift.
    let full: Vec<usize> = (0..t.len())
        .filter(|&k| {
            let (lo, hi) = win[k];
            t[lo] <= t[k] - 0.75 * spec.window_s && t[hi - 1] >= t[k] + 0.75 * spec.window_s
        })
        .collect();
    if full.len() < 50 {
        return Err(refusal(format!(
            "{} {} samples with ±{} s of samples around them; the delay needs 50",
            full.len(),
            spec.quantity,
            spec.window_s
        )));
    }
    let ly = high_pass(&y, &win);
    let residuals = |d: f64| -> Vec<[f64; M]> {
        let r: Vec<[f64; M]> = t.iter().map(|&tk| reference.at(tk - d)).collect();
        let lr = high_pass(&r, &win);
        let gain = if spec.fit_gain {
            // A = (Σ L(y) L(r)ᵀ)(Σ L(r) L(r)ᵀ)⁻¹ at this d (the profile over the gain).
            let (mut yr, mut rr) = (DMatrix::<f64>::zeros(M, M), DMatrix::<f64>::zeros(M, M));
            for &k in &full {
                for i in 0..M {
                    for j in 0..M {
                        yr[(i, j)] += ly[k][i] * lr[k][j];
                        rr[(i, j)] += lr[k][i] * lr[k][j];
                    }
                }
            }
            rr.try_inverse().map(|inv| yr * inv)
        } else {
            None
        };
        full.iter()
            .map(|&k| match &gain {
                Some(a) => core::array::from_fn(|i| {
                    ly[k][i] - (0..M).map(|j| a[(i, j)] * lr[k][j]).sum::<f64>()
                }),
                None => core::array::from_fn(|m| ly[k][m] - lr[k][m]),
            })
            .collect()
    };
    let rss = |e: &[[f64; M]]| e.iter().flatten().map(|v| v * v).sum::<f64>();
    let steps = ((d1 - d0) / spec.step_s).round().max(2.0) as usize;
    let grid: Vec<f64> = (0..=steps)
        .map(|k| d0 + (d1 - d0) * k as f64 / steps as f64)
        .collect();
    let s: Vec<f64> = grid.iter().map(|&d| rss(&residuals(d))).collect();
    let best = (0..s.len())
        .min_by(|&a, &b| s[a].total_cmp(&s[b]))
        .unwrap_or(0);
    // Parabola through the best and its neighbours.
    let mut d = grid[best];
    if best > 0 && best + 1 < grid.len() {
        let (a, b, c) = (s[best - 1], s[best], s[best + 1]);
        let curv = a - 2.0 * b + c;
        if curv > 0.0 {
            d += 0.5 * spec.step_s * (a - c) / curv;
        }
    }
    // Gauss-Newton steps on the one parameter, J by central differences.
    let h = spec.step_s * 0.2;
    let jac = |d: f64| -> (Vec<[f64; M]>, Vec<[f64; M]>) {
        let (p, q) = (residuals(d + h), residuals(d - h));
        let j = p
            .iter()
            .zip(&q)
            .map(|(a, b)| core::array::from_fn(|m| (a[m] - b[m]) / (2.0 * h)))
            .collect();
        (residuals(d), j)
    };
    let (mut e, mut j) = jac(d);
    for _ in 0..8 {
        let jj: f64 = j.iter().flatten().map(|v| v * v).sum();
        let je: f64 = j
            .iter()
            .flatten()
            .zip(e.iter().flatten())
            .map(|(a, b)| a * b)
            .sum();
        if jj <= 0.0 {
            break;
        }
        let next = (d - je / jj).clamp(d0, d1);
        if (next - d).abs() < 1e-6 {
            d = next;
            break;
        }
        d = next;
        (e, j) = jac(d);
    }
    let n = full.len() * M;
    let rss_d = rss(&e);
    let sigma2 = rss_d / (n - 1) as f64;
    let rho = (0..M)
        .map(|m| {
            let r: Vec<f64> = e.iter().map(|v| v[m]).collect();
            crate::stats::lag_one(&r)
        })
        .sum::<f64>()
        / M as f64;
    let rc = rho.clamp(0.0, 0.99);
    let inflate = (1.0 + rc) / (1.0 - rc);
    let jj: f64 = j.iter().flatten().map(|v| v * v).sum();
    let rate_rms = (jj / full.len() as f64).sqrt();
    let half = 1.96 * (sigma2 * inflate / jj.max(1e-300)).sqrt();
    let fit = DelayFit {
        delay_s: Estimate::symmetric(d, half),
        samples: full.len(),
        residual_sd: sigma2.sqrt(),
        rate_rms,
        rho,
    };
    if half.is_nan() || half > spec.max_half_s {
        // The rate that would give the half-width needed: half ∝ 1/rate.
        let needed = rate_rms * half / spec.max_half_s;
        return Err(refusal(format!(
            "the flight's moves are too slow: the IMU-side {} changed at {:.3} {} RMS (high-passed over ±{} s) over {} samples, which fixes the delay to ±{:.4} s only (best {:.4} s); ±{} s needs about {:.3} {} RMS over as many samples ({})",
            spec.quantity,
            rate_rms,
            spec.rate_unit,
            spec.window_s,
            full.len(),
            half,
            d,
            spec.max_half_s,
            needed,
            spec.rate_unit,
            spec.moves
        )));
    }
    if best == 0 || best + 1 == grid.len() {
        return Err(refusal(format!(
            "the best delay lies at the end of the searched range {d0:.3}-{d1:.3} s ({:.4} s): the flight does not show the sensor's lag against the IMU (the {} and the IMU disagree more than a delay explains)",
            grid[best], spec.quantity
        )));
    }
    if fit.delay_s.hi < 0.0 {
        return Err(refusal(format!(
            "the {} leads the IMU by {:.4} s ({:.4} to {:.4}): the IMU's own delay is the larger; the configuration's delays are ≥ 0, so raise delays.imu_s by it and the other delays with it",
            spec.quantity, -d, -fit.delay_s.hi, -fit.delay_s.lo
        )));
    }
    Ok(fit)
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Rand(u64);
    impl Rand {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn normal(&mut self) -> f64 {
            let (a, b) = (self.uniform().max(1e-300), self.uniform());
            (-2.0 * a.ln()).sqrt() * (core::f64::consts::TAU * b).cos()
        }
    }

    /// A motion: a sum of smooth moves, value and rate.
    fn motion(t: f64, amp: f64, seed: u64) -> (f64, f64) {
        let mut r = Rand(seed);
        let mut x = 0.0;
        let mut v = 0.0;
        for _ in 0..6 {
            let f = 0.1 + 0.6 * r.uniform();
            let p = core::f64::consts::TAU * r.uniform();
            let w = core::f64::consts::TAU * f;
            x += amp / 6.0 / w * (w * t + p).sin();
            v += amp / 6.0 * (w * t + p).cos();
        }
        (x, v)
    }

    /// The reference is x on a 75 Hz grid plus a drift; the sensor measures x(t − d) plus white
    /// noise plus a slow error, at `rate_hz`.
    fn case(
        d: f64,
        amp: f64,
        noise: f64,
        rate_hz: f64,
        seed: u64,
    ) -> (Vec<(f64, [f64; 1])>, Reference<1>) {
        let mut r = Rand(seed ^ 0x5555);
        let reference = Reference::new(
            (0..75 * 120)
                .map(|k| {
                    let t = k as f64 / 75.0;
                    (t, [motion(t, amp, seed).0 + 0.03 * t + 0.002 * t * t])
                })
                .collect(),
        );
        let measured = (0..(rate_hz * 115.0) as usize)
            .map(|k| {
                let t = 2.0 + k as f64 / rate_hz;
                let slow = 0.2 * noise * (0.05 * t).sin();
                (
                    t,
                    [motion(t - d, amp, seed).0 + noise * r.normal() + slow + 5.0],
                )
            })
            .collect();
        (measured, reference)
    }

    /// Over 40 seeds, delays across the range (0.05-0.245 s): the truth inside its 95 % interval
    /// in 90 % of them or more (measured: 37 of 40; 185 of 200 over 200 seeds), and the intervals
    /// informative.
    #[test]
    fn delays_are_recovered_with_honest_intervals() {
        let mut inside = 0;
        for seed in 0..40u64 {
            let d = 0.05 + 0.005 * seed as f64;
            let (m, r) = case(d, 3.0, 0.05, 4.0, seed);
            let f = fit(&m, &r, &GPS).expect("excited");
            inside += usize::from(f.delay_s.contains(d));
            assert!(f.delay_s.hi - f.delay_s.lo < 0.04, "{f:?}");
            assert!((f.delay_s.value - d).abs() < 0.02, "seed {seed}: {f:?}");
        }
        assert!(inside >= 36, "{inside} of 40");
    }

    #[test]
    fn a_magnetometer_delay_of_milliseconds_is_resolved() {
        let mut inside = 0;
        for seed in 0..10u64 {
            let d = 0.001 + 0.0006 * seed as f64;
            let (m, r) = case(d, 0.8, 0.003, 75.0, seed);
            let f = fit(&m, &r, &MAG).expect("excited");
            inside += usize::from(f.delay_s.contains(d));
            assert!(f.delay_s.hi - f.delay_s.lo < 0.004, "{f:?}");
        }
        assert!(inside >= 9, "{inside} of 10");
    }

    #[test]
    fn slow_moves_are_refused_with_the_rate_needed() {
        let (m, r) = case(0.05, 0.01, 0.05, 4.0, 3);
        let e = fit(&m, &r, &GPS).expect_err("not excited");
        assert_eq!(e.keys, vec!["delays.gps_s"]);
        assert!(
            e.why.contains("too slow") && e.why.contains("needs about"),
            "{e}"
        );
    }

    #[test]
    fn a_sensor_ahead_of_the_imu_is_refused() {
        let (m, r) = case(-0.03, 1.5, 0.02, 20.0, 5);
        let e = fit(&m, &r, &BARO).expect_err("negative");
        assert!(e.why.contains("leads the IMU"), "{e}");
    }

    #[test]
    fn a_delay_beyond_the_range_is_refused() {
        let (m, r) = case(0.35, 1.5, 0.02, 20.0, 4);
        let e = fit(&m, &r, &BARO).expect_err("outside 0-0.25 s");
        assert!(e.why.contains("end of the searched range"), "{e}");
    }

    #[test]
    fn the_references_integrate_what_the_imu_measured() {
        // A level helicopter accelerating north at 1 m/s² and yawing at 0.5 rad/s, 2 s.
        let g = 9.81;
        let imu: Vec<ImuFrame> = (0..=150)
            .map(|k| {
                let t = k as f64 / 75.0;
                let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5 * t);
                ImuFrame {
                    t_s: t,
                    f_b_mps2: q.inverse() * Vector3::new(1.0, 0.0, -g),
                    omega_b_radps: Vector3::new(0.0, 0.0, 0.5),
                    q_bn: q,
                }
            })
            .collect();
        let v = integrated_velocity(&imu, g);
        assert!((v.at(2.0)[0] - 2.0).abs() < 1e-9 && v.at(2.0)[2].abs() < 1e-9);
        let h = integrated_height(&imu, g);
        assert!(h.at(2.0)[0].abs() < 1e-9);
        // The gyros turn the field the magnetometer measured as the body turns.
        let b = Vector3::new(20.0, 2.0, 40.0);
        let mag: Vec<(f64, [f64; 3])> = imu
            .iter()
            .map(|f| {
                let t = f.t_s + 0.001;
                let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5 * t);
                (t, (q.inverse() * b).into())
            })
            .collect();
        let field = body_field(&imu, &mag);
        for t in [0.5, 1.9] {
            let truth = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5 * t).inverse() * b;
            let got = Vector3::from(field.at(t));
            assert!((got - truth).norm() < 1e-3, "{t}: {got} against {truth}");
        }
    }
}
