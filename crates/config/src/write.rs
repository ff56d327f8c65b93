//! Writing configuration sections back as TOML: an airframe's `[airframe]` and a magnetometer's
//! `[magnetometer]` (the simulator writes the configuration a flight was flown with; an
//! identification writes what it found). The key names are the loader's (`convert.rs`); a test
//! reads every written section back to the same values, bit for bit.

use heli_model::Parameters;

use crate::MagCalibration;

/// A number as TOML writes it exactly (Rust's shortest round-trip form, always with a `.` or an
/// exponent so that TOML reads a float).
fn num(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains('.') || s.contains('e') || s.contains("inf") || s.contains("NaN") {
        s
    } else {
        format!("{s}.0")
    }
}

/// Whether `line` is the header of the table `name` (`[name]`, perhaps with a comment after it).
/// An array's continuation line starts with a digit, a sign or another bracket, not a name.
fn is_header_of(line: &str, name: &str) -> Option<bool> {
    let t = line.trim();
    let is_header = t.starts_with('[') && t[1..].starts_with(|c: char| c.is_ascii_alphabetic());
    is_header.then(|| {
        let header = format!("[{name}]");
        t == header || t.starts_with(&format!("{header} "))
    })
}

/// Whether `base` (a configuration file's text) has a section `name` (e.g. `"magnetometer"`).
pub fn has_section(base: &str, name: &str) -> bool {
    base.lines()
        .any(|line| is_header_of(line, name) == Some(true))
}

/// `base` (a configuration file's text) with its section `name` (e.g. `"airframe"`) removed and
/// `section` (a whole `[name]` section's text) appended.
pub fn replace_section(base: &str, name: &str, section: &str) -> String {
    let mut out = String::new();
    let mut skipping = false;
    for line in base.lines() {
        if let Some(this) = is_header_of(line, name) {
            skipping = this;
        }
        if !skipping {
            out.push_str(line);
            out.push('\n');
        }
    }
    out.push('\n');
    out.push_str(section);
    out
}

/// The `[airframe]` section for `p`, its pedal driving `pedal`.
pub fn airframe_section(p: &Parameters, pedal: &heli_model::PedalInput) -> String {
    let i = &p.inertia;
    let row = |r: usize| {
        format!(
            "[{}, {}, {}]",
            num(i[(r, 0)]),
            num(i[(r, 1)]),
            num(i[(r, 2)])
        )
    };
    let scalars: [(&str, f64); 30] = [
        ("g_mps2", p.g),
        ("mass_kg", p.mass),
        ("rotor_radius_m", p.rotor_radius),
        ("h_m", p.h),
        ("x_h_m", p.x_h),
        ("omega_radps", p.omega),
        ("k_beta_nm_per_rad", p.k_beta),
        ("tau_f_s", p.tau_f),
        ("gamma", p.gamma),
        ("i_beta_kgm2", p.i_beta),
        ("c_r_kgm2", p.c_r),
        ("tau_s_s", p.tau_s),
        ("a_lon_rad_per_us", p.a_lon),
        ("b_lat_rad_per_us", p.b_lat),
        ("c_lon_rad_per_us", p.c_lon),
        ("d_lat_rad_per_us", p.d_lat),
        ("k_c_us_per_rad", p.k_c),
        ("k_d_us_per_rad", p.k_d),
        ("z_col_mps2_per_us", p.z_col),
        ("col_s_us", p.col_s),
        ("col_ge_us", p.col_ge),
        ("z_ge_m", p.z_ge),
        ("z_ground_m", p.z_ground),
        ("y_ped_mps2_per_us", p.y_ped),
        ("l_ped_m", p.l_ped),
        ("h_tail_m", p.h_tail),
        ("delta_peds_us", p.delta_peds),
        ("tau_force_s", p.tau_force),
        ("tau_torque_s", p.tau_torque),
        ("tau_ground_s", p.tau_ground),
    ];
    let mut s = String::from("[airframe]\n");
    for (k, v) in scalars {
        s.push_str(&format!("{k} = {}\n", num(v)));
    }
    s.push_str(&format!(
        "inertia_kgm2 = [{}, {}, {}]\n",
        row(0),
        row(1),
        row(2)
    ));
    let n: Vec<String> = p.pwm_neutral_us.iter().map(|v| num(*v)).collect();
    s.push_str(&format!("pwm_neutral_us = [{}]\n", n.join(", ")));
    let r: Vec<String> = p.pwm_reversed.iter().map(|v| v.to_string()).collect();
    s.push_str(&format!("pwm_reversed = [{}]\n", r.join(", ")));
    match *pedal {
        heli_model::PedalInput::TailServo => s.push_str("pedal_drives = \"tail-servo\"\n"),
        heli_model::PedalInput::TailGyro {
            cutoff_hz,
            rate_gain,
        } => s.push_str(&format!(
            "pedal_drives = \"tail-gyro\"\ntail_gyro_cutoff_hz = {}\ntail_gyro_rate_gain_us_per_radps = {}\n",
            num(cutoff_hz),
            num(rate_gain)
        )),
    }
    s
}

