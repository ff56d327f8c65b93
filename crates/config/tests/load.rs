//! `heli_config::load` against the shipped file and against small inline files, one per error kind.

use std::path::{Path, PathBuf};

use heli_config::{
    load, BaroReference, ConfigError, ControlConfig, DaemonConfig, LinkConfig, SensorDelays,
    SerialConfig, MCU_COMMAND_TIMEOUT_MS,
};
use heli_ekf::aids::Source;
use heli_ekf::filter::{EkfConfig, MagReference, NotchConfig};
use heli_ekf::process::ProcessModel;
use heli_model::Parameters;
use heli_sensors::gx1::{GainScales, TickPeriod};

/// The shipped airframe file.
fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper-heli.toml")
}

fn shipped_text() -> String {
    std::fs::read_to_string(shipped()).expect("config/paper-heli.toml is readable")
}

/// The `[airframe]` section of the shipped file, alone (a complete, valid minimal file).
fn airframe_only() -> String {
    let text = shipped_text();
    let start = text.find("\n[airframe]").expect("an [airframe] section") + 1;
    let end = text.find("\n[imu]").expect("an [imu] section after it");
    text[start..end].to_owned()
}

/// Writes `text` to a file of its own under the temp directory and returns its path.
fn temp_file(name: &str, text: &str) -> PathBuf {
    let path = std::env::temp_dir().join(format!(
        "heli-config-test-{}-{name}.toml",
        std::process::id()
    ));
    std::fs::write(&path, text).expect("temp dir is writable");
    path
}

/// Loads `text` from a temp file; the error and its file's path, expected to fail.
fn load_err(name: &str, text: &str) -> (ConfigError, PathBuf) {
    let path = temp_file(name, text);
    let result = load(&path);
    let _ = std::fs::remove_file(&path);
    match result {
        Ok(_) => panic!("{name}: expected an error"),
        Err(e) => (e, path),
    }
}

fn load_ok(name: &str, text: &str) -> DaemonConfig {
    let path = temp_file(name, text);
    let result = load(&path);
    let _ = std::fs::remove_file(&path);
    match result {
        Ok(cfg) => cfg,
        Err(e) => panic!("{name}: {e}"),
    }
}

/// The airframe with one line replaced (`from` must occur exactly once).
fn airframe_with(from: &str, to: &str) -> String {
    let text = airframe_only();
    assert_eq!(text.matches(from).count(), 1, "{from:?} occurs once");
    text.replace(from, to)
}

/// Asserts the error's exact message, `<file>: <rest>`, and its key.
fn assert_message(err: &ConfigError, path: &Path, key: Option<&str>, rest: &str) {
    assert_eq!(err.to_string(), format!("{}: {rest}", path.display()));
    assert_eq!(err.key(), key);
    assert_eq!(err.path(), path);
}

