//! `identify`'s sensor parts (issue 13): each sensor's pure delay against the IMU, the
//! magnetometer's soft and hard iron, the IMU's biases on the skids, and the model's residual
//! forces and torques. `heli_ident::{delay, mag, bias, residual}` do the fitting; this module
//! reads what they need from the recordings (a pass of its own through the daemon's loop with the
//! kinematic model, as `samples` does) and writes the patch's and the report's sections.

use std::fmt::Write as _;
use std::path::PathBuf;

use heli_ekf::filter::Aid;
use heli_ekf::process::ProcessModel;
use heli_ekf::site::SiteField;
use heli_ident::bias::{self, GroundBiases};
use heli_ident::delay::{self, DelayFit, DelaySpec, ImuFrame};
use heli_ident::mag::{self, BaseCalibration, ReferenceField, SoftIronFit};
use heli_ident::residual::{self, Residuals};
use heli_ident::{Estimate, Refusal, Sample};
use heli_model::state as s;
use heli_model::Controls;
use heli_protocol::{Mode, SensorFrame, StreamDecoder};
use nalgebra::Vector3;

use crate::navloop::NavLoop;
use crate::replay::{link_bytes, ReplayError};
use crate::settings::Settings;

/// What the sensor parts found.
#[derive(Debug, Clone)]
pub struct SensorIdentification {
    /// `delays.gps_s`, `delays.baro_s`, `delays.mag_s`: each fit or why not.
    pub delays: [(DelaySpec, Result<DelayFit, Refusal>); 3],
    /// The soft and hard iron together, or why not.
    pub soft_iron: Result<SoftIronFit, Refusal>,
    /// The IMU's biases on the skids, or why not.
    pub biases: Result<GroundBiases, Refusal>,
    /// The model's residual forces and torques over the flight (`None`: under 5 s of manual
    /// flight).
    pub residual: Option<Residuals>,
}

/// What one recording gives the sensor fits (times on the IMU's axis, stamps for the sensors).
#[derive(Debug, Default)]
struct Log {
    imu: Vec<ImuFrame>,
    gps_vel: Vec<(f64, [f64; 3])>,
    baro: Vec<(f64, [f64; 1])>,
    /// Stamp, base-calibrated field (T), estimated roll and pitch.
    mag: Vec<(f64, Vector3<f64>, (f64, f64))>,
    field: Option<SiteField>,
    residual: Vec<residual::Frame>,
}

/// The magnetometer's σ in the sensor pass, T (1 mT: 20 times the earth's field).
const MAG_IGNORED_SIGMA_T: f64 = 1e-3;
/// The least attitude process noise of the sensor pass's tilt loop, quaternion units /√s: the
/// value the filter ran at before its process noise was tuned over the simulator's family (at
/// 0.007, without a magnetometer, the tilt followed the gyros' bias and the soft iron's fit had
/// 30 of 36 truths inside its intervals, against 36 of 36 at 0.05).
const TILT_LOOP_ATTITUDE_Q: f64 = 0.05;

/// The servo's time constant the residual's model sees the widths through, s (as the vertical
/// fit's, `heli_ident::vertical::SERVO_TAU_S`).
const SERVO_TAU_S: f64 = heli_ident::vertical::SERVO_TAU_S;

