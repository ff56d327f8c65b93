//! The way back from an estimate that cannot be trusted, and what `healthy` watches beyond the
//! covariance.
//!
//! # Health: the aids are being fused, the covariance moves
//!
//! A covariance can look fine while the filter has stopped listening: every GPS fix gated because
//! the estimate wandered off, a magnetometer refused sample after sample, a covariance pinned at
//! its bounds. So [`crate::filter::Filter::healthy`] also asks, over the last
//! `max_aid_silence_s` ([`AidWatch`]):
//! * for each aid (magnetometer, barometer, GPS position, GPS velocity): if its samples keep
//!   arriving, one of them was fused. Samples the filter *refuses* (gated, invalid, older than the
//!   history) for longer than that, with none fused, make the estimate unhealthy. A source that is
//!   silent (no fix in the 0.1 Hz GPS test, a barometer the stuck watch excludes) is not refused:
//!   what its absence costs shows in the covariance;
//! * some aid at all was fused (an estimate carried by the IMU and the model alone for longer is
//!   not fit to fly on, whatever the covariance says);
//! * the covariance's diagonal changed: a filter whose P stands still is not running.
//!
//! # Re-initialisation
//!
//! Two things make the filter start over ([`ReinitReason`]):
//! * **a frame gap longer than the history** (`history_s`): the estimate is not propagated across
//!   it (one prediction step over seconds of a helicopter the servos of which the pilot held is
//!   fiction) but marked stale, unhealthy, until re-initialised;
//! * **an estimate unhealthy for longer than `reinit_after_unhealthy_s`** (once healthy) *because
//!   the aids contradict it* — an aid's samples all refused, or the covariance standing still
//!   ([`crate::filter::Filter::contradicted`]) — while GPS fixes keep arriving (the previous usable
//!   fix less than `max_aid_silence_s` before this one): the aids are there and the estimate does
//!   not fit them. An estimate unfit for what the aids cannot cure is not thrown away: missing aids
//!   (the 0.1 Hz GPS: a re-initialisation from the next fix would know no more than fusing it),
//!   dead gyros, an honestly large σ. (With every unhealthy second counted, the dead gyros of
//!   seed 8's `gyro-failure` flight re-initialised it 24 times in 90 s, each time resetting the
//!   attitude the model carried to the accelerometer's: roll 0.66° and yaw 3.6° RMS instead of
//!   0.55° and 3.0°, and the health flag flickering with each fresh covariance.)
//!
//! The re-initialisation happens at a usable GPS fix (3D, gpsFixOK, pAcc within
//! `gps_max_p_acc_m`) once the history holds [`REINIT_MIN_IMU_SAMPLES`] IMU samples and
//! [`crate::heading::ALIGN_MIN_SAMPLES`] magnetometer samples since the gap, and the heading's
//! reference is known (the filter was aligned before):
//! * **position and velocity** from the fix, in the local frame the filter already has (its
//!   learnt vertical offset applied), the position carried to now with the fix's velocity; their
//!   variance the fix's pAcc/sAcc (floors `gps_*_sigma_min_*`) plus the velocity's error over the
//!   fix's age;
//! * **tilt** from the mean accelerometer over the history (≤ `history_s`). In the air the
//!   accelerometer measures gravity *minus the acceleration*: the tilt is wrong by about |a_h|/g.
//!   The tilt's variance is the configured initial one (`p0_sigma` of the quaternion, 0.05: ≈ 5.7°
//!   per axis), which covers 1 m/s² of mean horizontal acceleration over the history at 1σ; the
//!   helicopter model and the GPS velocity then observe the tilt (how fast that goes is what the
//!   simulator's gap tests measure);
//! * **heading** from the magnetometer samples in the history, averaged in the frame of that tilt
//!   and measured against the reference the filter aligned on before ([`crate::heading`]), its
//!   variance the alignment's;
//! * **rates** from the mean gyro; the flapping and the unknown forces and moments 0, with every
//!   other variance the configured initial one.
//!
//! The barometer's reference, the GPS frame and its vertical offset, the heading's reference and
//! the stuck-barometer watch are kept: they belong to the site and the sensors, not to the
//! estimate. Each re-initialisation is counted by reason ([`ReinitStats`]).

use crate::aids::Source;

/// IMU samples (in the history) a re-initialisation averages for the tilt at least (0.2 s at
/// 75 Hz); the history holds up to `history_s` of them.
pub const REINIT_MIN_IMU_SAMPLES: usize = 15;

/// Why the filter re-initialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReinitReason {
    /// Frames stopped for longer than the history.
    FrameGap,
    /// The estimate stayed unhealthy, its aids refused (or its covariance still), for longer than
    /// `reinit_after_unhealthy_s` with fixes arriving.
    Unhealthy,
}

impl ReinitReason {
    /// Name used in logs.
    pub const fn name(self) -> &'static str {
        match self {
            ReinitReason::FrameGap => "frame gap",
            ReinitReason::Unhealthy => "unhealthy",
        }
    }
}

/// What the filter did to recover.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReinitStats {
    /// Frame gaps longer than the history (each made the estimate stale until re-initialised).
    pub frame_gaps: u64,
    /// Re-initialisations after a frame gap.
    pub after_gap: u64,
    /// Re-initialisations of an estimate unhealthy for too long.
    pub after_unhealthy: u64,
    /// Filter time of the last re-initialisation, s, and why.
    pub last: Option<(f64, ReinitReason)>,
}

