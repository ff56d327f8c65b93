//! `heli-sim campaign`: many closed-loop flights (both halves, as `fly` flies them) on every core,
//! merged into one report per scenario — each metric's mean, 95 % confidence interval of the mean
//! and worst seed, as CSV, JSON, markdown and SVG box plots — and the same campaign cut into
//! shards for a scheduler's job array (Slurm array jobs, Kubernetes indexed Jobs), merged back
//! into the report one run would have written, bit for bit.
//!
//! *Determinism.* A flight depends only on its key (scenario, airframe, model, seed): its world,
//! airframe draw, sensors and noise all come from the seed. Flights run on a rayon pool whose
//! indexed `collect` keeps key order, results are written one file per key, and the report is
//! always built from those files read back in key order ([`collect`]) — by a whole run and by a
//! merge alike — so neither the thread count, nor the order in which flights finish, nor the cut
//! into shards can reach a byte of the report. What does depend on them, the wall time, goes to
//! `throughput.json` only.
//!
//! *Layout of an output directory* (a run's, a shard's or a merge's):
//!
//! | file | what |
//! |---|---|
//! | `manifest.json` | the campaign's [`Description`], the shard, its keys; written last (a shard killed half-way has none and is refused by a merge) |
//! | `flights/<scenario>/<airframe>/<model>/seed-N.json` | one flight's result: its `report.json`, or the error that stopped it |
//! | `throughput.json` | simulated seconds per wall second, per core (not deterministic: not part of the report) |
//! | `report.md`, `report.csv`, `report.json`, `flights.csv`, `plots/<scenario>.svg` | the report (a whole campaign only: a run of shard 0/1, or a merge) |
//!
//! Each flight's own outputs (CSV, captures, plots) go to `flights/…/seed-N/` and are deleted once
//! its result is written, unless `--keep-flights`.

mod report;
mod spec;
mod svg;

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::compare::fly_report;
use crate::flight::FlightOptions;

pub use report::{write_report, REPORT_FILES};
pub use spec::{
    fnv1a64, parse_seeds, AirframeEntry, CampaignSpec, Description, Key, ScenarioEntry, Shard,
    SpecArgs, DRAWN, FORMAT,
};

/// The manifest's file name.
pub const MANIFEST: &str = "manifest.json";
/// The throughput file's name.
pub const THROUGHPUT: &str = "throughput.json";

/// Why a campaign (or a merge) stopped. A flight that fails does not stop it: it is a
/// [`FlightRecord`] with an error.
#[derive(Debug)]
pub enum CampaignError {
    /// A command-line argument is malformed.
    Argument {
        /// The argument (`--seeds`, `--shard`, …).
        name: &'static str,
        /// What was given.
        given: String,
        /// What was expected.
        expected: String,
    },
    /// An `--airframes` file could not be read or is not a configuration.
    Airframe {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// A file could not be read or written.
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The thread pool could not be built.
    ThreadPool(String),
    /// A shard's manifest is missing or malformed.
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// A flight's result file is missing, malformed or not the key's.
    FlightFile {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// Two shards are of different campaigns.
    DifferentCampaigns {
        /// The first shard's directory.
        first: PathBuf,
        /// The other's.
        other: PathBuf,
        /// The first field of the description in which they differ.
        field: &'static str,
    },
    /// A key is in two shards.
    DuplicateKey {
        /// The key.
        key: String,
        /// The first shard that has it.
        first: PathBuf,
        /// The second.
        second: PathBuf,
    },
    /// Keys of the campaign are in no shard.
    MissingKeys {
        /// How many.
        count: usize,
        /// The first few.
        first: Vec<String>,
    },
    /// `merge` was given no directory.
    NoShards,
}

impl std::fmt::Display for CampaignError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Argument {
                name,
                given,
                expected,
            } => write!(f, "{name}: expected {expected}, found {given:?}"),
            Self::Airframe { path, why } => write!(f, "--airframes: {}: {why}", path.display()),
            Self::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Self::ThreadPool(why) => write!(f, "--threads: cannot start the pool: {why}"),
            Self::Manifest { path, why } => write!(f, "{}: {why}", path.display()),
            Self::FlightFile { path, why } => write!(f, "{}: {why}", path.display()),
            Self::DifferentCampaigns {
                first,
                other,
                field,
            } => write!(
                f,
                "{} and {} are shards of different campaigns (their {field} differ): refusing to merge",
                first.display(),
                other.display()
            ),
            Self::DuplicateKey { key, first, second } => write!(
                f,
                "flight {key} is in both {} and {}: refusing to merge (each shard once)",
                first.display(),
                second.display()
            ),
            Self::MissingKeys { count, first } => write!(
                f,
                "{count} flights of the campaign are in no shard given (first: {}): refusing to merge",
                first.join(", ")
            ),
            Self::NoShards => write!(f, "merge: no shard directory given"),
        }
    }
}

