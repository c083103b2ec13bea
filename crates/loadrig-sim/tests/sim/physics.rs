//! Behaviour of the rig physics, each test able to fail.

use loadrig_sim::physics::{MechanicalState, Physics, Sensors, Truth};
use loadrig_sim::{ParamError, RigParams};

const TAU: f64 = std::f64::consts::TAU;
/// One shaft encoder count on the HT04 bench (12 bit).
const SHAFT_COUNT_RAD: f64 = TAU / 4096.0;

fn ht04() -> RigParams {
    RigParams::ht04()
}

/// The bench with all friction and damping off, clutch released.
fn frictionless(mut p: RigParams) -> RigParams {
    p.friction.motor.stiction_nm = 0.0;
    p.friction.motor.coulomb_nm = 0.0;
    p.friction.motor.viscous_nm_s_per_rad = 0.0;
    p.friction.shaft.stiction_nm = 0.0;
    p.friction.shaft.coulomb_nm = 0.0;
    p.friction.shaft.viscous_nm_s_per_rad = 0.0;
    p.coupling.damping_nm_s_per_rad = 0.0;
    p
}

fn twist_state(twist_rad: f64) -> MechanicalState {
    MechanicalState {
        motor_angle_rad: twist_rad,
        motor_velocity_rad_s: 0.0,
        shaft_angle_rad: 0.0,
        shaft_velocity_rad_s: 0.0,
    }
}

// ---------------------------------------------------------------- params

#[test]
fn default_rig_parses_validates_and_round_trips() {
    let p = ht04();
    p.validate().expect("ht04 must validate");
    assert_eq!(p.simulation.step_s, 1.0e-4);
    assert_eq!(p.shaft.encoder_counts_per_rev, 4096);
    assert_eq!(p.reducer.ratio, 6.0);
    let text = p.to_toml_string();
    let back = RigParams::from_toml_str(&text).expect("serialized rig must parse");
    assert_eq!(back, p);
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/rig/ht04.toml");
    assert_eq!(RigParams::load(file).expect("file loads"), p);
}

#[test]
fn torsional_modes_sit_where_documented() {
    let p = ht04();
    let m = p.torsional_modes();
    assert!((170.0..195.0).contains(&m.free_hz), "free mode {m:?}");
    assert!((115.0..135.0).contains(&m.shaft_held_hz), "held mode {m:?}");
    let mut unmounted = p.clone();
    unmounted.clutch.mounted = false;
    let m2 = unmounted.torsional_modes();
    assert!((480.0..560.0).contains(&m2.free_hz), "unmounted {m2:?}");
}

#[test]
fn bad_parameters_are_rejected_with_the_field_named() {
    let base = RigParams::ht04_toml().to_string();
    let cases: &[(&str, &str, &str)] = &[
        ("step_s = 1.0e-4", "step_s = 1.0e-3", "simulation.step_s"),
        ("step_s = 1.0e-4", "step_s = -1.0", "simulation.step_s"),
        (
            "rotor_inertia_kg_m2 = 6.3e-5",
            "rotor_inertia_kg_m2 = 0.0",
            "motor.rotor_inertia_kg_m2",
        ),
        (
            "transducer_stiffness_nm_per_rad = 3000.0",
            "transducer_stiffness_nm_per_rad = -5.0",
            "coupling.transducer_stiffness_nm_per_rad",
        ),
        (
            "coulomb_nm = 0.2",
            "coulomb_nm = 0.5",
            "friction.motor.coulomb_nm",
        ),
        ("ratio = 6.0", "ratio = nan", "reducer.ratio"),
        ("adc_bits = 12", "adc_bits = 40", "torque_sensor.adc_bits"),
    ];
    for (from, to, field) in cases {
        assert!(base.contains(from), "test setup: `{from}` not in\n{base}");
        let text = base.replacen(from, to, 1);
        match RigParams::from_toml_str(&text) {
            Err(ParamError::Invalid { field: f, .. }) => assert_eq!(f, *field, "{to}"),
            other => panic!("{to}: expected Invalid({field}), got {other:?}"),
        }
    }
    // A stiffness too high for the step is caught (mode beyond omega*h = 0.5).
    let mut stiff = ht04();
    stiff.coupling.transducer_stiffness_nm_per_rad = 1.0e6;
    stiff.coupling.coupling_stiffness_nm_per_rad = 1.0e6;
    let err = stiff.validate().expect_err("too stiff for 10 kHz");
    assert!(err.to_string().contains("torsional mode"), "{err}");
    // Unknown fields, wrong types and garbage: errors, not panics.
    let typo = base.replacen("backlash_rad", "backlash_deg", 1);
    assert!(matches!(
        RigParams::from_toml_str(&typo),
        Err(ParamError::Parse { .. })
    ));
    assert!(matches!(
        RigParams::from_toml_str("simulation = 3"),
        Err(ParamError::Parse { .. })
    ));
    let missing = RigParams::load("/nonexistent/rig.toml").expect_err("no such file");
    assert!(matches!(missing, ParamError::Io { .. }));
    assert!(missing.to_string().contains("/nonexistent/rig.toml"));
}

