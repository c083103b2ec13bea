//! Diagnostic: the constant 10 N·m ARC run on the faithful rig, printed
//! every 20 ms over its last 2 s (measured and true torque, e1, θ̂, q_c,
//! the motor angle), and the means over the hold.
//!
//!     cargo run --release -p loadrig-lab --example torque_bias [seed]

use loadrig_lab::experiments::paper::{self, constant_spec, run_jobs, torque_job};
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

fn main() -> anyhow::Result<()> {
    let seed: u64 = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(1);
    let sim = SimConfig::ht04();
    let g = GainSets::shipped()?;
    let job = torque_job(&sim, &g, &g.arc, seed, constant_spec(), paper::TORQUE_RUN_S);
    let trace = run_jobs(&[job], 1).pop().expect("one job")?;
    let hold: Vec<_> = trace.samples.iter().filter(|s| s.t_s >= 2.0).collect();
    let n = hold.len() as f64;
    let mean = |f: &dyn Fn(&loadrig_lab::experiments::Sample) -> f64| {
        hold.iter().map(|s| f(s)).sum::<f64>() / n
    };
    for s in trace.samples.iter().filter(|s| s.t_s >= 2.0).step_by(20) {
        let a = s.internals.arc.unwrap_or_default();
        println!(
            "{:.3} T {:.4} Ttrue {:.4} Tmot {:.4} e1 {:+.5} th1 {:.1} th2 {:.4} qc {:.6} qm {:.6} qtrue {:.6} qcs {:+.6}",
            s.t_s,
            s.telemetry.torque_nm,
            s.truth.transducer_torque_nm,
            s.truth.motor_torque_nm,
            a.e1_nm_s,
            a.theta1_hat_nm_per_rad,
            a.theta2_hat_nm,
            a.q_c_rad,
            s.telemetry.motor_angle_rad,
            s.truth.motor_angle_rad,
            a.q_cs_rad,
        );
    }
    println!(
        "mean T {:.5} Ttrue {:.5} qc-qm {:.3e} qc-qtrue {:.3e}",
        mean(&|s| f64::from(s.telemetry.torque_nm)),
        mean(&|s| s.truth.transducer_torque_nm),
        mean(&|s| s.internals.arc.unwrap_or_default().q_c_rad
            - f64::from(s.telemetry.motor_angle_rad)),
        mean(&|s| s.internals.arc.unwrap_or_default().q_c_rad - s.truth.motor_angle_rad),
    );
    Ok(())
}
