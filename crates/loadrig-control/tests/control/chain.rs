//! The composition: ARC → observer → lower loop, driven through the one
//! `Controller` trait exactly as the station and the simulator drive it.

use crate::common;

use common::{DrivenSpringPlant, SpringPlant};
use loadrig_control::{
    AntiWindup, ArcConfig, Chain, ChainConfig, ChainMode, Controller, DerivativeInput,
    DeviceServoConfig, DriveCommand, DriveKind, LowerConfig, Measurement, ObserverConfig,
    ObserverHold, PdConfig, PositionFeedback, Profile, ProfileLimits, Reference, Segment, Target,
    VsPidConfig,
};

const DT: f64 = 0.001;

fn arc() -> ArcConfig {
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
        bumpless_start: true,
        q_c_min_rad: None,
        q_c_max_rad: None,
    }
}

fn observer() -> ObserverConfig {
    ObserverConfig {
        bandwidth_rad_s: 200.0,
        sample_period_s: DT,
        hold: ObserverHold::FirstOrder,
    }
}

fn vs_pid() -> VsPidConfig {
    VsPidConfig {
        outer_kp_per_s: 60.0,
        outer_kd: 0.0,
        velocity_limit_rad_s: Some(20.0),
        inner_kp_nm_s_per_rad: 0.4,
        inner_ki_nm_per_rad: 20.0,
        inner_kd_nm_s2_per_rad: 0.0,
        inertia_ff_kg_m2: 0.002,
        derivative_cutoff_hz: 100.0,
        derivative_input: DerivativeInput::MeasuredVelocity,
        velocity_cutoff_hz: None,
        torque_limit_nm: 30.0,
        anti_windup: AntiWindup::Clamping,
        tracking_gain_per_s: 20.0,
        integral_limit_nm: None,
    }
}

fn config(upper: Option<ArcConfig>, lower: LowerConfig) -> ChainConfig {
    ChainConfig {
        upper,
        observer: observer(),
        lower,
        position_feedback: PositionFeedback::Shaft,
        max_dt_s: 0.05,
    }
}

/// The paper's load adding and shedding: 0, 2.5, ..., 10, ..., 0 N·m, 2 s each.
fn add_shed_profile() -> (Profile, Vec<f64>) {
    let levels = [0.0, 2.5, 5.0, 7.5, 10.0, 7.5, 5.0, 2.5, 0.0];
    let segments: Vec<Segment> = levels
        .iter()
        .map(|&to| Segment::Step {
            to,
            duration_s: 2.0,
            limits: Default::default(),
        })
        .collect();
    let profile = Profile::new(0.0, &segments, &ProfileLimits::torque(0.0, 25.0)).unwrap();
    (profile, levels.to_vec())
}

#[test]
fn arc_over_the_device_servo_adds_and_sheds_load() {
    let mut chain = Chain::new(&config(
        Some(arc()),
        LowerConfig::Device(DeviceServoConfig::default()),
    ))
    .unwrap();
    assert_eq!(chain.drive_kind(), DriveKind::Position);
    // The device's servo: the reducer output follows the commanded angle
    // through a 10 ms lag. Unknown stiffness 300 N·m/rad, shaft at 0.02 rad.
    let mut plant = SpringPlant::new(300.0, 0.02, 0.5, 0.01);
    plant.motor_angle_rad = 0.02 - 0.5 / 300.0; // start at zero torque
    let (profile, levels) = add_shed_profile();
    chain.reset(&plant.measurement(0.0));
    let steps = (profile.duration_s() / DT) as usize;
    let mut torques = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * DT;
        let m = plant.measurement(t);
        let target = Target::torque(profile.sample(t).value);
        let DriveCommand::Position { angle_rad, .. } = chain.step(&m, &target, DT) else {
            panic!("the device lower loop must command positions");
        };
        plant.step(angle_rad, DT);
        torques.push(m.torque_nm);
        let i = chain.internals();
        assert_eq!(i.mode, ChainMode::Torque);
        assert!(i.arc.is_some());
    }
    for (n, level) in levels.iter().enumerate() {
        // Mean over the last 0.5 s of each 2 s hold.
        let end = (n + 1) * 2000;
        let window = &torques[end - 500..end];
        let mean = window.iter().sum::<f64>() / window.len() as f64;
        assert!(
            (mean - level).abs() <= 0.01,
            "hold {n}: mean torque {mean} N·m vs {level} N·m"
        );
    }
}

