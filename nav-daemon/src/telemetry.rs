//! The daemon's ground link: [`heli_telemetry`]'s MAVLink 2 over UDP (`--mavlink udpout:HOST:PORT`
//! or `udpin:HOST:PORT`, or `[telemetry]`), one call per frame after the command went out.
//!
//! The socket is non-blocking: a datagram the kernel refuses (EWOULDBLOCK: the ground is slower
//! than the stream) is dropped and counted, never waited for, and no telemetry failure reaches the
//! command path: the command frame is sent before [`GroundLink::on_frame`] runs, and a ground
//! station's change goes through the loader's rules and the controller's design before it is
//! taken (`heli_telemetry::Vehicle`). `docs/ground-station.md` has the message table.

use std::collections::VecDeque;
use std::io;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};

use heli_config::{DaemonConfig, Endpoint, Tunable};
use heli_ekf::filter::Aid;
use heli_ekf::geodesy::{ecef_to_geodetic, LocalNed};
use heli_protocol::{Fresh, Mode, MuxId, SensorFrame};
use heli_telemetry::{
    FlightMode, GpsRaw, SensorsAbsent, Snapshot, Telemetry, TelemetryStats, Vehicle,
};
use nalgebra::Vector3;

use crate::navloop::{FrameOutcome, NavLoop};

/// With no usable GPS solution for this long (16 of the u-blox's 4 Hz solutions), after a first
/// one, the GPS counts as lost (STATUSTEXT, SYS_STATUS health).
pub const GPS_LOST_S: f64 = 4.0;

/// Datagrams taken from the ground per frame at most: a flood costs the ground link, not the loop.
pub const MAX_DATAGRAMS_PER_FRAME: usize = 8;

/// The MCU's radio UART's speed, baud (docs/firmware.md, "Radio"): the downlink is paced to it, so
/// the MCU's transmit ring does not overflow.
pub const RADIO_BAUD: u32 = 57_600;
/// DOWNLINK frames written after one sensor frame at most: two 70-byte frames and the 21-byte
/// command keep the link to the MCU ≥ 30 % free at 230400 baud (docs/protocol.md, "Radio frames").
pub const DOWNLINK_FRAMES_PER_FRAME: usize = 2;
/// MAVLink bytes waiting to go down the radio at most (1 s of the radio); more is dropped and
/// counted, oldest kept (a message is never cut: the whole newest one is refused).
pub const RADIO_TX_KEEP: usize = 5_760;
/// Radio bytes kept while a MAVLink message is reassembled (one is at most 280 bytes).
pub const RADIO_RX_KEEP: usize = 1_024;
/// MAVLink messages from the radio handled per frame at most: a flood costs the ground link only.
pub const MAX_RADIO_MESSAGES_PER_FRAME: usize = 16;

/// What the ground link counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GroundStats {
    /// The telemetry's own counters.
    pub telemetry: TelemetryStats,
    /// Datagrams sent.
    pub sent: u64,
    /// Datagrams dropped because the socket would have blocked.
    pub would_block: u64,
    /// Datagrams not sent for another error (no route, refused).
    pub send_errors: u64,
    /// Datagrams ignored because they came from another address than the ground station's
    /// (`udpout`: only HOST:PORT is heard).
    pub foreign: u64,
    /// Radio bytes received in UPLINK frames.
    pub radio_in: u64,
    /// Radio bytes that were no MAVLink 2 message (garbage, cut or corrupted messages).
    pub radio_garbage: u64,
    /// MAVLink bytes sent down in DOWNLINK frames.
    pub radio_out: u64,
    /// MAVLink bytes not sent down the radio (more than [`RADIO_TX_KEEP`] waiting).
    pub radio_dropped: u64,
}

