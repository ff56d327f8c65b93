//! `nav-daemon identify`: the airframe's model parameters from pilot-flown recordings (issue 13,
//! paper §5.2), with `heli_ident` doing the fitting.
//!
//! Each recording's sensor frames go through the daemon's own loop with the **kinematic** process
//! model: its estimate (height, attitude) does not depend on the airframe parameters being
//! identified, so no circle closes. The frames the MCU flew in manual mode give the servo widths
//! (the pilot's, captured at the MCU); frames in autonomous or failsafe mode are left out.
//! Outputs: `DIR/patch.toml` (the identified keys only, each with its 95 % interval in a
//! comment; `--config BASE.toml --config DIR/patch.toml` loads it over the base), `DIR/report.md`
//! (every estimate, every refusal and why) and `DIR/ground-effect.svg` (the paper's Fig. 9),
//! with the rotor's and the tail's measured-against-predicted plots (`longitudinal-flapping.svg`,
//! `lateral-flapping.svg`, `yaw-acceleration.svg`). Of the rotor's and the tail's keys only those
//! validated on the simulator ([`VALIDATED_KEYS`], none yet) go into the patch, with the pedal's
//! sense; the others are reported.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use heli_ekf::filter::Aid;
use heli_ekf::process::ProcessModel;
use heli_ident::mag::{self, HardIronFit};
use heli_ident::rotor::{self, CyclicChannels, RotorFit};
use heli_ident::tail::{self, PedalChannel, PedalDrives, TailFit};
use heli_ident::vertical::{self, CollectiveChannel, VerticalFit};
use heli_ident::{Estimate, Refusal, Sample};
use heli_protocol::{Mode, SensorFrame, StreamDecoder};

use crate::navloop::NavLoop;
use crate::replay::{link_bytes, ReplayError};
use crate::settings::{self, Settings};

pub mod sensors;

/// What `identify` found.
#[derive(Debug, Clone)]
pub struct Identification {
    /// The vertical channel (Eq. 8), or why not.
    pub vertical: Result<VerticalFit, Refusal>,
    /// The magnetometer's residual hard iron (over the base's calibration), or why not.
    pub hard_iron: Result<HardIronFit, Refusal>,
    /// The tail: the pedal's sense, δ_peds, the tail gyro's response (the yaw equation).
    pub tail: Result<TailFit, Refusal>,
    /// The cyclic map, τ_f, τ_s and Y_ped (Eqs. 2-4 from the accelerometers).
    pub rotor: Result<RotorFit, Refusal>,
    /// The sensors' delays, the soft iron, the IMU's biases and the model's residual.
    pub sensors: sensors::SensorIdentification,
    /// Frames read, and those flown in manual mode off the skids.
    pub frames: u64,
    /// See [`Self::frames`].
    pub frames_used: u64,
}

/// The samples of one recording through the daemon's loop (kinematic model).
pub fn samples(capture: &PathBuf, settings: &Settings) -> Result<(Vec<Sample>, u64), ReplayError> {
    let bytes = link_bytes(capture)?;
    let mut ekf = settings.ekf.clone();
    ekf.process_model = ProcessModel::Kinematic;
    let mut nav = NavLoop::new(ekf, settings.measure, None).with_pedal(settings.pedal);
    let z_ground = settings.ekf.params.z_ground;
    let mut out = Vec::new();
    let mut decoder = StreamDecoder::<SensorFrame>::new();
    let mut frames = 0;
    for frame in decoder
        .feed(&bytes)
        .filter_map(Result::ok)
        .collect::<Vec<_>>()
    {
        frames += 1;
        let outcome = nav.on_frame(&frame);
        let input = &outcome.input;
        let (Some(imu), true) = (input.imu, nav.filter().initialized()) else {
            continue;
        };
        let x = nav.filter().state();
        let (roll, pitch, _) = x.euler_angles();
        let manual = input.mode == Mode::Manual;
        let pwm = input.pilot_pwm_us;
        let servo_us: [f64; 5] = core::array::from_fn(|k| match (manual, pwm[k]) {
            (true, w) if w > 0 => f64::from(w),
            _ => f64::NAN,
        });
        out.push(Sample {
            t_s: input.t_s,
            on_ground: input.on_ground,
            height_m: z_ground - x.position().z,
            height_sd_m: nav.filter().ned_sigmas().position_m[2],
            roll_pitch_rad: (roll, pitch),
            specific_force_b_mps2: imu.f_b_mps2,
            rates_b_radps: imu.omega_b_radps,
            velocity_b_mps: x.velocity_body(),
            servo_us,
            mag_b_t: input.aids.iter().find_map(|a| match a.aid {
                Aid::Mag(m) => Some(m),
                _ => None,
            }),
        });
    }
    Ok((out, frames))
}

