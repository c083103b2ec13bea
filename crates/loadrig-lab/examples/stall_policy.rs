//! After a stall of the host (the measured ones, `HostStalls::measured`:
//! 3-40 ms, about 3 a second), is it better to step the controller once per frame
//! missed (catching up) or once with the whole gap (what the session does)?
//! Runs the paper's torque experiments with each ARC configuration and the
//! position steps with both position controllers, on the held-out seeds,
//! with the measured stalls, both ways, and prints the trips and the true
//! tracking error of each.
//!
//!     cargo run --release -p loadrig-lab --example stall_policy [seeds=40]

use loadrig_control::Target;
use loadrig_lab::experiments::HostStalls;
use loadrig_lab::experiments::paper::{
    self, Job, ROBUSTNESS_FIRST_SEED, constant_spec, other_strategy, position_jobs, run_jobs,
    stair_spec, torque_job,
};
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

/// RMS of target − true value over the run after its first 0.5 s (N·m or
/// degrees), and the largest such error.
fn errors(trace: &loadrig_lab::experiments::Trace) -> (f64, f64) {
    let (mut sum, mut n, mut max) = (0.0, 0usize, 0.0f64);
    for s in trace.samples.iter().filter(|s| s.t_s >= 0.5) {
        let e = match s.target {
            Target::Torque { torque_nm } => torque_nm - s.truth.transducer_torque_nm,
            Target::Angle { angle_rad, .. } => (angle_rad - s.truth.shaft_angle_rad).to_degrees(),
        };
        sum += e * e;
        n += 1;
        max = max.max(e.abs());
    }
    ((sum / n.max(1) as f64).sqrt(), max)
}

fn main() -> anyhow::Result<()> {
    let seeds: u64 = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(40);
    let sim = SimConfig::ht04();
    let g = GainSets::shipped()?;
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    let other = other_strategy(&sim);
    let (stair, stair_s) = stair_spec();
    let mut cases: Vec<(String, Vec<Job>)> = Vec::new();
    for (name, controller, rig) in [
        ("ARC / device servo", g.arc, &sim),
        ("ARC / device servo (cascade)", g.arc, &other),
        ("ARC / PD", g.arc_over(&g.arc_pd), &sim),
        ("ARC / VS-PID", g.arc_over(&g.arc_vs_pid), &sim),
    ] {
        for (experiment, spec, run_s) in [
            ("constant 10 N·m", constant_spec(), paper::TORQUE_RUN_S),
            ("staircase", stair.clone(), stair_s),
        ] {
            let jobs = (0..seeds)
                .map(|i| {
                    torque_job(
                        rig,
                        &g,
                        &controller,
                        ROBUSTNESS_FIRST_SEED + i,
                        spec.clone(),
                        run_s,
                    )
                })
                .collect();
            cases.push((format!("{name}, {experiment}"), jobs));
        }
    }
    for (name, controller) in [("PD", g.pd), ("VS-PID", g.vs_pid)] {
        let template = position_jobs(&sim, &controller);
        let jobs = (0..seeds)
            .map(|i| {
                let mut j = template[i as usize % template.len()].clone();
                j.setup.seed = ROBUSTNESS_FIRST_SEED + i;
                j
            })
            .collect();
        cases.push((format!("{name}, steps 100/200/300°"), jobs));
    }
    println!(
        "| case | whole gap: trips, RMS error, largest | catching up: trips, RMS error, largest |"
    );
    println!("|---|---|---|");
    for (name, jobs) in &cases {
        let mut cells = Vec::new();
        for catch_up in [false, true] {
            let runs: Vec<Job> = jobs
                .iter()
                .map(|j| {
                    let mut j = j.clone();
                    let mut stalls = HostStalls::measured(j.setup.seed);
                    stalls.catch_up = catch_up;
                    j.setup.host_stalls = Some(stalls);
                    j
                })
                .collect();
            let results = run_jobs(&runs, threads);
            let trips = results.iter().filter(|r| r.is_err()).count();
            let ok: Vec<(f64, f64)> = results.iter().flatten().map(errors).collect();
            let rms = (ok.iter().map(|(r, _)| r * r).sum::<f64>() / ok.len().max(1) as f64).sqrt();
            let largest = ok.iter().map(|(_, m)| *m).fold(0.0, f64::max);
            cells.push(format!("{trips}/{}, {rms:.4}, {largest:.3}", runs.len()));
        }
        println!("| {name} | {} | {} |", cells[0], cells[1]);
    }
    println!("(errors: N·m for torque, degrees for position; true values, after the first 0.5 s)");
    Ok(())
}
