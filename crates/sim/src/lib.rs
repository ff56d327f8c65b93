//! Software-in-the-loop simulator of the helicopter of Bristeau et al. (2010): the truth and the
//! sensors (library part; the closed loop and the CLI live elsewhere).
//!
//! * [`truth`]: the flight-dynamics model of `heli-model` with its own, perturbed parameters,
//!   integrated by RK4 at 1 kHz, with servos, the tail gyro, wind + Dryden turbulence as a drag
//!   force, and the landing-gear contact ([`Truth`]).
//! * [`sensors`]: the 3DM-GX1, u-blox NAV-SOL, HMR2300 and MS5534 models, the landing switches and
//!   the pilot's PWM, each emitting the vendor's real byte stream as [`Chunk`]s stamped with the true
//!   time of their first byte ([`Sensors::poll`]), with failure injections.
//! * [`wind`]: mean wind, Dryden turbulence (MIL-F-8785C low altitude) and fuselage drag.
//! * [`airframe`]: the flown airframe, from a family of classes with varied channel conventions.
//! * [`world`]: the site, date, true magnetic field and heading on the skids, drawn from the seed.
//! * [`rng`]: the seeded generator (xoshiro256**, Box-Muller) and Gauss-Markov processes. Everything
//!   is deterministic for a seed.
//!
//! * [`peer`]: PX4's EKF2 fed the same decoded measurements, the flight's third column (feature
//!   `px4`).
//!
//! See `docs/simulation.md` for every model and parameter.
#![deny(missing_docs)]

pub mod airframe;
pub mod campaign;
pub mod compare;
pub mod flight;
pub mod output;
pub mod peer;
pub mod reference;
pub mod replay;
pub mod rng;
pub mod scenario;
pub mod sensors;
pub mod truth;
pub mod wind;
pub mod world;

pub use airframe::{Airframe, AirframeClass};
pub use sensors::{Chunk, ChunkSource, Sensors, SensorsConfig, Window};
pub use truth::{Initial, Tolerances, Truth, TruthConfig, TruthError};
pub use wind::WindConfig;
pub use world::World;