#[test]
fn arc_over_vs_pid_tracks_a_constant_torque_on_a_driven_spring() {
    let mut chain = Chain::new(&config(Some(arc()), LowerConfig::VsPid(vs_pid()))).unwrap();
    assert_eq!(chain.drive_kind(), DriveKind::Torque);
    let mut plant = DrivenSpringPlant::new(300.0, 0.02, 0.5);
    chain.reset(&plant.measurement(0.0));
    let mut last = Vec::new();
    let n = 5000;
    for k in 0..n {
        let m = plant.measurement(k as f64 * DT);
        let DriveCommand::Torque { torque_nm } = chain.step(&m, &Target::torque(10.0), DT) else {
            panic!("VS-PID commands torque");
        };
        assert!(torque_nm.is_finite());
        plant.step(torque_nm, DT);
        if k >= n - 1000 {
            last.push(m.torque_nm);
        }
    }
    let mean = last.iter().sum::<f64>() / last.len() as f64;
    let worst = last.iter().fold(0.0f64, |w, t| w.max((t - 10.0).abs()));
    eprintln!("ARC over VS-PID: mean {mean} N·m, worst {worst} N·m");
    assert!((mean - 10.0).abs() < 0.01, "mean torque {mean}");
    assert!(worst < 0.02, "worst torque error {worst}");
    let i = chain.internals();
    assert!(
        i.lower.i_term_nm.abs() > 1.0,
        "the integrator holds the spring: {i:?}"
    );
}

#[test]
fn angle_targets_pass_through_the_device_servo_with_feed_forward() {
    let mut chain = Chain::new(&config(
        None,
        LowerConfig::Device(DeviceServoConfig::default()),
    ))
    .unwrap();
    let m = Measurement::default();
    chain.reset(&m);
    let target = Target::Angle {
        angle_rad: 1.0,
        velocity_rad_s: 0.5,
        accel_rad_s2: -0.2,
    };
    assert_eq!(
        chain.step(&m, &target, DT),
        DriveCommand::Position {
            angle_rad: 1.0,
            velocity_rad_s: 0.5,
            accel_rad_s2: -0.2,
            torque_ff_nm: 0.0,
        }
    );
    assert_eq!(chain.internals().mode, ChainMode::Angle);
}

fn pd_chain() -> Chain {
    Chain::new(&config(
        None,
        LowerConfig::Pd(PdConfig {
            kp_nm_per_rad: 2.0,
            kd_nm_s_per_rad: 0.1,
            derivative_cutoff_hz: 50.0,
            derivative_input: DerivativeInput::MeasuredVelocity,
            torque_limit_nm: 5.0,
        }),
    ))
    .unwrap()
}

#[test]
fn a_torque_target_without_an_arc_is_refused_safely() {
    let mut chain = pd_chain();
    let m = Measurement::default();
    chain.reset(&m);
    let cmd = chain.step(&m, &Target::torque(5.0), DT);
    assert_eq!(cmd, DriveCommand::Torque { torque_nm: 0.0 });
    assert!(chain.internals().status.target_mismatch);
}

#[test]
fn invalid_inputs_give_a_safe_command_and_do_not_poison_the_state() {
    let mut chain = pd_chain();
    let m = Measurement::default();
    chain.reset(&m);
    let good = chain.step(&m, &Target::angle(0.5), DT);
    assert_eq!(good, DriveCommand::Torque { torque_nm: 1.0 });
    let bad = Measurement {
        shaft_angle_rad: f64::NAN,
        ..m
    };
    assert_eq!(
        chain.step(&bad, &Target::angle(0.5), DT),
        DriveCommand::Torque { torque_nm: 0.0 }
    );
    assert!(chain.internals().status.invalid_input);
    assert_eq!(
        chain.step(&m, &Target::angle(f64::INFINITY), DT),
        DriveCommand::Torque { torque_nm: 0.0 }
    );
    assert_eq!(
        chain.step(&m, &Target::angle(0.5), 0.0),
        DriveCommand::Torque { torque_nm: 0.0 }
    );
    // The next valid step carries on as if nothing happened.
    assert_eq!(chain.step(&m, &Target::angle(0.5), DT), good);
    assert!(!chain.internals().status.invalid_input);
    // Device lower loop: hold the last commanded angle.
    let mut dev = Chain::new(&config(
        None,
        LowerConfig::Device(DeviceServoConfig::default()),
    ))
    .unwrap();
    dev.reset(&m);
    dev.step(&m, &Target::angle(0.7), DT);
    assert_eq!(
        dev.step(&bad, &Target::angle(0.9), DT),
        DriveCommand::Position {
            angle_rad: 0.7,
            velocity_rad_s: 0.0,
            accel_rad_s2: 0.0,
            torque_ff_nm: 0.0,
        }
    );
}

#[test]
fn long_steps_are_clamped_and_flagged() {
    let mut chain = pd_chain();
    let m = Measurement::default();
    chain.reset(&m);
    chain.step(&m, &Target::angle(0.1), 1.0);
    assert!(chain.internals().status.dt_clamped);
}

