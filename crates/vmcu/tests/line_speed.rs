//! Line speed against UART speed: a GPS line at 115200 is read byte for byte by a UART the start-up
//! set to 115200 (with its first-byte times right), and is garbage with framing errors to one left at
//! 9600.

mod common;

use common::*;
use firmware_mcu::startup::StartupConfig;
use heli_protocol::Fresh;
use heli_vmcu::{HarnessConfig, SensorPort, VirtualMcu};

fn run(line_baud: u32, uart_baud: u32) -> (VirtualMcu, Vec<(u64, heli_protocol::SensorFrame)>) {
    let mut vm = VirtualMcu::new(HarnessConfig {
        gps_baud: line_baud,
        startup: StartupConfig {
            gps_baud: uart_baud,
            ..StartupConfig::DEFAULT
        },
        ..HarnessConfig::default()
    });
    inject_all(&mut vm, 5);
    let bytes = vm.run_until(5_100_000_000);
    let frames = frames(&bytes);
    (vm, frames)
}

#[test]
fn a_gps_at_115200_is_read_by_a_uart_at_115200_and_not_by_one_at_9600() {
    let (vm, frames) = run(115_200, 115_200);
    let sent = (0..)
        .take_while(|k| k * GPS_PERIOD_NS + 77_000_000 < 5_000_000_000)
        .count();
    let rx = vm.rx_counters(SensorPort::Gps);
    assert_eq!(rx.published as usize, sent);
    assert_eq!((rx.bytes_dropped, rx.truncated), (0, 0));
    assert_eq!(vm.framing_errors(SensorPort::Gps), 0);
    let fresh = frames
        .iter()
        .filter(|(_, f)| f.fresh.contains(Fresh::GPS_FRESH | Fresh::GPS_VALID))
        .count();
    assert_eq!(fresh, sent, "every NAV-SOL reaches a frame");

    let (vm, frames) = run(115_200, 9_600);
    assert_eq!(vm.rx_counters(SensorPort::Gps).published, 0);
    assert!(vm.framing_errors(SensorPort::Gps) > 0);
    assert!(!frames
        .iter()
        .any(|(_, f)| f.fresh.contains(Fresh::GPS_FRESH)));
    // The other lines are untouched.
    assert_eq!(vm.framing_errors(SensorPort::Imu), 0);
    assert_eq!(vm.framing_errors(SensorPort::Mag), 0);
}