/// One recording through the daemon's loop (kinematic model): the IMU, the aids at their stamps
/// (the configured delay added back to the time the loop gave them), and per manual frame in
/// flight the base model's prediction.
fn log(capture: &PathBuf, settings: &Settings) -> Result<Log, ReplayError> {
    let bytes = link_bytes(capture)?;
    let mut ekf = settings.ekf.clone();
    ekf.process_model = ProcessModel::Kinematic;
    let mut nav = NavLoop::new(ekf.clone(), settings.measure, None).with_pedal(settings.pedal);
    // A second loop where the magnetometer weighs as nothing: its roll and pitch are the
    // accelerometers' and the GPS's alone, for the soft iron's fit. With the magnetometer, the
    // filter tilts itself to explain the uncalibrated field's vertical errors, and the soft
    // iron's cross terms vanish into the tilt (measured: they came out near the base's). Its
    // heading drifts with the gyros, so the other fits take the first loop's attitude. Its
    // attitude's process noise is the one before the family's tuning (`TILT_LOOP_ATTITUDE_Q`):
    // without the magnetometer the gyros' bias, which no state holds, would steer the tilt.
    ekf.mag_sigma_t = MAG_IGNORED_SIGMA_T;
    for i in heli_model::state::Q0..heli_model::state::Q0 + 4 {
        ekf.q_sigma[i] = ekf.q_sigma[i].max(TILT_LOOP_ATTITUDE_Q);
    }
    let mut tilt_nav = NavLoop::new(ekf, settings.measure, None).with_pedal(settings.pedal);
    let d = settings.measure.delays;
    let p = settings.ekf.params;
    let mut tail = settings.pedal.gyro();
    let mut out = Log::default();
    let mut decoder = StreamDecoder::<SensorFrame>::new();
    let mut rotor = [0.0f64; 4];
    let mut lagged: Option<[f64; 5]> = None;
    let mut last_t: Option<f64> = None;
    for frame in decoder
        .feed(&bytes)
        .filter_map(Result::ok)
        .collect::<Vec<_>>()
    {
        let outcome = nav.on_frame(&frame);
        tilt_nav.on_frame(&frame);
        let input = &outcome.input;
        let f = nav.filter();
        let (Some(imu), true) = (input.imu, f.initialized()) else {
            continue;
        };
        let x = f.state();
        let q_bn = x.quaternion();
        let (roll, pitch, _) = if tilt_nav.filter().initialized() {
            tilt_nav.filter().state().euler_angles()
        } else {
            x.euler_angles()
        };
        out.imu.push(ImuFrame {
            t_s: input.imu_t_s,
            f_b_mps2: imu.f_b_mps2,
            omega_b_radps: imu.omega_b_radps,
            q_bn,
        });
        if let Some(sf) = f.heading_status().site_field {
            out.field = Some(sf);
        }
        for a in input.aids.iter() {
            match a.aid {
                Aid::Gps {
                    ecef_vel_mps,
                    fix_ok: true,
                    ..
                } => {
                    if let Some(frame) = f.gps_frame() {
                        out.gps_vel
                            .push((a.t_s + d.gps_s, frame.velocity(ecef_vel_mps).into()));
                    }
                }
                Aid::Baro(alt_m) => out.baro.push((a.t_s + d.baro_s, [alt_m])),
                Aid::Mag(m) => {
                    out.mag.push((a.t_s + d.mag_s, m, (roll, pitch)));
                }
                _ => {}
            }
        }
        // The base model on the estimate, with the pilot's widths through the servo's lag.
        let dt = last_t.map_or(0.0, |t| (input.t_s - t).clamp(0.0, 1.0));
        last_t = Some(input.t_s);
        let widths: Option<[f64; 5]> = (input.mode == Mode::Manual
            && input.pilot_pwm_us[..5].iter().all(|&w| w > 0))
        .then(|| core::array::from_fn(|k| f64::from(input.pilot_pwm_us[k])));
        let Some(widths) = widths else {
            lagged = None;
            continue;
        };
        let a = 1.0 - (-dt / SERVO_TAU_S).exp();
        let w = match lagged {
            Some(l) if dt < 0.1 => core::array::from_fn(|k| l[k] + a * (widths[k] - l[k])),
            _ => widths,
        };
        lagged = Some(w);
        let mut u = Controls::from_pwm_us(w, &p);
        if let Some(g) = tail.as_mut() {
            u.delta_ped = g.step(u.delta_ped, imu.omega_b_radps.z, dt.max(1e-3));
        }
        if input.on_ground {
            rotor = [0.0; 4];
            continue;
        }
        let mut xm = *x;
        for (k, i) in [s::A, s::B, s::C, s::D].into_iter().enumerate() {
            xm.0[i] = rotor[k];
        }
        for i in s::FUX..=s::GUZ {
            xm.0[i] = 0.0;
        }
        for k in 0..3 {
            xm.0[s::P + k] = imu.omega_b_radps[k];
        }
        let xdot = heli_model::derivative(&xm, &u, &p, false);
        let fp = heli_model::specific_force(&xm, &u, &p, false);
        for (k, i) in [s::A, s::B, s::C, s::D].into_iter().enumerate() {
            rotor[k] += xdot[i] * dt;
            if !rotor[k].is_finite() {
                rotor[k] = 0.0;
            }
        }
        out.residual.push(residual::Frame {
            t_s: input.t_s,
            f_measured_mps2: imu.f_b_mps2,
            f_predicted_mps2: fp,
            rates_radps: imu.omega_b_radps,
            rate_dot_predicted_radps2: Vector3::new(xdot[s::P], xdot[s::QR], xdot[s::R]),
        });
    }
    Ok(out)
}

