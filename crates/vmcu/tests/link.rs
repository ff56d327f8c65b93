//! The command path through the virtual MCU: a board that answers every frame flies the servos; when
//! it stops, the pilot gets them back within 40 ms; garbage on every port is dropped and counted.

mod common;

use common::*;
use heli_protocol::{CommandFrame, Mode, SensorFrame};
use heli_vmcu::{HarnessConfig, SensorPort, VirtualMcu};

const MS: u64 = 1_000_000;

/// Runs `seconds`, answering each frame 2 ms after it arrives while `answering(t)` holds. Returns
/// the frames received and the servo changes.
fn fly(
    vm: &mut VirtualMcu,
    seconds: u64,
    answering: impl Fn(u64) -> bool,
) -> Vec<(u64, SensorFrame)> {
    fly_with(vm, seconds, answering, |_, _| {})
}

/// As [`fly`], calling `each_ms(vm, t)` every simulated millisecond (to inject traffic in time order).
fn fly_with(
    vm: &mut VirtualMcu,
    seconds: u64,
    answering: impl Fn(u64) -> bool,
    mut each_ms: impl FnMut(&mut VirtualMcu, u64),
) -> Vec<(u64, SensorFrame)> {
    let mut received = Vec::new();
    let mut decoder = heli_protocol::StreamDecoder::<SensorFrame>::new();
    let mut t = 0;
    while t < seconds * 1000 * MS {
        t += MS;
        each_ms(vm, t);
        for b in vm.run_until(t) {
            if let Some(Ok(f)) = decoder.push(b.byte) {
                if answering(b.t_ns) {
                    let cmd = CommandFrame {
                        seq: f.seq,
                        frame_time_us: f.imu_mcu_time_us,
                        mode: Mode::Autonomous,
                        servo_us: [1600, 1400, 1550, 1500, 1800],
                    };
                    vm.send_to_mcu(b.t_ns + 2 * MS, &cmd.encode());
                }
                received.push((b.t_ns, f));
            }
        }
    }
    received
}

fn pilot(vm: &mut VirtualMcu, seconds: u64) {
    for k in 0..seconds * 50 {
        let t = k * 20 * MS + 500_000;
        for ch in 0..5 {
            vm.inject_pwm(ch, t, 1500 + 10 * ch as u16);
        }
        vm.inject_pwm(5, t, 1900); // mode switch: autonomous allowed
    }
}

#[test]
fn commands_fly_until_the_board_stops_then_the_pilot_within_40_ms() {
    let mut vm = VirtualMcu::new(HarnessConfig::default());
    inject_all(&mut vm, 4);
    pilot(&mut vm, 4);
    let stop_ns = 2_000 * MS;
    let frames = fly(&mut vm, 4, |t| t < stop_ns);
    let log = vm.take_servo_log();
    let autonomous = log
        .iter()
        .find(|c| c.outputs.mode == Mode::Autonomous)
        .expect("the board took over");
    assert_eq!(autonomous.outputs.widths_us, [1600, 1400, 1550, 1500, 1800]);
    // The last command arrives 2 ms after the last answered frame plus its 21 bytes on the wire.
    let last_answered = frames
        .iter()
        .filter(|(t, _)| *t < stop_ns)
        .map(|(t, _)| *t)
        .max()
        .expect("frames");
    let last_command_in = last_answered
        + 2 * MS
        + heli_protocol::COMMAND_FRAME_LEN as u64 * heli_vmcu::byte_time_ns(230_400);
    let failsafe = log
        .iter()
        .find(|c| c.t_ns > stop_ns && c.outputs.mode == Mode::Failsafe)
        .expect("failsafe");
    let after_ms = (failsafe.t_ns - last_command_in) as f64 / 1e6;
    println!("failsafe {after_ms:.2} ms after the last command's last byte");
    assert!(after_ms > 40.0 && after_ms <= 42.0, "{after_ms} ms");
    assert_eq!(
        failsafe.outputs.widths_us,
        [1500, 1510, 1520, 1530, 1540],
        "pilot pass-through"
    );
    assert!(
        frames
            .iter()
            .any(|(t, f)| *t > failsafe.t_ns && f.mode == Mode::Failsafe),
        "frames report it"
    );
    assert_eq!(
        vm.mcu().health().failsafe_entries,
        1,
        "the stop (the MCU starts in failsafe)"
    );
}

#[test]
fn garbage_on_every_port_is_dropped_counted_and_costs_only_itself() {
    let mut vm = VirtualMcu::new(HarnessConfig::default());
    inject_all(&mut vm, 3);
    let junk = |k: u64| -> Vec<u8> {
        (0..9u8)
            .map(|b| b.wrapping_mul(37).wrapping_add(k as u8))
            .collect()
    };
    // Bursts of junk on the IMU line, each between two messages (the line is idle there).
    for k in 0..20u64 {
        vm.inject(
            SensorPort::Imu,
            3 * MS + (10 + 5 * k) * IMU_PERIOD_NS + 9 * MS,
            &junk(k)[..4],
        );
    }
    // And on the link, every 50 ms from 0.5 s, sent when due (a UART cannot send in the past).
    let frames = fly_with(
        &mut vm,
        3,
        |_| true,
        |vm, t| {
            if t >= 500 * MS && t % (50 * MS) == 0 {
                vm.send_to_mcu(t, &junk(t / (50 * MS)));
            }
        },
    );
    let imu_frames = frames
        .iter()
        .filter(|(_, f)| imu_index(f).is_some())
        .count();
    let sent = 3_000_000_000u64.saturating_sub(3 * MS) / IMU_PERIOD_NS;
    assert!(
        imu_frames as u64 >= sent - 1,
        "{imu_frames} frames for {sent} IMU messages"
    );
    let h = vm.mcu().health();
    assert!(
        h.commands_rejected <= 20,
        "junk may at worst cost the command it hit: {}",
        h.commands_rejected
    );
    assert_eq!(
        h.imu_checksum_errors, 0,
        "the junk fell between messages: nothing valid lost"
    );
}

#[test]
fn a_byte_flood_on_a_sensor_line_costs_that_sensor_only_while_it_lasts() {
    let mut vm = VirtualMcu::new(HarnessConfig::default());
    // 1 s of back-to-back noise on the magnetometer line from 1.0 s, in place of its samples.
    let truth = inject_except(&mut vm, 4, |port, t| {
        port == SensorPort::Mag && (1_000 * MS..2_000 * MS).contains(&t)
    });
    let mut x = 0x1234_5678u32;
    let noise: Vec<u8> = (0..1920)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x as u8
        })
        .collect();
    vm.inject(SensorPort::Mag, 1_000 * MS, &noise);
    let frames = fly(&mut vm, 4, |_| true);
    let imu_frames = frames
        .iter()
        .filter(|(_, f)| imu_index(f).is_some())
        .count();
    assert!(
        imu_frames + 1 >= truth.imu_ns.len(),
        "the IMU is not affected: {imu_frames} of {}",
        truth.imu_ns.len()
    );
    let valid_mag_after = frames
        .iter()
        .filter(|(t, f)| *t > 2_200 * MS && f.fresh.contains(heli_protocol::Fresh::MAG_FRESH))
        .count();
    assert!(
        valid_mag_after > 100,
        "samples flow again after the flood: {valid_mag_after}"
    );
    let h = vm.mcu().health();
    assert!(h.mag_frame_errors > 0, "the noise was seen and rejected");
    println!(
        "flood: {} magnetometer frame errors, {:?}",
        h.mag_frame_errors,
        vm.mcu().health()
    );
}
