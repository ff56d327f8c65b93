//! The cyclic control map and the rotor's time constants, paper Eqs. (2)–(4), from the
//! accelerometers, which measure the flapping directly.
//!
//! The rotor's force on the body is T[−a, b, −1] (Eqs. 5, 10), so the specific force the IMU
//! measures is f = (T[−a, b, −1] + m Y_ped δ_ped e_y + F_drag)/m: with n = −f_z = T/m,
//!
//! ```text
//! a = f_x / f_z (− drag),        b = (f_y − Y_ped δ_ped) / n (− drag)
//! ```
//!
//! Eqs. (2)–(4) then make a and b first-order lags (τ_f) of the cyclic, the rates and the Bell
//! bar's c, d, themselves lags (τ_s) of the cyclic and the rates. With L_τ the lag 1/(τs + 1):
//!
//! ```text
//! a + τ_f L_f[q] = A_lon L_f[δ_lon] + A_lon K_c C_lon L_f L_s[δ_lon] − A_lon K_c τ_s L_f L_s[q] + AB L_f[b]
//! b + τ_f L_f[p] = B_lat L_f[δ_lat] + B_lat K_d D_lat L_f L_s[δ_lat] − B_lat K_d τ_s L_f L_s[p] − AB L_f[a] + Y_ped δ_ped / n
//! ```
//!
//! For fixed (τ_f, τ_s) both are linear in their coefficients, plus drag columns (u, u|u| and
//! v, v|v|: the fuselage's drag over the thrust, 30 µs of cyclic at 3 m/s) and an intercept (the
//! accelerometers' bias and the trims' offset, which cannot be told apart). The coefficients give
//! every gain **separately**: with θ₁, θ₂, θ₃ the first three, A_lon = s θ₁, K_c = −θ₃/(A_lon τ_s),
//! C_lon = −s θ₂ τ_s/θ₃, s = sign θ₁ the channel's sense against the base file's (A_lon, C_lon,
//! K_c > 0 by the model's conventions; θ₂'s sign is a second witness of s, θ₃ < 0 whatever the
//! wiring). This needs the Bell bar's rate term θ₃ excited — the rates moving at the bar's
//! frequencies (stick doublets of 0.4–1.5 s): without it only the products are determined, and
//! K_c, C_lon, τ_s are refused. The time constants are searched on a grid, both axes' residuals
//! together (they share τ_f and τ_s); their intervals are the profile likelihood's, and each gain's
//! interval is the union of its conditional intervals over the time constants' 95 % region.
//!
//! The signals: a through the filters without differentiating anything (the equation is written
//! for a, not ȧ: the accelerometers' vibration stays on the left-hand side, where least squares
//! is unbiased by it).

use nalgebra::{DMatrix, DVector};

use crate::lag::{
    delta_method, deviance, lag, log_grid, newey_west, window_mean, window_slope, windows,
    CHI2_1_95, HAC_LAGS,
};
use crate::stats::{least_squares, Fit};
use crate::{Estimate, Refusal, Sample};

/// Frames averaged into one regression row (80 ms at 75 Hz): six frames are two periods of the
/// main rotor's 25 Hz vibration, which they cancel (paper §4.2; with four frames a quarter of the
/// 0.04 rad it puts on f_x/f_z stayed, more than the flapping the doublets make).
pub const WINDOW_FRAMES: usize = 6;
/// Rows at which the fit starts: 10 s of flight.
pub const MIN_ROWS: usize = 125;
/// The cyclic's spread below which an axis is not excited, µs (1σ about its mean).
pub const MIN_CYCLIC_SD_US: f64 = 5.0;
/// Time after a gap in the inputs (non-manual frames) before rows count again, s: the Bell bar's
/// state restarts from 0 there.
pub const RESTART_S: f64 = 3.0;
/// Time around a take-off or a touchdown left out, s.
pub const GROUND_MARGIN_S: f64 = 0.5;
/// Largest ground speed of a row, m/s: above it the drag columns would carry more than the rotor.
pub const MAX_SPEED_MPS: f64 = 5.0;
/// Largest yaw rate of a row, rad/s: in a pirouette the wind turns about the body and its drag,
/// which the ground-speed drag columns cannot carry, is as large as the flapping.
pub const MAX_YAW_RATE_RADPS: f64 = 0.15;
/// The search ranges of τ_f and τ_s, s (the configuration's accepted ranges).
pub const TAU_F_RANGE_S: (f64, f64) = (0.02, 0.5);
/// See [`TAU_F_RANGE_S`].
pub const TAU_S_RANGE_S: (f64, f64) = (0.05, 2.0);

/// What the cyclic widths do in the base configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CyclicChannels {
    /// The widths of δ = 0, µs (lat, lon).
    pub neutral_us: [f64; 2],
    /// +1, or −1 for a channel configured reversed (lat, lon).
    pub sense: [f64; 2],
    /// The servo's time constant, s.
    pub servo_tau_s: f64,
}

