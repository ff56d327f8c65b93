//! The navigation loop (paper §5.1: decode, predict, estimate, control, send), one call per sensor
//! frame. `nav-daemon run`, `nav-daemon replay` and the simulator all drive this same code; it does
//! no I/O, and once the filter's history is full it allocates nothing (`tests/no_alloc.rs` counts).

use heli_ekf::filter::{EkfConfig, Filter, TuneError};
use heli_model::state::{self as s, State23};
use heli_model::{Controls, Parameters};
use heli_protocol::{CommandFrame, Mode, SensorFrame, SERVO_CHANNELS};

use crate::measure::{FrameInput, Measure, MeasureConfig};

/// What an autopilot decides for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AutopilotOutput {
    /// Fly these servo widths, µs (δ_lat, δ_lon, δ_col, δ_ped, throttle).
    Servo([u16; SERVO_CHANNELS]),
    /// Hand the servos to the pilot: the estimate is not fit to fly on.
    Failsafe,
}

/// A controller on the estimated state (the LQR hover controller implements it).
pub trait Autopilot {
    /// The command for this frame. `healthy`: the filter's own verdict on its estimate.
    /// `pilot_us`: when the servos did not follow this autopilot over the interval just ended (the
    /// MCU in manual or failsafe mode), the widths they followed instead, the pilot's as the MCU
    /// captured them (lat, lon, col, ped, throttle; 0 on a channel with no signal), so that the
    /// autopilot can take the servos back from where they are. `None` while they follow it.
    fn command(
        &mut self,
        estimate: &State23,
        healthy: bool,
        on_ground: bool,
        dt_s: f64,
        pilot_us: Option<[u16; SERVO_CHANNELS]>,
    ) -> AutopilotOutput;

    /// Takes these settings' controller (a ground station's change: weights, envelope, hover
    /// point) without a bump, or refuses and keeps the running one (default: not tunable).
    fn retune(&mut self, settings: &crate::settings::Settings) -> Result<(), String> {
        let _ = settings;
        Err("this autopilot cannot be retuned".to_owned())
    }

    /// The hover point, NED (m), and the envelope's largest distance from it (m), if it has one.
    fn envelope(&self) -> Option<([f64; 3], f64)> {
        None
    }
}

/// What the loop did with one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameOutcome {
    /// The frame's measurements as the filter saw them.
    pub input: FrameInput,
    /// The command frame to send back, if any.
    pub command: Option<CommandFrame>,
}

/// Counters of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoopStats {
    /// Frames processed.
    pub frames: u64,
    /// Commands that asked for failsafe (sanity gate).
    pub failsafe_requests: u64,
}

/// The loop's state.
pub struct NavLoop {
    measure: Measure,
    filter: Filter,
    params: Parameters,
    autopilot: Option<Box<dyn Autopilot>>,
    last_sent: Option<CommandFrame>,
    last_t_s: Option<f64>,
    stats: LoopStats,
    /// A replica of the tail gyro when the pedal drives one: the model's δ_ped is its output.
    tail_gyro: Option<heli_model::TailGyro>,
}

impl NavLoop {
    /// A loop with this estimator and measurement configuration, and optionally an autopilot (without
    /// one the daemon estimates and asks for manual mode).
    pub fn new(
        ekf: EkfConfig,
        measure: MeasureConfig,
        autopilot: Option<Box<dyn Autopilot>>,
    ) -> Self {
        Self {
            params: ekf.params,
            filter: Filter::new(ekf),
            measure: Measure::new(measure),
            autopilot,
            last_sent: None,
            last_t_s: None,
            stats: LoopStats::default(),
            tail_gyro: None,
        }
    }

    /// The loop with the pedal driving `pedal` (default: the tail servo itself). With a tail gyro,
    /// the pedal width (the pilot's, or ours) is the gyro's order, and the loop runs a replica of
    /// the gyro on it and the estimated yaw rate: its output is the δ_ped the model takes (§4.5).
    pub fn with_pedal(mut self, pedal: heli_model::PedalInput) -> Self {
        self.tail_gyro = pedal.gyro();
        self
    }

    /// The filter.
    pub fn filter(&self) -> &Filter {
        &self.filter
    }

    /// Takes `ekf`'s gates and notches into the running filter (a ground station's change),
    /// whole or not at all ([`Filter::retune`]); the rest of `ekf` is not read.
    pub fn retune_estimator(&mut self, ekf: &EkfConfig) -> Result<(), TuneError> {
        self.filter.retune(&ekf.gate_probability, &ekf.notches)
    }

    /// The measurement layer.
    pub fn measure(&self) -> &Measure {
        &self.measure
    }

    /// The autopilot, if any (a ground station retunes it between frames).
    pub fn autopilot_mut(&mut self) -> Option<&mut (dyn Autopilot + 'static)> {
        self.autopilot.as_deref_mut()
    }

