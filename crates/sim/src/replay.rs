//! `heli-sim replay`: a pin capture (recorded on the helicopter, made by the simulator or by an
//! independent tool) through both halves, open loop: its sensor byte streams into the firmware core on
//! the virtual MCU, the frames into the daemon's loop. Writes the estimate and both link streams; with
//! a reference trajectory (`--truth`), the same report and plots as a simulated flight; with
//! `--peer-px4`, PX4's EKF2 beside our filter.
//!
//! **Line speeds.** Each sensor line runs at the speed of its line-settings record in the capture
//! (source 7), or the one given on the command line (`--imu-baud`, `--gps-baud`, `--mag-baud`, which
//! win), or the firmware's default (38400, 9600, 19200). The firmware's start-up is set for the same
//! speeds (`StartupConfig::imu_baud`, `gps_baud`), unless `--firmware-gps-baud` / `--firmware-imu-baud`
//! say otherwise: a firmware configured for another speed than its line's, which the virtual MCU
//! receives as the hardware would (garbage and framing errors). The magnetometer's UART is where the
//! firmware's HMR2300 sequence leaves it, 19200. The summary says which speeds were used and why.

use std::fmt;
use std::fs::File;
use std::io::{self, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use heli_capture::{CaptureError, CaptureReader, CaptureWriter, LineSettings, Record, Source};
use heli_ekf::aids::Source as AidSource;
use heli_ekf::filter::Aid;
use heli_ekf::geodesy::{ecef_to_geodetic, LocalNed};
use heli_ekf::process::ProcessModel;
use heli_protocol::{SensorFrame, StreamDecoder};
use heli_sensors::ubx::{flags, UbxMessage, UbxReceiver};
use heli_sensors::StreamReceiver;
use heli_vmcu::{byte_time_ns, HarnessConfig, SensorPort, StartupConfig, VirtualMcu};
use nalgebra::Vector3;
use nav_daemon::measure::FrameInput;
use nav_daemon::navloop::{estimate_csv_header, estimate_csv_row, NavLoop};
use serde_json::{json, Map};

use crate::flight::FlightError;
use crate::peer::{PeerColumn, PEER_CSV};
use crate::reference::{Reference, ReferenceError};

/// Speeds given for the three sensor lines (`None`: not given).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SensorLineBauds {
    /// 3DM-GX1 line.
    pub imu: Option<u32>,
    /// u-blox line.
    pub gps: Option<u32>,
    /// HMR2300 line.
    pub mag: Option<u32>,
}

/// What to replay.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// The pin capture.
    pub capture: PathBuf,
    /// Output directory.
    pub out_dir: PathBuf,
    /// The daemon's airframe file (default: the shipped `config/paper-heli.toml`).
    pub config: Option<PathBuf>,
    /// The estimator's process model (default: the configuration's).
    pub model: Option<ProcessModel>,
    /// The link's speed (default: the capture's line settings of the link, else 230400).
    pub link_baud: Option<u32>,
    /// The sensor lines' speeds (`--imu-baud` …): over the capture's line settings, for the line and
    /// the firmware's start-up both.
    pub line_bauds: SensorLineBauds,
    /// The firmware start-up's speeds when they are not the lines' (`--firmware-gps-baud` …; the
    /// magnetometer's is not settable: the HMR2300 sequence ends at 19200).
    pub firmware_bauds: SensorLineBauds,
    /// Also run PX4's EKF2 (`peer_px4.csv`; needs the `px4` feature).
    pub peer_px4: bool,
    /// A reference trajectory: write `truth.csv`, `gps.csv`, `baro.csv`, `report.json` and the plots.
    pub truth: Option<PathBuf>,
}

impl ReplayOptions {
    /// Replays `capture` into `out_dir` with every other setting at its default.
    pub fn new(capture: impl Into<PathBuf>, out_dir: impl Into<PathBuf>) -> Self {
        Self {
            capture: capture.into(),
            out_dir: out_dir.into(),
            config: None,
            model: None,
            link_baud: None,
            line_bauds: SensorLineBauds::default(),
            firmware_bauds: SensorLineBauds::default(),
            peer_px4: false,
            truth: None,
        }
    }
}

/// The longest a capture may last, ns (a day).
pub const MAX_CAPTURE_NS: u64 = 86_400 * 1_000_000_000;

/// The longest gap a capture's records may average, ns (a minute: the IMU alone writes 75 a second).
pub const MAX_RECORD_GAP_NS: u64 = 60 * 1_000_000_000;

