//! The output differential observer: gains, exact discretization, DC gain,
//! poles, ramp tracking, initial state, stability at high bandwidth.

use loadrig_control::observer::{
    continuous_matrix, gains_for_bandwidth, transition_matrix, zoh_input_vector,
};
use loadrig_control::{DifferentialObserver, ObserverConfig, ObserverHold};
use nalgebra::{Matrix3, Vector3};

fn config(w: f64, t: f64, hold: ObserverHold) -> ObserverConfig {
    ObserverConfig {
        bandwidth_rad_s: w,
        sample_period_s: t,
        hold,
    }
}

fn to_na(m: [[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j])
}

#[test]
fn gains_place_a_triple_pole_at_minus_omega() {
    let w = 37.0;
    assert_eq!(gains_for_bandwidth(w), [3.0 * w, 3.0 * w * w, w * w * w]);
    // Characteristic polynomial of A: s³ + α1 s² + α2 s + α3 = (s + ω)³, so
    // A + ωI is nilpotent.
    let n = to_na(continuous_matrix(w)) + Matrix3::identity() * w;
    let n3 = n * n * n;
    assert!(n3.abs().max() < 1e-6 * w * w * w, "(A + ωI)³ = {n3}");
}

#[test]
fn closed_form_transition_matrix_equals_the_matrix_exponential() {
    for &(w, t) in &[(10.0, 0.001), (150.0, 0.001), (2000.0, 0.001), (50.0, 0.02)] {
        let a = to_na(continuous_matrix(w));
        let expected = (a * t).exp();
        let got = to_na(transition_matrix(w, t));
        let err = (got - expected).abs().max();
        assert!(
            err < 1e-9 * expected.abs().max().max(1.0),
            "ω={w} T={t}: err {err}"
        );
    }
}

#[test]
fn discrete_poles_sit_at_exp_minus_omega_t() {
    for &(w, t) in &[(20.0, 0.001), (300.0, 0.001), (5000.0, 0.001)] {
        let phi = to_na(transition_matrix(w, t));
        let z = (-w * t).exp();
        // Characteristic polynomial (z − λ)³: trace, sum of principal 2×2
        // minors and determinant, exactly.
        let trace = phi.trace();
        let minors = phi[(0, 0)] * phi[(1, 1)] - phi[(0, 1)] * phi[(1, 0)]
            + phi[(0, 0)] * phi[(2, 2)]
            - phi[(0, 2)] * phi[(2, 0)]
            + phi[(1, 1)] * phi[(2, 2)]
            - phi[(1, 2)] * phi[(2, 1)];
        assert!(
            (trace - 3.0 * z).abs() < 1e-9,
            "trace {trace} vs {}",
            3.0 * z
        );
        assert!((minors - 3.0 * z * z).abs() < 1e-9);
        assert!((phi.determinant() - z * z * z).abs() < 1e-9);
        // Numerical eigenvalues (a defective triple root: accurate to ~ε^(1/3)).
        for ev in phi.complex_eigenvalues().iter() {
            assert!(
                (ev.re - z).abs() < 1e-4 && ev.im.abs() < 1e-4,
                "ω={w}: eigenvalue {ev} vs {z}"
            );
        }
    }
}

#[test]
fn dc_gain_is_one() {
    let (w, t) = (80.0, 0.001);
    // Algebraically: (I − Φ)⁻¹ Γ = [1, 0, 0].
    let phi = to_na(transition_matrix(w, t));
    let gamma = Vector3::from(zoh_input_vector(w, t));
    let dc = (Matrix3::identity() - phi)
        .try_inverse()
        .expect("I − Φ is invertible")
        * gamma;
    assert!(
        (dc - Vector3::new(1.0, 0.0, 0.0)).abs().max() < 1e-9,
        "DC gain {dc}"
    );
    // And by simulation: a step settles at the step with zero derivatives.
    for hold in [ObserverHold::ZeroOrder, ObserverHold::FirstOrder] {
        let mut obs = DifferentialObserver::new(config(w, t, hold)).unwrap();
        obs.reset(0.0);
        let mut s = obs.state();
        for _ in 0..2000 {
            s = obs.step(1.5, t);
        }
        assert!((s.angle_rad - 1.5).abs() < 1e-9, "{hold:?}: {s:?}");
        assert!(s.velocity_rad_s.abs() < 1e-6 && s.accel_rad_s2.abs() < 1e-3);
    }
}

#[test]
fn zoh_step_matches_phi_gamma_recursion() {
    let (w, t) = (120.0, 0.001);
    let mut obs = DifferentialObserver::new(config(w, t, ObserverHold::ZeroOrder)).unwrap();
    obs.reset(0.2);
    let (phi, gamma) = obs.discrete_matrices();
    let (phi, gamma) = (to_na(phi), Vector3::from(gamma));
    let mut z = Vector3::new(0.2, 0.0, 0.0);
    for k in 0..500 {
        let u = (k as f64 * 0.01).sin();
        z = phi * z + gamma * u;
        let s = obs.step(u, t);
        assert!((s.angle_rad - z[0]).abs() < 1e-12);
        assert!((s.velocity_rad_s - z[1]).abs() < 1e-9);
        assert!((s.accel_rad_s2 - z[2]).abs() < 1e-6);
    }
}

