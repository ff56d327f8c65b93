//! The first-order lags the rotor's and the tail's equations are made of, run on the flight's
//! own (uneven) sample times, and the profile-likelihood machinery the time constants share.
//!
//! Every dynamic equation the identification fits is, for fixed time constants, linear in its
//! gains once each input has been passed through the lags the model puts on it (Eqs. 2–3's
//! τ_f and τ_s, the servo's, the tail gyro's low-pass). So the time constants are searched on a
//! grid and the gains found by least squares at each grid point: the residual sum of squares as a
//! function of the time constants is the profile likelihood, whose χ² threshold gives their
//! interval.

use crate::stats::Fit;

/// τ ẏ + y = u over the samples at times `t_s`, the input taken linear between samples (first-order
/// hold: exact for a ramp, so that a lag shorter than the frame period stays right). Where `u` is
/// not finite the output restarts at its input's value (at rest: on the skids, where the rotor's
/// inputs are set to 0, the model's rotor states are 0; a gap in the inputs is a restart, which
/// the fits leave a few seconds to settle). `y[0] = u[0]`.
pub fn lag(u: &[f64], t_s: &[f64], tau_s: f64) -> Vec<f64> {
    let mut y = vec![0.0f64; u.len()];
    if let Some(&u0) = u.first() {
        y[0] = u0;
    }
    for k in 1..u.len() {
        let dt = t_s[k] - t_s[k - 1];
        if !(u[k].is_finite() && u[k - 1].is_finite() && y[k - 1].is_finite()) {
            y[k] = u[k];
            continue;
        }
        if !(dt > 0.0 && dt < 1.0) || tau_s <= 0.0 {
            y[k] = u[k];
            continue;
        }
        let alpha = (-dt / tau_s).exp();
        let slope = (u[k] - u[k - 1]) / dt;
        y[k] = alpha * y[k - 1] + (1.0 - alpha) * u[k - 1] + slope * (dt - tau_s * (1.0 - alpha));
    }
    y
}

/// The regression rows' windows, as the rotor's and the tail's fits take them: runs of `frames`
/// frame intervals (`frames + 1` frames, the last one too: the rate equations difference the gyros
/// over [k, k + frames]) whose frames are all `usable` and none more than 50 ms after the one
/// before (a lost frame would stretch the window). Their first indices, not overlapping.
pub fn windows(t_s: &[f64], usable: &[bool], frames: usize) -> Vec<usize> {
    let mut out = Vec::new();
    let mut k = 0;
    while k + frames < t_s.len() {
        let ok = (k..=k + frames).all(|i| usable[i])
            && (k + 1..=k + frames).all(|i| t_s[i] - t_s[i - 1] < 0.05);
        if ok {
            out.push(k);
            k += frames;
        } else {
            k += 1;
        }
    }
    out
}

/// The trapezoid mean of `x` over the window [k, k + frames] of the sample times `t_s`.
pub fn window_mean(x: &[f64], t_s: &[f64], k: usize, frames: usize) -> f64 {
    let mut s = 0.0;
    for i in k..k + frames {
        s += 0.5 * (x[i] + x[i + 1]) * (t_s[i + 1] - t_s[i]);
    }
    s / (t_s[k + frames] - t_s[k])
}

/// `x`'s mean slope over the window [k, k + frames]: the rate equations' left side (a gyro's
/// difference over the window, which cancels the rotor's vibration as the means do).
pub fn window_slope(x: &[f64], t_s: &[f64], k: usize, frames: usize) -> f64 {
    (x[k + frames] - x[k]) / (t_s[k + frames] - t_s[k])
}

/// A log-spaced grid of `n` points over [lo, hi].
pub fn log_grid(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let n = n.max(2);
    (0..n)
        .map(|k| (lo.ln() + k as f64 / (n - 1) as f64 * (hi / lo).ln()).exp())
        .collect()
}

/// The deviance of a fit against the best one: (RSS − RSS_best) / (σ²_best · inflation_best),
/// with the best fit's residual variance inflated for its residuals' correlation (as the
/// intervals of [`crate::stats`]). Below 3.84 (χ²₁ at 95 %) a time constant is inside its
/// interval.
pub fn deviance(fit: &Fit, best: &Fit) -> f64 {
    let inflate = best.n as f64 / best.n_effective().max(1.0);
    let sigma2 = best.sigma * best.sigma;
    if sigma2 <= 0.0 {
        return 0.0;
    }
    (fit.rss - best.rss) / (sigma2 * inflate)
}

/// Lags (rows) of [`newey_west`]: 12 rows of 80 ms, about a second, the wind's and the pilot's
/// time scale.
pub const HAC_LAGS: usize = 12;

