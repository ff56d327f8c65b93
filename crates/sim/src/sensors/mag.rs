//! Honeywell HMR2300, binary continuous output at 154 samples/s (7 bytes at 19200 baud, 3.65 ms on
//! the wire). Field = the soft iron W times the earth field (NED) rotated into body axes, plus the
//! hard-iron offset and white noise, raw = W·Rᵀ·B + b + n (so the calibration that undoes it is
//! soft_iron = W⁻¹, hard_iron = b: calibrated = W⁻¹·(raw − b), docs/config.md), quantised at 15000 counts/G (1 count = 6.67 nT) and clamped to ±30000 counts (±2 G). The sample
//! clock has its own drift; the first byte leaves `latency_s` after the sample.

use heli_sensors::hmr2300::{Hmr2300Sample, COUNTS_PER_GAUSS, MAX_PLAUSIBLE_COUNTS};
use nalgebra::Vector3;

use super::{ns, Chunk, ChunkSource, Window};
use crate::rng::Rng;
use crate::truth::Truth;

/// HMR2300 settings.
#[derive(Debug, Clone, PartialEq)]
pub struct MagConfig {
    /// Samples per second on the device's clock. Default 154.
    pub rate_sps: f64,
    /// Device clock drift \[ppm\]. Default −20.
    pub clock_drift_ppm: f64,
    /// Earth field in NED \[µT\]. Default Paris ≈ [21, 0, 42].
    pub earth_field_ned_ut: [f64; 3],
    /// White noise, 1σ per axis \[µT\]. Default 0.05 (7.5 counts).
    pub noise_ut: f64,
    /// Hard-iron offset in body axes \[µT\]. Default [0.4, −0.25, 0.6].
    pub hard_iron_ut: [f64; 3],
    /// Soft iron W (the installation's ferrous parts distort the field: a symmetric matrix near
    /// the identity), row-major. Default the identity; the scenarios draw one per seed
    /// ([`super::SensorsConfig::draw_installation`]).
    pub soft_iron: [[f64; 3]; 3],
    /// Sample → first byte (the pure delay the daemon's `delays.mag_s` stands for) \[s\]. Default 0.
    pub latency_s: f64,
    /// Windows without output.
    pub outages: Vec<Window>,
}

impl Default for MagConfig {
    fn default() -> Self {
        Self {
            rate_sps: 154.0,
            clock_drift_ppm: -20.0,
            earth_field_ned_ut: [21.0, 0.0, 42.0],
            noise_ut: 0.05,
            hard_iron_ut: [0.4, -0.25, 0.6],
            soft_iron: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            latency_s: 0.0,
            outages: Vec::new(),
        }
    }
}

/// Counts for a field in µT (1 G = 100 µT), rounded and clamped to the plausible range.
pub fn ut_to_counts(ut: f64) -> i16 {
    let max = f64::from(MAX_PLAUSIBLE_COUNTS);
    (ut * 1e-2 * COUNTS_PER_GAUSS).round().clamp(-max, max) as i16
}

/// The HMR2300 model.
#[derive(Debug, Clone)]
pub struct Hmr2300Model {
    config: MagConfig,
    rng: Rng,
    phase_s: f64,
    k: u64,
    pending: Vec<Chunk>,
}

impl Hmr2300Model {
    /// A magnetometer with its own noise stream of `seed`.
    pub fn new(config: MagConfig, seed: u64) -> Self {
        let mut rng = Rng::stream(seed, 0x484D52);
        let phase_s = rng.uniform_in(0.0, 1.0 / config.rate_sps);
        Self {
            config,
            rng,
            phase_s,
            k: 0,
            pending: Vec::new(),
        }
    }

    /// True time \[s\] of sample `k`.
    pub fn sample_time_s(&self, k: u64) -> f64 {
        (self.phase_s + k as f64 / self.config.rate_sps)
            / (1.0 + self.config.clock_drift_ppm * 1e-6)
    }

    pub(crate) fn poll(&mut self, now: u64, truth: &Truth, out: &mut Vec<Chunk>) {
        loop {
            let t_s = self.sample_time_s(self.k);
            if ns(t_s) > now {
                break;
            }
            self.k += 1;
            if self.config.outages.iter().any(|w| w.contains(t_s)) {
                continue;
            }
            let w = nalgebra::Matrix3::from_fn(|i, j| self.config.soft_iron[i][j]);
            let b =
                w * (truth.attitude().inverse() * Vector3::from(self.config.earth_field_ned_ut));
            let c: [i16; 3] = core::array::from_fn(|i| {
                ut_to_counts(
                    b[i] + self.config.hard_iron_ut[i] + self.config.noise_ut * self.rng.normal(),
                )
            });
            let s = Hmr2300Sample {
                x: c[0],
                y: c[1],
                z: c[2],
            };
            self.pending.push(Chunk {
                t_ns: ns(t_s + self.config.latency_s),
                source: ChunkSource::Mag,
                bytes: s.encode().to_vec(),
            });
        }
        super::emit_pending(&mut self.pending, now, out);
    }
}
