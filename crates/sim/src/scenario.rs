//! The flight scenarios of `heli-sim fly`.
//!
//! | name | who flies | what happens |
//! |---|---|---|
//! | `hover` | the daemon (LQR) | take-off from the origin to the configured hover point, hold it in a 20 km/h gusty wind |
//! | `forward` | a pilot (manual mode) | take-off, forward flight north at 8 m/s with a 5 m climb and descent, deceleration, hover |
//! | `gps-degraded` | a pilot | as `forward`, the GPS thinned to 0.1 Hz from 30 s (the paper's test) |
//! | `gyro-failure` | a pilot | as `forward`, the three gyro channels read 0 from 60 s (in the cruise) |
//! | `baro-failure` | a pilot | as `forward`, the barometer's words stuck from 60 s |
//! | `takeoff-landing` | a pilot | on the gear, climb to 3 m (through ground effect), hover, land, idle |
//!
//! Every flight starts with [`ENGAGE_S`] on the skids, everything powered and the filters running (as
//! before any real flight: every estimator initialises and aligns there; PX4's EKF2 needs several
//! seconds, and 10 s of good GPS before it uses it); then the pilot takes off, or flips the mode
//! switch to autonomous.
//!
//! The sensor-failure scenarios are the paper's experiments (§5.3.1), which degrade the sensors of a
//! flight and compare the estimates: a pilot flies them (the forward flight: take-off, acceleration,
//! cruise at 8 m/s, deceleration, hover), so the flight does not depend on the estimate and every
//! estimator — both process models, PX4's EKF2 — is judged on the same flight.
//! The manual scenarios' pilot is a *skilled pilot model*: an LQR hover controller on the **true**
//! state (with the nominal parameters — a pilot knows the airframe no better than the filter) that
//! tracks a moving target; its stick widths go to the MCU as the captured pilot PWM, the mode switch
//! says manual, and the MCU passes them to the servos.

use heli_control::{ControlOutput, HoverController, HoverPoint, Limits, Weights};
use heli_model::state::State23;
use heli_model::Parameters;
use nalgebra::Vector3;

use crate::airframe::Airframe;
use crate::sensors::discrete::Pilot;
use crate::sensors::{
    BaroFailure, BaroFailureMode, GpsThinning, GyroFailure, GyroFailureMode, SensorsConfig, Window,
};
use crate::truth::{Initial, Truth, TruthConfig};
use crate::world::World;

/// A flight scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scenario {
    /// Autonomous hover in gusty wind.
    Hover,
    /// Manual forward flight.
    Forward,
    /// Hover with the GPS at 0.1 Hz.
    GpsDegraded,
    /// Hover, gyro channels lost mid-flight.
    GyroFailure,
    /// Hover, barometer failed mid-flight.
    BaroFailure,
    /// Manual take-off, hover and landing.
    TakeoffLanding,
    /// A pilot's identification flight (issue 13): hops to hovers at 4, 2, 1, 0.6 and 0.3 m, each
    /// with slow height oscillations that move the collective, landing between them; in the first
    /// hop, doublets on the lateral, longitudinal and pedal sticks at 1.8 m and two slow pirouettes
    /// (a nose-in and a tail-in circle) at 1.8 m.
    Identification,
}

/// What a scenario sets up.
pub struct Setup {
    /// The truth.
    pub truth: TruthConfig,
    /// The sensors.
    pub sensors: SensorsConfig,
    /// The pilot (mode switch and sticks).
    pub pilot: Option<Box<dyn Pilot>>,
    /// Where the daemon hovers, NED (for the hover metrics), if it flies.
    pub hover_point: Option<[f64; 3]>,
    /// Where, when and facing which way the flight starts.
    pub world: World,
    /// The flown airframe (the truth's nominal).
    pub airframe: Airframe,
    /// The magnetometer calibration the simulated user flew before this flight and put in the
    /// daemon's configuration: the true hard iron within a calibration's residual
    /// ([`MAG_CALIBRATION_RESIDUAL_UT`]).
    pub mag_calibration: heli_config::MagCalibration,
}

/// Hard-iron offset of the simulated installations, µT per body axis (uniform ±): what a mounting
/// near servos and a battery gives.
pub const MAG_HARD_IRON_UT: f64 = 1.0;

