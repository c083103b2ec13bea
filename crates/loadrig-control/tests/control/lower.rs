//! Lower position loops: PD vs velocity-sensitive PID on a plant with
//! stiction, output limits, anti-windup, derivative filtering.

use crate::common;

use common::StictionPlant;
use loadrig_control::filters::FilteredDerivative;
use loadrig_control::{
    AntiWindup, Chain, ChainConfig, Controller, DerivativeInput, DriveCommand, LoopFeedback,
    LoopReference, LowerConfig, ObserverConfig, Pd, PdConfig, PositionFeedback, Target, VsPid,
    VsPidConfig,
};

const DT: f64 = 0.001;

fn pd_config() -> PdConfig {
    PdConfig {
        kp_nm_per_rad: 3.0,
        kd_nm_s_per_rad: 0.3,
        derivative_cutoff_hz: 50.0,
        derivative_input: DerivativeInput::MeasuredVelocity,
        torque_limit_nm: 5.0,
    }
}

fn vs_pid_config() -> VsPidConfig {
    VsPidConfig {
        outer_kp_per_s: 8.0,
        outer_kd: 0.0,
        velocity_limit_rad_s: Some(10.0),
        inner_kp_nm_s_per_rad: 0.3,
        inner_ki_nm_per_rad: 6.0,
        inner_kd_nm_s2_per_rad: 0.0,
        inertia_ff_kg_m2: 0.0,
        derivative_cutoff_hz: 50.0,
        derivative_input: DerivativeInput::ErrorDerivative,
        velocity_cutoff_hz: None,
        torque_limit_nm: 5.0,
        anti_windup: AntiWindup::Clamping,
        tracking_gain_per_s: 20.0,
        integral_limit_nm: None,
    }
}

fn chain(lower: LowerConfig) -> Chain {
    Chain::new(&ChainConfig {
        upper: None,
        observer: ObserverConfig::default(),
        lower,
        position_feedback: PositionFeedback::Shaft,
        max_dt_s: 0.05,
    })
    .unwrap()
}

/// Step the stiction plant to `target_rad` for `duration_s` through the chain;
/// returns the final |error|.
fn run_step(chain: &mut Chain, target_rad: f64, duration_s: f64) -> f64 {
    let mut plant = StictionPlant::new();
    chain.reset(&plant.measurement(0.0));
    let steps = (duration_s / DT) as usize;
    for k in 0..steps {
        let m = plant.measurement(k as f64 * DT);
        let command = chain.step(&m, &Target::angle(target_rad), DT);
        let DriveCommand::Torque { torque_nm } = command else {
            panic!("a PD/VS-PID chain must command torque, got {command:?}");
        };
        plant.step(torque_nm, DT);
    }
    (target_rad - plant.angle_rad).abs()
}

#[test]
fn stiction_leaves_pd_with_a_steady_state_error_that_vs_pid_removes() {
    // Stiction 0.3 N·m, Coulomb 0.2 N·m: the PD (Kp 3 N·m/rad) stops where
    // Kp·e no longer beats friction, ~0.07 rad short; the velocity cascade's
    // integrator on the velocity error keeps pushing until the target is
    // reached.
    let pd_error = run_step(&mut chain(LowerConfig::Pd(pd_config())), 1.0, 8.0);
    let vs_error = run_step(&mut chain(LowerConfig::VsPid(vs_pid_config())), 1.0, 8.0);
    eprintln!("PD error {pd_error} rad, VS-PID error {vs_error} rad");
    assert!(
        pd_error > 0.03,
        "PD error only {pd_error} rad: the plant has no dead zone?"
    );
    assert!(vs_error < 0.002, "VS-PID error {vs_error} rad");
    assert!(vs_error < pd_error / 20.0);
}

fn blocked() -> LoopFeedback {
    LoopFeedback {
        angle_rad: 0.0,
        velocity_rad_s: 0.0,
    }
}

fn reference(angle_rad: f64) -> LoopReference {
    LoopReference {
        angle_rad,
        ..LoopReference::default()
    }
}

#[test]
fn pd_output_is_limited() {
    let mut pd = Pd::new(pd_config()).unwrap();
    pd.reset(&reference(0.0), &blocked());
    let u = pd.update(&reference(10.0), &blocked(), DT);
    assert_eq!(u, 5.0);
    let i = pd.internals();
    assert!(i.saturated && i.unclamped_output_nm > 5.0);
    let u = pd.update(&reference(-10.0), &blocked(), DT);
    assert_eq!(u, -5.0);
    let u = pd.update(&reference(0.5), &blocked(), DT);
    assert!((u - 1.5).abs() < 1e-12 && !pd.internals().saturated);
}

