//! The closed loop through both halves: truth → vendor byte streams → the firmware core on the
//! virtual MCU → 116-byte frames over the simulated link → the daemon's loop (the code `nav-daemon
//! run` runs) → command frames back → the firmware's servo outputs → truth.
//!
//! Everything that crosses a wire is recorded: the pins (`pins.cap`) and both directions of the link
//! (`link.cap`, replayable by `nav-daemon replay`). Alongside, the truth at each frame's IMU sample
//! time, the estimate, the raw GPS and barometer, and the timing of every offset and command.

use std::collections::{HashMap, VecDeque};
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use heli_capture::{CaptureWriter, Source};
use heli_ekf::geodesy::LocalNed;
use heli_ekf::process::ProcessModel;
use heli_protocol::{Fresh, SensorFrame, StreamDecoder};
use heli_sensors::hmr2300::Hmr2300Sample;
use heli_vmcu::{byte_time_ns, HarnessConfig, SensorPort, VirtualMcu};
use nalgebra::Vector3;
use nav_daemon::navloop::{estimate_csv_header, estimate_csv_row, NavLoop};

use crate::peer::{PeerColumn, PEER_CSV};
use crate::scenario::Scenario;
use crate::sensors::{ChunkSource, Sensors};
use crate::truth::Truth;

/// How to fly.
#[derive(Debug, Clone)]
pub struct FlightOptions {
    /// The scenario.
    pub scenario: Scenario,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Seed of everything random.
    pub seed: u64,
    /// Link baud rate (both directions).
    pub baud: u32,
    /// The estimator's process model.
    pub model: ProcessModel,
    /// Where the outputs go.
    pub out_dir: PathBuf,
    /// Called with the simulated time now and then (progress bar).
    pub progress_every_s: f64,
    /// The daemon's airframe file (default: the shipped `config/paper-heli.toml`).
    pub config: Option<PathBuf>,
    /// Also run PX4's EKF2 on the same measurements (`peer_px4.csv`; needs the `px4` feature).
    pub peer_px4: bool,
    /// The flight's world (site, date, field, heading on the skids); `None`: the seed's
    /// ([`crate::world::World::draw`]).
    pub world: Option<crate::world::World>,
    /// The flown airframe (its nominal parameters and conventions: the truth perturbs them);
    /// `None`: the seed's ([`crate::airframe::Airframe::draw`]).
    pub airframe: Option<crate::airframe::Airframe>,
    /// Frames lost on their way to the daemon over a stretch of the flight (a link outage, a
    /// stalled daemon whose backlog is dropped); `None`: every frame arrives.
    pub gap: Option<FrameGap>,
    /// MAVLink 2 to a ground station from the daemon's loop (`nav_daemon::telemetry`); the flight
    /// then runs at the wall clock's pace, so that the ground station sees a helicopter in real
    /// time and its commands reach it in time.
    pub mavlink: Option<heli_config::Endpoint>,
    /// Where the daemon's `[magnetometer]` calibration comes from (default
    /// [`MagCalibrationFrom::Installation`]).
    pub mag_calibration: MagCalibrationFrom,
}

/// Where the flown `daemon.toml`'s `[magnetometer]` section (the soft and hard iron the daemon
/// corrects the magnetometer with) comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MagCalibrationFrom {
    /// The calibration the simulated user flew for this flight's installation
    /// ([`crate::scenario::Setup::mag_calibration`]), written over the configuration's own: the
    /// simulator draws the magnetometer's soft and hard iron per seed, and a configuration file
    /// (the shipped one, an airframe's) cannot know them: without it the heading is off by the
    /// uncorrected soft iron (docs/simulation.md). What every flight of the simulator's own
    /// (tests, `compare`, `campaign`) flies.
    #[default]
    Installation,
    /// The configuration file's own `[magnetometer]`, as given (a user's `--config`: e.g. the soft
    /// and hard iron `nav-daemon identify` patched in, to fly what it found); the installation's
    /// where the file has none, or no file was given.
    Config,
}

