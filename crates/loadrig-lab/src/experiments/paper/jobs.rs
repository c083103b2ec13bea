//! The runs of the experiments: one [`Job`] is a rig, a controller and a
//! target over time; the builders make the paper's; [`run_jobs`] runs a
//! list on a few worker threads; a `Batch` runs named groups of jobs
//! together and hands each group's results back by its `Group`.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use loadrig_control::ChainConfig;
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

use super::super::harness::{RunError, RunSetup, Trace, run};
use super::scenario::{
    CLUTCH_HOLD_NM, CLUTCH_SETTLE_S, POSITION_RUN_S, POSITION_TARGETS_DEG, TORQUE_RUN_S,
    TORQUE_SEEDS, TargetSpec, constant_spec, stair_spec,
};

/// One closed-loop run.
#[derive(Debug, Clone)]
pub struct Job {
    /// The rig, seed, clutch and times of the run.
    pub setup: RunSetup,
    /// The controller on the station.
    pub controller: ChainConfig,
    /// The target over time.
    pub target: TargetSpec,
}

impl Job {
    /// A short description for error messages.
    pub fn describe(&self) -> String {
        let lower = match self.controller.lower {
            loadrig_control::LowerConfig::Pd(_) => "PD",
            loadrig_control::LowerConfig::VsPid(_) => "VS-PID",
            loadrig_control::LowerConfig::FrictionComp(_) => "FC",
            loadrig_control::LowerConfig::Device(_) => "device servo",
        };
        let upper = if self.controller.upper.is_some() {
            "ARC over "
        } else {
            ""
        };
        let target = match &self.target {
            TargetSpec::AngleStep { to_rad } => format!("step to {:.0}°", to_rad.to_degrees()),
            TargetSpec::TorqueLevels { levels_nm, .. } => {
                format!("torque levels {levels_nm:?} N·m")
            }
        };
        format!(
            "{upper}{lower}, {target}, seed {}, stiction ×{}, physics step {} µs",
            self.setup.seed,
            self.setup.sim.rig.friction.stiction_scale,
            self.setup.sim.rig.simulation.step_s * 1e6
        )
    }

    /// Rig time of the run: the settling before it and the run, s.
    pub(crate) fn rig_time_s(&self) -> f64 {
        self.setup.duration_s + self.setup.settle_s
    }
}

/// Run jobs on `threads` workers; results in job order.
pub fn run_jobs(jobs: &[Job], threads: usize) -> Vec<Result<Trace, RunError>> {
    run_jobs_telling(jobs, threads, &|_, _| {})
}

/// [`run_jobs`], calling `done(n, total)` after each run with the runs done
/// so far and the runs in all.
pub fn run_jobs_telling(
    jobs: &[Job],
    threads: usize,
    done: &(dyn Fn(usize, usize) + Sync),
) -> Vec<Result<Trace, RunError>> {
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let mut results: Vec<Option<Result<Trace, RunError>>> = (0..jobs.len()).map(|_| None).collect();
    let slots = Mutex::new(&mut results);
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    let r = job
                        .target
                        .target_fn()
                        .and_then(|f| run(&job.setup, &job.controller, f));
                    if let Ok(mut slots) = slots.lock() {
                        slots[i] = Some(r);
                    }
                    let n = finished.fetch_add(1, Ordering::Relaxed) + 1;
                    done(n, jobs.len());
                }
            });
        }
    });
    results
        .into_iter()
        .map(|r| r.unwrap_or(Err(RunError::NoTelemetry)))
        .collect()
}

/// Where a group of jobs sits in its [`Batch`]: the only way to get its
/// jobs and results back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Group {
    start: usize,
    len: usize,
}

/// Named groups of jobs run together on one pool of workers, in the order
/// they were added.
#[derive(Debug, Default)]
pub(crate) struct Batch {
    jobs: Vec<Job>,
}