impl std::error::Error for CampaignError {}

fn io(path: &Path) -> impl Fn(std::io::Error) -> CampaignError + '_ {
    move |source| CampaignError::Io {
        path: path.to_owned(),
        source,
    }
}

/// One flight's result: `flights/<key>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightRecord {
    /// Scenario name.
    pub scenario: String,
    /// Airframe name (`drawn` or the file's).
    pub airframe: String,
    /// Model name.
    pub model: String,
    /// Seed.
    pub seed: u64,
    /// Simulated seconds.
    pub duration_s: f64,
    /// The flight's `report.json`, if it flew.
    pub report: Option<Value>,
    /// Why it did not (its error, or its panic's message), output directory shown as `OUT`.
    pub error: Option<String>,
}

/// A shard's manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The campaign.
    pub campaign: Description,
    /// Which shard.
    pub shard: Shard,
    /// Its keys' labels, in key order.
    pub keys: Vec<String>,
}

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// This shard ([`Shard::ALL`]: the whole campaign, and its report).
    pub shard: Shard,
    /// Worker threads (`None`: one per core).
    pub threads: Option<usize>,
    /// Output directory.
    pub out_dir: PathBuf,
    /// Keep each flight's own outputs.
    pub keep_flights: bool,
    /// Draw the progress bar (on stderr, and only if it is a terminal).
    pub progress: bool,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Flights flown by this shard.
    pub flights: usize,
    /// Of which failed.
    pub failed: usize,
    /// Worker threads.
    pub threads: usize,
    /// Simulated seconds of the flights that flew.
    pub simulated_s: f64,
    /// Wall time, s.
    pub wall_s: f64,
    /// CPU time of the flights, s (Linux; `None` elsewhere).
    pub cpu_s: Option<f64>,
    /// The report's markdown (a whole campaign only).
    pub report_md: Option<String>,
}

impl RunSummary {
    /// Simulated seconds per wall second per worker thread.
    pub fn per_core(&self) -> f64 {
        self.simulated_s / (self.wall_s * self.threads as f64)
    }
}

/// One flight's times, for the throughput.
struct Flown {
    simulated_s: f64,
    wall_s: f64,
    cpu_s: Option<f64>,
    ok: bool,
}

/// One flight to fly, as a flyer sees it.
#[derive(Debug, Clone)]
pub struct Job {
    /// The key.
    pub key: Key,
    /// Its label.
    pub label: String,
    /// The flight (its `out_dir`: the flight's own directory).
    pub flight: FlightOptions,
}

/// Flies a [`Job`]; returns its `report.json` or why it failed. The progress callback hears the
/// simulated time.
pub type Flyer<'a> = dyn Fn(&Job, &mut dyn FnMut(f64)) -> Result<Value, String> + Sync + 'a;

/// The real flyer: the closed loop through both halves and the flight's report
/// ([`crate::compare::fly_report`], as `compare` flies).
pub fn fly_job(job: &Job, progress: &mut dyn FnMut(f64)) -> Result<Value, String> {
    fly_report(&job.flight, progress).map_err(|e| e.to_string())
}