/// A stretch of simulated time over which no byte of the MCU's frames reaches the daemon (and so
/// no command comes back: the MCU falls to failsafe after its command timeout and passes the
/// pilot's sticks to the servos). The lost bytes are not in `link.cap` either (it records what
/// the daemon received), so a replay of it sees the same gap.
///
/// With a gap, the autonomous scenarios (`hover`) fly with a *safety pilot*: the scenario's
/// sticks until the gap, then a skilled pilot holding the hover point on the true state
/// ([`crate::scenario::safety_pilot`]) whose sticks the MCU passes to the servos whenever it is
/// in failsafe, as a test pilot's would be: the helicopter is there to be taken back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameGap {
    /// Simulated time the gap starts, s.
    pub at_s: f64,
    /// Its length, s.
    pub duration_s: f64,
}

impl FrameGap {
    /// Whether a byte at true time `t_ns` is lost.
    pub fn contains_ns(&self, t_ns: u64) -> bool {
        let t_s = t_ns as f64 * 1e-9;
        t_s >= self.at_s && t_s < self.at_s + self.duration_s
    }
}

impl FlightOptions {
    /// `scenario` for `duration_s` with `model` and `seed`, into `out_dir`: the link at 230400
    /// baud, the shipped configuration, no peer, the seed's world and airframe (the fields are
    /// public: set the others on the result).
    pub fn new(
        scenario: Scenario,
        duration_s: f64,
        model: ProcessModel,
        seed: u64,
        out_dir: impl Into<PathBuf>,
    ) -> Self {
        Self {
            scenario,
            duration_s,
            seed,
            baud: 230_400,
            model,
            out_dir: out_dir.into(),
            progress_every_s: 10.0,
            config: None,
            peer_px4: false,
            world: None,
            airframe: None,
            gap: None,
            mavlink: None,
            mag_calibration: MagCalibrationFrom::Installation,
        }
    }
}

/// Timing statistics of a flight.
#[derive(Debug, Clone, Default)]
pub struct Timing {
    /// Relative-offset errors (frame offset − true first-byte difference), µs.
    pub timestamp_error_us: Vec<f64>,
    /// Last byte of the IMU message at the MCU pin → servo outputs updated with the answering
    /// command, ms.
    pub latency_ms: Vec<f64>,
}

/// What a flight produced.
#[derive(Debug, Clone)]
pub struct FlightResult {
    /// Frames the MCU sent.
    pub frames_sent: u64,
    /// Frames the daemon decoded.
    pub frames_decoded: u64,
    /// Link CRC errors seen by the daemon.
    pub crc_errors: u32,
    /// Timing.
    pub timing: Timing,
    /// Hover point, NED in the estimate's frame, if the scenario hovers.
    pub hover_point: Option<[f64; 3]>,
    /// Files written.
    pub files: Vec<PathBuf>,
    /// The filter's counters per aid source (name, fused, gated, invalid, too old).
    pub filter_stats: Vec<(&'static str, u64, u64, u64, u64)>,
    /// What the daemon's measurement layer refused to pass on (IMU missing, barometer refused).
    pub measure_stats: nav_daemon::measure::MeasureStats,
    /// The flight's world (site, date, field, heading on the skids).
    pub world: crate::world::World,
    /// The flown airframe.
    pub airframe: crate::airframe::Airframe,
    /// How the filter found its heading.
    pub heading: heli_ekf::filter::HeadingStatus,
    /// What the filter did about a stuck barometer (its own detector: `heli_ekf::baro_watch`).
    pub baro_stuck: heli_ekf::filter::BaroStuckStats,
    /// What the filter did to recover (frame gaps, re-initialisations: `heli_ekf::recovery`).
    pub reinit: heli_ekf::filter::ReinitStats,
}

/// Why a flight failed.
#[derive(Debug)]
pub enum FlightError {
    /// Output could not be written.
    Io(PathBuf, io::Error),
    /// The scenario could not be set up.
    Setup(String),
}

impl std::fmt::Display for FlightError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Io(p, e) => write!(f, "{}: {e}", p.display()),
            Self::Setup(m) => write!(f, "{m}"),
        }
    }
}

impl std::error::Error for FlightError {}

/// The daemon's compute time between a frame's last byte and its command's first byte, ns.
pub const DAEMON_COMPUTE_NS: u64 = 100_000;

/// The truth at one instant, for truth.csv.
#[derive(Debug, Clone, Copy)]
struct TruthSample {
    t_ns: u64,
    pos: Vector3<f64>,
    vel: Vector3<f64>,
    euler: (f64, f64, f64),
    rates: Vector3<f64>,
    on_ground: bool,
    wind: Vector3<f64>,
}

