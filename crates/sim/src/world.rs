//! Where, when and facing which way a simulated flight starts, drawn from its seed.
//!
//! *Why it is drawn.* A simulator that always flies at one site, facing north, hides every
//! assumption the filter makes about the heading and the field: a filter that takes the heading at
//! power-up as north, or a field that has no declination, passes such a simulator and flies a real
//! helicopter 140° off. So each seed draws:
//!
//! * the **site**: latitude uniform in −60…+60° (the field's inclination then spans about −75…+75°
//!   and its declination −30…+30°), longitude uniform over the globe, height 0–1500 m;
//! * the **date**: uniform over 2025-01-01…2029-12-31 (WMM2025's span), at a uniform time of day;
//! * the **true field**: the World Magnetic Model there and then, plus a local anomaly the model
//!   cannot know, drawn from NOAA's error model (declination and inclination errors with the model's
//!   own σ at that place, intensity 1 % 1σ): the filter, which takes the model's field, is wrong by
//!   as much as a real one would be;
//! * the **heading on the skids**: uniform over 0–360°.
//!
//! [`World::paper`] is the fixed world of the paper's own flights, for tests that compare against
//! a figure measured there.

use heli_ekf::geodesy::Geodetic;
use heli_ekf::site::{self, GpsTime};
use nalgebra::{Rotation3, Vector3};

use crate::rng::Rng;

/// RNG stream of the world draw (independent of every sensor's and the truth's).
const WORLD_STREAM: u64 = 0x3_0000;

/// The flight's world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct World {
    /// Take-off point: latitude, longitude \[deg\], ellipsoidal height \[m\].
    pub site: [f64; 3],
    /// GPS time at the start of the simulation.
    pub start: GpsTime,
    /// The helicopter's heading on the skids \[rad\], from true north.
    pub heading_rad: f64,
    /// The true field at the site, NED \[µT\].
    pub field_ned_ut: [f64; 3],
    /// The declination the World Magnetic Model gives there \[deg\] (what a user of PX4 sets, or
    /// its own lookup finds).
    pub wmm_declination_deg: f64,
}

impl World {
    /// The world of seed `seed`.
    pub fn draw(seed: u64) -> Self {
        let mut rng = Rng::stream(seed, WORLD_STREAM);
        let lat = rng.uniform_in(-60.0, 60.0);
        let lon = rng.uniform_in(-180.0, 180.0);
        let h = rng.uniform_in(0.0, 1500.0);
        // 2025-01-01 is GPS week 2347, day 3 (Wednesday); 1826 days to 2029-12-31.
        let day0 = 2347 * 7 + 3;
        let day = day0 + (rng.uniform() * 1826.0) as u32;
        let start = GpsTime {
            week: (day / 7) as u16,
            tow_s: f64::from(day % 7) * 86_400.0 + (rng.uniform() * 86_400.0).floor(),
        };
        let heading_rad = rng.uniform_in(0.0, core::f64::consts::TAU);
        let (anomaly_d, anomaly_i, anomaly_f) = (rng.normal(), rng.normal(), rng.normal());
        let site_geo = geodetic([lat, lon, h]);
        let model = site::wmm(site_geo, start).unwrap_or_else(|_| Self::paper_model(start));
        let field = perturbed(
            model.field_ned_t * 1e6,
            anomaly_d * model.declination_sigma_rad,
            anomaly_i * model.inclination_sigma_rad,
            1.0 + 0.01 * anomaly_f,
        );
        Self {
            site: [lat, lon, h],
            start,
            heading_rad,
            field_ned_ut: field.into(),
            wmm_declination_deg: model.declination_rad().to_degrees(),
        }
    }

    /// The paper's world: Paris (48.8566 N, 2.3522 E, 100 m), facing north, on 2026-12-18 at 12:00,
    /// the field exactly the model's.
    pub fn paper() -> Self {
        let start = GpsTime {
            week: 2449,
            tow_s: 5.0 * 86_400.0 + 43_200.0,
        };
        let site = [48.8566, 2.3522, 100.0];
        let model = Self::paper_model(start);
        Self {
            site,
            start,
            heading_rad: 0.0,
            field_ned_ut: (model.field_ned_t * 1e6).into(),
            wmm_declination_deg: model.declination_rad().to_degrees(),
        }
    }

