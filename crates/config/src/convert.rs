//! From the raw file to [`DaemonConfig`]: types, ranges, required keys, defaults, cross-checks.

use std::path::Path;

use heli_ekf::aids::Source;
use heli_ekf::filter::{EkfConfig, MagReference, NotchConfig, NOTCH_BANDWIDTH_HZ, NOTCH_CENTRE_HZ};
use heli_ekf::process::{ImuInputNoise, ProcessModel};
use heli_model::controls::THROTTLE;
use heli_model::state as s;
use heli_model::{ParamError, Parameters};
use heli_sensors::gx1::{GainScales, TickPeriod};
use nalgebra::Matrix3;
use toml::Value;

use crate::check::{show, Ctx, Num, Rule};
use crate::raw::{self, Leaf, RawFile};
use crate::{
    BaroConfig, BaroReference, ConfigError, ControlConfig, DaemonConfig, LinkConfig,
    LqrInputWeights, MagCalibration, PwmLimits, SensorDelays, SerialConfig, KNOWN_BAUDS,
    MCU_COMMAND_TIMEOUT_MS, SERVO_CHANNELS, SERVO_CHANNEL_NAMES,
};

type R<T> = Result<T, ConfigError>;

/// Unit words used in expectations.
mod unit {
    pub const KG: &str = "kilograms";
    pub const M: &str = "metres";
    pub const S: &str = "seconds";
    pub const US: &str = "microseconds";
    pub const HZ: &str = "hertz";
    pub const RADPS: &str = "rad/s";
    pub const KGM2: &str = "kg·m²";
    pub const RAD_PER_US: &str = "rad per µs";
    pub const US_PER_RAD: &str = "µs per rad";
    pub const MPS2_PER_US: &str = "m/s² per µs";
    pub const DEG: &str = "degrees";
    pub const PA: &str = "pascals";
}

const fn num(rule: Rule, unit: &'static str) -> Num {
    Num::new(rule, unit)
}

pub(crate) fn convert(raw: &RawFile, path: &Path) -> R<DaemonConfig> {
    let cx = Ctx { path };
    let params = airframe(cx, raw.airframe.as_ref())?;
    let pedal = pedal(cx, raw.airframe.as_ref())?;
    let mut ekf = EkfConfig::paper_defaults(ProcessModel::Helicopter);
    ekf.params = params;
    estimator(cx, raw.estimator.as_ref(), &mut ekf)?;
    noise(cx, raw.noise.as_ref(), &mut ekf)?;
    gates(cx, raw.gates.as_ref(), &mut ekf)?;
    let (gains, tick_period) = imu(cx, raw.imu.as_ref(), &mut ekf)?;
    let delays = delays(cx, raw.delays.as_ref(), ekf.history_s)?;
    let serial = serial(cx, raw.serial.as_ref())?;
    let link = link(cx, raw.link.as_ref())?;
    let control = control(cx, raw.control.as_ref(), &link, &ekf.params)?;
    let baro = baro(cx, raw.baro.as_ref())?;
    let mag_calibration = magnetometer(cx, raw.magnetometer.as_ref())?;
    let telemetry = crate::telemetry::telemetry(cx, raw.telemetry.as_ref())?;
    Ok(DaemonConfig {
        mag_calibration,
        pedal,
        ekf,
        delays,
        gains,
        tick_period,
        serial,
        link,
        control,
        baro,
        telemetry,
        source_path: path.to_owned(),
    })
}

/// `[magnetometer]`: hard-iron offset (body axes, the field the airframe adds, µT) and soft-iron
/// matrix (calibrated = S · (raw − b)); the identity and 0 by default.
fn magnetometer(cx: Ctx<'_>, m: Option<&raw::RawMagnetometer>) -> R<MagCalibration> {
    let mut out = MagCalibration::default();
    let Some(m) = m else { return Ok(out) };
    if let Some(v) = &m.hard_iron_ut {
        let key = "magnetometer.hard_iron_ut";
        let ut: [f64; 3] = cx.array(key, v, "numbers of µT (x, y, z body axes)", |k, x| {
            cx.number(k, x, num(Rule::Range(-200.0, 200.0), "µT"))
        })?;
        out.hard_iron_t = nalgebra::Vector3::from(ut) * 1e-6;
    }
    if let Some(v) = &m.soft_iron {
        let key = "magnetometer.soft_iron";
        let expected =
            "a 3×3 matrix ([[s11, s12, s13], [s21, s22, s23], [s31, s32, s33]]) with a diagonal of 0.5 to 2 and off-diagonals within ±0.5";
        let rows: [[f64; 3]; 3] = cx.array(key, v, "rows of 3 numbers", |k, row| {
            cx.array(k, row, "numbers", |k, x| {
                cx.number(k, x, num(Rule::Finite, ""))
            })
        })?;
        let s = Matrix3::from_fn(|i, j| rows[i][j]);
        let ok = (0..3).all(|i| {
            (0..3).all(|j| match i == j {
                true => (0.5..=2.0).contains(&s[(i, j)]),
                false => s[(i, j)].abs() <= 0.5,
            })
        }) && s.determinant().abs() > 0.1;
        if !ok {
            return Err(cx.invalid(key, expected, show(v)));
        }
        out.soft_iron = s;
    }
    Ok(out)
}

