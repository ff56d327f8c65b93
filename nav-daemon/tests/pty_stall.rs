//! Issue 12, finding 1, end to end: `nav-daemon run` on a pseudo-terminal is stopped (SIGSTOP) for
//! 2, 4 and 8 s while the MCU keeps sending, then continued; no command may be applied more than
//! 40 ms after the frame it answers.
//!
//! The MCU's side is the real firmware core (`firmware_mcu::mcu::Mcu`): IMU messages published into
//! its channels every 13.333 ms on the test's µs clock (started 3 s before the u32 wrap), its frames
//! written to the pty's master (what the pty cannot take while the daemon sleeps is dropped, as a
//! UART drops bytes the board's full buffer cannot take), and the daemon's answers fed back to it as
//! they come. A command is *applied* when the core takes it ([`Mcu::last_command`] changes); its age
//! is measured from the test's own record of every frame sent (the `(seq, imu_mcu_time_us)` the
//! command echoes names exactly one of them), not from the core's.
//!
//! Before the fix the daemon answered every queued frame and the core checked only the 8-bit `seq`:
//! after a 4 s stall, answers to frames 256-258 frames (3.4 s) old were applied.
//!
//! Both halves are needed, and both are exercised: the daemon answers only the newest frame of the
//! backlog (so after the plain stalls no stale command reaches the core at all), and a last stall is
//! followed by 500 ms in which the MCU's frames are lost too (a UART buffer that kept only the
//! oldest bytes): the newest frame the daemon then has is seconds old, its answer goes out, and the
//! core must refuse it.
//!
//! The 2, 4, 8 s and quiet stalls run in two daemons side by side (two tests, each stopping its
//! daemon twice); the 30 s stall is `#[ignore]`d (it adds 35 s):
//! `cargo test -p nav-daemon --test pty_stall -- --ignored`.

#![cfg(unix)]

mod common;

use std::io::Read;
use std::time::{Duration, Instant};

use common::{write_what_fits, HostMcu, PtyDaemon};
use heli_protocol::{CommandFrame, SensorFrame, StreamDecoder};

/// One IMU period at 75 Hz, µs.
const PERIOD_US: u64 = 13_333;
/// The core's µs clock at the test's start: it wraps 3 s in.
const CLOCK_START: u32 = u32::MAX - 3_000_000;
/// The age beyond which no command may be applied (the bound; the core's default).
const MAX_AGE_US: u64 = 40_000;
/// After a stall, the daemon must have a command applied again within this long.
const RESUME_WITHIN: Duration = Duration::from_secs(1);

/// One frame the test's MCU sent: its seq and IMU time as the command must echo them, and when
/// (µs since the test's start, the test's own clock).
struct Sent {
    seq: u8,
    time_us: u32,
    at_us: u64,
}

/// One command the core applied, and when.
struct Applied {
    cmd: CommandFrame,
    at_us: u64,
}

/// One stall of the daemon.
#[derive(Clone, Copy)]
struct Stall {
    length: Duration,
    /// After SIGCONT, the MCU's frames are lost for this long (none reach the daemon).
    quiet_after: Duration,
}

/// What happened around one stall.
struct StallReport {
    stall: Stall,
    /// µs since the start when the daemon was stopped and continued.
    stopped_us: u64,
    resumed_us: u64,
    /// Bytes of the MCU's frames the pty did not take from the stop to the continue.
    refused: u64,
    /// The core's rejected-commands counter at the continue and 1 s after.
    rejected_at_resume: u32,
    rejected_after: Option<u32>,
}

