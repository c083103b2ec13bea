//! `characterize` on the simulated rig in lockstep, against what the rig
//! file says: three noise seeds at two friction levels, the tolerances of
//! issue 12 and every stated uncertainty covering the rig file's value
//! (within 3 standard deviations). The truth is computed here from the rig
//! parameters, not copied.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use loadrig_ident::Estimate;
use loadrig_lab::characterize::io::LockstepIo;
use loadrig_lab::characterize::{Characterization, Options, characterize, fragment};
use loadrig_proto::{DriveState, status};
use loadrig_session::gains::GainSets;
use loadrig_sim::{RigParams, SimConfig};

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

fn check(
    what: &str,
    e: Option<Estimate>,
    truth: f64,
    tolerance: Option<f64>,
    failures: &mut Vec<String>,
) {
    let Some(e) = e else {
        failures.push(format!("{what}: not identified"));
        return;
    };
    let rel = e.relative_error(truth);
    if tolerance.is_some_and(|t| rel > t) {
        failures.push(format!(
            "{what}: {:.5} ± {:.5}, rig file {truth:.5}: error {:.1} % > {:.0} %",
            e.value,
            e.std,
            100.0 * rel,
            100.0 * tolerance.unwrap_or(0.0)
        ));
    }
    if !e.covers(truth, 3.0) {
        failures.push(format!(
            "{what}: {:.5} ± {:.5} does not cover the rig file's {truth:.5} within 3 σ",
            e.value, e.std
        ));
    }
}

#[test]
fn identifies_the_simulated_rig_on_three_seeds_at_two_friction_levels() {
    let mut failures = Vec::new();
    for scale in [1.0, 2.0] {
        let sim = sim(scale);
        let rig = &sim.rig;
        // What the sequence measures, from the rig parameters: friction at
        // the reducer output with the clutch released is the drive's and
        // the shaft bearings' together (Coulomb, viscous); the breakaway
        // from rest is the drive side's (the backlash decouples the shaft).
        let motor = rig.effective_motor_friction();
        let shaft = &rig.friction.shaft;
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
            let mut f = Vec::new();
            check(
                "stiffness",
                c.stiffness_nm_per_rad,
                rig.stiffness_nm_per_rad(),
                Some(0.05),
                &mut f,
            );
            check(
                "backlash",
                c.backlash_rad,
                rig.reducer.backlash_rad,
                Some(0.10),
                &mut f,
            );
            let fr = c.motor_friction;
            check(
                "stiction",
                fr.and_then(|x| x.stiction_nm),
                motor.stiction_nm,
                Some(0.15),
                &mut f,
            );
            check(
                "Coulomb",
                fr.map(|x| x.coulomb_nm),
                motor.coulomb_nm + shaft.coulomb_nm,
                Some(0.15),
                &mut f,
            );
            check(
                "viscous",
                fr.map(|x| x.viscous_nm_s_per_rad),
                motor.viscous_nm_s_per_rad + shaft.viscous_nm_s_per_rad,
                None,
                &mut f,
            );
            check(
                "torsional mode",
                c.torsional_mode_hz,
                rig.torsional_modes().shaft_held_hz,
                Some(0.05),
                &mut f,
            );
            let tr = c.transducer;
            check(
                "offset",
                tr.map(|t| t.offset_nm),
                rig.torque_sensor.offset_nm,
                None,
                &mut f,
            );
            check(
                "noise",
                tr.map(|t| t.noise_std_nm),
                rig.torque_sensor.noise_std_nm,
                None,
                &mut f,
            );
            check(
                "motor-side inertia",
                c.motor_side_inertia_kg_m2,
                rig.motor_side_inertia_kg_m2(),
                None,
                &mut f,
            );
            // The shaft side is the total less J1, whose uncertainty grows
            // with the friction (the mode's peak); 25 % still tells the
            // catalogue's 1e-3 kg·m² rotor from the 2e-3 estimate, which is
            // what the gains are sensitive to.
            check(
                "total inertia",
                c.total_inertia_kg_m2,
                rig.motor_side_inertia_kg_m2() + rig.shaft_side_inertia_kg_m2(),
                Some(0.10),
                &mut f,
            );
            check(
                "shaft-side inertia",
                c.shaft_side_inertia_kg_m2,
                rig.shaft_side_inertia_kg_m2(),
                Some(0.25),
                &mut f,
            );
            for l in [&c.torque_loop, &c.position_loop] {
                let l = l.as_ref().expect("loop measured");
                let bw = l.bandwidth_hz.expect("bandwidth found");
                assert!(bw.value > 0.5 && bw.std > 0.0, "{tag}: {bw:?}");
            }
            failures.extend(f.into_iter().map(|m| format!("{tag}: {m}")));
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
