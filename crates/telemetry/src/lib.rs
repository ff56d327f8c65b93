//! MAVLink 2 to a ground station (QGroundControl, MAVProxy, a pymavlink script): the messages built
//! from a [`Snapshot`] of the nav loop's state, their scheduling at each stream's rate, the
//! parameter table, and the commands the ground may send (`docs/ground-station.md`).
//!
//! No I/O: [`Telemetry::tick`] hands each due message's bytes to the caller, which sends them (a
//! non-blocking UDP socket in `nav-daemon`, dropping what the socket refuses);
//! [`Telemetry::receive`] takes one datagram from the ground and queues the answers for the next
//! tick. What the ground may change goes through the configuration loader's own rules
//! ([`heli_config::Tunable`]) and then through the daemon's [`Vehicle::apply`], whole or not at
//! all; a refusal answers with the unchanged value. Engaging the autopilot stays the pilot's
//! switch: nothing here can.
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

mod params;
mod snapshot;

use std::collections::VecDeque;

use heli_config::{DaemonConfig, Tunable, TELEMETRY_STREAMS};
use heli_ekf::ratios::RatioAid;
use mavlink::dialects::common::{self as m, MavMessage};
use mavlink::MavHeader;

pub use params::{Param, ParamKind, PARAMS};
pub use snapshot::{FlightMode, GpsRaw, SensorsAbsent, Snapshot};

/// The message id of each stream, in [`TELEMETRY_STREAMS`] order.
pub const STREAM_MSG_IDS: [u32; 12] = [0, 30, 31, 32, 33, 24, 29, 105, 36, 65, 230, 1];

/// AUTOPILOT_VERSION's id (sent on MAV_CMD_REQUEST_MESSAGE and on a capabilities request).
pub const AUTOPILOT_VERSION_ID: u32 = 148;

/// The set point keeps this fraction of the controller's envelope (`control.max_distance_m`, the
/// distance from the hover point past which it asks for failsafe) between the helicopter and the
/// new point: a move of at most half the envelope leaves the other half for the overshoot.
pub const SETPOINT_ENVELOPE_FRACTION: f64 = 0.5;

/// The lowest set point, m above the take-off point (NED z at most −this): a set point is a
/// hover; landing stays the pilot's.
pub const SETPOINT_MIN_HEIGHT_M: f64 = 1.0;

/// What the ground may change, applied by the daemon.
pub trait Vehicle {
    /// Takes `config` (the running one with the ground's change, already checked by the loader's
    /// rules) into the controller: all of it, or nothing and why (a design that fails).
    fn apply(&mut self, config: &DaemonConfig) -> Result<(), String>;

    /// Takes `config`'s gates and notches (`config.ekf`, already checked by the loader's rules)
    /// into the running filter: all of them, or nothing and why (default: not tunable).
    fn apply_estimator(&mut self, config: &DaemonConfig) -> Result<(), String> {
        let _ = config;
        Err("this vehicle's estimator cannot be retuned".to_owned())
    }
}

/// Counters of the telemetry (the daemon's health line and summary print them).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TelemetryStats {
    /// Messages handed to the transport.
    pub messages: u64,
    /// Their bytes.
    pub bytes: u64,
    /// Messages received from the ground and parsed.
    pub received: u64,
    /// Received datagrams or parts of them that were no valid MAVLink 2 message.
    pub garbage: u64,
    /// Parameter changes applied.
    pub params_set: u64,
    /// Parameter changes (and set points) refused.
    pub refused: u64,
    /// Set points accepted.
    pub setpoints: u64,
    /// With signing on: messages refused because they were not signed (none is taken unsigned,
    /// not even a HEARTBEAT: nothing from an unsigned sender reaches the parameters, the
    /// commands or the set point).
    pub unsigned: u64,
    /// With signing on: signed messages refused because their signature was not ours (another
    /// key, or bytes changed on the way).
    pub bad_signature: u64,
    /// With signing on: messages with a valid signature refused because their timestamp was not
    /// newer than the last one of their stream (link id, system, component), or a new stream's
    /// was more than a minute older than ours: a replay.
    pub replayed: u64,
}

impl TelemetryStats {
    /// Whole MAVLink 2 messages taken off the wire: handled, or refused by signing.
    pub fn taken(&self) -> u64 {
        self.received + self.unsigned + self.bad_signature + self.replayed
    }
}

/// MAVLink 2 signing's state (`docs/ground-station.md`, "Signing"): the `mavlink` crate's
/// [`mavlink::SigningData`] (SHA-256 signatures, its timestamps: 10 µs since 2015-01-01 and never
/// going back, per stream replay state) and the key again, to tell a replay (a valid signature,
/// an old timestamp) from a wrong signature in the counters.
struct Signing {
    data: mavlink::SigningData,
    key: [u8; 32],
}

#[derive(Debug, Clone, Copy, Default)]
struct Schedule {
    interval_s: Option<f64>,
    next_s: Option<f64>,
    /// Sent at the next tick whatever the schedule (MAV_CMD_REQUEST_MESSAGE).
    once: bool,
}

/// The conditions whose changes become STATUSTEXT.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Conditions {
    failsafe: bool,
    baro_stuck: bool,
    gyro_stuck: bool,
    gps_lost: bool,
    unhealthy: bool,
    autonomous: bool,
}