#[test]
fn stiction_scale_scales_the_motor_dead_zone() {
    let p = ht04().with_stiction_scale(2.0);
    let f = p.effective_motor_friction();
    assert!((f.stiction_nm - 0.6).abs() < 1e-12);
    assert!((f.coulomb_nm - 0.4).abs() < 1e-12);
    // And it acts: 0.45 N·m moves the default rig but not the scaled one.
    for (params, moves) in [(ht04(), true), (p, false)] {
        let mut phys = Physics::new(&params, 1);
        phys.set_current_command(0.45 / phys.torque_constant_nm_per_a());
        phys.advance(0.2);
        assert_eq!(phys.truth().motor_angle_rad != 0.0, moves);
    }
}

// ------------------------------------------------------ (a) energy

/// Free, undamped oscillation from an initial twist: total energy stays
/// within a small band of its initial value and does not drift upwards.
fn energy_run(params: &RigParams, twist_rad: f64) -> (f64, f64, f64, f64) {
    let mut phys = Physics::new(params, 0);
    phys.set_mechanical_state(twist_state(twist_rad));
    let e0 = phys.mechanical_energy_j();
    assert!(e0 > 0.0);
    let steps_per_s = (1.0 / phys.step_s()).round() as usize;
    let mut max_dev: f64 = 0.0;
    let mut first_second = 0.0;
    let mut last_second = 0.0;
    let total = 10 * steps_per_s;
    for n in 0..total {
        phys.step();
        let e = phys.mechanical_energy_j();
        max_dev = max_dev.max((e - e0).abs() / e0);
        if n < steps_per_s {
            first_second += e;
        }
        if n >= total - steps_per_s {
            last_second += e;
        }
    }
    let first_mean = first_second / steps_per_s as f64 / e0;
    let last_mean = last_second / steps_per_s as f64 / e0;
    (
        max_dev,
        first_mean,
        last_mean,
        phys.mechanical_energy_j() / e0,
    )
}

#[test]
fn a_energy_is_conserved_without_backlash() {
    let mut p = frictionless(ht04());
    p.reducer.backlash_rad = 0.0;
    let (max_dev, first, last, _) = energy_run(&p, 2.0e-3);
    // Event-free steps are exact; only the steps where a body's velocity
    // changes sign go through Verlet substeps (seen here: 2e-5 over 10 s).
    assert!(max_dev < 1.0e-4, "max relative energy deviation {max_dev}");
    assert!(
        (last - first).abs() < 5.0e-5,
        "drift: first-second mean {first}, last-second mean {last}"
    );
}

#[test]
fn a_energy_is_conserved_through_the_backlash() {
    let p = frictionless(ht04());
    let b = p.reducer.backlash_rad;
    let (max_dev, first, last, _) = energy_run(&p, b / 2.0 + 2.0e-3);
    // The teeth meet and part twice per cycle (seen here: 4e-6 over 10 s).
    assert!(max_dev < 1.0e-4, "max relative energy deviation {max_dev}");
    assert!(
        last - first < 5.0e-5,
        "upward drift: first-second mean {first}, last-second mean {last}"
    );
}

#[test]
fn a_energy_error_shrinks_with_the_step() {
    // Ten times finer step, at least fifty times smaller energy error (the
    // event substeps are second order), through the backlash contacts too.
    let mut p = frictionless(ht04());
    let b = p.reducer.backlash_rad;
    let (coarse, ..) = energy_run(&p, b / 2.0 + 2.0e-3);
    p.simulation.step_s = 1.0e-5;
    let mut phys = Physics::new(&p, 0);
    phys.set_mechanical_state(twist_state(b / 2.0 + 2.0e-3));
    let e0 = phys.mechanical_energy_j();
    let mut fine: f64 = 0.0;
    for _ in 0..200_000 {
        phys.step();
        fine = fine.max((phys.mechanical_energy_j() - e0).abs() / e0);
    }
    assert!(
        fine < coarse / 50.0,
        "energy error {coarse:e} at 10 kHz, {fine:e} at 100 kHz"
    );
}

/// Frequency of the twist's oscillation from its upward zero crossings
/// (linearly interpolated) over `duration_s`.
fn measured_frequency_hz(phys: &mut Physics, offset_rad: f64, duration_s: f64) -> f64 {
    let twist = |p: &Physics| {
        let t = p.truth();
        t.motor_angle_rad - t.shaft_angle_rad - offset_rad
    };
    let mut previous = twist(phys);
    let mut crossings = Vec::new();
    let steps = (duration_s / phys.step_s()).round() as usize;
    for _ in 0..steps {
        let t0 = phys.time_s();
        phys.step();
        let now = twist(phys);
        if previous < 0.0 && now >= 0.0 {
            crossings.push(t0 + phys.step_s() * previous / (previous - now));
        }
        previous = now;
    }
    assert!(crossings.len() > 10, "no oscillation");
    (crossings.len() - 1) as f64 / (crossings[crossings.len() - 1] - crossings[0])
}