impl TruthSample {
    fn of(truth: &Truth) -> Self {
        Self {
            t_ns: truth.time_ns(),
            pos: truth.position_ned(),
            vel: truth.velocity_ned(),
            euler: truth.attitude().euler_angles(),
            rates: truth.body_rates(),
            on_ground: truth.on_ground(),
            wind: truth.air_velocity_ned() * -1.0 + truth.velocity_ned(),
        }
    }
}

struct Outputs {
    dir: PathBuf,
    truth: BufWriter<File>,
    estimate: BufWriter<File>,
    gps: BufWriter<File>,
    baro: BufWriter<File>,
    pins: CaptureWriter<BufWriter<File>>,
    link: CaptureWriter<BufWriter<File>>,
}

impl Outputs {
    fn create(dir: &Path) -> Result<Self, FlightError> {
        std::fs::create_dir_all(dir).map_err(|e| FlightError::Io(dir.to_owned(), e))?;
        let file = |name: &str| -> Result<BufWriter<File>, FlightError> {
            let p = dir.join(name);
            File::create(&p)
                .map(BufWriter::new)
                .map_err(|e| FlightError::Io(p, e))
        };
        let capture = |name: &str| -> Result<CaptureWriter<BufWriter<File>>, FlightError> {
            let p = dir.join(name);
            CaptureWriter::new(file(name)?).map_err(|e| FlightError::Io(p, e))
        };
        Ok(Self {
            dir: dir.to_owned(),
            truth: file("truth.csv")?,
            estimate: file("estimate.csv")?,
            gps: file("gps.csv")?,
            baro: file("baro.csv")?,
            pins: capture("pins.cap")?,
            link: capture("link.cap")?,
        })
    }

    fn io(&self, name: &str) -> impl Fn(io::Error) -> FlightError + '_ {
        let p = self.dir.join(name);
        move |e| FlightError::Io(p.clone(), e)
    }
}

/// The daemon's configuration as flown, in the output directory: the airframe file with the
/// simulated installation's magnetometer calibration (or the file's own: [`MagCalibrationFrom`]) (`nav-daemon replay --config` it with
/// `link.cap`).
pub const DAEMON_CONFIG: &str = "daemon.toml";

