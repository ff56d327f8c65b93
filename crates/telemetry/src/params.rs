//! The parameter table: the tunables the daemon can change while it runs, each a key of the
//! configuration file. The estimator's are its innovation gates and its first notch's centre and
//! width, which the running filter takes whole or not at all (`heli_ekf::filter::Filter::retune`);
//! left out on purpose: every other estimator key (noises, history, process model: the filter
//! takes them at its start, changing them means a restart), the airframe, the link, the ids and
//! the endpoint.

use std::borrow::Cow;

use heli_config::{DaemonConfig, TELEMETRY_STREAMS};
use heli_ekf::aids::Source;

/// What a change of the parameter does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    /// The controller's design (LQR weights, envelope): re-designed at once, bumpless.
    Controller,
    /// The hover point (`control.hover_ned_m`, `hover_yaw_deg`): taken by the next engagement;
    /// in flight the set point moves it (SET_POSITION_TARGET_LOCAL_NED).
    HoverPoint,
    /// The estimator's gates and notches: the running filter takes them at once.
    Estimator,
    /// A stream's rate (`[telemetry.rates_hz]`).
    Rate,
}

/// Where a parameter's value lives in the configuration.
#[derive(Debug, Clone, Copy)]
enum At {
    /// A key of its own and how to read it.
    Key(&'static str, fn(&DaemonConfig) -> f64),
    /// Stream k's rate, `telemetry.rates_hz.<stream>` ([`TELEMETRY_STREAMS`] order).
    Rate(usize),
    /// A source's gate probability, `gates.<source>`.
    Gate(Source),
    /// Notch k's centre, `imu.notches[k].centre_hz`.
    NotchCentre(usize),
    /// Notch k's bandwidth, `imu.notches[k].bandwidth_hz`.
    NotchWidth(usize),
}

/// One parameter.
#[derive(Debug, Clone, Copy)]
pub struct Param {
    /// Its MAVLink id (at most 16 characters).
    pub name: &'static str,
    /// What a change does.
    pub kind: ParamKind,
    at: At,
}

impl Param {
    /// Its dotted key in the configuration file.
    pub fn key(&self) -> Cow<'static, str> {
        match self.at {
            At::Key(key, _) => Cow::Borrowed(key),
            At::Rate(k) => {
                let stream = TELEMETRY_STREAMS.get(k).copied().unwrap_or("");
                Cow::Owned(format!("telemetry.rates_hz.{stream}"))
            }
            At::Gate(source) => Cow::Owned(format!("gates.{}", source.name())),
            At::NotchCentre(k) => Cow::Owned(format!("imu.notches[{k}].centre_hz")),
            At::NotchWidth(k) => Cow::Owned(format!("imu.notches[{k}].bandwidth_hz")),
        }
    }

    /// Its value in a configuration, in the file's unit (a notch the configuration does not
    /// have: 0, as PX4 shows a disabled notch; setting it is refused, the key does not exist).
    pub fn value(&self, c: &DaemonConfig) -> f64 {
        match self.at {
            At::Key(_, get) => get(c),
            At::Rate(k) => c.telemetry.rates_hz.get(k).copied().unwrap_or(0.0),
            At::Gate(source) => c
                .ekf
                .gate_probability
                .get(source.index())
                .copied()
                .unwrap_or(0.0),
            At::NotchCentre(k) => c.ekf.notches.get(k).map_or(0.0, |n| n.centre_hz),
            At::NotchWidth(k) => c.ekf.notches.get(k).map_or(0.0, |n| n.bandwidth_hz),
        }
    }
}

const fn key(
    name: &'static str,
    key: &'static str,
    kind: ParamKind,
    get: fn(&DaemonConfig) -> f64,
) -> Param {
    Param {
        name,
        kind,
        at: At::Key(key, get),
    }
}

const fn at(name: &'static str, kind: ParamKind, at: At) -> Param {
    Param { name, kind, at }
}

use ParamKind::{Controller as C, Estimator as E, HoverPoint as H, Rate as R};

