//! Flight report of a simulator run: how accurate the navigation estimate was.
//!
//! The simulator writes an output directory with four CSV files (header line, comma-separated, one
//! row per line; columns found by name):
//!
//! - `estimate.csv`: the columns of `nav_daemon::navloop::estimate_csv_header()`;
//! - `truth.csv`: one row per estimate row, the truth at the instant that estimate refers to
//!   (`t_true_s`, `x_m`, `y_m`, `z_m`, `vn_mps`, `ve_mps`, `vd_mps`, `roll_deg`, `pitch_deg`,
//!   `yaw_deg`, `p_radps`, `q_radps`, `r_radps`, …), position in the estimate's local NED frame;
//! - `gps.csv`: the raw fixes in that frame (`t_true_s`, `n_m`, `e_m`, `d_m`, `vn_mps`, `ve_mps`,
//!   `vd_mps`), possibly no rows;
//! - `baro.csv`: the raw barometric altitude (`t_true_s`, `alt_m`, up, the zero of −z).
//!
//! [`metrics`] computes the accuracy figures of `report.json` ([`Metrics`], merged with the
//! simulator's own keys by [`write_report_json`]), [`summary_table`] prints them for a terminal and
//! [`plots`] draws the SVG figures after the paper's Figs. 11–15. Definitions: `docs/report.md`.

#![deny(missing_docs)]

mod coverage;
mod data;
mod plot;
mod table;

use std::fmt;
use std::path::{Path, PathBuf};

use serde::Serialize;

pub use coverage::{
    attitude_error_ned_deg, coverage, heading_and_health, Coverage, HeadingError, HealthRow,
};
pub use data::{BARO_CSV, ESTIMATE_CSV, GPS_CSV, TRUTH_CSV};
pub use plot::{plots, MAX_POINTS_PER_SERIES, PLOT_FILES};

/// What went wrong reading a run or writing its report. Every variant names the file (and, where
/// there is one, the line and the column).
#[derive(Debug)]
pub enum ReportError {
    /// A file could not be read or written.
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The header has no column of that name.
    MissingColumn {
        /// The file.
        file: PathBuf,
        /// The column the report needs.
        column: String,
    },
    /// A cell that should be a number is not one.
    BadNumber {
        /// The file.
        file: PathBuf,
        /// The line in the file, 1-based (the header is line 1).
        line: usize,
        /// The column's name.
        column: String,
        /// The cell as written.
        text: String,
    },
    /// A row has more or fewer cells than the header.
    RaggedRow {
        /// The file.
        file: PathBuf,
        /// The line in the file, 1-based.
        line: usize,
        /// Cells in the header.
        expected: usize,
        /// Cells in this row.
        found: usize,
    },
    /// `truth.csv` must hold exactly one row per `estimate.csv` row.
    RowCountMismatch {
        /// The estimate file.
        estimate: PathBuf,
        /// Its data rows.
        estimate_rows: usize,
        /// The truth file.
        truth: PathBuf,
        /// Its data rows.
        truth_rows: usize,
    },
    /// A time column goes back (the truth is interpolated on it, so it must not decrease).
    NotMonotonic {
        /// The file.
        file: PathBuf,
        /// The line whose time is earlier than the line before it.
        line: usize,
        /// The time column.
        column: String,
    },
    /// The plotting library failed to draw or write a figure.
    Plot {
        /// The SVG file.
        path: PathBuf,
        /// The library's message.
        message: String,
    },
}

impl fmt::Display for ReportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Self::MissingColumn { file, column } => {
                write!(f, "{} line 1: no column \"{column}\" in the header", file.display())
            }
            Self::BadNumber {
                file,
                line,
                column,
                text,
            } => write!(
                f,
                "{} line {line}, column {column}: \"{text}\" is not a number",
                file.display()
            ),
            Self::RaggedRow {
                file,
                line,
                expected,
                found,
            } => write!(
                f,
                "{} line {line}: {found} cells, the header has {expected}",
                file.display()
            ),
            Self::RowCountMismatch {
                estimate,
                estimate_rows,
                truth,
                truth_rows,
            } => write!(
                f,
                "{} has {estimate_rows} rows but {} has {truth_rows}: the truth needs one row per estimate row",
                estimate.display(),
                truth.display()
            ),
            Self::NotMonotonic { file, line, column } => write!(
                f,
                "{} line {line}, column {column}: time goes back",
                file.display()
            ),
            Self::Plot { path, message } => write!(f, "{}: cannot draw: {message}", path.display()),
        }
    }
}