impl Conditions {
    fn of(s: &Snapshot) -> Self {
        Self {
            failsafe: mode_of(s) == FlightMode::Failsafe,
            baro_stuck: s.baro_stuck,
            gyro_stuck: s.gyro_stuck,
            gps_lost: s.gps_lost,
            unhealthy: s.initialized && !s.healthy,
            autonomous: s.mcu_mode == FlightMode::AutonomousHover,
        }
    }
}

/// The mode the heartbeat reports: failsafe when the MCU or the daemon says so.
fn mode_of(s: &Snapshot) -> FlightMode {
    if s.mcu_mode == FlightMode::Failsafe || s.command_mode == FlightMode::Failsafe {
        FlightMode::Failsafe
    } else {
        s.mcu_mode
    }
}

/// The telemetry's state.
pub struct Telemetry {
    header: MavHeader,
    tunable: Tunable,
    /// Each stream's rate as loaded (MAV_CMD_SET_MESSAGE_INTERVAL with 0 returns to it).
    default_rates_hz: [f64; 12],
    schedule: [Schedule; 12],
    outbox: VecDeque<MavMessage>,
    conditions: Option<Conditions>,
    stats: TelemetryStats,
    /// Link counters at the previous SYS_STATUS, for its drop rate over the interval.
    last_link: (u64, u64),
    /// Whether the daemon has a file to write the parameters to (MAV_CMD_PREFLIGHT_STORAGE).
    store_allowed: bool,
    /// The configuration to write, asked by the ground and not yet taken by the daemon.
    store_request: Option<String>,
    /// A controller change was applied since the last tick: the next waits for the next frame
    /// (each re-design takes about 2 ms; a burst of them must not hold the loop).
    applied_since_tick: bool,
    /// `Some`: every outgoing message is signed, every incoming one must be.
    signing: Option<Signing>,
}

impl Telemetry {
    /// Telemetry for this configuration (ids and rates from its `[telemetry]`).
    pub fn new(tunable: Tunable) -> Self {
        let t = &tunable.config.telemetry;
        let header = MavHeader {
            system_id: u32::from(t.system_id),
            component_id: t.component_id,
            sequence: 0,
        };
        let default_rates_hz = t.rates_hz;
        let mut out = Self {
            header,
            default_rates_hz,
            schedule: [Schedule::default(); 12],
            tunable,
            outbox: VecDeque::new(),
            conditions: None,
            stats: TelemetryStats::default(),
            last_link: (0, 0),
            store_allowed: false,
            store_request: None,
            applied_since_tick: false,
            signing: None,
        };
        out.reschedule();
        out
    }

    /// MAVLink 2 signing with `key` (`heli_config::load_signing_key`) and our `link_id`: every
    /// message sent from now on is signed, and a received message is handled only with a valid
    /// signature of this key and a timestamp newer than its stream's last (the spec's rules);
    /// the others are counted ([`TelemetryStats::unsigned`], [`TelemetryStats::bad_signature`],
    /// [`TelemetryStats::replayed`]) and cost nothing else.
    pub fn with_signing(mut self, key: [u8; 32], link_id: u8) -> Self {
        let config = mavlink::SigningConfig::new(key, link_id, true, false);
        self.signing = Some(Signing {
            data: mavlink::SigningData::from_config(config),
            key,
        });
        self
    }

    /// Whether signing is on.
    pub fn signing(&self) -> bool {
        self.signing.is_some()
    }

    /// The configuration as the ground left it (what a write-back saves).
    pub fn tunable(&self) -> &Tunable {
        &self.tunable
    }

    /// Counters.
    pub fn stats(&self) -> TelemetryStats {
        self.stats
    }

    /// Whether MAV_CMD_PREFLIGHT_STORAGE may ask for a write-back (the daemon has a file for it).
    pub fn allow_store(&mut self, allowed: bool) {
        self.store_allowed = allowed;
    }

    /// The configuration as the ground left it, as one TOML file, when the ground asked for it to
    /// be written (MAV_CMD_PREFLIGHT_STORAGE, param1 = 1) since the last call.
    pub fn take_store_request(&mut self) -> Option<String> {
        self.store_request.take()
    }

    /// A STATUSTEXT from the daemon at the next tick (what became of a write-back).
    pub fn notice(&mut self, error: bool, text: &str) {
        let severity = if error {
            m::MavSeverity::MAV_SEVERITY_ERROR
        } else {
            m::MavSeverity::MAV_SEVERITY_INFO
        };
        self.outbox.push_back(statustext(severity, text));
    }

    /// Each stream's interval from the configuration's rates (a changed rate takes effect from
    /// the next message).
    fn reschedule(&mut self) {
        let rates = self.tunable.config.telemetry.rates_hz;
        for (s, hz) in self.schedule.iter_mut().zip(rates) {
            s.interval_s = (hz > 0.0).then(|| 1.0 / hz);
            if s.interval_s.is_none() {
                s.next_s = None;
            }
        }
    }

