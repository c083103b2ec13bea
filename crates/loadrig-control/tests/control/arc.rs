//! The ARC upper torque controller: projection, control-law terms, torque
//! tracking and parameter convergence on a spring plant with unknown
//! stiffness and offset.

use crate::common;

use common::SpringPlant;
use loadrig_control::arc::project;
use loadrig_control::{ArcConfig, ArcController};
use proptest::prelude::*;

const DT: f64 = 0.001;

fn config() -> ArcConfig {
    ArcConfig {
        k1_per_s: 1.0,
        epsilon1_nm2_s: 3.0e4,
        delta_nm: 1.0,
        gamma1_per_rad2_s2: 2.0e4,
        gamma2_per_s2: 40.0,
        theta1_min_nm_per_rad: 100.0,
        theta1_max_nm_per_rad: 1000.0,
        theta2_min_nm: -50.0,
        theta2_max_nm: 50.0,
        theta1_init_nm_per_rad: 500.0,
        theta2_init_nm: 0.0,
        bumpless_start: false,
        q_c_min_rad: None,
        q_c_max_rad: None,
    }
}

/// Run the ARC on the spring plant; returns (times, torques, targets, θ̂ history).
fn run(
    arc: &mut ArcController,
    plant: &mut SpringPlant,
    duration_s: f64,
    target: impl Fn(f64) -> f64,
) -> Vec<(f64, f64, f64, [f64; 2])> {
    let steps = (duration_s / DT).round() as usize;
    let mut log = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * DT;
        let torque = plant.torque_nm();
        let t_d = target(t);
        let q_c = arc.step(torque, t_d, DT);
        plant.step(q_c, DT);
        log.push((t, torque, t_d, arc.theta_hat()));
    }
    log
}

#[test]
fn projection_operator_cases() {
    let (lo, hi) = ([1.0, -1.0], [2.0, 1.0]);
    assert_eq!(project([1.5, 0.0], [3.0, -3.0], lo, hi), [3.0, -3.0]);
    assert_eq!(project([2.0, 1.0], [3.0, 3.0], lo, hi), [0.0, 0.0]);
    assert_eq!(project([2.0, 1.0], [-3.0, -3.0], lo, hi), [-3.0, -3.0]);
    assert_eq!(project([1.0, -1.0], [-3.0, -3.0], lo, hi), [0.0, 0.0]);
    assert_eq!(project([1.0, -1.0], [3.0, 3.0], lo, hi), [3.0, 3.0]);
}

#[test]
fn control_law_terms_are_consistent() {
    let c = config();
    let mut arc = ArcController::new(c).unwrap();
    arc.reset(0.0, 0.0);
    arc.step(3.0, 10.0, DT);
    arc.step(4.0, 10.0, DT);
    let i = arc.internals();
    let theta_range = ((900.0f64).powi(2) + (100.0f64).powi(2)).sqrt();
    // Values of the step are computed with θ̂ before its update; recompute q_ca
    // from e1 = Σ(T − T_d)·dt.
    assert!((i.e1_nm_s - (-7.0 - 6.0) * DT).abs() < 1e-12);
    let phi_norm = (i.q_ca_rad * i.q_ca_rad + 1.0).sqrt();
    assert!((i.h_nm - (phi_norm * theta_range + c.delta_nm)).abs() < 1e-9);
    let q_csn = -(i.h_nm * i.h_nm / (4.0 * c.epsilon1_nm2_s * c.theta1_min_nm_per_rad)) * i.e1_nm_s;
    assert!((i.q_csn_rad - q_csn).abs() < 1e-12);
    let q_cs = -(c.k1_per_s / c.theta1_min_nm_per_rad) * i.e1_nm_s + q_csn;
    assert!((i.q_cs_rad - q_cs).abs() < 1e-12);
    assert!((i.q_c_rad - (i.q_ca_rad + i.q_cs_rad)).abs() < 1e-12);
    // A torque below target (e1 < 0) must raise q_c above the model term.
    assert!(i.e1_nm_s < 0.0 && i.q_cs_rad > 0.0);
    // ...and lower θ̂2 and θ̂1 (θ̂̇ = Γ·φ·e1 with q_ca > 0).
    assert!(i.theta2_hat_nm < 0.0 && i.theta1_hat_nm_per_rad < 500.0);
}

#[test]
fn bumpless_start_begins_at_the_present_angle() {
    let mut c = config();
    c.bumpless_start = true;
    let mut arc = ArcController::new(c).unwrap();
    arc.reset(2.0, 0.03);
    let q_c = arc.step(2.0, 2.0, DT);
    assert!((q_c - 0.03).abs() < 1e-12, "q_c = {q_c}");
}