/// Flies the scenario.
pub fn fly(
    opts: &FlightOptions,
    mut progress: impl FnMut(f64),
) -> Result<FlightResult, FlightError> {
    let world = opts
        .world
        .unwrap_or_else(|| crate::world::World::draw(opts.seed));
    let airframe = opts
        .airframe
        .unwrap_or_else(|| crate::airframe::Airframe::draw(opts.seed));
    let setup = opts.scenario.setup_in(opts.seed, world, airframe);
    // The daemon's configuration as flown, written beside the recordings (so that they replay to
    // the same estimate) and loaded from there: the given file, or the shipped one with the flown
    // airframe's nominal parameters and conventions (what its owner configures), and in both the
    // magnetometer calibration the simulated user flew for this installation (unless
    // `mag_calibration` keeps the given file's).
    let base = match &opts.config {
        None => nav_daemon::settings::shipped_text().to_owned(),
        Some(p) => std::fs::read_to_string(p).map_err(|e| FlightError::Io(p.clone(), e))?,
    };
    use heli_config::write::{
        airframe_section, has_section, magnetometer_section, replace_section,
    };
    let text = match &opts.config {
        None => replace_section(
            &base,
            "airframe",
            &airframe_section(
                &airframe.nominal,
                &heli_model::PedalInput::TailGyro {
                    cutoff_hz: setup.truth.tail_gyro_cutoff_hz,
                    rate_gain: setup.truth.tail_gyro_rate_gain,
                },
            ),
        ),
        Some(_) => base,
    };
    let keep_config = opts.mag_calibration == MagCalibrationFrom::Config
        && opts.config.is_some()
        && has_section(&text, "magnetometer");
    let text = match keep_config {
        true => text,
        false => replace_section(
            &text,
            "magnetometer",
            &magnetometer_section(&setup.mag_calibration),
        ),
    };
    std::fs::create_dir_all(&opts.out_dir).map_err(|e| FlightError::Io(opts.out_dir.clone(), e))?;
    let flown = opts.out_dir.join(DAEMON_CONFIG);
    std::fs::write(&flown, text).map_err(|e| FlightError::Io(flown.clone(), e))?;
    let settings = nav_daemon::settings::load(Some(&flown), Some(opts.model))
        .map_err(|e| FlightError::Setup(e.to_string()))?;
    // The daemon hovers at its configured point; a piloted scenario has none.
    let hover_point = setup
        .hover_point
        .and(settings.control.map(|c| c.hover_point.position_ned.into()));
    let autopilot = nav_daemon::autopilot::from_settings(&settings)
        .map_err(|e| FlightError::Setup(e.to_string()))?;
    let mut out = Outputs::create(&opts.out_dir)?;
    let mut peer = match opts.peer_px4 {
        // EKF2 takes the declination the World Magnetic Model gives at the site, as a PX4 user's
        // (its own lookup, or EKF2_MAG_DECL) would; the true field differs by the site's anomaly.
        true => Some(PeerColumn::new(
            &settings.ekf,
            setup.world.wmm_declination_deg,
            &opts.out_dir,
        )?),
        false => None,
    };
    let mut nav =
        NavLoop::new(settings.ekf, settings.measure, autopilot).with_pedal(settings.pedal);
    let mut ground = match &opts.mavlink {
        None => None,
        Some(endpoint) => {
            let text =
                std::fs::read_to_string(&flown).map_err(|e| FlightError::Io(flown.clone(), e))?;
            let tunable = heli_config::Tunable::parse_str(&text, &flown)
                .map_err(|e| FlightError::Setup(e.to_string()))?;
            Some(
                nav_daemon::telemetry::GroundLink::open(endpoint, tunable)
                    .map_err(|e| FlightError::Setup(format!("--mavlink {endpoint}: {e}")))?,
            )
        }
    };
    let wall_start = std::time::Instant::now();
    let mut truth =
        Truth::new(setup.truth).map_err(|e| FlightError::Setup(format!("truth: {e:?}")))?;
    let mut sensors = Sensors::new(setup.sensors.clone(), opts.seed);
    let pilot = match (opts.gap, setup.hover_point) {
        (Some(gap), Some(_)) => crate::scenario::safety_pilot(
            settings.control.map_or(0.0, |c| c.hover_point.yaw_rad),
            &setup.airframe.nominal,
            gap.at_s,
        ),
        _ => setup.pilot,
    };
    if let Some(pilot) = pilot {
        sensors.set_pilot(pilot);
    }
    let sim_frame = LocalNed::new(heli_ekf::geodesy::geodetic_to_ecef(
        heli_ekf::geodesy::Geodetic {
            lat_rad: setup.sensors.gps.origin[0].to_radians(),
            lon_rad: setup.sensors.gps.origin[1].to_radians(),
            h_m: setup.sensors.gps.origin[2],
        },
    ));
    // The sensor lines' speeds of this seed; the firmware is started for them (sensors::lines).
    let bauds = crate::sensors::SensorBauds::for_seed(opts.seed);
    let mut vm = VirtualMcu::new(HarnessConfig {
        seed: opts.seed,
        link_baud: opts.baud,
        baro_words: setup.sensors.baro.words,
        clock_start_us: (opts.seed.wrapping_mul(2_654_435_761) & 0xFFFF_FFFF) as u32,
        ..bauds.harness()
    });
    // The pin capture starts with each line's speed (capture source 7), so a replay times it right.
    for line in bauds.line_settings(opts.baud) {
        out.pins
            .write_line_settings(0, &line)
            .map_err(out.io("pins.cap"))?;
    }
    writeln!(out.truth, "t_true_s,x_m,y_m,z_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,p_radps,q_radps,r_radps,on_ground,wind_n_mps,wind_e_mps,wind_d_mps")
        .map_err(out.io("truth.csv"))?;
    writeln!(out.estimate, "{}", estimate_csv_header()).map_err(out.io("estimate.csv"))?;
    writeln!(out.gps, "{}", crate::output::GPS_CSV_HEADER).map_err(out.io("gps.csv"))?;
    writeln!(out.baro, "t_true_s,alt_m").map_err(out.io("baro.csv"))?;

    let dt_ns: u64 = 1_000_000; // truth at 1 kHz
    let end_ns = (opts.duration_s * 1e9) as u64;
    let imu_byte_ns = byte_time_ns(38_400);
    let mut history: VecDeque<TruthSample> = VecDeque::new();
    // First-byte true times of the messages in flight, by content (what the frames carry back).
    let mut imu_times: HashMap<[u8; 31], u64> = HashMap::new();
    let mut mag_times: HashMap<[i16; 3], Vec<u64>> = HashMap::new();
    let mut gps_times: HashMap<u32, Vec<u64>> = HashMap::new();
    let mut frame_imu_ns: HashMap<u8, u64> = HashMap::new();
    let mut decoder = StreamDecoder::<SensorFrame>::new();
    let mut timing = Timing::default();
    let mut servo_us = truth.servo_pwm_us();
    let mut next_progress = 0.0;
    let mut gps_frame: Option<LocalNed> = None;
    let mut baro_zero: Option<f64> = None;
    let mut gps_raw: Vec<(u64, Vector3<f64>, Vector3<f64>)> = Vec::new();
    let mut t_ns = 0;
    while t_ns < end_ns {
        t_ns += dt_ns;
        if ground.is_some() {
            // At the wall clock's pace (a ground station in the loop).
            let ahead = std::time::Duration::from_nanos(t_ns).saturating_sub(wall_start.elapsed());
            if !ahead.is_zero() {
                std::thread::sleep(ahead);
            }
        }
        truth.step(dt_ns as f64 * 1e-9, servo_us);
        history.push_back(TruthSample::of(&truth));
        while history.len() > 3000 {
            history.pop_front();
        }
        for chunk in sensors.poll(t_ns, &truth) {
            out.pins
                .write(chunk.t_ns, chunk.source, &chunk.bytes)
                .map_err(out.io("pins.cap"))?;
            match chunk.source {
                ChunkSource::Imu => {
                    if let Ok(m) = <[u8; 31]>::try_from(chunk.bytes.as_slice()) {
                        imu_times.insert(m, chunk.t_ns);
                    }
                    vm.inject(SensorPort::Imu, chunk.t_ns, &chunk.bytes);
                }
                ChunkSource::Gps => {
                    if let Some(itow) = nav_sol_itow(&chunk.bytes) {
                        gps_times.entry(itow).or_default().push(chunk.t_ns);
                        if let Some((ecef, vel)) = gps_ecef(&chunk.bytes) {
                            gps_raw.push((chunk.t_ns, ecef, vel));
                        }
                    }
                    vm.inject(SensorPort::Gps, chunk.t_ns, &chunk.bytes);
                }
                ChunkSource::Mag => {
                    if let Ok(s) = Hmr2300Sample::decode_slice(&chunk.bytes) {
                        mag_times
                            .entry([s.x, s.y, s.z])
                            .or_default()
                            .push(chunk.t_ns);
                    }
                    vm.inject(SensorPort::Mag, chunk.t_ns, &chunk.bytes);
                }
                ChunkSource::BaroSample => {
                    if let [a, b, c, d] = chunk.bytes[..] {
                        let (d1, d2) = (u16::from_le_bytes([a, b]), u16::from_le_bytes([c, d]));
                        vm.inject_baro(chunk.t_ns, d1, d2);
                        if let Some(alt) = baro_altitude(
                            &setup.sensors.baro.words,
                            d1,
                            d2,
                            setup.sensors.baro.qnh_pa,
                        ) {
                            // Same zero as the estimate's −z: the first reading (the filter's reference).
                            let zero = *baro_zero.get_or_insert(alt);
                            writeln!(
                                out.baro,
                                "{:.6},{:.4}",
                                chunk.t_ns as f64 * 1e-9,
                                alt - zero
                            )
                            .map_err(out.io("baro.csv"))?;
                        }
                    }
                }
                // The calibration words reach the virtual MCU through its configuration; the sensor
                // models emit no link traffic or notes.
                ChunkSource::BaroCalibration
                | ChunkSource::LineSettings
                | ChunkSource::LinkToBoard
                | ChunkSource::LinkToMcu
                | ChunkSource::Note => {}
                ChunkSource::Switches => {
                    if let Some(b) = chunk.bytes.first() {
                        vm.inject_switches(chunk.t_ns, *b);
                    }
                }
                ChunkSource::PilotPwm => {
                    for (ch, w) in chunk.bytes.chunks_exact(2).enumerate() {
                        let width = u16::from_le_bytes([w[0], w[1]]);
                        if width > 0 {
                            vm.inject_pwm(ch, chunk.t_ns, width);
                        }
                    }
                }
            }
        }
        // The link is served in 100 µs steps (the truth and the sensors in 1 ms steps), so that the
        // daemon's answer leaves when it would, not at the next millisecond.
        for sub in 1..=10u64 {
            let t_link_ns = t_ns - dt_ns + sub * dt_ns / 10;
            for b in vm.run_until(t_link_ns) {
                if opts.gap.is_some_and(|g| g.contains_ns(b.t_ns)) {
                    continue; // lost on the way (FrameGap)
                }
                out.link
                    .write(b.t_ns, Source::LinkToBoard, &[b.byte])
                    .map_err(out.io("link.cap"))?;
                let Some(Ok(frame)) = decoder.push(b.byte) else {
                    continue;
                };
                let outcome = nav.on_frame(&frame);
                if let Some(peer) = &mut peer {
                    let stuck = nav.measure().baro_stuck();
                    peer.on_frame(&crate::peer::peer_input(&outcome.input, stuck));
                }
                let t_imu_ns = imu_times.get(&frame.imu_message).copied();
                if let Some(t) = t_imu_ns {
                    frame_imu_ns.insert(frame.seq, t);
                    record_timestamp_errors(&frame, t, &mag_times, &gps_times, &mut timing);
                }
                if let Some(cmd) = outcome.command {
                    // The daemon answers after its loop's compute time: 37-60 µs measured on the
                    // development machine (docs/estimator.md); 100 µs here.
                    let t_send = (b.t_ns + DAEMON_COMPUTE_NS).max(t_link_ns);
                    let bytes = cmd.encode();
                    vm.send_to_mcu(t_send, &bytes);
                    out.link
                        .write(t_send, Source::LinkToMcu, &bytes)
                        .map_err(out.io("link.cap"))?;
                }
                if let Some(g) = ground.as_mut() {
                    g.on_frame(
                        &mut nav,
                        &frame,
                        &outcome,
                        u64::from(decoder.stats().crc_errors),
                    );
                }
                if gps_frame.is_none() {
                    gps_frame = nav.filter().gps_frame().copied();
                }
                // Truth at the frame's IMU sample time (the IMU samples just before it sends).
                let at = t_imu_ns.unwrap_or(b.t_ns);
                if let Some(s) = sample_at(&history, at) {
                    // Horizontally in the estimate's frame (its origin is the first GPS fix, error and
                    // all); vertically the altitude above the take-off point, which is the estimate's
                    // vertical reference (the barometer's first reading), not the first fix's height.
                    let pos = match &gps_frame {
                        Some(f) => {
                            let h = f.position(sim_frame.to_ecef(s.pos));
                            Vector3::new(h.x, h.y, s.pos.z)
                        }
                        None => s.pos,
                    };
                    let (r, p, y) = s.euler;
                    writeln!(
                        out.truth,
                        "{:.6},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{},{:.3},{:.3},{:.3}",
                        s.t_ns as f64 * 1e-9,
                        pos.x, pos.y, pos.z, s.vel.x, s.vel.y, s.vel.z,
                        r.to_degrees(), p.to_degrees(), y.to_degrees(),
                        s.rates.x, s.rates.y, s.rates.z,
                        u8::from(s.on_ground), s.wind.x, s.wind.y, s.wind.z
                    )
                    .map_err(out.io("truth.csv"))?;
                    writeln!(out.estimate, "{}", estimate_csv_row(&nav, &outcome))
                        .map_err(out.io("estimate.csv"))?;
                    if let Some(peer) = &mut peer {
                        peer.write_row(outcome.input.t_s, gps_frame.as_ref().unwrap_or(&sim_frame))
                            .map_err(out.io(PEER_CSV))?;
                    }
                }
            }
        }
        for applied in vm.take_command_log() {
            if let Some(t_imu) = frame_imu_ns.remove(&applied.command.seq) {
                let last_byte = t_imu + 31 * imu_byte_ns;
                timing
                    .latency_ms
                    .push((applied.t_ns.saturating_sub(last_byte)) as f64 * 1e-6);
            }
        }
        if let Some(change) = vm.take_servo_log().last() {
            for (k, w) in change.outputs.widths_us.iter().enumerate() {
                if *w != 0 {
                    servo_us[k] = f64::from(*w);
                }
            }
        }
        // Forget messages older than any frame can still carry.
        if t_ns % 1_000_000_000 == 0 {
            let horizon = t_ns.saturating_sub(2_000_000_000);
            imu_times.retain(|_, t| *t > horizon);
            for times in mag_times.values_mut().chain(gps_times.values_mut()) {
                times.retain(|t| *t > horizon);
            }
            mag_times.retain(|_, t| !t.is_empty());
            gps_times.retain(|_, t| !t.is_empty());
            frame_imu_ns.retain(|_, t| *t > horizon);
        }
        let now_s = t_ns as f64 * 1e-9;
        if now_s >= next_progress {
            progress(now_s);
            next_progress += opts.progress_every_s.max(0.1);
        }
    }
    for (w, name) in [
        (&mut out.truth, "truth.csv"),
        (&mut out.estimate, "estimate.csv"),
        (&mut out.gps, "gps.csv"),
        (&mut out.baro, "baro.csv"),
    ] {
        w.flush()
            .map_err(|e| FlightError::Io(opts.out_dir.join(name), e))?;
    }
    if let Some(peer) = &mut peer {
        peer.flush().map_err(out.io(PEER_CSV))?;
    }
    out.pins.flush().map_err(out.io("pins.cap"))?;
    out.link.flush().map_err(out.io("link.cap"))?;
    let files = [
        "truth.csv",
        "estimate.csv",
        "gps.csv",
        "baro.csv",
        "pins.cap",
        "link.cap",
    ]
    .map(|n| opts.out_dir.join(n))
    .into_iter()
    .chain(peer.is_some().then(|| opts.out_dir.join(PEER_CSV)))
    .collect();
    let filter_stats = heli_ekf::aids::Source::ALL
        .iter()
        .zip(nav.filter().stats().iter())
        .map(|(src, st)| (src.name(), st.fused, st.gated, st.invalid, st.too_old))
        .collect();
    // The raw GPS in the estimate's frame, like the truth.
    let frame = gps_frame.unwrap_or(sim_frame);
    for (t, ecef, vel) in &gps_raw {
        crate::output::write_gps_row(&mut out.gps, &frame, *t, ecef, vel)
            .map_err(out.io("gps.csv"))?;
    }
    out.gps.flush().map_err(out.io("gps.csv"))?;
    Ok(FlightResult {
        filter_stats,
        measure_stats: nav.measure().stats(),
        baro_stuck: *nav.filter().baro_stuck_stats(),
        reinit: *nav.filter().reinit_stats(),
        frames_sent: vm.frames_sent(),
        frames_decoded: u64::from(decoder.stats().frames),
        crc_errors: decoder.stats().crc_errors,
        timing,
        hover_point,
        files,
        world: setup.world,
        airframe: setup.airframe,
        heading: *nav.filter().heading_status(),
    })
}