#[test]
fn shipped_file_loads() {
    let cfg = load(&shipped()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(cfg.source_path, shipped());
    assert_eq!(cfg.ekf.process_model, ProcessModel::Helicopter);
    assert_eq!(cfg.serial.baud, 230_400);
    assert_eq!(cfg.link.command_timeout_ms, 40);
    assert_eq!(cfg.baro.reference, BaroReference::FirstReading);
}

/// The file and the code cannot drift: every `Parameters` field is named here (a new field breaks
/// this destructuring), and each must equal `paper_airframe()` exactly.
#[test]
fn shipped_airframe_equals_paper_airframe() {
    let cfg = load(&shipped()).unwrap_or_else(|e| panic!("{e}"));
    let want = Parameters::paper_airframe();
    let Parameters {
        g,
        mass,
        inertia,
        rotor_radius,
        h,
        x_h,
        omega,
        k_beta,
        tau_f,
        gamma,
        i_beta,
        c_r,
        tau_s,
        a_lon,
        b_lat,
        c_lon,
        d_lat,
        k_c,
        k_d,
        z_col,
        col_s,
        col_ge,
        z_ge,
        z_ground,
        y_ped,
        l_ped,
        h_tail,
        delta_peds,
        tau_force,
        tau_torque,
        tau_ground,
        pwm_neutral_us,
        pwm_reversed,
    } = cfg.ekf.params;
    assert_eq!(g, want.g, "g");
    assert_eq!(mass, want.mass, "mass");
    assert_eq!(inertia, want.inertia, "inertia");
    assert_eq!(rotor_radius, want.rotor_radius, "rotor_radius");
    assert_eq!(h, want.h, "h");
    assert_eq!(x_h, want.x_h, "x_h");
    assert_eq!(omega, want.omega, "omega");
    assert_eq!(k_beta, want.k_beta, "k_beta");
    assert_eq!(tau_f, want.tau_f, "tau_f");
    assert_eq!(gamma, want.gamma, "gamma");
    assert_eq!(i_beta, want.i_beta, "i_beta");
    assert_eq!(c_r, want.c_r, "c_r");
    assert_eq!(tau_s, want.tau_s, "tau_s");
    assert_eq!(a_lon, want.a_lon, "a_lon");
    assert_eq!(b_lat, want.b_lat, "b_lat");
    assert_eq!(c_lon, want.c_lon, "c_lon");
    assert_eq!(d_lat, want.d_lat, "d_lat");
    assert_eq!(k_c, want.k_c, "k_c");
    assert_eq!(k_d, want.k_d, "k_d");
    assert_eq!(z_col, want.z_col, "z_col");
    assert_eq!(col_s, want.col_s, "col_s");
    assert_eq!(col_ge, want.col_ge, "col_ge");
    assert_eq!(z_ge, want.z_ge, "z_ge");
    assert_eq!(z_ground, want.z_ground, "z_ground");
    assert_eq!(y_ped, want.y_ped, "y_ped");
    assert_eq!(l_ped, want.l_ped, "l_ped");
    assert_eq!(h_tail, want.h_tail, "h_tail");
    assert_eq!(delta_peds, want.delta_peds, "delta_peds");
    assert_eq!(tau_force, want.tau_force, "tau_force");
    assert_eq!(tau_torque, want.tau_torque, "tau_torque");
    assert_eq!(tau_ground, want.tau_ground, "tau_ground");
    assert_eq!(pwm_neutral_us, want.pwm_neutral_us, "pwm_neutral_us");
    assert_eq!(pwm_reversed, want.pwm_reversed, "pwm_reversed");
    assert_eq!(cfg.ekf.params, want);
    // The paper's own figures, spelled out.
    assert_eq!(
        (col_ge, z_ge, col_s, l_ped, x_h),
        (180.0, 0.5, 610.0, 0.95, 0.019)
    );
    assert_eq!((rotor_radius * 2.0, mass), (1.8, 7.0 + 1.8));
}

/// The shipped file writes every optional key out; each must equal the code's default, so the file
/// documents the defaults truthfully.
#[test]
fn shipped_optional_sections_equal_the_defaults() {
    let full = load(&shipped()).unwrap_or_else(|e| panic!("{e}"));
    let minimal = load_ok("airframe-only", &airframe_only());
    assert_eq!(
        DaemonConfig {
            source_path: full.source_path.clone(),
            ..minimal.clone()
        },
        full
    );
    let mut ekf = EkfConfig::paper_defaults(ProcessModel::Helicopter);
    ekf.params = Parameters::paper_airframe();
    assert_eq!(minimal.ekf, ekf);
    assert_eq!(minimal.delays, SensorDelays::default());
    assert_eq!(minimal.gains, GainScales::default());
    assert_eq!(
        (minimal.gains.gyro, minimal.gains.accel, minimal.gains.mag),
        (10_000, 8_500, 2_000)
    );
    assert_eq!(minimal.tick_period, TickPeriod::DEFAULT);
    assert_eq!(minimal.serial, SerialConfig::default());
    assert_eq!(minimal.link, LinkConfig::default());
    assert_eq!(minimal.control, ControlConfig::default());
    assert_eq!(minimal.baro.reference, BaroReference::FirstReading);
}

/// `[link]` mirrors the MCU: its command timeout and servo limits.
#[test]
fn link_defaults_mirror_the_mcu() {
    let mcu = firmware_mcu::mcu::Config::default();
    assert_eq!(
        u64::from(MCU_COMMAND_TIMEOUT_MS) * 1000,
        u64::from(mcu.command_timeout_us)
    );
    let link = LinkConfig::default();
    assert_eq!(link.servo_min_us, mcu.servo_min_us);
    assert_eq!(link.servo_max_us, mcu.servo_max_us);
    assert_eq!(TickPeriod::DEFAULT, mcu.tick_period);
}

#[test]
fn gate_keys_are_the_source_names() {
    let mut text = airframe_only();
    text.push_str("\n[gates]\n");
    for (i, source) in Source::ALL.iter().enumerate() {
        text.push_str(&format!("{} = 0.9{}\n", source.name(), i + 1));
    }
    let cfg = load_ok("gate-names", &text);
    assert_eq!(
        cfg.ekf.gate_probability,
        [0.91, 0.92, 0.93, 0.94, 0.95, 0.96]
    );
}

#[test]
fn io_error_names_the_file() {
    let path = std::env::temp_dir().join("heli-config-test-does-not-exist.toml");
    let err = load(&path).expect_err("no such file");
    assert!(matches!(err, ConfigError::Io { .. }));
    let msg = err.to_string();
    assert!(
        msg.starts_with(&format!("{}: cannot read the file: ", path.display())),
        "{msg}"
    );
    assert_eq!(err.key(), None);
}

#[test]
fn syntax_error_has_line_and_column() {
    let text = format!("{}\n[imu]\nrate_hz = \n", airframe_only());
    let line = text.lines().count();
    let (err, path) = load_err("syntax", &text);
    let ConfigError::Syntax {
        line: l,
        column,
        message,
        ..
    } = &err
    else {
        panic!("expected a syntax error, got {err}");
    };
    assert_eq!((*l, *column), (line, 11));
    assert_eq!(
        err.to_string(),
        format!("{}:{line}:11: TOML syntax error: {message}", path.display())
    );
    let (err, path) = load_err("syntax-header", "[airframe\nmass_kg = 1\n");
    assert!(matches!(
        err,
        ConfigError::Syntax {
            line: 1,
            column: 10,
            ..
        }
    ));
    assert!(err
        .to_string()
        .starts_with(&format!("{}:1:10: TOML syntax error: ", path.display())));
}

#[test]
fn typo_is_an_unknown_key() {
    let (err, path) = load_err("typo", &airframe_with("mass_kg = 8.8", "mas_kg = 8.8"));
    assert!(matches!(err, ConfigError::UnknownKey { .. }));
    assert_message(
        &err,
        &path,
        Some("airframe.mas_kg"),
        "airframe.mas_kg: unknown key (not in the schema, see docs/config.md; a typo?)",
    );
}

#[test]
fn unknown_keys_are_named_by_their_dotted_path() {
    let cases = [
        ("[bogus]\nx = 1\n", "bogus"),
        ("[serial]\nbaudrate = 9600\n", "serial.baudrate"),
        ("[control.pwm.yaw]\nmin_us = 1000\n", "control.pwm.yaw"),
        ("[control.pwm.col]\nmax = 1900\n", "control.pwm.col.max"),
        ("[noise.q_sigma]\nposition_m = 1.0\n", "noise.q_sigma.position_m"),
        (
            "[imu]\nnotches = [{ centre_hz = 25.0, bandwidth_hz = 4.0 }, { center_hz = 35.0, bandwidth_hz = 4.0 }]\n",
            "imu.notches[1].center_hz",
        ),
        (
            "[[imu.notches]]\ncentre_hz = 25.0\nbandwidth_hz = 4.0\n[[imu.notches]]\ncentre_hz = 35.0\nwidth_hz = 4.0\n",
            "imu.notches[1].width_hz",
        ),
    ];
    for (i, (extra, key)) in cases.into_iter().enumerate() {
        let (err, path) = load_err(
            &format!("unknown-{i}"),
            &format!("{}\n{extra}", airframe_only()),
        );
        assert_message(
            &err,
            &path,
            Some(key),
            &format!("{key}: unknown key (not in the schema, see docs/config.md; a typo?)"),
        );
    }
}

#[test]
fn missing_required_key() {
    let (err, path) = load_err("missing", &airframe_with("mass_kg = 8.8", ""));
    assert!(matches!(err, ConfigError::Missing { .. }));
    assert_message(
        &err,
        &path,
        Some("airframe.mass_kg"),
        "airframe.mass_kg: missing, expected a number of kilograms from 0.5 to 200",
    );
    let (err, path) = load_err("missing-section", "[serial]\nbaud = 230400\n");
    assert_message(
        &err,
        &path,
        Some("airframe"),
        "airframe: missing, expected the [airframe] section with every airframe parameter (see docs/config.md)",
    );
    let text = format!("{}\n[[imu.notches]]\ncentre_hz = 25.0\n", airframe_only());
    let (err, path) = load_err("missing-notch-bw", &text);
    assert_message(
        &err,
        &path,
        Some("imu.notches[0].bandwidth_hz"),
        "imu.notches[0].bandwidth_hz: missing, expected a number of hertz from 0.1 to 1000",
    );
}

#[test]
fn invalid_value_reads_like_the_spec() {
    let (err, path) = load_err(
        "negative-mass",
        &airframe_with("mass_kg = 8.8", "mass_kg = -3"),
    );
    assert!(matches!(err, ConfigError::Invalid { .. }));
    assert_message(
        &err,
        &path,
        Some("airframe.mass_kg"),
        "airframe.mass_kg: expected a number of kilograms from 0.5 to 200, found -3",
    );
}

#[test]
fn wrong_types_are_invalid_with_their_key() {
    let (err, path) = load_err(
        "string-mass",
        &airframe_with("mass_kg = 8.8", "mass_kg = \"heavy\""),
    );
    assert_message(
        &err,
        &path,
        Some("airframe.mass_kg"),
        "airframe.mass_kg: expected a number of kilograms from 0.5 to 200, found \"heavy\"",
    );
    let (err, path) = load_err("nan-mass", &airframe_with("mass_kg = 8.8", "mass_kg = nan"));
    assert_message(
        &err,
        &path,
        Some("airframe.mass_kg"),
        "airframe.mass_kg: expected a number of kilograms from 0.5 to 200, found nan",
    );
    let (err, path) = load_err(
        "section-not-table",
        &format!("serial = 3\n{}", airframe_only()),
    );
    assert_message(
        &err,
        &path,
        Some("serial"),
        "serial: expected a table, found integer `3`",
    );
    let (err, path) = load_err(
        "float-gain",
        &format!(
            "{}\n[imu]\ngain_scales = {{ gyro = 10000.5 }}\n",
            airframe_only()
        ),
    );
    assert_message(
        &err,
        &path,
        Some("imu.gain_scales.gyro"),
        "imu.gain_scales.gyro: expected an integer number from 1 to 65535, found 10000.5",
    );
}

/// Each case: an extra section, the key it must name, and the expectation the message must give.
#[test]
fn out_of_range_values_are_rejected_with_their_key() {
    let cases: &[(&str, &str, &str)] = &[
        ("[gates]\nbaro = 1.0", "gates.baro", "expected a probability from 0.5 to 0.999999999, found 1.0"),
        ("[gates]\ngps_pos = 0", "gates.gps_pos", "expected a probability from 0.5 to 0.999999999, found 0"),
        (
            "[serial]\nbaud = 12345",
            "serial.baud",
            "expected a baud rate among 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, found 12345",
        ),
        (
            "[serial]\nport = \"\"",
            "serial.port",
            "expected a non-empty device path (e.g. \"/dev/ttyS0\"), found \"\"",
        ),
        (
            "[serial]\nread_timeout_ms = 5",
            "serial.read_timeout_ms",
            "expected an integer number of milliseconds from 14 to 10000, found 5",
        ),
        (
            "[imu]\nnotches = [{ centre_hz = 0.0, bandwidth_hz = 4.0 }]",
            "imu.notches[0].centre_hz",
            "expected a number of hertz from 0.5 to 1000, found 0.0",
        ),
        (
            "[imu]\nnotches = [{ centre_hz = 25.0, bandwidth_hz = 40.0 }]",
            "imu.notches[0].bandwidth_hz",
            "expected a number of hertz from 0.1 to 1000 below half the IMU rate (37.5), found 40",
        ),
        (
            "[imu]\ntick_period_us = 6553.65",
            "imu.tick_period_us",
            "expected a number of microseconds from 1 to 1e6, a whole number of 0.1 µs (10 MHz clock cycles), found 6553.65",
        ),
        (
            "[imu]\ngain_scales = { mag = 0 }",
            "imu.gain_scales.mag",
            "expected an integer number from 1 to 65535, found 0",
        ),
        (
            "[delays]\ngps_s = -0.1",
            "delays.gps_s",
            "expected a number of seconds from 0 to 1, found -0.1",
        ),
        (
            "[delays]\ngps_s = 0.7",
            "delays.gps_s",
            "expected a non-negative number of seconds below estimator.history_s (0.6), found 0.7",
        ),
        (
            "[estimator]\nmax_aid_silence_s = 0.1",
            "estimator.max_aid_silence_s",
            "expected a number of seconds from 0.5 to 10, found 0.1",
        ),
        (
            "[estimator]\nreinit_after_unhealthy_s = 600.0",
            "estimator.reinit_after_unhealthy_s",
            "expected a number of seconds from 0.5 to 60, found 600.0",
        ),
        (
            "[estimator]\nprocess_model = \"ins\"",
            "estimator.process_model",
            "expected \"helicopter\" or \"kinematic\", found \"ins\"",
        ),
        (
            "[estimator]\nmag_reference_ut = [1.0, 0.0, 0.0]",
            "estimator.mag_reference_ut",
            "expected \"wmm\", [north, east, down] in µT with a magnitude from 10 to 100 µT, or \"learn\", found [1.0, 0.0, 0.0]",
        ),
        (
            "[estimator]\nmag_reference_ut = \"north\"",
            "estimator.mag_reference_ut",
            "expected \"wmm\", [north, east, down] in µT with a magnitude from 10 to 100 µT, or \"learn\", found \"north\"",
        ),
        (
            "[estimator]\nmag_reference_ut = [20.0, 1.0]",
            "estimator.mag_reference_ut",
            "expected an array of 3 numbers of µT (north, east, down), found [20.0, 1.0] (an array of 2)",
        ),
        (
            "[noise]\nbaro_sigma_m = 0",
            "noise.baro_sigma_m",
            "expected a number of metres from 0.01 to 20, found 0",
        ),
        (
            "[noise.p0_sigma]\nattitude = 2.0",
            "noise.p0_sigma.attitude",
            "expected a number of quaternion units from noise.p_min_sigma.attitude (0.0001) to noise.p_max_sigma.attitude (1), found 2",
        ),
        (
            "[noise.q_sigma]\nrates = -1",
            "noise.q_sigma.rates",
            "expected a number of rad/s per √s from 0 to 100, found -1",
        ),
        // Issue 12, finding 3: values that blind the filter or the controller while it says it is
        // healthy, accepted before (only >= 0 or > 0 was checked).
        (
            "[noise.q_sigma]\nposition = 50.0",
            "noise.q_sigma.position",
            "expected a number of metres per √s from 0 to 10, found 50.0",
        ),
        (
            "[noise.q_sigma]\nposition = 1e6",
            "noise.q_sigma.position",
            "expected a number of metres per √s from 0 to 10, found 1000000.0",
        ),
        (
            "[noise.p_max_sigma]\nvelocity = 5000.0",
            "noise.p_max_sigma.velocity",
            "expected a number of m/s from 1e-6 to 1000, found 5000.0",
        ),
        (
            "[control]\nmax_tilt_deg = 0.001",
            "control.max_tilt_deg",
            "expected a number of degrees from 1 to 60, found 0.001",
        ),
        (
            "[link]\ncommand_timeout_ms = 50",
            "link.command_timeout_ms",
            "expected 40 (the MCU's command timeout, firmware-mcu Config::command_timeout_us), found 50",
        ),
        (
            "[link]\nservo_max_us = [2000, 2000, 900, 2000, 2000]",
            "link.servo_max_us[2]",
            "expected a pulse width in µs above link.servo_min_us[2] (1000), found 900",
        ),
        (
            "[control.pwm.col]\nmax_us = 2100",
            "control.pwm.col.max_us",
            "expected a pulse width in µs at most link.servo_max_us[2] (2000), found 2100",
        ),
        (
            "[control.pwm.ped]\nrate_us_per_s = 0",
            "control.pwm.ped.rate_us_per_s",
            "expected a number of µs per second from 10 to 100000, found 0",
        ),
        (
            "[control]\nmax_tilt_deg = 90",
            "control.max_tilt_deg",
            "expected a number of degrees from 1 to 60, found 90",
        ),
        (
            "[control]\nhover_ned_m = [0.0, 0.0, 2.0]",
            "control.hover_ned_m[2]",
            "expected a hover height above the ground: NED down below airframe.z_ground_m (0), found 2",
        ),
        (
            "[control.r]\ncol = 0",
            "control.r.col",
            "expected a number of 1/µs² from 1e-8 to 1, found 0",
        ),
        (
            "[baro]\nreference_pa = 1013.25",
            "baro.reference_pa",
            "expected \"first-reading\" or a number of pascals from 30000 to 110000, found 1013.25",
        ),
    ];
    for (i, (extra, key, rest)) in cases.iter().enumerate() {
        let (err, path) = load_err(
            &format!("range-{i}"),
            &format!("{}\n{extra}\n", airframe_only()),
        );
        assert_message(&err, &path, Some(key), &format!("{key}: {rest}"));
    }
}

#[test]
fn airframe_values_out_of_range_are_rejected_with_their_key() {
    let cases = [
        ("tau_f_s = 0.1", "tau_f_s = 0", "airframe.tau_f_s", "expected a number of seconds from 0.02 to 0.5, found 0"),
        ("g_mps2 = 9.81", "g_mps2 = 98.1", "airframe.g_mps2", "expected a number of m/s² from 9.7 to 9.9, found 98.1"),
        ("z_ge_m = 0.5", "z_ge_m = -0.5", "airframe.z_ge_m", "expected a number of metres from 0.05 to 5, found -0.5"),
        (
            "pwm_neutral_us = [1500.0, 1500.0, 900.0, 1500.0, 1100.0]",
            "pwm_neutral_us = [1500.0, 1500.0, 90000.0, 1500.0, 1100.0]",
            "airframe.pwm_neutral_us[2]",
            "expected a number of microseconds from 500 to 2500, found 90000.0",
        ),
        (
            "[0.0, 0.34, 0.0],",
            "[0.0, -0.34, 0.0],",
            "airframe.inertia_kgm2",
            "expected a symmetric 3×3 matrix of kg·m² ([[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]]) whose principal moments are from 0.001 to 500 kg·m², found [[0.18, 0.0, 0.0], [0.0, -0.34, 0.0], [0.0, 0.0, 0.28]]",
        ),
        (
            "[0.0, 0.34, 0.0],",
            "[0.0, 0.34, \"x\"],",
            "airframe.inertia_kgm2[1][2]",
            "expected a finite number of kg·m², found \"x\"",
        ),
    ];
    for (i, (from, to, key, rest)) in cases.into_iter().enumerate() {
        let (err, path) = load_err(&format!("airframe-range-{i}"), &airframe_with(from, to));
        assert_message(&err, &path, Some(key), &format!("{key}: {rest}"));
    }
}

/// Keys each inside its range whose combination cannot hover: refused with the key of the channel
/// that runs out of travel, and the others that set it (issue 12, finding 3: such values failed
/// later, in the LQR design, without file or key).
#[test]
fn an_airframe_whose_hover_trim_leaves_the_servo_travel_is_refused_with_its_keys() {
    let cases = [
        // A CG 0.3 m behind the rotor axis: the paper's cyclic needs more than its travel.
        (
            "x_h_m = 0.019",
            "x_h_m = -0.3",
            "airframe.a_lon_rad_per_us",
            "lon",
        ),
        // A hover collective 150 µs above a neutral of 900 µs: 1050 µs, below 1000 + 10 %.
        (
            "col_s_us = 610.0",
            "col_s_us = 150.0",
            "airframe.col_s_us",
            "col",
        ),
        (
            "delta_peds_us = 100.0",
            "delta_peds_us = 450.0",
            "airframe.delta_peds_us",
            "ped",
        ),
    ];
    for (i, (from, to, key, channel)) in cases.into_iter().enumerate() {
        let (err, path) = load_err(&format!("trim-{i}"), &airframe_with(from, to));
        assert_eq!(err.key(), Some(key), "{err}");
        assert_eq!(err.path(), path);
        let m = err.to_string();
        assert!(
            m.contains(&format!(
                "a hover trim whose {channel} width lies from 1100 to 1900 µs"
            )),
            "{m}"
        );
    }
    // The fixed commands: a throttle neutral of 1400 µs puts the flight throttle at 2100 µs.
    let (err, _) = load_err(
        "trim-throttle",
        &airframe_with(
            "pwm_neutral_us = [1500.0, 1500.0, 900.0, 1500.0, 1100.0]",
            "pwm_neutral_us = [1500.0, 1500.0, 900.0, 1500.0, 1400.0]",
        ),
    );
    assert_eq!(err.key(), Some("airframe.pwm_neutral_us[4]"), "{err}");
    assert!(err.to_string().contains("in flight"), "{err}");
}

#[test]
fn missing_optional_sections_use_defaults() {
    let cfg = load_ok("defaults", &airframe_only());
    assert_eq!(cfg.serial.port, "/dev/ttyS0");
    assert_eq!(cfg.serial.baud, 230_400);
    assert_eq!(cfg.link.command_timeout_ms, 40);
    assert_eq!(cfg.ekf.history_s, 0.6);
    assert_eq!(cfg.ekf.max_aid_silence_s, 1.5);
    assert_eq!(cfg.ekf.reinit_after_unhealthy_s, 3.0);
    assert_eq!(cfg.ekf.mag_reference, MagReference::Wmm, "the default");
    assert_eq!(
        cfg.ekf.notches,
        vec![NotchConfig {
            centre_hz: 25.0,
            bandwidth_hz: 4.0
        }],
        "the default notch"
    );
    assert_eq!(cfg.delays.baro_s, 0.0175);
    // A section with some keys keeps the defaults of the others.
    let cfg = load_ok(
        "partial",
        &format!(
            "{}\n[serial]\nport = \"/dev/ttyUSB0\"\n[control.pwm.col]\nmax_us = 1900\n",
            airframe_only()
        ),
    );
    assert_eq!(cfg.serial.port, "/dev/ttyUSB0");
    assert_eq!(cfg.serial.baud, 230_400);
    assert_eq!(cfg.serial.read_timeout_ms, 50);
    assert_eq!(cfg.control.pwm[2].max_us, 1900);
    assert_eq!(cfg.control.pwm[2].min_us, 1000);
    assert_eq!(cfg.control.pwm[2].rate_us_per_s, 2000.0);
}

#[test]
fn alternative_values_convert() {
    let text = format!(
        "{}
[estimator]
process_model = \"kinematic\"
history_s = 1.0
mag_reference_ut = [21.0, 0.5, 42.0]
[imu]
tick_period_us = 3276.8
notches = [{{ centre_hz = 25.0, bandwidth_hz = 4.0 }}, {{ centre_hz = 115.0, bandwidth_hz = 6.0 }}]
gain_scales = {{ accel = 7000 }}
[noise]
mag_sigma_ut = 1.0
[noise.q_sigma]
unknown_force = 3.0
[baro]
reference_pa = 101325
[control]
hover_yaw_deg = 90
max_tilt_deg = 15
",
        airframe_only()
    );
    let cfg = load_ok("alternatives", &text);
    assert_eq!(cfg.ekf.process_model, ProcessModel::Kinematic);
    assert_eq!(cfg.ekf.history_s, 1.0);
    let MagReference::Fixed(m) = cfg.ekf.mag_reference else {
        panic!("a configured field: {:?}", cfg.ekf.mag_reference)
    };
    assert!((m - nalgebra::Vector3::new(21e-6, 0.5e-6, 42e-6)).norm() < 1e-15);
    assert_eq!(cfg.tick_period, TickPeriod::from_10mhz_cycles(32_768));
    assert_eq!(
        cfg.ekf.notches,
        vec![
            NotchConfig {
                centre_hz: 25.0,
                bandwidth_hz: 4.0
            },
            NotchConfig {
                centre_hz: 115.0,
                bandwidth_hz: 6.0
            }
        ]
    );
    assert_eq!(
        cfg.gains,
        GainScales {
            gyro: 10_000,
            accel: 7_000,
            mag: 2_000
        }
    );
    assert!((cfg.ekf.mag_sigma_t - 1e-6).abs() < 1e-20);
    let fux = heli_model::state::FUX;
    assert_eq!(cfg.ekf.q_sigma.rows(fux, 3).as_slice(), &[3.0; 3]);
    assert_eq!(
        cfg.ekf.q_sigma[heli_model::state::GUX],
        2.0,
        "not set in this file: the default"
    );
    assert_eq!(cfg.baro.reference, BaroReference::Pa(101_325.0));
    assert!((cfg.control.hover_yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    assert!((cfg.control.max_tilt_rad - 15f64.to_radians()).abs() < 1e-15);
}

#[test]
fn the_magnetic_reference_is_the_wmm_unless_configured_or_learned_by_choice() {
    for (value, expected) in [
        ("\"wmm\"", MagReference::Wmm),
        ("\"learn\"", MagReference::Learn),
    ] {
        let text = format!(
            "{}\n[estimator]\nmag_reference_ut = {value}\n",
            airframe_only()
        );
        assert_eq!(load_ok("mag", &text).ekf.mag_reference, expected);
    }
    // The shipped airframe file takes the field from the World Magnetic Model.
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/paper-heli.toml");
    let cfg = heli_config::load(Path::new(shipped)).expect("the shipped file loads");
    assert_eq!(cfg.ekf.mag_reference, MagReference::Wmm);
}

#[test]
fn the_magnetometer_calibration_is_read_and_checked() {
    let text = format!(
        "{}\n[magnetometer]\nhard_iron_ut = [0.4, -0.25, 0.6]\nsoft_iron = [[1.02, 0.01, 0.0], [0.01, 0.98, 0.0], [0.0, 0.0, 1.0]]\n",
        airframe_only()
    );
    let cal = load_ok("mag-cal", &text).mag_calibration;
    assert!((cal.hard_iron_t - nalgebra::Vector3::new(0.4e-6, -0.25e-6, 0.6e-6)).norm() < 1e-15);
    assert_eq!(cal.soft_iron[(0, 0)], 1.02);
    // calibrated = S (raw − b): the offset alone comes back as 0.
    assert!(cal.apply(cal.hard_iron_t).norm() < 1e-18);
    assert_eq!(
        load_ok("defaults", &airframe_only()).mag_calibration,
        heli_config::MagCalibration::default()
    );
    for (body, key) in [
        ("hard_iron_ut = [0.4, 0.0]", "magnetometer.hard_iron_ut"),
        (
            "hard_iron_ut = [400.0, 0.0, 0.0]",
            "magnetometer.hard_iron_ut",
        ),
        (
            "soft_iron = [[3.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]",
            "magnetometer.soft_iron",
        ),
        (
            "soft_iron = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]",
            "magnetometer.soft_iron",
        ),
        ("hardiron_ut = [0.0, 0.0, 0.0]", "hardiron_ut"),
    ] {
        let text = format!("{}\n[magnetometer]\n{body}\n", airframe_only());
        let (e, path) = load_err("mag-bad", &text);
        let msg = e.to_string();
        assert!(msg.contains(key), "{body}: {msg}");
        assert!(msg.contains(&path.display().to_string()), "{body}: {msg}");
    }
}

/// `load_layers`: a patch over the base replaces its keys, keeps the rest, and an error about a key
/// names the file that set it (the patch), not the base.
#[test]
fn a_patch_over_the_base_replaces_its_keys_and_its_errors_name_it() {
    let dir = std::env::temp_dir();
    let patch = dir.join(format!(
        "heli-config-test-{}-patch.toml",
        std::process::id()
    ));
    std::fs::write(
        &patch,
        "[airframe]\ncol_s_us = 640.0\n[noise]\nbaro_sigma_m = 0.7\n",
    )
    .unwrap();
    let cfg =
        heli_config::load_layers(&[shipped(), patch.clone()]).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(cfg.ekf.params.col_s, 640.0);
    assert_eq!(cfg.ekf.baro_sigma_m, 0.7);
    assert_eq!(cfg.ekf.params.mass, 8.8, "the base's other keys stay");
    assert_eq!(cfg.source_path, patch);
    std::fs::write(&patch, "[airframe]\nmass_kg = 900.0\n").unwrap();
    let err = heli_config::load_layers(&[shipped(), patch.clone()]).expect_err("out of range");
    assert_eq!(err.path(), patch.as_path(), "{err}");
    assert_eq!(err.key(), Some("airframe.mass_kg"));
    // A key the patch does not set, wrong in the base: the base is named.
    std::fs::write(&patch, "[noise]\nbaro_sigma_m = 0.7\n").unwrap();
    let base = dir.join(format!("heli-config-test-{}-base.toml", std::process::id()));
    let text = std::fs::read_to_string(shipped())
        .unwrap()
        .replace("mass_kg = 8.8", "mass_kg = 900.0");
    std::fs::write(&base, text).unwrap();
    let err = heli_config::load_layers(&[base.clone(), patch.clone()]).expect_err("out of range");
    assert_eq!(err.path(), base.as_path(), "{err}");
    // A typo in the patch is named in the patch.
    std::fs::write(&patch, "[airframe]\ncol_s = 640.0\n").unwrap();
    let err = heli_config::load_layers(&[shipped(), patch.clone()]).expect_err("unknown key");
    assert_eq!(err.path(), patch.as_path(), "{err}");
    let _ = std::fs::remove_file(&patch);
    let _ = std::fs::remove_file(&base);
}
