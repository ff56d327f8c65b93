//! A flight's reference trajectory for `heli-sim replay --truth`: what a user measured the helicopter
//! did (RTK GPS, motion capture, or the simulator's own `truth.csv`), read from a CSV file and
//! sampled at each estimate row's time, so a recorded flight is scored as a simulated one is.
//!
//! The format (`docs/capture-format.md`, "Reference trajectory") is the simulator's `truth.csv`:
//!
//! ```text
//! # origin: 48.8566, 2.3522, 100.0
//! t_true_s,x_m,y_m,z_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,p_radps,q_radps,r_radps
//! 0.013000,0.0000,0.0000,0.0000,0.0000,0.0000,0.0000,0.1000,-0.2000,45.0000,0.00000,0.00000,0.00000
//! ```
//!
//! * `t_true_s`: time on the capture's clock (its `t_ns`), s; rows in increasing time.
//! * Position NED, m; velocity NED, m/s; roll, pitch, yaw (ZYX Euler, body to NED), deg; body rates
//!   p, q, r, rad/s (optional: without them the rate errors are not scored). Other columns are
//!   ignored (the simulator's `on_ground` and wind).
//! * Without an `# origin:` line the position is in the estimate's own frame, as the simulator writes
//!   it: horizontally about the filter's origin (its first GPS fix), vertically the altitude above the
//!   take-off point, negated (z down). With `# origin: lat_deg, lon_deg, h_m` (WGS-84, ellipsoidal
//!   height) the position is NED about that point: the replay moves it into the estimate's frame
//!   through ECEF horizontally, and takes z relative to the first row's (the reference's start, on
//!   the gear: the estimate's vertical zero is the barometer there).
//! * Blank lines and other lines starting with `#` are ignored.

use std::fmt;
use std::path::{Path, PathBuf};

use heli_ekf::geodesy::{geodetic_to_ecef, Geodetic, LocalNed};
use nalgebra::Vector3;

/// The columns a reference must have, in the simulator's `truth.csv` names.
pub const REQUIRED_COLUMNS: [&str; 10] = [
    "t_true_s",
    "x_m",
    "y_m",
    "z_m",
    "vn_mps",
    "ve_mps",
    "vd_mps",
    "roll_deg",
    "pitch_deg",
    "yaw_deg",
];

/// The optional body-rate columns.
pub const RATE_COLUMNS: [&str; 3] = ["p_radps", "q_radps", "r_radps"];

/// Why a reference file cannot be used: the file, the line (1-based) and, where one applies, the
/// column.
#[derive(Debug)]
pub struct ReferenceError {
    /// The file.
    pub path: PathBuf,
    /// The line, 1-based (0: the file as a whole).
    pub line: usize,
    /// The column's name, where one applies.
    pub column: Option<String>,
    /// What is wrong.
    pub what: String,
}

impl fmt::Display for ReferenceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if self.line > 0 {
            write!(f, " line {}", self.line)?;
        }
        if let Some(c) = &self.column {
            write!(f, ", column {c}")?;
        }
        write!(f, ": {}", self.what)
    }
}

impl std::error::Error for ReferenceError {}

/// One reference sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceSample {
    /// Capture time, s.
    pub t_s: f64,
    /// Position NED, m (in the file's frame).
    pub pos: Vector3<f64>,
    /// Velocity NED, m/s.
    pub vel: Vector3<f64>,
    /// Roll, pitch, yaw, deg.
    pub euler_deg: Vector3<f64>,
    /// p, q, r, rad/s (NaN when the file has none).
    pub rates: Vector3<f64>,
}

/// A reference trajectory.
#[derive(Debug, Clone)]
pub struct Reference {
    /// The file it came from.
    pub path: PathBuf,
    /// The geodetic origin of its NED positions (`None`: the estimate's frame).
    pub origin: Option<Geodetic>,
    /// Whether it has body rates.
    pub has_rates: bool,
    samples: Vec<ReferenceSample>,
}

impl Reference {
    /// Reads `path`.
    pub fn read(path: &Path) -> Result<Self, ReferenceError> {
        let text = std::fs::read_to_string(path).map_err(|e| ReferenceError {
            path: path.to_owned(),
            line: 0,
            column: None,
            what: e.to_string(),
        })?;
        Self::parse(path, &text)
    }

