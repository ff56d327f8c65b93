//! Filter tests on synthetic measurements with known truth.

use super::*;
use crate::geodesy::{geodetic_to_ecef, Geodetic};

const DT: f64 = 1.0 / 75.0;

fn origin_ecef() -> Vector3<f64> {
    geodetic_to_ecef(Geodetic {
        lat_rad: 48.85_f64.to_radians(),
        lon_rad: 2.35_f64.to_radians(),
        h_m: 100.0,
    })
}

/// A tiny deterministic normal generator (Box-Muller over an LCG).
struct Gauss(u64);
impl Gauss {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
    }
}

/// Straight and level flight north at `speed` from the origin, 10 m up; the kinematic filter with a
/// perfect IMU; GPS every 0.25 s, `latency_s` late, stamped with its true time or not. Returns the
/// mean along-track position error over the last 20 s.
fn along_track_bias(latency_s: f64, stamp_correctly: bool) -> f64 {
    let speed = 8.0;
    let mut cfg = EkfConfig::paper_defaults(ProcessModel::Kinematic);
    cfg.p0_sigma[s::U] = 10.0;
    let mut filter = Filter::new(cfg);
    let frame = LocalNed::new(origin_ecef());
    let g = Parameters::paper_airframe().g;
    let imu = ImuSample {
        f_b_mps2: Vector3::new(0.0, 0.0, -g),
        omega_b_radps: Vector3::zeros(),
    };
    let mut noise = Gauss(7);
    let (mut sum, mut n) = (0.0, 0);
    for k in 0..(40.0 / DT) as usize {
        let t = k as f64 * DT;
        let mut aids = Vec::new();
        // A GPS solution measured at t_m = t − latency arrives with the frame at t.
        if k % 19 == 0 && t > latency_s {
            let t_m = t - latency_s;
            let truth = Vector3::new(speed * t_m, 0.0, -10.0);
            let measured =
                truth + Vector3::new(noise.normal(), noise.normal(), noise.normal()) * 1.0;
            aids.push(TimedAid {
                t_s: if stamp_correctly { t_m } else { t },
                aid: Aid::Gps {
                    ecef_m: frame.to_ecef(measured),
                    ecef_vel_mps: frame.velocity_to_ecef(Vector3::new(speed, 0.0, 0.0)),
                    p_acc_m: 1.0,
                    s_acc_mps: 0.1,
                    fix_ok: true,
                    // 2026-12-18 12:00 (GPS): the magnetic model's date.
                    time: Some(crate::site::GpsTime {
                        week: 2449,
                        tow_s: 475_200.0,
                    }),
                },
            });
        }
        filter.step(t, Controls::default(), false, Some(imu), &aids);
        if t > 20.0 {
            // The estimate in the truth's frame (the filter's origin is its first fix).
            let ecef = filter
                .gps_frame()
                .expect("fixed")
                .to_ecef(filter.state().position());
            let along = frame.position(ecef).x - speed * t;
            sum += along;
            n += 1;
        }
    }
    sum / n as f64
}

#[test]
fn a_gps_200_ms_late_causes_no_lag_bias_when_its_time_is_used() {
    let with_time = along_track_bias(0.2, true);
    let without = along_track_bias(0.2, false);
    println!("along-track bias at 8 m/s, GPS 200 ms late: {with_time:.3} m with timestamps, {without:.3} m without");
    assert!(with_time.abs() < 0.15, "bias with timestamps {with_time} m");
    assert!(
        without < -1.2,
        "without timestamps the estimate lags ≈ 8 m/s × 0.2 s: {without} m"
    );
}

#[test]
fn counters_count_each_measurement_once_despite_replays() {
    let cfg = EkfConfig {
        init_samples: 1,
        ..EkfConfig::paper_defaults(ProcessModel::Kinematic)
    };
    let mut filter = Filter::new(cfg);
    let g = Parameters::paper_airframe().g;
    let imu = ImuSample {
        f_b_mps2: Vector3::new(0.0, 0.0, -g),
        omega_b_radps: Vector3::zeros(),
    };
    for k in 0..300 {
        let t = k as f64 * DT;
        // A barometer reading every frame, 50 ms old: each one triggers a replay of 4 steps.
        let aids = [TimedAid {
            t_s: t - 0.05,
            aid: Aid::Baro(0.0),
        }];
        filter.step(t, Controls::default(), true, Some(imu), &aids);
    }
    let baro = filter.stats()[Source::Baro.index()];
    assert_eq!(baro.fused + baro.gated + baro.invalid + baro.too_old, 300);
    assert_eq!(
        baro.too_old, 4,
        "the first four (t − 50 ms < 0) predate the filter"
    );
}

#[test]
fn a_gps_glitch_is_gated_and_counted() {
    let mut filter = Filter::new(EkfConfig::paper_defaults(ProcessModel::Kinematic));
    let frame = LocalNed::new(origin_ecef());
    let g = Parameters::paper_airframe().g;
    let imu = ImuSample {
        f_b_mps2: Vector3::new(0.0, 0.0, -g),
        omega_b_radps: Vector3::zeros(),
    };
    for k in 0..(30.0 / DT) as usize {
        let t = k as f64 * DT;
        let mut aids = Vec::new();
        if k % 19 == 0 {
            let jump = if (20.0..20.3).contains(&t) {
                200.0
            } else {
                0.0
            };
            aids.push(TimedAid {
                t_s: t,
                aid: Aid::Gps {
                    ecef_m: frame.to_ecef(Vector3::new(jump, 0.0, 0.0)),
                    ecef_vel_mps: Vector3::zeros(),
                    p_acc_m: 2.0,
                    s_acc_mps: 0.2,
                    fix_ok: true,
                    // 2026-12-18 12:00 (GPS): the magnetic model's date.
                    time: Some(crate::site::GpsTime {
                        week: 2449,
                        tow_s: 475_200.0,
                    }),
                },
            });
        }
        filter.step(t, Controls::default(), true, Some(imu), &aids);
    }
    assert!(filter.stats()[Source::GpsPos.index()].gated >= 1);
    assert!(
        filter.state().position().norm() < 2.0,
        "{}",
        filter.state().position()
    );
}