#[test]
fn switching_target_kind_resets_bumplessly() {
    let mut chain = Chain::new(&config(
        Some(arc()),
        LowerConfig::Device(DeviceServoConfig::default()),
    ))
    .unwrap();
    let m = Measurement {
        motor_angle_rad: 0.3,
        shaft_angle_rad: 0.3,
        torque_nm: 2.0,
        ..Measurement::default()
    };
    chain.reset(&m);
    chain.step(&m, &Target::angle(0.3), DT);
    assert!(chain.internals().status.was_reset);
    chain.step(&m, &Target::angle(0.3), DT);
    assert!(!chain.internals().status.was_reset);
    // To torque mode at the present torque: q_c starts at the present angle.
    let DriveCommand::Position { angle_rad, .. } = chain.step(&m, &Target::torque(2.0), DT) else {
        panic!()
    };
    let i = chain.internals();
    assert!(i.status.was_reset && i.mode == ChainMode::Torque);
    assert!((angle_rad - 0.3).abs() < 1e-9, "jumped to {angle_rad}");
}

#[test]
fn retuning_keeps_the_integrator() {
    let mut cfg = config(None, LowerConfig::VsPid(vs_pid()));
    let mut chain = Chain::new(&cfg).unwrap();
    let m = Measurement::default();
    chain.reset(&m);
    for _ in 0..100 {
        chain.step(&m, &Target::angle(0.01), DT);
    }
    let before = chain.internals().lower.i_term_nm;
    assert!(before > 0.0);
    if let LowerConfig::VsPid(c) = &mut cfg.lower {
        c.inner_kp_nm_s_per_rad = 0.5;
    }
    chain.retune(&cfg).unwrap();
    chain.step(&m, &Target::angle(0.01), DT);
    let i = chain.internals();
    assert!(!i.status.was_reset);
    assert!(i.lower.i_term_nm >= before);
    // A different lower loop kind starts fresh.
    cfg.lower = LowerConfig::Device(DeviceServoConfig::default());
    chain.retune(&cfg).unwrap();
    chain.step(&m, &Target::angle(0.01), DT);
    assert!(chain.internals().status.was_reset);
    assert_eq!(chain.drive_kind(), DriveKind::Position);
    // A bad configuration is refused and the old one stays.
    let mut bad = cfg;
    bad.max_dt_s = -1.0;
    assert!(chain.retune(&bad).is_err());
    assert_eq!(chain.config(), &cfg);
}

#[test]
fn torque_loading_sends_the_arcs_model_of_the_load_as_torque_feed_forward() {
    let run = |device: DeviceServoConfig| {
        let mut chain = Chain::new(&config(Some(arc()), LowerConfig::Device(device))).unwrap();
        let m = Measurement {
            motor_angle_rad: 0.3,
            shaft_angle_rad: 0.3,
            torque_nm: 2.0,
            ..Measurement::default()
        };
        chain.reset(&m);
        // Position loading: no load is expected.
        let DriveCommand::Position { torque_ff_nm, .. } = chain.step(&m, &Target::angle(0.3), DT)
        else {
            panic!("the device lower loop commands positions")
        };
        assert_eq!(torque_ff_nm, 0.0);
        // Torque loading towards 6 N·m on a shaft that does not follow.
        let mut sent = Vec::new();
        for _ in 0..50 {
            let DriveCommand::Position { torque_ff_nm, .. } =
                chain.step(&m, &Target::torque(6.0), DT)
            else {
                panic!("the device lower loop commands positions")
            };
            let i = chain.internals();
            let a = i.arc.expect("the ARC runs in torque mode");
            let model_nm = a.theta1_hat_nm_per_rad * (i.observer.angle_rad - a.angle_origin_rad)
                + a.theta2_hat_nm;
            sent.push((torque_ff_nm, model_nm));
        }
        sent
    };
    let sent = run(DeviceServoConfig::default());
    for &(ff, model) in &sent {
        assert!(
            (ff - model).abs() < 1e-9,
            "sent {ff} N·m, model {model} N·m"
        );
    }
    // It leaves the torque read at the reset (2 N·m) towards the target as
    // the observer follows q_c.
    assert!(
        sent[0].0 > 2.0 && sent[0].0 < 6.0,
        "first {} N·m",
        sent[0].0
    );
    assert!(sent[49].0 > sent[0].0, "after 50 ms {} N·m", sent[49].0);
    let off = run(DeviceServoConfig {
        torque_feed_forward: false,
        ..DeviceServoConfig::default()
    });
    assert!(off.iter().all(|&(ff, _)| ff == 0.0));
}
