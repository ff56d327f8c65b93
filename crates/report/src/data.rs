//! The columns of a simulator output directory that the report uses, read and checked once.

use std::path::Path;

use crate::table::Table;
use crate::ReportError;

/// Name of the estimate file (`nav_daemon::navloop::estimate_csv_header` columns).
pub const ESTIMATE_CSV: &str = "estimate.csv";
/// Name of the truth file (one row per estimate row).
pub const TRUTH_CSV: &str = "truth.csv";
/// Name of the raw GPS file (fixes in the estimate's local NED frame).
pub const GPS_CSV: &str = "gps.csv";
/// Name of the raw barometer file (altitude up, same zero as −z).
pub const BARO_CSV: &str = "baro.csv";

/// Position, velocity, attitude and rates of one source, one entry per row.
#[derive(Debug, Default)]
pub(crate) struct State {
    pub pos: [Vec<f64>; 3],
    pub vel: [Vec<f64>; 3],
    /// roll, pitch, yaw (deg)
    pub euler_deg: [Vec<f64>; 3],
    /// p, q, r (rad/s)
    pub rate: [Vec<f64>; 3],
}

/// One run: estimate and truth row by row on the truth's time, raw GPS and barometer on theirs.
#[derive(Debug)]
pub(crate) struct Run {
    /// `t_true_s` of every estimate/truth row.
    pub t: Vec<f64>,
    pub est: State,
    pub truth: State,
    pub gps_t: Vec<f64>,
    /// n, e, d (m)
    pub gps_pos: [Vec<f64>; 3],
    /// vn, ve, vd (m/s)
    pub gps_vel: [Vec<f64>; 3],
    pub baro_t: Vec<f64>,
    pub baro_alt: Vec<f64>,
}

fn columns<const N: usize>(t: &Table, names: [&str; N]) -> Result<[Vec<f64>; N], ReportError> {
    let mut out: [Vec<f64>; N] = std::array::from_fn(|_| Vec::new());
    for (o, n) in out.iter_mut().zip(names) {
        *o = t.column(n)?;
    }
    Ok(out)
}

/// Checks a time column never goes back (the truth is interpolated by binary search).
fn check_monotonic(t: &Table, time: &[f64], column: &str) -> Result<(), ReportError> {
    match time.windows(2).position(|w| w[1] < w[0]) {
        // The later row of the pair is the one that went back.
        Some(i) => Err(ReportError::NotMonotonic {
            file: t.path().to_owned(),
            line: t.line(i + 1),
            column: column.to_owned(),
        }),
        None => Ok(()),
    }
}

impl Run {
    /// The run in `dir` with the estimate of `estimate_csv` (ours, or a peer's with the same
    /// position, velocity, attitude and rate columns).
    pub(crate) fn read(dir: &Path, estimate_csv: &str) -> Result<Self, ReportError> {
        let e = Table::read(dir, estimate_csv)?;
        let tr = Table::read(dir, TRUTH_CSV)?;
        let g = Table::read(dir, GPS_CSV)?;
        let b = Table::read(dir, BARO_CSV)?;

        let est = State {
            pos: columns(&e, ["x_m", "y_m", "z_m"])?,
            vel: columns(&e, ["vn_mps", "ve_mps", "vd_mps"])?,
            euler_deg: columns(&e, ["roll_deg", "pitch_deg", "yaw_deg"])?,
            rate: columns(&e, ["p_radps", "q_radps", "r_radps"])?,
        };
        let t = tr.column("t_true_s")?;
        let truth = State {
            pos: columns(&tr, ["x_m", "y_m", "z_m"])?,
            vel: columns(&tr, ["vn_mps", "ve_mps", "vd_mps"])?,
            euler_deg: columns(&tr, ["roll_deg", "pitch_deg", "yaw_deg"])?,
            rate: columns(&tr, ["p_radps", "q_radps", "r_radps"])?,
        };
        if e.len() != tr.len() {
            return Err(ReportError::RowCountMismatch {
                estimate: e.path().to_owned(),
                estimate_rows: e.len(),
                truth: tr.path().to_owned(),
                truth_rows: tr.len(),
            });
        }
        check_monotonic(&tr, &t, "t_true_s")?;

        let gps_t = g.column("t_true_s")?;
        let gps_pos = columns(&g, ["n_m", "e_m", "d_m"])?;
        let gps_vel = columns(&g, ["vn_mps", "ve_mps", "vd_mps"])?;
        let baro_t = b.column("t_true_s")?;
        let baro_alt = b.column("alt_m")?;
        Ok(Self {
            t,
            est,
            truth,
            gps_t,
            gps_pos,
            gps_vel,
            baro_t,
            baro_alt,
        })
    }

    /// The truth's component `f` linearly interpolated at time `at`; `None` outside the truth's span.
    pub(crate) fn truth_at(&self, at: f64, f: &[f64]) -> Option<f64> {
        let t = &self.t;
        let (first, last) = (*t.first()?, *t.last()?);
        if !(at >= first && at <= last) {
            return None;
        }
        let i = t.partition_point(|&x| x <= at); // first index with t > at, ≥ 1 here
        if i >= t.len() {
            return f.last().copied();
        }
        let (t0, t1) = (t[i - 1], t[i]);
        let w = if t1 > t0 { (at - t0) / (t1 - t0) } else { 0.0 };
        Some(f[i - 1] + w * (f[i] - f[i - 1]))
    }
}