/// `airframe.pedal_drives` (`"tail-gyro"`, the default, or `"tail-servo"`) and the gyro's
/// `tail_gyro_cutoff_hz` (0.5–20) and `tail_gyro_rate_gain_us_per_radps` (±1000).
fn pedal(cx: Ctx<'_>, a: Option<&raw::RawAirframe>) -> R<heli_model::PedalInput> {
    use heli_model::PedalInput;
    let Some(a) = a else {
        return Ok(PedalInput::PAPER);
    };
    let PedalInput::TailGyro {
        cutoff_hz,
        rate_gain,
    } = PedalInput::PAPER
    else {
        return Ok(PedalInput::PAPER);
    };
    let cutoff_hz = cx.opt_number(
        "airframe.tail_gyro_cutoff_hz",
        &a.tail_gyro_cutoff_hz,
        cutoff_hz,
        num(Rule::Range(0.5, 20.0), "Hz"),
    )?;
    let rate_gain = cx.opt_number(
        "airframe.tail_gyro_rate_gain_us_per_radps",
        &a.tail_gyro_rate_gain_us_per_radps,
        rate_gain,
        num(Rule::Range(-1000.0, 1000.0), "µs per rad/s"),
    )?;
    let key = "airframe.pedal_drives";
    let expected =
        "\"tail-gyro\" (the width is a tail gyro's order) or \"tail-servo\" (the servo's position)";
    match &a.pedal_drives {
        None => Ok(PedalInput::TailGyro {
            cutoff_hz,
            rate_gain,
        }),
        Some(v) => match cx.string(key, v, expected)? {
            "tail-gyro" => Ok(PedalInput::TailGyro {
                cutoff_hz,
                rate_gain,
            }),
            "tail-servo" => Ok(PedalInput::TailServo),
            _ => Err(cx.invalid(key, expected, show(v))),
        },
    }
}

/// `[airframe]`: required, every key required.
fn airframe(cx: Ctx<'_>, a: Option<&raw::RawAirframe>) -> R<Parameters> {
    let Some(a) = a else {
        return Err(cx.missing(
            "airframe",
            "the [airframe] section with every airframe parameter (see docs/config.md)",
        ));
    };
    let req = |key: &str, v: &Leaf, n: Num| cx.req_number(&format!("airframe.{key}"), v, n);
    use Rule::*;
    let p = Parameters {
        g: req("g_mps2", &a.g_mps2, num(Range(9.7, 9.9), "m/s²"))?,
        mass: req("mass_kg", &a.mass_kg, num(Range(0.5, 200.0), unit::KG))?,
        inertia: inertia(cx, &a.inertia_kgm2)?,
        rotor_radius: req(
            "rotor_radius_m",
            &a.rotor_radius_m,
            num(Range(0.2, 5.0), unit::M),
        )?,
        h: req("h_m", &a.h_m, num(Range(0.02, 1.5), unit::M))?,
        x_h: req("x_h_m", &a.x_h_m, num(Range(-0.5, 0.5), unit::M))?,
        omega: req(
            "omega_radps",
            &a.omega_radps,
            num(Range(50.0, 400.0), unit::RADPS),
        )?,
        k_beta: req(
            "k_beta_nm_per_rad",
            &a.k_beta_nm_per_rad,
            num(Range(0.0, 1000.0), "N·m per rad"),
        )?,
        tau_f: req("tau_f_s", &a.tau_f_s, num(Range(0.02, 0.5), unit::S))?,
        gamma: req("gamma", &a.gamma, num(Range(0.5, 15.0), ""))?,
        i_beta: req(
            "i_beta_kgm2",
            &a.i_beta_kgm2,
            num(Range(1e-4, 20.0), unit::KGM2),
        )?,
        c_r: req("c_r_kgm2", &a.c_r_kgm2, num(Range(0.0, 5.0), unit::KGM2))?,
        tau_s: req("tau_s_s", &a.tau_s_s, num(Range(0.05, 2.0), unit::S))?,
        a_lon: req(
            "a_lon_rad_per_us",
            &a.a_lon_rad_per_us,
            num(Magnitude(2e-5, 2e-3), unit::RAD_PER_US),
        )?,
        b_lat: req(
            "b_lat_rad_per_us",
            &a.b_lat_rad_per_us,
            num(Magnitude(2e-5, 2e-3), unit::RAD_PER_US),
        )?,
        c_lon: req(
            "c_lon_rad_per_us",
            &a.c_lon_rad_per_us,
            num(Magnitude(2e-5, 2e-3), unit::RAD_PER_US),
        )?,
        d_lat: req(
            "d_lat_rad_per_us",
            &a.d_lat_rad_per_us,
            num(Magnitude(2e-5, 2e-3), unit::RAD_PER_US),
        )?,
        k_c: req(
            "k_c_us_per_rad",
            &a.k_c_us_per_rad,
            num(Magnitude(400.0, 40_000.0), unit::US_PER_RAD),
        )?,
        k_d: req(
            "k_d_us_per_rad",
            &a.k_d_us_per_rad,
            num(Magnitude(400.0, 40_000.0), unit::US_PER_RAD),
        )?,
        z_col: req(
            "z_col_mps2_per_us",
            &a.z_col_mps2_per_us,
            num(Range(1e-3, 0.2), unit::MPS2_PER_US),
        )?,
        col_s: req(
            "col_s_us",
            &a.col_s_us,
            num(Range(-1000.0, 1000.0), unit::US),
        )?,
        col_ge: req("col_ge_us", &a.col_ge_us, num(Range(0.0, 500.0), unit::US))?,
        z_ge: req("z_ge_m", &a.z_ge_m, num(Range(0.05, 5.0), unit::M))?,
        z_ground: req(
            "z_ground_m",
            &a.z_ground_m,
            num(Range(-100.0, 100.0), unit::M),
        )?,
        y_ped: req(
            "y_ped_mps2_per_us",
            &a.y_ped_mps2_per_us,
            num(Range(1e-4, 0.1), unit::MPS2_PER_US),
        )?,
        l_ped: req("l_ped_m", &a.l_ped_m, num(Range(0.1, 5.0), unit::M))?,
        h_tail: req("h_tail_m", &a.h_tail_m, num(Range(-1.0, 1.0), unit::M))?,
        delta_peds: req(
            "delta_peds_us",
            &a.delta_peds_us,
            num(Range(-1000.0, 1000.0), unit::US),
        )?,
        tau_force: req(
            "tau_force_s",
            &a.tau_force_s,
            num(Range(0.05, 100.0), unit::S),
        )?,
        tau_torque: req(
            "tau_torque_s",
            &a.tau_torque_s,
            num(Range(0.05, 100.0), unit::S),
        )?,
        tau_ground: req(
            "tau_ground_s",
            &a.tau_ground_s,
            num(Range(0.01, 10.0), unit::S),
        )?,
        pwm_neutral_us: {
            let key = "airframe.pwm_neutral_us";
            let what = "pulse widths in µs (lat, lon, col, ped, throttle), each from 500 to 2500";
            let v = a
                .pwm_neutral_us
                .as_ref()
                .ok_or_else(|| cx.missing(key, format!("an array of 5 {what}")))?;
            cx.array(key, v, what, |k, x| {
                cx.number(k, x, num(Range(500.0, 2500.0), unit::US))
            })?
        },
        pwm_reversed: match &a.pwm_reversed {
            None => [false; 5],
            Some(v) => {
                let key = "airframe.pwm_reversed";
                let what = "booleans (lat, lon, col, ped, throttle): true where the width moves the other way";
                cx.array(key, v, what, |k, x| match x {
                    Value::Boolean(b) => Ok(*b),
                    other => Err(cx.invalid(k, "true or false", show(other))),
                })?
            }
        },
    };
    // The model's own check, as a backstop (every key above is already checked more tightly).
    p.validate().map_err(|e| {
        let (key, expected) = match e {
            ParamError::NotFinite(n) => (n, "a finite value"),
            ParamError::NotPositive(n) => (n, "a positive value"),
            ParamError::InertiaNotPositiveDefinite => (
                "inertia",
                "a symmetric positive-definite 3×3 matrix of kg·m²",
            ),
        };
        cx.invalid(
            &format!("airframe.{}", airframe_key(key)),
            expected,
            "a value the model refuses",
        )
    })?;
    Ok(p)
}

