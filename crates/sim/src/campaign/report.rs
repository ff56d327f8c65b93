//! The campaign's report: per scenario, one column per (airframe, model), one row per family
//! metric ([`crate::compare::FAMILY_METRICS`], the rows of `compare --seeds`): mean ± the 95 %
//! confidence interval of the mean / worst seed, in markdown ([`crate::compare::family_rows`], the
//! table code `compare` uses), CSV, JSON and SVG box plots. Built only from the flights' records
//! in key order, so a merge writes the same bytes as one run.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde_json::{json, Map, Value};

use super::spec::Description;
use super::{io, CampaignError, FlightRecord};
use crate::compare::{family_rows, FamilyColumn, Metric, Summary, FAMILY_METRICS};

/// The report's files (besides `plots/<scenario>.svg`).
pub const REPORT_FILES: [&str; 4] = ["report.md", "report.csv", "report.json", "flights.csv"];

/// One column of a scenario's table: an airframe and a model, their flights in seed order.
pub(super) struct Group<'a> {
    /// Column header.
    pub header: String,
    /// Airframe name.
    pub airframe: &'a str,
    /// Model name.
    pub model: &'a str,
    /// The flights that flew: seed and report.
    pub flown: Vec<(u64, &'a Value)>,
    /// The flights that failed: seed and error.
    pub failed: Vec<(u64, &'a str)>,
}

impl Group<'_> {
    /// The metric's statistics over the flights that have it, in its display unit.
    pub fn summary(&self, metric: &Metric) -> Option<Summary> {
        let k = metric.scale();
        let values: Vec<(u64, f64)> = self
            .flown
            .iter()
            .map(|(s, r)| (*s, metric.value(r, false) * k))
            .collect();
        Summary::of(&values, metric.larger_is_worse)
    }
}

/// The groups of scenario `s`, in column order.
pub(super) fn groups<'a>(
    d: &'a Description,
    records: &'a [(FlightRecord, PathBuf)],
    s: usize,
) -> Vec<Group<'a>> {
    let name = &d.scenarios[s].name;
    let mut out = Vec::new();
    for a in &d.airframes {
        for m in &d.models {
            let header = match d.airframes.len() {
                1 if a.name == super::DRAWN => format!("{m} model"),
                _ => format!("{} · {m}", a.name),
            };
            let mine = records
                .iter()
                .map(|(r, _)| r)
                .filter(|r| &r.scenario == name && r.airframe == a.name && &r.model == m);
            let mut g = Group {
                header,
                airframe: &a.name,
                model: m,
                flown: Vec::new(),
                failed: Vec::new(),
            };
            for r in mine {
                match (&r.report, &r.error) {
                    (Some(rep), _) => g.flown.push((r.seed, rep)),
                    (None, e) => g.failed.push((r.seed, e.as_deref().unwrap_or("no report"))),
                }
            }
            out.push(g);
        }
    }
    out
}

/// A number as the machine-readable files write it: Rust's shortest round-trip form, empty when
/// not finite.
fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        String::new()
    }
}

fn jnum(x: f64) -> Value {
    serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)
}

fn csv_quote(s: &str) -> String {
    format!("\"{}\"", s.replace('"', "\"\""))
}

/// "1–8" for consecutive seeds, else the list.
fn seeds_text(seeds: &[u64]) -> String {
    let consecutive = seeds.windows(2).all(|w| w[1] == w[0] + 1);
    match (seeds.first(), seeds.last(), consecutive && seeds.len() > 2) {
        (Some(a), Some(b), true) => format!("{a}–{b}"),
        _ => seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(", "),
    }
}

/// "mean ± CI / worst (seed)", two decimals; `n/a` without a number.
fn cell(values: &[(u64, f64)], metric: &Metric) -> String {
    let k = metric.scale();
    let scaled: Vec<(u64, f64)> = values.iter().map(|(s, x)| (*s, x * k)).collect();
    match Summary::of(&scaled, metric.larger_is_worse) {
        None => "n/a".into(),
        Some(s) => {
            let ci = match s.ci95_half.is_finite() {
                true => format!("{:.2}", s.ci95_half),
                false => "n/a".into(),
            };
            format!("{:.2} ± {ci} / {:.2} ({})", s.mean, s.worst.1, s.worst.0)
        }
    }
}