    /// The messages due at this snapshot, each handed to `emit` as one MAVLink 2 packet: first
    /// the answers to the ground, then the events (STATUSTEXT), then the streams whose time came
    /// (each stream keeps its rate on average: its next time is one interval after the last one,
    /// not after the frame that carried it).
    pub fn tick(&mut self, snap: &Snapshot, emit: &mut dyn FnMut(&[u8])) {
        self.applied_since_tick = false;
        while let Some(msg) = self.outbox.pop_front() {
            self.send(&msg, emit);
        }
        let now = Conditions::of(snap);
        if let Some(before) = self.conditions {
            for text in events(&before, &now, snap) {
                let msg = statustext(text.0, text.1);
                self.send(&msg, emit);
            }
        }
        self.conditions = Some(now);
        for k in 0..self.schedule.len() {
            let Some(s) = self.schedule.get_mut(k) else {
                continue;
            };
            let due = match (s.interval_s, s.next_s) {
                _ if s.once => true,
                (None, _) => false,
                (Some(_), None) => true,
                (Some(_), Some(next)) => snap.t_s + 1e-9 >= next,
            };
            if !due {
                continue;
            }
            s.once = false;
            if let Some(i) = s.interval_s {
                // Behind by more than an interval (a frame gap, a time jump): start again from now.
                s.next_s = Some(match s.next_s {
                    Some(next) if snap.t_s - next < i && snap.t_s >= next - i => next + i,
                    _ => snap.t_s + i,
                });
            }
            if let Some(msg) = self.stream_message(k, snap) {
                self.send(&msg, emit);
            }
        }
    }

    fn send(&mut self, msg: &MavMessage, emit: &mut dyn FnMut(&[u8])) {
        let mut buf = Vec::with_capacity(64);
        let signing = self.signing.as_ref().map(|s| &s.data);
        if mavlink::write_v2_msg_signed(&mut buf, self.header, msg, signing).is_ok() {
            self.header.sequence = self.header.sequence.wrapping_add(1);
            self.stats.messages += 1;
            self.stats.bytes += buf.len() as u64;
            emit(&buf);
        }
    }