#[test]
fn initial_attitude_comes_from_gravity_and_the_field() {
    let mut cfg = EkfConfig::paper_defaults(ProcessModel::Helicopter);
    let m_ned = Vector3::new(2.0e-5, 0.0, 4.0e-5);
    cfg.mag_reference = MagReference::Fixed(m_ned);
    cfg.init_samples = 1;
    let mut filter = Filter::new(cfg);
    let truth = UnitQuaternion::from_euler_angles(0.05, -0.08, 0.7);
    let g = Parameters::paper_airframe().g;
    let imu = ImuSample {
        f_b_mps2: truth.inverse() * Vector3::new(0.0, 0.0, -g),
        omega_b_radps: Vector3::zeros(),
    };
    let mag = TimedAid {
        t_s: 0.0,
        aid: Aid::Mag(truth.inverse() * m_ned),
    };
    filter.step(0.0, Controls::default(), true, Some(imu), &[mag]);
    // Tilt at once; the heading 0 and unknown until the alignment of the next step.
    let (roll, pitch, yaw) = filter.state().quaternion().euler_angles();
    assert!((roll - 0.05).abs() < 1e-9 && (pitch + 0.08).abs() < 1e-9 && yaw.abs() < 1e-12);
    assert!(!filter.heading_known() && !filter.healthy());
    filter.step(DT, Controls::default(), true, Some(imu), &[]);
    let (roll, pitch, yaw) = filter.state().quaternion().euler_angles();
    assert!(
        (roll - 0.05).abs() < 1e-6 && (pitch + 0.08).abs() < 1e-6 && (yaw - 0.7).abs() < 1e-6,
        "{roll} {pitch} {yaw}"
    );
    assert!(filter.heading_known());
    assert_eq!(filter.heading_status().aligned_at_s, Some(DT));
}

#[test]
fn the_initial_attitude_averages_away_the_vibration() {
    // 38 samples of a level, resting IMU with a ±0.7 m/s² 25 Hz line on every axis: one sample would
    // tilt the initial attitude by up to 4°, the mean over 0.5 s by less than 0.1°.
    let mut filter = Filter::new(EkfConfig::paper_defaults(ProcessModel::Helicopter));
    let g = Parameters::paper_airframe().g;
    for k in 0..38 {
        let v = 0.7 * (2.0 * core::f64::consts::PI * 25.0 * k as f64 * DT + 0.3).sin();
        let imu = ImuSample {
            f_b_mps2: Vector3::new(v, -v, -g + v),
            omega_b_radps: Vector3::zeros(),
        };
        assert!(!filter.initialized() || k == 37);
        filter.step(k as f64 * DT, Controls::default(), true, Some(imu), &[]);
    }
    assert!(filter.initialized());
    let (roll, pitch, _) = filter.state().quaternion().euler_angles();
    assert!(
        roll.abs().to_degrees() < 0.1 && pitch.abs().to_degrees() < 0.1,
        "{} {}",
        roll.to_degrees(),
        pitch.to_degrees()
    );
}

#[test]
fn a_stuck_gyro_is_detected_and_no_longer_fused() {
    let mut filter = Filter::new(EkfConfig {
        init_samples: 1,
        ..EkfConfig::paper_defaults(ProcessModel::Helicopter)
    });
    let g = Parameters::paper_airframe().g;
    let mut noise = Gauss(3);
    for k in 0..200 {
        // Noisy rates for 1 s, then the three channels read exactly 0.
        let w = if k < 75 {
            Vector3::new(noise.normal(), noise.normal(), noise.normal()) * 0.006
        } else {
            Vector3::zeros()
        };
        let imu = ImuSample {
            f_b_mps2: Vector3::new(0.0, 0.0, -g),
            omega_b_radps: w,
        };
        filter.step(k as f64 * DT, Controls::default(), true, Some(imu), &[]);
    }
    assert!(filter.gyro_stuck());
    assert_eq!(filter.gyro_failures(), 1);
    let gyro = filter.stats()[Source::Gyro.index()];
    // The first sample initialises the filter (no update); 74 noisy ones and the first 15 zeros
    // (the 15th repeat declares it stuck) are fused, none after.
    assert_eq!(
        gyro.fused + gyro.gated,
        74 + GYRO_STUCK_SAMPLES as u64,
        "fused until declared stuck, not after"
    );
}

/// A dead gyro (three channels reading exactly 0) makes the kinematic filter, whose attitude is the
/// gyros' integral, unhealthy within 0.2 s; the helicopter model, which carries the rates, stays
/// healthy. Both healthy before (a field configured: the heading is aligned at once).
#[test]
fn a_dead_gyro_makes_the_kinematic_filter_unhealthy_and_not_the_model_aided_one() {
    let field = Vector3::new(2.1e-5, 0.2e-5, 4.3e-5);
    for (model, healthy_after) in [
        (ProcessModel::Kinematic, false),
        (ProcessModel::Helicopter, true),
    ] {
        let mut filter = Filter::new(EkfConfig {
            mag_reference: MagReference::Fixed(field),
            ..EkfConfig::paper_defaults(model)
        });
        let g = Parameters::paper_airframe().g;
        let mut noise = Gauss(5);
        let mut healthy = Vec::new();
        for k in 0..300 {
            let w = if k < 150 {
                Vector3::new(noise.normal(), noise.normal(), noise.normal()) * 0.006
            } else {
                Vector3::zeros()
            };
            let imu = ImuSample {
                f_b_mps2: Vector3::new(0.0, 0.0, -g),
                omega_b_radps: w,
            };
            let mag = TimedAid {
                t_s: k as f64 * DT,
                aid: Aid::Mag(field),
            };
            filter.step(k as f64 * DT, Controls::default(), true, Some(imu), &[mag]);
            healthy.push(filter.healthy());
        }
        assert!(healthy[100..150].iter().all(|h| *h), "{model:?} before");
        let declared = 150 + GYRO_STUCK_SAMPLES as usize;
        assert!(
            healthy[declared..].iter().all(|h| *h == healthy_after),
            "{model:?} after"
        );
        assert!(
            healthy[150..declared - 1].iter().all(|h| *h),
            "{model:?} not before 15 repeats"
        );
    }
}

fn resting_imu() -> ImuSample {
    ImuSample {
        f_b_mps2: Vector3::new(0.0, 0.0, -Parameters::paper_airframe().g),
        omega_b_radps: Vector3::zeros(),
    }
}

#[test]
fn an_interval_full_of_aids_drops_the_late_one_as_too_old() {
    let mut filter = Filter::new(EkfConfig {
        init_samples: 1,
        ..EkfConfig::paper_defaults(ProcessModel::Kinematic)
    });
    filter.step(0.0, Controls::default(), true, Some(resting_imu()), &[]);
    filter.step(DT, Controls::default(), true, Some(resting_imu()), &[]);
    // Four more barometer readings than an interval holds, all in the interval [0, DT).
    let aids = [0; NODE_AIDS + 4].map(|_| TimedAid {
        t_s: 0.5 * DT,
        aid: Aid::Baro(0.0),
    });
    filter.step(
        2.0 * DT,
        Controls::default(),
        true,
        Some(resting_imu()),
        &aids,
    );
    let baro = filter.stats()[Source::Baro.index()];
    assert_eq!(baro.too_old, 4);
    assert_eq!(baro.fused + baro.gated + baro.invalid, NODE_AIDS as u64);
    assert_eq!(filter.history[0].aids.len(), NODE_AIDS);
    // A later one in the same interval (a GPS solution 1.5 steps late) is dropped as well.
    let gps = TimedAid {
        t_s: 0.6 * DT,
        aid: Aid::Gps {
            ecef_m: origin_ecef(),
            ecef_vel_mps: Vector3::zeros(),
            p_acc_m: 2.0,
            s_acc_mps: 0.2,
            fix_ok: true,
            // 2026-12-18 12:00 (GPS): the magnetic model's date.
            time: Some(crate::site::GpsTime {
                week: 2449,
                tow_s: 475_200.0,
            }),
        },
    };
    filter.step(
        3.0 * DT,
        Controls::default(),
        true,
        Some(resting_imu()),
        &[gps],
    );
    assert_eq!(filter.stats()[Source::GpsPos.index()].too_old, 1);
    assert!(filter.state().0.iter().all(|v| v.is_finite()));
}

