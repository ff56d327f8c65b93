//! Our filter against PX4's EKF2, interleaved: the ratio of their costs on a machine whose speed
//! drifts.
//!
//! The criterion bench (`peer.rs`) times each contender for several seconds, one after the other.
//! On the shared development machine the speed of the same code on the same frames drifts by up to
//! 1.6× over minutes (a neighbour's load, the host's clock), so two contenders timed a minute apart
//! can be compared only roughly. Here the stream (the same frames as `peer.rs`) is cut into blocks
//! of one second (75 frames); every block is fed to each filter in turn, in an order that rotates
//! from block to block, and each filter's frames of the timed kind are timed one by one. A block
//! lasts about a millisecond, so the drift is common to the contenders of a block and cancels in
//! the block's ratio. The figures are the medians over the blocks of each filter's mean frame time
//! and of the per-block ratios, with the 10th and 90th percentiles of the ratio.
//!
//! `cargo bench -p heli-peer-px4 --bench paired` (about 20 s; `-- BLOCKS` sets the number of
//! blocks, 6000 by default).
//!
//! For instruction counts, `-- count FILTER STREAM FRAMES [dry]` builds FRAMES frames of one
//! stream (`cycle`: IMU and magnetometer only, the 75 Hz cycle; `mixed`: with the barometer and
//! GPS, for the mean frame) and feeds them, untimed, to one warmed-up filter (`helicopter`,
//! `kinematic` or `px4`), or not with `dry`; to be run under `valgrind --tool=callgrind`: the
//! difference of the two totals over FRAMES is the filter's count per frame.

mod common;

use std::hint::black_box;
use std::time::Instant;

use common::{frame, kind, ours, px4, Kind, Stepper, RATE_HZ, WARM_UP_FRAMES};
use heli_ekf::process::ProcessModel;

/// Frames per block: one second of the stream.
const BLOCK_FRAMES: u64 = RATE_HZ as u64;

/// The p-quantile of `v` (sorted in place; nearest rank).
fn quantile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((v.len() as f64 - 1.0) * p).round() as usize;
    v.get(i).copied().unwrap_or(f64::NAN)
}

/// `count FILTER STREAM FRAMES [dry]`: see the module's doc. For our filters it prints a hash of
/// the bits of the final state and covariance, so that two builds can be shown to compute the same
/// numbers bit for bit over the stream (replays included).
fn count(args: &[String]) {
    let arg = |i: usize| args.get(i).map_or("", String::as_str);
    let with_slow_aids = match arg(1) {
        "cycle" => false,
        "mixed" => true,
        other => panic!("count: stream {other:?}: cycle or mixed"),
    };
    let frames: u64 = arg(2).parse().unwrap_or(0);
    let dry = arg(3) == "dry";
    let run = |filter: &mut dyn Stepper| {
        for k in WARM_UP_FRAMES..WARM_UP_FRAMES + frames {
            let input = black_box(frame(k, with_slow_aids));
            if !dry {
                filter.feed(&input);
            }
        }
    };
    let model = match arg(0) {
        "helicopter" => ProcessModel::Helicopter,
        "kinematic" => ProcessModel::Kinematic,
        "px4" => {
            run(&mut px4());
            return;
        }
        other => panic!("count: filter {other:?}: helicopter, kinematic or px4"),
    };
    let mut filter = ours(model);
    run(&mut filter);
    // FNV-1a over the bits of X and P.
    let bits = filter
        .state()
        .0
        .iter()
        .chain(filter.covariance().iter())
        .map(|v| v.to_bits());
    let hash = bits.fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b).wrapping_mul(0x0000_0100_0000_01b3)
    });
    println!("state and covariance bits: {hash:016x}");
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if args.first().map(String::as_str) == Some("count") {
        count(&args[1..]);
        return;
    }
    // `cargo bench` passes `--bench`; a bare number is the block count.
    let blocks: u64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(6000);
    let mut filters: Vec<(&str, Box<dyn Stepper>)> = vec![
        (
            "ours, helicopter model",
            Box::new(ours(ProcessModel::Helicopter)),
        ),
        (
            "ours, kinematic model",
            Box::new(ours(ProcessModel::Kinematic)),
        ),
        ("PX4 EKF2", Box::new(px4())),
    ];
    let kinds = [
        (Kind::ImuMag, "imu + mag (the 75 Hz cycle)"),
        (Kind::Any, "mean frame of the stream"),
    ];
    // means[kind][filter] = per-block mean frame time, µs.
    let mut means = vec![vec![Vec::new(); filters.len()]; kinds.len()];
    let mut start_k = WARM_UP_FRAMES;
    for block in 0..blocks {
        let frames: Vec<_> = (start_k..start_k + BLOCK_FRAMES)
            .map(|k| frame(k, true))
            .collect();
        start_k += BLOCK_FRAMES;
        let n = filters.len();
        for turn in 0..n {
            let f = (turn + block as usize) % n;
            let filter = &mut filters[f].1;
            let mut sums = vec![(0.0, 0u32); kinds.len()];
            for input in &frames {
                let t0 = Instant::now();
                filter.feed(black_box(input));
                let us = t0.elapsed().as_secs_f64() * 1e6;
                for (s, (k, _)) in sums.iter_mut().zip(&kinds) {
                    if *k == Kind::Any || kind(input) == *k {
                        s.0 += us;
                        s.1 += 1;
                    }
                }
            }
            for (m, (sum, count)) in means.iter_mut().zip(sums) {
                m[f].push(sum / f64::from(count.max(1)));
            }
        }
    }
    println!("{blocks} blocks of {BLOCK_FRAMES} frames, interleaved (medians over the blocks)");
    let reference = filters.len() - 1; // PX4 EKF2
    for ((_, label), m) in kinds.iter().zip(&means) {
        println!("\n{label}");
        for (f, (name, _)) in filters.iter().enumerate() {
            let mut t = m[f].clone();
            let median = quantile(&mut t, 0.5);
            if f == reference {
                println!("  {name:<24} {median:8.2} µs");
                continue;
            }
            let mut ratio: Vec<f64> = m[f].iter().zip(&m[reference]).map(|(a, b)| a / b).collect();
            let (lo, mid, hi) = (
                quantile(&mut ratio, 0.1),
                quantile(&mut ratio, 0.5),
                quantile(&mut ratio, 0.9),
            );
            println!(
                "  {name:<24} {median:8.2} µs   ratio to EKF2 {mid:.2}× (10-90 %: {lo:.2}-{hi:.2}×)"
            );
        }
    }
}