/// Writes the report files into `out` and returns the markdown.
pub fn write_report(
    out: &Path,
    d: &Description,
    records: &[(FlightRecord, PathBuf)],
) -> Result<String, CampaignError> {
    let failed_total = records.iter().filter(|(r, _)| r.report.is_none()).count();
    let mut md = format!(
        "# Campaign: {} flights ({} scenarios × {} airframes × {} models × {} seeds), {} failed\n\n\
         Each cell: mean ± half-width of the 95 % confidence interval of the mean (Student's t over \
         the seeds) / worst value (its seed), over the flights that flew.\n\n",
        records.len(),
        d.scenarios.len(),
        d.airframes.len(),
        d.models.len(),
        d.seeds.len(),
        failed_total
    );
    let mut csv = String::from(
        "scenario,airframe,model,metric,unit,flights,failed,n,mean,std,ci95_low,ci95_high,worst,worst_seed,min,q1,median,q3,max\n",
    );
    let mut scenarios_json = Vec::new();
    let plots = out.join("plots");
    std::fs::create_dir_all(&plots).map_err(io(&plots))?;
    for (s, entry) in d.scenarios.iter().enumerate() {
        let groups = groups(d, records, s);
        let columns: Vec<FamilyColumn> = groups
            .iter()
            .map(|g| FamilyColumn {
                header: g.header.clone(),
                flights: g.flown.clone(),
                peer: false,
            })
            .collect();
        let _ = write!(
            md,
            "#### {} ({} s, seeds {}: mean ± 95 % CI / worst (seed))\n\n{}",
            entry.name,
            num(entry.duration_s),
            seeds_text(&d.seeds),
            family_rows(&columns, cell)
        );
        md.push_str("| flights flown / failed |");
        for g in &groups {
            let _ = write!(md, " {} / {} |", g.flown.len(), g.failed.len());
        }
        md.push('\n');
        let failures: Vec<String> = groups
            .iter()
            .flat_map(|g| {
                g.failed.iter().map(move |(seed, e)| {
                    format!(
                        "- {}/{}/{}/seed-{seed}: {e}",
                        entry.name, g.airframe, g.model
                    )
                })
            })
            .collect();
        if !failures.is_empty() {
            md.push_str("\nFailed flights:\n\n");
            md.push_str(&failures.join("\n"));
            md.push('\n');
        }
        md.push('\n');
        let mut groups_json = Vec::new();
        for g in &groups {
            let mut metrics = Map::new();
            for metric in &FAMILY_METRICS {
                let s = g.summary(metric);
                let _ = writeln!(
                    csv,
                    "{},{},{},{},{},{},{},{}",
                    entry.name,
                    g.airframe,
                    g.model,
                    metric.path,
                    metric.unit,
                    g.flown.len(),
                    g.failed.len(),
                    match &s {
                        None => "0,,,,,,,,,,,".into(),
                        Some(s) => format!(
                            "{},{},{},{},{},{},{},{},{},{},{},{}",
                            s.n,
                            num(s.mean),
                            num(s.std),
                            num(s.mean - s.ci95_half),
                            num(s.mean + s.ci95_half),
                            num(s.worst.1),
                            s.worst.0,
                            num(s.quantile(0.0)),
                            num(s.quantile(0.25)),
                            num(s.quantile(0.5)),
                            num(s.quantile(0.75)),
                            num(s.quantile(1.0)),
                        ),
                    }
                );
                let value = match &s {
                    None => json!({ "label": metric.label, "unit": metric.unit, "n": 0 }),
                    Some(s) => json!({
                        "label": metric.label, "unit": metric.unit, "n": s.n,
                        "mean": jnum(s.mean), "std": jnum(s.std),
                        "ci95": [jnum(s.mean - s.ci95_half), jnum(s.mean + s.ci95_half)],
                        "worst": jnum(s.worst.1), "worst_seed": s.worst.0,
                        "min": jnum(s.quantile(0.0)), "q1": jnum(s.quantile(0.25)),
                        "median": jnum(s.quantile(0.5)), "q3": jnum(s.quantile(0.75)),
                        "max": jnum(s.quantile(1.0)),
                    }),
                };
                metrics.insert(metric.path.into(), value);
            }
            groups_json.push(json!({
                "airframe": g.airframe, "model": g.model,
                "flown": g.flown.len(),
                "failed": g.failed.iter().map(|(seed, e)| json!({ "seed": seed, "error": e })).collect::<Vec<_>>(),
                "metrics": metrics,
            }));
        }
        scenarios_json.push(json!({
            "scenario": entry.name, "duration_s": jnum(entry.duration_s), "groups": groups_json,
        }));
        let svg = super::svg::box_plots(&entry.name, &d.seeds, &groups);
        let path = plots.join(format!("{}.svg", entry.name));
        std::fs::write(&path, svg).map_err(io(&path))?;
    }
    let mut flights_csv = String::from("scenario,airframe,model,seed,duration_s,outcome");
    for metric in &FAMILY_METRICS {
        let _ = write!(flights_csv, ",{}", metric.path);
    }
    flights_csv.push_str(",error\n");
    for (r, _) in records {
        let _ = write!(
            flights_csv,
            "{},{},{},{},{},{}",
            r.scenario,
            r.airframe,
            r.model,
            r.seed,
            num(r.duration_s),
            if r.report.is_some() { "ok" } else { "failed" }
        );
        for metric in &FAMILY_METRICS {
            let v = r
                .report
                .as_ref()
                .map_or(f64::NAN, |rep| metric.value(rep, false));
            let _ = write!(flights_csv, ",{}", num(v));
        }
        let _ = writeln!(
            flights_csv,
            ",{}",
            r.error.as_deref().map_or(String::new(), csv_quote)
        );
    }
    let report = json!({
        "campaign": d,
        "flights": { "total": records.len(), "failed": failed_total },
        "statistics": "mean, sample std, 95 % CI of the mean (Student's t, n - 1 dof), worst seed, min/Q1/median/Q3/max (type 7); values in the metric's unit (coverage in %)",
        "scenarios": scenarios_json,
    });
    let mut json_text = serde_json::to_string_pretty(&report)
        .map_err(|e| io(&out.join("report.json"))(std::io::Error::other(e)))?;
    json_text.push('\n');
    for (name, text) in REPORT_FILES
        .iter()
        .zip([&md, &csv, &json_text, &flights_csv])
    {
        let path = out.join(name);
        std::fs::write(&path, text).map_err(io(&path))?;
    }
    Ok(md)
}