#[test]
fn the_history_keeps_its_reserved_capacity() {
    let cfg = EkfConfig {
        init_samples: 1,
        ..EkfConfig::paper_defaults(ProcessModel::Kinematic)
    };
    let cap = Filter::history_capacity(&cfg);
    assert_eq!(cap, 45 + 8, "0.6 s at 75 Hz, rounded up, plus the margin");
    let mut filter = Filter::new(cfg);
    let reserved = filter.history.capacity();
    assert!(reserved >= cap);
    // At the nominal rate the history is bounded by time (0.6 s: 46 nodes), at four times the rate
    // by its capacity: the oldest nodes go, nothing grows.
    for k in 0..300 {
        let t = k as f64 * DT;
        filter.step(t, Controls::default(), true, Some(resting_imu()), &[]);
    }
    assert!(filter.history.len() <= 47, "{}", filter.history.len());
    for k in 0..1200 {
        let t = 300.0 * DT + k as f64 * DT / 4.0;
        let baro = TimedAid {
            t_s: t - 0.1,
            aid: Aid::Baro(0.0),
        };
        filter.step(t, Controls::default(), true, Some(resting_imu()), &[baro]);
    }
    assert_eq!(filter.history.len(), cap);
    assert_eq!(filter.history.capacity(), reserved);
    // 0.1 s at 300 Hz is 30 steps back: within the 53 nodes, so every reading was filed.
    assert_eq!(filter.stats()[Source::Baro.index()].too_old, 0);
}

/// An aid that falls in the newest interval (the magnetometer's, 4 ms old) is fused on the way —
/// predict to it, fuse it, predict on, fuse the IMU — and the interval is integrated once. That is
/// bit for bit the estimate that rewinding and replaying gives: a twin filter that receives each
/// sample one frame later (so that it lands in an older interval) agrees exactly once it has it,
/// state, covariance and counters, with both process models.
#[test]
fn an_aid_in_the_newest_interval_is_fused_on_the_way_exactly_as_a_replay_would() {
    for model in [ProcessModel::Helicopter, ProcessModel::Kinematic] {
        let cfg = EkfConfig {
            mag_reference: MagReference::Fixed(Vector3::new(2.1e-5, 0.2e-5, 4.3e-5)),
            ..EkfConfig::paper_defaults(model)
        };
        let (mut on_time, mut late) = (Filter::new(cfg.clone()), Filter::new(cfg));
        let mut noise = Gauss(11);
        let mut pending: Option<TimedAid> = None;
        let mut compared = 0;
        for k in 0..400 {
            let t = k as f64 * DT;
            let imu = ImuSample {
                f_b_mps2: Vector3::new(0.2, -0.1, -9.8)
                    + Vector3::from_fn(|_, _| 0.3 * noise.normal()),
                omega_b_radps: Vector3::from_fn(|_, _| 0.02 * noise.normal()),
            };
            let controls = Controls {
                delta_lon: 20.0 * noise.normal(),
                delta_col: 600.0,
                ..Controls::default()
            };
            let mag = TimedAid {
                t_s: t - 0.004,
                aid: Aid::Mag(
                    Vector3::new(2.1e-5, 0.2e-5, 4.3e-5)
                        + Vector3::from_fn(|_, _| 3e-7 * noise.normal()),
                ),
            };
            if k < 60 || k % 2 == 0 {
                // Both get the sample with its frame (on even steps only the on-time twin).
                on_time.step(t, controls, false, Some(imu), &[mag]);
                if k < 60 {
                    late.step(t, controls, false, Some(imu), &[mag]);
                } else {
                    late.step(t, controls, false, Some(imu), &[]);
                    pending = Some(mag);
                }
            } else {
                // The late twin receives the previous frame's sample now: rewind and replay.
                on_time.step(t, controls, false, Some(imu), &[]);
                late.step(t, controls, false, Some(imu), pending.as_slice());
                assert_eq!(on_time.state(), late.state(), "{model:?} step {k}");
                assert_eq!(
                    on_time.covariance(),
                    late.covariance(),
                    "{model:?} step {k}"
                );
                assert_eq!(on_time.stats(), late.stats(), "{model:?} step {k}");
                compared += 1;
            }
        }
        assert!(compared > 100);
        assert!(
            on_time.stats()[Source::Mag.index()].fused > 150,
            "{:?}",
            on_time.stats()
        );
    }
}

/// The barometer's reading alternates between two quantisation levels 0.84 m apart, as the MS5534's
/// does on the ground. On the gear the reference becomes their mean; after the lift-off it stays. Returns the mean estimated height (−z) over the last 5 s of
/// 10 s on the gear and 10 s in the air at rest, the readings going on alike (kinematic model).
#[test]
fn an_interval_split_by_an_aid_is_linearised_once() {
    for model in [ProcessModel::Helicopter, ProcessModel::Kinematic] {
        let field = Vector3::new(2.1e-5, 0.2e-5, 4.3e-5);
        let cfg = EkfConfig {
            mag_reference: MagReference::Fixed(field),
            ..EkfConfig::paper_defaults(model)
        };
        let init_samples = cfg.init_samples;
        let mut filter = Filter::new(cfg);
        let mut noise = Gauss(3);
        let mut step = |filter: &mut Filter, k: usize, aids: &[TimedAid]| {
            let imu = ImuSample {
                f_b_mps2: Vector3::new(0.0, 0.0, -9.8)
                    + Vector3::from_fn(|_, _| 0.3 * noise.normal()),
                omega_b_radps: Vector3::from_fn(|_, _| 0.02 * noise.normal()),
            };
            filter.step(k as f64 * DT, Controls::default(), false, Some(imu), aids);
        };
        for k in 0..init_samples {
            step(&mut filter, k, &[]);
        }
        assert!(filter.initialized());
        let mag = |k: usize| TimedAid {
            t_s: k as f64 * DT - 0.004,
            aid: Aid::Mag(field),
        };
        // The heading aligns on the field first (no sample fused before).
        let k0 = init_samples + crate::heading::ALIGN_MIN_SAMPLES as usize + 1;
        for k in init_samples..k0 {
            step(&mut filter, k, &[mag(k)]);
        }
        assert!(filter.heading_known());
        // Every interval split by a magnetometer sample 4 ms before its end: two sub-steps, one A.
        let (before, fused) = (
            filter.linearisations(),
            filter.stats()[Source::Mag.index()].fused,
        );
        for k in k0..k0 + 100 {
            step(&mut filter, k, &[mag(k)]);
        }
        assert_eq!(filter.linearisations() - before, 100, "{model:?}");
        assert!(
            filter.stats()[Source::Mag.index()].fused - fused >= 99,
            "{:?}",
            filter.stats()
        );
        // A sample 3 intervals old rewinds: the 3 replayed intervals and the new one, once each.
        let k = k0 + 100;
        let before = filter.linearisations();
        step(&mut filter, k, &[mag(k - 3)]);
        assert_eq!(filter.linearisations() - before, 4, "{model:?}");
    }
}