fn flight_path(out: &Path, label: &str) -> PathBuf {
    out.join("flights").join(format!("{label}.json"))
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<(), CampaignError> {
    let mut text =
        serde_json::to_string_pretty(value).map_err(|e| io(path)(std::io::Error::other(e)))?;
    text.push('\n');
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    // Written beside and renamed: a reader never sees half a file.
    let tmp = path.with_extension("json.part");
    std::fs::write(&tmp, text).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// The calling thread's CPU time, s (Linux's `/proc/thread-self/schedstat`, ns on the CPU);
/// `None` elsewhere. A flight runs on one worker thread, so the difference over it is the flight's
/// CPU time whatever else the machine runs: the load-independent throughput figure.
fn thread_cpu_s() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns as f64 * 1e-9)
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    match (
        payload.downcast_ref::<&str>(),
        payload.downcast_ref::<String>(),
    ) {
        (Some(s), _) => (*s).to_owned(),
        (_, Some(s)) => s.clone(),
        _ => "(no message)".into(),
    }
}

/// Runs `opts.shard` of the campaign with the real flights ([`fly_job`]).
pub fn run(spec: &CampaignSpec, opts: &RunOptions) -> Result<RunSummary, CampaignError> {
    run_with(spec, opts, &fly_job)
}

/// Runs `opts.shard` of the campaign, each flight flown by `flyer` (the real one is [`fly_job`];
/// tests give others). A flight's error or panic is its result; only I/O on the campaign's own
/// files stops the run.
pub fn run_with(
    spec: &CampaignSpec,
    opts: &RunOptions,
    flyer: &Flyer,
) -> Result<RunSummary, CampaignError> {
    let d = &spec.description;
    let keys = opts.shard.select(&d.keys());
    let out = &opts.out_dir;
    std::fs::create_dir_all(out).map_err(io(out))?;
    // A manifest left by an earlier run would describe flights this run may not rewrite.
    match std::fs::remove_file(out.join(MANIFEST)) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(io(&out.join(MANIFEST))(e))
        }
        _ => {}
    }
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = opts.threads {
        builder = builder.num_threads(n);
    }
    let pool = builder
        .build()
        .map_err(|e| CampaignError::ThreadPool(e.to_string()))?;
    let threads = pool.current_num_threads();
    let total_ms: u64 = keys
        .iter()
        .map(|k| (d.scenarios[k.scenario].duration_s * 1e3) as u64)
        .sum();
    let bar = match opts.progress {
        true => ProgressBar::with_draw_target(Some(total_ms), ProgressDrawTarget::stderr()),
        false => ProgressBar::hidden(),
    };
    if let Ok(style) =
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {percent:>3}% eta {eta} · {msg}")
    {
        bar.set_style(style.progress_chars("#>."));
    }
    let (done, failed) = (AtomicUsize::new(0), AtomicUsize::new(0));
    let message =
        |done: usize, failed: usize| format!("{done}/{} flights, {failed} failed", keys.len());
    bar.set_message(message(0, 0));
    // Flights fly under the absolute path, and their errors show it as `OUT`: the record is the
    // same wherever the shard ran.
    let abs = out.canonicalize().map_err(io(out))?;
    let out_text = abs.display().to_string();
    let started = Instant::now();
    let flown: Vec<Flown> = pool.install(|| {
        keys.par_iter()
            .map(|key| {
                let label = d.label(key);
                let entry = &d.scenarios[key.scenario];
                let flight = FlightOptions {
                    baud: d.baud,
                    progress_every_s: 1.0,
                    airframe: spec.airframes[key.airframe],
                    ..FlightOptions::new(
                        spec.scenarios[key.scenario],
                        entry.duration_s,
                        spec.models[key.model],
                        key.seed,
                        abs.join("flights").join(&label),
                    )
                };
                let job = Job {
                    key: *key,
                    label,
                    flight,
                };
                let (t0, cpu0) = (Instant::now(), thread_cpu_s());
                let total = (entry.duration_s * 1e3) as u64;
                let mut shown = 0u64;
                let mut progress = |t_s: f64| {
                    let now = ((t_s * 1e3) as u64).min(total);
                    bar.inc(now.saturating_sub(shown));
                    shown = shown.max(now);
                };
                let outcome = catch_unwind(AssertUnwindSafe(|| flyer(&job, &mut progress)));
                bar.inc(total.saturating_sub(shown));
                let wall_s = t0.elapsed().as_secs_f64();
                let cpu_s = cpu0.zip(thread_cpu_s()).map(|(a, b)| b - a);
                let (report, error) = match outcome {
                    Ok(Ok(r)) => (Some(r), None),
                    Ok(Err(e)) => (None, Some(e.replace(&out_text, "OUT"))),
                    Err(p) => (
                        None,
                        Some(
                            format!("panicked: {}", panic_message(p.as_ref()))
                                .replace(&out_text, "OUT"),
                        ),
                    ),
                };
                let ok = report.is_some();
                let record = FlightRecord {
                    scenario: entry.name.clone(),
                    airframe: d.airframes[key.airframe].name.clone(),
                    model: d.models[key.model].clone(),
                    seed: key.seed,
                    duration_s: entry.duration_s,
                    report,
                    error,
                };
                write_json(&flight_path(out, &job.label), &record)?;
                if !opts.keep_flights {
                    match std::fs::remove_dir_all(&job.flight.out_dir) {
                        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                            return Err(io(&job.flight.out_dir)(e))
                        }
                        _ => {}
                    }
                }
                let f = failed.fetch_add(usize::from(!ok), Ordering::Relaxed) + usize::from(!ok);
                let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                bar.set_message(message(n, f));
                Ok(Flown {
                    simulated_s: entry.duration_s,
                    wall_s,
                    cpu_s,
                    ok,
                })
            })
            .collect::<Result<Vec<_>, CampaignError>>()
    })?;
    let wall_s = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let simulated_s: f64 = flown.iter().filter(|f| f.ok).map(|f| f.simulated_s).sum();
    let failed = flown.iter().filter(|f| !f.ok).count();
    let cpu_s: Option<f64> = flown.iter().map(|f| f.cpu_s).sum();
    let summary = RunSummary {
        flights: keys.len(),
        failed,
        threads,
        simulated_s,
        wall_s,
        cpu_s,
        report_md: None,
    };
    let flight_wall: serde_json::Map<String, Value> = keys
        .iter()
        .zip(&flown)
        .map(|(k, f)| (d.label(k), json!({ "wall_s": f.wall_s, "cpu_s": f.cpu_s })))
        .collect();
    write_json(
        &out.join(THROUGHPUT),
        &json!({
            "shard": opts.shard,
            "threads": threads,
            "available_parallelism": std::thread::available_parallelism().map_or(0, |n| n.get()),
            "flights": keys.len(),
            "failed": failed,
            "simulated_s": simulated_s,
            "wall_s": wall_s,
            "core_s": wall_s * threads as f64,
            "simulated_s_per_wall_s": simulated_s / wall_s,
            "simulated_s_per_wall_s_per_core": summary.per_core(),
            "cpu_s": cpu_s,
            "simulated_s_per_cpu_s": cpu_s.map(|c| simulated_s / c),
            "flight_times": flight_wall,
        }),
    )?;
    write_json(
        &out.join(MANIFEST),
        &Manifest {
            campaign: d.clone(),
            shard: opts.shard,
            keys: keys.iter().map(|k| d.label(k)).collect(),
        },
    )?;
    if opts.shard.count > 1 {
        return Ok(summary);
    }
    let (description, records) = collect(std::slice::from_ref(out))?;
    let md = write_report(out, &description, &records)?;
    Ok(RunSummary {
        report_md: Some(md),
        ..summary
    })
}

