//! Is the filter honest about its errors? The fraction of rows whose true error lies inside the
//! filter's own ±2σ (`report.json`: `coverage`), per state group, from the σ columns of
//! `estimate.csv` (`sigma_*`: NED position, NED velocity, attitude as a rotation about north, east
//! and down).
//!
//! For a consistent filter each component's error is inside ±2σ 95.4 % of the time; much less
//! means the filter believes itself better than it is (it will gate good measurements and trust a
//! stale estimate), much more that it is too timid (it throws information away). Rows count from
//! the estimation window's start and once the heading is known (`heading_known`): before the
//! alignment the heading is by construction unknown and its σ says so, which is not a test.

use serde::Serialize;

use crate::table::Table;
use crate::{wrap_deg, MetricsOptions, ReportError, ESTIMATE_CSV, TRUTH_CSV};

/// Fractions of rows (0–1) with |error| ≤ 2σ, averaged over a group's components; NaN (`null`)
/// without rows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Coverage {
    /// North and east position.
    pub pos_h: f64,
    /// Down position (the altitude).
    pub pos_v: f64,
    /// North and east velocity.
    pub vel_h: f64,
    /// Down velocity.
    pub vel_v: f64,
    /// Tilt: the attitude error about north and east.
    pub tilt: f64,
    /// Heading: the attitude error about down.
    pub heading: f64,
    /// Rows counted.
    pub rows: usize,
}

impl Coverage {
    /// The groups as (name, fraction), in field order.
    pub fn groups(&self) -> [(&'static str, f64); 6] {
        [
            ("pos_h", self.pos_h),
            ("pos_v", self.pos_v),
            ("vel_h", self.vel_h),
            ("vel_v", self.vel_v),
            ("tilt", self.tilt),
            ("heading", self.heading),
        ]
    }
}

/// A rotation (roll, pitch, yaw in degrees, ZYX) as a unit quaternion (w, x, y, z).
fn quaternion(roll_deg: f64, pitch_deg: f64, yaw_deg: f64) -> [f64; 4] {
    let (sr, cr) = (0.5 * roll_deg.to_radians()).sin_cos();
    let (sp, cp) = (0.5 * pitch_deg.to_radians()).sin_cos();
    let (sy, cy) = (0.5 * yaw_deg.to_radians()).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

fn mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// The rotation taking `truth` to `est` (est = exp(δθ/2) ⊗ truth), as a rotation vector in NED,
/// degrees.
pub fn attitude_error_ned_deg(est: [f64; 3], truth: [f64; 3]) -> [f64; 3] {
    let e = quaternion(est[0], est[1], est[2]);
    let t = quaternion(truth[0], truth[1], truth[2]);
    let mut d = mul(e, [t[0], -t[1], -t[2], -t[3]]);
    if d[0] < 0.0 {
        d = d.map(|v| -v);
    }
    let s = (d[1] * d[1] + d[2] * d[2] + d[3] * d[3]).sqrt();
    let angle = 2.0 * s.atan2(d[0]);
    let k = if s > 1e-12 { angle / s } else { 2.0 };
    [d[1], d[2], d[3]].map(|v| (v * k).to_degrees())
}

/// The coverage of the run in `dir` (its `estimate.csv` and `truth.csv`); `None` when the estimate
/// has no σ columns (a peer's).
pub fn coverage(
    dir: &std::path::Path,
    options: &MetricsOptions,
) -> Result<Option<Coverage>, ReportError> {
    let e = Table::read(dir, ESTIMATE_CSV)?;
    let tr = Table::read(dir, TRUTH_CSV)?;
    if e.column("sigma_n_m").is_err() {
        return Ok(None);
    }
    let col = |t: &Table, n: &str| t.column(n);
    let t = col(&tr, "t_true_s")?;
    let known = col(&e, "heading_known")?;
    let est_pos = [col(&e, "x_m")?, col(&e, "y_m")?, col(&e, "z_m")?];
    let tr_pos = [col(&tr, "x_m")?, col(&tr, "y_m")?, col(&tr, "z_m")?];
    let est_vel = [col(&e, "vn_mps")?, col(&e, "ve_mps")?, col(&e, "vd_mps")?];
    let tr_vel = [
        col(&tr, "vn_mps")?,
        col(&tr, "ve_mps")?,
        col(&tr, "vd_mps")?,
    ];
    let est_att = [
        col(&e, "roll_deg")?,
        col(&e, "pitch_deg")?,
        col(&e, "yaw_deg")?,
    ];
    let tr_att = [
        col(&tr, "roll_deg")?,
        col(&tr, "pitch_deg")?,
        col(&tr, "yaw_deg")?,
    ];
    let sp = [
        col(&e, "sigma_n_m")?,
        col(&e, "sigma_e_m")?,
        col(&e, "sigma_d_m")?,
    ];
    let sv = [
        col(&e, "sigma_vn_mps")?,
        col(&e, "sigma_ve_mps")?,
        col(&e, "sigma_vd_mps")?,
    ];
    let sa = [
        col(&e, "sigma_att_n_deg")?,
        col(&e, "sigma_att_e_deg")?,
        col(&e, "sigma_att_d_deg")?,
    ];
    let rows = t.len().min(e.len());
    let t0 = t.first().copied().unwrap_or(0.0);
    let mut inside = [0usize; 9];
    let mut n = 0usize;
    let within = |err: f64, sigma: f64| err.is_finite() && err.abs() <= 2.0 * sigma;
    for i in (0..rows).filter(|&i| t[i] - t0 >= options.estimation_start_s && known[i] == 1.0) {
        n += 1;
        let att = attitude_error_ned_deg(
            [est_att[0][i], est_att[1][i], est_att[2][i]],
            [tr_att[0][i], tr_att[1][i], tr_att[2][i]],
        );
        for k in 0..3 {
            inside[k] += usize::from(within(est_pos[k][i] - tr_pos[k][i], sp[k][i]));
            inside[3 + k] += usize::from(within(est_vel[k][i] - tr_vel[k][i], sv[k][i]));
            inside[6 + k] += usize::from(within(wrap_deg(att[k]), sa[k][i]));
        }
    }
    let frac = |ks: &[usize]| {
        if n == 0 {
            f64::NAN
        } else {
            ks.iter().map(|&k| inside[k] as f64).sum::<f64>() / (ks.len() * n) as f64
        }
    };
    Ok(Some(Coverage {
        pos_h: frac(&[0, 1]),
        pos_v: frac(&[2]),
        vel_h: frac(&[3, 4]),
        vel_v: frac(&[5]),
        tilt: frac(&[6, 7]),
        heading: frac(&[8]),
        rows: n,
    }))
}

/// The heading error once the heading is known: the attitude error's rotation about down.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HeadingError {
    /// RMS, deg (NaN without rows).
    pub rms_deg: f64,
    /// Largest |error|, deg.
    pub max_deg: f64,
    /// Rows counted (from the estimation window's start, with `heading_known`).
    pub rows: usize,
}

/// One row's verdict of the filter on itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthRow {
    /// `t_true_s`.
    pub t_s: f64,
    /// `healthy`.
    pub healthy: bool,
    /// `heading_known`.
    pub heading_known: bool,
    /// The heading error (rotation about down of the attitude error), deg.
    pub heading_error_deg: f64,
}