fn height_over_the_baro_midpoint(refine_on_ground: bool) -> f64 {
    let mut filter = Filter::new(EkfConfig::paper_defaults(ProcessModel::Kinematic));
    let g = Parameters::paper_airframe().g;
    let imu = ImuSample {
        f_b_mps2: Vector3::new(0.0, 0.0, -g),
        omega_b_radps: Vector3::zeros(),
    };
    let (mut sum, mut n) = (0.0, 0);
    for k in 0..(20.0 / DT) as usize {
        let t = k as f64 * DT;
        let on_ground = t < 10.0 && refine_on_ground;
        let level = if (k / 4) % 2 == 0 { 100.84 } else { 100.0 };
        let aids = [TimedAid {
            t_s: t - 0.0175,
            aid: Aid::Baro(level),
        }];
        filter.step(t, Controls::default(), on_ground, Some(imu), &aids);
        if t >= 15.0 {
            sum -= filter.state().position().z;
            n += 1;
        }
    }
    sum / f64::from(n)
}

#[test]
fn on_the_gear_the_barometer_zero_is_the_mean_of_its_readings() {
    // With the switches closed for 10 s the zero is the levels' mean: the height is ≈ 0.
    let refined = height_over_the_baro_midpoint(true);
    assert!(refined.abs() < 0.05, "height {refined}");
    // Started in the air, the first reading fused (one of the levels) is the zero: half a step off.
    let first_reading = height_over_the_baro_midpoint(false);
    assert!(
        (first_reading.abs() - 0.42).abs() < 0.1,
        "height {first_reading}"
    );
}

/// Powered up on the skids at any heading, at sites from 60° S to 60° N: the filter holds the
/// heading unknown (and itself unhealthy) until the first GPS fix, looks the field up in the World
/// Magnetic Model there, turns its estimate onto the true heading, and fuses the magnetometer from
/// then on. Neither the power-up heading nor the site's declination shows in the estimate.
#[test]
fn the_heading_comes_from_the_wmm_at_the_first_fix_at_any_power_up_heading() {
    let g = Parameters::paper_airframe().g;
    let when = crate::site::GpsTime {
        week: 2449,
        tow_s: 475_200.0,
    };
    for k in 0..24 {
        let heading = f64::from(k) * 15f64.to_radians() + 0.1;
        let lat = -60.0 + 5.0 * f64::from(k);
        let site = Geodetic {
            lat_rad: lat.to_radians(),
            lon_rad: (f64::from(k) * 47.0 - 170.0).to_radians(),
            h_m: 300.0,
        };
        let field = crate::site::wmm(site, when)
            .expect("inside the model")
            .field_ned_t;
        let truth = UnitQuaternion::from_euler_angles(0.02, -0.03, heading);
        let imu = ImuSample {
            f_b_mps2: truth.inverse() * Vector3::new(0.0, 0.0, -g),
            omega_b_radps: Vector3::zeros(),
        };
        let mag = |t_s: f64| TimedAid {
            t_s,
            aid: Aid::Mag(truth.inverse() * field),
        };
        let fix = |t_s: f64| TimedAid {
            t_s,
            aid: Aid::Gps {
                ecef_m: geodetic_to_ecef(site),
                ecef_vel_mps: Vector3::zeros(),
                p_acc_m: 2.0,
                s_acc_mps: 0.2,
                fix_ok: true,
                time: Some(when),
            },
        };
        let mut filter = Filter::new(EkfConfig::paper_defaults(ProcessModel::Helicopter));
        // 3 s on the skids without a fix: initialised, level, heading unknown.
        let mut t = 0.0;
        for _ in 0..(3.0 / DT) as usize {
            filter.step(t, Controls::default(), true, Some(imu), &[mag(t - 0.002)]);
            t += DT;
        }
        assert!(filter.initialized() && !filter.heading_known() && !filter.healthy());
        assert_eq!(filter.stats()[Source::Mag.index()].fused, 0);
        // Then fixes at 4 Hz, 0.2 s late.
        for n in 0..(5.0 / DT) as usize {
            let aids = [mag(t - 0.002), fix(t - 0.2)];
            let aids = if n % 19 == 0 { &aids[..] } else { &aids[..1] };
            filter.step(t, Controls::default(), true, Some(imu), aids);
            t += DT;
        }
        assert!(filter.heading_known() && filter.healthy(), "{k}");
        let status = filter.heading_status();
        assert!(status.site_field.is_some_and(|f| !f.date_clamped));
        let (_, _, yaw) = filter.state().quaternion().euler_angles();
        let err = crate::heading::wrap(yaw - heading).to_degrees();
        assert!(
            err.abs() < 0.2,
            "{k}: heading {heading} estimated {yaw}: {err}°"
        );
        assert!(filter.stats()[Source::Mag.index()].fused > 300, "{k}");
    }
}

/// A fix without a date (week or time of week not set) cannot date the field: the filter waits for
/// one that can, and counts the refusal.
#[test]
fn a_fix_without_a_date_leaves_the_heading_unknown() {
    let g = Parameters::paper_airframe().g;
    let mut filter = Filter::new(EkfConfig::paper_defaults(ProcessModel::Kinematic));
    let imu = ImuSample {
        f_b_mps2: Vector3::new(0.0, 0.0, -g),
        omega_b_radps: Vector3::zeros(),
    };
    let mag = Aid::Mag(Vector3::new(2e-5, 0.0, 4e-5));
    for k in 0..300 {
        let t = k as f64 * DT;
        let mut aids = vec![TimedAid { t_s: t, aid: mag }];
        if k % 19 == 0 {
            aids.push(TimedAid {
                t_s: t,
                aid: Aid::Gps {
                    ecef_m: origin_ecef(),
                    ecef_vel_mps: Vector3::zeros(),
                    p_acc_m: 2.0,
                    s_acc_mps: 0.2,
                    fix_ok: true,
                    time: None,
                },
            });
        }
        filter.step(t, Controls::default(), true, Some(imu), &aids);
    }
    assert!(!filter.heading_known() && !filter.healthy());
    let status = filter.heading_status();
    // 16 fixes, of which the 2 during the initialisation (38 samples) were not looked at.
    assert_eq!(status.wmm_errors, 14, "{status:?}");
    assert_eq!(
        status.last_wmm_error,
        Some(crate::site::SiteError::InvalidTime)
    );
}

