//! `nav-daemon run`: the loop on the live serial link.
//!
//! Reads whatever the port has (50 ms timeout), decodes frames with the protocol's stream decoder,
//! runs the loop on each, and answers the newest at once with its command frame. After a backlog
//! (the daemon stalled: SIGSTOP, swap, a blocked disk, and the port holds many frames) every frame
//! still goes through the loop, but only the newest one gets an answer, and only if no whole frame
//! more is waiting in the port by the time the answer is ready: an answer to an older frame could
//! only be refused by the MCU as stale (docs/protocol.md, "Freshness"). The answers not sent are
//! counted (`answers dropped` in the health line and the summary). Both directions are
//! recorded, with host times, into a capture file that `nav-daemon replay` reads. Once a second it
//! logs its health: frames per second, CRC errors and dropped bytes, gated measurements, loop time.
//! A dead link (silence, a device that vanished) never ends the run: the daemon says so, reopens the
//! port with back-off, and carries on; only `--duration-s` or SIGINT/SIGTERM stops it, and both end
//! the same way: the summary logged, the recording and the estimate flushed whole.
//!
//! `--record` never overwrites: a path that exists already (the previous run's recording, a
//! restarted unit's) gets a new file beside it, the UTC start time in its name.

use std::fmt;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use heli_capture::{CaptureWriter, LineSettings, Source};
use heli_protocol::{LinkDecoder, LinkEvent, SensorFrame, SENSOR_FRAME_LEN, UPLINK_SYNC};

use crate::measure::MeasureStats;
use crate::navloop::{estimate_csv_header, estimate_csv_row, NavLoop};
use crate::settings::{self, SettingsError};

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Serial device.
    pub port: String,
    /// Baud rate.
    pub baud: u32,
    /// Airframe configuration files, each over the ones before it (none: the shipped file).
    pub config: Vec<PathBuf>,
    /// Capture file recording both directions.
    pub record: Option<PathBuf>,
    /// Estimate CSV.
    pub estimate: Option<PathBuf>,
    /// Stop after this long.
    pub duration_s: Option<f64>,
    /// MAVLink 2 to a ground station at this endpoint (over `[telemetry]`; `None` and
    /// `telemetry.enable = false`: no ground link).
    pub mavlink: Option<heli_config::Endpoint>,
    /// Where a ground station's MAV_CMD_PREFLIGHT_STORAGE writes the parameters (none: refused).
    pub mavlink_save: Option<PathBuf>,
}

/// Why the daemon could not run.
#[derive(Debug)]
pub enum RunError {
    /// The configuration is wrong.
    Settings(SettingsError),
    /// An output file could not be written.
    Io(PathBuf, io::Error),
}

impl fmt::Display for RunError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Settings(e) => write!(f, "{e}"),
            Self::Io(p, e) => write!(f, "{}: {e}", p.display()),
        }
    }
}

impl std::error::Error for RunError {}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunSummary {
    /// Frames decoded.
    pub frames: u64,
    /// Command frames written.
    pub commands: u64,
    /// Frames the loop ran on but not answered, because a newer frame was already waiting (a
    /// backlog after a stall).
    pub answers_dropped: u64,
    /// Link CRC errors.
    pub crc_errors: u32,
    /// Link bytes the decoder discarded (garbage, cut frames).
    pub bytes_dropped: u32,
    /// Times the port was (re)opened.
    pub opens: u32,
    /// What the measurement layer refused (barometer out of range or stuck, frames without IMU).
    pub measure: MeasureStats,
    /// The filter's re-initialisations (after a frame gap, after a long unhealthy spell).
    pub reinits: heli_ekf::recovery::ReinitStats,
}

impl fmt::Display for RunSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} frames, {} commands, {} CRC errors, {} bytes dropped, port opened {} times, {} answers dropped (backlog); estimate re-initialised {} times ({} frame gaps, {} after a gap, {} after an unhealthy spell); {}",
            self.frames,
            self.commands,
            self.crc_errors,
            self.bytes_dropped,
            self.opens,
            self.answers_dropped,
            self.reinits.total(),
            self.reinits.frame_gaps,
            self.reinits.after_gap,
            self.reinits.after_unhealthy,
            self.measure
        )
    }
}

fn open(port: &str, baud: u32) -> serialport::Result<Box<dyn serialport::SerialPort>> {
    serialport::new(port, baud)
        .timeout(Duration::from_millis(50))
        .open()
}

