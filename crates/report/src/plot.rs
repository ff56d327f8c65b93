//! The SVG figures after the paper's Figs. 11–15, drawn with `plotters`' SVG backend.

use std::fmt::Display;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::data::Run;
use crate::ReportError;

/// Largest number of points drawn per series: longer series are decimated by a constant stride.
pub const MAX_POINTS_PER_SERIES: usize = 2000;

/// The files [`plots`] writes, in order.
pub const PLOT_FILES: [&str; 5] = [
    "velocity.svg",
    "position.svg",
    "rate_pitch.svg",
    "altitude.svg",
    "hover_error.svg",
];

const WIDTH: u32 = 1000;
const PANEL_HEIGHT: u32 = 280;
const TITLE_HEIGHT: u32 = 40;
const FONT: &str = "sans-serif";
const TIME_LABEL: &str = "time t (s)";

const ESTIMATE: RGBColor = RGBColor(0x1f, 0x5f, 0xd0);
const TRUTH: RGBColor = BLACK;
const GPS: RGBColor = RGBColor(0xd0, 0x30, 0x20);
const BARO: RGBColor = RGBColor(0x20, 0x90, 0x40);

#[derive(Clone, Copy)]
enum Kind {
    Line,
    Points,
}

struct Series<'a> {
    label: &'static str,
    color: RGBColor,
    kind: Kind,
    t: &'a [f64],
    y: Vec<f64>,
}

impl<'a> Series<'a> {
    fn line(label: &'static str, color: RGBColor, t: &'a [f64], y: Vec<f64>) -> Self {
        Self {
            label,
            color,
            kind: Kind::Line,
            t,
            y,
        }
    }

    fn points(label: &'static str, color: RGBColor, t: &'a [f64], y: Vec<f64>) -> Self {
        Self {
            label,
            color,
            kind: Kind::Points,
            t,
            y,
        }
    }

    /// At most [`MAX_POINTS_PER_SERIES`] finite points, by a constant stride.
    fn decimated(&self) -> Vec<(f64, f64)> {
        let n = self.t.len().min(self.y.len());
        let stride = n.div_ceil(MAX_POINTS_PER_SERIES).max(1);
        (0..n)
            .step_by(stride)
            .map(|i| (self.t[i], self.y[i]))
            .filter(|(t, y)| t.is_finite() && y.is_finite())
            .collect()
    }
}

struct Panel<'a> {
    caption: String,
    y_label: &'static str,
    series: Vec<Series<'a>>,
}

/// `lo..hi` of the values, padded by 5 %, never empty.
fn range(values: impl Iterator<Item = f64>, pad: bool) -> std::ops::Range<f64> {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() || !hi.is_finite() {
        return 0.0..1.0;
    }
    if hi - lo < 1e-9 {
        return lo - 1.0..hi + 1.0;
    }
    let p = if pad { 0.05 * (hi - lo) } else { 0.0 };
    lo - p..hi + p
}

