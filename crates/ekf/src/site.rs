//! The earth's magnetic field at the flying site: the World Magnetic Model (WMM2025, and WMM2020
//! for earlier dates) evaluated at a geodetic position on a GPS date.
//!
//! *Why the filter needs it.* The magnetometer gives the heading only against a reference: the
//! field's direction in NED at the site. Taking that reference from the magnetometer itself at
//! power-up ("learn") makes the heading at power-up the frame's north — a helicopter powered up
//! facing south-west then flies 220° off. The field's declination varies from −20° to +20° over
//! inhabited latitudes (and beyond near the magnetic poles), and its inclination from −70° to
//! +75°, so no single configured default serves every site either. The WMM gives both to about 0.3°
//! (its error model's σ_D at mid latitudes), from the first GPS fix's position and date.
//!
//! *Why this crate.* `world_magnetic_model` is `no_std`, carries both of the current coefficient
//! sets as constants (no file to ship or read at run time), and implements NOAA's error model, so
//! the filter can say how well it knows the heading. Writing the spherical-harmonic synthesis
//! ourselves would duplicate it.
//!
//! *Dates outside the model.* The bundled models cover 2020-01-01 to 2029-12-31. A recording made
//! earlier (or a receiver whose clock is wrong) is evaluated at the nearest covered date and the
//! result says so ([`SiteField::date_clamped`]): the field's secular change is about 0.1° of
//! declination a year, far better than no reference at all.

use nalgebra::Vector3;
use world_magnetic_model::time::Date;
use world_magnetic_model::uom::si::angle::{degree, radian};
use world_magnetic_model::uom::si::f32::{Angle, Length};
use world_magnetic_model::uom::si::length::meter;
use world_magnetic_model::uom::si::magnetic_flux_density::tesla;
use world_magnetic_model::{Error as WmmError, GeomagneticField};

use crate::geodesy::Geodetic;

/// Julian day of the GPS epoch, 1980-01-06.
const GPS_EPOCH_JULIAN_DAY: i32 = 2_444_245;

/// GPS time: the week number since 1980-01-06 (continuous, as NAV-SOL's `week`: no 1024-week
/// rollover) and the time of week.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsTime {
    /// Week number.
    pub week: u16,
    /// Time of week, s (0 ≤ tow < 604 800).
    pub tow_s: f64,
}

impl GpsTime {
    /// The calendar day (GPS time; the 18 s to UTC do not matter to a field model that changes by
    /// 0.1° a year), if the time is a valid one.
    pub fn date(&self) -> Option<Date> {
        if !(0.0..604_800.0).contains(&self.tow_s) {
            return None;
        }
        let day = i32::from(self.week) * 7 + (self.tow_s / 86_400.0) as i32;
        Date::from_julian_day(GPS_EPOCH_JULIAN_DAY + day).ok()
    }

    /// The GPS time at midnight (GPS) starting `date` (for the simulator and tests).
    pub fn at_start_of(date: Date) -> Self {
        let days = (date.to_julian_day() - GPS_EPOCH_JULIAN_DAY).max(0);
        Self {
            week: u16::try_from(days / 7).unwrap_or(u16::MAX),
            tow_s: f64::from(days % 7) * 86_400.0,
        }
    }
}

/// The field at a site on a date.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SiteField {
    /// The field in NED, T.
    pub field_ned_t: Vector3<f64>,
    /// The model's 1σ declination uncertainty there (NOAA's error model), rad.
    pub declination_sigma_rad: f64,
    /// The model's 1σ inclination uncertainty, rad.
    pub inclination_sigma_rad: f64,
    /// The date lay outside the bundled models, and the nearest covered date was used.
    pub date_clamped: bool,
}

impl SiteField {
    /// Declination (the field's horizontal direction east of true north), rad.
    pub fn declination_rad(&self) -> f64 {
        self.field_ned_t.y.atan2(self.field_ned_t.x)
    }

    /// Inclination (positive down), rad.
    pub fn inclination_rad(&self) -> f64 {
        let f = self.field_ned_t;
        f.z.atan2(f.x.hypot(f.y))
    }
}

/// Why the model could not be evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SiteError {
    /// The GPS time is not a date (time of week out of range).
    InvalidTime,
    /// The position is outside the model's domain (height −1…850 km, or not finite).
    Position,
}

impl core::fmt::Display for SiteError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::InvalidTime => f.write_str("the GPS time is not a valid date"),
            Self::Position => {
                f.write_str("the position is outside the magnetic model (height −1 to 850 km)")
            }
        }
    }
}

impl std::error::Error for SiteError {}