    /// The autopilot, if any.
    pub fn autopilot(&self) -> Option<&(dyn Autopilot + 'static)> {
        self.autopilot.as_deref()
    }

    /// Counters.
    pub fn stats(&self) -> LoopStats {
        self.stats
    }

    /// What the servos followed since the previous frame: our last command (the MCU in
    /// autonomous mode, `true`), or the pilot's widths as the MCU captured them (`false`).
    fn followed(&self, input: &FrameInput) -> ([u16; SERVO_CHANNELS], bool) {
        match (input.mode, self.last_sent) {
            (Mode::Autonomous, Some(cmd)) => (cmd.servo_us, true),
            _ => (core::array::from_fn(|k| input.pilot_pwm_us[k]), false),
        }
    }

    /// The controls those widths made over the interval of `dt_s` just ended (a channel with no
    /// signal, 0, holds the trim-neutral value); the pedal through the tail gyro's replica, if any.
    fn applied_controls(&mut self, pwm: &[u16; SERVO_CHANNELS], dt_s: f64) -> Controls {
        let n = self.params.pwm_neutral_us;
        let widths: [f64; SERVO_CHANNELS] =
            core::array::from_fn(|k| if pwm[k] == 0 { n[k] } else { f64::from(pwm[k]) });
        let mut c = Controls::from_pwm_us(widths, &self.params);
        if let Some(g) = self.tail_gyro.as_mut() {
            let r = self.filter.state().0[s::R];
            let r = if r.is_finite() { r } else { 0.0 };
            c.delta_ped = g.step(c.delta_ped, r, dt_s);
        }
        c
    }

    /// Runs the loop on one frame. In steady state (initialised, history full) this allocates and
    /// frees nothing: the measurements, the filter step and its replays, the controller all work in
    /// fixed-size storage.
    pub fn on_frame(&mut self, frame: &SensorFrame) -> FrameOutcome {
        self.stats.frames += 1;
        let input = self.measure.frame(frame);
        let (followed_pwm, followed_ours) = self.followed(&input);
        let dt_s = self
            .last_t_s
            .map_or(1.0 / 75.0, |t| (input.t_s - t).clamp(0.0, 1.0));
        let controls = self.applied_controls(&followed_pwm, dt_s);
        self.filter.step(
            input.imu_t_s,
            controls,
            input.on_ground,
            input.imu,
            &input.aids,
        );
        self.last_t_s = Some(input.t_s);
        let healthy = self.filter.healthy();
        let pilot_us = (!followed_ours).then_some(followed_pwm);
        let (mode, servo_us) = match self.autopilot.as_mut() {
            None => (Mode::Manual, [0; SERVO_CHANNELS]),
            Some(ap) => match ap.command(
                self.filter.state(),
                healthy,
                input.on_ground,
                dt_s,
                pilot_us,
            ) {
                AutopilotOutput::Servo(widths) => (Mode::Autonomous, widths),
                AutopilotOutput::Failsafe => {
                    self.stats.failsafe_requests += 1;
                    (Mode::Failsafe, [0; SERVO_CHANNELS])
                }
            },
        };
        let command = CommandFrame {
            seq: frame.seq,
            frame_time_us: frame.imu_mcu_time_us,
            mode,
            servo_us,
        };
        self.last_sent = Some(command);
        FrameOutcome {
            input,
            command: Some(command),
        }
    }
}

/// The estimate CSV header (columns documented in `docs/daemon.md`).
pub fn estimate_csv_header() -> String {
    let mut h: Vec<String> = [
        "t_s",
        "seq",
        "mcu_mode",
        "x_m",
        "y_m",
        "z_m",
        "vn_mps",
        "ve_mps",
        "vd_mps",
        "u_mps",
        "v_mps",
        "w_mps",
        "q0",
        "q1",
        "q2",
        "q3",
        "roll_deg",
        "pitch_deg",
        "yaw_deg",
        "p_radps",
        "q_radps",
        "r_radps",
        "a_rad",
        "b_rad",
        "c_rad",
        "d_rad",
        "fu_x_n",
        "fu_y_n",
        "fu_z_n",
        "gu_x_nm",
        "gu_y_nm",
        "gu_z_nm",
    ]
    .iter()
    .map(|c| (*c).to_owned())
    .collect();
    h.extend((0..s::N_STATES).map(|i| format!("var_{i}")));
    h.extend(
        [
            "healthy",
            "on_ground",
            "imu_gap",
            "cmd_mode",
            "cmd_lat_us",
            "cmd_lon_us",
            "cmd_col_us",
            "cmd_ped_us",
            "cmd_throttle_us",
            "sigma_n_m",
            "sigma_e_m",
            "sigma_d_m",
            "sigma_vn_mps",
            "sigma_ve_mps",
            "sigma_vd_mps",
            "sigma_att_n_deg",
            "sigma_att_e_deg",
            "sigma_att_d_deg",
            "heading_known",
            "reinits",
        ]
        .map(String::from),
    );
    h.join(",")
}

