//! A stuck barometer, found by the filter: its read-out frozen while the estimate (the helicopter
//! model or the accelerometer, and the GPS velocity) says the height changes.
//!
//! The measurement layer sees the raw words and declares the barometer stuck after 5 s of
//! identical words in flight (`nav-daemon` `measure::BARO_STUCK_SAMPLES`): on its own it cannot
//! tell a frozen device from a calm one sooner. The filter can: it knows how far the helicopter
//! moved vertically since a run of identical read-outs began. A working MS5534 changes its read-out
//! at least once per 0.1 mbar step (0.84 m near sea level, [`BARO_QUANTUM_M`]) of height change,
//! noise or no noise; so a run of identical read-outs over which the estimated vertical
//! displacement (∫ v_d dt) exceeds two steps ([`BARO_STUCK_MOTION_M`]) is a frozen device: even
//! with the estimated displacement a whole step off, a working device would have stepped once. In
//! hover or on the skids the displacement stays below that: a calm sensor that repeats is never
//! declared there, however long it repeats (the measurement layer's 5 s rule stays for that case).
//!
//! *Why not a margin of the estimate's own σ.* The filter's vertical velocity σ is 0.45-0.6 m/s in
//! the simulated cruise (the true error is of that order too): as large as the 0.5 m/s climb the
//! failure scenario flies. A k·σ margin integrated over the run would never be met at that climb
//! rate; the two-step rule is met, and its false declarations are measured instead (a calm,
//! noise-free barometer in the filter tests; the simulator's flights over seeds:
//! docs/estimator.md).

use heli_model::state::{self as s, State23};

use crate::update::Cov;

/// Identical read-outs below which a run is never declared stuck (1 s at the firmware's 18 Hz).
pub const BARO_STUCK_MIN_READOUTS: u32 = 18;

/// Identical read-outs in flight after which the barometer is declared stuck whatever the motion
/// (5 s at the firmware's 18 Hz pressure rate): the rule that catches a device frozen in hover, where
/// the motion says nothing. One D1 count is about 0.09 mbar (0.75 m), so a working sensor in flight,
/// with the rotor's downwash and the helicopter's own motion on its port, does not repeat its
/// read-out for 5 s; on the skids in still air it may, so this rule too is not applied on the
/// ground. (It was the measurement layer's, on the raw words: `nav-daemon` `measure`, which still
/// counts such runs, and passes the read-outs on for the filter to exclude and take back.)
pub const BARO_STUCK_READOUTS: u32 = 90;

/// The MS5534's pressure step (0.1 mbar) as a height near sea level, m: a working device's
/// read-out changes at least once per this much height change.
pub const BARO_QUANTUM_M: f64 = 0.84;

/// Estimated vertical displacement over a run of identical read-outs beyond which the barometer is
/// declared stuck: two steps, m.
pub const BARO_STUCK_MOTION_M: f64 = 2.0 * BARO_QUANTUM_M;

/// What the filter did about stuck barometer read-outs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaroStuckStats {
    /// Times the barometer was declared stuck by the filter.
    pub episodes: u64,
    /// Read-outs of a frozen run not fused: those that arrived after the declaration, and those
    /// fused before it and taken back (`taken_back`). They are not in the barometer's
    /// fused/gated/invalid/too-old counters.
    pub excluded: u64,
    /// Of `excluded`: read-outs of the frozen run that had been fused (or gated) before the
    /// declaration, found in the history and taken back by a replay.
    pub taken_back: u64,
    /// Read-outs of a frozen run fused before the history's oldest node: they could not be taken
    /// back (the height's variance was raised instead for what they may have held it by).
    pub beyond_history: u64,
    /// Filter time of the first read-out of the last declared run, s.
    pub last_run_start_s: Option<f64>,
    /// Filter time of the read-out at which the last run was declared stuck, s.
    pub last_declared_s: Option<f64>,
}

/// The run of identical barometer read-outs being watched.
#[derive(Debug, Clone, Copy)]
pub(crate) struct BaroRun {
    /// The read-out repeated (NaN: none yet).
    pub value: f64,
    /// Time of the run's first read-out, s.
    pub first_t_s: f64,
    /// Read-outs in the run.
    pub count: u32,
    /// Of those, read-outs in flight since the last one on the ground (the 5 s rule's count).
    pub flight_count: u32,
    /// Estimated vertical displacement since the run's first read-out (∫ v_d dt, down), m.
    pub motion_m: f64,
    /// Its standard deviation, m (∫ σ_vd dt: the velocity error taken as fully correlated over
    /// the run, the cautious bound).
    pub motion_sigma_m: f64,
    /// Declared stuck; lasts until a different read-out arrives.
    pub stuck: bool,
}

impl Default for BaroRun {
    fn default() -> Self {
        Self {
            value: f64::NAN,
            first_t_s: f64::NAN,
            count: 0,
            flight_count: 0,
            motion_m: 0.0,
            motion_sigma_m: 0.0,
            stuck: false,
        }
    }
}

