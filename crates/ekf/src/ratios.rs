//! Innovation test ratios: how close each aid's last tested sample came to its gate, as PX4's
//! EKF2 reports them (ESTIMATOR_STATUS's `*_ratio` fields) — an output only, nothing reads them
//! back into the estimate.
//!
//! EKF2 defines a component's test ratio as ν² / (g² · S): the innovation squared over the gate
//! squared times the innovation variance, its gate g in standard deviations, and an aid's ratio as
//! the largest of its components'. Our gate is on the whole vector (`νᵀ S⁻¹ ν` against the χ²
//! quantile G of the aid's gate probability with as many degrees of freedom as it has components,
//! [`crate::update`]), so g² is that quantile: ratio = ν_m² / (G · S_mm), S from the prior. For a
//! scalar aid (the barometer) this is exactly the gate's own test, `> 1` ⇔ refused. For a vector
//! aid ν_m² / S_mm ≤ νᵀ S⁻¹ ν (Cauchy–Schwarz), so a ratio above 1 still means the sample was
//! refused; a sample refused for a disagreement spread over its components (or along a
//! correlation of S) can show every component at or below 1: the refusal itself is counted in
//! [`crate::filter::SourceStats::gated`].

use nalgebra::SVector;

use crate::aids::Source;

/// What a test ratio is kept for: the aids' parts as ESTIMATOR_STATUS reports them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RatioAid {
    /// GPS position, north and east.
    GpsPosHorizontal,
    /// GPS position, down.
    GpsPosVertical,
    /// GPS velocity, north, east and down.
    GpsVel,
    /// Barometer.
    Baro,
    /// Magnetometer, three axes.
    Mag,
}

impl RatioAid {
    /// Every one, in [`TestRatios`] order.
    pub const ALL: [RatioAid; 5] = [
        RatioAid::GpsPosHorizontal,
        RatioAid::GpsPosVertical,
        RatioAid::GpsVel,
        RatioAid::Baro,
        RatioAid::Mag,
    ];

    /// Where component `m` of a `source` sample goes (`None`: the IMU's, which have no ratio).
    const fn of(source: Source, m: usize) -> Option<Self> {
        match source {
            Source::GpsPos if m < 2 => Some(RatioAid::GpsPosHorizontal),
            Source::GpsPos => Some(RatioAid::GpsPosVertical),
            Source::GpsVel => Some(RatioAid::GpsVel),
            Source::Baro => Some(RatioAid::Baro),
            Source::Mag => Some(RatioAid::Mag),
            Source::Accel | Source::Gyro => None,
        }
    }
}

/// The last tested sample's test ratio per [`RatioAid`] (`None`: none tested yet). A sample the
/// gate could not test (non-finite, S not positive definite) leaves its aid's ratio as it was.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TestRatios {
    ratios: [Option<f64>; 5],
}

impl TestRatios {
    /// The ratio of `aid`'s last tested sample.
    pub fn get(&self, aid: RatioAid) -> Option<f64> {
        self.ratios.get(aid as usize).copied().flatten()
    }

    /// These ratios with `aid`'s set to `ratio`: for ratios that come from elsewhere than a
    /// filter (a test's snapshot, a log). The filter's own are read-only
    /// ([`crate::filter::Filter::test_ratios`] lends them).
    pub fn with(mut self, aid: RatioAid, ratio: f64) -> Self {
        if let Some(slot) = self.ratios.get_mut(aid as usize) {
            *slot = Some(ratio);
        }
        self
    }

    /// A `source` sample's components' ν_m² / S_mm (`crate::update::fuse_buffered`) against its
    /// gate's quantile `gate`: each part's ratio becomes the largest of its components'.
    pub(crate) fn record<const M: usize>(
        &mut self,
        source: Source,
        components: &SVector<f64, M>,
        gate: f64,
    ) {
        let mut fresh = [None; 5];
        for (m, v) in components.iter().enumerate() {
            let Some(aid) = RatioAid::of(source, m) else {
                continue;
            };
            if let Some(slot) = fresh.get_mut(aid as usize) {
                let ratio = v / gate;
                *slot = Some(slot.map_or(ratio, |r: f64| r.max(ratio)));
            }
        }
        for (kept, new) in self.ratios.iter_mut().zip(fresh) {
            if new.is_some() {
                *kept = new;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn a_gps_fix_splits_into_horizontal_and_vertical_and_the_imu_has_none() {
        let mut r = TestRatios::default();
        r.record(Source::GpsPos, &Vector3::new(2.0, 6.0, 1.0), 4.0);
        assert_eq!(r.get(RatioAid::GpsPosHorizontal), Some(1.5));
        assert_eq!(r.get(RatioAid::GpsPosVertical), Some(0.25));
        assert_eq!(r.get(RatioAid::GpsVel), None);
        r.record(Source::Accel, &Vector3::new(100.0, 100.0, 100.0), 1.0);
        r.record(Source::Gyro, &Vector3::new(100.0, 100.0, 100.0), 1.0);
        assert_eq!(r, {
            let mut only_gps = TestRatios::default();
            only_gps.record(Source::GpsPos, &Vector3::new(2.0, 6.0, 1.0), 4.0);
            only_gps
        });
        // The next fix replaces, not accumulates.
        r.record(Source::GpsPos, &Vector3::new(0.4, 0.0, 0.0), 4.0);
        assert_eq!(r.get(RatioAid::GpsPosHorizontal), Some(0.1));
        assert_eq!(r.get(RatioAid::GpsPosVertical), Some(0.0));
    }
}
