//! Which helicopter flies: the true airframe comes from a family, not from the file the filter
//! was tuned on, and its channel conventions vary.
//!
//! *Why.* A simulator whose truth is always the paper's airframe, wired the paper's way, lets the
//! filter and the controller lean on that airframe without anyone seeing it: the first recording
//! of another helicopter showed a model no better than the strapdown baseline and a pedal whose
//! sign the configuration could not even express. So each seed flies one of three classes, each
//! its own nominal parameter set (what its owner would write in the configuration file; the
//! truth is that nominal perturbed by [`crate::truth::Tolerances`]), and on some seeds channels
//! are reversed (servos mounted mirrored, a reversed pedal):
//!
//! | class | mass | inertia | ω | hover collective Col_s | trims (lat, lon, col, ped, thr) |
//! |---|---|---|---|---|---|
//! | `paper` (Vario Benzin, §4.1) | 8.8 kg | diag(0.18, 0.34, 0.28) | 167 rad/s | 610 µs | 1500, 1500, 900, 1500, 1100 |
//! | `xcell` (X-Cell 60 class, Gavrilets 2001) | 8.2 kg | diag(0.18, 0.34, 0.28) | 167 rad/s | 520 µs | 1520, 1480, 980, 1460, 1150 |
//! | `heavy` (inertia ×2, slower rotor) | 13 kg | diag(0.36, 0.68, 0.56) | 140 rad/s | 720 µs | 1500, 1500, 900, 1500, 1100 |
//!
//! A reversed channel is the servo mounted the other way round: every width mirrored about
//! 1500 µs, its trim too (neutral n → 3000 − n), and `pwm_reversed` set, so that the same δ is the
//! same physical deflection.
//!
//! `heli-sim fly --airframe FILE` flies the `[airframe]` of a configuration file instead.

use heli_model::controls::{COL, LAT, LON, PED};
use heli_model::Parameters;

use crate::rng::Rng;

/// RNG stream of the airframe draw.
const AIRFRAME_STREAM: u64 = 0x5_0000;

/// Probability that a channel (lat, lon, col, ped) is reversed on a drawn airframe.
pub const REVERSED_PROBABILITY: f64 = 0.3;

/// The airframe classes of the family.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AirframeClass {
    /// The paper's Vario Benzin Acrobatic (`Parameters::paper_airframe`).
    Paper,
    /// An X-Cell 60 class trainer: lighter, faster flapping, less hover collective, other trims.
    XCell,
    /// A heavier class: twice the inertia, a slower rotor, more hover collective.
    Heavy,
    /// A user's file (`--airframe`).
    File,
}

impl AirframeClass {
    /// Its name in reports.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::XCell => "xcell",
            Self::Heavy => "heavy",
            Self::File => "file",
        }
    }

    /// The class's nominal parameters, channels not reversed.
    pub fn nominal(self) -> Parameters {
        let mut p = Parameters::paper_airframe();
        let g = p.g;
        match self {
            Self::Paper | Self::File => {}
            Self::XCell => {
                p.mass = 8.2;
                p.x_h = 0.0;
                p.tau_f = 0.046;
                p.tau_s = 0.3;
                p.col_s = 520.0;
                p.col_ge = 150.0;
                p.z_col = g / (3.0 * 150.0);
                p.y_ped = 0.0045;
                p.l_ped = 0.91;
                p.delta_peds = 70.0;
                p.pwm_neutral_us = [1520.0, 1480.0, 980.0, 1460.0, 1150.0];
            }
            Self::Heavy => {
                p.mass = 13.0;
                p.inertia *= 2.0;
                p.omega = 140.0;
                p.tau_f = 0.12;
                p.k_beta = 70.0;
                p.i_beta = 0.1;
                p.c_r = 0.02;
                p.h = 0.28;
                p.col_s = 720.0;
                p.col_ge = 200.0;
                p.z_col = g / (3.0 * 200.0);
                p.y_ped = 0.0035;
                p.l_ped = 1.1;
                p.delta_peds = 130.0;
                p.pwm_neutral_us = [1500.0, 1500.0, 900.0, 1500.0, 1100.0];
            }
        }
        p
    }
}