/// One identified key: its value with a 95 % interval, or why not.
pub type Keyed = (&'static str, Result<Estimate, Refusal>);

/// One cyclic axis.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisFit {
    /// A_lon or B_lat, rad/µs.
    pub gain: Result<Estimate, Refusal>,
    /// C_lon or D_lat, rad/µs.
    pub bar_gain: Result<Estimate, Refusal>,
    /// K_c or K_d, µs/rad.
    pub mixer: Result<Estimate, Refusal>,
    /// The flapping cross-coupling AB = (8/γω²)(k_β/I_β), as this axis sees it (not a key: a
    /// diagnostic against the base file's γ, ω, k_β, I_β).
    pub coupling: Estimate,
    /// The channel moves the other way from the base configuration's sense (`None`: not decided).
    pub reversed: Option<bool>,
    /// Regression rows, and how many count as independent.
    pub rows: usize,
    /// See [`Self::rows`].
    pub rows_effective: f64,
    /// Residual 1σ, rad of flapping.
    pub residual_sd_rad: f64,
    /// Per row, (measured flapping, predicted), rad.
    pub measured_predicted: Vec<(f64, f64)>,
}

/// The cyclic map and the rotor's time constants.
#[derive(Debug, Clone, PartialEq)]
pub struct RotorFit {
    /// Longitudinal: A_lon, C_lon, K_c.
    pub lon: AxisFit,
    /// Lateral: B_lat, D_lat, K_d.
    pub lat: AxisFit,
    /// τ_f, s.
    pub tau_f: Result<Estimate, Refusal>,
    /// τ_s, s.
    pub tau_s: Result<Estimate, Refusal>,
    /// Y_ped from the lateral force, (m/s²)/µs in the pedal's true sense (positive), or why not.
    pub y_ped: Result<Estimate, Refusal>,
}

impl RotorFit {
    /// Every key with its estimate or refusal, in the configuration's names.
    pub fn keys(&self) -> Vec<Keyed> {
        vec![
            ("a_lon_rad_per_us", self.lon.gain.clone()),
            ("b_lat_rad_per_us", self.lat.gain.clone()),
            ("c_lon_rad_per_us", self.lon.bar_gain.clone()),
            ("d_lat_rad_per_us", self.lat.bar_gain.clone()),
            ("k_c_us_per_rad", self.lon.mixer.clone()),
            ("k_d_us_per_rad", self.lat.mixer.clone()),
            ("tau_f_s", self.tau_f.clone()),
            ("tau_s_s", self.tau_s.clone()),
            ("y_ped_mps2_per_us", self.y_ped.clone()),
        ]
    }
}

/// The per-frame signals of both axes.
struct Signals {
    t: Vec<f64>,
    /// Row-usable frame.
    usable: Vec<bool>,
    a: Vec<f64>,
    b: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    r: Vec<f64>,
    u: Vec<f64>,
    v: Vec<f64>,
    /// δ_lat, δ_lon through the servo, base sense (0 on the skids).
    d_lat: Vec<f64>,
    d_lon: Vec<f64>,
    /// δ_ped / n, the tail servo's δ in its true sense.
    ped: Vec<f64>,
}

fn signals(samples: &[Sample], ch: &CyclicChannels, delta_ped: &[f64]) -> Signals {
    let n = samples.len();
    let t: Vec<f64> = samples.iter().map(|s| s.t_s).collect();
    let ground: Vec<f64> = samples
        .iter()
        .filter(|s| s.on_ground)
        .map(|s| s.t_s)
        .collect();
    let near_ground = |ts: f64| {
        let k = ground.partition_point(|&g| g < ts);
        k.checked_sub(1)
            .is_some_and(|i| ts - ground[i] < GROUND_MARGIN_S)
            || ground.get(k).is_some_and(|&g| g - ts < GROUND_MARGIN_S)
    };
    let width = |s: &Sample, k: usize| {
        if s.on_ground {
            0.0
        } else {
            ch.sense[k] * (s.servo_us[k] - ch.neutral_us[k])
        }
    };
    let d_lat = lag(
        &samples.iter().map(|s| width(s, 0)).collect::<Vec<_>>(),
        &t,
        ch.servo_tau_s,
    );
    let d_lon = lag(
        &samples.iter().map(|s| width(s, 1)).collect::<Vec<_>>(),
        &t,
        ch.servo_tau_s,
    );
    let mut usable = vec![false; n];
    // The lags start at rest at the first sample: rows count once they have settled.
    let mut last_gap = samples.first().map_or(f64::NEG_INFINITY, |s| s.t_s);
    for (k, s) in samples.iter().enumerate() {
        let f = s.specific_force_b_mps2;
        let finite = d_lat[k].is_finite()
            && d_lon[k].is_finite()
            && f.iter().all(|x| x.is_finite())
            && s.rates_b_radps.iter().all(|x| x.is_finite())
            && s.velocity_b_mps.iter().all(|x| x.is_finite())
            && delta_ped.get(k).is_some_and(|x| x.is_finite());
        if !finite {
            last_gap = s.t_s;
        }
        usable[k] = finite
            && !s.on_ground
            && !near_ground(s.t_s)
            && s.t_s - last_gap > RESTART_S
            && -f.z > 3.0
            && s.velocity_b_mps.norm() < MAX_SPEED_MPS
            && s.rates_b_radps.z.abs() < MAX_YAW_RATE_RADPS;
    }
    Signals {
        // On the skids the accelerometers' ratio is the attitude's tilt, not a flapping: 0 there.
        a: samples
            .iter()
            .map(|s| zero_on_ground(s, s.specific_force_b_mps2.x / s.specific_force_b_mps2.z))
            .collect(),
        b: samples
            .iter()
            .map(|s| zero_on_ground(s, s.specific_force_b_mps2.y / -s.specific_force_b_mps2.z))
            .collect(),
        p: samples
            .iter()
            .map(|s| zero_on_ground(s, s.rates_b_radps.x))
            .collect(),
        q: samples
            .iter()
            .map(|s| zero_on_ground(s, s.rates_b_radps.y))
            .collect(),
        r: samples
            .iter()
            .map(|s| zero_on_ground(s, s.rates_b_radps.z))
            .collect(),
        u: samples.iter().map(|s| s.velocity_b_mps.x).collect(),
        v: samples.iter().map(|s| s.velocity_b_mps.y).collect(),
        ped: samples
            .iter()
            .zip(delta_ped)
            .map(|(s, d)| d / -s.specific_force_b_mps2.z)
            .collect(),
        d_lat,
        d_lon,
        usable,
        t,
    }
}

