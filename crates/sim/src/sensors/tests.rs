//! Sensor-model tests: decode the emitted bytes with `heli-sensors` and compare with the truth.

use super::*;
use crate::truth::{Initial, Truth, TruthConfig};
use crate::wind::WindConfig;
use heli_sensors::gx1::{ticks_delta, Gx1Message0C, TickPeriod};
use heli_sensors::hmr2300::Hmr2300Sample;
use heli_sensors::ms5534::compensate;
use heli_sensors::ubx::{decode_frame, flags, GpsFix, NavSol, UbxPayload};
use nalgebra::Vector3;

/// What the truth was at each poll, for looking up delayed messages.
struct Record {
    pos: Vector3<f64>,
    vel: Vector3<f64>,
    f: Vector3<f64>,
    w: Vector3<f64>,
    q: nalgebra::UnitQuaternion<f64>,
    h: f64,
}

struct Run {
    chunks: Vec<Chunk>,
    records: Vec<Record>,
    /// IMU error terms of each IMU message, in order.
    imu_samples: Vec<imu::ImuSample>,
    /// GPS errors per emitted solution epoch.
    gps_errors: Vec<(f64, Vector3<f64>, Vector3<f64>)>,
    baro_targets: Vec<f64>,
    sensors: Sensors,
}

fn truth_on_ground(seed: u64) -> Truth {
    Truth::new(TruthConfig {
        seed,
        initial: Initial::OnGround {
            north_east_m: [3.0, -2.0],
            yaw_rad: 0.7,
        },
        ..TruthConfig::default()
    })
    .unwrap()
}

/// Runs `secs` of truth (held at `cmd`, or on the ground) and sensors at 1 kHz.
fn run(
    mut truth: Truth,
    config: SensorsConfig,
    seed: u64,
    secs: f64,
    cmd: Option<[f64; 5]>,
) -> Run {
    let mut sensors = Sensors::new(config, seed);
    let cmd = cmd.unwrap_or(truth.parameters().pwm_neutral_us);
    let mut r = Run {
        chunks: Vec::new(),
        records: Vec::new(),
        imu_samples: Vec::new(),
        gps_errors: Vec::new(),
        baro_targets: Vec::new(),
        sensors: Sensors::new(SensorsConfig::default(), 0),
    };
    let n = (secs * 1000.0) as u64;
    for i in 0..=n {
        if i > 0 {
            truth.step(0.001, cmd);
        }
        let t = truth.time_ns();
        assert_eq!(t, i * 1_000_000);
        r.records.push(Record {
            pos: truth.position_ned(),
            vel: truth.velocity_ned(),
            f: truth.specific_force_imu(),
            w: truth.body_rates(),
            q: truth.attitude(),
            h: truth.height_above_ground(),
        });
        let imu_before = sensors.imu.last_sample;
        let gps_before = sensors.gps.last_error;
        let baro_before = sensors.baro.last_pressure_pa;
        let chunks = sensors.poll(t, &truth);
        if sensors.imu.last_sample != imu_before {
            r.imu_samples.push(sensors.imu.last_sample.unwrap());
        }
        if sensors.gps.last_error != gps_before {
            r.gps_errors.push(sensors.gps.last_error.unwrap());
        }
        if sensors.baro.last_pressure_pa != baro_before {
            r.baro_targets.push(sensors.baro.last_pressure_pa.unwrap());
        }
        r.chunks.extend(chunks);
    }
    r.sensors = sensors;
    r
}

fn record_at(r: &Run, t_ns: u64) -> &Record {
    // Records are every 1 ms from 0; a sample taken in (t − 1 ms, t] used the truth at t.
    let i = t_ns.div_ceil(1_000_000) as usize;
    &r.records[i]
}

fn stats(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, v.sqrt())
}

fn of(r: &Run, s: ChunkSource) -> Vec<&Chunk> {
    r.chunks.iter().filter(|c| c.source == s).collect()
}