#[test]
fn a_torsional_modes_have_their_analytic_frequencies_at_10_khz() {
    // Undamped, frictionless, teeth kept in contact (a static preload well
    // beyond the oscillation): the 10 kHz simulation rings at the analytic
    // frequencies.
    let mut p = frictionless(ht04());
    p.reducer.backlash_rad = 0.0;
    let modes = p.torsional_modes();
    let k = p.stiffness_nm_per_rad();

    // Free-free: an initial twist, no external torque.
    let mut phys = Physics::new(&p, 0);
    phys.set_mechanical_state(twist_state(1.0e-3));
    let free = measured_frequency_hz(&mut phys, 0.0, 1.0);
    assert!(
        (free / modes.free_hz - 1.0).abs() < 1.0e-4,
        "free mode {free} Hz vs {} Hz",
        modes.free_hz
    );

    // Shaft held by the clutch, motor preloading it with 5 N·m: the motor
    // rings about the 5 N·m twist at the held-shaft frequency.
    let mut phys = with_clutch_held(&p, 25.0);
    phys.set_current_command(5.0 / phys.torque_constant_nm_per_a());
    phys.set_mechanical_state(twist_state(6.0 / k));
    phys.advance(0.01);
    let held = measured_frequency_hz(&mut phys, 5.0 / k, 1.0);
    assert!(phys.truth().shaft_stuck);
    assert!(
        (held / modes.shaft_held_hz - 1.0).abs() < 1.0e-4,
        "held mode {held} Hz vs {} Hz",
        modes.shaft_held_hz
    );
}

// ------------------------------------------- (b) static equilibrium

/// Ramp the current command linearly to `torque_nm` over `duration_s` (a
/// step would overshoot the spring to two or three times its final torque).
fn ramp_motor_torque(phys: &mut Physics, torque_nm: f64, duration_s: f64) {
    let kt = phys.torque_constant_nm_per_a();
    let n = (duration_s / 1.0e-3).round() as usize;
    for i in 1..=n {
        phys.set_current_command(torque_nm * i as f64 / n as f64 / kt);
        phys.advance(1.0e-3);
    }
}

/// Engage the clutch and wait until its torque has built up (7.5 lags).
fn with_clutch_held(params: &RigParams, clutch_nm: f64) -> Physics {
    let mut phys = Physics::new(params, 3);
    phys.set_clutch(true, clutch_nm);
    phys.advance(1.5);
    assert!(phys.truth().clutch_available_nm > 0.999 * clutch_nm);
    phys
}

#[test]
fn b_static_equilibrium_against_the_held_clutch_is_exact() {
    // Motor-side dry friction off so the equilibrium is unique; damping and
    // viscous friction on so it settles.
    let mut p = ht04();
    p.friction.motor.stiction_nm = 0.0;
    p.friction.motor.coulomb_nm = 0.0;
    let k = p.stiffness_nm_per_rad();
    let half_b = p.reducer.backlash_rad / 2.0;
    for tau in [4.0, -7.5] {
        let mut phys = with_clutch_held(&p, 10.0);
        let shaft0 = phys.truth().shaft_angle_rad;
        ramp_motor_torque(&mut phys, tau, 0.5);
        phys.advance(3.0);
        let t = phys.truth();
        let twist = t.motor_angle_rad - t.shaft_angle_rad;
        let expected = tau / k + half_b.copysign(tau);
        assert!(
            (twist - expected).abs() < 1.0e-12,
            "tau {tau}: twist {twist} vs {expected}"
        );
        assert!((t.transducer_torque_nm - tau).abs() < 1.0e-9, "{t:?}");
        assert_eq!(t.shaft_angle_rad, shaft0, "the held shaft must not move");
        assert!(t.shaft_stuck);
        assert!((t.clutch_torque_nm + tau).abs() < 1.0e-9, "{t:?}");
    }
}

#[test]
fn b_with_friction_the_equilibrium_lies_in_the_dead_zone_and_is_still() {
    let p = ht04();
    let k = p.stiffness_nm_per_rad();
    let half_b = p.reducer.backlash_rad / 2.0;
    let s1 = p.friction.motor.stiction_nm;
    let tau = 5.0;
    let mut phys = with_clutch_held(&p, 10.0);
    ramp_motor_torque(&mut phys, tau, 0.5);
    phys.advance(2.0);
    let t1 = phys.truth();
    assert_eq!(t1.shaft_angle_rad, 0.0, "the held shaft must not move");
    assert!(t1.motor_stuck && t1.shaft_stuck, "{t1:?}");
    let twist = t1.motor_angle_rad - t1.shaft_angle_rad - half_b;
    assert!(
        (twist * k - tau).abs() <= s1 + 1e-9,
        "spring torque {} outside tau ± stiction",
        twist * k
    );
    phys.advance(1.0);
    let t2 = phys.truth();
    assert_eq!(t1.motor_angle_rad, t2.motor_angle_rad);
    assert_eq!(t1.shaft_angle_rad, t2.shaft_angle_rad);
}

