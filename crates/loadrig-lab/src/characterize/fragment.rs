//! The identified values as a rig-file fragment (`extends` the rig file
//! the run started from), for `loadrig tune --rig` and the simulator.

use std::fmt::Write as _;

use loadrig_sim::RigParams;

use super::Characterization;

/// A fragment with every value the run identified, over `base` (named in
/// the file as `extends`). What is not identified is left to the base;
/// where a rig-file value is a split the run cannot see, the fragment
/// says how it split it.
pub fn rig_fragment(c: &Characterization, base: &RigParams, extends: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Identified by `loadrig characterize` ({:.0} s of rig time); values not\n\
         # listed come from the base rig file. Uncertainties are one standard\n\
         # deviation. Load with `--rig <this file>`.\n\
         extends = {extends:?}\n",
        c.rig_time_s
    );
    if let Some(k) = c.stiffness_nm_per_rad {
        // Only the series stiffness is observable: split it equally.
        let _ = writeln!(
            s,
            "[coupling]\n# series stiffness k = {:.1} ± {:.1} N·m/rad, split equally (2k in series with 2k)\n\
             transducer_stiffness_nm_per_rad = {:.1}\ncoupling_stiffness_nm_per_rad = {:.1}\n",
            k.value,
            k.std,
            2.0 * k.value,
            2.0 * k.value
        );
    }
    let ratio2 = base.reducer.ratio * base.reducer.ratio;
    let mut reducer = String::new();
    if let Some(b) = c.backlash_rad {
        let _ = writeln!(
            reducer,
            "# ± {:.6} rad\nbacklash_rad = {:.7}",
            b.std, b.value
        );
    }
    let mut motor = String::new();
    if let Some(j) = c.motor_side_inertia_kg_m2 {
        // J1 = rotor · N² + reducer: the rotor's catalogue value is kept
        // and the reducer takes the rest (all of it on the rotor if the rest
        // would be negative).
        let rest = j.value - base.motor.rotor_inertia_kg_m2 * ratio2;
        if rest > 0.0 {
            let _ = writeln!(
                reducer,
                "# motor-side inertia J1 = {:.3e} ± {:.1e} kg·m² from the mode and k, less the rotor's\n\
                 inertia_kg_m2 = {rest:.4e}",
                j.value, j.std
            );
        } else {
            let _ = writeln!(
                motor,
                "# motor-side inertia J1 = {:.3e} ± {:.1e} kg·m², all on the rotor\n\
                 rotor_inertia_kg_m2 = {:.4e}",
                j.value,
                j.std,
                j.value / ratio2
            );
            let _ = writeln!(reducer, "inertia_kg_m2 = 0.0");
        }
    }
    if !reducer.is_empty() {
        let _ = writeln!(s, "[reducer]\n{reducer}");
    }
    if !motor.is_empty() {
        let _ = writeln!(s, "[motor]\n{motor}");
    }
    if let Some(j2) = c.shaft_side_inertia_kg_m2 {
        // J2 = shaft + clutch rotor (when mounted): the shaft's value from
        // the base is kept and the clutch rotor takes the rest (the shaft
        // all of it if the clutch is not mounted, or the rest would be
        // negative).
        let rest = j2.value - base.shaft.inertia_kg_m2;
        if base.clutch.mounted && rest > 0.0 {
            let _ = writeln!(
                s,
                "[clutch]\n# shaft-side inertia J2 = {:.3e} ± {:.1e} kg·m² from the pushes less J1, less the shaft's\n\
                 rotor_inertia_kg_m2 = {rest:.4e}\n",
                j2.value, j2.std
            );
        } else if j2.value > 0.0 {
            let _ = writeln!(
                s,
                "[shaft]\n# shaft-side inertia J2 = {:.3e} ± {:.1e} kg·m², all on the shaft\n\
                 inertia_kg_m2 = {:.4e}\n",
                j2.value, j2.std, j2.value
            );
            if base.clutch.mounted {
                let _ = writeln!(s, "[clutch]\nrotor_inertia_kg_m2 = 0.0\n");
            }
        }
    }
    if let Some(f) = c.motor_friction {
        // Coulomb and viscous friction were measured for the drive and the
        // shaft together: the base file's shaft bearings are kept and the
        // drive side takes the rest. The breakaway is the drive side's alone
        // (the shaft is decoupled by the backlash at rest).
        let sh = &base.friction.shaft;
        let _ = writeln!(
            s,
            "[friction]\nstiction_scale = 1.0\n\n[friction.motor]\n\
             # measured with the shaft's bearings (coulomb {:.4} ± {:.4}, viscous {:.5} ± {:.5}); the base's shaft share taken off",
            f.coulomb_nm.value,
            f.coulomb_nm.std,
            f.viscous_nm_s_per_rad.value,
            f.viscous_nm_s_per_rad.std
        );
        let _ = writeln!(
            s,
            "coulomb_nm = {:.4}\nviscous_nm_s_per_rad = {:.5}",
            (f.coulomb_nm.value - sh.coulomb_nm).max(0.0),
            (f.viscous_nm_s_per_rad.value - sh.viscous_nm_s_per_rad).max(0.0)
        );
        if let Some(st) = f.stiction_nm {
            let _ = writeln!(s, "# ± {:.4}\nstiction_nm = {:.4}", st.std, st.value);
        } else {
            let _ = writeln!(
                s,
                "stiction_nm = {:.4}",
                base.effective_motor_friction().stiction_nm
            );
        }
        let _ = writeln!(s);
    }
    if let Some(t) = c.transducer {
        let _ = writeln!(
            s,
            "[torque_sensor]\n# offset ± {:.4}, noise ± {:.4}\noffset_nm = {:.4}\nnoise_std_nm = {:.4}",
            t.offset_nm.std, t.noise_std_nm.std, t.offset_nm.value, t.noise_std_nm.value
        );
    }
    s
}
