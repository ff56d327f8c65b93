//! `heli-sim`: software-in-the-loop flight through both halves of the navigation system.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use heli_sim::compare::{compare, CompareOptions};
use heli_sim::flight::{fly, FlightOptions, FlightResult, MagCalibrationFrom};
use heli_sim::replay::{replay_capture, ReplayOptions, SensorLineBauds};
use heli_sim::scenario::Scenario;
use nav_daemon::settings::ModelArg as Model;

#[derive(Parser)]
#[command(
    version,
    about = "Software-in-the-loop simulator of the autonomous helicopter"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Fly a scenario in closed loop: truth → vendor byte streams → firmware on the virtual MCU →
    /// link → the daemon's loop → commands → servos → truth.
    Fly {
        /// hover, forward, gps-degraded, gyro-failure, baro-failure, takeoff-landing.
        #[arg(long)]
        scenario: String,
        /// Simulated seconds (default: the scenario's).
        #[arg(long)]
        duration: Option<f64>,
        /// Seed of everything random.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Link baud rate.
        #[arg(long, default_value_t = 230_400)]
        baud: u32,
        /// The estimator's process model.
        #[arg(long, value_enum, default_value_t = Model::Helicopter)]
        model: Model,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// The daemon's airframe file (default: the shipped config/paper-heli.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Also run PX4's EKF2 on the same decoded measurements: peer_px4.csv, a third column in
        /// the table and `peer_px4` in report.json (needs a build with `--features px4`).
        #[arg(long)]
        peer_px4: bool,
        /// Fly in the paper's world (Paris, facing north, the magnetic model's field exactly)
        /// instead of the one the seed draws (site, date, field anomaly, heading on the skids).
        #[arg(long)]
        paper_world: bool,
        /// The heading on the skids, degrees from true north (default: the world's).
        #[arg(long)]
        heading_deg: Option<f64>,
        /// Fly this configuration file's [airframe] (its nominal parameters and conventions; the
        /// truth perturbs them as usual) instead of the one the seed draws from the family.
        #[arg(long)]
        airframe: Option<PathBuf>,
        /// Lose every frame on its way to the daemon from this simulated time on, s (a link
        /// outage or a stalled daemon; with --gap-s). The hover then flies with a safety pilot
        /// who, from the gap on, holds the helicopter where he caught it while the MCU is in
        /// failsafe.
        #[arg(long, requires = "gap_s")]
        gap_at_s: Option<f64>,
        /// The gap's length, s (with --gap-at-s).
        #[arg(long, requires = "gap_at_s")]
        gap_s: Option<f64>,
        /// MAVLink 2 from the daemon's loop to a ground station (udpout:HOST:PORT or
        /// udpin:HOST:PORT); the flight then runs in real time.
        #[arg(long, value_parser = heli_config::Endpoint::parse)]
        mavlink: Option<heli_config::Endpoint>,
        /// Where the daemon's [magnetometer] calibration comes from: the simulated installation's
        /// (the calibration its user flew; the default without --config) or the --config file's
        /// own (the default with it; the installation's if the file has no [magnetometer]).
        #[arg(long, value_enum)]
        mag_calibration: Option<MagFrom>,
    },
    /// Fly every scenario with both process models (and PX4 EKF2 beside them with --peer-px4) and
    /// write one markdown table per scenario to OUT/compare.md (the tables of docs/simulation.md).
    Compare {
        /// Output directory (each flight in OUT/<scenario>/<model>/).
        #[arg(long)]
        out: PathBuf,
        /// Seed of every flight.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Fly several seeds (A..B inclusive, or A,B,C) and write the family tables: each metric's
        /// mean and worst seed over their worlds and airframes.
        #[arg(long)]
        seeds: Option<String>,
        /// Link baud rate.
        #[arg(long, default_value_t = 230_400)]
        baud: u32,
        /// Fly each scenario's default duration times this.
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// Only these scenarios (comma-separated; default: all).
        #[arg(long, value_delimiter = ',')]
        scenarios: Vec<String>,
        /// Add PX4 EKF2's column (needs a build with `--features px4`).
        #[arg(long)]
        peer_px4: bool,
    },
    /// Run a pin capture through both halves, open loop; with --truth, score it as a flight.
    Replay {
        /// The capture (sensor sources 0-6, the lines' speeds from its line settings, source 7).
        capture: PathBuf,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// The daemon's airframe file (default: the shipped config/paper-heli.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Override the configured process model.
        #[arg(long, value_enum)]
        model: Option<Model>,
        /// Link baud rate (default: the capture's, else 230400).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
        baud: Option<u32>,
        /// The IMU line's speed (over the capture's line settings; default 38400).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
        imu_baud: Option<u32>,
        /// The GPS line's speed (over the capture's line settings; default 9600).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
        gps_baud: Option<u32>,
        /// The magnetometer line's speed (over the capture's line settings; default 19200).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
        mag_baud: Option<u32>,
        /// The firmware start-up's IMU speed, when it is not the line's (a misconfigured firmware).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
        firmware_imu_baud: Option<u32>,
        /// The firmware start-up's GPS speed, when it is not the line's (a misconfigured firmware).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
        firmware_gps_baud: Option<u32>,
        /// A reference trajectory (the simulator's truth.csv columns, capture time; see
        /// docs/capture-format.md): write truth/gps/baro CSV, report.json and the plots.
        #[arg(long)]
        truth: Option<PathBuf>,
        /// Also run PX4's EKF2 on the same decoded measurements (needs `--features px4`).
        #[arg(long)]
        peer_px4: bool,
    },
    /// Many flights on every core (or one shard of them, for a job array), merged into one report
    /// per scenario: mean, 95 % confidence interval and worst seed of each metric, as markdown,
    /// CSV, JSON and SVG box plots (docs/simulation.md, "Campaigns").
    Campaign(heli_sim::campaign::cli::CampaignArgs),
}

