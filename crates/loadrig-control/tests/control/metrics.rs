//! Metrics on synthetic signals with known answers.

use loadrig_control::metrics::{
    ANGLE_RANGE_RAD, Band, MetricsError, StepSpec, TORQUE_RANGE_NM, TimeWindow, mean,
    mean_absolute_error, mean_error, relative_error_pct, rms_error, steady_state_error,
    step_metrics,
};
use std::f64::consts::PI;

fn sampled(duration_s: f64, dt_s: f64, f: impl Fn(f64) -> f64) -> Vec<(f64, f64)> {
    (0..=((duration_s / dt_s).round() as usize))
        .map(|k| {
            let t = k as f64 * dt_s;
            (t, f(t))
        })
        .collect()
}

fn spec(y0: f64, r: f64, band: Band) -> StepSpec {
    StepSpec {
        start_time_s: 0.0,
        initial_value: y0,
        final_value: r,
        band,
        steady_window_s: 0.5,
    }
}

#[test]
fn first_order_step_response() {
    let tau = 0.1;
    let y = sampled(2.0, 1e-4, |t| 1.0 - (-t / tau).exp());
    let m = step_metrics(&y, &spec(0.0, 1.0, Band::Relative(0.02))).unwrap();
    let rise = m.rise_time_s.unwrap();
    assert!((rise - tau * 9f64.ln()).abs() < 1e-6, "rise {rise}");
    let settle = m.settling_time_s.unwrap();
    assert!(
        (settle - tau * 50f64.ln()).abs() < 1e-6,
        "settling {settle}"
    );
    assert_eq!(m.overshoot_abs, 0.0);
    assert_eq!(m.overshoot_pct, 0.0);
    assert!(m.steady_state_abs_error < 1e-6);
    // A downward step gives the same times.
    let y = sampled(2.0, 1e-4, |t| 5.0 - 2.0 * (1.0 - (-t / tau).exp()));
    let m = step_metrics(&y, &spec(5.0, 3.0, Band::Relative(0.02))).unwrap();
    assert!((m.rise_time_s.unwrap() - tau * 9f64.ln()).abs() < 1e-6);
    assert!((m.settling_time_s.unwrap() - tau * 50f64.ln()).abs() < 1e-6);
}

