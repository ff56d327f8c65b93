//! After a flight: `report.json`, the plots, and the summary table printed at the end.

use serde_json::{json, Map, Value};

use crate::flight::{FlightOptions, FlightResult};

/// The hover deviation counts from this time on, s: 10 s after the hand-over to the autopilot.
pub const HOVER_SETTLE_S: f64 = crate::scenario::ENGAGE_S + 10.0;

/// The header of `gps.csv`.
pub const GPS_CSV_HEADER: &str = "t_true_s,n_m,e_m,d_m,vn_mps,ve_mps,vd_mps";

/// One row of `gps.csv`: a fix at `t_ns` (true time), ECEF position and velocity, in `frame`.
pub fn write_gps_row(
    out: &mut impl std::io::Write,
    frame: &heli_ekf::geodesy::LocalNed,
    t_ns: u64,
    ecef_m: &nalgebra::Vector3<f64>,
    ecef_vel_mps: &nalgebra::Vector3<f64>,
) -> std::io::Result<()> {
    let (p, v) = (frame.position(*ecef_m), frame.velocity(*ecef_vel_mps));
    writeln!(
        out,
        "{:.6},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3}",
        t_ns as f64 * 1e-9,
        p.x,
        p.y,
        p.z,
        v.x,
        v.y,
        v.z
    )
}