/// The table, in PARAM_VALUE index order.
pub const PARAMS: [Param; 34] = [
    key("LQR_Q_POS", "control.q.position", C, |c| {
        c.control.q.position
    }),
    key("LQR_Q_VEL", "control.q.velocity", C, |c| {
        c.control.q.velocity
    }),
    key("LQR_Q_ATT", "control.q.attitude", C, |c| {
        c.control.q.attitude
    }),
    key("LQR_Q_RATE", "control.q.rates", C, |c| c.control.q.rates),
    key("LQR_R_LAT", "control.r.lat", C, |c| c.control.r.lat),
    key("LQR_R_LON", "control.r.lon", C, |c| c.control.r.lon),
    key("LQR_R_COL", "control.r.col", C, |c| c.control.r.col),
    key("LQR_R_PED", "control.r.ped", C, |c| c.control.r.ped),
    key("CTL_MAX_TILT", "control.max_tilt_deg", C, |c| {
        c.control.max_tilt_rad.to_degrees()
    }),
    key("CTL_MAX_DIST", "control.max_distance_m", C, |c| {
        c.control.max_distance_m
    }),
    key("HOVER_N", "control.hover_ned_m[0]", H, |c| {
        c.control.hover_ned_m[0]
    }),
    key("HOVER_E", "control.hover_ned_m[1]", H, |c| {
        c.control.hover_ned_m[1]
    }),
    key("HOVER_D", "control.hover_ned_m[2]", H, |c| {
        c.control.hover_ned_m[2]
    }),
    key("HOVER_YAW", "control.hover_yaw_deg", H, |c| {
        c.control.hover_yaw_rad.to_degrees()
    }),
    at("MAV_RATE_HB", R, At::Rate(0)),
    at("MAV_RATE_ATT", R, At::Rate(1)),
    at("MAV_RATE_ATTQ", R, At::Rate(2)),
    at("MAV_RATE_LPOS", R, At::Rate(3)),
    at("MAV_RATE_GPOS", R, At::Rate(4)),
    at("MAV_RATE_GPS", R, At::Rate(5)),
    at("MAV_RATE_PRESS", R, At::Rate(6)),
    at("MAV_RATE_IMU", R, At::Rate(7)),
    at("MAV_RATE_SERVO", R, At::Rate(8)),
    at("MAV_RATE_RC", R, At::Rate(9)),
    at("MAV_RATE_EST", R, At::Rate(10)),
    at("MAV_RATE_SYS", R, At::Rate(11)),
    at("EKF_GATE_ACC", E, At::Gate(Source::Accel)),
    at("EKF_GATE_GYR", E, At::Gate(Source::Gyro)),
    at("EKF_GATE_MAG", E, At::Gate(Source::Mag)),
    at("EKF_GATE_BARO", E, At::Gate(Source::Baro)),
    at("EKF_GATE_GPOS", E, At::Gate(Source::GpsPos)),
    at("EKF_GATE_GVEL", E, At::Gate(Source::GpsVel)),
    at("IMU_NF0_FRQ", E, At::NotchCentre(0)),
    at("IMU_NF0_BW", E, At::NotchWidth(0)),
];

/// The index of the parameter named `name`.
pub fn index_of(name: &str) -> Option<usize> {
    let name = name.trim_end_matches('\0');
    PARAMS.iter().position(|p| p.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every parameter's key is one the loader knows and its value the one at that key: setting
    /// each to the value it shows leaves the shipped configuration as it was (and another value
    /// does not); the rate rows follow the stream order.
    #[test]
    fn every_key_is_the_loaders_and_shows_its_value() {
        let text = include_str!("../../../config/paper-heli.toml");
        let t = heli_config::Tunable::parse_str(text, std::path::Path::new("paper-heli.toml"))
            .expect("shipped");
        for p in &PARAMS {
            let key = p.key();
            let v = p.value(&t.config);
            let same = t.with_numbers(&[(&key, v)]).expect(&key);
            assert_eq!(same.config, t.config, "{}: {key}", p.name);
            let other = t.with_numbers(&[(&key, v * 0.99 + 1e-3)]).expect(&key);
            assert_ne!(other.config, t.config, "{}: {key}", p.name);
        }
        let rates: Vec<String> = PARAMS
            .iter()
            .filter(|p| p.kind == ParamKind::Rate)
            .map(|p| p.key().into_owned())
            .collect();
        let streams: Vec<String> = TELEMETRY_STREAMS
            .iter()
            .map(|s| format!("telemetry.rates_hz.{s}"))
            .collect();
        assert_eq!(rates, streams);
    }
}
