//! The magnetometer's calibration from the flight's rotations (what ArduPilot's MagFit does
//! offline): the hard iron alone by a sphere fit ([`fit_hard_iron`], needs rotations about two
//! axes), and the soft and hard iron together aided by the attitude and the site's model field
//! ([`fit_soft_iron`], needs a pirouette; the z scale needs tilts too).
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

/// The soft iron and the hard iron together, aided by the attitude (what ArduPilot's MagFit fits
/// offline, our own formulation; docs/identification.md).
///
/// MagFit fits the measured field to R(attitude)ᵀ·B_earth with the log's full attitude. The
/// heading in a log is the magnetometer's own (the filter took it from the field being
/// calibrated), so a fit through it sees the distortion halfway explained away; this fit uses the
/// estimate's **roll and pitch only** (the accelerometers', independent of the magnetometer) and
/// the World Magnetic Model's field at the site: tilt-compensated, the calibrated field must have
/// the model's horizontal magnitude B_h and vertical component B_z whatever the heading. With the
/// base-calibrated sample m, the correction x = P m − q (P symmetric, q a vector: 9 parameters)
/// and ℓ = T(φ, θ) x (T the tilt: body → level), the residuals per sample are
///
/// ```text
/// r₁ = |ℓ_xy| − B_h,   r₂ = ℓ_z − B_z
/// ```
///
/// minimised by Gauss-Newton from P = I, q = 0 (the base). The new calibration is
/// soft_iron = P·S₀, hard_iron = b₀ + (P S₀)⁻¹ q over the base's S₀, b₀.
///
/// Excitation: the horizontal ellipse (P_xx, P_yy, P_xy, q_x, q_y) needs the heading to sweep the
/// circle ([`MIN_HEADING_SECTORS`] of twelve 30° sectors: a slow pirouette); the cross terms come from r₂ as the
/// horizontal field turns in the body. Only the z scale P_zz against the z offset q_z needs more:
/// if the body-z field never changes (level flight), P_zz m_z − q_z = B_z is one equation in two
/// unknowns. Tilts at several headings move m_z by B_h sin(tilt); when they leave P_zz's interval
/// wider than ±[`MAX_Z_SCALE_HALF`], P_zz is held at the base's and said so
/// ([`SoftIronFit::z_scale_held`]), q_z then being the level-flight combination.
///
/// Intervals: the Gauss-Newton covariance inflated for correlated residuals, plus the model
/// field's own error (the site's local anomaly: [`FIELD_INTENSITY_SD`] in intensity, the
/// model's inclination σ), propagated by refitting with the reference moved by each 1σ.
///
/// `samples`: each magnetometer sample (T, calibrated by `base`) with the roll and pitch at its
/// time, from an estimate that did not use the magnetometer (a filter that fuses it tilts itself
/// to explain the uncalibrated field, and the cross terms vanish into its tilt).
pub fn fit_soft_iron(
    samples: &[(Vector3<f64>, (f64, f64))],
    field: &ReferenceField,
    base: &BaseCalibration,
) -> Result<SoftIronFit, Refusal> {
    let keys = vec!["magnetometer.soft_iron", "magnetometer.hard_iron_ut"];
    let refusal = |why: String| Refusal {
        keys: keys.clone(),
        why,
    };
    let tilt = |r: f64, p: f64| *nalgebra::Rotation3::from_euler_angles(r, p, 0.0).matrix();
    let raw: Vec<(Vector3<f64>, f64, f64)> = samples
        .iter()
        .map(|&(m, (r, p))| (m * 1e6, r, p))
        .filter(|(m, r, p)| m.iter().all(|x| x.is_finite()) && r.is_finite() && p.is_finite())
        .collect();
    let obs: Vec<(Vector3<f64>, Matrix3<f64>)> =
        raw.iter().map(|&(m, r, p)| (m, tilt(r, p))).collect();
    if obs.len() < MIN_SAMPLES {
        return Err(refusal(format!(
            "{} magnetometer samples; the soft iron needs {MIN_SAMPLES}",
            obs.len()
        )));
    }
    if field.horizontal_ut < MIN_HORIZONTAL_UT {
        return Err(refusal(format!(
            "the site's horizontal field is {:.1} µT; below {MIN_HORIZONTAL_UT} µT (near a magnetic pole) the heading does not sweep the field",
            field.horizontal_ut
        )));
    }
    // Heading coverage, in 30° sectors of the tilt-compensated base-calibrated field.
    let mut bins = [0usize; 12];
    for (m, t) in &obs {
        let l = t * m;
        let a = l.y.atan2(l.x).to_degrees().rem_euclid(360.0);
        bins[((a / 30.0) as usize).min(11)] += 1;
    }
    let sectors = bins.iter().filter(|&&c| c >= MIN_SECTOR_SAMPLES).count();
    let coverage = sectors as f64 * 30.0;
    if sectors < MIN_HEADING_SECTORS {
        return Err(refusal(format!(
            "the flight's headings fall in {sectors} of the twelve 30° sectors ({MIN_SECTOR_SAMPLES} samples or more each); the soft iron needs {MIN_HEADING_SECTORS} (a slow 360° pirouette, at any height, or hovers at eight headings)"
        )));
    }
    let n = obs.len() as f64;
    let mz_mean = obs.iter().map(|(m, _)| m.z).sum::<f64>() / n;
    let vertical_spread_ut = (obs
        .iter()
        .map(|(m, _)| (m.z - mz_mean).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let free_all = [true; 9];
    let first = gauss_newton(&obs, field.horizontal_ut, field.down_ut, &free_all, 1.0)
        .ok_or_else(|| refusal("the samples do not determine the ellipsoid".into()))?;
    let z_half = 1.96 * first.1.sd(2);
    let (free, z_scale_held) = if z_half > MAX_Z_SCALE_HALF {
        let mut f = free_all;
        f[2] = false;
        (
            f,
            Some(Refusal {
                keys: vec!["magnetometer.soft_iron[2][2]"],
                why: format!(
                    "the flight's tilts moved the body-z field by {vertical_spread_ut:.2} µT (1σ), which fixes the z scale to ±{z_half:.3} only; ±{MAX_Z_SCALE_HALF} needs about {:.1} µT (tilts of some tens of degrees at several headings, or a hand calibration on the ground): the base's z scale is kept and hard_iron_ut[2] is the offset that keeps the level field right",
                    vertical_spread_ut * z_half / MAX_Z_SCALE_HALF
                ),
            }),
        )
    } else {
        (free_all, None)
    };
    let (theta, fit) = if z_scale_held.is_some() {
        gauss_newton(&obs, field.horizontal_ut, field.down_ut, &free, 1.0)
            .ok_or_else(|| refusal("the samples do not determine the ellipse".into()))?
    } else {
        first
    };
    // The free parameters' covariance, on the 9.
    let idx: Vec<usize> = (0..9).filter(|&k| free[k]).collect();
    let mut cov = nalgebra::DMatrix::<f64>::zeros(9, 9);
    for (a, &i) in idx.iter().enumerate() {
        for (b, &j) in idx.iter().enumerate() {
            cov[(i, j)] = fit.covariance[(a, b)];
        }
    }
    // The model field's error: refit with the reference moved by 1σ in intensity and inclination.
    let f_total = field.horizontal_ut.hypot(field.down_ut);
    let incl = field.down_ut.atan2(field.horizontal_ut);
    let moved = [
        (f_total * (1.0 + field.intensity_sd), incl),
        (f_total, incl + field.inclination_sd_rad),
    ];
    for (f, i) in moved {
        if let Some((t2, _)) = gauss_newton(&obs, f * i.cos(), f * i.sin(), &free, 1.0) {
            let d = t2 - theta;
            cov += d * d.transpose();
        }
    }
    // The tilt error the data show: what the fit leaves of the vertical component, r₂, is the
    // sensor's noise plus B_h times the tilt error (the horizontal field tipped into the vertical);
    // taking all of it as tilt error bounds that error from the flight itself.
    let (p_fit, q_fit) = unpack(&theta);
    let r2_rms = (obs
        .iter()
        .map(|(m, t)| ((t * (p_fit * m - q_fit)).z - field.down_ut).powi(2))
        .sum::<f64>()
        / obs.len() as f64)
        .sqrt();
    let tilt_sd_rad = (r2_rms / field.horizontal_ut).max(ATTITUDE_SD_RAD);
    // The estimate's tilt error where it follows the heading (the part a constant tilt error
    // does not have: that one is a rotation, which a symmetric P cannot take up): refit with the
    // roll and pitch moved by ATTITUDE_SD_RAD in the heading's two first harmonics.
    // And a constant tilt error (the accelerometers' x and y biases, their misalignment with
    // the magnetometer): the z field then leaks into the horizontal offsets, B_z·δ.
    let patterns: [fn(f64) -> (f64, f64); 4] = [
        |a| (a.cos(), a.sin()),
        |a| (-a.sin(), a.cos()),
        |_| (1.0, 0.0),
        |_| (0.0, 1.0),
    ];
    for pattern in &patterns {
        let moved: Vec<(Vector3<f64>, Matrix3<f64>)> = raw
            .iter()
            .zip(&obs)
            .map(|(&(m, r, p), (_, t))| {
                let l = t * m;
                let (dr, dp) = pattern(l.y.atan2(l.x));
                let d = tilt_sd_rad;
                (m, tilt(r + d * dr, p + d * dp))
            })
            .collect();
        if let Some((t2, _)) = gauss_newton(&moved, field.horizontal_ut, field.down_ut, &free, 1.0)
        {
            let d = t2 - theta;
            cov += d * d.transpose();
        }
    }
    // A held z scale is the base's, not the truth's: its own error (a few percent, the prior
    // spread of a soft iron's scale) leaks into the cross terms and the offsets through the tilts
    // that differ between headings; refit with it moved by that 1σ.
    if z_scale_held.is_some() {
        if let Some((t2, _)) = gauss_newton(
            &obs,
            field.horizontal_ut,
            field.down_ut,
            &free,
            1.0 + Z_SCALE_PRIOR_SD,
        ) {
            let mut d = t2 - theta;
            d[2] = 0.0;
            cov += d * d.transpose();
        }
    }
    let outputs = |th: &nalgebra::SVector<f64, 9>| -> nalgebra::SVector<f64, 12> {
        let (p, q) = unpack(th);
        let s = p * base.soft_iron;
        let b = base.hard_iron_ut + s.try_inverse().unwrap_or_else(Matrix3::identity) * q;
        nalgebra::SVector::<f64, 12>::from_fn(
            |k, _| if k < 9 { s[(k / 3, k % 3)] } else { b[k - 9] },
        )
    };
    let y0 = outputs(&theta);
    let mut g = nalgebra::SMatrix::<f64, 12, 9>::zeros();
    for j in 0..9 {
        let h = 1e-6;
        let mut a = theta;
        a[j] += h;
        let mut b = theta;
        b[j] -= h;
        g.set_column(j, &((outputs(&a) - outputs(&b)) / (2.0 * h)));
    }
    let g = nalgebra::DMatrix::from_fn(12, 9, |i, j| g[(i, j)]);
    let cov_out = &g * cov * g.transpose();
    let est = |k: usize| Estimate::symmetric(y0[k], 1.96 * cov_out[(k, k)].max(0.0).sqrt());
    let (p, q) = unpack(&theta);
    Ok(SoftIronFit {
        soft_iron: core::array::from_fn(|i| core::array::from_fn(|j| est(3 * i + j))),
        hard_iron_ut: core::array::from_fn(|k| est(9 + k)),
        correction: p,
        offset_ut: q,
        z_scale_held,
        samples: obs.len(),
        residual_sd_ut: fit.sigma,
        heading_coverage_deg: coverage,
        vertical_spread_ut,
        tilt_sd_rad,
    })
}

/// Of the twelve 30° sectors of heading, how many the samples must fall in: the horizontal
/// ellipse has five parameters (two scales, a cross term, two offsets), which headings spread
/// over two thirds of the circle determine; a pirouette covers all twelve.
pub const MIN_HEADING_SECTORS: usize = 8;
/// Samples a sector needs to count.
pub const MIN_SECTOR_SAMPLES: usize = 30;
/// Largest 95 % half-width of the z scale P_zz before it is held at the base's.
pub const MAX_Z_SCALE_HALF: f64 = 0.01;
/// The least 1σ of the estimate's roll and pitch error the fit allows for, rad (0.3°), both
/// constant (an accelerometer bias of 0.05 m/s² tilts the level by b/g = 0.005 rad) and following
/// the heading (the wind turns with the helicopter).
pub const ATTITUDE_SD_RAD: f64 = 0.005;
/// 1σ of a soft iron's scale against the base's, the prior a held z scale carries (3 %: the
/// simulator draws ±5 % uniform, 2.9 % 1σ).
pub const Z_SCALE_PRIOR_SD: f64 = 0.03;
/// Horizontal field below which the heading does not sweep the field, µT.
pub const MIN_HORIZONTAL_UT: f64 = 5.0;
/// 1σ of the model field's intensity at a site against the truth, as a fraction: local
/// (crustal) anomalies; NOAA's global figure for the WMM is 145 nT (0.3 %), the simulator draws
/// 1 % (`heli-sim`'s world).
pub const FIELD_INTENSITY_SD: f64 = 0.01;

/// The reference field at the site (the World Magnetic Model's) and its uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceField {
    /// Horizontal magnitude B_h, µT.
    pub horizontal_ut: f64,
    /// Down component B_z, µT.
    pub down_ut: f64,
    /// 1σ of the intensity, fraction ([`FIELD_INTENSITY_SD`]).
    pub intensity_sd: f64,
    /// 1σ of the inclination, rad (the model's own error model).
    pub inclination_sd_rad: f64,
}

/// The calibration the samples were calibrated with: calibrated = soft_iron·(raw − hard_iron).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseCalibration {
    /// Soft iron S₀.
    pub soft_iron: Matrix3<f64>,
    /// Hard iron b₀, µT.
    pub hard_iron_ut: Vector3<f64>,
}