/// A flight for the stuck-barometer tests, in the filter's own frame (the take-off point at 0, the
/// first fix's position): 5 s on the gear, a climb at 0.5 m/s to 5 m, hover; from `climb_s` on a
/// second climb at 0.5 m/s for 10 s (1 s ramps at 0.5 m/s²), then hover. The kinematic filter with
/// a perfect IMU; a barometer every 4th step (18.75 Hz) with `baro_noise_m` of white noise,
/// quantised to [`crate::baro_watch::BARO_QUANTUM_M`], its read-out frozen from `freeze_s` on; GPS
/// at 3.75 Hz (every 20th step), 150 ms late, with 0.5 m of white noise per axis (pAcc 2.5 m), the
/// first fix `first_fix_up_m` too high. Returns the filter, the read-outs given and the true
/// heights (up) per step.
struct BaroFlight {
    filter: Filter,
    baro_given: u64,
    /// (t, true height up, estimated height up, reported σ_d) per step.
    track: Vec<(f64, f64, f64, f64)>,
}

fn baro_flight(
    duration_s: f64,
    freeze_s: f64,
    climb_s: f64,
    baro_noise_m: f64,
    first_fix_up_m: f64,
    seed: u64,
) -> BaroFlight {
    let cfg = EkfConfig {
        init_samples: 1,
        ..EkfConfig::paper_defaults(ProcessModel::Kinematic)
    };
    let mut filter = Filter::new(cfg);
    let frame = LocalNed::new(origin_ecef());
    let g = Parameters::paper_airframe().g;
    let q = crate::baro_watch::BARO_QUANTUM_M;
    // Vertical acceleration (down) of the profile at t.
    let accel_d = |t: f64| -> f64 {
        let ramp = |start: f64| {
            if (start..start + 1.0).contains(&t) {
                -0.5
            } else if (start + 10.0..start + 11.0).contains(&t) {
                0.5
            } else {
                0.0
            }
        };
        ramp(5.0) + ramp(climb_s)
    };
    let mut noise = Gauss(seed);
    let (mut z, mut vz) = (0.0, 0.0); // true down position and velocity
    let mut frozen: Option<f64> = None;
    let mut gps_fixes = 0;
    let mut out = BaroFlight {
        filter: Filter::new(EkfConfig::paper_defaults(ProcessModel::Kinematic)),
        baro_given: 0,
        track: Vec::new(),
    };
    let mut history: Vec<(f64, f64, f64)> = Vec::new(); // (t, z, vz) per step, for late aids
    for k in 0..(duration_s / DT) as usize {
        let t = k as f64 * DT;
        let a = accel_d(t);
        history.push((t, z, vz));
        let at = |t_m: f64| {
            history
                .iter()
                .rev()
                .find(|h| h.0 <= t_m)
                .copied()
                .unwrap_or((0.0, 0.0, 0.0))
        };
        let mut aids = Vec::new();
        if k % 4 == 0 && t > 0.1 {
            let t_m = t - 0.05;
            let (_, z_m, _) = at(t_m);
            let healthy = (((-z_m) + baro_noise_m * noise.normal()) / q).round() * q + 100.0;
            let alt = if t_m >= freeze_s {
                *frozen.get_or_insert(healthy)
            } else {
                healthy
            };
            out.baro_given += 1;
            aids.push(TimedAid {
                t_s: t_m,
                aid: Aid::Baro(alt),
            });
        }
        if k % 20 == 0 && t > 0.2 {
            let t_m = t - 0.15;
            let (_, z_m, vz_m) = at(t_m);
            let bias = if gps_fixes == 0 { -first_fix_up_m } else { 0.0 };
            gps_fixes += 1;
            let pos = Vector3::new(
                0.5 * noise.normal(),
                0.5 * noise.normal(),
                z_m + bias + 0.5 * noise.normal(),
            );
            aids.push(TimedAid {
                t_s: t_m,
                aid: Aid::Gps {
                    ecef_m: frame.to_ecef(pos),
                    ecef_vel_mps: frame.velocity_to_ecef(Vector3::new(0.0, 0.0, vz_m)),
                    p_acc_m: 2.5,
                    s_acc_mps: 0.2,
                    fix_ok: true,
                    time: None,
                },
            });
        }
        let imu = ImuSample {
            f_b_mps2: Vector3::new(0.0, 0.0, a - g),
            omega_b_radps: Vector3::zeros(),
        };
        filter.step(t, Controls::default(), t < 5.0, Some(imu), &aids);
        z += vz * DT + 0.5 * a * DT * DT;
        vz += a * DT;
        out.track.push((
            t,
            -history[k].1,
            -filter.state().position().z,
            filter.ned_sigmas().position_m[2],
        ));
    }
    out.filter = filter;
    out
}

/// The barometer's read-outs the filter accounted for: fused, gated, invalid, too old, excluded.
fn baro_accounted(f: &Filter) -> u64 {
    let b = f.stats()[Source::Baro.index()];
    b.fused + b.gated + b.invalid + b.too_old + f.baro_stuck_stats().excluded
}

#[test]
fn a_barometer_frozen_before_a_climb_is_declared_and_its_read_outs_taken_back() {
    // Frozen at 42 s as the climb begins (frozen 2 s before it, the 5 s rule would come first).
    let f = baro_flight(120.0, 42.0, 42.0, 0.3, 0.0, 3);
    let st = *f.filter.baro_stuck_stats();
    println!("{st:?}");
    assert_eq!(st.episodes, 1, "{st:?}");
    assert!(f.filter.baro_stuck());
    let declared = st.last_declared_s.expect("declared");
    // The run began at the last read-out before the freeze, or earlier if it already repeated.
    let start = st.last_run_start_s.expect("run");
    assert!((40.0..42.0).contains(&start), "{st:?}");
    // Two steps (1.68 m) of true climb take 3.86 s (0.25 m over the 1 s ramp, then 0.5 m/s); the
    // estimate's climb lags it, the frozen read-outs holding it (fully weighted for the first
    // 18, 18/k after): measured 4.51 s (4.19 s with the velocity's process noise at 0.5 m/s/√s
    // instead of 0.1, which let the estimate climb sooner; 4.78 s when every repeat had its full
    // weight).
    println!("declared {:.2} s after the climb began", declared - 42.0);
    assert!((45.86..46.7).contains(&declared), "{st:?}");
    // Every read-out of the run is accounted for once: in the history (taken back) or older
    // (kept, counted beyond the history), the rest excluded on arrival.
    let after = (f.baro_given as f64 - 1.0 - (declared / (4.0 * DT)).floor()) as u64;
    assert!(
        st.taken_back >= 8 && st.taken_back <= 12,
        "0.6 s of history: {st:?}"
    );
    assert!(
        st.excluded >= st.taken_back + after - 1,
        "{st:?} after {after}"
    );
    assert_eq!(baro_accounted(&f.filter), f.baro_given);
    // The height rests on the GPS from then on, within its noise, and the reported σ covers it.
    let tail: Vec<_> = f.track.iter().filter(|r| r.0 > 80.0).collect();
    let worst = tail.iter().map(|r| (r.1 - r.2).abs()).fold(0.0, f64::max);
    let covered = tail
        .iter()
        .filter(|r| (r.1 - r.2).abs() <= 2.0 * r.3)
        .count();
    println!(
        "after 80 s: worst height error {worst:.2} m, 2σ coverage {:.1} %",
        100.0 * covered as f64 / tail.len() as f64
    );
    assert!(worst < 1.0, "{worst}");
    assert_eq!(covered, tail.len());
}

