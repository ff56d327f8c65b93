//! Everything the loop needs, from the airframe configuration file or the built-in defaults.

use std::path::Path;

use heli_ekf::filter::EkfConfig;
use heli_ekf::process::ProcessModel;

use crate::measure::MeasureConfig;

/// Why the settings could not be made.
#[derive(Debug)]
pub enum SettingsError {
    /// The configuration file is wrong (the message names the file, the key and what was expected).
    Config(String),
}

impl std::fmt::Display for SettingsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Config(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for SettingsError {}

/// The controller's settings.
#[derive(Debug, Clone, Copy)]
pub struct ControlSettings {
    /// LQR weights.
    pub weights: heli_control::Weights,
    /// Saturation, rate limits, envelope.
    pub limits: heli_control::Limits,
    /// Where to hover.
    pub hover_point: heli_control::HoverPoint,
    /// The actuators the design includes (the tail gyro's low-pass when the pedal drives one).
    pub actuators: heli_control::ActuatorModel,
}

/// The loop's settings.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Estimator.
    pub ekf: EkfConfig,
    /// Measurement layer.
    pub measure: MeasureConfig,
    /// What the pedal width drives (the loop turns a tail gyro's order into its output for the
    /// model).
    pub pedal: heli_model::PedalInput,
    /// The controller (`None`: estimate only, the pilot keeps the servos).
    pub control: Option<ControlSettings>,
    /// The file these settings came from (for the errors of what is derived from them: the
    /// controller's design).
    pub source_path: std::path::PathBuf,
}

/// Settings from `config` (or the paper airframe's defaults), with an optional process-model override:
/// [`load_layers`] with one file or none.
pub fn load(config: Option<&Path>, model: Option<ProcessModel>) -> Result<Settings, SettingsError> {
    let layers: Vec<std::path::PathBuf> = config.map(Path::to_path_buf).into_iter().collect();
    load_layers(&layers, model)
}

/// Settings from several files, each over the ones before it (`heli_config::load_layers`; none:
/// the shipped file), with an optional process-model override.
pub fn load_layers(
    configs: &[std::path::PathBuf],
    model: Option<ProcessModel>,
) -> Result<Settings, SettingsError> {
    let mut settings = match configs {
        [] => shipped(),
        layers => heli_config::load_layers(layers)
            .map(from_config)
            .map_err(|e| SettingsError::Config(e.to_string()))?,
    };
    if let Some(m) = model {
        settings.ekf.process_model = m;
    }
    Ok(settings)
}

/// The airframe file shipped with the daemon: the defaults are this file, so that there is one source
/// for every value (`config/paper-heli.toml`).
const SHIPPED: &str = include_str!("../../config/paper-heli.toml");

/// The text of the shipped airframe file.
pub fn shipped_text() -> &'static str {
    SHIPPED
}

/// The settings of the shipped airframe file.
pub fn shipped() -> Settings {
    // The shipped file is checked by heli-config's tests; failing here would be a build defect.
    match heli_config::parse_str(SHIPPED, Path::new("config/paper-heli.toml")) {
        Ok(cfg) => from_config(cfg),
        Err(e) => panic!("the shipped config/paper-heli.toml does not load: {e}"),
    }
}

/// Maps the file's sections onto the loop's pieces.
pub fn from_config(cfg: heli_config::DaemonConfig) -> Settings {
    let source_path = cfg.source_path.clone();
    let baro_reference_pa = match cfg.baro.reference {
        heli_config::BaroReference::Pa(pa) => pa,
        // The filter takes the first reading as its zero either way; the ISA reference only sets
        // the scale of the altitude (standard sea-level pressure).
        heli_config::BaroReference::FirstReading => 101_325.0,
    };
    let measure = MeasureConfig {
        gains: cfg.gains,
        tick_period: cfg.tick_period,
        delays: cfg.delays,
        baro_reference_pa,
        mag_calibration: cfg.mag_calibration,
        ..MeasureConfig::default()
    };
    let c = cfg.control;
    let weights = heli_control::Weights {
        position: [c.q.position; 3],
        velocity: [c.q.velocity; 3],
        attitude: [c.q.attitude; 3],
        rates: [c.q.rates; 3],
        rotor: [c.q.rotor; 4],
        input: [c.r.lat, c.r.lon, c.r.col, c.r.ped],
        ..heli_control::Weights::default()
    };
    // The fixed commands in the airframe's own trims and senses.
    let limits = heli_control::Limits {
        pwm_min_us: c.pwm.map(|l| f64::from(l.min_us)),
        pwm_max_us: c.pwm.map(|l| f64::from(l.max_us)),
        rate_us_per_s: c.pwm.map(|l| l.rate_us_per_s),
        max_tilt_rad: c.max_tilt_rad,
        max_position_error_m: c.max_distance_m,
        ..heli_control::Limits::default()
    }
    .for_airframe(&cfg.ekf.params);
    let hover_point = heli_control::HoverPoint {
        position_ned: nalgebra::Vector3::from(c.hover_ned_m),
        yaw_rad: c.hover_yaw_rad,
    };
    let actuators = heli_control::ActuatorModel {
        tail_gyro_cutoff_hz: match cfg.pedal {
            heli_model::PedalInput::TailServo => None,
            heli_model::PedalInput::TailGyro { cutoff_hz, .. } => Some(cutoff_hz),
        },
        ..heli_control::ActuatorModel::default()
    };
    Settings {
        ekf: cfg.ekf,
        measure,
        pedal: cfg.pedal,
        control: Some(ControlSettings {
            weights,
            limits,
            hover_point,
            actuators,
        }),
        source_path,
    }
}

/// The process model, as a command-line value (`--model helicopter|kinematic`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModelArg {
    /// The helicopter's flight-dynamics model (the paper's filter).
    Helicopter,
    /// Strapdown inertial navigation (the baseline).
    Kinematic,
}

impl From<ModelArg> for ProcessModel {
    fn from(m: ModelArg) -> Self {
        match m {
            ModelArg::Helicopter => ProcessModel::Helicopter,
            ModelArg::Kinematic => ProcessModel::Kinematic,
        }
    }
}

impl ModelArg {
    /// The name `report.json` uses.
    pub const fn name(self) -> &'static str {
        match self {
            ModelArg::Helicopter => "helicopter",
            ModelArg::Kinematic => "kinematic",
        }
    }
}