#[test]
fn sixty_seconds_on_the_ground_decode_to_the_truth_within_the_noise() {
    let cfg = SensorsConfig::default();
    let r = run(truth_on_ground(3), cfg.clone(), 42, 60.0, None);
    // Time order.
    assert!(r.chunks.windows(2).all(|w| w[0].t_ns <= w[1].t_ns));

    // --- IMU ---
    let imu = of(&r, ChunkSource::Imu);
    assert_eq!(imu.len(), r.imu_samples.len());
    let expected = (60.0 * 75.0 * (1.0 + 30e-6)) as usize;
    assert!(
        (imu.len() as i64 - expected as i64).abs() <= 1,
        "{} messages",
        imu.len()
    );
    let gains = cfg.imu.gains;
    let mut ea = [vec![], vec![], vec![]];
    let mut eg = [vec![], vec![], vec![]];
    let mut eq = vec![];
    let mut em = vec![];
    for (c, s) in imu.iter().zip(&r.imu_samples) {
        assert_eq!(c.bytes.len(), 31);
        let m = Gx1Message0C::decode_slice(&c.bytes).unwrap().to_si(&gains);
        let tr = record_at(&r, c.t_ns);
        for i in 0..3 {
            ea[i].push(m.accel_mps2[i] - tr.f[i] - s.vibration_mps2[i] - s.accel_bias_mps2[i]);
            eg[i].push(m.rate_radps[i] - tr.w[i] - s.vibration_radps[i] - s.gyro_bias_radps[i]);
        }
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            m.quaternion[0],
            m.quaternion[1],
            m.quaternion[2],
            m.quaternion[3],
        ));
        eq.push(q.angle_to(&tr.q));
        let b = tr.q.inverse() * Vector3::from(cfg.imu.earth_field_ned_ut);
        for i in 0..3 {
            em.push(m.mag_t[i] * 1e6 - b[i] - cfg.imu.mag_offset_ut[i]);
        }
    }
    let lsb_a = 8500.0 / 32_768_000.0 * heli_sensors::G0_MPS2;
    let lsb_g = 10_000.0 / 32_768_000.0;
    let sa = (0.02f64.powi(2) + lsb_a * lsb_a / 12.0).sqrt();
    let sg = (0.006f64.powi(2) + lsb_g * lsb_g / 12.0).sqrt();
    for i in 0..3 {
        let (m, s) = stats(&ea[i]);
        println!("accel axis {i}: mean {m:.5} std {s:.5} (expected {sa:.5})");
        assert!(m.abs() < 4.0 * sa / (ea[i].len() as f64).sqrt() + 1e-4);
        assert!((s / sa - 1.0).abs() < 0.06);
        let (m, s) = stats(&eg[i]);
        println!("gyro axis {i}: mean {m:.6} std {s:.6} (expected {sg:.6})");
        assert!(m.abs() < 4.0 * sg / (eg[i].len() as f64).sqrt() + 1e-5);
        assert!((s / sg - 1.0).abs() < 0.06);
    }
    let (mq, _) = stats(&eq);
    println!("AHRS attitude error: mean angle {:.4} rad", mq);
    assert!(mq < 4.0 * 0.01 * 3f64.sqrt());
    let (mm, sm) = stats(&em);
    println!("IMU mag error: mean {mm:.3} µT std {sm:.3} µT");
    assert!((sm / 0.1 - 1.0).abs() < 0.1);

    // Period exactly 1/75 s on the IMU clock, ticks from the IMU clock.
    let period_true = 1.0 / 75.0 / (1.0 + 30e-6);
    for w in imu.windows(2) {
        let dt = (w[1].t_ns - w[0].t_ns) as f64 * 1e-9;
        assert!((dt - period_true).abs() < 1.5e-9, "{dt}");
    }
    for (c, s) in imu.iter().zip(&r.imu_samples) {
        let m = Gx1Message0C::decode_slice(&c.bytes).unwrap();
        let expect = ((s.t_imu_s / 6.5536e-3).floor() as u64 % 65536) as u16;
        assert!(ticks_delta(expect, m.timer_ticks) <= 1 || ticks_delta(m.timer_ticks, expect) <= 1);
    }

    // --- GPS ---
    let gps = of(&r, ChunkSource::Gps);
    // The epoch at 60 s is still inside its 100 ms latency when the run stops.
    assert!(r.gps_errors.len() - gps.len() <= 1);
    assert!((gps.len() as i64 - 240).abs() <= 1, "{}", gps.len());
    let ned = cfg.gps.local_ned();
    let mut prev_itow = None;
    for (c, (t_e, ep, ev)) in gps.iter().zip(&r.gps_errors) {
        assert_eq!(c.bytes.len(), 60);
        let f = decode_frame(&c.bytes).unwrap();
        let m = NavSol::decode(f.payload).unwrap();
        assert_eq!(m.gps_fix, GpsFix::Fix3D);
        assert!(m.fix_ok() && m.flags & flags::TOW_SET != 0);
        assert_eq!(m.num_sv, 8);
        // Latency: first byte 100 ms after the epoch, epoch on iTOW.
        assert_eq!(c.t_ns, ns(t_e + 0.1));
        assert!(((m.tow_s() - cfg.gps.tow_start_s) - t_e).abs() < 1e-6);
        if let Some(p) = prev_itow {
            assert_eq!(m.itow_ms - p, 250);
        }
        prev_itow = Some(m.itow_ms);
        let tr = record_at(&r, ns(*t_e));
        let p = ned.position(Vector3::from(m.ecef_m()));
        let v = ned.velocity(Vector3::from(m.ecef_vel_mps()));
        assert!(
            (p - tr.pos - ep).norm() < 0.02,
            "{}",
            (p - tr.pos - ep).norm()
        );
        assert!((v - tr.vel - ev).norm() < 0.02);
        let sh = 2.5 / gps::CEP_PER_SIGMA;
        assert!((m.p_acc_m() - (2.0 * sh * sh + (1.5 * sh).powi(2)).sqrt()).abs() < 0.01);
        assert!(m.s_acc_mps() > 0.2 && m.s_acc_mps() < 0.5);
    }

    // --- Magnetometer ---
    let mag = of(&r, ChunkSource::Mag);
    let expected = 60.0 * 154.0 * (1.0 - 20e-6);
    assert!((mag.len() as f64 - expected).abs() <= 1.0, "{}", mag.len());
    let mut e = vec![];
    for c in &mag {
        let s = Hmr2300Sample::decode_slice(&c.bytes).unwrap().to_tesla();
        let tr = record_at(&r, c.t_ns);
        let b = tr.q.inverse() * Vector3::from(cfg.mag.earth_field_ned_ut);
        for i in 0..3 {
            e.push(s[i] * 1e6 - b[i] - cfg.mag.hard_iron_ut[i]);
        }
    }
    let (m, s) = stats(&e);
    let lsb = 100.0 / 15000.0;
    let expect = (0.05f64.powi(2) + lsb * lsb / 12.0).sqrt();
    println!("HMR2300 error: mean {m:.4} µT std {s:.4} µT (expected {expect:.4})");
    assert!(m.abs() < 0.005 && (s / expect - 1.0).abs() < 0.05);

    // --- Barometer ---
    let cal_chunk = of(&r, ChunkSource::BaroCalibration);
    assert_eq!(cal_chunk.len(), 1);
    assert_eq!(r.chunks[0].source, ChunkSource::BaroCalibration);
    let words: Vec<u16> = cal_chunk[0]
        .bytes
        .chunks(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    assert_eq!(words, cfg.baro.words);
    let cal = *r.sensors.baro.calibration();
    let baro = of(&r, ChunkSource::BaroSample);
    assert_eq!(baro.len(), 1201);
    let mut e = vec![];
    for (c, target) in baro.iter().zip(&r.baro_targets) {
        let d1 = u16::from_le_bytes([c.bytes[0], c.bytes[1]]);
        let d2 = u16::from_le_bytes([c.bytes[2], c.bytes[3]]);
        let rd = compensate(&cal, d1, d2);
        assert!((rd.pressure_pa() - target).abs() <= 10.0);
        assert!((rd.temperature_c() - 30.0).abs() <= 0.1);
        let tr = record_at(&r, c.t_ns);
        e.push(rd.pressure_pa() - baro::pressure_at(100.0 + tr.h, cfg.baro.qnh_pa));
    }
    let (m, s) = stats(&e);
    let expect = (36.0f64 + 100.0 / 12.0).sqrt();
    println!("MS5534 error: mean {m:.2} Pa (drift) std {s:.2} Pa (expected {expect:.2})");
    assert!(m.abs() < 40.0 && (s / expect - 1.0).abs() < 0.15);

    // --- Switches and pilot ---
    let sw = of(&r, ChunkSource::Switches);
    assert_eq!(sw.len(), 1);
    assert_eq!((sw[0].t_ns, sw[0].bytes.as_slice()), (0, &[0x0F][..]));
    let pwm = of(&r, ChunkSource::PilotPwm);
    assert_eq!(pwm.len(), 3001);
    assert_eq!(pwm[1].t_ns - pwm[0].t_ns, 20_000_000);
    let w: Vec<u16> = pwm[0]
        .bytes
        .chunks(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    assert_eq!(w, [1500, 1500, 900, 1500, 1100, MODE_AUTONOMOUS_US]);
}

#[test]
fn imu_clock_drift_shows_in_the_timer_ticks_over_an_hour() {
    let m = Gx1Model::new(ImuConfig::default(), 9);
    let n = 75 * 3600;
    let mut ticks = 0u64;
    for k in 1..=n {
        ticks += u64::from(ticks_delta(m.ticks(k - 1), m.ticks(k)));
    }
    let t_true = m.sample_time_s(n) - m.sample_time_s(0);
    let t_ticks = TickPeriod::DEFAULT.as_us() * 1e-6 * ticks as f64;
    let ppm = (t_ticks / t_true - 1.0) * 1e6;
    println!("IMU clock from TimerTicks: {ppm:.2} ppm over {t_true:.1} s");
    // One tick of 6.55 ms over 3600 s is 1.8 ppm.
    assert!((ppm - 30.0).abs() < 2.0, "{ppm}");
    // 75 Hz exactly on the IMU clock.
    let t_imu = m.imu_clock_s(m.sample_time_s(n)) - m.imu_clock_s(m.sample_time_s(0));
    assert!((t_imu - 3600.0).abs() < 1e-6);
}

#[test]
fn vibration_after_the_suspension_has_the_documented_amplitude() {
    let (g, _) = imu::suspension_gain(25.0, 9.0, 0.3);
    assert!((g - 0.1445).abs() < 5e-4, "{g}");
    let mut cfg = SensorsConfig::default();
    cfg.imu.accel_noise_mps2 = 0.0;
    let r = run(truth_on_ground(1), cfg.clone(), 5, 10.0, None);
    let imu = of(&r, ChunkSource::Imu);
    let w = 2.0 * core::f64::consts::PI * 25.0;
    for axis in 0..3 {
        let (mut re, mut im) = (0.0, 0.0);
        for (c, s) in imu.iter().zip(&r.imu_samples) {
            let m = Gx1Message0C::decode_slice(&c.bytes)
                .unwrap()
                .to_si(&cfg.imu.gains);
            let x = m.accel_mps2[axis] - record_at(&r, c.t_ns).f[axis] - s.accel_bias_mps2[axis];
            re += x * (w * s.t_s).cos();
            im += x * (w * s.t_s).sin();
        }
        let amp = 2.0 * (re * re + im * im).sqrt() / imu.len() as f64;
        let expected = cfg.imu.vibration.unwrap().frame_accel_mps2[axis] * g;
        println!("25 Hz residual, axis {axis}: {amp:.4} m/s² (expected {expected:.4})");
        assert!((amp / expected - 1.0).abs() < 0.01);
    }
}

#[test]
fn gps_error_has_the_cep_and_the_correlation_time() {
    let cfg = GpsConfig::default();
    let mut e = GpsErrorModel::new(&cfg, 77);
    let dt = 0.25;
    let n = (8.0 * 3600.0 / dt) as usize;
    let mut north = Vec::with_capacity(n);
    let mut radius = Vec::with_capacity(n);
    let mut vert = Vec::with_capacity(n);
    let mut vel = Vec::with_capacity(n);
    for _ in 0..n {
        let (p, v) = e.step(dt);
        north.push(p.x);
        radius.push((p.x * p.x + p.y * p.y).sqrt());
        vert.push(p.z);
        vel.push(v.x);
    }
    radius.sort_by(f64::total_cmp);
    let cep = radius[n / 2];
    let (_, sv) = stats(&vert);
    let (_, svel) = stats(&vel);
    let c = |lag: usize| {
        north
            .iter()
            .zip(&north[lag..])
            .map(|(a, b)| a * b)
            .sum::<f64>()
            / (n - lag) as f64
    };
    // The white part only adds to lag 0: fit the exponential between lags 1 step and 30 s.
    let l = (cfg.position_tau_s / dt) as usize;
    let tau = -((l - 1) as f64 * dt) / (c(l) / c(1)).ln();
    println!("GPS: CEP {cep:.3} m, vertical σ {sv:.3} m, velocity σ {svel:.3} m/s, τ {tau:.1} s");
    assert!((cep / 2.5 - 1.0).abs() < 0.08, "{cep}");
    assert!(
        (sv / (1.5 * 2.5 / gps::CEP_PER_SIGMA) - 1.0).abs() < 0.12,
        "{sv}"
    );
    assert!((svel / (0.15f64.powi(2) + 0.05f64.powi(2)).sqrt() - 1.0).abs() < 0.06);
    assert!((tau / cfg.position_tau_s - 1.0).abs() < 0.2, "{tau}");
}

#[test]
fn ms5534_inversion_round_trips_within_a_tenth_of_a_millibar() {
    let cal = heli_sensors::ms5534::Calibration::from_words([46940, 40217, 25172, 47212]).unwrap();
    let mut worst: f64 = 0.0;
    for t in [-30.0, 0.0, 15.0, 25.0, 39.1, 60.0, 80.0] {
        for k in 0..80 {
            let p = 30_000.0 + k as f64 * 1000.0 + 0.37 * k as f64;
            let (d1, d2) = baro::invert(&cal, p, t);
            let r = compensate(&cal, d1, d2);
            worst = worst.max((r.pressure_pa() - p).abs());
            assert!(
                (r.pressure_pa() - p).abs() <= 10.0,
                "{t} °C {p} Pa → {}",
                r.pressure_pa()
            );
            assert!(
                (r.temperature_c() - t).abs() <= 0.15,
                "{t} → {}",
                r.temperature_c()
            );
        }
    }
    println!("MS5534 inversion: worst pressure error {worst:.2} Pa");
    // The datasheet example inverts to itself.
    assert_eq!(baro::invert(&cal, 97_160.0, 39.1), (16460, 27856));
}

#[test]
fn determinism_same_seed_same_chunks() {
    let a = run(truth_on_ground(3), SensorsConfig::default(), 8, 3.0, None).chunks;
    let b = run(truth_on_ground(3), SensorsConfig::default(), 8, 3.0, None).chunks;
    let c = run(truth_on_ground(3), SensorsConfig::default(), 9, 3.0, None).chunks;
    assert_eq!(a, b);
    assert_ne!(a, c);
    // Flying in turbulence too.
    let fly = |seed| {
        let t = Truth::new(TruthConfig {
            seed,
            initial: Initial::Hover {
                position_ned: [0.0, 0.0, -10.0],
                yaw_rad: 0.0,
            },
            ..TruthConfig::default()
        })
        .unwrap();
        let cmd = t.hover_trim_pwm_us();
        run(t, SensorsConfig::default(), 1, 2.0, Some(cmd)).chunks
    };
    assert_eq!(fly(4), fly(4));
}

#[test]
fn failure_injections() {
    let mut cfg = SensorsConfig::default();
    cfg.imu.gyro_failures = vec![
        GyroFailure {
            window: Window::starting(1.0),
            axes: [true, false, false],
            mode: GyroFailureMode::Zero,
        },
        GyroFailure {
            window: Window::new(1.0, 2.0),
            axes: [false, true, false],
            mode: GyroFailureMode::Stuck,
        },
    ];
    cfg.imu.outages = vec![Window::new(2.5, 2.7)];
    cfg.baro.failures = vec![
        BaroFailure {
            window: Window::new(1.0, 1.5),
            mode: BaroFailureMode::Stuck,
        },
        BaroFailure {
            window: Window::new(1.5, 2.0),
            mode: BaroFailureMode::Absent,
        },
        BaroFailure {
            window: Window::starting(2.0),
            mode: BaroFailureMode::DoutHigh,
        },
    ];
    cfg.gps.outages = vec![
        GpsOutage {
            window: Window::new(1.0, 2.0),
            mode: OutageMode::NoFix,
        },
        GpsOutage {
            window: Window::starting(2.0),
            mode: OutageMode::Silent,
        },
    ];
    let r = run(truth_on_ground(2), cfg, 3, 3.0, None);
    let mut stuck = None;
    for c in of(&r, ChunkSource::Imu) {
        let t = c.t_ns as f64 * 1e-9;
        assert!(!(2.5..2.7).contains(&t), "IMU outage");
        let m = Gx1Message0C::decode_slice(&c.bytes).unwrap();
        if t >= 1.0 {
            assert_eq!(m.rate[0], 0);
        } else {
            assert_ne!(m.rate[0], 0);
        }
        if (1.0..2.0).contains(&t) {
            assert_eq!(*stuck.get_or_insert(m.rate[1]), m.rate[1]);
        }
    }
    let baro = of(&r, ChunkSource::BaroSample);
    let at = |t: f64| {
        baro.iter()
            .filter(|c| (c.t_ns as f64 * 1e-9 - t).abs() < 0.26)
            .map(|c| c.bytes.clone())
            .collect::<Vec<_>>()
    };
    let stuck_words = at(1.25);
    assert!(stuck_words.windows(2).all(|w| w[0] == w[1]));
    assert!(baro
        .iter()
        .all(|c| !(1.5..2.0).contains(&(c.t_ns as f64 * 1e-9))));
    assert!(at(2.5).iter().all(|b| b == &[0xFF; 4]));
    let gps = of(&r, ChunkSource::Gps);
    for c in &gps {
        let m = NavSol::decode(decode_frame(&c.bytes).unwrap().payload).unwrap();
        let t_e = c.t_ns as f64 * 1e-9 - 0.1;
        assert!(t_e < 2.0, "silent outage");
        assert_eq!(m.fix_ok(), t_e < 1.0 - 1e-9);
    }
    assert_eq!(gps.len(), 8);
}

#[test]
fn gps_thinning_to_a_tenth_of_a_hertz() {
    let mut cfg = SensorsConfig::default();
    cfg.gps.period_s = 10.0;
    let r = run(truth_on_ground(2), cfg, 3, 35.0, None);
    let gps = of(&r, ChunkSource::Gps);
    // tow_start 388800 is a multiple of 10 s: epochs at 0, 10, 20, 30 s.
    let t: Vec<u64> = gps.iter().map(|c| c.t_ns).collect();
    assert_eq!(
        t,
        [100_000_000, 10_100_000_000, 20_100_000_000, 30_100_000_000]
    );
}

#[test]
fn gps_thinned_from_a_time_on_keeps_one_epoch_in_forty() {
    let mut cfg = SensorsConfig::default();
    cfg.gps.thinning = Some(crate::sensors::GpsThinning {
        from_s: 5.0,
        period_s: 10.0,
    });
    let r = run(truth_on_ground(2), cfg, 3, 36.0, None);
    let t: Vec<u64> = of(&r, ChunkSource::Gps).iter().map(|c| c.t_ns).collect();
    // 4 Hz until 5 s (epochs 0 … 4.75 s), then the epochs at 5, 15, 25, 35 s; 100 ms latency.
    let before: Vec<u64> = (0..20).map(|k| 100_000_000 + k * 250_000_000).collect();
    let after = [
        5_100_000_000,
        15_100_000_000,
        25_100_000_000,
        35_100_000_000,
    ];
    assert_eq!(t, [before.as_slice(), &after].concat());
}

#[test]
fn switches_open_at_take_off_and_pilot_script_interpolates() {
    let mut cfg = SensorsConfig::default();
    cfg.pilot.script = ScriptedPilot {
        keyframes: vec![
            (0.0, [1500.0, 1500.0, 900.0, 1500.0, 1100.0, 1100.0]),
            (1.0, [1600.0, 1500.0, 900.0, 1500.0, 1100.0, 1900.0]),
        ],
    };
    let t = truth_on_ground(1);
    let mut up = t.hover_trim_pwm_us();
    up[2] += 60.0;
    let r = run(t, cfg, 1, 2.0, Some(up));
    let sw = of(&r, ChunkSource::Switches);
    assert_eq!(sw.len(), 2);
    assert_eq!(sw[0].bytes, [0x0F]);
    assert_eq!(sw[1].bytes, [0x00]);
    assert!(sw[1].t_ns > 0 && sw[1].t_ns < 1_000_000_000);
    let pwm = of(&r, ChunkSource::PilotPwm);
    let lat = |i: usize| u16::from_le_bytes([pwm[i].bytes[0], pwm[i].bytes[1]]);
    assert_eq!(
        (lat(0), lat(25), lat(50), lat(100)),
        (1500, 1550, 1600, 1600)
    );
}

#[test]
fn imu_in_flight_with_turbulence_tracks_the_truth() {
    // Hover in 20 km/h wind and turbulence for 5 s: the gyro follows the true (moving) rates.
    let t = Truth::new(TruthConfig {
        seed: 6,
        wind: WindConfig::default(),
        initial: Initial::Hover {
            position_ned: [0.0, 0.0, -15.0],
            yaw_rad: 0.0,
        },
        ..TruthConfig::default()
    })
    .unwrap();
    let cmd = t.hover_trim_pwm_us();
    let mut cfg = SensorsConfig::default();
    cfg.imu.vibration = None;
    let r = run(t, cfg.clone(), 2, 5.0, Some(cmd));
    let imu = of(&r, ChunkSource::Imu);
    let mut e = vec![];
    let mut moving = 0.0f64;
    for (c, s) in imu.iter().zip(&r.imu_samples) {
        let m = Gx1Message0C::decode_slice(&c.bytes)
            .unwrap()
            .to_si(&cfg.imu.gains);
        let tr = record_at(&r, c.t_ns);
        moving = moving.max(tr.w.norm());
        e.push(m.rate_radps[0] - tr.w[0] - s.gyro_bias_radps[0]);
    }
    let (m, s) = stats(&e);
    assert!(
        moving > 0.01,
        "the turbulence moves the helicopter ({moving})"
    );
    assert!(m.abs() < 0.002 && (s / 0.006 - 1.0).abs() < 0.15, "{m} {s}");
}

#[test]
fn a_nav_sol_takes_its_line_speed_on_the_wire() {
    assert_eq!(gps::nav_sol_wire_time_s(9_600), 0.0625);
    assert!((gps::nav_sol_wire_time_s(115_200) - 0.005_208_3).abs() < 1e-7);
    // The encoder's frame is the length the wire time counts.
    let mut buf = [0u8; 64];
    let n = NavSol {
        itow_ms: 0,
        ftow_ns: 0,
        week: 0,
        gps_fix: GpsFix::Fix3D,
        flags: flags::GPS_FIX_OK,
        ecef_cm: [0; 3],
        p_acc_cm: 0,
        ecef_vel_cmps: [0; 3],
        s_acc_cmps: 0,
        pdop: 0,
        reserved1: 0,
        num_sv: 0,
        reserved2: 0,
    }
    .encode_frame(&mut buf)
    .expect("fits");
    assert_eq!(n, gps::NAV_SOL_FRAME_LEN);
}