#[test]
fn a_calm_barometer_repeating_in_a_hover_shorter_than_5_s_is_never_declared_stuck() {
    // Noise-free: the read-out changes once per 0.84 m step in the climb (5-15 s, 31 read-outs
    // per step at 0.5 m/s) and repeats in the 4 s hover that follows. (Over 5 s of repeats in
    // flight the 5 s rule declares it, motion or none: `baro_watch::BARO_STUCK_READOUTS`.)
    for seed in 1..=4 {
        let f = baro_flight(19.0, f64::INFINITY, 19.0, 0.0, 0.0, seed);
        assert_eq!(
            f.filter.baro_stuck_stats(),
            &BaroStuckStats::default(),
            "seed {seed}"
        );
        assert_eq!(baro_accounted(&f.filter), f.baro_given);
    }
}

#[test]
fn a_first_fix_7_m_off_does_not_offset_the_height_after_a_barometer_loss() {
    // The first fix 7 m too high, the later ones unbiased; the barometer frozen from 40 s, the
    // climb from 42 s. The GPS vertical zero is learnt against the barometer over 40 s.
    let f = baro_flight(160.0, 40.0, 42.0, 0.3, 7.0, 5);
    let (offset, n) = f.filter.gps_down_offset();
    println!("learnt GPS down offset {offset:.2} m from {n} fixes");
    assert!((offset - 7.0).abs() < 0.3, "{offset}");
    let tail: Vec<_> = f.track.iter().filter(|r| r.0 > 100.0).collect();
    let mean = tail.iter().map(|r| r.2 - r.1).sum::<f64>() / tail.len() as f64;
    let worst = tail.iter().map(|r| (r.1 - r.2).abs()).fold(0.0, f64::max);
    println!("height error after 100 s: mean {mean:.2} m, worst {worst:.2} m");
    // Within the GPS's noise (0.5 m white per fix), not 7 m off.
    assert!(mean.abs() < 0.5 && worst < 1.0, "{mean} {worst}");
}

#[test]
fn an_outside_detector_takes_the_barometer_back_from_a_time() {
    let mut f = baro_flight(30.0, f64::INFINITY, 100.0, 0.3, 0.0, 2);
    let t = f.filter.time_s().expect("time");
    let before = baro_accounted(&f.filter);
    let taken = f.filter.reject_baro_since(t - 0.3);
    // 0.3 s at 18.75 Hz: 5 or 6 read-outs.
    assert!((5..=6).contains(&taken), "{taken}");
    assert!(f.filter.baro_stuck());
    assert_eq!(baro_accounted(&f.filter), before);
    assert_eq!(f.filter.baro_stuck_stats().episodes, 1);
}

#[test]
fn after_an_episode_a_different_read_out_is_fused_again() {
    let mut f = baro_flight(30.0, f64::INFINITY, 100.0, 0.3, 0.0, 4);
    let t = f.filter.time_s().expect("time");
    f.filter.reject_baro_since(t - 0.3);
    assert!(f.filter.baro_stuck());
    let fused = |f: &Filter| f.stats()[Source::Baro.index()].fused;
    let before = fused(&f.filter);
    let last = f.filter.baro_run.value;
    let imu = ImuSample {
        f_b_mps2: Vector3::new(0.0, 0.0, -Parameters::paper_airframe().g),
        omega_b_radps: Vector3::zeros(),
    };
    // The same value again: still stuck, not fused.
    let same = [TimedAid {
        t_s: t + DT - 0.01,
        aid: Aid::Baro(last),
    }];
    f.filter
        .step(t + DT, Controls::default(), false, Some(imu), &same);
    assert!(f.filter.baro_stuck());
    assert_eq!(fused(&f.filter), before);
    // A different one ends the episode and is fused.
    let other = [TimedAid {
        t_s: t + 2.0 * DT - 0.01,
        aid: Aid::Baro(last + crate::baro_watch::BARO_QUANTUM_M),
    }];
    f.filter
        .step(t + 2.0 * DT, Controls::default(), false, Some(imu), &other);
    assert!(!f.filter.baro_stuck());
    assert_eq!(fused(&f.filter), before + 1);
}

/// A helicopter holding still in the air for the recovery tests: the kinematic filter (its IMU
/// input is then exactly a hover: gravity, no rotation), a configured field, the magnetometer in
/// every frame, the barometer in every fourth, a fix at 4 Hz 0.2 s late.
struct StillInTheAir {
    filter: Filter,
    t: f64,
    k: u64,
    field: Vector3<f64>,
    frame: LocalNed,
}

impl StillInTheAir {
    const FIELD: [f64; 3] = [2.1e-5, -0.4e-5, 4.2e-5];

    fn new(cfg: EkfConfig) -> Self {
        let field = Vector3::from(Self::FIELD);
        Self {
            filter: Filter::new(EkfConfig {
                mag_reference: MagReference::Fixed(field),
                ..cfg
            }),
            t: 0.0,
            k: 0,
            field,
            frame: LocalNed::new(origin_ecef()),
        }
    }

    /// One frame with the helicopter at `pos_ned` (the take-off frame) facing `yaw_rad`; the aids
    /// only when `aided`.
    fn frame(&mut self, pos_ned: Vector3<f64>, yaw_rad: f64) {
        let g = Parameters::paper_airframe().g;
        let q = UnitQuaternion::from_euler_angles(0.01, -0.02, yaw_rad);
        // A gyro's noise, mean zero (a gyro that repeats itself exactly is declared stuck).
        let w = if self.k.is_multiple_of(2) {
            1e-5
        } else {
            -1e-5
        };
        let imu = ImuSample {
            f_b_mps2: q.inverse() * Vector3::new(0.0, 0.0, -g),
            omega_b_radps: Vector3::repeat(w),
        };
        let t = self.t;
        let mut aids = vec![TimedAid {
            t_s: t - 0.002,
            aid: Aid::Mag(q.inverse() * self.field),
        }];
        if self.k.is_multiple_of(4) {
            aids.push(TimedAid {
                t_s: t - 0.01,
                aid: Aid::Baro(100.0 - pos_ned.z),
            });
        }
        if self.k.is_multiple_of(19) {
            aids.push(TimedAid {
                t_s: t - 0.2,
                aid: Aid::Gps {
                    ecef_m: self.frame.to_ecef(pos_ned),
                    ecef_vel_mps: Vector3::zeros(),
                    p_acc_m: 2.0,
                    s_acc_mps: 0.2,
                    fix_ok: true,
                    time: None,
                },
            });
        }
        self.filter
            .step(t, Controls::default(), false, Some(imu), &aids);
        self.t += DT;
        self.k += 1;
    }