#[test]
fn first_order_hold_tracks_a_ramp_with_zero_steady_state_error() {
    let (w, t, slope) = (60.0, 0.001, 2.0);
    let mut obs = DifferentialObserver::new(config(w, t, ObserverHold::FirstOrder)).unwrap();
    obs.reset(0.0);
    let mut last = obs.state();
    let mut u = 0.0;
    for k in 1..=3000 {
        u = slope * k as f64 * t;
        last = obs.step(u, t);
    }
    assert!(
        (last.angle_rad - u).abs() < 1e-9,
        "error {}",
        last.angle_rad - u
    );
    assert!((last.velocity_rad_s - slope).abs() < 1e-9);
    assert!(last.accel_rad_s2.abs() < 1e-6);
}

#[test]
fn zero_order_hold_tracks_a_ramp_with_a_constant_lag_under_half_a_sample() {
    let (w, t, slope) = (60.0, 0.001, 2.0);
    let mut obs = DifferentialObserver::new(config(w, t, ObserverHold::ZeroOrder)).unwrap();
    obs.reset(0.0);
    let mut errors = Vec::new();
    let mut last = obs.state();
    for k in 0..4000 {
        let u = slope * k as f64 * t;
        last = obs.step(u, t);
        errors.push(last.angle_rad - u);
    }
    // The state is the one at the end of the interval over which u_k is held:
    // it leads the held sample by at most half a sample of the slope.
    let tail = &errors[3000..];
    let (lo, hi) = tail
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &e| {
            (lo.min(e), hi.max(e))
        });
    assert!(hi - lo < 1e-9, "error not constant: {lo}..{hi}");
    assert!(lo >= 0.0 && hi <= 0.5 * slope * t + 1e-12, "lag {lo}");
    // Steady state of the recursion: ζ_k = ζ̄ + k·[rT, 0, 0] with
    // (I − Φ)·ζ̄ = −[rT, 0, 0]; the velocity at the samples is ζ̄2, within
    // O(ωT) of the slope (the staircase's sawtooth seen at the samples).
    let phi = to_na(transition_matrix(w, t));
    let inv = (Matrix3::identity() - phi).try_inverse().unwrap();
    let zeta_bar = -(inv * Vector3::new(slope * t, 0.0, 0.0));
    assert!(
        (last.velocity_rad_s - zeta_bar[1]).abs() < 1e-6,
        "velocity {} vs predicted {}",
        last.velocity_rad_s,
        zeta_bar[1]
    );
    assert!(
        (last.velocity_rad_s - slope).abs() < w * t * slope,
        "velocity {} vs slope {slope}",
        last.velocity_rad_s
    );
    assert!((last.accel_rad_s2 - zeta_bar[2]).abs() < 1e-3);
}

#[test]
fn reset_to_the_present_position_gives_no_transient() {
    let mut obs = DifferentialObserver::new(config(200.0, 0.001, ObserverHold::ZeroOrder)).unwrap();
    obs.reset(1.234);
    for _ in 0..100 {
        let s = obs.step(1.234, 0.001);
        assert!((s.angle_rad - 1.234).abs() < 1e-12);
        assert!(s.velocity_rad_s.abs() < 1e-12 && s.accel_rad_s2.abs() < 1e-12);
    }
}

#[test]
fn stable_at_a_bandwidth_where_forward_euler_diverges() {
    // ω·T = 5: forward Euler's poles 1 − ωT·(...) leave the unit circle.
    let (w, t) = (5000.0, 0.001);
    let mut obs = DifferentialObserver::new(config(w, t, ObserverHold::ZeroOrder)).unwrap();
    obs.reset(0.0);
    let mut s = obs.state();
    for k in 0..1000 {
        s = obs.step(if k % 50 < 25 { 1.0 } else { -1.0 }, t);
        assert!(s.angle_rad.abs() < 2.0, "step {k}: {s:?}");
    }
    assert!(s.angle_rad.is_finite());
}

#[test]
fn jittery_steps_stay_exact() {
    // A step with a dt other than the configured period recomputes Φ: two
    // half steps of a held input equal one full step.
    let cfg = config(90.0, 0.001, ObserverHold::ZeroOrder);
    let mut a = DifferentialObserver::new(cfg).unwrap();
    let mut b = DifferentialObserver::new(cfg).unwrap();
    a.reset(0.0);
    b.reset(0.0);
    for _ in 0..200 {
        a.step(1.0, 0.001);
        b.step(1.0, 0.0005);
        b.step(1.0, 0.0005);
    }
    let (sa, sb) = (a.state(), b.state());
    assert!((sa.angle_rad - sb.angle_rad).abs() < 1e-12);
    assert!((sa.velocity_rad_s - sb.velocity_rad_s).abs() < 1e-9);
}

#[test]
fn bad_inputs_leave_the_state_alone_and_bad_config_is_refused() {
    let mut obs = DifferentialObserver::new(config(50.0, 0.001, ObserverHold::ZeroOrder)).unwrap();
    obs.reset(0.5);
    let before = obs.state();
    assert_eq!(obs.step(f64::NAN, 0.001), before);
    assert_eq!(obs.step(1.0, 0.0), before);
    assert_eq!(obs.step(1.0, f64::INFINITY), before);
    assert!(DifferentialObserver::new(config(0.0, 0.001, ObserverHold::ZeroOrder)).is_err());
    assert!(DifferentialObserver::new(config(10.0, -1.0, ObserverHold::ZeroOrder)).is_err());
    assert!(DifferentialObserver::new(config(f64::NAN, 0.001, ObserverHold::ZeroOrder)).is_err());
}
