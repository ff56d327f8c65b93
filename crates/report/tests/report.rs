//! The report against synthetic runs whose errors are known.

mod support;

use std::path::Path;

use heli_report::{
    metrics, metrics_with, plots, summary_table, write_report_json, Metrics, MetricsOptions,
    ReportError, PLOT_FILES,
};
use support::{scratch, set_cell, Synth};

const TOL: f64 = 1e-6;

fn close(a: f64, b: f64, what: &str) {
    assert!((a - b).abs() < TOL, "{what}: {a} vs {b}");
}

fn run(name: &str, s: &Synth) -> (std::path::PathBuf, Metrics) {
    let dir = scratch(name);
    s.write(&dir);
    let m = metrics(&dir, 10.0, Some(s.hover_point)).unwrap();
    (dir, m)
}

#[test]
fn a_perfect_estimate_has_zero_error() {
    let (_, m) = run("perfect", &Synth::default());
    let e = m.estimation_error;
    for (v, what) in [
        (e.pos_h_rms_m, "pos_h"),
        (e.pos_v_rms_m, "pos_v"),
        (e.vel_h_rms_mps, "vel_h"),
        (e.vel_v_rms_mps, "vel_v"),
        (e.roll_rms_deg, "roll"),
        (e.pitch_rms_deg, "pitch"),
        (e.yaw_rms_deg, "yaw"),
        (e.alt_std_m, "alt_std"),
        (m.gps_raw_error.pos_h_rms_m, "gps"),
    ] {
        assert!(v.abs() < 1e-4, "{what} = {v}");
    }
}

#[test]
fn a_constant_one_metre_north_offset_is_one_metre_horizontal_rms() {
    let s = Synth {
        pos_offset_m: [1.0, 0.0, 0.0],
        ..Synth::default()
    };
    let (_, m) = run("north_offset", &s);
    close(m.estimation_error.pos_h_rms_m, 1.0, "pos_h");
    close(m.estimation_error.pos_v_rms_m, 0.0, "pos_v");
    close(m.estimation_error.alt_std_m, 0.0, "alt_std");
}

#[test]
fn a_three_four_offset_is_five_metres_and_a_down_offset_is_vertical_only() {
    let s = Synth {
        pos_offset_m: [3.0, -4.0, 0.7],
        ..Synth::default()
    };
    let (_, m) = run("345_offset", &s);
    close(m.estimation_error.pos_h_rms_m, 5.0, "pos_h");
    close(m.estimation_error.pos_v_rms_m, 0.7, "pos_v");
    // A constant altitude bias has no spread.
    close(m.estimation_error.alt_std_m, 0.0, "alt_std");
}

#[test]
fn a_sinusoidal_altitude_error_has_std_amplitude_over_root_two() {
    // 25 s at 75 Hz, window 5..25 s: exactly 10 periods of 2 s, sampled uniformly.
    let amplitude = 0.8;
    let s = Synth {
        alt_sin: (amplitude, 2.0),
        pos_offset_m: [0.0, 0.0, 0.3],
        ..Synth::default()
    };
    let (_, m) = run("alt_sin", &s);
    close(
        m.estimation_error.alt_std_m,
        amplitude / 2f64.sqrt(),
        "alt_std",
    );
    // The RMS keeps the bias the std removes: √(0.3² + A²/2).
    close(
        m.estimation_error.pos_v_rms_m,
        (0.09 + amplitude * amplitude / 2.0).sqrt(),
        "pos_v",
    );
    close(m.estimation_error.pos_h_rms_m, 0.0, "pos_h");
}

#[test]
fn velocity_offsets_split_into_horizontal_and_vertical() {
    let s = Synth {
        vel_offset_mps: [0.3, -0.4, 0.25],
        ..Synth::default()
    };
    let (_, m) = run("vel_offset", &s);
    close(m.estimation_error.vel_h_rms_mps, 0.5, "vel_h");
    close(m.estimation_error.vel_v_rms_mps, 0.25, "vel_v");
}