// ------------------------------------------- (c) step independence

/// A PD position loop at 1 kHz, written here: P on an encoder angle, D on the
/// motor encoder's finite-difference velocity, output a current command.
struct Pd {
    kp_nm_per_rad: f64,
    kd_nm_s_per_rad: f64,
    feedforward_nm: f64,
    previous_motor_rad: Option<f64>,
}

impl Pd {
    fn torque_nm(&mut self, error_rad: f64, motor_rad: f64, dt_s: f64) -> f64 {
        let v = match self.previous_motor_rad {
            Some(prev) => (motor_rad - prev) / dt_s,
            None => 0.0,
        };
        self.previous_motor_rad = Some(motor_rad);
        self.feedforward_nm + self.kp_nm_per_rad * error_rad - self.kd_nm_s_per_rad * v
    }
}

#[derive(Clone, Copy, Debug)]
enum Case {
    /// Clutch released: position the shaft to a target angle (degrees).
    Uncoupled(f64),
    /// Clutch removed from the shaft (the paper's position tests).
    Unmounted(f64),
    /// Clutch holding 10 N·m: position the motor (with 3 N·m feed-forward)
    /// to twist the held shaft to about 3 N·m.
    ClutchHolding,
}

/// What the loop feeds back.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Feedback {
    /// The encoders as read (quantized): the rig as it is.
    Sensors,
    /// The true angles: isolates the integrator from the encoders' counts.
    Ideal,
}

fn closed_loop(step_s: f64, case: Case, feedback: Feedback) -> (Truth, u64) {
    let mut p = ht04();
    p.simulation.step_s = step_s;
    if let Case::Unmounted(_) = case {
        p.clutch.mounted = false;
    }
    let mut phys = match case {
        Case::ClutchHolding => with_clutch_held(&p, 10.0),
        _ => Physics::new(&p, 11),
    };
    let kt = phys.torque_constant_nm_per_a();
    let dt = 1.0e-3;
    let (mut pd, target) = match case {
        Case::Uncoupled(deg) | Case::Unmounted(deg) => (
            Pd {
                kp_nm_per_rad: 20.0,
                kd_nm_s_per_rad: 0.4,
                feedforward_nm: 0.0,
                previous_motor_rad: None,
            },
            deg.to_radians(),
        ),
        Case::ClutchHolding => (
            Pd {
                kp_nm_per_rad: 200.0,
                kd_nm_s_per_rad: 0.5,
                feedforward_nm: 3.0,
                previous_motor_rad: None,
            },
            p.reducer.backlash_rad / 2.0 + 3.0 / p.stiffness_nm_per_rad(),
        ),
    };
    for _ in 0..3000 {
        let mut s: Sensors = phys.read_sensors();
        if feedback == Feedback::Ideal {
            let t = phys.truth();
            s.motor_angle_rad = t.motor_angle_rad;
            s.shaft_angle_rad = t.shaft_angle_rad;
        }
        let x = match case {
            Case::ClutchHolding => s.motor_angle_rad,
            _ => s.shaft_angle_rad,
        };
        let u = pd.torque_nm(target - x, s.motor_angle_rad, dt);
        phys.set_current_command(u / kt);
        phys.advance(dt);
    }
    (phys.truth(), phys.event_steps())
}

/// Run the loop at the default step and ten times finer; the settled shaft
/// angles must agree within one encoder count and, if `check_torque`, the
/// true transducer torques within 0.002 N·m.
fn assert_step_independent(case: Case, feedback: Feedback, check_torque: bool) {
    let (coarse, coarse_events) = closed_loop(1.0e-4, case, feedback);
    let (fine, fine_events) = closed_loop(1.0e-5, case, feedback);
    let dq = (coarse.shaft_angle_rad - fine.shaft_angle_rad).abs();
    let dm = (coarse.motor_angle_rad - fine.motor_angle_rad).abs();
    let dt = (coarse.transducer_torque_nm - fine.transducer_torque_nm).abs();
    eprintln!(
        "{case:?} {feedback:?}: 10 kHz {:.6} rad {:.5} N·m ({coarse_events} event steps) | 100 kHz {:.6} rad {:.5} N·m ({fine_events}) | diff shaft {dq:.2e} rad, motor {dm:.2e} rad, torque {dt:.2e} N·m",
        coarse.shaft_angle_rad,
        coarse.transducer_torque_nm,
        fine.shaft_angle_rad,
        fine.transducer_torque_nm,
    );
    assert!(
        coarse.motor_stuck && fine.motor_stuck && coarse.shaft_stuck && fine.shaft_stuck,
        "{case:?}: not settled: {coarse:?} {fine:?}"
    );
    assert!(
        dq <= SHAFT_COUNT_RAD,
        "{case:?}: shaft angle differs by {dq} rad"
    );
    if check_torque {
        assert!(
            dt <= 0.002,
            "{case:?}: transducer torque differs by {dt} N·m"
        );
    }
}

