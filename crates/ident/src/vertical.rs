//! The vertical channel, paper Eq. (8): the thrust's magnitude against the collective and the
//! height,
//!
//! ```text
//! −f_z − g = Z_col (δ_col − Col_s) + Z_col Col_GE exp(−h / Z_GE)
//! ```
//!
//! with f_z the accelerometers' body-z specific force (−T/m: the rotor's thrust is the only large
//! force along the body's z), δ_col the collective the servo held, h the CG's height above its
//! height on the gear. Two things Eq. (8) leaves out would bias the fit, so the regression carries
//! them: the accelerometer's bias (taken on the skids, where f_z is −g cos φ cos θ, and subtracted)
//! and the fuselage's drag along z, −D_w w (a pilot who climbs against drag moves the collective in
//! phase with the vertical speed, not with the acceleration: without the w column Z_col came out
//! 7 % low). For a fixed Z_GE the equation is linear in θ = (Z_col, −Z_col Col_s, Z_col Col_GE,
//! −D_w) with regressors (δ_col, 1, exp(−h/Z_GE), w): least squares gives θ, and Z_GE is the grid value of
//! least residual (its interval: the grid values whose residual is within the χ²₁ 95 % quantile of
//! the best, the profile likelihood). Z_col's sign is found, not assumed: a negative Z_col is a
//! collective whose width moves the other way from the base configuration's sense.
//!
//! Excitation: Z_col needs the collective to move (a steady hover gives Col_s but cannot separate
//! Z_col from the wind); the ground effect needs time both in it (h below 0.8 m) and out of it
//! (h above 2 m). A flight without them gets a [`Refusal`] for those keys.

use nalgebra::{DMatrix, DVector};

use crate::stats::{least_squares, Fit};
use crate::{Estimate, Refusal, Sample};

/// Frames averaged into one regression row (0.107 s at 75 Hz): the accelerometers' vibration
/// averages out, and rows a frame apart are not counted as independent.
pub const WINDOW_FRAMES: usize = 8;
/// The servo's time constant, s: the collective the rotor sees lags the width commanded (the
/// controller's actuator model, docs/control.md §3).
pub const SERVO_TAU_S: f64 = 0.05;
/// Rows at which the fit starts: 5 s of flight.
pub const MIN_ROWS: usize = 50;
/// The collective's spread below which Z_col is not excited, µs (1σ).
pub const MIN_COLLECTIVE_SD_US: f64 = 10.0;
/// Heights inside and outside the ground effect, m, and the rows each needs (2 s).
pub const IN_GROUND_EFFECT_M: f64 = 0.8;
/// See [`IN_GROUND_EFFECT_M`].
pub const OUT_OF_GROUND_EFFECT_M: f64 = 2.0;
/// See [`IN_GROUND_EFFECT_M`].
pub const MIN_GE_ROWS: usize = 20;
/// Largest roll or pitch of a row, rad: beyond it the thrust is not the body-z force alone.
pub const MAX_TILT_RAD: f64 = 0.35;

/// What the collective's width does to δ_col in the base configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollectiveChannel {
    /// The width of δ_col = 0, µs.
    pub neutral_us: f64,
    /// +1, or −1 for a channel configured reversed.
    pub sense: f64,
    /// Gravity, m/s².
    pub g_mps2: f64,
}

/// The vertical channel's fit.
#[derive(Debug, Clone, PartialEq)]
pub struct VerticalFit {
    /// Z_col, (m/s²)/µs, in the identified sense (positive).
    pub z_col: Estimate,
    /// Col_s, µs offset in the identified sense.
    pub col_s: Estimate,
    /// Col_GE (µs) and Z_GE (m), or why not.
    pub ground_effect: Result<(Estimate, Estimate), Refusal>,
    /// The collective moves the other way from the base configuration's sense.
    pub reversed: bool,
    /// Regression rows used, and how many of them count as independent.
    pub rows: usize,
    /// See [`Self::rows`].
    pub rows_effective: f64,
    /// Residual 1σ, m/s² (what Eq. (8) does not explain: wind, vibration, unmodelled drag).
    pub residual_sd_mps2: f64,
    /// Per row, (height m, what the first stage leaves, m/s²): the ground effect's share of the
    /// vertical acceleration, the points of the paper's Fig. 9.
    pub ground_effect_points: Vec<(f64, f64)>,
    /// Per row, (measured −f_z − g, predicted by the fit), m/s².
    pub measured_predicted: Vec<(f64, f64)>,
}

