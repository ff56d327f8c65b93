//! PX4 EKF2 as the flight's third column: `--peer-px4` end to end (feature `px4`), and the clear error
//! of a build without it.

use heli_ekf::process::ProcessModel;
use heli_sim::flight::{fly, FlightOptions};
use heli_sim::scenario::Scenario;

fn options(name: &str) -> FlightOptions {
    let dir = std::env::temp_dir().join(format!("heli-sim-peer-{}-{name}", std::process::id()));
    FlightOptions {
        peer_px4: true,
        ..FlightOptions::new(Scenario::Hover, 40.0, ProcessModel::Helicopter, 3, dir)
    }
}

#[cfg(feature = "px4")]
#[test]
fn px4_ekf2_estimates_the_same_flight_and_is_reported_beside_ours() {
    let opts = options("px4");
    let result = fly(&opts, |_| {}).expect("flight");
    let dir = opts.out_dir.clone();
    let rows = |name: &str| {
        std::fs::read_to_string(dir.join(name))
            .expect(name)
            .lines()
            .count()
    };
    assert_eq!(rows(heli_sim::peer::PEER_CSV), rows("truth.csv"));
    assert!(result.files.contains(&dir.join(heli_sim::peer::PEER_CSV)));
    let table = heli_sim::output::finish(&opts, &result).expect("report");
    assert!(table.contains("PX4 EKF2"), "{table}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).expect("json"))
            .expect("JSON");
    let peer = &report["peer_px4"]["estimation_error"];
    let ours = &report["estimation_error"];
    let num = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    // Same keys as ours, every one a number.
    for key in ours.as_object().expect("object").keys() {
        assert!(
            num(&peer[key.as_str()]).is_finite(),
            "peer_px4 {key}: {table}"
        );
    }
    // EKF2 works on these measurements: a GPS-grade position and a few degrees of attitude (a wrong
    // unit, axis or time conversion gives tens of metres or degrees).
    assert!(num(&peer["pos_h_rms_m"]) < 5.0, "{table}");
    assert!(num(&peer["vel_h_rms_mps"]) < 1.0, "{table}");
    for angle in ["roll_rms_deg", "pitch_rms_deg", "yaw_rms_deg"] {
        assert!(num(&peer[angle]) < 6.0, "{angle}: {table}");
    }
}

#[cfg(not(feature = "px4"))]
#[test]
fn without_the_px4_feature_asking_for_the_peer_says_how_to_get_it() {
    let e = fly(&options("no-px4"), |_| {}).expect_err("refused");
    let text = e.to_string();
    assert!(
        text.contains("--features px4") && text.contains("libclang"),
        "{text}"
    );
}
