//! A way back after a frame gap (issue 12, finding 2): frames lost on their way to the daemon for
//! 0.5, 2, 5 and 30 s ([`heli_sim::flight::FrameGap`]: a link outage, a stalled daemon), at
//! several phases of flight, on several seeds (each draws its world, airframe and heading).
//!
//! Before, a gap longer than the filter's history left the estimate finite but diverged and the
//! filter never re-initialised it. Measured on the old filter with this test's hover flights: after
//! a 5 s gap seed 1's daemon asked for failsafe to the end, and said on the way that it was healthy
//! with its heading 86° off (21 σ); after 30 s seed 8's asked for failsafe to the end and seed 3's
//! for 19 frames more than 2 s after the return; after 5 s seeds 4, 7 and 8 said they were healthy
//! 12-28° off. Now the estimate is stale from the first frame after the gap and re-initialised
//! from the aids at the first usable fix (`heli_ekf::recovery`).
//!
//! Asserted, per flight:
//! * **hover** (the daemon flies; while the MCU is in failsafe a safety pilot holds the helicopter
//!   where he caught it), gaps from 8 s after the hand-over, 8 seeds: the daemon commands
//!   autonomous flight within 2 s of the frames' return and from then on in every frame to the
//!   end; over the last 5 s the navigation solution is inside the paper's cylinder about the
//!   hover point (3 m radius, and within 1 m of its height) and the true helicopter within the
//!   flight test's hover bound (6 m horizontally: the GPS's own error, the estimate's frame's
//!   origin, included; 1.5 m vertically);
//! * **forward flight** (a pilot flies) in the acceleration to 8 m/s, and **the landing** of the
//!   take-off-and-landing flight, 4 seeds each: the filter healthy within 2 s of the frames'
//!   return and from then on to the end, its position within 8 m and its heading within 5° of
//!   the truth;
//! * in every flight, `healthy` does not lie: in each healthy row from the frames' return on, the
//!   heading error is inside 3σ of the filter's own heading σ (measured: ≤ 0.93 σ).
//!
//! The recovery times are printed (`--nocapture`); `docs/simulation.md` has them.

use std::path::PathBuf;

use heli_ekf::process::ProcessModel;
use heli_sim::flight::{fly, FlightOptions, FrameGap};
use heli_sim::scenario::Scenario;

const GAPS_S: [f64; 4] = [0.5, 2.0, 5.0, 30.0];

/// Back within this of the frames' return, s.
const BACK_WITHIN_S: f64 = 2.0;

/// What one flight with a gap showed, from `estimate.csv` and `truth.csv`.
struct Recovery {
    /// From the frames' return to the first healthy row, s.
    healthy_after_s: Option<f64>,
    /// From the frames' return to the first autonomous command, s.
    autonomous_after_s: Option<f64>,
    /// Rows from `BACK_WITHIN_S` after the return on that were unhealthy / not autonomous.
    unhealthy_rows: usize,
    not_autonomous_rows: usize,
    /// Worst horizontal / vertical distance from the hover point over the last 5 s: estimate, truth.
    end_estimate_m: (f64, f64),
    end_truth_m: (f64, f64),
    /// Worst horizontal position and heading error from `BACK_WITHIN_S` after the return on.
    position_error_m: f64,
    heading_error_deg: f64,
    /// Worst heading error over the filter's heading σ in the healthy rows from the return on.
    healthy_heading_sigmas: f64,
    reinits: u64,
}

fn columns(text: &str) -> (Vec<&str>, Vec<Vec<&str>>) {
    let mut lines = text.lines();
    let header = lines.next().expect("a header").split(',').collect();
    (header, lines.map(|l| l.split(',').collect()).collect())
}