/// One CSV row of the estimate after a frame, in the order of [`estimate_csv_header`].
pub fn estimate_csv_row(nav: &NavLoop, outcome: &FrameOutcome) -> String {
    let x = nav.filter.state();
    let p = nav.filter.covariance();
    let (roll, pitch, yaw) = x.quaternion().euler_angles();
    let f = |v: f64| format!("{v:.6e}");
    let mut cells = vec![
        format!("{:.6}", outcome.input.t_s),
        outcome.input.seq.to_string(),
        outcome.input.mode.name().to_owned(),
    ];
    cells.extend((s::X..s::X + 3).map(|i| f(x.0[i])));
    cells.extend(x.velocity_ned().iter().map(|v| f(*v)));
    cells.extend((s::U..s::U + 3).map(|i| f(x.0[i])));
    cells.extend((s::Q0..s::Q0 + 4).map(|i| f(x.0[i])));
    cells.extend([roll, pitch, yaw].map(|a| f(a.to_degrees())));
    cells.extend((s::P..s::N_STATES).map(|i| f(x.0[i])));
    cells.extend((0..s::N_STATES).map(|i| f(p[(i, i)])));
    let cmd = outcome.command;
    cells.push(u8::from(nav.filter.healthy()).to_string());
    cells.push(u8::from(outcome.input.on_ground).to_string());
    cells.push(u8::from(outcome.input.imu_gap).to_string());
    cells.push(cmd.map_or("none", |c| c.mode.name()).to_owned());
    cells.extend((0..SERVO_CHANNELS).map(|k| cmd.map_or(0, |c| c.servo_us[k]).to_string()));
    let sig = nav.filter.ned_sigmas();
    cells.extend(
        sig.position_m
            .iter()
            .chain(&sig.velocity_mps)
            .map(|v| f(*v)),
    );
    cells.extend(sig.attitude_rad.iter().map(|v| f(v.to_degrees())));
    cells.push(u8::from(nav.filter.heading_known()).to_string());
    cells.push(nav.filter.reinit_stats().total().to_string());
    cells.join(",")
}

#[cfg(test)]
mod tests {
    use super::*;
    use heli_ekf::process::ProcessModel;
    use heli_protocol::StreamDecoder;

    const SAMPLE: &[u8] = include_bytes!("../../tests/data/sample-link.bin");

    fn run(model: ProcessModel) -> (NavLoop, Vec<String>) {
        let mut nav = NavLoop::new(
            EkfConfig::paper_defaults(model),
            MeasureConfig::default(),
            None,
        );
        let mut decoder = StreamDecoder::<SensorFrame>::new();
        let frames: Vec<SensorFrame> = decoder.feed(SAMPLE).filter_map(Result::ok).collect();
        let rows = frames.iter().map(|f| {
            let out = nav.on_frame(f);
            estimate_csv_row(&nav, &out)
        });
        let rows = rows.collect();
        (nav, rows)
    }

    #[test]
    fn the_sample_stands_still_and_level_in_both_models() {
        for model in [ProcessModel::Helicopter, ProcessModel::Kinematic] {
            let (nav, rows) = run(model);
            let x = nav.filter().state();
            let (roll, pitch, _) = x.quaternion().euler_angles();
            assert!(
                roll.abs() < 0.01 && pitch.abs() < 0.01,
                "{model:?}: attitude {roll} {pitch}"
            );
            assert!(
                x.position().norm() < 3.0,
                "{model:?}: position {}",
                x.position()
            );
            assert!(
                x.velocity_ned().norm() < 0.5,
                "{model:?}: velocity {}",
                x.velocity_ned()
            );
            let columns = estimate_csv_header().split(',').count();
            assert!(rows.iter().all(|r| r.split(',').count() == columns));
            assert_eq!(rows.len(), 148);
        }
    }

    #[test]
    fn without_an_autopilot_the_daemon_asks_for_manual() {
        let mut nav = NavLoop::new(
            EkfConfig::paper_defaults(ProcessModel::Helicopter),
            MeasureConfig::default(),
            None,
        );
        let mut decoder = StreamDecoder::<SensorFrame>::new();
        let frame = decoder.feed(SAMPLE).find_map(Result::ok).expect("a frame");
        let out = nav.on_frame(&frame);
        assert_eq!(
            out.command.map(|c| (c.seq, c.mode)),
            Some((frame.seq, Mode::Manual))
        );
    }
}