fn read_manifest(dir: &Path) -> Result<Manifest, CampaignError> {
    let path = dir.join(MANIFEST);
    let bad = |why: String| CampaignError::Manifest {
        path: path.clone(),
        why,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => {
            bad("no manifest: not a campaign shard, or one that did not finish".into())
        }
        _ => bad(e.to_string()),
    })?;
    let m: Manifest = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    if m.campaign.format != FORMAT {
        return Err(bad(format!(
            "layout format {}, this heli-sim reads {FORMAT}",
            m.campaign.format
        )));
    }
    Ok(m)
}

/// Reads shards (`dirs`, each a run's output directory) as one campaign: refuses shards of
/// different campaigns, a key in two shards, a key in none; returns the description and every
/// flight's record, in key order, with the directory it came from.
pub fn collect(
    dirs: &[PathBuf],
) -> Result<(Description, Vec<(FlightRecord, PathBuf)>), CampaignError> {
    let first_dir = dirs.first().ok_or(CampaignError::NoShards)?;
    let manifests: Vec<Manifest> = dirs
        .iter()
        .map(|d| read_manifest(d))
        .collect::<Result<_, _>>()?;
    let d = manifests[0].campaign.clone();
    let keys = d.keys();
    let labels: Vec<String> = keys.iter().map(|k| d.label(k)).collect();
    let index: std::collections::HashMap<&str, usize> = labels
        .iter()
        .enumerate()
        .map(|(i, l)| (l.as_str(), i))
        .collect();
    let mut owner: Vec<Option<usize>> = vec![None; keys.len()];
    for (j, (m, dir)) in manifests.iter().zip(dirs).enumerate() {
        if let Some(field) = d.first_difference(&m.campaign) {
            return Err(CampaignError::DifferentCampaigns {
                first: first_dir.clone(),
                other: dir.clone(),
                field,
            });
        }
        for label in &m.keys {
            let Some(&i) = index.get(label.as_str()) else {
                return Err(CampaignError::Manifest {
                    path: dir.join(MANIFEST),
                    why: format!("key {label} is not one of the campaign's"),
                });
            };
            if let Some(o) = owner[i] {
                return Err(CampaignError::DuplicateKey {
                    key: label.clone(),
                    first: dirs[o].clone(),
                    second: dir.clone(),
                });
            }
            owner[i] = Some(j);
        }
    }
    let missing: Vec<String> = labels
        .iter()
        .zip(&owner)
        .filter(|(_, o)| o.is_none())
        .map(|(l, _)| l.clone())
        .collect();
    if !missing.is_empty() {
        return Err(CampaignError::MissingKeys {
            count: missing.len(),
            first: missing.into_iter().take(5).collect(),
        });
    }
    let mut records = Vec::with_capacity(keys.len());
    for ((key, label), o) in keys.iter().zip(&labels).zip(&owner) {
        let dir = &dirs[o.unwrap_or(0)];
        let path = flight_path(dir, label);
        let bad = |why: String| CampaignError::FlightFile {
            path: path.clone(),
            why,
        };
        let text = std::fs::read_to_string(&path).map_err(|e| bad(e.to_string()))?;
        let r: FlightRecord = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        let expected = (
            d.scenarios[key.scenario].name.as_str(),
            d.airframes[key.airframe].name.as_str(),
            d.models[key.model].as_str(),
            key.seed,
        );
        if (
            r.scenario.as_str(),
            r.airframe.as_str(),
            r.model.as_str(),
            r.seed,
        ) != expected
        {
            return Err(bad(format!("holds another flight than {label}")));
        }
        records.push((r, dir.clone()));
    }
    Ok((d, records))
}

