//! Tests: matrix exponential, ZOH, DARE, closed-loop stability, the reduced model, the
//! nonlinear closed-loop simulations (offset recovery, constant force), the sanity gate,
//! saturation, rate limits and the on-ground mode.

use heli_model::controls::{COL, LAT, LON, PED, THROTTLE};
use heli_model::state::{self as st, State23};
use heli_model::{rk4_step, Controls, Parameters, TailGyro};
use nalgebra::{DMatrix, UnitQuaternion, Vector3};

use crate::hover::{error_state, reduced, HoverPoint};
use crate::linalg::*;
use crate::*;

fn hover_point() -> HoverPoint {
    HoverPoint {
        position_ned: Vector3::new(0.0, 0.0, -10.0),
        yaw_rad: 0.3,
    }
}

fn controller(weights: Weights) -> HoverController {
    HoverController::new(
        Parameters::paper_airframe(),
        weights,
        Limits::default(),
        hover_point(),
    )
    .expect("design")
}

/// Result of a closed-loop run.
struct Run {
    /// Final position error norm \[m\].
    final_pos_err: f64,
    /// Final attitude error angle relative to the trim \[rad\].
    final_att_err: f64,
    /// First time after which |e_p| < 0.2 m and attitude error < 1° for good \[s\].
    settle_time: f64,
    /// Fraction of controller cycles with any saturated channel.
    saturated_fraction: f64,
    /// Saturated cycles in the last half of the run.
    saturated_late: usize,
    /// Any failsafe request.
    failsafes: usize,
    /// Largest position error \[m\].
    max_pos_err: f64,
}

/// The actuators of the simulated plant, between the controller's command and the model's δ.
#[derive(Clone, Copy, Debug)]
struct Plant {
    /// Servo first-order lag on lat, lon, col and ped \[s\] (`None`: the servo follows at once).
    servo_tau_s: Option<f64>,
    /// Tail gyro (§4.5): low-pass cut-off on the pedal order \[Hz\] and yaw-rate gain
    /// [µs/(rad/s)] (`None`: the order is δ_ped).
    tail_gyro: Option<(f64, f64)>,
}

/// The command is the model's δ.
const IDEAL_PLANT: Plant = Plant {
    servo_tau_s: None,
    tail_gyro: None,
};

/// heli-sim's truth: 50 ms servos, the 2 Hz tail gyro with 60 µs/(rad/s) of rate feedback.
const SIM_PLANT: Plant = Plant {
    servo_tau_s: Some(0.05),
    tail_gyro: Some((2.0, 60.0)),
};

/// Full nonlinear model by RK4 at 500 Hz, controller at 75 Hz with the command held (ZOH), the
/// plant's actuators between the command and δ; perfect state knowledge (the unknown-force
/// states are hidden from the controller).
fn simulate(
    c: &mut HoverController,
    x0: State23,
    duration: f64,
    force_body: Vector3<f64>,
    plant: Plant,
) -> Run {
    let p = Parameters::paper_airframe();
    let dt = 1.0 / 500.0;
    let steps = (duration / dt).round() as usize;
    let mut x = x0;
    let mut u = c.trim().controls;
    // Actuator states: servo positions (δ) and the tail gyro, at the trim.
    let mut servo = u.to_array();
    let mut gyro = plant.tail_gyro.map(|(fc, kr)| {
        let mut g = TailGyro::new(fc, kr);
        g.filtered = u.delta_ped;
        g
    });
    let mut next_ctrl = 0.0;
    let (mut cycles, mut sat, mut sat_late, mut failsafes) = (0usize, 0usize, 0usize, 0usize);
    let mut settle_time = 0.0;
    let mut max_pos_err: f64 = 0.0;
    let trim_q = c.trim().state.quaternion();
    let target = c.hover_point().position_ned;
    for i in 0..steps {
        let t = i as f64 * dt;
        if t + 1e-9 >= next_ctrl {
            let mut est = x;
            est.set_unknown_force(Vector3::zeros());
            est.set_unknown_torque(Vector3::zeros());
            match c.command(&est, true, DESIGN_TS_S) {
                ControlOutput::Command { controls, .. } => u = controls,
                ControlOutput::RequestFailsafe(_) => failsafes += 1,
            }
            cycles += 1;
            if c.diagnostics().saturated.iter().any(|s| *s) {
                sat += 1;
                if t > duration / 2.0 {
                    sat_late += 1;
                }
            }
            next_ctrl += DESIGN_TS_S;
        }
        // The actuators: the tail gyro turns the pedal order into the tail servo's input.
        let mut input = u.to_array();
        if let Some(g) = gyro.as_mut() {
            input[PED] = g.step(input[PED], x[st::R], dt);
        }
        for k in [LAT, LON, COL, PED] {
            servo[k] = match plant.servo_tau_s {
                Some(tau) => input[k] + (servo[k] - input[k]) * (-dt / tau).exp(),
                None => input[k],
            };
        }
        let applied = Controls::from_array(servo);
        // A constant force: hold the Gauss-Markov state at its value.
        x.set_unknown_force(force_body);
        x = rk4_step(&x, &applied, &p, dt, false);
        let pe = (x.position() - target).norm();
        max_pos_err = max_pos_err.max(pe);
        let ae = x.quaternion().angle_to(&trim_q);
        if pe >= 0.2 || ae >= 1f64.to_radians() {
            settle_time = t + dt;
        }
    }
    Run {
        final_pos_err: (x.position() - target).norm(),
        final_att_err: x.quaternion().angle_to(&trim_q),
        settle_time,
        saturated_fraction: sat as f64 / cycles as f64,
        saturated_late: sat_late,
        failsafes,
        max_pos_err,
    }
}