/// The file's key for a `Parameters` field name.
fn airframe_key(field: &str) -> &str {
    match field {
        "g" => "g_mps2",
        "mass" => "mass_kg",
        "inertia" => "inertia_kgm2",
        "omega" => "omega_radps",
        "gamma" => "gamma",
        "i_beta" => "i_beta_kgm2",
        "z_ge" => "z_ge_m",
        "tau_f" => "tau_f_s",
        "tau_s" => "tau_s_s",
        "tau_force" => "tau_force_s",
        "tau_torque" => "tau_torque_s",
        "tau_ground" => "tau_ground_s",
        other => other,
    }
}

/// `airframe.inertia_kgm2`: [[Ixx, Ixy, Ixz], [Iyx, Iyy, Iyz], [Izx, Izy, Izz]], symmetric positive
/// definite.
fn inertia(cx: Ctx<'_>, v: &Leaf) -> R<Matrix3<f64>> {
    let key = "airframe.inertia_kgm2";
    let expected = "a symmetric 3×3 matrix of kg·m² ([[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]]) whose principal moments are from 0.001 to 500 kg·m²";
    let v = v.as_ref().ok_or_else(|| cx.missing(key, expected))?;
    let rows: [[f64; 3]; 3] = cx.array(key, v, "rows of 3 numbers of kg·m²", |k, row| {
        cx.array(k, row, "numbers of kg·m²", |k, x| {
            cx.number(k, x, num(Rule::Finite, unit::KGM2))
        })
    })?;
    let m = Matrix3::from_fn(|i, j| rows[i][j]);
    let symmetric = (m - m.transpose()).amax() <= 1e-12 * m.amax();
    // Principal moments of a 0.5-200 kg helicopter: a 0.5 kg one has ~0.005 kg·m² in roll, a
    // 200 kg one ~100 kg·m² in yaw.
    let principal = m.symmetric_eigenvalues();
    let moments_ok = principal.iter().all(|v| (1e-3..=500.0).contains(v));
    if !symmetric || !moments_ok || m.cholesky().is_none() {
        return Err(cx.invalid(key, expected, show(v)));
    }
    Ok(m)
}

/// `[estimator]`.
fn estimator(cx: Ctx<'_>, e: Option<&raw::RawEstimator>, ekf: &mut EkfConfig) -> R<()> {
    let Some(e) = e else { return Ok(()) };
    if let Some(v) = &e.process_model {
        let key = "estimator.process_model";
        let expected = "\"helicopter\" or \"kinematic\"";
        ekf.process_model = match cx.string(key, v, expected)? {
            "helicopter" => ProcessModel::Helicopter,
            "kinematic" => ProcessModel::Kinematic,
            _ => return Err(cx.invalid(key, expected, show(v))),
        };
    }
    ekf.history_s = cx.opt_number(
        "estimator.history_s",
        &e.history_s,
        ekf.history_s,
        num(Rule::Range(0.3, 10.0), unit::S),
    )?;
    // Above the GPS's period (0.25 s) and a few gated fixes; beyond 10 s an estimate on the IMU
    // and the model alone would pass for healthy.
    ekf.max_aid_silence_s = cx.opt_number(
        "estimator.max_aid_silence_s",
        &e.max_aid_silence_s,
        ekf.max_aid_silence_s,
        num(Rule::Range(0.5, 10.0), unit::S),
    )?;
    // A re-initialisation needs a few frames to tell (0.5 s); beyond a minute the pilot has long
    // had the helicopter.
    ekf.reinit_after_unhealthy_s = cx.opt_number(
        "estimator.reinit_after_unhealthy_s",
        &e.reinit_after_unhealthy_s,
        ekf.reinit_after_unhealthy_s,
        num(Rule::Range(0.5, 60.0), unit::S),
    )?;
    if let Some(v) = &e.mag_reference_ut {
        let key = "estimator.mag_reference_ut";
        let expected =
            "\"wmm\", [north, east, down] in µT with a magnitude from 10 to 100 µT, or \"learn\"";
        ekf.mag_reference = match v {
            Value::String(s) if s == "wmm" => MagReference::Wmm,
            Value::String(s) if s == "learn" => MagReference::Learn,
            Value::Array(_) => {
                let ut: [f64; 3] =
                    cx.array(key, v, "numbers of µT (north, east, down)", |k, x| {
                        cx.number(k, x, num(Rule::Finite, "µT"))
                    })?;
                let field = nalgebra::Vector3::from(ut);
                if !(10.0..=100.0).contains(&field.norm()) {
                    return Err(cx.invalid(key, expected, show(v)));
                }
                MagReference::Fixed(field * 1e-6)
            }
            other => return Err(cx.invalid(key, expected, show(other))),
        };
    }
    Ok(())
}