impl std::fmt::Display for GroundStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "MAVLink {} messages ({} bytes) in {} datagrams, {} dropped (would block), {} send errors; {} received, {} from elsewhere ignored, {} parameters set, {} refused, {} set points",
            self.telemetry.messages,
            self.telemetry.bytes,
            self.sent,
            self.would_block,
            self.send_errors,
            self.telemetry.received,
            self.foreign,
            self.telemetry.params_set,
            self.telemetry.refused,
            self.telemetry.setpoints
        )?;
        let t = &self.telemetry;
        if t.unsigned + t.bad_signature + t.replayed > 0 {
            write!(
                f,
                "; signing refused {} unsigned, {} badly signed, {} replayed",
                t.unsigned, t.bad_signature, t.replayed
            )?;
        }
        if self.radio_in + self.radio_out > 0 {
            write!(
                f,
                "; radio {} bytes down, {} dropped, {} bytes up, {} garbage",
                self.radio_out, self.radio_dropped, self.radio_in, self.radio_garbage
            )?;
        }
        Ok(())
    }
}

/// The stream's second transport: the MCU's telemetry radio, through the serial link.
#[derive(Debug, Default)]
struct RadioPath {
    /// Radio bytes not yet a whole message.
    rx: Vec<u8>,
    /// MAVLink bytes waiting for DOWNLINK frames.
    tx: VecDeque<u8>,
    /// Bytes the radio may still take (its baud's share of each frame period, at most 4 periods).
    credit: f64,
}

/// What the snapshot needs from earlier frames.
#[derive(Debug, Clone, Default)]
struct History {
    mag_t: Option<[f64; 3]>,
    absent: SensorsAbsent,
    last_seq: Option<u8>,
    frames: u64,
    frames_lost: u64,
    /// Time of the latest usable GPS solution.
    last_fix_s: Option<f64>,
}

/// The UDP ground link.
pub struct GroundLink {
    socket: UdpSocket,
    /// Where datagrams go: the configured host (udpout) or the last sender (udpin).
    peer: Option<SocketAddr>,
    udpin: bool,
    telemetry: Telemetry,
    history: History,
    stats: GroundStats,
    /// Where a ground station's write-back goes, and the outcome of the one under way (written by
    /// a thread of its own: a slow disk never holds the loop).
    save: Option<std::path::PathBuf>,
    saving: Option<std::sync::mpsc::Receiver<Result<std::path::PathBuf, String>>>,
    /// `[telemetry] radio = true`: the same stream over the MCU's radio too.
    radio: Option<RadioPath>,
}

/// The controller retuned through the loop's autopilot.
struct Retune<'a> {
    nav: &'a mut NavLoop,
}

impl Vehicle for Retune<'_> {
    fn apply(&mut self, config: &DaemonConfig) -> Result<(), String> {
        let settings = crate::settings::from_config(config.clone());
        match self.nav.autopilot_mut() {
            Some(ap) => ap.retune(&settings),
            None => Err("no autopilot".to_owned()),
        }
    }

    fn apply_estimator(&mut self, config: &DaemonConfig) -> Result<(), String> {
        self.nav
            .retune_estimator(&config.ekf)
            .map_err(|e| e.to_string())
    }
}