fn plot_err<E: Display>(path: &Path) -> impl Fn(E) -> ReportError + '_ {
    move |e| ReportError::Plot {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

/// One SVG: a title, then the panels stacked, time on every x axis.
fn figure(path: &Path, title: &str, panels: Vec<Panel<'_>>) -> Result<(), ReportError> {
    let height = TITLE_HEIGHT + PANEL_HEIGHT * panels.len() as u32;
    let root = SVGBackend::new(path, (WIDTH, height)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err(path))?;
    let body = root.titled(title, (FONT, 22)).map_err(plot_err(path))?;
    let areas = body.split_evenly((panels.len(), 1));
    for (area, panel) in areas.iter().zip(&panels) {
        let data: Vec<Vec<(f64, f64)>> = panel.series.iter().map(Series::decimated).collect();
        let xs = range(data.iter().flatten().map(|p| p.0), false);
        let ys = range(data.iter().flatten().map(|p| p.1), true);
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.caption, (FONT, 16))
            .margin(8)
            .x_label_area_size(38)
            .y_label_area_size(64)
            .build_cartesian_2d(xs, ys)
            .map_err(plot_err(path))?;
        chart
            .configure_mesh()
            .x_desc(TIME_LABEL)
            .y_desc(panel.y_label)
            .light_line_style(WHITE)
            .label_style((FONT, 13))
            .draw()
            .map_err(plot_err(path))?;
        for (s, pts) in panel.series.iter().zip(data) {
            let color = s.color;
            let width = if color == TRUTH { 2 } else { 1 };
            match s.kind {
                // The truth is drawn first and wider, so the estimate shows on top of it.
                Kind::Line => chart
                    .draw_series(LineSeries::new(pts, color.stroke_width(width)))
                    .map_err(plot_err(path))?
                    .label(s.label)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    }),
                Kind::Points => chart
                    .draw_series(pts.into_iter().map(|p| Circle::new(p, 2, color.filled())))
                    .map_err(plot_err(path))?
                    .label(s.label)
                    .legend(move |(x, y)| Circle::new((x + 10, y), 3, color.filled())),
            };
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 13))
            .draw()
            .map_err(plot_err(path))?;
    }
    root.present().map_err(plot_err(path))
}

fn neg(v: &[f64]) -> Vec<f64> {
    v.iter().map(|x| -x).collect()
}