#[test]
fn c_closed_loop_is_independent_of_the_step_clutch_uncoupled() {
    for target_deg in [100.0, 300.0] {
        assert_step_independent(Case::Uncoupled(target_deg), Feedback::Sensors, true);
        assert_step_independent(Case::Uncoupled(target_deg), Feedback::Ideal, true);
    }
}

#[test]
fn c_closed_loop_is_independent_of_the_step_clutch_holding() {
    assert_step_independent(Case::ClutchHolding, Feedback::Sensors, true);
    assert_step_independent(Case::ClutchHolding, Feedback::Ideal, true);
}

#[test]
fn c_closed_loop_is_independent_of_the_step_clutch_not_mounted() {
    // With the clutch removed the shaft is light (1.5e-4 kg·m², 520 Hz mode)
    // and ends held only by its bearing stiction (±0.03 N·m). With ideal
    // feedback the settled state is the same at both steps to well within
    // the tolerances. With the quantized encoders in the loop the settled
    // angle agrees within a count, but the torque left in the spring inside
    // that ±0.03 N·m band scatters by ~0.01 N·m: a different count read at
    // one sample changes the last stop. The scatter does not shrink with the
    // step (it is as large between 2 µs and 5 µs steps), so it belongs to the
    // quantized loop, not to the integration; only the angle is checked.
    assert_step_independent(Case::Unmounted(200.0), Feedback::Ideal, true);
    assert_step_independent(Case::Unmounted(200.0), Feedback::Sensors, false);
}

// ------------------------------------------------- (d) stick-slip

#[test]
fn d_torque_below_stiction_does_not_move_the_motor_above_it_does() {
    let p = ht04();
    let s1 = p.friction.motor.stiction_nm;
    let mut below = Physics::new(&p, 0);
    below.set_current_command(0.95 * s1 / below.torque_constant_nm_per_a());
    for _ in 0..5000 {
        below.step();
        let t = below.truth();
        assert!(t.motor_stuck && t.motor_angle_rad == 0.0, "moved: {t:?}");
    }
    let mut above = Physics::new(&p, 0);
    above.set_current_command(1.05 * s1 / above.torque_constant_nm_per_a());
    above.advance(0.05);
    let t = above.truth();
    assert!(!t.motor_stuck && t.motor_angle_rad > 0.0, "{t:?}");
}

#[test]
fn d_a_sliding_body_sticks_once_without_chatter() {
    // Body 1 coasting in the backlash against less than Coulomb friction
    // stops, then stays stopped: one stick, no release.
    let mut p = ht04();
    p.motor.current_loop_time_constant_s = 0.0;
    let mut phys = Physics::new(&p, 0);
    phys.set_current_command(0.1 / phys.torque_constant_nm_per_a());
    phys.step(); // the current is there before the slide starts
    assert!(phys.truth().motor_stuck);
    phys.set_mechanical_state(MechanicalState {
        motor_velocity_rad_s: 0.2,
        ..MechanicalState::default()
    });
    let mut transitions = 0;
    let mut was_stuck = false;
    for _ in 0..10_000 {
        phys.step();
        let t = phys.truth();
        if t.motor_stuck != was_stuck {
            transitions += 1;
            was_stuck = t.motor_stuck;
        }
    }
    let t = phys.truth();
    assert!(t.motor_stuck && t.motor_velocity_rad_s == 0.0, "{t:?}");
    assert_eq!(transitions, 1, "stuck/unstuck transitions");
    // Decelerating at (0.2 - 0.1) / J1 (+ a little viscous) from 0.2 rad/s:
    // it stopped within the backlash, after about v^2 / 2a.
    let j1 = p.motor_side_inertia_kg_m2();
    let stop = 0.2 * 0.2 / (2.0 * 0.1 / j1);
    assert!(stop < p.reducer.backlash_rad / 2.0);
    assert!(
        (t.motor_angle_rad - stop).abs() < 0.02 * stop,
        "{} vs {stop}",
        t.motor_angle_rad
    );
}

// -------------------------------------------------------- (e) clutch

#[test]
fn e_clutch_holds_below_its_torque() {
    let p = ht04();
    let mut phys = with_clutch_held(&p, 5.0);
    ramp_motor_torque(&mut phys, 4.5, 0.5);
    phys.advance(1.0);
    let t = phys.truth();
    assert!(t.shaft_stuck && t.shaft_angle_rad == 0.0, "{t:?}");
    // The motor side sticks somewhere within its stiction of 4.5 N·m.
    assert!((t.transducer_torque_nm - 4.5).abs() <= p.friction.motor.stiction_nm + 1e-9);
    assert!((t.clutch_torque_nm + t.transducer_torque_nm).abs() < 1e-12);
}