    /// The estimate's position in the take-off frame, and its heading error, rad.
    fn errors(&self, pos_ned: Vector3<f64>, yaw_rad: f64) -> (f64, f64) {
        let f = &self.filter;
        let ecef = f.gps_frame().expect("a fix").to_ecef(f.state().position());
        // Vertically the frame's zero is the barometer's reference (the start's height).
        let mut p = self.frame.position(ecef);
        p.z = f.state().position().z;
        let (_, _, yaw) = f.state().quaternion().euler_angles();
        (
            (p - pos_ned).norm(),
            crate::heading::wrap(yaw - yaw_rad).abs(),
        )
    }
}

/// Issue 12, finding 2: frames missing for 5 s (a link outage) while the helicopter moved 50 m and
/// turned 50°. Before, the filter predicted across the gap in one step and carried on from there:
/// the fixes 50 m away and the magnetometer 50° off were gated, and it said it was healthy. Now
/// the estimate is stale (unhealthy) from the first frame after the gap, and the first fix once
/// 0.4 s of magnetometer samples are in the history re-initialises it: position from the fix,
/// height from the barometer, tilt from the accelerometer, heading from the magnetometer.
#[test]
fn after_a_frame_gap_longer_than_the_history_the_filter_re_initialises_from_the_aids() {
    let mut air = StillInTheAir::new(EkfConfig::paper_defaults(ProcessModel::Kinematic));
    let (before, yaw_before) = (Vector3::new(0.0, 0.0, 0.0), 0.3);
    for _ in 0..(10.0 / DT) as usize {
        air.frame(before, yaw_before);
    }
    assert!(air.filter.healthy());
    let (e_pos, e_yaw) = air.errors(before, yaw_before);
    assert!(e_pos < 0.5 && e_yaw < 0.02, "{e_pos} m, {e_yaw} rad");
    assert_eq!(air.filter.reinit_stats(), &ReinitStats::default());
    // 5 s without a frame; meanwhile the helicopter flew 50 m and turned 50°, and climbed 4 m.
    air.t += 5.0;
    let (after, yaw_after) = (Vector3::new(40.0, -30.0, -4.0), 0.3 + 50f64.to_radians());
    air.frame(after, yaw_after);
    assert_eq!(air.filter.reinit_pending(), Some(ReinitReason::FrameGap));
    assert!(!air.filter.healthy(), "stale after the gap");
    assert_eq!(air.filter.reinit_stats().frame_gaps, 1);
    let back = (0..(2.0 / DT) as usize).find(|_| {
        air.frame(after, yaw_after);
        air.filter.healthy()
    });
    let back_s = back.expect("healthy again within 2 s") as f64 * DT;
    let st = *air.filter.reinit_stats();
    assert_eq!((st.after_gap, st.after_unhealthy), (1, 0), "{st:?}");
    assert!(back_s < 1.0, "{back_s} s");
    let (e_pos, e_yaw) = air.errors(after, yaw_after);
    assert!(
        e_pos < 3.0 && e_yaw < 3f64.to_radians(),
        "{e_pos} m, {e_yaw} rad"
    );
    // And it stays healthy and converges.
    for _ in 0..(5.0 / DT) as usize {
        air.frame(after, yaw_after);
        assert!(air.filter.healthy());
    }
    let (e_pos, e_yaw) = air.errors(after, yaw_after);
    assert!(e_pos < 1.0 && e_yaw < 0.02, "{e_pos} m, {e_yaw} rad");
    assert_eq!(air.filter.reinit_stats().total(), 1);
}

/// `healthy` must not lie (issue 12): an estimate that has wandered 300 m off while believing
/// itself within a metre gates every fix. Before, it stayed healthy for as long as its
/// covariance looked small. Now it is unhealthy once the fixes have all been refused for
/// `max_aid_silence_s` (1.5 s), and re-initialised from a fix once it has been unhealthy for
/// `reinit_after_unhealthy_s` (3 s) with the fixes still arriving.
#[test]
fn an_estimate_whose_fixes_are_all_gated_is_unhealthy_then_re_initialised() {
    let cfg = EkfConfig::paper_defaults(ProcessModel::Kinematic);
    let (silence_s, reinit_s) = (cfg.max_aid_silence_s, cfg.reinit_after_unhealthy_s);
    let mut air = StillInTheAir::new(cfg);
    let (here, yaw) = (Vector3::new(0.0, 0.0, 0.0), -2.0);
    for _ in 0..(10.0 / DT) as usize {
        air.frame(here, yaw);
    }
    assert!(air.filter.healthy());
    // Diverged, confidently (the history with it: a replay starts from there).
    let off = Vector3::new(300.0, 0.0, 0.0);
    let f = &mut air.filter;
    f.est.x.set_position(f.est.x.position() + off);
    for k in 0..f.history.len() {
        let node = &mut f.history[k];
        node.x.set_position(node.x.position() + off);
    }
    let t0 = air.t;
    let mut unhealthy_at = None;
    while air.filter.reinit_stats().total() == 0 && air.t < t0 + 10.0 {
        air.frame(here, yaw);
        if !air.filter.healthy() && unhealthy_at.is_none() {
            unhealthy_at = Some(air.t - t0);
            assert_eq!(
                air.filter.aid_complaint(),
                Some(AidComplaint::Refused(Source::GpsPos))
            );
        }
    }
    let unhealthy_at = unhealthy_at.expect("unhealthy");
    // The first fix was filed 0–0.25 s after the jump, 0.2 s old; the silence counts in the
    // fixes' own times.
    assert!(
        (silence_s..silence_s + 0.7).contains(&unhealthy_at),
        "{unhealthy_at} s"
    );
    let st = *air.filter.reinit_stats();
    assert_eq!((st.after_gap, st.after_unhealthy), (0, 1), "{st:?}");
    let reinit_at = st.last.expect("re-initialised").0 - t0;
    assert!(
        (unhealthy_at + reinit_s..unhealthy_at + reinit_s + 0.3).contains(&reinit_at),
        "unhealthy at {unhealthy_at} s, re-initialised at {reinit_at} s"
    );
    assert!(air.filter.healthy());
    let (e_pos, e_yaw) = air.errors(here, yaw);
    assert!(
        e_pos < 3.0 && e_yaw < 3f64.to_radians(),
        "{e_pos} m, {e_yaw} rad"
    );
}

