//! `nav-daemon identify`: the airframe's model parameters from pilot-flown recordings (issue 13,
//! paper §5.2), with `heli_ident` doing the fitting.
//!
//! Each recording's sensor frames go through the daemon's own loop with the **kinematic** process
//! model: its estimate (height, attitude) does not depend on the airframe parameters being
//! identified, so no circle closes. The frames the MCU flew in manual mode give the servo widths
//! (the pilot's, captured at the MCU); frames in autonomous or failsafe mode are left out.
//! Outputs: `DIR/patch.toml` (the identified keys only, each with its 95 % interval in a
//! comment; `--config BASE.toml --config DIR/patch.toml` loads it over the base), `DIR/report.md`
//! (every estimate, every refusal and why) and `DIR/ground-effect.svg` (the paper's Fig. 9).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use heli_ekf::process::ProcessModel;
use heli_ident::vertical::{self, CollectiveChannel, VerticalFit};
use heli_ident::{Estimate, Refusal, Sample};
use heli_protocol::{Mode, SensorFrame, StreamDecoder};

use crate::navloop::NavLoop;
use crate::replay::{link_bytes, ReplayError};
use crate::settings::{self, Settings};

/// What `identify` found.
#[derive(Debug, Clone)]
pub struct Identification {
    /// The vertical channel (Eq. 8), or why not.
    pub vertical: Result<VerticalFit, Refusal>,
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
    Ok(Identification {
        vertical: vertical::fit(&all, &ch),
        frames,
        frames_used,
    })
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
        if v.reversed {
            let mut r = base.ekf.params.pwm_reversed;
            r[2] = !r[2];
            let _ = writeln!(
                s,
                "pwm_reversed = [{}]  # the collective moves the other way from the base's sense",
                r.map(|b| b.to_string()).join(", ")
            );
        }
    }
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

/// Runs `identify` into `out`: patch.toml, report.md. Returns the identification.
pub fn run(captures: &[PathBuf], config: &[PathBuf], out: &Path) -> Result<Identification, String> {
    let base = settings::load_layers(config, None).map_err(|e| e.to_string())?;
    let id = identify(captures, &base).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    for (name, text) in [
        ("patch.toml", patch_toml(&id, &base)),
        ("report.md", report_md(&id, captures)),
    ] {
        let p = out.join(name);
        std::fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))?;
    }
    Ok(id)
}
