use super::*;
use std::path::Path;

const SHIPPED: &str = include_str!("../../../config/paper-heli.toml");

fn telemetry() -> Telemetry {
    Telemetry::new(Tunable::parse_str(SHIPPED, Path::new("paper-heli.toml")).expect("shipped"))
}

/// A vehicle that records what it was given, and refuses when told to.
#[derive(Default)]
struct Recorder {
    applied: Vec<DaemonConfig>,
    /// What the estimator was given.
    estimator: Vec<DaemonConfig>,
    refuse: bool,
}

/// `config` into `into`, unless the vehicle refuses.
fn record(refuse: bool, into: &mut Vec<DaemonConfig>, config: &DaemonConfig) -> Result<(), String> {
    if refuse {
        return Err("refused".to_owned());
    }
    into.push(config.clone());
    Ok(())
}

impl Vehicle for Recorder {
    fn apply(&mut self, config: &DaemonConfig) -> Result<(), String> {
        record(self.refuse, &mut self.applied, config)
    }

    fn apply_estimator(&mut self, config: &DaemonConfig) -> Result<(), String> {
        record(self.refuse, &mut self.estimator, config)
    }
}

/// What most tests start from: the shipped telemetry, a hovering snapshot at 1 s, a vehicle
/// that records what it is given.
struct Ground {
    t: Telemetry,
    s: Snapshot,
    v: Recorder,
}

impl Ground {
    fn new() -> Self {
        Self {
            t: telemetry(),
            s: hovering(1.0),
            v: Recorder::default(),
        }
    }
}

fn hovering(t_s: f64) -> Snapshot {
    Snapshot {
        t_s,
        mcu_mode: FlightMode::AutonomousHover,
        command_mode: FlightMode::AutonomousHover,
        healthy: true,
        initialized: true,
        heading_known: true,
        q: [0.9961947, 0.0, 0.0, 0.0871557],
        euler_rad: [0.01, -0.02, 10f64.to_radians()],
        rates_radps: [0.1, 0.2, 0.3],
        position_ned_m: [1.25, -2.5, -3.0],
        velocity_ned_mps: [0.5, 0.0, -0.1],
        global: Some([48.85, 2.35, 80.0]),
        hover_ned_m: Some([0.0, 0.0, -3.0]),
        max_distance_m: 30.0,
        baro: Some((100_900.0, 21.5)),
        ..Snapshot::default()
    }
}

fn parse(bytes: &[u8]) -> Vec<(MavHeader, MavMessage)> {
    let mut r = mavlink::MavlinkReader::new(bytes);
    let mut out = Vec::new();
    while let Ok(m) = r.read_message::<MavMessage>(mavlink::MavlinkVersion::V2) {
        out.push(m);
    }
    out
}

fn tick(t: &mut Telemetry, s: &Snapshot) -> Vec<MavMessage> {
    let mut bytes = Vec::new();
    t.tick(s, &mut |b| bytes.extend_from_slice(b));
    parse(&bytes).into_iter().map(|(_, m)| m).collect()
}

fn encode(msg: &MavMessage) -> Vec<u8> {
    let mut buf = Vec::new();
    let h = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    mavlink::write_v2_msg(&mut buf, h, msg).expect("encode");
    buf
}

fn param_set(name: &str, value: f32) -> Vec<u8> {
    encode(&MavMessage::PARAM_SET(m::PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
        param_type: m::MavParamType::MAV_PARAM_TYPE_REAL32,
    }))
}

fn param_values(msgs: &[MavMessage]) -> Vec<(String, f32)> {
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::PARAM_VALUE(v) => Some((
                v.param_id
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_owned(),
                v.param_value,
            )),
            _ => None,
        })
        .collect()
}