#[test]
fn yaw_179_against_minus_179_is_two_degrees_of_error() {
    let s = Synth {
        truth_euler_deg: [-179.5, 2.0, 179.0],
        est_euler_deg: [179.5, 3.5, -179.0],
        ..Synth::default()
    };
    let (_, m) = run("yaw_wrap", &s);
    close(m.estimation_error.yaw_rms_deg, 2.0, "yaw");
    close(m.estimation_error.roll_rms_deg, 1.0, "roll");
    close(m.estimation_error.pitch_rms_deg, 1.5, "pitch");
}

#[test]
fn raw_gps_error_uses_the_truth_interpolated_at_the_fix_times() {
    let s = Synth {
        gps_offset_m: [0.0, 2.0, 9.0],
        ..Synth::default()
    };
    let (_, m) = run("gps_offset", &s);
    // Linear interpolation of the 2.5 m circle between 13 ms samples is off by ~µm.
    assert!(
        (m.gps_raw_error.pos_h_rms_m - 2.0).abs() < 1e-4,
        "{}",
        m.gps_raw_error.pos_h_rms_m
    );
}

#[test]
fn hover_deviation_is_of_the_true_position_after_settling() {
    // 20 m north before 8 s: a take-off the 10 s settle leaves out; the estimate's error does not count.
    let s = Synth {
        excursion_m: 20.0,
        excursion_until_s: 8.0,
        pos_offset_m: [5.0, 0.0, 3.0],
        ..Synth::default()
    };
    let (dir, m) = run("hover", &s);
    close(m.hover.max_h_dev_m.unwrap(), 2.5, "max_h");
    close(m.hover.max_v_dev_m.unwrap(), 0.4, "max_v");
    // Settling from 0 s takes the excursion in: 20 m + 2.5 m at t = 0.
    let all = metrics(&dir, 0.0, Some(s.hover_point)).unwrap();
    close(all.hover.max_h_dev_m.unwrap(), 22.5, "max_h from 0 s");
}

#[test]
fn without_a_hover_point_the_hover_metrics_are_null() {
    let (dir, _) = run("no_hover", &Synth::default());
    let m = metrics(&dir, 10.0, None).unwrap();
    assert_eq!(m.hover.max_h_dev_m, None);
    let json = serde_json::Value::Object(m.to_json());
    assert!(json["hover"]["max_h_dev_m"].is_null());
    assert!(json["hover"]["max_v_dev_m"].is_null());
    assert!(json["estimation_error"]["pos_h_rms_m"].is_number());
}

#[test]
fn the_estimation_window_leaves_out_the_first_five_seconds_and_is_configurable() {
    let s = Synth {
        early_error_m: 10.0,
        early_error_until_s: 5.0,
        ..Synth::default()
    };
    let (dir, m) = run("window", &s);
    close(m.estimation_error.pos_h_rms_m, 0.0, "default window");
    let all = metrics_with(
        &dir,
        &MetricsOptions {
            estimation_start_s: 0.0,
            ..MetricsOptions::default()
        },
    )
    .unwrap();
    // 375 of 1875 rows are 10 m off: √(375·100 / 1875) = √20.
    close(all.estimation_error.pos_h_rms_m, 20f64.sqrt(), "from 0 s");
}

#[test]
fn columns_are_read_by_name_not_position() {
    let s = Synth {
        pos_offset_m: [1.0, 0.0, 0.0],
        vel_offset_mps: [0.0, 0.0, 0.2],
        ..Synth::default()
    };
    let (_, straight) = run("order_straight", &s);
    let (_, reversed) = run(
        "order_reversed",
        &Synth {
            truth_columns_reversed: true,
            ..s
        },
    );
    assert_eq!(straight, reversed);
}

