//! `nav-daemon run` on a real pseudo-terminal: a test thread plays the MCU on the master side, the
//! daemon binary opens the slave with the real serialport code, answers every frame, records the link,
//! and the recording replays to exactly the estimate the raw stream gives.
//!
//! "Every frame": the daemon answers only the newest frame when it finds a whole frame more waiting
//! (a backlog), and counts the others (`answers dropped`). On a loaded test machine a scheduling
//! delay of a frame period makes such a backlog, so the tests accept answers dropped that the daemon
//! counted, up to a tenth of the frames; every command still answers its frame, in order.

#![cfg(unix)]

use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;

use heli_protocol::{CommandFrame, SensorFrame, StreamDecoder, SENSOR_FRAME_LEN};
use serialport::{SerialPort, TTYPort};

const SAMPLE: &[u8] = include_bytes!("../../tests/data/sample-link.bin");

/// One IMU period at 75 Hz.
const FRAME_PERIOD: Duration = Duration::from_micros(13_333);

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("nav-daemon-pty-{}-{name}", std::process::id()))
}

/// The sample stream's frames.
fn sample_frames() -> Vec<SensorFrame> {
    StreamDecoder::<SensorFrame>::new()
        .feed(SAMPLE)
        .filter_map(Result::ok)
        .collect()
}

/// The MCU's side of the link: the pty's master, and the daemon's answers decoded as they come.
struct Mcu {
    master: TTYPort,
    answers: StreamDecoder<CommandFrame>,
    commands: Vec<CommandFrame>,
}

impl Mcu {
    /// A pty pair and `nav-daemon run --port <slave> args…`, given 0.5 s to open the port.
    fn with_daemon(args: &[&str]) -> (Self, Child) {
        let (mut master, slave) = TTYPort::pair().expect("a pty pair");
        let slave_path = slave.name().expect("pty name");
        master
            .set_timeout(Duration::from_millis(10))
            .expect("timeout");
        let daemon = Command::new(env!("CARGO_BIN_EXE_nav-daemon"))
            .args(["run", "--port", &slave_path])
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("nav-daemon starts");
        std::thread::sleep(Duration::from_millis(500));
        let mcu = Self {
            master,
            answers: StreamDecoder::new(),
            commands: Vec::new(),
        };
        (mcu, daemon)
    }

    /// Writes `bytes` to the line.
    fn send(&mut self, bytes: &[u8]) {
        self.master.write_all(bytes).expect("write to the pty");
    }

    /// Reads the daemon's answers until `until`.
    fn listen_until(&mut self, until: Instant) {
        let mut buf = [0u8; 256];
        while Instant::now() < until {
            if let Ok(n) = self.master.read(&mut buf) {
                self.commands
                    .extend(self.answers.feed(&buf[..n]).filter_map(Result::ok));
            }
        }
    }

    /// Reads the daemon's answers for `d`.
    fn listen_for(&mut self, d: Duration) {
        self.listen_until(Instant::now() + d);
    }
}

/// The summary's (frames, commands, answers dropped).
fn summary(log: &str) -> (usize, usize, usize) {
    let count = |label| common::summary_count(log, label) as usize;
    (
        count(" frames,"),
        count(" commands,"),
        count(" answers dropped"),
    )
}

/// The commands answer `frames` in order, each its own frame (seq and IMU time), and every frame
/// not answered is one the daemon counted as dropped (at most a tenth of them).
fn assert_answered(commands: &[CommandFrame], frames: &[&SensorFrame], log: &str) {
    let (_, sent, dropped) = summary(log);
    assert_eq!(commands.len(), sent, "commands received = sent\n{log}");
    assert_eq!(sent + dropped, frames.len(), "answered or counted\n{log}");
    assert!(
        dropped * 10 <= frames.len(),
        "{dropped} answers dropped\n{log}"
    );
    let mut rest = frames.iter();
    for c in commands {
        assert!(
            rest.any(|f| f.seq == c.seq && f.imu_mcu_time_us == c.frame_time_us),
            "{c:?} answers no later frame\n{log}"
        );
    }
}

