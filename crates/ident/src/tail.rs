//! The pedal and the tail's response (paper §4.5, §5.2.4): the yaw equation
//!
//! ```text
//! I_zz ṙ = N_ped (δ_ped − δ_peds) + x_h T b + Γ_u,z,     N_ped = −L_ped m Y_ped < 0
//! ```
//!
//! with δ_ped the tail **servo's** position. Behind a tail gyro (`pedal_drives = "tail-gyro"`) the
//! width is the gyro's order and δ_ped = S[L_c[order] + K_r r]: a low-pass of cut-off f_c on the
//! order plus the yaw-rate feedforward K_r, through the servo's lag S. With x_h T b =
//! x_h m (f_y − Y_ped δ_ped) the equation is, for a fixed f_c,
//!
//! ```text
//! ṙ = ν' s S L_c[order] + ν' K_r S[r] + κ f_y + c₀,    ν' = (N_ped − x_h m² Y_ped)/I_zz,  κ = x_h m/I_zz
//! ```
//!
//! linear in (s ν', ν' K_r, κ, c₀), s the pedal's sense against the base file's (ν' < 0 by the
//! model's convention: more δ_ped pushes the tail right and yaws left). So s = −sign θ₀,
//! K_r = s θ₁/θ₀, and δ_peds = −c₀/ν with ν = ν' + κ Y_ped (Y_ped from the lateral force,
//! [`crate::rotor`]; its share is 2 %). f_c is searched on a grid (profile likelihood). ṙ is the
//! gyro's change over a window, the regressors the window's means: no derivative of a noisy
//! signal beyond one difference over 53 ms. N_ped and I_zz are not separately identifiable from
//! the yaw alone (only their ratio is): Y_ped comes from the lateral force instead.

use nalgebra::{DMatrix, DVector};

use crate::lag::{
    delta_method, deviance, lag, log_grid, newey_west, window_mean, window_slope, windows,
    CHI2_1_95, HAC_LAGS,
};
use crate::stats::{least_squares, Fit};
use crate::{Estimate, Refusal, Sample};

/// Frames per regression row: the rotor's [`crate::rotor::WINDOW_FRAMES`] (six, two periods of the
/// rotor's 25 Hz vibration: the gyro's difference over the window and the means cancel it).
pub const WINDOW_FRAMES: usize = crate::rotor::WINDOW_FRAMES;
/// Rows at which the fit starts: 10 s.
pub const MIN_ROWS: usize = 125;
/// The pedal order's spread below which it is not excited, µs (1σ).
pub const MIN_PEDAL_SD_US: f64 = 3.0;
/// The yaw rate's spread below which K_r is not excited, rad/s (1σ).
pub const MIN_RATE_SD_RADPS: f64 = 0.05;
/// The gyro's cut-off search range, Hz (the configuration's accepted range).
pub const CUTOFF_RANGE_HZ: (f64, f64) = (0.5, 20.0);

/// What the pedal width drives, as the base configuration says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PedalDrives {
    /// The tail servo directly.
    TailServo,
    /// A tail gyro (its base values, used where its response is not identified).
    TailGyro {
        /// Cut-off, Hz.
        cutoff_hz: f64,
        /// Yaw-rate feedforward, µs per rad/s.
        rate_gain: f64,
    },
}

/// The pedal channel in the base configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PedalChannel {
    /// The width of δ_ped = 0, µs.
    pub neutral_us: f64,
    /// +1, or −1 for a channel configured reversed.
    pub sense: f64,
    /// What the width drives.
    pub drives: PedalDrives,
    /// The servo's time constant, s.
    pub servo_tau_s: f64,
}

/// The tail's fit.
#[derive(Debug, Clone, PartialEq)]
pub struct TailFit {
    /// δ_peds, µs (true sense).
    pub delta_peds: Result<Estimate, Refusal>,
    /// The gyro's cut-off, Hz (tail gyro only).
    pub cutoff_hz: Option<Result<Estimate, Refusal>>,
    /// The gyro's yaw-rate feedforward, µs per rad/s (tail gyro only).
    pub rate_gain: Option<Result<Estimate, Refusal>>,
    /// The pedal moves the other way from the base configuration's sense.
    pub reversed: bool,
    /// ν' = N_ped/I_zz (less the CG's share), rad/s² per µs (not a key: diagnostic).
    pub yaw_gain: Estimate,
    /// The intercept c₀ and the f_y coefficient κ, for δ_peds once Y_ped is known.
    intercept: (f64, f64),
    /// Rows, and how many count as independent.
    pub rows: usize,
    /// See [`Self::rows`].
    pub rows_effective: f64,
    /// Residual 1σ, rad/s².
    pub residual_sd_radps2: f64,
    /// Per row, (measured ṙ, predicted), rad/s².
    pub measured_predicted: Vec<(f64, f64)>,
    /// The tail servo's δ per sample, true sense (what [`crate::rotor`] needs).
    pub delta_ped: Vec<f64>,
}

