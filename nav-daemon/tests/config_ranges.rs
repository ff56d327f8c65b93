//! Issue 12, finding 3: every numeric key of the configuration has a physical range
//! (docs/config.md says it and why), and **every value inside the documented ranges gives a working
//! filter and controller**.
//!
//! [`KEYS`] is the documented ranges, written out once more here on purpose: the first test holds
//! the loader to them (each bound accepted, just beyond it refused naming the key), the second
//! draws whole configurations inside them — every key at once, anywhere in its range — and flies
//! the daemon's loop on them: the settings load, the LQR designs, and over the bundled link sample
//! (2 s on the skids, GPS, barometer and magnetometer live) the estimate and its covariance stay
//! finite, the estimate stays where the helicopter stands, and every command stays inside the
//! servo limits.
//!
//! Not drawn: the keys that describe the IMU the sample stream came from (`imu.tick_period_us`,
//! `imu.gain_scales`) — a value other than the unit's own is a different IMU, not a tuning — and
//! the link keys the MCU's must equal (`link.*`, `serial.*`).

use std::path::PathBuf;

use heli_protocol::{SensorFrame, StreamDecoder};
use nav_daemon::navloop::NavLoop;
use toml::Value;

/// How a key is drawn over its range.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Scale {
    /// Uniform.
    Linear,
    /// Log-uniform (both bounds > 0): a range of several decades.
    Log,
    /// Either sign, log-uniform magnitude.
    SignedLog,
}

/// A numeric key, its documented range, how it is drawn.
struct Key {
    path: &'static str,
    lo: f64,
    hi: f64,
    scale: Scale,
}

const fn key(path: &'static str, lo: f64, hi: f64, scale: Scale) -> Key {
    Key {
        path,
        lo,
        hi,
        scale,
    }
}

use Scale::{Linear, Log, SignedLog};

/// The documented ranges (docs/config.md). The trims (`airframe.col_s_us`, `delta_peds_us`,
/// `pwm_neutral_us`) and the covariance bounds are drawn in [`draw`], where their cross-checks
/// are.
const KEYS: &[Key] = &[
    key("airframe.g_mps2", 9.7, 9.9, Linear),
    key("airframe.mass_kg", 0.5, 200.0, Log),
    key("airframe.rotor_radius_m", 0.2, 5.0, Log),
    key("airframe.h_m", 0.02, 1.5, Log),
    key("airframe.x_h_m", -0.5, 0.5, Linear),
    key("airframe.omega_radps", 50.0, 400.0, Log),
    key("airframe.k_beta_nm_per_rad", 0.0, 1000.0, Linear),
    key("airframe.tau_f_s", 0.02, 0.5, Log),
    key("airframe.gamma", 0.5, 15.0, Log),
    key("airframe.i_beta_kgm2", 1e-4, 20.0, Log),
    key("airframe.c_r_kgm2", 0.0, 5.0, Linear),
    key("airframe.tau_s_s", 0.05, 2.0, Log),
    key("airframe.a_lon_rad_per_us", 2e-5, 2e-3, SignedLog),
    key("airframe.b_lat_rad_per_us", 2e-5, 2e-3, SignedLog),
    key("airframe.c_lon_rad_per_us", 2e-5, 2e-3, SignedLog),
    key("airframe.d_lat_rad_per_us", 2e-5, 2e-3, SignedLog),
    key("airframe.k_c_us_per_rad", 400.0, 40_000.0, SignedLog),
    key("airframe.k_d_us_per_rad", 400.0, 40_000.0, SignedLog),
    key("airframe.z_col_mps2_per_us", 1e-3, 0.2, Log),
    key("airframe.col_ge_us", 0.0, 500.0, Linear),
    key("airframe.z_ge_m", 0.05, 5.0, Log),
    key("airframe.y_ped_mps2_per_us", 1e-4, 0.1, Log),
    key("airframe.l_ped_m", 0.1, 5.0, Log),
    key("airframe.h_tail_m", -1.0, 1.0, Linear),
    key("airframe.tau_force_s", 0.05, 100.0, Log),
    key("airframe.tau_torque_s", 0.05, 100.0, Log),
    key("airframe.tau_ground_s", 0.01, 10.0, Log),
    key("airframe.tail_gyro_cutoff_hz", 0.5, 20.0, Log),
    key(
        "airframe.tail_gyro_rate_gain_us_per_radps",
        -1000.0,
        1000.0,
        Linear,
    ),
    key("noise.accel_sigma_mps2", 0.01, 10.0, Log),
    key("noise.gyro_sigma_radps", 1e-4, 1.0, Log),
    key("noise.mag_sigma_ut", 0.01, 20.0, Log),
    key("noise.baro_sigma_m", 0.01, 20.0, Log),
    key("noise.baro_drift_sigma_m", 0.01, 20.0, Log),
    key("noise.gps_pos_sigma_min_m", 0.01, 50.0, Log),
    key("noise.gps_vel_sigma_min_mps", 0.01, 10.0, Log),
    key("noise.imu_accel_density_mps2_per_rthz", 1e-4, 1.0, Log),
    key("noise.imu_gyro_density_radps_per_rthz", 1e-5, 0.1, Log),
    key("noise.q_sigma.position", 0.0, 10.0, Linear),
    key("noise.q_sigma.velocity", 0.0, 50.0, Linear),
    key("noise.q_sigma.attitude", 0.0, 1.0, Linear),
    key("noise.q_sigma.rates", 0.0, 100.0, Linear),
    key("noise.q_sigma.rotor", 0.0, 10.0, Linear),
    key("noise.q_sigma.unknown_force", 0.0, 1000.0, Linear),
    key("noise.q_sigma.unknown_torque", 0.0, 500.0, Linear),
    key("gates.accel", 0.5, 0.999_999_999, Linear),
    key("gates.gyro", 0.5, 0.999_999_999, Linear),
    key("gates.mag", 0.5, 0.999_999_999, Linear),
    key("gates.baro", 0.5, 0.999_999_999, Linear),
    key("gates.gps_pos", 0.5, 0.999_999_999, Linear),
    key("gates.gps_vel", 0.5, 0.999_999_999, Linear),
    key("gates.gps_max_p_acc_m", 1.0, 1000.0, Log),
    key("estimator.history_s", 0.3, 10.0, Log),
    key("estimator.max_aid_silence_s", 0.5, 10.0, Log),
    key("estimator.reinit_after_unhealthy_s", 0.5, 60.0, Log),
    key("imu.rate_hz", 10.0, 1000.0, Log),
    key("control.hover_yaw_deg", -180.0, 180.0, Linear),
    key("control.max_tilt_deg", 1.0, 60.0, Linear),
    key("control.max_distance_m", 1.0, 1000.0, Log),
    key("control.q.position", 1e-3, 1e4, Log),
    key("control.q.velocity", 1e-3, 1e4, Log),
    key("control.q.attitude", 1e-3, 1e4, Log),
    key("control.q.rates", 1e-3, 1e4, Log),
    key("control.q.rotor", 0.0, 1e4, Linear),
    key("control.r.lat", 1e-8, 1.0, Log),
    key("control.r.lon", 1e-8, 1.0, Log),
    key("control.r.col", 1e-8, 1.0, Log),
    key("control.r.ped", 1e-8, 1.0, Log),
];

