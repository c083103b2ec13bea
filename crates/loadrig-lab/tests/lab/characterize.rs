//! `characterize` on the simulated rig in lockstep, against what the rig
//! file says: three noise seeds at two friction levels, the tolerances of
//! issue 12 and every stated uncertainty covering the rig file's value
//! (within 3 standard deviations). The truth is computed here from the rig
//! parameters, not copied.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use loadrig_lab::characterize::io::LockstepIo;
use loadrig_lab::characterize::{Characterization, Options, characterize, fragment};
use loadrig_proto::{DriveState, status};
use loadrig_session::gains::GainSets;
use loadrig_sim::{RigParams, SimConfig};

use crate::common;
use common::{against_rig, check};

fn options(rig: &RigParams) -> Options {
    Options::for_rig(rig, GainSets::shipped().expect("shipped gains load"))
}

fn sim(stiction_scale: f64) -> SimConfig {
    let mut sim = SimConfig::ht04();
    sim.rig = sim.rig.clone().with_stiction_scale(stiction_scale);
    sim
}

fn run(sim: &SimConfig, seed: u64) -> Characterization {
    let mut io = LockstepIo::new(sim, seed).expect("rig builds");
    characterize(&mut io, &options(&sim.rig), &mut |_| {})
}

#[test]
fn identifies_the_simulated_rig_on_three_seeds_at_two_friction_levels() {
    let mut failures = Vec::new();
    for scale in [1.0, 2.0] {
        let sim = sim(scale);
        for seed in [1, 2, 3] {
            let c = run(&sim, seed);
            let tag = format!("friction ×{scale}, seed {seed}");
            assert!(c.stopped.is_none(), "{tag}: stopped: {:?}", c.stopped);
            assert!(c.fit_failures.is_empty(), "{tag}: {:?}", c.fit_failures);
            assert!(
                c.rig_time_s < 180.0,
                "{tag}: {} s of rig time",
                c.rig_time_s
            );
            failures.extend(
                against_rig(&c, &sim)
                    .into_iter()
                    .map(|m| format!("{tag}: {m}")),
            );
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn an_abort_disables_the_drive_releases_the_clutch_and_keeps_the_results() {
    let sim = sim(1.0);
    let frames = Arc::new(AtomicUsize::new(0));
    let counter = frames.clone();
    // Abort in the middle of the stiffness ramp (clutch holding, drive
    // enabled at torque): after about 52 s of rig time.
    let mut io = LockstepIo::new(&sim, 1)
        .expect("rig builds")
        .with_abort(move || counter.fetch_add(1, Ordering::SeqCst) > 52_000);
    let c = characterize(&mut io, &options(&sim.rig), &mut |_| {});
    let why = c.stopped.as_deref().expect("stopped");
    assert!(why.contains("aborted"), "{why}");
    assert!(c.completed.contains(&"friction") && c.completed.contains(&"position loop"));
    assert!(!c.completed.contains(&"stiffness"), "{:?}", c.completed);
    assert!(c.motor_friction.is_some() && c.transducer.is_some());
    assert!(c.stiffness_nm_per_rad.is_none());
    // The device has the drive off and the clutch released.
    assert_eq!(io.rig().device().state(), DriveState::Disabled);
    let last = c.frames.last().expect("frames").telemetry;
    assert_eq!(
        last.status & status::CLUTCH_ENGAGED,
        0,
        "{:#06x}",
        last.status
    );
    assert!(frames.load(Ordering::SeqCst) > 52_000);
}

#[test]
fn maxima_beyond_the_devices_limits_are_refused_before_anything_moves() {
    let sim = sim(1.0);
    let mut o = options(&sim.rig);
    o.max_torque_nm = 19.0; // the device limits torque to 18 N·m
    let mut io = LockstepIo::new(&sim, 1).expect("rig builds");
    let c = characterize(&mut io, &o, &mut |_| {});
    let why = c.stopped.expect("refused");
    assert!(why.contains("torque limit"), "{why}");
    assert!(c.completed.is_empty());
    assert!(
        c.frames
            .iter()
            .all(|f| f.telemetry.state != DriveState::Enabled)
    );
}

#[test]
fn the_fragment_loads_as_a_rig_with_the_identified_values() {
    let sim = sim(1.0);
    let c = run(&sim, 2);
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("identified.toml");
    std::fs::write(&path, fragment::rig_fragment(&c, &sim.rig, "ht04")).expect("write");
    let got = SimConfig::load(&path).expect("fragment loads");
    let k = c.stiffness_nm_per_rad.expect("k").value;
    assert!(
        (got.rig.stiffness_nm_per_rad() - k).abs() < 0.1,
        "{}",
        got.rig.stiffness_nm_per_rad()
    );
    let b = c.backlash_rad.expect("b").value;
    assert!((got.rig.reducer.backlash_rad - b).abs() < 1e-6);
    let j = c.motor_side_inertia_kg_m2.expect("J1").value;
    assert!((got.rig.motor_side_inertia_kg_m2() - j).abs() / j < 1e-3);
    // The shaft side's inertia goes to the clutch rotor (the base's shaft
    // kept); the rest of the clutch is not identified and comes from the base.
    let j2 = c.shaft_side_inertia_kg_m2.expect("J2").value;
    assert!((got.rig.shaft_side_inertia_kg_m2() - j2).abs() / j2 < 1e-3);
    assert_eq!(got.rig.shaft.inertia_kg_m2, sim.rig.shaft.inertia_kg_m2);
    let mut clutch = got.rig.clutch.clone();
    clutch.rotor_inertia_kg_m2 = sim.rig.clutch.rotor_inertia_kg_m2;
    assert_eq!(clutch, sim.rig.clutch);
    assert_eq!(got.device, sim.device);
}

#[test]
fn the_shaft_sides_inertia_is_told_apart_across_the_clutch_catalogue_range() {
    // The clutch rotor is an estimate (2e-3 kg·m²; catalogues 1e-3 to
    // 1.3e-2), and the shipped VS-PID chatters at 1e-3: the sequence must
    // tell such rigs apart, and run to the end on the heaviest (whose
    // position-loop excitation is scaled down by the identified inertia).
    let mut found = Vec::new();
    for rotor_kg_m2 in [1.0e-3, 5.0e-3, 1.3e-2] {
        let mut sim = sim(1.0);
        sim.rig.clutch.rotor_inertia_kg_m2 = rotor_kg_m2;
        let c = run(&sim, 1);
        assert!(c.stopped.is_none(), "{rotor_kg_m2}: {:?}", c.stopped);
        let mut f = Vec::new();
        check(
            "shaft-side inertia",
            c.shaft_side_inertia_kg_m2,
            sim.rig.shaft_side_inertia_kg_m2(),
            Some(0.05),
            &mut f,
        );
        assert!(f.is_empty(), "rotor {rotor_kg_m2} kg·m²: {f:?}");
        let l = c.position_loop.as_ref().expect("position loop measured");
        assert!(
            l.bandwidth_hz.is_some(),
            "rotor {rotor_kg_m2}: {:?}",
            l.bandwidth_hz
        );
        found.push(c.shaft_side_inertia_kg_m2.expect("J2").value);
    }
    assert!(
        found[1] > 3.0 * found[0] && found[2] > 2.0 * found[1],
        "{found:?}"
    );
}
