//! The navigation daemon's configuration: one TOML file per airframe (`config/paper-heli.toml`),
//! read by [`load`] into a validated, typed [`DaemonConfig`].
//!
//! The file has ten sections (`[airframe]`, `[imu]`, `[delays]`, `[noise]`, `[gates]`,
//! `[estimator]`, `[serial]`, `[link]`, `[control]`, `[baro]`); `docs/config.md` lists every key
//! with its unit, default, meaning and source. `[airframe]` is required and complete: an airframe
//! parameter is never filled in silently. Every other key is optional and defaults to the values of
//! the code that uses it (`EkfConfig::paper_defaults`, `GainScales::default`, …).
//!
//! Parsing is `serde` + `toml` (well-kept crates, replacing a hand-written parser). Every section
//! rejects unknown keys, so a typo fails loudly. Every value is checked (type, finiteness, range,
//! consistency with related keys), and every error names the file, the dotted key and what was
//! expected:
//!
//! ```text
//! config/paper-heli.toml: airframe.mass_kg: expected a positive number of kilograms, found -3
//! ```
#![deny(missing_docs)]

mod check;
mod convert;
mod error;
mod raw;
mod telemetry;
pub mod write;

use std::path::{Path, PathBuf};

use heli_ekf::filter::EkfConfig;
use heli_sensors::gx1::{GainScales, TickPeriod};

pub use error::ConfigError;
pub use telemetry::{
    load_signing_key, Endpoint, SigningConfig, TelemetryConfig, Tunable, MAX_STREAM_HZ,
    TELEMETRY_STREAMS,
};

/// Number of servo channels, in `heli_protocol::ServoChannel` order: lat, lon, col, ped, throttle.
pub const SERVO_CHANNELS: usize = 5;

/// Names of the servo channels as the file spells them (`[control.pwm.<name>]`), in
/// `heli_protocol::ServoChannel` order.
pub const SERVO_CHANNEL_NAMES: [&str; SERVO_CHANNELS] = ["lat", "lon", "col", "ped", "throttle"];

/// The MCU's command timeout, ms (`firmware_mcu::mcu::Config::command_timeout_us` = 40 000: three
/// frame periods). `link.command_timeout_ms` must equal it.
pub const MCU_COMMAND_TIMEOUT_MS: u32 = 40;

/// Baud rates `serial.baud` accepts (standard UART rates; the link runs at 230 400).
pub const KNOWN_BAUDS: [u32; 9] = [
    9_600, 19_200, 38_400, 57_600, 115_200, 230_400, 460_800, 500_000, 921_600,
];

/// Everything the daemon needs, validated and in the types of the crates that use it.
#[derive(Debug, Clone, PartialEq)]
pub struct DaemonConfig {
    /// The filter's settings; `ekf.params` is the airframe (`[airframe]`), the rest comes from
    /// `[imu]` (notches, rate), `[noise]`, `[gates]` and `[estimator]`.
    pub ekf: EkfConfig,
    /// Pure delay of each sensor (`[delays]`, paper §3.1.2).
    pub delays: SensorDelays,
    /// IMU gain scales used until (or unless) the MCU reports the unit's own (`[imu.gain_scales]`).
    pub gains: GainScales,
    /// The IMU's TimerTicks period (`imu.tick_period_us`).
    pub tick_period: TickPeriod,
    /// The serial port to the MCU (`[serial]`).
    pub serial: SerialConfig,
    /// The board side of the MCU link (`[link]`).
    pub link: LinkConfig,
    /// The controller's settings (`[control]`), plain data for the control crate.
    pub control: ControlConfig,
    /// The barometer's reference pressure (`[baro]`).
    pub baro: BaroConfig,
    /// The magnetometer's calibration (`[magnetometer]`).
    pub mag_calibration: MagCalibration,
    /// What the pedal width drives (`airframe.pedal_drives`, `airframe.tail_gyro_*`).
    pub pedal: heli_model::PedalInput,
    /// MAVLink 2 to a ground station (`[telemetry]`).
    pub telemetry: TelemetryConfig,
    /// The file this came from.
    pub source_path: PathBuf,
}

/// The magnetometer's calibration as mounted: calibrated = `soft_iron` · (raw − `hard_iron_t`).
/// What a calibration flight (rotations on every axis, an ellipsoid fit) gives; the hard iron is the
/// field the airframe itself adds (steel, currents), the soft iron its distortion of the earth's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagCalibration {
    /// Offset in body axes, T.
    pub hard_iron_t: nalgebra::Vector3<f64>,
    /// Scale and cross-coupling.
    pub soft_iron: nalgebra::Matrix3<f64>,
}

