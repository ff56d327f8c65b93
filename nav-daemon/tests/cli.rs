//! The daemon's command line against what a user or a broken environment gives it (issue 12,
//! finding 4): a dead log reader never kills it, and nonsense options are refused before it runs.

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
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the daemon did not stop"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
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