/// Runs until `duration_s` (or forever).
pub fn run(opts: &RunOptions) -> Result<RunSummary, RunError> {
    let s = settings::load_layers(&opts.config, None).map_err(RunError::Settings)?;
    let create = |p: &PathBuf| {
        File::create(p)
            .map(BufWriter::new)
            .map_err(|e| RunError::Io(p.clone(), e))
    };
    let (record_path, record_file) = match opts.record.as_ref().map(new_recording).transpose()? {
        Some((p, f)) => (Some(p), Some(f)),
        None => (None, None),
    };
    let mut recorder = match (&record_path, record_file) {
        (Some(p), Some(file)) => {
            if Some(p) != opts.record.as_ref() {
                log::warn!(
                    "{} exists: recording to {} instead",
                    opts.record
                        .as_ref()
                        .map_or(String::new(), |r| r.display().to_string()),
                    p.display()
                );
            }
            let mut w =
                CaptureWriter::new(BufWriter::new(file)).map_err(|e| RunError::Io(p.clone(), e))?;
            // The link's speed, both directions, so a replay knows it (capture source 7).
            for line in [Source::LinkToBoard, Source::LinkToMcu] {
                w.write_line_settings(0, &LineSettings::uart_8n1(line, opts.baud))
                    .map_err(|e| RunError::Io(p.clone(), e))?;
            }
            Some(w)
        }
        _ => None,
    };
    let mut estimate = opts.estimate.as_ref().map(create).transpose()?;
    if let (Some(out), Some(p)) = (estimate.as_mut(), opts.estimate.as_ref()) {
        writeln!(out, "{}", estimate_csv_header()).map_err(|e| RunError::Io(p.clone(), e))?;
    }
    let autopilot = crate::autopilot::from_settings(&s)
        .map_err(|e| RunError::Settings(SettingsError::Config(e.to_string())))?;
    if s.ekf.mag_reference == heli_ekf::filter::MagReference::Learn {
        log::warn!(
            "estimator.mag_reference_ut = \"learn\": the heading at power-up is \
             taken as north; the autopilot will fly on that heading, not the true one"
        );
    }
    let mut ground = crate::telemetry::open_for_run(
        &opts.config,
        opts.mavlink.as_ref(),
        opts.mavlink_save.as_deref(),
    )
    .map_err(|e| RunError::Settings(SettingsError::Config(e)))?;
    let mut nav = NavLoop::new(s.ekf, s.measure, autopilot).with_pedal(s.pedal);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        if let Err(e) = signal_hook::flag::register(signal, std::sync::Arc::clone(&stop)) {
            log::warn!("cannot handle signal {signal}: {e}");
        }
    }
    // Sensor frames and, beside them, the radio's UPLINK frames (docs/protocol.md).
    let mut decoder = LinkDecoder::<SensorFrame>::new(UPLINK_SYNC);
    let mut summary = RunSummary::default();
    let start = Instant::now();
    let deadline = opts
        .duration_s
        .map(|d| start + Duration::from_secs_f64(d.max(0.0)));
    let mut port: Option<Box<dyn serialport::SerialPort>> = None;
    let mut backoff = Duration::from_millis(100);
    let mut buf = [0u8; 4096];
    let (mut window_frames, mut window_start) = (0u64, Instant::now());
    let (mut loop_max_us, mut loop_sum_us) = (0u128, 0u128);
    let mut last_frame = Instant::now();
    let mut silent_reported = false;
    while deadline.is_none_or(|d| Instant::now() < d) {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            log::info!("stopped by a signal");
            break;
        }
        let Some(p) = port.as_mut() else {
            match open(&opts.port, opts.baud) {
                Ok(p) => {
                    summary.opens += 1;
                    log::info!("{} open at {} baud", opts.port, opts.baud);
                    port = Some(p);
                    backoff = Duration::from_millis(100);
                }
                Err(e) => {
                    log::warn!(
                        "cannot open {}: {e}; retrying in {} ms",
                        opts.port,
                        backoff.as_millis()
                    );
                    std::thread::sleep(backoff);
                    backoff = (backoff * 2).min(Duration::from_secs(2));
                }
            }
            continue;
        };
        let n = match p.read(&mut buf) {
            Ok(0) => 0,
            Ok(n) => n,
            Err(e)
                if e.kind() == io::ErrorKind::TimedOut
                    || e.kind() == io::ErrorKind::Interrupted =>
            {
                0
            }
            Err(e) => {
                log::warn!("{}: {e}; reopening", opts.port);
                port = None;
                std::thread::sleep(Duration::from_millis(100));
                continue;
            }
        };
        let now_ns = start.elapsed().as_nanos() as u64;
        let chunk = buf.get(..n).unwrap_or(&[]);
        if let Some(r) = recorder.as_mut() {
            let _ = r.write(now_ns, Source::LinkToBoard, chunk);
        }
        let mut frames: Vec<SensorFrame> = Vec::new();
        let mut uplink: Vec<u8> = Vec::new();
        decoder.feed(chunk, |event| match event {
            LinkEvent::Frame(f) => frames.push(f),
            LinkEvent::Radio(r) => {
                let mut bytes = [0u8; heli_protocol::RADIO_PAYLOAD_MAX];
                if let Ok(n) = r.unstuff(&mut bytes) {
                    uplink.extend_from_slice(bytes.get(..n).unwrap_or(&[]));
                }
            }
            LinkEvent::FrameError(_) | LinkEvent::RadioError(_) => {}
        });
        if let Some(g) = ground.as_mut() {
            g.on_uplink(&uplink);
        }
        let count = frames.len();
        for (k, frame) in frames.into_iter().enumerate() {
            let t0 = Instant::now();
            let outcome = nav.on_frame(&frame);
            if let Some(cmd) = outcome.command {
                // Asked when the answer is ready, so that the time the loop took counts too.
                let newest = k + 1 == count;
                let waiting = if newest {
                    p.bytes_to_read().map_or(0, |n| n as usize)
                } else {
                    0
                };
                if answer_now(newest, waiting, decoder.buffered()) {
                    let bytes = cmd.encode();
                    if p.write_all(&bytes).is_ok() {
                        summary.commands += 1;
                    }
                    if let Some(r) = recorder.as_mut() {
                        let _ =
                            r.write(start.elapsed().as_nanos() as u64, Source::LinkToMcu, &bytes);
                    }
                } else {
                    summary.answers_dropped += 1;
                }
            }
            let us = t0.elapsed().as_micros();
            loop_max_us = loop_max_us.max(us);
            loop_sum_us += us;
            // After the command went out: the ground link never delays it.
            if let Some(g) = ground.as_mut() {
                g.on_frame(
                    &mut nav,
                    &frame,
                    &outcome,
                    u64::from(decoder.stats().crc_errors),
                );
                // The radio's share of the stream, after the command (never before it).
                let down = g.downlink_frames();
                if !down.is_empty() && p.write_all(&down).is_ok() {
                    if let Some(r) = recorder.as_mut() {
                        let _ =
                            r.write(start.elapsed().as_nanos() as u64, Source::LinkToMcu, &down);
                    }
                }
            }
            if let (Some(out), Some(path)) = (estimate.as_mut(), opts.estimate.as_ref()) {
                writeln!(out, "{}", estimate_csv_row(&nav, &outcome))
                    .map_err(|e| RunError::Io(path.clone(), e))?;
            }
            summary.frames += 1;
            window_frames += 1;
            last_frame = Instant::now();
            silent_reported = false;
        }
        if last_frame.elapsed() > Duration::from_secs(1) && !silent_reported {
            log::warn!("no frame for 1 s: link silent");
            silent_reported = true;
        }
        let window = window_start.elapsed();
        if window >= Duration::from_secs(1) {
            let stats = decoder.stats();
            let gated: u64 = nav.filter().stats().iter().map(|s| s.gated).sum();
            let measured = nav.measure().stats();
            let mean = if window_frames > 0 {
                loop_sum_us / u128::from(window_frames)
            } else {
                0
            };
            log::info!(
                "{:.1} frames/s, CRC errors {}, bytes dropped {}, answers dropped {}, gated {}, barometer out of range {} stuck {} (raw words), {} excluded by the filter{}, loop {} µs mean {} µs max, heading {}, healthy {}, reinits {}",
                window_frames as f64 / window.as_secs_f64(),
                stats.crc_errors,
                stats.bytes_dropped,
                summary.answers_dropped,
                gated,
                measured.baro_rejected,
                measured.baro_stuck,
                nav.filter().baro_stuck_stats().excluded,
                if nav.filter().baro_stuck() { " (stuck now)" } else { "" },
                mean,
                loop_max_us,
                heading_text(nav.filter().heading_status()),
                nav.filter().healthy(),
                nav.filter().reinit_stats().total()
            );
            if let Some(r) = recorder.as_mut() {
                let _ = r.flush();
            }
            if let Some(out) = estimate.as_mut() {
                let _ = out.flush();
            }
            window_start = Instant::now();
            window_frames = 0;
            loop_max_us = 0;
            loop_sum_us = 0;
        }
    }
    summary.crc_errors = decoder.stats().crc_errors;
    summary.bytes_dropped = decoder.stats().bytes_dropped;
    summary.measure = nav.measure().stats();
    summary.reinits = *nav.filter().reinit_stats();
    if let Some(g) = ground.as_ref() {
        log::info!("ground link: {}", g.stats());
    }
    if let Some(r) = recorder {
        if let (Ok(mut w), Some(p)) = (r.finish(), record_path.as_ref()) {
            w.flush().map_err(|e| RunError::Io(p.clone(), e))?;
        }
    }
    if let Some(mut out) = estimate {
        let _ = out.flush();
    }
    Ok(summary)
}