/// 2 m off the hover point horizontally (and 0.5 m low) with an extra 5° of roll.
fn offset_start(c: &HoverController) -> State23 {
    let mut x = c.trim().state;
    x.set_position(c.hover_point().position_ned + Vector3::new(1.2, -1.6, 0.0));
    let extra = UnitQuaternion::from_euler_angles(5f64.to_radians(), 0.0, 0.0);
    x.set_quaternion(c.trim().state.quaternion() * extra);
    x
}

fn close(a: &DMatrix<f64>, b: &DMatrix<f64>, tol: f64) -> bool {
    a.shape() == b.shape() && (a - b).amax() <= tol
}

// ---------------------------------------------------------------- matrix exponential, ZOH

#[test]
fn expm_of_a_rotation_generator_is_the_rotation() {
    // exp([[0, −ω], [ω, 0]] t) = [[cos ωt, −sin ωt], [sin ωt, cos ωt]]; ωt = 50 exercises
    // the squaring (s = 7).
    for wt in [0.0, 0.3, 1.0, 3.0, 50.0] {
        let m = DMatrix::from_row_slice(2, 2, &[0.0, -wt, wt, 0.0]);
        let (s, c) = f64::sin_cos(wt);
        let want = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]);
        assert!(
            close(&expm(&m).unwrap(), &want, 1e-12 * (1.0 + wt)),
            "ωt = {wt}"
        );
    }
    // 3-D: exp([k]ₓ θ) is Rodrigues' rotation (compared with nalgebra's).
    let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
    let theta = 2.2;
    let w = axis * theta;
    let m = DMatrix::from_row_slice(3, 3, &[0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0]);
    let r = nalgebra::Rotation3::from_scaled_axis(w);
    let want = DMatrix::from_fn(3, 3, |i, j| r[(i, j)]);
    assert!(close(&expm(&m).unwrap(), &want, 1e-13));
}

#[test]
fn expm_of_triangular_and_nilpotent_2x2_is_analytic() {
    // [[a, b], [0, c]] → [[eᵃ, b(eᵃ − eᶜ)/(a − c)], [0, eᶜ]].
    for (a, b, c) in [(-1.0, 2.0, 0.5), (-10.6, 3.0, -2.9), (4.0, -1.0, 1.0)] {
        let m = DMatrix::from_row_slice(2, 2, &[a, b, 0.0, c]);
        let ea: f64 = f64::exp(a);
        let ec: f64 = f64::exp(c);
        let want = DMatrix::from_row_slice(2, 2, &[ea, b * (ea - ec) / (a - c), 0.0, ec]);
        let got = expm(&m).unwrap();
        assert!((&got - &want).amax() <= 1e-13 * want.amax(), "{a} {b} {c}");
    }
    // Nilpotent: exp([[0, t], [0, 0]]) = [[1, t], [0, 1]] exactly.
    let m = DMatrix::from_row_slice(2, 2, &[0.0, 7.0, 0.0, 0.0]);
    assert!(close(
        &expm(&m).unwrap(),
        &DMatrix::from_row_slice(2, 2, &[1.0, 7.0, 0.0, 1.0]),
        1e-13
    ));
    assert_eq!(
        expm(&DMatrix::zeros(3, 3)).unwrap(),
        DMatrix::identity(3, 3)
    );
    // Errors, not panics.
    assert_eq!(expm(&DMatrix::zeros(2, 3)), Err(LinalgError::Dimension));
    let nan = DMatrix::from_row_slice(1, 1, &[f64::NAN]);
    assert_eq!(expm(&nan), Err(LinalgError::NonFinite));
    let huge = DMatrix::from_row_slice(1, 1, &[1e6]);
    assert_eq!(expm(&huge), Err(LinalgError::NonFinite));
}

#[test]
fn expm_of_the_hover_model_is_a_semigroup() {
    // e^{A T} e^{A T} = e^{2 A T} and e^{A T} e^{−A T} = I on the 16-state hover model.
    let c = controller(Weights::default());
    let a = &c.design().model.a * 0.37;
    let e1 = expm(&a).unwrap();
    let e2 = expm(&(&a * 2.0)).unwrap();
    let em = expm(&(-&a)).unwrap();
    assert!((&e1 * &e1 - &e2).amax() <= 1e-11 * e2.amax());
    assert!((&e1 * &em - DMatrix::identity(16, 16)).amax() <= 1e-10);
}

#[test]
fn zoh_of_scalar_and_double_integrator_is_analytic() {
    let ts = 1.0 / 75.0;
    let (a, b) = (-3.0, 2.0);
    let (ad, bd) = discretise_zoh(
        &DMatrix::from_element(1, 1, a),
        &DMatrix::from_element(1, 1, b),
        ts,
    )
    .unwrap();
    assert!((ad[(0, 0)] - f64::exp(a * ts)).abs() < 1e-15);
    assert!((bd[(0, 0)] - (f64::exp(a * ts) - 1.0) / a * b).abs() < 1e-15);
    // ẍ = u: A_d = [[1, T], [0, 1]], B_d = [T²/2, T].
    let (ad, bd) = discretise_zoh(
        &DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]),
        &DMatrix::from_row_slice(2, 1, &[0.0, 1.0]),
        ts,
    )
    .unwrap();
    assert!(close(
        &ad,
        &DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]),
        1e-16
    ));
    assert!(close(
        &bd,
        &DMatrix::from_row_slice(2, 1, &[ts * ts / 2.0, ts]),
        1e-16
    ));
}