/// What a merge did.
#[derive(Debug, Clone)]
pub struct MergeSummary {
    /// The report's markdown.
    pub report_md: String,
    /// Flights.
    pub flights: usize,
    /// Of which failed.
    pub failed: usize,
    /// The shards' combined throughput (simulated s per wall s per core), if they all recorded it.
    pub per_core: Option<f64>,
}

/// Merges shards into `out`: the flights' result files and a whole-campaign manifest (as shard
/// 0/1 would have written them), the report, and the shards' combined throughput.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<MergeSummary, CampaignError> {
    let (d, records) = collect(dirs)?;
    std::fs::create_dir_all(out).map_err(io(out))?;
    let same = |a: &Path| -> bool {
        matches!((a.canonicalize(), out.canonicalize()), (Ok(x), Ok(y)) if x == y)
    };
    let keys = d.keys();
    for (key, (_, dir)) in keys.iter().zip(&records) {
        if same(dir) {
            continue;
        }
        let label = d.label(key);
        let (from, to) = (flight_path(dir, &label), flight_path(out, &label));
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent).map_err(io(parent))?;
        }
        // The bytes as the shard wrote them: the report reads exactly what a whole run reads.
        std::fs::copy(&from, &to).map_err(io(&to))?;
    }
    write_json(
        &out.join(MANIFEST),
        &Manifest {
            campaign: d.clone(),
            shard: Shard::ALL,
            keys: keys.iter().map(|k| d.label(k)).collect(),
        },
    )?;
    let records: Vec<(FlightRecord, PathBuf)> = records;
    let md = write_report(out, &d, &records)?;
    let per_core = merge_throughput(dirs, out)?;
    Ok(MergeSummary {
        report_md: md,
        flights: records.len(),
        failed: records.iter().filter(|(r, _)| r.report.is_none()).count(),
        per_core,
    })
}