impl ReinitStats {
    /// Re-initialisations, all reasons.
    pub fn total(&self) -> u64 {
        self.after_gap + self.after_unhealthy
    }
}

/// The aids whose fusion health watches (the GPS's position and velocity each: a fix whose
/// velocity is fused and whose position is gated leaves the position unobserved).
const WATCHED: [Source; 4] = [Source::Mag, Source::Baro, Source::GpsPos, Source::GpsVel];

/// When each aid source was last fused, and since when its samples have been refused (gated,
/// invalid, too old) without a fusion in between, on the filter's time axis (the samples' own
/// times).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AidWatch {
    fused_s: [Option<f64>; 6],
    /// (first, last) refusal since the last fusion.
    refusing_s: [Option<(f64, f64)>; 6],
    /// Start of the watch (initialisation or re-initialisation): counts as a fusion of every
    /// source (nothing was refused before it).
    since_s: Option<f64>,
}

impl AidWatch {
    /// Starts watching at `t_s`, forgetting the past.
    pub fn restart(&mut self, t_s: f64) {
        *self = Self {
            since_s: Some(t_s),
            ..Self::default()
        };
    }

    /// A sample of `source` at `t_s` was fused.
    pub fn fused(&mut self, source: Source, t_s: f64) {
        let i = source.index();
        let e = &mut self.fused_s[i];
        *e = Some(e.map_or(t_s, |v| v.max(t_s)));
        if self.refusing_s[i].is_some_and(|(first, _)| first <= t_s) {
            self.refusing_s[i] = None;
        }
    }

    /// A sample of `source` at `t_s` was refused.
    pub fn refused(&mut self, source: Source, t_s: f64) {
        let i = source.index();
        if self.fused_s[i].is_some_and(|f| f >= t_s) {
            return; // a later sample was fused
        }
        let e = &mut self.refusing_s[i];
        *e = Some(e.map_or((t_s, t_s), |(a, b)| (a.min(t_s), b.max(t_s))));
    }

    /// The first reason, if any, why the aids say the estimate is not fit at `now_s` (see the
    /// module documentation): an aid whose samples have been refused over more than
    /// `max_silence_s` with none fused, or no aid fused for longer than that.
    pub fn complaint(&self, now_s: f64, max_silence_s: f64) -> Option<AidComplaint> {
        let since = self.since_s?;
        let mut newest_fusion = since;
        for source in WATCHED {
            let i = source.index();
            if let Some(f) = self.fused_s[i] {
                newest_fusion = newest_fusion.max(f);
            }
            let refusing = self.refusing_s[i].is_some_and(|(first, last)| {
                last - first.max(self.fused_s[i].unwrap_or(since)) > max_silence_s
            });
            if refusing {
                return Some(AidComplaint::Refused(source));
            }
        }
        (now_s - newest_fusion > max_silence_s).then_some(AidComplaint::NoneFused)
    }
}

/// Why the aids say the estimate is unfit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AidComplaint {
    /// This source's samples have all been refused for longer than `max_aid_silence_s`.
    Refused(Source),
    /// No aid was fused for longer than `max_aid_silence_s`.
    NoneFused,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_aid_refused_for_longer_than_the_silence_is_a_complaint() {
        let mut w = AidWatch::default();
        assert_eq!(w.complaint(10.0, 1.0), None, "not started");
        w.restart(0.0);
        assert_eq!(w.complaint(0.5, 1.0), None);
        w.fused(Source::Mag, 0.9);
        w.refused(Source::GpsPos, 0.8);
        w.refused(Source::GpsVel, 0.8);
        assert_eq!(w.complaint(1.5, 1.0), None);
        // GPS refused from 0.8 s to 1.9 s, both parts.
        for t in [1.0, 1.3, 1.6, 1.9] {
            w.refused(Source::GpsPos, t);
            w.refused(Source::GpsVel, t);
        }
        w.fused(Source::Mag, 1.9);
        assert_eq!(
            w.complaint(1.9, 1.0),
            Some(AidComplaint::Refused(Source::GpsPos))
        );
        // A fix fused again: no complaint, but for its velocity, refused all along.
        w.fused(Source::GpsPos, 2.2);
        assert_eq!(
            w.complaint(2.2, 1.0),
            Some(AidComplaint::Refused(Source::GpsVel))
        );
        w.fused(Source::GpsVel, 2.2);
        assert_eq!(w.complaint(2.2, 1.0), None);
        // One refused fix after a long silence (the 0.1 Hz GPS) is no complaint either.
        w.refused(Source::GpsPos, 12.2);
        w.refused(Source::GpsVel, 12.2);
        w.fused(Source::Mag, 12.2);
        assert_eq!(w.complaint(12.2, 1.0), None);
    }

    #[test]
    fn no_aid_fused_for_longer_than_the_silence_is_a_complaint() {
        let mut w = AidWatch::default();
        w.restart(0.0);
        w.fused(Source::Baro, 2.0);
        assert_eq!(w.complaint(2.9, 1.0), None);
        assert_eq!(w.complaint(3.1, 1.0), Some(AidComplaint::NoneFused));
        // A silent source is no complaint while another is fused.
        w.fused(Source::Mag, 3.05);
        assert_eq!(w.complaint(3.1, 1.0), None);
    }
}