/// Why a replay failed.
#[derive(Debug)]
pub enum ReplayError {
    /// A file.
    Io(PathBuf, io::Error),
    /// The capture is malformed.
    Capture(PathBuf, CaptureError),
    /// The capture asks for what the replay does not do (named file, and why).
    Unsupported(PathBuf, String),
    /// The reference trajectory is malformed.
    Reference(ReferenceError),
    /// The report could not be made.
    Report(heli_report::ReportError),
    /// The daemon or the peer could not be set up.
    Setup(String),
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io(p, e) => write!(f, "{}: {e}", p.display()),
            Self::Capture(p, e) => write!(f, "{}: {e}", p.display()),
            Self::Unsupported(p, m) => write!(f, "{}: {m}", p.display()),
            Self::Reference(e) => write!(f, "{e}"),
            Self::Report(e) => write!(f, "{e}"),
            Self::Setup(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for ReplayError {}

impl From<FlightError> for ReplayError {
    fn from(e: FlightError) -> Self {
        match e {
            FlightError::Io(p, e) => Self::Io(p, e),
            FlightError::Setup(m) => Self::Setup(m),
        }
    }
}

/// Where a speed came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BaudFrom {
    /// The capture's line-settings record.
    Capture,
    /// The command line (the option's name).
    Option(&'static str),
    /// The firmware's default (the capture has no line settings for the line).
    Default,
    /// The firmware's start-up follows its line.
    Line,
    /// Fixed by the firmware (the HMR2300 sequence ends at 19200).
    Firmware,
}

impl fmt::Display for BaudFrom {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Capture => f.write_str("capture"),
            Self::Option(name) => f.write_str(name),
            Self::Default => f.write_str("default"),
            Self::Line => f.write_str("as the line"),
            Self::Firmware => f.write_str("its start-up sequence"),
        }
    }
}

/// One sensor line of a replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LineReport {
    /// The line's speed.
    pub baud: u32,
    /// Where it came from.
    pub baud_from: BaudFrom,
    /// The MCU's UART speed (the firmware's start-up).
    pub uart_baud: u32,
    /// Where that came from.
    pub uart_from: BaudFrom,
    /// Characters the UART read with a framing error.
    pub framing_errors: u32,
    /// Messages the firmware's framer published.
    pub messages: u32,
}

/// What a replay did.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplaySummary {
    /// Capture records read.
    pub records: u64,
    /// Frames the MCU sent.
    pub frames_sent: u64,
    /// Frames the daemon decoded.
    pub frames_decoded: u64,
    /// CRC errors on the link.
    pub crc_errors: u32,
    /// The IMU line.
    pub imu: LineReport,
    /// The GPS line.
    pub gps: LineReport,
    /// The magnetometer line.
    pub mag: LineReport,
    /// The link's speed and where it came from.
    pub link_baud: (u32, BaudFrom),
    /// NAV-SOL messages in the capture's GPS bytes.
    pub nav_sols: u64,
    /// The filter's counters per aid source (name, fused, gated, invalid, too old).
    pub filter_stats: Vec<(&'static str, u64, u64, u64, u64)>,
    /// What the measurement layer refused to pass on.
    pub measure_stats: nav_daemon::measure::MeasureStats,
    /// The PX4 peer's magnetic declination (deg) and where it came from, when it ran.
    pub peer_declination: Option<(f64, String)>,
    /// With a reference: estimate rows scored, and rows left out (outside the reference's span, or
    /// before the estimate had a frame for a reference with an origin).
    pub truth_rows: Option<(u64, u64)>,
    /// With a reference: the report's table.
    pub report: Option<String>,
}

impl ReplaySummary {
    /// GPS positions the filter fused.
    pub fn gps_fused(&self) -> u64 {
        self.filter_stats
            .iter()
            .find(|s| s.0 == AidSource::GpsPos.name())
            .map_or(0, |s| s.1)
    }
}