/// Whether the loop's answer to a frame goes out: only to the newest frame decoded (`newest`), and
/// only if the port does not hold a whole frame more already (`waiting` bytes unread, `buffered` in
/// the decoder's partial candidate): that newer frame's answer will follow, and this one would reach
/// the MCU older than the newest frame it sent.
fn answer_now(newest: bool, waiting: usize, buffered: usize) -> bool {
    newest && waiting.saturating_add(buffered) < SENSOR_FRAME_LEN
}

/// The heading's state for the health line: aligned (and on what), or what it waits for.
fn heading_text(h: &heli_ekf::filter::HeadingStatus) -> String {
    match (h.aligned_by_rad, h.site_field, h.last_wmm_error) {
        (Some(_), Some(f), _) if f.date_clamped => format!(
            "aligned (declination {:.1}°, WMM at the nearest date it covers)",
            f.declination_rad().to_degrees()
        ),
        (Some(_), Some(f), _) => {
            format!(
                "aligned (declination {:.1}°)",
                f.declination_rad().to_degrees()
            )
        }
        (Some(_), None, _) => "aligned".to_owned(),
        (None, Some(_), _) => "unknown (averaging the magnetometer)".to_owned(),
        (None, None, Some(e)) => format!("unknown (no site field: {e})"),
        (None, None, None) => "unknown (waiting for a GPS fix with a date)".to_owned(),
    }
}

