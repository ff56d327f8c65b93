//! Every scenario across the seeds' worlds (issue 11): each seed draws its site (latitude −60…+60°,
//! so the field's declination and inclination vary), its date, the field's anomaly against the
//! World Magnetic Model, the helicopter's heading on the skids (0–360°) and its magnetometer's
//! installation. Nothing the simulator happens to do (north at power-up, Paris, no declination)
//! can hide in the filter here. Short flights for CI; `heli-sim fly --seed N` flies any of them
//! in full, and `docs/simulation.md` has the figures.
//!
//! Asserted per scenario, over 8 seeds, for the model-aided filter:
//! * the heading after its alignment within 2° RMS in every flight (the rotation about down of the
//!   attitude error, from 5 s on), until a sensor degradation starts (the 0.1 Hz GPS from 30 s, the
//!   dead gyros from 60 s: after it the model's parameter errors show in the tilt, and through the
//!   field's inclination in the heading: printed here, the figures in `docs/simulation.md`);
//! * the filter not overconfident: the true error inside its 2σ at least 90 % of the rows, over
//!   the seeds, for each group (horizontal and vertical position and velocity, tilt, heading);
//! * no health flag that lies: healthy from at most 2 s after power-up (the alignment waits for the
//!   first GPS fix) to the end, or to the start of a degradation after which the filter may say it
//!   is unfit (0.1 Hz GPS, dead gyros); and for the kinematic baseline, unhealthy within 0.5 s of
//!   its gyros dying, to the end.

use std::path::PathBuf;

use heli_ekf::process::ProcessModel;
use heli_report::{Coverage, HealthRow, MetricsOptions};
use heli_sim::flight::{fly, FlightOptions};
use heli_sim::scenario::Scenario;

const SEEDS: std::ops::RangeInclusive<u64> = 1..=8;

/// The largest time from power-up to a known heading and a healthy filter, s.
const ALIGNMENT_S: f64 = 2.0;

struct Flight {
    /// Heading error RMS from 5 s to the end.
    heading_rms_deg: f64,
    coverage: Coverage,
    health: Vec<HealthRow>,
    heading_on_skids_deg: f64,
    lat_deg: f64,
    /// Times the filter declared the barometer stuck.
    baro_stuck_episodes: u64,
}

fn fly_seed(scenario: Scenario, model: ProcessModel, duration_s: f64, seed: u64) -> Flight {
    let dir: PathBuf = std::env::temp_dir().join(format!(
        "heli-sim-family-{}-{}-{model:?}-{seed}",
        std::process::id(),
        scenario.name()
    ));
    let opts = FlightOptions::new(scenario, duration_s, model, seed, &dir);
    let result = fly(&opts, |_| {}).expect("flight");
    let options = MetricsOptions::default();
    let (heading, health) = heli_report::heading_and_health(&dir, &options).expect("heading");
    let coverage = heli_report::coverage(&dir, &options)
        .expect("coverage")
        .expect("our estimate has σ columns");
    let _ = std::fs::remove_dir_all(&dir);
    Flight {
        heading_rms_deg: heading.rms_deg,
        coverage,
        health,
        heading_on_skids_deg: result.world.heading_rad.to_degrees(),
        lat_deg: result.world.site[0],
        baro_stuck_episodes: result.baro_stuck.episodes,
    }
}

