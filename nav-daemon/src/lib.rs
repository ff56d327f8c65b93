//! The navigation board's daemon, as a library so that the simulator and the cross-crate tests run the
//! very code the binary runs.
//!
//! [`navloop`] is the per-frame loop (measurements → estimator → controller → command) that
//! [`run`] drives on the serial link, [`replay`] over a recording, and the simulator in closed loop;
//! [`decode`] prints a recording's frames. See `docs/daemon.md`.
#![deny(missing_docs)]

pub mod autopilot;
pub mod decode;
pub mod identify;
pub mod logging;
pub mod measure;
pub mod navloop;
pub mod realtime;
pub mod replay;
pub mod run;
pub mod settings;
pub mod telemetry;
pub mod timebase;
