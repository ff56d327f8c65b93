//! `heli-sim campaign` end to end, through the binary as a user or a job array runs it, on short
//! real flights (16 s: the skids and the take-off; the figures do not matter here, their bytes do):
//! one run on one thread, one on two, the same campaign as two shards merged — every file of the
//! report identical between the three — the merge's refusals, and the arguments' errors.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

const BIN: &str = env!("CARGO_BIN_EXE_heli-sim");

fn shipped_airframe() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/paper-heli.toml")
        .display()
        .to_string()
}

/// Two scenarios × (the seeds' draws, the shipped file's airframe) × two seeds, helicopter model.
fn campaign_args() -> Vec<String> {
    [
        "campaign",
        "--scenarios",
        "hover,takeoff-landing",
        "--seeds",
        "2..3",
        "--models",
        "helicopter",
        "--duration",
        "16",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([
        "--airframes".into(),
        format!("drawn,{}", shipped_airframe()),
    ])
    .collect()
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("heli-sim-campaign-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn heli_sim(args: &[String]) -> (bool, String, String) {
    let out = Command::new(BIN).args(args).output().expect("run heli-sim");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn run(extra: &[&str], out: &Path) -> String {
    let mut args = campaign_args();
    args.extend(extra.iter().map(|s| s.to_string()));
    args.extend(["--out".into(), out.display().to_string()]);
    let (ok, stdout, stderr) = heli_sim(&args);
    assert!(ok, "heli-sim {args:?}: {stderr}");
    stdout
}

/// Every file under `dir` but `throughput.json` (wall time: not part of the report), by path.
fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(dir).expect("read dir").flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else if p.file_name().is_some_and(|n| n != "throughput.json") {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

struct Runs {
    one_thread: PathBuf,
    two_threads: PathBuf,
    shards: [PathBuf; 2],
    merged: PathBuf,
    one_thread_stdout: String,
}

/// The campaign flown four ways (16 flights in all), once for every test here.
fn runs() -> &'static Runs {
    static RUNS: OnceLock<Runs> = OnceLock::new();
    RUNS.get_or_init(|| {
        let one_thread = out_dir("threads1");
        let one_thread_stdout = run(&["--threads", "1"], &one_thread);
        let two_threads = out_dir("threads2");
        run(&["--threads", "2"], &two_threads);
        let shards = [out_dir("shard0"), out_dir("shard1")];
        for (k, dir) in shards.iter().enumerate() {
            let stdout = run(&["--threads", "1", "--shard", &format!("{k}/2")], dir);
            assert!(stdout.contains("campaign merge"), "{stdout}");
        }
        let merged = out_dir("merged");
        let (ok, stdout, stderr) = heli_sim(&[
            "campaign".into(),
            "merge".into(),
            shards[1].display().to_string(),
            shards[0].display().to_string(),
            "--out".into(),
            merged.display().to_string(),
        ]);
        assert!(ok, "merge: {stderr}");
        assert!(
            stdout.contains("merged 2 shards: 8 flights, 0 failed"),
            "{stdout}"
        );
        Runs {
            one_thread,
            two_threads,
            shards,
            merged,
            one_thread_stdout,
        }
    })
}

const REPORT: [&str; 6] = [
    "report.md",
    "report.csv",
    "report.json",
    "flights.csv",
    "plots/hover.svg",
    "plots/takeoff-landing.svg",
];

#[test]
fn two_shards_merge_to_the_one_shard_report_byte_for_byte() {
    let r = runs();
    let (whole, merged) = (tree(&r.one_thread), tree(&r.merged));
    for name in REPORT {
        assert!(whole.contains_key(name), "{name} missing");
    }
    // Every file: the report, the flights' results, the manifest.
    assert_eq!(
        whole.keys().collect::<Vec<_>>(),
        merged.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &whole {
        assert!(merged[name] == *bytes, "{name} differs after the merge");
    }
    // A shard alone has its flights' results and no report; the two split the eight flights.
    let counts: Vec<usize> = r
        .shards
        .iter()
        .map(|d| {
            assert!(!d.join("report.md").exists());
            tree(d).keys().filter(|k| k.starts_with("flights/")).count()
        })
        .collect();
    assert_eq!(counts, [4, 4]);
}

#[test]
fn one_thread_and_two_threads_write_the_same_report() {
    let r = runs();
    let (one, two) = (tree(&r.one_thread), tree(&r.two_threads));
    assert_eq!(one.len(), two.len());
    for (name, bytes) in &one {
        assert!(
            two[name] == *bytes,
            "{name} differs between 1 and 2 threads"
        );
    }
    let t: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(r.two_threads.join("throughput.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(t["threads"], 2);
    assert_eq!(t["simulated_s"], 8.0 * 16.0);
    assert!(t["simulated_s_per_wall_s_per_core"].as_f64().unwrap() > 0.0);
}

#[test]
fn the_report_has_every_flight_and_a_campaign_flight_is_the_fly_flight() {
    let r = runs();
    let md = std::fs::read_to_string(r.one_thread.join("report.md")).unwrap();
    assert!(
        md.starts_with(
            "# Campaign: 8 flights (2 scenarios × 2 airframes × 1 models × 2 seeds), 0 failed"
        ),
        "{md}"
    );
    assert!(
        r.one_thread_stdout.contains("per core"),
        "{}",
        r.one_thread_stdout
    );
    for scenario in ["hover", "takeoff-landing"] {
        let head = format!("#### {scenario} (16 s, seeds 2, 3: mean ± 95 % CI / worst (seed))");
        assert!(md.contains(&head), "{md}");
        let svg =
            std::fs::read_to_string(r.one_thread.join(format!("plots/{scenario}.svg"))).unwrap();
        let doc = roxmltree::Document::parse(&svg).expect("well-formed SVG");
        // A box per column in each panel that has numbers.
        let boxes = doc
            .descendants()
            .filter(|n| n.has_tag_name("rect") && n.attribute("fill") == Some("#9ecae1"))
            .count();
        assert!(
            boxes >= 2 * 8 && boxes % 2 == 0,
            "{scenario}: {boxes} boxes"
        );
    }
    assert!(
        md.contains("| metric | drawn · helicopter | paper-heli · helicopter |"),
        "{md}"
    );
    assert_eq!(
        md.matches("| flights flown / failed | 2 / 0 | 2 / 0 |")
            .count(),
        2,
        "{md}"
    );
    // The JSON's intervals hold their means, and the worst seed is one of the two.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r.one_thread.join("report.json")).unwrap())
            .unwrap();
    let mut checked = 0;
    for s in report["scenarios"].as_array().unwrap() {
        for g in s["groups"].as_array().unwrap() {
            let m = &g["metrics"]["estimation_error.pos_h_rms_m"];
            let (lo, mean, hi) = (
                m["ci95"][0].as_f64().unwrap(),
                m["mean"].as_f64().unwrap(),
                m["ci95"][1].as_f64().unwrap(),
            );
            assert!(lo < mean && mean < hi, "{m}");
            assert!([2, 3].contains(&m["worst_seed"].as_u64().unwrap()), "{m}");
            checked += 1;
        }
    }
    assert_eq!(checked, 4);
    // A campaign's flight is `fly`'s: the file airframe's hover at seed 3, flown alone.
    let dir = out_dir("fly");
    let (ok, _, stderr) = heli_sim(
        &[
            "fly",
            "--scenario",
            "hover",
            "--seed",
            "3",
            "--duration",
            "16",
            "--airframe",
            &shipped_airframe(),
            "--out",
            &dir.display().to_string(),
        ]
        .map(String::from),
    );
    assert!(ok, "{stderr}");
    let fly: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let record: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            r.one_thread
                .join("flights/hover/paper-heli/helicopter/seed-3.json"),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(record["report"], fly);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn merge_refuses_missing_duplicate_and_foreign_shards() {
    let r = runs();
    let merge = |dirs: &[&Path]| {
        let mut args = vec!["campaign".to_string(), "merge".into()];
        args.extend(dirs.iter().map(|d| d.display().to_string()));
        args.extend(["--out".into(), out_dir("refused").display().to_string()]);
        let (ok, _, stderr) = heli_sim(&args);
        assert!(!ok, "merged {dirs:?}");
        stderr
    };
    let [s0, s1] = &r.shards;
    let e = merge(&[s0]);
    assert!(
        e.contains("4 flights of the campaign are in no shard given")
            && e.contains("refusing to merge"),
        "{e}"
    );
    let e = merge(&[s0, s1, s0]);
    assert!(
        e.contains("is in both") && e.contains("refusing to merge"),
        "{e}"
    );
    // Another campaign: the same lists, 2 s flights.
    let other = out_dir("other");
    let mut args = campaign_args();
    let k = args.iter().position(|a| a == "16").unwrap();
    args[k] = "2".into();
    args.extend([
        "--shard".into(),
        "1/2".into(),
        "--out".into(),
        other.display().to_string(),
    ]);
    let (ok, _, stderr) = heli_sim(&args);
    assert!(ok, "{stderr}");
    let e = merge(&[s0, &other]);
    assert!(
        e.contains("shards of different campaigns (their scenarios (or their durations) differ)"),
        "{e}"
    );
    // A shard that did not finish (no manifest).
    let e = merge(&[s0, &out_dir("empty")]);
    assert!(e.contains("no manifest"), "{e}");
    let _ = std::fs::remove_dir_all(&other);
}

#[test]
fn bad_arguments_are_refused_naming_the_argument() {
    let out = out_dir("bad").display().to_string();
    for (args, named) in [
        (vec!["--seeds", "5..2"], "--seeds"),
        (vec!["--seeds", "1,x"], "--seeds"),
        (vec!["--seeds", "1", "--shard", "2/2"], "--shard"),
        (vec!["--seeds", "1", "--shard", "one/2"], "--shard"),
        (
            vec!["--seeds", "1", "--scenarios", "hover,hovr"],
            "--scenarios",
        ),
        (vec!["--seeds", "1", "--models", "ekf2"], "--models"),
        (
            vec!["--seeds", "1", "--airframes", "/nonexistent/heli.toml"],
            "--airframes: /nonexistent/heli.toml",
        ),
        (vec!["--scenarios", "hover"], "--seeds"),
    ] {
        let mut all = vec!["campaign".to_string()];
        all.extend(args.iter().map(|s| s.to_string()));
        all.extend(["--out".into(), out.clone()]);
        let (ok, _, stderr) = heli_sim(&all);
        assert!(!ok && stderr.contains(named), "{args:?}: {stderr}");
    }
}