/// 1σ per axis of what a calibration flight leaves of the hard iron, µT (an ellipsoid fit over a
/// few rotations, against the HMR2300's 0.05 µT noise: ArduPilot's MagFit reports residuals of this
/// order).
pub const MAG_CALIBRATION_RESIDUAL_UT: f64 = 0.05;

/// RNG stream of the installation draw.
const INSTALLATION_STREAM: u64 = 0x4_0000;

/// Mode-switch pulse that lets the daemon fly (the MCU's threshold is 1500 µs).
pub const MODE_AUTONOMOUS_US: u16 = 1900;
/// Mode-switch pulse that keeps the pilot in command.
pub const MODE_MANUAL_US: u16 = 1100;

impl Scenario {
    /// Every scenario.
    pub const ALL: [Scenario; 7] = [
        Scenario::Hover,
        Scenario::Forward,
        Scenario::GpsDegraded,
        Scenario::GyroFailure,
        Scenario::BaroFailure,
        Scenario::TakeoffLanding,
        Scenario::Identification,
    ];

    /// The command-line name.
    pub const fn name(self) -> &'static str {
        match self {
            Scenario::Hover => "hover",
            Scenario::Forward => "forward",
            Scenario::GpsDegraded => "gps-degraded",
            Scenario::GyroFailure => "gyro-failure",
            Scenario::BaroFailure => "baro-failure",
            Scenario::TakeoffLanding => "takeoff-landing",
            Scenario::Identification => "identification",
        }
    }

    /// The scenario with this name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Default duration, s.
    pub const fn default_duration_s(self) -> f64 {
        match self {
            Scenario::Hover => 300.0,
            Scenario::Forward => 150.0,
            Scenario::GpsDegraded => 180.0,
            Scenario::GyroFailure | Scenario::BaroFailure => 150.0,
            Scenario::TakeoffLanding => 90.0,
            Scenario::Identification => IDENTIFICATION_DURATION_S,
        }
    }

    /// The truth, sensors and pilot of this scenario, in the world of the seed ([`World::draw`])
    /// with the seed's airframe ([`Airframe::draw`]).
    pub fn setup(self, seed: u64) -> Setup {
        self.setup_in(seed, World::draw(seed), Airframe::draw(seed))
    }

    /// The truth, sensors and pilot of this scenario in `world`, flying `airframe`.
    pub fn setup_in(self, seed: u64, world: World, airframe: Airframe) -> Setup {
        let nominal = airframe.nominal;
        let truth = TruthConfig {
            seed,
            nominal,
            initial: Initial::OnGround {
                north_east_m: [0.0, 0.0],
                yaw_rad: world.heading_rad,
            },
            ..TruthConfig::default()
        };
        let mut sensors = SensorsConfig::default();
        // The paper's world flies the paper's installation as its authors identified and
        // configured it (delays as configured, no soft iron); every other world draws its own.
        let paper_world = world == World::paper();
        if !paper_world {
            sensors.draw_installation(seed);
        }
        sensors.gps.origin = world.site;
        sensors.gps.week = world.start.week as i16;
        sensors.gps.tow_start_s = world.start.tow_s;
        sensors.imu.earth_field_ned_ut = world.field_ned_ut;
        sensors.mag.earth_field_ned_ut = world.field_ned_ut;
        sensors.baro.ground_elevation_m = world.site[2];
        let mut rng = crate::rng::Rng::stream(seed, INSTALLATION_STREAM);
        let hard_iron: [f64; 3] =
            core::array::from_fn(|_| rng.uniform_in(-MAG_HARD_IRON_UT, MAG_HARD_IRON_UT));
        sensors.mag.hard_iron_ut = hard_iron;
        let residual = rng.normal3([MAG_CALIBRATION_RESIDUAL_UT; 3]);
        let mag_calibration = heli_config::MagCalibration {
            hard_iron_t: (nalgebra::Vector3::from(hard_iron) + nalgebra::Vector3::from(residual))
                * 1e-6,
            soft_iron: if paper_world {
                nalgebra::Matrix3::identity()
            } else {
                sensors.calibrated_soft_iron(seed)
            },
        };
        let hover = [0.0, 0.0, -3.0];
        let pilot_flies = |sensors: SensorsConfig, path: Path| Setup {
            truth,
            sensors,
            pilot: SkilledPilot::new(path, world.heading_rad, &nominal)
                .map(|p| Box::new(p) as Box<dyn Pilot>),
            hover_point: None,
            world,
            airframe,
            mag_calibration,
        };
        match self {
            Scenario::Hover => Setup {
                truth,
                sensors,
                pilot: Some(Box::new(ConstantPilot {
                    widths: trim_widths(&nominal, MODE_AUTONOMOUS_US),
                    engage_s: ENGAGE_S,
                })),
                hover_point: Some(hover),
                world,
                airframe,
                mag_calibration,
            },
            Scenario::GpsDegraded => {
                sensors.gps.thinning = Some(GpsThinning {
                    from_s: 30.0,
                    period_s: 10.0,
                });
                pilot_flies(sensors, forward_path)
            }
            Scenario::GyroFailure => {
                sensors.imu.gyro_failures.push(GyroFailure {
                    window: Window {
                        start_s: 60.0,
                        end_s: f64::INFINITY,
                    },
                    axes: [true; 3],
                    mode: GyroFailureMode::Zero,
                });
                pilot_flies(sensors, forward_path)
            }
            Scenario::BaroFailure => {
                sensors.baro.failures.push(BaroFailure {
                    window: Window {
                        start_s: 60.0,
                        end_s: f64::INFINITY,
                    },
                    mode: BaroFailureMode::Stuck,
                });
                pilot_flies(sensors, forward_path)
            }
            Scenario::Forward => pilot_flies(sensors, forward_path),
            Scenario::TakeoffLanding => pilot_flies(sensors, takeoff_landing_path),
            Scenario::Identification => Setup {
                // An identification flight is flown on a calm day (docs/identification.md): in
                // 20 km/h of gusts the pilot's collective answers the gusts as much as the
                // deliberate moves, and a regression cannot tell them apart (Z_col 8 % low).
                truth: TruthConfig {
                    wind: crate::wind::WindConfig {
                        speed_mps: IDENTIFICATION_WIND_MPS,
                        ..truth.wind
                    },
                    ..truth
                },
                pilot: SkilledPilot::new(identification_path, world.heading_rad, &nominal).map(
                    |p| {
                        Box::new(p.with_plan(identification_yaw, identification_sticks))
                            as Box<dyn Pilot>
                    },
                ),
                ..pilot_flies(sensors, identification_path)
            },
        }
    }
}