/// Identifies from `captures` over the base configuration.
pub fn identify(captures: &[PathBuf], settings: &Settings) -> Result<Identification, ReplayError> {
    let mut all = Vec::new();
    let mut frames = 0;
    for c in captures {
        let (s, n) = samples(c, settings)?;
        frames += n;
        // Recordings are concatenated with a gap, so no window spans two of them.
        let offset =
            all.last().map_or(0.0, |l: &Sample| l.t_s + 10.0) - s.first().map_or(0.0, |f| f.t_s);
        all.extend(s.into_iter().map(|mut x| {
            x.t_s += offset;
            x
        }));
    }
    let p = &settings.ekf.params;
    let ch = CollectiveChannel {
        neutral_us: p.pwm_neutral_us[2],
        sense: if p.pwm_reversed[2] { -1.0 } else { 1.0 },
        g_mps2: p.g,
    };
    let frames_used = all
        .iter()
        .filter(|s| !s.on_ground && s.servo_us[2].is_finite())
        .count() as u64;
    let (tail, rotor) = rotor_and_tail(&all, settings);
    Ok(Identification {
        tail,
        rotor,
        sensors: sensors::identify(captures, settings, &all)?,
        vertical: vertical::fit(&all, &ch),
        hard_iron: mag::fit_hard_iron(&all),
        frames,
        frames_used,
    })
}

/// The tail's fit (the pedal's sense and the servo's position), then the cyclic map with it, and
/// δ_peds refined by the identified Y_ped.
fn rotor_and_tail(
    all: &[Sample],
    settings: &Settings,
) -> (Result<TailFit, Refusal>, Result<RotorFit, Refusal>) {
    let p = &settings.ekf.params;
    let sense = |k: usize| if p.pwm_reversed[k] { -1.0 } else { 1.0 };
    let pedal = PedalChannel {
        neutral_us: p.pwm_neutral_us[3],
        sense: sense(3),
        drives: match settings.pedal {
            heli_model::PedalInput::TailServo => PedalDrives::TailServo,
            heli_model::PedalInput::TailGyro {
                cutoff_hz,
                rate_gain,
            } => PedalDrives::TailGyro {
                cutoff_hz,
                rate_gain,
            },
        },
        servo_tau_s: vertical::SERVO_TAU_S,
    };
    let tail = tail::fit(all, &pedal);
    let delta_ped = match &tail {
        Ok(t) => t.delta_ped.clone(),
        Err(_) => vec![f64::NAN; all.len()],
    };
    let cyclic = CyclicChannels {
        neutral_us: [p.pwm_neutral_us[0], p.pwm_neutral_us[1]],
        sense: [sense(0), sense(1)],
        servo_tau_s: vertical::SERVO_TAU_S,
    };
    let rotor = rotor::fit(all, &cyclic, &delta_ped);
    let y_ped = match &rotor {
        Ok(r) => r.y_ped.as_ref().map(|e| e.value).unwrap_or(p.y_ped),
        Err(_) => p.y_ped,
    };
    (tail.map(|t| t.with_y_ped(y_ped)), rotor)
}

/// The rotor's and the tail's keys validated on the simulator's identification flights
/// (`crates/sim/tests/identify.rs`: the truth inside the 95 % interval on ≥ 90 % of nine
/// airframes): only these go into `patch.toml`; the others are reported, marked not validated.
/// None yet (docs/identification.md: the best, the tail gyro's feedforward, is right to 1 % but
/// its interval held the truth on 5 of 9); the pedal's sense is validated and patched.
pub const VALIDATED_KEYS: [&str; 0] = [];

/// The channels the identification found reversed against the base's sense (lat, lon, col, ped).
/// The cyclic channels' senses come from the cyclic fit, not validated yet: not flipped.
fn flipped(id: &Identification) -> [bool; 4] {
    [
        false,
        false,
        id.vertical.as_ref().is_ok_and(|v| v.reversed),
        id.tail.as_ref().is_ok_and(|t| t.reversed),
    ]
}