/// The state groups of `[noise.*]`: name, first index, length, unit of a standard deviation.
const GROUPS: [(&str, usize, usize); 7] = [
    ("position", s::X, 3),
    ("velocity", s::U, 3),
    ("attitude", s::Q0, 4),
    ("rates", s::P, 3),
    ("rotor", s::A, 4),
    ("unknown_force", s::FUX, 3),
    ("unknown_torque", s::GUX, 3),
];

fn group_leaf<'a>(g: &'a raw::RawGroups, name: &str) -> &'a Leaf {
    match name {
        "position" => &g.position,
        "velocity" => &g.velocity,
        "attitude" => &g.attitude,
        "rates" => &g.rates,
        "rotor" => &g.rotor,
        "unknown_force" => &g.unknown_force,
        _ => &g.unknown_torque,
    }
}

/// Unit of a group's standard deviation, for the messages.
fn group_unit(name: &str) -> &'static str {
    match name {
        "position" => "metres",
        "velocity" => "m/s",
        "attitude" => "quaternion units",
        "rates" => "rad/s",
        "rotor" => "rad",
        "unknown_force" => "newtons",
        _ => "N·m",
    }
}

/// The largest σ a group may be given (docs/config.md): a process noise (`per_root_s`) beyond
/// what any small helicopter's state can change by in a second, or a standard deviation beyond
/// anything the state can be (a quaternion component lies in ±1).
fn group_ceiling(name: &str, per_root_s: bool) -> f64 {
    match (name, per_root_s) {
        ("position", true) => 10.0,
        ("velocity", true) => 50.0,
        ("attitude", true) => 1.0,
        ("rates", true) => 100.0,
        ("rotor", true) => 10.0,
        ("unknown_force", true) => 1000.0,
        (_, true) => 500.0,
        ("position", false) => 1e5,
        ("velocity", false) => 1000.0,
        ("attitude", false) => 2.0,
        ("rates", false) => 100.0,
        ("rotor", false) => 10.0,
        ("unknown_force", false) => 1e4,
        (_, false) => 1e4,
    }
}

/// One `[noise.<table>]`: one value per group into `vector` (the default stays where absent).
fn groups(
    cx: Ctx<'_>,
    table: &str,
    g: Option<&raw::RawGroups>,
    vector: &mut heli_ekf::update::Vector,
    rule: Rule,
    per_root_s: bool,
) -> R<()> {
    let Some(g) = g else { return Ok(()) };
    for (name, first, len) in GROUPS {
        let unit = if per_root_s {
            match name {
                "position" => "metres per √s",
                "velocity" => "m/s per √s",
                "attitude" => "quaternion units per √s",
                "rates" => "rad/s per √s",
                "rotor" => "rad per √s",
                "unknown_force" => "newtons per √s",
                _ => "N·m per √s",
            }
        } else {
            group_unit(name)
        };
        let key = format!("noise.{table}.{name}");
        // Every group's σ has a physical ceiling: beyond it the filter is blind (a process noise
        // of 1e200 froze the estimate at 0 while it said it was healthy).
        let ceiling = group_ceiling(name, per_root_s);
        // …and a floor for a standard deviation: 10⁻⁶ of its unit (squared, 10⁻¹² still adds to
        // a covariance without vanishing in f64).
        let rule = match rule {
            Rule::NonNegative => Rule::Range(0.0, ceiling),
            Rule::Positive => Rule::Range(1e-6, ceiling),
            other => other,
        };
        if let Some(v) = group_leaf(g, name) {
            let x = cx.number(&key, v, num(rule, unit))?;
            for i in first..first + len {
                vector[i] = x;
            }
        }
    }
    Ok(())
}

/// The range of a `[noise]` scalar (docs/config.md).
fn noise_range(key: &str) -> (f64, f64) {
    match key {
        "accel_sigma_mps2" => (0.01, 10.0),
        "gyro_sigma_radps" => (1e-4, 1.0),
        "mag_sigma_ut" => (0.01, 20.0),
        "baro_sigma_m" => (0.01, 20.0),
        "baro_drift_sigma_m" => (0.01, 20.0),
        "gps_pos_sigma_min_m" => (0.01, 50.0),
        "gps_vel_sigma_min_mps" => (0.01, 10.0),
        "imu_accel_density_mps2_per_rthz" => (1e-4, 1.0),
        _ => (1e-5, 0.1),
    }
}