    /// Stream `k`'s message for this snapshot (`None`: nothing to say yet, e.g. no GPS).
    fn stream_message(&mut self, k: usize, s: &Snapshot) -> Option<MavMessage> {
        let ms = (s.t_s.max(0.0) * 1e3).round() as u32;
        let us = (s.t_s.max(0.0) * 1e6).round() as u64;
        let f = |v: f64| v as f32;
        // The vectors several messages carry, as their named fields.
        let [rollspeed, pitchspeed, yawspeed] = s.rates_radps.map(f);
        let [vx, vy, vz] = s.velocity_ned_mps.map(f);
        Some(match k {
            0 => heartbeat(s),
            1 => {
                let [roll, pitch, yaw] = s.euler_rad.map(f);
                MavMessage::ATTITUDE(m::ATTITUDE_DATA {
                    time_boot_ms: ms,
                    roll,
                    pitch,
                    yaw,
                    rollspeed,
                    pitchspeed,
                    yawspeed,
                })
            }
            2 => {
                let [q1, q2, q3, q4] = s.q.map(f);
                MavMessage::ATTITUDE_QUATERNION(m::ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: ms,
                    q1,
                    q2,
                    q3,
                    q4,
                    rollspeed,
                    pitchspeed,
                    yawspeed,
                })
            }
            3 => {
                let [x, y, z] = s.position_ned_m.map(f);
                MavMessage::LOCAL_POSITION_NED(m::LOCAL_POSITION_NED_DATA {
                    time_boot_ms: ms,
                    x,
                    y,
                    z,
                    vx,
                    vy,
                    vz,
                })
            }
            4 => {
                let g = s.global?;
                let cm = |v: f64| (v * 100.0).round().clamp(-32768.0, 32767.0) as i16;
                let [vx, vy, vz] = s.velocity_ned_mps.map(cm);
                let yaw_deg = s.euler_rad[2].to_degrees().rem_euclid(360.0);
                MavMessage::GLOBAL_POSITION_INT(m::GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: ms,
                    lat: (g[0] * 1e7).round() as i32,
                    lon: (g[1] * 1e7).round() as i32,
                    alt: (g[2] * 1e3).round() as i32,
                    relative_alt: (-s.position_ned_m[2] * 1e3).round() as i32,
                    vx,
                    vy,
                    vz,
                    hdg: ((yaw_deg * 100.0).round() as u16) % 36000,
                })
            }
            5 => {
                let g = s.gps?;
                let fix_type = match (g.fix, g.fix_ok) {
                    (3 | 4, true) => m::GpsFixType::GPS_FIX_TYPE_3D_FIX,
                    (2, true) => m::GpsFixType::GPS_FIX_TYPE_2D_FIX,
                    _ => m::GpsFixType::GPS_FIX_TYPE_NO_FIX,
                };
                MavMessage::GPS_RAW_INT(m::GPS_RAW_INT_DATA {
                    time_usec: us,
                    lat: (g.lat_deg * 1e7).round() as i32,
                    lon: (g.lon_deg * 1e7).round() as i32,
                    alt: (g.alt_m * 1e3).round() as i32,
                    // NAV-SOL's DOP is not in the frame: unknown.
                    eph: u16::MAX,
                    epv: u16::MAX,
                    vel: (g.ground_speed_mps * 100.0).round().clamp(0.0, 65534.0) as u16,
                    cog: ((g.course_deg * 100.0).round() as u16) % 36000,
                    fix_type,
                    satellites_visible: g.num_sv,
                })
            }
            6 => {
                let (pa, c) = s.baro?;
                MavMessage::SCALED_PRESSURE(m::SCALED_PRESSURE_DATA {
                    time_boot_ms: ms,
                    press_abs: f(pa / 100.0),
                    press_diff: 0.0,
                    temperature: (c * 100.0).round().clamp(-32768.0, 32767.0) as i16,
                })
            }
            7 => highres_imu(s, us),
            8 => {
                let [servo1_raw, servo2_raw, servo3_raw, servo4_raw, servo5_raw] = s.servo_us;
                MavMessage::SERVO_OUTPUT_RAW(m::SERVO_OUTPUT_RAW_DATA {
                    time_usec: (us & 0xFFFF_FFFF) as u32,
                    servo1_raw,
                    servo2_raw,
                    servo3_raw,
                    servo4_raw,
                    servo5_raw,
                    ..m::SERVO_OUTPUT_RAW_DATA::DEFAULT
                })
            }
            9 => {
                let [chan1_raw, chan2_raw, chan3_raw, chan4_raw, chan5_raw, chan6_raw] = s.pilot_us;
                MavMessage::RC_CHANNELS(m::RC_CHANNELS_DATA {
                    time_boot_ms: ms,
                    chan1_raw,
                    chan2_raw,
                    chan3_raw,
                    chan4_raw,
                    chan5_raw,
                    chan6_raw,
                    chancount: 6,
                    // The receiver's signal strength is not measured.
                    rssi: u8::MAX,
                    ..m::RC_CHANNELS_DATA::DEFAULT
                })
            }
            10 => estimator_status(s, us),
            _ => self.sys_status(s),
        })
    }

    fn sys_status(&mut self, s: &Snapshot) -> MavMessage {
        use m::MavSysStatusSensor as S;
        let imu = S::MAV_SYS_STATUS_SENSOR_3D_GYRO | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL;
        let mut present = S::MAV_SYS_STATUS_AHRS
            | S::MAV_SYS_STATUS_SENSOR_RC_RECEIVER
            | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
        for (absent, bits) in [
            (s.absent.imu, imu),
            (s.absent.gps, S::MAV_SYS_STATUS_SENSOR_GPS),
            (s.absent.mag, S::MAV_SYS_STATUS_SENSOR_3D_MAG),
            (s.absent.baro, S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE),
        ] {
            if !absent {
                present |= bits;
            }
        }
        let control = S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION;
        if s.hover_ned_m.is_some() {
            present |= control;
        }
        let mut enabled = present;
        if s.mcu_mode != FlightMode::AutonomousHover {
            enabled &= !control;
        }
        let mut health = present;
        for (bad, bits) in [
            (s.gyro_stuck, S::MAV_SYS_STATUS_SENSOR_3D_GYRO),
            (s.baro_stuck, S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE),
            (s.gps_lost, S::MAV_SYS_STATUS_SENSOR_GPS),
            (!s.healthy, S::MAV_SYS_STATUS_AHRS),
            (mode_of(s) == FlightMode::Failsafe, control),
        ] {
            if bad {
                health &= !bits;
            }
        }
        let (frames, lost) = (s.frames, s.frames_lost);
        let (f0, l0) = self.last_link;
        self.last_link = (frames, lost);
        let df = frames.saturating_sub(f0);
        let dl = lost.saturating_sub(l0);
        // In 0.01 %: lost over expected (received + lost) since the previous SYS_STATUS.
        let drop = match df + dl {
            0 => 0,
            n => (dl * 10_000 / n) as u16,
        };
        MavMessage::SYS_STATUS(m::SYS_STATUS_DATA {
            onboard_control_sensors_present: present,
            onboard_control_sensors_enabled: enabled,
            onboard_control_sensors_health: health,
            load: 0,
            voltage_battery: u16::MAX,
            current_battery: -1,
            drop_rate_comm: drop,
            errors_comm: (s.crc_errors & 0xFFFF) as u16,
            battery_remaining: -1,
            ..m::SYS_STATUS_DATA::DEFAULT
        })
    }

    /// One datagram from the ground: every MAVLink 2 message in it is handled and its answers
    /// queued for the next [`Telemetry::tick`]. Bytes that are no valid message are counted and
    /// cost nothing else. With signing on, a message without a valid signature is refused
    /// before it is parsed.
    pub fn receive(&mut self, datagram: &[u8], snap: &Snapshot, vehicle: &mut dyn Vehicle) {
        use mavlink::Message as _;
        let mut reader = mavlink::MavlinkReader::new(datagram);
        loop {
            let raw = match reader.read_raw_message::<MavMessage>(mavlink::MavlinkVersion::V2) {
                Ok(mavlink::MAVLinkMessageRaw::V2(raw)) => raw,
                // Only MAVLink 2 is read; the filter lets no other through.
                Ok(mavlink::MAVLinkMessageRaw::V1(_)) => {
                    self.stats.garbage += 1;
                    continue;
                }
                Err(mavlink::error::MessageReadError::Io(_)) => break,
                Err(_) => {
                    self.stats.garbage += 1;
                    continue;
                }
            };
            if !self.signature_ok(&raw) {
                continue;
            }
            match MavMessage::parse(mavlink::MavlinkVersion::V2, raw.message_id(), raw.payload()) {
                Ok(msg) => {
                    self.stats.received += 1;
                    let from = MavHeader {
                        system_id: raw.system_id(),
                        component_id: raw.component_id(),
                        sequence: raw.sequence(),
                    };
                    self.handle(from, msg, snap, vehicle);
                }
                Err(_) => self.stats.garbage += 1,
            }
        }
    }

    /// With signing off, every message; with it on, a signed one whose signature is ours and whose
    /// timestamp is newer than its stream's (the crate's [`mavlink::SigningData`] keeps the
    /// streams), the refusals counted by kind.
    fn signature_ok(&mut self, raw: &mavlink::MAVLinkV2MessageRaw) -> bool {
        let Some(s) = &self.signing else { return true };
        if raw.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED == 0 {
            self.stats.unsigned += 1;
            return false;
        }
        if s.data.verify_signature(raw) {
            return true;
        }
        let mut expected = [0u8; mavlink::consts::v2::SIGNATURE_VALUE_SIZE];
        raw.calculate_signature(&s.key, &mut expected);
        if expected == raw.signature_value() {
            self.stats.replayed += 1;
        } else {
            self.stats.bad_signature += 1;
        }
        false
    }

    fn for_us(&self, system: u8, component: u8) -> bool {
        let sys = u32::from(system);
        (system == 0 || sys == self.header.system_id)
            && (component == 0 || component == self.header.component_id)
    }

    fn handle(
        &mut self,
        from: MavHeader,
        msg: MavMessage,
        snap: &Snapshot,
        vehicle: &mut dyn Vehicle,
    ) {
        match msg {
            // No missions: an empty list, so that a ground station's mission download ends at once
            // instead of retrying (QGroundControl asks on every connection).
            MavMessage::MISSION_REQUEST_LIST(r)
                if self.for_us(r.target_system, r.target_component) =>
            {
                self.outbox
                    .push_back(MavMessage::MISSION_COUNT(m::MISSION_COUNT_DATA {
                        count: 0,
                        target_system: u8::try_from(from.system_id).unwrap_or(0),
                        target_component: from.component_id,
                    }));
            }
            MavMessage::PARAM_REQUEST_LIST(r)
                if self.for_us(r.target_system, r.target_component) =>
            {
                for k in 0..PARAMS.len() {
                    self.queue_param(k);
                }
            }
            MavMessage::PARAM_REQUEST_READ(r)
                if self.for_us(r.target_system, r.target_component) =>
            {
                let k = match usize::try_from(r.param_index) {
                    Ok(i) if i < PARAMS.len() => Some(i),
                    _ => params::index_of(r.param_id.to_str().unwrap_or("")),
                };
                if let Some(k) = k {
                    self.queue_param(k);
                }
            }
            MavMessage::PARAM_SET(r) if self.for_us(r.target_system, r.target_component) => {
                if let Some(k) = params::index_of(r.param_id.to_str().unwrap_or("")) {
                    let value = typed_value(r.param_value);
                    let result = self.set_param(k, value, snap, vehicle);
                    if let Err(why) = result {
                        self.refused(&why);
                    }
                    // Applied or not, the value now in force.
                    self.queue_param(k);
                }
            }
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                let result = self.command(&c);
                self.outbox
                    .push_back(MavMessage::COMMAND_ACK(m::COMMAND_ACK_DATA {
                        command: c.command,
                        result,
                    }));
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(t)
                if self.for_us(t.target_system, t.target_component) =>
            {
                match self.set_point(&t, snap, vehicle) {
                    Ok(p) => {
                        self.stats.setpoints += 1;
                        self.outbox.push_back(position_target(snap, p));
                    }
                    Err(why) => self.refused(&why),
                }
            }
            _ => {}
        }
    }

    fn refused(&mut self, why: &str) {
        self.stats.refused += 1;
        self.outbox
            .push_back(statustext(m::MavSeverity::MAV_SEVERITY_WARNING, why));
    }

    fn queue_param(&mut self, k: usize) {
        let Some(p) = PARAMS.get(k) else { return };
        self.outbox
            .push_back(MavMessage::PARAM_VALUE(m::PARAM_VALUE_DATA {
                param_value: p.value(&self.tunable.config) as f32,
                param_count: PARAMS.len() as u16,
                param_index: k as u16,
                param_id: p.name.into(),
                param_type: m::MavParamType::MAV_PARAM_TYPE_REAL32,
            }));
    }

    /// Sets parameter `k`: the loader's rules, then the vehicle (for the controller's), then
    /// committed; any refusal leaves everything as it was.
    fn set_param(
        &mut self,
        k: usize,
        value: f64,
        snap: &Snapshot,
        vehicle: &mut dyn Vehicle,
    ) -> Result<(), String> {
        let p = PARAMS.get(k).ok_or("no such parameter")?;
        if p.kind == ParamKind::HoverPoint && snap.mcu_mode == FlightMode::AutonomousHover {
            return Err(format!(
                "{}: in flight, move the set point (SET_POSITION_TARGET_LOCAL_NED)",
                p.name
            ));
        }
        let new = self
            .tunable
            .with_numbers(&[(&p.key(), value)])
            .map_err(|e| short_error(&e))?;
        self.commit(new, p.kind, vehicle)?;
        self.stats.params_set += 1;
        Ok(())
    }

    fn commit(
        &mut self,
        new: Tunable,
        kind: ParamKind,
        vehicle: &mut dyn Vehicle,
    ) -> Result<(), String> {
        match kind {
            ParamKind::Rate => {}
            // A few comparisons and the notches' coefficients: no redesign to pace.
            ParamKind::Estimator => vehicle.apply_estimator(&new.config)?,
            ParamKind::Controller | ParamKind::HoverPoint => {
                if self.applied_since_tick {
                    return Err("one controller change per frame: send again".to_owned());
                }
                vehicle.apply(&new.config)?;
                self.applied_since_tick = true;
            }
        }
        self.tunable = new;
        self.reschedule();
        Ok(())
    }

    fn command(&mut self, c: &m::COMMAND_LONG_DATA) -> m::MavResult {
        use m::MavCmd as C;
        use m::MavResult as R;
        match c.command {
            C::MAV_CMD_REQUEST_MESSAGE => {
                let id = c.param1 as u32;
                if id == AUTOPILOT_VERSION_ID {
                    self.outbox.push_back(autopilot_version());
                    R::MAV_RESULT_ACCEPTED
                } else if let Some(k) = STREAM_MSG_IDS.iter().position(|i| *i == id) {
                    if let Some(s) = self.schedule.get_mut(k) {
                        s.once = true;
                    }
                    R::MAV_RESULT_ACCEPTED
                } else if id == 22 {
                    // PARAM_VALUE: the first parameter (param2 is its index).
                    let k = (c.param2.max(0.0) as usize).min(PARAMS.len().saturating_sub(1));
                    self.queue_param(k);
                    R::MAV_RESULT_ACCEPTED
                } else {
                    R::MAV_RESULT_UNSUPPORTED
                }
            }
            // Superseded by MAV_CMD_REQUEST_MESSAGE, still what older ground stations send.
            #[allow(deprecated)]
            C::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.outbox.push_back(autopilot_version());
                R::MAV_RESULT_ACCEPTED
            }
            // Write the parameters to the daemon's file (param1 = 1); reading them back from it
            // (0) is a restart's job.
            C::MAV_CMD_PREFLIGHT_STORAGE if c.param1 == 1.0 => {
                if self.store_allowed {
                    self.store_request = Some(self.tunable.to_toml_string());
                    R::MAV_RESULT_ACCEPTED
                } else {
                    self.refused("no file to write the parameters to");
                    R::MAV_RESULT_DENIED
                }
            }
            C::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = c.param1 as u32;
                let Some(k) = STREAM_MSG_IDS.iter().position(|i| *i == id) else {
                    return R::MAV_RESULT_UNSUPPORTED;
                };
                let interval_us = f64::from(c.param2);
                let hz = if interval_us == 0.0 {
                    self.default_rates_hz.get(k).copied().unwrap_or(0.0)
                } else if interval_us < 0.0 {
                    0.0
                } else {
                    1e6 / interval_us
                };
                let Some(name) = TELEMETRY_STREAMS.get(k) else {
                    return R::MAV_RESULT_FAILED;
                };
                let key = format!("telemetry.rates_hz.{name}");
                match self.tunable.with_numbers(&[(&key, hz)]) {
                    Ok(new) => {
                        self.tunable = new;
                        self.reschedule();
                        R::MAV_RESULT_ACCEPTED
                    }
                    Err(e) => {
                        let why = short_error(&e);
                        self.refused(&why);
                        R::MAV_RESULT_DENIED
                    }
                }
            }
            _ => R::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// Moves the hover set point: position only, in the local NED frame, only while the
    /// controller flies (the pilot's switch in autonomous, no failsafe), clamped to the envelope.
    /// Returns the set point now in force.
    fn set_point(
        &mut self,
        t: &m::SET_POSITION_TARGET_LOCAL_NED_DATA,
        snap: &Snapshot,
        vehicle: &mut dyn Vehicle,
    ) -> Result<[f64; 3], String> {
        use m::PositionTargetTypemask as T;
        if t.coordinate_frame != m::MavFrame::MAV_FRAME_LOCAL_NED {
            return Err("set point: only MAV_FRAME_LOCAL_NED".to_owned());
        }
        let position = T::POSITION_TARGET_TYPEMASK_X_IGNORE
            | T::POSITION_TARGET_TYPEMASK_Y_IGNORE
            | T::POSITION_TARGET_TYPEMASK_Z_IGNORE;
        if t.type_mask.intersects(position) {
            return Err("set point: position only (x, y, z)".to_owned());
        }
        match mode_of(snap) {
            FlightMode::AutonomousHover => {}
            FlightMode::Manual => {
                return Err("set point refused: manual (pilot's switch)".to_owned())
            }
            FlightMode::Failsafe => return Err("set point refused: failsafe".to_owned()),
        }
        let target = [f64::from(t.x), f64::from(t.y), f64::from(t.z)];
        if !target.iter().all(|v| v.is_finite()) {
            return Err("set point: not finite".to_owned());
        }
        let p = clamp_set_point(target, snap.position_ned_m, snap.max_distance_m);
        let new = self
            .tunable
            .with_numbers(&[
                ("control.hover_ned_m[0]", p[0]),
                ("control.hover_ned_m[1]", p[1]),
                ("control.hover_ned_m[2]", p[2]),
            ])
            .map_err(|e| short_error(&e))?;
        self.commit(new, ParamKind::HoverPoint, vehicle)?;
        if p != target {
            self.outbox.push_back(statustext(
                m::MavSeverity::MAV_SEVERITY_NOTICE,
                &format!("set point clamped to {:.1} {:.1} {:.1}", p[0], p[1], p[2]),
            ));
        }
        Ok(p)
    }
}

