//! The bundled link sample `tests/data/sample-link.bin`: 2 s of MCU → board traffic from a helicopter
//! standing on its skids near Paris, with three link faults injected so that a decode shows the
//! decoder's resynchronisation.
//!
//! It is generated, not hand-edited: `cargo run -p heli-tests --bin make-link-sample` rewrites it, and
//! a test fails when the committed file differs from what this code produces (so every change to the
//! frame encoding shows up in a diff).

use heli_protocol::MuxId;
use heli_protocol::{
    BaroField, Fresh, GpsField, MagField, Mode, MuxSlot, SensorFrame, Status, MUX_CYCLE,
    SENSOR_FRAME_LEN,
};
use heli_sensors::gx1::Gx1Message0C;

/// Frames generated (75 Hz, 2 s).
pub const SAMPLE_FRAMES: u32 = 150;
/// IMU message period, µs (75 Hz).
pub const IMU_PERIOD_US: u32 = 13_333;
/// Garbage bytes inserted after frame 40.
pub const GARBAGE_AFTER: u32 = 40;
/// Frame whose byte 60 is flipped (rejected for its CRC).
pub const CORRUPTED: u32 = 80;
/// Frame cut to its first 50 bytes (lost; the next frame survives).
pub const TRUNCATED: u32 = 100;

/// A small deterministic generator (xorshift32), so the sample is the same on every machine.
struct Noise(u32);

impl Noise {
    fn next(&mut self) -> u32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 17;
        self.0 ^= self.0 << 5;
        self.0
    }

    /// Uniform integer in [-amplitude, amplitude].
    fn around(&mut self, amplitude: i32) -> i32 {
        let span = (2 * amplitude + 1) as u32;
        (self.next() % span) as i32 - amplitude
    }
}

/// WGS-84 geodetic → ECEF, metres.
fn ecef(lat_deg: f64, lon_deg: f64, h_m: f64) -> [f64; 3] {
    let (a, f) = (6_378_137.0_f64, 1.0 / 298.257_223_563);
    let e2 = f * (2.0 - f);
    let (lat, lon) = (lat_deg.to_radians(), lon_deg.to_radians());
    let n = a / (1.0 - e2 * lat.sin().powi(2)).sqrt();
    [
        (n + h_m) * lat.cos() * lon.cos(),
        (n + h_m) * lat.cos() * lon.sin(),
        (n * (1.0 - e2) + h_m) * lat.sin(),
    ]
}

fn mux_value(id: MuxId) -> u16 {
    match id {
        // The MS5534 datasheet's example calibration words.
        MuxId::BaroW1 => 46940,
        MuxId::BaroW2 => 40217,
        MuxId::BaroW3 => 25172,
        MuxId::BaroW4 => 47212,
        MuxId::FirmwareVersion => 0x0001,
        MuxId::ImuGyroGainScale => 10_000,
        MuxId::ImuAccelGainScale => 8_500,
        MuxId::ImuMagGainScale => 2_000,
        // 2026-12-18.
        MuxId::GpsWeek => 2449,
        _ => 0,
    }
}