/// The rotor's and the tail's keys of `patch.toml` (the `[airframe]` table's lines).
fn rotor_patch(id: &Identification, s: &mut String) {
    let mut keys = Vec::new();
    if let Ok(r) = &id.rotor {
        keys.extend(r.keys());
    }
    if let Ok(t) = &id.tail {
        keys.extend(t.keys());
    }
    for (key, e) in keys {
        if let (Ok(e), true) = (e, VALIDATED_KEYS.contains(&key)) {
            let _ = writeln!(s, "{key} = {:e}  # {}", e.value, interval(&e, ""));
        }
    }
}

/// The rotor's and the tail's sections of the report.
fn rotor_md(id: &Identification) -> String {
    let mut s = String::from("\n## Cyclic map and rotor time constants, Eqs. (2)-(4)\n\n");
    let table = |s: &mut String, keys: Vec<rotor::Keyed>| {
        s.push_str("| key | value | 95 % interval |\n|---|---:|---|\n");
        let mut refused = Vec::new();
        for (key, e) in keys {
            match e {
                Ok(e) => {
                    let _ = writeln!(
                        s,
                        "| `{key}` | {:.6e} | {:.6e} – {:.6e}{} |",
                        e.value,
                        e.lo,
                        e.hi,
                        if VALIDATED_KEYS.contains(&key) {
                            ""
                        } else {
                            " (not validated: not in patch.toml)"
                        }
                    );
                }
                Err(r) => {
                    let _ = writeln!(s, "| `{key}` | not identified | |");
                    refused.push(r);
                }
            }
        }
        for r in refused {
            let _ = writeln!(s, "\nNot identified: {r}.");
        }
    };
    match &id.rotor {
        Err(r) => {
            let _ = writeln!(s, "Not identified: {r}.");
        }
        Ok(r) => {
            table(&mut s, r.keys());
            for (name, a) in [("longitudinal", &r.lon), ("lateral", &r.lat)] {
                let _ = writeln!(
                    s,
                    "\n{name}: {} rows of {} frames ({:.0} independent), residual 1σ {:.4} rad; flapping coupling AB {:.4} [{:.4}, {:.4}]{}",
                    a.rows,
                    rotor::WINDOW_FRAMES,
                    a.rows_effective,
                    a.residual_sd_rad,
                    a.coupling.value,
                    a.coupling.lo,
                    a.coupling.hi,
                    match a.reversed {
                        Some(true) => "; the channel appears to move the other way from the base's sense (not validated: `pwm_reversed` left as the base's).",
                        Some(false) => "; the channel's sense is the base's.",
                        None => "; its sense is not decided.",
                    }
                );
            }
        }
    }
    s.push_str("\n## Pedal and tail response (the yaw equation)\n\n");
    match &id.tail {
        Err(r) => {
            let _ = writeln!(s, "Not identified: {r}.");
        }
        Ok(t) => {
            table(&mut s, t.keys());
            let _ = writeln!(
                s,
                "\n{} rows ({:.0} independent), residual 1σ {:.3} rad/s²; yaw gain N_ped/I_zz {:.4} [{:.4}, {:.4}] rad/s² per µs. {}",
                t.rows,
                t.rows_effective,
                t.residual_sd_radps2,
                t.yaw_gain.value,
                t.yaw_gain.lo,
                t.yaw_gain.hi,
                if t.reversed {
                    "The pedal moves the other way from the base's sense: `pwm_reversed[3]` is flipped."
                } else {
                    "The pedal's sense is the base's."
                }
            );
        }
    }
    s
}