/// One regression row: means over a window.
#[derive(Debug, Clone, Copy)]
struct Row {
    h_m: f64,
    /// The height's 1σ (the estimate's own).
    h_sd_m: f64,
    /// Which flight between touchdowns the row is from.
    hop: usize,
    delta: f64,
    w_mps: f64,
    y: f64,
}

/// The accelerometer's z bias from the samples on the skids (f_z + g cos φ cos θ there), or 0 with
/// less than a second of them.
pub fn ground_bias_z(samples: &[Sample], g: f64) -> Option<f64> {
    let on: Vec<f64> = samples
        .iter()
        .filter(|s| s.on_ground && s.specific_force_b_mps2.z.is_finite())
        .map(|s| {
            s.specific_force_b_mps2.z + g * s.roll_pitch_rad.0.cos() * s.roll_pitch_rad.1.cos()
        })
        .collect();
    (on.len() >= 75).then(|| on.iter().sum::<f64>() / on.len() as f64)
}

/// The heights, each flight between two touchdowns corrected for the estimate's drift: on the
/// skids the height is 0, so the estimate's reading at the take-off and at the touchdown are its
/// errors there, and the error in between is taken as their linear interpolation (an estimate
/// that drifts by tenths of a metre a minute would otherwise stretch the ground effect's decay).
pub fn heights_from_touchdowns(samples: &[Sample]) -> Vec<f64> {
    let mut h: Vec<f64> = samples.iter().map(|s| s.height_m).collect();
    let mut k = 0;
    while k < samples.len() {
        if samples[k].on_ground {
            k += 1;
            continue;
        }
        let start = k;
        while k < samples.len() && !samples[k].on_ground {
            k += 1;
        }
        let before = start
            .checked_sub(1)
            .map(|i| (samples[i].t_s, samples[i].height_m));
        let after = samples.get(k).map(|s| (s.t_s, s.height_m));
        for (i, hi) in h.iter_mut().enumerate().take(k).skip(start) {
            let t = samples[i].t_s;
            let error = match (before, after) {
                (Some((t0, e0)), Some((t1, e1))) if t1 > t0 => {
                    e0 + (e1 - e0) * (t - t0) / (t1 - t0)
                }
                (Some((_, e0)), _) => e0,
                (None, Some((_, e1))) => e1,
                (None, None) => 0.0,
            };
            *hi -= error;
        }
    }
    h
}

/// Time around a take-off or a touchdown left out, s: the gear still (or already) carries part of
/// the weight while the switches read open, a force Eq. (8) does not have.
pub const GROUND_CONTACT_MARGIN_S: f64 = 0.5;

/// Whether each sample lies within [`GROUND_CONTACT_MARGIN_S`] of a sample on the skids.
fn near_ground_contact(samples: &[Sample]) -> Vec<bool> {
    let ground: Vec<f64> = samples
        .iter()
        .filter(|s| s.on_ground)
        .map(|s| s.t_s)
        .collect();
    samples
        .iter()
        .map(|s| {
            let k = ground.partition_point(|&t| t < s.t_s);
            let before = k.checked_sub(1).map(|i| s.t_s - ground[i]);
            let after = ground.get(k).map(|&t| t - s.t_s);
            before.is_some_and(|d| d < GROUND_CONTACT_MARGIN_S)
                || after.is_some_and(|d| d < GROUND_CONTACT_MARGIN_S)
        })
        .collect()
}

