//! The autopilot the loop runs: the LQR hover controller (`heli-control`).

use heli_control::{ControlOutput, HoverController};
use heli_model::state::State23;

use crate::navloop::{Autopilot, AutopilotOutput};
use crate::settings::Settings;

/// The LQR hover controller behind the loop's [`Autopilot`] interface.
pub struct LqrAutopilot {
    controller: HoverController,
    /// The hover point is on the ground: with the gear down, idle (landed). Otherwise the gear's
    /// contact does not stop the controller, which is how it takes off.
    target_on_ground: bool,
    /// Failsafe requests by reason, for the health log.
    pub last_failsafe: Option<heli_control::FailsafeReason>,
    /// The last frame asked for failsafe: the MCU gave the servos to the pilot, so the
    /// controller's own last output (its rate limiter's reference and the servo and tail-gyro
    /// states it carries) is not what the servos hold.
    handed_over: bool,
    /// The hover trim's widths with the flight throttle, µs: where the controller resumes from
    /// after a failsafe on a channel whose pilot width the MCU did not capture (no signal).
    resume_pwm_us: [f64; 5],
}

impl Autopilot for LqrAutopilot {
    fn command(
        &mut self,
        estimate: &State23,
        healthy: bool,
        on_ground: bool,
        dt_s: f64,
        pilot_us: Option<[u16; 5]>,
    ) -> AutopilotOutput {
        self.controller
            .set_on_ground(on_ground && self.target_on_ground);
        if let Some(pilot) = pilot_us {
            // The servos follow the pilot: the controller's output starts from the widths they
            // hold (bumpless hand-back), the hover trim where a channel has no signal.
            let seed = core::array::from_fn(|k| match pilot[k] {
                0 => self.resume_pwm_us[k],
                w => f64::from(w),
            });
            self.controller.seed_output(seed);
        } else if self.handed_over {
            // Taking the servos back with no word from the MCU on what they hold: start from the
            // hover trim, with the servos and the tail gyro at rest there, rather than from what
            // was commanded before the hand-over.
            self.controller.seed_output(self.resume_pwm_us);
        }
        match self.controller.command(estimate, healthy, dt_s) {
            ControlOutput::Command { pwm_us, .. } => {
                self.handed_over = false;
                AutopilotOutput::Servo(pwm_us)
            }
            ControlOutput::RequestFailsafe(reason) => {
                self.last_failsafe = Some(reason);
                self.handed_over = true;
                AutopilotOutput::Failsafe
            }
        }
    }

    fn retune(&mut self, settings: &Settings) -> Result<(), String> {
        let Some(mut new) = lqr(settings).map_err(|e| e.to_string())? else {
            return Err("control is disabled in the new settings".to_owned());
        };
        // Bumpless: the new design starts from the widths the old one last commanded (the servos
        // hold them), and keeps whether the pilot has the servos.
        new.controller.seed_output(self.controller.last_pwm_us());
        new.handed_over = self.handed_over;
        new.last_failsafe = self.last_failsafe;
        *self = new;
        Ok(())
    }

    fn envelope(&self) -> Option<([f64; 3], f64)> {
        let p = self.controller.hover_point().position_ned;
        Some((
            [p.x, p.y, p.z],
            self.controller.limits().max_position_error_m,
        ))
    }
}

/// Why the autopilot could not be built: the controller's design failed on values the config
/// loader accepted one by one. The message names the file and the keys that feed the failing step
/// (issue 12: `mass_kg = 1e300` used to fail here as "controller: hover trim failed", without
/// either).
#[derive(Debug, Clone, PartialEq)]
pub struct AutopilotError {
    /// The configuration file.
    pub path: std::path::PathBuf,
    /// What the design said.
    pub error: heli_control::ControlError,
}

impl AutopilotError {
    /// The keys whose values the failing step is made of, and what they must give.
    pub fn keys(&self) -> (&'static str, &'static str) {
        use heli_control::ControlError as E;
        match self.error {
            E::Trim(_) => (
                "airframe",
                "an airframe that can hover at control.hover_ned_m (a hover trim)",
            ),
            E::InvalidHoverPoint => ("control.hover_ned_m", "a finite hover point"),
            E::InvalidWeights(_) => ("control.q, control.r", "LQR weights the design accepts"),
            E::InvalidLimits(_) => (
                "control.pwm, control.max_tilt_deg, control.max_distance_m",
                "limits the controller accepts",
            ),
            E::InvalidActuators(_) => (
                "airframe.tail_gyro_cutoff_hz",
                "a tail gyro the design can model",
            ),
            E::Linalg(_) | E::NotStabilising { .. } => (
                "control.q, control.r",
                "LQR weights that stabilise this [airframe] (every state but the rotor's weighted)",
            ),
        }
    }
}

impl std::fmt::Display for AutopilotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (keys, expected) = self.keys();
        write!(
            f,
            "{}: {keys}: the controller cannot be designed ({}); expected {expected}",
            self.path.display(),
            self.error
        )
    }
}

impl std::error::Error for AutopilotError {}

/// The autopilot these settings ask for: `None` when control is disabled (the daemon then estimates
/// and leaves the pilot in command).
pub fn from_settings(settings: &Settings) -> Result<Option<Box<dyn Autopilot>>, AutopilotError> {
    Ok(lqr(settings)?.map(|a| Box::new(a) as Box<dyn Autopilot>))
}