/// Opens a new recording at `path`, or beside it with the UTC time in its name when `path`
/// exists (never truncating a recording); returns the path used and the file.
fn new_recording(path: &PathBuf) -> Result<(PathBuf, File), RunError> {
    let open = |p: &PathBuf| File::options().write(true).create_new(true).open(p);
    match open(path) {
        Ok(f) => return Ok((path.clone(), f)),
        Err(e) if e.kind() != io::ErrorKind::AlreadyExists => {
            return Err(RunError::Io(path.clone(), e))
        }
        Err(_) => {}
    }
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let stem = path
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let ext = path
        .extension()
        .map_or_else(String::new, |e| format!(".{}", e.to_string_lossy()));
    for n in 0..1000u32 {
        let suffix = if n == 0 {
            String::new()
        } else {
            format!("-{n}")
        };
        let candidate = path.with_file_name(format!("{stem}-{}{suffix}{ext}", utc_stamp(secs)));
        match open(&candidate) {
            Ok(f) => return Ok((candidate, f)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(RunError::Io(candidate, e)),
        }
    }
    Err(RunError::Io(
        path.clone(),
        io::Error::new(
            io::ErrorKind::AlreadyExists,
            "no free name for a new recording",
        ),
    ))
}

/// `YYYYmmddTHHMMSSZ` for seconds since 1970 (civil from days, Howard Hinnant's algorithm).
fn utc_stamp(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_newest_frame_of_a_backlog_is_answered() {
        // One frame read, nothing (or the start of the next frame) waiting: answered.
        assert!(answer_now(true, 0, 0));
        assert!(answer_now(true, 60, 55));
        // Not the newest frame of the read, or a whole frame more waiting: not answered.
        assert!(!answer_now(false, 0, 0));
        assert!(!answer_now(true, 116, 0));
        assert!(!answer_now(true, 60, 56));
        assert!(!answer_now(true, usize::MAX, 1));
    }

    #[test]
    fn the_stamp_is_utc_civil_time() {
        assert_eq!(utc_stamp(0), "19700101T000000Z");
        assert_eq!(utc_stamp(951_782_400), "20000229T000000Z");
        assert_eq!(utc_stamp(1_797_584_620), "20261218T090340Z");
    }

    #[test]
    fn an_existing_recording_is_never_truncated() {
        let dir = std::env::temp_dir().join(format!("nav-daemon-rec-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let path = dir.join("link.cap");
        std::fs::write(&path, b"the previous run").expect("write");
        let (first, _) = new_recording(&path).expect("a new file");
        let (second, _) = new_recording(&path).expect("another");
        assert_eq!(std::fs::read(&path).expect("read"), b"the previous run");
        assert!(
            first != path && second != path && first != second,
            "{first:?} {second:?}"
        );
        assert!(first.to_string_lossy().ends_with(".cap"), "{first:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
