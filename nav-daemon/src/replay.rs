//! `nav-daemon replay`: the loop over a recorded MCU → board stream, deterministically.
//!
//! The input is a capture file (`docs/capture-format.md`; its link-to-board records are used) or, if
//! it does not start with the capture magic, the raw MCU → board bytes. Frames are processed in
//! stream order with the times they carry (the IMU's TimerTicks and the MCU's offsets), never the
//! host's clock, so the same input gives bit-identical output on any machine.

use std::fmt;
use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::path::PathBuf;

use heli_capture::{is_capture, CaptureError, CaptureReader, Source};
use heli_ekf::process::ProcessModel;
use heli_protocol::{DecoderStats, SensorFrame, StreamDecoder};

use crate::measure::MeasureStats;
use crate::navloop::{estimate_csv_header, estimate_csv_row, NavLoop};
use crate::settings::{self, SettingsError};

/// What to replay and where to write.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// The recording.
    pub capture: PathBuf,
    /// Airframe configuration files, each over the ones before it (none: the shipped file).
    pub config: Vec<PathBuf>,
    /// Process-model override.
    pub model: Option<ProcessModel>,
    /// Estimate CSV (default: stdout).
    pub estimate: Option<PathBuf>,
    /// Commands CSV.
    pub commands: Option<PathBuf>,
}

/// Why a replay failed.
#[derive(Debug)]
pub enum ReplayError {
    /// A file could not be read or written.
    Io(PathBuf, io::Error),
    /// The capture is malformed.
    Capture(PathBuf, CaptureError),
    /// The configuration is wrong.
    Settings(SettingsError),
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io(p, e) => write!(f, "{}: {e}", p.display()),
            Self::Capture(p, e) => write!(f, "{}: {e}", p.display()),
            Self::Settings(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for ReplayError {}

/// What a replay saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReplaySummary {
    /// Link decoder counters.
    pub link: DecoderStats,
    /// Frames through the loop.
    pub frames: u64,
    /// What the measurement layer refused (barometer out of range or stuck, frames without IMU).
    pub measure: MeasureStats,
}

impl fmt::Display for ReplaySummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "replayed {} frames from {} bytes; {} bytes dropped, {} CRC errors; {}",
            self.frames,
            self.link.bytes_in,
            self.link.bytes_dropped,
            self.link.crc_errors,
            self.measure
        )
    }
}

/// The MCU → board bytes of a recording.
pub fn link_bytes(path: &PathBuf) -> Result<Vec<u8>, ReplayError> {
    let mut raw = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut raw))
        .map_err(|e| ReplayError::Io(path.clone(), e))?;
    if !is_capture(&raw) {
        return Ok(raw);
    }
    let mut bytes = Vec::new();
    for record in
        CaptureReader::new(raw.as_slice()).map_err(|e| ReplayError::Capture(path.clone(), e))?
    {
        let record = record.map_err(|e| ReplayError::Capture(path.clone(), e))?;
        if record.source == Source::LinkToBoard {
            bytes.extend_from_slice(&record.bytes);
        }
    }
    Ok(bytes)
}

/// Runs the replay.
pub fn replay(opts: &ReplayOptions) -> Result<ReplaySummary, ReplayError> {
    let s = settings::load_layers(&opts.config, opts.model).map_err(ReplayError::Settings)?;
    let bytes = link_bytes(&opts.capture)?;
    let open = |p: &PathBuf| {
        File::create(p)
            .map(BufWriter::new)
            .map_err(|e| ReplayError::Io(p.clone(), e))
    };
    let mut estimate: Box<dyn Write> = match &opts.estimate {
        Some(p) => Box::new(open(p)?),
        None => Box::new(BufWriter::new(io::stdout().lock())),
    };
    let mut commands = opts.commands.as_ref().map(open).transpose()?;
    let out_path = opts.estimate.clone().unwrap_or_else(|| PathBuf::from("-"));
    let io_err = |e: io::Error| ReplayError::Io(out_path.clone(), e);
    writeln!(estimate, "{}", estimate_csv_header()).map_err(io_err)?;
    if let Some(c) = commands.as_mut() {
        writeln!(c, "t_s,seq,mode,lat_us,lon_us,col_us,ped_us,throttle_us").map_err(io_err)?;
    }
    let autopilot = crate::autopilot::from_settings(&s)
        .map_err(|e| ReplayError::Settings(SettingsError::Config(e.to_string())))?;
    let mut nav = NavLoop::new(s.ekf, s.measure, autopilot).with_pedal(s.pedal);
    let mut decoder = StreamDecoder::<SensorFrame>::new();
    for frame in decoder
        .feed(&bytes)
        .filter_map(Result::ok)
        .collect::<Vec<_>>()
    {
        let outcome = nav.on_frame(&frame);
        writeln!(estimate, "{}", estimate_csv_row(&nav, &outcome)).map_err(io_err)?;
        if let (Some(c), Some(cmd)) = (commands.as_mut(), outcome.command) {
            let m = cmd.mode.name();
            let [a, b, cc, d, e] = cmd.servo_us;
            writeln!(
                c,
                "{:.6},{},{m},{a},{b},{cc},{d},{e}",
                outcome.input.t_s, cmd.seq
            )
            .map_err(io_err)?;
        }
    }
    estimate.flush().map_err(io_err)?;
    if let Some(c) = commands.as_mut() {
        c.flush().map_err(io_err)?;
    }
    Ok(ReplaySummary {
        link: decoder.stats(),
        frames: nav.stats().frames,
        measure: nav.measure().stats(),
    })
}