/// Time on the skids before the flight, s: the pilot takes off, or hands over to the autopilot, then.
pub const ENGAGE_S: f64 = 12.0;

/// Where the pilot keeps the helicopter before [`ENGAGE_S`]: 0.3 m below the gear, i.e. collective
/// down, on the ground.
const ON_THE_GEAR_D_M: f64 = 0.3;

/// Sticks at the nominal neutral widths (collective at its zero: no lift); the mode switch at manual
/// until `engage_s`, then at `widths`' mode.
struct ConstantPilot {
    widths: [u16; 6],
    engage_s: f64,
}

impl Pilot for ConstantPilot {
    fn widths_us(&mut self, t_s: f64, _truth: &Truth) -> [u16; 6] {
        let mut w = self.widths;
        if t_s < self.engage_s {
            w[5] = MODE_MANUAL_US;
        }
        w
    }
}

fn trim_widths(airframe: &Parameters, mode_us: u16) -> [u16; 6] {
    let n = airframe.pwm_neutral_us;
    [
        n[0] as u16,
        n[1] as u16,
        n[2] as u16,
        n[3] as u16,
        n[4] as u16,
        mode_us,
    ]
}

/// The safety pilot of an autonomous flight with a frame gap ([`crate::flight::FrameGap`]): the
/// hover scenario's sticks (trim, collective down; the mode switch at manual until [`ENGAGE_S`],
/// then at autonomous) until `from_s`, the gap's start, so that the flight is the scenario's until
/// then; from `from_s` on the sticks of a skilled pilot holding the helicopter where it was at
/// `from_s` (where he caught it), facing `yaw_rad` (the daemon's hover heading), on the true
/// state, the mode switch at autonomous. The MCU passes those sticks to the servos only while it is in failsafe (no command
/// from the daemon, or the daemon asking for it): the helicopter stays where the daemon can take
/// it back. `None` if the airframe's hover controller cannot be designed.
pub fn safety_pilot(
    heading_rad: f64,
    airframe: &Parameters,
    from_s: f64,
) -> Option<Box<dyn Pilot>> {
    let holding = SkilledPilot::new(hover_path, heading_rad, airframe)?;
    Some(Box::new(SafetyPilot {
        before: ConstantPilot {
            widths: trim_widths(airframe, MODE_AUTONOMOUS_US),
            engage_s: ENGAGE_S,
        },
        holding,
        from_s,
        caught: false,
    }))
}