impl Batch {
    /// Add `jobs` as one group.
    pub(crate) fn add(&mut self, jobs: impl IntoIterator<Item = Job>) -> Group {
        let start = self.jobs.len();
        self.jobs.extend(jobs);
        Group {
            start,
            len: self.jobs.len() - start,
        }
    }

    /// Every job, in the order added.
    pub(crate) fn jobs(&self) -> &[Job] {
        &self.jobs
    }

    /// Run every job (see [`run_jobs_telling`]).
    pub(crate) fn run(self, threads: usize, done: &(dyn Fn(usize, usize) + Sync)) -> Ran {
        let results = run_jobs_telling(&self.jobs, threads, done);
        Ran {
            jobs: self.jobs,
            results,
        }
    }
}

/// A [`Batch`] that has run: each job with its result.
pub(crate) struct Ran {
    jobs: Vec<Job>,
    results: Vec<Result<Trace, RunError>>,
}

impl Ran {
    /// The jobs of `group`.
    pub(crate) fn jobs(&self, group: Group) -> &[Job] {
        &self.jobs[group.start..group.start + group.len]
    }

    /// The results of `group`, in its jobs' order.
    pub(crate) fn results(&self, group: Group) -> &[Result<Trace, RunError>] {
        &self.results[group.start..group.start + group.len]
    }

    /// Every run's trace, or the first failure (in job order) with its job.
    pub(crate) fn traces(self) -> Result<Traces, RunError> {
        let mut traces = Vec::with_capacity(self.results.len());
        for (r, job) in self.results.into_iter().zip(&self.jobs) {
            traces.push(r.map_err(|e| RunError::Job {
                job: job.describe(),
                source: Box::new(e),
            })?);
        }
        Ok(Traces {
            jobs: self.jobs,
            traces,
        })
    }
}

/// A [`Batch`] whose every run finished: each job with its trace.
pub(crate) struct Traces {
    jobs: Vec<Job>,
    traces: Vec<Trace>,
}

impl Traces {
    /// The jobs of `group`.
    pub(crate) fn jobs(&self, group: Group) -> &[Job] {
        &self.jobs[group.start..group.start + group.len]
    }

    /// The traces of `group`, in its jobs' order.
    pub(crate) fn of(&self, group: Group) -> &[Trace] {
        &self.traces[group.start..group.start + group.len]
    }

    /// The trace of a group of one job.
    pub(crate) fn one(&self, group: Group) -> Result<&Trace, RunError> {
        match self.of(group) {
            [t] => Ok(t),
            ts => Err(RunError::Target(format!(
                "a group of {} runs where one was expected",
                ts.len()
            ))),
        }
    }
}

/// The paper's position runs of `controller`: a step to each of
/// [`POSITION_TARGETS_DEG`], the clutch not mounted, seed 1.
pub fn position_jobs(sim: &SimConfig, controller: &ChainConfig) -> Vec<Job> {
    let mut sim = sim.clone();
    // The paper's position tests: "the loading side is not connected".
    sim.rig.clutch.mounted = false;
    POSITION_TARGETS_DEG
        .iter()
        .map(|d| Job {
            setup: RunSetup {
                sim: sim.clone(),
                seed: 1,
                clutch_nm: None,
                settle_s: 0.1,
                duration_s: POSITION_RUN_S,
                servo_gains: None,
                host_stalls: None,
            },
            controller: *controller,
            target: TargetSpec::AngleStep {
                to_rad: d.to_radians(),
            },
        })
        .collect()
}

