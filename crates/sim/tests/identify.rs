//! Identification where the truth is known (issue 13): the simulator flies its identification
//! flight (hovers at 4, 2, 1, 0.6, 0.3 m with the collective moving, stick doublets and two
//! pirouettes at 1.8 m) on airframes of every class of the family, with their parameters
//! perturbed from the nominal; `nav-daemon identify`'s code fits the vertical channel, the tail
//! and the cyclic map from the link recording alone. The vertical channel's and the tail gyro's
//! feedforward's 95 % intervals must hold the truth, and the pedal's sense must be found (also
//! over a base configured the other way round); the cyclic map's and the other tail keys'
//! figures are printed (docs/identification.md's table: not validated, not patched). The ground effect is refused, naming why: our height
//! near the ground (barometer and GPS through the kinematic filter) is good to ~0.4 m, as much as
//! the decay length Z_GE (docs/identification.md).

use std::path::PathBuf;

use heli_ekf::process::ProcessModel;
use heli_sim::flight::{fly, FlightOptions};
use heli_sim::scenario::Scenario;
use heli_sim::truth::perturbed_parameters;

/// The senses found: ((lat, lon) reversed, pedal reversed), None where not decided.
type Senses = (Option<(Option<bool>, Option<bool>)>, Option<bool>);