struct SafetyPilot {
    before: ConstantPilot,
    holding: SkilledPilot,
    from_s: f64,
    /// The hold point is set (at the first call from `from_s` on).
    caught: bool,
}

impl Pilot for SafetyPilot {
    fn widths_us(&mut self, t_s: f64, truth: &Truth) -> [u16; 6] {
        if t_s < self.from_s.max(ENGAGE_S) {
            return self.before.widths_us(t_s, truth);
        }
        if !self.caught {
            self.caught = true;
            let (target, _, _) = (self.holding.path)(t_s);
            self.holding.offset_ned = truth.position_ned() - self.holding.heading * target;
        }
        let mut w = self.holding.widths_us(t_s, truth);
        w[5] = MODE_AUTONOMOUS_US;
        w
    }
}

/// The safety pilot's path: the hover point (moved to where he caught the helicopter).
fn hover_path(_t_s: f64) -> (Vector3<f64>, Vector3<f64>, bool) {
    (Vector3::new(0.0, 0.0, -3.0), Vector3::zeros(), false)
}

/// Target of the pilot at time t: (NED position, NED velocity, land-and-idle).
type Path = fn(f64) -> (Vector3<f64>, Vector3<f64>, bool);

fn forward_path(t_s: f64) -> (Vector3<f64>, Vector3<f64>, bool) {
    if t_s < ENGAGE_S {
        return (
            Vector3::new(0.0, 0.0, ON_THE_GEAR_D_M),
            Vector3::zeros(),
            true,
        );
    }
    // From the take-off: 0-20 s: take-off and hover 5 m up; 20-36 s: accelerate north at 0.5 m/s²
    // to 8 m/s; 36-60 s: cruise; 60-76 s: decelerate; then hover there. A pilot does not step the
    // speed. (From the start of the flight: 12 s later.)
    let t = t_s - ENGAGE_S;
    let (accel, cruise) = (0.5, 8.0);
    let ramp = cruise / accel; // 16 s
    let (t1, t2, t3) = (20.0, 20.0 + ramp, 60.0);
    let t4 = t3 + ramp;
    let (n, vn) = if t < t1 {
        (0.0, 0.0)
    } else if t < t2 {
        let dt = t - t1;
        (0.5 * accel * dt * dt, accel * dt)
    } else if t < t3 {
        (0.5 * accel * ramp * ramp + cruise * (t - t2), cruise)
    } else if t < t4 {
        let dt = t - t3;
        (
            0.5 * accel * ramp * ramp + cruise * (t3 - t2) + cruise * dt - 0.5 * accel * dt * dt,
            cruise - accel * dt,
        )
    } else {
        (accel * ramp * ramp + cruise * (t3 - t2), 0.0)
    };
    // Height: 5 m, climbing at 0.5 m/s to 10 m over 50-60 s (in the cruise, after the failures of
    // the sensor-failure scenarios: a stuck barometer shows), down again over 80-90 s.
    let (d, vd) = if t < 50.0 {
        (-5.0, 0.0)
    } else if t < 60.0 {
        (-5.0 - 0.5 * (t - 50.0), -0.5)
    } else if t < 80.0 {
        (-10.0, 0.0)
    } else if t < 90.0 {
        (-10.0 + 0.5 * (t - 80.0), 0.5)
    } else {
        (-5.0, 0.0)
    };
    (Vector3::new(n, 0.0, d), Vector3::new(vn, 0.0, vd), false)
}

