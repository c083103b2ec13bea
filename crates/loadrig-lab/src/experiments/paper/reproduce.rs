//! [`reproduce`]: every experiment of the paper run and measured, in three
//! phases (the experiments, the robustness check, the runs that may stop
//! the drive without stopping the reproduction).

use std::time::Instant;

use loadrig_control::Quantity;
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

use super::super::harness::{RunError, Trace};
use super::jobs::{
    Batch, DeviceServoJobs, Group, HoldCase, Job, hold_cases, hold_ripple_cases,
    hold_spread_clutches, position_jobs, run_jobs_telling, torque_job,
};
use super::measure::{
    constant_hold, deg, floors, hold_ripple, hold_spread, mean_true_over_hold, metric_err,
    position_controller, staircase, strategy_result,
};
use super::results::{
    Figures, FrictionRow, PhysicsStepCheck, PositionResults, Reproduction, StepCheckRow,
    TorqueConstant, TorqueHold, TorqueLowerLoop,
};
use super::robustness::robustness;
use super::scenario::{
    POSITION_HOLD_S, POSITION_TARGETS_DEG, STICTION_SCALES, TORQUE_HOLD_S, TORQUE_RUN_S,
    TORQUE_SEEDS, constant_spec, fine, hold_spread_targets_deg, other_strategy,
};
use loadrig_analysis::metrics;

/// What to run.
#[derive(Debug, Clone)]
pub struct Options {
    /// The rig.
    pub sim: SimConfig,
    /// The controllers' gains.
    pub gains: GainSets,
    /// Physics step divisor of the step-independence check.
    pub fine_factor: u32,
    /// Worker threads.
    pub threads: usize,
    /// Told after every run: the phase ("experiments", "robustness",
    /// "hold ripple and cascade"), runs done and runs in that phase.
    pub progress: Option<Progress>,
}

/// A progress callback of [`reproduce`] (shared by the worker threads).
#[derive(Clone)]
pub struct Progress(pub std::sync::Arc<ProgressFn>);

/// Phase, runs done, runs in the phase.
pub type ProgressFn = dyn Fn(&str, usize, usize) + Send + Sync;

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Progress(..)")
    }
}

/// The friction sweep's runs at one stiction scale.
struct SweepGroups {
    scale: f64,
    pd: Group,
    vs_pid: Group,
}

/// The first phase's runs, each group by name: every one must finish.
struct Experiments {
    /// Table 2.
    pd: Group,
    vs_pid: Group,
    /// Beyond the paper: the friction-compensated loop on Table 2's runs.
    fc: Group,
    /// The friction sweep beyond the rig's own stiction.
    sweep: Vec<SweepGroups>,
    /// Tables 3 and 4: the ARC over the device servo.
    constant: Group,
    staircase: Group,
    /// Figure 15: the ARC over the PC's lower loops.
    lower_pd: Group,
    lower_vs_pid: Group,
    /// The step-independence check: the same runs with a finer physics step.
    fine_pd: Group,
    fine_vs_pid: Group,
    fine_torque: Group,
}

impl Experiments {
    fn add(batch: &mut Batch, sim: &SimConfig, g: &GainSets, fine_factor: u32) -> Self {
        let pd = batch.add(position_jobs(sim, &g.pd));
        let vs_pid = batch.add(position_jobs(sim, &g.vs_pid));
        let fc = batch.add(position_jobs(sim, &g.fc));
        let sweep = STICTION_SCALES[1..]
            .iter()
            .map(|&scale| {
                let mut s = sim.clone();
                s.rig = s.rig.with_stiction_scale(scale);
                SweepGroups {
                    scale,
                    pd: batch.add(position_jobs(&s, &g.pd)),
                    vs_pid: batch.add(position_jobs(&s, &g.vs_pid)),
                }
            })
            .collect();
        let device_servo = DeviceServoJobs::new(sim, g);
        let constant = batch.add(device_servo.constant);
        let staircase = batch.add([device_servo.staircase]);
        let lower = |c| torque_job(sim, g, &c, 1, constant_spec(), TORQUE_RUN_S);
        let lower_pd = batch.add([lower(g.arc_over(&g.arc_pd))]);
        let lower_vs_pid = batch.add([lower(g.arc_over(&g.arc_vs_pid))]);
        let fine_sim = fine(sim, fine_factor);
        let fine_pd = batch.add(position_jobs(&fine_sim, &g.pd));
        let fine_vs_pid = batch.add(position_jobs(&fine_sim, &g.vs_pid));
        let fine_torque = batch.add([torque_job(
            &fine_sim,
            g,
            &g.arc,
            1,
            constant_spec(),
            TORQUE_RUN_S,
        )]);
        Self {
            pd,
            vs_pid,
            fc,
            sweep,
            constant,
            staircase,
            lower_pd,
            lower_vs_pid,
            fine_pd,
            fine_vs_pid,
            fine_torque,
        }
    }
}