/// `[noise]`.
fn noise(cx: Ctx<'_>, n: Option<&raw::RawNoise>, ekf: &mut EkfConfig) -> R<()> {
    let Some(n) = n else { return Ok(()) };
    // Each σ from what the best sensor of its kind achieves (a σ of 1e-300 squared is 0, a
    // division by zero) to what no usable one exceeds.
    let pos = |key: &str, v: &Leaf, default: f64, unit: &'static str| {
        let (lo, hi) = noise_range(key);
        cx.opt_number(
            &format!("noise.{key}"),
            v,
            default,
            num(Rule::Range(lo, hi), unit),
        )
    };
    ekf.accel_sigma_mps2 = pos(
        "accel_sigma_mps2",
        &n.accel_sigma_mps2,
        ekf.accel_sigma_mps2,
        "m/s²",
    )?;
    ekf.gyro_sigma_radps = pos(
        "gyro_sigma_radps",
        &n.gyro_sigma_radps,
        ekf.gyro_sigma_radps,
        unit::RADPS,
    )?;
    ekf.mag_sigma_t = 1e-6 * pos("mag_sigma_ut", &n.mag_sigma_ut, ekf.mag_sigma_t * 1e6, "µT")?;
    ekf.baro_sigma_m = pos("baro_sigma_m", &n.baro_sigma_m, ekf.baro_sigma_m, unit::M)?;
    ekf.baro_drift_sigma_m = pos(
        "baro_drift_sigma_m",
        &n.baro_drift_sigma_m,
        ekf.baro_drift_sigma_m,
        unit::M,
    )?;
    ekf.gps_pos_sigma_min_m = pos(
        "gps_pos_sigma_min_m",
        &n.gps_pos_sigma_min_m,
        ekf.gps_pos_sigma_min_m,
        unit::M,
    )?;
    ekf.gps_vel_sigma_min_mps = pos(
        "gps_vel_sigma_min_mps",
        &n.gps_vel_sigma_min_mps,
        ekf.gps_vel_sigma_min_mps,
        "m/s",
    )?;
    ekf.imu_input_noise = ImuInputNoise {
        accel_density: pos(
            "imu_accel_density_mps2_per_rthz",
            &n.imu_accel_density_mps2_per_rthz,
            ekf.imu_input_noise.accel_density,
            "m/s² per √Hz",
        )?,
        gyro_density: pos(
            "imu_gyro_density_radps_per_rthz",
            &n.imu_gyro_density_radps_per_rthz,
            ekf.imu_input_noise.gyro_density,
            "rad/s per √Hz",
        )?,
    };
    groups(
        cx,
        "q_sigma",
        n.q_sigma.as_ref(),
        &mut ekf.q_sigma,
        Rule::NonNegative,
        true,
    )?;
    groups(
        cx,
        "p0_sigma",
        n.p0_sigma.as_ref(),
        &mut ekf.p0_sigma,
        Rule::Positive,
        false,
    )?;
    groups(
        cx,
        "p_min_sigma",
        n.p_min_sigma.as_ref(),
        &mut ekf.p_min_sigma,
        Rule::Positive,
        false,
    )?;
    groups(
        cx,
        "p_max_sigma",
        n.p_max_sigma.as_ref(),
        &mut ekf.p_max_sigma,
        Rule::Positive,
        false,
    )?;
    // Consistency per group: p_min ≤ p0 ≤ p_max.
    for (name, first, _) in GROUPS {
        let (lo, p0, hi) = (
            ekf.p_min_sigma[first],
            ekf.p0_sigma[first],
            ekf.p_max_sigma[first],
        );
        if lo >= hi {
            return Err(cx.invalid(
                &format!("noise.p_max_sigma.{name}"),
                format!(
                    "a number of {} above noise.p_min_sigma.{name} ({lo})",
                    group_unit(name)
                ),
                hi.to_string(),
            ));
        }
        if !(lo..=hi).contains(&p0) {
            return Err(cx.invalid(
                &format!("noise.p0_sigma.{name}"),
                format!(
                    "a number of {} from noise.p_min_sigma.{name} ({lo}) to noise.p_max_sigma.{name} ({hi})",
                    group_unit(name)
                ),
                p0.to_string(),
            ));
        }
    }
    Ok(())
}

/// `[gates]`.
fn gates(cx: Ctx<'_>, g: Option<&raw::RawGates>, ekf: &mut EkfConfig) -> R<()> {
    let Some(g) = g else { return Ok(()) };
    for source in Source::ALL {
        let leaf = match source {
            Source::Accel => &g.accel,
            Source::Gyro => &g.gyro,
            Source::Mag => &g.mag,
            Source::Baro => &g.baro,
            Source::GpsPos => &g.gps_pos,
            Source::GpsVel => &g.gps_vel,
        };
        let i = source.index();
        ekf.gate_probability[i] = cx.opt_number(
            &format!("gates.{}", source.name()),
            leaf,
            ekf.gate_probability[i],
            num(Rule::Probability, ""),
        )?;
    }
    ekf.gps_max_p_acc_m = cx.opt_number(
        "gates.gps_max_p_acc_m",
        &g.gps_max_p_acc_m,
        ekf.gps_max_p_acc_m,
        num(Rule::Range(1.0, 1000.0), unit::M),
    )?;
    Ok(())
}