fn rows(samples: &[Sample], ch: &CollectiveChannel) -> Vec<Row> {
    let bias = ground_bias_z(samples, ch.g_mps2).unwrap_or(0.0);
    let heights = heights_from_touchdowns(samples);
    let near = near_ground_contact(samples);
    let mut out = Vec::new();
    let mut lagged: Option<f64> = None;
    let mut last_t: Option<f64> = None;
    let mut acc = (0.0, 0.0, 0.0, 0.0, 0usize);
    let (mut hop, mut was_on_ground, mut sd) = (0usize, true, 0.0);
    for ((s, &height_m), &near) in samples.iter().zip(&heights).zip(&near) {
        if was_on_ground && !s.on_ground {
            hop += 1;
        }
        was_on_ground = s.on_ground;
        let delta_cmd = ch.sense * (s.servo_us[2] - ch.neutral_us);
        let dt = last_t.map_or(0.0, |t| (s.t_s - t).clamp(0.0, 1.0));
        last_t = Some(s.t_s);
        let d = match lagged {
            None => delta_cmd,
            Some(prev) => prev + (delta_cmd - prev) * (1.0 - (-dt / SERVO_TAU_S).exp()),
        };
        lagged = Some(d);
        let usable = !s.on_ground
            && !near
            && height_m > 0.05
            && s.roll_pitch_rad.0.abs() < MAX_TILT_RAD
            && s.roll_pitch_rad.1.abs() < MAX_TILT_RAD
            && s.specific_force_b_mps2.z.is_finite()
            && s.velocity_b_mps.z.is_finite()
            && d.is_finite()
            && height_m.is_finite();
        if !usable || dt > 0.05 {
            acc = (0.0, 0.0, 0.0, 0.0, 0);
            sd = 0.0;
            if !usable {
                if !d.is_finite() {
                    lagged = None;
                }
                continue;
            }
        }
        acc.0 += height_m;
        acc.1 += d;
        acc.2 += -(s.specific_force_b_mps2.z - bias) - ch.g_mps2;
        acc.3 += s.velocity_b_mps.z;
        acc.4 += 1;
        sd += if s.height_sd_m.is_finite() {
            s.height_sd_m
        } else {
            0.0
        };
        if acc.4 == WINDOW_FRAMES {
            let n = WINDOW_FRAMES as f64;
            out.push(Row {
                h_sd_m: sd / n,
                hop,
                h_m: acc.0 / n,
                delta: acc.1 / n,
                y: acc.2 / n,
                w_mps: acc.3 / n,
            });
            acc = (0.0, 0.0, 0.0, 0.0, 0);
            sd = 0.0;
        }
    }
    out
}

/// The first stage's regression: columns δ_col, 1, w against y.
fn design(rows: &[Row]) -> (DMatrix<f64>, DVector<f64>) {
    let x = DMatrix::from_fn(rows.len(), 3, |i, j| match j {
        0 => rows[i].delta,
        1 => 1.0,
        _ => rows[i].w_mps,
    });
    let y = DVector::from_fn(rows.len(), |i, _| rows[i].y);
    (x, y)
}

/// The ratio r = a/b and its 1σ by the delta method, from a's and b's covariance.
fn ratio(fit: &Fit, a: usize, b: usize, scale: f64) -> (f64, f64) {
    let (ta, tb) = (fit.theta[a], fit.theta[b]);
    let r = scale * ta / tb;
    let (ga, gb) = (scale / tb, -scale * ta / (tb * tb));
    let c = &fit.covariance;
    let var = ga * ga * c[(a, a)] + gb * gb * c[(b, b)] + 2.0 * ga * gb * c[(a, b)];
    (r, var.max(0.0).sqrt())
}

/// Z_col and Col_s in the identified sense, 1σ each.
struct Derived {
    z_col: (f64, f64),
    col_s: (f64, f64),
}

fn derive(fit: &Fit, sense: f64) -> Derived {
    let z = (sense * fit.theta[0], fit.sd(0));
    // Col_s = −θ1/Z_col, Col_GE = θ2/Z_col with Z_col = sense·θ0.
    let col_s = ratio(fit, 1, 0, -sense);
    Derived { z_col: z, col_s }
}

const Z95: f64 = 1.96;