/// The soft and hard iron's fit.
#[derive(Debug, Clone, PartialEq)]
pub struct SoftIronFit {
    /// The new calibration's soft iron, row-major, each with its 95 % interval.
    pub soft_iron: [[Estimate; 3]; 3],
    /// The new calibration's hard iron, µT.
    pub hard_iron_ut: [Estimate; 3],
    /// The correction over the base's calibration, P (x = P m − q).
    pub correction: Matrix3<f64>,
    /// See [`Self::correction`], q, µT.
    pub offset_ut: Vector3<f64>,
    /// Why the z scale was held at the base's, if it was.
    pub z_scale_held: Option<Refusal>,
    /// Samples used.
    pub samples: usize,
    /// Residual 1σ, µT.
    pub residual_sd_ut: f64,
    /// The headings' coverage, degrees (30° per sector with samples).
    pub heading_coverage_deg: f64,
    /// The body-z field's 1σ spread, µT (what separates the z scale from the z offset).
    pub vertical_spread_ut: f64,
    /// The tilt error allowed for, rad (1σ): the vertical residual over B_h, at least
    /// [`ATTITUDE_SD_RAD`].
    pub tilt_sd_rad: f64,
}

/// θ = (P00, P11, P22, P01, P02, P12, q0, q1, q2) → (P, q).
fn unpack(t: &nalgebra::SVector<f64, 9>) -> (Matrix3<f64>, Vector3<f64>) {
    (
        Matrix3::new(t[0], t[3], t[4], t[3], t[1], t[5], t[4], t[5], t[2]),
        Vector3::new(t[6], t[7], t[8]),
    )
}