fn fly_gap(scenario: Scenario, seed: u64, at_s: f64, gap_s: f64, after_s: f64) -> Recovery {
    let dir: PathBuf = std::env::temp_dir().join(format!(
        "heli-sim-gap-{}-{}-{seed}-{at_s}-{gap_s}",
        std::process::id(),
        scenario.name()
    ));
    let duration_s = at_s + gap_s + after_s;
    let opts = FlightOptions {
        gap: Some(FrameGap {
            at_s,
            duration_s: gap_s,
        }),
        ..FlightOptions::new(scenario, duration_s, ProcessModel::Helicopter, seed, &dir)
    };
    let result = fly(&opts, |_| {}).expect("flight");
    let hover = result.hover_point.unwrap_or([0.0, 0.0, -3.0]);
    let read = |name: &str| std::fs::read_to_string(dir.join(name)).expect(name);
    let (estimate, truth) = (read("estimate.csv"), read("truth.csv"));
    let _ = std::fs::remove_dir_all(&dir);
    let (eh, erows) = columns(&estimate);
    let (th, trows) = columns(&truth);
    let col = |h: &[&str], name: &str| h.iter().position(|c| *c == name).expect(name);
    let num = |row: &[&str], k: usize| row[k].parse::<f64>().expect("a number");
    let (t, x, y, z, yaw) = (
        col(&th, "t_true_s"),
        col(&th, "x_m"),
        col(&th, "y_m"),
        col(&th, "z_m"),
        col(&th, "yaw_deg"),
    );
    let (ex, ey, ez, eyaw) = (
        col(&eh, "x_m"),
        col(&eh, "y_m"),
        col(&eh, "z_m"),
        col(&eh, "yaw_deg"),
    );
    let (healthy, cmd) = (col(&eh, "healthy"), col(&eh, "cmd_mode"));
    let sigma_heading = col(&eh, "sigma_att_d_deg");
    let back_s = at_s + gap_s;
    let end_s = duration_s - 5.0;
    let mut r = Recovery {
        healthy_after_s: None,
        autonomous_after_s: None,
        unhealthy_rows: 0,
        not_autonomous_rows: 0,
        end_estimate_m: (0.0, 0.0),
        end_truth_m: (0.0, 0.0),
        position_error_m: 0.0,
        heading_error_deg: 0.0,
        healthy_heading_sigmas: 0.0,
        reinits: result.reinit.total(),
    };
    let from_hover =
        |n: f64, e: f64, d: f64| ((n - hover[0]).hypot(e - hover[1]), (d - hover[2]).abs());
    for (e, tr) in erows.iter().zip(&trows) {
        let now = num(tr, t);
        if now < back_s {
            continue;
        }
        let is_healthy = e[healthy] == "1";
        let autonomous = e[cmd] == "autonomous";
        let dyaw = (num(e, eyaw) - num(tr, yaw) + 540.0).rem_euclid(360.0) - 180.0;
        if is_healthy {
            let n = dyaw.abs() / num(e, sigma_heading);
            r.healthy_heading_sigmas = r.healthy_heading_sigmas.max(n);
        }
        if is_healthy && r.healthy_after_s.is_none() {
            r.healthy_after_s = Some(now - back_s);
        }
        if autonomous && r.autonomous_after_s.is_none() {
            r.autonomous_after_s = Some(now - back_s);
        }
        if now >= back_s + BACK_WITHIN_S {
            r.unhealthy_rows += usize::from(!is_healthy);
            r.not_autonomous_rows += usize::from(!autonomous);
            let err = (num(e, ex) - num(tr, x)).hypot(num(e, ey) - num(tr, y));
            r.position_error_m = r.position_error_m.max(err);
            r.heading_error_deg = r.heading_error_deg.max(dyaw.abs());
        }
        if now >= end_s {
            let (h, v) = from_hover(num(e, ex), num(e, ey), num(e, ez));
            r.end_estimate_m = (r.end_estimate_m.0.max(h), r.end_estimate_m.1.max(v));
            let (h, v) = from_hover(num(tr, x), num(tr, y), num(tr, z));
            r.end_truth_m = (r.end_truth_m.0.max(h), r.end_truth_m.1.max(v));
        }
    }
    r
}

fn report(what: &str, seed: u64, gap_s: f64, r: &Recovery) {
    println!(
        "{what} seed {seed} gap {gap_s:4} s: healthy after {:?} s, autonomous after {:?} s, re-initialisations {}, end: estimate {:.2}/{:.2} m, truth {:.2}/{:.2} m from the hover point; errors after {BACK_WITHIN_S} s: {:.2} m, {:.1}°; heading error while healthy ≤ {:.2} σ",
        r.healthy_after_s,
        r.autonomous_after_s,
        r.reinits,
        r.end_estimate_m.0,
        r.end_estimate_m.1,
        r.end_truth_m.0,
        r.end_truth_m.1,
        r.position_error_m,
        r.heading_error_deg,
        r.healthy_heading_sigmas,
    );
}

/// `healthy` must not lie: from the frames' return on, a healthy row's heading error is inside 3σ
/// of the filter's own heading σ. (Before the recovery, seed 1's hover after a 5 s gap said it was
/// healthy 86° off, 21 σ.)
fn assert_honest(what: &str, r: &Recovery) {
    assert!(
        r.healthy_heading_sigmas <= 3.0,
        "{what}: healthy with a heading error of {:.1} σ",
        r.healthy_heading_sigmas
    );
}