/// Heights above which the ground effect is left out of the first stage, m (exp(−2.5/0.5) < 1 %).
pub const FIRST_STAGE_M: f64 = 2.5;
/// Draws of the heights' errors the ground effect's interval is propagated over.
pub const HEIGHT_DRAWS: usize = 200;

/// Fits Eq. (8) to a flight, in two stages. **First**, the rows above [`FIRST_STAGE_M`], where the
/// ground effect is below 1 % of Col_GE: Z_col, Col_s and the drag D_w, free of the height's errors
/// (a joint fit let the low rows' height errors pull Z_col 10 % low). **Second**, what those leave
/// of every row, y − Z_col(δ − Col_s) + D_w w = Z_col Col_GE exp(−h/Z_GE): Col_GE by least squares
/// for each Z_GE of a grid, Z_GE the best. The heights are the estimate's, good to a few tenths
/// of a metre, as much as the decay length: so each interval combines the profile likelihood's
/// (statistical, Z_col at the ends of its interval) with the spread of the fit over
/// [`HEIGHT_DRAWS`] draws of the heights' errors — one offset per flight between touchdowns, from
/// the estimate's own σ there — in quadrature on each side.
pub fn fit(samples: &[Sample], ch: &CollectiveChannel) -> Result<VerticalFit, Refusal> {
    let all_keys = vec![
        "airframe.z_col_mps2_per_us",
        "airframe.col_s_us",
        "airframe.col_ge_us",
        "airframe.z_ge_m",
    ];
    let seconds = |n: usize| n as f64 * WINDOW_FRAMES as f64 / 75.0;
    let rows = rows(samples, ch);
    let high: Vec<Row> = rows
        .iter()
        .copied()
        .filter(|r| r.h_m > FIRST_STAGE_M)
        .collect();
    if high.len() < MIN_ROWS {
        return Err(Refusal {
            keys: all_keys,
            why: format!(
                "{:.1} s of level flight above {FIRST_STAGE_M} m; Z_col and Col_s need at least {:.0} s there (out of the ground effect)",
                seconds(high.len()),
                seconds(MIN_ROWS)
            ),
        });
    }
    let mean = high.iter().map(|r| r.delta).sum::<f64>() / high.len() as f64;
    let sd =
        (high.iter().map(|r| (r.delta - mean).powi(2)).sum::<f64>() / high.len() as f64).sqrt();
    if sd < MIN_COLLECTIVE_SD_US {
        return Err(Refusal {
            keys: all_keys,
            why: format!(
                "the collective moved by {sd:.1} µs (1σ) above {FIRST_STAGE_M} m; Z_col needs {MIN_COLLECTIVE_SD_US} µs or more (climbs, descents, collective doublets)"
            ),
        });
    }
    let (x, y) = design(&high);
    let first = least_squares(&x, &y).ok_or_else(|| Refusal {
        keys: all_keys.clone(),
        why: "the rows above the ground effect do not determine Z_col (a collective that never moved independently of the climb rate)".into(),
    })?;
    let sense = first.theta[0].signum();
    let d = derive(&first, sense);
    if d.z_col.0 - Z95 * d.z_col.1 <= 0.0 {
        return Err(Refusal {
            keys: all_keys,
            why: format!(
                "Z_col's interval reaches 0 ({:.2e} ± {:.2e}): the collective's moves are lost in the residual (wind, vibration); fly collective doublets",
                d.z_col.0,
                Z95 * d.z_col.1
            ),
        });
    }
    let z_col = Estimate::symmetric(d.z_col.0, Z95 * d.z_col.1);
    let col_s = Estimate::symmetric(d.col_s.0, Z95 * d.col_s.1);
    let ground_effect = ground_effect(&rows, &first, z_col);
    let t = &first.theta;
    let stage1 = |r: &Row| t[0] * r.delta + t[1] + t[2] * r.w_mps;
    let ge = |h: f64| match &ground_effect {
        Ok((c, z)) => z_col.value * c.value * (-h / z.value).exp(),
        Err(_) => 0.0,
    };
    let ground_effect_points = rows.iter().map(|r| (r.h_m, r.y - stage1(r))).collect();
    let measured_predicted = rows.iter().map(|r| (r.y, stage1(r) + ge(r.h_m))).collect();
    Ok(VerticalFit {
        ground_effect_points,
        measured_predicted,
        z_col,
        col_s,
        ground_effect,
        reversed: sense < 0.0,
        rows: first.n,
        rows_effective: first.n_effective(),
        residual_sd_mps2: first.sigma,
    })
}