/// Percentile of `values` (nearest rank); NaN when empty.
fn percentile(values: &[f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn number(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

/// Writes `report.json` and the plots into the output directory; returns the summary table.
pub fn finish(
    opts: &FlightOptions,
    result: &FlightResult,
) -> Result<String, heli_report::ReportError> {
    let dir = &opts.out_dir;
    let metrics = heli_report::metrics(dir, HOVER_SETTLE_S, result.hover_point)?;
    let abs: Vec<f64> = result
        .timing
        .timestamp_error_us
        .iter()
        .map(|e| e.abs())
        .collect();
    let lat = &result.timing.latency_ms;
    let mut extra = Map::new();
    extra.insert("scenario".into(), json!(opts.scenario.name()));
    extra.insert("duration_s".into(), number(opts.duration_s));
    extra.insert("seed".into(), json!(opts.seed));
    extra.insert(
        "process_model".into(),
        json!(match opts.model {
            heli_ekf::process::ProcessModel::Helicopter => "helicopter",
            heli_ekf::process::ProcessModel::Kinematic => "kinematic",
        }),
    );
    extra.insert("baud".into(), json!(opts.baud));
    let w = &result.world;
    extra.insert(
        "world".into(),
        json!({
            "site_lat_deg": number(w.site[0]), "site_lon_deg": number(w.site[1]), "site_h_m": number(w.site[2]),
            "gps_week": w.start.week, "gps_tow_s": number(w.start.tow_s),
            "heading_on_skids_deg": number(w.heading_rad.to_degrees()),
            "true_field_ned_ut": w.field_ned_ut.map(number),
            "wmm_declination_deg": number(w.wmm_declination_deg),
        }),
    );
    let h = &result.heading;
    extra.insert(
        "heading_alignment".into(),
        json!({
            "aligned_at_s": h.aligned_at_s.map_or(Value::Null, number),
            "turned_by_deg": h.aligned_by_rad.map_or(Value::Null, |d| number(d.to_degrees())),
            "reference_field_ned_ut": h.site_field.map_or(Value::Null, |f| json!((f.field_ned_t * 1e6).map(number).as_slice())),
            "reference_declination_sigma_deg": h.site_field.map_or(Value::Null, |f| number(f.declination_sigma_rad.to_degrees())),
            "wmm_date_clamped": h.site_field.is_some_and(|f| f.date_clamped),
            "wmm_errors": h.wmm_errors,
        }),
    );
    let a = &result.airframe;
    extra.insert(
        "airframe".into(),
        json!({
            "class": a.class.name(),
            "mass_kg": number(a.nominal.mass),
            "inertia_diag_kgm2": [number(a.nominal.inertia[(0, 0)]), number(a.nominal.inertia[(1, 1)]), number(a.nominal.inertia[(2, 2)])],
            "omega_radps": number(a.nominal.omega),
            "col_s_us": number(a.nominal.col_s),
            "pwm_neutral_us": a.nominal.pwm_neutral_us.map(number),
            "pwm_reversed": a.nominal.pwm_reversed,
        }),
    );
    let bauds = crate::sensors::SensorBauds::for_seed(opts.seed);
    extra.insert(
        "sensor_bauds".into(),
        json!({ "imu": bauds.imu, "gps": bauds.gps, "mag": bauds.mag }),
    );
    insert_link_stats(
        &mut extra,
        [
            result.frames_sent,
            result.frames_decoded,
            result.crc_errors.into(),
        ],
        &result.filter_stats,
        &result.measure_stats,
    );
    extra.insert(
        "timestamp_error_us".into(),
        json!({ "p50": number(percentile(&abs, 0.5)), "p99": number(percentile(&abs, 0.99)), "max": number(abs.iter().copied().fold(f64::NAN, f64::max)) }),
    );
    let b = &result.baro_stuck;
    extra.insert(
        "filter_baro_stuck".into(),
        json!({ "episodes": b.episodes, "excluded": b.excluded, "taken_back": b.taken_back, "beyond_history": b.beyond_history, "last_run_start_s": b.last_run_start_s, "last_declared_s": b.last_declared_s }),
    );
    let r = &result.reinit;
    extra.insert(
        "filter_reinit".into(),
        json!({ "frame_gaps": r.frame_gaps, "after_gap": r.after_gap, "after_unhealthy": r.after_unhealthy, "last_s": r.last.map(|(t, _)| t), "last_reason": r.last.map(|(_, why)| why.name()) }),
    );
    extra.insert(
        "latency_ms".into(),
        json!({ "p50": number(percentile(lat, 0.5)), "p99": number(percentile(lat, 0.99)) }),
    );
    // PX4 EKF2's errors on the same measurements, when it ran (`--peer-px4`).
    let peer = match opts.peer_px4 {
        true => {
            let options = heli_report::MetricsOptions {
                hover_settle_s: HOVER_SETTLE_S,
                hover_point: result.hover_point,
                ..heli_report::MetricsOptions::default()
            };
            Some(heli_report::metrics_of(dir, crate::peer::PEER_CSV, &options)?.estimation_error)
        }
        false => None,
    };
    if let Some(e) = &peer {
        extra.insert(
            "peer_px4".into(),
            json!({ "estimator": "PX4 EKF2 (ekf2 crate, PX4 v1.16 sources)", "estimation_error": e }),
        );
    }
    let coverage = heli_report::coverage(dir, &heli_report::MetricsOptions::default())?;
    if let Some(c) = &coverage {
        extra.insert("coverage_2sigma".into(), json!(c));
    }
    heli_report::write_report_json(&dir.join("report.json"), &metrics, extra)?;
    let plots = heli_report::plots(dir, result.hover_point)?;
    let mut table = heli_report::summary_table_with_peer(&metrics, peer.as_ref());
    if let Some(c) = &coverage {
        table.push_str("\ninside the filter's 2σ (95.4 % if honest):");
        for (name, f) in c.groups() {
            table.push_str(&format!(" {name} {:.1} %", 100.0 * f));
        }
    }
    for (name, fused, gated, invalid, too_old) in &result.filter_stats {
        table.push_str(&format!(
            "\nfilter {name:8}: {fused} fused, {gated} gated, {invalid} invalid, {too_old} too old"
        ));
    }
    table.push_str(&format!("\nmeasure : {}", result.measure_stats));
    let b = &result.baro_stuck;
    table.push_str(&format!(
        "\nfilter baro stuck: {} episodes, {} read-outs excluded ({} taken back, {} fused before the history kept){}",
        b.episodes,
        b.excluded,
        b.taken_back,
        b.beyond_history,
        match (b.last_run_start_s, b.last_declared_s) {
            (Some(a), Some(d)) => format!(", last: frozen from {a:.2} s, declared at {d:.2} s"),
            _ => String::new(),
        }
    ));
    let r = &result.reinit;
    table.push_str(&format!(
        "\nfilter re-initialised: {} after a frame gap ({} gaps longer than the history), {} after being unhealthy too long{}",
        r.after_gap,
        r.frame_gaps,
        r.after_unhealthy,
        match r.last {
            Some((t, why)) => format!(", last at {t:.2} s ({})", why.name()),
            None => String::new(),
        }
    ));
    table.push_str(&format!(
        "\nframes: {} sent, {} decoded, {} CRC errors\ntimestamp error: p50 {:.1} µs, p99 {:.1} µs\nlatency IMU → servo: p50 {:.2} ms, p99 {:.2} ms\nwrote report.json, {} plots, truth/estimate/gps/baro CSV, pins.cap, link.cap in {}",
        result.frames_sent,
        result.frames_decoded,
        result.crc_errors,
        percentile(&abs, 0.5),
        percentile(&abs, 0.99),
        percentile(lat, 0.5),
        percentile(lat, 0.99),
        plots.len(),
        dir.display()
    ));
    Ok(table)
}

/// The report's `frames`, `filter` and `measure` blocks: what the link delivered ([sent, decoded,
/// CRC errors]), what each aid's updates did, what the measurement layer refused. One writer for
/// the flight's and the replay's report.
pub(crate) fn insert_link_stats(
    extra: &mut Map<String, Value>,
    [sent, decoded, crc_errors]: [u64; 3],
    filter_stats: &[(&'static str, u64, u64, u64, u64)],
    m: &nav_daemon::measure::MeasureStats,
) {
    extra.insert(
        "frames".into(),
        json!({ "sent": sent, "decoded": decoded, "crc_errors": crc_errors }),
    );
    let mut filter = Map::new();
    for (name, fused, gated, invalid, too_old) in filter_stats {
        filter.insert(
            (*name).into(),
            json!({ "fused": fused, "gated": gated, "invalid": invalid, "too_old": too_old }),
        );
    }
    extra.insert("filter".into(), Value::Object(filter));
    extra.insert(
        "measure".into(),
        json!({ "imu_missing": m.imu_missing, "baro_uncalibrated": m.baro_uncalibrated, "baro_rejected": m.baro_rejected, "baro_stuck": m.baro_stuck, "baro_stuck_episodes": m.baro_stuck_episodes, "mcu_time_jumps": m.mcu_time_jumps }),
    );
}