/// The daemon's hover: gaps from 20 s (8 s after the hand-over, 3 m up), on `seeds`.
fn check_hover(seeds: std::ops::RangeInclusive<u64>) {
    for seed in seeds {
        for gap_s in GAPS_S {
            let r = fly_gap(Scenario::Hover, seed, 20.0, gap_s, 12.0);
            report("hover", seed, gap_s, &r);
            let what = format!("hover seed {seed}, gap {gap_s} s");
            assert_honest(&what, &r);
            let back = r.autonomous_after_s.expect("autonomous again");
            assert!(back <= BACK_WITHIN_S, "{what}: autonomous after {back} s");
            assert_eq!(
                r.not_autonomous_rows, 0,
                "{what}: failsafe after its return"
            );
            assert!(
                r.end_estimate_m.0 <= 3.0 && r.end_estimate_m.1 <= 1.0,
                "{what}: estimate at the end {:?} m from the hover point",
                r.end_estimate_m
            );
            assert!(
                r.end_truth_m.0 <= 6.0 && r.end_truth_m.1 <= 1.5,
                "{what}: true helicopter at the end {:?} m from the hover point",
                r.end_truth_m
            );
            // A gap longer than the history (0.6 s) re-initialises once; a shorter one is
            // carried across.
            assert_eq!(r.reinits, u64::from(gap_s > 0.6), "{what}");
        }
    }
}

// Each case's seeds in two tests, so that the test threads share the flights (each test flies its
// seeds one after the other): one test for 8 seeds kept one core busy long after the other cases.

/// The daemon's hover, 8 seeds: 1-4.
#[test]
fn after_a_gap_the_hover_is_autonomous_again_within_2_s_seeds_1_to_4() {
    check_hover(1..=4);
}

/// The daemon's hover, 8 seeds: 5-8.
#[test]
fn after_a_gap_the_hover_is_autonomous_again_within_2_s_seeds_5_to_8() {
    check_hover(5..=8);
}

fn check_piloted(scenario: Scenario, at_s: f64, seeds: std::ops::RangeInclusive<u64>) {
    for seed in seeds {
        for gap_s in GAPS_S {
            let r = fly_gap(scenario, seed, at_s, gap_s, 8.0);
            report(scenario.name(), seed, gap_s, &r);
            let what = format!("{} seed {seed}, gap {gap_s} s at {at_s} s", scenario.name());
            assert_honest(&what, &r);
            let back = r.healthy_after_s.expect("healthy again");
            assert!(back <= BACK_WITHIN_S, "{what}: healthy after {back} s");
            assert_eq!(r.unhealthy_rows, 0, "{what}: unhealthy after its return");
            assert!(
                r.position_error_m <= 8.0,
                "{what}: {} m",
                r.position_error_m
            );
            assert!(
                r.heading_error_deg <= 5.0,
                "{what}: {}°",
                r.heading_error_deg
            );
        }
    }
}

/// A pilot's forward flight, the gap in the acceleration to 8 m/s (from 40 s: 28 s after the
/// take-off, 4 m/s and gaining 0.5 m/s²), seeds 1-4: 1 and 2.
#[test]
fn after_a_gap_in_forward_flight_the_estimate_is_healthy_again_within_2_s_seeds_1_2() {
    check_piloted(Scenario::Forward, 40.0, 1..=2);
}

/// The forward flight, seeds 3 and 4.
#[test]
fn after_a_gap_in_forward_flight_the_estimate_is_healthy_again_within_2_s_seeds_3_4() {
    check_piloted(Scenario::Forward, 40.0, 3..=4);
}

/// A pilot's landing, the gap from its start (58 s: descending at 0.3 m/s from 3 m, on the gear
/// from 68 s; a 30 s gap returns on the ground), seeds 5-8: 5 and 6.
#[test]
fn after_a_gap_in_the_landing_the_estimate_is_healthy_again_within_2_s_seeds_5_6() {
    check_piloted(Scenario::TakeoffLanding, 58.0, 5..=6);
}

/// The landing, seeds 7 and 8.
#[test]
fn after_a_gap_in_the_landing_the_estimate_is_healthy_again_within_2_s_seeds_7_8() {
    check_piloted(Scenario::TakeoffLanding, 58.0, 7..=8);
}