// ---------------------------------------------------------------- DARE, LQR

#[test]
fn scalar_dare_matches_the_quadratic_root() {
    // p = q + a²p − a²b²p²/(r + b²p) ⇔ b²p² + (r − a²r − q b²)p − q r = 0.
    let (a, b, q, r) = (1.2, 0.5, 2.0, 0.3);
    let m = |v: f64| DMatrix::from_element(1, 1, v);
    let sol = solve_dare(&m(a), &m(b), &m(q), &m(r)).unwrap();
    let bq = r - a * a * r - q * b * b;
    let p = (-bq + (bq * bq + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b);
    assert!(
        (sol.p[(0, 0)] - p).abs() < 1e-12 * p,
        "{} vs {p}",
        sol.p[(0, 0)]
    );
    assert!(sol.residual < 1e-14);
}

#[test]
fn dare_of_the_hover_design_satisfies_the_riccati_equation() {
    for w in [
        Weights::default(),
        Weights {
            integral: None,
            ..Weights::default()
        },
    ] {
        let c = controller(w);
        let d = c.design();
        let res = dare_residual(&d.a_d, &d.b_d, &d.q, &d.r, &d.p).unwrap();
        assert!(res < 1e-10, "residual {res:e}");
        assert_eq!(res, d.dare_residual);
        assert!(d.dare_iterations < 30, "{} iterations", d.dare_iterations);
        // P symmetric positive definite (Cholesky succeeds).
        assert!((&d.p - d.p.transpose()).amax() <= 1e-9 * d.p.amax());
        assert!(d.p.clone().cholesky().is_some());
        // K is the gain formula of the brief.
        let k = (&d.r + d.b_d.transpose() * &d.p * &d.b_d)
            .try_inverse()
            .unwrap()
            * d.b_d.transpose()
            * &d.p
            * &d.a_d;
        assert!((&k - &d.k).amax() <= 1e-9 * d.k.amax());
    }
}

#[test]
fn dare_without_a_stabilising_solution_is_a_typed_error() {
    // An unstable mode the input cannot reach: no stabilising solution, P grows without bound.
    let a = DMatrix::from_row_slice(2, 2, &[1.1, 0.0, 0.0, 0.5]);
    let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
    let q = DMatrix::identity(2, 2);
    let r = DMatrix::identity(1, 1);
    assert!(matches!(
        solve_dare(&a, &b, &q, &r),
        Err(LinalgError::NoConvergence { .. } | LinalgError::NonFinite | LinalgError::Singular)
    ));
    assert_eq!(
        solve_dare(&a, &b, &q, &DMatrix::zeros(1, 1)),
        Err(LinalgError::Singular)
    );
    assert_eq!(
        solve_dare(&a, &b, &DMatrix::identity(3, 3), &r),
        Err(LinalgError::Dimension)
    );
}

#[test]
fn unweighted_marginal_modes_are_refused_at_start_up() {
    // No weight on position (and no integrators): the position modes sit at z = 1 unobserved by
    // the cost, so the LQR leaves them there and the design is refused.
    let w = Weights {
        position: [0.0; 3],
        integral: None,
        ..Weights::default()
    };
    let e = HoverController::new(
        Parameters::paper_airframe(),
        w,
        Limits::default(),
        hover_point(),
    );
    assert!(
        matches!(
            e,
            Err(ControlError::NotStabilising { .. } | ControlError::Linalg(_))
        ),
        "{e:?}"
    );
    // Integral action with a zero weight is rejected before any computation.
    let w = Weights {
        integral: Some([1.0, 0.0, 1.0]),
        ..Weights::default()
    };
    assert!(matches!(
        HoverController::new(
            Parameters::paper_airframe(),
            w,
            Limits::default(),
            hover_point()
        ),
        Err(ControlError::InvalidWeights(_))
    ));
}

#[test]
fn closed_loop_is_strictly_stable_for_the_default_weights() {
    for w in [
        Weights::default(),
        Weights {
            integral: None,
            ..Weights::default()
        },
    ] {
        let c = controller(w);
        let d = c.design();
        let rho = spectral_radius(&(&d.a_d - &d.b_d * &d.k)).unwrap();
        assert!(rho < 0.999, "ρ = {rho}");
        assert_eq!(rho, d.spectral_radius);
        println!("integral {}: ρ = {rho:.5}", d.has_integral());
    }
    // Open loop is not asymptotically stable (pure integrators: no drag, no yaw damping in F).
    let c = controller(Weights::default());
    let (ad, _) = discretise_zoh(&c.design().model.a, &c.design().model.b, DESIGN_TS_S).unwrap();
    assert!(spectral_radius(&ad).unwrap() >= 1.0 - 1e-9);
}

#[test]
fn gains_do_not_depend_on_the_heading_or_the_horizontal_position() {
    let k = |yaw: f64, n: f64| {
        let hp = HoverPoint {
            position_ned: Vector3::new(n, -3.0 * n, -10.0),
            yaw_rad: yaw,
        };
        design(&Parameters::paper_airframe(), &Weights::default(), &hp)
            .unwrap()
            .1
            .k
    };
    let k0 = k(0.0, 0.0);
    for (yaw, n) in [(0.3, 5.0), (2.0, -40.0), (-3.0, 100.0)] {
        assert!((k(yaw, n) - &k0).amax() <= 1e-7 * k0.amax(), "yaw {yaw}");
    }
}

// ---------------------------------------------------------------- reduced model

#[test]
fn reduction_and_expansion_are_consistent_with_the_error_state() {
    let c = controller(Weights::default());
    let trim = c.trim().state;
    let yaw = hover_point().yaw_rad;
    let g = crate::hover::expansion_matrix(&trim, yaw);
    let e = crate::hover::reduction_matrix(&trim, yaw);
    assert!((&e * &g - DMatrix::<f64>::identity(16, 16)).amax() < 1e-15);
    // E annihilates the quaternion's norm direction.
    let mut qdir = DMatrix::<f64>::zeros(23, 1);
    for k in 0..4 {
        qdir[(st::Q0 + k, 0)] = trim[st::Q0 + k];
    }
    assert!((&e * qdir).amax() < 1e-16);
    // The trim has zero error; a small perturbation x_trim + G δ has error δ to first order.
    assert!(error_state(&trim, &trim, &hover_point()).amax() < 1e-15);
    let delta = DMatrix::from_fn(16, 1, |i, _| 1e-5 * ((i as f64) * 0.7 - 5.0));
    let mut x = trim;
    let dx = &g * &delta;
    for i in 0..23 {
        x[i] += dx[(i, 0)];
    }
    let err = error_state(&x, &trim, &hover_point());
    for i in 0..16 {
        assert!((err[i] - delta[(i, 0)]).abs() < 1e-8, "state {i}");
    }
    // Structure: δθ̇ = Ω, position-error rate = R(φ, θ) V, ∂ẇ/∂δ_col = −Z_col.
    let a = &c.design().model.a;
    let b = &c.design().model.b;
    for k in 0..3 {
        assert!((a[(reduced::ROLL + k, reduced::P + k)] - 1.0).abs() < 1e-12);
        assert!((a[(reduced::EX + k, reduced::U + k)] - 1.0).abs() < 2e-3);
    }
    let p = Parameters::paper_airframe();
    assert!((b[(reduced::W, 2)] + p.z_col).abs() < 1e-6);
}

// ---------------------------------------------------------------- nonlinear closed loop

#[test]
fn recovers_from_a_2m_5deg_offset_within_20s_without_persistent_saturation() {
    // The design without actuator dynamics on the ideal plant, and the default design on the
    // simulator's actuators (50 ms servos, the 2 Hz tail gyro with its rate feedback).
    for (actuators, plant) in [
        (ActuatorModel::IDEAL, IDEAL_PLANT),
        (ActuatorModel::default(), SIM_PLANT),
    ] {
        let mut c = HoverController::with_actuators(
            Parameters::paper_airframe(),
            Weights::default(),
            actuators,
            Limits::default(),
            hover_point(),
        )
        .expect("design");
        let x0 = offset_start(&c);
        let e0 = (x0.position() - c.hover_point().position_ned).norm();
        assert!((e0 - 2.0).abs() < 1e-12);
        let r = simulate(&mut c, x0, 20.0, Vector3::zeros(), plant);
        println!(
            "{plant:?}: settled (0.2 m, 1°) after {:.2} s; final {:.4} m, {:.4}°; saturated {:.1}% \
             of cycles; peak {:.3} m",
            r.settle_time,
            r.final_pos_err,
            r.final_att_err.to_degrees(),
            100.0 * r.saturated_fraction,
            r.max_pos_err
        );
        assert_eq!(r.failsafes, 0);
        assert!(r.settle_time < 20.0);
        assert!(r.final_pos_err < 0.2 && r.final_att_err < 1f64.to_radians());
        assert!(r.saturated_fraction < 0.05 && r.saturated_late == 0);
        assert!(r.max_pos_err < 2.5, "overshoot {}", r.max_pos_err);
    }
}

#[test]
fn constant_unknown_force_is_rejected_by_the_integrator() {
    // 5 N along body x (state FUX), held constant, unknown to the controller.
    let f = Vector3::new(5.0, 0.0, 0.0);
    let mut c = controller(Weights::default());
    let x0 = c.trim().state;
    let r = simulate(&mut c, x0, 30.0, f, SIM_PLANT);
    println!(
        "with integral: peak {:.3} m, error after 30 s {:.2e} m",
        r.max_pos_err, r.final_pos_err
    );
    assert!(r.final_pos_err < 0.02);
    assert!(r.max_pos_err < 1.0);
    assert_eq!(r.failsafes, 0);

    // Without integral action the error settles where the linear closed loop predicts:
    // x_ss = (I − A_cl)⁻¹ B_w,d F, on the model with the actuator states (the tail gyro's rate
    // feedback is zero in the steady state).
    let mut c = controller(Weights {
        integral: None,
        ..Weights::default()
    });
    let x0 = c.trim().state;
    let r = simulate(&mut c, x0, 30.0, f, SIM_PLANT);
    let d = c.design();
    let (fc, gc, states) = actuated_model(&d.model, &d.actuators);
    assert_eq!(states, d.states);
    let n = states.len();
    let mut bb = DMatrix::<f64>::zeros(n, 7);
    bb.view_mut((0, 0), (n, 4)).copy_from(&gc);
    bb.view_mut((0, 4), (16, 3)).copy_from(&d.model.b_force);
    let (ad, bbd) = discretise_zoh(&fc, &bb, DESIGN_TS_S).unwrap();
    let bwd = bbd.columns(4, 3).into_owned();
    let acl = &ad - bbd.columns(0, 4) * &d.k;
    let fv = DMatrix::from_column_slice(3, 1, &[f.x, f.y, f.z]);
    let xss = (DMatrix::<f64>::identity(n, n) - acl)
        .lu()
        .solve(&(bwd * fv))
        .unwrap();
    let predicted = Vector3::new(xss[(0, 0)], xss[(1, 0)], xss[(2, 0)]).norm();
    println!(
        "without integral: steady-state error {:.3} m (linear prediction {predicted:.3} m)",
        r.final_pos_err
    );
    assert!(r.final_pos_err > 0.3);
    assert!((r.final_pos_err - predicted).abs() < 0.05 * predicted);
}

// ---------------------------------------------------------------- actuator dynamics

/// The linear closed loop of `design`'s gain on a plant with servos of time constant `tau_s`,
/// the tail gyro (2 Hz low-pass, rate gain `kr`) and a pure delay `delay_s` between the state
/// sample and the servo update, one 75 Hz cycle per step. The controller carries the design's
/// integrators and actuator states (propagated from its own commands, as
/// `HoverController::command` does). State: plant [x16, servos 4, gyro], then the controller's
/// design states beyond the first 16, then the previous command.
fn closed_loop_on_actuators(d: &LqrDesign, tau_s: f64, kr: f64, delay_s: f64) -> DMatrix<f64> {
    let ts = DESIGN_TS_S;
    // Plant: continuous [x16, servo lat, lon, col, ped, gyro].
    let np = 21;
    let mut f = DMatrix::<f64>::zeros(np, np);
    let mut g = DMatrix::<f64>::zeros(np, 4);
    f.view_mut((0, 0), (16, 16)).copy_from(&d.model.a);
    f.view_mut((0, 16), (16, 4)).copy_from(&d.model.b);
    for k in 0..4 {
        f[(16 + k, 16 + k)] = -1.0 / tau_s;
    }
    for k in 0..3 {
        g[(16 + k, k)] = 1.0 / tau_s;
    }
    let w = core::f64::consts::TAU * 2.0;
    f[(20, 20)] = -w;
    g[(20, 3)] = w;
    f[(19, 20)] = 1.0 / tau_s;
    f[(19, reduced::R)] = kr / tau_s;
    // The command changes `delay_s` into the step: y+ = Φ y + Γ₁ u_prev + Γ₀ u.
    let zoh = |h: f64| discretise_zoh(&f, &g, h).unwrap();
    let (phi_a, gam_a) = zoh(delay_s);
    let (phi_b, gam_b) = zoh(ts - delay_s);
    let phi = &phi_b * &phi_a;
    let g1 = &phi_b * &gam_a;
    let g0 = gam_b;
    // Controller: design state s = [x16 (from the plant), the rest (its own)].
    let nd = d.states.len();
    let nc = nd - 16;
    let n = np + nc + 4;
    let mut sel = DMatrix::<f64>::zeros(nd, n);
    for i in 0..16 {
        sel[(i, i)] = 1.0;
    }
    for i in 0..nc {
        sel[(16 + i, np + i)] = 1.0;
    }
    let ku = -&d.k * &sel; // u = −K s
    let mut cl = DMatrix::<f64>::zeros(n, n);
    let top = {
        let mut m = DMatrix::<f64>::zeros(np, n);
        m.view_mut((0, 0), (np, np)).copy_from(&phi);
        m.view_mut((0, np + nc), (np, 4)).copy_from(&g1);
        m + &g0 * &ku
    };
    cl.view_mut((0, 0), (np, n)).copy_from(&top);
    let own = d.a_d.view((16, 0), (nc, nd)).into_owned() * &sel
        + d.b_d.view((16, 0), (nc, 4)).into_owned() * &ku;
    cl.view_mut((np, 0), (nc, n)).copy_from(&own);
    cl.view_mut((np + nc, 0), (4, n)).copy_from(&ku);
    cl
}

/// Spectral radius, and the smallest damping ratio of the modes above 0.3 Hz.
fn radius_and_damping(m: &DMatrix<f64>) -> (f64, f64) {
    // Balance first (the actuator and command states are scaled in µs), then the Schur form.
    let n = m.nrows();
    let mut b = m.clone();
    for _ in 0..20 {
        for i in 0..n {
            let c: f64 = (0..n).filter(|&j| j != i).map(|j| b[(j, i)].abs()).sum();
            let r: f64 = (0..n).filter(|&j| j != i).map(|j| b[(i, j)].abs()).sum();
            if c > 0.0 && r > 0.0 {
                let s = (r / c).sqrt();
                for j in 0..n {
                    b[(j, i)] *= s;
                    b[(i, j)] /= s;
                }
            }
        }
    }
    let eig = nalgebra::Schur::try_new(b, 1e-13, 100_000)
        .expect("Schur form")
        .complex_eigenvalues();
    let rho = eig.iter().map(|z| z.norm()).fold(0.0, f64::max);
    let zeta = eig
        .iter()
        .filter(|z| z.norm() > 1e-9)
        .map(|z| z.ln() / DESIGN_TS_S)
        .filter(|s| s.im.abs() / core::f64::consts::TAU > 0.3)
        .map(|s| -s.re / s.norm())
        .fold(f64::INFINITY, f64::min);
    (rho, zeta)
}

#[test]
fn the_yaw_loop_needs_the_actuator_dynamics_in_the_design() {
    let design_for = |a: ActuatorModel, w: Weights| {
        design_with_actuators(&Parameters::paper_airframe(), &w, &a, &hover_point())
            .unwrap()
            .1
    };
    // The shipped configuration's weights (config/paper-heli.toml) and the defaults.
    let shipped = Weights {
        position: [1.0; 3],
        velocity: [1.0; 3],
        attitude: [100.0; 3],
        rates: [4.0; 3],
        rotor: [0.0; 4],
        input: [1e-4; 4],
        ..Weights::default()
    };
    for w in [shipped, Weights::default()] {
        // Without the actuator model the yaw loop is unstable on the simulator's actuators
        // (≈ 2 Hz) unless the gyro's rate feedback happens to be strong enough.
        let ideal = design_for(ActuatorModel::IDEAL, w);
        for kr in [0.0, 30.0] {
            let (rho, _) = radius_and_damping(&closed_loop_on_actuators(&ideal, 0.05, kr, 0.006));
            println!("ideal design, K_r {kr}: ρ = {rho:.5}");
            assert!(rho > 1.0, "K_r {kr}: ρ = {rho}");
        }
        // With it: stable and damped over the gyro's unknown rate gain, the servo's time
        // constant and the loop's delay (6 ms measured, up to 20 ms).
        let d = design_for(ActuatorModel::default(), w);
        for (tau, kr, delay) in [
            (0.05, 60.0, 0.006),
            (0.05, 0.0, 0.006),
            (0.05, 120.0, 0.006),
            (0.03, 60.0, 0.006),
            (0.08, 60.0, 0.006),
            (0.05, 60.0, 0.02),
        ] {
            let (rho, zeta) = radius_and_damping(&closed_loop_on_actuators(&d, tau, kr, delay));
            println!("actuator design, τ {tau} s, K_r {kr}, delay {delay} s: ρ = {rho:.5}, ζ_min = {zeta:.3}");
            assert!(
                rho < 0.999 && zeta > 0.05,
                "τ {tau} K_r {kr}: ρ {rho} ζ {zeta}"
            );
        }
    }
}

#[test]
fn actuator_states_follow_the_commands_exactly() {
    // With the output held, the carried servo and gyro states are the exact solutions of the
    // first-order lags: compare a 1 s hold in one call with 750 calls of 1/750 s.
    let mut c = controller(Weights::default());
    c.set_on_ground(true); // constant idle command, far from the trim
    let x = c.trim().state;
    let mut d = c.clone();
    for _ in 0..75 {
        c.command(&x, true, DESIGN_TS_S);
        d.command(&x, true, DESIGN_TS_S);
    }
    // The rate limiter has reached the idle widths (except the throttle, slower) by now.
    c.command(&x, true, 1.0);
    for _ in 0..750 {
        d.command(&x, true, 1.0 / 750.0);
    }
    let (a, b) = (c.actuator_us(), d.actuator_us());
    for k in 0..5 {
        assert!(
            (a[k] - b[k]).abs() < 1e-9 * (1.0 + a[k].abs()),
            "{k}: {a:?} vs {b:?}"
        );
    }
    // After many time constants the states sit at the command.
    let neutral = Parameters::paper_airframe().pwm_neutral_us;
    let idle = Limits::default().ground_pwm_us;
    for _ in 0..10 {
        c.command(&x, true, 1.0);
    }
    let a = c.actuator_us();
    for (i, ch) in [LAT, LON, COL, PED].iter().enumerate() {
        assert!((a[i] - (idle[*ch] - neutral[*ch])).abs() < 1e-6);
    }
    assert!((a[4] - (idle[PED] - neutral[PED])).abs() < 1e-6);
    // A hand-over seeds them at the captured widths.
    c.seed_output([1400.0, 1600.0, 1500.0, 1550.0, 1800.0]);
    let a = c.actuator_us();
    assert!(
        (a[0] + 100.0).abs() < 1e-12 && (a[3] - 50.0).abs() < 1e-12 && (a[4] - 50.0).abs() < 1e-12
    );
}

// ---------------------------------------------------------------- sanity gate

fn assert_failsafe(out: ControlOutput, want: fn(&FailsafeReason) -> bool) {
    match out {
        ControlOutput::RequestFailsafe(r) => assert!(want(&r), "{r:?}"),
        other => panic!("expected a failsafe, got {other:?}"),
    }
}

#[test]
fn sanity_gate_refuses_bad_estimates() {
    let mut c = controller(Weights::default());
    let good = c.trim().state;
    assert!(matches!(
        c.command(&good, true, DESIGN_TS_S),
        ControlOutput::Command { .. }
    ));
    let dt = DESIGN_TS_S;

    assert_failsafe(c.command(&good, false, dt), |r| {
        *r == FailsafeReason::Unhealthy
    });
    for i in 0..23 {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut x = good;
            x[i] = bad;
            assert_failsafe(c.command(&x, true, dt), |r| {
                *r == FailsafeReason::NonFiniteEstimate
            });
        }
    }
    let mut x = good;
    for k in 0..4 {
        x[st::Q0 + k] = 0.0;
    }
    assert_failsafe(c.command(&x, true, dt), |r| {
        *r == FailsafeReason::InvalidQuaternion
    });
    assert_failsafe(c.command(&good, true, f64::NAN), |r| {
        *r == FailsafeReason::InvalidTimeStep
    });
    assert_failsafe(c.command(&good, true, -0.01), |r| {
        *r == FailsafeReason::InvalidTimeStep
    });

    let mut x = good;
    x.set_position(hover_point().position_ned + Vector3::new(15.0, 14.0, 0.0));
    assert_failsafe(
        c.command(&x, true, dt),
        |r| matches!(r, FailsafeReason::PositionEnvelope(d) if (*d - 20.518).abs() < 1e-3),
    );
    let mut x = good;
    x.set_quaternion(UnitQuaternion::from_euler_angles(
        0.0,
        31f64.to_radians(),
        1.0,
    ));
    assert_failsafe(
        c.command(&x, true, dt),
        |r| matches!(r, FailsafeReason::TiltEnvelope(t) if (t.to_degrees() - 31.0).abs() < 1e-9),
    );
    let mut x = good;
    x.set_quaternion(UnitQuaternion::from_euler_angles(-0.4, 0.3, 1.0)); // tilt ≈ 28.5°
    assert!(matches!(
        c.command(&x, true, dt),
        ControlOutput::Command { .. }
    ));
    let mut x = good;
    x.set_velocity_body(Vector3::new(8.0, 7.0, 0.0));
    assert_failsafe(c.command(&x, true, dt), |r| {
        matches!(r, FailsafeReason::SpeedEnvelope(_))
    });
    let mut x = good;
    x.set_rates(Vector3::new(0.0, 0.0, 3.5));
    assert_failsafe(c.command(&x, true, dt), |r| {
        matches!(r, FailsafeReason::RateEnvelope(_))
    });

    // A failsafe leaves the memory alone (the tilted command above moved it, so redo).
    let mut c = controller(Weights::default());
    c.command(&good, true, dt);
    let before2 = (c.last_pwm_us(), c.integrator());
    let mut x = good;
    x[st::X] = f64::NAN;
    c.command(&x, true, dt);
    c.command(&good, false, dt);
    assert_eq!((c.last_pwm_us(), c.integrator()), before2);

    // A non-finite gain product is refused too.
    c.gain_mut()[(0, reduced::EX)] = f64::NAN;
    let mut x = good;
    x[st::X] += 0.1;
    assert_failsafe(c.command(&x, true, dt), |r| {
        *r == FailsafeReason::NonFiniteCommand
    });
}