/// The noise groups and the largest σ of each (`p0_sigma`, `p_min_sigma`, `p_max_sigma`).
const GROUPS: [(&str, f64); 7] = [
    ("position", 1e5),
    ("velocity", 1000.0),
    ("attitude", 2.0),
    ("rates", 100.0),
    ("rotor", 10.0),
    ("unknown_force", 1e4),
    ("unknown_torque", 1e4),
];

fn shipped() -> Value {
    nav_daemon::settings::shipped_text()
        .parse::<toml::Table>()
        .map(Value::Table)
        .expect("the shipped file is TOML")
}

/// Sets `path` (dotted; tables created as needed) to `v`.
fn set(doc: &mut Value, path: &str, v: Value) {
    let mut parts: Vec<&str> = path.split('.').collect();
    let last = parts.pop().expect("a key");
    let mut t = doc;
    for p in parts {
        t = t
            .as_table_mut()
            .expect("a table")
            .entry(p)
            .or_insert_with(|| Value::Table(toml::Table::new()));
    }
    t.as_table_mut()
        .expect("a table")
        .insert(last.to_owned(), v);
}

fn write(doc: &Value, name: &str) -> PathBuf {
    let path = std::env::temp_dir().join(format!(
        "heli-config-ranges-{}-{name}.toml",
        std::process::id()
    ));
    std::fs::write(&path, toml::to_string(doc).expect("serialises")).expect("write");
    path
}

/// `u` in [0, 1] onto the key's range.
fn value(k: &Key, u: f64, sign: bool) -> f64 {
    let log = |lo: f64, hi: f64| (lo.ln() + u * (hi / lo).ln()).exp().clamp(lo, hi);
    match k.scale {
        Linear => k.lo + u * (k.hi - k.lo),
        Log => log(k.lo, k.hi),
        SignedLog => {
            let m = log(k.lo, k.hi);
            if sign {
                -m
            } else {
                m
            }
        }
    }
}

/// The shipped file with `k` set to `v`.
fn with(k: &Key, v: f64) -> Value {
    let mut doc = shipped();
    set(&mut doc, k.path, Value::Float(v));
    doc
}

