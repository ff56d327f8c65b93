//! The daemon's log: the `log` facade, written to stderr by `env_logger` (levels from `RUST_LOG`,
//! default `info`).
//!
//! *Why not `eprintln!`.* `eprintln!` panics when stderr cannot be written — a log reader that
//! died, a closed pipe — so the first health line after that ended the daemon (and the servos'
//! commands with it). A logger drops a line it cannot write and carries on.
//!
//! *journald.* Under systemd (`JOURNAL_STREAM` set) each line starts with its syslog priority,
//! `<3>` error, `<4>` warning, `<6>` info, `<7>` debug, which journald takes as the entry's level
//! (`SyslogLevelPrefix=`, on by default) and strips; elsewhere lines read `nav-daemon: …`, with
//! `warning:` or `error:` before the message when it is one.

use std::io::Write;

/// Installs the logger (once; a second call is a no-op).
pub fn init() {
    let journald = std::env::var_os("JOURNAL_STREAM").is_some();
    let _ = env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info"))
        .target(env_logger::Target::Stderr)
        .format(move |buf, record| {
            let (priority, word) = match record.level() {
                log::Level::Error => (3, "error: "),
                log::Level::Warn => (4, "warning: "),
                log::Level::Info => (6, ""),
                log::Level::Debug | log::Level::Trace => (7, "debug: "),
            };
            if journald {
                writeln!(buf, "<{priority}>{word}{}", record.args())
            } else {
                writeln!(buf, "nav-daemon: {word}{}", record.args())
            }
        })
        .try_init();
}