/// `[imu]`: gain scales, tick period, rate and notches.
fn imu(cx: Ctx<'_>, m: Option<&raw::RawImu>, ekf: &mut EkfConfig) -> R<(GainScales, TickPeriod)> {
    let mut gains = GainScales::default();
    let mut tick = TickPeriod::DEFAULT;
    let Some(m) = m else { return Ok((gains, tick)) };
    if let Some(g) = &m.gain_scales {
        for (name, leaf, slot) in [
            ("gyro", &g.gyro, &mut gains.gyro),
            ("accel", &g.accel, &mut gains.accel),
            ("mag", &g.mag, &mut gains.mag),
        ] {
            if let Some(v) = leaf {
                let x = cx.integer(
                    &format!("imu.gain_scales.{name}"),
                    v,
                    1,
                    i64::from(u16::MAX),
                    "",
                )?;
                *slot = u16::try_from(x).unwrap_or(u16::MAX);
            }
        }
    }
    if let Some(v) = &m.tick_period_us {
        let key = "imu.tick_period_us";
        let n = num(Rule::Range(1.0, 1e6), unit::US);
        let us = cx.number(key, v, n)?;
        let cycles = us * 10.0;
        if (cycles - cycles.round()).abs() > 1e-6 * cycles.max(1.0) {
            return Err(cx.invalid(
                key,
                format!(
                    "{}, a whole number of 0.1 µs (10 MHz clock cycles)",
                    n.expected()
                ),
                show(v),
            ));
        }
        // 1 ≤ cycles ≤ 10⁷: the cast is exact.
        tick = TickPeriod::from_10mhz_cycles(cycles.round() as u64);
    }
    ekf.imu_rate_hz = cx.opt_number(
        "imu.rate_hz",
        &m.rate_hz,
        ekf.imu_rate_hz,
        num(Rule::Range(10.0, 1000.0), unit::HZ),
    )?;
    if let Some(list) = &m.notches {
        let nyquist = ekf.imu_rate_hz / 2.0;
        let mut notches = Vec::with_capacity(list.len());
        for (i, n) in list.iter().enumerate() {
            let key = |k: &str| format!("imu.notches[{i}].{k}");
            // The filter's own ranges: what it takes at a live retune too.
            let (c, b) = (NOTCH_CENTRE_HZ, NOTCH_BANDWIDTH_HZ);
            let centre_hz = cx.req_number(
                &key("centre_hz"),
                &n.centre_hz,
                num(Rule::Range(*c.start(), *c.end()), unit::HZ),
            )?;
            let bw = num(Rule::Range(*b.start(), *b.end()), unit::HZ);
            let bandwidth_hz = cx.req_number(&key("bandwidth_hz"), &n.bandwidth_hz, bw)?;
            if bandwidth_hz >= nyquist {
                return Err(cx.invalid(
                    &key("bandwidth_hz"),
                    format!("{} below half the IMU rate ({nyquist})", bw.expected()),
                    bandwidth_hz.to_string(),
                ));
            }
            notches.push(NotchConfig {
                centre_hz,
                bandwidth_hz,
            });
        }
        ekf.notches = notches;
    }
    Ok((gains, tick))
}

/// `[delays]`.
fn delays(cx: Ctx<'_>, d: Option<&raw::RawDelays>, history_s: f64) -> R<SensorDelays> {
    let mut out = SensorDelays::default();
    if let Some(d) = d {
        for (name, leaf, slot) in [
            ("imu_s", &d.imu_s, &mut out.imu_s),
            ("mag_s", &d.mag_s, &mut out.mag_s),
            ("baro_s", &d.baro_s, &mut out.baro_s),
            ("gps_s", &d.gps_s, &mut out.gps_s),
        ] {
            *slot = cx.opt_number(
                &format!("delays.{name}"),
                leaf,
                *slot,
                num(Rule::Range(0.0, 1.0), unit::S),
            )?;
        }
    }
    // An aid older than the filter's history is dropped: a delay that long would drop them all.
    for (name, value) in [
        ("imu_s", out.imu_s),
        ("mag_s", out.mag_s),
        ("baro_s", out.baro_s),
        ("gps_s", out.gps_s),
    ] {
        if value >= history_s {
            return Err(cx.invalid(
                &format!("delays.{name}"),
                format!("a non-negative number of seconds below estimator.history_s ({history_s})"),
                value.to_string(),
            ));
        }
    }
    Ok(out)
}

/// `[serial]`.
fn serial(cx: Ctx<'_>, s: Option<&raw::RawSerial>) -> R<SerialConfig> {
    let mut out = SerialConfig::default();
    let Some(s) = s else { return Ok(out) };
    if let Some(v) = &s.port {
        let expected = "a non-empty device path (e.g. \"/dev/ttyS0\")";
        let port = cx.string("serial.port", v, expected)?;
        if port.trim().is_empty() {
            return Err(cx.invalid("serial.port", expected, show(v)));
        }
        port.clone_into(&mut out.port);
    }
    if let Some(v) = &s.baud {
        let list = KNOWN_BAUDS.map(|b| b.to_string()).join(", ");
        let expected = format!("a baud rate among {list}");
        out.baud = match v {
            Value::Integer(b) => KNOWN_BAUDS
                .iter()
                .copied()
                .find(|k| i64::from(*k) == *b)
                .ok_or_else(|| cx.invalid("serial.baud", &expected, show(v)))?,
            other => return Err(cx.invalid("serial.baud", expected, show(other))),
        };
    }
    if let Some(v) = &s.read_timeout_ms {
        let ms = cx.integer("serial.read_timeout_ms", v, 14, 10_000, "milliseconds")?;
        out.read_timeout_ms = u32::try_from(ms).unwrap_or(u32::MAX);
    }
    Ok(out)
}

/// A pulse width, µs, 500–2500.
fn pulse(cx: Ctx<'_>, key: &str, v: &Value) -> R<u16> {
    let us = cx.integer(key, v, 500, 2500, unit::US)?;
    Ok(u16::try_from(us).unwrap_or(u16::MAX))
}

