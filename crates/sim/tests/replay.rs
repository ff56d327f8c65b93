//! `heli-sim replay` of a pin capture: each line at its recorded speed (the capture's line settings),
//! the command-line speeds over them, a firmware at the wrong speed seeing garbage; and a replay scored
//! against a reference trajectory giving the flight's own report.

use std::path::{Path, PathBuf};

use heli_capture::{CaptureReader, CaptureWriter, LineSettings, Record, Source};
use heli_ekf::process::ProcessModel;
use heli_sim::flight::{fly, FlightOptions};
use heli_sim::replay::{replay_capture, BaudFrom, ReplayOptions, ReplaySummary, SensorLineBauds};
use heli_sim::scenario::Scenario;

fn out_dir(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("heli-sim-replay-{}-{name}", std::process::id()))
}

/// A 30 s hover with `seed` (seed 5: the GPS at 115200, `SensorBauds::for_seed`).
fn flight(name: &str, seed: u64) -> (FlightOptions, heli_sim::flight::FlightResult) {
    let opts = FlightOptions::new(
        Scenario::Hover,
        30.0,
        ProcessModel::Helicopter,
        seed,
        out_dir(name),
    );
    let result = fly(&opts, |_| {}).expect("the flight runs");
    (opts, result)
}

fn records(path: &Path) -> Vec<Record> {
    let file = std::fs::File::open(path).expect("capture");
    CaptureReader::new(std::io::BufReader::new(file))
        .expect("header")
        .collect::<Result<_, _>>()
        .expect("records")
}

fn write(path: &Path, records: &[Record]) {
    let mut w = CaptureWriter::new(std::fs::File::create(path).expect("create")).expect("header");
    for r in records {
        w.write(r.t_ns, r.source, &r.bytes).expect("record");
    }
    w.finish().expect("flush");
}

fn replay(capture: &Path, name: &str, edit: impl FnOnce(&mut ReplayOptions)) -> ReplaySummary {
    let mut opts = ReplayOptions::new(capture, out_dir(name));
    edit(&mut opts);
    replay_capture(&opts).expect("the replay runs")
}

#[test]
fn a_capture_with_the_gps_at_115200_replays_every_nav_sol_and_not_at_the_wrong_speed() {
    let (opts, _) = flight("fly-115200", 5);
    let pins = opts.out_dir.join("pins.cap");
    let recs = records(&pins);
    // The flight's capture opens with its lines' speeds.
    let settings: Vec<LineSettings> = recs.iter().filter_map(Record::line_settings).collect();
    assert!(recs[..5]
        .iter()
        .all(|r| r.source == Source::LineSettings && r.t_ns == 0));
    assert!(settings.contains(&LineSettings::uart_8n1(Source::Gps, 115_200)));
    let sent = recs.iter().filter(|r| r.source == Source::Gps).count() as u64;
    assert!(sent > 100, "{sent} NAV-SOL");

    let right = replay(&pins, "at-115200", |_| {});
    assert_eq!(right.gps.baud, 115_200);
    assert_eq!(right.gps.baud_from, BaudFrom::Capture);
    assert_eq!(right.gps.uart_baud, 115_200);
    assert_eq!(right.nav_sols, sent);
    assert_eq!(u64::from(right.gps.messages), sent, "{right}");
    assert_eq!(right.gps.framing_errors, 0, "{right}");
    // GPS fused: every NAV-SOL but those the filter's start takes (its first fix is its origin).
    assert!(right.gps_fused() + 5 >= sent, "{right}");
    assert!(right
        .to_string()
        .contains("line GPS: 115200 baud (capture), UART 115200 baud (as the line)"));

    // The firmware left at the factory 9600 (what the replay did before): garbage.
    let wrong = replay(&pins, "fw-9600", |o| o.firmware_bauds.gps = Some(9600));
    assert_eq!(wrong.gps.uart_baud, 9600);
    assert_eq!(wrong.gps.messages, 0, "{wrong}");
    assert!(wrong.gps.framing_errors > 100, "{wrong}");
    assert_eq!(wrong.gps_fused(), 0, "{wrong}");
    assert_eq!(wrong.imu.framing_errors + wrong.mag.framing_errors, 0);

    // Without its line settings (a capture written before source 7) the GPS is taken at the default
    // 9600, which stretches its bytes ten-fold; --gps-baud says the recorded speed instead.
    let stripped: Vec<Record> = recs
        .iter()
        .filter(|r| r.source != Source::LineSettings)
        .cloned()
        .collect();
    let old = opts.out_dir.join("pins-no-line-settings.cap");
    write(&old, &stripped);
    let default = replay(&old, "old-default", |_| {});
    assert_eq!(
        (default.gps.baud, default.gps.baud_from),
        (9600, BaudFrom::Default)
    );
    let given = replay(&old, "old-given", |o| {
        o.line_bauds = SensorLineBauds {
            gps: Some(115_200),
            ..SensorLineBauds::default()
        }
    });
    assert_eq!(
        (given.gps.baud, given.gps.baud_from),
        (115_200, BaudFrom::Option("--gps-baud"))
    );
    assert_eq!(u64::from(given.gps.messages), sent);
    let estimate =
        |name: &str| std::fs::read_to_string(out_dir(name).join("estimate.csv")).expect("estimate");
    assert_eq!(
        estimate("old-given"),
        estimate("at-115200"),
        "the stated speed replays as the recorded one"
    );
}