#[test]
fn drives_the_torque_to_a_constant_target() {
    // True k = 300 N·m/rad, θ2 = −300·0.02 + 0.5 = −5.5 N·m; the ARC starts
    // from θ̂ = [500, 0].
    let mut plant = SpringPlant::new(300.0, 0.02, 0.5, 0.01);
    let mut arc = ArcController::new(config()).unwrap();
    arc.reset(plant.torque_nm(), plant.motor_angle_rad);
    let log = run(&mut arc, &mut plant, 5.0, |_| 10.0);
    let tail: Vec<f64> = log[4000..].iter().map(|r| r.1 - 10.0).collect();
    let worst = tail.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    assert!(
        worst < 0.01,
        "torque error in the last second up to {worst} N·m"
    );
    let (_, _, _, theta) = log.last().unwrap();
    // Constant target: θ̂ settles on the line θ̂1·q + θ̂2 = T_d through the
    // true parameters, inside the bounds.
    let q = plant.motor_angle_rad;
    assert!((theta[0] * q + theta[1] - 10.0).abs() < 0.05);
}

/// With a persistently exciting target (a sum of two sines: φ = [q_ca, 1]
/// then spans both directions) θ̂ converges towards the true [k, θ2]. The
/// theorem assumes a perfect lower loop (e2 = 0); a lagging one adds θ1·e2 to
/// ė1, correlated with the regressor, which biases θ̂ in proportion to the lag,
/// so this test uses a fast (2 ms) lag.
#[test]
fn converges_towards_the_true_parameters_with_a_persistently_exciting_target() {
    let (k, q_e, d) = (300.0, 0.02, 0.5);
    let mut plant = SpringPlant::new(k, q_e, d, 0.002);
    let theta2 = plant.theta2_nm();
    let mut c = config();
    c.gamma1_per_rad2_s2 = 1.0e5;
    c.gamma2_per_s2 = 100.0;
    let mut arc = ArcController::new(c).unwrap();
    arc.reset(plant.torque_nm(), plant.motor_angle_rad);
    let target = |t: f64| {
        use std::f64::consts::PI;
        10.0 + 6.0 * (2.0 * PI * 0.3 * t).sin() + 3.0 * (2.0 * PI * 0.71 * t).sin()
    };
    let log = run(&mut arc, &mut plant, 30.0, target);
    let initial = [500.0 - k, 0.0 - theta2];
    let final_theta = log.last().unwrap().3;
    let err = [final_theta[0] - k, final_theta[1] - theta2];
    assert!(
        err[0].abs() < 0.05 * initial[0].abs(),
        "θ̂1 = {} vs true {k} (started {})",
        final_theta[0],
        500.0
    );
    assert!(
        err[1].abs() < 0.1 * initial[1].abs(),
        "θ̂2 = {} vs true {theta2} (started 0)",
        final_theta[1]
    );
    // And the torque tracks the moving target.
    let tail = &log[20_000..];
    let rms = (tail.iter().map(|r| (r.1 - r.2).powi(2)).sum::<f64>() / tail.len() as f64).sqrt();
    assert!(rms < 0.05, "torque RMS error {rms} N·m");
}

/// The same plant with a slower (10 ms) lower loop still tracks a moving
/// target; θ̂ stays in a neighbourhood of the truth.
#[test]
fn tracks_a_moving_target_through_a_slow_lower_loop() {
    let (k, q_e, d) = (300.0, 0.02, 0.5);
    let mut plant = SpringPlant::new(k, q_e, d, 0.01);
    let mut c = config();
    c.gamma1_per_rad2_s2 = 1.0e5;
    c.gamma2_per_s2 = 100.0;
    let mut arc = ArcController::new(c).unwrap();
    arc.reset(plant.torque_nm(), plant.motor_angle_rad);
    let target = |t: f64| 10.0 + 6.0 * (2.0 * std::f64::consts::PI * 0.3 * t).sin();
    let log = run(&mut arc, &mut plant, 20.0, target);
    let tail = &log[10_000..];
    let rms = (tail.iter().map(|r| (r.1 - r.2).powi(2)).sum::<f64>() / tail.len() as f64).sqrt();
    assert!(rms < 0.1, "torque RMS error {rms} N·m");
    let th = log.last().unwrap().3;
    assert!((th[0] - k).abs() < 0.15 * k, "θ̂1 = {}", th[0]);
}

/// The sign of the adaptation law, checked directly: on the ideal plant of
/// the proof (ẋ1 = θ1·q + θ2, q = q_c, Δ = 0) the Lyapunov function
/// V = e1²/2 + θ̃ᵀΓ⁻¹θ̃/2 never increases (eq. 35). With θ̂̇ = −Γ·φ·e1 it
/// would grow.
#[test]
fn lyapunov_function_does_not_increase_on_the_ideal_plant() {
    let c = config();
    let (k, theta2) = (300.0, -5.5);
    let dt = 1e-5;
    let mut arc = ArcController::new(c).unwrap();
    arc.reset(0.0, 0.0);
    let v = |arc: &ArcController| {
        let th = arc.theta_hat();
        let e1 = arc.e1_nm_s();
        0.5 * e1 * e1
            + 0.5 * (th[0] - k).powi(2) / c.gamma1_per_rad2_s2
            + 0.5 * (th[1] - theta2).powi(2) / c.gamma2_per_s2
    };
    let mut q = 0.0;
    let v0 = v(&arc);
    let mut previous = v0;
    let mut worst_rise: f64 = 0.0;
    for step in 0..200_000 {
        let t = step as f64 * dt;
        let target = 10.0 + 5.0 * (2.0 * std::f64::consts::PI * 0.5 * t).sin();
        q = arc.step(k * q + theta2, target, dt);
        if step % 100 == 99 {
            let now = v(&arc);
            worst_rise = worst_rise.max(now - previous);
            previous = now;
        }
    }
    let v_end = v(&arc);
    assert!(
        worst_rise <= 1e-6 * v0,
        "V rose by {worst_rise} (V0 = {v0})"
    );
    assert!(v_end < 0.5 * v0, "V only went from {v0} to {v_end}");
}