// ---------------------------------------------------------------- saturation, rate limits

#[test]
fn saturation_and_rate_limits_are_enforced() {
    let limits = Limits {
        pwm_min_us: [1300.0, 1300.0, 1200.0, 1400.0, 1000.0],
        pwm_max_us: [1700.0, 1700.0, 1700.0, 1800.0, 2000.0],
        ground_pwm_us: [1500.0, 1500.0, 1200.0, 1500.0, 1100.0],
        ..Limits::default()
    };
    let mut c = HoverController::new(
        Parameters::paper_airframe(),
        Weights::default(),
        limits,
        hover_point(),
    )
    .unwrap();
    // 15 m off, 20° roll, fast: the LQR asks for far more than the limits.
    let mut x = c.trim().state;
    x.set_position(hover_point().position_ned + Vector3::new(10.0, 10.0, 5.0));
    x.set_quaternion(UnitQuaternion::from_euler_angles(0.35, -0.2, 0.3));
    x.set_velocity_body(Vector3::new(3.0, -4.0, 2.0));
    let dt = DESIGN_TS_S;
    let mut prev = c.last_pwm_us();
    let mut saw_saturation = [false; 5];
    let mut saw_rate = [false; 5];
    for _ in 0..40 {
        let ControlOutput::Command { controls, pwm_us } = c.command(&x, true, dt) else {
            panic!("in envelope")
        };
        let now = c.last_pwm_us();
        let neutral = Parameters::paper_airframe().pwm_neutral_us;
        for k in 0..5 {
            assert!(now[k] >= limits.pwm_min_us[k] && now[k] <= limits.pwm_max_us[k]);
            assert!((now[k] - prev[k]).abs() <= limits.rate_us_per_s[k] * dt + 1e-9);
            assert_eq!(pwm_us[k], now[k].round() as u16);
            assert!((controls.to_array()[k] + neutral[k] - now[k]).abs() < 1e-9);
            saw_saturation[k] |= c.diagnostics().saturated[k];
            saw_rate[k] |= c.diagnostics().rate_limited[k];
        }
        prev = now;
    }
    // Some channels were driven into both limits, and the outputs then sit on the bounds.
    assert!(saw_rate[LAT] && saw_rate[LON] && saw_rate[COL]);
    assert!(saw_saturation[LAT] || saw_saturation[LON]);
    let d = c.diagnostics();
    for (k, v) in prev.iter().enumerate().take(4) {
        if d.saturated[k] {
            assert!(*v == limits.pwm_min_us[k] || *v == limits.pwm_max_us[k]);
        }
    }
    // The integrator does not wind up while the channels are limited.
    assert_eq!(c.integrator(), Vector3::zeros());
    // Throttle is the constant flight value.
    assert_eq!(prev[THROTTLE], limits.throttle_flight_us);
    // A zero time step holds the output.
    let held = c.last_pwm_us();
    c.command(&x, true, 0.0);
    assert_eq!(c.last_pwm_us(), held);
}

