//! The MCU firmware's logic, free of hardware.
//!
//! The paper's MCU (§2.3, §3) gathers every sensor by interrupt, timestamps the first byte of each
//! message, and — driven by the IMU — sends one 116-byte frame per IMU message with the latest data
//! of every other sensor and its time relative to the IMU message. This crate is all of that logic,
//! target-independent and tested on the host; `board/` is the thin layer that touches registers.
//!
//! * [`handoff`]: the lock-free Fig. 4 double buffer between an interrupt handler and the main loop.
//! * [`failover`]: who drives the servos at reset, at boot and when the main loop stalls, and the
//!   independent watchdog's setting.
//! * [`radio`]: the ground station's radio, relayed to and from the link, and the MCU's own
//!   heartbeat while the daemon is silent.
#![no_std]
#![deny(missing_docs, unsafe_code)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

pub mod baro;
pub mod failover;
pub mod framer;
pub mod handoff;
pub mod inputs;
pub mod mcu;
pub mod radio;
pub mod startup;
mod sync;