impl Default for MagCalibration {
    fn default() -> Self {
        Self {
            hard_iron_t: nalgebra::Vector3::zeros(),
            soft_iron: nalgebra::Matrix3::identity(),
        }
    }
}

impl MagCalibration {
    /// The calibrated field of a raw sample (T).
    pub fn apply(&self, raw_t: nalgebra::Vector3<f64>) -> nalgebra::Vector3<f64> {
        self.soft_iron * (raw_t - self.hard_iron_t)
    }
}

/// Pure delay of each sensor, s: how long before its time stamp the sensor measured (paper §3.1.2:
/// internal filtering, conversion and transmission inside the sensor). Every value is *to identify*.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorDelays {
    /// 3DM-GX1. The IMU is the time reference; the paper finds it reacts slightly after the
    /// magnetometer, and that its own delay "can be estimated but not completely determined".
    pub imu_s: f64,
    /// HMR2300 ("a few tenths of a millisecond", §3.1.2).
    pub mag_s: f64,
    /// MS5534: half a conversion (~35 ms); the read-out time stamps the end of it.
    pub baro_s: f64,
    /// u-blox TIM-LS: solution latency, measurement epoch to the first byte of its message.
    pub gps_s: f64,
}

impl Default for SensorDelays {
    fn default() -> Self {
        Self {
            imu_s: 0.0,
            mag_s: 0.0,
            baro_s: 0.0175,
            gps_s: 0.1,
        }
    }
}

/// The serial port to the MCU.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialConfig {
    /// Device path.
    pub port: String,
    /// Baud rate (8N1), one of [`KNOWN_BAUDS`].
    pub baud: u32,
    /// A read that sees no byte for this long returns, ms.
    pub read_timeout_ms: u32,
}

impl Default for SerialConfig {
    fn default() -> Self {
        Self {
            port: "/dev/ttyS0".to_owned(),
            baud: 230_400,
            read_timeout_ms: 50,
        }
    }
}

/// The board side of the MCU link: values that mirror the MCU's own `Config`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkConfig {
    /// With no valid command for this long the MCU hands the servos to the pilot, ms
    /// (= [`MCU_COMMAND_TIMEOUT_MS`]).
    pub command_timeout_ms: u32,
    /// Lowest pulse the MCU lets through, µs, per servo channel.
    pub servo_min_us: [u16; SERVO_CHANNELS],
    /// Highest pulse the MCU lets through, µs, per servo channel.
    pub servo_max_us: [u16; SERVO_CHANNELS],
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            command_timeout_ms: MCU_COMMAND_TIMEOUT_MS,
            servo_min_us: [1000; SERVO_CHANNELS],
            servo_max_us: [2000; SERVO_CHANNELS],
        }
    }
}

/// LQR state weights (diagonal of Q), one per state group, each 1/(state unit)².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LqrStateWeights {
    /// Position, 1/m².
    pub position: f64,
    /// Velocity, 1/(m/s)².
    pub velocity: f64,
    /// Attitude (quaternion vector part), 1/rad² (small angles).
    pub attitude: f64,
    /// Body rates, 1/(rad/s)².
    pub rates: f64,
    /// Rotor flapping and Bell-bar states, 1/rad².
    pub rotor: f64,
}

/// LQR input weights (diagonal of R), per controlled input, 1/µs².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LqrInputWeights {
    /// Lateral cyclic.
    pub lat: f64,
    /// Longitudinal cyclic.
    pub lon: f64,
    /// Collective.
    pub col: f64,
    /// Tail rotor.
    pub ped: f64,
}

/// Limits of one servo channel as the controller commands it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PwmLimits {
    /// Lowest commanded pulse, µs.
    pub min_us: u16,
    /// Highest commanded pulse, µs.
    pub max_us: u16,
    /// Largest change of the commanded pulse, µs/s.
    pub rate_us_per_s: f64,
}

/// The controller's settings (plain data: the control crate reads them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlConfig {
    /// LQR state weights.
    pub q: LqrStateWeights,
    /// LQR input weights.
    pub r: LqrInputWeights,
    /// Command limits per servo channel, in [`SERVO_CHANNEL_NAMES`] order.
    pub pwm: [PwmLimits; SERVO_CHANNELS],
    /// Largest roll or pitch the controller may command or tolerate, rad (file: degrees).
    pub max_tilt_rad: f64,
    /// Largest horizontal distance from the hover point, m.
    pub max_distance_m: f64,
    /// Hover point, NED, m (z down: negative is above the origin).
    pub hover_ned_m: [f64; 3],
    /// Hover heading, rad from north (file: degrees).
    pub hover_yaw_rad: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        let cyclic = PwmLimits {
            min_us: 1000,
            max_us: 2000,
            rate_us_per_s: 2000.0,
        };
        Self {
            q: LqrStateWeights {
                position: 1.0,
                velocity: 1.0,
                attitude: 100.0,
                rates: 4.0,
                rotor: 0.0,
            },
            r: LqrInputWeights {
                lat: 1e-4,
                lon: 1e-4,
                col: 1e-4,
                ped: 1e-4,
            },
            pwm: [
                cyclic,
                cyclic,
                cyclic,
                cyclic,
                PwmLimits {
                    rate_us_per_s: 500.0,
                    ..cyclic
                },
            ],
            max_tilt_rad: 20f64.to_radians(),
            max_distance_m: 30.0,
            hover_ned_m: [0.0, 0.0, -3.0],
            hover_yaw_rad: 0.0,
        }
    }
}