impl fmt::Display for ReplaySummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} capture records; frames: {} sent by the MCU, {} decoded, {} CRC errors",
            self.records, self.frames_sent, self.frames_decoded, self.crc_errors
        )?;
        for (name, l) in [("IMU", &self.imu), ("GPS", &self.gps), ("mag", &self.mag)] {
            writeln!(
                f,
                "line {name:3}: {} baud ({}), UART {} baud ({}); {} messages, {} framing errors",
                l.baud, l.baud_from, l.uart_baud, l.uart_from, l.messages, l.framing_errors
            )?;
        }
        writeln!(
            f,
            "link: {} baud ({}); NAV-SOL in the capture: {}",
            self.link_baud.0, self.link_baud.1, self.nav_sols
        )?;
        for (name, fused, gated, invalid, too_old) in &self.filter_stats {
            writeln!(
                f,
                "filter {name:8}: {fused} fused, {gated} gated, {invalid} invalid, {too_old} too old"
            )?;
        }
        write!(f, "measure : {}", self.measure_stats)?;
        if let Some((d, from)) = &self.peer_declination {
            write!(f, "\nPX4 EKF2 peer: declination {d:.2}° ({from})")?;
        }
        if let Some((kept, left)) = self.truth_rows {
            write!(
                f,
                "\nreference: {kept} rows scored, {left} left out (outside it)"
            )?;
        }
        if let Some(table) = &self.report {
            write!(f, "\n{table}")?;
        }
        Ok(())
    }
}

/// The line speeds of a capture: the first line-settings record of each line.
fn capture_line_speeds(path: &Path, records: &[Record]) -> Result<Vec<LineSettings>, ReplayError> {
    let mut lines: Vec<LineSettings> = Vec::new();
    for r in records {
        let Some(ls) = r.line_settings() else {
            continue;
        };
        if !ls.is_8n1() {
            return Err(ReplayError::Unsupported(
                path.to_owned(),
                format!(
                    "line settings at {} ns: {:?} is {}{}{}; the replay runs 8N1 lines only",
                    r.t_ns,
                    ls.line,
                    ls.data_bits,
                    ["N", "O", "E"][ls.parity as usize],
                    ls.stop_bits
                ),
            ));
        }
        match lines.iter().find(|l| l.line == ls.line) {
            None => lines.push(ls),
            Some(first) if first.baud == ls.baud => {}
            Some(first) => {
                return Err(ReplayError::Unsupported(
                    path.to_owned(),
                    format!(
                        "line settings at {} ns: {:?} changes from {} to {} baud; the replay runs each line at one speed",
                        r.t_ns, ls.line, first.baud, ls.baud
                    ),
                ))
            }
        }
    }
    Ok(lines)
}

/// NAV-SOLs from the capture's GPS bytes, each at its first byte's time.
struct GpsScan {
    rx: UbxReceiver<256>,
    byte_ns: u64,
    last_byte_ns: Option<u64>,
    /// (first-byte time ns, ECEF position m, ECEF velocity m/s) of the solutions with satellites.
    fixes: Vec<(u64, Vector3<f64>, Vector3<f64>)>,
    /// The latest good fix's geodetic position and GPS time (for the magnetic model).
    latest_good: Option<(heli_ekf::geodesy::Geodetic, heli_ekf::site::GpsTime)>,
    nav_sols: u64,
}

impl GpsScan {
    fn new(baud: u32) -> Self {
        Self {
            rx: UbxReceiver::new(),
            byte_ns: byte_time_ns(baud),
            last_byte_ns: None,
            fixes: Vec::new(),
            latest_good: None,
            nav_sols: 0,
        }
    }

    fn push(&mut self, t_ns: u64, bytes: &[u8]) {
        for (k, &b) in bytes.iter().enumerate() {
            // Back to back from the record's time, after the line's previous byte.
            let at = t_ns + k as u64 * self.byte_ns;
            let t = self
                .last_byte_ns
                .map_or(at, |last| at.max(last + self.byte_ns));
            self.last_byte_ns = Some(t);
            let Some(Ok(UbxMessage::NavSol(sol))) = self.rx.push(b) else {
                continue;
            };
            self.nav_sols += 1;
            let first = t.saturating_sub(59 * self.byte_ns);
            let cm = |v: [i32; 3]| {
                Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])) * 0.01
            };
            if sol.num_sv > 0 {
                self.fixes
                    .push((first, cm(sol.ecef_cm), cm(sol.ecef_vel_cmps)));
            }
            let good = sol.flags & flags::GPS_FIX_OK != 0 && sol.flags & flags::WKN_SET != 0;
            if let (true, Ok(week)) = (good, u16::try_from(sol.week)) {
                self.latest_good = Some((
                    ecef_to_geodetic(cm(sol.ecef_cm)),
                    heli_ekf::site::GpsTime {
                        week,
                        tow_s: f64::from(sol.itow_ms) * 1e-3,
                    },
                ));
            }
        }
    }
}

