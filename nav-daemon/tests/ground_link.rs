//! The ground link on the bundled link sample: every frame answered first, the MAVLink datagrams
//! out on a local UDP socket, and what the link costs the loop (printed: docs/ground-station.md).

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use heli_config::{Endpoint, Tunable};
use heli_protocol::{SensorFrame, StreamDecoder};
use nav_daemon::navloop::NavLoop;
use nav_daemon::telemetry::GroundLink;

const SAMPLE: &[u8] = include_bytes!("../../tests/data/sample-link.bin");

fn shipped_tunable() -> Tunable {
    Tunable::parse_str(
        nav_daemon::settings::shipped_text(),
        std::path::Path::new("config/paper-heli.toml"),
    )
    .expect("shipped")
}

#[test]
fn the_sample_streams_to_a_ground_station_and_costs_the_loop_little() {
    let ground = UdpSocket::bind("127.0.0.1:0").expect("bind");
    ground
        .set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let port = ground.local_addr().expect("addr").port();
    let endpoint = Endpoint::parse(&format!("udpout:127.0.0.1:{port}")).expect("endpoint");
    let mut link = GroundLink::open(&endpoint, shipped_tunable()).expect("open");
    let s = nav_daemon::settings::shipped();
    let autopilot = nav_daemon::autopilot::from_settings(&s).expect("design");
    let mut nav = NavLoop::new(s.ekf.clone(), s.measure, autopilot).with_pedal(s.pedal);
    let frames: Vec<SensorFrame> = StreamDecoder::<SensorFrame>::new()
        .feed(SAMPLE)
        .filter_map(Result::ok)
        .collect();
    let mut worst = Duration::ZERO;
    let mut total = Duration::ZERO;
    for frame in &frames {
        let outcome = nav.on_frame(frame);
        assert!(outcome.command.is_some(), "every frame is answered");
        let t0 = Instant::now();
        link.on_frame(&mut nav, frame, &outcome, 0);
        let dt = t0.elapsed();
        worst = worst.max(dt);
        total += dt;
    }
    let stats = link.stats();
    // 148 frames, 2 s: two heartbeats and ~20 of each 10 Hz stream.
    assert!(stats.sent > 150, "{stats}");
    assert_eq!(stats.would_block + stats.send_errors, 0, "{stats}");
    let mut buf = [0u8; 512];
    let mut received = 0;
    while let Ok(n) = ground.recv(&mut buf) {
        assert_eq!(buf.first(), Some(&0xFD), "a MAVLink 2 packet");
        assert!(n >= 12);
        received += 1;
    }
    assert_eq!(received, stats.sent, "{stats}");
    // The controller's re-design on a parameter change (a ground station's PARAM_SET).
    let t0 = Instant::now();
    nav.autopilot_mut()
        .expect("autopilot")
        .retune(&s)
        .expect("the shipped design");
    let retune = t0.elapsed();
    println!(
        "ground link: {} datagrams, {} bytes for {} frames; {:.1} µs mean, {:.1} µs worst per frame; retune {:.2} ms",
        stats.sent,
        stats.telemetry.bytes,
        frames.len(),
        total.as_secs_f64() * 1e6 / frames.len() as f64,
        worst.as_secs_f64() * 1e6,
        retune.as_secs_f64() * 1e3
    );
}

#[test]
fn no_ground_station_listening_costs_the_loop_nothing() {
    // A port nobody listens on: the datagrams go nowhere, the loop goes on.
    let free = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let port = free.local_addr().expect("addr").port();
    drop(free);
    let endpoint = Endpoint::parse(&format!("udpout:127.0.0.1:{port}")).expect("endpoint");
    let mut link = GroundLink::open(&endpoint, shipped_tunable()).expect("open");
    let s = nav_daemon::settings::shipped();
    let mut nav = NavLoop::new(s.ekf, s.measure, None);
    let frames: Vec<SensorFrame> = StreamDecoder::<SensorFrame>::new()
        .feed(SAMPLE)
        .filter_map(Result::ok)
        .collect();
    let t0 = Instant::now();
    for frame in &frames {
        let outcome = nav.on_frame(frame);
        link.on_frame(&mut nav, frame, &outcome, 0);
    }
    assert!(t0.elapsed() < Duration::from_secs(5));
    let stats = link.stats();
    assert!(stats.telemetry.messages > 150, "{stats}");
}