/// The reference pressure of the barometric altitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BaroReference {
    /// A fixed reference (QNH or the site's pressure), Pa.
    Pa(f64),
    /// The first valid reading: altitude 0 at start-up.
    FirstReading,
}

/// The barometer's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaroConfig {
    /// Reference pressure.
    pub reference: BaroReference,
}

impl Default for BaroConfig {
    fn default() -> Self {
        Self {
            reference: BaroReference::FirstReading,
        }
    }
}

/// Reads, parses, validates and converts the configuration file at `path`.
///
/// Unspecified optional keys take their defaults; `[airframe]` must be complete. The first problem
/// found is returned, naming the file and the key.
pub fn load(path: &Path) -> Result<DaemonConfig, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_str(&text, path)
}

/// Several files, each over the ones before it: a later file's key replaces the earlier's, its
/// tables merge into theirs (`nav-daemon identify`'s `patch.toml` over the base airframe file). Each
/// file is checked on its own for syntax and unknown keys; the merged file is checked as one, and
/// an error about a key names the last file that set it (the first file when none did: a missing
/// key). `source_path` is the last file.
pub fn load_layers(paths: &[PathBuf]) -> Result<DaemonConfig, ConfigError> {
    let Some((last, _)) = paths.split_last() else {
        return Err(ConfigError::Io {
            path: PathBuf::new(),
            source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "no configuration file"),
        });
    };
    if paths.len() == 1 {
        return load(last);
    }
    let mut layers: Vec<(PathBuf, toml::Table)> = Vec::with_capacity(paths.len());
    for path in paths {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.clone(),
            source,
        })?;
        let doc = toml::de::DeTable::parse(&text).map_err(|e| error::syntax(path, &text, &e))?;
        let _: raw::RawFile =
            toml::from_str(&text).map_err(|e| error::schema(path, &text, &doc, &e))?;
        let table: toml::Table =
            toml::from_str(&text).map_err(|e| error::schema(path, &text, &doc, &e))?;
        layers.push((path.clone(), table));
    }
    let mut merged = toml::Table::new();
    for (_, t) in &layers {
        merge(&mut merged, t);
    }
    let text = toml::to_string(&merged).map_err(|e| ConfigError::Syntax {
        path: last.clone(),
        line: 0,
        column: 0,
        message: e.to_string(),
    })?;
    let raw: raw::RawFile = toml::from_str(&text).map_err(|e| ConfigError::Syntax {
        path: last.clone(),
        line: 0,
        column: 0,
        message: e.to_string(),
    })?;
    convert::convert(&raw, last).map_err(|e| {
        let owner = e.key().and_then(|k| {
            layers
                .iter()
                .rev()
                .find(|(_, t)| defines(t, k))
                .map(|(p, _)| p.clone())
        });
        match owner {
            Some(p) => e.with_path(&p),
            None => e.with_path(&layers[0].0),
        }
    })
}

/// Merges `over` into `into`: tables recursively, everything else replaced.
pub(crate) fn merge(into: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (into.get_mut(k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            _ => {
                into.insert(k.clone(), v.clone());
            }
        }
    }
}

/// Whether `table` sets the dotted `key` (an index `[i]` and what follows it count as the array's
/// key; the section alone counts for a section-level error such as `airframe`).
fn defines(table: &toml::Table, key: &str) -> bool {
    let key = key.split('[').next().unwrap_or(key);
    let mut t = table;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        match t.get(*part) {
            None => return false,
            Some(toml::Value::Table(inner)) if i + 1 < parts.len() => t = inner,
            Some(_) => return i + 1 == parts.len(),
        }
    }
    true
}

/// As [`load`], for text already read; `path` is only used in errors and as `source_path`.
pub fn parse_str(text: &str, path: &Path) -> Result<DaemonConfig, ConfigError> {
    let doc = toml::de::DeTable::parse(text).map_err(|e| error::syntax(path, text, &e))?;
    let raw: raw::RawFile =
        toml::from_str(text).map_err(|e| error::schema(path, text, &doc, &e))?;
    convert::convert(&raw, path)
}