#[test]
fn every_stream_round_trips_with_the_snapshots_values() {
    let mut t = telemetry();
    let s = hovering(12.3456);
    let mut bytes = Vec::new();
    t.tick(&s, &mut |b| bytes.extend_from_slice(b));
    let msgs = parse(&bytes);
    // The first tick sends every stream once (GPS_RAW_INT has no GPS yet: 11 of 12).
    assert_eq!(msgs.len(), 11, "{msgs:?}");
    assert!(msgs
        .iter()
        .all(|(h, _)| h.system_id == 1 && h.component_id == 1));
    let seqs: Vec<u8> = msgs.iter().map(|(h, _)| h.sequence).collect();
    assert_eq!(seqs, (0..11).collect::<Vec<u8>>());
    for (_, msg) in &msgs {
        match msg {
            MavMessage::HEARTBEAT(h) => {
                assert_eq!(h.mavtype, m::MavType::MAV_TYPE_HELICOPTER);
                assert_eq!(h.custom_mode, 1);
                assert_eq!(h.system_status, m::MavState::MAV_STATE_ACTIVE);
                assert!(h
                    .base_mode
                    .contains(m::MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED));
            }
            MavMessage::ATTITUDE(a) => {
                assert_eq!(a.time_boot_ms, 12_346);
                assert!((f64::from(a.roll) - 0.01).abs() < 1e-7);
                assert!((f64::from(a.yaw) - 10f64.to_radians()).abs() < 1e-7);
                assert!((f64::from(a.yawspeed) - 0.3).abs() < 1e-7);
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                assert_eq!((p.x, p.y, p.z), (1.25, -2.5, -3.0));
            }
            MavMessage::GLOBAL_POSITION_INT(g) => {
                assert_eq!((g.lat, g.lon, g.alt), (488_500_000, 23_500_000, 80_000));
                assert_eq!(g.relative_alt, 3000);
                assert_eq!(g.hdg, 1000);
            }
            MavMessage::SCALED_PRESSURE(p) => {
                assert!((p.press_abs - 1009.0).abs() < 1e-3);
                assert_eq!(p.temperature, 2150);
            }
            MavMessage::SYS_STATUS(st) => {
                let gps = m::MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS;
                assert!(st.onboard_control_sensors_present.contains(gps));
                assert!(st.onboard_control_sensors_health.contains(gps));
            }
            _ => {}
        }
    }
}

/// ESTIMATOR_STATUS carries the filter's test ratios: each aid's, the vertical one the worse of
/// the barometer's and the GPS's, 0 for an aid not tested yet.
#[test]
fn estimator_status_carries_the_filters_test_ratios() {
    use heli_ekf::ratios::{RatioAid as A, TestRatios};
    let status = |ratios: TestRatios| {
        let mut t = telemetry();
        let s = Snapshot {
            test_ratios: ratios,
            ..hovering(1.0)
        };
        tick(&mut t, &s)
            .into_iter()
            .find_map(|m| match m {
                MavMessage::ESTIMATOR_STATUS(e) => Some(e),
                _ => None,
            })
            .expect("ESTIMATOR_STATUS")
    };
    let e = status(
        TestRatios::default()
            .with(A::GpsPosHorizontal, 0.25)
            .with(A::GpsPosVertical, 0.5)
            .with(A::GpsVel, 1.5)
            .with(A::Baro, 0.125)
            .with(A::Mag, 0.75),
    );
    let got = (
        e.pos_horiz_ratio,
        e.pos_vert_ratio,
        e.vel_ratio,
        e.mag_ratio,
    );
    assert_eq!(got, (0.25, 0.5, 1.5, 0.75));
    let e = status(TestRatios::default().with(A::Baro, 2.0));
    let got = (
        e.pos_horiz_ratio,
        e.pos_vert_ratio,
        e.vel_ratio,
        e.mag_ratio,
    );
    assert_eq!(got, (0.0, 2.0, 0.0, 0.0));
}

#[test]
fn each_stream_keeps_its_rate_on_frames_at_75_hz() {
    let mut t = telemetry();
    let mut counts = std::collections::HashMap::<u32, usize>::new();
    let mut s = hovering(0.0);
    s.gps = Some(GpsRaw {
        fix: 3,
        fix_ok: true,
        num_sv: 8,
        ..GpsRaw::default()
    });
    for k in 0..(75 * 20) {
        s.t_s = f64::from(k) / 75.0;
        for m in tick(&mut t, &s) {
            *counts.entry(mavlink::Message::message_id(&m)).or_default() += 1;
        }
    }
    // 20 s: 20 heartbeats, 200 of each 10 Hz stream (± one for the ends).
    assert!((20..=21).contains(&counts[&0]), "{counts:?}");
    for id in &STREAM_MSG_IDS[1..] {
        let n = counts.get(id).copied().unwrap_or(0);
        assert!((199..=201).contains(&n), "message {id}: {n}");
    }
    // A stream set to 4 Hz by the parameter: 80 in the next 20 s.
    let mut v = Recorder::default();
    t.receive(&param_set("MAV_RATE_ATT", 4.0), &s, &mut v);
    assert!(v.applied.is_empty(), "a rate is the telemetry's own");
    let mut n = 0;
    for k in (75 * 20)..(75 * 40) {
        s.t_s = f64::from(k) / 75.0;
        n += tick(&mut t, &s)
            .iter()
            .filter(|m| matches!(m, MavMessage::ATTITUDE(_)))
            .count();
    }
    assert!((79..=81).contains(&n), "{n}");
}

