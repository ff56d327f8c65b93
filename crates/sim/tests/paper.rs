//! The paper's robustness experiments (§5.3.1), shortened for CI: each sensor failure flown with both
//! process models on the same seed. Asserted: the paper's own figures where we reach them, and the
//! claim itself — the model-aided filter does not diverge when a sensor fails, and stays well ahead of
//! the strapdown baseline. (Measured figures for the full durations: docs/simulation.md.)

use std::path::PathBuf;

use heli_ekf::process::ProcessModel;
use heli_sim::flight::{fly, FlightOptions};
use heli_sim::scenario::Scenario;

fn run(scenario: Scenario, model: ProcessModel, duration_s: f64) -> heli_report::Metrics {
    let dir: PathBuf = std::env::temp_dir().join(format!(
        "heli-sim-paper-{}-{}-{model:?}",
        std::process::id(),
        scenario.name()
    ));
    let opts = FlightOptions {
        scenario,
        duration_s,
        seed: 1,
        baud: 230_400,
        model,
        out_dir: dir.clone(),
        progress_every_s: 10.0,
        config: None,
        peer_px4: false,
    };
    let result = fly(&opts, |_| {}).expect("flight");
    assert_eq!(result.crc_errors, 0);
    heli_report::metrics(&dir, 10.0, result.hover_point).expect("metrics")
}

#[test]
fn barometer_failure_keeps_the_altitude_error_within_the_papers_figure() {
    let m = run(Scenario::BaroFailure, ProcessModel::Helicopter, 100.0);
    // Paper: altitude error std ≤ 3.5 m with the barometer lost; measured here 1.2 m (150 s).
    assert!(
        m.estimation_error.alt_std_m <= 3.5,
        "{:?}",
        m.estimation_error
    );
}

#[test]
fn with_the_gps_at_0_1_hz_the_model_aided_filter_does_not_diverge() {
    let heli = run(Scenario::GpsDegraded, ProcessModel::Helicopter, 120.0);
    let kin = run(Scenario::GpsDegraded, ProcessModel::Kinematic, 120.0);
    let (h, k) = (heli.estimation_error, kin.estimation_error);
    assert!(
        h.pos_h_rms_m < 15.0 && h.roll_rms_deg < 10.0 && h.pitch_rms_deg < 10.0,
        "{h:?}"
    );
    assert!(
        h.pos_h_rms_m <= 0.5 * k.pos_h_rms_m,
        "helicopter {} m vs kinematic {} m",
        h.pos_h_rms_m,
        k.pos_h_rms_m
    );
}

#[test]
fn with_the_gyro_lost_the_model_carries_the_attitude() {
    let heli = run(Scenario::GyroFailure, ProcessModel::Helicopter, 100.0);
    let kin = run(Scenario::GyroFailure, ProcessModel::Kinematic, 100.0);
    let (h, k) = (heli.estimation_error, kin.estimation_error);
    assert!(
        h.roll_rms_deg < 5.0 && h.pitch_rms_deg < 5.0 && h.yaw_rms_deg < 10.0,
        "{h:?}"
    );
    assert!(
        h.pos_h_rms_m <= 0.5 * k.pos_h_rms_m,
        "helicopter {} m vs kinematic {} m",
        h.pos_h_rms_m,
        k.pos_h_rms_m
    );
    assert!(
        h.pitch_rms_deg <= 0.5 * k.pitch_rms_deg,
        "helicopter {}° vs kinematic {}°",
        h.pitch_rms_deg,
        k.pitch_rms_deg
    );
}