/// The second stage (see [`fit`]).
fn ground_effect(
    rows: &[Row],
    first: &Fit,
    z_col: Estimate,
) -> Result<(Estimate, Estimate), Refusal> {
    let refusal = |why: String| Refusal {
        keys: vec!["airframe.col_ge_us", "airframe.z_ge_m"],
        why,
    };
    let seconds = |n: usize| n as f64 * WINDOW_FRAMES as f64 / 75.0;
    let in_ge = rows.iter().filter(|r| r.h_m < IN_GROUND_EFFECT_M).count();
    let out_ge = rows
        .iter()
        .filter(|r| r.h_m > OUT_OF_GROUND_EFFECT_M)
        .count();
    if in_ge < MIN_GE_ROWS || out_ge < MIN_GE_ROWS {
        return Err(refusal(format!(
            "{:.1} s below {IN_GROUND_EFFECT_M} m and {:.1} s above {OUT_OF_GROUND_EFFECT_M} m; the ground effect needs {:.0} s of each (hovers at several heights)",
            seconds(in_ge),
            seconds(out_ge),
            seconds(MIN_GE_ROWS)
        )));
    }
    // What the first stage leaves: Z_col Col_GE exp(−h/Z_GE) + noise.
    let t = &first.theta;
    let left: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| (r.h_m, r.y - t[0] * r.delta - t[1] - t[2] * r.w_mps))
        .collect();
    let grid: Vec<f64> = (0..=160)
        .map(|k| (0.03f64.ln() + k as f64 / 160.0 * (8.0f64 / 0.03).ln()).exp())
        .collect();
    // One-parameter least squares per Z_GE: amplitude A = Z_col Col_GE, its variance, the RSS.
    let profile = |shifts: &[f64]| -> Vec<(f64, f64, f64, f64)> {
        grid.iter()
            .map(|&z_ge| {
                let e: Vec<f64> = left
                    .iter()
                    .zip(shifts)
                    .map(|((h, _), dh)| (-(h + dh).max(0.0) / z_ge).exp())
                    .collect();
                let see: f64 = e.iter().map(|v| v * v).sum();
                let a = e.iter().zip(&left).map(|(ei, (_, r))| ei * r).sum::<f64>() / see;
                let rss: f64 = e
                    .iter()
                    .zip(&left)
                    .map(|(ei, (_, r))| (r - a * ei).powi(2))
                    .sum();
                (z_ge, a, rss, see)
            })
            .collect()
    };
    let n = left.len();
    let p = profile(&vec![0.0; n]);
    let Some(&(z_ge, a_best, rss_best, _)) = p.iter().min_by(|x, y| x.2.total_cmp(&y.2)) else {
        return Err(refusal("no fit of the ground effect".into()));
    };
    let col_ge = a_best / z_col.value;
    // Statistical: the profile likelihood, the variance inflated for the residuals' correlation.
    let sigma2 = rss_best / (n - 2) as f64;
    let inflate = first.n as f64 / first.n_effective();
    let threshold = rss_best + 3.84 * sigma2 * inflate;
    let (mut z_lo, mut z_hi) = (f64::INFINITY, 0.0f64);
    let (mut c_lo, mut c_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &(z, a, rss, see) in &p {
        if rss <= threshold {
            z_lo = z_lo.min(z);
            z_hi = z_hi.max(z);
            let sd_a = (sigma2 * inflate / see).sqrt();
            for zc in [z_col.lo, z_col.hi] {
                c_lo = c_lo.min((a - Z95 * sd_a) / zc);
                c_hi = c_hi.max((a + Z95 * sd_a) / zc);
            }
        }
    }
    if z_lo <= grid[0] || z_hi >= grid[grid.len() - 1] {
        return Err(refusal(format!(
            "the hovers do not bracket the decay length (best Z_GE {z_ge:.2} m, its interval reaching the searched range's end, {:.2}-{:.0} m): hover at 0.3, 0.6 and 1 m as well as higher",
            grid[0],
            grid[grid.len() - 1]
        )));
    }
    // Systematic: the heights' errors, one offset per hop with the estimate's σ there.
    let hops = rows.iter().map(|r| r.hop).max().unwrap_or(0) + 1;
    let mut hop_sd = vec![(0.0, 0usize); hops];
    for r in rows {
        hop_sd[r.hop].0 += r.h_sd_m;
        hop_sd[r.hop].1 += 1;
    }
    let hop_sd: Vec<f64> = hop_sd
        .iter()
        .map(|(s, k)| if *k > 0 { s / *k as f64 } else { 0.0 })
        .collect();
    let mut rng = 0x6e61_7669_6761_7465u64;
    let mut normal = || {
        let mut u = || {
            rng = rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = rng;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let (a, b) = (u().max(1e-300), u());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    };
    let mut draws: Vec<(f64, f64)> = Vec::with_capacity(HEIGHT_DRAWS);
    for _ in 0..HEIGHT_DRAWS {
        let offsets: Vec<f64> = hop_sd.iter().map(|sd| sd * normal()).collect();
        let shifts: Vec<f64> = rows.iter().map(|r| offsets[r.hop]).collect();
        if let Some(&(z, a, _, _)) = profile(&shifts).iter().min_by(|x, y| x.2.total_cmp(&y.2)) {
            draws.push((z, a / z_col.value));
        }
    }
    let quantiles = |mut v: Vec<f64>| -> (f64, f64) {
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        (at(0.025), at(0.975))
    };
    let (zq_lo, zq_hi) = quantiles(draws.iter().map(|d| d.0).collect());
    let (cq_lo, cq_hi) = quantiles(draws.iter().map(|d| d.1).collect());
    let widen = |value: f64, lo: f64, hi: f64, sys_lo: f64, sys_hi: f64| -> (f64, f64) {
        let down = (value - lo).hypot((value - sys_lo).max(0.0));
        let up = (hi - value).hypot((sys_hi - value).max(0.0));
        (value - down, value + up)
    };
    let (z_lo, z_hi) = widen(z_ge, z_lo, z_hi, zq_lo, zq_hi);
    let (c_lo, c_hi) = widen(col_ge, c_lo, c_hi, cq_lo, cq_hi);
    // When the heights' own errors alone move the fit by more than half its value, the flight
    // does not determine the ground effect: refuse rather than return noise.
    let low_sd = {
        let low: Vec<f64> = rows
            .iter()
            .filter(|r| r.h_m < IN_GROUND_EFFECT_M)
            .map(|r| r.h_sd_m)
            .collect();
        low.iter().sum::<f64>() / low.len().max(1) as f64
    };
    if cq_hi - cq_lo > col_ge.abs() || zq_hi - zq_lo > z_ge {
        return Err(refusal(format!(
            "the height near the ground is known to {low_sd:.2} m (1σ, the estimate's own), as much as the decay length: over its errors the fit moves Col_GE over {cq_lo:.0}-{cq_hi:.0} µs and Z_GE over {zq_lo:.2}-{zq_hi:.2} m (best {col_ge:.0} µs, {z_ge:.2} m); the ground effect needs a height reference good to a tenth of Z_GE (a range finder) or hovers long enough to average the barometer"
        )));
    }
    Ok((
        Estimate {
            value: col_ge,
            lo: c_lo,
            hi: c_hi,
        },
        Estimate {
            value: z_ge,
            lo: z_lo,
            hi: z_hi,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// Samples of Eq. (8) itself: heights 0.3-4 m, the collective moving, white accelerometer noise.
    fn synthetic(
        z_col: f64,
        col_s: f64,
        col_ge: f64,
        z_ge: f64,
        sense: f64,
        heights: &[f64],
    ) -> Vec<Sample> {
        let g = 9.81;
        let mut out = Vec::new();
        let mut seed = 99u64;
        let mut noise = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut t = 0.0;
        for &h in heights {
            for k in 0..750 {
                let delta = col_s - col_ge * (-h / z_ge).exp() + 30.0 * (k as f64 * 0.05).sin();
                let y = z_col * (delta - col_s + col_ge * (-h / z_ge).exp());
                out.push(Sample {
                    t_s: t,
                    on_ground: false,
                    height_m: h,
                    height_sd_m: 0.0,
                    roll_pitch_rad: (0.0, 0.0),
                    specific_force_b_mps2: Vector3::new(0.0, 0.0, -(y + g) + 0.5 * noise()),
                    rates_b_radps: Vector3::zeros(),
                    velocity_b_mps: Vector3::new(0.0, 0.0, 0.3 * (k as f64 * 0.031).cos()),
                    // Widths around a neutral of 900 µs, in the channel's sense; the collective
                    // changes slowly against the servo's lag.
                    servo_us: [1500.0, 1500.0, 900.0 + sense * delta, 1500.0, 1800.0],
                    mag_b_t: None,
                });
                t += 1.0 / 75.0;
            }
        }
        out
    }

    const CH: CollectiveChannel = CollectiveChannel {
        neutral_us: 900.0,
        sense: 1.0,
        g_mps2: 9.81,
    };

    #[test]
    fn eq_8_is_recovered_with_its_intervals() {
        let s = synthetic(
            0.018,
            610.0,
            180.0,
            0.5,
            1.0,
            &[0.3, 0.6, 1.0, 2.0, 3.0, 4.0],
        );
        let f = fit(&s, &CH).expect("identified");
        assert!(f.z_col.contains(0.018), "{:?}", f.z_col);
        assert!(f.col_s.contains(610.0), "{:?}", f.col_s);
        let (col_ge, z_ge) = f.ground_effect.expect("ground effect excited");
        assert!(col_ge.contains(180.0), "{col_ge:?}");
        assert!(z_ge.contains(0.5), "{z_ge:?}");
        assert!(!f.reversed);
        // Informative, not vacuous.
        // (The samples' y follows the width without the servo's lag the fit applies: a residual of
        // its own, correlated, which the interval counts.)
        assert!(f.z_col.hi - f.z_col.lo < 0.003, "{:?}", f.z_col);
        assert!(z_ge.hi - z_ge.lo < 0.3, "{z_ge:?}");
    }

    #[test]
    fn a_reversed_collective_is_found() {
        let s = synthetic(0.018, 610.0, 180.0, 0.5, -1.0, &[0.3, 0.6, 1.0, 2.0, 4.0]);
        let f = fit(&s, &CH).expect("identified");
        assert!(f.reversed);
        assert!(f.z_col.contains(0.018), "{:?}", f.z_col);
        assert!(f.col_s.contains(610.0), "{:?}", f.col_s);
    }

    #[test]
    fn a_flight_without_low_hovers_refuses_the_ground_effect_only() {
        let s = synthetic(0.018, 610.0, 180.0, 0.5, 1.0, &[3.0, 5.0]);
        let f = fit(&s, &CH).expect("Z_col and Col_s still");
        let r = f.ground_effect.expect_err("not excited");
        assert_eq!(r.keys, vec!["airframe.col_ge_us", "airframe.z_ge_m"]);
        assert!(f.col_s.contains(610.0), "{:?}", f.col_s);
    }

    #[test]
    fn a_steady_hover_refuses_z_col() {
        let mut s = synthetic(0.018, 610.0, 180.0, 0.5, 1.0, &[3.0]);
        for x in &mut s {
            x.servo_us[2] = 1510.0;
        }
        let r = fit(&s, &CH).expect_err("not excited");
        assert!(r.why.contains("collective moved"), "{r}");
    }
}