    /// The model at Paris on `start` (always inside the model's domain).
    fn paper_model(start: GpsTime) -> site::SiteField {
        site::wmm(geodetic([48.8566, 2.3522, 100.0]), start).unwrap_or(site::SiteField {
            field_ned_t: Vector3::new(20.9e-6, 0.7e-6, 43.7e-6),
            declination_sigma_rad: 0.006,
            inclination_sigma_rad: 0.0035,
            date_clamped: true,
        })
    }

    /// The take-off point, geodetic.
    pub fn site_geodetic(&self) -> Geodetic {
        geodetic(self.site)
    }
}

fn geodetic(site: [f64; 3]) -> Geodetic {
    Geodetic {
        lat_rad: site[0].to_radians(),
        lon_rad: site[1].to_radians(),
        h_m: site[2],
    }
}

/// The field turned by `d_rad` about the vertical (declination), its inclination raised by `i_rad`,
/// its intensity scaled by `scale`.
fn perturbed(f: Vector3<f64>, d_rad: f64, i_rad: f64, scale: f64) -> Vector3<f64> {
    let h = f.xy().norm();
    let incl = f.z.atan2(h) + i_rad;
    let decl = f.y.atan2(f.x);
    let n = f.norm() * scale;
    let level = Vector3::new(n * incl.cos(), 0.0, n * incl.sin());
    Rotation3::from_axis_angle(&Vector3::z_axis(), decl + d_rad) * level
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_seed_draws_its_own_world_and_the_same_one_every_time() {
        let worlds: Vec<World> = (0..200).map(World::draw).collect();
        assert_eq!(World::draw(7), worlds[7]);
        let lat: Vec<f64> = worlds.iter().map(|w| w.site[0]).collect();
        assert!(lat.iter().all(|l| (-60.0..=60.0).contains(l)));
        assert!(lat.iter().any(|l| *l < -45.0) && lat.iter().any(|l| *l > 45.0));
        // Headings cover the circle: every 45° sector is drawn.
        for sector in 0..8 {
            let lo = f64::from(sector) * 45f64.to_radians();
            assert!(worlds
                .iter()
                .any(|w| (lo..lo + 45f64.to_radians()).contains(&w.heading_rad)));
        }
        // Declinations well beyond ±10°, inclinations of both signs.
        let decl: Vec<f64> = worlds.iter().map(|w| w.wmm_declination_deg).collect();
        assert!(decl.iter().any(|d| *d < -10.0) && decl.iter().any(|d| *d > 10.0));
        let incl_down = worlds.iter().filter(|w| w.field_ned_ut[2] > 0.0).count();
        assert!((40..160).contains(&incl_down), "{incl_down}");
        // Inside WMM2025's span.
        assert!(worlds
            .iter()
            .all(|w| w.start.date().is_some() && (2347..=2608).contains(&w.start.week)));
    }

    #[test]
    fn the_true_field_differs_from_the_model_by_its_error_model() {
        let mut worst = 0.0f64;
        for seed in 0..100 {
            let w = World::draw(seed);
            let model = site::wmm(w.site_geodetic(), w.start).expect("inside the model");
            let f = Vector3::from(w.field_ned_ut);
            let d = (f.y.atan2(f.x) - model.declination_rad()).to_degrees();
            let d = (d + 180.0).rem_euclid(360.0) - 180.0;
            worst = worst.max(d.abs() / model.declination_sigma_rad.to_degrees());
            assert!((f.norm() / (model.field_ned_t.norm() * 1e6) - 1.0).abs() < 0.05);
        }
        // Normal anomalies: the worst of 100 lies within 4σ, and they are not all 0.
        assert!(worst > 0.5 && worst < 4.0, "{worst}");
    }

    #[test]
    fn perturbing_by_nothing_keeps_the_field() {
        let f = Vector3::new(20.0, -5.0, 40.0);
        assert!((perturbed(f, 0.0, 0.0, 1.0) - f).norm() < 1e-12);
        let g = perturbed(f, 0.1, 0.0, 1.0);
        assert!(((g.y.atan2(g.x) - f.y.atan2(f.x)) - 0.1).abs() < 1e-12);
    }
}
