//! `nav-daemon`: the navigation board's daemon.

use std::fs::File;
use std::io::{self, BufReader, BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use nav_daemon::decode::{decode_stream, Format};
use nav_daemon::replay::{replay, ReplayOptions};
use nav_daemon::run::{run, RunOptions};
use nav_daemon::settings::ModelArg as Model;

#[derive(Parser)]
#[command(version, about = "Navigation daemon of the autonomous helicopter")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Decode a recorded MCU → board byte stream and print every frame's fields in SI units.
    Decode {
        /// The raw link bytes (as recorded from the serial port).
        capture: PathBuf,
        /// Output format.
        #[arg(long, value_enum, default_value_t = Format::Text)]
        format: Format,
    },
    /// Run the estimation loop over a recorded stream: a capture file (its MCU → board records) or
    /// raw MCU → board bytes. Deterministic: the same input gives bit-identical output.
    Replay {
        /// The recording.
        capture: PathBuf,
        /// Airframe configuration (repeat to layer files, each over the ones before it: a
        /// `nav-daemon identify` patch over the base).
        #[arg(long)]
        config: Vec<PathBuf>,
        /// Override the configured process model.
        #[arg(long, value_enum)]
        model: Option<Model>,
        /// Estimate CSV (default: stdout).
        #[arg(long)]
        estimate: Option<PathBuf>,
        /// The command frames the daemon would have sent, CSV.
        #[arg(long)]
        commands: Option<PathBuf>,
    },
    /// Identify the airframe's model parameters from pilot-flown recordings (docs/identification.md):
    /// DIR/patch.toml (the identified keys, each with its 95 % interval; load it with
    /// `--config BASE.toml --config DIR/patch.toml`) and DIR/report.md (every refusal and why).
    Identify {
        /// Link recordings (`nav-daemon run --record`, or `link.cap` of `heli-sim fly`).
        #[arg(required = true)]
        captures: Vec<PathBuf>,
        /// The base configuration (repeat to layer files; default: the shipped one).
        #[arg(long)]
        config: Vec<PathBuf>,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Copy every record of a damaged capture (cut by a crash, one record header damaged) before
    /// its first damage into a new capture that replays.
    Salvage {
        /// The damaged capture.
        capture: PathBuf,
        /// The new capture (must not exist).
        #[arg(long)]
        out: PathBuf,
    },
    /// Run on the serial link to the MCU: estimate, control, answer each frame with a command (after a
    /// stall, only the newest of the backlog).
    Run {
        /// Serial device (e.g. /dev/ttyS1, or a pty).
        #[arg(long)]
        port: String,
        /// Baud rate (the MCU's link rate; one the configuration accepts).
        #[arg(long, default_value_t = 230_400, value_parser = link_baud)]
        baud: u32,
        /// Airframe configuration (repeat to layer files, each over the ones before it: a
        /// `nav-daemon identify` patch over the base).
        #[arg(long)]
        config: Vec<PathBuf>,
        /// Record both directions of the link to this capture file.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Estimate CSV.
        #[arg(long)]
        estimate: Option<PathBuf>,
        /// Stop after this many seconds, more than 0 and at most 10^7 (default: run until stopped
        /// by a signal).
        #[arg(long, value_parser = duration_s)]
        duration_s: Option<f64>,
        /// Run under SCHED_FIFO at this priority (1-99; needs CAP_SYS_NICE).
        #[arg(long)]
        realtime: Option<i32>,
        /// Lock all memory pages (needs CAP_IPC_LOCK).
        #[arg(long)]
        mlock: bool,
        /// MAVLink 2 to a ground station: udpout:HOST:PORT (QGroundControl listens on
        /// udpout:127.0.0.1:14550) or udpin:HOST:PORT (docs/ground-station.md).
        #[arg(long, value_parser = heli_config::Endpoint::parse)]
        mavlink: Option<heli_config::Endpoint>,
        /// Where a ground station's "write parameters" (MAV_CMD_PREFLIGHT_STORAGE) saves the
        /// configuration as it left it, one TOML file for --config (default: refused).
        #[arg(long)]
        mavlink_save: Option<PathBuf>,
    },
}

/// `nav-daemon salvage`.
fn salvage(capture: &std::path::Path, out: &std::path::Path) -> Result<(), String> {
    let input =
        File::open(capture).map_err(|e| format!("cannot open {}: {e}", capture.display()))?;
    let output = File::options()
        .write(true)
        .create_new(true)
        .open(out)
        .map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    match heli_capture::salvage(BufReader::new(input), BufWriter::new(output)) {
        Ok(s) => {
            log::info!("{}: {s}; wrote {}", capture.display(), out.display());
            Ok(())
        }
        Err(e) => {
            let _ = std::fs::remove_file(out);
            Err(format!("{}: {e}", capture.display()))
        }
    }
}

/// `--baud`: one of the rates the configuration's `serial.baud` accepts.
fn link_baud(text: &str) -> Result<u32, String> {
    let known = heli_config::KNOWN_BAUDS;
    match text.parse::<u32>() {
        Ok(b) if known.contains(&b) => Ok(b),
        _ => Err(format!(
            "expected one of {}",
            known.map(|b| b.to_string()).join(", ")
        )),
    }
}

/// `--duration-s`: a number of seconds, > 0 and ≤ 10^7 (115 days: beyond it, run without one).
fn duration_s(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(d) if d > 0.0 && d <= 1e7 => Ok(d),
        _ => Err("expected a number of seconds, more than 0 and at most 10000000".to_owned()),
    }
}

