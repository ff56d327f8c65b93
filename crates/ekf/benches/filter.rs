//! Cost of the filter's 75 Hz step: prediction, IMU update and a fresh magnetometer sample (every
//! frame), plus a frame that also carries a 200 ms-old GPS solution (rewind and replay of 15 steps);
//! and its pieces: the prediction alone (an interval's first sub-step, with A, and a second one
//! with A held), each aid's update alone (Jacobian, fusion, quaternion
//! projection and variance bounds, as the filter runs them), and the decoding of one 116-byte frame.

mod common;

use common::{imu, update, warmed, MAG_NED};

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use heli_ekf::aids;
use heli_ekf::filter::{Aid, EkfConfig, TimedAid};
use heli_ekf::geodesy::{geodetic_to_ecef, Geodetic};
use heli_ekf::process::{self, advance, Inputs, Linearisation, ProcessModel};
use heli_ekf::update::{Cov, Vector};
use heli_model::state::State23;
use heli_model::Controls;
use heli_protocol::SensorFrame;
use nalgebra::{SVector, Vector3};

fn bench_pieces(c: &mut Criterion) {
    let cfg = EkfConfig::paper_defaults(ProcessModel::Helicopter);
    let (f, _) = warmed(ProcessModel::Helicopter);
    let (x0, p0) = (*f.state(), *f.covariance());
    let sq = |v: &Vector| v.map(|s| s * s);
    let bounds = (sq(&cfg.p_min_sigma), sq(&cfg.p_max_sigma));
    let q_density = sq(&cfg.q_sigma);
    let controls = Controls::default();
    let imu = imu();

    for (name, model) in [
        ("helicopter", ProcessModel::Helicopter),
        ("kinematic", ProcessModel::Kinematic),
    ] {
        let inputs = Inputs {
            controls,
            on_ground: false,
            imu: Some(imu),
            params: &cfg.params,
        };
        // As the filter runs it: the interval's first sub-step linearises (F and A), a second one
        // (after an aid) evaluates F alone and holds A.
        c.bench_function(&format!("piece: prediction {name}"), |b| {
            let mut lin = Linearisation::empty();
            b.iter(|| {
                let (mut x, mut p) = (x0, p0);
                let f = lin.refresh(model, &x, &inputs, &cfg.imu_input_noise);
                advance(&mut x, &mut p, &f, &lin, &q_density, black_box(1.0 / 75.0));
                black_box((x, p))
            })
        });
        c.bench_function(
            &format!("piece: prediction sub-step, A held, {name}"),
            |b| {
                let mut lin = Linearisation::empty();
                lin.refresh(model, &x0, &inputs, &cfg.imu_input_noise);
                b.iter(|| {
                    let (mut x, mut p) = (x0, p0);
                    let f = process::derivative(model, &x, &inputs);
                    advance(&mut x, &mut p, &f, &lin, &q_density, black_box(0.004));
                    black_box((x, p))
                })
            },
        );
    }

    // Each aid's measurement equals its prediction plus a small offset, so every update is fused.
    let bench_update = |c: &mut Criterion, name: &str, run: &dyn Fn(&mut State23, &mut Cov)| {
        c.bench_function(&format!("piece: update {name}"), |b| {
            b.iter(|| {
                let (mut x, mut p) = (x0, p0);
                run(&mut x, &mut p);
                black_box((x, p))
            })
        });
    };
    let tweak = SVector::<f64, 3>::new(0.01, -0.02, 0.015);
    bench_update(c, "accel", &|x, p| {
        let hc = aids::accel(x, &controls, &cfg.params, false);
        let meas = hc.0 + tweak;
        update(x, p, hc, meas, cfg.accel_sigma_mps2, &bounds);
    });
    bench_update(c, "gyro", &|x, p| {
        let hc = aids::gyro(x);
        let meas = hc.0 + tweak * 0.01;
        update(x, p, hc, meas, cfg.gyro_sigma_radps, &bounds);
    });
    bench_update(c, "mag", &|x, p| {
        let hc = aids::mag(x, &MAG_NED);
        let meas = hc.0 + tweak * 1e-7;
        update(x, p, hc, meas, cfg.mag_sigma_t, &bounds);
    });
    bench_update(c, "baro", &|x, p| {
        let hc = aids::baro(x);
        let meas = hc.0 + SVector::<f64, 1>::new(0.1);
        update(x, p, hc, meas, cfg.baro_sigma_m, &bounds);
    });
    bench_update(c, "GPS position", &|x, p| {
        let hc = aids::gps_pos(x);
        let meas = hc.0 + tweak * 10.0;
        update(x, p, hc, meas, cfg.gps_pos_sigma_min_m, &bounds);
    });
    bench_update(c, "GPS velocity", &|x, p| {
        let hc = aids::gps_vel(x);
        let meas = hc.0 + tweak;
        update(x, p, hc, meas, cfg.gps_vel_sigma_min_mps, &bounds);
    });

    let frame = SensorFrame {
        seq: 17,
        ..SensorFrame::default()
    }
    .encode();
    assert!(SensorFrame::decode(&frame).is_ok());
    c.bench_function("piece: decode 116-byte sensor frame", |b| {
        b.iter(|| SensorFrame::decode(black_box(&frame[..])))
    });
}

fn bench_step(c: &mut Criterion) {
    let imu = imu();
    let ecef = geodetic_to_ecef(Geodetic {
        lat_rad: 0.85,
        lon_rad: 0.04,
        h_m: 100.0,
    });
    for (name, model) in [
        ("helicopter", ProcessModel::Helicopter),
        ("kinematic", ProcessModel::Kinematic),
    ] {
        c.bench_function(&format!("step {name}: imu + mag"), |b| {
            let (mut f, mut t) = warmed(model);
            b.iter(|| {
                let mag = [TimedAid {
                    t_s: t - 0.004,
                    aid: Aid::Mag(MAG_NED),
                }];
                f.step(t, Controls::default(), false, Some(imu), &mag);
                t += 1.0 / 75.0;
            })
        });
        c.bench_function(&format!("step {name}: imu + mag + GPS 200 ms late"), |b| {
            let (mut f, mut t) = warmed(model);
            b.iter(|| {
                let aids = [
                    TimedAid {
                        t_s: t - 0.004,
                        aid: Aid::Mag(MAG_NED),
                    },
                    TimedAid {
                        t_s: t - 0.2,
                        aid: Aid::Gps {
                            ecef_m: ecef,
                            ecef_vel_mps: Vector3::zeros(),
                            p_acc_m: 2.0,
                            s_acc_mps: 0.2,
                            fix_ok: true,
                            // 2026-12-18 12:00 (GPS): the magnetic model's date.
                            time: Some(heli_ekf::site::GpsTime {
                                week: 2449,
                                tow_s: 475_200.0,
                            }),
                        },
                    },
                ];
                f.step(t, Controls::default(), false, Some(imu), &aids);
                t += 1.0 / 75.0;
            })
        });
    }
}

criterion_group!(benches, bench_step, bench_pieces);
criterion_main!(benches);