#[test]
fn an_empty_gps_file_gives_a_null_gps_metric() {
    let s = Synth {
        gps_rate_hz: 0.0,
        ..Synth::default()
    };
    let (dir, m) = run("no_gps", &s);
    assert!(m.gps_raw_error.pos_h_rms_m.is_nan());
    let json = serde_json::Value::Object(m.to_json());
    assert!(json["gps_raw_error"]["pos_h_rms_m"].is_null());
    // The plots still draw (no GPS series).
    assert_eq!(plots(&dir, None).unwrap().len(), 5);
}

#[test]
fn report_json_nests_the_metrics_beside_the_callers_keys() {
    let s = Synth {
        pos_offset_m: [1.0, 0.0, 0.0],
        ..Synth::default()
    };
    let (dir, m) = run("json", &s);
    let mut extra = serde_json::Map::new();
    extra.insert("scenario".into(), "hover".into());
    extra.insert("seed".into(), 42.into());
    extra.insert(
        "frames".into(),
        serde_json::json!({ "sent": 1875, "lost": 0 }),
    );
    let path = dir.join("report.json");
    write_report_json(&path, &m, extra).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(v["scenario"], "hover");
    assert_eq!(v["seed"], 42);
    assert_eq!(v["frames"]["sent"], 1875);
    close(
        v["estimation_error"]["pos_h_rms_m"].as_f64().unwrap(),
        1.0,
        "json pos_h",
    );
    for key in [
        "pos_h_rms_m",
        "pos_v_rms_m",
        "vel_h_rms_mps",
        "vel_v_rms_mps",
        "roll_rms_deg",
        "pitch_rms_deg",
        "yaw_rms_deg",
        "alt_std_m",
    ] {
        assert!(v["estimation_error"][key].is_number(), "{key}");
    }
    assert!(v["gps_raw_error"]["pos_h_rms_m"].is_number());
    close(
        v["hover"]["max_h_dev_m"].as_f64().unwrap(),
        2.5,
        "json max_h",
    );
    assert!(v["hover"]["max_v_dev_m"].is_number());
}

#[test]
fn the_summary_table_lists_every_metric_aligned() {
    let (dir, _) = run("table", &Synth::default());
    let m = metrics(&dir, 10.0, None).unwrap();
    let t = summary_table(&m);
    print!("{t}");
    let lines: Vec<&str> = t.lines().collect();
    assert_eq!(lines.len(), 2 + 11);
    for needle in [
        "horizontal RMS",
        "yaw RMS",
        "altitude error std",
        "raw GPS",
        "hover",
    ] {
        assert!(t.contains(needle), "{needle}");
    }
    // Values right-aligned in one column: every row's unit starts at the same place.
    let col = lines[2].rfind("  ").unwrap();
    assert!(lines[2..].iter().all(|l| l.rfind("  ") == Some(col)), "{t}");
    assert!(lines.last().unwrap().contains("n/a"));
}

#[test]
fn a_peer_column_sits_beside_the_estimation_rows_only() {
    let (dir, _) = run("table-peer", &Synth::default());
    let m = metrics(&dir, 10.0, None).unwrap();
    let mut peer = m.estimation_error;
    peer.yaw_rms_deg = 12.345;
    let t = heli_report::summary_table_with_peer(&m, Some(&peer));
    let lines: Vec<&str> = t.lines().collect();
    assert_eq!(lines.len(), 2 + 11);
    assert!(lines[0].contains("PX4 EKF2"), "{t}");
    let yaw = lines.iter().find(|l| l.contains("yaw RMS")).unwrap();
    assert!(yaw.contains("12.345"), "{t}");
    // Non-estimation rows have an empty peer cell: their unit starts where the others' do.
    let col = lines[2].rfind("  ").unwrap();
    assert!(lines[2..].iter().all(|l| l.rfind("  ") == Some(col)), "{t}");
    assert!(!lines.last().unwrap().contains("n/a  n/a"), "{t}");
    // The same metrics, computed from a peer's estimate file with the estimate's columns, are equal.
    std::fs::copy(dir.join("estimate.csv"), dir.join("peer.csv")).unwrap();
    let of_peer =
        heli_report::metrics_of(&dir, "peer.csv", &heli_report::MetricsOptions::default()).unwrap();
    assert_eq!(of_peer.estimation_error, m.estimation_error);
}