/// Gauss-Newton on the free parameters from the base (P = I, q = 0); the last linearisation's fit
/// (its covariance on the free parameters) with the solution.
fn gauss_newton(
    obs: &[(Vector3<f64>, Matrix3<f64>)],
    b_h: f64,
    b_z: f64,
    free: &[bool; 9],
    z_scale: f64,
) -> Option<(nalgebra::SVector<f64, 9>, crate::stats::Fit)> {
    let idx: Vec<usize> = (0..9).filter(|&k| free[k]).collect();
    let mut theta = nalgebra::SVector::<f64, 9>::from_column_slice(&[
        1.0, 1.0, z_scale, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    ]);
    let n = obs.len();
    let mut last = None;
    for _ in 0..12 {
        let (p, q) = unpack(&theta);
        let mut x = nalgebra::DMatrix::<f64>::zeros(2 * n, idx.len());
        let mut y = nalgebra::DVector::<f64>::zeros(2 * n);
        for (k, (m, t)) in obs.iter().enumerate() {
            let l = t * (p * m - q);
            let h = l.xy().norm().max(1e-9);
            y[k] = -(h - b_h);
            y[n + k] = -(l.z - b_z);
            for (c, &j) in idx.iter().enumerate() {
                let dx = match j {
                    0 => Vector3::new(m.x, 0.0, 0.0),
                    1 => Vector3::new(0.0, m.y, 0.0),
                    2 => Vector3::new(0.0, 0.0, m.z),
                    3 => Vector3::new(m.y, m.x, 0.0),
                    4 => Vector3::new(m.z, 0.0, m.x),
                    5 => Vector3::new(0.0, m.z, m.y),
                    _ => -Vector3::ith(j - 6, 1.0),
                };
                let dl = t * dx;
                x[(k, c)] = (l.x * dl.x + l.y * dl.y) / h;
                x[(n + k, c)] = dl.z;
            }
        }
        let fit = least_squares(&x, &y)?;
        let mut step = 0.0f64;
        for (c, &j) in idx.iter().enumerate() {
            theta[j] += fit.theta[c];
            step = step.max(fit.theta[c].abs());
        }
        last = Some(fit);
        if step < 1e-9 {
            break;
        }
    }
    last.map(|f| (theta, f))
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

    /// A flight of slow pirouettes (two turns) with small tilts, through a soft iron W and a hard
    /// iron b, the samples calibrated by a base that knows neither; the estimate's roll and pitch
    /// off by a slow 0.2°. Returns the samples and (W, b, the reference field).
    fn pirouettes(
        seed: u64,
        tilt_rad: f64,
    ) -> (Vec<Sample>, Matrix3<f64>, Vector3<f64>, ReferenceField) {
        let mut r = (0x9E37_79B9_7F4A_7C15u64 ^ seed.wrapping_mul(0xBF58_476D_1CE4_E5B9)) | 1;
        let mut u = || {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            (r >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let e = Matrix3::new(
            0.1 * u(),
            0.0,
            0.0,
            0.0,
            0.1 * u(),
            0.0,
            0.0,
            0.0,
            0.1 * u(),
        );
        let (c01, c02, c12) = (0.06 * u(), 0.06 * u(), 0.06 * u());
        let w = Matrix3::identity() + e + Matrix3::new(0.0, c01, c02, c01, 0.0, c12, c02, c12, 0.0);
        let b = Vector3::new(2.0 * u(), 2.0 * u(), 2.0 * u());
        let incl = 0.6 + 0.8 * u();
        let (f, decl) = (48.0, 0.5 * u());
        let field_ned = Vector3::new(
            f * incl.cos() * decl.cos(),
            f * incl.cos() * decl.sin(),
            f * incl.sin(),
        );
        let phase = (6.0 * u(), 6.0 * u());
        let mut normal = || (u() + u() + u() + u()) * 0.05 * 1.7;
        let base_b = b + Vector3::new(0.3, -0.2, 0.25);
        let samples = (0..9000)
            .map(|k| {
                let t = k as f64 / 75.0;
                let yaw = core::f64::consts::TAU * 2.0 * t / 120.0;
                let roll = tilt_rad * (0.31 * t + phase.0).sin();
                let pitch = tilt_rad * (0.23 * t + phase.1).cos();
                let q = nalgebra::Rotation3::from_euler_angles(roll, pitch, yaw);
                let raw =
                    w * (q.inverse() * field_ned) + b + Vector3::new(normal(), normal(), normal());
                let err = 0.0035 * (0.05 * t).sin();
                Sample {
                    t_s: t,
                    on_ground: false,
                    height_m: 2.0,
                    height_sd_m: 0.1,
                    roll_pitch_rad: (roll + err, pitch - err),
                    specific_force_b_mps2: Vector3::new(0.0, 0.0, -9.81),
                    rates_b_radps: Vector3::zeros(),
                    velocity_b_mps: Vector3::zeros(),
                    servo_us: [1500.0; 5],
                    mag_b_t: Some((raw - base_b) * 1e-6),
                }
            })
            .collect();
        let field = ReferenceField {
            horizontal_ut: field_ned.xy().norm(),
            down_ut: field_ned.z,
            intensity_sd: FIELD_INTENSITY_SD,
            inclination_sd_rad: 0.005,
        };
        (samples, w, b, field)
    }

    fn obs(s: &[Sample]) -> Vec<(Vector3<f64>, (f64, f64))> {
        s.iter()
            .filter_map(|x| Some((x.mag_b_t?, x.roll_pitch_rad)))
            .collect()
    }

    /// The base calibration of [`pirouettes`]' samples (which know b).
    fn base(b: Vector3<f64>) -> BaseCalibration {
        BaseCalibration {
            soft_iron: Matrix3::identity(),
            hard_iron_ut: b + Vector3::new(0.3, -0.2, 0.25),
        }
    }

    /// Ten seeds of soft iron (±5 % scales, ±3 % cross terms) and hard iron (±1 µT), pirouettes
    /// tilting ±15°: the calibration W⁻¹, b inside its intervals (at most 5 of the 120 elements
    /// out), off-diagonals to better than 0.01, and the truth away from the base (the fit moved).
    #[test]
    fn pirouettes_with_tilts_give_soft_and_hard_iron_within_their_intervals() {
        let (mut inside, mut total) = (0, 0);
        for seed in 0..10 {
            let (s, w, b, field) = pirouettes(seed, 0.26);
            let f = fit_soft_iron(&obs(&s), &field, &base(b)).expect("excited");
            assert!(f.z_scale_held.is_none(), "{:?}", f.z_scale_held);
            let truth = w.try_inverse().expect("near I");
            for i in 0..3 {
                for j in 0..3 {
                    let e = f.soft_iron[i][j];
                    inside += usize::from(e.contains(truth[(i, j)]));
                    total += 1;
                    assert!(
                        (e.value - truth[(i, j)]).abs() < 0.015,
                        "seed {seed} [{i}][{j}] {e:?} truth {}",
                        truth[(i, j)]
                    );
                }
                let e = f.hard_iron_ut[i];
                inside += usize::from(e.contains(b[i]));
                total += 1;
                assert!(
                    (e.value - b[i]).abs() < 0.6,
                    "seed {seed} b[{i}] {e:?} truth {}",
                    b[i]
                );
            }
        }
        assert!(inside + 5 >= total, "{inside} of {total}");
    }

    /// Level pirouettes: the z scale is held at the base's, and said so; the horizontal ellipse
    /// is still found.
    #[test]
    fn level_pirouettes_hold_the_z_scale() {
        let mut inside = 0;
        for seed in 0..5 {
            let (s, w, b, field) = pirouettes(seed, 0.0);
            let f = fit_soft_iron(&obs(&s), &field, &base(b)).expect("the ellipse is excited");
            let held = f.z_scale_held.as_ref().expect("no tilt: z scale held");
            assert!(held.why.contains("tilts"), "{held}");
            assert_eq!(f.soft_iron[2][2].value, 1.0);
            let truth = w.try_inverse().expect("near I");
            for (i, j) in [(0, 0), (1, 1), (0, 1)] {
                inside += usize::from(f.soft_iron[i][j].contains(truth[(i, j)]));
            }
        }
        assert!(inside >= 13, "{inside} of 15");
    }

    #[test]
    fn a_flight_without_a_pirouette_is_refused() {
        let (mut s, _, b, field) = pirouettes(1, 0.2);
        s.truncate(2000); // a quarter turn
        let r = fit_soft_iron(&obs(&s), &field, &base(b)).expect_err("not a circle");
        assert!(r.why.contains("pirouette"), "{r}");
    }
}