/// The shards' combined throughput: their simulated seconds over their core-seconds.
fn merge_throughput(dirs: &[PathBuf], out: &Path) -> Result<Option<f64>, CampaignError> {
    let mut shards = Vec::new();
    for dir in dirs {
        let path = dir.join(THROUGHPUT);
        let Ok(text) = std::fs::read_to_string(&path) else {
            return Ok(None);
        };
        let Ok(v) = serde_json::from_str::<Value>(&text) else {
            return Ok(None);
        };
        shards.push(v);
    }
    let sum = |key: &str| shards.iter().filter_map(|s| s[key].as_f64()).sum::<f64>();
    let (simulated_s, core_s) = (sum("simulated_s"), sum("core_s"));
    let per_core = simulated_s / core_s;
    let cpu_s = shards
        .iter()
        .map(|s| s["cpu_s"].as_f64())
        .sum::<Option<f64>>();
    let shard_list: Vec<Value> = dirs
        .iter()
        .zip(&shards)
        .map(|(d, s)| {
            json!({ "dir": d.display().to_string(), "shard": s["shard"], "threads": s["threads"],
                "wall_s": s["wall_s"], "simulated_s_per_wall_s_per_core": s["simulated_s_per_wall_s_per_core"] })
        })
        .collect();
    write_json(
        &out.join(THROUGHPUT),
        &json!({
            "merged_shards": shard_list,
            "simulated_s": simulated_s,
            "core_s": core_s,
            "simulated_s_per_wall_s_per_core": per_core,
            "cpu_s": cpu_s,
            "simulated_s_per_cpu_s": cpu_s.map(|c| simulated_s / c),
        }),
    )?;
    Ok(Some(per_core))
}