fn zero_on_ground(s: &Sample, x: f64) -> f64 {
    if s.on_ground {
        0.0
    } else {
        x
    }
}

fn mean(x: &[f64], k: usize) -> f64 {
    x[k..k + WINDOW_FRAMES].iter().sum::<f64>() / WINDOW_FRAMES as f64
}

/// The columns of one axis at (τ_f, τ_s): y and X over the windows.
/// `lon`: a + τ_f L_f[q] against L_f[δ], L_f L_s[δ], L_f L_s[q], L_f[f_y/n], u, u|u|, 1;
/// lateral: f_y/n + τ_f L_f[p] against L_f[δ], L_f L_s[δ], L_f L_s[p], L_f[a], δ_ped/n, v, v|v|, 1.
fn design(
    sig: &Signals,
    win: &[usize],
    lon: bool,
    tau_f: f64,
    tau_s: f64,
) -> (DMatrix<f64>, DVector<f64>) {
    let t = &sig.t;
    let (flap, other, rate, delta, speed) = if lon {
        (&sig.a, &sig.b, &sig.q, &sig.d_lon, &sig.u)
    } else {
        (&sig.b, &sig.a, &sig.p, &sig.d_lat, &sig.v)
    };
    let lf_rate = lag(rate, t, tau_f);
    let lf_d = lag(delta, t, tau_f);
    let lfls_d = lag(&lag(delta, t, tau_s), t, tau_f);
    let lfls_rate = lag(&lag(rate, t, tau_s), t, tau_f);
    let lf_other = lag(other, t, tau_f);
    let speed_sq: Vec<f64> = speed.iter().map(|v| v * v.abs()).collect();
    let mut cols: Vec<Vec<f64>> = vec![lf_d, lfls_d, lfls_rate, lf_other];
    if !lon {
        // The tail rotor's side force (Y_ped δ_ped / n): a force, not a flapping, so not lagged.
        // (In the longitudinal equation AB L_f[f_y/n] carries the tail's part too; a column
        // L_f[δ_ped/n] for it made the pair ill-conditioned on the simulator's flights, where the
        // flapping b balances the tail's force: AB came out −0.3 for 0.07.)
        cols.push(sig.ped.clone());
    }
    cols.push(speed.clone());
    cols.push(speed_sq);
    let p = cols.len() + 1;
    let x = DMatrix::from_fn(win.len(), p, |i, j| {
        if j + 1 == p {
            1.0
        } else {
            mean(&cols[j], win[i])
        }
    });
    let y = DVector::from_fn(win.len(), |i, _| {
        mean(flap, win[i]) + tau_f * mean(&lf_rate, win[i])
    });
    (x, y)
}

/// The rate equation of one axis at (τ_f, τ_s): the body's response to the flapping,
/// q̇ = M_a a + G p + (I_zz − I_xx)/I_yy r p + c (Eqs. 1, 5, 6, 11, 12: M_a = (hT + k_β)/I_yy > 0,
/// G the rotor's gyroscopic term) with a = L_f[−τ_f q + AB b + A_lon δ + A_lon K_c c], and its
/// lateral twin. q̇ is the gyro's change over the window (six frames: the vibration cancels),
/// the regressors the window's trapezoid means. Columns: L_f[q], L_f[δ], L_f L_s[δ], L_f L_s[q],
/// L_f[f_y/n], p, r p, 1 (lateral: L_f[p], L_f[δ], L_f L_s[δ], L_f L_s[p], L_f[a], q, q r, 1).
/// The gyros see the flapping with far less noise than the accelerometers (0.0005 rad against
/// 0.0015 per row), so these fix the time constants and the gains; M_a and G are nuisances.
fn design_rate(
    sig: &Signals,
    win: &[usize],
    lon: bool,
    tau_f: f64,
    tau_s: f64,
) -> (DMatrix<f64>, DVector<f64>) {
    let t = &sig.t;
    let (other, rate, cross, delta) = if lon {
        (&sig.b, &sig.q, &sig.p, &sig.d_lon)
    } else {
        (&sig.a, &sig.p, &sig.q, &sig.d_lat)
    };
    let cross_r: Vec<f64> = cross.iter().zip(&sig.r).map(|(c, r)| c * r).collect();
    let cols: Vec<Vec<f64>> = vec![
        lag(rate, t, tau_f),
        lag(delta, t, tau_f),
        lag(&lag(delta, t, tau_s), t, tau_f),
        lag(&lag(rate, t, tau_s), t, tau_f),
        lag(other, t, tau_f),
        cross.clone(),
        cross_r,
    ];
    let p = cols.len() + 1;
    let x = DMatrix::from_fn(win.len(), p, |i, j| {
        if j + 1 == p {
            1.0
        } else {
            window_mean(&cols[j], t, win[i], WINDOW_FRAMES)
        }
    });
    let y = DVector::from_fn(win.len(), |i, _| {
        window_slope(rate, t, win[i], WINDOW_FRAMES)
    });
    (x, y)
}