/// A torque run of `controller` to `spec` for `run_s`: the clutch holding
/// at [`CLUTCH_HOLD_NM`] after [`CLUTCH_SETTLE_S`], the device's servo gains
/// for the rig's lower loop from `gains`.
pub fn torque_job(
    sim: &SimConfig,
    gains: &GainSets,
    controller: &ChainConfig,
    seed: u64,
    spec: TargetSpec,
    run_s: f64,
) -> Job {
    Job {
        setup: RunSetup {
            sim: sim.clone(),
            seed,
            clutch_nm: Some(CLUTCH_HOLD_NM),
            settle_s: CLUTCH_SETTLE_S,
            duration_s: run_s,
            servo_gains: Some(
                gains
                    .device_for(crate::builtin::device_loop(sim.device.lower_loop))
                    .to_wire(),
            ),
            host_stalls: None,
        },
        controller: *controller,
        target: spec,
    }
}

/// The ARC over the device servo: the constant runs (one per
/// [`TORQUE_SEEDS`]) and the staircase (seed 1).
pub(crate) struct DeviceServoJobs {
    /// Table 3's runs, in [`TORQUE_SEEDS`] order.
    pub constant: Vec<Job>,
    /// Table 4's run.
    pub staircase: Job,
}

impl DeviceServoJobs {
    pub(crate) fn new(sim: &SimConfig, g: &GainSets) -> Self {
        let constant = TORQUE_SEEDS
            .iter()
            .map(|&seed| torque_job(sim, g, &g.arc, seed, constant_spec(), TORQUE_RUN_S))
            .collect();
        let (stair_spec, stair_s) = stair_spec();
        Self {
            constant,
            staircase: torque_job(sim, g, &g.arc, 1, stair_spec, stair_s),
        }
    }
}

/// One position controller in one clutch configuration, stepping to each
/// target in turn.
#[derive(Debug, Clone)]
pub(crate) struct HoldCase {
    pub controller: String,
    pub clutch_mounted: bool,
    /// One job per target.
    pub jobs: Vec<Job>,
}

/// The hold-ripple runs: each position controller to the first target,
/// clutch not mounted and mounted (released).
pub(crate) fn hold_ripple_cases(sim: &SimConfig, g: &GainSets) -> Vec<HoldCase> {
    let j = sim.rig.clutch.rotor_inertia_kg_m2;
    hold_cases(sim, g, &[POSITION_TARGETS_DEG[0]], &[(false, j), (true, j)])
}

/// The hold spread's clutch configurations: not mounted, mounted with the
/// rig's rotor inertia, and mounted with each end of
/// [`CLUTCH_ROTOR_INERTIA_RANGE_KG_M2`](super::CLUTCH_ROTOR_INERTIA_RANGE_KG_M2).
pub(crate) fn hold_spread_clutches(sim: &SimConfig) -> Vec<(bool, f64)> {
    let j = sim.rig.clutch.rotor_inertia_kg_m2;
    let mut cases = vec![(false, j), (true, j)];
    cases.extend(
        super::CLUTCH_ROTOR_INERTIA_RANGE_KG_M2
            .iter()
            .map(|&e| (true, e)),
    );
    cases
}

/// Each position controller in each clutch configuration (mounted or not,
/// the clutch rotor's inertia), stepping to each target in turn.
pub(crate) fn hold_cases(
    sim: &SimConfig,
    g: &GainSets,
    targets_deg: &[f64],
    clutches: &[(bool, f64)],
) -> Vec<HoldCase> {
    let mut out = Vec::new();
    for (name, c) in [("PD", &g.pd), ("VS-PID", &g.vs_pid), ("FC", &g.fc)] {
        let template = position_jobs(sim, c).swap_remove(0);
        for &(mounted, inertia_kg_m2) in clutches {
            let jobs = targets_deg
                .iter()
                .map(|&d| {
                    let mut j = template.clone();
                    j.setup.sim.rig.clutch.mounted = mounted;
                    j.setup.sim.rig.clutch.rotor_inertia_kg_m2 = inertia_kg_m2;
                    j.target = TargetSpec::AngleStep {
                        to_rad: d.to_radians(),
                    };
                    j
                })
                .collect();
            out.push(HoldCase {
                controller: name.to_string(),
                clutch_mounted: mounted,
                jobs,
            });
        }
    }
    out
}
