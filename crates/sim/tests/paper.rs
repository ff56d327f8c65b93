//! The paper's robustness experiments (§5.3.1), shortened for CI: each sensor failure in the same
//! pilot-flown flight (so the flight does not depend on the estimate), the model-aided filter
//! asserted against the paper's figures — the barometer's altitude error std, no divergence without
//! the GPS or the gyro — and the strapdown baseline flown beside it and printed. Beside them, the
//! autonomous hover of §6 (Fig. 15): the paper's cylinder. (Measured figures for the full durations,
//! with PX4's EKF2: docs/simulation.md; docs/control.md.)

use std::path::{Path, PathBuf};

use heli_ekf::process::ProcessModel;
use heli_sim::flight::{fly, FlightOptions, FlightResult};
use heli_sim::scenario::Scenario;

fn run(scenario: Scenario, model: ProcessModel, duration_s: f64) -> heli_report::Metrics {
    run_seed(scenario, model, duration_s, 1).0 .0
}

/// Flies `scenario` with `seed`; the metrics (hover measured after the first 10 s) with the flight's
/// own result, and the output directory.
fn run_seed(
    scenario: Scenario,
    model: ProcessModel,
    duration_s: f64,
    seed: u64,
) -> ((heli_report::Metrics, FlightResult), PathBuf) {
    let dir: PathBuf = std::env::temp_dir().join(format!(
        "heli-sim-paper-{}-{}-{model:?}-{seed}",
        std::process::id(),
        scenario.name()
    ));
    // The paper's figures are asserted on the paper's flights: its airframe, in Paris, facing
    // north. The same flights across the seeds' worlds and airframes are the family tests'
    // (tests/family.rs).
    let opts = FlightOptions {
        world: Some(heli_sim::World::paper()),
        airframe: Some(heli_sim::Airframe::paper()),
        ..FlightOptions::new(scenario, duration_s, model, seed, &dir)
    };
    let result = fly(&opts, |_| {}).expect("flight");
    assert_eq!(result.crc_errors, 0);
    let m = heli_report::metrics(&dir, HOVER_SETTLE_S, result.hover_point).expect("metrics");
    ((m, result), dir)
}

/// The hover is measured from 10 s after the hand-over to the autopilot on.
const HOVER_SETTLE_S: f64 = heli_sim::output::HOVER_SETTLE_S;

/// What the navigation solution says about the hover, from `estimate.csv` after the first
/// [`HOVER_SETTLE_S`]: the largest horizontal and vertical distance of the estimated position from
/// the set point, the number of cycles without an autonomous command, and the true yaw's largest
/// excursion from the commanded heading (north), from `truth.csv`.
struct NavHover {
    max_h_m: f64,
    max_v_m: f64,
    not_autonomous: usize,
    max_true_yaw_deg: f64,
}

fn csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).expect("csv");
    let mut lines = text.lines();
    let header = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    (header, rows)
}

fn nav_hover(dir: &Path, set_point: [f64; 3]) -> NavHover {
    let (eh, est) = csv(&dir.join(heli_report::ESTIMATE_CSV));
    let (th, truth) = csv(&dir.join(heli_report::TRUTH_CSV));
    assert_eq!(est.len(), truth.len(), "one truth row per estimate row");
    let col = |h: &[String], name: &str| h.iter().position(|c| c == name).expect(name);
    let num = |r: &[String], i: usize| r[i].parse::<f64>().expect("number");
    let (t, x, y, z, mode) = (
        col(&eh, "t_s"),
        col(&eh, "x_m"),
        col(&eh, "y_m"),
        col(&eh, "z_m"),
        col(&eh, "cmd_mode"),
    );
    let yaw = col(&th, "yaw_deg");
    let t0 = num(&est[0], t);
    let mut out = NavHover {
        max_h_m: 0.0,
        max_v_m: 0.0,
        not_autonomous: 0,
        max_true_yaw_deg: 0.0,
    };
    for (e, tr) in est.iter().zip(&truth) {
        if num(e, t) - t0 < HOVER_SETTLE_S {
            continue;
        }
        let h = (num(e, x) - set_point[0]).hypot(num(e, y) - set_point[1]);
        out.max_h_m = out.max_h_m.max(h);
        out.max_v_m = out.max_v_m.max((num(e, z) - set_point[2]).abs());
        out.not_autonomous += usize::from(e[mode] != "autonomous");
        out.max_true_yaw_deg = out
            .max_true_yaw_deg
            .max(heli_report::wrap_deg(num(tr, yaw)).abs());
    }
    out
}