/// One grid point: both axes' fits, the flapping (accelerometer) and the rate (gyro) equations.
struct Point {
    tau_f: f64,
    tau_s: f64,
    lon: Fit,
    lat: Fit,
    lon_rate: Fit,
    lat_rate: Fit,
}

const Z95: f64 = 1.96;

/// Fits Eqs. (2)–(4) to a flight. `delta_ped` is the tail servo's δ per sample in its true sense
/// (from [`crate::tail`]; NaN where unknown: then Y_ped is refused).
pub fn fit(
    samples: &[Sample],
    ch: &CyclicChannels,
    delta_ped: &[f64],
) -> Result<RotorFit, Refusal> {
    let all_keys = vec![
        "airframe.a_lon_rad_per_us",
        "airframe.b_lat_rad_per_us",
        "airframe.c_lon_rad_per_us",
        "airframe.d_lat_rad_per_us",
        "airframe.k_c_us_per_rad",
        "airframe.k_d_us_per_rad",
        "airframe.tau_f_s",
        "airframe.tau_s_s",
        "airframe.y_ped_mps2_per_us",
    ];
    let sig = signals(samples, ch, delta_ped);
    let win = windows(&sig.t, &sig.usable, WINDOW_FRAMES);
    let seconds = |n: usize| n as f64 * WINDOW_FRAMES as f64 / 75.0;
    if win.len() < MIN_ROWS {
        return Err(Refusal {
            keys: all_keys,
            why: format!(
                "{:.1} s of manual flight off the skids below {MAX_SPEED_MPS} m/s; the cyclic map needs at least {:.0} s",
                seconds(win.len()),
                seconds(MIN_ROWS)
            ),
        });
    }
    for (k, name) in [(0usize, "lateral"), (1, "longitudinal")] {
        let d = if k == 0 { &sig.d_lat } else { &sig.d_lon };
        let vals: Vec<f64> = win.iter().map(|&w| mean(d, w)).collect();
        let m = vals.iter().sum::<f64>() / vals.len() as f64;
        let sd = (vals.iter().map(|v| (v - m).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
        if sd < MIN_CYCLIC_SD_US {
            return Err(Refusal {
                keys: all_keys,
                why: format!(
                    "the {name} cyclic moved by {sd:.1} µs (1σ) in flight; the cyclic map needs {MIN_CYCLIC_SD_US} µs or more (stick doublets)"
                ),
            });
        }
    }
    // The Bell bar is slower than the blades' flapping (τ_s > τ_f on every rotor: its paddles
    // are far lighter in aerodynamic damping per inertia): the grid keeps to τ_s > 1.5 τ_f,
    // where the model is not symmetric in the two lags' roles. Without it the X-Cell class's
    // flight (τ_f 0.04 s, τ_s 0.26 s) found the swapped pair (0.22, 0.065).
    let eval = |tau_f: f64, tau_s: f64| -> Option<Point> {
        if tau_s <= 1.5 * tau_f {
            return None;
        }
        let (x, y) = design(&sig, &win, true, tau_f, tau_s);
        let lon = least_squares(&x, &y)?;
        let (x, y) = design(&sig, &win, false, tau_f, tau_s);
        let lat = least_squares(&x, &y)?;
        let (x, y) = design_rate(&sig, &win, true, tau_f, tau_s);
        let lon_rate = least_squares(&x, &y)?;
        let (x, y) = design_rate(&sig, &win, false, tau_f, tau_s);
        let lat_rate = least_squares(&x, &y)?;
        Some(Point {
            tau_f,
            tau_s,
            lon,
            lat,
            lon_rate,
            lat_rate,
        })
    };
    let score = |p: &Point, best: &Point| {
        deviance(&p.lon, &best.lon)
            + deviance(&p.lat, &best.lat)
            + deviance(&p.lon_rate, &best.lon_rate)
            + deviance(&p.lat_rate, &best.lat_rate)
    };
    // The joint likelihood with one residual variance per axis: least ln RSS_lon + ln RSS_lat.
    let objective =
        |p: &Point| p.lon.rss.ln() + p.lat.rss.ln() + p.lon_rate.rss.ln() + p.lat_rate.rss.ln();
    let least = |v: &[Point]| -> Option<usize> {
        (0..v.len()).min_by(|&i, &j| objective(&v[i]).total_cmp(&objective(&v[j])))
    };
    // Coarse over the whole ranges, then fine about the best.
    let coarse: Vec<Point> = log_grid(TAU_F_RANGE_S.0, TAU_F_RANGE_S.1, 15)
        .into_iter()
        .flat_map(|tf| {
            log_grid(TAU_S_RANGE_S.0, TAU_S_RANGE_S.1, 15)
                .into_iter()
                .map(move |ts| (tf, ts))
        })
        .filter_map(|(tf, ts)| eval(tf, ts))
        .collect();
    let collinear = || Refusal {
        keys: all_keys.clone(),
        why: "the rows do not determine the cyclic map (the columns are collinear)".into(),
    };
    let c_best = &coarse[least(&coarse).ok_or_else(collinear)?];
    let span =
        |best: f64, range: (f64, f64)| ((best / 1.6).max(range.0), (best * 1.6).min(range.1));
    let (f_lo, f_hi) = span(c_best.tau_f, TAU_F_RANGE_S);
    let (s_lo, s_hi) = span(c_best.tau_s, TAU_S_RANGE_S);
    let fine: Vec<Point> = log_grid(f_lo, f_hi, 21)
        .into_iter()
        .flat_map(|tf| log_grid(s_lo, s_hi, 21).into_iter().map(move |ts| (tf, ts)))
        .filter_map(|(tf, ts)| eval(tf, ts))
        .collect();
    let best = &fine[least(&fine).ok_or_else(collinear)?];
    // The gains' intervals from the region's fits with the robust covariance.
    let robust = |p: &Point| -> Point {
        let (x, y) = design(&sig, &win, true, p.tau_f, p.tau_s);
        let lon = newey_west(&p.lon, &x, &y, HAC_LAGS);
        let (x, y) = design(&sig, &win, false, p.tau_f, p.tau_s);
        let lat = newey_west(&p.lat, &x, &y, HAC_LAGS);
        let (x, y) = design_rate(&sig, &win, true, p.tau_f, p.tau_s);
        let lon_rate = newey_west(&p.lon_rate, &x, &y, HAC_LAGS);
        let (x, y) = design_rate(&sig, &win, false, p.tau_f, p.tau_s);
        let lat_rate = newey_west(&p.lat_rate, &x, &y, HAC_LAGS);
        Point {
            tau_f: p.tau_f,
            tau_s: p.tau_s,
            lon,
            lat,
            lon_rate,
            lat_rate,
        }
    };
    let region_robust: Vec<Point> = fine
        .iter()
        .filter(|p| score(p, best) <= CHI2_1_95)
        .map(robust)
        .collect();
    let region: Vec<&Point> = region_robust.iter().collect();
    // The time constants' intervals; refused if the 95 % region reaches the searched range's end
    // (the coarse grid's range: the fine grid's edge inside it is widened to the coarse one's).
    let (mut tf_lo, mut tf_hi, mut ts_lo, mut ts_hi) =
        (f64::INFINITY, 0.0f64, f64::INFINITY, 0.0f64);
    for p in &region {
        tf_lo = tf_lo.min(p.tau_f);
        tf_hi = tf_hi.max(p.tau_f);
        ts_lo = ts_lo.min(p.tau_s);
        ts_hi = ts_hi.max(p.tau_s);
    }
    // The coarse grid's region too (catches a region wider than the fine grid).
    for p in &coarse {
        if score(p, best) <= CHI2_1_95 {
            tf_lo = tf_lo.min(p.tau_f);
            tf_hi = tf_hi.max(p.tau_f);
            ts_lo = ts_lo.min(p.tau_s);
            ts_hi = ts_hi.max(p.tau_s);
        }
    }
    let at_edge =
        |lo: f64, hi: f64, range: (f64, f64)| lo <= range.0 * 1.001 || hi >= range.1 * 0.999;
    let tau_f = if at_edge(tf_lo, tf_hi, TAU_F_RANGE_S) || tf_hi - tf_lo > best.tau_f {
        Err(Refusal {
            keys: vec!["airframe.tau_f_s"],
            why: format!(
                "the flapping's time constant is not determined (its 95 % region {tf_lo:.3}-{tf_hi:.3} s reaches the searched range's end or is wider than the value): fly short cyclic doublets (0.3-0.5 s)"
            ),
        })
    } else {
        Ok(Estimate {
            value: best.tau_f,
            lo: tf_lo,
            hi: tf_hi,
        })
    };
    let bar_refusal = |why: String| Refusal {
        keys: vec![
            "airframe.tau_s_s",
            "airframe.c_lon_rad_per_us",
            "airframe.d_lat_rad_per_us",
            "airframe.k_c_us_per_rad",
            "airframe.k_d_us_per_rad",
        ],
        why,
    };
    let tau_s = if at_edge(ts_lo, ts_hi, TAU_S_RANGE_S) || ts_hi - ts_lo > best.tau_s {
        Err(bar_refusal(format!(
            "the Bell bar's time constant is not determined (its 95 % region {ts_lo:.2}-{ts_hi:.2} s reaches the searched range's end or is wider than the value): a hover does not move the rates at the bar's frequencies; fly cyclic doublets of 0.5-1.5 s"
        )))
    } else {
        Ok(Estimate {
            value: best.tau_s,
            lo: ts_lo,
            hi: ts_hi,
        })
    };
    let best = &robust(best);
    let lon = axis(&region, best, true, &sig, &win, tau_s.as_ref().err());
    let lat = axis(&region, best, false, &sig, &win, tau_s.as_ref().err());
    // Y_ped: the lateral fit's δ_ped/n coefficient (index 4), in the pedal's true sense.
    let y_ped = {
        let (v, _) = delta_method(&best.lat, |th| th[4]);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in &region {
            let (vp, sd) = delta_method(&p.lat, |th| th[4]);
            lo = lo.min(vp - Z95 * sd);
            hi = hi.max(vp + Z95 * sd);
        }
        if delta_ped.iter().all(|d| !d.is_finite()) {
            Err(Refusal {
                keys: vec!["airframe.y_ped_mps2_per_us"],
                why: "the tail servo's position is unknown (the tail response was not identified)"
                    .into(),
            })
        } else if lo <= 0.0 || hi - lo > v {
            Err(Refusal {
                keys: vec!["airframe.y_ped_mps2_per_us"],
                why: format!(
                    "the tail rotor's side force is lost in the lateral residual (Y_ped {v:.2e}, 95 % interval {lo:.2e} to {hi:.2e}): fly pedal doublets"
                ),
            })
        } else {
            Ok(Estimate { value: v, lo, hi })
        }
    };
    Ok(RotorFit {
        lon,
        lat,
        tau_f,
        tau_s,
        y_ped,
    })
}

/// One axis's gains from the grid's region (see the module documentation for the algebra).
fn axis(
    region: &[&Point],
    best: &Point,
    lon: bool,
    sig: &Signals,
    win: &[usize],
    bar_refused: Option<&Refusal>,
) -> AxisFit {
    // The gains from the rate equation (the gyros'), the flapping fit for the plot.
    let pick = |p: &Point| {
        if lon {
            p.lon_rate.clone()
        } else {
            p.lat_rate.clone()
        }
    };
    let fit = pick(best);
    let flap = if lon { &best.lon } else { &best.lat };
    let (gain_key, bar_key, mixer_key) = if lon {
        (
            "airframe.a_lon_rad_per_us",
            "airframe.c_lon_rad_per_us",
            "airframe.k_c_us_per_rad",
        )
    } else {
        (
            "airframe.b_lat_rad_per_us",
            "airframe.d_lat_rad_per_us",
            "airframe.k_d_us_per_rad",
        )
    };
    // θ: 0 L_f[rate] (−M τ_f), 1 L_f[δ] (M s A), 2 L_f L_s[δ] (M s A K C), 3 L_f L_s[rate]
    // (−M A K τ_s), 4 L_f[other flapping] (±M AB); M > 0 the flapping's moment per radian.
    let s = fit.theta[1].signum();
    // Over the region: union of the conditional intervals.
    let over = |f: &dyn Fn(&[f64], f64, f64) -> f64| -> Estimate {
        let (value, _) = delta_method(&fit, |th| f(th, best.tau_f, best.tau_s));
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in region {
            let fp = pick(p);
            let (v, sd) = delta_method(&fp, |th| f(th, p.tau_f, p.tau_s));
            lo = lo.min(v - Z95 * sd);
            hi = hi.max(v + Z95 * sd);
        }
        Estimate { value, lo, hi }
    };
    let gain = over(&|th, tf, _| s * th[1] * tf / -th[0]);
    let mixer = over(&|th, _, ts| -th[3] / (s * th[1] * ts));
    let bar_gain = over(&|th, _, ts| -s * th[2] * ts / th[3]);
    let coupling = over(&|th, tf, _| {
        let ab = th[4] * tf / -th[0];
        if lon {
            ab
        } else {
            -ab
        }
    });
    let moment_positive = fit.theta[0] + Z95 * fit.sd(0) < 0.0;
    let theta1_sd = fit.sd(1);
    let gain_ok = moment_positive
        && fit.theta[1].abs() > Z95 * theta1_sd
        && gain.lo > 0.0
        && gain.hi - gain.lo < gain.value;
    let name = if lon { "longitudinal" } else { "lateral" };
    let gain_r = if gain_ok {
        Ok(gain)
    } else {
        Err(Refusal {
            keys: vec![gain_key],
            why: format!(
                "the {name} cyclic's effect on the flapping is lost in the residual ({:.2e} ± {:.2e} rad/µs): fly {name} stick doublets",
                gain.value,
                Z95 * theta1_sd
            ),
        })
    };
    // The bar's terms: θ₃ (the rate term) must be clear of 0 and negative, θ₂ of the gain's sign.
    let bar_excited = fit.theta[3] + Z95 * fit.sd(3) < 0.0;
    let bar_sign_agrees = fit.theta[2].signum() == s;
    let bar = |e: Estimate, key: &'static str| -> Result<Estimate, Refusal> {
        if let Some(r) = bar_refused {
            return Err(Refusal {
                keys: vec![key],
                why: r.why.clone(),
            });
        }
        if !gain_ok {
            return Err(Refusal {
                keys: vec![key],
                why: format!("the {name} cyclic gain is not identified"),
            });
        }
        if !bar_excited {
            return Err(Refusal {
                keys: vec![key],
                why: format!(
                    "the Bell bar's rate term on the {name} axis is not excited (θ₃ {:.2e} ± {:.2e}): only the product of the cyclic and the bar's gains is determined; fly {name} doublets of 0.5-1.5 s",
                    fit.theta[3],
                    Z95 * fit.sd(3)
                ),
            });
        }
        if !bar_sign_agrees || e.lo <= 0.0 || e.hi - e.lo > e.value {
            return Err(Refusal {
                keys: vec![key],
                why: format!(
                    "the Bell bar's {name} gain comes out of the wrong sign, or its interval reaches 0 or is wider than the value ({:.3e}, {:.3e} to {:.3e})",
                    e.value, e.lo, e.hi
                ),
            });
        }
        Ok(e)
    };
    let t = &flap.theta;
    let (x, y) = design(sig, win, lon, best.tau_f, best.tau_s);
    let pred = &x * t;
    AxisFit {
        bar_gain: bar(bar_gain, bar_key),
        mixer: bar(mixer, mixer_key),
        gain: gain_r,
        coupling,
        reversed: gain_ok.then_some(s < 0.0),
        rows: flap.n,
        rows_effective: flap.n_effective(),
        residual_sd_rad: flap.sigma,
        measured_predicted: y.iter().zip(pred.iter()).map(|(a, b)| (*a, *b)).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// The truth's parameters of the synthetic rotor.
    struct Truth {
        a_lon: f64,
        b_lat: f64,
        c_lon: f64,
        d_lat: f64,
        k_c: f64,
        k_d: f64,
        tau_f: f64,
        tau_s: f64,
        ab: f64,
        y_ped: f64,
    }

    const TRUTH: Truth = Truth {
        a_lon: 2.1e-4,
        b_lat: 1.9e-4,
        c_lon: 3.3e-4,
        d_lat: 3.7e-4,
        k_c: 4200.0,
        k_d: 3800.0,
        tau_f: 0.09,
        tau_s: 0.32,
        ab: 0.06,
        y_ped: 0.004,
    };

    /// Eqs. (2)-(4) integrated at 1 kHz, driven by doublets and a rate that follows the flapping
    /// (a crude rigid body: q̇ = −k a, with damping), sampled at 75 Hz with accelerometer noise.
    /// `doublets`: whether the sticks move at all (else a hover with small noise on the sticks).
    fn synthetic(t: &Truth, sense: [f64; 2], doublets: bool, seed: u64) -> (Vec<Sample>, Vec<f64>) {
        synthetic_noise(t, sense, doublets, seed, 1.0)
    }

    fn synthetic_noise(
        t: &Truth,
        sense: [f64; 2],
        doublets: bool,
        seed: u64,
        nz: f64,
    ) -> (Vec<Sample>, Vec<f64>) {
        let mut rng = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut normal = || {
            let mut u = || {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                (rng >> 11) as f64 / (1u64 << 53) as f64
            };
            let (a, b) = (u().max(1e-300), u());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        let (mut a, mut b, mut c, mut d, mut p, mut q) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let (mut slat, mut slon) = (0.0, 0.0);
        let mut out = Vec::new();
        let mut peds = Vec::new();
        let h = 0.001;
        let n = 9.81;
        let mut noise_lat = 0.0;
        let mut noise_lon = 0.0;
        let mut noise_ped = 0.0;
        for k in 0..120_000usize {
            let ts = k as f64 * h;
            // Doublets of 0.4, 0.8, 1.5 s half-lengths, staggered per axis, every 8 s.
            let dbl = |ts: f64, offset: f64| -> f64 {
                if !doublets {
                    return 0.0;
                }
                let cyc = (ts + offset) % 8.0;
                let half = [0.4, 0.8, 1.5][((ts + offset) / 8.0) as usize % 3];
                if cyc < half {
                    80.0
                } else if cyc < 2.0 * half {
                    -80.0
                } else {
                    0.0
                }
            };
            if k % 20 == 0 {
                // The pilot's own small stick motions (a steady pilot in the hover case).
                let g = if doublets { 2.0 } else { 0.1 };
                noise_lat = 0.95 * noise_lat + g * normal();
                noise_lon = 0.95 * noise_lon + g * normal();
                noise_ped = 0.95 * noise_ped + g * normal();
            }
            // The pilot's stabilising feedback on the rates plus the doublets.
            let cmd_lat = dbl(ts, 0.0) - 60.0 * p + noise_lat;
            let cmd_lon = dbl(ts, 2.7) - 60.0 * q + noise_lon;
            let ped = 90.0 + dbl(ts, 5.3) * 0.5 + noise_ped;
            let al = 1.0 - (-h / 0.05f64).exp();
            slat += al * (cmd_lat - slat);
            slon += al * (cmd_lon - slon);
            let ab = t.ab;
            let a_dot = (-t.tau_f * q + ab * b + t.a_lon * (slon + t.k_c * c) - a) / t.tau_f;
            let b_dot = (-t.tau_f * p - ab * a + t.b_lat * (slat + t.k_d * d) - b) / t.tau_f;
            let c_dot = (-t.tau_s * q + t.c_lon * slon - c) / t.tau_s;
            let d_dot = (-t.tau_s * p + t.d_lat * slat - d) / t.tau_s;
            // A rigid body: the flapping tilts the rotor, whose moment drives the rates (the
            // damping is the flapping's own −τ_f q, Eq. 2), a slow yaw turning it.
            let r_yaw = 0.2 * (ts * 0.05).sin();
            let p_dot = 60.0 * b + 0.5 * q * r_yaw;
            let q_dot = 40.0 * a - 0.3 * p;
            a += h * a_dot;
            b += h * b_dot;
            c += h * c_dot;
            d += h * d_dot;
            p += h * p_dot;
            q += h * q_dot;
            if k % 13 == 0 && k > 0 {
                // A slow drift over the ground and its quadratic drag.
                let (u, v) = (1.5 * (ts * 0.21).sin(), 1.2 * (ts * 0.17).cos());
                let f = Vector3::new(
                    -n * a - 0.02 * u * u.abs() + nz * 0.03 * normal(),
                    n * b + t.y_ped * ped - 0.03 * v * v.abs() + nz * 0.03 * normal(),
                    -n + nz * 0.03 * normal(),
                );
                out.push(Sample {
                    t_s: ts,
                    on_ground: false,
                    height_m: 5.0,
                    height_sd_m: 0.1,
                    roll_pitch_rad: (0.0, 0.0),
                    specific_force_b_mps2: f,
                    rates_b_radps: Vector3::new(
                        p + nz * 0.005 * normal(),
                        q + nz * 0.005 * normal(),
                        r_yaw,
                    ),
                    velocity_b_mps: Vector3::new(u, v, 0.0),
                    servo_us: [
                        1500.0 + sense[0] * cmd_lat,
                        1500.0 + sense[1] * cmd_lon,
                        1500.0,
                        1500.0,
                        1500.0,
                    ],
                    mag_b_t: None,
                });
                peds.push(ped);
            }
        }
        (out, peds)
    }

    const CH: CyclicChannels = CyclicChannels {
        neutral_us: [1500.0, 1500.0],
        sense: [1.0, 1.0],
        servo_tau_s: 0.05,
    };

    #[test]
    fn eqs_2_to_4_are_recovered_with_their_intervals_and_a_reversed_channel_is_found() {
        let (mut inside, mut total) = (0, 0);
        for (seed, sense) in [(1u64, [1.0, 1.0]), (2, [-1.0, 1.0]), (3, [1.0, -1.0])] {
            let (s, ped) = synthetic(&TRUTH, sense, true, seed);
            let f = fit(&s, &CH, &ped).expect("identified");
            let get = |r: &Result<Estimate, Refusal>| r.clone().unwrap_or_else(|e| panic!("{e}"));
            for (name, e, truth) in [
                ("a_lon", get(&f.lon.gain), TRUTH.a_lon),
                ("b_lat", get(&f.lat.gain), TRUTH.b_lat),
                ("c_lon", get(&f.lon.bar_gain), TRUTH.c_lon),
                ("d_lat", get(&f.lat.bar_gain), TRUTH.d_lat),
                ("k_c", get(&f.lon.mixer), TRUTH.k_c),
                ("k_d", get(&f.lat.mixer), TRUTH.k_d),
                ("tau_f", get(&f.tau_f), TRUTH.tau_f),
                ("tau_s", get(&f.tau_s), TRUTH.tau_s),
                ("y_ped", get(&f.y_ped), TRUTH.y_ped),
            ] {
                inside += usize::from(e.contains(truth));
                total += 1;
                // Informative: narrower than ±50 % of the value, and near the truth.
                assert!(e.hi - e.lo < truth, "seed {seed} {name}: {e:?} too wide");
                assert!(
                    (e.value - truth).abs() < 0.2 * truth,
                    "seed {seed} {name}: {e:?}"
                );
            }
            assert_eq!(f.lat.reversed, Some(sense[0] < 0.0), "seed {seed}");
            assert_eq!(f.lon.reversed, Some(sense[1] < 0.0), "seed {seed}");
        }
        // The intervals are honest: the truth inside the 95 % interval for ≥ 90 % of them (the
        // inputs sampled at 75 Hz from a 1 kHz truth are a model error of their own).
        assert!(inside * 10 >= total * 9, "{inside} of {total} inside");
    }

    #[test]
    fn a_hover_without_doublets_refuses_the_bell_bar() {
        let (s, ped) = synthetic(&TRUTH, [1.0, 1.0], false, 4);
        match fit(&s, &CH, &ped) {
            Err(r) => assert!(r.why.contains("moved by"), "{r}"),
            Ok(f) => {
                assert!(f.tau_s.is_err(), "τ_s from a hover: {:?}", f.tau_s);
                assert!(f.lon.mixer.is_err() && f.lat.bar_gain.is_err());
            }
        }
    }
}