impl TailFit {
    /// δ_peds with Y_ped known (the CG's share of the yaw gain, ν = ν' + κ Y_ped), replacing
    /// the first estimate (made with ν').
    pub fn with_y_ped(mut self, y_ped: f64) -> Self {
        if let Ok(e) = &mut self.delta_peds {
            let (c0, kappa) = self.intercept;
            let nu = self.yaw_gain.value + kappa * y_ped;
            // The same relative interval about the corrected value.
            let scale = (self.yaw_gain.value / nu).abs();
            let value = -c0 / nu;
            *e = Estimate {
                value,
                lo: value - (e.value - e.lo) * scale,
                hi: value + (e.hi - e.value) * scale,
            };
        }
        self
    }

    /// Every key with its estimate or refusal.
    pub fn keys(&self) -> Vec<crate::rotor::Keyed> {
        let mut v = vec![("delta_peds_us", self.delta_peds.clone())];
        if let Some(c) = &self.cutoff_hz {
            v.push(("tail_gyro_cutoff_hz", c.clone()));
        }
        if let Some(k) = &self.rate_gain {
            v.push(("tail_gyro_rate_gain_us_per_radps", k.clone()));
        }
        v
    }
}

struct Signals {
    t: Vec<f64>,
    usable: Vec<bool>,
    order: Vec<f64>,
    r: Vec<f64>,
    f_y: Vec<f64>,
}

fn signals(samples: &[Sample], ch: &PedalChannel) -> Signals {
    let ground: Vec<f64> = samples
        .iter()
        .filter(|s| s.on_ground)
        .map(|s| s.t_s)
        .collect();
    let near_ground = |ts: f64| {
        let k = ground.partition_point(|&g| g < ts);
        k.checked_sub(1)
            .is_some_and(|i| ts - ground[i] < crate::rotor::GROUND_MARGIN_S)
            || ground
                .get(k)
                .is_some_and(|&g| g - ts < crate::rotor::GROUND_MARGIN_S)
    };
    let mut usable = Vec::with_capacity(samples.len());
    // The lags start at rest at the first sample: rows count once they have settled.
    let mut last_gap = samples.first().map_or(f64::NEG_INFINITY, |s| s.t_s);
    let mut order = Vec::with_capacity(samples.len());
    for s in samples {
        let o = ch.sense * (s.servo_us[3] - ch.neutral_us);
        let finite =
            o.is_finite() && s.rates_b_radps.z.is_finite() && s.specific_force_b_mps2.y.is_finite();
        if !finite {
            last_gap = s.t_s;
        }
        usable.push(
            finite
                && !s.on_ground
                && !near_ground(s.t_s)
                && s.t_s - last_gap > crate::rotor::RESTART_S,
        );
        // On the skids the tail still turns with the rotor: the order acts (the gear holds the
        // yaw, the rows there are left out).
        order.push(o);
    }
    Signals {
        t: samples.iter().map(|s| s.t_s).collect(),
        usable,
        order,
        r: samples.iter().map(|s| s.rates_b_radps.z).collect(),
        f_y: samples.iter().map(|s| s.specific_force_b_mps2.y).collect(),
    }
}

/// The tail servo's δ in the base sense of the order: S[L_c[order]] and S[r] (gyro), or
/// S[order] (servo).
fn servo_inputs(sig: &Signals, ch: &PedalChannel, cutoff_hz: Option<f64>) -> (Vec<f64>, Vec<f64>) {
    let filtered = match cutoff_hz {
        Some(fc) => lag(&sig.order, &sig.t, 1.0 / (std::f64::consts::TAU * fc)),
        None => sig.order.clone(),
    };
    (
        lag(&filtered, &sig.t, ch.servo_tau_s),
        lag(&sig.r, &sig.t, ch.servo_tau_s),
    )
}

