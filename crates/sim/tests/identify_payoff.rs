//! Does identification pay? (issue 13, item 4; docs/identification.md, "Does it pay?").
//!
//! Per airframe (seeds 1, 2, 3: one of each class of the family, the truth perturbed from the
//! class's nominal as every flight's is) the identification flight is flown and
//! `nav-daemon identify`'s code fits its `link.cap` over the flight's own `daemon.toml` (BASE).
//! Then flights **not used for the fit** are flown on the same airframe truth: the same seed (the
//! simulator draws the truth's perturbation, the sensors' installation and the world from the
//! seed: a seed is one airframe), but other scenarios, another pilot path and the scenarios' 20
//! km/h of gusts instead of the identification flight's calm day. Each of `forward` (nominal
//! flight), `gps-degraded` (GPS at 0.1 Hz from 30 s) and `gyro-failure` (every gyro reads 0 from
//! 60 s) is flown with
//!
//! - **paper**: the helicopter model, the daemon configured with the shipped paper file
//!   (`config/paper-heli.toml`, its `[magnetometer]` the flight's calibration): the "before" of a
//!   user who has not entered his airframe;
//! - **base**: the helicopter model over BASE (the flown class's nominal values and conventions:
//!   what an owner who entered his airframe's nominal parameters has; the truth is those perturbed);
//! - **patched**: the helicopter model over BASE with `patch.toml`'s keys;
//! - **kinematic**: the strapdown baseline over BASE;
//! - **base, replayed**, **base + patch, replayed** (without its magnetometer keys) and **base +
//!   patch with magnetometer, replayed**: the base flight's pin capture replayed
//!   (`heli_sim::replay`) with BASE and with BASE + patch: these flights write the
//!   installation's `[magnetometer]` over any config (`FlightOptions::mag_calibration` at its
//!   default, as the paper file's column needs), so only a replay carries the patch's
//!   soft and hard iron; BASE replayed is the control (it should give the base flight's figures).
//!
//! It prints the table docs/identification.md carries. Run:
//! `cargo test --release -p heli-sim --test identify_payoff -- --ignored --nocapture`.

use std::path::{Path, PathBuf};

use heli_ekf::process::ProcessModel;
use heli_sim::flight::{fly, FlightOptions};
use heli_sim::scenario::Scenario;

/// The airframes: one of each class (paper, X-Cell, heavy).
const SEEDS: [u64; 3] = [1, 2, 3];

/// The GPS thinning's start in `gps-degraded`, s (crates/sim/src/scenario.rs).
const GPS_THINNED_FROM_S: f64 = 30.0;
/// The gyros' failure in `gyro-failure`, s (crates/sim/src/scenario.rs).
const GYROS_LOST_FROM_S: f64 = 60.0;

/// The daemon configurations compared.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Column {
    Paper,
    Base,
    Patched,
    Kinematic,
    BaseReplayed,
    PatchedNoMagReplayed,
    PatchedReplayed,
}

/// The columns flown.
const FLOWN: [Column; 4] = [
    Column::Paper,
    Column::Base,
    Column::Patched,
    Column::Kinematic,
];

/// The table's columns.
const COLUMNS: [Column; 7] = [
    Column::Paper,
    Column::Base,
    Column::Patched,
    Column::Kinematic,
    Column::BaseReplayed,
    Column::PatchedNoMagReplayed,
    Column::PatchedReplayed,
];

impl Column {
    fn name(self) -> &'static str {
        match self {
            Column::Paper => "paper file",
            Column::Base => "base",
            Column::Patched => "base + patch",
            Column::Kinematic => "kinematic",
            Column::BaseReplayed => "base, replayed",
            Column::PatchedNoMagReplayed => "base + patch, replayed",
            Column::PatchedReplayed => "base + patch with magnetometer, replayed",
        }
    }
}

/// One flight's figures: horizontal position RMS (m), roll and pitch RMS (°), over the window
/// that matters for its scenario (after the GPS thinning, after the gyros' loss, or after 5 s).
#[derive(Clone, Copy, Debug)]
struct Figures {
    pos_h_m: f64,
    roll_deg: f64,
    pitch_deg: f64,
}

fn shipped_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper-heli.toml")
}

/// `base` with every `key = value` of `patch` set in its section (replacing the base's line, or
/// added under the section's header): one file, because a flight takes one `--config`. Checked
/// against the daemon's own layering (`load_layers([base, patch])`) by the caller.
fn merge(base: &str, patch: &str) -> String {
    let mut lines: Vec<String> = base.lines().map(str::to_owned).collect();
    let mut section = String::new();
    for raw in patch.lines() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        if line.starts_with('[') {
            section = line.to_owned();
            continue;
        }
        let Some((key, _)) = line.split_once('=') else {
            continue;
        };
        let key = key.trim();
        let header = lines
            .iter()
            .position(|l| l.split('#').next().unwrap_or("").trim() == section)
            .unwrap_or_else(|| {
                lines.push(section.clone());
                lines.len() - 1
            });
        let end = lines[header + 1..]
            .iter()
            .position(|l| l.trim_start().starts_with('['))
            .map_or(lines.len(), |i| header + 1 + i);
        let existing = (header + 1..end).find(|&i| {
            let l = lines[i].trim_start();
            l.strip_prefix(key)
                .is_some_and(|rest| rest.trim_start().starts_with('='))
        });
        match existing {
            Some(i) => lines[i] = line.to_owned(),
            None => lines.insert(header + 1, line.to_owned()),
        }
    }
    lines.join("\n") + "\n"
}