#[test]
fn second_order_overshoot_and_absolute_band() {
    let (zeta, wn) = (0.5f64, 10.0f64);
    let wd = wn * (1.0 - zeta * zeta).sqrt();
    let phi = (1.0 - zeta * zeta).sqrt().atan2(zeta);
    let y = sampled(5.0, 1e-4, |t| {
        2.0 * (1.0 - (-zeta * wn * t).exp() * (wd * t + phi).sin() / (1.0 - zeta * zeta).sqrt())
    });
    let m = step_metrics(&y, &spec(0.0, 2.0, Band::Absolute(0.01))).unwrap();
    let expected_pct = 100.0 * (-PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
    assert!(
        (m.overshoot_pct - expected_pct).abs() < 1e-3,
        "{} vs {expected_pct}",
        m.overshoot_pct
    );
    assert!((m.overshoot_abs - 2.0 * expected_pct / 100.0).abs() < 1e-5);
    assert!(
        (m.peak_time_s - PI / wd).abs() < 2e-4,
        "peak at {}",
        m.peak_time_s
    );
    // Envelope 2·e^(−ζωn t)/√(1−ζ²) < 0.01 gives an upper bound on settling.
    let bound = ((2.0 / (1.0 - zeta * zeta).sqrt()) / 0.01f64).ln() / (zeta * wn);
    let settle = m.settling_time_s.unwrap();
    assert!(
        settle > 0.5 && settle <= bound,
        "settling {settle}, bound {bound}"
    );
    assert_eq!(m.band_half_width, 0.01);
}

#[test]
fn never_settling_and_never_rising() {
    let y = sampled(1.0, 1e-3, |t| 0.5 * t);
    let m = step_metrics(&y, &spec(0.0, 1.0, Band::Relative(0.02))).unwrap();
    assert_eq!(m.settling_time_s, None);
    assert_eq!(m.rise_time_s, None);
}

#[test]
fn steady_state_rms_and_mean_absolute_errors() {
    // 0.01 below the target with a zero-mean ripple.
    let y = sampled(10.0, 1e-3, |t| 9.99 + 0.002 * (2.0 * PI * 5.0 * t).sin());
    let w = TimeWindow::new(8.0, 10.0);
    assert!((mean_error(&y, 10.0, w).unwrap() - 0.01).abs() < 1e-6);
    assert!((steady_state_error(&y, 10.0, w).unwrap() - 0.01).abs() < 1e-6);
    let above = sampled(10.0, 1e-3, |_| 10.02);
    assert!((mean_error(&above, 10.0, w).unwrap() + 0.02).abs() < 1e-12);
    assert!((steady_state_error(&above, 10.0, w).unwrap() - 0.02).abs() < 1e-12);
    // A sine against zero over whole periods: RMS A/√2, mean |e| 2A/π.
    let a = 2.0;
    let y = sampled(2.0, 1e-5, |t| a * (2.0 * PI * t).sin());
    let w = TimeWindow::new(0.0, 2.0 - 1e-5 / 2.0);
    let rms = rms_error(&y, |_| 0.0, w).unwrap();
    assert!((rms - a / 2f64.sqrt()).abs() < 1e-4, "rms {rms}");
    let mae = mean_absolute_error(&y, |_| 0.0, w).unwrap();
    assert!((mae - 2.0 * a / PI).abs() < 1e-4, "mae {mae}");
    // Against a time-varying reference: zero.
    let rms = rms_error(&y, |t| a * (2.0 * PI * t).sin(), w).unwrap();
    assert!(rms < 1e-12);
    // The final window helper.
    let w = TimeWindow::last(&y, 0.5).unwrap();
    assert_eq!(w.end_s, y.last().unwrap().0);
}

#[test]
fn the_papers_summary_numbers() {
    // Position loading, absolute error per target (deg) → mean and relative.
    let pd = [8.330, 1.367, 3.984];
    let vs = [0.244, 0.127, 0.322];
    let pd_mean = mean(&pd).unwrap();
    let vs_mean = mean(&vs).unwrap();
    assert!((pd_mean - 4.560).abs() < 1e-3);
    assert!((vs_mean - 0.231).abs() < 1e-3);
    let deg = PI / 180.0;
    assert!((relative_error_pct(pd_mean * deg, ANGLE_RANGE_RAD).unwrap() - 1.267).abs() < 1e-3);
    assert!((relative_error_pct(vs_mean * deg, ANGLE_RANGE_RAD).unwrap() - 0.064).abs() < 1e-3);
    // Constant torque: three runs at 10 N·m reading 10, 10.01, 10.
    let torque = mean(&[0.0, 0.01, 0.0]).unwrap();
    let rel = relative_error_pct(torque, TORQUE_RANGE_NM).unwrap();
    assert!((rel - 0.0133).abs() < 1e-4, "{rel}");
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let w = TimeWindow::new(0.0, 1.0);
    assert_eq!(mean_error(&[], 1.0, w), Err(MetricsError::Empty));
    assert_eq!(
        mean_error(&[(0.0, 1.0), (0.1, f64::NAN)], 1.0, w),
        Err(MetricsError::NotFinite { index: 1 })
    );
    assert_eq!(
        mean_error(&[(0.2, 1.0), (0.1, 1.0)], 1.0, w),
        Err(MetricsError::NotSorted { index: 1 })
    );
    assert!(matches!(
        mean_error(&[(5.0, 1.0)], 1.0, w),
        Err(MetricsError::EmptyWindow { .. })
    ));
    let y = [(0.0, 0.0), (1.0, 1.0)];
    assert_eq!(
        step_metrics(&y, &spec(1.0, 1.0, Band::Relative(0.02))),
        Err(MetricsError::ZeroStep)
    );
    assert!(step_metrics(&y, &spec(0.0, 1.0, Band::Absolute(-1.0))).is_err());
    assert!(step_metrics(&y, &spec(0.0, f64::NAN, Band::Absolute(0.1))).is_err());
    assert!(relative_error_pct(1.0, 0.0).is_err());
    assert_eq!(mean(&[]), Err(MetricsError::Empty));
    assert!(!MetricsError::Empty.to_string().is_empty());
}
