//! The file's shape, as serde sees it: every section and key by name, unknown keys rejected
//! (`deny_unknown_fields`, so a typo is an error, not a silently ignored line). Every leaf is an
//! untyped [`Value`] and optional here: types, ranges and required keys are checked in
//! `convert.rs`, which knows each key's dotted name and can say what it expected.

use serde::Deserialize;
use toml::Value;

/// A leaf: absent, or whatever TOML value the file gives.
pub(crate) type Leaf = Option<Value>;

/// The whole file.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawFile {
    pub airframe: Option<RawAirframe>,
    pub imu: Option<RawImu>,
    pub delays: Option<RawDelays>,
    pub noise: Option<RawNoise>,
    pub gates: Option<RawGates>,
    pub estimator: Option<RawEstimator>,
    pub serial: Option<RawSerial>,
    pub link: Option<RawLink>,
    pub control: Option<RawControl>,
    pub baro: Option<RawBaro>,
    pub magnetometer: Option<RawMagnetometer>,
    pub telemetry: Option<RawTelemetry>,
}

/// `[magnetometer]`: the calibration of the HMR2300 as mounted.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawMagnetometer {
    pub hard_iron_ut: Leaf,
    pub soft_iron: Leaf,
}

/// `[airframe]`: every `heli_model::Parameters` field.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawAirframe {
    pub g_mps2: Leaf,
    pub mass_kg: Leaf,
    pub inertia_kgm2: Leaf,
    pub rotor_radius_m: Leaf,
    pub h_m: Leaf,
    pub x_h_m: Leaf,
    pub omega_radps: Leaf,
    pub k_beta_nm_per_rad: Leaf,
    pub tau_f_s: Leaf,
    pub gamma: Leaf,
    pub i_beta_kgm2: Leaf,
    pub c_r_kgm2: Leaf,
    pub tau_s_s: Leaf,
    pub a_lon_rad_per_us: Leaf,
    pub b_lat_rad_per_us: Leaf,
    pub c_lon_rad_per_us: Leaf,
    pub d_lat_rad_per_us: Leaf,
    pub k_c_us_per_rad: Leaf,
    pub k_d_us_per_rad: Leaf,
    pub z_col_mps2_per_us: Leaf,
    pub col_s_us: Leaf,
    pub col_ge_us: Leaf,
    pub z_ge_m: Leaf,
    pub z_ground_m: Leaf,
    pub y_ped_mps2_per_us: Leaf,
    pub l_ped_m: Leaf,
    pub h_tail_m: Leaf,
    pub delta_peds_us: Leaf,
    pub tau_force_s: Leaf,
    pub tau_torque_s: Leaf,
    pub tau_ground_s: Leaf,
    pub pwm_neutral_us: Leaf,
    pub pwm_reversed: Leaf,
    pub pedal_drives: Leaf,
    pub tail_gyro_cutoff_hz: Leaf,
    pub tail_gyro_rate_gain_us_per_radps: Leaf,
}

/// `[imu]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawImu {
    pub gain_scales: Option<RawGainScales>,
    pub tick_period_us: Leaf,
    pub rate_hz: Leaf,
    pub notches: Option<Vec<RawNotch>>,
}

/// `[imu.gain_scales]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawGainScales {
    pub gyro: Leaf,
    pub accel: Leaf,
    pub mag: Leaf,
}

/// One entry of `imu.notches`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawNotch {
    pub centre_hz: Leaf,
    pub bandwidth_hz: Leaf,
}

/// `[delays]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawDelays {
    pub imu_s: Leaf,
    pub mag_s: Leaf,
    pub baro_s: Leaf,
    pub gps_s: Leaf,
}