fn takeoff_landing_path(t_s: f64) -> (Vector3<f64>, Vector3<f64>, bool) {
    // On the gear until ENGAGE_S; climb at 0.5 m/s to 3 m; hover 39 s; descend at 0.3 m/s; idle.
    let (t0, t_land) = (ENGAGE_S, ENGAGE_S + 45.0);
    let gear = ON_THE_GEAR_D_M;
    let z = if t_s < t0 {
        gear
    } else if t_s < t0 + 6.0 {
        -0.5 * (t_s - t0)
    } else if t_s < t_land {
        -3.0
    } else {
        (-3.0 + 0.3 * (t_s - t_land)).min(gear)
    };
    let vz = if (t0..t0 + 6.0).contains(&t_s) {
        -0.5
    } else if t_s >= t_land && z < gear {
        0.3
    } else {
        0.0
    };
    (
        Vector3::new(0.0, 0.0, z),
        Vector3::new(0.0, 0.0, vz),
        t_s < t0 || (t_s > t_land && z >= gear - 0.01),
    )
}

/// The identification flight: one hop per height (m above the take-off point), each a climb at
/// 0.5 m/s, [`IDENTIFICATION_HOVER_S`] of hover with the height oscillating (so the collective
/// moves), a descent at 0.3 m/s and [`IDENTIFICATION_GROUND_S`] on the skids. A touchdown between
/// hovers tells the identification where the ground is (the height estimate drifts by tenths of
/// a metre over a minute, as much as the ground effect's decay length).
///
/// The first hop (4 m) goes on after its hover with the **stick doublets** at 1.8 m
/// ([`IDENTIFICATION_DOUBLETS`] on the lateral, the longitudinal and the pedal stick, in that order;
/// the pilot holds the position between them), then the **pirouettes** at the same height
/// ([`IDENTIFICATION_PIROUETTE_S`] each): a nose-in circle of [`IDENTIFICATION_CIRCLE_M`] radius
/// (the nose towards the centre, the heading turning 360°, the helicopter pitched towards the
/// centre by the centripetal acceleration, up to ~12°), a half turn in place, the same circle
/// tail-in (pitched the other way), a half turn back. Then it lands and the other hops follow.
const IDENTIFICATION_HEIGHTS_M: [f64; 5] = [4.0, 2.0, 1.0, 0.6, 0.3];
/// The identification flight's mean wind, m/s (7 km/h; the turbulence's intensities scale with it).
const IDENTIFICATION_WIND_MPS: f64 = 2.0;
/// Length of each hover, s.
const IDENTIFICATION_HOVER_S: f64 = 10.0;
/// Period of the height oscillation in a hover, s.
const IDENTIFICATION_PERIOD_S: f64 = 3.0;
/// Time on the skids between hops, s.
const IDENTIFICATION_GROUND_S: f64 = 3.0;
/// The doublets of each stick, (amplitude µs of δ, half-length s): a doublet is +amplitude for the
/// half-length, −amplitude for as long, then [`IDENTIFICATION_RECOVERY_S`] with the stick back.
/// Open loop: on the doublet's axis the pilot holds his own stick where it was when the doublet
/// started and corrects again after it (a pilot who corrects through a doublet makes the cyclic
/// feedback of the rates, and the rotor's time constants cannot be told apart:
/// docs/identification.md). Short, medium and long: the short ones excite
/// the flapping (τ_f ~ 0.05-0.12 s), the long ones the Bell bar (τ_s ~ 0.3 s) and, on the pedal,
/// the tail gyro's rate loop.
pub const IDENTIFICATION_DOUBLETS: [(f64, f64); 3] = [(100.0, 0.3), (80.0, 0.6), (60.0, 1.0)];
/// The pedal's doublets scale (its yaw response is the strongest).
const IDENTIFICATION_PEDAL_SCALE: f64 = 0.4;
/// Time after each doublet, s.
const IDENTIFICATION_RECOVERY_S: f64 = 2.5;
/// Height of the doublets, m: well below the vertical fit's first stage (2.5 m,
/// `heli_ident::vertical`; the height estimate is off by up to 0.5 m), whose rows the doublets'
/// tilts and the pilot's collective corrections to them would disturb (measured: Col_s moved out
/// of its interval on seed 2 with the doublets at 4 m, on seed 1 with them at 2.4 m).
const IDENTIFICATION_DOUBLET_M: f64 = 1.8;
/// Height of the pirouettes, m.
const IDENTIFICATION_PIROUETTE_M: f64 = 1.8;
/// Radius of the pirouettes' circle, m.
const IDENTIFICATION_CIRCLE_M: f64 = 5.0;
/// Length of one pirouette (one circle, 360° of heading), s.
const IDENTIFICATION_PIROUETTE_S: f64 = 20.0;
/// Length of a half turn in place between the pirouettes, s.
const IDENTIFICATION_HALF_TURN_S: f64 = 5.0;
/// The whole flight, s (engage, the five hops with the doublets and the pirouettes in the first,
/// a few seconds on the skids at the end).
pub const IDENTIFICATION_DURATION_S: f64 = 220.0;

