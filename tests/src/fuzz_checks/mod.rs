//! One module per fuzz target. Each `check(data)` feeds arbitrary bytes to a decoder and asserts the
//! decoder's contract: no panic, typed errors only, and whatever decodes re-encodes to the same bytes.
//! A failed assertion panics, which is what libFuzzer reports as a crash.

pub mod command_frame;
pub mod gx1;
pub mod hmr2300;
pub mod ms5534;
pub mod radio_link;
pub mod sensor_frame;
pub mod ubx;

/// A fuzz invariant: panics when the decoder under test breaks its contract on `data`.
pub type Check = fn(data: &[u8]);

/// Every fuzz target by name (the directory name of its corpus under `tests/fuzz/corpus/`) with its check.
pub const TARGETS: &[(&str, Check)] = &[
    ("command_frame", command_frame::check),
    ("gx1", gx1::check),
    ("hmr2300", hmr2300::check),
    ("ms5534", ms5534::check),
    ("radio_link", radio_link::check),
    ("sensor_frame", sensor_frame::check),
    ("ubx", ubx::check),
];