/// Writes the five figures of the run in `dir` into `dir` and returns their paths
/// ([`PLOT_FILES`], in that order). `hover_point` (local NED, m) selects what `hover_error.svg`
/// shows: the estimate's and the truth's distance from it, or without it the estimate's error.
pub fn plots(dir: &Path, hover_point: Option<[f64; 3]>) -> Result<Vec<PathBuf>, ReportError> {
    let run = Run::read(dir, crate::ESTIMATE_CSV)?;
    let paths: Vec<PathBuf> = PLOT_FILES.iter().map(|f| dir.join(f)).collect();
    let (e, tr, t) = (&run.est, &run.truth, &run.t[..]);
    let axes = ["north", "east", "down"];

    // Fig. 11: velocity.
    const VEL_LABELS: [&str; 3] = ["vn (m/s)", "ve (m/s)", "vd (m/s)"];
    let panels = (0..3)
        .map(|k| Panel {
            caption: format!("{} velocity", axes[k]),
            y_label: VEL_LABELS[k],
            series: vec![
                Series::line("truth", TRUTH, t, tr.vel[k].clone()),
                Series::line("estimate", ESTIMATE, t, e.vel[k].clone()),
                Series::points("GPS", GPS, &run.gps_t, run.gps_vel[k].clone()),
            ],
        })
        .collect();
    figure(
        &paths[0],
        "Velocity, NED: estimate, truth, GPS (cf. Fig. 11)",
        panels,
    )?;

    // Fig. 12: position.
    const POS_LABELS: [&str; 3] = ["n (m)", "e (m)", "d (m)"];
    let panels = (0..3)
        .map(|k| Panel {
            caption: format!("{} position", axes[k]),
            y_label: POS_LABELS[k],
            series: vec![
                Series::line("truth", TRUTH, t, tr.pos[k].clone()),
                Series::line("estimate", ESTIMATE, t, e.pos[k].clone()),
                Series::points("GPS", GPS, &run.gps_t, run.gps_pos[k].clone()),
            ],
        })
        .collect();
    figure(
        &paths[1],
        "Position, local NED: estimate, truth, GPS (cf. Fig. 12)",
        panels,
    )?;

    // Fig. 13: angular rates (the paper's caption shows p, its text the pitch loop) and pitch.
    let deg = |v: &[f64]| v.iter().map(|x| x.to_degrees()).collect::<Vec<f64>>();
    let panels = vec![
        Panel {
            caption: "roll rate p".into(),
            y_label: "p (deg/s)",
            series: vec![
                Series::line("truth", TRUTH, t, deg(&tr.rate[0])),
                Series::line("estimate", ESTIMATE, t, deg(&e.rate[0])),
            ],
        },
        Panel {
            caption: "pitch rate q".into(),
            y_label: "q (deg/s)",
            series: vec![
                Series::line("truth", TRUTH, t, deg(&tr.rate[1])),
                Series::line("estimate", ESTIMATE, t, deg(&e.rate[1])),
            ],
        },
        Panel {
            caption: "pitch angle θ".into(),
            y_label: "pitch (deg)",
            series: vec![
                Series::line("truth", TRUTH, t, tr.euler_deg[1].clone()),
                Series::line("estimate", ESTIMATE, t, e.euler_deg[1].clone()),
            ],
        },
    ];
    figure(
        &paths[2],
        "Angular rates and pitch: estimate, truth (cf. Fig. 13)",
        panels,
    )?;

    // Fig. 14: altitude.
    let panels = vec![Panel {
        caption: "altitude (up, = −d of the local NED frame)".into(),
        y_label: "altitude (m)",
        series: vec![
            Series::line("truth", TRUTH, t, neg(&tr.pos[2])),
            Series::line("estimate", ESTIMATE, t, neg(&e.pos[2])),
            Series::points("GPS", GPS, &run.gps_t, neg(&run.gps_pos[2])),
            Series::line("barometer", BARO, &run.baro_t, run.baro_alt.clone()),
        ],
    }];
    figure(
        &paths[3],
        "Altitude: estimate, truth, GPS, barometer (cf. Fig. 14)",
        panels,
    )?;

    // Fig. 15: hover position error.
    let hd = |p: &[Vec<f64>; 3], n: &dyn Fn(usize) -> f64, ea: &dyn Fn(usize) -> f64| {
        (0..t.len())
            .map(|i| (p[0][i] - n(i)).hypot(p[1][i] - ea(i)))
            .collect::<Vec<f64>>()
    };
    let (title, panels) = match hover_point {
        Some(h) => {
            let up = |p: &[Vec<f64>; 3]| p[2].iter().map(|z| h[2] - z).collect::<Vec<f64>>();
            (
                "Hover: distance from the hover point, estimate and truth (cf. Fig. 15)",
                vec![
                    Panel {
                        caption: format!(
                            "horizontal distance from the hover point (n {:.1} m, e {:.1} m)",
                            h[0], h[1]
                        ),
                        y_label: "horizontal error (m)",
                        series: vec![
                            Series::line("truth", TRUTH, t, hd(&tr.pos, &|_| h[0], &|_| h[1])),
                            Series::line("estimate", ESTIMATE, t, hd(&e.pos, &|_| h[0], &|_| h[1])),
                        ],
                    },
                    Panel {
                        caption: format!("height above the hover point (altitude {:.1} m)", -h[2]),
                        y_label: "vertical error (m)",
                        series: vec![
                            Series::line("truth", TRUTH, t, up(&tr.pos)),
                            Series::line("estimate", ESTIMATE, t, up(&e.pos)),
                        ],
                    },
                ],
            )
        }
        None => (
            "Position error of the estimate (no hover point given) (cf. Fig. 15)",
            vec![
                Panel {
                    caption: "horizontal distance, estimate to truth".into(),
                    y_label: "horizontal error (m)",
                    series: vec![Series::line(
                        "estimate − truth",
                        ESTIMATE,
                        t,
                        hd(&e.pos, &|i| tr.pos[0][i], &|i| tr.pos[1][i]),
                    )],
                },
                Panel {
                    caption: "altitude error, estimate − truth (up)".into(),
                    y_label: "vertical error (m)",
                    series: vec![Series::line(
                        "estimate − truth",
                        ESTIMATE,
                        t,
                        (0..t.len()).map(|i| tr.pos[2][i] - e.pos[2][i]).collect(),
                    )],
                },
            ],
        ),
    };
    figure(&paths[4], title, panels)?;
    Ok(paths)
}