/// Length of the doublet block, s.
fn doublets_s() -> f64 {
    3.0 * IDENTIFICATION_DOUBLETS
        .iter()
        .map(|(_, half)| 2.0 * half + IDENTIFICATION_RECOVERY_S)
        .sum::<f64>()
}

/// Length of the pirouette block, s.
fn pirouettes_s() -> f64 {
    2.0 * (IDENTIFICATION_PIROUETTE_S + IDENTIFICATION_HALF_TURN_S)
}

/// A smooth 0 → 1 over x in [0, 1] with zero rate at both ends (x − sin(2πx)/2π), and its rate.
fn smooth(x: f64) -> (f64, f64) {
    let x = x.clamp(0.0, 1.0);
    let w = std::f64::consts::TAU;
    (x - (w * x).sin() / w, 1.0 - (w * x).cos())
}

/// Where the flight is in the first hop's manoeuvres.
enum Phase {
    /// Doublets: time since the block started, s.
    Doublets(f64),
    /// Pirouettes: time since the block started, s.
    Pirouettes(f64),
    /// Elsewhere.
    None,
}

/// The phase at flight time `t_s`.
fn identification_phase(t_s: f64) -> Phase {
    let h = IDENTIFICATION_HEIGHTS_M[0];
    let t0 = ENGAGE_S + h / 0.5 + IDENTIFICATION_HOVER_S + (h - IDENTIFICATION_DOUBLET_M) / 0.3;
    let t1 = t0 + doublets_s();
    let t2 = t1 + (IDENTIFICATION_DOUBLET_M - IDENTIFICATION_PIROUETTE_M) / 0.3;
    let t3 = t2 + pirouettes_s();
    if (t0..t1).contains(&t_s) {
        Phase::Doublets(t_s - t0)
    } else if (t2..t3).contains(&t_s) {
        Phase::Pirouettes(t_s - t2)
    } else {
        Phase::None
    }
}

/// The pirouettes at `t` s into their block: (angle φ along the circle, its rate; the heading
/// relative to the one on the skids, its rate).
fn pirouette(t: f64) -> (f64, f64, f64, f64) {
    let (tp, th) = (IDENTIFICATION_PIROUETTE_S, IDENTIFICATION_HALF_TURN_S);
    let pi = std::f64::consts::PI;
    let tau = std::f64::consts::TAU;
    if t < tp {
        // Nose in: the heading is the angle along the circle.
        let (s, ds) = smooth(t / tp);
        (tau * s, tau * ds / tp, tau * s, tau * ds / tp)
    } else if t < tp + th {
        let (s, ds) = smooth((t - tp) / th);
        (0.0, 0.0, pi * s, pi * ds / th)
    } else if t < 2.0 * tp + th {
        // Tail in: the heading is the angle plus a half turn.
        let (s, ds) = smooth((t - tp - th) / tp);
        (tau * s, tau * ds / tp, pi + tau * s, tau * ds / tp)
    } else {
        let (s, ds) = smooth((t - 2.0 * tp - th) / th);
        (0.0, 0.0, pi + pi * s, pi * ds / th)
    }
}

