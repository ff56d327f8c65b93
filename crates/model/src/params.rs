//! Every parameter the equations use, with its unit and source.
//!
//! Sources: **paper** = Bristeau et al. 2010 (the airframe actually flown: Vario Benzin
//! Acrobatic); **X-Cell** = the public X-Cell 60 SE model (Gavrilets, Mettler, Feron) listed in
//! `shared/reference/sensors.md` — a *different* airframe, used only as an order of magnitude;
//! **derived** = computed from paper figures; **assumed** = an engineering estimate. Everything
//! not from the paper is marked *to identify* (paper §4.6.2, §5.2).

use nalgebra::Matrix3;

use crate::controls::N_CONTROLS;

/// Physical and identified parameters of the helicopter model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Parameters {
    /// Gravity g [m/s²]. Standard gravity (9.81, the value the paper's g/3 ground-effect figure
    /// is quoted against).
    pub g: f64,
    /// Total mass m \[kg\]. Paper §4.1: 7 kg airframe + 1.8 kg embedded system = 8.8 kg.
    pub mass: f64,
    /// Inertia matrix I about the CG, body axes [kg·m²]. X-Cell diag(0.18, 0.34, 0.28);
    /// *to identify* (the paper computed it with CATIA, §5.2.1, values not published).
    pub inertia: Matrix3<f64>,
    /// Main-rotor radius \[m\]. Paper §4.1 (1.8 m diameter). Informative: F does not use it
    /// (Z_GE already equals one blade length, §5.2.3).
    pub rotor_radius: f64,
    /// h: height of the rotor hub (point of application of the thrust) above the CG \[m\].
    /// X-Cell 0.235; *to identify*.
    pub h: f64,
    /// x_h: longitudinal position of the rotor axis relative to the CG, positive forward \[m\].
    /// Paper §5.2.1: "the center of gravity is now 1.9 cm behind [the rotor axis]" → +0.019.
    pub x_h: f64,
    /// ω: main-rotor rotation speed [rad/s] (constant: throttle/governor, §5.2.4). X-Cell 167;
    /// *to identify*.
    pub omega: f64,
    /// k_β: rotor-hub flapping spring constant [N·m/rad]. X-Cell ≈ 54 (unconfirmed); *to identify*
    /// (paper §5.2.5: masses on the blades).
    pub k_beta: f64,
    /// τ_f: main-rotor flapping time constant \[s\]. X-Cell ≈ 0.1 (unconfirmed); *to identify*.
    pub tau_f: f64,
    /// γ: Lock number of the main blades [–]. Assumed 3.9 (ρ·a·c·R⁴/I_β with ρ = 1.225,
    /// a = 5.5/rad, c = 0.06 m, R = 0.9 m, I_β below); *to identify*.
    pub gamma: f64,
    /// I_β: blade moment of inertia about the flapping hinge [kg·m²]. Assumed 0.0675
    /// (0.25 kg blade, m R²/3 with R = 0.9 m); *to identify* (paper: from CATIA, §5.2.5).
    pub i_beta: f64,
    /// C_r: inertia about the shaft of the parts whose spin reaches the body rigidly [kg·m²]
    /// (Eq. 6). Assumed 0.01 (hub, grips, transmission; the blades' own angular momentum acts
    /// through the flapping states); *to identify*.
    pub c_r: f64,
    /// τ_s: Bell-bar time constant \[s\] (Eq. 3). Assumed 0.34 (Mettler 2003, Yamaha R-50 stabilizer
    /// bar); *to identify*.
    pub tau_s: f64,
    /// A_lon: longitudinal cyclic → main-rotor flapping gain [rad/µs] (Eq. 2). Assumed 2.0e-4
    /// (≈ 0.1 rad over a 500 µs half-throw); *to identify* (Fig. 10).
    pub a_lon: f64,
    /// B_lat: lateral cyclic → main-rotor flapping gain [rad/µs] (Eq. 2). Assumed 2.0e-4;
    /// *to identify*.
    pub b_lat: f64,
    /// C_lon: longitudinal cyclic → Bell-bar gain [rad/µs] (Eq. 3). Assumed 3.5e-4; *to identify*.
    pub c_lon: f64,
    /// D_lat: lateral cyclic → Bell-bar gain [rad/µs] (Eq. 3). Assumed 3.5e-4; *to identify*.
    pub d_lat: f64,
    /// K_c: Bell mixer gain, Bell bar c → augmented longitudinal input [µs/rad] (Eq. 4). Assumed
    /// 4000 (A_lon·K_c = 0.8, the "AC" ratio of §5.2.5); *to identify*.
    pub k_c: f64,
    /// K_d: Bell mixer gain, Bell bar d → augmented lateral input [µs/rad] (Eq. 4). Assumed 4000
    /// (B_lat·K_d = 0.8, "BD"); *to identify*.
    pub k_d: f64,
    /// Z_col: vertical acceleration per collective unit [(m/s²)/µs] (Eqs. 7, 8, 10). Derived:
    /// the paper's ground effect is "around g/3 on ground" = Z_col·Col_GE → 9.81/(3·180) ≈
    /// 0.01817; *to identify*.
    pub z_col: f64,
    /// Col_s: collective for stationary hover out of ground effect [µs offset]. Paper: 610.
    pub col_s: f64,
    /// Col_GE: ground-effect collective equivalent at ground level [µs offset]. Paper: 180.
    pub col_ge: f64,
    /// Z_GE: ground-effect decay length \[m\]. Paper: 0.5 (one blade length).
    pub z_ge: f64,
    /// NED down coordinate of the CG when the helicopter rests on its landing gear \[m\]. The
    /// ground-effect argument is z − z_ground (0 on the ground, negative in flight, as the
    /// paper's exp(z/Z_GE)). Default 0: the NED origin is the take-off point.
    pub z_ground: f64,
    /// Y_ped: lateral acceleration per tail-rotor unit [(m/s²)/µs] (§5.2.4, Y_ped > 0). Assumed
    /// 0.0038 (tail force ≈ 3.4 N balances ≈ 3.2 N·m of rotor torque at δ_peds); *to identify*.
    pub y_ped: f64,
    /// L_ped: tail-rotor lever arm behind the CG \[m\]. Paper §4.5: 0.95.
    pub l_ped: f64,
    /// Height of the tail-rotor axis above the CG \[m\]. Paper model: 0 (not modelled); X-Cell 0.08.
    pub h_tail: f64,
    /// δ_peds: mean tail-rotor control in stationary flight [µs offset] (§5.2.4); sets the main
    /// rotor's reaction torque −N_ped·δ_peds. Assumed 100; *to identify*.
    pub delta_peds: f64,
    /// τ_u,F: time constant of the unknown-force Gauss-Markov states \[s\] (§5.1). Filter tuning;
    /// assumed 1.0.
    pub tau_force: f64,
    /// τ_u,Γ: time constant of the unknown-torque Gauss-Markov states \[s\] (§5.1). Filter tuning;
    /// assumed 1.0.
    pub tau_torque: f64,
    /// Time constant with which velocity and rates are driven to zero in on-ground mode \[s\].
    /// Modelling choice: 0.1.
    pub tau_ground: f64,
    /// Neutral PWM widths \[µs\] per channel (lat, lon, col, ped, throttle): δ = pwm − neutral.
    /// Assumed [1500, 1500, 900, 1500, 1100]: 900 for the collective puts the paper's Col_s = 610
    /// at 1510 µs, mid-stick; *to identify* (the paper does not give its zero).
    pub pwm_neutral_us: [f64; N_CONTROLS],
    /// Channels whose width moves the other way (a servo mounted mirrored, a reversed pedal):
    /// δ = −(pwm − neutral) there (PX4 `PWM_MAIN_REVn`, ArduPilot `SERVOn_REVERSED`). Paper
    /// airframe: none.
    pub pwm_reversed: [bool; N_CONTROLS],
}