/// The `[magnetometer]` section for `cal`.
pub fn magnetometer_section(cal: &MagCalibration) -> String {
    let b = cal.hard_iron_t * 1e6;
    let m = &cal.soft_iron;
    let row = |r: usize| {
        format!(
            "[{}, {}, {}]",
            num(m[(r, 0)]),
            num(m[(r, 1)]),
            num(m[(r, 2)])
        )
    };
    format!(
        "[magnetometer]\nhard_iron_ut = [{}, {}, {}]\nsoft_iron = [{}, {}, {}]\n",
        num(b.x),
        num(b.y),
        num(b.z),
        row(0),
        row(1),
        row(2)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    const SHIPPED: &str = include_str!("../../../config/paper-heli.toml");

    #[test]
    fn written_sections_read_back_to_the_same_values() {
        let mut p = Parameters::paper_airframe();
        p.mass = 12.345_678_9;
        p.inertia[(0, 0)] = 0.36;
        p.z_col = 9.81 / 700.0;
        p.pwm_neutral_us = [1520.0, 1480.0, 950.0, 1540.0, 1100.0];
        p.pwm_reversed = [false, true, false, true, false];
        let cal = MagCalibration {
            hard_iron_t: nalgebra::Vector3::new(0.123e-6, -0.9e-6, 1e-7),
            soft_iron: nalgebra::Matrix3::new(1.01, 0.02, 0.0, 0.02, 0.99, 0.0, 0.0, 0.0, 1.0),
        };
        let pedal = heli_model::PedalInput::TailGyro {
            cutoff_hz: 3.5,
            rate_gain: -45.0,
        };
        let text = replace_section(SHIPPED, "airframe", &airframe_section(&p, &pedal));
        let text = replace_section(&text, "magnetometer", &magnetometer_section(&cal));
        let cfg = crate::parse_str(&text, Path::new("written.toml")).expect("loads");
        assert_eq!(cfg.ekf.params, p);
        assert_eq!(cfg.pedal, pedal);
        let servo = replace_section(
            SHIPPED,
            "airframe",
            &airframe_section(&p, &heli_model::PedalInput::TailServo),
        );
        let servo = crate::parse_str(&servo, Path::new("servo.toml")).expect("loads");
        assert_eq!(servo.pedal, heli_model::PedalInput::TailServo);
        assert!((cfg.mag_calibration.hard_iron_t - cal.hard_iron_t).norm() < 1e-18);
        assert_eq!(cfg.mag_calibration.soft_iron, cal.soft_iron);
        // Only the replaced sections changed: the rest is the shipped file's.
        let shipped = crate::parse_str(SHIPPED, Path::new("shipped.toml")).expect("loads");
        assert_eq!(cfg.ekf.notches, shipped.ekf.notches);
        assert_eq!(cfg.serial.baud, shipped.serial.baud);
        let headers = |h: &str| text.lines().filter(|l| l.trim() == h).count();
        assert_eq!((headers("[airframe]"), headers("[magnetometer]")), (1, 1));
    }

    #[test]
    fn a_section_is_found_by_its_header_only() {
        assert!(has_section(SHIPPED, "magnetometer") && has_section(SHIPPED, "airframe"));
        let without = replace_section(SHIPPED, "magnetometer", "");
        assert!(!has_section(&without, "magnetometer"), "{without}");
        // A key of that name, an array's continuation line, another table: not its header.
        let text = "magnetometer = 1\n[other]\nx = [\n[1.0],\n]\n[magnetometers]\n";
        assert!(!has_section(text, "magnetometer"));
        assert!(has_section(
            "[magnetometer] # calibrated 2026-12-01\n",
            "magnetometer"
        ));
    }
}