fn identification_path(t_s: f64) -> (Vector3<f64>, Vector3<f64>, bool) {
    let gear = ON_THE_GEAR_D_M;
    let on_gear = (Vector3::new(0.0, 0.0, gear), Vector3::zeros(), true);
    if t_s < ENGAGE_S {
        return on_gear;
    }
    let mut t = t_s - ENGAGE_S;
    for (k, h) in IDENTIFICATION_HEIGHTS_M.into_iter().enumerate() {
        let (climb, descend) = (h / 0.5, h / 0.3);
        if t < climb {
            return ramp(0.5 * t, 0.5);
        }
        t -= climb;
        if t < IDENTIFICATION_HOVER_S {
            // ±a fifth of the height (at most 0.3 m) around it.
            let a = (0.2 * h).min(0.3);
            let w = std::f64::consts::TAU / IDENTIFICATION_PERIOD_S;
            return ramp(h + a * (w * t).sin(), a * w * (w * t).cos());
        }
        t -= IDENTIFICATION_HOVER_S;
        let mut h_from = h;
        if k == 0 {
            // Down to the doublets' height, the doublets, down to the pirouettes'.
            let to_doublets = (h - IDENTIFICATION_DOUBLET_M) / 0.3;
            if t < to_doublets {
                return ramp(h - 0.3 * t, -0.3);
            }
            t -= to_doublets;
            if t < doublets_s() {
                return ramp(IDENTIFICATION_DOUBLET_M, 0.0);
            }
            t -= doublets_s();
            let down = (IDENTIFICATION_DOUBLET_M - IDENTIFICATION_PIROUETTE_M) / 0.3;
            if t < down {
                return ramp(IDENTIFICATION_DOUBLET_M - 0.3 * t, -0.3);
            }
            t -= down;
            if t < pirouettes_s() {
                let (phi, dphi, _, _) = pirouette(t);
                let r = IDENTIFICATION_CIRCLE_M;
                // The circle's centre is ahead of the hover point; φ = 0 is the hover point.
                let (x, y) = (r * (1.0 - phi.cos()), -r * phi.sin());
                let (vx, vy) = (r * phi.sin() * dphi, -r * phi.cos() * dphi);
                let d = -IDENTIFICATION_PIROUETTE_M;
                return (Vector3::new(x, y, d), Vector3::new(vx, vy, 0.0), false);
            }
            t -= pirouettes_s();
            h_from = IDENTIFICATION_PIROUETTE_M;
        }
        let descend = if k == 0 { h_from / 0.3 } else { descend };
        if t < descend {
            return ramp(h_from - 0.3 * t, -0.3);
        }
        t -= descend;
        if t < IDENTIFICATION_GROUND_S {
            return on_gear;
        }
        t -= IDENTIFICATION_GROUND_S;
    }
    on_gear
}

/// The identification flight's heading relative to the one on the skids, and its rate: the
/// pirouettes' (zero elsewhere).
fn identification_yaw(t_s: f64) -> (f64, f64) {
    match identification_phase(t_s) {
        Phase::Pirouettes(t) => {
            let (_, _, psi, dpsi) = pirouette(t);
            (psi, dpsi)
        }
        _ => (0.0, 0.0),
    }
}

/// The doublets the pilot adds to his sticks, δ µs (lat, lon, col, ped), in the model's sense.
fn identification_sticks(t_s: f64) -> [f64; 4] {
    let Phase::Doublets(mut t) = identification_phase(t_s) else {
        return [0.0; 4];
    };
    for axis in [0usize, 1, 3] {
        for (amplitude, half) in IDENTIFICATION_DOUBLETS {
            let amplitude = if axis == 3 {
                amplitude * IDENTIFICATION_PEDAL_SCALE
            } else {
                amplitude
            };
            let mut out = [0.0; 4];
            if t < half {
                out[axis] = amplitude;
                return out;
            }
            if t < 2.0 * half {
                out[axis] = -amplitude;
                return out;
            }
            t -= 2.0 * half + IDENTIFICATION_RECOVERY_S;
            if t < 0.0 {
                return out;
            }
        }
    }
    [0.0; 4]
}

/// The pilot's target at `height_m` above the take-off point, climbing at `up_mps`.
fn ramp(height_m: f64, up_mps: f64) -> (Vector3<f64>, Vector3<f64>, bool) {
    (
        Vector3::new(0.0, 0.0, -height_m),
        Vector3::new(0.0, 0.0, -up_mps),
        false,
    )
}

/// A pilot model: LQR on the true state tracking a moving target (see the module documentation).
/// The paths are flown along the helicopter's heading on the skids (forward is where its nose
/// points), and the pilot holds that heading.
pub struct SkilledPilot {
    controller: HoverController,
    hover: Vector3<f64>,
    path: Path,
    /// The path's frame (north = the heading on the skids) to NED.
    heading: nalgebra::Rotation3<f64>,
    /// Added to the path's target, NED (the safety pilot's: where he caught the helicopter).
    offset_ned: Vector3<f64>,
    last_t_s: Option<f64>,
    last: [u16; 6],
    /// The heading target relative to the heading on the skids, and its rate (rad, rad/s).
    yaw: fn(f64) -> (f64, f64),
    /// Stick inputs added to the controller's, δ µs (lat, lon, col, ped) in the model's sense.
    sticks: fn(f64) -> [f64; 4],
    /// The airframe as the pilot knows it (its channels' senses).
    airframe: Parameters,
    /// Per axis, the δ the pilot holds during a doublet (his own stick when it started).
    held: [Option<f64>; 4],
}