/// The rotor's and the tail's plots: measured against predicted per axis.
fn rotor_plots(id: &Identification) -> Vec<(&'static str, String)> {
    let mut out = Vec::new();
    let mut plot =
        |name: &'static str, title: &str, labels: (&str, &str), points: &[(f64, f64)]| {
            let lo = points
                .iter()
                .map(|q| q.0.min(q.1))
                .fold(f64::INFINITY, f64::min);
            let hi = points
                .iter()
                .map(|q| q.0.max(q.1))
                .fold(f64::NEG_INFINITY, f64::max);
            out.push((
                name,
                svg_plot(
                    title,
                    labels,
                    points,
                    &[("equality", "#2ca02c", vec![(lo, lo), (hi, hi)])],
                ),
            ));
        };
    if let Ok(r) = &id.rotor {
        plot(
            "longitudinal-flapping.svg",
            "Longitudinal flapping: measured against the identified Eqs. (2)-(4)",
            ("measured a + τ_f L_f[q], rad", "predicted, rad"),
            &r.lon.measured_predicted,
        );
        plot(
            "lateral-flapping.svg",
            "Lateral flapping: measured against the identified Eqs. (2)-(4)",
            ("measured f_y/n + τ_f L_f[p], rad", "predicted, rad"),
            &r.lat.measured_predicted,
        );
    }
    if let Ok(t) = &id.tail {
        plot(
            "yaw-acceleration.svg",
            "Yaw acceleration: measured against the identified tail response",
            ("measured ṙ, rad/s²", "predicted, rad/s²"),
            &t.measured_predicted,
        );
    }
    out
}

fn interval(e: &Estimate, unit: &str) -> String {
    format!("95 % interval {:.6e} to {:.6e} {unit}", e.lo, e.hi)
}