#[test]
fn clamped_reference_does_not_wind_up() {
    let mut c = config();
    c.q_c_max_rad = Some(0.03);
    let mut plant = SpringPlant::new(300.0, 0.0, 0.0, 0.01);
    let mut arc = ArcController::new(c).unwrap();
    arc.reset(0.0, 0.0);
    // Target unreachable within the clamp (needs 0.05 rad) for 2 s.
    run(&mut arc, &mut plant, 2.0, |_| 15.0);
    assert!(arc.internals().saturated);
    let e1_clamped = arc.e1_nm_s();
    // Then a reachable target: q_c leaves the clamp at once.
    run(&mut arc, &mut plant, 0.2, |_| 3.0);
    assert!(
        !arc.internals().saturated,
        "still clamped: {:?}",
        arc.internals()
    );
    // e1 stopped integrating while clamped (it would be ≈ −2 s × 6 N·m otherwise).
    assert!(e1_clamped > -1.0, "e1 wound up to {e1_clamped}");
}

#[test]
fn non_finite_inputs_are_ignored() {
    let mut arc = ArcController::new(config()).unwrap();
    arc.reset(0.0, 0.0);
    let q1 = arc.step(1.0, 2.0, DT);
    let before = (arc.theta_hat(), arc.e1_nm_s());
    assert_eq!(arc.step(f64::NAN, 2.0, DT), q1);
    assert_eq!(arc.step(1.0, f64::INFINITY, DT), q1);
    assert_eq!(arc.step(1.0, 2.0, -DT), q1);
    assert_eq!((arc.theta_hat(), arc.e1_nm_s()), before);
}

#[test]
fn bad_configurations_are_refused() {
    let mut c = config();
    c.theta1_min_nm_per_rad = 0.0;
    assert!(ArcController::new(c).is_err());
    let mut c = config();
    c.theta2_min_nm = 60.0;
    assert!(ArcController::new(c).is_err());
    let mut c = config();
    c.theta1_init_nm_per_rad = 2000.0;
    let msg = ArcController::new(c).unwrap_err().to_string();
    assert!(msg.contains("theta1_init_nm_per_rad"), "{msg}");
    let mut c = config();
    c.epsilon1_nm2_s = f64::NAN;
    assert!(ArcController::new(c).is_err());
}

fn arb_config() -> impl Strategy<Value = ArcConfig> {
    (
        1e-3..1e3f64,
        1e-3..1e6f64,
        0.0..10.0f64,
        (1e-3..1e7f64, 1e-3..1e4f64),
        (0.1..500.0f64, 1.0..1000.0f64),
        (-100.0..100.0f64, 0.1..200.0f64),
        (0.0..1.0f64, 0.0..1.0f64),
    )
        .prop_map(
            |(k1, eps, delta, (g1, g2), (t1min, t1span), (t2min, t2span), (a, b))| ArcConfig {
                k1_per_s: k1,
                epsilon1_nm2_s: eps,
                delta_nm: delta,
                gamma1_per_rad2_s2: g1,
                gamma2_per_s2: g2,
                theta1_min_nm_per_rad: t1min,
                theta1_max_nm_per_rad: t1min + t1span,
                theta2_min_nm: t2min,
                theta2_max_nm: t2min + t2span,
                theta1_init_nm_per_rad: t1min + a * t1span,
                theta2_init_nm: t2min + b * t2span,
                bumpless_start: b < 0.5,
                q_c_min_rad: None,
                q_c_max_rad: None,
            },
        )
}

fn arb_input() -> impl Strategy<Value = (f64, f64, f64)> {
    let value = prop_oneof![
        8 => -1e4..1e4f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => -1e300..1e300f64,
    ];
    let dt = prop_oneof![8 => 1e-5..0.1f64, 1 => Just(0.0), 1 => Just(10.0)];
    (value.clone(), value, dt)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn projection_keeps_theta_hat_in_bounds(
        config in arb_config(),
        inputs in prop::collection::vec(arb_input(), 1..300),
    ) {
        let mut arc = ArcController::new(config).unwrap();
        arc.reset(inputs[0].0, inputs[0].1);
        let lo = config.theta_min();
        let hi = config.theta_max();
        for (torque, target, dt) in inputs {
            arc.step(torque, target, dt);
            let th = arc.theta_hat();
            for i in 0..2 {
                prop_assert!(th[i] >= lo[i] && th[i] <= hi[i], "θ̂{} = {} outside [{}, {}]", i + 1, th[i], lo[i], hi[i]);
            }
            prop_assert!(arc.e1_nm_s().is_finite());
        }
    }
}
