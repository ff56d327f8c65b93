//! The helicopter's model-aided extended Kalman filter (paper §5.1), free of I/O.
#![deny(missing_docs)]

pub mod aids;
pub mod baro_watch;
pub mod filter;
pub mod geodesy;
pub mod heading;
pub mod notch;
pub mod process;
pub mod ratios;
pub mod recovery;
mod ring;
pub mod site;
pub mod uncertainty;
pub mod update;