fn main() -> ExitCode {
    nav_daemon::logging::init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Decode { capture, format } => match File::open(&capture) {
            Err(e) => Err(format!("cannot open {}: {e}", capture.display())),
            Ok(file) => {
                let mut out = BufWriter::new(io::stdout().lock());
                match decode_stream(BufReader::new(file), &mut out, format) {
                    Ok(summary) => {
                        let _ = out.flush();
                        log::info!("{}: {summary}", capture.display());
                        Ok(())
                    }
                    Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Ok(()),
                    Err(e) => Err(format!("{}: {e}", capture.display())),
                }
            }
        },
        Command::Replay {
            capture,
            config,
            model,
            estimate,
            commands,
        } => replay(&ReplayOptions {
            capture,
            config,
            model: model.map(Into::into),
            estimate,
            commands,
        })
        .map(|summary| log::info!("{summary}"))
        .map_err(|e| e.to_string()),
        Command::Salvage { capture, out } => salvage(&capture, &out),
        Command::Identify {
            captures,
            config,
            out,
        } => nav_daemon::identify::run(&captures, &config, &out).map(|id| {
            let verdict = match &id.vertical {
                Ok(v) => format!(
                    "Z_col {:.5} (m/s²)/µs, Col_s {:.1} µs{}",
                    v.z_col.value,
                    v.col_s.value,
                    match &v.ground_effect {
                        Ok((c, z)) => format!(", Col_GE {:.1} µs, Z_GE {:.2} m", c.value, z.value),
                        Err(r) => format!("; {r}"),
                    }
                ),
                Err(r) => r.to_string(),
            };
            log::info!("{verdict}; wrote {}", out.join("patch.toml").display());
        }),
        Command::Run {
            port,
            baud,
            config,
            record,
            estimate,
            duration_s,
            realtime,
            mlock,
            mavlink,
            mavlink_save,
        } => {
            if let Some(priority) = realtime {
                match nav_daemon::realtime::set_fifo_priority(priority) {
                    Ok(()) => log::info!("SCHED_FIFO priority {priority}"),
                    Err(e) => log::warn!("--realtime: {e} (running without)"),
                }
            }
            if mlock {
                match nav_daemon::realtime::lock_memory() {
                    Ok(()) => log::info!("memory locked"),
                    Err(e) => log::warn!("--mlock: {e} (running without)"),
                }
            }
            run(&RunOptions {
                port,
                baud,
                config,
                record,
                estimate,
                duration_s,
                mavlink,
                mavlink_save,
            })
            .map(|summary| log::info!("{summary}"))
            .map_err(|e| e.to_string())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            log::error!("{message}");
            ExitCode::FAILURE
        }
    }
}