struct Case {
    seed: u64,
    class: &'static str,
    /// (key, truth, value, lo, hi)
    rows: Vec<(&'static str, f64, f64, f64, f64)>,
    /// Why the ground effect was not identified, if it was not.
    ground_refused: Option<String>,
    /// The rotor's and the tail's identified keys: (key, truth, value, lo, hi).
    dynamic: Vec<(&'static str, f64, f64, f64, f64)>,
    /// The senses found.
    senses: Senses,
}

fn identify_seed(seed: u64) -> Case {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("heli-sim-identify-{}-{seed}", std::process::id()));
    let scenario = Scenario::Identification;
    let opts = FlightOptions::new(
        scenario,
        scenario.default_duration_s(),
        ProcessModel::Helicopter,
        seed,
        &dir,
    );
    let result = fly(&opts, |_| {}).expect("flight");
    let setup = scenario.setup(seed);
    let truth = perturbed_parameters(
        &setup.truth.nominal,
        &setup.truth.tolerances,
        setup.truth.seed,
    );
    // The user's base configuration: the airframe as flown (its nominal values and conventions).
    let base = nav_daemon::settings::load_layers(&[dir.join("daemon.toml")], None).expect("base");
    let id = nav_daemon::identify::identify(&[dir.join("link.cap")], &base).expect("identify");
    // The sense is found, not assumed: over a base whose pedal is configured the other way round
    // (the same capture), the tail fit finds it reversed, with the same feedforward.
    // The patch loads over the base, and carries none of the keys not validated.
    let patch = nav_daemon::identify::patch_toml(&id, &base);
    assert!(
        !patch.contains("tail_gyro") && !patch.contains("a_lon") && !patch.contains("tau_s"),
        "seed {seed}: {patch}"
    );
    std::fs::write(dir.join("patch.toml"), &patch).expect("patch");
    nav_daemon::settings::load_layers(&[dir.join("daemon.toml"), dir.join("patch.toml")], None)
        .unwrap_or_else(|e| panic!("seed {seed}: the patch does not load: {e}\n{patch}"));
    // (One airframe: a second identification costs 10 s.)
    if seed == 1 {
        flipped_pedal(seed, &dir, &base, setup.truth.tail_gyro_rate_gain);
    }
    let _ = std::fs::remove_dir_all(&dir);

    // The plots: Fig. 9 (points, the base file's law) and measured against predicted.
    let plots = nav_daemon::identify::plots(&id, &base);
    assert_eq!(plots.len(), 2, "seed {seed}");
    for (name, svg) in &plots {
        assert!(
            svg.starts_with("<svg")
                && svg.trim_end().ends_with("</svg>")
                && svg.matches("<circle").count() > 100
                && svg.contains("<polyline"),
            "seed {seed}: {name}"
        );
    }
    // The identification flight's pirouettes tilt the helicopter by at most ~15°: its samples lie
    // near a band, not over a sphere, and the hard iron is refused, naming why.
    match &id.hard_iron {
        Err(r) => assert!(
            r.why.contains("rotations about at least two axes"),
            "seed {seed}: {r}"
        ),
        Ok(h) => panic!("seed {seed}: hard iron from a flight without rotations: {h:?}"),
    }
    let v = id
        .vertical
        .clone()
        .unwrap_or_else(|r| panic!("seed {seed}: {r}"));
    let truth_of = |key: &str| -> f64 {
        match key {
            "a_lon_rad_per_us" => truth.a_lon,
            "b_lat_rad_per_us" => truth.b_lat,
            "c_lon_rad_per_us" => truth.c_lon,
            "d_lat_rad_per_us" => truth.d_lat,
            "k_c_us_per_rad" => truth.k_c,
            "k_d_us_per_rad" => truth.k_d,
            "tau_f_s" => truth.tau_f,
            "tau_s_s" => truth.tau_s,
            "y_ped_mps2_per_us" => truth.y_ped,
            "delta_peds_us" => truth.delta_peds,
            "tail_gyro_cutoff_hz" => setup.truth.tail_gyro_cutoff_hz,
            "tail_gyro_rate_gain_us_per_radps" => setup.truth.tail_gyro_rate_gain,
            _ => f64::NAN,
        }
    };
    let mut keyed = Vec::new();
    match &id.rotor {
        Ok(r) => keyed.extend(r.keys()),
        Err(r) => println!("seed {seed}: rotor refused: {r}"),
    }
    match &id.tail {
        Ok(t) => keyed.extend(t.keys()),
        Err(r) => println!("seed {seed}: tail refused: {r}"),
    }
    let mut dynamic = Vec::new();
    for (key, e) in keyed {
        match e {
            Ok(e) => dynamic.push((key, truth_of(key), e.value, e.lo, e.hi)),
            Err(r) => println!(
                "seed {seed}: {key}: truth {:.5e}, refused: {}",
                truth_of(key),
                r.why
            ),
        }
    }
    let senses = (
        id.rotor
            .as_ref()
            .ok()
            .map(|r| (r.lat.reversed, r.lon.reversed)),
        id.tail.as_ref().ok().map(|t| t.reversed),
    );
    assert!(!v.reversed, "seed {seed}: the base's sense is the truth's");
    let mut rows = vec![
        ("z_col", truth.z_col, v.z_col.value, v.z_col.lo, v.z_col.hi),
        ("col_s", truth.col_s, v.col_s.value, v.col_s.lo, v.col_s.hi),
    ];
    let ground_refused = match v.ground_effect {
        Ok((col_ge, z_ge)) => {
            rows.push(("col_ge", truth.col_ge, col_ge.value, col_ge.lo, col_ge.hi));
            rows.push(("z_ge", truth.z_ge, z_ge.value, z_ge.lo, z_ge.hi));
            None
        }
        Err(r) => Some(r.to_string()),
    };
    Case {
        seed,
        class: result.airframe.class.name(),
        rows,
        ground_refused,
        dynamic,
        senses,
    }
}

/// Identifies `dir`'s capture again over `base` with its pedal configured the other way round:
/// the tail fit must find the pedal reversed (and the patch flip it), with the same feedforward.
fn flipped_pedal(
    seed: u64,
    dir: &std::path::Path,
    base: &nav_daemon::settings::Settings,
    truth_k_r: f64,
) {
    let mut flipped = base.clone();
    flipped.ekf.params.pwm_reversed[3] = !flipped.ekf.params.pwm_reversed[3];
    let id_flipped =
        nav_daemon::identify::identify(&[dir.join("link.cap")], &flipped).expect("identify");
    let tail_flipped = id_flipped
        .tail
        .as_ref()
        .unwrap_or_else(|r| panic!("seed {seed}: {r}"));
    assert!(
        tail_flipped.reversed,
        "seed {seed}: a flipped pedal not found"
    );
    let patch = nav_daemon::identify::patch_toml(&id_flipped, &flipped);
    assert!(
        patch.contains("pwm_reversed") && patch.contains("ped"),
        "seed {seed}: {patch}"
    );
    let k_flipped = tail_flipped
        .rate_gain
        .clone()
        .expect("gyro")
        .unwrap_or_else(|r| panic!("seed {seed}: {r}"));
    assert!(
        (k_flipped.value - truth_k_r).abs() < 0.02 * truth_k_r,
        "seed {seed}: {k_flipped:?}"
    );
}

#[test]
fn the_vertical_channel_is_identified_within_its_intervals_on_every_airframe_class() {
    // Seeds 1, 2, 3: the paper airframe, an X-Cell class, the heavy class.
    let cases: Vec<Case> = [1, 2, 3].map(identify_seed).into_iter().collect();
    for c in &cases {
        println!("seed {} senses {:?}", c.seed, c.senses);
        for (key, truth, value, lo, hi) in &c.dynamic {
            println!(
                "seed {} ({}): {key}: truth {truth:.5e}, identified {value:.5e} [{lo:.5e}, {hi:.5e}]{}",
                c.seed,
                c.class,
                if (*lo..=*hi).contains(truth) { "" } else { "  OUTSIDE" }
            );
        }
    }
    // The tail gyro's feedforward within 2 % of the truth on every airframe, and the pedal's sense
    // found as the truth's (the base is wired as the truth here). No interval is asserted: over
    // nine airframes (the ignored campaign below) the feedforward's held the truth on 5 of 9, the
    // others less (docs/identification.md's table), so none of these keys goes into the patch.
    for c in &cases {
        assert_eq!(c.senses.1, Some(false), "seed {}: pedal sense", c.seed);
        let k = c
            .dynamic
            .iter()
            .find(|r| r.0 == "tail_gyro_rate_gain_us_per_radps")
            .unwrap_or_else(|| panic!("seed {}: K_r not identified", c.seed));
        assert!(
            (k.2 - k.1).abs() < 0.02 * k.1,
            "seed {}: K_r {k:?} off by more than 2 %",
            c.seed
        );
    }
    let mut inside = 0;
    let mut total = 0;
    for c in &cases {
        for (key, truth, value, lo, hi) in &c.rows {
            let ok = (*lo..=*hi).contains(truth);
            println!(
                "seed {} ({}): {key}: truth {truth:.5}, identified {value:.5} [{lo:.5}, {hi:.5}]{}",
                c.seed,
                c.class,
                if ok { "" } else { "  OUTSIDE" }
            );
            inside += usize::from(ok);
            total += 1;
            // Informative, not vacuous: narrower than a tenth of the value (the family's classes
            // differ by 20-30 %).
            assert!(
                hi - lo < 0.1 * truth.abs(),
                "seed {} {key}: interval [{lo}, {hi}] wider than a tenth of the value {truth}",
                c.seed
            );
        }
    }
    assert_eq!(inside, total, "every truth inside its 95 % interval");
    for c in &cases {
        // Either identified within its interval (above) or refused for the height reference.
        if let Some(why) = &c.ground_refused {
            println!("seed {}: {why}", c.seed);
            assert!(
                why.contains("height near the ground is known to"),
                "seed {}: {why}",
                c.seed
            );
        }
    }
}

/// The longer campaign (`cargo test -p heli-sim --test identify -- --ignored --nocapture`): seeds
/// 1-9 (three of each class): every identified key's coverage (truth inside the 95 % interval)
/// printed per key (docs/identification.md reports them: below the ≥ 90 % an honest interval
/// needs, which is why none of these keys is patched); asserted, on every airframe, what holds:
/// the pedal's sense found and the tail gyro's feedforward within 2 %.
#[test]
#[ignore]
fn campaign_coverage_over_nine_airframes() {
    let cases: Vec<Case> = (1..=9).map(identify_seed).collect();
    let mut per_key: Vec<(&'static str, usize, usize)> = Vec::new();
    for c in &cases {
        assert_eq!(c.senses.1, Some(false), "seed {}: pedal sense", c.seed);
        for (key, truth, value, lo, hi) in &c.dynamic {
            let inside = usize::from((*lo..=*hi).contains(truth));
            println!(
                "seed {} ({}): {key}: truth {truth:.4e}, identified {value:.4e} [{lo:.4e}, {hi:.4e}]",
                c.seed, c.class
            );
            if *key == "tail_gyro_rate_gain_us_per_radps" {
                assert!(
                    (value - truth).abs() < 0.02 * truth,
                    "seed {}: K_r {value}",
                    c.seed
                );
            }
            match per_key.iter_mut().find(|k| k.0 == *key) {
                Some(k) => {
                    k.1 += inside;
                    k.2 += 1;
                }
                None => per_key.push((key, inside, 1)),
            }
        }
    }
    for (key, inside, n) in &per_key {
        println!("coverage {key}: {inside} of {n}");
    }
}