/// The WMM field at `site` on the day of `when`.
pub fn wmm(site: Geodetic, when: GpsTime) -> Result<SiteField, SiteError> {
    let date = when.date().ok_or(SiteError::InvalidTime)?;
    let lat = site.lat_rad.to_degrees();
    // The model takes longitudes in −180…180°.
    let lon = (site.lon_rad.to_degrees() + 180.0).rem_euclid(360.0) - 180.0;
    let eval = |date: Date| {
        GeomagneticField::new(
            Length::new::<meter>(site.h_m as f32),
            Angle::new::<degree>(lat as f32),
            Angle::new::<degree>(lon as f32),
            date,
        )
    };
    let (field, date_clamped) = match eval(date) {
        Ok(f) => (f, false),
        Err(WmmError::DateOutsideOfValidityRange { min_date, max_date }) => {
            let nearest = if date < min_date { min_date } else { max_date };
            (eval(nearest).map_err(|_| SiteError::Position)?, true)
        }
        Err(_) => return Err(SiteError::Position),
    };
    let t =
        |b: world_magnetic_model::uom::si::f32::MagneticFluxDensity| f64::from(b.get::<tesla>());
    Ok(SiteField {
        field_ned_t: Vector3::new(t(field.x()), t(field.y()), t(field.z())),
        declination_sigma_rad: f64::from(field.declination_uncertainty().get::<radian>()),
        inclination_sigma_rad: f64::from(field.inclination_uncertainty().get::<radian>()),
        date_clamped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_magnetic_model::time::Month;

    fn at(lat_deg: f64, lon_deg: f64, h_m: f64) -> Geodetic {
        Geodetic {
            lat_rad: lat_deg.to_radians(),
            lon_rad: lon_deg.to_radians(),
            h_m,
        }
    }

    fn day(y: i32, m: Month, d: u8) -> Date {
        Date::from_calendar_date(y, m, d).expect("a date")
    }

    #[test]
    fn gps_time_and_date_round_trip() {
        // 2026-12-18 is a Friday: GPS week 2449, day 5.
        let t = GpsTime::at_start_of(day(2026, Month::December, 18));
        assert_eq!((t.week, t.tow_s), (2449, 5.0 * 86_400.0));
        let later = GpsTime {
            tow_s: t.tow_s + 86_399.0,
            ..t
        };
        assert_eq!(later.date(), Some(day(2026, Month::December, 18)));
        assert_eq!(
            GpsTime {
                week: 0,
                tow_s: 0.0
            }
            .date(),
            Some(day(1980, Month::January, 6))
        );
        assert_eq!(
            GpsTime {
                week: 2449,
                tow_s: 604_800.0
            }
            .date(),
            None
        );
        assert_eq!(
            GpsTime {
                week: 2449,
                tow_s: f64::NAN
            }
            .date(),
            None
        );
    }

    #[test]
    fn the_field_matches_the_crate_example_and_noaa_at_paris() {
        // The crate's documented case: 37.03 N, 7.91 W, 100 m, 15 January 2029: D = −0.17°.
        let when = GpsTime::at_start_of(day(2029, Month::January, 15));
        let f = wmm(at(37.03, -7.91, 100.0), when).expect("inside the model");
        assert!(!f.date_clamped);
        assert!(
            (f.declination_rad().to_degrees() + 0.17).abs() < 0.01,
            "{f:?}"
        );
        // Paris, 1 July 2025: a small easterly declination (about 2°), a steep inclination (64°),
        // 48 µT: the magnitudes published for France (the crate's own tests check NOAA's values).
        let when = GpsTime::at_start_of(day(2025, Month::July, 1));
        let f = wmm(at(48.8566, 2.3522, 100.0), when).expect("inside the model");
        assert!(
            (1.0..3.0).contains(&f.declination_rad().to_degrees()),
            "{f:?}"
        );
        assert!(
            (63.0..66.0).contains(&f.inclination_rad().to_degrees()),
            "{f:?}"
        );
        assert!(
            (47.0..49.5).contains(&(f.field_ned_t.norm() * 1e6)),
            "{f:?}"
        );
        assert!(f.declination_sigma_rad > 0.0 && f.declination_sigma_rad.to_degrees() < 1.0);
    }

    #[test]
    fn a_date_outside_the_model_is_clamped_and_said_so() {
        let old = GpsTime::at_start_of(day(2008, Month::May, 1));
        let f = wmm(at(48.8566, 2.3522, 100.0), old).expect("clamped");
        let first = wmm(
            at(48.8566, 2.3522, 100.0),
            GpsTime::at_start_of(day(2020, Month::January, 1)),
        )
        .expect("inside");
        assert!(f.date_clamped && !first.date_clamped);
        assert_eq!(f.field_ned_t, first.field_ned_t);
    }

    #[test]
    fn a_position_outside_the_model_is_an_error() {
        let when = GpsTime::at_start_of(day(2026, Month::June, 1));
        assert_eq!(wmm(at(45.0, 5.0, -5_000.0), when), Err(SiteError::Position));
        assert_eq!(wmm(at(f64::NAN, 5.0, 0.0), when), Err(SiteError::Position));
        // Longitudes beyond ±180° wrap.
        let a = wmm(at(10.0, 190.0, 0.0), when).expect("wrapped");
        let b = wmm(at(10.0, -170.0, 0.0), when).expect("inside");
        assert!((a.field_ned_t - b.field_ned_t).norm() < 1e-9);
    }
}
