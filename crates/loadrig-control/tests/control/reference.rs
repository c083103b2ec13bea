//! Reference generators and run-time profiles.

use loadrig_control::profile::Profile;
use loadrig_control::{
    Chirp, MotionLimits, MotionPlan, ProfileError, ProfileLimits, Ramp, Reference, Segment, Sine,
};
use proptest::prelude::*;

const DT: f64 = 1e-4;

/// Sample a plan on a fine grid and check limits and continuity.
fn check_plan(plan: &MotionPlan, from: f64, to: f64, limits: &MotionLimits) {
    let v_max = limits.max_rate_per_s.unwrap_or(f64::INFINITY);
    let a_max = limits.max_accel_per_s2.unwrap_or(f64::INFINITY);
    let j_max = limits.max_jerk_per_s3.unwrap_or(f64::INFINITY);
    let scale = (to - from).abs().max(1.0);
    let duration = plan.duration_s();
    if duration == 0.0 {
        // No limits: an instantaneous step.
        assert_eq!(plan.sample(0.0).value, to);
        assert_eq!(plan.sample(-1e-9).value, from);
        return;
    }
    let n = ((duration / DT) as usize).clamp(10, 200_000);
    let h = duration / n as f64;
    let mut prev = plan.sample(0.0);
    assert!((prev.value - from).abs() < 1e-12 * scale || duration == 0.0);
    for i in 1..=n + 10 {
        let t = i as f64 * h;
        let s = plan.sample(t);
        assert!(
            s.rate_per_s.abs() <= v_max * (1.0 + 1e-9),
            "t={t}: rate {}",
            s.rate_per_s
        );
        assert!(
            s.accel_per_s2.abs() <= a_max * (1.0 + 1e-9),
            "t={t}: accel {}",
            s.accel_per_s2
        );
        // Position continuous with the sampled rate bound.
        let dv = plan.peak_rate_per_s();
        assert!(dv <= v_max * (1.0 + 1e-12));
        assert!(
            (s.value - prev.value).abs() <= dv * h * (1.0 + 1e-6) + 1e-12 * scale,
            "t={t}: jump {} -> {}",
            prev.value,
            s.value
        );
        if j_max.is_finite() {
            assert!(
                (s.accel_per_s2 - prev.accel_per_s2).abs() <= j_max * h * (1.0 + 1e-6) + 1e-9,
                "t={t}: accel jump {} -> {}",
                prev.accel_per_s2,
                s.accel_per_s2
            );
        }
        prev = s;
    }
    let end = plan.sample(duration);
    assert_eq!(end.value, to);
    let just_before = plan.sample(duration * (1.0 - 1e-9));
    assert!(
        (just_before.value - to).abs() < 1e-6 * scale,
        "ends at {} not {to}",
        just_before.value
    );
}

#[test]
fn trapezoid_with_cruise() {
    let limits = MotionLimits::trapezoidal(1.0, 2.0);
    let plan = MotionPlan::new(0.0, 2.0, &limits).unwrap();
    assert!((plan.duration_s() - 2.5).abs() < 1e-12);
    let s = plan.sample(0.25);
    assert!((s.value - 0.0625).abs() < 1e-12 && (s.rate_per_s - 0.5).abs() < 1e-12);
    assert_eq!(s.accel_per_s2, 2.0);
    let s = plan.sample(1.0);
    assert_eq!((s.rate_per_s, s.accel_per_s2), (1.0, 0.0));
    check_plan(&plan, 0.0, 2.0, &limits);
}

#[test]
fn triangle_when_the_rate_limit_is_not_reached() {
    let limits = MotionLimits::trapezoidal(1.0, 2.0);
    let plan = MotionPlan::new(0.0, 0.1, &limits).unwrap();
    let v = (0.1f64 * 2.0).sqrt();
    assert!((plan.peak_rate_per_s() - v).abs() < 1e-12);
    assert!((plan.duration_s() - 2.0 * v / 2.0).abs() < 1e-12);
    check_plan(&plan, 0.0, 0.1, &limits);
}

#[test]
fn s_curve_with_cruise_and_short_moves() {
    let limits = MotionLimits::s_curve(1.0, 2.0, 10.0);
    let plan = MotionPlan::new(0.0, 2.0, &limits).unwrap();
    // tj = 0.2 s, ta = 0.7 s, cruise 1.3 s.
    assert!(
        (plan.duration_s() - 2.7).abs() < 1e-12,
        "{}",
        plan.duration_s()
    );
    check_plan(&plan, 0.0, 2.0, &limits);
    // Shorter: the acceleration limit is reached, the rate limit not.
    let plan = MotionPlan::new(1.0, 0.5, &limits).unwrap();
    assert!(plan.peak_rate_per_s() < 1.0);
    check_plan(&plan, 1.0, 0.5, &limits);
    // Very short: neither.
    let plan = MotionPlan::new(0.0, 0.01, &limits).unwrap();
    check_plan(&plan, 0.0, 0.01, &limits);
}