/// PX4's EKF2, started at the first good fix (when the site's declination is known), fed every frame
/// from the first: frames before the fix wait in a queue.
struct LazyPeer {
    column: Option<PeerColumn>,
    /// Frames not yet handed over, each with the time of its estimate row if one was written.
    waiting: Vec<(FrameInput, Option<f64>)>,
    declination: Option<(f64, String)>,
}

/// Frames the peer waits for a fix before it starts with a declination of 0 (a minute at 75 Hz).
const PEER_WAIT_FRAMES: usize = 75 * 60;

impl LazyPeer {
    fn on_frame(
        &mut self,
        input: &FrameInput,
        row_t_s: Option<f64>,
        scan: &GpsScan,
        ctx: (&heli_ekf::filter::EkfConfig, &Path, &LocalNed),
    ) -> Result<(), ReplayError> {
        self.waiting.push((input.clone(), row_t_s));
        if self.column.is_none() {
            let fix = input
                .aids
                .iter()
                .any(|a| matches!(a.aid, Aid::Gps { fix_ok: true, .. }));
            let declination = match (fix, scan.latest_good) {
                (true, Some((site, when))) => Some(match heli_ekf::site::wmm(site, when) {
                    Ok(field) => (
                        field.declination_rad().to_degrees(),
                        format!(
                            "WMM at the first good fix, {:.5}°, {:.5}°, GPS week {}{}",
                            site.lat_rad.to_degrees(),
                            site.lon_rad.to_degrees(),
                            when.week,
                            if field.date_clamped {
                                ", date outside the model, clamped"
                            } else {
                                ""
                            }
                        ),
                    ),
                    Err(e) => (0.0, format!("0: the magnetic model failed: {e}")),
                }),
                _ if self.waiting.len() >= PEER_WAIT_FRAMES => {
                    Some((0.0, "0: no good fix in the first minute".into()))
                }
                _ => None,
            };
            let Some((deg, from)) = declination else {
                return Ok(());
            };
            self.column = Some(PeerColumn::new(ctx.0, deg, ctx.1)?);
            self.declination = Some((deg, from));
        }
        self.drain(ctx.1, ctx.2)
    }

    fn drain(&mut self, dir: &Path, frame: &LocalNed) -> Result<(), ReplayError> {
        let Some(column) = self.column.as_mut() else {
            return Ok(());
        };
        for (input, row) in self.waiting.drain(..) {
            column.on_frame(&input);
            if let Some(t_s) = row {
                column
                    .write_row(t_s, frame)
                    .map_err(|e| ReplayError::Io(dir.join(PEER_CSV), e))?;
            }
        }
        Ok(())
    }

    /// At the end: a peer that never saw a fix starts now, with a declination of 0.
    fn finish(
        &mut self,
        ekf: &heli_ekf::filter::EkfConfig,
        dir: &Path,
        frame: &LocalNed,
    ) -> Result<(), ReplayError> {
        if self.column.is_none() {
            self.column = Some(PeerColumn::new(ekf, 0.0, dir)?);
            self.declination = Some((0.0, "0: no good fix in the capture".into()));
        }
        self.drain(dir, frame)?;
        if let Some(c) = self.column.as_mut() {
            c.flush()
                .map_err(|e| ReplayError::Io(dir.join(PEER_CSV), e))?;
        }
        Ok(())
    }
}

/// The frame the peer's rows are written in: the estimate's, else the first fix's (EKF2 has a global
/// position only after a fix, and its local one needs no frame).
fn rows_frame(estimate: Option<&LocalNed>, scan: &GpsScan) -> LocalNed {
    match (estimate, scan.fixes.first()) {
        (Some(f), _) => *f,
        (None, Some(fix)) => LocalNed::new(fix.1),
        (None, None) => LocalNed::new(Vector3::new(6_378_137.0, 0.0, 0.0)),
    }
}

fn baro_altitude(words: &[u16; 4], d1: u16, d2: u16, qnh_pa: f64) -> Option<f64> {
    let cal = heli_sensors::ms5534::Calibration::from_words(*words).ok()?;
    let r = heli_sensors::ms5534::measure(&cal, d1, d2, &heli_sensors::ms5534::Limits::OPERATING)
        .ok()?;
    heli_sensors::ms5534::altitude_m(r.pressure_pa(), qnh_pa)
}