fn progress_bar(now_s: f64, total_s: f64) {
    let width = 40;
    let done = ((now_s / total_s).clamp(0.0, 1.0) * width as f64) as usize;
    eprint!(
        "\r[{}{}] {:6.1} / {:.0} s",
        "#".repeat(done),
        ".".repeat(width - done),
        now_s,
        total_s
    );
    let _ = std::io::stderr().flush();
}

/// `A..B` (inclusive) or `A,B,C` as a list of seeds.
fn parse_seeds(text: &str) -> Result<Vec<u64>, String> {
    let bad = || format!("expected A..B (inclusive) or a comma-separated list, found {text:?}");
    let seeds: Vec<u64> = match text.split_once("..") {
        Some((a, b)) => {
            let (a, b): (u64, u64) = (
                a.trim().parse().map_err(|_| bad())?,
                b.trim().parse().map_err(|_| bad())?,
            );
            if a > b || b - a >= 10_000 {
                return Err(bad());
            }
            (a..=b).collect()
        }
        None => text
            .split(',')
            .map(|s| s.trim().parse().map_err(|_| bad()))
            .collect::<Result<_, _>>()?,
    };
    if seeds.is_empty() {
        return Err(bad());
    }
    Ok(seeds)
}

/// `fly --mag-calibration`: [`MagCalibrationFrom`].
#[derive(Clone, Copy, clap::ValueEnum)]
enum MagFrom {
    Installation,
    Config,
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Fly {
            scenario,
            duration,
            seed,
            baud,
            model,
            out,
            config,
            peer_px4,
            paper_world,
            heading_deg,
            airframe,
            gap_at_s,
            gap_s,
            mavlink,
            mag_calibration,
        } => {
            let gap = match (gap_at_s, gap_s) {
                (Some(at_s), Some(duration_s)) => {
                    if !(at_s.is_finite()
                        && at_s >= 0.0
                        && duration_s.is_finite()
                        && duration_s > 0.0)
                    {
                        eprintln!(
                            "heli-sim: --gap-at-s must be a time ≥ 0 s and --gap-s a length > 0 s, not {at_s} and {duration_s}"
                        );
                        return ExitCode::FAILURE;
                    }
                    Some(heli_sim::flight::FrameGap { at_s, duration_s })
                }
                _ => None,
            };
            let airframe = match airframe {
                None => None,
                Some(path) => match heli_config::load(&path) {
                    Ok(cfg) => Some(heli_sim::Airframe::file(cfg.ekf.params)),
                    Err(e) => {
                        eprintln!("heli-sim: --airframe: {e}");
                        return ExitCode::FAILURE;
                    }
                },
            };
            let mut world = match paper_world {
                true => heli_sim::World::paper(),
                false => heli_sim::World::draw(seed),
            };
            if let Some(h) = heading_deg {
                if !h.is_finite() {
                    eprintln!("heli-sim: --heading-deg must be a number of degrees, not {h}");
                    return ExitCode::FAILURE;
                }
                world.heading_rad = h.to_radians();
            }
            let Some(scenario) = Scenario::from_name(&scenario) else {
                let names: Vec<&str> = Scenario::ALL.iter().map(|s| s.name()).collect();
                eprintln!(
                    "heli-sim: unknown scenario {scenario:?}; expected one of {}",
                    names.join(", ")
                );
                return ExitCode::FAILURE;
            };
            let duration_s = duration.unwrap_or(scenario.default_duration_s());
            let opts = FlightOptions {
                scenario,
                duration_s,
                seed,
                baud,
                model: model.into(),
                out_dir: out.clone(),
                progress_every_s: (duration_s / 200.0).max(0.5),
                peer_px4,
                world: Some(world),
                airframe,
                gap,
                mavlink,
                // A user's --config is flown as given, its own calibration included.
                mag_calibration: match (mag_calibration, &config) {
                    (Some(MagFrom::Installation), _) | (None, None) => {
                        MagCalibrationFrom::Installation
                    }
                    (Some(MagFrom::Config), _) | (None, Some(_)) => MagCalibrationFrom::Config,
                },
                config,
            };
            let result: Result<FlightResult, _> = fly(&opts, |t| progress_bar(t, duration_s));
            eprintln!();
            match result
                .map_err(|e| e.to_string())
                .and_then(|r| heli_sim::output::finish(&opts, &r).map_err(|e| e.to_string()))
            {
                Ok(table) => {
                    println!("{table}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("heli-sim: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Compare {
            out,
            seed,
            seeds,
            baud,
            scale,
            scenarios,
            peer_px4,
        } => {
            let mut chosen = Vec::new();
            for name in &scenarios {
                match Scenario::from_name(name) {
                    Some(s) => chosen.push(s),
                    None => {
                        eprintln!("heli-sim: unknown scenario {name:?}");
                        return ExitCode::FAILURE;
                    }
                }
            }
            if chosen.is_empty() {
                chosen = Scenario::ALL.to_vec();
            }
            if !(scale.is_finite() && scale > 0.0) {
                eprintln!("heli-sim: --scale must be a positive number, not {scale}");
                return ExitCode::FAILURE;
            }
            let seeds = match seeds.as_deref().map(parse_seeds) {
                None => vec![seed],
                Some(Ok(s)) => s,
                Some(Err(e)) => {
                    eprintln!("heli-sim: --seeds: {e}");
                    return ExitCode::FAILURE;
                }
            };
            let opts = CompareOptions {
                scenarios: chosen,
                seeds,
                baud,
                duration_scale: scale,
                peer_px4,
                out_dir: out,
            };
            match compare(&opts, |what| eprintln!("flying {what}")) {
                Ok(md) => {
                    println!("{md}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("heli-sim: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Replay {
            capture,
            out,
            config,
            model,
            baud,
            imu_baud,
            gps_baud,
            mag_baud,
            firmware_imu_baud,
            firmware_gps_baud,
            truth,
            peer_px4,
        } => {
            match replay_capture(&ReplayOptions {
                config,
                model: model.map(Into::into),
                link_baud: baud,
                line_bauds: SensorLineBauds {
                    imu: imu_baud,
                    gps: gps_baud,
                    mag: mag_baud,
                },
                firmware_bauds: SensorLineBauds {
                    imu: firmware_imu_baud,
                    gps: firmware_gps_baud,
                    mag: None,
                },
                peer_px4,
                truth,
                ..ReplayOptions::new(capture, out)
            }) {
                Ok(summary) => {
                    println!("{summary}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("heli-sim: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Campaign(args) => match heli_sim::campaign::cli::main(args) {
            Ok(text) => {
                println!("{text}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("heli-sim campaign: {e}");
                ExitCode::FAILURE
            }
        },
    }
}
