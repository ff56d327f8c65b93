//! Intersema MS5534 (SPI, no UART): the calibration words W1..W4 once at t = 0, then every 50 ms the
//! conversion results (D1, D2) the device returns from that time on.
//!
//! Pressure from the true altitude by the ICAO troposphere (QNH, ground elevation + height), plus a
//! slow Gauss-Markov drift (weather, temperature effects) and white noise; temperature constant. The
//! words are found by inverting the datasheet compensation ([`invert`]): D2 by bisection on the compensated
//! temperature (monotone in D2), then D1 by bisection on the (monotone) compensated
//! pressure, keeping the closest count. The compensated pressure then equals the target to within one
//! 0.1 mbar step.
//!
//! The read-out of conversion k happens at k/rate (the MCU's schedule), but the pressure it carries
//! is the one at `delay_s` before (the conversion's mean time): the pure delay the daemon's
//! `delays.baro_s` stands for.

use heli_sensors::ms5534::{compensate, isa, Calibration};

use super::{ns, Chunk, ChunkSource, Window};
use crate::rng::{GaussMarkov, Rng};
use crate::truth::Truth;

/// How the barometer fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BaroFailureMode {
    /// The last words before the failure repeat.
    Stuck,
    /// No more samples (the MCU keeps its last value and sees its age grow).
    Absent,
    /// DOUT stuck low: D1 = D2 = 0x0000.
    DoutLow,
    /// DOUT stuck high: D1 = D2 = 0xFFFF.
    DoutHigh,
}

/// A barometer failure window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaroFailure {
    /// When.
    pub window: Window,
    /// How.
    pub mode: BaroFailureMode,
}

/// MS5534 settings.
#[derive(Debug, Clone, PartialEq)]
pub struct BaroConfig {
    /// Conversion-pair rate \[Hz\]. Default 20 (paper §2.2).
    pub rate_hz: f64,
    /// Calibration words W1..W4. Default the datasheet example [46940, 40217, 25172, 47212].
    pub words: [u16; 4],
    /// QNH \[Pa\]. Default 101325.
    pub qnh_pa: f64,
    /// Elevation of the take-off point above the QNH reference \[m\]. Default 100 (the GPS origin).
    pub ground_elevation_m: f64,
    /// Sensor temperature \[°C\]. Default 30 (inside the electronics box; 20-45 °C needs no
    /// second-order correction).
    pub temperature_c: f64,
    /// White pressure noise, 1σ \[Pa\]. Default 6 (0.06 mbar ≈ 0.5 m).
    pub noise_pa: f64,
    /// Slow drift, Gauss-Markov σ \[Pa\]. Default 10 (0.1 mbar ≈ 0.8 m).
    pub drift_pa: f64,
    /// Drift correlation time \[s\]. Default 600.
    pub drift_tau_s: f64,
    /// Read-out → the pressure's time \[s\] (the pure delay). Default 0; the scenarios draw one per
    /// seed ([`super::SensorsConfig::draw_installation`]).
    pub delay_s: f64,
    /// Failures.
    pub failures: Vec<BaroFailure>,
}

impl Default for BaroConfig {
    fn default() -> Self {
        Self {
            rate_hz: 20.0,
            words: [46940, 40217, 25172, 47212],
            qnh_pa: isa::P0_PA,
            ground_elevation_m: 100.0,
            temperature_c: 30.0,
            noise_pa: 6.0,
            drift_pa: 10.0,
            drift_tau_s: 600.0,
            delay_s: 0.0,
            failures: Vec::new(),
        }
    }
}

/// ISA pressure \[Pa\] at `altitude_m` above the level of `qnh_pa` (inverse of `altitude_m`).
pub fn pressure_at(altitude_m: f64, qnh_pa: f64) -> f64 {
    qnh_pa * (1.0 - altitude_m * isa::LAPSE_K_PER_M / isa::T0_K).powf(1.0 / isa::EXPONENT)
}