/// A parameter set that cannot be used (see [`Parameters::validate`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamError {
    /// The named parameter is NaN or infinite.
    NotFinite(&'static str),
    /// The named parameter must be strictly positive.
    NotPositive(&'static str),
    /// The inertia matrix is not symmetric positive definite.
    InertiaNotPositiveDefinite,
}

impl core::fmt::Display for ParamError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ParamError::NotFinite(n) => write!(f, "parameter {n} is not finite"),
            ParamError::NotPositive(n) => write!(f, "parameter {n} must be > 0"),
            ParamError::InertiaNotPositiveDefinite => {
                write!(f, "inertia matrix is not symmetric positive definite")
            }
        }
    }
}

impl std::error::Error for ParamError {}

impl Default for Parameters {
    fn default() -> Self {
        Self::paper_airframe()
    }
}

impl Parameters {
    /// The paper's airframe (values above): paper figures where published, X-Cell / assumed
    /// values marked *to identify* elsewhere.
    pub fn paper_airframe() -> Self {
        let g = 9.81;
        let col_ge = 180.0;
        Self {
            g,
            mass: 7.0 + 1.8,
            inertia: Matrix3::from_diagonal(&nalgebra::Vector3::new(0.18, 0.34, 0.28)),
            rotor_radius: 0.9,
            h: 0.235,
            x_h: 0.019,
            omega: 167.0,
            k_beta: 54.0,
            tau_f: 0.1,
            gamma: 3.9,
            i_beta: 0.0675,
            c_r: 0.01,
            tau_s: 0.34,
            a_lon: 2.0e-4,
            b_lat: 2.0e-4,
            c_lon: 3.5e-4,
            d_lat: 3.5e-4,
            k_c: 4000.0,
            k_d: 4000.0,
            z_col: g / (3.0 * col_ge),
            col_s: 610.0,
            col_ge,
            z_ge: 0.5,
            z_ground: 0.0,
            y_ped: 0.0038,
            l_ped: 0.95,
            h_tail: 0.0,
            delta_peds: 100.0,
            tau_force: 1.0,
            tau_torque: 1.0,
            tau_ground: 0.1,
            pwm_neutral_us: [1500.0, 1500.0, 900.0, 1500.0, 1100.0],
            pwm_reversed: [false; N_CONTROLS],
        }
    }