/// The speed of `port`'s line and where it came from.
fn line_baud(
    given: Option<u32>,
    option: &'static str,
    recorded: Option<u32>,
    default: u32,
) -> (u32, BaudFrom) {
    match (given, recorded) {
        (Some(b), _) => (b, BaudFrom::Option(option)),
        (None, Some(b)) => (b, BaudFrom::Capture),
        (None, None) => (default, BaudFrom::Default),
    }
}

/// Runs the replay.
pub fn replay_capture(opts: &ReplayOptions) -> Result<ReplaySummary, ReplayError> {
    let path = &opts.capture;
    let file = File::open(path).map_err(|e| ReplayError::Io(path.clone(), e))?;
    let reader = CaptureReader::new(BufReader::new(file))
        .map_err(|e| ReplayError::Capture(path.clone(), e))?;
    let settings = nav_daemon::settings::load(opts.config.as_deref(), opts.model)
        .map_err(|e| ReplayError::Setup(e.to_string()))?;
    let reference = match &opts.truth {
        Some(p) => Some(Reference::read(p).map_err(ReplayError::Reference)?),
        None => None,
    };
    let autopilot = nav_daemon::autopilot::from_settings(&settings)
        .map_err(|e| ReplayError::Setup(e.to_string()))?;
    let ekf_config = settings.ekf.clone();
    let process_model = settings.ekf.process_model;
    let baro_qnh_pa = settings.measure.baro_reference_pa;
    let mut nav =
        NavLoop::new(settings.ekf, settings.measure, autopilot).with_pedal(settings.pedal);
    // Calibration words come first in a capture; the MCU reads them at power-up.
    let records: Vec<Record> = reader
        .collect::<Result<_, _>>()
        .map_err(|e| ReplayError::Capture(path.clone(), e))?;
    let recorded = capture_line_speeds(path, &records)?;
    let recorded_baud = |s: Source| recorded.iter().find(|l| l.line == s).map(|l| l.baud);
    let d = HarnessConfig::default();
    let lb = &opts.line_bauds;
    let imu = line_baud(lb.imu, "--imu-baud", recorded_baud(Source::Imu), d.imu_baud);
    let gps = line_baud(lb.gps, "--gps-baud", recorded_baud(Source::Gps), d.gps_baud);
    let mag = line_baud(lb.mag, "--mag-baud", recorded_baud(Source::Mag), d.mag_baud);
    let link = line_baud(
        opts.link_baud,
        "--baud",
        recorded_baud(Source::LinkToBoard),
        d.link_baud,
    );
    for (baud, name) in [
        (imu.0, "IMU"),
        (gps.0, "GPS"),
        (mag.0, "magnetometer"),
        (link.0, "link"),
    ] {
        if baud == 0 {
            return Err(ReplayError::Setup(format!("the {name} line's speed is 0")));
        }
    }
    let fw = |given: Option<u32>, option: &'static str, line: u32| match given {
        Some(0) => Err(ReplayError::Setup(format!("{option}: the speed is 0"))),
        Some(b) => Ok((b, BaudFrom::Option(option))),
        None => Ok((line, BaudFrom::Line)),
    };
    let fw_imu = fw(opts.firmware_bauds.imu, "--firmware-imu-baud", imu.0)?;
    let fw_gps = fw(opts.firmware_bauds.gps, "--firmware-gps-baud", gps.0)?;
    let words = records
        .iter()
        .find(|r| r.source == Source::BaroCalibration)
        .and_then(|r| {
            let w: Vec<u16> = r
                .bytes
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect();
            <[u16; 4]>::try_from(w).ok()
        });
    let harness = HarnessConfig {
        baro_words: words.unwrap_or([0; 4]),
        imu_baud: imu.0,
        gps_baud: gps.0,
        mag_baud: mag.0,
        link_baud: link.0,
        startup: StartupConfig {
            imu_baud: fw_imu.0,
            gps_baud: fw_gps.0,
            ..StartupConfig::DEFAULT
        },
        ..HarnessConfig::default()
    };
    let mag_uart = harness.uart_baud(SensorPort::Mag);
    let mut vm = VirtualMcu::new(harness);

    std::fs::create_dir_all(&opts.out_dir).map_err(|e| ReplayError::Io(opts.out_dir.clone(), e))?;
    let dir = &opts.out_dir;
    let est_path = dir.join("estimate.csv");
    let link_path = dir.join("link.cap");
    let truth_path = dir.join("truth.csv");
    let io_est = |e| ReplayError::Io(est_path.clone(), e);
    let io_link = |e| ReplayError::Io(link_path.clone(), e);
    let io_truth = |e| ReplayError::Io(truth_path.clone(), e);
    let mut estimate = BufWriter::new(File::create(&est_path).map_err(io_est)?);
    let mut link_out =
        CaptureWriter::new(BufWriter::new(File::create(&link_path).map_err(io_link)?))
            .map_err(io_link)?;
    for line in [Source::LinkToBoard, Source::LinkToMcu] {
        link_out
            .write_line_settings(0, &LineSettings::uart_8n1(line, link.0))
            .map_err(io_link)?;
    }
    writeln!(estimate, "{}", estimate_csv_header()).map_err(io_est)?;
    let mut truth_out = match &reference {
        Some(_) => {
            let mut w = BufWriter::new(File::create(&truth_path).map_err(io_truth)?);
            writeln!(w, "t_true_s,x_m,y_m,z_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,p_radps,q_radps,r_radps").map_err(io_truth)?;
            Some(w)
        }
        None => None,
    };
    let mut peer = opts.peer_px4.then(|| LazyPeer {
        column: None,
        waiting: Vec::new(),
        declination: None,
    });
    #[cfg(not(feature = "px4"))]
    if opts.peer_px4 {
        // Fail now, not at the first fix, in a build without EKF2.
        let Err(e) = PeerColumn::new(&ekf_config, 0.0, dir);
        return Err(e.into());
    }
    let mut scan = GpsScan::new(gps.0);
    let mut baro: Vec<(u64, f64)> = Vec::new();
    let mut decoder = StreamDecoder::<SensorFrame>::new();
    let mut gps_frame: Option<LocalNed> = None;
    let (mut kept, mut left_out) = (0u64, 0u64);
    // The replay walks the capture's time in 1 ms steps: a time no recording of these records can
    // have (a damaged header's u64::MAX) would make it walk for ever. A pin capture has its IMU at
    // 75 Hz; one record a minute and a day in all are beyond any real one.
    let last_ns = records.last().map_or(0, |r| r.t_ns);
    let plausible_ns = (records.len() as u64)
        .saturating_add(1)
        .saturating_mul(MAX_RECORD_GAP_NS)
        .min(MAX_CAPTURE_NS);
    if last_ns > plausible_ns {
        return Err(ReplayError::Unsupported(
            opts.capture.clone(),
            format!(
                "its last record is at {:.3} s: more than {} records can span (one a minute, a day at most); a damaged time?",
                last_ns as f64 * 1e-9,
                records.len()
            ),
        ));
    }
    let end_ns = last_ns + 100_000_000;
    let mut next = 0usize;
    let mut t_ns = 0u64;
    while t_ns < end_ns {
        t_ns += 1_000_000;
        while let Some(r) = records.get(next).filter(|r| r.t_ns <= t_ns) {
            match r.source {
                Source::Imu => vm.inject(SensorPort::Imu, r.t_ns, &r.bytes),
                Source::Gps => {
                    scan.push(r.t_ns, &r.bytes);
                    vm.inject(SensorPort::Gps, r.t_ns, &r.bytes);
                }
                Source::Mag => vm.inject(SensorPort::Mag, r.t_ns, &r.bytes),
                Source::BaroSample => {
                    if let [a, b, c, d] = r.bytes[..] {
                        let (d1, d2) = (u16::from_le_bytes([a, b]), u16::from_le_bytes([c, d]));
                        vm.inject_baro(r.t_ns, d1, d2);
                        if let Some(alt) =
                            words.and_then(|w| baro_altitude(&w, d1, d2, baro_qnh_pa))
                        {
                            baro.push((r.t_ns, alt));
                        }
                    }
                }
                Source::Switches => {
                    if let Some(b) = r.bytes.first() {
                        vm.inject_switches(r.t_ns, *b);
                    }
                }
                Source::PilotPwm => {
                    for (ch, w) in r.bytes.chunks_exact(2).enumerate() {
                        let width = u16::from_le_bytes([w[0], w[1]]);
                        if width > 0 {
                            vm.inject_pwm(ch, r.t_ns, width);
                        }
                    }
                }
                Source::BaroCalibration
                | Source::LineSettings
                | Source::LinkToBoard
                | Source::LinkToMcu
                | Source::Note => {}
            }
            next += 1;
        }
        for b in vm.run_until(t_ns) {
            link_out
                .write(b.t_ns, Source::LinkToBoard, &[b.byte])
                .map_err(io_link)?;
            let Some(Ok(frame)) = decoder.push(b.byte) else {
                continue;
            };
            let outcome = nav.on_frame(&frame);
            if let Some(cmd) = outcome.command {
                let t_send = (b.t_ns + crate::flight::DAEMON_COMPUTE_NS).max(t_ns);
                vm.send_to_mcu(t_send, &cmd.encode());
                link_out
                    .write(t_send, Source::LinkToMcu, &cmd.encode())
                    .map_err(io_link)?;
            }
            if gps_frame.is_none() {
                gps_frame = nav.filter().gps_frame().copied();
            }
            // The frame's IMU message on the capture's clock.
            let t_cap_s = vm.true_ns_of_mcu_us(frame.imu_mcu_time_us, b.t_ns) as f64 * 1e-9;
            let row = match (&reference, truth_out.as_mut()) {
                (Some(reference), Some(out)) => {
                    let sample = reference
                        .at(t_cap_s)
                        .and_then(|s| reference.in_estimate_frame(&s, gps_frame.as_ref()));
                    match sample {
                        Some(s) => {
                            writeln!(
                                out,
                                "{:.6},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5}",
                                t_cap_s,
                                s.pos.x, s.pos.y, s.pos.z, s.vel.x, s.vel.y, s.vel.z,
                                s.euler_deg.x, s.euler_deg.y, s.euler_deg.z,
                                s.rates.x, s.rates.y, s.rates.z
                            )
                            .map_err(io_truth)?;
                            kept += 1;
                            true
                        }
                        None => {
                            left_out += 1;
                            false
                        }
                    }
                }
                _ => true,
            };
            if row {
                writeln!(estimate, "{}", estimate_csv_row(&nav, &outcome)).map_err(io_est)?;
            }
            if let Some(peer) = peer.as_mut() {
                let rows_frame = rows_frame(gps_frame.as_ref(), &scan);
                let stuck = nav.measure().baro_stuck();
                peer.on_frame(
                    &crate::peer::peer_input(&outcome.input, stuck),
                    row.then_some(outcome.input.t_s),
                    &scan,
                    (&ekf_config, dir, &rows_frame),
                )?;
            }
        }
    }
    if let Some(peer) = peer.as_mut() {
        peer.finish(&ekf_config, dir, &rows_frame(gps_frame.as_ref(), &scan))?;
    }
    estimate.flush().map_err(io_est)?;
    link_out.flush().map_err(io_link)?;
    let line_report =
        |port: SensorPort, (baud, baud_from): (u32, BaudFrom), uart: (u32, BaudFrom)| LineReport {
            baud,
            baud_from,
            uart_baud: uart.0,
            uart_from: uart.1,
            framing_errors: vm.framing_errors(port),
            messages: vm.rx_counters(port).published,
        };
    let mut summary = ReplaySummary {
        records: records.len() as u64,
        frames_sent: vm.frames_sent(),
        frames_decoded: u64::from(decoder.stats().frames),
        crc_errors: decoder.stats().crc_errors,
        imu: line_report(SensorPort::Imu, imu, fw_imu),
        gps: line_report(SensorPort::Gps, gps, fw_gps),
        mag: line_report(SensorPort::Mag, mag, (mag_uart, BaudFrom::Firmware)),
        link_baud: link,
        nav_sols: scan.nav_sols,
        filter_stats: AidSource::ALL
            .iter()
            .zip(nav.filter().stats().iter())
            .map(|(src, st)| (src.name(), st.fused, st.gated, st.invalid, st.too_old))
            .collect(),
        measure_stats: nav.measure().stats(),
        peer_declination: peer.and_then(|p| p.declination),
        truth_rows: reference.as_ref().map(|_| (kept, left_out)),
        report: None,
    };
    if let (Some(reference), Some(mut out)) = (&reference, truth_out) {
        out.flush().map_err(io_truth)?;
        let first_fix = scan.fixes.first().map(|f| LocalNed::new(f.1));
        let frame = gps_frame.or(first_fix);
        write_raw_csvs(dir, frame.as_ref(), &scan.fixes, &baro)?;
        summary.report = Some(report(opts, &summary, reference, process_model)?);
    }
    Ok(summary)
}

