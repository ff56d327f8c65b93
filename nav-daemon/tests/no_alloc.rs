//! In steady state — initialised, the filter's history full — `NavLoop::on_frame` allocates and frees
//! nothing, also for frames whose late GPS solution rewinds and replays the filter.
//!
//! A counting global allocator (std's `System` underneath) counts every alloc, alloc_zeroed, realloc
//! and dealloc made by the thread that armed it (a thread-local flag: the test harness's own threads
//! are not counted). The loop runs the shipped settings with the LQR autopilot on the bundled sample
//! link, repeated with its sequence numbers, MCU clock and IMU TimerTicks advancing, so that the
//! stream is one continuous flight of the same 2 s of data.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use heli_ekf::filter::Aid;
use heli_protocol::{Fresh, SensorFrame, StreamDecoder};
use heli_sensors::gx1::Gx1Message0C;
use nav_daemon::navloop::NavLoop;

const SAMPLE: &[u8] = include_bytes!("../../tests/data/sample-link.bin");

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);
static REALLOCS: AtomicUsize = AtomicUsize::new(0);
static DEALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Whether this thread's heap traffic is counted (const-initialised, no destructor: reading it
    /// never allocates).
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

fn count(counter: &AtomicUsize) {
    if ARMED.try_with(Cell::get).unwrap_or(false) {
        counter.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: every call is forwarded unchanged to `System`; counting touches only atomics and a
// const-initialised thread-local.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(&ALLOCS);
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count(&ALLOCS);
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count(&REALLOCS);
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count(&DEALLOCS);
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// (allocs, reallocs, deallocs) made by this thread while `f` ran.
fn heap_traffic(f: impl FnOnce()) -> (usize, usize, usize) {
    let read = || {
        (
            ALLOCS.load(Ordering::Relaxed),
            REALLOCS.load(Ordering::Relaxed),
            DEALLOCS.load(Ordering::Relaxed),
        )
    };
    let before = read();
    ARMED.with(|a| a.set(true));
    f();
    ARMED.with(|a| a.set(false));
    let after = read();
    (after.0 - before.0, after.1 - before.1, after.2 - before.2)
}

/// The sample's frames, repeated without end as one continuous stream: each repetition shifts the
/// MCU clock and the IMU's TimerTicks by the sample's span plus one frame period (the IMU message is
/// re-encoded, checksum included) and continues the sequence numbers.
struct Endless {
    frames: Vec<SensorFrame>,
    ticks: Vec<u16>,
    span_us: u32,
    span_ticks: u16,
    next: usize,
}

impl Endless {
    fn new() -> Self {
        let mut decoder = StreamDecoder::<SensorFrame>::new();
        let frames: Vec<SensorFrame> = decoder.feed(SAMPLE).filter_map(Result::ok).collect();
        assert!(frames.len() > 100, "{} frames in the sample", frames.len());
        let ticks: Vec<u16> = frames
            .iter()
            .map(|f| {
                Gx1Message0C::decode(&f.imu_message)
                    .expect("every sample frame carries an IMU message")
                    .timer_ticks
            })
            .collect();
        // One frame period, in either clock: the smallest step between consecutive frames (the
        // sample loses a couple of frames, which makes some steps two periods).
        let period_us = frames
            .windows(2)
            .map(|w| w[1].imu_mcu_time_us.wrapping_sub(w[0].imu_mcu_time_us))
            .min()
            .expect("frames");
        let period_ticks = ticks
            .windows(2)
            .map(|w| w[1].wrapping_sub(w[0]))
            .min()
            .expect("frames");
        let (first, last) = (&frames[0], &frames[frames.len() - 1]);
        let span_us = last
            .imu_mcu_time_us
            .wrapping_sub(first.imu_mcu_time_us)
            .wrapping_add(period_us);
        let span_ticks = ticks[ticks.len() - 1]
            .wrapping_sub(ticks[0])
            .wrapping_add(period_ticks);
        Self {
            frames,
            ticks,
            span_us,
            span_ticks,
            next: 0,
        }
    }

    /// The next frame (no allocation: everything is on the stack).
    fn next_frame(&mut self) -> SensorFrame {
        let n = self.frames.len();
        let (rep, k) = (self.next / n, self.next % n);
        let mut frame = self.frames[k];
        frame.seq = self.next as u8;
        frame.imu_mcu_time_us = frame
            .imu_mcu_time_us
            .wrapping_add(self.span_us.wrapping_mul(rep as u32));
        let mut imu = Gx1Message0C::decode(&frame.imu_message).expect("IMU message");
        imu.timer_ticks = self.ticks[k].wrapping_add(self.span_ticks.wrapping_mul(rep as u16));
        frame.imu_message = imu.encode();
        self.next += 1;
        frame
    }
}

#[test]
fn the_navigation_loop_allocates_nothing_in_steady_state() {
    let settings = nav_daemon::settings::load(None, None).expect("shipped settings");
    let autopilot = nav_daemon::autopilot::from_settings(&settings).expect("autopilot");
    assert!(
        autopilot.is_some(),
        "the shipped settings fly the LQR autopilot"
    );
    let mut nav =
        NavLoop::new(settings.ekf, settings.measure, autopilot).with_pedal(settings.pedal);
    let mut stream = Endless::new();

    // Warm-up: initialisation, the measurement layer's calibration, and a history filled several
    // times over (4 s of frames; the history is 0.6 s).
    let mut late_gps_in_warm_up = 0;
    for _ in 0..300 {
        let frame = stream.next_frame();
        let out = nav.on_frame(&frame);
        late_gps_in_warm_up += out
            .input
            .aids
            .iter()
            .filter(|a| matches!(a.aid, Aid::Gps { .. }))
            .count();
    }
    assert!(nav.filter().initialized());
    assert!(late_gps_in_warm_up > 0, "GPS solutions in the warm-up");

    // The measured frames: all on the stack, the results summarised into counters.
    const FRAMES: usize = 300;
    let frames: Vec<SensorFrame> = (0..FRAMES).map(|_| stream.next_frame()).collect();
    let stats_before = *nav.filter().stats();
    let (mut mag, mut baro, mut gps, mut late_gps, mut commands) = (0, 0, 0, 0, 0);
    let mut max_gps_age_s: f64 = 0.0;
    let traffic = heap_traffic(|| {
        for frame in &frames {
            let out = nav.on_frame(frame);
            commands += usize::from(out.command.is_some());
            for a in &out.input.aids {
                match a.aid {
                    Aid::Mag(_) => mag += 1,
                    Aid::Baro(_) => baro += 1,
                    Aid::Gps { .. } => {
                        gps += 1;
                        // Older than two IMU steps: filed into the past, the filter replays.
                        let age = out.input.imu_t_s - a.t_s;
                        max_gps_age_s = max_gps_age_s.max(age);
                        late_gps += usize::from(age > 2.0 / 75.0);
                    }
                }
            }
        }
    });
    assert_eq!(
        traffic,
        (0, 0, 0),
        "(allocs, reallocs, deallocs) over {FRAMES} frames in steady state"
    );

    // The frames did exercise every path: fresh magnetometer, barometer and GPS, late GPS, replays.
    assert_eq!(commands, FRAMES);
    assert!(mag > FRAMES / 2, "magnetometer samples: {mag}");
    assert!(baro > 30, "barometer samples: {baro}");
    assert!(gps >= 8, "GPS solutions (4 Hz over 4 s): {gps}");
    assert!(
        late_gps >= 8 && max_gps_age_s > 0.1,
        "late GPS: {late_gps}, the oldest {max_gps_age_s} s"
    );
    let stats_after = nav.filter().stats();
    let fused = |st: &[heli_ekf::filter::SourceStats; 6]| st.iter().map(|s| s.fused).sum::<u64>();
    assert!(fused(stats_after) > fused(&stats_before), "aids were fused");
    assert!(
        stats_after
            .iter()
            .zip(&stats_before)
            .all(|(a, b)| a.too_old == b.too_old),
        "no aid dropped as too old (history and node capacities suffice)"
    );
    // Frames whose flags say fresh and valid are the ones that became aids.
    let fresh_mag = frames
        .iter()
        .filter(|f| f.fresh.contains(Fresh::MAG_FRESH | Fresh::MAG_VALID))
        .count();
    assert_eq!(mag, fresh_mag);
}