/// The (D1, D2) words for which [`compensate`] gives `pressure_pa` and `temperature_c` as closely as
/// the device's integer arithmetic allows (pressure within one 0.1 mbar step over 300..1100 mbar,
/// −40..+85 °C).
pub fn invert(cal: &Calibration, pressure_pa: f64, temperature_c: f64) -> (u16, u16) {
    // Temperature: monotone in D2 (the second-order term keeps it so); bisection, closest count.
    let t_dc = temperature_c * 10.0;
    let d2 = closest(t_dc, |d2| f64::from(compensate(cal, 30000, d2).temp_dc));
    let target = pressure_pa / 10.0; // 0.1 mbar
    let d1 = closest(target, |d1| {
        f64::from(compensate(cal, d1, d2).pressure_dmbar)
    });
    (d1, d2)
}

/// The word in 1..=65534 whose (non-decreasing) `f` is closest to `target`.
fn closest(target: f64, f: impl Fn(u16) -> f64) -> u16 {
    let (mut lo, mut hi) = (1u16, 65534u16);
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if f(mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    if (f(lo) - target).abs() <= (f(hi) - target).abs() {
        lo
    } else {
        hi
    }
}

/// The MS5534 model.
#[derive(Debug, Clone)]
pub struct Ms5534Model {
    config: BaroConfig,
    cal: Calibration,
    rng: Rng,
    drift: GaussMarkov,
    k: u64,
    last_words: (u16, u16),
    /// Read-outs built (from the truth at their pressure's time) and not yet due.
    pending: Vec<Chunk>,
    /// The last sample's target pressure \[Pa\] (with noise) before quantisation.
    pub last_pressure_pa: Option<f64>,
}

impl Ms5534Model {
    /// A barometer with its own noise stream of `seed`.
    pub fn new(config: BaroConfig, seed: u64) -> Self {
        let mut rng = Rng::stream(seed, 0x004D_5335);
        let drift = GaussMarkov::new(config.drift_pa, config.drift_tau_s, &mut rng);
        Self {
            cal: Calibration::from_words_unchecked(config.words),
            config,
            rng,
            drift,
            k: 0,
            last_words: (0, 0),
            pending: Vec::new(),
            last_pressure_pa: None,
        }
    }

    /// The calibration the words encode.
    pub fn calibration(&self) -> &Calibration {
        &self.cal
    }

    pub(crate) fn poll(
        &mut self,
        last: Option<u64>,
        now: u64,
        truth: &Truth,
        out: &mut Vec<Chunk>,
    ) {
        if last.is_none() {
            let mut b = Vec::with_capacity(8);
            for w in self.config.words {
                b.extend_from_slice(&w.to_le_bytes());
            }
            out.push(Chunk {
                t_ns: 0,
                source: ChunkSource::BaroCalibration,
                bytes: b,
            });
        }
        let period = 1.0 / self.config.rate_hz;
        let delay_s = self.config.delay_s.max(0.0);
        loop {
            // The read-out's time; its pressure is the truth's at t_s − delay_s, i.e. now.
            let t_s = self.k as f64 * period;
            if ns(t_s - delay_s) > now {
                break;
            }
            self.k += 1;
            let drift = self
                .drift
                .step(if self.k == 1 { 0.0 } else { period }, &mut self.rng);
            let fail = self
                .config
                .failures
                .iter()
                .find(|f| f.window.contains(t_s))
                .map(|f| f.mode);
            let words = match fail {
                Some(BaroFailureMode::Absent) => continue,
                Some(BaroFailureMode::Stuck) => self.last_words,
                Some(BaroFailureMode::DoutLow) => (0, 0),
                Some(BaroFailureMode::DoutHigh) => (u16::MAX, u16::MAX),
                None => {
                    let alt = self.config.ground_elevation_m + truth.height_above_ground();
                    let p = pressure_at(alt, self.config.qnh_pa)
                        + drift
                        + self.config.noise_pa * self.rng.normal();
                    self.last_pressure_pa = Some(p);
                    let w = invert(&self.cal, p, self.config.temperature_c);
                    self.last_words = w;
                    w
                }
            };
            let mut b = Vec::with_capacity(4);
            b.extend_from_slice(&words.0.to_le_bytes());
            b.extend_from_slice(&words.1.to_le_bytes());
            self.pending.push(Chunk {
                t_ns: ns(t_s),
                source: ChunkSource::BaroSample,
                bytes: b,
            });
        }
        super::emit_pending(&mut self.pending, now, out);
    }
}