/// A covariance that stands still is not a running filter: every variance pinned at a bound that
/// is both its floor and its ceiling (as 1e200 of process noise, clamped at the ceiling, would)
/// leaves the diagonal identical step after step; after `max_aid_silence_s` of it the filter says
/// it is not fit.
#[test]
fn a_covariance_that_stands_still_is_unhealthy() {
    let cfg = EkfConfig::paper_defaults(ProcessModel::Helicopter);
    let pinned = EkfConfig {
        p_min_sigma: cfg.p0_sigma,
        p_max_sigma: cfg.p0_sigma,
        ..cfg.clone()
    };
    let field = Vector3::from(StillInTheAir::FIELD);
    let mut filter = Filter::new(EkfConfig {
        mag_reference: MagReference::Fixed(field),
        ..pinned
    });
    let mut moving = Filter::new(EkfConfig {
        mag_reference: MagReference::Fixed(field),
        ..cfg
    });
    let mut healthy = Vec::new();
    for k in 0..(5.0 / DT) as usize {
        let t = k as f64 * DT;
        let mag = TimedAid {
            t_s: t - 0.002,
            aid: Aid::Mag(field),
        };
        for f in [&mut filter, &mut moving] {
            f.step(t, Controls::default(), true, Some(resting_imu()), &[mag]);
        }
        if moving.initialized() {
            healthy.push((filter.covariance_moves(), moving.covariance_moves()));
        }
    }
    assert!(healthy.iter().all(|(_, m)| *m), "the ordinary one moves");
    let still_from = healthy.iter().position(|(p, _)| !p).expect("stands still");
    assert!(!filter.healthy());
    assert!(healthy[still_from..].iter().all(|(p, _)| !p));
}

/// Twin filters on the same inputs, `prepare` applied to both after 1 s on the gear (read-outs
/// ±5 cm, never a run of identical ones: the zero is their mean, 0 exactly): then, lifted off (the
/// zero stays), the second gets a barometer read-out at its step's own time k σ above the estimate
/// that the first, without it, shows (σ² = P_zz + R). Returns the second filter's barometer test
/// ratio, whether the read-out was refused, and whether the states then differ.
fn baro_k_sigma_off(cfg: &EkfConfig, k: f64, prepare: impl Fn(&mut Filter)) -> (f64, bool, bool) {
    let g = Parameters::paper_airframe().g;
    let imu = ImuSample {
        f_b_mps2: Vector3::new(0.0, 0.0, -g),
        omega_b_radps: Vector3::zeros(),
    };
    let (mut a, mut b) = (Filter::new(cfg.clone()), Filter::new(cfg.clone()));
    assert_eq!(a.test_ratios().get(RatioAid::Baro), None);
    for n in 0..76 {
        let t = n as f64 * DT;
        let alt = if n % 2 == 0 { 0.05 } else { -0.05 };
        let aids = [TimedAid {
            t_s: t,
            aid: Aid::Baro(alt),
        }];
        for f in [&mut a, &mut b] {
            f.step(t, Controls::default(), true, Some(imu), &aids);
        }
    }
    assert!(a.test_ratios().get(RatioAid::Baro).is_some_and(|r| r < 1.0));
    prepare(&mut a);
    prepare(&mut b);
    let t = 76.0 * DT;
    a.step(t, Controls::default(), false, Some(imu), &[]);
    let sigma_m = (a.covariance()[(s::Z, s::Z)] + cfg.baro_sigma_m.powi(2)).sqrt();
    let alt = -a.state().0[s::Z] + k * sigma_m;
    let before = b.stats()[Source::Baro.index()];
    let aids = [TimedAid {
        t_s: t,
        aid: Aid::Baro(alt),
    }];
    b.step(t, Controls::default(), false, Some(imu), &aids);
    let after = b.stats()[Source::Baro.index()];
    let refused = after.gated == before.gated + 1;
    assert!(refused || after.fused == before.fused + 1, "tested");
    // An output only: the twin without the read-out keeps its last one's.
    assert!(a.test_ratios().get(RatioAid::Baro).is_some_and(|r| r < 1.0));
    let ratio = b.test_ratios().get(RatioAid::Baro).expect("tested");
    (ratio, refused, a.state() != b.state())
}

/// The filter's test ratio is EKF2's ν² / (G · S) (`crate::ratios`): a barometer read-out k σ of
/// its innovation from the estimate gives k²/G, fused below the gate and refused (ratio > 1,
/// nothing changed) beyond it.
#[test]
fn a_barometer_read_out_k_sigma_off_has_the_test_ratio_k_squared_over_the_gate() {
    let cfg = EkfConfig {
        init_samples: 1,
        ..EkfConfig::paper_defaults(ProcessModel::Kinematic)
    };
    let gate = chi2_quantile(1, cfg.gate_probability[Source::Baro.index()]);
    for k in [0.5, 2.0, 3.5, 4.0, 6.0] {
        let (ratio, refused, moved) = baro_k_sigma_off(&cfg, k, |_| {});
        let expected = k * k / gate;
        assert!(
            (ratio - expected).abs() < 1e-9 * expected,
            "k = {k}: {ratio} against {expected}"
        );
        assert_eq!(refused, expected > 1.0, "k = {k}");
        assert_eq!(
            moved, !refused,
            "k = {k}: a refused read-out changes nothing"
        );
    }
}

/// A live retune: the next sample meets the new gate (a 3.5σ read-out, fused at 0.9999, refused at
/// 0.999, its ratio 3.5²/G of the new gate), and a retune with one bad value changes nothing, the
/// gates included.
#[test]
fn a_retune_takes_the_gates_and_notches_whole_or_nothing() {
    let cfg = EkfConfig {
        init_samples: 1,
        ..EkfConfig::paper_defaults(ProcessModel::Kinematic)
    };
    let mut gates = cfg.gate_probability;
    gates[Source::Baro.index()] = 0.999;
    let moved = [NotchConfig {
        centre_hz: 30.0,
        bandwidth_hz: 6.0,
    }];
    let k2 = 3.5 * 3.5;
    let (ratio, refused, _) = baro_k_sigma_off(&cfg, 3.5, |f| {
        assert_eq!(f.retune(&gates, &moved), Ok(()));
        assert_eq!(f.tuning(), (&gates, &moved[..]));
    });
    assert!(refused, "{ratio}");
    assert!((ratio - k2 / chi2_quantile(1, 0.999)).abs() < 1e-9);
    let bad_notch = [NotchConfig {
        centre_hz: 30.0,
        bandwidth_hz: 40.0,
    }];
    let two = [moved[0], moved[0]];
    let mut bad_gate = gates;
    bad_gate[Source::Mag.index()] = 1.0;
    let (ratio, refused, _) = baro_k_sigma_off(&cfg, 3.5, |f| {
        let before = (*f.tuning().0, f.tuning().1.to_vec());
        let nyquist_hz = 37.5;
        assert_eq!(
            f.retune(&gates, &bad_notch),
            Err(TuneError::NotchBandwidth {
                index: 0,
                bandwidth_hz: 40.0,
                nyquist_hz
            })
        );
        assert!(matches!(
            f.retune(&gates, &two),
            Err(TuneError::NotchCount {
                running: 1,
                given: 2
            })
        ));
        assert!(matches!(
            f.retune(&bad_gate, &moved),
            Err(TuneError::Gate {
                source: Source::Mag,
                ..
            })
        ));
        assert_eq!((*f.tuning().0, f.tuning().1.to_vec()), before);
    });
    assert!(!refused, "the gate stayed at 0.9999");
    assert!((ratio - k2 / chi2_quantile(1, 0.9999)).abs() < 1e-9);
}