/// The last phase's runs, which may stop the drive without stopping the
/// reproduction (a finding, reported).
struct Findings {
    ripple: Vec<(HoldCase, Group)>,
    spread: Vec<(HoldCase, Group)>,
    /// The ARC over the device servo with the other lower-loop strategy.
    other_constant: Group,
    other_staircase: Group,
}

impl Findings {
    fn add(batch: &mut Batch, sim: &SimConfig, g: &GainSets) -> Self {
        let mut cases = |cases: Vec<HoldCase>| -> Vec<_> {
            cases
                .into_iter()
                .map(|c| {
                    let runs = batch.add(c.jobs.iter().cloned());
                    (c, runs)
                })
                .collect()
        };
        let ripple = cases(hold_ripple_cases(sim, g));
        let spread = cases(hold_cases(
            sim,
            g,
            &hold_spread_targets_deg(),
            &hold_spread_clutches(sim),
        ));
        let other = DeviceServoJobs::new(&other_strategy(sim), g);
        let other_constant = batch.add(other.constant);
        let other_staircase = batch.add([other.staircase]);
        Self {
            ripple,
            spread,
            other_constant,
            other_staircase,
        }
    }
}

/// Run every experiment.
pub fn reproduce(opts: &Options) -> Result<(Reproduction, Figures), RunError> {
    let started = Instant::now();
    let g = &opts.gains;
    let sim = &opts.sim;
    let mut batch = Batch::default();
    let e = Experiments::add(&mut batch, sim, g, opts.fine_factor);
    // A finer step costs its factor in rig time.
    let simulated_time_s: f64 = batch
        .jobs()
        .iter()
        .map(|j| {
            j.rig_time_s() * j.setup.sim.rig.simulation.step_s.recip()
                / sim.rig.simulation.step_s.recip()
        })
        .sum();
    // Progress of one phase, for `run_jobs_telling`.
    let tell = |phase: &'static str| {
        move |n: usize, total: usize| {
            if let Some(p) = &opts.progress {
                (p.0)(phase, n, total)
            }
        }
    };
    let traces = batch.run(opts.threads, &tell("experiments")).traces()?;

    let pd_res = position_controller(traces.of(e.pd))?;
    let vs_res = position_controller(traces.of(e.vs_pid))?;
    let fc_res = position_controller(traces.of(e.fc))?;
    let mut friction_sweep = vec![FrictionRow {
        stiction_scale: 1.0,
        stiction_nm: sim.rig.effective_motor_friction().stiction_nm,
        pd_mean_error_deg: pd_res.mean_error_deg,
        vs_pid_mean_error_deg: vs_res.mean_error_deg,
        pd_mean_error_true_deg: pd_res.mean_error_true_deg,
        vs_pid_mean_error_true_deg: vs_res.mean_error_true_deg,
    }];
    for s in &e.sweep {
        let pr = position_controller(traces.of(s.pd))?;
        let vr = position_controller(traces.of(s.vs_pid))?;
        friction_sweep.push(FrictionRow {
            stiction_scale: s.scale,
            stiction_nm: sim
                .rig
                .clone()
                .with_stiction_scale(s.scale)
                .effective_motor_friction()
                .stiction_nm,
            pd_mean_error_deg: pr.mean_error_deg,
            vs_pid_mean_error_deg: vr.mean_error_deg,
            pd_mean_error_true_deg: pr.mean_error_true_deg,
            vs_pid_mean_error_true_deg: vr.mean_error_true_deg,
        });
    }

    let runs = traces
        .of(e.constant)
        .iter()
        .zip(TORQUE_SEEDS)
        .map(|(t, seed)| constant_hold(t, seed))
        .collect::<Result<Vec<_>, _>>()?;
    let summary = |f: fn(&TorqueHold) -> f64| {
        let abs: Vec<f64> = runs.iter().map(f).collect();
        metrics::error_summary(Quantity::Torque, &abs).map_err(metric_err)
    };
    let measured = summary(|r| r.abs_error_nm)?;
    let truth = summary(|r| r.abs_error_true_nm)?;
    let torque_constant = TorqueConstant {
        runs,
        mean_error_nm: measured.mean_abs_error,
        mean_error_true_nm: truth.mean_abs_error,
        relative_error_pct: measured.relative_error_pct,
    };

    let torque_staircase = staircase(traces.one(e.staircase)?)?;

    // Figure 15's run over the device servo: Table 3's of seed 1.
    let (device_run, device_seed) = traces
        .of(e.constant)
        .iter()
        .zip(TORQUE_SEEDS)
        .next()
        .ok_or_else(|| RunError::Target("no constant-torque run".into()))?;
    let torque_lower_loop = TorqueLowerLoop {
        device: constant_hold(device_run, device_seed)?,
        pd: constant_hold(traces.one(e.lower_pd)?, 1)?,
        vs_pid: constant_hold(traces.one(e.lower_vs_pid)?, 1)?,
    };

    // Step independence: the same runs with a finer physics step.
    let mut rows = Vec::new();
    let mut max_angle = 0.0_f64;
    let mut max_torque = 0.0_f64;
    for (name, coarse, finer) in [("PD", e.pd, e.fine_pd), ("VS-PID", e.vs_pid, e.fine_vs_pid)] {
        let runs = |group| traces.of(group).iter().zip(traces.jobs(group));
        for (((c, cj), (f, fj)), d) in runs(coarse).zip(runs(finer)).zip(POSITION_TARGETS_DEG) {
            let mean_deg = |t: &Trace, j: &Job| {
                mean_true_over_hold(t, Quantity::Angle, j.setup.duration_s, POSITION_HOLD_S)
                    .map(deg)
            };
            let a = mean_deg(c, cj)?;
            let b = mean_deg(f, fj)?;
            max_angle = max_angle.max((a - b).abs());
            rows.push(StepCheckRow {
                experiment: format!("{name} {d}°"),
                angle_default_deg: Some(a),
                angle_fine_deg: Some(b),
                torque_default_nm: None,
                torque_fine_nm: None,
            });
        }
    }
    let mean_nm = |t: &Trace, j: &Job| {
        mean_true_over_hold(t, Quantity::Torque, j.setup.duration_s, TORQUE_HOLD_S)
    };
    let device_job = traces
        .jobs(e.constant)
        .first()
        .ok_or_else(|| RunError::Target("no constant-torque run".into()))?;
    let a = mean_nm(device_run, device_job)?;
    let fine_job = traces
        .jobs(e.fine_torque)
        .first()
        .ok_or_else(|| RunError::Target("no fine-step torque run".into()))?;
    let b = mean_nm(traces.one(e.fine_torque)?, fine_job)?;
    max_torque = max_torque.max((a - b).abs());
    rows.push(StepCheckRow {
        experiment: "ARC 10 N·m".to_string(),
        angle_default_deg: None,
        angle_fine_deg: None,
        torque_default_nm: Some(a),
        torque_fine_nm: Some(b),
    });
    let physics_step_check = PhysicsStepCheck {
        fine_factor: opts.fine_factor,
        default_step_s: sim.rig.simulation.step_s,
        encoder_count_deg: 360.0 / f64::from(sim.rig.shaft.encoder_counts_per_rev),
        max_angle_diff_deg: max_angle,
        max_torque_diff_nm: max_torque,
        rows,
    };

    let (robustness, robustness_time_s) = robustness(sim, g, opts.threads, &tell("robustness"));

    let mut batch = Batch::default();
    let f = Findings::add(&mut batch, sim, g);
    let extra_time_s: f64 = batch.jobs().iter().map(|j| j.rig_time_s()).sum();
    let ran = batch.run(opts.threads, &tell("hold ripple, hold spread and cascade"));
    let mut hold_ripples = Vec::new();
    for (case, group) in &f.ripple {
        for (job, r) in ran.jobs(*group).iter().zip(ran.results(*group)) {
            match r {
                Ok(t) => hold_ripples.push(hold_ripple(case, job, t)?),
                Err(e) => {
                    return Err(RunError::Job {
                        job: job.describe(),
                        source: Box::new(RunError::Target(e.to_string())),
                    });
                }
            }
        }
    }
    let hold_spreads = f
        .spread
        .iter()
        .map(|(case, group)| hold_spread(case, ran.results(*group)))
        .collect::<Result<Vec<_>, _>>()?;
    let other = other_strategy(sim);
    let other_staircase = match ran.results(f.other_staircase) {
        [r] => r.as_ref(),
        _ => {
            return Err(RunError::Target(
                "no staircase run of the other strategy".into(),
            ));
        }
    };
    let precision_jobs = crate::experiments::precision::jobs(sim, g);
    let precision_time_s: f64 = precision_jobs
        .iter()
        .map(|j| j.setup.duration_s + j.setup.settle_s)
        .sum();
    let precision_results = run_jobs_telling(&precision_jobs, opts.threads, &tell("precision"));
    let precision = crate::experiments::precision::precision(
        sim,
        g,
        &precision_results,
        traces.one(e.staircase)?,
    )?;
    let mut strategies = vec![
        strategy_result(
            sim.device.lower_loop,
            traces.of(e.constant).iter().map(Ok).collect(),
            Ok(traces.one(e.staircase)?),
        ),
        strategy_result(
            other.device.lower_loop,
            ran.results(f.other_constant)
                .iter()
                .map(Result::as_ref)
                .collect(),
            other_staircase,
        ),
    ];
    strategies.sort_by(|a, b| a.lower_loop_strategy.cmp(&b.lower_loop_strategy));

    let figures = Figures {
        position_pd: traces.of(e.pd).to_vec(),
        position_vs_pid: traces.of(e.vs_pid).to_vec(),
        torque_constant: traces.of(e.constant).to_vec(),
        staircase: traces.one(e.staircase)?.clone(),
        lower_pd: traces.one(e.lower_pd)?.clone(),
        lower_vs_pid: traces.one(e.lower_vs_pid)?.clone(),
    };
    Ok((
        Reproduction {
            rig_warnings: g.rig_warnings(
                sim.rig.clutch.rotor_inertia_kg_m2,
                sim.rig.stiffness_nm_per_rad(),
            ),
            lower_loop_strategy: sim.device.lower_loop.as_str().to_string(),
            floors: floors(sim),
            hold_ripple: hold_ripples,
            hold_spread: hold_spreads,
            device_servo_strategies: strategies,
            position: PositionResults {
                pd: pd_res,
                vs_pid: vs_res,
                fc: fc_res,
                friction_sweep,
            },
            torque_constant,
            torque_staircase,
            torque_lower_loop,
            physics_step_check,
            robustness,
            precision,
            wall_time_s: started.elapsed().as_secs_f64(),
            simulated_time_s: simulated_time_s
                + robustness_time_s
                + extra_time_s
                + precision_time_s,
        },
        figures,
    ))
}