/// The flight's airframe: its class and nominal parameters, conventions included.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Airframe {
    /// The class.
    pub class: AirframeClass,
    /// Nominal parameters (what the owner configures; the truth perturbs them).
    pub nominal: Parameters,
}

impl Airframe {
    /// The airframe of seed `seed`: the class by seed (1, 4, 7 … paper; 2, 5, 8 … X-Cell class;
    /// 3, 6, 9 … heavy), each of the four flight channels reversed with probability
    /// [`REVERSED_PROBABILITY`].
    pub fn draw(seed: u64) -> Self {
        let class = match seed % 3 {
            1 => AirframeClass::Paper,
            2 => AirframeClass::XCell,
            _ => AirframeClass::Heavy,
        };
        let mut rng = Rng::stream(seed, AIRFRAME_STREAM);
        let mut nominal = class.nominal();
        for k in [LAT, LON, COL, PED] {
            if rng.uniform() < REVERSED_PROBABILITY {
                nominal.pwm_reversed[k] = true;
                nominal.pwm_neutral_us[k] = 3000.0 - nominal.pwm_neutral_us[k];
            }
        }
        Self { class, nominal }
    }

    /// The paper's airframe, wired the paper's way.
    pub fn paper() -> Self {
        Self {
            class: AirframeClass::Paper,
            nominal: Parameters::paper_airframe(),
        }
    }

    /// A user's airframe.
    pub fn file(nominal: Parameters) -> Self {
        Self {
            class: AirframeClass::File,
            nominal,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use heli_model::trim;
    use nalgebra::Vector3;

    #[test]
    fn every_class_is_a_valid_airframe_that_hovers() {
        for class in [
            AirframeClass::Paper,
            AirframeClass::XCell,
            AirframeClass::Heavy,
        ] {
            let p = class.nominal();
            assert_eq!(p.validate(), Ok(()), "{class:?}");
            let h = trim::hover_trim(&p, Vector3::new(0.0, 0.0, -20.0), 0.0).expect("trim");
            let pwm = h.controls.to_pwm_us(&p);
            assert!(
                pwm.iter().all(|w| (1000.0..=2000.0).contains(w)),
                "{class:?}: {pwm:?}"
            );
        }
    }

    #[test]
    fn the_seeds_draw_every_class_and_reversed_channels() {
        let drawn: Vec<Airframe> = (1..=30).map(Airframe::draw).collect();
        for class in [
            AirframeClass::Paper,
            AirframeClass::XCell,
            AirframeClass::Heavy,
        ] {
            assert!(drawn.iter().any(|a| a.class == class));
        }
        for k in [LAT, LON, COL, PED] {
            assert!(
                drawn.iter().any(|a| a.nominal.pwm_reversed[k]),
                "channel {k}"
            );
            assert!(
                drawn.iter().any(|a| !a.nominal.pwm_reversed[k]),
                "channel {k}"
            );
        }
        assert_eq!(Airframe::draw(5), drawn[4]);
        // A reversed channel mirrors its widths about 1500 µs: the hover trim too.
        for a in &drawn {
            let plain = a.class.nominal();
            let h = trim::hover_trim(&plain, Vector3::new(0.0, 0.0, -20.0), 0.0).expect("trim");
            let (w, w0) = (
                h.controls.to_pwm_us(&a.nominal),
                h.controls.to_pwm_us(&plain),
            );
            for k in [LAT, LON, COL, PED] {
                let want = if a.nominal.pwm_reversed[k] {
                    3000.0 - w0[k]
                } else {
                    w0[k]
                };
                assert!((w[k] - want).abs() < 1e-9, "{a:?} channel {k}");
            }
        }
    }
}