    /// +1, or −1 on a reversed channel.
    fn pwm_sign(&self, k: usize) -> f64 {
        match self.pwm_reversed.get(k) {
            Some(true) => -1.0,
            _ => 1.0,
        }
    }

    /// The control δ of channel `k` (µs offset, the model's sense) for a width \[µs\].
    pub fn delta_of_pwm(&self, k: usize, pwm_us: f64) -> f64 {
        let neutral = self.pwm_neutral_us.get(k).copied().unwrap_or(0.0);
        self.pwm_sign(k) * (pwm_us - neutral)
    }

    /// The width \[µs\] of channel `k` for a control δ (inverse of [`Self::delta_of_pwm`]).
    pub fn pwm_of_delta(&self, k: usize, delta: f64) -> f64 {
        let neutral = self.pwm_neutral_us.get(k).copied().unwrap_or(0.0);
        neutral + self.pwm_sign(k) * delta
    }

    /// The flapping cross-coupling gain (8/(γω²))·(k_β/I_β) of Eq. (2) [–] ("AB" in §5.2.5).
    pub fn flap_coupling(&self) -> f64 {
        8.0 / (self.gamma * self.omega * self.omega) * (self.k_beta / self.i_beta)
    }

    /// N_ped = −L_ped·m·Y_ped [N·m/µs] (§5.2.4).
    pub fn n_ped(&self) -> f64 {
        -self.l_ped * self.mass * self.y_ped
    }