impl std::error::Error for ReportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// Which rows the metrics use, and the hover point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricsOptions {
    /// Estimation and raw-GPS errors use rows with `t_true_s − t₀ ≥` this (s), `t₀` the first
    /// truth row's time: the filter's first seconds (initial alignment) are left out. Default 5 s.
    pub estimation_start_s: f64,
    /// The hover deviation uses rows with `t_true_s − t₀ ≥` this (s). Default 10 s.
    pub hover_settle_s: f64,
    /// The commanded hover point, local NED (m). `None`: no hover metric (`null` in the JSON).
    pub hover_point: Option<[f64; 3]>,
}

impl Default for MetricsOptions {
    fn default() -> Self {
        Self {
            estimation_start_s: 5.0,
            hover_settle_s: 10.0,
            hover_point: None,
        }
    }
}

/// Estimate minus truth, row by row (`report.json`: `estimation_error`). A metric over no rows is
/// NaN, written `null`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EstimationError {
    /// √mean(Δn² + Δe²) (m).
    pub pos_h_rms_m: f64,
    /// √mean(Δd²) (m).
    pub pos_v_rms_m: f64,
    /// √mean(Δvn² + Δve²) (m/s).
    pub vel_h_rms_mps: f64,
    /// √mean(Δvd²) (m/s).
    pub vel_v_rms_mps: f64,
    /// √mean(Δroll²), Δ wrapped to ±180° (deg).
    pub roll_rms_deg: f64,
    /// √mean(Δpitch²), Δ wrapped to ±180° (deg).
    pub pitch_rms_deg: f64,
    /// √mean(Δyaw²), Δ wrapped to ±180° (deg).
    pub yaw_rms_deg: f64,
    /// Standard deviation (population) of the altitude error −z_est − (−z_true) (m).
    pub alt_std_m: f64,
}

/// Raw GPS fixes against the truth interpolated at their times (`report.json`: `gps_raw_error`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GpsRawError {
    /// √mean(Δn² + Δe²) over the fixes (m); NaN (`null`) without fixes.
    pub pos_h_rms_m: f64,
}

/// How far the true helicopter strayed from the hover point (`report.json`: `hover`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Hover {
    /// max √((n − n_h)² + (e − e_h)²) of the true position (m); `None` without a hover point.
    pub max_h_dev_m: Option<f64>,
    /// max |d − d_h| of the true position (m); `None` without a hover point.
    pub max_v_dev_m: Option<f64>,
}

/// The accuracy metrics of one run, in the nested shape of `report.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// Estimate vs truth.
    pub estimation_error: EstimationError,
    /// Raw GPS vs truth.
    pub gps_raw_error: GpsRawError,
    /// True position vs the hover point.
    pub hover: Hover,
}

impl Metrics {
    /// The metrics as a JSON object (`estimation_error`, `gps_raw_error`, `hover`), NaN as `null`,
    /// for a caller that merges its own keys.
    pub fn to_json(&self) -> serde_json::Map<String, serde_json::Value> {
        match serde_json::to_value(self) {
            Ok(serde_json::Value::Object(m)) => m,
            // A struct of numbers always serialises to an object.
            _ => serde_json::Map::new(),
        }
    }
}

/// The metrics of the run in `dir`: estimation and raw-GPS errors after the default 5 s, hover
/// deviation after `settle_s` (s from the run's first row) about `hover_point` (local NED, m).
pub fn metrics(
    dir: &Path,
    settle_s: f64,
    hover_point: Option<[f64; 3]>,
) -> Result<Metrics, ReportError> {
    metrics_with(
        dir,
        &MetricsOptions {
            hover_settle_s: settle_s,
            hover_point,
            ..MetricsOptions::default()
        },
    )
}

/// The metrics of the run in `dir` with every window configurable.
pub fn metrics_with(dir: &Path, options: &MetricsOptions) -> Result<Metrics, ReportError> {
    metrics_of(dir, ESTIMATE_CSV, options)
}

/// The metrics of the run in `dir` for the estimate in `estimate_csv` (e.g. a peer filter's, with
/// the estimate's position, velocity, attitude and rate column names, row for row with the truth).
pub fn metrics_of(
    dir: &Path,
    estimate_csv: &str,
    options: &MetricsOptions,
) -> Result<Metrics, ReportError> {
    let run = data::Run::read(dir, estimate_csv)?;
    Ok(compute(&run, options))
}

