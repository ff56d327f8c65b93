//! Least squares with intervals that account for correlated residuals.
//!
//! Equation-error residuals of a flight are not white: wind gusts, the rotor's unmodelled
//! dynamics and the estimator's smoothing make neighbouring windows alike. The textbook covariance
//! σ²(XᵀX)⁻¹ then claims far more certainty than the data hold. So every fit here estimates the
//! residuals' lag-one autocorrelation ρ and inflates the covariance by the ratio of the sample
//! count to the effective one, n/n_eff = (1 + ρ)/(1 − ρ) (an AR(1) residual), before taking the
//! 95 % interval as ±1.96σ.

use nalgebra::{DMatrix, DVector};

/// A linear least-squares solution.
#[derive(Debug, Clone)]
pub struct Fit {
    /// The parameters.
    pub theta: DVector<f64>,
    /// Their covariance, inflated for the residuals' correlation.
    pub covariance: DMatrix<f64>,
    /// Residual sum of squares.
    pub rss: f64,
    /// Residual standard deviation.
    pub sigma: f64,
    /// Rows.
    pub n: usize,
    /// Lag-one autocorrelation of the residuals (in row order).
    pub rho: f64,
}

impl Fit {
    /// The effective number of independent rows, n (1 − ρ)/(1 + ρ).
    pub fn n_effective(&self) -> f64 {
        let rho = self.rho.clamp(0.0, 0.99);
        self.n as f64 * (1.0 - rho) / (1.0 + rho)
    }

    /// 1σ of parameter `k`.
    pub fn sd(&self, k: usize) -> f64 {
        self.covariance[(k, k)].max(0.0).sqrt()
    }
}

/// Solves y ≈ X θ by least squares (SVD); `None` when X is rank-deficient or too short.
pub fn least_squares(x: &DMatrix<f64>, y: &DVector<f64>) -> Option<Fit> {
    let (n, p) = x.shape();
    if n <= p + 2 || y.len() != n {
        return None;
    }
    let xtx = x.transpose() * x;
    let inv = xtx.clone().try_inverse()?;
    // A condition number beyond 1e12 is a rank deficiency in f64.
    let sv = xtx.singular_values();
    let (max, min) = (sv.max(), sv.min());
    if !(min > 0.0 && max / min < 1e12) {
        return None;
    }
    let theta = &inv * (x.transpose() * y);
    let r = y - x * &theta;
    let rss = r.norm_squared();
    let sigma2 = rss / (n - p) as f64;
    let rho = lag_one(r.as_slice());
    let inflate = (1.0 + rho.clamp(0.0, 0.99)) / (1.0 - rho.clamp(0.0, 0.99));
    Some(Fit {
        covariance: inv * (sigma2 * inflate),
        theta,
        rss,
        sigma: sigma2.sqrt(),
        n,
        rho,
    })
}

/// Lag-one autocorrelation of a sequence (0 for fewer than three values or no variance).
pub fn lag_one(r: &[f64]) -> f64 {
    let n = r.len();
    if n < 3 {
        return 0.0;
    }
    let mean = r.iter().sum::<f64>() / n as f64;
    let var: f64 = r.iter().map(|v| (v - mean).powi(2)).sum();
    if var <= 0.0 {
        return 0.0;
    }
    let cov: f64 = (1..n).map(|i| (r[i] - mean) * (r[i - 1] - mean)).sum();
    cov / var
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A known line through white noise: the interval holds the truth about 95 % of the time,
    /// and with AR(1) noise (ρ = 0.8) too, thanks to the inflation (without it: ~55 %).
    #[test]
    fn intervals_are_honest_for_white_and_correlated_residuals() {
        for rho in [0.0f64, 0.8] {
            let mut seed = 7u64;
            let mut normal = || {
                // Box-Muller on a xorshift.
                let mut u = || {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    (seed >> 11) as f64 / (1u64 << 53) as f64
                };
                let (a, b) = (u().max(1e-300), u());
                (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
            };
            let trials = 400;
            let mut inside = 0;
            for _ in 0..trials {
                let n = 200;
                let x = DMatrix::from_fn(
                    n,
                    2,
                    |i, j| if j == 0 { 1.0 } else { (i as f64 * 0.37).sin() },
                );
                let mut e = 0.0;
                let y = DVector::from_fn(n, |i, _| {
                    e = rho * e + (1.0 - rho * rho).sqrt() * normal();
                    3.0 + 2.0 * x[(i, 1)] + 0.5 * e
                });
                let fit = least_squares(&x, &y).expect("full rank");
                if (fit.theta[1] - 2.0).abs() <= 1.96 * fit.sd(1) {
                    inside += 1;
                }
            }
            let coverage = inside as f64 / trials as f64;
            assert!(
                (0.88..=0.995).contains(&coverage),
                "ρ {rho}: coverage {coverage}"
            );
        }
    }

    #[test]
    fn a_rank_deficient_design_is_refused() {
        let x = DMatrix::from_fn(50, 2, |_, _| 1.0);
        let y = DVector::from_element(50, 1.0);
        assert!(least_squares(&x, &y).is_none());
    }
}