#[test]
fn e_a_torque_step_overshoots_and_slips_the_clutch() {
    // A 4 N·m step against a 5 N·m clutch: backlash impact and the lightly
    // damped spring overshoot well beyond 5 N·m, so the shaft slips a bit.
    let p = ht04();
    let mut phys = with_clutch_held(&p, 5.0);
    phys.set_current_command(4.0 / phys.torque_constant_nm_per_a());
    let mut peak: f64 = 0.0;
    for _ in 0..5000 {
        phys.step();
        peak = peak.max(phys.truth().transducer_torque_nm);
    }
    let t = phys.truth();
    assert!(peak > 5.0, "peak {peak}");
    assert!(t.shaft_angle_rad > 0.0 && t.shaft_stuck, "{t:?}");
}

#[test]
fn e_clutch_slips_above_its_torque_at_the_set_torque() {
    let p = ht04();
    let mut phys = with_clutch_held(&p, 5.0);
    phys.set_current_command(8.0 / phys.torque_constant_nm_per_a());
    phys.advance(0.05);
    let t = phys.truth();
    assert!(!t.shaft_stuck && t.shaft_velocity_rad_s > 0.0, "{t:?}");
    assert!((t.clutch_torque_nm + 5.0).abs() < 1e-3 * 5.0, "{t:?}");

    // Slipping at constant speed (a PI speed loop on the motor, written
    // here), the transducer carries the clutch torque plus bearing friction.
    let mut phys = with_clutch_held(&p, 5.0);
    let kt = phys.torque_constant_nm_per_a();
    let speed = 2.0;
    let mut integral = 0.0;
    let mut sum = 0.0;
    let mut count = 0;
    for n in 0..30_000 {
        let t = phys.truth();
        let e = speed - t.motor_velocity_rad_s;
        integral += e * phys.step_s();
        phys.set_current_command((2.0 * e + 60.0 * integral) / kt);
        phys.step();
        if n >= 20_000 {
            sum += phys.truth().transducer_torque_nm;
            count += 1;
        }
    }
    let t = phys.truth();
    assert!((t.shaft_velocity_rad_s - speed).abs() < 0.05, "{t:?}");
    let mean = sum / count as f64;
    let expected =
        5.0 + p.friction.shaft.coulomb_nm + p.friction.shaft.viscous_nm_s_per_rad * speed;
    assert!(
        (mean - expected).abs() < 0.005,
        "transmitted {mean} vs {expected}"
    );
}

#[test]
fn back_emf_limits_the_speed_at_full_current() {
    let p = ht04();
    let mut phys = Physics::new(&p, 0);
    phys.set_current_command(p.motor.current_limit_a);
    phys.advance(3.0);
    let t = phys.truth();
    let no_load = p.no_load_speed_rad_s();
    assert!((85.0..100.0).contains(&no_load), "{no_load}");
    // Friction and viscous losses keep it a little below no-load speed,
    // and the current has fallen far below the limit.
    assert!(
        t.motor_velocity_rad_s < no_load && t.motor_velocity_rad_s > 0.8 * no_load,
        "{t:?} vs {no_load}"
    );
    assert!(t.current_a < 0.5 * p.motor.current_limit_a, "{t:?}");
}

#[test]
fn e_clutch_torque_follows_the_excitation_lag() {
    let p = ht04();
    let lag = p.clutch.excitation_time_constant_s;
    let mut phys = Physics::new(&p, 0);
    phys.set_clutch(true, 10.0);
    phys.advance(lag);
    let a = phys.truth().clutch_available_nm;
    let expected = 10.0 * (1.0 - (-1.0f64).exp());
    assert!((a - expected).abs() < 1e-9, "{a} vs {expected}");
    // Slipping with the lag still building: the clutch torque is the
    // available torque, not the set torque.
    phys.set_current_command(15.0 / phys.torque_constant_nm_per_a());
    phys.advance(0.01);
    let t = phys.truth();
    assert!(!t.shaft_stuck);
    assert!((t.clutch_torque_nm + t.clutch_available_nm).abs() < 1e-12);
    assert!(t.clutch_available_nm < 10.0 * 0.7);
    // Set torque is clamped to the clutch's range.
    phys.set_clutch(true, 1.0e3);
    phys.advance(2.0);
    assert!(phys.truth().clutch_available_nm <= p.clutch.max_torque_nm);
}

#[test]
fn e_uncoupled_clutch_applies_no_torque() {
    let p = ht04();
    let mut phys = with_clutch_held(&p, 20.0);
    phys.set_clutch(false, 20.0);
    phys.set_current_command(2.0 / phys.torque_constant_nm_per_a());
    for _ in 0..2000 {
        phys.step();
        let t = phys.truth();
        assert_eq!(t.clutch_torque_nm, 0.0);
        assert_eq!(t.clutch_available_nm, 0.0);
    }
    assert!(!phys.truth().shaft_stuck, "2 N·m turns the released shaft");
    // Not mounted: engaging does nothing.
    let mut unmounted = p.clone();
    unmounted.clutch.mounted = false;
    let mut phys = Physics::new(&unmounted, 0);
    phys.set_clutch(true, 20.0);
    phys.set_current_command(2.0 / phys.torque_constant_nm_per_a());
    phys.advance(0.5);
    let t = phys.truth();
    assert_eq!(t.clutch_torque_nm, 0.0);
    assert!(t.shaft_velocity_rad_s > 0.0);
}