#[test]
fn a_bad_value_is_refused_by_the_loaders_rule_and_the_value_stays() {
    let Ground { mut t, s, mut v } = Ground::new();
    t.receive(&param_set("CTL_MAX_TILT", 200.0), &s, &mut v);
    let msgs = tick(&mut t, &s);
    assert_eq!(param_values(&msgs), vec![("CTL_MAX_TILT".to_owned(), 20.0)]);
    assert!(v.applied.is_empty());
    let warned = msgs.iter().any(|m| {
        matches!(m, MavMessage::STATUSTEXT(x)
        if x.text.to_str().unwrap_or("").starts_with("control.max_tilt_deg: expected"))
    });
    assert!(warned, "{msgs:?}");
    // A good one: applied to the vehicle whole, and reported.
    t.receive(&param_set("LQR_Q_POS", 2.0), &s, &mut v);
    assert_eq!(
        param_values(&tick(&mut t, &s)),
        vec![("LQR_Q_POS".to_owned(), 2.0)]
    );
    assert_eq!(v.applied.len(), 1);
    assert_eq!(v.applied[0].control.q.position, 2.0);
    // The vehicle refuses (the design fails): not committed, the old value answered.
    v.refuse = true;
    t.receive(&param_set("LQR_Q_POS", 5.0), &s, &mut v);
    assert_eq!(
        param_values(&tick(&mut t, &s)),
        vec![("LQR_Q_POS".to_owned(), 2.0)]
    );
    assert_eq!(t.tunable().config.control.q.position, 2.0);
    assert_eq!(t.stats().refused, 2);
    // The hover point by parameter only off the controller (manual): in flight it is the set point's.
    v.refuse = false;
    t.receive(&param_set("HOVER_D", -6.0), &s, &mut v);
    assert_eq!(
        param_values(&tick(&mut t, &s)),
        vec![("HOVER_D".to_owned(), -3.0)]
    );
    let manual = Snapshot {
        mcu_mode: FlightMode::Manual,
        command_mode: FlightMode::AutonomousHover,
        ..s
    };
    t.receive(&param_set("HOVER_D", -6.0), &manual, &mut v);
    assert_eq!(
        param_values(&tick(&mut t, &s)),
        vec![("HOVER_D".to_owned(), -6.0)]
    );
}

/// The gates and the notch go to the estimator (never the controller), each change checked by the
/// loader's rule first (a probability of 1.5, a notch wider than half the IMU rate: refused, the
/// value unchanged), the estimator's refusal leaving the value as it was; a burst is not paced
/// (no redesign behind it).
#[test]
fn the_gates_and_the_notch_are_the_estimators_whole_or_refused() {
    let Ground { mut t, s, mut v } = Ground::new();
    t.receive(&param_set("EKF_GATE_BARO", 0.99), &s, &mut v);
    t.receive(&param_set("IMU_NF0_FRQ", 30.0), &s, &mut v);
    assert_eq!(
        param_values(&tick(&mut t, &s)),
        vec![
            ("EKF_GATE_BARO".to_owned(), 0.99),
            ("IMU_NF0_FRQ".to_owned(), 30.0)
        ]
    );
    assert!(v.applied.is_empty(), "not the controller's");
    assert_eq!(v.estimator.len(), 2, "both in one frame");
    let last = &v.estimator[1].ekf;
    assert_eq!(
        last.gate_probability[3], 0.99,
        "the number typed, not its REAL32"
    );
    assert_eq!(last.notches[0].centre_hz, 30.0);
    for (name, bad, kept) in [("EKF_GATE_GPOS", 1.5, 0.9999), ("IMU_NF0_BW", 40.0, 4.0)] {
        t.receive(&param_set(name, bad), &s, &mut v);
        assert_eq!(
            param_values(&tick(&mut t, &s)),
            vec![(name.to_owned(), kept as f32)]
        );
    }
    v.refuse = true;
    t.receive(&param_set("EKF_GATE_MAG", 0.95), &s, &mut v);
    assert_eq!(
        param_values(&tick(&mut t, &s)),
        vec![("EKF_GATE_MAG".to_owned(), 0.9999)]
    );
    assert_eq!(v.estimator.len(), 2);
    assert_eq!(t.stats().refused, 3);
    assert_eq!(t.tunable().config.ekf.gate_probability[2], 0.9999);
    // The value shown, sent back: the same configuration (0.9999's REAL32 is 0.99989998, whose
    // gate would be 0.999's quantile).
    v.refuse = false;
    let before = t.tunable().config.clone();
    t.receive(&param_set("EKF_GATE_MAG", 0.9999), &s, &mut v);
    tick(&mut t, &s);
    assert_eq!(t.tunable().config, before);
}

