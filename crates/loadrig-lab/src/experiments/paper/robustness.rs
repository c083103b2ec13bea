//! The robustness check: the torque and position experiments again over
//! held-out seeds, with a prompt host and with the measured host stalls,
//! counting the runs the device stopped.

use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

use super::super::harness::HostStalls;
use super::jobs::{Batch, Group, Job, position_jobs, torque_job};
use super::results::{Robustness, RobustnessRow};
use super::scenario::{
    ROBUSTNESS_FIRST_SEED, ROBUSTNESS_SEEDS, TORQUE_RUN_S, constant_spec, other_strategy,
    stair_spec,
};

/// One row's runs: a controller on an experiment, with or without stalls.
struct Case<'a> {
    controller: &'a str,
    experiment: &'static str,
    host_stalls: bool,
    runs: Group,
}

/// Run the check on `threads` workers; also returns the rig time it ran, s.
pub(crate) fn robustness(
    sim: &SimConfig,
    g: &GainSets,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> (Robustness, f64) {
    let (stair_spec, stair_s) = stair_spec();
    let seeds = ROBUSTNESS_FIRST_SEED..ROBUSTNESS_FIRST_SEED + ROBUSTNESS_SEEDS;
    let mut batch = Batch::default();
    let mut cases = Vec::new();
    let other = other_strategy(sim);
    let other_name = format!("ARC / device servo ({})", other.device.lower_loop.as_str());
    for (name, controller, sim) in [
        ("ARC / device servo", g.arc, sim),
        (other_name.as_str(), g.arc, &other),
        ("ARC / PD", g.arc_over(&g.arc_pd), sim),
        ("ARC / VS-PID", g.arc_over(&g.arc_vs_pid), sim),
    ] {
        for (experiment, spec, run_s) in [
            ("constant 10 N·m", constant_spec(), TORQUE_RUN_S),
            ("staircase", stair_spec.clone(), stair_s),
        ] {
            for host_stalls in [false, true] {
                let runs = batch.add(seeds.clone().map(|seed| {
                    let mut j = torque_job(sim, g, &controller, seed, spec.clone(), run_s);
                    j.setup.host_stalls = host_stalls.then(|| HostStalls::measured(seed));
                    j
                }));
                cases.push(Case {
                    controller: name,
                    experiment,
                    host_stalls,
                    runs,
                });
            }
        }
    }
    // Position loading: the three targets in turn over the same seeds, as
    // in the paper (clutch not mounted) and as the simulated rig runs live
    // (clutch mounted, released: its rotor rides on the shaft).
    for (name, controller, experiment, mounted) in [
        ("PD", g.pd, "steps 100/200/300°", false),
        ("VS-PID", g.vs_pid, "steps 100/200/300°", false),
        ("PD", g.pd, "steps, clutch mounted", true),
        ("VS-PID", g.vs_pid, "steps, clutch mounted", true),
    ] {
        for host_stalls in [false, true] {
            let mut template = position_jobs(sim, &controller);
            if mounted {
                for j in &mut template {
                    j.setup.sim.rig.clutch.mounted = true;
                }
            }
            // The targets in turn, one seed each.
            let runs = batch.add(seeds.clone().zip(template.iter().cycle()).map(|(seed, j)| {
                let mut j = j.clone();
                j.setup.seed = seed;
                j.setup.host_stalls = host_stalls.then(|| HostStalls::measured(seed));
                j
            }));
            cases.push(Case {
                controller: name,
                experiment,
                host_stalls,
                runs,
            });
        }
    }
    let simulated_time_s = batch.jobs().iter().map(Job::rig_time_s).sum();
    let ran = batch.run(threads, progress);
    let rows = cases
        .iter()
        .map(|case| {
            let results = ran.results(case.runs);
            let failed: Vec<String> = results
                .iter()
                .zip(ran.jobs(case.runs))
                .filter_map(|(r, j)| {
                    r.as_ref()
                        .err()
                        .map(|e| format!("seed {}: {e}", j.setup.seed))
                })
                .collect();
            RobustnessRow {
                controller: case.controller.to_string(),
                experiment: case.experiment.to_string(),
                host_stalls: case.host_stalls,
                runs: results.len(),
                trips: failed.len(),
                first_trip: failed.into_iter().next(),
            }
        })
        .collect();
    let robustness = Robustness {
        first_seed: ROBUSTNESS_FIRST_SEED,
        seeds: ROBUSTNESS_SEEDS,
        rows,
    };
    (robustness, simulated_time_s)
}