impl GroundLink {
    /// Opens the socket for `endpoint` (`udpout`: an ephemeral port, datagrams to HOST:PORT;
    /// `udpin`: bound to HOST:PORT, answering the last sender) with the telemetry of `tunable`.
    pub fn open(endpoint: &Endpoint, tunable: Tunable) -> io::Result<Self> {
        let resolve = |host: &str, port: u16| {
            (host, port).to_socket_addrs()?.next().ok_or_else(|| {
                io::Error::new(io::ErrorKind::NotFound, format!("{host}: no address"))
            })
        };
        let (socket, peer, udpin) = match endpoint {
            Endpoint::UdpOut { host, port } => {
                let peer = resolve(host, *port)?;
                let any: SocketAddr = if peer.is_ipv4() {
                    ([0, 0, 0, 0], 0).into()
                } else {
                    (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
                };
                (UdpSocket::bind(any)?, Some(peer), false)
            }
            Endpoint::UdpIn { host, port } => (UdpSocket::bind(resolve(host, *port)?)?, None, true),
        };
        socket.set_nonblocking(true)?;
        // `[telemetry] signing = true`: the key from its file (refused, naming the file and the
        // key, when it is not 64 hex characters or others than its owner may read it).
        let telemetry = match tunable.config.telemetry.signing.clone() {
            Some(s) => {
                let key = heli_config::load_signing_key(&s.key_file)
                    .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e.to_string()))?;
                log::info!(
                    "MAVLink 2 signing on (key {}, link id {}): unsigned and badly signed messages are refused",
                    s.key_file.display(),
                    s.link_id
                );
                Telemetry::new(tunable).with_signing(key, s.link_id)
            }
            None => Telemetry::new(tunable),
        };
        Ok(Self {
            socket,
            peer,
            udpin,
            telemetry,
            history: History::default(),
            stats: GroundStats::default(),
            save: None,
            saving: None,
            radio: None,
        })
    }

    /// Sends the stream over the MCU's radio as well ([`Self::on_uplink`],
    /// [`Self::downlink_frames`]).
    pub fn with_radio(mut self, radio: bool) -> Self {
        self.radio = radio.then(RadioPath::default);
        self
    }

    /// Radio bytes the MCU sent up (UPLINK payloads, unstuffed), in order. Kept for the next
    /// [`Self::on_frame`], at most [`RADIO_RX_KEEP`] (older bytes are dropped as garbage).
    pub fn on_uplink(&mut self, bytes: &[u8]) {
        let Some(r) = self.radio.as_mut() else { return };
        self.stats.radio_in += bytes.len() as u64;
        r.rx.extend_from_slice(bytes);
        if r.rx.len() > RADIO_RX_KEEP {
            let excess = r.rx.len() - RADIO_RX_KEEP;
            r.rx.drain(..excess);
            self.stats.radio_garbage += excess as u64;
        }
    }

    /// The DOWNLINK frames to write after this frame's command: at most
    /// [`DOWNLINK_FRAMES_PER_FRAME`], paced to the radio's [`RADIO_BAUD`]. Empty without the radio.
    pub fn downlink_frames(&mut self) -> Vec<u8> {
        let mut out = Vec::new();
        let Some(r) = self.radio.as_mut() else {
            return out;
        };
        // 10 bits a byte at 8N1; one call per sensor frame, 75 Hz.
        let per_frame = f64::from(RADIO_BAUD) / 10.0 / 75.0;
        r.credit = (r.credit + per_frame).min(4.0 * per_frame);
        for _ in 0..DOWNLINK_FRAMES_PER_FRAME {
            if r.tx.is_empty() || r.credit < 1.0 {
                break;
            }
            let mut frame = heli_protocol::RadioFrame::new();
            let (a, b) = r.tx.as_slices();
            let room = (r.credit as usize).min(heli_protocol::RADIO_PAYLOAD_MAX);
            let take_a = frame.stuff(a.get(..room.min(a.len())).unwrap_or(&[]));
            let left = room.saturating_sub(frame.payload().len());
            let take_b = if take_a == a.len() {
                frame.stuff(b.get(..left.min(b.len())).unwrap_or(&[]))
            } else {
                0
            };
            let taken = take_a + take_b;
            if taken == 0 {
                break;
            }
            r.tx.drain(..taken);
            r.credit -= frame.payload().len() as f64;
            self.stats.radio_out += taken as u64;
            let mut buf = [0u8; heli_protocol::RADIO_FRAME_MAX];
            let n = frame.encode(heli_protocol::DOWNLINK_SYNC, &mut buf);
            out.extend_from_slice(buf.get(..n).unwrap_or(&[]));
        }
        out
    }

    /// Whole MAVLink 2 messages out of the radio's bytes, each handed to the telemetry like a
    /// datagram; bytes before a message's start, and a candidate that does not parse (its first
    /// byte only: a message may start inside it), are garbage.
    fn radio_receive(&mut self, snap: &Snapshot, nav: &mut NavLoop) {
        let Some(r) = self.radio.as_mut() else { return };
        for _ in 0..MAX_RADIO_MESSAGES_PER_FRAME {
            let start = r.rx.iter().position(|&b| b == 0xFD).unwrap_or(r.rx.len());
            self.stats.radio_garbage += start as u64;
            r.rx.drain(..start);
            let (Some(&len), Some(&incompat)) = (r.rx.get(1), r.rx.get(2)) else {
                break;
            };
            // MAVLink 2: 10 header bytes, the payload, the CRC, and 13 signature bytes if signed.
            let total = 12 + usize::from(len) + if incompat & 1 != 0 { 13 } else { 0 };
            let Some(message) = r.rx.get(..total) else {
                break;
            };
            // Taken: handled, or a whole message refused by signing (not garbage).
            let before = self.telemetry.stats().taken();
            self.telemetry
                .receive(message, snap, &mut Retune { nav: &mut *nav });
            if self.telemetry.stats().taken() > before {
                r.rx.drain(..total);
            } else {
                self.stats.radio_garbage += 1;
                r.rx.drain(..1);
            }
        }
    }

    /// Lets the ground write the parameters to `path` (MAV_CMD_PREFLIGHT_STORAGE): the whole
    /// configuration as it left it, one TOML file that `--config` loads (comments are not kept).
    pub fn with_save(mut self, path: Option<std::path::PathBuf>) -> Self {
        self.telemetry.allow_store(path.is_some());
        self.save = path;
        self
    }

    /// A write-back asked by the ground: written to a temporary file beside the target and renamed
    /// over it (never a half-written file), on a thread of its own; its outcome is a STATUSTEXT.
    fn store(&mut self) {
        if let Some(rx) = &self.saving {
            match rx.try_recv() {
                Ok(Ok(path)) => {
                    log::info!("ground station: parameters written to {}", path.display());
                    self.telemetry.notice(false, "parameters written");
                    self.saving = None;
                }
                Ok(Err(e)) => {
                    log::warn!("ground station: parameters not written: {e}");
                    self.telemetry
                        .notice(true, "parameters not written (see the log)");
                    self.saving = None;
                }
                Err(std::sync::mpsc::TryRecvError::Empty) => return,
                Err(std::sync::mpsc::TryRecvError::Disconnected) => self.saving = None,
            }
        }
        let (Some(text), Some(path)) = (self.telemetry.take_store_request(), self.save.clone())
        else {
            return;
        };
        let (tx, rx) = std::sync::mpsc::channel();
        self.saving = Some(rx);
        std::thread::spawn(move || {
            let tmp = path.with_extension("toml.tmp");
            let result = std::fs::write(&tmp, text)
                .and_then(|()| std::fs::rename(&tmp, &path))
                .map(|()| path.clone())
                .map_err(|e| format!("{}: {e}", path.display()));
            let _ = tx.send(result);
        });
    }

    /// The socket's own address (a test's ground station sends there).
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Counters.
    pub fn stats(&self) -> GroundStats {
        GroundStats {
            telemetry: self.telemetry.stats(),
            ..self.stats
        }
    }

    /// The configuration as the ground station left it.
    pub fn tunable(&self) -> &Tunable {
        self.telemetry.tunable()
    }

    /// After the loop answered `frame`: takes what the ground sent (at most
    /// [`MAX_DATAGRAMS_PER_FRAME`]), then sends what is due. `crc_errors`: the link decoder's.
    pub fn on_frame(
        &mut self,
        nav: &mut NavLoop,
        frame: &SensorFrame,
        outcome: &FrameOutcome,
        crc_errors: u64,
    ) {
        let snap = self.snapshot(nav, frame, outcome, crc_errors);
        let mut buf = [0u8; 2048];
        for _ in 0..MAX_DATAGRAMS_PER_FRAME {
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) => {
                    if self.udpin {
                        self.peer = Some(from);
                    } else if self.peer != Some(from) {
                        self.stats.foreign += 1;
                        continue;
                    }
                    let datagram = buf.get(..n).unwrap_or(&[]);
                    self.telemetry
                        .receive(datagram, &snap, &mut Retune { nav: &mut *nav });
                }
                // Nothing waiting, or an ICMP "port unreachable" of an earlier datagram (no
                // ground station yet): nothing to take.
                Err(_) => break,
            }
        }
        self.radio_receive(&snap, nav);
        self.store();
        if let Some(r) = self.radio.as_mut() {
            // The same stream down the radio; a message that does not fit whole is dropped.
            let stats = &mut self.stats;
            self.telemetry.tick(&snap, &mut |bytes| {
                if r.tx.len() + bytes.len() <= RADIO_TX_KEEP {
                    r.tx.extend(bytes.iter().copied());
                } else {
                    stats.radio_dropped += bytes.len() as u64;
                }
                if let Some(peer) = self.peer {
                    match self.socket.send_to(bytes, peer) {
                        Ok(_) => stats.sent += 1,
                        Err(e) if e.kind() == io::ErrorKind::WouldBlock => stats.would_block += 1,
                        Err(_) => stats.send_errors += 1,
                    }
                }
            });
            return;
        }
        let Some(peer) = self.peer else {
            // udpin with nobody heard yet: the schedule still runs, the messages go nowhere.
            self.telemetry.tick(&snap, &mut |_| {});
            return;
        };
        let (socket, stats) = (&self.socket, &mut self.stats);
        self.telemetry
            .tick(&snap, &mut |bytes| match socket.send_to(bytes, peer) {
                Ok(_) => stats.sent += 1,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => stats.would_block += 1,
                Err(_) => stats.send_errors += 1,
            });
    }

    fn snapshot(
        &mut self,
        nav: &NavLoop,
        frame: &SensorFrame,
        outcome: &FrameOutcome,
        crc_errors: u64,
    ) -> Snapshot {
        let input = &outcome.input;
        let h = &mut self.history;
        if let Some(last) = h.last_seq {
            h.frames_lost += u64::from(input.seq.wrapping_sub(last).wrapping_sub(1));
        }
        h.last_seq = Some(input.seq);
        h.frames += 1;
        if frame.mux.kind() == Some(MuxId::SensorsAbsent) {
            h.absent = SensorsAbsent::from_bits(frame.mux.value);
        }
        for a in &input.aids {
            if let Aid::Mag(m) = a.aid {
                h.mag_t = Some([m.x, m.y, m.z]);
            }
            if let Aid::Gps { fix_ok: true, .. } = a.aid {
                h.last_fix_s = Some(input.t_s);
            }
        }
        let f = nav.filter();
        let x = f.state();
        let q = x.quaternion();
        let (roll, pitch, yaw) = q.euler_angles();
        let pos = x.position();
        let vel = x.velocity_ned();
        let rates = x.rates();
        let global = f.gps_frame().map(|frame| {
            let g = ecef_to_geodetic(frame.to_ecef(pos));
            [g.lat_rad.to_degrees(), g.lon_rad.to_degrees(), g.h_m]
        });
        let gps = frame
            .fresh
            .contains(Fresh::GPS_VALID)
            .then(|| gps_raw(frame))
            .flatten();
        let mode = |m: Mode| match m {
            Mode::Manual => FlightMode::Manual,
            Mode::Autonomous => FlightMode::AutonomousHover,
            Mode::Failsafe => FlightMode::Failsafe,
        };
        let command_mode = outcome.command.map_or(FlightMode::Manual, |c| mode(c.mode));
        let servo_us = match (input.mode, outcome.command) {
            (Mode::Autonomous, Some(c)) => c.servo_us,
            _ => core::array::from_fn(|k| input.pilot_pwm_us.get(k).copied().unwrap_or(0)),
        };
        let envelope = nav.autopilot().and_then(|a| a.envelope());
        Snapshot {
            t_s: input.t_s,
            mcu_mode: mode(input.mode),
            command_mode,
            on_ground: input.on_ground,
            healthy: f.healthy(),
            initialized: f.initialized(),
            heading_known: f.heading_known(),
            q: [q.w, q.i, q.j, q.k],
            euler_rad: [roll, pitch, yaw],
            rates_radps: [rates.x, rates.y, rates.z],
            position_ned_m: [pos.x, pos.y, pos.z],
            velocity_ned_mps: [vel.x, vel.y, vel.z],
            global,
            sigma_position_m: f.ned_sigmas().position_m,
            gps,
            baro: nav
                .measure()
                .last_baro()
                .map(|r| (r.pressure_pa(), r.temperature_c())),
            accel_mps2: input
                .imu
                .map(|i| [i.f_b_mps2.x, i.f_b_mps2.y, i.f_b_mps2.z]),
            gyro_radps: input
                .imu
                .map(|i| [i.omega_b_radps.x, i.omega_b_radps.y, i.omega_b_radps.z]),
            mag_t: h.mag_t,
            servo_us,
            pilot_us: input.pilot_pwm_us,
            absent: h.absent,
            baro_stuck: f.baro_stuck(),
            gyro_stuck: f.gyro_stuck(),
            gps_lost: h.last_fix_s.is_some_and(|t| input.t_s - t > GPS_LOST_S),
            test_ratios: *f.test_ratios(),
            frames: h.frames,
            frames_lost: h.frames_lost,
            crc_errors,
            hover_ned_m: envelope.map(|e| e.0),
            max_distance_m: envelope.map_or(0.0, |e| e.1),
        }
    }
}