/// The fit with its covariance replaced by Newey and West's (heteroscedasticity- and
/// autocorrelation-consistent, Bartlett weights over `lags` rows), at least the AR(1)-inflated
/// one. The AR(1) inflation of [`crate::stats`] reads the residuals' lag-one correlation, which
/// white measurement noise (a differenced gyro, vibrating accelerometers) dominates while a slow
/// disturbance (a gust's torque) biases the intercept-like terms: on synthetic yaw flights the
/// hover pedal's interval missed the truth by 0.3 µs in two of four flights with it, and held it
/// with this one.
pub fn newey_west(
    fit: &Fit,
    x: &nalgebra::DMatrix<f64>,
    y: &nalgebra::DVector<f64>,
    lags: usize,
) -> Fit {
    let (n, p) = x.shape();
    let e = y - x * &fit.theta;
    let Some(inv) = (x.transpose() * x).try_inverse() else {
        return fit.clone();
    };
    let mut s = nalgebra::DMatrix::<f64>::zeros(p, p);
    for lag in 0..=lags.min(n.saturating_sub(1)) {
        let w = if lag == 0 {
            1.0
        } else {
            1.0 - lag as f64 / (lags as f64 + 1.0)
        };
        let mut g = nalgebra::DMatrix::<f64>::zeros(p, p);
        for t in lag..n {
            let a = x.row(t).transpose() * e[t];
            let b = x.row(t - lag) * e[t - lag];
            g += a * b;
        }
        if lag == 0 {
            s += g;
        } else {
            s += (&g + g.transpose()) * w;
        }
    }
    let scale = n as f64 / (n - p).max(1) as f64;
    let hac = &inv * s * &inv * scale;
    let mut out = fit.clone();
    for i in 0..p {
        for j in 0..p {
            out.covariance[(i, j)] = hac[(i, j)];
        }
        if hac[(i, i)] < fit.covariance[(i, i)] {
            // Keep the larger variance, and the correlations of the HAC one.
            let r = (fit.covariance[(i, i)] / hac[(i, i)].max(1e-300)).sqrt();
            for j in 0..p {
                out.covariance[(i, j)] *= r;
                out.covariance[(j, i)] *= r;
            }
        }
    }
    out
}

/// χ²₁ at 95 %.
pub const CHI2_1_95: f64 = 3.84;

/// A function of a fit's parameters and its 1σ by the delta method (numerical gradient).
pub fn delta_method(fit: &Fit, f: impl Fn(&[f64]) -> f64) -> (f64, f64) {
    let theta: Vec<f64> = fit.theta.iter().copied().collect();
    let value = f(&theta);
    let p = theta.len();
    let mut grad = vec![0.0; p];
    for (j, g) in grad.iter_mut().enumerate() {
        let h = 1e-6 * theta[j].abs().max(fit.sd(j)).max(1e-12);
        let mut up = theta.clone();
        let mut down = theta.clone();
        up[j] += h;
        down[j] -= h;
        *g = (f(&up) - f(&down)) / (2.0 * h);
    }
    let mut var = 0.0;
    for i in 0..p {
        for j in 0..p {
            var += grad[i] * grad[j] * fit.covariance[(i, j)];
        }
    }
    (value, var.max(0.0).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lag_follows_a_step_and_a_ramp_exactly() {
        let t: Vec<f64> = (0..400).map(|k| k as f64 / 75.0).collect();
        // A step at the first sample after 0 (from rest at 0): τ = 0.1 s, e^{−t/τ} (the FOH sees a ramp over the
        // first interval, so compare after a few τ with the step's start at the interval's middle).
        let u: Vec<f64> = t.iter().map(|&x| if x > 0.0 { 1.0 } else { 0.0 }).collect();
        let y = lag(&u, &t, 0.1);
        let k = 75; // 1 s
        let dt = 1.0 / 75.0;
        let expected = 1.0 - (-(t[k] - dt / 2.0) / 0.1f64).exp();
        assert!((y[k] - expected).abs() < 1e-3, "{} vs {expected}", y[k]);
        // A ramp u = t: y = t − τ(1 − e^{−t/τ}), exact with the first-order hold.
        let u: Vec<f64> = t.clone();
        let y = lag(&u, &t, 0.05);
        for k in [10, 100, 399] {
            let e = t[k] - 0.05 * (1.0 - (-t[k] / 0.05f64).exp());
            assert!((y[k] - e).abs() < 1e-12, "{k}: {} vs {e}", y[k]);
        }
        // A NaN restarts it.
        let mut u = vec![1.0; 10];
        u[4] = f64::NAN;
        let y = lag(&u, &t[..10], 0.1);
        assert!(y[4].is_nan() && y[5] == 1.0 && y[6] == 1.0);
    }
}