/// Waits for the daemon (it ends after its `--duration-s`); its output and its stderr as text.
fn finish(daemon: Child) -> (Output, String) {
    let out = daemon
        .wait_with_output()
        .expect("daemon exits after --duration-s");
    let log = String::from_utf8_lossy(&out.stderr).into_owned();
    (out, log)
}

#[test]
fn run_answers_every_frame_over_a_pty_and_its_recording_replays_identically() {
    let record = tmp("link.cap");
    let record_arg = record.to_string_lossy().into_owned();
    let (mut mcu, daemon) = Mcu::with_daemon(&[
        "--baud",
        "230400",
        "--duration-s",
        "4.5",
        "--record",
        &record_arg,
    ]);
    // The sample's frames at 75 Hz, as the MCU would send them.
    let frames = sample_frames();
    let start = Instant::now();
    for (k, f) in frames.iter().enumerate() {
        mcu.listen_until(start + FRAME_PERIOD * k as u32);
        mcu.send(&f.encode());
    }
    mcu.listen_for(Duration::from_millis(500));
    let (out, log) = finish(daemon);
    assert!(out.status.success(), "daemon failed:\n{log}");
    assert!(
        log.contains("frames/s"),
        "the health line is logged once a second:\n{log}"
    );
    // One command per frame (or counted as dropped), answering its frame, none corrupted.
    assert_answered(&mcu.commands, &frames.iter().collect::<Vec<_>>(), &log);
    assert_eq!(mcu.answers.stats().crc_errors, 0);
    // The recording opens with the link's speed, both directions (capture source 7).
    let bytes = std::fs::read(&record).expect("recording");
    let speeds: Vec<_> = heli_capture::CaptureReader::new(bytes.as_slice())
        .expect("a capture")
        .take(2)
        .map(|r| r.expect("record").line_settings())
        .collect();
    assert_eq!(
        speeds,
        [
            heli_capture::Source::LinkToBoard,
            heli_capture::Source::LinkToMcu
        ]
        .map(|l| Some(heli_capture::LineSettings::uart_8n1(l, 230_400)))
    );
    // The recording holds what the daemon read: replaying it gives the raw stream's estimate.
    let replay = |input: &PathBuf, out: &PathBuf| {
        let status = Command::new(env!("CARGO_BIN_EXE_nav-daemon"))
            .args(["replay"])
            .arg(input)
            .arg("--estimate")
            .arg(out)
            .stderr(Stdio::null())
            .status()
            .expect("replay runs");
        assert!(status.success());
        std::fs::read_to_string(out).expect("estimate")
    };
    let raw = tmp("raw.bin");
    let clean: Vec<u8> = frames.iter().flat_map(|f| f.encode()).collect();
    assert_eq!(clean.len(), frames.len() * SENSOR_FRAME_LEN);
    std::fs::write(&raw, &clean).expect("raw stream");
    let from_recording = replay(&record, &tmp("rec.csv"));
    let from_raw = replay(&raw, &tmp("raw.csv"));
    assert_eq!(from_recording.lines().count(), frames.len() + 1);
    assert!(
        from_recording == from_raw,
        "the recorded link replays to a different estimate"
    );
    for p in [record, raw, tmp("rec.csv"), tmp("raw.csv")] {
        let _ = std::fs::remove_file(p);
    }
}