/// `[noise]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawNoise {
    pub accel_sigma_mps2: Leaf,
    pub gyro_sigma_radps: Leaf,
    pub mag_sigma_ut: Leaf,
    pub baro_sigma_m: Leaf,
    pub baro_drift_sigma_m: Leaf,
    pub gps_pos_sigma_min_m: Leaf,
    pub gps_vel_sigma_min_mps: Leaf,
    pub imu_accel_density_mps2_per_rthz: Leaf,
    pub imu_gyro_density_radps_per_rthz: Leaf,
    pub q_sigma: Option<RawGroups>,
    pub p0_sigma: Option<RawGroups>,
    pub p_min_sigma: Option<RawGroups>,
    pub p_max_sigma: Option<RawGroups>,
}

/// One value per state group (`noise.q_sigma`, `noise.p0_sigma`, …).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawGroups {
    pub position: Leaf,
    pub velocity: Leaf,
    pub attitude: Leaf,
    pub rates: Leaf,
    pub rotor: Leaf,
    pub unknown_force: Leaf,
    pub unknown_torque: Leaf,
}

/// `[gates]`: one key per `heli_ekf::aids::Source`, plus the GPS accuracy cut.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawGates {
    pub accel: Leaf,
    pub gyro: Leaf,
    pub mag: Leaf,
    pub baro: Leaf,
    pub gps_pos: Leaf,
    pub gps_vel: Leaf,
    pub gps_max_p_acc_m: Leaf,
}

/// `[estimator]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawEstimator {
    pub process_model: Leaf,
    pub history_s: Leaf,
    pub mag_reference_ut: Leaf,
    pub max_aid_silence_s: Leaf,
    pub reinit_after_unhealthy_s: Leaf,
}

/// `[serial]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawSerial {
    pub port: Leaf,
    pub baud: Leaf,
    pub read_timeout_ms: Leaf,
}

/// `[link]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawLink {
    pub command_timeout_ms: Leaf,
    pub servo_min_us: Leaf,
    pub servo_max_us: Leaf,
}

/// `[control]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawControl {
    pub hover_ned_m: Leaf,
    pub hover_yaw_deg: Leaf,
    pub max_tilt_deg: Leaf,
    pub max_distance_m: Leaf,
    pub q: Option<RawLqrQ>,
    pub r: Option<RawLqrR>,
    pub pwm: Option<RawPwm>,
}

/// `[control.q]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawLqrQ {
    pub position: Leaf,
    pub velocity: Leaf,
    pub attitude: Leaf,
    pub rates: Leaf,
    pub rotor: Leaf,
}

/// `[control.r]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawLqrR {
    pub lat: Leaf,
    pub lon: Leaf,
    pub col: Leaf,
    pub ped: Leaf,
}

/// `[control.pwm]`: one table per servo channel.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawPwm {
    pub lat: Option<RawPwmChannel>,
    pub lon: Option<RawPwmChannel>,
    pub col: Option<RawPwmChannel>,
    pub ped: Option<RawPwmChannel>,
    pub throttle: Option<RawPwmChannel>,
}

/// `[control.pwm.<channel>]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawPwmChannel {
    pub min_us: Leaf,
    pub max_us: Leaf,
    pub rate_us_per_s: Leaf,
}

/// `[baro]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawBaro {
    pub reference_pa: Leaf,
}

/// `[telemetry]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawTelemetry {
    pub enable: Leaf,
    pub system_id: Leaf,
    pub component_id: Leaf,
    pub radio: Leaf,
    pub endpoint: Leaf,
    pub signing: Leaf,
    pub signing_key_file: Leaf,
    pub signing_link_id: Leaf,
    pub rates_hz: Option<RawRates>,
}

/// `[telemetry.rates_hz]`: one key per streamed message (`telemetry::TELEMETRY_STREAMS`).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawRates {
    pub heartbeat: Leaf,
    pub attitude: Leaf,
    pub attitude_quaternion: Leaf,
    pub local_position_ned: Leaf,
    pub global_position_int: Leaf,
    pub gps_raw_int: Leaf,
    pub scaled_pressure: Leaf,
    pub highres_imu: Leaf,
    pub servo_output_raw: Leaf,
    pub rc_channels: Leaf,
    pub estimator_status: Leaf,
    pub sys_status: Leaf,
}