// --------------------------------------------------- (f) determinism

fn sensor_run(seed: u64) -> Vec<Sensors> {
    let mut phys = Physics::new(&ht04(), seed);
    phys.set_clutch(true, 3.0);
    let kt = phys.torque_constant_nm_per_a();
    (0..2000)
        .map(|n| {
            phys.set_current_command(6.0 * ((n as f64) * 0.01).sin() / kt);
            phys.advance(1.0e-3);
            phys.read_sensors()
        })
        .collect()
}

#[test]
fn f_same_seed_gives_an_identical_run_other_seeds_differ() {
    let a = sensor_run(42);
    let b = sensor_run(42);
    assert_eq!(a, b);
    let c = sensor_run(43);
    assert_ne!(a, c);
    // Only the noise differs between seeds: the encoders agree.
    for (x, y) in a.iter().zip(&c) {
        assert_eq!(x.shaft_angle_rad, y.shaft_angle_rad);
        assert_eq!(x.motor_angle_rad, y.motor_angle_rad);
    }
}

// ------------------------------------------------ (g) quantization

fn assert_multiple(value: f64, resolution: f64, what: &str) {
    let n = value / resolution;
    assert!(
        (n - n.round()).abs() < 1e-6,
        "{what}: {value} is {n} counts of {resolution}"
    );
}

#[test]
fn g_sensor_values_are_multiples_of_their_resolution() {
    let mut phys = Physics::new(&ht04(), 5);
    let r = phys.sensor_resolutions();
    assert!((r.shaft_angle_rad - SHAFT_COUNT_RAD).abs() < 1e-15);
    assert!((r.shaft_angle_rad.to_degrees() - 0.088).abs() < 1e-3);
    assert!((r.torque_nm - 40.0 / 4096.0).abs() < 1e-15);
    assert!((r.motor_angle_rad - TAU / 16384.0 / 6.0).abs() < 1e-15);
    let kt = phys.torque_constant_nm_per_a();
    let mut distinct_torques = std::collections::BTreeSet::new();
    for n in 0..3000 {
        phys.set_current_command(3.0 * ((n as f64) * 0.013).sin() / kt);
        phys.advance(1.0e-3);
        let s = phys.read_sensors();
        assert_multiple(s.shaft_angle_rad, r.shaft_angle_rad, "shaft");
        assert_multiple(s.motor_angle_rad, r.motor_angle_rad, "motor");
        assert_multiple(s.torque_nm, r.torque_nm, "torque");
        assert_multiple(s.current_a, r.current_a, "current");
        // The encoder floors: reading <= truth < reading + one count.
        let t = phys.truth();
        assert!(s.shaft_angle_rad <= t.shaft_angle_rad + 1e-12);
        assert!(t.shaft_angle_rad < s.shaft_angle_rad + r.shaft_angle_rad + 1e-12);
        distinct_torques.insert((s.torque_nm / r.torque_nm).round() as i64);
    }
    assert!(distinct_torques.len() > 20, "the torque reading moved");
}

