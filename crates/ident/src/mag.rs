//! The magnetometer's hard iron from the flight's rotations (what ArduPilot's MagFit does offline).
//!
//! Whatever the attitude, the earth's field has one magnitude, so the calibrated samples m lie on
//! a sphere about the residual hard-iron offset b: |m − b|² = R². Expanded, |m|² = 2 b·m + (R² −
//! |b|²) is linear in (b, R² − |b|²): least squares on the rows (2mₓ, 2m_y, 2m_z, 1) against |m|²
//! gives b, its interval from the residuals (inflated for their correlation, `stats`). The samples
//! are those the base configuration already calibrated, so b is what the base's calibration
//! leaves; the patch adds it back in raw sensor axes.
//!
//! Excitation: a sphere needs points on it in every direction. A flight that only turns about the
//! vertical puts them on a circle, which fixes b in that plane only; so the samples' spread about
//! their mean must be at least [`MIN_SPREAD`] of the field on its narrowest axis, or the fit is
//! refused.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use crate::stats::least_squares;
use crate::{Estimate, Refusal, Sample};

/// The samples' 1σ spread about their mean on their narrowest axis, as a fraction of the field's
/// magnitude, below which the rotations do not determine the sphere.
pub const MIN_SPREAD: f64 = 0.15;
/// Samples the fit needs.
pub const MIN_SAMPLES: usize = 200;

/// The residual hard iron, µT, body axes (what the base's calibration leaves).
#[derive(Debug, Clone, PartialEq)]
pub struct HardIronFit {
    /// x, y, z, µT.
    pub residual_ut: [Estimate; 3],
    /// The field's magnitude on the sphere, µT.
    pub field_ut: f64,
    /// Samples used.
    pub samples: usize,
    /// Residual 1σ of |m|², µT².
    pub residual_sd_ut2: f64,
}

/// Fits the sphere.
pub fn fit_hard_iron(samples: &[Sample]) -> Result<HardIronFit, Refusal> {
    let refusal = |why: String| Refusal {
        keys: vec!["magnetometer.hard_iron_ut"],
        why,
    };
    let m: Vec<Vector3<f64>> = samples
        .iter()
        .filter_map(|s| s.mag_b_t)
        .filter(|v| v.iter().all(|x| x.is_finite()))
        .map(|v| v * 1e6)
        .collect();
    if m.len() < MIN_SAMPLES {
        return Err(refusal(format!(
            "{} magnetometer samples; the hard iron needs {MIN_SAMPLES}",
            m.len()
        )));
    }
    let n = m.len() as f64;
    let mean = m.iter().sum::<Vector3<f64>>() / n;
    let scatter = m
        .iter()
        .map(|v| (v - mean) * (v - mean).transpose())
        .sum::<Matrix3<f64>>()
        / n;
    let narrowest = scatter.symmetric_eigenvalues().min().max(0.0).sqrt();
    let field = m.iter().map(|v| v.norm()).sum::<f64>() / n;
    if narrowest < MIN_SPREAD * field {
        return Err(refusal(format!(
            "the flight's rotations spread the field by {narrowest:.1} µT (1σ) on its narrowest axis, against {:.1} µT needed ({MIN_SPREAD} of the {field:.1} µT field): the hard iron needs rotations about at least two axes (turns, and rolls or pitches of some tens of degrees, or a calibration on the ground by hand)",
            MIN_SPREAD * field
        )));
    }
    let x = DMatrix::from_fn(m.len(), 4, |i, j| if j < 3 { 2.0 * m[i][j] } else { 1.0 });
    let y = DVector::from_fn(m.len(), |i, _| m[i].norm_squared());
    let f = least_squares(&x, &y)
        .ok_or_else(|| refusal("the samples do not determine the sphere".into()))?;
    let b = Vector3::new(f.theta[0], f.theta[1], f.theta[2]);
    let radius2 = f.theta[3] + b.norm_squared();
    Ok(HardIronFit {
        residual_ut: core::array::from_fn(|k| Estimate::symmetric(b[k], 1.96 * f.sd(k))),
        field_ut: radius2.max(0.0).sqrt(),
        samples: m.len(),
        residual_sd_ut2: f.sigma,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(
        rotations: impl Fn(f64) -> nalgebra::Rotation3<f64>,
        b_ut: Vector3<f64>,
        seed: u64,
    ) -> Vec<Sample> {
        let field = Vector3::new(20.0, 1.0, 42.0);
        let mut seed = (0x9E37_79B9_7F4A_7C15u64 ^ seed.wrapping_mul(0xBF58_476D_1CE4_E5B9)) | 1;
        let mut noise = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.17
        };
        (0..3000)
            .map(|k| {
                let t = k as f64 / 75.0;
                let m =
                    rotations(t).inverse() * field + b_ut + Vector3::new(noise(), noise(), noise());
                Sample {
                    t_s: t,
                    on_ground: false,
                    height_m: 2.0,
                    height_sd_m: 0.1,
                    roll_pitch_rad: (0.0, 0.0),
                    specific_force_b_mps2: Vector3::new(0.0, 0.0, -9.81),
                    rates_b_radps: Vector3::zeros(),
                    velocity_b_mps: Vector3::zeros(),
                    servo_us: [1500.0; 5],
                    mag_b_t: Some(m * 1e-6),
                }
            })
            .collect()
    }

    /// Over 40 flights (noise seeds), the 95 % intervals hold the true offset in about 95 % of the
    /// 120 components, and every estimate is within 0.05 µT.
    #[test]
    fn rotations_about_every_axis_give_the_hard_iron_within_its_interval() {
        let b = Vector3::new(1.0, -0.5, 0.3);
        let (mut inside, mut total) = (0, 0);
        for seed in 0..40 {
            let s = samples(
                |t| {
                    nalgebra::Rotation3::from_euler_angles(
                        0.8 * (0.7 * t).sin(),
                        0.6 * (0.45 * t).cos(),
                        0.5 * t,
                    )
                },
                b,
                seed,
            );
            let f = fit_hard_iron(&s).expect("excited");
            for k in 0..3 {
                let e = &f.residual_ut[k];
                inside += usize::from(e.contains(b[k]));
                total += 1;
                assert!((e.value - b[k]).abs() < 0.05, "seed {seed} axis {k}: {e:?}");
                assert!(e.hi - e.lo < 0.1, "{e:?}");
            }
            assert!((f.field_ut - Vector3::new(20.0f64, 1.0, 42.0).norm()).abs() < 0.2);
        }
        let coverage = inside as f64 / total as f64;
        assert!((0.85..=1.0).contains(&coverage), "coverage {coverage}");
    }

    #[test]
    fn turns_about_the_vertical_alone_are_refused() {
        let s = samples(
            |t| nalgebra::Rotation3::from_euler_angles(0.0, 0.0, 0.5 * t),
            Vector3::new(1.0, 0.0, 0.0),
            1,
        );
        let r = fit_hard_iron(&s).expect_err("a circle, not a sphere");
        assert!(r.why.contains("rotations about at least two axes"), "{r}");
    }
}
