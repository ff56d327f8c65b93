//! The frame stream both peer benches feed: a hovering helicopter as the daemon's measurement
//! layer delivers it (see `peer.rs`), the filters under test, and which frames a bench times.

use heli_ekf::filter::{Aid, EkfConfig, Filter, TimedAid};
use heli_ekf::geodesy::{ecef_to_ned_rotation, geodetic_to_ecef, Geodetic, LocalNed};
use heli_ekf::process::{ImuSample, ProcessModel};
use heli_model::Controls;
use heli_peer_px4::{PeerConfig, Px4Peer};
use heli_protocol::Mode;
use nalgebra::Vector3;
use nav_daemon::measure::{FrameAids, FrameInput};

pub const RATE_HZ: f64 = 75.0;
const FIELD_NED_T: Vector3<f64> = Vector3::new(21e-6, 0.0, 42e-6);

/// Deterministic noise in [−1, 1) from a frame index and a channel.
fn noise(k: u64, channel: u64) -> f64 {
    let mut z = k
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(channel.wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z ^= z >> 31;
    z = z.wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 29;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// Frame `k` of the hover, with the aids the traffic mix gives it (`with_slow_aids`: barometer and
/// GPS at their rates; otherwise IMU and magnetometer only, as in warm-up-free unit benches).
pub fn frame(k: u64, with_slow_aids: bool) -> FrameInput {
    let site = Geodetic {
        lat_rad: 0.8527,
        lon_rad: 0.0349,
        h_m: 150.0,
    };
    let t_s = k as f64 / RATE_HZ;
    let n = |c: u64| noise(k, c);
    let mut aids = FrameAids::new();
    let mut push = |t_s: f64, aid: Aid| {
        let _ = aids.push(TimedAid { t_s, aid });
    };
    push(
        t_s - 0.004,
        Aid::Mag(FIELD_NED_T + Vector3::new(n(6), n(7), n(8)) * 5e-7),
    );
    // 20 Hz and 4 Hz against 75 Hz: a sample is new when its period's index changes.
    let new = |rate_hz: f64| {
        (k as f64 * rate_hz / RATE_HZ).floor() > ((k as f64 - 1.0) * rate_hz / RATE_HZ).floor()
    };
    if with_slow_aids && new(20.0) {
        push(t_s - 0.0175, Aid::Baro(site.h_m + 0.5 * n(9)));
    }
    if with_slow_aids && new(4.0) {
        let frame = LocalNed::new(geodetic_to_ecef(site));
        let rotation = ecef_to_ned_rotation(site.lat_rad, site.lon_rad);
        push(
            t_s - 0.1,
            Aid::Gps {
                ecef_m: frame.to_ecef(Vector3::new(n(10), n(11), n(12)) * 1.5),
                ecef_vel_mps: rotation.transpose() * Vector3::new(n(13), n(14), n(15)) * 0.1,
                p_acc_m: 2.5,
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
        imu: Some(ImuSample {
            f_b_mps2: Vector3::new(0.1 * n(0), 0.1 * n(1), -9.80665 + 0.1 * n(2)),
            omega_b_radps: Vector3::new(n(3), n(4), n(5)) * 0.003,
        }),
        imu_t_s: t_s,
        aids,
        on_ground: false,
        pilot_pwm_us: [0; 6],
        mode: Mode::Autonomous,
        imu_gap: false,
    }
}

/// A filter under test, fed one frame at a time.
pub trait Stepper {
    fn feed(&mut self, input: &FrameInput);
}

impl Stepper for Filter {
    fn feed(&mut self, i: &FrameInput) {
        self.step(i.imu_t_s, Controls::default(), i.on_ground, i.imu, &i.aids);
    }
}

impl Stepper for Px4Peer {
    fn feed(&mut self, i: &FrameInput) {
        self.on_frame(i);
    }
}

pub const WARM_UP_FRAMES: u64 = 30 * 75;

pub fn warmed<S: Stepper>(mut s: S) -> S {
    for k in 0..WARM_UP_FRAMES {
        s.feed(&frame(k, true));
    }
    s
}

/// Our filter with a process model, warmed up.
pub fn ours(model: ProcessModel) -> Filter {
    warmed(Filter::new(EkfConfig::paper_defaults(model)))
}

/// PX4's EKF2 with the settings that match ours, warmed up.
pub fn px4() -> Px4Peer {
    let ekf = EkfConfig::paper_defaults(ProcessModel::Helicopter);
    match Px4Peer::new(&PeerConfig::like(&ekf, 0.0)) {
        Ok(p) => warmed(p),
        Err(e) => panic!("PX4 EKF2: {e}"),
    }
}

/// Which frames a bench times.
#[derive(Clone, Copy, PartialEq)]
pub enum Kind {
    /// IMU and magnetometer only.
    ImuMag,
    /// … and a barometer sample.
    Baro,
    /// … and a GPS solution.
    Gps,
    /// Every frame (the mean step).
    Any,
}

pub fn kind(input: &FrameInput) -> Kind {
    let has = |f: fn(&Aid) -> bool| input.aids.iter().any(|a| f(&a.aid));
    if has(|a| matches!(a, Aid::Gps { .. })) {
        Kind::Gps
    } else if has(|a| matches!(a, Aid::Baro(_))) {
        Kind::Baro
    } else {
        Kind::ImuMag
    }
}