mod prop {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Whatever the (in-envelope or not) estimate and time step, every command lies within
        /// [min, max] and moves by at most rate·dt from the previous one.
        #[test]
        fn every_command_respects_the_limits(
            seed in proptest::collection::vec(-1.0f64..1.0, 23),
            dts in proptest::collection::vec(0.0f64..0.05, 8),
            healthy in proptest::collection::vec(proptest::bool::weighted(0.9), 8),
        ) {
            let mut c = controller(Weights::default());
            let limits = *c.limits();
            let mut x = c.trim().state;
            x.set_position(hover_point().position_ned + Vector3::new(25.0 * seed[0], 25.0 * seed[1], 5.0 * seed[2]));
            x.set_velocity_body(Vector3::new(8.0 * seed[3], 8.0 * seed[4], 3.0 * seed[5]));
            x.set_quaternion(UnitQuaternion::from_euler_angles(0.6 * seed[6], 0.6 * seed[7], 3.0 * seed[8]));
            x.set_rates(Vector3::new(2.0 * seed[9], 2.0 * seed[10], 2.0 * seed[11]));
            for k in 0..4 { x[st::A + k] = 0.1 * seed[12 + k]; }
            for (dt, h) in dts.iter().zip(healthy.iter()) {
                let prev = c.last_pwm_us();
                match c.command(&x, *h, *dt) {
                    ControlOutput::Command { pwm_us, .. } => {
                        let now = c.last_pwm_us();
                        for k in 0..5 {
                            prop_assert!(now[k] >= limits.pwm_min_us[k] && now[k] <= limits.pwm_max_us[k]);
                            prop_assert!((now[k] - prev[k]).abs() <= limits.rate_us_per_s[k] * dt + 1e-9);
                            prop_assert!(f64::from(pwm_us[k]) >= limits.pwm_min_us[k].floor());
                        }
                    }
                    ControlOutput::RequestFailsafe(_) => prop_assert_eq!(c.last_pwm_us(), prev),
                }
            }
        }
    }
}

