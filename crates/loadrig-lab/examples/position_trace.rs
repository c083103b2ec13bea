//! Diagnostic: one position step of a shipped position controller (or of
//! the gain folder given), printed every `every` ms: target, shaft angle in
//! encoder counts from the target (true and measured), motor angle, the
//! command and its terms, the true transducer torque.
//!
//!     cargo run --release -p loadrig-lab --example position_trace -- \
//!         [pd|vs-pid|fc] [target_deg] [clutch rotor kg·m², 0: not mounted] [every ms] [gains dir]

use loadrig_lab::experiments::paper::{TargetSpec, position_jobs, run_jobs};
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |i: usize| args.get(i).map(String::as_str);
    let g = match arg(5) {
        Some(d) => GainSets::load_dir(std::path::Path::new(d))?,
        None => GainSets::shipped()?,
    };
    let chain = match arg(1).unwrap_or("fc") {
        "pd" => g.pd,
        "vs-pid" => g.vs_pid,
        _ => g.fc,
    };
    let target_deg: f64 = arg(2).unwrap_or("5").parse()?;
    let inertia: f64 = arg(3).unwrap_or("0").parse()?;
    let every: usize = arg(4).unwrap_or("20").parse()?;
    let sim = SimConfig::ht04();
    let count_rad = 2.0 * std::f64::consts::PI / f64::from(sim.rig.shaft.encoder_counts_per_rev);
    let mut job = position_jobs(&sim, &chain).swap_remove(0);
    job.setup.sim.rig.clutch.mounted = inertia > 0.0;
    if inertia > 0.0 {
        job.setup.sim.rig.clutch.rotor_inertia_kg_m2 = inertia;
    }
    let to_rad = target_deg.to_radians();
    job.target = TargetSpec::AngleStep { to_rad };
    let trace = run_jobs(&[job], 1).pop().expect("one job")?;
    for s in trace.samples.iter().step_by(every.max(1)) {
        let l = s.internals.lower;
        println!(
            "{:.3} dev {:+7.2} meas {:+7.2} motor {:+8.2} v {:+.4} u {:+.4} p {:+.4} d {:+.4} ff {:+.4} T {:+.4}",
            s.t_s,
            (s.truth.shaft_angle_rad - to_rad) / count_rad,
            (f64::from(s.telemetry.shaft_angle_rad) - to_rad) / count_rad,
            (s.truth.motor_angle_rad - to_rad) / count_rad,
            s.truth.shaft_velocity_rad_s,
            l.output_nm,
            l.p_term_nm,
            l.d_term_nm,
            l.ff_term_nm,
            s.truth.transducer_torque_nm,
        );
    }
    Ok(())
}
