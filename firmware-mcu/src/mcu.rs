//! The main loop's logic: validation, IMU-relative timestamps, the 116-byte frame, the command link,
//! failsafe and servo outputs.
//!
//! The interrupt handlers ([`crate::framer`], [`crate::inputs`], [`crate::baro`]) only store bytes and
//! first-byte times into the [`Channels`]; everything that takes time happens here, at the lowest
//! priority, as the paper prescribes (§3.1.1): checking each message's validity where a checksum or
//! a range allows it, converting reception times into offsets from the IMU message, and formulating
//! one output message per IMU message.

use core::sync::atomic::{AtomicU32, Ordering};

use heli_protocol::{
    BaroField, CommandFrame, Fresh, GpsField, LinkDecoder, LinkEvent, MagField, MuxId, MuxSlot,
    PwmChannel, SensorFrame, Status, DOWNLINK_SYNC, MUX_CYCLE, PWM_CHANNELS, RADIO_PAYLOAD_MAX,
    SENSOR_FRAME_LEN, SERVO_CHANNELS,
};
use heli_sensors::gx1::{self, Gx1Message0C, TickPeriod};

pub use heli_protocol::Mode;
use heli_sensors::hmr2300::Hmr2300Sample;
use heli_sensors::ms5534::{self, Calibration};
use heli_sensors::ubx::{self, UbxMessage};

use crate::framer::{RxCounters, RxCountersSnapshot};
use crate::handoff::{DoubleBuffer, Message};
use crate::radio::Radio;

/// IMU message buffer: the 31-byte 0x0C reply (and 7-byte command replies).
pub const IMU_BUF: usize = 32;
/// GPS message buffer: NAV-SOL is 60 bytes on the wire.
pub const GPS_BUF: usize = 64;
/// Magnetometer sample buffer: 7 bytes.
pub const MAG_BUF: usize = 8;

/// Everything the interrupt handlers publish and the main loop reads. The board places one in a
/// `static`; each handler takes the producer of its own buffer.
pub struct Channels {
    /// IMU UART messages.
    pub imu: DoubleBuffer<IMU_BUF>,
    /// IMU UART counters.
    pub imu_rx: RxCounters,
    /// GPS UART messages.
    pub gps: DoubleBuffer<GPS_BUF>,
    /// GPS UART counters.
    pub gps_rx: RxCounters,
    /// Magnetometer UART messages.
    pub mag: DoubleBuffer<MAG_BUF>,
    /// Magnetometer UART counters.
    pub mag_rx: RxCounters,
    /// Barometer read-outs `[D1 lo, D1 hi, D2 lo, D2 hi]`.
    pub baro: DoubleBuffer<4>,
    /// Landing-gear switch states.
    pub switches: DoubleBuffer<1>,
    /// Pilot PWM widths, little-endian µs, in [`PwmChannel`] order.
    pub pwm: [DoubleBuffer<2>; PWM_CHANNELS],
    /// Receive overruns reported by the UART peripherals (the board's handlers count them here).
    pub uart_overruns: AtomicU32,
}

impl Default for Channels {
    fn default() -> Self {
        Self::new()
    }
}

impl Channels {
    /// Empty channels (usable in a `static`).
    pub const fn new() -> Self {
        Self {
            imu: DoubleBuffer::new(),
            imu_rx: RxCounters::new(),
            gps: DoubleBuffer::new(),
            gps_rx: RxCounters::new(),
            mag: DoubleBuffer::new(),
            mag_rx: RxCounters::new(),
            baro: DoubleBuffer::new(),
            switches: DoubleBuffer::new(),
            pwm: [const { DoubleBuffer::new() }; PWM_CHANNELS],
            uart_overruns: AtomicU32::new(0),
        }
    }
}

