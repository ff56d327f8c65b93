//! What several of the daemon's integration tests need: reading its summary line, waiting for it.
#![allow(dead_code)] // each test file uses its own part

use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

/// The number before `label` in the daemon's summary line ("N frames, M commands, …, K answers
/// dropped (backlog); …"), the last one in `log`.
pub fn summary_count(log: &str, label: &str) -> u64 {
    let line = log
        .lines()
        .rev()
        .find(|l| l.contains("answers dropped (backlog)"))
        .unwrap_or_else(|| panic!("no summary line in:\n{log}"));
    let at = line
        .find(label)
        .unwrap_or_else(|| panic!("no '{label}' in {line}"));
    line[..at]
        .split(|c: char| !c.is_ascii_digit())
        .rfind(|s| !s.is_empty())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no number before '{label}' in {line}"))
}

/// Waits for `child` to exit, polling every 20 ms; after `limit` it is killed and `None` returned.
pub fn wait_at_most(child: &mut Child, limit: Duration) -> Option<ExitStatus> {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait().expect("wait") {
            return Some(s);
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