#[test]
fn unlimited_and_rate_only_moves() {
    let plan = MotionPlan::new(0.0, 1.0, &MotionLimits::none()).unwrap();
    assert_eq!(plan.duration_s(), 0.0);
    assert_eq!(plan.sample(0.0).value, 1.0);
    assert_eq!(plan.sample(-1.0).value, 0.0);
    let limits = MotionLimits {
        max_rate_per_s: Some(0.5),
        ..MotionLimits::none()
    };
    let plan = MotionPlan::new(0.0, -1.0, &limits).unwrap();
    assert_eq!(plan.duration_s(), 2.0);
    let s = plan.sample(1.0);
    assert_eq!((s.value, s.rate_per_s), (-0.5, -0.5));
    assert!(MotionPlan::new(0.0, f64::NAN, &limits).is_err());
    assert!(MotionPlan::new(0.0, 1.0, &MotionLimits::trapezoidal(-1.0, 1.0)).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn any_move_respects_its_limits_and_ends_on_target(
        from in -10.0..10.0f64,
        to in -10.0..10.0f64,
        v in prop::option::of(0.1..20.0f64),
        a in prop::option::of(0.1..100.0f64),
        j in prop::option::of(1.0..2000.0f64),
    ) {
        let limits = MotionLimits { max_rate_per_s: v, max_accel_per_s2: a, max_jerk_per_s3: j };
        let plan = MotionPlan::new(from, to, &limits).unwrap();
        prop_assert!(plan.duration_s().is_finite());
        check_plan(&plan, from, to, &limits);
    }
}

fn finite_difference_check(r: &dyn Reference, t: f64) {
    let h = 1e-6;
    let (a, b, c) = (r.sample(t - h), r.sample(t), r.sample(t + h));
    let rate = (c.value - a.value) / (2.0 * h);
    let accel = (c.rate_per_s - a.rate_per_s) / (2.0 * h);
    assert!(
        (rate - b.rate_per_s).abs() < 1e-5 * b.rate_per_s.abs().max(1.0),
        "rate {rate} vs {}",
        b.rate_per_s
    );
    assert!(
        (accel - b.accel_per_s2).abs() < 1e-4 * b.accel_per_s2.abs().max(1.0),
        "accel {accel} vs {}",
        b.accel_per_s2
    );
}

#[test]
fn ramp_sine_chirp_derivatives_are_consistent() {
    let ramp = Ramp {
        from: 1.0,
        to: 3.0,
        duration_s: 4.0,
    };
    assert_eq!(ramp.sample(2.0).value, 2.0);
    assert_eq!(ramp.sample(2.0).rate_per_s, 0.5);
    assert_eq!(ramp.sample(5.0).value, 3.0);
    let sine = Sine {
        offset: 1.0,
        amplitude: 0.5,
        frequency_hz: 2.0,
        phase_rad: 0.3,
        duration_s: 10.0,
    };
    let chirp = Chirp {
        offset: -1.0,
        amplitude: 2.0,
        start_frequency_hz: 0.5,
        end_frequency_hz: 5.0,
        duration_s: 10.0,
    };
    for t in [0.1, 1.234, 4.5, 9.9] {
        finite_difference_check(&sine, t);
        finite_difference_check(&chirp, t);
    }
    assert!((chirp.frequency_hz(5.0) - 2.75).abs() < 1e-12);
    assert_eq!(sine.sample(11.0).value, 1.0);
    assert_eq!(chirp.sample(-1.0).value, -1.0);
}

fn torque_limits() -> ProfileLimits {
    ProfileLimits::torque(0.0, 25.0)
}

#[test]
fn profile_segments_chain_from_each_other() {
    let segments = [
        Segment::Hold { duration_s: 1.0 },
        Segment::Step {
            to: 5.0,
            duration_s: 1.0,
            limits: MotionLimits::none(),
        },
        Segment::Ramp {
            to: 10.0,
            duration_s: 2.0,
        },
        Segment::Sine {
            amplitude: 1.0,
            frequency_hz: 1.0,
            duration_s: 2.0,
        },
        Segment::Chirp {
            amplitude: 0.5,
            start_frequency_hz: 0.5,
            end_frequency_hz: 2.0,
            duration_s: 2.0,
        },
        Segment::Step {
            to: 2.0,
            duration_s: 5.0,
            limits: MotionLimits::trapezoidal(5.0, 20.0),
        },
    ];
    let p: Profile = Profile::new(1.0, &segments, &torque_limits()).unwrap();
    assert_eq!(p.len(), 6);
    assert_eq!(p.duration_s(), 13.0);
    assert_eq!(p.sample(-1.0).value, 1.0);
    assert_eq!(p.sample(0.5).value, 1.0);
    assert_eq!(p.sample(1.0).value, 5.0);
    assert_eq!(p.sample(1.5).value, 5.0);
    let s = p.sample(3.0);
    assert!((s.value - 7.5).abs() < 1e-12 && (s.rate_per_s - 2.5).abs() < 1e-12);
    let s = p.sample(4.25);
    assert!((s.value - 11.0).abs() < 1e-9, "sine peak {}", s.value);
    assert!((p.sample(6.0).value - 10.0).abs() < 1e-12);
    assert_eq!(p.segment_index_at(6.5), Some(4));
    // The limited step: 10 → 2 at ≤ 5 /s.
    let s = p.sample(8.0 + 1.0);
    assert!(s.rate_per_s >= -5.0 - 1e-9 && s.rate_per_s < 0.0);
    assert_eq!(p.sample(13.0).value, 2.0);
    assert_eq!(p.end_value(), 2.0);
    assert_eq!(p.sample(100.0).value, 2.0);
}

fn err(start: f64, segments: &[Segment], limits: &ProfileLimits) -> ProfileError {
    Profile::<8>::new(start, segments, limits).unwrap_err()
}

#[test]
fn profile_errors_say_which_segment_and_what_to_do() {
    let l = torque_limits();
    let e = err(0.0, &[], &l);
    assert_eq!(e, ProfileError::Empty);
    let e = err(
        0.0,
        &[
            Segment::Hold { duration_s: 1.0 },
            Segment::Ramp {
                to: 30.0,
                duration_s: 1.0,
            },
        ],
        &l,
    );
    assert_eq!(e.segment(), Some(2));
    let msg = e.to_string();
    assert!(
        msg.contains("segment 2")
            && msg.contains("outside the rig's limits")
            && msg.contains("[0, 25]"),
        "{msg}"
    );
    let e = err(
        0.0,
        &[Segment::Step {
            to: f64::NAN,
            duration_s: 1.0,
            limits: MotionLimits::none(),
        }],
        &l,
    );
    assert!(
        matches!(
            e,
            ProfileError::NotFinite {
                segment: 1,
                field: "to",
                ..
            }
        ),
        "{e:?}"
    );
    let e = err(0.0, &[Segment::Hold { duration_s: 0.0 }], &l);
    assert!(matches!(e, ProfileError::BadDuration { .. }));
    let e = err(
        0.0,
        &[Segment::Hold {
            duration_s: f64::INFINITY,
        }],
        &l,
    );
    assert!(matches!(e, ProfileError::BadDuration { .. }));
    // Sine peak beyond the range.
    let e = err(
        24.0,
        &[Segment::Sine {
            amplitude: 2.0,
            frequency_hz: 1.0,
            duration_s: 1.0,
        }],
        &l,
    );
    assert!(matches!(
        e,
        ProfileError::OutOfLimits {
            field: "amplitude",
            ..
        }
    ));
    // Rate and frequency limits.
    let mut lr = l;
    lr.max_rate_per_s = Some(1.0);
    lr.max_frequency_hz = Some(5.0);
    let e = err(
        0.0,
        &[Segment::Ramp {
            to: 10.0,
            duration_s: 2.0,
        }],
        &lr,
    );
    assert!(matches!(e, ProfileError::RateTooHigh { .. }), "{e:?}");
    let e = err(
        5.0,
        &[Segment::Sine {
            amplitude: 0.01,
            frequency_hz: 10.0,
            duration_s: 1.0,
        }],
        &lr,
    );
    assert!(matches!(e, ProfileError::FrequencyTooHigh { .. }), "{e:?}");
    // A move that does not fit its segment.
    let e = err(
        0.0,
        &[Segment::Step {
            to: 10.0,
            duration_s: 1.0,
            limits: MotionLimits::trapezoidal(1.0, 1.0),
        }],
        &l,
    );
    assert!(matches!(e, ProfileError::MoveTooLong { segment: 1, .. }));
    assert!(e.to_string().contains("lengthen the segment"));
    // Jumps refused when not allowed.
    let mut lj = l;
    lj.allow_jumps = false;
    let e = err(
        0.0,
        &[Segment::Step {
            to: 1.0,
            duration_s: 1.0,
            limits: MotionLimits::none(),
        }],
        &lj,
    );
    assert_eq!(e, ProfileError::JumpNotAllowed { segment: 1 });
    // Capacity.
    let many = [Segment::Hold { duration_s: 1.0 }; 9];
    assert!(matches!(
        err(0.0, &many, &l),
        ProfileError::TooManySegments { count: 9, max: 8 }
    ));
    // Start outside the limits.
    assert!(matches!(
        err(-1.0, &many[..1], &l),
        ProfileError::StartOutOfLimits { .. }
    ));
    // Total duration.
    let mut ld = l;
    ld.max_duration_s = Some(2.0);
    assert!(matches!(
        err(0.0, &many[..3], &ld),
        ProfileError::TooLong { .. }
    ));
}