/// The heading error of the run in `dir` (its `estimate.csv` and `truth.csv`), and the filter's
/// health row by row.
pub fn heading_and_health(
    dir: &std::path::Path,
    options: &MetricsOptions,
) -> Result<(HeadingError, Vec<HealthRow>), ReportError> {
    let e = Table::read(dir, ESTIMATE_CSV)?;
    let tr = Table::read(dir, TRUTH_CSV)?;
    let t = tr.column("t_true_s")?;
    let known = e.column("heading_known")?;
    let healthy = e.column("healthy")?;
    let est = [
        e.column("roll_deg")?,
        e.column("pitch_deg")?,
        e.column("yaw_deg")?,
    ];
    let tru = [
        tr.column("roll_deg")?,
        tr.column("pitch_deg")?,
        tr.column("yaw_deg")?,
    ];
    let rows = t.len().min(e.len());
    let t0 = t.first().copied().unwrap_or(0.0);
    let (mut sum, mut max, mut n) = (0.0, 0.0f64, 0usize);
    let mut health = Vec::with_capacity(rows);
    for i in 0..rows {
        let d = attitude_error_ned_deg(
            [est[0][i], est[1][i], est[2][i]],
            [tru[0][i], tru[1][i], tru[2][i]],
        )[2];
        health.push(HealthRow {
            t_s: t[i],
            healthy: healthy[i] == 1.0,
            heading_known: known[i] == 1.0,
            heading_error_deg: d,
        });
        if t[i] - t0 < options.estimation_start_s || known[i] != 1.0 {
            continue;
        }
        sum += d * d;
        max = max.max(d.abs());
        n += 1;
    }
    let rms_deg = if n == 0 {
        f64::NAN
    } else {
        (sum / n as f64).sqrt()
    };
    Ok((
        HeadingError {
            rms_deg,
            max_deg: max,
            rows: n,
        },
        health,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_attitude_error_is_a_rotation_in_ned() {
        // A pure heading error, whatever the tilt.
        let e = attitude_error_ned_deg([0.0, 0.0, 12.0], [0.0, 0.0, 10.0]);
        assert!(
            (e[2] - 2.0).abs() < 1e-9 && e[0].abs() < 1e-9 && e[1].abs() < 1e-9,
            "{e:?}"
        );
        // Across ±180°.
        let e = attitude_error_ned_deg([0.0, 0.0, -179.0], [0.0, 0.0, 179.0]);
        assert!((e[2] - 2.0).abs() < 1e-9, "{e:?}");
        // A roll error while facing east is a rotation about east... of the body x axis, which
        // points east: about NED east.
        let e = attitude_error_ned_deg([1.0, 0.0, 90.0], [0.0, 0.0, 90.0]);
        assert!((e[1] - 1.0).abs() < 1e-6 && e[0].abs() < 1e-6, "{e:?}");
    }
}