/// The main loop's settings. Defaults follow the paper's rates and our docs/firmware.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Config {
    /// Nominal IMU message period, µs (75 Hz).
    pub imu_period_us: u32,
    /// The IMU's TimerTicks period.
    pub tick_period: TickPeriod,
    /// With no valid IMU message for this long, the MCU sends frames on its own clock (IMU_GAP set,
    /// IMU message zeroed) so the board keeps seeing the other sensors and the mode.
    pub imu_timeout_us: u32,
    /// With no valid command for this long, the servos follow the pilot (3 frame periods).
    pub command_timeout_us: u32,
    /// A command answering a frame whose IMU message began more than this long ago (on the MCU's
    /// clock, from the frame's `imu_mcu_time_us`) is rejected as stale, however `seq` wrapped.
    pub command_max_age_us: u32,
    /// Sample age beyond which the magnetometer is stale.
    pub mag_timeout_us: u32,
    /// Sample age beyond which the barometer is stale.
    pub baro_timeout_us: u32,
    /// Sample age beyond which the GPS is stale.
    pub gps_timeout_us: u32,
    /// Pulse age beyond which a pilot PWM channel has no signal.
    pub pwm_timeout_us: u32,
    /// A mode-switch pulse shorter than this asks for manual control.
    pub mode_switch_manual_below_us: u16,
    /// A switch state must hold this long before the frame reports it.
    pub switch_debounce_us: u32,
    /// Servo limits, µs, in [`heli_protocol::ServoChannel`] order.
    pub servo_min_us: [u16; SERVO_CHANNELS],
    /// Servo limits, µs.
    pub servo_max_us: [u16; SERVO_CHANNELS],
    /// Pass-through value of a pilot channel that never had a signal, µs; 0 = no pulse (the servo holds
    /// where it is, as with a receiver that has not bound yet).
    pub servo_neutral_us: [u16; SERVO_CHANNELS],
    /// Reported in the mux slot: major << 8 | minor.
    pub firmware_version: u16,
    /// MAVLink system id of the MCU's own heartbeat until the daemon's relayed stream names its
    /// own (`[telemetry] system_id`; `radio::HeaderPeek`), so the ground sees one vehicle
    /// whoever speaks.
    pub radio_system_id: u8,
    /// MAVLink component id of the MCU's own heartbeat until the daemon's stream names its own.
    pub radio_component_id: u8,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            imu_period_us: 13_333,
            tick_period: TickPeriod::DEFAULT,
            imu_timeout_us: 40_000,
            command_timeout_us: 40_000,
            command_max_age_us: 40_000,
            mag_timeout_us: 50_000,
            baro_timeout_us: 250_000,
            gps_timeout_us: 1_000_000,
            pwm_timeout_us: 100_000,
            mode_switch_manual_below_us: 1500,
            switch_debounce_us: 20_000,
            servo_min_us: [1000; SERVO_CHANNELS],
            servo_max_us: [2000; SERVO_CHANNELS],
            servo_neutral_us: [0; SERVO_CHANNELS],
            firmware_version: 0x0001,
            radio_system_id: 1,
            radio_component_id: 1,
        }
    }
}

/// The MCU's health counters (wrapping u32; the mux slot carries their low 16 bits).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Health {
    /// IMU messages that failed their checksum.
    pub imu_checksum_errors: u32,
    /// IMU messages missed (TimerTicks gaps).
    pub imu_missed: u32,
    /// UBX frames with a bad checksum or layout.
    pub gps_checksum_errors: u32,
    /// HMR2300 samples with a bad terminator or range.
    pub mag_frame_errors: u32,
    /// MS5534 read-outs outside range.
    pub baro_range_errors: u32,
    /// Command frames rejected (CRC, version, mode, stale: answering no frame of the last
    /// [`Config::command_max_age_us`]).
    pub commands_rejected: u32,
    /// Times the MCU entered failsafe.
    pub failsafe_entries: u32,
    /// Sensor frames not sent because the link was still busy.
    pub frames_not_sent: u32,
}

/// A validated sample and when its first byte arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Sample<T> {
    value: T,
    t_us: u32,
    generation: u32,
}