#[test]
fn the_list_has_every_parameter_with_its_index() {
    let Ground { mut t, s, .. } = Ground::new();
    let list = encode(&MavMessage::PARAM_REQUEST_LIST(
        m::PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        },
    ));
    t.receive(&list, &s, &mut Recorder::default());
    let values = param_values(&tick(&mut t, &s));
    assert_eq!(values.len(), PARAMS.len());
    assert!(PARAMS.iter().all(|p| p.name.len() <= 16));
    assert_eq!(values[12], ("HOVER_D".to_owned(), -3.0));
    // Not for us: ignored.
    let other = encode(&MavMessage::PARAM_REQUEST_LIST(
        m::PARAM_REQUEST_LIST_DATA {
            target_system: 7,
            target_component: 1,
        },
    ));
    t.receive(&other, &s, &mut Recorder::default());
    assert!(param_values(&tick(&mut t, &s)).is_empty());
}

fn command(cmd: m::MavCmd, p1: f32, p2: f32) -> Vec<u8> {
    encode(&MavMessage::COMMAND_LONG(m::COMMAND_LONG_DATA {
        param1: p1,
        param2: p2,
        command: cmd,
        target_system: 1,
        target_component: 1,
        ..m::COMMAND_LONG_DATA::DEFAULT
    }))
}

fn acks(msgs: &[MavMessage]) -> Vec<(m::MavCmd, m::MavResult)> {
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_ACK(a) => Some((a.command, a.result)),
            _ => None,
        })
        .collect()
}

#[test]
fn commands_are_acknowledged() {
    use m::MavCmd as C;
    use m::MavResult as R;
    let Ground { mut t, s, mut v } = Ground::new();
    t.receive(&command(C::MAV_CMD_REQUEST_MESSAGE, 148.0, 0.0), &s, &mut v);
    let msgs = tick(&mut t, &s);
    assert_eq!(
        acks(&msgs),
        vec![(C::MAV_CMD_REQUEST_MESSAGE, R::MAV_RESULT_ACCEPTED)]
    );
    assert!(msgs
        .iter()
        .any(|m| matches!(m, MavMessage::AUTOPILOT_VERSION(_))));
    // 50 Hz attitude: accepted, and the parameter says so; 1000 Hz: above the frame rate, denied.
    t.receive(
        &command(C::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 20_000.0),
        &s,
        &mut v,
    );
    assert_eq!(
        acks(&tick(&mut t, &s)),
        vec![(C::MAV_CMD_SET_MESSAGE_INTERVAL, R::MAV_RESULT_ACCEPTED)]
    );
    assert_eq!(t.tunable().config.telemetry.rates_hz[1], 50.0);
    t.receive(
        &command(C::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 1_000.0),
        &s,
        &mut v,
    );
    assert_eq!(
        acks(&tick(&mut t, &s)),
        vec![(C::MAV_CMD_SET_MESSAGE_INTERVAL, R::MAV_RESULT_DENIED)]
    );
    assert_eq!(t.tunable().config.telemetry.rates_hz[1], 50.0);
    // Off, then back to the configured rate.
    t.receive(
        &command(C::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, -1.0),
        &s,
        &mut v,
    );
    let _ = tick(&mut t, &s);
    assert_eq!(t.tunable().config.telemetry.rates_hz[1], 0.0);
    t.receive(
        &command(C::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 0.0),
        &s,
        &mut v,
    );
    let _ = tick(&mut t, &s);
    assert_eq!(t.tunable().config.telemetry.rates_hz[1], 10.0);
    // What we do not do: unsupported (arming is the pilot's switch).
    t.receive(
        &command(C::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
        &s,
        &mut v,
    );
    assert_eq!(
        acks(&tick(&mut t, &s)),
        vec![(C::MAV_CMD_COMPONENT_ARM_DISARM, R::MAV_RESULT_UNSUPPORTED)]
    );
    assert!(v.applied.is_empty());
}

fn set_point(x: f32, y: f32, z: f32) -> Vec<u8> {
    use m::PositionTargetTypemask as T;
    encode(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
        m::SET_POSITION_TARGET_LOCAL_NED_DATA {
            x,
            y,
            z,
            type_mask: T::all()
                & !(T::POSITION_TARGET_TYPEMASK_X_IGNORE
                    | T::POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | T::POSITION_TARGET_TYPEMASK_Z_IGNORE),
            target_system: 1,
            target_component: 1,
            coordinate_frame: m::MavFrame::MAV_FRAME_LOCAL_NED,
            ..m::SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
        },
    ))
}