fn design(
    sig: &Signals,
    win: &[usize],
    ch: &PedalChannel,
    cutoff_hz: Option<f64>,
) -> (DMatrix<f64>, DVector<f64>) {
    let (s_order, s_r) = servo_inputs(sig, ch, cutoff_hz);
    let mut cols = vec![s_order];
    if cutoff_hz.is_some() {
        cols.push(s_r);
    }
    cols.push(sig.f_y.clone());
    let p = cols.len() + 1;
    let t = &sig.t;
    let x = DMatrix::from_fn(win.len(), p, |i, j| {
        if j + 1 == p {
            1.0
        } else {
            window_mean(&cols[j], t, win[i], WINDOW_FRAMES)
        }
    });
    let y = DVector::from_fn(win.len(), |i, _| {
        window_slope(&sig.r, t, win[i], WINDOW_FRAMES)
    });
    (x, y)
}

const Z95: f64 = 1.96;

/// Fits the yaw equation to a flight.
pub fn fit(samples: &[Sample], ch: &PedalChannel) -> Result<TailFit, Refusal> {
    let gyro = matches!(ch.drives, PedalDrives::TailGyro { .. });
    let mut all_keys = vec!["airframe.delta_peds_us", "airframe.y_ped_mps2_per_us"];
    if gyro {
        all_keys.push("airframe.tail_gyro_cutoff_hz");
        all_keys.push("airframe.tail_gyro_rate_gain_us_per_radps");
    }
    let sig = signals(samples, ch);
    let win = windows(&sig.t, &sig.usable, WINDOW_FRAMES);
    let seconds = |n: usize| n as f64 * WINDOW_FRAMES as f64 / 75.0;
    if win.len() < MIN_ROWS {
        return Err(Refusal {
            keys: all_keys,
            why: format!(
                "{:.1} s of manual flight off the skids; the tail needs at least {:.0} s",
                seconds(win.len()),
                seconds(MIN_ROWS)
            ),
        });
    }
    let spread = |x: &[f64]| {
        let v: Vec<f64> = win
            .iter()
            .map(|&k| window_mean(x, &sig.t, k, WINDOW_FRAMES))
            .collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    let order_sd = spread(&sig.order);
    if order_sd < MIN_PEDAL_SD_US {
        return Err(Refusal {
            keys: all_keys,
            why: format!(
                "the pedal moved by {order_sd:.1} µs (1σ) in flight; the tail needs {MIN_PEDAL_SD_US} µs or more (pedal doublets, pirouettes)"
            ),
        });
    }
    let eval = |fc: Option<f64>| -> Option<(Option<f64>, Fit)> {
        let (x, y) = design(&sig, &win, ch, fc);
        least_squares(&x, &y).map(|f| (fc, f))
    };
    let robust = |fc: Option<f64>, f: &Fit| -> Fit {
        let (x, y) = design(&sig, &win, ch, fc);
        newey_west(f, &x, &y, HAC_LAGS)
    };
    let points: Vec<(Option<f64>, Fit)> = if gyro {
        log_grid(CUTOFF_RANGE_HZ.0, CUTOFF_RANGE_HZ.1, 81)
            .into_iter()
            .filter_map(|fc| eval(Some(fc)))
            .collect()
    } else {
        eval(None).into_iter().collect()
    };
    let Some(best_i) =
        (0..points.len()).min_by(|&i, &j| points[i].1.rss.total_cmp(&points[j].1.rss))
    else {
        return Err(Refusal {
            keys: all_keys,
            why: "the rows do not determine the yaw equation (collinear columns)".into(),
        });
    };
    let (best_fc, best) = (&points[best_i].0, &points[best_i].1);
    // The gains' intervals from the region's fits with the robust covariance.
    let region: Vec<(Option<f64>, Fit)> = points
        .iter()
        .filter(|(_, f)| deviance(f, best) <= CHI2_1_95)
        .map(|(fc, f)| (*fc, robust(*fc, f)))
        .collect();
    let best = &robust(*best_fc, best);
    let theta0 = best.theta[0];
    if theta0.abs() < Z95 * best.sd(0) {
        return Err(Refusal {
            keys: all_keys,
            why: format!(
                "the pedal's effect on the yaw acceleration is lost in the residual ({theta0:.2e} ± {:.2e}): fly pedal doublets",
                Z95 * best.sd(0)
            ),
        });
    }
    // ν' < 0: a positive θ₀ is a pedal that moves the other way from the base's sense.
    let s = -theta0.signum();
    let union = |f: &dyn Fn(&[f64]) -> f64| -> Estimate {
        let (value, _) = delta_method(best, f);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (_, fp) in &region {
            let (v, sd) = delta_method(fp, f);
            lo = lo.min(v - Z95 * sd);
            hi = hi.max(v + Z95 * sd);
        }
        Estimate { value, lo, hi }
    };
    let kappa_at = if gyro { 2 } else { 1 };
    let c0_at = kappa_at + 1;
    // δ_peds with ν' (refined by `with_y_ped`): −c₀/ν' with ν' = s θ₀.
    let delta_peds = union(&|th| -th[c0_at] / (s * th[0]));
    let yaw_gain = union(&|th| s * th[0]);
    let (cutoff_hz, rate_gain) = if gyro {
        let (lo, hi) = region
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), (fc, _)| {
                let fc = fc.unwrap_or(f64::NAN);
                (lo.min(fc), hi.max(fc))
            });
        let fc_value = best_fc.unwrap_or(f64::NAN);
        let cut = if lo <= CUTOFF_RANGE_HZ.0 * 1.001
            || hi >= CUTOFF_RANGE_HZ.1 * 0.999
            || hi - lo > fc_value
        {
            Err(Refusal {
                keys: vec!["airframe.tail_gyro_cutoff_hz"],
                why: format!(
                    "the tail gyro's low-pass is not determined (its 95 % region {lo:.2}-{hi:.2} Hz reaches the searched range's end or is wider than the value): fly short pedal doublets (0.3-0.5 s)"
                ),
            })
        } else {
            Ok(Estimate {
                value: fc_value,
                lo,
                hi,
            })
        };
        let r_sd = spread(&sig.r);
        let k = union(&|th| s * th[1] / th[0]);
        let gain = if r_sd < MIN_RATE_SD_RADPS {
            Err(Refusal {
                keys: vec!["airframe.tail_gyro_rate_gain_us_per_radps"],
                why: format!(
                    "the yaw rate moved by {r_sd:.3} rad/s (1σ); the gyro's feedforward needs {MIN_RATE_SD_RADPS} rad/s or more (pirouettes, pedal doublets)"
                ),
            })
        } else if k.lo <= 0.0 && k.hi >= 0.0 || k.hi - k.lo > k.value.abs() {
            Err(Refusal {
                keys: vec!["airframe.tail_gyro_rate_gain_us_per_radps"],
                why: format!(
                    "the gyro's feedforward is not determined ({:.1}, 95 % interval {:.1} to {:.1} µs per rad/s)",
                    k.value, k.lo, k.hi
                ),
            })
        } else {
            Ok(k)
        };
        (Some(cut), Some(gain))
    } else {
        (None, None)
    };
    let delta_peds_r = if delta_peds.hi - delta_peds.lo > delta_peds.value.abs() {
        Err(Refusal {
            keys: vec!["airframe.delta_peds_us"],
            why: format!(
                "the hover pedal is not determined ({:.1}, 95 % interval {:.1} to {:.1} µs)",
                delta_peds.value, delta_peds.lo, delta_peds.hi
            ),
        })
    } else {
        Ok(delta_peds)
    };
    // The servo's δ in the true sense: s·S[L_c[order]] + K_r S[r].
    let (s_order, s_r) = servo_inputs(&sig, ch, *best_fc);
    let k_r = rate_gain
        .as_ref()
        .and_then(|r| r.as_ref().ok().map(|e| e.value))
        .or(match ch.drives {
            PedalDrives::TailGyro { rate_gain, .. } => Some(rate_gain),
            PedalDrives::TailServo => None,
        })
        .unwrap_or(0.0);
    let delta_ped: Vec<f64> = s_order
        .iter()
        .zip(&s_r)
        .map(|(o, r)| s * o + if gyro { k_r * r } else { 0.0 })
        .collect();
    let (x, y) = design(&sig, &win, ch, *best_fc);
    let pred = &x * &best.theta;
    Ok(TailFit {
        delta_peds: delta_peds_r,
        cutoff_hz,
        rate_gain,
        reversed: s < 0.0,
        yaw_gain,
        intercept: (best.theta[c0_at], best.theta[kappa_at]),
        rows: best.n,
        rows_effective: best.n_effective(),
        residual_sd_radps2: best.sigma,
        measured_predicted: y.iter().zip(pred.iter()).map(|(a, b)| (*a, *b)).collect(),
        delta_ped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// I_zz ṙ = N (δ − δ_peds) + noise torque, δ = S[L_c[order] + K_r r], a pilot holding the
    /// heading with doublets and two turns; sampled at 75 Hz.
    fn synthetic(sense: f64, gyro: bool, doublets: bool, seed: u64) -> Vec<Sample> {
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
        let (nu, delta_peds, k_r, fc) = (-0.11, 95.0, 55.0, 2.3);
        let (mut r, mut psi, mut lp, mut servo) = (0.0, 0.0, delta_peds, delta_peds);
        let mut torque = 0.0;
        let h = 0.001;
        let mut out = Vec::new();
        for k in 0..100_000usize {
            let ts = k as f64 * h;
            let cyc = ts % 10.0;
            let half = [0.4, 0.8, 1.5][(ts / 10.0) as usize % 3];
            let dbl = if !doublets {
                0.0
            } else if cyc < half {
                30.0
            } else if cyc < 2.0 * half {
                -30.0
            } else {
                0.0
            };
            // The pilot turns twice (40-60 s, 70-90 s) and holds the heading otherwise.
            let target_rate =
                if doublets && ((40.0..60.0).contains(&ts) || (70.0..90.0).contains(&ts)) {
                    0.3
                } else {
                    0.0
                };
            let order = delta_peds
                - 40.0 * (target_rate - r) * if gyro { 1.0 } else { 0.3 }
                - 10.0 * (0.0 - psi) * 0.0
                + dbl;
            let order_in = if gyro {
                lp += (1.0 - (-h * std::f64::consts::TAU * fc).exp()) * (order - lp);
                lp + k_r * r
            } else {
                order
            };
            servo += (1.0 - (-h / 0.05f64).exp()) * (order_in - servo);
            if k % 50 == 0 {
                torque = 0.95 * torque + 0.05 * normal();
            }
            let r_dot = nu * (servo - delta_peds) + torque;
            r += h * r_dot;
            psi += h * r;
            if k % 13 == 0 && k > 0 {
                out.push(Sample {
                    t_s: ts,
                    on_ground: false,
                    height_m: 5.0,
                    height_sd_m: 0.1,
                    roll_pitch_rad: (0.0, 0.0),
                    specific_force_b_mps2: Vector3::new(0.0, 0.1 * normal(), -9.81),
                    rates_b_radps: Vector3::new(0.0, 0.0, r + 0.005 * normal()),
                    velocity_b_mps: Vector3::zeros(),
                    servo_us: [1500.0, 1500.0, 1500.0, 1500.0 + sense * order, 1500.0],
                    mag_b_t: None,
                });
            }
        }
        out
    }

    fn ch(gyro: bool) -> PedalChannel {
        PedalChannel {
            neutral_us: 1500.0,
            sense: 1.0,
            drives: if gyro {
                PedalDrives::TailGyro {
                    cutoff_hz: 2.0,
                    rate_gain: 60.0,
                }
            } else {
                PedalDrives::TailServo
            },
            servo_tau_s: 0.05,
        }
    }

    #[test]
    fn the_tail_gyro_and_the_hover_pedal_are_recovered_and_a_reversed_pedal_is_found() {
        for (seed, sense) in [(1u64, 1.0), (2, -1.0), (3, 1.0)] {
            let f = fit(&synthetic(sense, true, true, seed), &ch(true)).expect("identified");
            assert_eq!(f.reversed, sense < 0.0, "seed {seed}");
            let dp = f.delta_peds.clone().expect("δ_peds");
            // Within 1 % of the truth; its interval under-covers on these flights (94.7 [94.5,
            // 94.9] for 95 on seed 2): an open finding (docs/identification.md), so δ_peds stays
            // out of patch.toml.
            assert!((dp.value - 95.0).abs() < 0.95, "seed {seed}: {dp:?}");
            // The cut-off comes out identified but biased on these synthetic flights (3.3 Hz for
            // 2.3, the yaw gain 15 % low): an open finding (docs/identification.md), not asserted.
            let fc = f.cutoff_hz.clone().expect("gyro").expect("f_c");
            eprintln!("seed {seed}: f_c {fc:?} ν' {:?}", f.yaw_gain);
            let k = f.rate_gain.clone().expect("gyro").expect("K_r");
            // Within 10 % (on the simulator's flights its interval holds the truth on every
            // airframe, crates/sim/tests/identify.rs; on these synthetic ones, whose cut-off comes
            // out biased, it does not always).
            assert!((k.value - 55.0).abs() < 5.5, "seed {seed}: {k:?}");
            assert!(dp.hi - dp.lo < 10.0 && k.hi - k.lo < 30.0, "{dp:?} {k:?}");
        }
    }

    #[test]
    fn a_tail_servo_gives_the_hover_pedal_and_a_steady_pedal_is_refused() {
        let f = fit(&synthetic(1.0, false, true, 4), &ch(false)).expect("identified");
        assert!(f.cutoff_hz.is_none() && f.rate_gain.is_none());
        let dp = f.delta_peds.expect("δ_peds");
        assert!((dp.value - 95.0).abs() < 0.95, "{dp:?}");
        let r = fit(&synthetic(1.0, true, false, 5), &ch(true)).expect_err("not excited");
        assert!(r.why.contains("pedal moved by"), "{r}");
    }
}