#[test]
fn barometer_failure_keeps_the_altitude_error_within_the_papers_figure() {
    // Stuck from 60 s; the pilot climbs 5 m over 62-72 s: the frozen reading is wrong by 5 m.
    let ((m, result), _) = run_seed(Scenario::BaroFailure, ProcessModel::Helicopter, 100.0, 1);
    // Paper: altitude error std ≤ 3.5 m with the barometer lost.
    assert!(
        m.estimation_error.alt_std_m <= 3.5,
        "{:?}",
        m.estimation_error
    );
    // The frozen read-out repeats from the last good one before 60 s; the climb begins at 62 s.
    let st = result.measure_stats;
    let b = result.baro_stuck;
    println!("{st:?}\n{b:?}");
    // The filter (`heli_ekf::baro_watch`) declares a run of identical read-outs stuck when the
    // estimated climb over it passes two 0.84 m steps, or after 90 read-outs in flight (5 s at
    // 18 Hz) whatever the motion. Here the estimate's climb reaches 1.68 m at 64.48 s, 2.5 s
    // after the climb began and 4.6 s after the run's first read-out, so the motion rule declares
    // it (with the velocity's process noise at 0.5 m/s/√s instead of 0.1 the estimate climbed
    // later and the 5 s rule came first, at 64.83 s).
    assert_eq!(b.episodes, 1, "{b:?}");
    let (start, declared) = (
        b.last_run_start_s.expect("run"),
        b.last_declared_s.expect("declared"),
    );
    assert!((62.0..65.0).contains(&declared), "{b:?}");
    assert!((4.0..4.9).contains(&(declared - start)), "{b:?}");
    // It excludes the read-outs from the declaring one on (to 100 s) and takes back the run's
    // read-outs still in its 0.6 s history (10: 0.6 s at 18 Hz); the run's 73 older ones had
    // been fused before the history and are kept (the height's variance raised instead).
    assert_eq!(
        (b.excluded, b.taken_back, b.beyond_history),
        (649, 10, 73),
        "{b:?}"
    );
    // The measurement layer counts the raw words stuck from their 90th identical read-out in
    // flight on (its own rule, which knows no motion): 65 s to 100 s, 633 read-outs (630 at
    // 18 Hz, and the last good read-outs before 60 s repeated the frozen words already). It
    // passes them on; the filter, declared 89 read-out intervals after the run began less
    // `declared − start`, excluded those in between as well.
    assert_eq!((st.baro_stuck_episodes, st.baro_stuck), (1, 633), "{st:?}");
    let between = b.excluded - b.taken_back - st.baro_stuck;
    let expected = (start + 89.0 / 18.0 - declared) * 18.0;
    assert!(
        (between as f64 - expected).abs() <= 2.0,
        "{between} read-outs between the two declarations, {expected:.1} expected: {b:?} {st:?}"
    );
    // Nothing is lost or counted twice: the same flight with a working barometer (`forward`, the
    // same seed: the same read-out times) gives the filter exactly the read-outs it fused, gated,
    // found invalid or too old here, plus those it excluded as stuck.
    let ((_, working), _) = run_seed(Scenario::Forward, ProcessModel::Helicopter, 100.0, 1);
    let to_filter = |r: &FlightResult| {
        let (_, fused, gated, invalid, too_old) = r
            .filter_stats
            .iter()
            .find(|s| s.0 == "baro")
            .copied()
            .expect("baro stats");
        fused + gated + invalid + too_old
    };
    assert_eq!(
        to_filter(&result) + b.excluded,
        to_filter(&working),
        "{b:?}"
    );
    assert_eq!(
        working.baro_stuck,
        heli_ekf::filter::BaroStuckStats::default()
    );
}

/// Both process models on the same flight: the model-aided one asserted, the baseline printed.
fn model_aided_and_baseline(scenario: Scenario, duration_s: f64) -> heli_report::EstimationError {
    let heli = run(scenario, ProcessModel::Helicopter, duration_s).estimation_error;
    let kin = run(scenario, ProcessModel::Kinematic, duration_s).estimation_error;
    println!(
        "{}: helicopter {heli:?}\nkinematic {kin:?}",
        scenario.name()
    );
    heli
}