/// `patch` without the keys of `section` (its header, e.g. `[magnetometer]`).
fn without_section(patch: &str, section: &str) -> String {
    let mut inside = false;
    let mut out = String::new();
    for line in patch.lines() {
        let t = line.trim();
        if t.starts_with('[') {
            inside = t == section;
        }
        if !inside {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

fn figures(dir: &Path, from_s: f64) -> Figures {
    let m = heli_report::metrics_with(
        dir,
        &heli_report::MetricsOptions {
            estimation_start_s: from_s,
            ..heli_report::MetricsOptions::default()
        },
    )
    .unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let e = m.estimation_error;
    Figures {
        pos_h_m: e.pos_h_rms_m,
        roll_deg: e.roll_rms_deg,
        pitch_deg: e.pitch_rms_deg,
    }
}

struct Airframe {
    seed: u64,
    class: String,
    patch: String,
    /// (scenario, column, figures)
    rows: Vec<(Scenario, Column, Figures)>,
}

fn measure(seed: u64, root: &Path) -> Airframe {
    // The identification flight and its fit over its own daemon.toml.
    let ident_dir = root.join(format!("s{seed}-identification"));
    let scenario = Scenario::Identification;
    let opts = FlightOptions::new(
        scenario,
        scenario.default_duration_s(),
        ProcessModel::Helicopter,
        seed,
        &ident_dir,
    );
    let result = fly(&opts, |_| {}).expect("identification flight");
    let class = result.airframe.class.name().to_owned();
    let base_path = ident_dir.join("daemon.toml");
    let base =
        nav_daemon::settings::load_layers(std::slice::from_ref(&base_path), None).expect("base");
    let id =
        nav_daemon::identify::identify(&[ident_dir.join("link.cap")], &base).expect("identify");
    let patch = nav_daemon::identify::patch_toml(&id, &base);
    let patch_path = ident_dir.join("patch.toml");
    std::fs::write(&patch_path, &patch).expect("patch.toml");
    let base_text = std::fs::read_to_string(&base_path).expect("daemon.toml");
    let merged_path = ident_dir.join("patched.toml");
    std::fs::write(&merged_path, merge(&base_text, &patch)).expect("patched.toml");
    // The patch without its [magnetometer] keys: what a flight over `patched.toml` flies.
    let no_mag_path = ident_dir.join("patched-no-mag.toml");
    std::fs::write(
        &no_mag_path,
        merge(&base_text, &without_section(&patch, "[magnetometer]")),
    )
    .expect("patched-no-mag.toml");
    // The merged file is what the daemon's layering gives.
    let layered = nav_daemon::settings::load_layers(&[base_path.clone(), patch_path], None)
        .expect("base + patch");
    let merged = nav_daemon::settings::load_layers(std::slice::from_ref(&merged_path), None)
        .expect("patched.toml");
    assert_eq!(
        format!("{:?}{:?}{:?}", layered.ekf, layered.measure, layered.pedal),
        format!("{:?}{:?}{:?}", merged.ekf, merged.measure, merged.pedal),
        "seed {seed}: the merged patch differs from the layered one"
    );

    let mut rows = Vec::new();
    for scenario in [
        Scenario::Forward,
        Scenario::GpsDegraded,
        Scenario::GyroFailure,
    ] {
        let from_s = match scenario {
            Scenario::GpsDegraded => GPS_THINNED_FROM_S,
            Scenario::GyroFailure => GYROS_LOST_FROM_S,
            _ => 5.0,
        };
        for column in FLOWN {
            let dir = root.join(format!("s{seed}-{}-{column:?}", scenario.name()));
            let (model, config) = match column {
                Column::Paper => (ProcessModel::Helicopter, Some(shipped_config())),
                Column::Base => (ProcessModel::Helicopter, None),
                Column::Patched => (ProcessModel::Helicopter, Some(merged_path.clone())),
                Column::Kinematic => (ProcessModel::Kinematic, None),
                Column::BaseReplayed | Column::PatchedNoMagReplayed | Column::PatchedReplayed => {
                    unreachable!("replayed")
                }
            };
            let mut opts =
                FlightOptions::new(scenario, scenario.default_duration_s(), model, seed, &dir);
            opts.config = config;
            fly(&opts, |_| {}).unwrap_or_else(|e| panic!("seed {seed} {scenario:?}: {e}"));
            rows.push((scenario, column, figures(&dir, from_s)));
            if column == Column::Base {
                // Same airframe, same installation: the flight's own daemon.toml is BASE.
                let flown = std::fs::read_to_string(dir.join("daemon.toml")).expect("daemon.toml");
                assert_eq!(flown, base_text, "seed {seed}: not the identified airframe");
                // These flights write the installation's [magnetometer] over any config, so the
                // patch's magnetometer keys reach the filter only in a replay of the flight's
                // pins (open loop: the scenarios' pilot flies on the truth), with BASE as the
                // replay's control.
                for (column, config) in [
                    (Column::BaseReplayed, base_path.clone()),
                    (Column::PatchedNoMagReplayed, no_mag_path.clone()),
                    (Column::PatchedReplayed, merged_path.clone()),
                ] {
                    let out = root.join(format!("s{seed}-{}-{column:?}", scenario.name()));
                    let mut o = heli_sim::replay::ReplayOptions::new(dir.join("pins.cap"), &out);
                    o.config = Some(config);
                    o.model = Some(ProcessModel::Helicopter);
                    o.truth = Some(dir.join("truth.csv"));
                    heli_sim::replay::replay_capture(&o)
                        .unwrap_or_else(|e| panic!("seed {seed} {scenario:?} replay: {e}"));
                    rows.push((scenario, column, figures(&out, from_s)));
                    let _ = std::fs::remove_dir_all(&out);
                }
            }
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
    let _ = std::fs::remove_dir_all(&ident_dir);
    Airframe {
        seed,
        class,
        patch,
        rows,
    }
}

/// A table row: its label, the scenario it is read from and the figure.
type Row = (&'static str, Scenario, fn(&Figures) -> f64);

fn get(a: &Airframe, s: Scenario, c: Column) -> Figures {
    a.rows
        .iter()
        .find(|(rs, rc, _)| *rs == s && *rc == c)
        .map(|r| r.2)
        .expect("row")
}

#[test]
#[ignore = "30 flights, 27 replays, 3 identifications: ~3.5 min in release; prints docs/identification.md's table"]
fn identification_pays() {
    let root = std::env::temp_dir().join(format!("heli-sim-payoff-{}", std::process::id()));
    let airframes: Vec<Airframe> = std::thread::scope(|s| {
        let handles: Vec<_> = SEEDS
            .iter()
            .map(|&seed| {
                let root = &root;
                s.spawn(move || measure(seed, root))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("airframe"))
            .collect()
    });
    let _ = std::fs::remove_dir_all(&root);

    for a in &airframes {
        println!(
            "seed {} ({}): patch.toml\n{}",
            a.seed,
            a.class,
            a.patch.trim_end()
        );
    }
    let head = COLUMNS.map(Column::name).join(" | ");
    println!("\n| seed (class) | figure | {head} |\n|---|---|---:|---:|---:|---:|---:|---:|---:|");
    let rows: [Row; 5] = [
        ("forward: position h RMS, m", Scenario::Forward, |f| {
            f.pos_h_m
        }),
        ("forward: roll / pitch RMS, °", Scenario::Forward, |f| {
            f.roll_deg
        }),
        (
            "GPS 0.1 Hz (from 30 s): position h RMS, m",
            Scenario::GpsDegraded,
            |f| f.pos_h_m,
        ),
        (
            "gyros lost (from 60 s): roll RMS, °",
            Scenario::GyroFailure,
            |f| f.roll_deg,
        ),
        (
            "gyros lost (from 60 s): pitch RMS, °",
            Scenario::GyroFailure,
            |f| f.pitch_deg,
        ),
    ];
    for a in &airframes {
        for (label, scenario, value) in rows {
            let cells: Vec<String> = COLUMNS
                .iter()
                .map(|&c| {
                    let f = get(a, scenario, c);
                    if label.contains("roll / pitch") {
                        format!("{:.2} / {:.2}", f.roll_deg, f.pitch_deg)
                    } else {
                        format!("{:.2}", value(&f))
                    }
                })
                .collect();
            println!(
                "| {} ({}) | {label} | {} |",
                a.seed,
                a.class,
                cells.join(" | ")
            );
        }
    }
    println!("\nAgainst the issue's goals (patched column):");
    for a in &airframes {
        let g = get(a, Scenario::GyroFailure, Column::Patched);
        let p = get(a, Scenario::GpsDegraded, Column::Patched).pos_h_m;
        let k = get(a, Scenario::GpsDegraded, Column::Kinematic).pos_h_m;
        println!(
            "seed {} ({}): gyros lost roll {:.2}°, pitch {:.2}° (goal ≤ 2°): {}; GPS 0.1 Hz position {:.2} m = {:.2}× the kinematic's {:.2} m (goal ≤ 0.5×): {}",
            a.seed,
            a.class,
            g.roll_deg,
            g.pitch_deg,
            if g.roll_deg <= 2.0 && g.pitch_deg <= 2.0 { "met" } else { "not met" },
            p,
            p / k,
            k,
            if p <= 0.5 * k { "met" } else { "not met" },
        );
    }
}
