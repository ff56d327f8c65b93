//! What the model still misses: the unknown forces' and torques' mean over the flight.
//!
//! The helicopter model with the base parameters, run on the kinematic estimate's states and the
//! servo widths the pilot flew, predicts the specific force and the angular acceleration every
//! frame (the caller evaluates the model; `nav-daemon identify` does). The measured specific force
//! is the accelerometers'; the measured angular acceleration the gyro rates differentiated over
//! [`WINDOW_FRAMES`]-frame windows (the vibration and the gyro noise would swamp a frame-to-frame
//! difference). Per body axis, measured − predicted over the flight has a mean (what the unknown
//! force/torque states of the filter would have to carry on average: a drag, a trim offset or an
//! inertia the base file has wrong) and a spread (what varies: gusts, the rotor's unmodelled
//! dynamics). The mean's 95 % interval is 1.96 σ/√n_eff over the windows (`stats`' inflation).
//!
//! This is a diagnosis for the report, not a parameter: it says which axis the model fails on and
//! by how much, in the filter's units (m/s², rad/s²; times the mass or inertia, N and N·m).

use nalgebra::Vector3;

use crate::Estimate;

/// Frames per window (0.107 s at 75 Hz), as the vertical fit's.
pub const WINDOW_FRAMES: usize = 8;
/// Windows the residual needs (5 s).
pub const MIN_WINDOWS: usize = 50;

/// One frame: measured and predicted, body axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Time, s.
    pub t_s: f64,
    /// Specific force measured, m/s².
    pub f_measured_mps2: Vector3<f64>,
    /// Specific force the model predicts, m/s².
    pub f_predicted_mps2: Vector3<f64>,
    /// Rates measured, rad/s.
    pub rates_radps: Vector3<f64>,
    /// Angular acceleration the model predicts, rad/s².
    pub rate_dot_predicted_radps2: Vector3<f64>,
}

/// Per axis: the mean of measured − predicted with its interval, and the spread.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Mean over the flight.
    pub mean: Estimate,
    /// 1σ over the windows.
    pub sd: f64,
}

/// The residuals.
#[derive(Debug, Clone, PartialEq)]
pub struct Residuals {
    /// Specific force, body x, y, z, m/s².
    pub force_mps2: [Axis; 3],
    /// Angular acceleration, body x, y, z, rad/s².
    pub torque_radps2: [Axis; 3],
    /// Windows used.
    pub windows: usize,
}

fn axis(x: &[f64]) -> Axis {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    let rho = crate::stats::lag_one(x).clamp(0.0, 0.99);
    let n_eff = n * (1.0 - rho) / (1.0 + rho);
    Axis {
        mean: Estimate::symmetric(mean, 1.96 * (var / n_eff.max(1.0)).sqrt()),
        sd: var.sqrt(),
    }
}

/// The residuals over consecutive frames (a gap over 50 ms restarts a window); `None` with fewer
/// than [`MIN_WINDOWS`] windows.
pub fn fit(frames: &[Frame]) -> Option<Residuals> {
    let mut df: Vec<[f64; 3]> = Vec::new();
    let mut dt: Vec<[f64; 3]> = Vec::new();
    let mut k = 0;
    while k + WINDOW_FRAMES <= frames.len() {
        let w = &frames[k..k + WINDOW_FRAMES];
        let ok = w
            .windows(2)
            .all(|p| p[1].t_s > p[0].t_s && p[1].t_s - p[0].t_s < 0.05)
            && w.iter().all(|f| {
                f.f_measured_mps2
                    .iter()
                    .chain(f.f_predicted_mps2.iter())
                    .chain(f.rates_radps.iter())
                    .chain(f.rate_dot_predicted_radps2.iter())
                    .all(|v| v.is_finite())
            });
        if !ok {
            k += 1;
            continue;
        }
        let n = WINDOW_FRAMES as f64;
        let mean = |g: &dyn Fn(&Frame) -> Vector3<f64>| w.iter().map(g).sum::<Vector3<f64>>() / n;
        let f = mean(&|f| f.f_measured_mps2 - f.f_predicted_mps2);
        // The rate's slope over the window (least squares) against the model's mean.
        let t0 = w.iter().map(|f| f.t_s).sum::<f64>() / n;
        let r0 = mean(&|f| f.rates_radps);
        let stt: f64 = w.iter().map(|f| (f.t_s - t0).powi(2)).sum();
        let slope = w
            .iter()
            .map(|f| (f.rates_radps - r0) * (f.t_s - t0))
            .sum::<Vector3<f64>>()
            / stt;
        let tq = slope - mean(&|f| f.rate_dot_predicted_radps2);
        df.push(f.into());
        dt.push(tq.into());
        k += WINDOW_FRAMES;
    }
    if df.len() < MIN_WINDOWS {
        return None;
    }
    let col = |v: &[[f64; 3]], i: usize| v.iter().map(|x| x[i]).collect::<Vec<_>>();
    Some(Residuals {
        force_mps2: core::array::from_fn(|i| axis(&col(&df, i))),
        torque_radps2: core::array::from_fn(|i| axis(&col(&dt, i))),
        windows: df.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A model that misses a drag of 0.3 m/s² on x and an angular acceleration of 0.2 rad/s² on z:
    /// the means hold them (five seeds), the other axes hold 0.
    #[test]
    fn a_missed_force_and_torque_show_in_the_means() {
        let mut inside = 0;
        for seed in 1..=5u64 {
            let mut r = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
            let mut u = || {
                r ^= r << 13;
                r ^= r >> 7;
                r ^= r << 17;
                (r >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            };
            let mut rate = Vector3::zeros();
            let frames: Vec<Frame> = (0..3000)
                .map(|k| {
                    let t = k as f64 / 75.0;
                    let model_dot = Vector3::new((0.3 * t).sin(), (0.2 * t).cos(), 0.0);
                    let true_dot = model_dot
                        + Vector3::new(
                            0.0,
                            0.0,
                            0.2 * if (t % 4.0) < 2.0 { 1.0 } else { -1.0 } + 0.2,
                        );
                    rate += true_dot / 75.0;
                    let f_pred = Vector3::new(0.5 * (0.1 * t).sin(), 0.0, -9.81);
                    Frame {
                        t_s: t,
                        f_measured_mps2: f_pred
                            + Vector3::new(-0.3, 0.0, 0.0)
                            + Vector3::new(u(), u(), u()) * 0.5,
                        f_predicted_mps2: f_pred,
                        rates_radps: rate + Vector3::new(u(), u(), u()) * 0.01,
                        rate_dot_predicted_radps2: model_dot,
                    }
                })
                .collect();
            let res = fit(&frames).expect("long enough");
            let truth_f = [-0.3, 0.0, 0.0];
            let truth_t = [0.0, 0.0, 0.2];
            for i in 0..3 {
                inside += usize::from(res.force_mps2[i].mean.contains(truth_f[i]));
                inside += usize::from(res.torque_radps2[i].mean.contains(truth_t[i]));
                assert!((res.force_mps2[i].mean.value - truth_f[i]).abs() < 0.05);
                assert!((res.torque_radps2[i].mean.value - truth_t[i]).abs() < 0.1);
            }
        }
        assert!(inside >= 28, "{inside} of 30");
    }

    #[test]
    fn a_short_log_gives_nothing() {
        assert!(fit(&[]).is_none());
    }
}
