//! EKF2 on synthetic frames: the conversions (units, frames, signs, times) are right if EKF2 finds
//! the attitude, position and velocity the frames were made from.

use super::*;
use heli_ekf::filter::TimedAid;
use heli_ekf::process::ImuSample as OurImu;
use heli_protocol::Mode;
use nav_daemon::measure::FrameAids;

const RATE_HZ: f64 = 75.0;
const SITE: Geodetic = Geodetic {
    lat_rad: 0.8527,
    lon_rad: 0.0349,
    h_m: 150.0,
};
const FIELD_NED_T: Vector3<f64> = Vector3::new(21e-6, 0.0, 42e-6);

/// Frames of a helicopter flying level at `yaw_deg` with NED velocity `vel_ned`, from the site: IMU
/// at 75 Hz, magnetometer every frame (4 ms old), barometer every 4th frame, GPS every 19th (100 ms
/// old), as the MCU delivers them.
fn frames(seconds: f64, yaw_deg: f64, vel_ned: Vector3<f64>) -> Vec<FrameInput> {
    let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians());
    let frame = LocalNed::new(geodetic_to_ecef(SITE));
    let rotation = ecef_to_ned_rotation(SITE.lat_rad, SITE.lon_rad);
    let n = (seconds * RATE_HZ) as usize;
    (0..n)
        .map(|k| {
            let t_s = k as f64 / RATE_HZ;
            let mut aids = FrameAids::new();
            let mut push = |t_s: f64, aid: Aid| {
                let _ = aids.push(TimedAid { t_s, aid });
            };
            push(t_s - 0.004, Aid::Mag(q.inverse() * FIELD_NED_T));
            if k % 4 == 0 {
                push(t_s - 0.02, Aid::Baro(SITE.h_m - vel_ned.z * t_s));
            }
            if k % 19 == 0 {
                let t_fix = t_s - 0.1;
                push(
                    t_fix,
                    Aid::Gps {
                        ecef_m: frame.to_ecef(vel_ned * t_fix),
                        ecef_vel_mps: rotation.transpose() * vel_ned,
                        p_acc_m: 1.0,
                        s_acc_mps: 0.2,
                        fix_ok: true,
                        // 2026-12-18 12:00 (GPS): the magnetic model's date.
                        time: Some(heli_ekf::site::GpsTime {
                            week: 2449,
                            tow_s: 475_200.0,
                        }),
                    },
                );
            }
            FrameInput {
                seq: k as u8,
                t_s,
                imu: Some(OurImu {
                    f_b_mps2: Vector3::new(0.0, 0.0, -9.80665),
                    omega_b_radps: Vector3::zeros(),
                }),
                imu_t_s: t_s,
                aids,
                on_ground: false,
                pilot_pwm_us: [0; 6],
                mode: Mode::Autonomous,
                imu_gap: false,
            }
        })
        .collect()
}

fn config() -> PeerConfig {
    PeerConfig {
        imu_rate_hz: RATE_HZ,
        notches: vec![NotchConfig {
            centre_hz: 25.0,
            bandwidth_hz: 4.0,
        }],
        mag_declination_deg: 0.0,
        delay_max_ms: 250.0,
        gnss: GnssRequirements::TIM_LS,
    }
}

fn fly(inputs: &[FrameInput]) -> (Px4Peer, PeerEstimate) {
    let mut peer = Px4Peer::new(&config()).expect("peer");
    for input in inputs {
        peer.on_frame(input);
    }
    let e = peer.estimate();
    (peer, e)
}

#[test]
fn a_hovering_helicopter_is_found_where_and_as_it_is() {
    let (peer, e) = fly(&frames(30.0, 30.0, Vector3::zeros()));
    let st = peer.stats();
    assert_eq!(st.imu, 30 * 75);
    assert!(st.updates > 2000, "{st:?}");
    assert!(e.attitude_valid && e.position_valid, "{e:?}");
    let (roll, pitch, yaw) = e.attitude.euler_angles();
    assert!(roll.abs().to_degrees() < 0.5 && pitch.abs().to_degrees() < 0.5);
    assert!(
        (yaw.to_degrees() - 30.0).abs() < 2.0,
        "yaw {}",
        yaw.to_degrees()
    );
    let pos = e.position_in(&LocalNed::new(geodetic_to_ecef(SITE)));
    assert!(pos.norm() < 0.5, "{pos}");
    assert!(e.velocity_ned_mps.norm() < 0.1, "{}", e.velocity_ned_mps);
    assert!(e.rates_radps.norm() < 0.01);
}