#[test]
fn every_documented_bound_is_the_loaders() {
    for (i, k) in KEYS.iter().enumerate() {
        for (side, bound) in [("lo", k.lo), ("hi", k.hi)] {
            let inside = if k.scale == SignedLog && side == "lo" {
                -bound
            } else {
                bound
            };
            let path = write(&with(k, inside), &format!("bound-{i}-{side}"));
            let loaded = nav_daemon::settings::load(Some(&path), None);
            let _ = std::fs::remove_file(&path);
            // At its bound, with the paper's other values, a key may still be refused by the
            // combination check (a CG 0.5 m off needs more cyclic than the paper's); never by its
            // own range.
            if let Err(e) = loaded {
                let m = e.to_string();
                assert!(
                    m.contains("hover trim"),
                    "{} = {inside} (its documented {side} bound) refused: {m}",
                    k.path
                );
            }
            // Just beyond the bound: refused, naming the key.
            let step = (k.hi - k.lo) * 1e-3;
            let beyond = match (k.scale, side) {
                (SignedLog, "lo") => k.lo * 0.99,
                (_, "lo") => k.lo - step.max(k.lo.abs() * 1e-3),
                _ => k.hi + step.max(k.hi.abs() * 1e-3),
            };
            // g's and the probabilities' neighbourhoods are narrow: one step of the range.
            let path = write(&with(k, beyond), &format!("beyond-{i}-{side}"));
            let loaded = nav_daemon::settings::load(Some(&path), None);
            let _ = std::fs::remove_file(&path);
            match loaded {
                Ok(_) => panic!("{} = {beyond} (beyond its {side} bound) accepted", k.path),
                Err(e) => assert!(
                    e.to_string().contains(&format!("{}: expected", k.path)),
                    "{} = {beyond}: the error does not name the key: {e}",
                    k.path
                ),
            }
        }
    }
}

/// One configuration inside every range: `u` (one number in [0, 1] per key, then the trims' and
/// the covariance bounds') and `signs`.
fn draw(u: &[f64], signs: &[bool]) -> Value {
    let mut doc = shipped();
    let mut next = u.iter().copied();
    let mut sign = signs.iter().copied();
    let mut take = || next.next().expect("enough draws");
    for k in KEYS {
        let v = value(k, take(), sign.next().unwrap_or(false));
        set(&mut doc, k.path, Value::Float(v));
    }
    // Trims: a neutral anywhere the MCU's pulses allow, channels reversed or not, and the hover
    // collective and pedal inside the commanded limits with a tenth to spare (the loader's
    // cross-check, documented with col_s_us and delta_peds_us).
    // The neutral is drawn where the controller's fixed commands (the paper's offsets from it: the
    // collective +100 µs on the skids, the throttle +700 µs in flight) stay inside 1000-2000 µs, the
    // loader's cross-check on airframe.pwm_neutral_us.
    let mut neutral = [0.0; 5];
    let mut reversed = [false; 5];
    for k in 0..5 {
        reversed[k] = sign.next().unwrap_or(false);
        let reach = [0.0, 0.0, 100.0, 0.0, 700.0][k];
        let lo = if reversed[k] { 1000.0 + reach } else { 1000.0 };
        let hi = if reversed[k] { 2000.0 } else { 2000.0 - reach };
        neutral[k] = lo + (hi - lo) * take();
    }
    set(
        &mut doc,
        "airframe.pwm_neutral_us",
        Value::Array(neutral.iter().map(|&x| Value::Float(x)).collect()),
    );
    set(
        &mut doc,
        "airframe.pwm_reversed",
        Value::Array(reversed.iter().map(|&b| Value::Boolean(b)).collect()),
    );
    let sense = |k: usize| if reversed[k] { -1.0 } else { 1.0 };
    // The hover height's ground effect is tiny at 3 m for most Z_GE, not for all: the collective's
    // trim is drawn as the width at the hover, then converted.
    let (z_ge, col_ge) = {
        let a = doc["airframe"].as_table().expect("airframe");
        (
            a["z_ge_m"].as_float().expect("z_ge"),
            a["col_ge_us"].as_float().expect("col_ge"),
        )
    };
    let ge = (-3.0 / z_ge).exp() * col_ge;
    let col_width = 1110.0 + 780.0 * take();
    set(
        &mut doc,
        "airframe.col_s_us",
        Value::Float(sense(2) * (col_width - neutral[2]) + ge),
    );
    let ped_width = 1110.0 + 780.0 * take();
    set(
        &mut doc,
        "airframe.delta_peds_us",
        Value::Float(sense(3) * (ped_width - neutral[3])),
    );
    // Covariance bounds per group: p_min ≤ p0 ≤ p_max, each in [1e-6, ceiling], log-uniform.
    for (name, ceiling) in GROUPS {
        let mut three = [take(), take(), take()].map(|x| {
            (1e-6f64.ln() + x * (ceiling / 1e-6f64).ln())
                .exp()
                .clamp(1e-6, ceiling)
        });
        three.sort_by(f64::total_cmp);
        if three[0] == three[2] {
            three[2] *= 1.0 + 1e-9;
        }
        set(
            &mut doc,
            &format!("noise.p_min_sigma.{name}"),
            Value::Float(three[0]),
        );
        set(
            &mut doc,
            &format!("noise.p0_sigma.{name}"),
            Value::Float(three[1]),
        );
        set(
            &mut doc,
            &format!("noise.p_max_sigma.{name}"),
            Value::Float(three[2]),
        );
    }
    // Delays: anywhere from 0 to below the history (and at most 1 s).
    let history = doc["estimator"]["history_s"].as_float().expect("history");
    for d in ["imu_s", "mag_s", "baro_s", "gps_s"] {
        let hi = (history * 0.99).min(1.0);
        set(&mut doc, &format!("delays.{d}"), Value::Float(take() * hi));
    }
    doc
}