/// The truth sample nearest to `t_ns`.
fn sample_at(history: &VecDeque<TruthSample>, t_ns: u64) -> Option<TruthSample> {
    let k = history.partition_point(|s| s.t_ns < t_ns);
    let candidates = [
        k.checked_sub(1).and_then(|i| history.get(i)),
        history.get(k),
    ];
    candidates
        .into_iter()
        .flatten()
        .min_by_key(|s| s.t_ns.abs_diff(t_ns))
        .copied()
}

fn record_timestamp_errors(
    frame: &SensorFrame,
    t_imu_ns: u64,
    mag_times: &HashMap<[i16; 3], Vec<u64>>,
    gps_times: &HashMap<u32, Vec<u64>>,
    timing: &mut Timing,
) {
    // The sample a frame carries is identified by its content. Two samples with the same content
    // (a steady field quantised to the same counts) make the match ambiguous: such offsets are left
    // out rather than matched to a guess.
    let unique = |times: Option<&Vec<u64>>, window_ns: u64| -> Option<u64> {
        // A sample may also start after the IMU message's first byte: the frame is built once the
        // IMU message is complete, 8 ms later (offsets can be positive).
        let late_ns = 10_000_000;
        let mut it = times?
            .iter()
            .filter(|t| **t <= t_imu_ns + late_ns && t_imu_ns.saturating_sub(**t) <= window_ns);
        let first = *it.next()?;
        it.next().is_none().then_some(first)
    };
    let true_offset_us = |t: u64| (t as f64 - t_imu_ns as f64) * 1e-3;
    if frame.fresh.contains(Fresh::MAG_FRESH | Fresh::MAG_VALID) {
        // A fresh sample is younger than two IMU periods (plus its own transmission).
        if let Some(t) = unique(mag_times.get(&frame.mag.counts), 30_000_000) {
            timing
                .timestamp_error_us
                .push(f64::from(frame.mag.offset_us) - true_offset_us(t));
        }
    }
    if frame.fresh.contains(Fresh::GPS_FRESH | Fresh::GPS_VALID) {
        if let Some(t) = unique(gps_times.get(&frame.gps.itow_ms), 1_000_000_000) {
            timing
                .timestamp_error_us
                .push(f64::from(frame.gps.offset_us) - true_offset_us(t));
        }
    }
}