/// The sensor parts over `captures` (their `samples`, concatenated as `identify` does, give the
/// biases and the magnetometer's fit).
pub fn identify(
    captures: &[PathBuf],
    settings: &Settings,
    samples: &[Sample],
) -> Result<SensorIdentification, ReplayError> {
    let mut all = Log::default();
    for c in captures {
        let l = log(c, settings)?;
        // Recordings are joined with a gap (10 s), as `identify` does: no window spans two.
        let offset =
            all.imu.last().map_or(0.0, |f| f.t_s + 10.0) - l.imu.first().map_or(0.0, |f| f.t_s);
        all.imu.extend(l.imu.into_iter().map(|mut f| {
            f.t_s += offset;
            f
        }));
        all.gps_vel
            .extend(l.gps_vel.into_iter().map(|(t, v)| (t + offset, v)));
        all.baro
            .extend(l.baro.into_iter().map(|(t, v)| (t + offset, v)));
        all.mag
            .extend(l.mag.into_iter().map(|(t, m, a)| (t + offset, m, a)));
        all.residual.extend(l.residual.into_iter().map(|mut f| {
            f.t_s += offset;
            f
        }));
        all.field = all.field.or(l.field);
    }
    let g = settings.ekf.params.g;
    let cal = &settings.measure.mag_calibration;
    let base = BaseCalibration {
        soft_iron: cal.soft_iron,
        hard_iron_ut: cal.hard_iron_t * 1e6,
    };
    let soft_iron = match &all.field {
        None => Err(Refusal {
            keys: vec!["magnetometer.soft_iron", "magnetometer.hard_iron_ut"],
            why: "no GPS fix in the recordings: the site's model field (the fit's reference) is unknown".into(),
        }),
        Some(sf) => {
            let b = sf.field_ned_t * 1e6;
            let obs: Vec<(Vector3<f64>, (f64, f64))> =
                all.mag.iter().map(|&(_, m, a)| (m, a)).collect();
            mag::fit_soft_iron(
                &obs,
                &ReferenceField {
                    horizontal_ut: b.xy().norm(),
                    down_ut: b.z,
                    intensity_sd: mag::FIELD_INTENSITY_SD,
                    inclination_sd_rad: sf.inclination_sigma_rad,
                },
                &base,
            )
        }
    };
    // The magnetometer's delay on the field as the fit corrects it, when it did.
    let corrected: Vec<(f64, Vector3<f64>, (f64, f64))> = all
        .mag
        .iter()
        .map(|&(t, m, a)| match &soft_iron {
            Ok(f) => (t, f.correction * (m * 1e6) - f.offset_ut, a),
            Err(_) => (t, m * 1e6, a),
        })
        .collect();
    sort(&mut all.gps_vel);
    sort(&mut all.baro);
    let mut field_b: Vec<(f64, [f64; 3])> = corrected
        .iter()
        .map(|(t, m, _)| (*t, (*m).into()))
        .collect();
    sort(&mut field_b);
    let delays = [
        (
            delay::GPS,
            delay::fit(
                &all.gps_vel,
                &delay::integrated_velocity(&all.imu, g),
                &delay::GPS,
            ),
        ),
        (
            delay::BARO,
            delay::fit(
                &all.baro,
                &delay::integrated_height(&all.imu, g),
                &delay::BARO,
            ),
        ),
        (
            delay::MAG,
            delay::fit(
                &field_b,
                &delay::body_field(&all.imu, &field_b),
                &delay::MAG,
            ),
        ),
    ];
    Ok(SensorIdentification {
        delays,
        soft_iron,
        biases: bias::fit(samples, g),
        residual: residual::fit(&all.residual),
    })
}

