//! Our filter and PX4's EKF2 in the same criterion run, on the same frames.
//!
//! The frames are a hovering helicopter's as the daemon's measurement layer delivers them: the IMU at
//! 75 Hz (with white noise), a fresh magnetometer sample in every frame (4 ms old), the barometer at
//! 20 Hz and the GPS at 4 Hz (100 ms old). Both filters are warmed up for 30 s of those frames
//! (alignment done, GPS in use), then timed frame by frame as the stream goes on:
//!
//! * `imu + mag (the 75 Hz cycle)` — frames with IMU and magnetometer only: prediction, IMU,
//!   magnetometer (the cycle the paper's 13.33 ms budget is about);
//! * `frame with a barometer sample`, `frame with a GPS solution` — the slow aids' frames (our GPS
//!   fusion rewinds 100 ms and replays; EKF2 fuses on its delayed horizon);
//! * `mean frame of the stream` — every frame, i.e. the mean cost per 75 Hz step.
//!
//! Every contender sees the whole stream; only the frames of a bench's kind are timed. Criterion
//! times the contenders one after the other, so on a shared machine whose speed drifts over minutes
//! their ratio drifts with it; `benches/paired.rs` times them frame block by frame block, interleaved.

mod common;

use std::hint::black_box;
use std::time::{Duration, Instant};

use common::{frame, kind, ours, px4, Kind, Stepper, WARM_UP_FRAMES};
use criterion::{criterion_group, criterion_main, Criterion};
use heli_ekf::process::ProcessModel;
use nav_daemon::measure::FrameInput;

/// A named filter, fed frame by frame.
type Contender = (&'static str, Box<dyn FnMut(&FrameInput)>);

fn contenders() -> Vec<Contender> {
    let boxed = |mut s: Box<dyn Stepper>| {
        Box::new(move |i: &FrameInput| s.feed(i)) as Box<dyn FnMut(&FrameInput)>
    };
    vec![
        (
            "ours, helicopter model",
            boxed(Box::new(ours(ProcessModel::Helicopter))),
        ),
        (
            "ours, kinematic model",
            boxed(Box::new(ours(ProcessModel::Kinematic))),
        ),
        ("PX4 EKF2", boxed(Box::new(px4()))),
    ]
}

fn bench(c: &mut Criterion) {
    // Every filter sees the whole stream; only the frames of the bench's kind are timed (frames are
    // made outside the timed region).
    for (timed, label) in [
        (Kind::ImuMag, "imu + mag (the 75 Hz cycle)"),
        (Kind::Baro, "frame with a barometer sample"),
        (Kind::Gps, "frame with a GPS solution"),
        (Kind::Any, "mean frame of the stream"),
    ] {
        let mut group = c.benchmark_group(label);
        for (name, mut feed) in contenders() {
            let mut k = WARM_UP_FRAMES;
            group.bench_function(name, |b| {
                b.iter_custom(|iters| {
                    let mut total = Duration::ZERO;
                    let mut done = 0;
                    while done < iters {
                        let input = frame(k, true);
                        k += 1;
                        if timed != Kind::Any && kind(&input) != timed {
                            feed(&input);
                            continue;
                        }
                        let start = Instant::now();
                        feed(black_box(&input));
                        total += start.elapsed();
                        done += 1;
                    }
                    total
                })
            });
        }
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
