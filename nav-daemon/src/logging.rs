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
//!
//! *A reader that stalls.* A pipe or socket holds 64 KiB; a log reader that stops reading (a hung
//! journald, a paused `| tee`) made the next write block, and the loop with it: the soak found the
//! daemon stopped after about five minutes of health lines with its reader asleep. So when stderr
//! is a pipe or a socket, it is made non-blocking: a line that does not fit is dropped, the loop
//! goes on. (A terminal or a file is left alone: they do not fill, and a terminal's mode is
//! shared with the shell.)

use std::io::Write;

/// Makes stderr non-blocking when it is a pipe or a socket (see the module's *A reader that
/// stalls*). Returns whether it did.
pub fn unblock_stderr() -> bool {
    const STDERR: i32 = 2;
    // SAFETY: fstat and fcntl on fd 2 with a valid out-pointer; a failure leaves it as it was.
    #[allow(unsafe_code)]
    unsafe {
        let mut st: libc::stat = std::mem::zeroed();
        if libc::fstat(STDERR, &mut st) != 0 {
            return false;
        }
        let kind = st.st_mode & libc::S_IFMT;
        if kind != libc::S_IFIFO && kind != libc::S_IFSOCK {
            return false;
        }
        let flags = libc::fcntl(STDERR, libc::F_GETFL);
        flags >= 0 && libc::fcntl(STDERR, libc::F_SETFL, flags | libc::O_NONBLOCK) == 0
    }
}

/// Installs the logger (once; a second call is a no-op).
pub fn init() {
    unblock_stderr();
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