    /// Checks that F is well defined: every value finite; m, I_β, γ, ω, Z_GE and all time
    /// constants > 0; I symmetric positive definite. `derivative` does not call this (it is
    /// branch-free); with invalid parameters its output may be NaN or infinite, never a panic.
    pub fn validate(&self) -> Result<(), ParamError> {
        let scalars: [(&'static str, f64); 31] = [
            ("g", self.g),
            ("mass", self.mass),
            ("rotor_radius", self.rotor_radius),
            ("h", self.h),
            ("x_h", self.x_h),
            ("omega", self.omega),
            ("k_beta", self.k_beta),
            ("tau_f", self.tau_f),
            ("gamma", self.gamma),
            ("i_beta", self.i_beta),
            ("c_r", self.c_r),
            ("tau_s", self.tau_s),
            ("a_lon", self.a_lon),
            ("b_lat", self.b_lat),
            ("c_lon", self.c_lon),
            ("d_lat", self.d_lat),
            ("k_c", self.k_c),
            ("k_d", self.k_d),
            ("z_col", self.z_col),
            ("col_s", self.col_s),
            ("col_ge", self.col_ge),
            ("z_ge", self.z_ge),
            ("z_ground", self.z_ground),
            ("y_ped", self.y_ped),
            ("l_ped", self.l_ped),
            ("h_tail", self.h_tail),
            ("delta_peds", self.delta_peds),
            ("tau_force", self.tau_force),
            ("tau_torque", self.tau_torque),
            ("tau_ground", self.tau_ground),
            ("pwm_neutral_us", self.pwm_neutral_us.iter().sum::<f64>()),
        ];
        for (name, v) in scalars {
            if !v.is_finite() {
                return Err(ParamError::NotFinite(name));
            }
        }
        if !self.inertia.iter().all(|v| v.is_finite()) {
            return Err(ParamError::NotFinite("inertia"));
        }
        let positive = [
            ("mass", self.mass),
            ("omega", self.omega),
            ("gamma", self.gamma),
            ("i_beta", self.i_beta),
            ("z_ge", self.z_ge),
            ("tau_f", self.tau_f),
            ("tau_s", self.tau_s),
            ("tau_force", self.tau_force),
            ("tau_torque", self.tau_torque),
            ("tau_ground", self.tau_ground),
        ];
        for (name, v) in positive {
            if v <= 0.0 {
                return Err(ParamError::NotPositive(name));
            }
        }
        let i = &self.inertia;
        let symmetric = (i - i.transpose()).amax() <= 1e-12 * i.amax();
        if !symmetric || i.cholesky().is_none() {
            return Err(ParamError::InertiaNotPositiveDefinite);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_airframe_values() {
        let p = Parameters::paper_airframe();
        assert_eq!(p.validate(), Ok(()));
        assert_eq!(p.mass, 8.8);
        assert_eq!(
            (p.col_s, p.col_ge, p.z_ge, p.l_ped, p.x_h),
            (610.0, 180.0, 0.5, 0.95, 0.019)
        );
        // Ground effect on the ground = Z_col·Col_GE = g/3 (paper §5.2.3).
        assert!((p.z_col * p.col_ge - p.g / 3.0).abs() < 1e-12);
        // AB = 8/(3.9·167²)·(54/0.0675) = 8/108 767.1 · 800 = 0.058841…
        assert!((p.flap_coupling() - 8.0 / (3.9 * 27_889.0) * 800.0).abs() < 1e-12);
        // N_ped = −0.95·8.8·0.0038 = −0.031768 N·m/µs.
        assert!((p.n_ped() + 0.031_768).abs() < 1e-12);
    }

    #[test]
    fn validate_rejects_bad_sets() {
        let mut p = Parameters::paper_airframe();
        p.tau_f = 0.0;
        assert_eq!(p.validate(), Err(ParamError::NotPositive("tau_f")));
        let mut p = Parameters::paper_airframe();
        p.h = f64::NAN;
        assert_eq!(p.validate(), Err(ParamError::NotFinite("h")));
        let mut p = Parameters::paper_airframe();
        p.inertia[(0, 0)] = -1.0;
        assert_eq!(p.validate(), Err(ParamError::InertiaNotPositiveDefinite));
        let mut p = Parameters::paper_airframe();
        p.inertia[(0, 2)] = 0.01;
        assert_eq!(p.validate(), Err(ParamError::InertiaNotPositiveDefinite));
        assert!(!ParamError::NotPositive("x").to_string().is_empty());
    }
}