#[test]
fn the_set_point_moves_only_under_the_controller_and_inside_the_envelope() {
    let Ground { mut t, s, mut v } = Ground::new();
    for mode in [FlightMode::Manual, FlightMode::Failsafe] {
        let other = Snapshot {
            mcu_mode: mode,
            ..s
        };
        t.receive(&set_point(2.0, 1.0, -4.0), &other, &mut v);
        let msgs = tick(&mut t, &other);
        assert!(
            msgs.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(x)
            if x.text.to_str().unwrap_or("").starts_with("set point refused"))),
            "{mode:?}"
        );
    }
    // The daemon asked for failsafe (estimate unfit) with the switch in autonomous: refused too.
    let unfit = Snapshot {
        command_mode: FlightMode::Failsafe,
        ..s
    };
    t.receive(&set_point(2.0, 1.0, -4.0), &unfit, &mut v);
    assert!(v.applied.is_empty());
    assert_eq!(t.stats().setpoints, 0);
    // Under the controller: applied.
    t.receive(&set_point(2.0, 1.0, -4.0), &s, &mut v);
    let msgs = tick(&mut t, &s);
    assert!(msgs.iter().any(|m| matches!(m, MavMessage::POSITION_TARGET_LOCAL_NED(p) if (p.x, p.y, p.z) == (2.0, 1.0, -4.0))));
    assert_eq!(
        v.applied.last().map(|c| c.control.hover_ned_m),
        Some([2.0, 1.0, -4.0])
    );
    // Far away and underground: clamped to half the envelope (15 m) from where it is, 1 m up.
    t.receive(&set_point(100.0, -2.5, 5.0), &s, &mut v);
    let p = v
        .applied
        .last()
        .map(|c| c.control.hover_ned_m)
        .unwrap_or_default();
    let d = ((p[0] - 1.25).powi(2) + (p[1] + 2.5).powi(2) + (p[2] + 3.0).powi(2)).sqrt();
    assert!((d - 15.0).abs() < 1e-9 && p[2] <= -1.0, "{p:?}");
    assert_eq!(t.stats().setpoints, 2);
    // Position ignored in the mask: refused.
    let mut velocity_only = set_point(1.0, 1.0, -3.0);
    velocity_only = {
        let mut msgs = parse(&velocity_only);
        let Some((_, MavMessage::SET_POSITION_TARGET_LOCAL_NED(mut d))) = msgs.pop() else {
            panic!("parsed")
        };
        d.type_mask = m::PositionTargetTypemask::all();
        encode(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(d))
    };
    t.receive(&velocity_only, &s, &mut v);
    assert_eq!(t.stats().setpoints, 2);
}

#[test]
fn events_become_statustext_once() {
    let Ground { mut t, s, .. } = Ground::new();
    let _ = tick(&mut t, &s);
    let lost = Snapshot {
        gps_lost: true,
        baro_stuck: true,
        ..hovering(1.1)
    };
    let texts = |msgs: Vec<MavMessage>| -> Vec<String> {
        msgs.iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(x) => Some(
                    x.text
                        .to_str()
                        .unwrap_or("")
                        .trim_end_matches('\0')
                        .to_owned(),
                ),
                _ => None,
            })
            .collect()
    };
    let first = texts(tick(&mut t, &lost));
    assert_eq!(first, vec!["Barometer stuck: excluded", "GPS lost"]);
    assert!(texts(tick(&mut t, &Snapshot { t_s: 1.2, ..lost })).is_empty());
    let fs = Snapshot {
        mcu_mode: FlightMode::Failsafe,
        t_s: 1.3,
        ..lost
    };
    assert_eq!(
        texts(tick(&mut t, &fs)),
        vec!["Failsafe: servos to the pilot", "Autonomous hover off"]
    );
}

#[test]
fn garbage_from_the_ground_costs_nothing_but_itself() {
    let Ground { mut t, s, mut v } = Ground::new();
    let mut junk: Vec<u8> = (0..=255u8).cycle().take(3000).collect();
    junk.extend(param_set("LQR_Q_VEL", 2.0));
    let mut corrupt = param_set("LQR_Q_VEL", 9.0);
    if let Some(b) = corrupt.get_mut(12) {
        *b ^= 0xFF;
    }
    junk.extend(corrupt);
    t.receive(&junk, &s, &mut v);
    // The intact message in the junk is taken, the corrupt one is not.
    assert_eq!(v.applied.len(), 1);
    assert_eq!(t.tunable().config.control.q.velocity, 2.0);
    assert_eq!(t.stats().received, 1);
}

#[test]
fn heartbeat_modes() {
    let hb = |s: &Snapshot| match heartbeat(s) {
        MavMessage::HEARTBEAT(h) => (h.custom_mode, h.system_status),
        _ => panic!("heartbeat"),
    };
    let mut s = hovering(0.0);
    s.on_ground = true;
    s.mcu_mode = FlightMode::Manual;
    assert_eq!(hb(&s), (0, m::MavState::MAV_STATE_STANDBY));
    s.on_ground = false;
    assert_eq!(hb(&s), (0, m::MavState::MAV_STATE_ACTIVE));
    s.command_mode = FlightMode::Failsafe;
    assert_eq!(hb(&s), (2, m::MavState::MAV_STATE_CRITICAL));
}

