//! u-blox TIM-LS, NAV-SOL only (60-byte frames, 4 Hz), at the flight's GPS line speed
//! ([`super::SensorBauds`]: 62.5 ms on the wire at 9600, 5.2 ms at 115200; [`nav_sol_wire_time_s`]).
//! A chunk is stamped with its first byte's time; the bytes follow at the line's speed (the virtual
//! MCU times them, and the pin capture's line-settings record says the speed).
//!
//! Epochs are aligned on GPS time (iTOW multiple of the period). At each epoch the position error in
//! NED is a first-order Gauss-Markov process (σ, τ) plus white noise per axis, horizontal σ from the
//! CEP (CEP = 1.1774 σ for a circular Gaussian), vertical 1.5× horizontal; the velocity error likewise.
//! ECEF = LocalNed(origin).to_ecef(true NED + error), velocity via `velocity_to_ecef`. The first byte
//! leaves `latency_s` after the epoch. pAcc/sAcc are the 3-D 1σ of the error model.

use heli_ekf::geodesy::{geodetic_to_ecef, Geodetic, LocalNed};
use heli_sensors::ubx::{flags, GpsFix, NavSol, UbxPayload};
use nalgebra::Vector3;

use super::{ns, Chunk, ChunkSource, Window};
use crate::rng::{GaussMarkov3, Rng};
use crate::truth::Truth;

/// A NAV-SOL frame's length on the wire, bytes (6 header + 52 payload + 2 checksum).
pub const NAV_SOL_FRAME_LEN: usize = 60;

/// How long a NAV-SOL frame takes on a line at `baud` (8N1), s.
pub fn nav_sol_wire_time_s(baud: u32) -> f64 {
    NAV_SOL_FRAME_LEN as f64 * 10.0 / f64::from(baud.max(1))
}

/// CEP / σ for a circular 2-D Gaussian: √(2 ln 2).
pub const CEP_PER_SIGMA: f64 = 1.177_410_022_515_474_5;

/// What the receiver sends during an outage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutageMode {
    /// Nothing at all.
    Silent,
    /// NAV-SOL with gpsFix 0, gpsFixOK clear, position and velocity 0, numSV 0.
    NoFix,
}

/// An outage window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsOutage {
    /// When (true time of the epoch).
    pub window: Window,
    /// What is sent.
    pub mode: OutageMode,
}

/// From `from_s` on, only one epoch per `period_s` is sent (the paper's 0.1 Hz test thins a 4 Hz
/// receiver's output); the error processes run on at the receiver's rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsThinning {
    /// First true time thinned, s.
    pub from_s: f64,
    /// Period of the epochs kept, s: the epoch nearest to each `from_s + k·period_s` is sent.
    pub period_s: f64,
}

/// GPS settings.
#[derive(Debug, Clone, PartialEq)]
pub struct GpsConfig {
    /// Epoch period \[s\]. Default 0.25 (4 Hz); 10 for the paper's 0.1 Hz degraded test.
    pub period_s: f64,
    /// Epoch → first byte \[s\]. Default 0.1.
    pub latency_s: f64,
    /// NED origin: latitude, longitude \[deg\], ellipsoidal height \[m\]. Default Paris 48.8566 N,
    /// 2.3522 E, 100 m.
    pub origin: [f64; 3],
    /// Horizontal CEP \[m\]. Default 2.5 (paper §2.2).
    pub cep_m: f64,
    /// White part of the position error, 1σ per axis \[m\] (included in the CEP). Default 0.3.
    pub position_white_m: f64,
    /// Position error correlation time \[s\]. Default 30.
    pub position_tau_s: f64,
    /// Vertical σ / horizontal σ. Default 1.5.
    pub vertical_ratio: f64,
    /// Horizontal velocity error, 1σ per axis \[m/s\] (correlated part). Default 0.15.
    pub velocity_sigma_mps: f64,
    /// White part of the velocity error \[m/s\]. Default 0.05.
    pub velocity_white_mps: f64,
    /// Velocity error correlation time \[s\]. Default 5.
    pub velocity_tau_s: f64,
    /// Satellites used. Default 8.
    pub num_sv: u8,
    /// PDOP. Default 1.9.
    pub pdop: f64,
    /// GPS week at the start of the simulation. Default 2449 (the week of 2026-12-18; the
    /// scenarios draw it, [`crate::world::World`]).
    pub week: i16,
    /// Time of week at the start of the simulation \[s\]. Default 475200 (Friday 12:00).
    pub tow_start_s: f64,
    /// Outages.
    pub outages: Vec<GpsOutage>,
    /// Thinning of the output rate (none by default).
    pub thinning: Option<GpsThinning>,
}