/// `gps.csv` (the raw fixes in the estimate's frame) and `baro.csv` (the raw barometric altitude
/// above its first reading), as a simulated flight writes them.
fn write_raw_csvs(
    dir: &Path,
    frame: Option<&LocalNed>,
    fixes: &[(u64, Vector3<f64>, Vector3<f64>)],
    baro: &[(u64, f64)],
) -> Result<(), ReplayError> {
    let gps_path = dir.join("gps.csv");
    let io_gps = |e| ReplayError::Io(gps_path.clone(), e);
    let mut gps = BufWriter::new(File::create(&gps_path).map_err(io_gps)?);
    writeln!(gps, "{}", crate::output::GPS_CSV_HEADER).map_err(io_gps)?;
    if let Some(frame) = frame {
        for (t, ecef, vel) in fixes {
            crate::output::write_gps_row(&mut gps, frame, *t, ecef, vel).map_err(io_gps)?;
        }
    }
    gps.flush().map_err(io_gps)?;
    let baro_path = dir.join("baro.csv");
    let io_baro = |e| ReplayError::Io(baro_path.clone(), e);
    let mut out = BufWriter::new(File::create(&baro_path).map_err(io_baro)?);
    writeln!(out, "t_true_s,alt_m").map_err(io_baro)?;
    let zero = baro.first().map_or(0.0, |b| b.1);
    for (t, alt) in baro {
        writeln!(out, "{:.6},{:.4}", *t as f64 * 1e-9, alt - zero).map_err(io_baro)?;
    }
    out.flush().map_err(io_baro)
}