/// The clutch-rotor inertias of the inertia sweep (`loadrig reproduce
/// --inertia-sweep`), kg·m²: from 0.2e-3 to 1.3e-2, the catalogue range of
/// 20-35 N·m powder clutches and below it (a lighter clutch than the rig
/// file's estimate), in a 1-2-5 series.
pub const INERTIA_SWEEP_KG_M2: [f64; 7] = [0.2e-3, 0.5e-3, 1e-3, 2e-3, 5e-3, 1e-2, 1.3e-2];

/// The hold spread of the position controllers named in `controllers`
/// (`PD`, `VS-PID`, `FC`; all when empty) with the clutch not mounted and
/// mounted at each of `inertias_kg_m2`, at all
/// [`hold_spread_targets_deg`] targets: one [`HoldSpread`] per controller
/// and configuration, controllers in that order.
///
/// [`HoldSpread`]: super::HoldSpread
pub fn inertia_sweep(
    sim: &SimConfig,
    g: &GainSets,
    controllers: &[&str],
    inertias_kg_m2: &[f64],
    threads: usize,
    progress: Option<&Progress>,
) -> Result<Vec<super::HoldSpread>, RunError> {
    let mut clutches = vec![(false, sim.rig.clutch.rotor_inertia_kg_m2)];
    clutches.extend(inertias_kg_m2.iter().map(|&j| (true, j)));
    let cases: Vec<HoldCase> = hold_cases(sim, g, &hold_spread_targets_deg(), &clutches)
        .into_iter()
        .filter(|c| {
            controllers.is_empty()
                || controllers
                    .iter()
                    .any(|n| n.eq_ignore_ascii_case(&c.controller))
        })
        .collect();
    let mut batch = Batch::default();
    let groups: Vec<Group> = cases
        .iter()
        .map(|c| batch.add(c.jobs.iter().cloned()))
        .collect();
    let tell = |n: usize, total: usize| {
        if let Some(p) = progress {
            (p.0)("inertia sweep", n, total)
        }
    };
    let ran = batch.run(threads, &tell);
    cases
        .iter()
        .zip(groups)
        .map(|(case, group)| hold_spread(case, ran.results(group)))
        .collect()
}
