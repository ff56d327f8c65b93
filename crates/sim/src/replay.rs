//! `heli-sim replay`: a pin capture (recorded on the helicopter, made by the simulator or by an
//! independent tool) through both halves, open loop: its sensor byte streams into the firmware core on
//! the virtual MCU, the frames into the daemon's loop. Writes the estimate and both link streams.

use std::fmt;
use std::fs::File;
use std::io::{self, BufReader, BufWriter, Write};
use std::path::PathBuf;

use heli_capture::{CaptureError, CaptureReader, CaptureWriter, Source};
use heli_ekf::process::ProcessModel;
use heli_protocol::{SensorFrame, StreamDecoder};
use heli_vmcu::{HarnessConfig, SensorPort, VirtualMcu};
use nav_daemon::navloop::{estimate_csv_header, estimate_csv_row, NavLoop};

/// What to replay.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// The pin capture.
    pub capture: PathBuf,
    /// Output directory.
    pub out_dir: PathBuf,
    /// The estimator's process model.
    pub model: ProcessModel,
}

/// Why a replay failed.
#[derive(Debug)]
pub enum ReplayError {
    /// A file.
    Io(PathBuf, io::Error),
    /// The capture is malformed.
    Capture(PathBuf, CaptureError),
    /// The daemon could not be set up.
    Setup(String),
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io(p, e) => write!(f, "{}: {e}", p.display()),
            Self::Capture(p, e) => write!(f, "{}: {e}", p.display()),
            Self::Setup(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for ReplayError {}

/// What a replay did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReplaySummary {
    /// Capture records read.
    pub records: u64,
    /// Frames the MCU sent.
    pub frames_sent: u64,
    /// Frames the daemon decoded.
    pub frames_decoded: u64,
    /// CRC errors on the link.
    pub crc_errors: u32,
}

impl fmt::Display for ReplaySummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} capture records; frames: {} sent by the MCU, {} decoded, {} CRC errors",
            self.records, self.frames_sent, self.frames_decoded, self.crc_errors
        )
    }
}

/// Runs the replay.
pub fn replay_capture(opts: &ReplayOptions) -> Result<ReplaySummary, ReplayError> {
    let path = &opts.capture;
    let file = File::open(path).map_err(|e| ReplayError::Io(path.clone(), e))?;
    let reader = CaptureReader::new(BufReader::new(file))
        .map_err(|e| ReplayError::Capture(path.clone(), e))?;
    let settings = nav_daemon::settings::load(None, Some(opts.model))
        .map_err(|e| ReplayError::Setup(e.to_string()))?;
    let autopilot = nav_daemon::autopilot::from_settings(&settings)
        .map_err(|e| ReplayError::Setup(format!("controller: {e}")))?;
    let mut nav = NavLoop::new(settings.ekf, settings.measure, autopilot);
    std::fs::create_dir_all(&opts.out_dir).map_err(|e| ReplayError::Io(opts.out_dir.clone(), e))?;
    let est_path = opts.out_dir.join("estimate.csv");
    let link_path = opts.out_dir.join("link.cap");
    let io_est = |e| ReplayError::Io(est_path.clone(), e);
    let io_link = |e| ReplayError::Io(link_path.clone(), e);
    let mut estimate = BufWriter::new(File::create(&est_path).map_err(io_est)?);
    let mut link = CaptureWriter::new(BufWriter::new(File::create(&link_path).map_err(io_link)?))
        .map_err(io_link)?;
    writeln!(estimate, "{}", estimate_csv_header()).map_err(io_est)?;
    // Calibration words come first in a capture; the MCU reads them at power-up.
    let records: Vec<_> = reader
        .collect::<Result<_, _>>()
        .map_err(|e| ReplayError::Capture(path.clone(), e))?;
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
    let mut vm = VirtualMcu::new(HarnessConfig {
        baro_words: words.unwrap_or([0; 4]),
        ..HarnessConfig::default()
    });
    let mut decoder = StreamDecoder::<SensorFrame>::new();
    let mut summary = ReplaySummary {
        records: records.len() as u64,
        ..ReplaySummary::default()
    };
    let end_ns = records.last().map_or(0, |r| r.t_ns) + 100_000_000;
    let mut next = 0usize;
    let mut t_ns = 0u64;
    while t_ns < end_ns {
        t_ns += 1_000_000;
        while let Some(r) = records.get(next).filter(|r| r.t_ns <= t_ns) {
            match r.source {
                Source::Imu => vm.inject(SensorPort::Imu, r.t_ns, &r.bytes),
                Source::Gps => vm.inject(SensorPort::Gps, r.t_ns, &r.bytes),
                Source::Mag => vm.inject(SensorPort::Mag, r.t_ns, &r.bytes),
                Source::BaroSample => {
                    if let [a, b, c, d] = r.bytes[..] {
                        vm.inject_baro(
                            r.t_ns,
                            u16::from_le_bytes([a, b]),
                            u16::from_le_bytes([c, d]),
                        );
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
            link.write(b.t_ns, Source::LinkToBoard, &[b.byte])
                .map_err(io_link)?;
            if let Some(Ok(frame)) = decoder.push(b.byte) {
                let outcome = nav.on_frame(&frame);
                if let Some(cmd) = outcome.command {
                    let t_send = (b.t_ns + crate::flight::DAEMON_COMPUTE_NS).max(t_ns);
                    vm.send_to_mcu(t_send, &cmd.encode());
                    link.write(t_send, Source::LinkToMcu, &cmd.encode())
                        .map_err(io_link)?;
                }
                writeln!(estimate, "{}", estimate_csv_row(&nav, &outcome)).map_err(io_est)?;
            }
        }
    }
    estimate.flush().map_err(io_est)?;
    link.flush().map_err(io_link)?;
    summary.frames_sent = vm.frames_sent();
    summary.frames_decoded = u64::from(decoder.stats().frames);
    summary.crc_errors = decoder.stats().crc_errors;
    Ok(summary)
}