/// Row-weighted coverage of each group over the flights.
fn pooled(flights: &[Flight]) -> [(&'static str, f64); 6] {
    let rows: usize = flights.iter().map(|f| f.coverage.rows).sum();
    let mut out = flights[0].coverage.groups();
    for (k, g) in out.iter_mut().enumerate() {
        g.1 = flights
            .iter()
            .map(|f| f.coverage.groups()[k].1 * f.coverage.rows as f64)
            .sum::<f64>()
            / rows as f64;
    }
    out
}

/// Healthy from `ALIGNMENT_S` until `until_s` (every row), and the heading known throughout.
fn healthy_between(f: &Flight, until_s: f64) -> Result<(), String> {
    let t0 = f.health.first().map_or(0.0, |r| r.t_s);
    match f.health.iter().find(|r| {
        (r.t_s - t0 >= ALIGNMENT_S && r.t_s - t0 < until_s) && !(r.healthy && r.heading_known)
    }) {
        Some(r) => Err(format!(
            "unhealthy or heading unknown at {:.2} s",
            r.t_s - t0
        )),
        None => Ok(()),
    }
}

/// Heading error RMS over rows from 5 s to `until_s` (from power-up) with the heading known.
fn heading_rms_until(f: &Flight, until_s: f64) -> f64 {
    let t0 = f.health.first().map_or(0.0, |r| r.t_s);
    let e: Vec<f64> = f
        .health
        .iter()
        .filter(|r| r.heading_known && r.t_s - t0 >= 5.0 && r.t_s - t0 < until_s)
        .map(|r| r.heading_error_deg)
        .collect();
    (e.iter().map(|d| d * d).sum::<f64>() / e.len().max(1) as f64).sqrt()
}

/// `degraded_from_s`: when the scenario's sensor degradation starts (the heading and the health are
/// asserted before it; after it, the health as `healthy_after` says, and the heading printed).
fn check_family(scenario: Scenario, duration_s: f64, degraded_from_s: f64, healthy_after: bool) {
    let flights: Vec<Flight> = SEEDS
        .map(|seed| fly_seed(scenario, ProcessModel::Helicopter, duration_s, seed))
        .collect();
    for (seed, f) in SEEDS.zip(&flights) {
        println!(
            "{} seed {seed}: heading on the skids {:5.1}°, latitude {:5.1}°: heading RMS {:.2}° (whole flight), coverage {:?}",
            scenario.name(),
            f.heading_on_skids_deg,
            f.lat_deg,
            f.heading_rms_deg,
            f.coverage.groups()
        );
    }
    for (seed, f) in SEEDS.zip(&flights) {
        let rms = heading_rms_until(f, degraded_from_s);
        assert!(
            rms <= 2.0,
            "{} seed {seed} (heading on the skids {:.0}°, latitude {:.0}°): heading RMS {rms:.2}° before {degraded_from_s} s",
            scenario.name(),
            f.heading_on_skids_deg,
            f.lat_deg,
        );
        let until = if healthy_after {
            f64::INFINITY
        } else {
            degraded_from_s
        };
        if let Err(e) = healthy_between(f, until) {
            panic!("{} seed {seed}: {e}", scenario.name());
        }
        // A working barometer is never declared stuck; the failed one once.
        let episodes = u64::from(scenario == Scenario::BaroFailure);
        assert_eq!(
            f.baro_stuck_episodes,
            episodes,
            "{} seed {seed}: barometer declared stuck",
            scenario.name()
        );
    }
    let groups = pooled(&flights);
    println!("{}: pooled 2σ coverage {groups:?}", scenario.name());
    for (name, fraction) in groups {
        assert!(
            fraction >= 0.90,
            "{}: {name} inside the filter's 2σ only {:.1} % of the time (overconfident)",
            scenario.name(),
            100.0 * fraction
        );
    }
}

#[test]
fn hover_across_the_family() {
    check_family(Scenario::Hover, 45.0, f64::INFINITY, true);
}

#[test]
fn forward_flight_across_the_family() {
    check_family(Scenario::Forward, 60.0, f64::INFINITY, true);
}

#[test]
fn takeoff_and_landing_across_the_family() {
    check_family(Scenario::TakeoffLanding, 70.0, f64::INFINITY, true);
}

#[test]
fn gps_at_a_tenth_of_a_hertz_across_the_family() {
    // From 30 s one fix in 10 s: the velocity's σ passes 2 m/s, and the filter says it is not fit
    // to fly on (the pilot flies this one).
    check_family(Scenario::GpsDegraded, 60.0, 30.0, false);
}

#[test]
fn a_stuck_barometer_across_the_family() {
    // Stuck from 60 s: declared within 5 s (sooner when the climb from 62 s shows it), and the GPS
    // height carries on.
    check_family(Scenario::BaroFailure, 72.0, f64::INFINITY, true);
}

/// After the barometer's failure the height is the GPS's, and so is its reported σ: over the 8
/// seeds' full 150 s flights, from 65 s (every seed declared by then), the true vertical error is
/// inside the reported 2σ at least 90 % of the time, pooled. Measured: 93.3 % (46 % for seed 3,
/// whose GPS vertical error swings by 6 m after the failure; 100 % for the others). Before the
/// filter knew the barometer stuck it reported the barometer's σ: 31.9 %.
#[test]
fn after_a_stuck_barometer_the_vertical_sigma_is_the_gps_s() {
    let (mut inside, mut rows) = (0.0, 0usize);
    for seed in SEEDS {
        let dir: PathBuf = std::env::temp_dir().join(format!(
            "heli-sim-family-after-baro-{}-{seed}",
            std::process::id()
        ));
        let scenario = Scenario::BaroFailure;
        let (duration_s, model) = (scenario.default_duration_s(), ProcessModel::Helicopter);
        let opts = FlightOptions::new(scenario, duration_s, model, seed, &dir);
        let result = fly(&opts, |_| {}).expect("flight");
        let b = result.baro_stuck;
        assert_eq!(b.episodes, 1, "seed {seed}: {b:?}");
        let declared = b.last_declared_s.expect("declared");
        assert!((62.0..65.0).contains(&declared), "seed {seed}: {b:?}");
        let after = MetricsOptions {
            estimation_start_s: 65.0,
            ..MetricsOptions::default()
        };
        let c = heli_report::coverage(&dir, &after)
            .expect("coverage")
            .expect("σ columns");
        let _ = std::fs::remove_dir_all(&dir);
        println!(
            "seed {seed}: declared at {declared:.2} s, vertical 2σ coverage after 65 s {:.1} %",
            100.0 * c.pos_v
        );
        inside += c.pos_v * c.rows as f64;
        rows += c.rows;
    }
    let pooled = inside / rows as f64;
    println!("pooled: {:.1} %", 100.0 * pooled);
    assert!(pooled >= 0.90, "{pooled}");
}

#[test]
fn dead_gyros_across_the_family() {
    // Dead from 60 s; the model carries the attitude (paper §5.3.1), and where its parameter
    // errors make the attitude's σ pass the health limit the filter says so (seed 3, 1.3 s after
    // the failure): asserted healthy before the failure; after it, honest by the 2σ coverage.
    check_family(Scenario::GyroFailure, 72.0, 60.0, false);
}

/// The strapdown baseline integrates its gyros: dead gyros (reading 0 from 60 s) make its attitude
/// fiction, and it says so within 0.5 s, to the end; healthy before.
#[test]
fn the_kinematic_baseline_reports_dead_gyros_across_the_family() {
    const FAILURE_S: f64 = 60.0;
    for seed in SEEDS {
        let f = fly_seed(Scenario::GyroFailure, ProcessModel::Kinematic, 66.0, seed);
        if let Err(e) = healthy_between(&f, FAILURE_S) {
            panic!("kinematic seed {seed}: before the failure: {e}");
        }
        let t0 = f.health.first().map_or(0.0, |r| r.t_s);
        let lie = f
            .health
            .iter()
            .find(|r| r.t_s - t0 >= FAILURE_S + 0.5 && r.healthy);
        assert!(
            lie.is_none(),
            "kinematic seed {seed}: healthy on dead gyros at {:.2} s",
            lie.map_or(0.0, |r| r.t_s - t0)
        );
    }
}