/// `report.json` and the plots of a replay scored against its reference; returns the table.
fn report(
    opts: &ReplayOptions,
    summary: &ReplaySummary,
    reference: &Reference,
    model: ProcessModel,
) -> Result<String, ReplayError> {
    // A replay does not know when (or whether) the flight hovered: no hover metric.
    let hover_point = None;
    let dir = &opts.out_dir;
    let settle_s = crate::output::HOVER_SETTLE_S;
    let metrics = heli_report::metrics(dir, settle_s, hover_point).map_err(ReplayError::Report)?;
    let mut extra = Map::new();
    extra.insert("capture".into(), json!(opts.capture.display().to_string()));
    extra.insert(
        "reference".into(),
        json!({
            "file": reference.path.display().to_string(),
            "origin": reference.origin.map(|o| [o.lat_rad.to_degrees(), o.lon_rad.to_degrees(), o.h_m]),
            "rows_scored": summary.truth_rows.map_or(0, |r| r.0),
            "rows_left_out": summary.truth_rows.map_or(0, |r| r.1),
        }),
    );
    extra.insert(
        "process_model".into(),
        json!(match model {
            ProcessModel::Helicopter => "helicopter",
            ProcessModel::Kinematic => "kinematic",
        }),
    );
    extra.insert("baud".into(), json!(summary.link_baud.0));
    let line = |l: &LineReport| json!({ "baud": l.baud, "from": l.baud_from.to_string(), "uart_baud": l.uart_baud, "uart_from": l.uart_from.to_string(), "messages": l.messages, "framing_errors": l.framing_errors });
    extra.insert(
        "lines".into(),
        json!({ "imu": line(&summary.imu), "gps": line(&summary.gps), "mag": line(&summary.mag) }),
    );
    crate::output::insert_link_stats(
        &mut extra,
        [
            summary.frames_sent,
            summary.frames_decoded,
            summary.crc_errors.into(),
        ],
        &summary.filter_stats,
        &summary.measure_stats,
    );
    let peer = match opts.peer_px4 {
        true => {
            let options = heli_report::MetricsOptions {
                hover_settle_s: settle_s,
                hover_point,
                ..heli_report::MetricsOptions::default()
            };
            Some(
                heli_report::metrics_of(dir, PEER_CSV, &options)
                    .map_err(ReplayError::Report)?
                    .estimation_error,
            )
        }
        false => None,
    };
    if let Some(e) = &peer {
        extra.insert(
            "peer_px4".into(),
            json!({ "estimator": "PX4 EKF2 (ekf2 crate, PX4 v1.16 sources)", "estimation_error": e, "declination_deg": summary.peer_declination.as_ref().map(|d| d.0) }),
        );
    }
    heli_report::write_report_json(&dir.join("report.json"), &metrics, extra)
        .map_err(ReplayError::Report)?;
    let plots = heli_report::plots(dir, hover_point).map_err(ReplayError::Report)?;
    let mut table = heli_report::summary_table_with_peer(&metrics, peer.as_ref());
    table.push_str(&format!(
        "\nwrote report.json, {} plots, truth/estimate/gps/baro CSV, link.cap in {}",
        plots.len(),
        dir.display()
    ));
    Ok(table)
}