#[test]
fn garbage_gaps_and_silence_on_the_line_cost_only_themselves() {
    const GARBAGE: [u8; 4] = [0x00, 0xA5, 0x13, 0xFF]; // a sync byte in it, not a sync pair
    const CUT_AT: usize = 40;
    let (mut mcu, daemon) = Mcu::with_daemon(&["--duration-s", "5.5"]);
    let frames = sample_frames();
    // First half: frames with garbage between them.
    for f in &frames[..60] {
        mcu.send(&GARBAGE);
        mcu.send(&f.encode());
        mcu.listen_for(FRAME_PERIOD);
    }
    // 1.5 s of silence: the daemon reports it and waits.
    mcu.listen_for(Duration::from_millis(1500));
    // Then the rest, one of them cut short.
    for (k, f) in frames[60..].iter().enumerate() {
        let bytes = f.encode();
        let len = if k == 10 { CUT_AT } else { bytes.len() };
        mcu.send(&bytes[..len]);
        mcu.listen_for(FRAME_PERIOD);
    }
    mcu.listen_for(Duration::from_millis(300));
    let (out, log) = finish(daemon);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains("link silent"),
        "the silence is reported:\n{log}"
    );
    // Every intact frame answered (the cut one is the only frame lost), in order.
    let expected: Vec<&SensorFrame> = frames
        .iter()
        .enumerate()
        .filter(|(k, _)| *k != 70)
        .map(|(_, f)| f)
        .collect();
    assert_answered(&mcu.commands, &expected, &log);
    // And the daemon counted exactly what was bad: the garbage and the cut frame's bytes (its CRC,
    // taken over the next frame's first bytes, failed once), nothing more.
    let dropped = 60 * GARBAGE.len() + CUT_AT;
    let summary = format!(
        "{} frames, {} commands, 1 CRC errors, {dropped} bytes dropped",
        expected.len(),
        mcu.commands.len()
    );
    assert!(log.contains(&summary), "expected '{summary}' in:\n{log}");
}

/// SIGTERM (as systemd stops the unit) and SIGINT end a run as `--duration-s` does: promptly, with
/// the summary logged and the recording whole — every record readable, every frame the daemon
/// answered in it (before, a signal killed it: no summary, up to a second of recording lost, and a
/// file that could end inside a record). A recording path that exists is never overwritten.
#[test]
fn a_signal_stops_the_run_with_its_summary_and_a_whole_recording() {
    for signal in [libc::SIGTERM, libc::SIGINT] {
        let record = tmp(&format!("signal-{signal}.cap"));
        std::fs::write(&record, b"the previous run's recording").expect("write");
        let record_arg = record.to_string_lossy().into_owned();
        let (mut mcu, daemon) = Mcu::with_daemon(&["--duration-s", "60", "--record", &record_arg]);
        let frames = sample_frames();
        let start = Instant::now();
        for (k, f) in frames.iter().take(75).enumerate() {
            mcu.listen_until(start + FRAME_PERIOD * k as u32);
            mcu.send(&f.encode());
        }
        mcu.listen_for(Duration::from_millis(300));
        let pid = libc::pid_t::try_from(daemon.id()).expect("a pid");
        // SAFETY: signalling the child this test spawned and still owns.
        assert_eq!(unsafe { libc::kill(pid, signal) }, 0);
        let stopped = Instant::now();
        let (out, log) = finish(daemon);
        assert!(
            stopped.elapsed() < Duration::from_secs(2),
            "{signal}: not prompt\n{log}"
        );
        assert!(out.status.success(), "{signal}: {:?}\n{log}", out.status);
        assert!(log.contains("stopped by a signal"), "{log}");
        assert!(log.contains("75 frames, "), "{signal}: the summary\n{log}");
        assert_answered(
            &mcu.commands,
            &frames.iter().take(75).collect::<Vec<_>>(),
            &log,
        );
        // The old file is untouched; the new one, beside it, reads whole.
        assert_eq!(
            std::fs::read(&record).expect("old"),
            b"the previous run's recording"
        );
        let dir = record.parent().expect("dir");
        let stem = record
            .file_stem()
            .expect("stem")
            .to_string_lossy()
            .into_owned();
        let new: Vec<PathBuf> = std::fs::read_dir(dir)
            .expect("dir")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p != &record
                    && p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with(&stem))
            })
            .collect();
        assert_eq!(new.len(), 1, "{new:?}\n{log}");
        let bytes = std::fs::read(&new[0]).expect("recording");
        let records: Vec<heli_capture::Record> = heli_capture::CaptureReader::new(bytes.as_slice())
            .expect("a capture")
            .collect::<Result<_, _>>()
            .expect("every record whole");
        let to_board: usize = records
            .iter()
            .filter(|r| r.source == heli_capture::Source::LinkToBoard)
            .map(|r| r.bytes.len())
            .sum();
        assert_eq!(to_board, 75 * SENSOR_FRAME_LEN, "{signal}");
        let _ = std::fs::remove_file(&record);
        let _ = std::fs::remove_file(&new[0]);
    }
}