    /// Parses the text of a reference file (`path` names it in errors).
    pub fn parse(path: &Path, text: &str) -> Result<Self, ReferenceError> {
        let err = |line: usize, column: Option<&str>, what: String| ReferenceError {
            path: path.to_owned(),
            line,
            column: column.map(str::to_owned),
            what,
        };
        let mut origin = None;
        let mut header: Option<(Vec<usize>, Option<[usize; 3]>, usize)> = None;
        let mut samples: Vec<ReferenceSample> = Vec::new();
        for (k, raw) in text.lines().enumerate() {
            let line_no = k + 1;
            let line = raw.trim();
            if line.is_empty() {
                continue;
            }
            if let Some(comment) = line.strip_prefix('#') {
                if let Some(o) = comment.trim().strip_prefix("origin:") {
                    if header.is_some() {
                        return Err(err(
                            line_no,
                            None,
                            "the origin line must come before the header".into(),
                        ));
                    }
                    origin = Some(parse_origin(o).map_err(|w| err(line_no, None, w))?);
                }
                continue;
            }
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            let Some((required, rates, width)) = &header else {
                let find = |name: &str| cells.iter().position(|c| *c == name);
                let mut required = Vec::new();
                for name in REQUIRED_COLUMNS {
                    match find(name) {
                        Some(i) => required.push(i),
                        None => {
                            return Err(err(
                                line_no,
                                Some(name),
                                format!("no column \"{name}\" in the header"),
                            ))
                        }
                    }
                }
                let rates = match RATE_COLUMNS.map(find) {
                    [Some(p), Some(q), Some(r)] => Some([p, q, r]),
                    [None, None, None] => None,
                    _ => return Err(err(
                        line_no,
                        None,
                        "the rate columns p_radps, q_radps, r_radps come together or not at all"
                            .into(),
                    )),
                };
                header = Some((required, rates, cells.len()));
                continue;
            };
            if cells.len() != *width {
                return Err(err(
                    line_no,
                    None,
                    format!("{} cells, the header has {width}", cells.len()),
                ));
            }
            let number = |i: usize, name: &str| -> Result<f64, ReferenceError> {
                let cell = cells.get(i).copied().unwrap_or("");
                match cell.parse::<f64>() {
                    Ok(v) if v.is_finite() => Ok(v),
                    _ => Err(err(
                        line_no,
                        Some(name),
                        format!("\"{cell}\" is not a finite number"),
                    )),
                }
            };
            let mut v = [0.0; 10];
            for ((slot, &i), name) in v.iter_mut().zip(required.iter()).zip(REQUIRED_COLUMNS) {
                *slot = number(i, name)?;
            }
            let rates = match rates {
                Some(idx) => {
                    let mut r = [0.0; 3];
                    for ((slot, &i), name) in r.iter_mut().zip(idx.iter()).zip(RATE_COLUMNS) {
                        *slot = number(i, name)?;
                    }
                    Vector3::from(r)
                }
                None => Vector3::repeat(f64::NAN),
            };
            if let Some(prev) = samples.last() {
                if v[0] <= prev.t_s {
                    return Err(err(
                        line_no,
                        Some("t_true_s"),
                        format!(
                            "time {} s is not after the previous row's {} s",
                            v[0], prev.t_s
                        ),
                    ));
                }
            }
            samples.push(ReferenceSample {
                t_s: v[0],
                pos: Vector3::new(v[1], v[2], v[3]),
                vel: Vector3::new(v[4], v[5], v[6]),
                euler_deg: Vector3::new(v[7], v[8], v[9]),
                rates,
            });
        }
        let Some((_, rates, _)) = header else {
            return Err(err(0, None, "no header line".into()));
        };
        if samples.is_empty() {
            return Err(err(0, None, "no rows".into()));
        }
        Ok(Self {
            path: path.to_owned(),
            origin,
            has_rates: rates.is_some(),
            samples,
        })
    }

    /// The rows.
    pub fn samples(&self) -> &[ReferenceSample] {
        &self.samples
    }

