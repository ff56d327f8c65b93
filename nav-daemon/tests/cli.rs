//! The daemon's command line against what a user or a broken environment gives it (issue 12,
//! finding 4): a dead log reader never kills it, and nonsense options are refused before it runs.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const DAEMON: &str = env!("CARGO_BIN_EXE_nav-daemon");

/// With stderr a pipe whose reader is gone (a dead journald or log reader), the daemon logs its
/// way through a run — port missing, retrying — and ends normally at its `--duration-s`; with
/// `eprintln!` its first line was a panic (exit code 101).
#[test]
fn a_dead_log_reader_does_not_kill_the_daemon() {
    let mut child = Command::new(DAEMON)
        .args([
            "run",
            "--port",
            "/nonexistent/tty-heli",
            "--duration-s",
            "1.2",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the daemon starts");
    drop(child.stderr.take()); // the reader dies before the first line
    let start = Instant::now();
    let status =
        common::wait_at_most(&mut child, Duration::from_secs(20)).expect("the daemon did not stop");
    assert_eq!(status.code(), Some(0), "{status}");
    assert!(
        start.elapsed() >= Duration::from_secs(1),
        "it ran its duration"
    );
}

#[test]
fn nonsense_durations_and_bauds_are_refused_with_what_was_expected() {
    for (arg, value, expected) in [
        ("--duration-s", "inf", "more than 0 and at most 10000000"),
        ("--duration-s", "1e20", "more than 0 and at most 10000000"),
        ("--duration-s", "nan", "more than 0 and at most 10000000"),
        ("--duration-s", "-5", "more than 0 and at most 10000000"),
        ("--duration-s", "0", "more than 0 and at most 10000000"),
        ("--baud", "0", "expected one of 9600"),
        ("--baud", "12345", "expected one of 9600"),
    ] {
        let out = Command::new(DAEMON)
            .args(["run", "--port", "/dev/null", &format!("{arg}={value}")])
            .stdin(Stdio::null())
            .output()
            .expect("the daemon starts");
        let text = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{arg} {value}: {text}");
        assert!(
            text.contains(expected) && text.contains(arg),
            "{arg} {value}: {text}"
        );
    }
}

/// A log reader that stops reading (a hung journald, a paused `| tee`): its pipe fills, and the
/// next log line used to block the daemon, loop and all (the soak found it stopped after ~5 min of
/// health lines). With stderr non-blocking the line is dropped and the run ends on time.
#[test]
fn a_stalled_log_reader_does_not_stall_the_daemon() {
    use std::io::Write;
    use std::os::fd::AsRawFd;
    let (reader, mut writer) = std::io::pipe().expect("a pipe");
    let fd = writer.as_raw_fd();
    // Fill the pipe to the brim, then make it blocking again, as a reader that sleeps leaves it.
    // SAFETY: fcntl on a pipe this test owns.
    #[allow(unsafe_code)]
    let set_nonblocking = |on: bool| unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        let flags = if on {
            flags | libc::O_NONBLOCK
        } else {
            flags & !libc::O_NONBLOCK
        };
        assert_eq!(libc::fcntl(fd, libc::F_SETFL, flags), 0);
    };
    set_nonblocking(true);
    let chunk = [b'x'; 4096];
    let mut filled = 0;
    while let Ok(n) = writer.write(&chunk) {
        filled += n;
    }
    set_nonblocking(false);
    assert!(filled >= 4096, "the pipe took {filled} bytes");
    let mut child = Command::new(DAEMON)
        .args([
            "run",
            "--port",
            "/nonexistent/tty-heli",
            "--duration-s",
            "1.2",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(writer))
        .spawn()
        .expect("the daemon starts");
    let start = Instant::now();
    let status = common::wait_at_most(&mut child, Duration::from_secs(15))
        .expect("the daemon blocked on its full log pipe");
    assert_eq!(status.code(), Some(0), "{status}");
    assert!(start.elapsed() < Duration::from_secs(10));
    drop(reader);
}

/// `nav-daemon identify` on the bundled sample (2 s on the skids): nothing is excited, so nothing
/// is identified, and the report says why instead of returning noise; the patch is loadable.
#[test]
fn identify_refuses_what_a_recording_on_the_skids_cannot_give() {
    let out = std::env::temp_dir().join(format!("nav-daemon-identify-{}", std::process::id()));
    let sample = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/data/sample-link.bin");
    let status = Command::new(DAEMON)
        .args(["identify", sample, "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("runs");
    assert!(status.success(), "{status}");
    let report = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(
        report.contains("not identified") && report.contains("of level flight above"),
        "{report}"
    );
    let patch = out.join("patch.toml");
    let shipped = std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/paper-heli.toml"
    ));
    heli_config::load_layers(&[shipped, patch]).expect("the patch loads over the base");
    let _ = std::fs::remove_dir_all(&out);
}