#[test]
fn pd_error_derivative_kick_is_bounded_and_filtered() {
    let mut c = pd_config();
    c.derivative_input = DerivativeInput::ErrorDerivative;
    c.torque_limit_nm = 1e6;
    let mut pd = Pd::new(c).unwrap();
    pd.reset(&reference(0.0), &blocked());
    // A 0.1 rad step: the derivative term's area is Kd·Δe, spread over the
    // filter's time constant, never a 1/dt spike.
    let mut area = 0.0;
    let mut peak: f64 = 0.0;
    for _ in 0..2000 {
        pd.update(&reference(0.1), &blocked(), DT);
        let d = pd.internals().d_term_nm;
        area += d * DT;
        peak = peak.max(d);
    }
    assert!((area - 0.3 * 0.1).abs() < 1e-3, "area {area}");
    let tau = 1.0 / (2.0 * std::f64::consts::PI * 50.0);
    assert!(peak <= 0.3 * 0.1 / (tau + DT) + 1e-9, "peak {peak}");
}

#[test]
fn filtered_derivative_has_the_exact_slope_on_a_ramp() {
    let mut d = FilteredDerivative::new(20.0);
    d.reset(0.0);
    let mut y = 0.0;
    for k in 1..2000 {
        y = d.update(3.0 * k as f64 * DT, DT);
    }
    assert!((y - 3.0).abs() < 1e-9, "{y}");
}

/// Hold the plant blocked with a far target for 2 s, then reverse the target;
/// count the steps until the output leaves the positive limit.
fn windup_recovery_steps(anti_windup: AntiWindup) -> (f64, usize) {
    let mut c = vs_pid_config();
    c.anti_windup = anti_windup;
    c.torque_limit_nm = 2.0;
    c.inner_kp_nm_s_per_rad = 0.1; // P = 0.1·8 = 0.8 N·m: the integrator must supply the rest
    let mut pid = VsPid::new(c).unwrap();
    pid.reset(&reference(0.0), &blocked());
    for _ in 0..2000 {
        let u = pid.update(&reference(1.0), &blocked(), DT);
        assert!((-2.0..=2.0).contains(&u));
    }
    let wound = pid.integral_nm();
    let mut steps = 0;
    while pid.update(&reference(-0.05), &blocked(), DT) >= 2.0 {
        steps += 1;
        if steps > 100_000 {
            break;
        }
    }
    (wound, steps)
}

#[test]
fn anti_windup_keeps_the_integrator_near_the_limit_and_recovers_fast() {
    let (none_i, none_steps) = windup_recovery_steps(AntiWindup::None);
    let (clamp_i, clamp_steps) = windup_recovery_steps(AntiWindup::Clamping);
    let (back_i, back_steps) = windup_recovery_steps(AntiWindup::BackCalculation);
    eprintln!(
        "integral / recovery steps: none {none_i} / {none_steps}, clamping {clamp_i} / {clamp_steps}, back-calculation {back_i} / {back_steps}"
    );
    // Without anti-windup: Ki·v_d·t = 6·8·2 ≈ 96 N·m of integral.
    assert!(none_i > 50.0);
    assert!(none_steps > 1000);
    // Clamping: the integral stops where the output reaches the limit,
    // I = 2 − P = 1.2 N·m.
    assert!((clamp_i - 1.2).abs() < 1e-9, "clamping integral {clamp_i}");
    assert!(clamp_steps < 10, "clamping needs {clamp_steps} steps");
    // Back-calculation settles where Ki·e_v = Kt·(u_unclamped − u):
    // I = 2 − P + Ki·v_d/Kt = 2 − 0.8 + 6·8/20 = 3.6 N·m, and recovers within
    // a few of its time constants 1/Kt = 50 ms.
    assert!(
        (back_i - 3.6).abs() < 0.05,
        "back-calculation integral {back_i}"
    );
    assert!(
        back_steps < 200,
        "back-calculation needs {back_steps} steps"
    );
}

#[test]
fn integral_limit_is_a_hard_bound() {
    let mut c = vs_pid_config();
    c.anti_windup = AntiWindup::None;
    c.integral_limit_nm = Some(0.5);
    let mut pid = VsPid::new(c).unwrap();
    pid.reset(&reference(0.0), &blocked());
    for _ in 0..5000 {
        pid.update(&reference(1.0), &blocked(), DT);
        assert!(pid.integral_nm() <= 0.5);
    }
}

#[test]
fn velocity_feed_forward_reaches_the_velocity_reference() {
    // With ẋ_d fed forward and e_p = 0, v_d = ẋ_d exactly.
    let mut pid = VsPid::new(vs_pid_config()).unwrap();
    let r = LoopReference {
        angle_rad: 0.0,
        velocity_rad_s: 1.5,
        accel_rad_s2: 0.0,
        torque_ff_nm: 0.0,
    };
    pid.reset(&r, &blocked());
    pid.update(&r, &blocked(), DT);
    let i = pid.internals();
    assert!((i.velocity_reference_rad_s - 1.5).abs() < 1e-12);
    assert!((i.p_term_nm - 0.3 * 1.5).abs() < 1e-12);
}

#[test]
fn bad_gains_are_refused() {
    let mut c = vs_pid_config();
    c.torque_limit_nm = 0.0;
    let msg = VsPid::new(c).unwrap_err().to_string();
    assert!(msg.contains("torque_limit_nm"), "{msg}");
    let mut c = pd_config();
    c.kp_nm_per_rad = f64::NAN;
    assert!(Pd::new(c).is_err());
    let mut c = pd_config();
    c.kd_nm_s_per_rad = -1.0;
    assert!(Pd::new(c).is_err());
}