#[test]
fn a_write_back_is_asked_only_where_the_daemon_has_a_file() {
    use m::MavCmd as C;
    use m::MavResult as R;
    let Ground { mut t, s, mut v } = Ground::new();
    t.receive(&command(C::MAV_CMD_PREFLIGHT_STORAGE, 1.0, 0.0), &s, &mut v);
    assert_eq!(
        acks(&tick(&mut t, &s)),
        vec![(C::MAV_CMD_PREFLIGHT_STORAGE, R::MAV_RESULT_DENIED)]
    );
    assert!(t.take_store_request().is_none());
    t.allow_store(true);
    t.receive(&param_set("LQR_Q_POS", 3.0), &s, &mut v);
    t.receive(&command(C::MAV_CMD_PREFLIGHT_STORAGE, 1.0, 0.0), &s, &mut v);
    let msgs = tick(&mut t, &s);
    assert!(acks(&msgs).contains(&(C::MAV_CMD_PREFLIGHT_STORAGE, R::MAV_RESULT_ACCEPTED)));
    let text = t.take_store_request().expect("asked");
    // What is written loads, by the loader, to the configuration as the ground left it.
    let back = Tunable::parse_str(&text, Path::new("saved.toml")).expect("loads");
    assert_eq!(back.config.control.q.position, 3.0);
    assert_eq!(back.config.control, t.tunable().config.control);
    assert!(t.take_store_request().is_none(), "once");
    // Reading back from storage is a restart's job.
    t.receive(&command(C::MAV_CMD_PREFLIGHT_STORAGE, 0.0, 0.0), &s, &mut v);
    assert_eq!(
        acks(&tick(&mut t, &s)),
        vec![(C::MAV_CMD_PREFLIGHT_STORAGE, R::MAV_RESULT_UNSUPPORTED)]
    );
}

#[test]
fn a_burst_of_controller_changes_costs_one_redesign_per_frame() {
    let Ground { mut t, s, mut v } = Ground::new();
    let burst: Vec<u8> = (0..10)
        .flat_map(|k| param_set("LQR_Q_POS", 1.0 + k as f32))
        .collect();
    t.receive(&burst, &s, &mut v);
    assert_eq!(v.applied.len(), 1, "one re-design before the next frame");
    let values = param_values(&tick(&mut t, &s));
    assert_eq!(values.len(), 10);
    assert!(values.iter().all(|(_, x)| *x == 1.0), "{values:?}");
    assert_eq!(t.tunable().config.control.q.position, 1.0);
    // After the frame, the next one is taken.
    t.receive(&param_set("LQR_Q_POS", 4.0), &s, &mut v);
    assert_eq!(v.applied.len(), 2);
    // Rates are the telemetry's own: any number per frame.
    let rates: Vec<u8> = (1..=5)
        .flat_map(|k| param_set("MAV_RATE_RC", k as f32))
        .collect();
    t.receive(&rates, &s, &mut v);
    assert_eq!(t.tunable().config.telemetry.rates_hz[9], 5.0);
}

#[test]
fn non_finite_and_random_input_is_refused_without_a_panic() {
    let Ground { mut t, s, mut v } = Ground::new();
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        t.receive(&param_set("CTL_MAX_DIST", bad), &s, &mut v);
        let _ = tick(&mut t, &s);
        t.receive(&set_point(bad, 0.0, -3.0), &s, &mut v);
        let _ = tick(&mut t, &s);
        t.receive(
            &command(m::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, bad),
            &s,
            &mut v,
        );
        let _ = tick(&mut t, &s);
        t.receive(
            &command(m::MavCmd::MAV_CMD_REQUEST_MESSAGE, bad, bad),
            &s,
            &mut v,
        );
        let _ = tick(&mut t, &s);
    }
    assert_eq!(t.tunable().config.control.max_distance_m, 30.0);
    assert!(
        v.applied.is_empty(),
        "nothing non-finite reached the vehicle"
    );
    // The largest float: out of the loader's range as a distance; as a set point, clamped.
    t.receive(&param_set("CTL_MAX_DIST", f32::MAX), &s, &mut v);
    let _ = tick(&mut t, &s);
    assert_eq!(t.tunable().config.control.max_distance_m, 30.0);
    t.receive(&set_point(f32::MAX, 0.0, -3.0), &s, &mut v);
    let _ = tick(&mut t, &s);
    let p = v
        .applied
        .last()
        .map(|c| c.control.hover_ned_m)
        .unwrap_or_default();
    let d = ((p[0] - 1.25).powi(2) + (p[1] + 2.5).powi(2) + (p[2] + 3.0).powi(2)).sqrt();
    assert!((d - 15.0).abs() < 1e-6, "{p:?}");
    // Random bytes, and valid packets whose payload bytes are random (xorshift, fixed seed).
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    for _ in 0..2000 {
        let n = (next() % 300) as usize;
        let junk: Vec<u8> = (0..n).map(|_| next() as u8).collect();
        t.receive(&junk, &s, &mut v);
        let mut packet = param_set("LQR_Q_ATT", 1.0);
        if let Some(b) = packet.get_mut(10 + (next() % 4) as usize) {
            *b = next() as u8; // the value's bytes: the CRC now fails, or a value the rules judge
        }
        t.receive(&packet, &s, &mut v);
        let _ = tick(&mut t, &s);
    }
    let q = t.tunable().config.control.q.attitude;
    assert!(q.is_finite() && q >= 0.0, "{q}");
}

