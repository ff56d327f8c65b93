//! The closed loop end to end: a short autonomous hover through both halves, its report, its
//! determinism, and the replays of what it recorded.

use std::path::{Path, PathBuf};
use std::process::Command;

use heli_ekf::process::ProcessModel;
use heli_sim::flight::{fly, FlightOptions};
use heli_sim::scenario::Scenario;

fn out_dir(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("heli-sim-test-{}-{name}", std::process::id()))
}

fn hover(dir: &Path, seed: u64) -> (heli_sim::flight::FlightResult, FlightOptions) {
    let opts = FlightOptions::new(Scenario::Hover, 40.0, ProcessModel::Helicopter, seed, dir);
    let result = fly(&opts, |_| {}).expect("the flight runs");
    (result, opts)
}

#[test]
fn a_hover_flies_through_both_halves_and_is_reported() {
    let dir = out_dir("hover");
    let (result, opts) = hover(&dir, 7);
    // 40 s at 75 Hz on the IMU's clock (+30 ppm), every frame through the link intact.
    assert!(
        (2995..=3005).contains(&result.frames_sent),
        "{} frames",
        result.frames_sent
    );
    assert_eq!(result.frames_decoded, result.frames_sent);
    assert_eq!(result.crc_errors, 0);
    let table = heli_sim::output::finish(&opts, &result).expect("report");
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("report.json")).expect("report.json"),
    )
    .expect("JSON");
    for key in [
        "scenario",
        "duration_s",
        "seed",
        "process_model",
        "baud",
        "frames",
        "estimation_error",
        "gps_raw_error",
        "hover",
        "timestamp_error_us",
        "latency_ms",
    ] {
        assert!(report.get(key).is_some(), "report.json lacks {key}");
    }
    let e = &report["estimation_error"];
    let num = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    // Bounds with margin over what this seed gives (docs/simulation.md has the figures).
    assert!(num(&e["pos_h_rms_m"]) < 4.0, "{table}");
    assert!(num(&e["pos_v_rms_m"]) < 1.0, "{table}");
    assert!(
        num(&e["roll_rms_deg"]) < 2.0 && num(&e["pitch_rms_deg"]) < 2.0,
        "{table}"
    );
    assert!(num(&e["yaw_rms_deg"]) < 3.0, "{table}");
    assert!(num(&report["timestamp_error_us"]["p99"]) < 20.0, "{table}");
    assert!(num(&report["hover"]["max_h_dev_m"]) < 6.0, "{table}");
    for plot in [
        "velocity.svg",
        "position.svg",
        "rate_pitch.svg",
        "altitude.svg",
        "hover_error.svg",
    ] {
        assert!(
            dir.join(plot)
                .metadata()
                .map(|m| m.len() > 1000)
                .unwrap_or(false),
            "{plot}"
        );
    }
}

#[test]
fn the_same_seed_flies_the_same_and_the_link_replays_to_the_same_estimate() {
    let (a, b) = (out_dir("det-a"), out_dir("det-b"));
    hover(&a, 3);
    hover(&b, 3);
    for f in ["estimate.csv", "truth.csv", "link.cap", "pins.cap"] {
        let (x, y) = (
            std::fs::read(a.join(f)).expect("a"),
            std::fs::read(b.join(f)).expect("b"),
        );
        assert!(x == y, "{f} differs between two runs with the same seed");
    }
    // The daemon's own replay of the recorded link is the flight's estimate, bit for bit.
    let replayed = a.join("replayed.csv");
    let status = Command::new(env!("CARGO_BIN_EXE_heli-sim"))
        .arg("--help")
        .status()
        .expect("heli-sim runs");
    assert!(status.success());
    let summary = nav_daemon::replay::replay(&nav_daemon::replay::ReplayOptions {
        capture: a.join("link.cap"),
        config: vec![a.join(heli_sim::flight::DAEMON_CONFIG)],
        model: None,
        estimate: Some(replayed.clone()),
        commands: None,
    })
    .expect("replay");
    assert_eq!(summary.link.crc_errors, 0);
    let flight = std::fs::read_to_string(a.join("estimate.csv")).expect("estimate");
    let replay = std::fs::read_to_string(&replayed).expect("replayed");
    assert_eq!(flight.lines().count(), replay.lines().count());
    assert!(
        flight == replay,
        "nav-daemon replay of link.cap differs from the flight's estimate"
    );
    // The pins replay through both halves again, open loop.
    let pins = heli_sim::replay::replay_capture(&heli_sim::replay::ReplayOptions::new(
        a.join("pins.cap"),
        a.join("pins-replay"),
    ))
    .expect("pin replay");
    assert_eq!(pins.crc_errors, 0);
    assert!(pins.frames_decoded >= 2990, "{pins}");
}

/// The committed change indication (as PX4's EKF2 keeps one): the 40 s hover's estimate (seed 1),
/// one row a second, through the whole chain — the simulator, the firmware core, the link, the
/// decoder, the filter and the controller. Any numeric change anywhere in that chain shows in this
/// file's diff. After a deliberate change, regenerate it:
/// `HELI_UPDATE_CHANGE_INDICATION=1 cargo test -p heli-sim --test flight change_indication`.
const CHANGE_INDICATION: &str = "tests/data/hover-40s-seed1-estimate.csv";

#[test]
fn the_hover_estimate_matches_the_committed_change_indication() {
    let dir = out_dir("change-indication");
    let (result, _) = hover(&dir, 1);
    assert_eq!(result.crc_errors, 0);
    let estimate = std::fs::read_to_string(dir.join("estimate.csv")).expect("estimate.csv");
    // The header and every 75th frame (1 Hz).
    let sampled: String = estimate
        .lines()
        .enumerate()
        .filter(|(k, _)| *k == 0 || (k - 1) % 75 == 0)
        .map(|(_, line)| format!("{line}\n"))
        .collect();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(CHANGE_INDICATION);
    if std::env::var_os("HELI_UPDATE_CHANGE_INDICATION").is_some() {
        std::fs::write(&path, &sampled).expect("write the change indication");
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    if committed != sampled {
        let new = dir.join("estimate-1hz.csv");
        std::fs::write(&new, &sampled).expect("write the new estimate");
        let first = committed
            .lines()
            .zip(sampled.lines())
            .position(|(a, b)| a != b)
            .map_or(
                committed.lines().count().min(sampled.lines().count()),
                |k| k,
            );
        panic!(
            "the hover's estimate differs from {CHANGE_INDICATION} from line {} on (new: {}). \
             If the change is intended, regenerate it: HELI_UPDATE_CHANGE_INDICATION=1 cargo test \
             -p heli-sim --test flight change_indication",
            first + 1,
            new.display()
        );
    }
}