/// How many sent frames [`Mcu`] remembers for the commands' freshness check: 40 ms hold 4 frames at
/// 75 Hz, but a burst after a stall of the IMU's delivery can put a dozen frames into 45 ms (seen
/// under QEMU); 16 keep every frame of the last 40 ms in any case a 38400-baud IMU line allows
/// (a 31-byte message takes 8.1 ms: at most 5 in 40 ms) with room for such bursts. A command
/// answering a frame that dropped out is refused (128 bytes of RAM).
pub const SENT_FRAMES_KEPT: usize = 16;

/// The `(seq, imu_mcu_time_us)` of the last [`SENT_FRAMES_KEPT`] frames sent, each in the slot of its
/// `seq` modulo [`SENT_FRAMES_KEPT`] (consecutive frames have consecutive `seq`): what a command must
/// echo.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SentFrames {
    slots: [Option<(u8, u32)>; SENT_FRAMES_KEPT],
}

impl SentFrames {
    const fn new() -> Self {
        Self {
            slots: [None; SENT_FRAMES_KEPT],
        }
    }

    fn slot(seq: u8) -> usize {
        usize::from(seq) % SENT_FRAMES_KEPT
    }

    fn note(&mut self, seq: u8, t_us: u32) {
        if let Some(slot) = self.slots.get_mut(Self::slot(seq)) {
            *slot = Some((seq, t_us));
        }
    }

    /// Whether `cmd` answers a frame sent (by this record) whose IMU time is at most `max_age_us`
    /// before `now_us`. The age is taken from the record, not from the command.
    fn fresh(&self, cmd: &CommandFrame, now_us: u32, max_age_us: u32) -> bool {
        self.slots
            .get(Self::slot(cmd.seq))
            .copied()
            .flatten()
            .is_some_and(|(seq, t_us)| {
                seq == cmd.seq
                    && t_us == cmd.frame_time_us
                    && now_us.wrapping_sub(t_us) <= max_age_us
            })
    }
}

/// Servo outputs decided by [`Mcu::servo_outputs`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServoOutputs {
    /// Who is flying.
    pub mode: Mode,
    /// Pulse widths to apply, µs, clamped to the configured limits; 0 = no pulse.
    pub widths_us: [u16; SERVO_CHANNELS],
}

/// The main loop's state.
pub struct Mcu {
    config: Config,
    seq: u8,
    mux_index: usize,
    health: Health,
    mode: Mode,
    // IMU
    imu_generation: u32,
    last_ticks: Option<u16>,
    last_imu_us: Option<u32>,
    next_heartbeat_us: Option<u32>,
    imu_gap: bool,
    imu_gains: [u16; 3],
    sensors_absent: u8,
    // Other sensors: latest valid sample, and the generation of the one the last frame carried.
    mag: Option<Sample<[i16; 3]>>,
    mag_seen: u32,
    mag_sent: u32,
    baro: Option<Sample<(u16, u16)>>,
    baro_seen: u32,
    baro_sent: u32,
    baro_calibration: Option<(Calibration, [u16; 4])>,
    gps: Option<Sample<GpsField>>,
    gps_seen: u32,
    gps_sent: u32,
    gps_acks: u32,
    /// Week of the latest NAV-SOL with wknSet (0: none yet), for the mux slot.
    gps_week: u16,
    switches_reported: u8,
    switches_pending: Option<(u8, u32)>,
    switches_seen: u32,
    pwm: [Option<Sample<u16>>; PWM_CHANNELS],
    pilot_last_valid_us: [Option<u16>; SERVO_CHANNELS],
    // Command link: commands and DOWNLINK frames
    commands: LinkDecoder<CommandFrame>,
    /// When a valid command or DOWNLINK frame last arrived: the daemon is silent past
    /// [`Config::command_timeout_us`] (the failsafe's timeout) and the MCU then heartbeats itself.
    last_link_us: Option<u32>,
    radio: Radio,
    sent: SentFrames,
    last_command: Option<(CommandFrame, u32)>,
}

