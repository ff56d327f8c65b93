//! What the nav loop knows after one frame, as plain data: the only input of the messages.

use heli_ekf::ratios::TestRatios;

/// Who commands the servos, as the MCU reports it (the pilot's switch) or as the daemon asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FlightMode {
    /// The servos follow the pilot (the switch in manual, or no autopilot).
    #[default]
    Manual,
    /// The servos follow the LQR hover controller.
    AutonomousHover,
    /// Pass-through forced by the MCU (no fresh command) or asked by the daemon (estimate unfit).
    Failsafe,
}

impl FlightMode {
    /// HEARTBEAT's `custom_mode` (documented in `docs/ground-station.md`).
    pub const fn custom_mode(self) -> u32 {
        match self {
            Self::Manual => 0,
            Self::AutonomousHover => 1,
            Self::Failsafe => 2,
        }
    }
}

/// The sensors the MCU reports absent at start-up (the multiplexed slot's `SensorsAbsent`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SensorsAbsent {
    /// 3DM-GX1 (accelerometers and gyros).
    pub imu: bool,
    /// u-blox.
    pub gps: bool,
    /// HMR2300.
    pub mag: bool,
    /// MS5534.
    pub baro: bool,
}

impl SensorsAbsent {
    /// From the slot's bits: 0 IMU, 1 GPS, 2 magnetometer, 3 barometer.
    pub const fn from_bits(bits: u16) -> Self {
        Self {
            imu: bits & 1 != 0,
            gps: bits & 2 != 0,
            mag: bits & 4 != 0,
            baro: bits & 8 != 0,
        }
    }
}

/// The GPS solution the frame carries (u-blox NAV-SOL), converted.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GpsRaw {
    /// Latitude, longitude (degrees) and height above the ellipsoid (m).
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Height above the WGS-84 ellipsoid, m.
    pub alt_m: f64,
    /// Ground speed, m/s.
    pub ground_speed_mps: f64,
    /// Course over ground, degrees from north, 0-360.
    pub course_deg: f64,
    /// NAV-SOL gpsFix (0 none, 2 2D, 3 3D, …) and whether gpsFixOK is set.
    pub fix: u8,
    /// gpsFixOK.
    pub fix_ok: bool,
    /// Satellites used.
    pub num_sv: u8,
    /// Position accuracy, m.
    pub p_acc_m: f64,
}

/// The nav loop's state after one frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Snapshot {
    /// The frame's IMU time, s since the first frame (the estimate CSV's `t_s`): every message's
    /// `time_boot_ms`/`time_usec`.
    pub t_s: f64,
    /// The MCU's mode (what the servos followed).
    pub mcu_mode: FlightMode,
    /// What the daemon asked in its command (failsafe when the estimate is unfit).
    pub command_mode: FlightMode,
    /// The landing switches say on the ground.
    pub on_ground: bool,
    /// The filter's verdict on its estimate.
    pub healthy: bool,
    /// The filter has initialised (attitude levelled).
    pub initialized: bool,
    /// The heading is aligned (WMM or learnt).
    pub heading_known: bool,
    /// Attitude quaternion, body to NED (w, x, y, z).
    pub q: [f64; 4],
    /// Roll, pitch, yaw, rad (the estimate CSV's, from the same quaternion).
    pub euler_rad: [f64; 3],
    /// Body rates p, q, r, rad/s.
    pub rates_radps: [f64; 3],
    /// Position, NED, m, from the first GPS fix (vertical: from the barometer's first reading).
    pub position_ned_m: [f64; 3],
    /// Velocity, NED, m/s.
    pub velocity_ned_mps: [f64; 3],
    /// The estimate's position as latitude, longitude (degrees) and ellipsoidal height (m), once
    /// the filter has its GPS frame.
    pub global: Option<[f64; 3]>,
    /// 1σ of the north, east, down position, m.
    pub sigma_position_m: [f64; 3],
    /// The frame's GPS solution, if the GPS is alive.
    pub gps: Option<GpsRaw>,
    /// Barometer: pressure (Pa) and temperature (°C) of the latest valid read-out.
    pub baro: Option<(f64, f64)>,
    /// Specific force, body axes, m/s² (the IMU sample of this frame).
    pub accel_mps2: Option<[f64; 3]>,
    /// Angular rate as measured, body axes, rad/s.
    pub gyro_radps: Option<[f64; 3]>,
    /// Magnetic field, body axes, T (the latest calibrated sample).
    pub mag_t: Option<[f64; 3]>,
    /// Servo widths the servos follow, µs (lat, lon, col, ped, throttle): ours in autonomous
    /// mode, the pilot's otherwise.
    pub servo_us: [u16; 5],
    /// The pilot's captured widths, µs (0 = no signal), the six channels of the frame.
    pub pilot_us: [u16; 6],
    /// Sensors the MCU reports absent.
    pub absent: SensorsAbsent,
    /// The filter declares the barometer stuck now.
    pub baro_stuck: bool,
    /// The filter declares the gyro failed now.
    pub gyro_stuck: bool,
    /// No usable GPS solution for the loss timeout (`GPS_LOST_S`).
    pub gps_lost: bool,
    /// The filter's innovation test ratios, each aid's last tested sample's
    /// (`heli_ekf::filter::Filter::test_ratios`): what ESTIMATOR_STATUS carries.
    pub test_ratios: TestRatios,
    /// Frames received and frames lost (sequence gaps) since the start.
    pub frames: u64,
    /// Frames lost (sequence gaps, CRC errors) since the start.
    pub frames_lost: u64,
    /// Link CRC errors since the start.
    pub crc_errors: u64,
    /// The controller's hover set point, NED, m, and its largest distance from it (envelope), m.
    pub hover_ned_m: Option<[f64; 3]>,
    /// The controller's envelope: the largest distance from the hover point, m.
    pub max_distance_m: f64,
}