#[test]
fn udpout_hears_only_its_ground_station() {
    let ground = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let stranger = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let port = ground.local_addr().expect("addr").port();
    let endpoint = Endpoint::parse(&format!("udpout:127.0.0.1:{port}")).expect("endpoint");
    let mut link = GroundLink::open(&endpoint, shipped_tunable()).expect("open");
    let board = link.local_addr().expect("board");
    let s = nav_daemon::settings::shipped();
    let mut nav = NavLoop::new(s.ekf, s.measure, None);
    let frames: Vec<SensorFrame> = StreamDecoder::<SensorFrame>::new()
        .feed(SAMPLE)
        .filter_map(Result::ok)
        .collect();
    // Any datagram will do: the address decides before the bytes are looked at.
    stranger.send_to(&[0xFD; 20], board).expect("send");
    ground.send_to(&[0xFD; 20], board).expect("send");
    std::thread::sleep(Duration::from_millis(50));
    for frame in frames.iter().take(3) {
        let outcome = nav.on_frame(frame);
        link.on_frame(&mut nav, frame, &outcome, 0);
    }
    assert_eq!(link.stats().foreign, 1, "{}", link.stats());
}

/// A ground station's PARAM_SET of a gate and of the notch reaches the running filter (its
/// tuning is the new one), and a refused change (a notch wider than half the IMU rate) leaves it.
#[test]
fn a_gate_and_the_notch_set_from_the_ground_retune_the_running_filter() {
    use mavlink::dialects::common::{self as m, MavMessage};
    let ground = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let port = ground.local_addr().expect("addr").port();
    let endpoint = Endpoint::parse(&format!("udpout:127.0.0.1:{port}")).expect("endpoint");
    let mut link = GroundLink::open(&endpoint, shipped_tunable()).expect("open");
    let board = link.local_addr().expect("board");
    let s = nav_daemon::settings::shipped();
    let mut nav = NavLoop::new(s.ekf.clone(), s.measure, None);
    let frames: Vec<SensorFrame> = StreamDecoder::<SensorFrame>::new()
        .feed(SAMPLE)
        .filter_map(Result::ok)
        .collect();
    let param_set = |name: &str, value: f32| {
        let mut buf = Vec::new();
        let header = mavlink::MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let msg = MavMessage::PARAM_SET(m::PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: m::MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        mavlink::write_v2_msg(&mut buf, header, &msg).expect("encode");
        ground.send_to(&buf, board).expect("send");
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut frames = frames.iter();
    // Frames until the link has taken `messages` from the ground in all (a datagram on the
    // loopback can take a while on a loaded machine), at most 100.
    let mut run_until = |nav: &mut NavLoop, messages: u64| {
        for frame in frames.by_ref().take(100) {
            let outcome = nav.on_frame(frame);
            link.on_frame(nav, frame, &outcome, 0);
            if link.stats().telemetry.received >= messages {
                return link.stats().telemetry;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        panic!("the ground's messages never arrived: {}", link.stats());
    };
    run_until(&mut nav, 0);
    assert_eq!(nav.filter().tuning().0, &s.ekf.gate_probability);
    param_set("EKF_GATE_BARO", 0.999);
    param_set("IMU_NF0_FRQ", 30.0);
    run_until(&mut nav, 2);
    let (gates, notches) = nav.filter().tuning();
    assert_eq!(gates[3], 0.999);
    assert_eq!(
        gates[4], s.ekf.gate_probability[4],
        "the others as they were"
    );
    assert_eq!(notches[0].centre_hz, 30.0);
    assert_eq!(notches[0].bandwidth_hz, s.ekf.notches[0].bandwidth_hz);
    param_set("IMU_NF0_BW", 40.0);
    let stats = run_until(&mut nav, 3);
    assert_eq!(nav.filter().tuning().1[0].bandwidth_hz, 4.0, "refused");
    assert_eq!((stats.params_set, stats.refused), (2, 1), "{stats:?}");
    // The filter runs on with the new gate and notch.
    for frame in frames.take(50) {
        nav.on_frame(frame);
    }
    assert!(nav.filter().state().0.iter().all(|v| v.is_finite()));
}