/// The set point clamped to the envelope: at most [`SETPOINT_ENVELOPE_FRACTION`] of
/// `max_distance_m` from where the helicopter is (`from`), and at least
/// [`SETPOINT_MIN_HEIGHT_M`] up.
pub fn clamp_set_point(target: [f64; 3], from: [f64; 3], max_distance_m: f64) -> [f64; 3] {
    let mut p = target;
    p[2] = p[2].min(-SETPOINT_MIN_HEIGHT_M);
    let d = [p[0] - from[0], p[1] - from[1], p[2] - from[2]];
    let norm = d.iter().map(|v| v * v).sum::<f64>().sqrt();
    let reach = (max_distance_m * SETPOINT_ENVELOPE_FRACTION).max(0.0);
    if norm > reach && norm > 0.0 {
        let k = reach / norm;
        p = [from[0] + d[0] * k, from[1] + d[1] * k, from[2] + d[2] * k];
        p[2] = p[2].min(-SETPOINT_MIN_HEIGHT_M);
    }
    p
}

/// The number a user typed, from the REAL32 that carried it: the shortest decimal that is that
/// REAL32, read as f64 (0.9999 stays 0.9999, not 0.99989998: a gate's probability below 0.9999
/// takes the 0.999 quantile, `heli_ekf::update::chi2_quantile`). A ground station that sends
/// back the PARAM_VALUE it was shown therefore changes nothing.
fn typed_value(v: f32) -> f64 {
    v.to_string().parse().unwrap_or(f64::from(v))
}