/// `[link]`.
fn link(cx: Ctx<'_>, l: Option<&raw::RawLink>) -> R<LinkConfig> {
    let mut out = LinkConfig::default();
    let Some(l) = l else { return Ok(out) };
    if let Some(v) = &l.command_timeout_ms {
        let key = "link.command_timeout_ms";
        let expected = format!(
            "{MCU_COMMAND_TIMEOUT_MS} (the MCU's command timeout, firmware-mcu Config::command_timeout_us)"
        );
        match v {
            Value::Integer(ms) if *ms == i64::from(MCU_COMMAND_TIMEOUT_MS) => {
                out.command_timeout_ms = MCU_COMMAND_TIMEOUT_MS;
            }
            other => return Err(cx.invalid(key, expected, show(other))),
        }
    }
    let what = "integer pulse widths in µs (lat, lon, col, ped, throttle), each from 500 to 2500";
    if let Some(v) = &l.servo_min_us {
        out.servo_min_us = cx.array("link.servo_min_us", v, what, |k, x| pulse(cx, k, x))?;
    }
    if let Some(v) = &l.servo_max_us {
        out.servo_max_us = cx.array("link.servo_max_us", v, what, |k, x| pulse(cx, k, x))?;
    }
    for i in 0..SERVO_CHANNELS {
        let (lo, hi) = (out.servo_min_us[i], out.servo_max_us[i]);
        if lo >= hi {
            return Err(cx.invalid(
                &format!("link.servo_max_us[{i}]"),
                format!("a pulse width in µs above link.servo_min_us[{i}] ({lo})"),
                hi.to_string(),
            ));
        }
    }
    Ok(out)
}