/// `patch.toml`: the identified keys only, over the base.
pub fn patch_toml(id: &Identification, base: &Settings) -> String {
    let mut s = String::from(
        "# Identified by `nav-daemon identify` (docs/identification.md): load over the base with\n\
         # --config BASE.toml --config patch.toml. Each value's 95 % interval is in its comment.\n\
         [airframe]\n",
    );
    let mut magnetometer = String::new();
    if let (Ok(h), false) = (&id.hard_iron, sensors::writes_magnetometer(&id.sensors)) {
        // The fit is over samples the base calibrated, S·(raw − b): its offset r adds S⁻¹ r to b.
        let cal = &base.measure.mag_calibration;
        let r = nalgebra::Vector3::from(h.residual_ut.map(|e| e.value)) * 1e-6;
        let s_inv = cal
            .soft_iron
            .try_inverse()
            .unwrap_or_else(nalgebra::Matrix3::identity);
        let b = (cal.hard_iron_t + s_inv * r) * 1e6;
        let _ = writeln!(
            magnetometer,
            "\n[magnetometer]\nhard_iron_ut = [{:.4}, {:.4}, {:.4}]  # the base's plus the residual {}",
            b.x,
            b.y,
            b.z,
            h.residual_ut
                .iter()
                .map(|e| format!("[{:.3}, {:.3}] µT", e.lo, e.hi))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if let Ok(v) = &id.vertical {
        let _ = writeln!(
            s,
            "z_col_mps2_per_us = {:e}  # {}",
            v.z_col.value,
            interval(&v.z_col, "(m/s²)/µs")
        );
        let _ = writeln!(
            s,
            "col_s_us = {}  # {}",
            v.col_s.value,
            interval(&v.col_s, "µs")
        );
        if let Ok((col_ge, z_ge)) = &v.ground_effect {
            let _ = writeln!(
                s,
                "col_ge_us = {}  # {}",
                col_ge.value,
                interval(col_ge, "µs")
            );
            let _ = writeln!(s, "z_ge_m = {}  # {}", z_ge.value, interval(z_ge, "m"));
        }
    }
    rotor_patch(id, &mut s);
    let flips = flipped(id);
    if flips.iter().any(|f| *f) {
        let mut r = base.ekf.params.pwm_reversed;
        for (k, f) in flips.iter().enumerate() {
            r[k] ^= f;
        }
        let _ = writeln!(
            s,
            "pwm_reversed = [{}]  # channels found moving the other way from the base's sense: {}",
            r.map(|b| b.to_string()).join(", "),
            ["lat", "lon", "col", "ped"]
                .iter()
                .zip(flips)
                .filter(|(_, f)| *f)
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    s.push_str(&magnetometer);
    s.push_str(&sensors::patch_toml(&id.sensors));
    s
}

/// `report.md`.
pub fn report_md(id: &Identification, captures: &[PathBuf]) -> String {
    let mut s = String::from("# Identification report\n\n");
    let _ = writeln!(
        s,
        "Recordings: {}. Frames: {}, of which {} in manual mode off the skids.\n",
        captures
            .iter()
            .map(|c| format!("`{}`", c.display()))
            .collect::<Vec<_>>()
            .join(", "),
        id.frames,
        id.frames_used
    );
    s.push_str("## Vertical channel, Eq. (8)\n\n");
    match &id.vertical {
        Err(r) => {
            let _ = writeln!(s, "Not identified: {r}.");
        }
        Ok(v) => {
            s.push_str("| key | value | 95 % interval |\n|---|---:|---|\n");
            let row = |s: &mut String, k: &str, e: &Estimate| {
                let _ = writeln!(
                    s,
                    "| `{k}` | {:.6e} | {:.6e} – {:.6e} |",
                    e.value, e.lo, e.hi
                );
            };
            row(&mut s, "z_col_mps2_per_us", &v.z_col);
            row(&mut s, "col_s_us", &v.col_s);
            match &v.ground_effect {
                Ok((c, z)) => {
                    row(&mut s, "col_ge_us", c);
                    row(&mut s, "z_ge_m", z);
                }
                Err(r) => {
                    let _ = writeln!(s, "\nNot identified: {r}.");
                }
            }
            let _ = writeln!(
                s,
                "\n{} rows of {} frames ({:.0} independent), residual 1σ {:.3} m/s² (what Eq. 8 does not explain: wind, vibration, drag).{}",
                v.rows,
                vertical::WINDOW_FRAMES,
                v.rows_effective,
                v.residual_sd_mps2,
                if v.reversed { " The collective moves the other way from the base configuration's sense: `pwm_reversed[2]` is flipped." } else { "" }
            );
        }
    }
    s
}

/// A line of a plot: its legend, its colour, its points.
type Line = (&'static str, &'static str, Vec<(f64, f64)>);

/// A scatter of `points` with `lines` over it, as a self-contained SVG (axes, ticks, legend).
fn svg_plot(title: &str, labels: (&str, &str), points: &[(f64, f64)], lines: &[Line]) -> String {
    let (w, h, m) = (640.0, 420.0, 60.0);
    let all = points.iter().chain(lines.iter().flat_map(|l| l.2.iter()));
    let finite: Vec<(f64, f64)> = all
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in &finite {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    // No points, or all at one value: a unit span (NaN bounds compare false and land here too).
    if x1.partial_cmp(&x0) != Some(std::cmp::Ordering::Greater) {
        x0 = if x0.is_finite() { x0 } else { 0.0 };
        x1 = x0 + 1.0;
    }
    if y1.partial_cmp(&y0) != Some(std::cmp::Ordering::Greater) {
        y0 = if y0.is_finite() { y0 } else { 0.0 };
        y1 = y0 + 1.0;
    }
    let px = |x: f64| m + (x - x0) / (x1 - x0) * (w - 2.0 * m);
    let py = |y: f64| h - m - (y - y0) / (y1 - y0) * (h - 2.0 * m);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{}\" y=\"20\" text-anchor=\"middle\" font-size=\"14\">{title}</text>\n\
         <rect x=\"{m}\" y=\"{m}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"black\"/>\n\
         <text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n\
         <text x=\"15\" y=\"{}\" text-anchor=\"middle\" transform=\"rotate(-90 15 {})\">{}</text>\n",
        w / 2.0,
        w - 2.0 * m,
        h - 2.0 * m,
        w / 2.0,
        h - 15.0,
        labels.0,
        h / 2.0,
        h / 2.0,
        labels.1
    );
    for k in 0..=4 {
        let (fx, fy) = (
            x0 + (x1 - x0) * k as f64 / 4.0,
            y0 + (y1 - y0) * k as f64 / 4.0,
        );
        let _ = writeln!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{fx:.2}</text><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{fy:.2}</text>",
            px(fx),
            h - m + 16.0,
            m - 6.0,
            py(fy) + 4.0
        );
    }
    for (x, y) in points
        .iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
    {
        let _ = writeln!(
            s,
            "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"1.5\" fill=\"#1f77b4\" fill-opacity=\"0.5\"/>",
            px(*x),
            py(*y)
        );
    }
    for (k, (label, colour, line)) in lines.iter().enumerate() {
        let path: Vec<String> = line
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|(x, y)| format!("{:.1},{:.1}", px(*x), py(*y)))
            .collect();
        let _ = writeln!(
            s,
            "<polyline points=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\"/>\n\
             <text x=\"{}\" y=\"{}\" fill=\"{colour}\">{label}</text>",
            path.join(" "),
            w - m - 230.0,
            m + 18.0 + 16.0 * k as f64
        );
    }
    s.push_str("</svg>\n");
    s
}

/// The plots: the paper's Fig. 9 (the ground effect's share of the vertical acceleration against
/// the height, the fitted law and the base file's over it) and the vertical acceleration measured
/// against the fit's prediction.
pub fn plots(id: &Identification, base: &Settings) -> Vec<(&'static str, String)> {
    let Ok(v) = &id.vertical else {
        return Vec::new();
    };
    let p = &base.ekf.params;
    let h_max = v
        .ground_effect_points
        .iter()
        .map(|q| q.0)
        .fold(1.0, f64::max);
    let law = |z_col: f64, col_ge: f64, z_ge: f64| -> Vec<(f64, f64)> {
        (0..=100)
            .map(|k| {
                let h = h_max * k as f64 / 100.0;
                (h, z_col * col_ge * (-h / z_ge).exp())
            })
            .collect()
    };
    let mut lines: Vec<Line> = vec![("base file's law", "#7f7f7f", law(p.z_col, p.col_ge, p.z_ge))];
    let title = match &v.ground_effect {
        Ok((c, z)) => {
            lines.push((
                "identified law",
                "#d62728",
                law(v.z_col.value, c.value, z.value),
            ));
            "Ground effect (paper Fig. 9): identified".to_owned()
        }
        Err(_) => "Ground effect (paper Fig. 9): not identified (see report.md)".to_owned(),
    };
    let lo = v
        .measured_predicted
        .iter()
        .map(|q| q.0.min(q.1))
        .fold(f64::INFINITY, f64::min);
    let hi = v
        .measured_predicted
        .iter()
        .map(|q| q.0.max(q.1))
        .fold(f64::NEG_INFINITY, f64::max);
    vec![
        (
            "ground-effect.svg",
            svg_plot(
                &title,
                (
                    "height above the gear, m",
                    "vertical acceleration left by Eq. 8 out of ground effect, m/s²",
                ),
                &v.ground_effect_points,
                &lines,
            ),
        ),
        (
            "vertical-acceleration.svg",
            svg_plot(
                "Vertical acceleration: measured against the identified Eq. (8)",
                ("measured −f_z − g, m/s²", "predicted, m/s²"),
                &v.measured_predicted
                    .iter()
                    .map(|(m, p)| (*m, *p))
                    .collect::<Vec<_>>(),
                &[("equality", "#2ca02c", vec![(lo, lo), (hi, hi)])],
            ),
        ),
    ]
}

/// The hard iron's section of the report.
fn hard_iron_md(id: &Identification) -> String {
    let mut s = String::from("\n## Magnetometer hard iron (sphere fit over the rotations)\n\n");
    match &id.hard_iron {
        Err(r) => {
            let _ = writeln!(s, "Not identified: {r}.");
        }
        Ok(h) => {
            s.push_str("| axis | residual over the base, µT | 95 % interval |\n|---|---:|---|\n");
            for (axis, e) in ["x", "y", "z"].iter().zip(&h.residual_ut) {
                let _ = writeln!(s, "| {axis} | {:.3} | {:.3} – {:.3} |", e.value, e.lo, e.hi);
            }
            let _ = writeln!(
                s,
                "\n{} samples; the field on the sphere {:.2} µT.",
                h.samples, h.field_ut
            );
        }
    }
    s
}

/// Runs `identify` into `out`: patch.toml, report.md and the plots. Returns the identification.
pub fn run(captures: &[PathBuf], config: &[PathBuf], out: &Path) -> Result<Identification, String> {
    let base = settings::load_layers(config, None).map_err(|e| e.to_string())?;
    let id = identify(captures, &base).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut files = vec![
        ("patch.toml", patch_toml(&id, &base)),
        (
            "report.md",
            report_md(&id, captures)
                + &hard_iron_md(&id)
                + &rotor_md(&id)
                + &sensors::report_md(&id.sensors),
        ),
    ];
    files.extend(plots(&id, &base));
    files.extend(rotor_plots(&id));
    for (name, text) in files {
        let p = out.join(name);
        std::fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))?;
    }
    Ok(id)
}