/// A loader error for a 50-character STATUSTEXT: the key and what was expected (the file's
/// name is the daemon's own, and the log has the whole message).
fn short_error(e: &heli_config::ConfigError) -> String {
    let text = e.to_string();
    match e.key() {
        Some(key) => text
            .split_once(&format!("{key}: "))
            .map_or(text.clone(), |(_, rest)| format!("{key}: {rest}")),
        None => text,
    }
}

fn heartbeat(s: &Snapshot) -> MavMessage {
    use m::MavModeFlag as F;
    let mode = mode_of(s);
    let mut base = F::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    base |= match mode {
        FlightMode::Manual | FlightMode::Failsafe => F::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
        FlightMode::AutonomousHover => {
            F::MAV_MODE_FLAG_STABILIZE_ENABLED
                | F::MAV_MODE_FLAG_GUIDED_ENABLED
                | F::MAV_MODE_FLAG_AUTO_ENABLED
        }
    };
    if !s.on_ground {
        base |= F::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    let system_status = match (mode, s.on_ground) {
        (FlightMode::Failsafe, _) => m::MavState::MAV_STATE_CRITICAL,
        (_, true) => m::MavState::MAV_STATE_STANDBY,
        (_, false) => m::MavState::MAV_STATE_ACTIVE,
    };
    MavMessage::HEARTBEAT(m::HEARTBEAT_DATA {
        custom_mode: mode.custom_mode(),
        mavtype: m::MavType::MAV_TYPE_HELICOPTER,
        autopilot: m::MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode: base,
        system_status,
        mavlink_version: 3,
    })
}

fn highres_imu(s: &Snapshot, us: u64) -> MavMessage {
    use m::HighresImuUpdatedFlags as U;
    let mut d = m::HIGHRES_IMU_DATA {
        time_usec: us,
        ..m::HIGHRES_IMU_DATA::DEFAULT
    };
    let mut fields = U::empty();
    if let Some(a) = s.accel_mps2 {
        (d.xacc, d.yacc, d.zacc) = (a[0] as f32, a[1] as f32, a[2] as f32);
        fields |=
            U::HIGHRES_IMU_UPDATED_XACC | U::HIGHRES_IMU_UPDATED_YACC | U::HIGHRES_IMU_UPDATED_ZACC;
    }
    if let Some(g) = s.gyro_radps {
        (d.xgyro, d.ygyro, d.zgyro) = (g[0] as f32, g[1] as f32, g[2] as f32);
        fields |= U::HIGHRES_IMU_UPDATED_XGYRO
            | U::HIGHRES_IMU_UPDATED_YGYRO
            | U::HIGHRES_IMU_UPDATED_ZGYRO;
    }
    if let Some(b) = s.mag_t {
        // Gauss = 10⁻⁴ T.
        (d.xmag, d.ymag, d.zmag) = (
            (b[0] * 1e4) as f32,
            (b[1] * 1e4) as f32,
            (b[2] * 1e4) as f32,
        );
        fields |=
            U::HIGHRES_IMU_UPDATED_XMAG | U::HIGHRES_IMU_UPDATED_YMAG | U::HIGHRES_IMU_UPDATED_ZMAG;
    }
    if let Some((pa, c)) = s.baro {
        d.abs_pressure = (pa / 100.0) as f32;
        d.temperature = c as f32;
        // The estimate's height above the take-off point: the barometer's zero.
        d.pressure_alt = (-s.position_ned_m[2]) as f32;
        fields |= U::HIGHRES_IMU_UPDATED_ABS_PRESSURE
            | U::HIGHRES_IMU_UPDATED_TEMPERATURE
            | U::HIGHRES_IMU_UPDATED_PRESSURE_ALT;
    }
    d.fields_updated = fields;
    MavMessage::HIGHRES_IMU(d)
}

fn estimator_status(s: &Snapshot, us: u64) -> MavMessage {
    use m::EstimatorStatusFlags as E;
    let mut flags = E::empty();
    if s.initialized && s.healthy {
        flags |= E::ESTIMATOR_ATTITUDE | E::ESTIMATOR_VELOCITY_VERT | E::ESTIMATOR_POS_VERT_ABS;
        if s.global.is_some() && !s.gps_lost {
            flags |= E::ESTIMATOR_VELOCITY_HORIZ
                | E::ESTIMATOR_POS_HORIZ_REL
                | E::ESTIMATOR_POS_HORIZ_ABS;
        } else {
            flags |= E::ESTIMATOR_PRED_POS_HORIZ_REL;
        }
    }
    if s.gyro_stuck {
        flags |= E::ESTIMATOR_ACCEL_ERROR;
    }
    let f = |v: f64| v as f32;
    // 0 for an aid not tested yet (what EKF2 sends before its first sample).
    let ratio = |aid: RatioAid| f(s.test_ratios.get(aid).unwrap_or(0.0));
    let horizontal = s.sigma_position_m[0].hypot(s.sigma_position_m[1]);
    MavMessage::ESTIMATOR_STATUS(m::ESTIMATOR_STATUS_DATA {
        time_usec: us,
        vel_ratio: ratio(RatioAid::GpsVel),
        pos_horiz_ratio: ratio(RatioAid::GpsPosHorizontal),
        // Both height aids are fused: the worse of the two.
        pos_vert_ratio: ratio(RatioAid::Baro).max(ratio(RatioAid::GpsPosVertical)),
        mag_ratio: ratio(RatioAid::Mag),
        hagl_ratio: 0.0,
        tas_ratio: 0.0,
        pos_horiz_accuracy: f(horizontal),
        pos_vert_accuracy: f(s.sigma_position_m[2]),
        flags,
    })
}

fn position_target(s: &Snapshot, p: [f64; 3]) -> MavMessage {
    use m::PositionTargetTypemask as T;
    MavMessage::POSITION_TARGET_LOCAL_NED(m::POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: (s.t_s.max(0.0) * 1e3).round() as u32,
        x: p[0] as f32,
        y: p[1] as f32,
        z: p[2] as f32,
        type_mask: T::all()
            & !(T::POSITION_TARGET_TYPEMASK_X_IGNORE
                | T::POSITION_TARGET_TYPEMASK_Y_IGNORE
                | T::POSITION_TARGET_TYPEMASK_Z_IGNORE),
        coordinate_frame: m::MavFrame::MAV_FRAME_LOCAL_NED,
        ..m::POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
    })
}