fn nav_sol_itow(bytes: &[u8]) -> Option<u32> {
    let frame = heli_sensors::ubx::decode_frame(bytes).ok()?;
    match heli_sensors::ubx::UbxMessage::decode(&frame).ok()? {
        heli_sensors::ubx::UbxMessage::NavSol(sol) => Some(sol.itow_ms),
        _ => None,
    }
}

fn gps_ecef(bytes: &[u8]) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let f = heli_sensors::ubx::decode_frame(bytes).ok()?;
    let heli_sensors::ubx::UbxMessage::NavSol(sol) =
        heli_sensors::ubx::UbxMessage::decode(&f).ok()?
    else {
        return None;
    };
    if sol.num_sv == 0 {
        return None;
    }
    let cm = |v: [i32; 3]| Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])) * 0.01;
    Some((cm(sol.ecef_cm), cm(sol.ecef_vel_cmps)))
}

fn baro_altitude(words: &[u16; 4], d1: u16, d2: u16, qnh_pa: f64) -> Option<f64> {
    let cal = heli_sensors::ms5534::Calibration::from_words(*words).ok()?;
    let r = heli_sensors::ms5534::measure(&cal, d1, d2, &heli_sensors::ms5534::Limits::OPERATING)
        .ok()?;
    heli_sensors::ms5534::altitude_m(r.pressure_pa(), qnh_pa)
}

