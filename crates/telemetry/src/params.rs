//! The parameter table: the tunables the daemon can change while it runs, each a key of the
//! configuration file. Left out on purpose: the gates, the notches and every other estimator
//! key (the filter takes them at its start; changing them means a restart), the airframe, the
//! link, the ids and the endpoint.

use heli_config::DaemonConfig;

/// What a change of the parameter does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    /// The controller's design (LQR weights, envelope): re-designed at once, bumpless.
    Controller,
    /// The hover point (`control.hover_ned_m`, `hover_yaw_deg`): taken by the next engagement;
    /// in flight the set point moves it (SET_POSITION_TARGET_LOCAL_NED).
    HoverPoint,
    /// A stream's rate (`[telemetry.rates_hz]`).
    Rate,
}

/// One parameter.
#[derive(Debug, Clone, Copy)]
pub struct Param {
    /// Its MAVLink id (at most 16 characters).
    pub name: &'static str,
    /// Its dotted key in the configuration file.
    pub key: &'static str,
    /// What a change does.
    pub kind: ParamKind,
    /// Its value in a configuration, in the file's unit.
    pub get: fn(&DaemonConfig) -> f64,
}

macro_rules! p {
    ($name:literal, $key:literal, $kind:ident, $get:expr) => {
        Param {
            name: $name,
            key: $key,
            kind: ParamKind::$kind,
            get: $get,
        }
    };
}

/// The table, in PARAM_VALUE index order.
pub const PARAMS: [Param; 26] = [
    p!("LQR_Q_POS", "control.q.position", Controller, |c| c
        .control
        .q
        .position),
    p!("LQR_Q_VEL", "control.q.velocity", Controller, |c| c
        .control
        .q
        .velocity),
    p!("LQR_Q_ATT", "control.q.attitude", Controller, |c| c
        .control
        .q
        .attitude),
    p!("LQR_Q_RATE", "control.q.rates", Controller, |c| c
        .control
        .q
        .rates),
    p!("LQR_R_LAT", "control.r.lat", Controller, |c| c
        .control
        .r
        .lat),
    p!("LQR_R_LON", "control.r.lon", Controller, |c| c
        .control
        .r
        .lon),
    p!("LQR_R_COL", "control.r.col", Controller, |c| c
        .control
        .r
        .col),
    p!("LQR_R_PED", "control.r.ped", Controller, |c| c
        .control
        .r
        .ped),
    p!("CTL_MAX_TILT", "control.max_tilt_deg", Controller, |c| c
        .control
        .max_tilt_rad
        .to_degrees()),
    p!("CTL_MAX_DIST", "control.max_distance_m", Controller, |c| c
        .control
        .max_distance_m),
    p!("HOVER_N", "control.hover_ned_m[0]", HoverPoint, |c| c
        .control
        .hover_ned_m[0]),
    p!("HOVER_E", "control.hover_ned_m[1]", HoverPoint, |c| c
        .control
        .hover_ned_m[1]),
    p!("HOVER_D", "control.hover_ned_m[2]", HoverPoint, |c| c
        .control
        .hover_ned_m[2]),
    p!("HOVER_YAW", "control.hover_yaw_deg", HoverPoint, |c| c
        .control
        .hover_yaw_rad
        .to_degrees()),
    p!("MAV_RATE_HB", "telemetry.rates_hz.heartbeat", Rate, |c| c
        .telemetry
        .rates_hz[0]),
    p!("MAV_RATE_ATT", "telemetry.rates_hz.attitude", Rate, |c| c
        .telemetry
        .rates_hz[1]),
    p!(
        "MAV_RATE_ATTQ",
        "telemetry.rates_hz.attitude_quaternion",
        Rate,
        |c| c.telemetry.rates_hz[2]
    ),
    p!(
        "MAV_RATE_LPOS",
        "telemetry.rates_hz.local_position_ned",
        Rate,
        |c| c.telemetry.rates_hz[3]
    ),
    p!(
        "MAV_RATE_GPOS",
        "telemetry.rates_hz.global_position_int",
        Rate,
        |c| c.telemetry.rates_hz[4]
    ),
    p!(
        "MAV_RATE_GPS",
        "telemetry.rates_hz.gps_raw_int",
        Rate,
        |c| c.telemetry.rates_hz[5]
    ),
    p!(
        "MAV_RATE_PRESS",
        "telemetry.rates_hz.scaled_pressure",
        Rate,
        |c| c.telemetry.rates_hz[6]
    ),
    p!(
        "MAV_RATE_IMU",
        "telemetry.rates_hz.highres_imu",
        Rate,
        |c| c.telemetry.rates_hz[7]
    ),
    p!(
        "MAV_RATE_SERVO",
        "telemetry.rates_hz.servo_output_raw",
        Rate,
        |c| c.telemetry.rates_hz[8]
    ),
    p!("MAV_RATE_RC", "telemetry.rates_hz.rc_channels", Rate, |c| c
        .telemetry
        .rates_hz[9]),
    p!(
        "MAV_RATE_EST",
        "telemetry.rates_hz.estimator_status",
        Rate,
        |c| c.telemetry.rates_hz[10]
    ),
    p!("MAV_RATE_SYS", "telemetry.rates_hz.sys_status", Rate, |c| c
        .telemetry
        .rates_hz[11]),
];

/// The index of the parameter named `name`.
pub fn index_of(name: &str) -> Option<usize> {
    let name = name.trim_end_matches('\0');
    PARAMS.iter().position(|p| p.name == name)
}