fn autopilot_version() -> MavMessage {
    use m::MavProtocolCapability as P;
    let v = |s: &str| s.parse::<u32>().unwrap_or(0);
    // Semantic version in the MAVLink layout: major, minor, patch, type (255: release).
    let version = (v(env!("CARGO_PKG_VERSION_MAJOR")) << 24)
        | (v(env!("CARGO_PKG_VERSION_MINOR")) << 16)
        | (v(env!("CARGO_PKG_VERSION_PATCH")) << 8)
        | 255;
    MavMessage::AUTOPILOT_VERSION(m::AUTOPILOT_VERSION_DATA {
        capabilities: P::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | P::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            | P::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        flight_sw_version: version,
        ..m::AUTOPILOT_VERSION_DATA::DEFAULT
    })
}

fn statustext(severity: m::MavSeverity, text: &str) -> MavMessage {
    // 50 bytes, cut at a character boundary.
    let mut end = text.len().min(50);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    MavMessage::STATUSTEXT(m::STATUSTEXT_DATA {
        severity,
        text: text.get(..end).unwrap_or("").into(),
    })
}

/// The STATUSTEXT of what changed between two snapshots.
fn events(
    before: &Conditions,
    now: &Conditions,
    s: &Snapshot,
) -> Vec<(m::MavSeverity, &'static str)> {
    use m::MavSeverity as S;
    let mut out = Vec::new();
    let edge = |a: bool, b: bool| (!a && b, a && !b);
    let table: [(bool, bool, S, &'static str, &'static str); 6] = [
        (
            before.failsafe,
            now.failsafe,
            S::MAV_SEVERITY_CRITICAL,
            "Failsafe: servos to the pilot",
            "Failsafe over",
        ),
        (
            before.baro_stuck,
            now.baro_stuck,
            S::MAV_SEVERITY_ERROR,
            "Barometer stuck: excluded",
            "Barometer back",
        ),
        (
            before.gyro_stuck,
            now.gyro_stuck,
            S::MAV_SEVERITY_CRITICAL,
            "Gyro lost: model-only rates",
            "Gyro back",
        ),
        (
            before.gps_lost,
            now.gps_lost,
            S::MAV_SEVERITY_ERROR,
            "GPS lost",
            "GPS back",
        ),
        (
            before.unhealthy,
            now.unhealthy,
            S::MAV_SEVERITY_ERROR,
            "Estimate unhealthy",
            "Estimate healthy",
        ),
        (
            before.autonomous,
            now.autonomous,
            S::MAV_SEVERITY_NOTICE,
            "Autonomous hover engaged",
            "Autonomous hover off",
        ),
    ];
    for (a, b, severity, on, off) in table {
        match edge(a, b) {
            (true, _) => out.push((severity, on)),
            (_, true) => out.push((S::MAV_SEVERITY_INFO, off)),
            _ => {}
        }
    }
    let _ = s;
    out
}

#[cfg(test)]
mod tests;