#[test]
fn a_mission_download_ends_at_once_with_an_empty_list() {
    let Ground { mut t, s, .. } = Ground::new();
    let ask = encode(&MavMessage::MISSION_REQUEST_LIST(
        m::MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        },
    ));
    t.receive(&ask, &s, &mut Recorder::default());
    let msgs = tick(&mut t, &s);
    let count = msgs.iter().find_map(|m| match m {
        MavMessage::MISSION_COUNT(c) => Some((c.count, c.target_system, c.target_component)),
        _ => None,
    });
    assert_eq!(count, Some((0, 255, 190)), "to the asker");
}

const KEY: [u8; 32] = [
    0x3a, 0x91, 0x0c, 0x5e, 0x77, 0x12, 0xfe, 0x48, 0x06, 0xd3, 0x2b, 0x99, 0x40, 0x1f, 0xa7, 0x6c,
    0x58, 0xe2, 0x0d, 0x33, 0x81, 0xbc, 0x74, 0x19, 0xc5, 0x2e, 0x60, 0xf8, 0x0a, 0x97, 0x4d, 0xb1,
];

/// A ground station's signing state (QGroundControl, MAVProxy: link id 0 is theirs).
fn ground(key: [u8; 32]) -> mavlink::SigningData {
    mavlink::SigningData::from_config(mavlink::SigningConfig::new(key, 0, true, false))
}

/// `packets` (unsigned, from the helpers above) signed by `g`, each with a fresh timestamp.
fn signed(packets: &[u8], g: &mavlink::SigningData) -> Vec<u8> {
    let mut out = Vec::new();
    for (h, msg) in parse(packets) {
        mavlink::write_v2_msg_signed(&mut out, h, &msg, Some(g)).expect("sign");
    }
    out
}

fn signing_telemetry() -> Telemetry {
    telemetry().with_signing(KEY, 1)
}

#[test]
fn a_signed_round_trip_sets_a_parameter_and_every_answer_is_signed() {
    let (mut t, mut v, s) = (signing_telemetry(), Recorder::default(), hovering(1.0));
    assert!(t.signing());
    let g = ground(KEY);
    t.receive(&signed(&param_set("LQR_Q_POS", 2.0), &g), &s, &mut v);
    assert_eq!(t.stats().params_set, 1);
    assert_eq!(v.applied.len(), 1);
    let mut bytes = Vec::new();
    t.tick(&s, &mut |b| bytes.extend_from_slice(b));
    // Every message carries the signature flag and 13 signature bytes.
    let mut at = 0;
    let mut n = 0;
    while let Some(&len) = bytes.get(at + 1) {
        assert_eq!(bytes[at], 0xFD);
        assert_eq!(bytes[at + 2] & 1, 1, "message {n} unsigned");
        at += 12 + usize::from(len) + 13;
        n += 1;
    }
    assert!(n >= 2, "heartbeat and PARAM_VALUE at least: {n}");
    // The ground station verifies them all with the key (and refuses them with another).
    let mut r = mavlink::MavlinkReader::new(&bytes[..]);
    let mut verified = Vec::new();
    while let Ok((_, m)) =
        r.read_message_signed::<MavMessage>(mavlink::MavlinkVersion::V2, Some(&g))
    {
        verified.push(m);
    }
    assert_eq!(verified.len(), n);
    assert_eq!(param_values(&verified), vec![("LQR_Q_POS".to_owned(), 2.0)]);
    let stranger = ground([7; 32]);
    let mut r = mavlink::MavlinkReader::new(&bytes[..]);
    assert!(r
        .read_message_signed::<MavMessage>(mavlink::MavlinkVersion::V2, Some(&stranger))
        .is_err());
}

