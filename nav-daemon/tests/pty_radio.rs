//! Issue 14, the radio path end to end: `nav-daemon run` on a pseudo-terminal with
//! `[telemetry] radio = true`, the real firmware core as the MCU (as in `pty_stall.rs`), and a
//! MAVLink 2 ground station (the `mavlink` crate) on the core's radio UART, its bytes taken from
//! the core's radio transmit ring and its own bytes put into the core's radio receive ring.
//!
//! It checks that the ground sees the daemon's stream through the MCU (heartbeat and attitude),
//! that a command the ground sends up is answered (COMMAND_ACK), that garbage on the radio uplink
//! (sensor- and command-frame lookalikes included) is counted by the daemon and changes nothing
//! of the flight's link (no sensor frame lost, commands still applied every frame, none
//! rejected), and that after the daemon is stopped the ground keeps seeing a heartbeat: the
//! MCU's own, failsafe, at 1 Hz, with the daemon's system and component ids. Then the same with
//! `[telemetry] signing = true`: the ground's signed request answered, signed; an unsigned one
//! refused, unanswered, counted.

#![cfg(unix)]

mod common;

use std::io::Read;
use std::time::{Duration, Instant};

use common::{write_what_fits, HostMcu, PtyDaemon};
use heli_protocol::RADIO_FRAME_MAX;
use mavlink::dialects::common::{self as m, MavMessage};

const PERIOD_US: u64 = 13_333;
/// The daemon's MAVLink ids (`[telemetry]`), not the MCU's configured 1/1.
const SYSTEM_ID: u8 = 7;
const COMPONENT_ID: u8 = 42;

/// The ground station's parser: MAVLink 2 messages out of a byte stream split anywhere.
#[derive(Default)]
struct Ground {
    buf: Vec<u8>,
    seen: Vec<(u64, mavlink::MavHeader, MavMessage)>,
    /// Whether each of `seen` came signed.
    signed: Vec<bool>,
}

impl Ground {
    fn feed(&mut self, bytes: &[u8], at_us: u64) {
        self.buf.extend_from_slice(bytes);
        loop {
            let Some(start) = self.buf.iter().position(|&b| b == 0xFD) else {
                self.buf.clear();
                return;
            };
            self.buf.drain(..start);
            if self.buf.len() < 3 {
                return;
            }
            let total = 12 + usize::from(self.buf[1]) + if self.buf[2] & 1 != 0 { 13 } else { 0 };
            if self.buf.len() < total {
                return;
            }
            let mut r = mavlink::MavlinkReader::new(&self.buf[..total]);
            match r.read_message::<MavMessage>(mavlink::MavlinkVersion::V2) {
                Ok((h, msg)) => {
                    self.seen.push((at_us, h, msg));
                    self.signed.push(self.buf[2] & 1 != 0);
                    self.buf.drain(..total);
                }
                Err(_) => {
                    self.buf.drain(..1);
                }
            }
        }
    }
}

/// The two runs one after the other: each is timed against the wall clock.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn the_ground_sees_the_daemon_through_the_mcu_then_the_mcus_own_heartbeat() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    radio_path(None);
}

/// The same with `[telemetry] signing = true`: the ground's signed COMMAND_LONG comes up and is
/// answered, signed, like every message of the daemon's; an unsigned one is refused, unanswered,
/// and counted; the MCU's own heartbeat (which cannot sign) still comes after the stop.
#[test]
fn with_signing_on_the_radio_takes_only_signed_messages() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    radio_path(Some([0x5A; 32]));
}