#[test]
fn the_flights_own_truth_scores_the_replay_as_the_flight_was_scored() {
    let (opts, result) = flight("fly-truth", 5);
    heli_sim::output::finish(&opts, &result).expect("flight report");
    let json = |dir: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).expect("report"))
            .expect("JSON")
    };
    let flown = json(&opts.out_dir);
    let summary = replay(&opts.out_dir.join("pins.cap"), "scored", |o| {
        o.truth = Some(opts.out_dir.join("truth.csv"));
        // The configuration as flown (the installation's magnetometer calibration).
        o.config = Some(opts.out_dir.join(heli_sim::flight::DAEMON_CONFIG));
    });
    let (kept, left) = summary.truth_rows.expect("scored");
    assert!(kept > 2200 && left < 20, "{summary}");
    let dir = out_dir("scored");
    let replayed = json(&dir);
    let num = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    let (f, r) = (&flown["estimation_error"], &replayed["estimation_error"]);
    for (key, value) in f.as_object().expect("object") {
        let (a, b) = (num(value), num(&r[key.as_str()]));
        assert!(
            (a - b).abs() <= 0.02 * a.abs() + 0.005,
            "{key}: flight {a}, replay {b}\n{summary}"
        );
    }
    assert_eq!(replayed["lines"]["gps"]["baud"], 115_200);
    assert_eq!(replayed["reference"]["rows_scored"], kept);
    for plot in heli_report::PLOT_FILES {
        assert!(dir.join(plot).exists(), "{plot}");
    }
}

#[test]
fn bad_inputs_are_errors_that_name_the_file() {
    let (opts, _) = flight("fly-errors", 1);
    let pins = opts.out_dir.join("pins.cap");
    let run = |edit: &dyn Fn(&mut ReplayOptions)| {
        let mut o = ReplayOptions::new(&pins, out_dir("errors"));
        edit(&mut o);
        replay_capture(&o).map(|_| ()).map_err(|e| e.to_string())
    };
    let truth = out_dir("errors-truth.csv");
    std::fs::write(
        &truth,
        "t_true_s,x_m,y_m,z_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg\n0,0,0,0,0,0,0,0,0,0\n1,0,0,0,0,0,north,0,0,0\n",
    )
    .expect("write");
    assert_eq!(
        run(&|o| o.truth = Some(truth.clone())),
        Err(format!(
            "{} line 3, column vd_mps: \"north\" is not a finite number",
            truth.display()
        ))
    );
    let missing = out_dir("no-such-config.toml");
    let err = run(&|o| o.config = Some(missing.clone())).expect_err("no config");
    assert!(err.contains(&missing.display().to_string()), "{err}");
    // A capture whose GPS changes speed half way is refused, not replayed wrong.
    let mut recs = records(&pins);
    recs.push(Record {
        t_ns: recs.last().map_or(0, |r| r.t_ns),
        source: Source::LineSettings,
        bytes: LineSettings::uart_8n1(Source::Gps, 38_400)
            .encode()
            .to_vec(),
    });
    let changed = opts.out_dir.join("pins-speed-change.cap");
    write(&changed, &recs);
    let err = replay_capture(&ReplayOptions::new(&changed, out_dir("errors")))
        .map(|_| ())
        .expect_err("refused");
    assert!(
        err.to_string()
            .contains("Gps changes from 9600 to 38400 baud"),
        "{err}"
    );
    // A record whose time is near u64::MAX (a damaged header) is refused at once (issue 12,
    // finding 6: the replay walked towards it for ever, or overflowed in a debug build).
    let mut recs = records(&pins);
    recs.push(Record {
        t_ns: u64::MAX - 5,
        source: Source::Note,
        bytes: b"damaged".to_vec(),
    });
    let far = opts.out_dir.join("pins-far.cap");
    write(&far, &recs);
    let started = std::time::Instant::now();
    let err = replay_capture(&ReplayOptions::new(&far, out_dir("errors")))
        .map(|_| ())
        .expect_err("refused");
    let text = err.to_string();
    assert!(
        text.contains(&far.display().to_string()) && text.contains("a damaged time?"),
        "{text}"
    );
    assert!(started.elapsed() < std::time::Duration::from_secs(5));
}

#[cfg(not(feature = "px4"))]
#[test]
fn a_peer_without_ekf2_in_the_build_is_a_clear_error() {
    let (opts, _) = flight("fly-nopeer", 1);
    let mut o = ReplayOptions::new(opts.out_dir.join("pins.cap"), out_dir("nopeer"));
    o.peer_px4 = true;
    let err = replay_capture(&o).map(|_| ()).expect_err("no EKF2");
    assert!(err.to_string().contains("--features px4"), "{err}");
}

#[cfg(feature = "px4")]
#[test]
fn px4_ekf2_replays_beside_ours_with_the_sites_declination() {
    let (opts, _) = flight("fly-peer", 5);
    let summary = replay(&opts.out_dir.join("pins.cap"), "peer", |o| {
        o.peer_px4 = true;
        o.truth = Some(opts.out_dir.join("truth.csv"));
    });
    let (_, from) = summary.peer_declination.clone().expect("the peer ran");
    assert!(from.starts_with("WMM at the first good fix"), "{from}");
    let dir = out_dir("peer");
    let rows = |name: &str| {
        std::fs::read_to_string(dir.join(name))
            .expect(name)
            .lines()
            .count()
    };
    assert_eq!(rows(heli_sim::peer::PEER_CSV), rows("truth.csv"));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).expect("json"))
            .expect("JSON");
    let peer = &report["peer_px4"]["estimation_error"];
    let num = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    // EKF2 fuses the fixes (unaided it drifts tens of metres in 30 s).
    assert!(num(&peer["pos_h_rms_m"]) < 5.0, "{summary}");
    assert!(num(&peer["vel_h_rms_mps"]) < 1.0, "{summary}");
}