pub mod cli;

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(seeds: &str) -> CampaignSpec {
        CampaignSpec::from_args(&SpecArgs {
            scenarios: Some("hover,forward".into()),
            seeds: Some(seeds.into()),
            duration_s: Some(10.0),
            baud: 230_400,
            ..SpecArgs::default()
        })
        .unwrap()
    }

    /// A report that depends on the key only; seed 3 fails, seed 4 panics (hover, helicopter).
    fn fake(job: &Job, progress: &mut dyn FnMut(f64)) -> Result<Value, String> {
        progress(5.0);
        let (s, m, seed) = (job.key.scenario, job.key.model, job.key.seed);
        match (s, m, seed) {
            (0, 0, 3) => return Err(format!("{}: disk full", job.flight.out_dir.display())),
            (0, 0, 4) => panic!("the truth diverged"),
            _ => {}
        }
        let x = (seed as f64).sqrt() + s as f64 + 0.1 * m as f64;
        Ok(json!({
            "estimation_error": { "pos_h_rms_m": x, "yaw_rms_deg": 1.0 / x, "alt_std_m": null },
            "coverage_2sigma": { "pos_h": 1.0 - 0.01 * x },
        }))
    }

    fn tmp(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("heli-campaign-unit-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn opts(out: &Path, shard: Shard, threads: usize) -> RunOptions {
        RunOptions {
            shard,
            threads: Some(threads),
            out_dir: out.to_owned(),
            keep_flights: false,
            progress: false,
        }
    }

    fn report_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut names: Vec<String> = REPORT_FILES.iter().map(|s| s.to_string()).collect();
        names.extend([
            "plots/hover.svg".into(),
            "plots/forward.svg".into(),
            MANIFEST.into(),
        ]);
        names
            .into_iter()
            .map(|n| {
                let bytes = std::fs::read(dir.join(&n)).unwrap_or_else(|e| panic!("{n}: {e}"));
                (n, bytes)
            })
            .collect()
    }

    #[test]
    fn failures_are_results_and_neither_threads_nor_shards_reach_the_report() {
        let spec = spec("1..7");
        let whole = tmp("whole");
        let s = run_with(&spec, &opts(&whole, Shard::ALL, 1), &fake).unwrap();
        assert_eq!((s.flights, s.failed), (2 * 2 * 7, 2));
        assert_eq!(s.simulated_s, 26.0 * 10.0);
        let md = s.report_md.unwrap();
        assert!(md.contains("- hover/drawn/helicopter/seed-3: OUT/flights/hover/drawn/helicopter/seed-3: disk full"), "{md}");
        assert!(
            md.contains("- hover/drawn/helicopter/seed-4: panicked: the truth diverged"),
            "{md}"
        );
        assert!(
            md.contains("| flights flown / failed | 5 / 2 | 7 / 0 |"),
            "{md}"
        );
        // forward, kinematic: x = √seed + 1.1 over seeds 1-7; the worst is seed 7's.
        let xs: Vec<f64> = (1..=7).map(|k| (k as f64).sqrt() + 1.1).collect();
        let mean = xs.iter().sum::<f64>() / 7.0;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 6.0).sqrt();
        let row = format!(
            "{:.2} ± {:.2} / {:.2} (7) |\n",
            mean,
            2.4469 * sd / 7f64.sqrt(),
            xs[6]
        );
        let forward = &md[md.find("#### forward").unwrap()..];
        let line = forward
            .lines()
            .find(|l| l.starts_with("| position, horizontal RMS"))
            .unwrap();
        assert!(format!("{line}\n").ends_with(&row), "{line} vs {row}");
        // Coverage: the worst is the smallest, in per cent.
        assert!(
            forward.contains(&format!("/ {:.2} (7) |", 100.0 * (1.0 - 0.01 * xs[6]))),
            "{forward}"
        );
        assert!(
            forward.contains("| altitude error std, m | n/a | n/a |"),
            "{forward}"
        );

        let threads = tmp("threads");
        run_with(&spec, &opts(&threads, Shard::ALL, 3), &fake).unwrap();
        assert_eq!(report_files(&whole), report_files(&threads));

        let shards: Vec<PathBuf> = (0..3).map(|k| tmp(&format!("shard{k}"))).collect();
        for (k, dir) in shards.iter().enumerate() {
            let s = run_with(&spec, &opts(dir, Shard { index: k, count: 3 }, 2), &fake).unwrap();
            assert!(s.report_md.is_none() && !dir.join("report.md").exists());
        }
        let merged = tmp("merged");
        let m = merge(
            &[shards[2].clone(), shards[0].clone(), shards[1].clone()],
            &merged,
        )
        .unwrap();
        assert_eq!((m.flights, m.failed), (28, 2));
        assert!(m.per_core.is_some_and(|p| p > 0.0));
        assert_eq!(report_files(&whole), report_files(&merged));

        // Refusals: a shard missing, one twice, another campaign.
        let e = merge(&shards[..2], &tmp("refused")).unwrap_err();
        assert!(
            matches!(&e, CampaignError::MissingKeys { count: 9, .. }),
            "{e}"
        );
        let e = merge(
            &[
                shards[0].clone(),
                shards[1].clone(),
                shards[0].clone(),
                shards[2].clone(),
            ],
            &tmp("refused"),
        )
        .unwrap_err();
        assert!(matches!(&e, CampaignError::DuplicateKey { .. }), "{e}");
        let other = tmp("other");
        run_with(
            &super::tests::spec("1..8"),
            &opts(&other, Shard { index: 0, count: 3 }, 1),
            &fake,
        )
        .unwrap();
        let e = merge(&[shards[1].clone(), other.clone()], &tmp("refused")).unwrap_err();
        assert!(
            matches!(&e, CampaignError::DifferentCampaigns { field: "seeds", .. }),
            "{e}"
        );
        // A flight file that is not its key's.
        std::fs::copy(
            flight_path(&shards[1], "hover/drawn/helicopter/seed-2"),
            flight_path(&shards[1], "hover/drawn/helicopter/seed-5"),
        )
        .unwrap();
        let e = merge(&shards, &tmp("refused")).unwrap_err();
        assert!(matches!(&e, CampaignError::FlightFile { .. }), "{e}");
        for d in shards.iter().chain([&whole, &threads, &merged, &other]) {
            let _ = std::fs::remove_dir_all(d);
        }
        let _ = std::fs::remove_dir_all(tmp("refused"));
    }
}
