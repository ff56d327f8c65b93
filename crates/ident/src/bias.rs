//! The IMU's biases on the skids: what the frames with weight on the gear say, with intervals.
//!
//! On the skids the helicopter does not move (the rotor may turn: its vibration averages out over
//! the frames), so the gyros read their biases (plus the earth's rotation, ≤ 7.3·10⁻⁵ rad/s, far
//! below the resolution here) and the accelerometers read −Rᵀg plus their biases. Of the latter only
//! the **z** bias is observable: f_z + g cos φ cos θ, where a tilt error changes cos φ cos θ only
//! to second order. An x or y bias is exactly what a tilt of b/g looks like, and the roll and pitch
//! on the skids come from the same accelerometers (the ground is not known to be level), so they
//! are refused: a bench calibration on a known level surface, or a fit in flight with the GPS's
//! accelerations, separates them.
//!
//! Each bias is a mean over the frames on the skids, 0.5 s away from a take-off or touchdown (the
//! gear still carries part of the weight, and the airframe rocks), its 95 % interval 1.96 σ/√n_eff
//! with n_eff from the frames' lag-one autocorrelation (`stats`).

use crate::{Estimate, Refusal, Sample};

/// Frames on the skids the biases need (2 s at 75 Hz).
pub const MIN_FRAMES: usize = 150;
/// Time around a take-off or a touchdown left out, s.
pub const CONTACT_MARGIN_S: f64 = 0.5;

/// The biases measured on the skids.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundBiases {
    /// Gyro biases x, y, z, rad/s.
    pub gyro_radps: [Estimate; 3],
    /// The accelerometer's z bias, m/s².
    pub accel_z_mps2: Estimate,
    /// Why the accelerometer's x and y biases are not identified.
    pub accel_xy: Refusal,
    /// Frames used.
    pub frames: usize,
}

fn mean_interval(x: &[f64]) -> Estimate {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    let rho = crate::stats::lag_one(x).clamp(0.0, 0.99);
    let n_eff = n * (1.0 - rho) / (1.0 + rho);
    Estimate::symmetric(mean, 1.96 * (var / n_eff.max(1.0)).sqrt())
}

/// The biases from the frames on the skids.
pub fn fit(samples: &[Sample], g_mps2: f64) -> Result<GroundBiases, Refusal> {
    let ground_t: Vec<f64> = samples
        .iter()
        .filter(|s| !s.on_ground)
        .map(|s| s.t_s)
        .collect();
    let near_flight = |t: f64| {
        let k = ground_t.partition_point(|&x| x < t);
        let before = k.checked_sub(1).map(|i| t - ground_t[i]);
        let after = ground_t.get(k).map(|&x| x - t);
        before.is_some_and(|d| d < CONTACT_MARGIN_S) || after.is_some_and(|d| d < CONTACT_MARGIN_S)
    };
    let on: Vec<&Sample> = samples
        .iter()
        .filter(|s| {
            s.on_ground
                && !near_flight(s.t_s)
                && s.rates_b_radps.iter().all(|v| v.is_finite())
                && s.specific_force_b_mps2.iter().all(|v| v.is_finite())
        })
        .collect();
    if on.len() < MIN_FRAMES {
        return Err(Refusal {
            keys: vec!["gyro bias", "accelerometer z bias"],
            why: format!(
                "{} frames on the skids away from a take-off or touchdown; the biases need {MIN_FRAMES} (2 s powered on the ground before the flight)",
                on.len()
            ),
        });
    }
    let gyro_radps = core::array::from_fn(|k| {
        mean_interval(&on.iter().map(|s| s.rates_b_radps[k]).collect::<Vec<_>>())
    });
    let accel_z_mps2 = mean_interval(
        &on.iter()
            .map(|s| {
                s.specific_force_b_mps2.z
                    + g_mps2 * s.roll_pitch_rad.0.cos() * s.roll_pitch_rad.1.cos()
            })
            .collect::<Vec<_>>(),
    );
    Ok(GroundBiases {
        gyro_radps,
        accel_z_mps2,
        accel_xy: Refusal {
            keys: vec!["accelerometer x bias", "accelerometer y bias"],
            why: "on the skids an accelerometer x or y bias b reads as a tilt of b/g, and the tilt there is the accelerometers' own: they need a known level surface (a bench calibration) or a fit in flight against the GPS's accelerations".into(),
        },
        frames: on.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn sample(
        t: f64,
        on_ground: bool,
        tilt: (f64, f64),
        f: Vector3<f64>,
        w: Vector3<f64>,
    ) -> Sample {
        Sample {
            t_s: t,
            on_ground,
            height_m: 0.0,
            height_sd_m: 0.1,
            roll_pitch_rad: tilt,
            specific_force_b_mps2: f,
            rates_b_radps: w,
            velocity_b_mps: Vector3::zeros(),
            servo_us: [1500.0; 5],
            mag_b_t: None,
        }
    }

    /// Ten seeds of biases on a tilted skid with vibration: the truths inside the intervals (at
    /// most one of the 40 out), and a flight between the ground spells left out.
    #[test]
    fn the_biases_on_the_skids_are_found_within_their_intervals() {
        let g = 9.81;
        let (mut inside, mut total) = (0, 0);
        for seed in 0..10u64 {
            let mut r = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
            let mut u = || {
                r ^= r << 13;
                r ^= r >> 7;
                r ^= r << 17;
                (r >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            };
            let bg = Vector3::new(0.01 * u(), 0.01 * u(), 0.01 * u());
            let ba = 0.1 * u();
            let tilt = (0.05 * u(), 0.05 * u());
            let down = nalgebra::UnitQuaternion::from_euler_angles(tilt.0, tilt.1, 0.0).inverse()
                * Vector3::new(0.0, 0.0, -g);
            let s: Vec<Sample> = (0..3000)
                .map(|k| {
                    let t = k as f64 / 75.0;
                    let on = !(10.0..30.0).contains(&t);
                    let vib = (t * 25.0 * core::f64::consts::TAU).sin();
                    let f = if on {
                        down + Vector3::new(0.0, 0.0, ba)
                            + Vector3::new(u(), u(), u()) * 0.07
                            + Vector3::repeat(0.5 * vib)
                    } else {
                        Vector3::new(3.0, 0.0, -12.0)
                    };
                    let w = if on {
                        bg + Vector3::new(u(), u(), u()) * 0.02
                    } else {
                        Vector3::repeat(1.0)
                    };
                    sample(t, on, tilt, f, w)
                })
                .collect();
            let b = fit(&s, g).expect("on the skids");
            for k in 0..3 {
                inside += usize::from(b.gyro_radps[k].contains(bg[k]));
                total += 1;
                assert!(b.gyro_radps[k].hi - b.gyro_radps[k].lo < 0.002);
            }
            inside += usize::from(b.accel_z_mps2.contains(ba));
            total += 1;
            assert!(
                b.accel_z_mps2.hi - b.accel_z_mps2.lo < 0.05,
                "{:?}",
                b.accel_z_mps2
            );
        }
        assert!(inside + 1 >= total, "{inside} of {total}");
    }

    #[test]
    fn no_time_on_the_skids_is_refused() {
        let s: Vec<Sample> = (0..1000)
            .map(|k| {
                sample(
                    k as f64 / 75.0,
                    false,
                    (0.0, 0.0),
                    Vector3::zeros(),
                    Vector3::zeros(),
                )
            })
            .collect();
        assert!(fit(&s, 9.81)
            .expect_err("airborne")
            .why
            .contains("on the skids"));
    }
}