/// `[control]`.
fn control(
    cx: Ctx<'_>,
    c: Option<&raw::RawControl>,
    link: &LinkConfig,
    params: &Parameters,
) -> R<ControlConfig> {
    let mut out = ControlConfig::default();
    // The commanded limits default to the MCU's.
    for (i, limits) in out.pwm.iter_mut().enumerate() {
        limits.min_us = link.servo_min_us[i];
        limits.max_us = link.servo_max_us[i];
    }
    if let Some(c) = c {
        if let Some(v) = &c.hover_ned_m {
            out.hover_ned_m = cx.array(
                "control.hover_ned_m",
                v,
                "numbers of metres (north, east, down)",
                |k, x| cx.number(k, x, num(Rule::Range(-1000.0, 1000.0), unit::M)),
            )?;
        }
        let yaw = cx.opt_number(
            "control.hover_yaw_deg",
            &c.hover_yaw_deg,
            out.hover_yaw_rad.to_degrees(),
            num(Rule::Range(-180.0, 180.0), unit::DEG),
        )?;
        out.hover_yaw_rad = yaw.to_radians();
        let tilt = cx.opt_number(
            "control.max_tilt_deg",
            &c.max_tilt_deg,
            out.max_tilt_rad.to_degrees(),
            num(Rule::Range(1.0, 60.0), unit::DEG),
        )?;
        out.max_tilt_rad = tilt.to_radians();
        out.max_distance_m = cx.opt_number(
            "control.max_distance_m",
            &c.max_distance_m,
            out.max_distance_m,
            num(Rule::Range(1.0, 1000.0), unit::M),
        )?;
        if let Some(q) = &c.q {
            let w = &mut out.q;
            for (name, leaf, slot) in [
                ("position", &q.position, &mut w.position),
                ("velocity", &q.velocity, &mut w.velocity),
                ("attitude", &q.attitude, &mut w.attitude),
                ("rates", &q.rates, &mut w.rates),
                ("rotor", &q.rotor, &mut w.rotor),
            ] {
                // Every state but the rotor's must be weighted, or its mode is undetectable and the
                // design has no stabilising gain; 10⁴ is a hundred times the attitude's default.
                let lo = if name == "rotor" { 0.0 } else { 1e-3 };
                *slot = cx.opt_number(
                    &format!("control.q.{name}"),
                    leaf,
                    *slot,
                    num(Rule::Range(lo, 1e4), "1/(state unit)²"),
                )?;
            }
        }
        if let Some(r) = &c.r {
            let w: &mut LqrInputWeights = &mut out.r;
            for (name, leaf, slot) in [
                ("lat", &r.lat, &mut w.lat),
                ("lon", &r.lon, &mut w.lon),
                ("col", &r.col, &mut w.col),
                ("ped", &r.ped, &mut w.ped),
            ] {
                *slot = cx.opt_number(
                    &format!("control.r.{name}"),
                    leaf,
                    *slot,
                    num(Rule::Range(1e-8, 1.0), "1/µs²"),
                )?;
            }
        }
        if let Some(p) = &c.pwm {
            let channels = [&p.lat, &p.lon, &p.col, &p.ped, &p.throttle];
            for (i, ch) in channels.into_iter().enumerate() {
                let Some(ch) = ch else { continue };
                let name = SERVO_CHANNEL_NAMES[i];
                let limits: &mut PwmLimits = &mut out.pwm[i];
                if let Some(v) = &ch.min_us {
                    limits.min_us = pulse(cx, &format!("control.pwm.{name}.min_us"), v)?;
                }
                if let Some(v) = &ch.max_us {
                    limits.max_us = pulse(cx, &format!("control.pwm.{name}.max_us"), v)?;
                }
                limits.rate_us_per_s = cx.opt_number(
                    &format!("control.pwm.{name}.rate_us_per_s"),
                    &ch.rate_us_per_s,
                    limits.rate_us_per_s,
                    num(Rule::Range(10.0, 100_000.0), "µs per second"),
                )?;
            }
        }
    }
    // Cross-checks: commanded limits inside the MCU's, hover point above the ground and inside the
    // envelope.
    for (i, limits) in out.pwm.iter().enumerate() {
        let name = SERVO_CHANNEL_NAMES[i];
        let (lo, hi) = (link.servo_min_us[i], link.servo_max_us[i]);
        if limits.min_us < lo || limits.min_us >= limits.max_us {
            return Err(cx.invalid(
                &format!("control.pwm.{name}.min_us"),
                format!("a pulse width in µs from link.servo_min_us[{i}] ({lo}) to below control.pwm.{name}.max_us ({})", limits.max_us),
                limits.min_us.to_string(),
            ));
        }
        if limits.max_us > hi {
            return Err(cx.invalid(
                &format!("control.pwm.{name}.max_us"),
                format!("a pulse width in µs at most link.servo_max_us[{i}] ({hi})"),
                limits.max_us.to_string(),
            ));
        }
    }
    let [n, e, d] = out.hover_ned_m;
    if d >= params.z_ground {
        return Err(cx.invalid(
            "control.hover_ned_m[2]",
            format!(
                "a hover height above the ground: NED down below airframe.z_ground_m ({})",
                params.z_ground
            ),
            d.to_string(),
        ));
    }
    if n.hypot(e) > out.max_distance_m {
        return Err(cx.invalid(
            "control.hover_ned_m",
            format!(
                "a hover point within control.max_distance_m ({} m) of the origin",
                out.max_distance_m
            ),
            format!("{:?}", out.hover_ned_m),
        ));
    }
    // The hover trim (the controller's linearisation point): it must exist, and each of its four
    // widths lie inside the commanded limits with a tenth of the span to spare each side — the
    // controller needs room around its trim, and an airframe whose hover needs a width the servos
    // may not reach cannot hover. Each key is checked against its own range above; this is where
    // their combination is (a cyclic of 2e-5 rad/µs on a hub without spring cannot hold the tail
    // rotor's roll moment within the servo's travel).
    let trim =
        heli_model::trim::hover_trim(params, nalgebra::Vector3::new(n, e, d), out.hover_yaw_rad)
            .map_err(|err| {
                cx.invalid(
            "airframe",
            "an airframe that can hover at control.hover_ned_m (a hover trim: cyclic authority \
             a_lon/b_lat/c_lon/d_lat with k_beta_nm_per_rad and h_m against the tail rotor's \
             y_ped_mps2_per_us, l_ped_m and h_tail_m)",
            err.to_string(),
        )
            })?;
    let widths = trim.controls.to_pwm_us(params);
    let deltas = trim.controls.to_array();
    let channel_keys = [
        "airframe.b_lat_rad_per_us, d_lat_rad_per_us, k_d_us_per_rad (the lateral cyclic's authority against the tail rotor's roll moment: y_ped_mps2_per_us, h_tail_m, k_beta_nm_per_rad, h_m) and pwm_neutral_us[0]",
        "airframe.a_lon_rad_per_us, c_lon_rad_per_us, k_c_us_per_rad (the longitudinal cyclic's authority against the CG offset x_h_m: k_beta_nm_per_rad, h_m) and pwm_neutral_us[1]",
        "airframe.col_s_us (the hover collective, less the ground effect col_ge_us, z_ge_m at the hover height) and pwm_neutral_us[2]",
        "airframe.delta_peds_us (the hover pedal) and pwm_neutral_us[3]",
    ];
    for (k, keys) in channel_keys.iter().enumerate() {
        let name = SERVO_CHANNEL_NAMES[k];
        let limits = out.pwm[k];
        let (lo, hi) = (f64::from(limits.min_us), f64::from(limits.max_us));
        let margin = 0.1 * (hi - lo);
        if !(lo + margin..=hi - margin).contains(&widths[k]) {
            let key = keys
                .split(' ')
                .next()
                .unwrap_or("airframe")
                .trim_end_matches(',');
            return Err(cx.invalid(
                key,
                format!(
                    "a hover trim whose {name} width lies from {} to {} µs (control.pwm.{name} with a tenth of its span to spare); the keys that set it: {keys}",
                    lo + margin,
                    hi - margin
                ),
                format!("a trim of {:.1} µs, a width of {:.1} µs", deltas[k], widths[k]),
            ));
        }
    }
    // The controller's fixed commands (on the skids, the flight throttle) follow the trims: each
    // must lie inside its channel's commanded limits, or the controller cannot be built.
    let fixed = heli_control::Limits::default().for_airframe(params);
    let mut widths: Vec<(usize, &str, f64)> = (0..SERVO_CHANNELS)
        .map(|k| (k, "on the skids", fixed.ground_pwm_us[k]))
        .collect();
    widths.push((THROTTLE, "in flight", fixed.throttle_flight_us));
    for (k, when, width) in widths {
        let limits = out.pwm[k];
        let name = SERVO_CHANNEL_NAMES[k];
        let (lo, hi) = (f64::from(limits.min_us), f64::from(limits.max_us));
        if !(lo..=hi).contains(&width) {
            return Err(cx.invalid(
                &format!("airframe.pwm_neutral_us[{k}]"),
                format!(
                    "a neutral whose fixed command {when} (the paper airframe's, carried to this trim and sense) lies inside control.pwm.{name} ({lo} to {hi} µs)"
                ),
                format!(
                    "{}, which puts it at {width} µs",
                    params.pwm_neutral_us[k]
                ),
            ));
        }
    }
    Ok(out)
}

/// `[baro]`.
fn baro(cx: Ctx<'_>, b: Option<&raw::RawBaro>) -> R<BaroConfig> {
    let mut out = BaroConfig::default();
    let Some(v) = b.and_then(|b| b.reference_pa.as_ref()) else {
        return Ok(out);
    };
    let key = "baro.reference_pa";
    let n = num(Rule::Range(30_000.0, 110_000.0), unit::PA);
    let expected = format!("\"first-reading\" or {}", n.expected());
    out.reference = match v {
        Value::String(s) if s == "first-reading" => BaroReference::FirstReading,
        Value::Integer(_) | Value::Float(_) => BaroReference::Pa(
            cx.number(key, v, n)
                .map_err(|_| cx.invalid(key, &expected, show(v)))?,
        ),
        other => return Err(cx.invalid(key, expected, show(other))),
    };
    Ok(out)
}