/// The frame's NAV-SOL as latitude, longitude, height, ground speed and course.
fn gps_raw(frame: &SensorFrame) -> Option<GpsRaw> {
    let g = &frame.gps;
    let cm = |v: [i32; 3]| Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])) * 0.01;
    let ecef = cm(g.ecef_cm);
    if ecef.norm() < 1e6 {
        return None; // no solution yet (zeros)
    }
    let geo = ecef_to_geodetic(ecef);
    let v = LocalNed::new(ecef).velocity(cm(g.ecef_vel_cmps));
    Some(GpsRaw {
        lat_deg: geo.lat_rad.to_degrees(),
        lon_deg: geo.lon_rad.to_degrees(),
        alt_m: geo.h_m,
        ground_speed_mps: v.x.hypot(v.y),
        course_deg: v.y.atan2(v.x).to_degrees().rem_euclid(360.0),
        fix: g.fix,
        fix_ok: g.flags & heli_sensors::ubx::flags::GPS_FIX_OK != 0,
        num_sv: g.num_sv,
        p_acc_m: f64::from(g.p_acc_cm) * 0.01,
    })
}

/// The ground link of `nav-daemon run`: `--mavlink`'s endpoint, else `[telemetry]`'s when enabled,
/// else none. The configuration is the run's (`configs`, or the shipped file).
pub fn open_for_run(
    configs: &[std::path::PathBuf],
    mavlink: Option<&Endpoint>,
    save: Option<&std::path::Path>,
) -> Result<Option<GroundLink>, String> {
    let tunable = match configs {
        [] => Tunable::parse_str(
            crate::settings::shipped_text(),
            std::path::Path::new("config/paper-heli.toml"),
        ),
        layers => Tunable::load_layers(layers),
    }
    .map_err(|e| e.to_string())?;
    let t = &tunable.config.telemetry;
    let endpoint = match (mavlink, t.enable || t.radio) {
        (Some(e), _) => e.clone(),
        (None, true) => t.endpoint.clone(),
        (None, false) => return Ok(None),
    };
    let radio = t.radio;
    let link = GroundLink::open(&endpoint, tunable)
        .map_err(|e| format!("--mavlink {endpoint}: {e}"))?
        .with_save(save.map(std::path::Path::to_path_buf))
        .with_radio(radio);
    if radio {
        log::info!("MAVLink 2 ground link {endpoint} and the MCU's radio");
    } else {
        log::info!("MAVLink 2 ground link {endpoint}");
    }
    Ok(Some(link))
}
