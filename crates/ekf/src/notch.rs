//! Notch filters on the IMU channels (paper §4.2: the main rotor's 25 Hz line survives the ~9 Hz
//! damper suspension in part; the engine's 160 Hz and the tail rotor's 115 Hz lines alias when the
//! IMU is sampled at 75 Hz).
//!
//! A second-order IIR notch (the audio-EQ-cookbook biquad): gain 0 at the centre frequency, −3 dB at
//! `centre ± bandwidth/2`, unity far from it. It is applied per channel before the samples reach the
//! filter; its group delay near the centre is the price, which is why the notches are configuration
//! (centre and bandwidth per line) and can be left out.

use core::f64::consts::PI;

use nalgebra::Vector3;

use crate::filter::NotchConfig;
use crate::process::ImuSample;

/// One biquad section, direct form I.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Notch {
    b: [f64; 3],
    a: [f64; 2],
    x: [f64; 2],
    y: [f64; 2],
    primed: bool,
}

impl Notch {
    /// A notch at `centre_hz` with −3 dB bandwidth `bandwidth_hz`, for samples at `sample_hz`. A centre
    /// at or above Nyquist is folded to its alias (the rotor's 25 Hz stays 25 Hz at 75 Hz sampling;
    /// the tail rotor's 115 Hz appears at 35 Hz).
    pub fn new(centre_hz: f64, bandwidth_hz: f64, sample_hz: f64) -> Self {
        let folded = alias(centre_hz, sample_hz);
        let w0 = 2.0 * PI * folded / sample_hz;
        // For this section the −3 dB points are Δω apart with tan(Δω/2) = α (exactly, in the
        // digital domain: no prewarping error at 25 Hz of a 75 Hz rate).
        let alpha = (PI * bandwidth_hz.max(1e-3) / sample_hz).tan();
        let a0 = 1.0 + alpha;
        let cos = w0.cos();
        Self {
            b: [1.0 / a0, -2.0 * cos / a0, 1.0 / a0],
            a: [-2.0 * cos / a0, (1.0 - alpha) / a0],
            x: [0.0; 2],
            y: [0.0; 2],
            primed: false,
        }
    }

    /// This section moved to `centre_hz` and `bandwidth_hz`, its past samples kept: a live
    /// retune continues from the signal as it was (a transient of the size of the change, no
    /// restart from a primed constant).
    pub fn retuned(&self, centre_hz: f64, bandwidth_hz: f64, sample_hz: f64) -> Self {
        Self {
            x: self.x,
            y: self.y,
            primed: self.primed,
            ..Self::new(centre_hz, bandwidth_hz, sample_hz)
        }
    }

    /// Filters one sample. The first sample primes the state as if the input had always been that
    /// value, so a filter started on a 9.81 m/s² signal does not ring.
    pub fn apply(&mut self, input: f64) -> f64 {
        if !self.primed {
            let dc_gain = (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1]);
            self.x = [input; 2];
            self.y = [input * dc_gain; 2];
            self.primed = true;
        }
        let out = self.b[0] * input + self.b[1] * self.x[0] + self.b[2] * self.x[1]
            - self.a[0] * self.y[0]
            - self.a[1] * self.y[1];
        self.x = [input, self.x[0]];
        self.y = [out, self.y[0]];
        if out.is_finite() {
            out
        } else {
            // A non-finite input poisons an IIR state: restart on the next sample.
            self.primed = false;
            input
        }
    }
}

/// The configured notches on the six IMU channels (accelerometer x, y, z, then gyro x, y, z): one
/// section per line and channel, the lines applied in their configured order. The filter runs them
/// on every IMU sample, and so does any peer estimator that must see the same samples.
#[derive(Debug, Clone, PartialEq)]
pub struct ImuNotches {
    banks: Vec<[Notch; 6]>,
}

impl ImuNotches {
    /// The notches of `lines` for samples at `sample_hz`.
    pub fn new(lines: &[NotchConfig], sample_hz: f64) -> Self {
        let banks = lines
            .iter()
            .map(|n| [Notch::new(n.centre_hz, n.bandwidth_hz, sample_hz); 6])
            .collect();
        Self { banks }
    }

    /// Lines in the bank.
    pub fn len(&self) -> usize {
        self.banks.len()
    }

    /// Whether the bank has no line.
    pub fn is_empty(&self) -> bool {
        self.banks.is_empty()
    }

