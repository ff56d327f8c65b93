//! Instruction counts of the filter's step and pieces, for `valgrind --tool=callgrind` (repeatable
//! where wall-clock timings on a shared machine are not). The same cases as `benches/filter.rs`:
//!
//! ```text
//! cargo build --release -p heli-ekf --example callgrind
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/callgrind step-helicopter 0      # set-up only
//! valgrind --tool=callgrind ... step-helicopter 1000           # set-up + 1000 iterations
//! ```
//!
//! The difference of the two totals over 1000 is the count per iteration. `all` prints the case
//! names.

#[path = "../benches/common/mod.rs"]
mod common;

use common::{imu, update, warmed, MAG_NED};

use std::hint::black_box;

use heli_ekf::aids;
use heli_ekf::filter::{Aid, EkfConfig, TimedAid};
use heli_ekf::geodesy::{geodetic_to_ecef, Geodetic};
use heli_ekf::process::{advance, Inputs, Linearisation, ProcessModel};
use heli_ekf::update::Vector;
use heli_model::Controls;
use nalgebra::{SVector, Vector3};

const CASES: [&str; 12] = [
    "step-helicopter",
    "step-helicopter-gps",
    "step-kinematic",
    "step-kinematic-gps",
    "prediction-helicopter",
    "prediction-kinematic",
    "accel",
    "gyro",
    "mag",
    "baro",
    "gps-position",
    "gps-velocity",
];

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let case = args.get(1).map_or("all", String::as_str);
    let n: usize = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(0);
    if !CASES.contains(&case) {
        println!("cases: {}", CASES.join(" "));
        return;
    }
    let model = if case.contains("kinematic") {
        ProcessModel::Kinematic
    } else {
        ProcessModel::Helicopter
    };
    let cfg = EkfConfig::paper_defaults(model);
    let (mut f, mut t) = warmed(model);
    let (x0, p0) = (*f.state(), *f.covariance());
    let sq = |v: &Vector| v.map(|s| s * s);
    let bounds = (sq(&cfg.p_min_sigma), sq(&cfg.p_max_sigma));
    let q_density = sq(&cfg.q_sigma);
    let controls = Controls::default();
    let ecef = geodetic_to_ecef(Geodetic {
        lat_rad: 0.85,
        lon_rad: 0.04,
        h_m: 100.0,
    });
    let tweak = SVector::<f64, 3>::new(0.01, -0.02, 0.015);
    let inputs = Inputs {
        controls,
        on_ground: false,
        imu: Some(imu()),
        params: &cfg.params,
    };
    let mut lin = Linearisation::empty();
    for _ in 0..n {
        let (mut x, mut p) = (x0, p0);
        match case {
            "step-helicopter" | "step-kinematic" => {
                let mag = [TimedAid {
                    t_s: t - 0.004,
                    aid: Aid::Mag(MAG_NED),
                }];
                f.step(t, controls, false, Some(imu()), &mag);
                t += 1.0 / 75.0;
            }
            "step-helicopter-gps" | "step-kinematic-gps" => {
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
                f.step(t, controls, false, Some(imu()), &aids);
                t += 1.0 / 75.0;
            }
            "prediction-helicopter" | "prediction-kinematic" => {
                let f = lin.refresh(model, &x, &inputs, &cfg.imu_input_noise);
                advance(&mut x, &mut p, &f, &lin, &q_density, black_box(1.0 / 75.0));
            }
            "accel" => {
                let hc = aids::accel(&x, &controls, &cfg.params, false);
                let meas = hc.0 + tweak;
                update(&mut x, &mut p, hc, meas, cfg.accel_sigma_mps2, &bounds);
            }
            "gyro" => {
                let hc = aids::gyro(&x);
                let meas = hc.0 + tweak * 0.01;
                update(&mut x, &mut p, hc, meas, cfg.gyro_sigma_radps, &bounds);
            }
            "mag" => {
                let hc = aids::mag(&x, &MAG_NED);
                let meas = hc.0 + tweak * 1e-7;
                update(&mut x, &mut p, hc, meas, cfg.mag_sigma_t, &bounds);
            }
            "baro" => {
                let hc = aids::baro(&x);
                let meas = hc.0 + SVector::<f64, 1>::new(0.1);
                update(&mut x, &mut p, hc, meas, cfg.baro_sigma_m, &bounds);
            }
            "gps-position" => {
                let hc = aids::gps_pos(&x);
                let meas = hc.0 + tweak * 10.0;
                update(&mut x, &mut p, hc, meas, cfg.gps_pos_sigma_min_m, &bounds);
            }
            _ => {
                let hc = aids::gps_vel(&x);
                let meas = hc.0 + tweak;
                update(&mut x, &mut p, hc, meas, cfg.gps_vel_sigma_min_mps, &bounds);
            }
        }
        black_box((&x, &p));
    }
    black_box(f.state());
}