/// The frames of the sample, before faults are injected.
pub fn sample_frames() -> Vec<SensorFrame> {
    let mut noise = Noise(0x1234_5678);
    let pos = ecef(48.856_614, 2.352_222, 100.0);
    let mut frames = Vec::new();
    let mut last = (u32::MAX, u32::MAX, u32::MAX); // index of the last mag, baro, GPS sample sent
    let (mut mag_counts, mut baro_words) = ([0i16; 3], (0u16, 0u16));
    let (mut gps_cm, mut gps_vel_cmps) = ([0i32; 3], [0i32; 3]);
    for k in 0..SAMPLE_FRAMES {
        let t_us = 1_000_000 + k * IMU_PERIOD_US; // MCU clock at the IMU message's first byte
        let ticks = ((f64::from(t_us) / 6553.6).round() as u32 & 0xFFFF) as u16;
        let imu = Gx1Message0C {
            quaternion: [8192, noise.around(2) as i16, noise.around(2) as i16, 0],
            // Earth's field near Paris, about 0.21 G north and 0.42 G down, at MagGainScale 2000.
            mag: [
                3441 + noise.around(8) as i16,
                noise.around(8) as i16,
                6881 + noise.around(8) as i16,
            ],
            accel: [
                noise.around(4) as i16,
                noise.around(4) as i16,
                -3855 + noise.around(4) as i16,
            ],
            rate: [
                noise.around(3) as i16,
                noise.around(3) as i16,
                noise.around(3) as i16,
            ],
            timer_ticks: ticks,
        };
        // Latest samples of the slower sensors: index and age relative to the IMU message.
        let since = |period_us: u32, phase_us: u32| {
            let n = (t_us - phase_us) / period_us;
            (n, (t_us - phase_us - n * period_us) as i32)
        };
        let (mag_n, mag_age) = since(6_494, 1_700);
        let (baro_n, baro_age) = since(50_000, 9_000);
        let (gps_n, gps_age) = since(250_000, 120_000);
        // A sensor's data changes only when it sent a new message; a repeat carries the same values.
        let mut fresh = Fresh::MAG_VALID | Fresh::BARO_VALID | Fresh::GPS_VALID;
        if mag_n != last.0 {
            fresh |= Fresh::MAG_FRESH;
            // The World Magnetic Model's field at Paris at the end of 2026, 20.9 N, 0.7 E,
            // 43.7 µT down (150 counts per µT), the unit level and facing north.
            mag_counts = [
                3135 + noise.around(5) as i16,
                104 + noise.around(5) as i16,
                6555 + noise.around(5) as i16,
            ];
        }
        if baro_n != last.1 {
            fresh |= Fresh::BARO_FRESH;
            baro_words = (
                (16_460 + noise.around(2)) as u16,
                (27_856 + noise.around(2)) as u16,
            );
        }
        if gps_n != last.2 {
            fresh |= Fresh::GPS_FRESH;
            gps_cm = pos.map(|m| (m * 100.0).round() as i32 + noise.around(60));
            gps_vel_cmps = [noise.around(5), noise.around(5), noise.around(5)];
        }
        last = (mag_n, baro_n, gps_n);
        let mux_id = MUX_CYCLE[k as usize % MUX_CYCLE.len()];
        frames.push(SensorFrame {
            seq: (k & 0xFF) as u8,
            mode: Mode::Manual,
            status: Status(Status::BARO_CALIBRATED),
            fresh: Fresh(fresh),
            imu_message: imu.encode(),
            imu_mcu_time_us: t_us,
            mag: MagField {
                counts: mag_counts,
                offset_us: -mag_age,
            },
            baro: BaroField {
                d1: baro_words.0,
                d2: baro_words.1,
                offset_us: -baro_age,
            },
            gps: GpsField {
                ecef_cm: gps_cm,
                ecef_vel_cmps: gps_vel_cmps,
                p_acc_cm: 250,
                s_acc_cmps: 40,
                fix: 3,
                flags: 0x0D,
                num_sv: 8,
                itow_ms: 302_400_000 + gps_n * 250,
                offset_us: -gps_age,
            },
            switches: 0b0011,
            pwm_us: [1500, 1500, 1100, 1500, 1100, 1000],
            mux: MuxSlot::new(mux_id, mux_value(mux_id)),
        });
    }
    frames
}

/// The sample's bytes: the frames back to back, with the documented faults.
pub fn link_sample() -> Vec<u8> {
    let mut out = Vec::with_capacity(SAMPLE_FRAMES as usize * SENSOR_FRAME_LEN + 16);
    for (k, frame) in (0u32..).zip(sample_frames()) {
        let mut bytes = frame.encode();
        if k == CORRUPTED {
            bytes[60] ^= 0x01;
        }
        let len = if k == TRUNCATED { 50 } else { SENSOR_FRAME_LEN };
        out.extend_from_slice(&bytes[..len]);
        if k == GARBAGE_AFTER {
            out.extend_from_slice(&[0x00, 0xFF, 0xA5, 0x13, 0x37, 0xA5, 0x5A]);
        }
    }
    out
}