// ---- errors ----

fn err(dir: &Path) -> ReportError {
    metrics(dir, 10.0, None).unwrap_err()
}

#[test]
fn a_missing_column_names_the_file_and_the_column() {
    let dir = scratch("missing_column");
    Synth::default().write(&dir);
    support::edit_line(&dir, "estimate.csv", 1, |l| {
        l.replace(",x_m,", ",x_metres,")
    });
    let e = err(&dir);
    match &e {
        ReportError::MissingColumn { file, column } => {
            assert!(file.ends_with("estimate.csv"));
            assert_eq!(column, "x_m");
        }
        other => panic!("{other:?}"),
    }
    let msg = e.to_string();
    assert!(msg.contains("estimate.csv") && msg.contains("x_m"), "{msg}");
}

#[test]
fn a_bad_number_names_the_file_line_and_column() {
    let dir = scratch("bad_number");
    Synth::default().write(&dir);
    set_cell(&dir, "truth.csv", 7, "z_m", "-5.0x");
    let e = err(&dir);
    match &e {
        ReportError::BadNumber {
            file,
            line,
            column,
            text,
        } => {
            assert!(file.ends_with("truth.csv"));
            assert_eq!((*line, column.as_str(), text.as_str()), (7, "z_m", "-5.0x"));
        }
        other => panic!("{other:?}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains("truth.csv") && msg.contains("line 7") && msg.contains("z_m"),
        "{msg}"
    );
}

#[test]
fn an_empty_cell_is_a_bad_number_too() {
    let dir = scratch("empty_cell");
    Synth::default().write(&dir);
    set_cell(&dir, "gps.csv", 3, "e_m", "");
    assert!(matches!(
        err(&dir),
        ReportError::BadNumber { line: 3, ref column, .. } if column == "e_m"
    ));
}

#[test]
fn mismatched_row_counts_are_refused() {
    let s = Synth::default();
    let dir = scratch("row_count");
    s.write(&dir);
    let path = dir.join("truth.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines.pop();
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let e = err(&dir);
    match &e {
        ReportError::RowCountMismatch {
            estimate_rows,
            truth_rows,
            ..
        } => assert_eq!((*estimate_rows, *truth_rows), (s.rows(), s.rows() - 1)),
        other => panic!("{other:?}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains("estimate.csv") && msg.contains("truth.csv"),
        "{msg}"
    );
}

#[test]
fn a_short_row_names_its_line() {
    let dir = scratch("ragged");
    Synth::default().write(&dir);
    support::edit_line(&dir, "baro.csv", 4, |l| {
        l.split(',').next().unwrap().to_owned()
    });
    let e = err(&dir);
    assert!(
        matches!(
            e,
            ReportError::RaggedRow {
                line: 4,
                expected: 2,
                found: 1,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("baro.csv line 4"), "{e}");
}

#[test]
fn a_missing_file_is_an_io_error_naming_it() {
    let dir = scratch("missing_file");
    Synth::default().write(&dir);
    std::fs::remove_file(dir.join("gps.csv")).unwrap();
    let e = err(&dir);
    assert!(
        matches!(&e, ReportError::Io { path, .. } if path.ends_with("gps.csv")),
        "{e:?}"
    );
    assert!(e.to_string().contains("gps.csv"));
}

#[test]
fn truth_time_going_back_is_refused() {
    let dir = scratch("time_back");
    Synth::default().write(&dir);
    set_cell(&dir, "truth.csv", 10, "t_true_s", "0.0");
    let e = err(&dir);
    assert!(
        matches!(&e, ReportError::NotMonotonic { line: 10, column, .. } if column == "t_true_s"),
        "{e:?}"
    );
}

// ---- plots ----

/// Point counts of every <polyline> in an SVG.
fn polyline_sizes(doc: &roxmltree::Document<'_>) -> Vec<usize> {
    doc.descendants()
        .filter(|n| n.has_tag_name("polyline"))
        .map(|n| {
            n.attribute("points")
                .unwrap_or("")
                .split_whitespace()
                .count()
        })
        .collect()
}

#[test]
fn plots_are_written_as_well_formed_svg_with_labels_and_legends() {
    let s = Synth {
        pos_offset_m: [1.0, 0.0, 0.0],
        alt_sin: (0.5, 3.0),
        ..Synth::default()
    };
    let (dir, _) = run("plots", &s);
    let paths = plots(&dir, Some(s.hover_point)).unwrap();
    assert_eq!(paths.len(), 5);
    let expected_text: [&[&str]; 5] = [
        &[
            "time t (s)",
            "vn (m/s)",
            "ve (m/s)",
            "vd (m/s)",
            "estimate",
            "truth",
            "GPS",
            "Fig. 11",
        ],
        &[
            "time t (s)",
            "n (m)",
            "e (m)",
            "d (m)",
            "estimate",
            "truth",
            "GPS",
            "Fig. 12",
        ],
        &[
            "time t (s)",
            "p (deg/s)",
            "q (deg/s)",
            "pitch (deg)",
            "estimate",
            "truth",
            "Fig. 13",
        ],
        &[
            "time t (s)",
            "altitude (m)",
            "barometer",
            "GPS",
            "estimate",
            "truth",
            "Fig. 14",
        ],
        &[
            "time t (s)",
            "horizontal error (m)",
            "vertical error (m)",
            "estimate",
            "truth",
            "Fig. 15",
        ],
    ];
    for ((path, name), texts) in paths.iter().zip(PLOT_FILES).zip(expected_text) {
        assert_eq!(path, &dir.join(name));
        let svg = std::fs::read_to_string(path).unwrap();
        assert!(svg.trim_start().starts_with("<svg"), "{name}");
        let doc = roxmltree::Document::parse(&svg).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(doc.root_element().tag_name().name(), "svg");
        let text: String = doc
            .descendants()
            .filter(|n| n.is_text())
            .filter_map(|n| n.text())
            .collect::<Vec<_>>()
            .join("|");
        for t in texts {
            assert!(text.contains(t), "{name} lacks the text {t:?}");
        }
        assert!(!polyline_sizes(&doc).is_empty(), "{name} has no line");
    }
}

#[test]
fn the_hover_plot_without_a_hover_point_shows_the_estimate_error() {
    let (dir, _) = run("plots_no_hover", &Synth::default());
    plots(&dir, None).unwrap();
    let svg = std::fs::read_to_string(dir.join("hover_error.svg")).unwrap();
    assert!(svg.contains("no hover point"));
    roxmltree::Document::parse(&svg).unwrap();
}

#[test]
fn long_runs_are_decimated_to_at_most_2000_points_per_series() {
    // 120 s at 75 Hz: 9000 rows.
    let s = Synth {
        duration_s: 120.0,
        ..Synth::default()
    };
    let (dir, _) = run("decimate", &s);
    let paths = plots(&dir, Some(s.hover_point)).unwrap();
    for path in paths {
        let svg = std::fs::read_to_string(&path).unwrap();
        let doc = roxmltree::Document::parse(&svg).unwrap();
        let sizes = polyline_sizes(&doc);
        let max = sizes.iter().copied().max().unwrap();
        assert!(max <= 2000 && max > 1000, "{}: {max}", path.display());
        assert!(
            svg.len() < 600_000,
            "{}: {} bytes",
            path.display(),
            svg.len()
        );
    }
}