fn lqr(settings: &Settings) -> Result<Option<LqrAutopilot>, AutopilotError> {
    let Some(c) = &settings.control else {
        return Ok(None);
    };
    let controller = HoverController::with_actuators(
        settings.ekf.params,
        c.weights,
        c.actuators,
        c.limits,
        c.hover_point,
    )
    .map_err(|error| AutopilotError {
        path: settings.source_path.clone(),
        error,
    })?;
    // Within 0.3 m of the ground (NED z ≥ −0.3 with the origin at the take-off point) counts as landed.
    let target_on_ground = c.hover_point.position_ned.z >= -0.3;
    let mut resume_pwm_us = controller.trim().controls.to_pwm_us(&settings.ekf.params);
    resume_pwm_us[heli_model::controls::THROTTLE] = c.limits.throttle_flight_us;
    Ok(Some(LqrAutopilot {
        controller,
        target_on_ground,
        last_failsafe: None,
        handed_over: false,
        resume_pwm_us,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use heli_control::FailsafeReason;
    use nalgebra::Vector3;

    /// A design that fails on values the loader accepted names the file and the keys it is made
    /// of (it said "controller: LQR gain does not stabilise the model", and nothing else).
    #[test]
    fn a_failed_design_names_the_file_and_the_keys() {
        let e = AutopilotError {
            path: "/etc/heli/x.toml".into(),
            error: heli_control::ControlError::NotStabilising {
                spectral_radius: 1.02,
            },
        };
        let m = e.to_string();
        assert!(
            m.starts_with("/etc/heli/x.toml: control.q, control.r: the controller cannot be designed (LQR gain does not stabilise"),
            "{m}"
        );
        let trim = AutopilotError {
            path: "x.toml".into(),
            error: heli_control::ControlError::Trim(heli_model::trim::TrimError::Singular),
        };
        assert!(trim.to_string().starts_with("x.toml: airframe: "), "{trim}");
    }

    #[test]
    fn after_a_failsafe_the_controller_takes_the_servos_back_from_the_hover_trim() {
        let settings = crate::settings::shipped();
        let mut ap = lqr(&settings).unwrap().expect("the shipped file flies");
        let dt = 1.0 / 75.0;
        let rate = settings.control.unwrap().limits.rate_us_per_s;
        let trim = ap.resume_pwm_us;
        // 2 m off for 2 s: the output leaves the trim.
        let mut off = ap.controller.trim().state;
        off.set_position(ap.controller.hover_point().position_ned + Vector3::new(2.0, -1.0, 0.5));
        let mut last = [0u16; 5];
        for _ in 0..150 {
            match ap.command(&off, true, false, dt, None) {
                AutopilotOutput::Servo(w) => last = w,
                AutopilotOutput::Failsafe => panic!("in the envelope"),
            }
        }
        let far = (0..4).any(|k| (f64::from(last[k]) - trim[k]).abs() > 3.0 * rate[k] * dt);
        assert!(far, "{last:?} vs {trim:?}");
        // The filter calls its estimate unfit: the pilot gets the servos.
        assert_eq!(
            ap.command(&off, false, false, dt, None),
            AutopilotOutput::Failsafe
        );
        assert_eq!(ap.last_failsafe, Some(FailsafeReason::Unhealthy));
        // Back: the first command is one rate-limited step from the trim, not from `last`.
        let AutopilotOutput::Servo(w) = ap.command(&off, true, false, dt, None) else {
            panic!("healthy again")
        };
        for k in 0..5 {
            let step = (f64::from(w[k]) - trim[k]).abs();
            assert!(
                step <= rate[k] * dt + 0.5,
                "channel {k}: {w:?} vs trim {trim:?}"
            );
        }
        // And the next one continues from there (no re-seeding while in command).
        let AutopilotOutput::Servo(w2) = ap.command(&off, true, false, dt, None) else {
            panic!("healthy")
        };
        for k in 0..4 {
            assert!((f64::from(w2[k]) - f64::from(w[k])).abs() <= rate[k] * dt + 1.0);
        }
    }

    #[test]
    fn the_controller_takes_the_servos_back_from_where_the_pilot_holds_them() {
        let settings = crate::settings::shipped();
        let mut ap = lqr(&settings).unwrap().expect("the shipped file flies");
        let dt = 1.0 / 75.0;
        let rate = settings.control.unwrap().limits.rate_us_per_s;
        let trim = ap.resume_pwm_us;
        let hover = ap.controller.trim().state;
        // The pilot holds widths well away from the trim (the throttle channel without signal).
        let pilot: [u16; 5] = core::array::from_fn(|k| match k {
            4 => 0,
            _ => (trim[k] + [80.0, -60.0, 120.0, -90.0, 0.0][k]).round() as u16,
        });
        let mut sent = AutopilotOutput::Failsafe;
        for _ in 0..30 {
            sent = ap.command(&hover, true, false, dt, Some(pilot));
        }
        // The MCU hands the servos back and applies the latest command, computed while they
        // followed the pilot: one rate-limited step from the pilot's widths (from the trim on the
        // channel without signal), not from the trim.
        let AutopilotOutput::Servo(w) = sent else {
            panic!("healthy")
        };
        for k in 0..5 {
            let from = if pilot[k] == 0 {
                trim[k]
            } else {
                f64::from(pilot[k])
            };
            let step = (f64::from(w[k]) - from).abs();
            assert!(
                step <= rate[k] * dt + 0.5,
                "channel {k}: {w:?} from {pilot:?}"
            );
        }
        assert!(
            (0..4).all(|k| (f64::from(w[k]) - trim[k]).abs() > rate[k] * dt + 0.5),
            "it did not start from the trim: {w:?} vs {trim:?}"
        );
        // In command, the next one continues from there.
        let AutopilotOutput::Servo(w2) = ap.command(&hover, true, false, dt, None) else {
            panic!("healthy")
        };
        for k in 0..5 {
            assert!((f64::from(w2[k]) - f64::from(w[k])).abs() <= rate[k] * dt + 0.5);
        }
    }
}