/// No heading change.
fn no_yaw(_t_s: f64) -> (f64, f64) {
    (0.0, 0.0)
}

/// No added stick inputs.
fn no_sticks(_t_s: f64) -> [f64; 4] {
    [0.0; 4]
}

impl SkilledPilot {
    /// The pilot turning to `yaw(t)` (relative to the heading on the skids) and adding
    /// `sticks(t)` to his sticks (the identification flight's pirouettes and doublets).
    fn with_plan(self, yaw: fn(f64) -> (f64, f64), sticks: fn(f64) -> [f64; 4]) -> Self {
        Self {
            yaw,
            sticks,
            ..self
        }
    }

    fn new(path: Path, heading_rad: f64, airframe: &Parameters) -> Option<Self> {
        let hover = Vector3::new(0.0, 0.0, -3.0);
        // A pilot has no sanity gate: the envelope is wide open.
        let limits = Limits {
            max_position_error_m: 1e4,
            max_speed_m_s: 50.0,
            max_tilt_rad: 1.4,
            max_rate_rad_s: 20.0,
            ..Limits::default()
        }
        .for_airframe(airframe);
        let controller = HoverController::new(
            *airframe,
            Weights::default(),
            limits,
            HoverPoint {
                position_ned: hover,
                yaw_rad: heading_rad,
            },
        )
        .ok()?;
        Some(Self {
            controller,
            hover,
            path,
            heading: nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), heading_rad),
            offset_ned: Vector3::zeros(),
            last_t_s: None,
            last: trim_widths(airframe, MODE_MANUAL_US),
            yaw: no_yaw,
            sticks: no_sticks,
            airframe: *airframe,
            held: [None; 4],
        })
    }
}

impl Pilot for SkilledPilot {
    fn widths_us(&mut self, t_s: f64, truth: &Truth) -> [u16; 6] {
        let dt = self.last_t_s.map_or(0.02, |last| (t_s - last).max(1e-3));
        self.last_t_s = Some(t_s);
        let (target, target_vel, idle) = (self.path)(t_s);
        let (target, target_vel) = (
            self.heading * target + self.offset_ned,
            self.heading * target_vel,
        );
        // The controller holds its hover point and heading: show it the state relative to the
        // moving target, turned by the heading target (the dynamics do not depend on the heading).
        let (dpsi, dpsi_rate) = (self.yaw)(t_s);
        let turn = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -dpsi);
        let mut x: State23 = *truth.state();
        let rel = turn * (truth.position_ned() - target) + self.hover;
        x.set_position(rel);
        let attitude = turn * truth.attitude();
        x.set_quaternion(attitude);
        let v_rel_ned = turn * (truth.velocity_ned() - target_vel);
        x.set_velocity_body(attitude.inverse() * v_rel_ned);
        let rates = truth.body_rates() - truth.attitude().inverse() * Vector3::z() * dpsi_rate;
        x.set_rates(rates);
        self.controller.set_on_ground(idle && truth.on_ground());
        if let ControlOutput::Command { pwm_us, .. } = self.controller.command(&x, true, dt) {
            let added = (self.sticks)(t_s);
            let mut w = [0u16; 6];
            for (k, slot) in w.iter_mut().enumerate().take(5) {
                let mut width = f64::from(pwm_us[k]);
                if k < 4 && added[k] != 0.0 {
                    // An open-loop doublet: on its axis the pilot holds his stick where it was
                    // when it started (the doublet on top), and corrects again after it.
                    let own = *self.held[k].get_or_insert(self.airframe.delta_of_pwm(k, width));
                    width = self
                        .airframe
                        .pwm_of_delta(k, own + added[k])
                        .clamp(1000.0, 2000.0);
                } else if k < 4 {
                    self.held[k] = None;
                }
                *slot = width.round() as u16;
            }
            w[5] = MODE_MANUAL_US;
            self.last = w;
        }
        self.last
    }
}