    /// The reference at `t_s`, linearly interpolated between the rows around it (angles along the
    /// shorter way); `None` outside the rows' span.
    pub fn at(&self, t_s: f64) -> Option<ReferenceSample> {
        let s = &self.samples;
        let (first, last) = (s.first()?, s.last()?);
        if !(t_s >= first.t_s && t_s <= last.t_s) {
            return None;
        }
        let i = s.partition_point(|x| x.t_s <= t_s);
        let (a, b) = match (i.checked_sub(1).and_then(|k| s.get(k)), s.get(i)) {
            (Some(a), Some(b)) => (a, b),
            (Some(a), None) => return Some(*a),
            _ => return None,
        };
        let w = (t_s - a.t_s) / (b.t_s - a.t_s);
        let lerp = |x: Vector3<f64>, y: Vector3<f64>| x + (y - x) * w;
        let angle = |x: f64, y: f64| {
            let d = (y - x + 180.0).rem_euclid(360.0) - 180.0;
            let v = x + d * w;
            (v + 180.0).rem_euclid(360.0) - 180.0
        };
        Some(ReferenceSample {
            t_s,
            pos: lerp(a.pos, b.pos),
            vel: lerp(a.vel, b.vel),
            euler_deg: Vector3::from_fn(|k, _| angle(a.euler_deg[k], b.euler_deg[k])),
            rates: lerp(a.rates, b.rates),
        })
    }

    /// `sample` in the estimate's frame `estimate_frame` (see the module documentation); `None`
    /// when the reference has an origin and the estimate has no frame yet.
    pub fn in_estimate_frame(
        &self,
        sample: &ReferenceSample,
        estimate_frame: Option<&LocalNed>,
    ) -> Option<ReferenceSample> {
        let Some(origin) = self.origin else {
            return Some(*sample);
        };
        let frame = estimate_frame?;
        let own = LocalNed::new(geodetic_to_ecef(origin));
        let h = frame.position(own.to_ecef(sample.pos));
        let z0 = self.samples.first().map_or(0.0, |s| s.pos.z);
        Some(ReferenceSample {
            pos: Vector3::new(h.x, h.y, sample.pos.z - z0),
            vel: frame.velocity(own.velocity_to_ecef(sample.vel)),
            ..*sample
        })
    }
}