#[test]
fn with_signing_on_nothing_unsigned_or_wrongly_signed_changes_anything() {
    let (mut t, mut v, s) = (signing_telemetry(), Recorder::default(), hovering(1.0));
    let changes = [
        param_set("LQR_Q_POS", 2.0),
        set_point(2.0, 0.0, -3.0),
        command(m::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 50_000.0),
        encode(&MavMessage::PARAM_REQUEST_LIST(
            m::PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            },
        )),
    ];
    let before = t.tunable().config.clone();
    // Unsigned.
    for c in &changes {
        t.receive(c, &s, &mut v);
    }
    assert_eq!(t.stats().unsigned, 4);
    // Signed with another key.
    let stranger = ground([0x5a; 32]);
    for c in &changes {
        t.receive(&signed(c, &stranger), &s, &mut v);
    }
    assert_eq!(t.stats().bad_signature, 4);
    // A genuine signature (link id, timestamp, value) on another message (a forger who knows the
    // framing and the CRC but not the key): the CRC is right, the signature is not.
    let g = ground(KEY);
    let genuine = signed(&param_set("LQR_Q_POS", 2.0), &g);
    let sig = genuine
        .get(genuine.len() - 13..)
        .expect("signature block")
        .to_vec();
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    let (h, msg) = parse(&param_set("LQR_Q_POS", 9.0)).remove(0);
    raw.serialize_message_for_signing(h, &msg);
    let mut forged = raw.raw_bytes().to_vec();
    let n = forged.len();
    forged[n - 13..].copy_from_slice(&sig);
    t.receive(&forged, &s, &mut v);
    assert_eq!(t.stats().bad_signature, 5);
    assert_eq!(t.stats().received, 0);
    assert_eq!(t.stats().params_set + t.stats().setpoints, 0);
    assert!(v.applied.is_empty());
    assert_eq!(t.tunable().config, before);
    // Nothing answered: the outbox has no PARAM_VALUE, ACK or STATUSTEXT for them.
    let msgs = tick(&mut t, &s);
    assert!(
        msgs.iter().all(|m| !matches!(
            m,
            MavMessage::PARAM_VALUE(_)
                | MavMessage::COMMAND_ACK(_)
                | MavMessage::STATUSTEXT(_)
                | MavMessage::POSITION_TARGET_LOCAL_NED(_)
        )),
        "{msgs:?}"
    );
}

#[test]
fn a_replayed_signed_message_is_refused() {
    let (mut t, mut v, s) = (signing_telemetry(), Recorder::default(), hovering(1.0));
    let g = ground(KEY);
    let first = signed(&set_point(2.0, 0.0, -3.0), &g);
    t.receive(&first, &s, &mut v);
    assert_eq!(t.stats().setpoints, 1);
    tick(&mut t, &s);
    // The same bytes again (a recorded set point played back): refused.
    t.receive(&first, &s, &mut v);
    assert_eq!((t.stats().setpoints, t.stats().replayed), (1, 1));
    // An older message of the same stream, recorded earlier and held back: refused too.
    let older = signed(&param_set("LQR_Q_POS", 2.0), &g);
    let newer = signed(&param_set("LQR_Q_POS", 3.0), &g);
    t.receive(&newer, &s, &mut v);
    tick(&mut t, &s);
    t.receive(&older, &s, &mut v);
    assert_eq!(t.stats().replayed, 2);
    assert_eq!(t.tunable().config.control.q.position, 3.0);
    assert_eq!(v.applied.len(), 2);
    // A fresh message of the stream goes through.
    t.receive(&signed(&param_set("LQR_Q_POS", 4.0), &g), &s, &mut v);
    assert_eq!(t.tunable().config.control.q.position, 4.0);
}

#[test]
fn with_signing_off_everything_is_as_before() {
    let (mut t, mut v, s) = (telemetry(), Recorder::default(), hovering(1.0));
    assert!(!t.signing());
    t.receive(&param_set("LQR_Q_POS", 2.0), &s, &mut v);
    assert_eq!(t.stats().params_set, 1);
    let mut bytes = Vec::new();
    t.tick(&s, &mut |b| bytes.extend_from_slice(b));
    // Unsigned: no signature flag, no signature bytes.
    let mut at = 0;
    while let Some(&len) = bytes.get(at + 1) {
        assert_eq!(bytes[at + 2] & 1, 0);
        at += 12 + usize::from(len);
    }
    assert_eq!(at, bytes.len());
    let st = t.stats();
    assert_eq!((st.unsigned, st.bad_signature, st.replayed), (0, 0, 0));
}