/// Wraps an angle difference to [−180°, 180°).
pub fn wrap_deg(d: f64) -> f64 {
    (d + 180.0).rem_euclid(360.0) - 180.0
}

fn rms(sum_sq: f64, n: usize) -> f64 {
    if n == 0 {
        f64::NAN
    } else {
        (sum_sq / n as f64).sqrt()
    }
}

/// The larger of two values, NaN if either is (`f64::max` would hide a non-finite truth row).
fn max_nan(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

fn compute(run: &data::Run, o: &MetricsOptions) -> Metrics {
    let t0 = run.t.first().copied().unwrap_or(0.0);
    let (e, tr) = (&run.est, &run.truth);

    // Estimation error.
    let rows: Vec<usize> = (0..run.t.len())
        .filter(|&i| run.t[i] - t0 >= o.estimation_start_s)
        .collect();
    let n = rows.len();
    let d = |a: &[f64], b: &[f64], i: usize| a[i] - b[i];
    let sum = |f: &dyn Fn(usize) -> f64| rows.iter().map(|&i| f(i)).sum::<f64>();
    let sq = |x: f64| x * x;
    let pos_h = sum(&|i| sq(d(&e.pos[0], &tr.pos[0], i)) + sq(d(&e.pos[1], &tr.pos[1], i)));
    let pos_v = sum(&|i| sq(d(&e.pos[2], &tr.pos[2], i)));
    let vel_h = sum(&|i| sq(d(&e.vel[0], &tr.vel[0], i)) + sq(d(&e.vel[1], &tr.vel[1], i)));
    let vel_v = sum(&|i| sq(d(&e.vel[2], &tr.vel[2], i)));
    let ang = |k: usize| sum(&|i| sq(wrap_deg(d(&e.euler_deg[k], &tr.euler_deg[k], i))));
    // Altitude error, up: −z_est − (−z_true).
    let alt_err: Vec<f64> = rows.iter().map(|&i| tr.pos[2][i] - e.pos[2][i]).collect();
    let alt_std = if n == 0 {
        f64::NAN
    } else {
        let mean = alt_err.iter().sum::<f64>() / n as f64;
        rms(alt_err.iter().map(|a| sq(a - mean)).sum(), n)
    };
    let estimation_error = EstimationError {
        pos_h_rms_m: rms(pos_h, n),
        pos_v_rms_m: rms(pos_v, n),
        vel_h_rms_mps: rms(vel_h, n),
        vel_v_rms_mps: rms(vel_v, n),
        roll_rms_deg: rms(ang(0), n),
        pitch_rms_deg: rms(ang(1), n),
        yaw_rms_deg: rms(ang(2), n),
        alt_std_m: alt_std,
    };

    // Raw GPS against the truth at the fix's time, same window, inside the truth's span.
    let (mut gps_sum, mut gps_n) = (0.0, 0usize);
    for (k, &tg) in run.gps_t.iter().enumerate() {
        if tg - t0 < o.estimation_start_s {
            continue;
        }
        if let (Some(n_t), Some(e_t)) = (run.truth_at(tg, &tr.pos[0]), run.truth_at(tg, &tr.pos[1]))
        {
            gps_sum += sq(run.gps_pos[0][k] - n_t) + sq(run.gps_pos[1][k] - e_t);
            gps_n += 1;
        }
    }
    let gps_raw_error = GpsRawError {
        pos_h_rms_m: rms(gps_sum, gps_n),
    };

    // Hover: the TRUE position about the hover point.
    let hover = match o.hover_point {
        None => Hover {
            max_h_dev_m: None,
            max_v_dev_m: None,
        },
        Some(h) => {
            let settled = (0..run.t.len()).filter(|&i| run.t[i] - t0 >= o.hover_settle_s);
            let (mut mh, mut mv, mut any) = (0.0f64, 0.0f64, false);
            for i in settled {
                let dh = (sq(tr.pos[0][i] - h[0]) + sq(tr.pos[1][i] - h[1])).sqrt();
                mh = max_nan(mh, dh);
                mv = max_nan(mv, (tr.pos[2][i] - h[2]).abs());
                any = true;
            }
            Hover {
                max_h_dev_m: any.then_some(mh),
                max_v_dev_m: any.then_some(mv),
            }
        }
    };

    Metrics {
        estimation_error,
        gps_raw_error,
        hover,
    }
}

/// Writes `report.json` at `path`: `extra` (the simulator's keys: scenario, duration_s, seed,
/// frames.*, …) with the metrics' `estimation_error`, `gps_raw_error` and `hover` added; a key of
/// `extra` with one of those names is replaced by the metrics. Pretty-printed, NaN as `null`.
pub fn write_report_json(
    path: &Path,
    metrics: &Metrics,
    extra: serde_json::Map<String, serde_json::Value>,
) -> Result<(), ReportError> {
    let mut all = extra;
    all.extend(metrics.to_json());
    let io = |source| ReportError::Io {
        path: path.to_owned(),
        source,
    };
    let mut text = serde_json::to_string_pretty(&serde_json::Value::Object(all))
        .map_err(|e| io(std::io::Error::other(e)))?;
    text.push('\n');
    std::fs::write(path, text).map_err(io)
}

/// The metrics as an aligned text table for the terminal (`n/a` where a metric has no data).
pub fn summary_table(m: &Metrics) -> String {
    summary_table_with_peer(m, None)
}

/// The metrics as a table, with a peer filter's estimation errors (PX4 EKF2's) as a third column
/// when given.
pub fn summary_table_with_peer(m: &Metrics, peer: Option<&EstimationError>) -> String {
    type Pick = fn(&EstimationError) -> f64;
    let estimation: [(&str, Pick, &str); 8] = [
        (
            "estimation: position, horizontal RMS",
            |e| e.pos_h_rms_m,
            "m",
        ),
        ("estimation: position, vertical RMS", |e| e.pos_v_rms_m, "m"),
        (
            "estimation: velocity, horizontal RMS",
            |e| e.vel_h_rms_mps,
            "m/s",
        ),
        (
            "estimation: velocity, vertical RMS",
            |e| e.vel_v_rms_mps,
            "m/s",
        ),
        ("estimation: roll RMS", |e| e.roll_rms_deg, "deg"),
        ("estimation: pitch RMS", |e| e.pitch_rms_deg, "deg"),
        ("estimation: yaw RMS", |e| e.yaw_rms_deg, "deg"),
        ("estimation: altitude error std", |e| e.alt_std_m, "m"),
    ];
    let mut rows: Vec<(&str, Option<f64>, Option<f64>, &str)> = estimation
        .iter()
        .map(|(name, pick, unit)| {
            (
                *name,
                Some(pick(&m.estimation_error)),
                peer.map(pick),
                *unit,
            )
        })
        .collect();
    rows.extend([
        (
            "raw GPS: position, horizontal RMS",
            Some(m.gps_raw_error.pos_h_rms_m),
            None,
            "m",
        ),
        (
            "hover: max horizontal deviation",
            m.hover.max_h_dev_m,
            None,
            "m",
        ),
        (
            "hover: max vertical deviation",
            m.hover.max_v_dev_m,
            None,
            "m",
        ),
    ]);
    let width = rows.iter().map(|r| r.0.len()).max().unwrap_or(0);
    let cell = |value: Option<f64>| match value {
        Some(v) if v.is_finite() => format!("{v:>10.3}"),
        _ => format!("{:>10}", "n/a"),
    };
    let mut out = format!("{:<width$}  {:>10}", "metric", "value");
    if peer.is_some() {
        out.push_str(&format!("  {:>10}", "PX4 EKF2"));
    }
    out.push_str("  unit\n");
    let rule = width + 18 + if peer.is_some() { 12 } else { 0 };
    out.push_str(&format!("{}\n", "-".repeat(rule)));
    for (name, value, peer_value, unit) in rows {
        out.push_str(&format!("{name:<width$}  {}", cell(value)));
        if peer.is_some() {
            let v = if name.starts_with("estimation") {
                cell(peer_value)
            } else {
                format!("{:>10}", "")
            };
            out.push_str(&format!("  {v}"));
        }
        out.push_str(&format!("  {unit}\n"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_differences_wrap_to_plus_minus_180() {
        assert!((wrap_deg(179.0 - -179.0) - -2.0).abs() < 1e-12);
        assert!((wrap_deg(-179.0 - 179.0) - 2.0).abs() < 1e-12);
        assert!((wrap_deg(720.5) - 0.5).abs() < 1e-12);
        assert_eq!(wrap_deg(0.0), 0.0);
    }
}