fn parse_origin(text: &str) -> Result<Geodetic, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|c| c.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("origin \"{}\" is not lat_deg, lon_deg, h_m", text.trim()))?;
    match v[..] {
        [lat, lon, h]
            if lat.abs() <= 90.0 && lon.is_finite() && h.is_finite() && lat.is_finite() =>
        {
            Ok(Geodetic {
                lat_rad: lat.to_radians(),
                lon_rad: lon.to_radians(),
                h_m: h,
            })
        }
        _ => Err(format!(
            "origin \"{}\" is not lat_deg, lon_deg, h_m (latitude within ±90°)",
            text.trim()
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "t_true_s,x_m,y_m,z_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg";

    fn parse(text: &str) -> Result<Reference, String> {
        Reference::parse(Path::new("ref.csv"), text).map_err(|e| e.to_string())
    }

    #[test]
    fn the_simulators_truth_file_reads_and_interpolates() {
        let text = "t_true_s,x_m,y_m,z_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,p_radps,q_radps,r_radps,on_ground,wind_n_mps,wind_e_mps,wind_d_mps\n\
            1.0,0,0,0,1,0,0,0,0,179,0.1,0,0,1,0,0,0\n\
            2.0,1,2,-1,1,0,0,10,0,-179,0.3,0,0,0,0,0,0\n";
        let r = parse(text).expect("reads");
        assert!(r.has_rates && r.origin.is_none());
        let m = r.at(1.5).expect("inside");
        assert_eq!(m.pos, Vector3::new(0.5, 1.0, -0.5));
        assert!((m.euler_deg.x - 5.0).abs() < 1e-12);
        // 179° → −179° the short way, through 180°.
        assert!(
            (m.euler_deg.z.abs() - 180.0).abs() < 1e-9,
            "{}",
            m.euler_deg.z
        );
        assert!((m.rates.x - 0.2).abs() < 1e-12);
        assert!(r.at(0.5).is_none() && r.at(2.5).is_none());
        assert_eq!(r.at(2.0).map(|s| s.pos), Some(Vector3::new(1.0, 2.0, -1.0)));
    }

    #[test]
    fn an_origin_moves_the_reference_into_the_estimate_frame() {
        let text = format!("# origin: 48.8566, 2.3522, 100.0\n{HEADER}\n0,10,0,-2,1,0,0,0,0,0\n1,11,0,-3,1,0,0,0,0,0\n");
        let r = parse(&text).expect("reads");
        assert!(!r.has_rates && r.at(0.5).is_some_and(|s| s.rates.x.is_nan()));
        let origin = r.origin.expect("origin");
        // The estimate's frame 10 m north of the reference's origin.
        let own = LocalNed::new(geodetic_to_ecef(origin));
        let est = LocalNed::new(own.to_ecef(Vector3::new(10.0, 0.0, 0.0)));
        let s = r
            .in_estimate_frame(&r.samples()[1], Some(&est))
            .expect("frame");
        assert!(
            (s.pos - Vector3::new(1.0, 0.0, -1.0)).norm() < 1e-3,
            "{}",
            s.pos
        );
        assert!((s.vel - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-5);
        assert!(r.in_estimate_frame(&r.samples()[1], None).is_none());
    }

    #[test]
    fn the_documented_example_and_errors_are_the_codes() {
        let doc = include_str!("../../../docs/capture-format.md");
        let section = &doc[doc.find("## Reference trajectory").expect("section")..];
        let example = section
            .split("```text\n")
            .nth(1)
            .and_then(|b| b.split("```").next())
            .expect("example");
        let r = parse(example).expect("the example reads");
        assert!(r.has_rates && r.origin.is_some() && r.samples().len() == 1);
        for text in [
            format!("{HEADER}\n0,0,0,0,0,0,0,0,0,0\n1,0,0,abc,0,0,0,0,0,0\n"),
            "t_true_s,x_m\n0,0\n".to_owned(),
            format!("{HEADER}\n0,0,0,0,0,0,0,0,0\n"),
        ] {
            let e = parse(&text).expect_err("malformed");
            assert!(section.contains(&format!("\n{e}\n")), "{e} not in the doc");
        }
        for column in REQUIRED_COLUMNS.iter().chain(RATE_COLUMNS.iter()) {
            assert!(section.contains(&format!("`{column}`")), "{column}");
        }
    }

    #[test]
    fn a_malformed_file_names_the_line_and_the_column() {
        assert_eq!(
            parse(&format!(
                "{HEADER}\n0,0,0,0,0,0,0,0,0,0\n1,0,0,abc,0,0,0,0,0,0\n"
            ))
            .err(),
            Some("ref.csv line 3, column z_m: \"abc\" is not a finite number".into())
        );
        assert_eq!(
            parse("t_true_s,x_m\n0,0\n").err(),
            Some("ref.csv line 1, column y_m: no column \"y_m\" in the header".into())
        );
        assert_eq!(
            parse(&format!("{HEADER}\n0,0,0,0,0,0,0,0,0\n")).err(),
            Some("ref.csv line 2: 9 cells, the header has 10".into())
        );
        assert_eq!(
            parse(&format!(
                "{HEADER}\n1,0,0,0,0,0,0,0,0,0\n1,0,0,0,0,0,0,0,0,0\n"
            ))
            .err(),
            Some(
                "ref.csv line 3, column t_true_s: time 1 s is not after the previous row's 1 s"
                    .into()
            )
        );
        assert_eq!(
            parse(&format!("{HEADER}\n0,0,0,0,0,0,inf,0,0,0\n")).err(),
            Some("ref.csv line 2, column vd_mps: \"inf\" is not a finite number".into())
        );
        assert_eq!(
            parse(&format!("# origin: 91, 0, 0\n{HEADER}\n")).err(),
            Some("ref.csv line 1: origin \"91, 0, 0\" is not lat_deg, lon_deg, h_m (latitude within ±90°)".into())
        );
        assert_eq!(
            parse(&format!("{HEADER},p_radps\n")).err(),
            Some("ref.csv line 1: the rate columns p_radps, q_radps, r_radps come together or not at all".into())
        );
        assert_eq!(
            parse(&format!("{HEADER}\n")).err(),
            Some("ref.csv: no rows".into())
        );
        assert_eq!(parse("").err(), Some("ref.csv: no header line".into()));
        assert!(Reference::read(Path::new("/nonexistent/ref.csv"))
            .err()
            .is_some_and(|e| e.to_string().starts_with("/nonexistent/ref.csv: ")));
    }
}