impl Default for GpsConfig {
    fn default() -> Self {
        Self {
            period_s: 0.25,
            latency_s: 0.1,
            origin: [48.8566, 2.3522, 100.0],
            cep_m: 2.5,
            position_white_m: 0.3,
            position_tau_s: 30.0,
            vertical_ratio: 1.5,
            velocity_sigma_mps: 0.15,
            velocity_white_mps: 0.05,
            velocity_tau_s: 5.0,
            num_sv: 8,
            pdop: 1.9,
            week: 2449,
            tow_start_s: 475_200.0,
            outages: Vec::new(),
            thinning: None,
        }
    }
}

impl GpsConfig {
    /// Total horizontal σ per axis \[m\] = CEP / 1.1774.
    pub fn horizontal_sigma_m(&self) -> f64 {
        self.cep_m / CEP_PER_SIGMA
    }
    /// The local NED frame of the origin.
    pub fn local_ned(&self) -> LocalNed {
        LocalNed::new(geodetic_to_ecef(Geodetic {
            lat_rad: self.origin[0].to_radians(),
            lon_rad: self.origin[1].to_radians(),
            h_m: self.origin[2],
        }))
    }
}

/// The receiver's position and velocity error processes (NED), stepped per epoch.
#[derive(Debug, Clone)]
pub struct GpsErrorModel {
    rng: Rng,
    pos: GaussMarkov3,
    vel: GaussMarkov3,
    pos_white: [f64; 3],
    vel_white: [f64; 3],
}

impl GpsErrorModel {
    /// The error model of `config`, seeded.
    pub fn new(config: &GpsConfig, seed: u64) -> Self {
        let mut rng = Rng::stream(seed, 0x475053);
        let s = config.horizontal_sigma_m();
        let wh = config.position_white_m.min(s);
        let gm_h = (s * s - wh * wh).sqrt();
        let vr = config.vertical_ratio;
        let pos = GaussMarkov3::new([gm_h, gm_h, gm_h * vr], config.position_tau_s, &mut rng);
        let sv = config.velocity_sigma_mps;
        let vel = GaussMarkov3::new([sv, sv, sv * vr], config.velocity_tau_s, &mut rng);
        Self {
            rng,
            pos,
            vel,
            pos_white: [wh, wh, wh * vr],
            vel_white: [
                config.velocity_white_mps,
                config.velocity_white_mps,
                config.velocity_white_mps * vr,
            ],
        }
    }
    /// Advances by `dt` \[s\]; returns (position error, velocity error) in NED.
    pub fn step(&mut self, dt: f64) -> (Vector3<f64>, Vector3<f64>) {
        let p = self.pos.step(dt, &mut self.rng);
        let v = self.vel.step(dt, &mut self.rng);
        let pw = self.rng.normal3(self.pos_white);
        let vw = self.rng.normal3(self.vel_white);
        (
            Vector3::from_fn(|i, _| p[i] + pw[i]),
            Vector3::from_fn(|i, _| v[i] + vw[i]),
        )
    }
}

/// The GPS receiver model.
#[derive(Debug, Clone)]
pub struct GpsModel {
    config: GpsConfig,
    ned: LocalNed,
    errors: GpsErrorModel,
    first_epoch_s: f64,
    k: u64,
    last_epoch_s: f64,
    pending: Vec<Chunk>,
    /// The last epoch's true time \[s\] and NED position / velocity errors.
    pub last_error: Option<(f64, Vector3<f64>, Vector3<f64>)>,
}

impl GpsModel {
    /// A receiver with its own noise stream of `seed`.
    pub fn new(config: GpsConfig, seed: u64) -> Self {
        let p = config.period_s;
        let first_epoch_s = (config.tow_start_s / p).ceil() * p - config.tow_start_s;
        Self {
            ned: config.local_ned(),
            errors: GpsErrorModel::new(&config, seed),
            config,
            first_epoch_s,
            k: 0,
            last_epoch_s: 0.0,
            pending: Vec::new(),
            last_error: None,
        }
    }

    /// Settings.
    pub fn config(&self) -> &GpsConfig {
        &self.config
    }