#[test]
fn g_torque_reading_saturates_at_the_adc_rails_and_carries_offset_and_lag() {
    let p = ht04();
    let mut phys = with_clutch_held(&p, 25.0);
    // Beyond the transducer's 20 N·m: the ADC saturates at its top code.
    phys.set_current_command(p.motor.current_limit_a);
    phys.advance(0.5);
    let t = phys.truth();
    assert!(t.transducer_torque_nm > 17.5, "{t:?}");
    let mut p2 = p.clone();
    p2.torque_sensor.range_nm = 10.0;
    let mut small = with_clutch_held(&p2, 25.0);
    small.set_current_command(p.motor.current_limit_a);
    small.advance(0.5);
    let s = small.read_sensors();
    assert!(
        (s.torque_nm - (10.0 - 20.0 / 4096.0)).abs() < 1e-12,
        "{s:?}"
    );

    // Offset: at rest, the mean reading is the offset (not tared).
    let mut rest = Physics::new(&p, 9);
    let n = 4000;
    let mean = (0..n).map(|_| rest.read_sensors().torque_nm).sum::<f64>() / n as f64;
    assert!(
        (mean - p.torque_sensor.offset_nm).abs() < 0.002,
        "mean {mean}"
    );

    // Lag: the noiseless reading is the true torque through a first-order
    // lag of the transducer's time constant, to within half an ADC code. The
    // reference filter here interpolates the true torque linearly within
    // each step (exact for a smooth torque to O(h²)), so the torque is made
    // smooth: backlash taken up first, motor friction off, a raised-cosine
    // torque ramp.
    let mut quiet = p.clone();
    quiet.torque_sensor.noise_std_nm = 0.0;
    quiet.torque_sensor.offset_nm = 0.0;
    quiet.friction.motor.stiction_nm = 0.0;
    quiet.friction.motor.coulomb_nm = 0.0;
    let mut phys = with_clutch_held(&quiet, 20.0);
    let k = quiet.stiffness_nm_per_rad();
    let kt = phys.torque_constant_nm_per_a();
    phys.set_mechanical_state(twist_state(quiet.reducer.backlash_rad / 2.0 + 2.0 / k));
    phys.set_current_command(2.0 / kt);
    phys.advance(0.3);
    let h = phys.step_s();
    let tau = quiet.torque_sensor.time_constant_s;
    let e = (-h / tau).exp();
    let lsb = phys.sensor_resolutions().torque_nm;
    let mut reference = phys.read_sensors().torque_nm;
    let mut previous = phys.truth().transducer_torque_nm;
    assert!((reference - previous).abs() <= lsb / 2.0);
    reference = previous;
    let mut max_lag_seen: f64 = 0.0;
    let ramp_s = 0.05;
    for n in 0..2000 {
        let t = n as f64 * h;
        let torque = if t < ramp_s {
            2.0 + 10.0 * (1.0 - (std::f64::consts::PI * t / ramp_s).cos()) / 2.0
        } else {
            12.0
        };
        phys.set_current_command(torque / kt);
        phys.step();
        let now = phys.truth().transducer_torque_nm;
        // First-order hold: exact response of the lag to a linear ramp.
        reference = e * reference + now - e * previous - (now - previous) * (tau / h) * (1.0 - e);
        previous = now;
        let reading = phys.read_sensors().torque_nm;
        assert!(
            (reading - reference).abs() <= lsb / 2.0 + 1e-4,
            "step {n}: reading {reading} vs lagged truth {reference}"
        );
        max_lag_seen = max_lag_seen.max((now - reference).abs());
    }
    assert!(
        max_lag_seen > 0.1,
        "the lag is visible during the ramp: {max_lag_seen}"
    );
}

// ----------------------------------------------------- robustness

#[test]
fn non_finite_commands_do_not_poison_the_state() {
    let mut phys = Physics::new(&ht04(), 0);
    phys.set_current_command(f64::NAN);
    phys.set_clutch(true, f64::NAN);
    phys.advance(0.1);
    phys.set_current_command(f64::INFINITY);
    phys.advance(0.1);
    let t = phys.truth();
    assert!(t.motor_angle_rad.is_finite() && t.transducer_torque_nm.is_finite());
    assert_eq!(phys.current_command_a(), ht04().motor.current_limit_a);
    phys.advance(f64::NAN);
    phys.advance(-1.0);
    assert!((phys.time_s() - 0.2).abs() < 1e-12);
}

#[test]
fn advance_takes_whole_steps_and_time_counts_them() {
    let mut phys = Physics::new(&ht04(), 0);
    phys.advance(1.0e-3);
    assert_eq!(phys.steps(), 10);
    phys.advance(0.25e-4); // rounds to 0 steps
    assert_eq!(phys.steps(), 10);
    assert!((phys.time_s() - 1.0e-3).abs() < 1e-15);
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn parsing_arbitrary_text_never_panics(text in ".{0,200}") {
            let _ = RigParams::from_toml_str(&text);
        }

        #[test]
        fn any_command_sequence_keeps_the_state_finite_and_bounded(
            commands in proptest::collection::vec((-60.0f64..60.0, any::<bool>(), 0.0f64..30.0), 1..20)
        ) {
            let p = ht04();
            let mut phys = Physics::new(&p, 1);
            for (i, engaged, clutch) in commands {
                phys.set_current_command(i);
                phys.set_clutch(engaged, clutch);
                phys.advance(0.01);
                let t = phys.truth();
                prop_assert!(t.motor_angle_rad.is_finite() && t.shaft_velocity_rad_s.is_finite());
                prop_assert!(t.current_a.abs() <= p.motor.current_limit_a + 1e-9);
                prop_assert!(t.clutch_available_nm <= p.clutch.max_torque_nm + 1e-9);
                let s = phys.read_sensors();
                prop_assert!(s.torque_nm.abs() <= p.torque_sensor.range_nm);
            }
        }
    }
}

#[test]
fn decayed_lags_end_at_exact_zero_not_in_subnormals() {
    // A current decaying to a zero command would otherwise sit in subnormal
    // numbers for ever (round-to-nearest), making every step ~30x slower.
    let mut phys = Physics::new(&ht04(), 0);
    phys.set_current_command(0.2 / phys.torque_constant_nm_per_a());
    phys.advance(0.01);
    assert!(phys.truth().current_a > 0.0);
    phys.set_current_command(0.0);
    phys.advance(1.0);
    let t = phys.truth();
    assert_eq!(t.current_a, 0.0, "{t:?}");
    assert!(t.motor_stuck && t.shaft_stuck);
}