#[test]
fn with_the_gps_at_0_1_hz_the_model_aided_filter_does_not_diverge() {
    // 4 Hz until 30 s, then one fix in 10 s, through the acceleration, cruise and climb.
    let h = model_aided_and_baseline(Scenario::GpsDegraded, 120.0);
    // Not diverged: within a few GPS errors (2.5 m CEP) and a few degrees.
    assert!(h.pos_h_rms_m < 10.0 && h.vel_h_rms_mps < 3.0, "{h:?}");
    assert!(
        h.roll_rms_deg < 5.0 && h.pitch_rms_deg < 5.0 && h.yaw_rms_deg < 10.0,
        "{h:?}"
    );
}

#[test]
fn with_the_gyro_lost_the_model_carries_the_attitude() {
    // The three gyro channels read 0 from 60 s (48 s into the flight, in the cruise).
    let h = model_aided_and_baseline(Scenario::GyroFailure, 100.0);
    assert!(
        h.roll_rms_deg < 5.0 && h.pitch_rms_deg < 5.0 && h.yaw_rms_deg < 10.0,
        "{h:?}"
    );
    assert!(h.pos_h_rms_m < 5.0, "{h:?}");
}

/// The paper's hover (§6, Fig. 15: 5 min in 20 km/h of wind, "the position error remains within a
/// three dimensional cylinder which is 1 m high and had a 3 m radius"), shortened: 30 s of hover
/// measured from 10 s after the hand-over, seeds 1-3, the model-aided filter. The paper's position error is what
/// its navigation solution said (it had no other reference), and so is ours here: the estimate
/// against the set point. The true position adds the navigation error, which the sensors set
/// (GPS 2.5 m CEP with a 30 s correlation time; the barometer's zero and its drift); it is printed,
/// not asserted (docs/control.md, "Hover in the closed loop").
#[test]
fn the_autonomous_hover_stays_in_the_papers_cylinder() {
    for seed in [1, 2, 3] {
        let ((m, _), dir) = run_seed(
            Scenario::Hover,
            ProcessModel::Helicopter,
            HOVER_SETTLE_S + 30.0,
            seed,
        );
        let set_point = Scenario::Hover
            .setup_in(seed, heli_sim::World::paper(), heli_sim::Airframe::paper())
            .hover_point
            .expect("hover point");
        let nav = nav_hover(&dir, set_point);
        let e = m.estimation_error;
        println!(
            "seed {seed}: navigation {:.2} m / {:.2} m, truth {:.2?} m / {:.2?} m, true yaw {:.2}°, \
             {e:?}",
            nav.max_h_m, nav.max_v_m, m.hover.max_h_dev_m, m.hover.max_v_dev_m, nav.max_true_yaw_deg
        );
        // The controller never gave up (the sanity gate's failsafe hands the servos to the pilot).
        assert_eq!(nav.not_autonomous, 0, "seed {seed}: failsafe requests");
        // The paper's cylinder: 3 m radius, 1 m high.
        assert!(
            nav.max_h_m <= 3.0,
            "seed {seed}: {} m horizontally",
            nav.max_h_m
        );
        assert!(
            nav.max_v_m <= 0.5,
            "seed {seed}: {} m vertically",
            nav.max_v_m
        );
        // The heading holds (the yaw loop's limit cycle reached ±55° before the actuator model).
        assert!(
            nav.max_true_yaw_deg <= 5.0,
            "seed {seed}: yaw {}°",
            nav.max_true_yaw_deg
        );
        // Our goals for the navigation solution in hover: roll/pitch ≤ 1°, yaw ≤ 3°, horizontal
        // velocity ≤ 0.3 m/s RMS (the paper: 3°, 15°, 0.75 m/s).
        assert!(
            e.roll_rms_deg <= 1.0 && e.pitch_rms_deg <= 1.0,
            "seed {seed}: {e:?}"
        );
        assert!(
            e.yaw_rms_deg <= 3.0 && e.vel_h_rms_mps <= 0.3,
            "seed {seed}: {e:?}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
