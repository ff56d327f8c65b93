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

/// The real firmware core on the host as the MCU of the pty tests (`pty_stall.rs`,
/// `pty_radio.rs`): the bundled sample's IMU messages, in a loop, published into its channels
/// with TimerTicks re-stamped from the test's clock.
pub struct HostMcu {
    /// The core.
    pub mcu: firmware_mcu::mcu::Mcu,
    ch: &'static firmware_mcu::mcu::Channels,
    imu_producer: firmware_mcu::handoff::Producer<'static, { firmware_mcu::mcu::IMU_BUF }>,
    imu: Vec<heli_sensors::gx1::Gx1Message0C>,
    next: usize,
}

impl HostMcu {
    /// The core with the default configuration.
    pub fn new() -> Self {
        use heli_protocol::{SensorFrame, StreamDecoder};
        const SAMPLE: &[u8] = include_bytes!("../../../tests/data/sample-link.bin");
        let imu = StreamDecoder::<SensorFrame>::new()
            .feed(SAMPLE)
            .filter_map(Result::ok)
            .map(|f| {
                heli_sensors::gx1::Gx1Message0C::decode(&f.imu_message).expect("an IMU message")
            })
            .collect();
        let ch: &'static firmware_mcu::mcu::Channels =
            Box::leak(Box::new(firmware_mcu::mcu::Channels::new()));
        Self {
            mcu: firmware_mcu::mcu::Mcu::new(firmware_mcu::mcu::Config::default()),
            ch,
            imu_producer: ch.imu.producer().expect("imu producer"),
            imu,
            next: 0,
        }
    }

    /// The next IMU message, its first byte at MCU time `t_mcu_us` (`now_us` on the test's clock
    /// gives its 6.5536 ms TimerTicks), and the frame the core builds 150 µs later.
    pub fn imu_frame(
        &mut self,
        now_us: u64,
        t_mcu_us: u32,
    ) -> Option<[u8; heli_protocol::SENSOR_FRAME_LEN]> {
        let mut m = self.imu[self.next % self.imu.len()];
        self.next += 1;
        m.timer_ticks = (now_us * 10 / 65_536) as u16;
        let bytes = m.encode();
        for (i, b) in bytes.iter().enumerate() {
            self.imu_producer.write(i, *b);
        }
        self.imu_producer.publish(bytes.len(), t_mcu_us);
        self.mcu.service(self.ch, t_mcu_us.wrapping_add(150))
    }
}

/// `nav-daemon run --port <pty> --baud 230400` and `args` on a fresh pty pair, stderr piped,
/// given 500 ms to open the port.
pub struct PtyDaemon {
    /// The pair's master end (1 ms read timeout): the MCU's side of the link.
    pub master: serialport::TTYPort,
    /// The slave end, kept open for the test's length (the daemon has its own).
    _slave: serialport::TTYPort,
    /// The daemon.
    pub child: Child,
    /// Its pid, to signal it.
    pub pid: libc::pid_t,
}

impl PtyDaemon {
    /// Starts the daemon.
    pub fn spawn<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Self {
        use serialport::SerialPort;
        let (mut master, slave) = serialport::TTYPort::pair().expect("a pty pair");
        master
            .set_timeout(Duration::from_millis(1))
            .expect("timeout");
        let slave_path = slave.name().expect("pty name");
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_nav-daemon"))
            .args(["run", "--port", &slave_path, "--baud", "230400"])
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("nav-daemon starts");
        let pid = libc::pid_t::try_from(child.id()).expect("a pid");
        std::thread::sleep(Duration::from_millis(500));
        Self {
            master,
            _slave: slave,
            child,
            pid,
        }
    }
}

/// Writes what the pty takes of `bytes` now; returns how many it refused (lost, as on a UART
/// whose receiver is full).
pub fn write_what_fits(master: &mut serialport::TTYPort, bytes: &[u8]) -> usize {
    use std::io::Write;
    let mut pos = 0;
    while pos < bytes.len() {
        match master.write(&bytes[pos..]) {
            Ok(n) if n > 0 => pos += n,
            _ => break,
        }
    }
    bytes.len() - pos
}
