//! What the characterization tests share: its results against what the
//! rig file says. Each test binary uses part of it.
#![allow(dead_code)]

use loadrig_ident::Estimate;
use loadrig_lab::characterize::Characterization;
use loadrig_sim::SimConfig;

pub fn check(
    what: &str,
    e: Option<Estimate>,
    truth: f64,
    tolerance: Option<f64>,
    failures: &mut Vec<String>,
) {
    check_split(what, e, truth, tolerance, failures, None);
}

/// [`check`], with the misses of the 3 σ coverage kept apart in
/// `uncovered` when given (else among the failures).
pub fn check_split(
    what: &str,
    e: Option<Estimate>,
    truth: f64,
    tolerance: Option<f64>,
    failures: &mut Vec<String>,
    uncovered: Option<&mut Vec<String>>,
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
        uncovered.unwrap_or(failures).push(format!(
            "{what}: {:.5} ± {:.5} does not cover the rig file's {truth:.5} within 3 σ",
            e.value, e.std
        ));
    }
}

/// Every identified figure against the rig file's, with the tolerances of
/// issue 12, each stated uncertainty covering the rig's value within 3 σ:
/// what is wrong, or nothing.
pub fn against_rig(c: &Characterization, sim: &SimConfig) -> Vec<String> {
    let (mut f, uncovered) = against_rig_split(c, sim);
    f.extend(uncovered);
    f
}

/// [`against_rig`] with its two kinds of miss apart: (figures beyond their
/// tolerance or not identified, uncertainties that do not cover the rig's
/// value within 3 σ).
pub fn against_rig_split(c: &Characterization, sim: &SimConfig) -> (Vec<String>, Vec<String>) {
    let mut uncovered = Vec::new();
    let rig = &sim.rig;
    // What the sequence measures, from the rig parameters: friction at
    // the reducer output with the clutch released is the drive's and
    // the shaft bearings' together (Coulomb, viscous); the breakaway
    // from rest is the drive side's (the backlash decouples the shaft).
    let motor = rig.effective_motor_friction();
    let shaft = &rig.friction.shaft;
    let mut f = Vec::new();
    check_split(
        "stiffness",
        c.stiffness_nm_per_rad,
        rig.stiffness_nm_per_rad(),
        Some(0.05),
        &mut f,
        Some(&mut uncovered),
    );
    check_split(
        "backlash",
        c.backlash_rad,
        rig.reducer.backlash_rad,
        Some(0.10),
        &mut f,
        Some(&mut uncovered),
    );
    let fr = c.motor_friction;
    check_split(
        "stiction",
        fr.and_then(|x| x.stiction_nm),
        motor.stiction_nm,
        Some(0.15),
        &mut f,
        Some(&mut uncovered),
    );
    check_split(
        "Coulomb",
        fr.map(|x| x.coulomb_nm),
        motor.coulomb_nm + shaft.coulomb_nm,
        Some(0.15),
        &mut f,
        Some(&mut uncovered),
    );
    check_split(
        "viscous",
        fr.map(|x| x.viscous_nm_s_per_rad),
        motor.viscous_nm_s_per_rad + shaft.viscous_nm_s_per_rad,
        None,
        &mut f,
        Some(&mut uncovered),
    );
    check_split(
        "torsional mode",
        c.torsional_mode_hz,
        rig.torsional_modes().shaft_held_hz,
        Some(0.05),
        &mut f,
        Some(&mut uncovered),
    );
    let tr = c.transducer;
    check_split(
        "offset",
        tr.map(|t| t.offset_nm),
        rig.torque_sensor.offset_nm,
        None,
        &mut f,
        Some(&mut uncovered),
    );
    check_split(
        "noise",
        tr.map(|t| t.noise_std_nm),
        rig.torque_sensor.noise_std_nm,
        None,
        &mut f,
        Some(&mut uncovered),
    );
    check_split(
        "motor-side inertia",
        c.motor_side_inertia_kg_m2,
        rig.motor_side_inertia_kg_m2(),
        None,
        &mut f,
        Some(&mut uncovered),
    );
    // The shaft side is the total less J1, whose uncertainty grows
    // with the friction (the mode's peak); 25 % still tells the
    // catalogue's 1e-3 kg·m² rotor from the 2e-3 estimate, which is
    // what the gains are sensitive to.
    check_split(
        "total inertia",
        c.total_inertia_kg_m2,
        rig.motor_side_inertia_kg_m2() + rig.shaft_side_inertia_kg_m2(),
        Some(0.10),
        &mut f,
        Some(&mut uncovered),
    );
    check_split(
        "shaft-side inertia",
        c.shaft_side_inertia_kg_m2,
        rig.shaft_side_inertia_kg_m2(),
        Some(0.25),
        &mut f,
        Some(&mut uncovered),
    );
    for (what, l) in [
        ("torque loop", &c.torque_loop),
        ("position loop", &c.position_loop),
    ] {
        match l.as_ref().and_then(|l| l.bandwidth_hz) {
            Some(bw) if bw.value > 0.5 && bw.std > 0.0 => {}
            other => f.push(format!("{what}: bandwidth {other:?}")),
        }
    }
    (f, uncovered)
}