#[cfg(test)]
mod tests {
    use super::*;
    use heli_config::write::{magnetometer_section, replace_section};

    /// The `[magnetometer]` section of the flown `daemon.toml` in `dir`.
    fn flown_magnetometer(dir: &Path) -> String {
        let text = std::fs::read_to_string(dir.join(DAEMON_CONFIG)).expect("daemon.toml");
        let start = text
            .find("[magnetometer]")
            .expect("a [magnetometer] section");
        let rest = &text[start..];
        let end = rest[1..].find("\n[").map_or(rest.len(), |k| k + 2);
        rest[..end].trim_end().to_owned()
    }

    #[test]
    fn a_given_config_keeps_its_magnetometer_calibration_unless_told_otherwise() {
        let root = std::env::temp_dir().join(format!("heli-sim-mag-from-{}", std::process::id()));
        std::fs::create_dir_all(&root).expect("dir");
        // A user's file with a calibration of its own (what `nav-daemon identify` patched in).
        let own = heli_config::MagCalibration {
            hard_iron_t: nalgebra::Vector3::new(0.25e-6, -0.5e-6, 0.125e-6),
            soft_iron: nalgebra::Matrix3::new(1.02, 0.01, 0.0, 0.01, 0.98, 0.0, 0.0, 0.0, 1.0),
        };
        let shipped = nav_daemon::settings::shipped_text();
        let with_own = root.join("own.toml");
        let own_section = magnetometer_section(&own);
        std::fs::write(
            &with_own,
            replace_section(shipped, "magnetometer", &own_section),
        )
        .expect("own.toml");
        let without = root.join("none.toml");
        std::fs::write(&without, replace_section(shipped, "magnetometer", "")).expect("none.toml");
        let installation = magnetometer_section(&Scenario::Hover.setup(1).mag_calibration);
        assert_ne!(own_section, installation);
        for (config, from, expected) in [
            (Some(&with_own), MagCalibrationFrom::Config, &own_section),
            (
                Some(&with_own),
                MagCalibrationFrom::Installation,
                &installation,
            ),
            (Some(&without), MagCalibrationFrom::Config, &installation),
            (None, MagCalibrationFrom::Config, &installation),
        ] {
            let dir = root.join(format!("{from:?}-{}", config.is_some()));
            let opts = FlightOptions {
                config: config.cloned(),
                mag_calibration: from,
                ..FlightOptions::new(Scenario::Hover, 0.5, ProcessModel::Helicopter, 1, &dir)
            };
            fly(&opts, |_| {}).expect("flight");
            assert_eq!(
                flown_magnetometer(&dir),
                expected.trim_end(),
                "{config:?} {from:?}"
            );
        }
        let _ = std::fs::remove_dir_all(&root);
    }
}