    /// The NED frame the truth is placed in.
    pub fn local_ned(&self) -> &LocalNed {
        &self.ned
    }

    pub(crate) fn poll(&mut self, now: u64, truth: &Truth, out: &mut Vec<Chunk>) {
        loop {
            let t_e = self.first_epoch_s + self.k as f64 * self.config.period_s;
            if ns(t_e) > now {
                break;
            }
            self.k += 1;
            let dt = t_e - self.last_epoch_s;
            self.last_epoch_s = t_e;
            let (ep, ev) = self.errors.step(dt);
            if self.thinned(t_e) {
                continue;
            }
            let outage = self.config.outages.iter().find(|o| o.window.contains(t_e));
            let msg = match outage.map(|o| o.mode) {
                Some(OutageMode::Silent) => continue,
                Some(OutageMode::NoFix) => self.no_fix(t_e),
                None => {
                    self.last_error = Some((t_e, ep, ev));
                    self.solution(t_e, truth.position_ned() + ep, truth.velocity_ned() + ev)
                }
            };
            let mut buf = [0u8; NAV_SOL_FRAME_LEN];
            if let Ok(n) = msg.encode_frame(&mut buf) {
                self.pending.push(Chunk {
                    t_ns: ns(t_e + self.config.latency_s),
                    source: ChunkSource::Gps,
                    bytes: buf[..n].to_vec(),
                });
            }
        }
        super::emit_pending(&mut self.pending, now, out);
    }

    /// Whether the epoch at `t_e` is dropped by the thinning.
    fn thinned(&self, t_e: f64) -> bool {
        let Some(th) = self.config.thinning else {
            return false;
        };
        if t_e < th.from_s {
            return false;
        }
        // Kept: the epoch nearest to each from_s + k·period (within half a receiver period).
        let since = t_e - th.from_s;
        let k = (since / th.period_s).round();
        (since - k * th.period_s).abs() >= 0.5 * self.config.period_s
    }

    /// The week of epoch `t_e` (the start's, plus the weeks the flight has crossed).
    fn week(&self, t_e: f64) -> i16 {
        let weeks = ((self.config.tow_start_s + t_e) / 604_800.0).floor();
        self.config.week.saturating_add(weeks as i16)
    }

    fn itow_ms(&self, t_e: f64) -> u32 {
        ((self.config.tow_start_s + t_e) * 1000.0)
            .round()
            .rem_euclid(604_800_000.0) as u32
    }

    fn solution(&self, t_e: f64, p_ned: Vector3<f64>, v_ned: Vector3<f64>) -> NavSol {
        let c = &self.config;
        let e = self.ned.to_ecef(p_ned) * 100.0;
        let v = self.ned.velocity_to_ecef(v_ned) * 100.0;
        let sh = c.horizontal_sigma_m();
        let p_acc = (2.0 * sh * sh + (sh * c.vertical_ratio).powi(2)).sqrt();
        let sv = (c.velocity_sigma_mps.powi(2) + c.velocity_white_mps.powi(2)).sqrt();
        let s_acc = sv * (2.0 + c.vertical_ratio * c.vertical_ratio).sqrt();
        NavSol {
            itow_ms: self.itow_ms(t_e),
            ftow_ns: 0,
            week: self.week(t_e),
            gps_fix: GpsFix::Fix3D,
            flags: flags::GPS_FIX_OK | flags::WKN_SET | flags::TOW_SET,
            ecef_cm: [e.x, e.y, e.z].map(|x| x.round() as i32),
            p_acc_cm: (p_acc * 100.0).round() as u32,
            ecef_vel_cmps: [v.x, v.y, v.z].map(|x| x.round() as i32),
            s_acc_cmps: (s_acc * 100.0).round() as u32,
            pdop: (c.pdop * 100.0).round() as u16,
            reserved1: 0,
            num_sv: c.num_sv,
            reserved2: 0,
        }
    }

    fn no_fix(&self, t_e: f64) -> NavSol {
        NavSol {
            itow_ms: self.itow_ms(t_e),
            ftow_ns: 0,
            week: self.week(t_e),
            gps_fix: GpsFix::NoFix,
            flags: flags::WKN_SET | flags::TOW_SET,
            ecef_cm: [0; 3],
            p_acc_cm: 5_000_000,
            ecef_vel_cmps: [0; 3],
            s_acc_cmps: 5_000,
            pdop: 9999,
            reserved1: 0,
            num_sv: 0,
            reserved2: 0,
        }
    }
}