#[test]
fn a_gyro_bias_learned_on_the_skids_keeps_the_heading_in_a_steady_hover() {
    let mut inputs = frames(120.0, 30.0, Vector3::zeros());
    for (k, input) in inputs.iter_mut().enumerate() {
        // 15 s on the ground (switches closed), then a hover.
        input.on_ground = k < 15 * 75;
        if let Some(imu) = input.imu.as_mut() {
            imu.omega_b_radps.z += 0.01;
        }
    }
    let (peer, e) = fly(&inputs);
    let yaw = e.attitude.euler_angles().2.to_degrees();
    assert!((yaw - 30.0).abs() < 3.0, "yaw {yaw}");
    let bias_z = f64::from(peer.ekf.gyro_bias()[2]);
    assert!((bias_z - 0.01).abs() < 0.002, "gyro bias z {bias_z}");
    assert!(e.rates_radps.z.abs() < 0.002, "{}", e.rates_radps);
}

#[test]
fn a_steady_climb_north_east_shows_in_the_velocity_and_the_position() {
    let v = Vector3::new(3.0, -2.0, -0.5);
    let (_, e) = fly(&frames(30.0, -60.0, v));
    // What this checks is the conversions: a sign, axis or frame error is metres per second off.
    // EKF2 itself is 0.19 m/s off here (measured): it starts the GPS after its 10 s health time
    // with the helicopter already at 3.6 m/s, and learns accelerometer biases it does not have.
    assert!(
        (e.velocity_ned_mps - v).norm() < 0.3,
        "{} vs {v}",
        e.velocity_ned_mps
    );
    let pos = e.position_in(&LocalNed::new(geodetic_to_ecef(SITE)));
    let truth = v * (30.0 - 1.0 / RATE_HZ);
    // Horizontally about the site; vertically above EKF2's start, which was at the site's height.
    assert!((pos - truth).norm() < 1.0, "{pos} vs {truth}");
}

#[test]
fn aids_before_the_first_imu_sample_are_counted_not_fused() {
    let mut inputs = frames(1.0, 0.0, Vector3::zeros());
    inputs[0].imu = None;
    let mut peer = Px4Peer::new(&config()).expect("peer");
    peer.on_frame(&inputs[0]);
    assert_eq!(peer.stats().before_start, 3, "mag, baro and GPS of frame 0");
    assert_eq!(peer.stats().imu, 0);
}

/// The GNSS position bit of EKF2's control status.
fn fuses_gnss(e: &PeerEstimate) -> bool {
    e.control_status & ekf2::ControlStatus::GNSS_POS.bits() != 0
}

#[test]
fn fixes_of_a_tim_ls_class_receiver_are_fused() {
    // pAcc 5.5 m: inside the real recording's 4.7-6 m, above EKF2's stock 5 m EKF2_REQ_EPH.
    let mut inputs = frames(30.0, 0.0, Vector3::zeros());
    for input in &mut inputs {
        for timed in input.aids.iter_mut() {
            if let Aid::Gps { p_acc_m, .. } = &mut timed.aid {
                *p_acc_m = 5.5;
            }
        }
    }
    let (peer, e) = fly(&inputs);
    assert!(peer.stats().gps > 100);
    assert!(fuses_gnss(&e) && e.position_valid, "{e:?}");
    assert!(peer.ekf.gps_checks_passed());
    // With PX4's stock requirements the same fixes are refused.
    let mut stock = Px4Peer::new(&PeerConfig {
        gnss: GnssRequirements::PX4_DEFAULT,
        ..config()
    })
    .expect("peer");
    for input in &inputs {
        stock.on_frame(input);
    }
    assert!(!fuses_gnss(&stock.estimate()), "{:?}", stock.estimate());
    assert!(!stock.ekf.gps_checks_passed());
}

#[test]
fn a_configuration_out_of_range_is_named() {
    for (field, cfg) in [
        (
            "imu_rate_hz",
            PeerConfig {
                imu_rate_hz: 0.0,
                ..config()
            },
        ),
        (
            "delay_max_ms",
            PeerConfig {
                delay_max_ms: f64::NAN,
                ..config()
            },
        ),
        (
            "mag_declination_deg",
            PeerConfig {
                mag_declination_deg: f64::INFINITY,
                ..config()
            },
        ),
        (
            "gnss.eph_m",
            PeerConfig {
                gnss: GnssRequirements {
                    eph_m: 0.0,
                    ..GnssRequirements::TIM_LS
                },
                ..config()
            },
        ),
    ] {
        match Px4Peer::new(&cfg) {
            Err(PeerError::Config(f)) => assert_eq!(f, field),
            Err(e) => panic!("{field}: {e}"),
            Ok(_) => panic!("{field}: accepted"),
        }
    }
}