/// Draws a key consumes beyond [`KEYS`]: 5 neutrals, 2 trims, 3 per group, 4 delays.
const EXTRA_DRAWS: usize = 5 + 2 + 3 * GROUPS.len() + 4;

const SAMPLE: &[u8] = include_bytes!("../../tests/data/sample-link.bin");

/// SplitMix64: the draws are the same on every run (a failure is reproducible from its case).
struct Draws(u64);

impl Draws {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Configurations drawn (each key independently over its whole range).
const CASES: u64 = 256;

/// Every configuration drawn inside the ranges either flies — the settings load, the LQR designs,
/// the loop runs the sample with a finite estimate and covariance, standing still, every command
/// inside the servo limits — or is refused by the loader's documented combination check (the hover
/// trim exists and lies inside the servo travel), with the keys that set it. Nothing accepted fails
/// later.
#[test]
fn every_configuration_inside_the_ranges_flies_or_is_refused_naming_its_keys() {
    let mut rng = Draws(0x1234_5678);
    let mut decoder = StreamDecoder::<SensorFrame>::new();
    let frames: Vec<SensorFrame> = decoder.feed(SAMPLE).filter_map(Result::ok).collect();
    let (mut flown, mut refused) = (0, 0);
    for case in 0..CASES {
        let u: Vec<f64> = (0..KEYS.len() + EXTRA_DRAWS).map(|_| rng.unit()).collect();
        let signs: Vec<bool> = (0..KEYS.len() + 5).map(|_| rng.unit() < 0.5).collect();
        let doc = draw(&u, &signs);
        let path = write(&doc, &format!("draw-{case}"));
        let settings = nav_daemon::settings::load(Some(&path), None);
        let _ = std::fs::remove_file(&path);
        let settings = match settings {
            Ok(s) => s,
            Err(e) => {
                let m = e.to_string();
                assert!(
                    m.contains(": airframe") && m.contains("hover trim"),
                    "case {case}: refused inside the ranges, not by the trim check: {m}\n{doc}"
                );
                refused += 1;
                continue;
            }
        };
        let autopilot = nav_daemon::autopilot::from_settings(&settings)
            .unwrap_or_else(|e| panic!("case {case}: accepted, then {e}\n{doc}"));
        let mut nav =
            NavLoop::new(settings.ekf, settings.measure, autopilot).with_pedal(settings.pedal);
        for f in &frames {
            if let Some(c) = nav.on_frame(f).command {
                for w in c.servo_us {
                    assert!(
                        w == 0 || (1000..=2000).contains(&w),
                        "case {case}: servo width {w}\n{doc}"
                    );
                }
            }
        }
        let filter = nav.filter();
        let x = filter.state().as_vector();
        assert!(
            x.iter().all(|v| v.is_finite()),
            "case {case}: state {x}\n{doc}"
        );
        let p = filter.covariance();
        assert!(
            (0..p.nrows()).all(|i| p[(i, i)].is_finite() && p[(i, i)] >= 0.0),
            "case {case}: covariance diagonal\n{doc}"
        );
        // The sample stands still on its skids: the estimate stays there.
        let v = filter.state().velocity_ned();
        assert!(
            v.norm() < 2.0,
            "case {case}: velocity {v} m/s on the skids\n{doc}"
        );
        flown += 1;
    }
    println!(
        "{CASES} configurations drawn inside the ranges: {flown} flown, {refused} refused by the hover-trim check"
    );
    assert!(flown > 0, "no configuration drawn was accepted");
}
