//! The sensor lines' speeds of a flight: what each sensor transmits at, the firmware's start-up set to
//! match, and the pin capture's line-settings records.
//!
//! The 3DM-GX1 runs at 38400 and the HMR2300 at 19200 (the firmware's start-up puts them there). The
//! u-blox's speed is whatever the receiver was left at — its factory 9600, or a speed stored by an
//! earlier configuration — and the firmware is told which ([`StartupConfig::gps_baud`]; its start-up
//! sends no CFG-PRT, so the receiver keeps its speed). A flight picks it from its seed
//! ([`SensorBauds::for_seed`]) so that every speed is flown: seed 1 (the default, the tables of
//! `docs/simulation.md` and the change indication) keeps the factory 9600, seeds 2-5 take 19200,
//! 38400, 57600 and 115200, and so on in turn.

use heli_capture::{LineSettings, Source};
use heli_vmcu::{HarnessConfig, StartupConfig};

/// The speeds a u-blox receiver is flown at, bit/s.
pub const GPS_BAUDS: [u32; 5] = [9_600, 19_200, 38_400, 57_600, 115_200];

/// The three sensor lines' speeds, bit/s (all 8N1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SensorBauds {
    /// 3DM-GX1.
    pub imu: u32,
    /// u-blox.
    pub gps: u32,
    /// HMR2300.
    pub mag: u32,
}

impl SensorBauds {
    /// The firmware's defaults: 38400, 9600, 19200.
    pub const DEFAULT: Self = Self {
        imu: 38_400,
        gps: 9_600,
        mag: 19_200,
    };

    /// The speeds of the flight with `seed`: the GPS at `GPS_BAUDS[(seed - 1) mod 5]` (seed 0 as 5),
    /// the others at their defaults.
    pub fn for_seed(seed: u64) -> Self {
        let n = GPS_BAUDS.len() as u64;
        let k = ((seed % n + n - 1) % n) as usize;
        Self {
            gps: GPS_BAUDS[k],
            ..Self::DEFAULT
        }
    }

    /// The firmware's start-up configuration for these lines (its defaults otherwise).
    pub fn startup(&self) -> StartupConfig {
        StartupConfig {
            imu_baud: self.imu,
            gps_baud: self.gps,
            ..StartupConfig::DEFAULT
        }
    }

    /// The virtual MCU's default settings with these line speeds and the firmware started for them.
    pub fn harness(&self) -> HarnessConfig {
        HarnessConfig {
            imu_baud: self.imu,
            gps_baud: self.gps,
            mag_baud: self.mag,
            startup: self.startup(),
            ..HarnessConfig::default()
        }
    }

    /// The line-settings records of a pin capture of these lines, and of the link at `link_baud`.
    pub fn line_settings(&self, link_baud: u32) -> [LineSettings; 5] {
        [
            LineSettings::uart_8n1(Source::Imu, self.imu),
            LineSettings::uart_8n1(Source::Gps, self.gps),
            LineSettings::uart_8n1(Source::Mag, self.mag),
            LineSettings::uart_8n1(Source::LinkToBoard, link_baud),
            LineSettings::uart_8n1(Source::LinkToMcu, link_baud),
        ]
    }
}

impl Default for SensorBauds {
    fn default() -> Self {
        Self::DEFAULT
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use heli_vmcu::SensorPort;

    #[test]
    fn every_gps_speed_is_flown_and_seed_1_keeps_the_factory_speed() {
        let speeds: Vec<u32> = (1..=5).map(|s| SensorBauds::for_seed(s).gps).collect();
        assert_eq!(speeds, GPS_BAUDS);
        assert_eq!(SensorBauds::for_seed(1), SensorBauds::DEFAULT);
        assert_eq!(SensorBauds::for_seed(6), SensorBauds::for_seed(1));
        assert_eq!(SensorBauds::for_seed(0).gps, 115_200);
    }

    #[test]
    fn the_firmware_is_started_for_the_lines_it_is_given() {
        let bauds = SensorBauds::for_seed(5);
        let h = bauds.harness();
        for port in [SensorPort::Imu, SensorPort::Gps, SensorPort::Mag] {
            assert_eq!(h.uart_baud(port), h.line_baud(port), "{port:?}");
        }
        assert_eq!(h.line_baud(SensorPort::Gps), 115_200);
        assert_eq!(bauds.line_settings(230_400)[1].baud, 115_200);
    }
}