    /// Each line moved to `lines`' centre and bandwidth (as many, in the same order: a retune
    /// moves the notches, it neither adds nor removes one, and allocates nothing), its channels'
    /// past samples kept ([`Notch::retuned`]). `false`, and nothing changed, when the counts differ.
    pub fn retune(&mut self, lines: &[NotchConfig], sample_hz: f64) -> bool {
        if lines.len() != self.banks.len() {
            return false;
        }
        for (bank, n) in self.banks.iter_mut().zip(lines) {
            for section in bank.iter_mut() {
                *section = section.retuned(n.centre_hz, n.bandwidth_hz, sample_hz);
            }
        }
        true
    }

    /// Filters one IMU sample.
    pub fn apply(&mut self, m: ImuSample) -> ImuSample {
        let (f, w) = (m.f_b_mps2, m.omega_b_radps);
        let mut ch = [f.x, f.y, f.z, w.x, w.y, w.z];
        for bank in &mut self.banks {
            for (c, n) in ch.iter_mut().zip(bank.iter_mut()) {
                *c = n.apply(*c);
            }
        }
        ImuSample {
            f_b_mps2: Vector3::new(ch[0], ch[1], ch[2]),
            omega_b_radps: Vector3::new(ch[3], ch[4], ch[5]),
        }
    }
}

/// The frequency at which a line at `f_hz` appears when sampled at `fs_hz`.
pub fn alias(f_hz: f64, fs_hz: f64) -> f64 {
    let r = f_hz.rem_euclid(fs_hz);
    if r > fs_hz / 2.0 {
        fs_hz - r
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn amplitude_after(notch: &mut Notch, f_hz: f64, fs_hz: f64) -> f64 {
        let mut peak: f64 = 0.0;
        for k in 0..3000 {
            let y = notch.apply((2.0 * PI * f_hz * k as f64 / fs_hz).sin());
            if k > 2000 {
                peak = peak.max(y.abs());
            }
        }
        peak
    }

    #[test]
    fn removes_the_rotor_line_and_passes_the_rest() {
        assert!(amplitude_after(&mut Notch::new(25.0, 4.0, 75.0), 25.0, 75.0) < 1e-3);
        let pass = amplitude_after(&mut Notch::new(25.0, 4.0, 75.0), 2.0, 75.0);
        assert!((pass - 1.0).abs() < 0.01, "{pass}");
        // The −3 dB points, found by sweeping, are 4 Hz apart.
        let gain = |f: f64| amplitude_after(&mut Notch::new(25.0, 4.0, 75.0), f, 75.0);
        let below = (0..400)
            .map(|k| 20.0 + k as f64 * 0.0125)
            .find(|f| gain(*f) < core::f64::consts::FRAC_1_SQRT_2)
            .expect("lower edge");
        let above = (0..400)
            .map(|k| 30.0 - k as f64 * 0.0125)
            .find(|f| gain(*f) < core::f64::consts::FRAC_1_SQRT_2)
            .expect("upper edge");
        assert!(
            ((above - below) - 4.0).abs() < 0.1,
            "bandwidth {} Hz ({below}..{above})",
            above - below
        );
    }

    /// A retuned bank removes its new line, keeps the number of its lines, and refuses another
    /// number; the section continues from its past samples (a constant stays that constant).
    #[test]
    fn a_retune_moves_the_line_and_keeps_the_past() {
        let mut n = Notch::new(25.0, 4.0, 75.0);
        for _ in 0..50 {
            n.apply(-9.81);
        }
        let mut moved = n.retuned(30.0, 4.0, 75.0);
        assert!((moved.apply(-9.81) + 9.81).abs() < 1e-9, "no restart");
        assert!(amplitude_after(&mut moved, 30.0, 75.0) < 1e-3);
        let line = |centre_hz| NotchConfig {
            centre_hz,
            bandwidth_hz: 4.0,
        };
        let mut bank = ImuNotches::new(&[line(25.0)], 75.0);
        assert!(!bank.retune(&[line(20.0), line(30.0)], 75.0));
        assert_eq!(bank, ImuNotches::new(&[line(25.0)], 75.0), "unchanged");
        assert!(bank.retune(&[line(30.0)], 75.0));
        assert_eq!(bank, ImuNotches::new(&[line(30.0)], 75.0));
    }

    #[test]
    fn lines_above_nyquist_are_folded() {
        assert!((alias(115.0, 75.0) - 35.0).abs() < 1e-12);
        assert!((alias(160.0, 75.0) - 10.0).abs() < 1e-12);
        assert!(amplitude_after(&mut Notch::new(115.0, 3.0, 75.0), 35.0, 75.0) < 1e-3);
    }

    #[test]
    fn starts_without_ringing_on_a_constant() {
        let mut n = Notch::new(25.0, 4.0, 75.0);
        for _ in 0..50 {
            assert!((n.apply(-9.81) + 9.81).abs() < 1e-9);
        }
    }
}
