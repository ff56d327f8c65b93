//! Hover controller of the small autonomous helicopter (Bristeau et al. 2010, §5.1 step 6 and
//! §6: "a LQR design was used").
//!
//! * [`hover`]: the hover trim's linearisation reduced to 16 error states (position error in the
//!   heading frame, body velocity, attitude error 2·vec(q_trim⁻¹ ⊗ q), body rates, a, b, c, d),
//!   inputs δ_lat, δ_lon, δ_col, δ_ped.
//! * [`linalg`]: matrix exponential (scaling and squaring, [6/6] Padé), zero-order-hold
//!   discretisation, DARE by structured doubling, LQR gain, spectral radius.
//! * [`config`]: [`Weights`] (Q and R diagonals in named groups), [`ActuatorModel`] (the servo
//!   and tail-gyro lags the design includes) and [`Limits`] (saturation, rate limits,
//!   sanity-gate envelope, flight throttle, on-ground command).
//! * [`controller`]: [`HoverController`], whose [`HoverController::command`] returns a
//!   [`ControlOutput`]: a saturated, rate-limited command, or a failsafe request with a typed
//!   [`FailsafeReason`].
//!
//! Pure library, no I/O. The design (start-up) allocates; `command` does not. Nothing panics on
//! data. See `docs/control.md`.
#![deny(missing_docs)]

pub mod config;
pub mod controller;
pub mod hover;
pub mod linalg;

pub use config::{ActuatorModel, Limits, Weights};
pub use controller::{
    actuated_model, design, design_with_actuators, ControlError, ControlOutput, Diagnostics,
    FailsafeReason, HoverController, LqrDesign, DESIGN_TS_S,
};
pub use hover::{HoverModel, HoverPoint};
pub use linalg::LinalgError;

#[cfg(test)]
mod tests;