/// One run (module documentation), the ground signing with `key` and the daemon requiring it when
/// given.
fn radio_path(key: Option<[u8; 32]>) {
    let mut host = HostMcu::new();

    // UDP goes to a port of ours, so that no other ground station hears this test.
    let sink = std::net::UdpSocket::bind("127.0.0.1:0").expect("a UDP port");
    let dir = std::env::temp_dir().join(format!(
        "pty_radio_{}_{}",
        std::process::id(),
        u8::from(key.is_some())
    ));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let overlay = dir.join("radio.toml");
    let mut text = format!(
        "[telemetry]\nenable = true\nradio = true\nsystem_id = {SYSTEM_ID}\ncomponent_id = {COMPONENT_ID}\nendpoint = \"udpout:127.0.0.1:{}\"\n",
        sink.local_addr().expect("addr").port()
    );
    // The ground's signing state (link id 0; the daemon's is 1), and the daemon's key file:
    // 64 hex characters only its owner may read.
    let signing = key.map(|key| {
        use std::os::unix::fs::PermissionsExt;
        let path = dir.join("mavlink.key");
        let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
        std::fs::write(&path, hex).expect("key file");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).expect("0600");
        text.push_str(&format!(
            "signing = true\nsigning_key_file = \"{}\"\nsigning_link_id = 1\n",
            path.display()
        ));
        mavlink::SigningData::from_config(mavlink::SigningConfig::new(key, 0, true, false))
    });
    std::fs::write(&overlay, text).expect("overlay");
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/paper-heli.toml");

    let PtyDaemon {
        mut master,
        child: mut daemon,
        pid,
        ..
    } = PtyDaemon::spawn(&[
        "--config".as_ref(),
        shipped.as_ref(),
        "--config".as_ref(),
        overlay.as_os_str(),
        "--duration-s".as_ref(),
        "30".as_ref(),
    ]);

    // 0-2 s quiet, 2-4 s garbage on the radio, 4.5 s the daemon stopped, 7.5 s the end.
    let (garbage_from, garbage_to) = (2_000_000u64, 4_000_000u64);
    let (ask_at, stop_at, end_at) = (1_000_000u64, 4_500_000u64, 7_500_000u64);
    // With signing on, an unsigned request (another command: its ACK would tell) at 1.5 s.
    let unsigned_at = 1_500_000u64;
    let mut unsigned_sent = key.is_none();
    let start = Instant::now();
    let us = |t: Instant| t.duration_since(start).as_micros() as u64;
    let mut ground = Ground::default();
    let mut next_frame_us = 0u64;
    let (mut frames_sent, mut bytes_refused, mut garbage_sent) = (0u64, 0u64, 0u64);
    let mut frames_before_stop = 0u64;
    let mut applied: Vec<u64> = Vec::new();
    let mut frame_times: Vec<u64> = Vec::new();
    let (mut asked, mut stopped) = (false, false);
    let mut x = 0x9E37_79B9u32;
    let mut buf = [0u8; 512];
    while us(Instant::now()) < end_at {
        let now_us = us(Instant::now());
        if !asked && now_us >= ask_at {
            asked = true;
            let req = m::COMMAND_LONG_DATA {
                command: m::MavCmd::MAV_CMD_REQUEST_MESSAGE,
                param1: 148.0, // AUTOPILOT_VERSION
                target_system: SYSTEM_ID,
                target_component: COMPONENT_ID,
                ..m::COMMAND_LONG_DATA::DEFAULT
            };
            host.mcu
                .radio()
                .on_rx_bytes(&ground_command(req, 0, signing.as_ref()));
        }
        if !unsigned_sent && now_us >= unsigned_at {
            unsigned_sent = true;
            let req = m::COMMAND_LONG_DATA {
                command: m::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                param1: 30.0, // ATTITUDE
                param2: 1e6,
                target_system: SYSTEM_ID,
                target_component: COMPONENT_ID,
                ..m::COMMAND_LONG_DATA::DEFAULT
            };
            host.mcu.radio().on_rx_bytes(&ground_command(req, 1, None));
        }
        if !stopped && now_us >= stop_at {
            stopped = true;
            // SAFETY: signalling the child this test spawned and still owns.
            assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
        }
        if now_us >= next_frame_us {
            next_frame_us += PERIOD_US;
            let t_mcu = now_us as u32;
            if (garbage_from..garbage_to).contains(&now_us) {
                // 60 bytes a period (a 57600-baud radio's 77 at most), frame lookalikes included.
                let mut g: Vec<u8> = (0..44)
                    .map(|_| {
                        x ^= x << 13;
                        x ^= x >> 17;
                        x ^= x << 5;
                        x as u8
                    })
                    .collect();
                g.extend_from_slice(&[0xA5, 0x5A, 0x01, 0x00, 0xC3, 0x3C, 0x02, 0x00]);
                g.extend_from_slice(&[0xFD, 0x09, 0x00, 0x00, 0x00, 0x01, 0x01, 0x00]);
                garbage_sent += g.len() as u64;
                host.mcu.radio().on_rx_bytes(&g);
            }
            if let Some(frame) = host.imu_frame(now_us, t_mcu) {
                let mut out = frame.to_vec();
                let mut up = [0u8; RADIO_FRAME_MAX];
                let n = host.mcu.radio().uplink_frame(&mut up);
                out.extend_from_slice(&up[..n]);
                frames_sent += 1;
                frame_times.push(now_us);
                let refused = write_what_fits(&mut master, &out);
                // After the stop nobody reads the pty: only the daemon's time counts.
                if now_us < stop_at {
                    bytes_refused += refused as u64;
                    frames_before_stop += 1;
                }
            }
            // The radio UART: what the core queued for it, to the ground station.
            let mut radio = [0u8; 256];
            loop {
                let n = host.mcu.radio().take_tx(&mut radio);
                if n == 0 {
                    break;
                }
                ground.feed(&radio[..n], now_us);
            }
        }
        if let Ok(n) = master.read(&mut buf) {
            let at_us = us(Instant::now());
            let before = host.mcu.last_command();
            host.mcu.on_link_bytes(&buf[..n], at_us as u32);
            if host.mcu.last_command() != before {
                applied.push(at_us);
            }
        }
    }
    let status = common::wait_at_most(&mut daemon, Duration::from_secs(10));
    let mut log = String::new();
    if let Some(mut e) = daemon.stderr.take() {
        let _ = e.read_to_string(&mut log);
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert!(status.is_some_and(|s| s.success()), "daemon failed:\n{log}");

    let window = |from: u64, to: u64| {
        let frames = frame_times
            .iter()
            .filter(|t| (from..to).contains(t))
            .count();
        let cmds = applied.iter().filter(|t| (from..to).contains(t)).count();
        (frames, cmds)
    };
    let heartbeats = |from: u64, to: u64| {
        ground
            .seen
            .iter()
            .filter(|(t, _, msg)| (from..to).contains(t) && matches!(msg, MavMessage::HEARTBEAT(_)))
            .count()
    };
    let attitudes = |from: u64, to: u64| {
        ground
            .seen
            .iter()
            .filter(|(t, _, msg)| (from..to).contains(t) && matches!(msg, MavMessage::ATTITUDE(_)))
            .count()
    };
    let acked = ground.seen.iter().any(|(_, _, msg)| {
        matches!(msg, MavMessage::COMMAND_ACK(a) if a.command == m::MavCmd::MAV_CMD_REQUEST_MESSAGE)
    });
    let (quiet_frames, quiet_cmds) = window(500_000, garbage_from);
    let (noisy_frames, noisy_cmds) = window(garbage_from, garbage_to);
    let radio_line = log
        .lines()
        .rev()
        .find(|l| l.contains("ground link:"))
        .unwrap_or_else(|| panic!("no ground-link summary in:\n{log}"))
        .to_owned();
    let number_before = |label: &str| -> u64 {
        let at = radio_line
            .find(label)
            .unwrap_or_else(|| panic!("no '{label}' in {radio_line}"));
        radio_line[..at]
            .split(|c: char| !c.is_ascii_digit())
            .rfind(|s| !s.is_empty())
            .and_then(|s| s.parse().ok())
            .expect("a number")
    };
    let radio_garbage = number_before(" garbage");
    let daemon_frames = common::summary_count(&log, " frames,");
    println!(
        "{frames_sent} frames sent, {frames_before_stop} before the stop ({bytes_refused} bytes \
         refused by the pty), daemon decoded \
         {daemon_frames}; commands applied per frame: {quiet_cmds}/{quiet_frames} quiet, \
         {noisy_cmds}/{noisy_frames} with {garbage_sent} bytes of radio garbage; ground saw {} \
         heartbeats and {} ATTITUDE with the daemon up, {} heartbeats in the 3 s after its stop; \
         daemon: {radio_line}",
        heartbeats(0, stop_at),
        attitudes(0, stop_at),
        heartbeats(stop_at, end_at),
    );
    // The daemon's stream reaches the ground through the core, and the ground's request is heard.
    assert!(heartbeats(500_000, stop_at) >= 3, "{log}");
    assert!(
        attitudes(500_000, stop_at) >= 20,
        "ATTITUDE at 10 Hz over the radio\n{log}"
    );
    assert!(
        acked,
        "the ground's COMMAND_LONG came up and was answered\n{log}"
    );
    if key.is_some() {
        // Every message of the daemon's signed (its heartbeats too: at least 3 signed ones; an
        // unsigned heartbeat is the MCU's own, sent when a loaded machine starved the daemon for
        // 40 ms); the unsigned request unanswered and counted.
        let seen = ground.seen.iter().zip(&ground.signed);
        let up = seen.filter(|((t, _, _), _)| (500_000..stop_at).contains(t));
        let (mut signed_heartbeats, mut unsigned_others) = (0, 0);
        for ((_, _, msg), signed) in up {
            match (msg, signed) {
                (MavMessage::HEARTBEAT(_), true) => signed_heartbeats += 1,
                (MavMessage::HEARTBEAT(_), false) => {}
                (_, false) => unsigned_others += 1,
                (_, true) => {}
            }
        }
        assert!(
            signed_heartbeats >= 3,
            "{signed_heartbeats} signed heartbeats"
        );
        assert_eq!(unsigned_others, 0, "unsigned messages from the daemon");
        let interval_acked = ground.seen.iter().any(|(_, _, msg)| {
            matches!(msg, MavMessage::COMMAND_ACK(a)
                if a.command == m::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
        });
        assert!(
            !interval_acked,
            "the unsigned COMMAND_LONG was answered\n{log}"
        );
        assert!(
            radio_line.contains("signing refused 1 unsigned, 0 badly signed, 0 replayed"),
            "{radio_line}"
        );
    }
    // Garbage on the uplink: counted by the daemon, and the link's frames untouched.
    assert!(radio_garbage > 0, "{radio_line}");
    assert_eq!(host.mcu.health().commands_rejected, 0);
    assert_eq!(bytes_refused, 0);
    // Every frame sent before the stop decoded (but the one or two in flight at the signal).
    assert!(
        daemon_frames + 2 >= frames_before_stop && daemon_frames <= frames_before_stop,
        "daemon decoded {daemon_frames} of {frames_before_stop}\n{log}"
    );
    assert!(
        noisy_cmds as f64 >= 0.9 * noisy_frames as f64,
        "commands applied {noisy_cmds} of {noisy_frames} frames under radio garbage ({quiet_cmds} of {quiet_frames} quiet)"
    );
    // The daemon stopped: the MCU's own failsafe heartbeat, 1 Hz, and nothing of the daemon's.
    let after: Vec<&(u64, mavlink::MavHeader, MavMessage)> = ground
        .seen
        .iter()
        .filter(|(t, _, _)| *t >= stop_at + 200_000)
        .collect();
    assert!(
        (2..=4).contains(&after.len()),
        "{} messages after the stop",
        after.len()
    );
    for (_, h, msg) in &after {
        let MavMessage::HEARTBEAT(hb) = msg else {
            panic!("only the MCU's heartbeat after the stop, not {msg:?}")
        };
        // The daemon's ids, which the MCU (configured 1/1) read from the stream it relayed.
        assert_eq!(
            (h.system_id, h.component_id),
            (u32::from(SYSTEM_ID), COMPONENT_ID)
        );
        assert_eq!(hb.custom_mode, 2, "failsafe");
        assert_eq!(hb.system_status, m::MavState::MAV_STATE_CRITICAL);
        assert_eq!(hb.mavtype, m::MavType::MAV_TYPE_HELICOPTER);
    }
    assert!(host.mcu.radio().stats().heartbeats >= 2);
}

/// A COMMAND_LONG from the ground (system 255, component 190) as the radio's bytes, signed when
/// `signing` is given.
fn ground_command(
    req: m::COMMAND_LONG_DATA,
    sequence: u8,
    signing: Option<&mavlink::SigningData>,
) -> Vec<u8> {
    let h = mavlink::MavHeader {
        system_id: 255,
        component_id: 190,
        sequence,
    };
    let mut bytes = Vec::new();
    mavlink::write_v2_msg_signed(&mut bytes, h, &MavMessage::COMMAND_LONG(req), signing)
        .expect("encodes");
    bytes
}