/// What becomes of one read-out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Verdict {
    /// Fuse it.
    Fuse,
    /// Part of a declared frozen run: not fused.
    Exclude,
    /// This read-out makes the run a frozen one: not fused, and the run's earlier read-outs are
    /// to be taken back.
    Declare,
}

impl BaroRun {
    /// Adds `dt_s` of the estimate's vertical motion to the run (the estimate at the start of the
    /// interval).
    pub fn advance(&mut self, x: &State23, p: &Cov, dt_s: f64) {
        if self.count == 0 || self.stuck || !(dt_s > 0.0 && dt_s.is_finite()) {
            return;
        }
        let (v_d, sigma) = vertical_velocity(x, p);
        if v_d.is_finite() && sigma.is_finite() {
            self.motion_m += v_d * dt_s;
            self.motion_sigma_m += sigma * dt_s;
        }
    }

    /// Takes one read-out at `t_s` (`on_ground`: the landing switches closed in its interval).
    pub fn observe(&mut self, alt_m: f64, t_s: f64, on_ground: bool) -> Verdict {
        // Bit-identical: the same raw words convert to the same altitude.
        if alt_m.to_bits() != self.value.to_bits() {
            *self = Self {
                value: alt_m,
                first_t_s: t_s,
                count: 1,
                flight_count: u32::from(!on_ground),
                ..Self::default()
            };
            return Verdict::Fuse;
        }
        self.count = self.count.saturating_add(1);
        self.flight_count = match on_ground {
            true => 0,
            false => self.flight_count.saturating_add(1),
        };
        if self.stuck {
            return Verdict::Exclude;
        }
        let moved =
            self.count >= BARO_STUCK_MIN_READOUTS && self.motion_m.abs() > BARO_STUCK_MOTION_M;
        if !on_ground && (moved || self.flight_count >= BARO_STUCK_READOUTS) {
            self.stuck = true;
            return Verdict::Declare;
        }
        Verdict::Fuse
    }
}

/// The estimate's vertical velocity (down) and its standard deviation from the body velocity's
/// covariance (v_d = r·V, r the down row of the attitude matrix; the attitude's share is left
/// out: cheap enough for every step, and small beside the velocity's own at these speeds).
pub(crate) fn vertical_velocity(x: &State23, p: &Cov) -> (f64, f64) {
    let r = x.quaternion().to_rotation_matrix();
    let row = r.matrix().row(2).transpose();
    let v_d = row.dot(&x.velocity_body());
    let mut var = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            var += row[i] * p[(s::U + i, s::U + j)] * row[j];
        }
    }
    (v_d, var.max(0.0).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_without_motion_is_declared_after_5_s_in_flight_only() {
        let mut run = BaroRun::default();
        for k in 0..10_000 {
            assert_eq!(run.observe(3.0, k as f64 / 18.0, true), Verdict::Fuse);
        }
        assert_eq!(run.count, 10_000);
        // From the lift-off: the 90th read-out in flight.
        for _ in 1..BARO_STUCK_READOUTS {
            assert_eq!(run.observe(3.0, 600.0, false), Verdict::Fuse);
        }
        assert_eq!(run.observe(3.0, 600.0, false), Verdict::Declare);
        assert_eq!(run.observe(3.0, 600.0, true), Verdict::Exclude);
    }

    #[test]
    fn a_run_over_more_than_a_step_of_motion_is_declared_then_excluded_until_a_new_value() {
        let mut run = BaroRun::default();
        let mut x = State23::default();
        x.set_velocity_body(nalgebra::Vector3::new(0.0, 0.0, -0.5)); // climbing 0.5 m/s, level
        let p = Cov::from_diagonal_element(0.05f64.powi(2));
        let mut declared_at = None;
        for k in 0..100u32 {
            let t = f64::from(k) / 18.0;
            if k > 0 {
                run.advance(&x, &p, 1.0 / 18.0);
            }
            if run.observe(3.0, t, false) == Verdict::Declare {
                declared_at = Some(t);
                break;
            }
        }
        // 1.68 m at 0.5 m/s: 3.36 s, at the next read-out.
        let t = declared_at.expect("declared");
        assert!((3.36..3.36 + 1.0 / 18.0).contains(&t), "{t}");
        assert_eq!(run.observe(3.0, 3.0, false), Verdict::Exclude);
        assert_eq!(run.observe(3.5, 3.1, false), Verdict::Fuse);
        assert!(!run.stuck);
    }

    #[test]
    fn on_the_ground_nothing_is_declared() {
        let mut run = BaroRun::default();
        let mut x = State23::default();
        x.set_velocity_body(nalgebra::Vector3::new(0.0, 0.0, -2.0));
        let p = Cov::zeros();
        for k in 0..100u32 {
            run.advance(&x, &p, 1.0 / 18.0);
            assert_eq!(run.observe(3.0, f64::from(k) / 18.0, true), Verdict::Fuse);
        }
    }
}