// ---------------------------------------------------------------- on-ground mode

#[test]
fn on_ground_outputs_the_idle_command_at_the_rate_limit() {
    let mut c = controller(Weights::default());
    let l = *c.limits();
    // Far from the hover point (outside the flight envelope) but on the gear: no failsafe.
    let mut x = State23::default();
    x.set_position(Vector3::new(50.0, 0.0, 0.0));
    c.set_on_ground(true);
    let dt = DESIGN_TS_S;
    let start = c.last_pwm_us();
    let mut last = None;
    for _ in 0..200 {
        match c.command(&x, true, dt) {
            ControlOutput::Command { controls, pwm_us } => last = Some((controls, pwm_us)),
            other => panic!("{other:?}"),
        }
        assert!(c.diagnostics().on_ground);
        assert_eq!(c.integrator(), Vector3::zeros());
    }
    let (controls, pwm_us) = last.unwrap();
    assert_eq!(pwm_us, l.ground_pwm_us.map(|v| v as u16));
    let neutral = Parameters::paper_airframe().pwm_neutral_us;
    assert_eq!(
        controls,
        Controls::from_array(core::array::from_fn(|k| l.ground_pwm_us[k] - neutral[k]))
    );
    // The throttle came down at its rate limit: 700 µs at 500 µs/s takes 1.4 s = 105 cycles.
    assert_eq!(start[THROTTLE], l.throttle_flight_us);
    let mut c2 = controller(Weights::default());
    c2.set_on_ground(true);
    for _ in 0..75 {
        c2.command(&x, true, dt);
    }
    assert!((c2.last_pwm_us()[THROTTLE] - (l.throttle_flight_us - 500.0)).abs() < 1e-6);
    assert_eq!(c2.last_pwm_us()[COL], l.ground_pwm_us[COL]);
    // The health gate still applies on the ground.
    assert_failsafe(c.command(&x, false, dt), |r| {
        *r == FailsafeReason::Unhealthy
    });
    // Back in flight the envelope applies again.
    c.set_on_ground(false);
    assert_failsafe(c.command(&x, true, dt), |r| {
        matches!(r, FailsafeReason::PositionEnvelope(_))
    });
}