impl Mcu {
    /// A main loop with this configuration; the servos follow the pilot until commands arrive.
    pub fn new(config: Config) -> Self {
        Self {
            config,
            seq: 0,
            mux_index: 0,
            health: Health::default(),
            mode: Mode::Failsafe,
            imu_generation: 0,
            last_ticks: None,
            last_imu_us: None,
            next_heartbeat_us: None,
            imu_gap: false,
            imu_gains: [0; 3],
            sensors_absent: 0,
            mag: None,
            mag_seen: 0,
            mag_sent: 0,
            baro: None,
            baro_seen: 0,
            baro_sent: 0,
            baro_calibration: None,
            gps: None,
            gps_seen: 0,
            gps_sent: 0,
            gps_acks: 0,
            gps_week: 0,
            switches_reported: 0,
            switches_pending: None,
            switches_seen: 0,
            pwm: [None; PWM_CHANNELS],
            pilot_last_valid_us: [None; SERVO_CHANNELS],
            commands: LinkDecoder::new(DOWNLINK_SYNC),
            last_link_us: None,
            radio: Radio::new(),
            sent: SentFrames::new(),
            last_command: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The health counters.
    pub fn health(&self) -> Health {
        self.health
    }

    /// The mode decided last.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The barometer's calibration words, read at start-up (they validate every read-out and travel
    /// in the mux slot). Implausible words leave the barometer uncalibrated.
    pub fn set_baro_calibration(&mut self, words: [u16; 4]) {
        self.baro_calibration = Calibration::from_words(words).ok().map(|c| (c, words));
    }

    /// The IMU's gain scales as read from its EEPROM (0 = not read), for the mux slot.
    pub fn set_imu_gains(&mut self, gains: [u16; 3]) {
        self.imu_gains = gains;
    }

    /// Sensors that did not answer at start-up (bit 0 IMU, 1 GPS, 2 magnetometer, 3 barometer).
    pub fn set_sensors_absent(&mut self, bits: u8) {
        self.sensors_absent = bits & 0x0F;
    }

    /// UBX acknowledgements seen (start-up diagnostics).
    pub fn gps_acks(&self) -> u32 {
        self.gps_acks
    }

    /// The command in force, if any, and when it was validated (MCU µs clock).
    pub fn last_command(&self) -> Option<(CommandFrame, u32)> {
        self.last_command
    }

    /// The radio relay: its counters, its transmit ring for the radio UART
    /// ([`Radio::take_tx`]), its receive ring ([`Radio::on_rx_bytes`]) and the UPLINK frame to send
    /// after each sensor frame ([`Radio::uplink_frame`]).
    pub fn radio(&mut self) -> &mut Radio {
        &mut self.radio
    }

    /// The board could not start sending a frame because the previous one was still going out.
    pub fn note_frame_not_sent(&mut self) {
        self.health.frames_not_sent = self.health.frames_not_sent.wrapping_add(1);
    }

    /// The main loop's work at `now_us`: takes whatever the handlers published, validates it, and
    /// returns the encoded frame when a new valid IMU message (or, with the IMU silent, the MCU's own
    /// 75 Hz clock) calls for one.
    pub fn service(&mut self, ch: &Channels, now_us: u32) -> Option<[u8; SENSOR_FRAME_LEN]> {
        self.take_inputs(ch, now_us);
        self.mode = self.decide_mode(now_us);
        let silent = self
            .last_link_us
            .is_none_or(|t| now_us.wrapping_sub(t) > self.config.command_timeout_us);
        self.radio.heartbeat(
            silent,
            now_us,
            (self.config.radio_system_id, self.config.radio_component_id),
            self.switches_reported == 0,
        );
        let imu = ch
            .imu
            .latest()
            .ok()
            .filter(|m| m.generation != self.imu_generation);
        if let Some(message) = imu {
            self.imu_generation = message.generation;
            if let Some(frame) = self.on_imu_message(&message, ch, now_us) {
                return Some(frame);
            }
        }
        self.heartbeat(ch, now_us)
    }

    fn on_imu_message(
        &mut self,
        message: &Message<IMU_BUF>,
        ch: &Channels,
        now_us: u32,
    ) -> Option<[u8; SENSOR_FRAME_LEN]> {
        let bytes = message.bytes();
        if bytes.first() != Some(&gx1::CMD_QUAT_VECTORS) {
            return None; // a command reply (start-up's business), not data
        }
        let Ok(imu) = Gx1Message0C::decode_slice(bytes) else {
            self.health.imu_checksum_errors = self.health.imu_checksum_errors.wrapping_add(1);
            self.imu_gap = true;
            return None;
        };
        if let Some(previous) = self.last_ticks {
            // u32 arithmetic: no soft double (the M4F's FPU is single precision) and no 64-bit
            // division helper. A tick rounded down to whole µs (6553 of 6553.6) is exact enough to
            // count 13 333 µs periods; 65535 ticks × 6553 µs fits a u32.
            let tick_us =
                u32::try_from(self.config.tick_period.cycles_10mhz()).unwrap_or(u32::MAX) / 10;
            let elapsed_us =
                u32::from(gx1::ticks_delta(previous, imu.timer_ticks)).saturating_mul(tick_us);
            let period_us = self.config.imu_period_us.max(1);
            let periods = elapsed_us.saturating_add(period_us / 2) / period_us;
            if periods > 1 {
                self.health.imu_missed = self.health.imu_missed.wrapping_add(periods - 1);
                self.imu_gap = true;
            }
        }
        self.last_ticks = Some(imu.timer_ticks);
        self.last_imu_us = Some(message.t_first_us);
        self.next_heartbeat_us = Some(message.t_first_us.wrapping_add(self.config.imu_timeout_us));
        let mut imu_message = [0u8; 31];
        imu_message.copy_from_slice(bytes.get(..31)?);
        Some(self.frame(ch, imu_message, message.t_first_us, now_us))
    }

    /// With the IMU silent past its timeout, a frame every IMU period on the MCU's own clock.
    fn heartbeat(&mut self, ch: &Channels, now_us: u32) -> Option<[u8; SENSOR_FRAME_LEN]> {
        let due = *self
            .next_heartbeat_us
            .get_or_insert(now_us.wrapping_add(self.config.imu_timeout_us));
        let late_us = now_us.wrapping_sub(due) as i32;
        if late_us < 0 {
            return None;
        }
        // The next one is due a period after this one was due (not after it was noticed), so polling
        // late does not slow the rate; after a long stall, start again from now rather than catch up.
        let period = self.config.imu_period_us;
        let next = if (late_us as u32) < period {
            due.wrapping_add(period)
        } else {
            now_us.wrapping_add(period)
        };
        self.next_heartbeat_us = Some(next);
        self.imu_gap = true;
        Some(self.frame(ch, [0; 31], now_us, now_us))
    }

    /// Builds and encodes one frame around the IMU message whose first byte arrived at `t_imu_us`.
    fn frame(
        &mut self,
        ch: &Channels,
        imu_message: [u8; 31],
        t_imu_us: u32,
        now_us: u32,
    ) -> [u8; SENSOR_FRAME_LEN] {
        let offset = |t_us: u32| t_us.wrapping_sub(t_imu_us) as i32;
        let mut fresh = 0u8;
        let mut flag = |sample_t: Option<(u32, u32)>,
                        sent: &mut u32,
                        timeout_us: u32,
                        fresh_bit: u8,
                        valid_bit: u8| {
            if let Some((t_us, generation)) = sample_t {
                if generation != *sent {
                    fresh |= fresh_bit;
                    *sent = generation;
                }
                if now_us.wrapping_sub(t_us) <= timeout_us {
                    fresh |= valid_bit;
                }
            }
        };
        let cfg = self.config;
        flag(
            self.mag.map(|s| (s.t_us, s.generation)),
            &mut self.mag_sent,
            cfg.mag_timeout_us,
            Fresh::MAG_FRESH,
            Fresh::MAG_VALID,
        );
        flag(
            self.baro.map(|s| (s.t_us, s.generation)),
            &mut self.baro_sent,
            cfg.baro_timeout_us,
            Fresh::BARO_FRESH,
            Fresh::BARO_VALID,
        );
        flag(
            self.gps.map(|s| (s.t_us, s.generation)),
            &mut self.gps_sent,
            cfg.gps_timeout_us,
            Fresh::GPS_FRESH,
            Fresh::GPS_VALID,
        );
        let mut status = 0u8;
        if core::mem::take(&mut self.imu_gap) {
            status |= Status::IMU_GAP;
        }
        if self.baro_calibration.is_some() {
            status |= Status::BARO_CALIBRATED;
        }
        let mut pwm_us = [0u16; PWM_CHANNELS];
        for (out, sample) in pwm_us.iter_mut().zip(self.pwm.iter()) {
            if let Some(s) = sample.filter(|s| now_us.wrapping_sub(s.t_us) <= cfg.pwm_timeout_us) {
                *out = s.value;
            }
        }
        let mux_id = MUX_CYCLE
            .get(self.mux_index)
            .copied()
            .unwrap_or(MuxId::BaroW1);
        self.mux_index = (self.mux_index + 1) % MUX_CYCLE.len();
        let frame = SensorFrame {
            seq: self.seq,
            mode: self.mode,
            status: Status(status),
            fresh: Fresh(fresh),
            imu_message,
            imu_mcu_time_us: t_imu_us,
            mag: self.mag.map_or(MagField::default(), |s| MagField {
                counts: s.value,
                offset_us: offset(s.t_us),
            }),
            baro: self.baro.map_or(BaroField::default(), |s| BaroField {
                d1: s.value.0,
                d2: s.value.1,
                offset_us: offset(s.t_us),
            }),
            gps: self.gps.map_or(GpsField::default(), |s| GpsField {
                offset_us: offset(s.t_us),
                ..s.value
            }),
            switches: self.switches_reported,
            pwm_us,
            mux: MuxSlot::new(mux_id, self.mux_value(mux_id, ch)),
        };
        self.sent.note(self.seq, t_imu_us);
        self.seq = self.seq.wrapping_add(1);
        self.radio.sensor_frame_built();
        frame.encode()
    }

    fn mux_value(&self, id: MuxId, ch: &Channels) -> u16 {
        let low = |v: u32| (v & 0xFFFF) as u16;
        let words = self.baro_calibration.map_or([0; 4], |(_, w)| w);
        let (imu, gps, mag): (RxCountersSnapshot, RxCountersSnapshot, RxCountersSnapshot) = (
            ch.imu_rx.snapshot(),
            ch.gps_rx.snapshot(),
            ch.mag_rx.snapshot(),
        );
        let link = self.commands.stats();
        match id {
            MuxId::BaroW1 => words[0],
            MuxId::BaroW2 => words[1],
            MuxId::BaroW3 => words[2],
            MuxId::BaroW4 => words[3],
            MuxId::FirmwareVersion => self.config.firmware_version,
            MuxId::ImuGyroGainScale => self.imu_gains[0],
            MuxId::ImuAccelGainScale => self.imu_gains[1],
            MuxId::ImuMagGainScale => self.imu_gains[2],
            MuxId::SensorsAbsent => u16::from(self.sensors_absent),
            MuxId::GpsWeek => self.gps_week,
            MuxId::ImuChecksumErrors => low(self.health.imu_checksum_errors),
            MuxId::ImuBytesDropped => low(imu.bytes_dropped),
            MuxId::ImuMissedMessages => low(self.health.imu_missed),
            MuxId::GpsChecksumErrors => low(self.health.gps_checksum_errors),
            MuxId::GpsBytesDropped => low(gps.bytes_dropped),
            MuxId::MagFrameErrors => low(self.health.mag_frame_errors),
            MuxId::MagBytesDropped => low(mag.bytes_dropped),
            MuxId::BaroRangeErrors => low(self.health.baro_range_errors),
            MuxId::UartOverruns => low(ch.uart_overruns.load(Ordering::Relaxed)),
            MuxId::CommandsRejected => low(self.health.commands_rejected),
            MuxId::LinkBytesDropped => low(link.bytes_dropped),
            MuxId::FailsafeEntries => low(self.health.failsafe_entries),
            MuxId::FramesNotSent => low(self.health.frames_not_sent),
        }
    }

    /// Takes and validates the new messages of every non-IMU source.
    fn take_inputs(&mut self, ch: &Channels, now_us: u32) {
        if let Some(m) = fresh(&ch.mag, &mut self.mag_seen) {
            match Hmr2300Sample::decode_slice(m.bytes()).and_then(Hmr2300Sample::check_range) {
                Ok(s) => {
                    self.mag = Some(Sample {
                        value: [s.x, s.y, s.z],
                        t_us: m.t_first_us,
                        generation: m.generation,
                    })
                }
                Err(_) => {
                    self.health.mag_frame_errors = self.health.mag_frame_errors.wrapping_add(1)
                }
            }
        }
        if let Some(m) = fresh(&ch.baro, &mut self.baro_seen) {
            if let [d1lo, d1hi, d2lo, d2hi] = *m.bytes() {
                let (d1, d2) = (
                    u16::from_le_bytes([d1lo, d1hi]),
                    u16::from_le_bytes([d2lo, d2hi]),
                );
                let plausible = match &self.baro_calibration {
                    Some((cal, _)) => {
                        ms5534::measure(cal, d1, d2, &ms5534::Limits::OPERATING).is_ok()
                    }
                    None => false,
                };
                if plausible {
                    self.baro = Some(Sample {
                        value: (d1, d2),
                        t_us: m.t_first_us,
                        generation: m.generation,
                    });
                } else {
                    self.health.baro_range_errors = self.health.baro_range_errors.wrapping_add(1);
                }
            }
        }
        if let Some(m) = fresh(&ch.gps, &mut self.gps_seen) {
            match ubx::decode_frame(m.bytes()).and_then(|f| UbxMessage::decode(&f)) {
                Ok(UbxMessage::NavSol(sol)) => {
                    if sol.flags & ubx::flags::WKN_SET != 0 {
                        self.gps_week = u16::try_from(sol.week).unwrap_or(0);
                    }
                    let value = GpsField {
                        ecef_cm: sol.ecef_cm,
                        ecef_vel_cmps: sol.ecef_vel_cmps,
                        p_acc_cm: GpsField::saturate_acc(sol.p_acc_cm),
                        s_acc_cmps: GpsField::saturate_acc(sol.s_acc_cmps),
                        fix: sol.gps_fix.raw(),
                        flags: sol.flags,
                        num_sv: sol.num_sv,
                        itow_ms: sol.itow_ms,
                        offset_us: 0,
                    };
                    self.gps = Some(Sample {
                        value,
                        t_us: m.t_first_us,
                        generation: m.generation,
                    });
                }
                Ok(UbxMessage::AckAck(_)) => self.gps_acks = self.gps_acks.wrapping_add(1),
                Ok(_) => {}
                Err(_) => {
                    self.health.gps_checksum_errors =
                        self.health.gps_checksum_errors.wrapping_add(1)
                }
            }
        }
        if let Some(m) = fresh(&ch.switches, &mut self.switches_seen) {
            if let Some(&closed) = m.bytes().first() {
                self.switches_pending = Some((closed, m.t_first_us));
            }
        }
        if let Some((closed, since)) = self.switches_pending {
            if now_us.wrapping_sub(since) >= self.config.switch_debounce_us {
                self.switches_reported = closed;
                self.switches_pending = None;
            }
        }
        for (k, (buffer, sample)) in ch.pwm.iter().zip(self.pwm.iter_mut()).enumerate() {
            if let Ok(m) = buffer.latest() {
                if sample.is_none_or(|s| s.generation != m.generation) {
                    if let [lo, hi] = *m.bytes() {
                        let width = u16::from_le_bytes([lo, hi]);
                        *sample = Some(Sample {
                            value: width,
                            t_us: m.t_first_us,
                            generation: m.generation,
                        });
                        if let Some(last) = self.pilot_last_valid_us.get_mut(k) {
                            *last = Some(width);
                        }
                    }
                }
            }
        }
    }

    /// Feeds bytes received from the board. Valid, current commands are kept; everything else is
    /// counted and dropped. Current: the command echoes the `seq` and `imu_mcu_time_us` of one of
    /// the last [`SENT_FRAMES_KEPT`] frames sent, and that frame's IMU time is at most
    /// [`Config::command_max_age_us`] before `now_us` (docs/protocol.md, "Freshness").
    pub fn on_link_bytes(&mut self, bytes: &[u8], now_us: u32) {
        let max_age_us = self.config.command_max_age_us;
        let mut rejected = 0u32;
        let mut accepted = None;
        let mut heard = false;
        let (sent, radio) = (&self.sent, &mut self.radio);
        self.commands.feed(bytes, |event| match event {
            LinkEvent::Frame(cmd) if sent.fresh(&cmd, now_us, max_age_us) => accepted = Some(cmd),
            LinkEvent::Frame(_) | LinkEvent::FrameError(_) => rejected += 1,
            LinkEvent::Radio(frame) => {
                heard = true;
                let mut payload = [0u8; RADIO_PAYLOAD_MAX];
                match frame.unstuff(&mut payload) {
                    Ok(n) => radio.relay_down(payload.get(..n).unwrap_or(&[])),
                    Err(_) => radio.note_downlink_error(),
                }
            }
            LinkEvent::RadioError(_) => radio.note_downlink_error(),
        });
        self.health.commands_rejected = self.health.commands_rejected.wrapping_add(rejected);
        if let Some(cmd) = accepted {
            self.last_command = Some((cmd, now_us));
            heard = true;
        }
        if heard {
            self.last_link_us = Some(now_us);
        }
    }

    /// Who flies now: the pilot's switch first, then the command link's freshness, then the board.
    fn decide_mode(&mut self, now_us: u32) -> Mode {
        let switch = self
            .pwm
            .get(PwmChannel::ModeSwitch as usize)
            .copied()
            .flatten();
        let pilot_manual = switch.is_some_and(|s| {
            now_us.wrapping_sub(s.t_us) <= self.config.pwm_timeout_us
                && s.value < self.config.mode_switch_manual_below_us
        });
        let command = self
            .last_command
            .filter(|(_, t)| now_us.wrapping_sub(*t) <= self.config.command_timeout_us);
        let mode = match (pilot_manual, command) {
            (true, _) => Mode::Manual,
            (false, None) => Mode::Failsafe,
            (false, Some((cmd, _))) => cmd.mode,
        };
        if mode == Mode::Failsafe && self.mode != Mode::Failsafe {
            self.health.failsafe_entries = self.health.failsafe_entries.wrapping_add(1);
        }
        self.mode = mode;
        mode
    }

    /// The servo outputs at `now_us`: the board's command in autonomous mode, the pilot's inputs
    /// otherwise, clamped to the configured limits. Call after every command and on a timer.
    pub fn servo_outputs(&mut self, ch: &Channels, now_us: u32) -> ServoOutputs {
        self.take_inputs(ch, now_us);
        let mode = self.decide_mode(now_us);
        let mut widths_us = self.config.servo_neutral_us;
        match (mode, self.last_command) {
            (Mode::Autonomous, Some((cmd, _))) => widths_us = cmd.servo_us,
            _ => {
                for (out, pilot) in widths_us.iter_mut().zip(self.pilot_last_valid_us.iter()) {
                    if let Some(w) = pilot {
                        *out = *w;
                    }
                }
            }
        }
        for ((w, lo), hi) in widths_us
            .iter_mut()
            .zip(self.config.servo_min_us)
            .zip(self.config.servo_max_us)
        {
            if *w != 0 {
                *w = (*w).clamp(lo, hi.max(lo));
            }
        }
        ServoOutputs { mode, widths_us }
    }
}

/// The latest message of `buffer` if it is newer than `seen` (which is updated).
fn fresh<const N: usize>(buffer: &DoubleBuffer<N>, seen: &mut u32) -> Option<Message<N>> {
    let m = buffer.latest().ok()?;
    if m.generation == *seen {
        return None;
    }
    *seen = m.generation;
    Some(m)
}

#[cfg(test)]
#[path = "mcu_tests.rs"]
mod tests;