fn run_with_stalls(stalls: &[Stall]) {
    // IMU messages: the sample's, in a loop, TimerTicks re-stamped from the test's clock.
    let mut host = HostMcu::new();
    assert_eq!(u64::from(host.mcu.config().command_max_age_us), MAX_AGE_US);

    let warm = Duration::from_secs(2);
    let after = Duration::from_millis(2500);
    let total: Duration = warm + stalls.iter().map(|s| s.length + after).sum::<Duration>();
    let PtyDaemon {
        mut master,
        child: mut daemon,
        pid,
        ..
    } = PtyDaemon::spawn(&[
        "--duration-s".to_owned(),
        format!("{:.1}", total.as_secs_f64() + 1.0),
    ]);

    let start = Instant::now();
    let us = |t: Instant| t.duration_since(start).as_micros() as u64;
    let mut sent: Vec<Sent> = Vec::new();
    let mut applied: Vec<Applied> = Vec::new();
    let mut received = StreamDecoder::<CommandFrame>::new();
    let mut commands_received = 0u64;
    let mut bytes_refused = 0u64;
    let mut reports: Vec<StallReport> = Vec::new();
    // The schedule: (when, stop or continue, the stall).
    let mut schedule = Vec::new();
    let mut t = warm;
    for s in stalls {
        schedule.push((t, true, *s));
        t += s.length;
        schedule.push((t, false, *s));
        t += after;
    }
    let mut schedule = schedule.into_iter().peekable();
    let (mut stopped_us, mut refused_at_stop, mut quiet_until_us) = (0u64, 0u64, 0u64);
    let mut next_frame_us = 0u64;
    let mut buf = [0u8; 512];
    while start.elapsed() < total {
        let now = Instant::now();
        if let Some(&(at, stop, stall)) = schedule.peek() {
            if now.duration_since(start) >= at {
                let signal = if stop { libc::SIGSTOP } else { libc::SIGCONT };
                // SAFETY: signalling the child this test spawned and still owns.
                assert_eq!(unsafe { libc::kill(pid, signal) }, 0);
                let t_us = us(Instant::now());
                if stop {
                    (stopped_us, refused_at_stop) = (t_us, bytes_refused);
                } else {
                    quiet_until_us = t_us + stall.quiet_after.as_micros() as u64;
                    reports.push(StallReport {
                        stall,
                        stopped_us,
                        resumed_us: t_us,
                        refused: bytes_refused - refused_at_stop,
                        rejected_at_resume: host.mcu.health().commands_rejected,
                        rejected_after: None,
                    });
                }
                schedule.next();
            }
        }
        let now_us = us(Instant::now());
        for r in reports.iter_mut() {
            if r.rejected_after.is_none() && now_us > r.resumed_us + 1_000_000 {
                r.rejected_after = Some(host.mcu.health().commands_rejected);
            }
        }
        if now_us >= next_frame_us {
            next_frame_us += PERIOD_US;
            let t_mcu = CLOCK_START.wrapping_add(now_us as u32);
            if let Some(frame) = host.imu_frame(now_us, t_mcu) {
                let f = SensorFrame::decode(&frame).expect("the core's frame decodes");
                sent.push(Sent {
                    seq: f.seq,
                    time_us: f.imu_mcu_time_us,
                    at_us: now_us,
                });
                // What the pty does not take now is lost, as on a UART whose receiver is full.
                bytes_refused += if now_us >= quiet_until_us {
                    write_what_fits(&mut master, &frame)
                } else {
                    frame.len()
                } as u64;
            }
        }
        if let Ok(n) = master.read(&mut buf) {
            let at_us = us(Instant::now());
            let t_mcu = CLOCK_START.wrapping_add(at_us as u32);
            commands_received += received.feed(&buf[..n]).filter(Result::is_ok).count() as u64;
            let before = host.mcu.last_command();
            host.mcu.on_link_bytes(&buf[..n], t_mcu);
            if let Some((cmd, _)) = host.mcu.last_command().filter(|c| Some(*c) != before) {
                applied.push(Applied { cmd, at_us });
            }
        }
    }
    // Let the daemon finish (its --duration-s), still reading its last answers.
    let deadline = Instant::now() + Duration::from_secs(5);
    while daemon.try_wait().expect("wait").is_none() && Instant::now() < deadline {
        if let Ok(n) = master.read(&mut buf) {
            commands_received += received.feed(&buf[..n]).filter(Result::is_ok).count() as u64;
        }
    }
    let out = daemon.wait_with_output().expect("daemon exits");
    let log = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "daemon failed:\n{log}");

    // Every applied command answers a frame the test sent, at most 40 ms before it was applied.
    let mut worst_us = 0u64;
    for a in &applied {
        let frame = sent
            .iter()
            .find(|s| s.seq == a.cmd.seq && s.time_us == a.cmd.frame_time_us)
            .unwrap_or_else(|| panic!("applied command answers no frame sent: {:?}", a.cmd));
        let age_us = a.at_us - frame.at_us;
        worst_us = worst_us.max(age_us);
        assert!(
            age_us <= MAX_AGE_US,
            "a command applied {age_us} µs after its frame (seq {})\n{log}",
            a.cmd.seq
        );
    }
    let rejected = host.mcu.health().commands_rejected;
    let frames = common::summary_count(&log, " frames,");
    let commands = common::summary_count(&log, " commands,");
    let dropped = common::summary_count(&log, " answers dropped");
    println!(
        "{} frames sent, {bytes_refused} bytes the pty refused; daemon: {frames} frames, {commands} \
         commands, {dropped} answers dropped; MCU: {commands_received} commands received, {} applied \
         (oldest {:.1} ms after its frame), {rejected} rejected",
        sent.len(),
        applied.len(),
        worst_us as f64 / 1e3
    );
    assert_eq!(
        commands_received, commands,
        "every command sent arrived\n{log}"
    );
    assert_eq!(
        commands + dropped,
        frames,
        "every frame answered or counted\n{log}"
    );
    for r in &reports {
        // The daemon flies again within a second of the continue.
        let first = applied
            .iter()
            .find(|a| a.at_us > r.resumed_us)
            .unwrap_or_else(|| {
                panic!(
                    "no command applied after the {:?} stall\n{log}",
                    r.stall.length
                )
            });
        let after_ms = (first.at_us - r.resumed_us) as f64 / 1e3;
        let in_window = applied
            .iter()
            .filter(|a| a.at_us > r.resumed_us && a.at_us < r.resumed_us + 2_000_000)
            .count();
        let rejected = r.rejected_after.unwrap_or(r.rejected_at_resume) - r.rejected_at_resume;
        // The frames sent while it slept and until the line was quiet no more.
        let backlog = sent
            .iter()
            .filter(|s| s.at_us >= r.stopped_us && s.at_us < r.resumed_us)
            .count();
        println!(
            "{:?} stall (+{:?} quiet): {backlog} frames sent meanwhile, {} bytes of them the pty \
             refused (it held {} bytes); first command applied {after_ms:.1} ms after SIGCONT, \
             {in_window} in the 2 s after; {rejected} stale commands refused by the core",
            r.stall.length,
            r.stall.quiet_after,
            r.refused,
            (backlog as u64 * 116).saturating_sub(r.refused)
        );
        assert!(
            first.at_us - r.resumed_us
                <= RESUME_WITHIN.as_micros() as u64 + r.stall.quiet_after.as_micros() as u64,
            "{:?} stall: first command applied {after_ms} ms after SIGCONT",
            r.stall.length
        );
        // Seven in ten of the frames sent in those 2 s once the line is no more quiet.
        let expected = ((2.0 - r.stall.quiet_after.as_secs_f64()) * 75.0 * 0.7) as usize;
        assert!(
            in_window > expected,
            "{:?} stall: {in_window} commands applied, expected more than {expected}",
            r.stall.length
        );
        if !r.stall.quiet_after.is_zero() {
            // The daemon's newest frame was the backlog's last: its answer reached the core, stale.
            assert!(
                rejected >= 1,
                "{:?} stall then quiet: no stale command refused\n{log}",
                r.stall.length
            );
        }
    }
    // The backlogs were not answered frame by frame: the daemon sent about one command per frame
    // sent while it was running (plus a few per stall), not one per frame it read.
    let running = sent
        .iter()
        .filter(|s| {
            !reports
                .iter()
                .any(|r| s.at_us >= r.stopped_us && s.at_us < r.resumed_us)
        })
        .count() as u64;
    assert!(
        commands <= running + 10 * stalls.len() as u64,
        "{commands} commands for {running} frames sent while the daemon ran\n{log}"
    );
    assert!(dropped > 0, "no answer dropped\n{log}");
    assert!(log.contains("answers dropped"), "{log}");
}

fn stall(seconds: u64) -> Stall {
    Stall {
        length: Duration::from_secs(seconds),
        quiet_after: Duration::ZERO,
    }
}

// The stalls in two daemons, two tests side by side (each waits in real time: 17 and 15 s instead
// of 30 s one after the other), each daemon stopped twice.

#[test]
fn a_daemon_stalled_2_then_8_s_never_gets_a_command_applied_more_than_40_ms_after_its_frame() {
    run_with_stalls(&[stall(2), stall(8)]);
}

#[test]
fn a_daemon_stalled_4_s_then_4_s_and_quiet_never_gets_a_command_applied_more_than_40_ms_late() {
    let quiet = Stall {
        quiet_after: Duration::from_millis(500),
        ..stall(4)
    };
    run_with_stalls(&[stall(4), quiet]);
}

#[test]
#[ignore = "35 s; run with: cargo test -p nav-daemon --test pty_stall -- --ignored"]
fn a_30_s_stall_never_gets_a_command_applied_more_than_40_ms_after_its_frame() {
    run_with_stalls(&[stall(30)]);
}