// ---------------------------------------------------------------- configuration errors

#[test]
fn invalid_configuration_is_a_typed_error() {
    let p = Parameters::paper_airframe();
    let new =
        |p: Parameters, w: Weights, l: Limits, h: HoverPoint| HoverController::new(p, w, l, h);
    let bad_limits = Limits {
        pwm_min_us: [2100.0, 1000.0, 1000.0, 1000.0, 1000.0],
        ..Limits::default()
    };
    assert!(matches!(
        new(p, Weights::default(), bad_limits, hover_point()),
        Err(ControlError::InvalidLimits(_))
    ));
    let bad_rate = Limits {
        rate_us_per_s: [0.0; 5],
        ..Limits::default()
    };
    assert!(matches!(
        new(p, Weights::default(), bad_rate, hover_point()),
        Err(ControlError::InvalidLimits(_))
    ));
    let bad_r = Weights {
        input: [1.0, 0.0, 1.0, 1.0],
        ..Weights::default()
    };
    assert!(matches!(
        new(p, bad_r, Limits::default(), hover_point()),
        Err(ControlError::InvalidWeights(_))
    ));
    let bad_q = Weights {
        velocity: [1.0, f64::NAN, 1.0],
        ..Weights::default()
    };
    assert!(matches!(
        new(p, bad_q, Limits::default(), hover_point()),
        Err(ControlError::InvalidWeights(_))
    ));
    let bad_h = HoverPoint {
        position_ned: Vector3::new(0.0, f64::NAN, -10.0),
        yaw_rad: 0.0,
    };
    assert_eq!(
        new(p, Weights::default(), Limits::default(), bad_h).err(),
        Some(ControlError::InvalidHoverPoint)
    );
    let mut bad_p = p;
    bad_p.mass = -1.0;
    assert!(matches!(
        new(bad_p, Weights::default(), Limits::default(), hover_point()),
        Err(ControlError::Trim(_))
    ));
    // Display works for every error.
    for e in [
        ControlError::InvalidHoverPoint,
        ControlError::NotStabilising {
            spectral_radius: 1.0,
        },
        ControlError::Linalg(LinalgError::Singular),
    ] {
        assert!(!e.to_string().is_empty());
    }
}