/// In time order (a recording's aids are, but the joins must stay so).
fn sort<const M: usize>(v: &mut [(f64, [f64; M])]) {
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
}

/// Whether the patch's `[magnetometer]` comes from here (the soft iron's fit), so that the hard
/// iron's sphere fit does not write one too.
pub fn writes_magnetometer(id: &SensorIdentification) -> bool {
    id.soft_iron.is_ok()
}

fn interval(e: &Estimate) -> String {
    format!("[{:.4}, {:.4}]", e.lo, e.hi)
}

/// The patch's `[delays]` and `[magnetometer]` tables (only what was identified).
pub fn patch_toml(id: &SensorIdentification) -> String {
    let mut s = String::new();
    let found: Vec<_> = id
        .delays
        .iter()
        .filter_map(|(spec, r)| r.as_ref().ok().map(|f| (spec, f)))
        .collect();
    if !found.is_empty() {
        s.push_str("\n[delays]\n");
        for (spec, f) in found {
            let key = spec.key.trim_start_matches("delays.");
            let _ = writeln!(
                s,
                "{key} = {:.4}  # 95 % interval {:.4} to {:.4} s (cross-correlation against the IMU, {} samples)",
                f.delay_s.value, f.delay_s.lo, f.delay_s.hi, f.samples
            );
        }
    }
    if let Ok(m) = &id.soft_iron {
        let e = &m.soft_iron;
        let _ = writeln!(
            s,
            "\n[magnetometer]\n# soft iron and hard iron fitted together (docs/identification.md); 95 % intervals:\n# soft_iron rows {}\n# hard_iron_ut {}{}",
            e.iter()
                .map(|row| row.iter().map(interval).collect::<Vec<_>>().join(" "))
                .collect::<Vec<_>>()
                .join(" | "),
            m.hard_iron_ut
                .iter()
                .map(interval)
                .collect::<Vec<_>>()
                .join(" "),
            if m.z_scale_held.is_some() {
                "\n# soft_iron[2][2] is the base's (the flight's tilts did not separate the z scale from the z offset: report.md)"
            } else {
                ""
            }
        );
        let _ = writeln!(
            s,
            "hard_iron_ut = [{:.4}, {:.4}, {:.4}]",
            m.hard_iron_ut[0].value, m.hard_iron_ut[1].value, m.hard_iron_ut[2].value
        );
        let _ = writeln!(
            s,
            "soft_iron = [{}]",
            e.iter()
                .map(|row| format!(
                    "[{:.6}, {:.6}, {:.6}]",
                    row[0].value, row[1].value, row[2].value
                ))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    s
}

/// The report's sections.
pub fn report_md(id: &SensorIdentification) -> String {
    let mut s = String::from(
        "\n## Sensor delays against the IMU (cross-correlation, §3.1.2)\n\n| key | delay, s | 95 % interval | samples | IMU-side rate, RMS | residual 1σ |\n|---|---:|---|---:|---:|---:|\n",
    );
    let mut refused = String::new();
    for (spec, r) in &id.delays {
        match r {
            Ok(f) => {
                let _ = writeln!(
                    s,
                    "| `{}` | {:.4} | {:.4} – {:.4} | {} | {:.3} {} | {:.3} |",
                    spec.key,
                    f.delay_s.value,
                    f.delay_s.lo,
                    f.delay_s.hi,
                    f.samples,
                    f.rate_rms,
                    spec.rate_unit,
                    f.residual_sd
                );
            }
            Err(e) => {
                let _ = writeln!(refused, "\nNot identified: {e}.");
            }
        }
    }
    s.push_str(&refused);
    s.push_str("\n## Magnetometer soft and hard iron (attitude-aided ellipsoid fit)\n\n");
    match &id.soft_iron {
        Err(r) => {
            let _ = writeln!(s, "Not identified: {r}.");
        }
        Ok(m) => {
            s.push_str("calibrated = soft_iron·(raw − hard_iron_ut)\n\n| element | value | 95 % interval |\n|---|---:|---|\n");
            for i in 0..3 {
                for j in 0..3 {
                    let e = &m.soft_iron[i][j];
                    let _ = writeln!(
                        s,
                        "| soft_iron[{i}][{j}] | {:.5} | {:.5} – {:.5} |",
                        e.value, e.lo, e.hi
                    );
                }
            }
            for (k, e) in m.hard_iron_ut.iter().enumerate() {
                let _ = writeln!(
                    s,
                    "| hard_iron_ut[{k}] | {:.3} µT | {:.3} – {:.3} |",
                    e.value, e.lo, e.hi
                );
            }
            let _ = writeln!(
                s,
                "\n{} samples, headings over {:.0}° of the circle, body-z field spread {:.2} µT (1σ), residual 1σ {:.3} µT; the intervals allow for a tilt error of {:.2}° (1σ: what the fit leaves of the vertical field over the horizontal field).",
                m.samples, m.heading_coverage_deg, m.vertical_spread_ut, m.residual_sd_ut, m.tilt_sd_rad.to_degrees()
            );
            if let Some(h) = &m.z_scale_held {
                let _ = writeln!(s, "\nHeld: {h}.");
            }
        }
    }
    s.push_str("\n## IMU biases on the skids\n\n");
    match &id.biases {
        Err(r) => {
            let _ = writeln!(s, "Not identified: {r}.");
        }
        Ok(b) => {
            s.push_str("No configuration key takes them (the filter estimates its biases in flight): for the record.\n\n| bias | value | 95 % interval |\n|---|---:|---|\n");
            for (axis, e) in ["x", "y", "z"].iter().zip(&b.gyro_radps) {
                let _ = writeln!(
                    s,
                    "| gyro {axis} | {:.5} rad/s | {:.5} – {:.5} |",
                    e.value, e.lo, e.hi
                );
            }
            let e = &b.accel_z_mps2;
            let _ = writeln!(
                s,
                "| accelerometer z | {:.4} m/s² | {:.4} – {:.4} |\n\n{} frames on the skids. Not identified: {}.",
                e.value, e.lo, e.hi, b.frames, b.accel_xy
            );
        }
    }
    s.push_str(
        "\n## What the model still misses (measured − base model, over the manual flight)\n\n",
    );
    match &id.residual {
        None => s.push_str("Under 5 s of manual flight: no residual.\n"),
        Some(r) => {
            s.push_str("The base model on the kinematic estimate's states and the pilot's widths. A mean clear of 0 is a force or torque the model lacks on average (the filter's unknown-force states carry it); the spread is what varies (gusts, unmodelled dynamics).\n\n| axis | specific force mean, m/s² | 95 % interval | sd | angular acceleration mean, rad/s² | 95 % interval | sd |\n|---|---:|---|---:|---:|---|---:|\n");
            for (k, axis) in ["x", "y", "z"].iter().enumerate() {
                let (f, t) = (&r.force_mps2[k], &r.torque_radps2[k]);
                let _ = writeln!(
                    s,
                    "| {axis} | {:.3} | {:.3} – {:.3} | {:.3} | {:.3} | {:.3} – {:.3} | {:.3} |",
                    f.mean.value,
                    f.mean.lo,
                    f.mean.hi,
                    f.sd,
                    t.mean.value,
                    t.mean.lo,
                    t.mean.hi,
                    t.sd
                );
            }
            let _ = writeln!(
                s,
                "\n{} windows of {} frames.",
                r.windows,
                residual::WINDOW_FRAMES
            );
        }
    }
    s
}
