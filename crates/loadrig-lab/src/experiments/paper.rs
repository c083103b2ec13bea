//! The paper's section 5 experiments and their figures.
//!
//! Every experiment is a list of [`Job`]s (a rig, a controller, a target
//! over time) run in lockstep, two at a time on the machine's cores. The
//! figures come from [`loadrig_analysis::metrics`], the pipeline `loadrig report` runs
//! on recordings: each run's [`Trace`] becomes [`TraceSeries`] and each
//! position run, constant-torque run or staircase step a [`Level`] with its
//! nominal times ([`level_figures`]). What is measured:
//!
//! * "measured" figures use what the station sees (telemetry: the shaft
//!   encoder's quantized angle, the transducer through the 12-bit ADC);
//!   "true" figures use the simulator's ground truth at the same instants.
//! * absolute error per target = |mean(target − y)| over the hold window
//!   (the final [`POSITION_HOLD_S`] of a position run, the final
//!   [`TORQUE_HOLD_S`] of a torque run or step);
//! * settling time: from the start of the step (of its ramp, for torque) to
//!   the last entry into a ±2 % band of
//!   the step height around the target, on the true signal;
//! * overshoot: largest excursion beyond the target in the step's
//!   direction, on the true signal;
//! * RMS error: over the hold window.

use std::f64::consts::PI;
use std::time::Instant;

use loadrig_control::{ChainConfig, MotionLimits, MotionPlan, Quantity, Reference, Target};
use loadrig_sim::{LowerLoopSetting, SimConfig};
use serde::Serialize;

use super::harness::{HostStalls, RunError, RunSetup, Trace, run};
use loadrig_analysis::metrics::{
    self, HoldFigures, HoldWindow, Level, LevelOptions, Series, Span, Step, StepFigures,
};
use loadrig_session::gains::GainSets;

/// Position steps of the paper's Table 2.
pub use loadrig_session::{POSITION_LIMITS, TORQUE_SLEW_NM_PER_S};

pub const POSITION_TARGETS_DEG: [f64; 3] = [100.0, 200.0, 300.0];
/// Closed-loop time of one position step.
pub const POSITION_RUN_S: f64 = 4.0;
/// Hold window at the end of a position run.
pub const POSITION_HOLD_S: f64 = 1.0;
/// Clutch set torque in the torque experiments: above every target, so the
/// clutch holds the loaded shaft and the motor loads against it.
pub const CLUTCH_HOLD_NM: f64 = 15.0;
/// Time before enabling in torque runs: five clutch excitation time
/// constants and more.
pub const CLUTCH_SETTLE_S: f64 = 1.5;
/// Constant torque of the paper's Table 3.
pub const TORQUE_CONSTANT_NM: f64 = 10.0;
/// Closed-loop time of a constant-torque run.
pub const TORQUE_RUN_S: f64 = 4.0;
/// Hold window of a constant-torque run, and at the end of each staircase step.
pub const TORQUE_HOLD_S: f64 = 2.0;
/// Load adding and shedding (paper Table 4).
pub const STAIRCASE_NM: [f64; 9] = [0.0, 2.5, 5.0, 7.5, 10.0, 7.5, 5.0, 2.5, 0.0];
/// Time at each staircase level.
pub const STAIR_STEP_S: f64 = 1.5;
/// Hold window at the end of each staircase level.
pub const STAIR_HOLD_S: f64 = 0.5;
/// Seeds of the three constant-torque runs.
pub const TORQUE_SEEDS: [u64; 3] = [1, 2, 3];
/// Stiction scales of the friction sweep.
pub const STICTION_SCALES: [f64; 3] = [1.0, 3.0, 10.0];
/// The hold spread: position steps from 0 to 5°, 15°, ..., 345° (35
/// targets), none of them a paper target (100, 200, 300°) or a tuning
/// target (50, 130, 170, 250, 330°). Where a position loop stops within its
/// dead zone depends on the approach, so one target cannot show whether it
/// holds within one encoder count.
pub const HOLD_SPREAD_FIRST_DEG: f64 = 5.0;
pub const HOLD_SPREAD_STEP_DEG: f64 = 10.0;
pub const HOLD_SPREAD_TARGETS: usize = 35;

/// Rotor inertias of 20-35 N·m powder clutches in catalogues, the ends of
/// the range `configs/rig/ht04.toml` quotes for its 2e-3 kg·m² estimate:
/// the hold spread is also run at both, because the bench's own clutch has
/// not been measured.
pub const CLUTCH_ROTOR_INERTIA_RANGE_KG_M2: [f64; 2] = [1.0e-3, 1.3e-2];

/// The hold spread's targets, degrees.
pub fn hold_spread_targets_deg() -> Vec<f64> {
    (0..HOLD_SPREAD_TARGETS)
        .map(|k| HOLD_SPREAD_FIRST_DEG + HOLD_SPREAD_STEP_DEG * k as f64)
        .collect()
}

/// Settling band: ±2 % of the step height.
pub const SETTLING_BAND: f64 = metrics::DEFAULT_SETTLING_BAND;

/// The paper's numbers, printed beside ours.
pub mod paper_figures {
    pub const PD_ABS_ERROR_DEG: [f64; 3] = [8.330, 1.367, 3.984];
    pub const VS_PID_ABS_ERROR_DEG: [f64; 3] = [0.244, 0.127, 0.322];
    pub const PD_MEAN_DEG: f64 = 4.560;
    pub const VS_PID_MEAN_DEG: f64 = 0.231;
    pub const PD_RELATIVE_PCT: f64 = 1.267;
    pub const VS_PID_RELATIVE_PCT: f64 = 0.064;
    pub const TORQUE_REAL_NM: [f64; 3] = [10.0, 10.01, 10.0];
    pub const TORQUE_MEAN_ERROR_NM: f64 = 0.003;
    pub const TORQUE_RELATIVE_PCT: f64 = 0.013;
    pub const STAIRCASE_MAX_ERROR_NM: f64 = 0.01;
}

/// What to run.
#[derive(Debug, Clone)]
pub struct Options {
    pub sim: SimConfig,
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

/// How the target evolves in one run.
#[derive(Debug, Clone)]
pub enum TargetSpec {
    /// A position step from 0 along the trapezoidal profile.
    AngleStep { to_rad: f64 },
    /// Torque levels, each held for `step_s`, the change between two levels
    /// slew-limited to [`TORQUE_SLEW_NM_PER_S`] (from 0 N·m at t = 0).
    TorqueLevels { levels_nm: Vec<f64>, step_s: f64 },
}

impl TargetSpec {
    fn target_fn(&self) -> Result<Box<dyn Fn(f64) -> Target + Send>, RunError> {
        match self {
            TargetSpec::AngleStep { to_rad } => {
                let limits = MotionLimits::trapezoidal(POSITION_LIMITS.0, POSITION_LIMITS.1);
                let plan = MotionPlan::new(0.0, *to_rad, &limits)
                    .map_err(|e| RunError::Target(e.to_string()))?;
                Ok(Box::new(move |t| Target::from_angle_sample(plan.sample(t))))
            }
            TargetSpec::TorqueLevels { levels_nm, step_s } => {
                let levels = levels_nm.clone();
                let step_s = *step_s;
                Ok(Box::new(move |t| {
                    let i = ((t / step_s).floor().max(0.0) as usize).min(levels.len() - 1);
                    let from = if i == 0 { 0.0 } else { levels[i - 1] };
                    let ramp = (t - i as f64 * step_s).max(0.0) * TORQUE_SLEW_NM_PER_S;
                    let delta = levels[i] - from;
                    Target::torque(from + delta.signum() * ramp.min(delta.abs()))
                }))
            }
        }
    }
}

/// One closed-loop run.
#[derive(Debug, Clone)]
pub struct Job {
    pub setup: RunSetup,
    pub controller: ChainConfig,
    pub target: TargetSpec,
}

impl Job {
    /// A short description for error messages.
    pub fn describe(&self) -> String {
        let lower = match self.controller.lower {
            loadrig_control::LowerConfig::Pd(_) => "PD",
            loadrig_control::LowerConfig::VsPid(_) => "VS-PID",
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
    let next = std::sync::atomic::AtomicUsize::new(0);
    let finished = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<Option<Result<Trace, RunError>>> = (0..jobs.len()).map(|_| None).collect();
    let slots = std::sync::Mutex::new(&mut results);
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    let r = job
                        .target
                        .target_fn()
                        .and_then(|f| run(&job.setup, &job.controller, f));
                    if let Ok(mut slots) = slots.lock() {
                        slots[i] = Some(r);
                    }
                    let n = finished.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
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

// ---------------------------------------------------------------- results

/// One position target.
#[derive(Debug, Clone, Serialize)]
pub struct PositionTarget {
    pub target_deg: f64,
    pub abs_error_deg: f64,
    pub abs_error_true_deg: f64,
    pub rms_error_deg: f64,
    pub settling_time_s: Option<f64>,
    pub overshoot_pct: f64,
    pub rise_time_s: Option<f64>,
    pub peak_torque_nm: f64,
}

/// One position controller over the three targets.
#[derive(Debug, Clone, Serialize)]
pub struct PositionController {
    pub per_target: Vec<PositionTarget>,
    pub mean_error_deg: f64,
    pub mean_error_true_deg: f64,
    pub relative_error_pct: f64,
}

/// One row of the friction sweep.
#[derive(Debug, Clone, Serialize)]
pub struct FrictionRow {
    pub stiction_scale: f64,
    pub stiction_nm: f64,
    pub pd_mean_error_deg: f64,
    pub vs_pid_mean_error_deg: f64,
    pub pd_mean_error_true_deg: f64,
    pub vs_pid_mean_error_true_deg: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct PositionResults {
    pub pd: PositionController,
    pub vs_pid: PositionController,
    pub friction_sweep: Vec<FrictionRow>,
}

/// One torque hold (a constant run, or one staircase level).
#[derive(Debug, Clone, Serialize)]
pub struct TorqueHold {
    pub seed: u64,
    pub target_nm: f64,
    /// Mean measured torque over the hold window.
    pub real_nm: f64,
    pub abs_error_nm: f64,
    pub real_true_nm: f64,
    pub abs_error_true_nm: f64,
    pub rms_error_nm: f64,
    pub rms_error_true_nm: f64,
    pub settling_time_s: Option<f64>,
    pub overshoot_true_nm: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TorqueConstant {
    pub runs: Vec<TorqueHold>,
    pub mean_error_nm: f64,
    pub mean_error_true_nm: f64,
    pub relative_error_pct: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TorqueStaircase {
    pub steps: Vec<TorqueHold>,
    pub max_abs_error_nm: f64,
    pub max_abs_error_true_nm: f64,
    pub max_settling_time_s: Option<f64>,
    pub max_overshoot_true_nm: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TorqueLowerLoop {
    pub device: TorqueHold,
    pub pd: TorqueHold,
    pub vs_pid: TorqueHold,
}

#[derive(Debug, Clone, Serialize)]
pub struct StepCheckRow {
    pub experiment: String,
    pub angle_default_deg: Option<f64>,
    pub angle_fine_deg: Option<f64>,
    pub torque_default_nm: Option<f64>,
    pub torque_fine_nm: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PhysicsStepCheck {
    pub fine_factor: u32,
    pub default_step_s: f64,
    pub encoder_count_deg: f64,
    pub max_angle_diff_deg: f64,
    pub max_torque_diff_nm: f64,
    pub rows: Vec<StepCheckRow>,
}

/// The resolution limits the HT04's CAN fields and the bench's sensors put
/// on any controller (from the rig file).
#[derive(Debug, Clone, Serialize)]
pub struct Floors {
    /// One LSB of the motor's 16-bit position command (and reply).
    pub position_command_lsb_deg: f64,
    /// That LSB as twist of the clutch-held shaft: LSB × series stiffness.
    pub position_command_lsb_twist_nm: f64,
    /// One LSB of the motor's 12-bit torque command (and reply).
    pub torque_command_lsb_nm: f64,
    /// One LSB of the motor's 12-bit velocity command (and reply).
    pub velocity_lsb_rad_s: f64,
    /// One count of the shaft encoder.
    pub shaft_encoder_count_deg: f64,
    /// One shaft encoder count × the series stiffness.
    pub shaft_encoder_count_twist_nm: f64,
    /// One code of the transducer's ADC.
    pub transducer_lsb_nm: f64,
}

/// A position controller holding a target: how quiet it is.
#[derive(Debug, Clone, Serialize)]
pub struct HoldRipple {
    pub controller: String,
    /// The clutch mounted (released: its rotor rides on the shaft, as on
    /// the live rig) or not (the paper's position tests).
    pub clutch_mounted: bool,
    pub target_deg: f64,
    /// RMS of the measured torque about its mean over the last second.
    pub torque_rms_nm: f64,
    /// RMS of the true transducer torque about its mean.
    pub torque_rms_true_nm: f64,
    /// Largest |true shaft angle − target| over the last second, in shaft
    /// encoder counts.
    pub shaft_max_dev_counts: f64,
}

/// A position controller holding each target of the spread
/// ([`hold_spread_targets_deg`]) in one clutch configuration.
#[derive(Debug, Clone, Serialize)]
pub struct HoldSpread {
    pub controller: String,
    pub clutch_mounted: bool,
    /// The clutch rotor's inertia on the shaft (None when not mounted).
    pub clutch_rotor_inertia_kg_m2: Option<f64>,
    /// Runs (one per target).
    pub targets: usize,
    /// Runs the device stopped (not counted below), with the first reason.
    pub trips: usize,
    pub first_trip: Option<String>,
    /// Targets where the true shaft strayed more than one encoder count from
    /// the target in the last second.
    pub targets_over_one_count: usize,
    /// Median and largest of each run's largest deviation, counts.
    pub shaft_median_dev_counts: f64,
    pub shaft_max_dev_counts: f64,
    /// The target of the largest deviation.
    pub worst_target_deg: f64,
    /// Largest torque ripple (RMS about the mean) of any run.
    pub torque_rms_max_nm: f64,
    pub torque_rms_true_max_nm: f64,
    /// The static dead zone of the loop's proportional action: the dry
    /// friction both bodies can hold at rest (motor-side plus shaft-side
    /// stiction) over the torque per radian of shaft error (Kp1 for PD,
    /// Kp·Kp2 for VS-PID, whose integral acts on top of it only with time),
    /// in encoder counts. The loop can come to rest anywhere within it.
    pub dead_zone_counts: f64,
}

/// The ARC over the device servo with one lower-loop strategy.
#[derive(Debug, Clone, Serialize)]
pub struct StrategyResult {
    /// "motor_pd" or "cascade".
    pub lower_loop_strategy: String,
    /// Table 3: constant 10 N·m over the three seeds (None: a run tripped).
    pub constant_mean_error_nm: Option<f64>,
    pub constant_mean_error_true_nm: Option<f64>,
    pub constant_rms_error_true_nm: Option<f64>,
    /// Table 4: the staircase's largest hold error.
    pub staircase_max_abs_error_nm: Option<f64>,
    pub staircase_max_abs_error_true_nm: Option<f64>,
    /// Why a run stopped, if one did.
    pub trip: Option<String>,
}

/// Everything `loadrig reproduce` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Reproduction {
    /// The device's lower-loop strategy of every result below that runs
    /// over the device servo (the rig file's `[device] lower_loop`).
    pub lower_loop_strategy: String,
    pub floors: Floors,
    /// Position controllers holding a target, per clutch configuration.
    pub hold_ripple: Vec<HoldRipple>,
    /// The same over the spread of targets.
    pub hold_spread: Vec<HoldSpread>,
    /// The ARC over the device servo with each lower-loop strategy.
    pub device_servo_strategies: Vec<StrategyResult>,
    pub position: PositionResults,
    pub torque_constant: TorqueConstant,
    pub torque_staircase: TorqueStaircase,
    pub torque_lower_loop: TorqueLowerLoop,
    pub physics_step_check: PhysicsStepCheck,
    pub robustness: Robustness,
    /// Tables 3 and 4 at the ends of the stiffness and clutch-rotor ranges.
    pub precision: super::precision::Precision,
    pub wall_time_s: f64,
    pub simulated_time_s: f64,
}

/// Drive trips of the experiments over seeds that neither the experiments
/// above nor the gain sweep used, with a prompt host and with the host
/// stalls measured on this machine: whether a loop rings up (where the teeth
/// meet after a hold at 0 N·m, or after a late set point) depends on the
/// noise and the stalls, so one run per experiment cannot show it.
#[derive(Debug, Clone, Serialize)]
pub struct Robustness {
    pub first_seed: u64,
    pub seeds: u64,
    pub rows: Vec<RobustnessRow>,
}

/// One controller on one experiment over [`Robustness::seeds`] seeds.
#[derive(Debug, Clone, Serialize)]
pub struct RobustnessRow {
    pub controller: String,
    pub experiment: String,
    /// The host stalled now and then as measured on this machine
    /// ([`HostStalls::measured`]), or answered every frame at once.
    pub host_stalls: bool,
    pub runs: usize,
    /// Runs the device stopped (over-torque, or any other fault).
    pub trips: usize,
    /// Why the first stopped run stopped, with its seed.
    pub first_trip: Option<String>,
}

/// Held-out seeds of the robustness check (the sweep uses 7-22, the
/// experiments 1-3).
pub const ROBUSTNESS_FIRST_SEED: u64 = 23;
pub const ROBUSTNESS_SEEDS: u64 = 40;

fn robustness(
    sim: &SimConfig,
    g: &GainSets,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> (Robustness, f64) {
    let (stair_spec, stair_s) = stair_spec();
    let seeds = ROBUSTNESS_FIRST_SEED..ROBUSTNESS_FIRST_SEED + ROBUSTNESS_SEEDS;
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
                let jobs: Vec<Job> = seeds
                    .clone()
                    .map(|seed| {
                        let mut j = torque_job(sim, g, &controller, seed, spec.clone(), run_s);
                        j.setup.host_stalls = host_stalls.then(|| HostStalls::measured(seed));
                        j
                    })
                    .collect();
                cases.push((name, experiment, host_stalls, jobs));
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
            let jobs: Vec<Job> = seeds
                .clone()
                .enumerate()
                .map(|(i, seed)| {
                    let mut j = template[i % template.len()].clone();
                    j.setup.seed = seed;
                    j.setup.host_stalls = host_stalls.then(|| HostStalls::measured(seed));
                    j
                })
                .collect();
            cases.push((name, experiment, host_stalls, jobs));
        }
    }
    let all: Vec<Job> = cases.iter().flat_map(|c| c.3.iter().cloned()).collect();
    let simulated_time_s = all
        .iter()
        .map(|j| j.setup.duration_s + j.setup.settle_s)
        .sum();
    let results = run_jobs_telling(&all, threads, progress);
    let mut rows = Vec::new();
    let mut at = 0;
    for (controller, experiment, host_stalls, jobs) in &cases {
        let rs = &results[at..at + jobs.len()];
        at += jobs.len();
        let failed: Vec<String> = rs
            .iter()
            .zip(jobs)
            .filter_map(|(r, j)| {
                r.as_ref()
                    .err()
                    .map(|e| format!("seed {}: {e}", j.setup.seed))
            })
            .collect();
        rows.push(RobustnessRow {
            controller: controller.to_string(),
            experiment: experiment.to_string(),
            host_stalls: *host_stalls,
            runs: rs.len(),
            trips: failed.len(),
            first_trip: failed.into_iter().next(),
        });
    }
    let robustness = Robustness {
        first_seed: ROBUSTNESS_FIRST_SEED,
        seeds: ROBUSTNESS_SEEDS,
        rows,
    };
    (robustness, simulated_time_s)
}

/// The traces behind the figures.
pub struct Figures {
    pub position_pd: Vec<Trace>,
    pub position_vs_pid: Vec<Trace>,
    pub torque_constant: Vec<Trace>,
    pub staircase: Trace,
    pub lower_pd: Trace,
    pub lower_vs_pid: Trace,
}

// ---------------------------------------------------------------- metrics

fn deg(rad: f64) -> f64 {
    rad * 180.0 / PI
}

fn metric_err(e: metrics::MetricsError) -> RunError {
    RunError::Target(format!("metric: {e}"))
}

/// A trace as the [`metrics`] module's series: what the station saw of one
/// quantity (the shaft encoder's angle, the transducer's torque, as
/// `loadrig report` reads them from a recording) and the simulator's ground
/// truth at the same instants, `(t_s, value)` in SI.
#[derive(Debug, Clone)]
pub struct TraceSeries {
    pub quantity: Quantity,
    pub measured: Vec<(f64, f64)>,
    pub truth: Vec<(f64, f64)>,
}

impl TraceSeries {
    pub fn of(trace: &Trace, quantity: Quantity) -> Self {
        let pick = |f: fn(&super::Sample) -> f64| -> Vec<(f64, f64)> {
            trace.samples.iter().map(|s| (s.t_s, f(s))).collect()
        };
        let (measured, truth) = match quantity {
            Quantity::Angle => (
                pick(|s| f64::from(s.telemetry.shaft_angle_rad)),
                pick(|s| s.truth.shaft_angle_rad),
            ),
            Quantity::Torque => (
                pick(|s| f64::from(s.telemetry.torque_nm)),
                pick(|s| s.truth.transducer_torque_nm),
            ),
        };
        TraceSeries {
            quantity,
            measured,
            truth,
        }
    }

    pub fn measured(&self) -> Series<'_> {
        Series::new(self.quantity, &self.measured)
    }

    pub fn truth(&self) -> Series<'_> {
        Series::new(self.quantity, &self.truth)
    }
}

/// One level of a trace, measured and true (SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceLevelFigures {
    pub hold: HoldFigures,
    pub hold_true: HoldFigures,
    /// None when the level has no step.
    pub step: Option<StepFigures>,
    pub step_true: Option<StepFigures>,
}

impl TraceLevelFigures {
    /// The true step figures of a level that has a step.
    pub(crate) fn stepped_true(&self) -> Result<StepFigures, RunError> {
        self.step_true
            .ok_or_else(|| RunError::Target("metric: the level has no step".into()))
    }
}

/// The figures of `level` in `trace`: the in-memory side of the pipeline
/// `loadrig report` runs on a recording of the same trace.
pub fn level_figures(
    trace: &Trace,
    quantity: Quantity,
    level: &Level,
    options: &LevelOptions,
) -> Result<TraceLevelFigures, RunError> {
    let s = TraceSeries::of(trace, quantity);
    Ok(TraceLevelFigures {
        hold: metrics::hold_figures(s.measured(), level, options).map_err(metric_err)?,
        hold_true: metrics::hold_figures(s.truth(), level, options).map_err(metric_err)?,
        step: metrics::step_figures(s.measured(), level, options).map_err(metric_err)?,
        step_true: metrics::step_figures(s.truth(), level, options).map_err(metric_err)?,
    })
}

/// A run's last `hold_s` (its hold window as a level over the whole run).
fn run_hold(duration_s: f64, hold_s: f64) -> Span {
    HoldWindow::of(Span::new(0.0, duration_s), hold_s).span
}

/// A position run (Table 2) as a level: the step from 0 at t = 0 to
/// `target_rad`, held to the end of the run, measured over its last
/// [`POSITION_HOLD_S`].
pub(crate) fn position_figures(
    trace: &Trace,
    target_rad: f64,
) -> Result<TraceLevelFigures, RunError> {
    let level = Level {
        target: target_rad,
        span: Span::new(0.0, POSITION_RUN_S),
        step: Some(Step {
            from: 0.0,
            start_s: 0.0,
        }),
    };
    let options = LevelOptions {
        hold_s: POSITION_HOLD_S,
        settling_band: SETTLING_BAND,
    };
    level_figures(trace, Quantity::Angle, &level, &options)
}

/// One position target's row, with its measured and true absolute errors
/// in rad for the controller's summary.
fn position_target(trace: &Trace, target_deg: f64) -> Result<(PositionTarget, f64, f64), RunError> {
    let f = position_figures(trace, target_deg.to_radians())?;
    let step = f.stepped_true()?;
    let peak_torque_nm = trace
        .samples
        .iter()
        .map(|s| s.truth.motor_torque_nm.abs())
        .fold(0.0, f64::max);
    let row = PositionTarget {
        target_deg,
        abs_error_deg: deg(f.hold.abs_error),
        abs_error_true_deg: deg(f.hold_true.abs_error),
        rms_error_deg: deg(f.hold.rms_error),
        settling_time_s: step.settling_time_s,
        overshoot_pct: step.overshoot_pct,
        rise_time_s: step.rise_time_s,
        peak_torque_nm,
    };
    Ok((row, f.hold.abs_error, f.hold_true.abs_error))
}

pub fn position_controller(traces: &[Trace]) -> Result<PositionController, RunError> {
    let rows = traces
        .iter()
        .zip(POSITION_TARGETS_DEG)
        .map(|(t, d)| position_target(t, d))
        .collect::<Result<Vec<_>, _>>()?;
    let summary =
        |abs_rad: Vec<f64>| metrics::error_summary(Quantity::Angle, &abs_rad).map_err(metric_err);
    let measured = summary(rows.iter().map(|r| r.1).collect())?;
    let truth = summary(rows.iter().map(|r| r.2).collect())?;
    Ok(PositionController {
        per_target: rows.into_iter().map(|r| r.0).collect(),
        mean_error_deg: deg(measured.mean_abs_error),
        mean_error_true_deg: deg(truth.mean_abs_error),
        relative_error_pct: measured.relative_error_pct,
    })
}

/// Metrics of the torque hold between `start_s` (the step from `from_nm`,
/// its ramp included) and `end_s`, over its last `hold_s` (its last third
/// if it lasts less than `2 · hold_s`; see [`metrics`]).
pub fn torque_hold(
    trace: &Trace,
    seed: u64,
    start_s: f64,
    end_s: f64,
    hold_s: f64,
    from_nm: f64,
    target_nm: f64,
) -> Result<TorqueHold, RunError> {
    Ok(torque_hold_figures(trace, seed, start_s, end_s, hold_s, from_nm, target_nm)?.0)
}

/// [`torque_hold`] and the true step figures behind it.
fn torque_hold_figures(
    trace: &Trace,
    seed: u64,
    start_s: f64,
    end_s: f64,
    hold_s: f64,
    from_nm: f64,
    target_nm: f64,
) -> Result<(TorqueHold, StepFigures), RunError> {
    let level = Level {
        target: target_nm,
        span: Span::new(start_s, end_s),
        step: Some(Step {
            from: from_nm,
            start_s,
        }),
    };
    let options = LevelOptions {
        hold_s,
        settling_band: SETTLING_BAND,
    };
    let f = level_figures(trace, Quantity::Torque, &level, &options)?;
    let step = f.stepped_true()?;
    let hold = TorqueHold {
        seed,
        target_nm,
        real_nm: f.hold.mean,
        abs_error_nm: f.hold.abs_error,
        real_true_nm: f.hold_true.mean,
        abs_error_true_nm: f.hold_true.abs_error,
        rms_error_nm: f.hold.rms_error,
        rms_error_true_nm: f.hold_true.rms_error,
        settling_time_s: step.settling_time_s,
        overshoot_true_nm: step.overshoot,
    };
    Ok((hold, step))
}

pub(crate) fn constant_hold(trace: &Trace, seed: u64) -> Result<TorqueHold, RunError> {
    torque_hold(
        trace,
        seed,
        0.0,
        TORQUE_RUN_S,
        TORQUE_HOLD_S,
        0.0,
        TORQUE_CONSTANT_NM,
    )
}

/// The mean true value of `quantity` over the last `hold_s` of a run of
/// `duration_s`.
fn mean_true_over_hold(
    trace: &Trace,
    quantity: Quantity,
    duration_s: f64,
    hold_s: f64,
) -> Result<f64, RunError> {
    let s = TraceSeries::of(trace, quantity);
    metrics::mean(s.truth(), run_hold(duration_s, hold_s)).map_err(metric_err)
}

/// The rig with the device's other lower-loop strategy.
pub fn other_strategy(sim: &SimConfig) -> SimConfig {
    let mut s = sim.clone();
    s.device.lower_loop = match sim.device.lower_loop {
        LowerLoopSetting::MotorPd => LowerLoopSetting::Cascade,
        LowerLoopSetting::Cascade => LowerLoopSetting::MotorPd,
    };
    s
}

/// The resolution floors of the rig's fields and sensors.
pub fn floors(sim: &SimConfig) -> Floors {
    let lim = sim.driver.limits();
    let c = &sim.rig.coupling;
    let k = 1.0 / (1.0 / c.transducer_stiffness_nm_per_rad + 1.0 / c.coupling_stiffness_nm_per_rad);
    let p_lsb = f64::from(lim.p_rad.lsb(loadrig_sim::mit::POSITION_BITS))
        / f64::from(sim.device.motor_gear);
    let count_rad = 2.0 * PI / f64::from(sim.rig.shaft.encoder_counts_per_rev);
    let ts = &sim.rig.torque_sensor;
    Floors {
        position_command_lsb_deg: deg(p_lsb),
        position_command_lsb_twist_nm: p_lsb * k,
        torque_command_lsb_nm: f64::from(lim.t_nm.lsb(loadrig_sim::mit::TORQUE_BITS)),
        velocity_lsb_rad_s: f64::from(lim.v_rad_s.lsb(loadrig_sim::mit::VELOCITY_BITS)),
        shaft_encoder_count_deg: deg(count_rad),
        shaft_encoder_count_twist_nm: count_rad * k,
        transducer_lsb_nm: 2.0 * ts.range_nm / f64::from(1u32 << ts.adc_bits),
    }
}

/// The hold-ripple runs: each position controller to the first target,
/// clutch not mounted and mounted (released).
fn hold_ripple_jobs(sim: &SimConfig, g: &GainSets) -> Vec<(String, bool, Job)> {
    let j = sim.rig.clutch.rotor_inertia_kg_m2;
    hold_jobs(sim, g, &[POSITION_TARGETS_DEG[0]], &[(false, j), (true, j)])
}

/// The hold spread's clutch cases: not mounted, mounted with the rig's
/// rotor inertia, and mounted with each end of
/// [`CLUTCH_ROTOR_INERTIA_RANGE_KG_M2`].
fn hold_spread_cases(sim: &SimConfig) -> Vec<(bool, f64)> {
    let j = sim.rig.clutch.rotor_inertia_kg_m2;
    let mut cases = vec![(false, j), (true, j)];
    cases.extend(CLUTCH_ROTOR_INERTIA_RANGE_KG_M2.iter().map(|&e| (true, e)));
    cases
}

/// Each position controller in each clutch case (mounted or not, the
/// clutch rotor's inertia), stepping to each target in turn.
fn hold_jobs(
    sim: &SimConfig,
    g: &GainSets,
    targets_deg: &[f64],
    cases: &[(bool, f64)],
) -> Vec<(String, bool, Job)> {
    let mut out = Vec::new();
    for (name, c) in [("PD", &g.pd), ("VS-PID", &g.vs_pid)] {
        let template = position_jobs(sim, c).swap_remove(0);
        for &(mounted, inertia_kg_m2) in cases {
            for &d in targets_deg {
                let mut j = template.clone();
                j.setup.sim.rig.clutch.mounted = mounted;
                j.setup.sim.rig.clutch.rotor_inertia_kg_m2 = inertia_kg_m2;
                j.target = TargetSpec::AngleStep {
                    to_rad: d.to_radians(),
                };
                out.push((name.to_string(), mounted, j));
            }
        }
    }
    out
}

/// Torque per radian of shaft error that a position loop's proportional
/// action gives at rest (None for a loop that is not on the PC).
pub fn proportional_stiffness_nm_per_rad(c: &ChainConfig) -> Option<f64> {
    match &c.lower {
        loadrig_control::LowerConfig::Pd(p) => Some(p.kp_nm_per_rad),
        loadrig_control::LowerConfig::VsPid(v) => Some(v.outer_kp_per_s * v.inner_kp_nm_s_per_rad),
        loadrig_control::LowerConfig::Device(_) => None,
    }
}

/// The spread's figures for one controller and configuration from its
/// runs, in target order.
fn hold_spread(
    jobs: &[(String, bool, Job)],
    runs: &[Result<Trace, RunError>],
) -> Result<HoldSpread, RunError> {
    let (name, mounted, first) = jobs
        .first()
        .ok_or_else(|| RunError::Target("no hold runs".into()))?;
    let sim = &first.setup.sim;
    let friction = sim.rig.effective_motor_friction();
    let hold_nm = friction.stiction_nm + sim.rig.friction.shaft.stiction_nm;
    let count_rad = 2.0 * PI / f64::from(sim.rig.shaft.encoder_counts_per_rev);
    let dead_zone_counts = proportional_stiffness_nm_per_rad(&first.controller)
        .map_or(f64::NAN, |k| hold_nm / k / count_rad);
    // Each finished run's hold; the runs the device stopped are counted.
    let mut holds = Vec::with_capacity(jobs.len());
    let (mut trips, mut first_trip) = (0, None);
    for ((_, _, job), r) in jobs.iter().zip(runs) {
        match r {
            Ok(t) => {
                holds.push(
                    hold_ripple(name, *mounted, job, t).map_err(|e| RunError::Job {
                        job: job.describe(),
                        source: Box::new(metric_err(e)),
                    })?,
                )
            }
            Err(e) => {
                trips += 1;
                first_trip.get_or_insert_with(|| format!("{}: {e}", job.describe()));
            }
        }
    }
    // The first of the largest deviations.
    let worst = holds.iter().reduce(|a, b| {
        if b.shaft_max_dev_counts > a.shaft_max_dev_counts {
            b
        } else {
            a
        }
    });
    let mut devs: Vec<f64> = holds.iter().map(|h| h.shaft_max_dev_counts).collect();
    devs.sort_by(f64::total_cmp);
    let largest = |f: fn(&HoldRipple) -> f64| holds.iter().map(f).fold(0.0, f64::max);
    Ok(HoldSpread {
        controller: name.clone(),
        clutch_mounted: *mounted,
        clutch_rotor_inertia_kg_m2: mounted.then_some(sim.rig.clutch.rotor_inertia_kg_m2),
        targets: jobs.len(),
        trips,
        first_trip,
        targets_over_one_count: devs.iter().filter(|&&d| d > 1.0).count(),
        shaft_median_dev_counts: devs.get(devs.len() / 2).copied().unwrap_or(f64::NAN),
        shaft_max_dev_counts: worst.map_or(f64::NAN, |h| h.shaft_max_dev_counts),
        worst_target_deg: worst.map_or(f64::NAN, |h| h.target_deg),
        torque_rms_max_nm: largest(|h| h.torque_rms_nm),
        torque_rms_true_max_nm: largest(|h| h.torque_rms_true_nm),
        dead_zone_counts,
    })
}

/// How quiet a position controller holds its target over the run's last
/// [`POSITION_HOLD_S`].
fn hold_ripple(
    name: &str,
    mounted: bool,
    job: &Job,
    trace: &Trace,
) -> Result<HoldRipple, metrics::MetricsError> {
    let target_rad = match job.target {
        TargetSpec::AngleStep { to_rad } => to_rad,
        TargetSpec::TorqueLevels { .. } => f64::NAN,
    };
    let hold = run_hold(job.setup.duration_s, POSITION_HOLD_S);
    let torque = TraceSeries::of(trace, Quantity::Torque);
    let angle = TraceSeries::of(trace, Quantity::Angle);
    let count_rad = 2.0 * PI / f64::from(job.setup.sim.rig.shaft.encoder_counts_per_rev);
    Ok(HoldRipple {
        controller: name.to_string(),
        clutch_mounted: mounted,
        target_deg: deg(target_rad),
        torque_rms_nm: metrics::ripple_rms(torque.measured(), hold)?,
        torque_rms_true_nm: metrics::ripple_rms(torque.truth(), hold)?,
        shaft_max_dev_counts: metrics::max_deviation(angle.truth(), target_rad, hold)? / count_rad,
    })
}

/// Table 3 and 4 figures of the ARC over the device servo from its runs
/// (the three constant runs, then the staircase).
fn strategy_result(strategy: LowerLoopSetting, runs: &[Result<Trace, RunError>]) -> StrategyResult {
    let mut out = StrategyResult {
        lower_loop_strategy: strategy.as_str().to_string(),
        constant_mean_error_nm: None,
        constant_mean_error_true_nm: None,
        constant_rms_error_true_nm: None,
        staircase_max_abs_error_nm: None,
        staircase_max_abs_error_true_nm: None,
        trip: None,
    };
    let holds: Result<Vec<TorqueHold>, RunError> = runs[..TORQUE_SEEDS.len()]
        .iter()
        .zip(TORQUE_SEEDS)
        .map(|(r, seed)| {
            r.as_ref()
                .map_err(|e| RunError::Target(format!("seed {seed}: {e}")))
                .and_then(|t| constant_hold(t, seed))
        })
        .collect();
    let avg = |v: &[TorqueHold], f: fn(&TorqueHold) -> f64| {
        metrics::mean_of(&v.iter().map(f).collect::<Vec<_>>()).ok()
    };
    match holds {
        Ok(h) => {
            out.constant_mean_error_nm = avg(&h, |x| x.abs_error_nm);
            out.constant_mean_error_true_nm = avg(&h, |x| x.abs_error_true_nm);
            out.constant_rms_error_true_nm = avg(&h, |x| x.rms_error_true_nm);
        }
        Err(e) => out.trip = Some(format!("constant 10 N·m, {e}")),
    }
    match &runs[TORQUE_SEEDS.len()] {
        Ok(t) => match staircase(t) {
            Ok(st) => {
                out.staircase_max_abs_error_nm = Some(st.max_abs_error_nm);
                out.staircase_max_abs_error_true_nm = Some(st.max_abs_error_true_nm);
            }
            Err(e) => {
                out.trip.get_or_insert(format!("staircase metrics: {e}"));
            }
        },
        Err(e) => {
            out.trip.get_or_insert(format!("staircase, seed 1: {e}"));
        }
    }
    out
}

/// The constant runs and the staircase of the ARC over the device servo.
fn device_servo_jobs(sim: &SimConfig, g: &GainSets) -> Vec<Job> {
    let mut jobs: Vec<Job> = TORQUE_SEEDS
        .iter()
        .map(|&seed| torque_job(sim, g, &g.arc, seed, constant_spec(), TORQUE_RUN_S))
        .collect();
    let (stair_spec, stair_s) = stair_spec();
    jobs.push(torque_job(sim, g, &g.arc, 1, stair_spec, stair_s));
    jobs
}

// ---------------------------------------------------------------- the runs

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

/// Table 4's figures from a staircase run (seed 1).
pub(crate) fn staircase(trace: &Trace) -> Result<TorqueStaircase, RunError> {
    let mut steps = Vec::new();
    let mut true_steps = Vec::new();
    for (i, &level) in STAIRCASE_NM.iter().enumerate() {
        let from = if i == 0 { 0.0 } else { STAIRCASE_NM[i - 1] };
        let start = i as f64 * STAIR_STEP_S;
        let (hold, step) = torque_hold_figures(
            trace,
            1,
            start,
            start + STAIR_STEP_S,
            STAIR_HOLD_S,
            from,
            level,
        )?;
        steps.push(hold);
        true_steps.push(step);
    }
    let summary = |f: fn(&TorqueHold) -> f64| {
        let abs: Vec<f64> = steps.iter().map(f).collect();
        metrics::error_summary(Quantity::Torque, &abs).map_err(metric_err)
    };
    let measured = summary(|s| s.abs_error_nm)?;
    let truth = summary(|s| s.abs_error_true_nm)?;
    let true_steps = metrics::step_summary(&true_steps);
    Ok(TorqueStaircase {
        max_abs_error_nm: measured.max_abs_error,
        max_abs_error_true_nm: truth.max_abs_error,
        max_settling_time_s: true_steps.max_settling_time_s,
        max_overshoot_true_nm: true_steps.max_overshoot,
        steps,
    })
}

/// Table 4's target (the paper's staircase, slewed) and its length, s.
pub fn stair_spec() -> (TargetSpec, f64) {
    (
        TargetSpec::TorqueLevels {
            levels_nm: STAIRCASE_NM.to_vec(),
            step_s: STAIR_STEP_S,
        },
        STAIR_STEP_S * STAIRCASE_NM.len() as f64,
    )
}

pub fn constant_spec() -> TargetSpec {
    TargetSpec::TorqueLevels {
        levels_nm: vec![TORQUE_CONSTANT_NM],
        step_s: TORQUE_RUN_S,
    }
}

fn fine(sim: &SimConfig, factor: u32) -> SimConfig {
    let mut s = sim.clone();
    s.rig.simulation.step_s /= f64::from(factor);
    // The simulated driver runs its PD once per physics step.
    s.driver.loop_rate_hz *= factor;
    s
}

/// Run every experiment.
pub fn reproduce(opts: &Options) -> Result<(Reproduction, Figures), RunError> {
    let started = Instant::now();
    let g = &opts.gains;
    let sim = &opts.sim;
    let mut jobs: Vec<Job> = Vec::new();
    let mut push = |js: Vec<Job>| {
        let start = jobs.len();
        jobs.extend(js);
        start..jobs.len()
    };
    let pd = push(position_jobs(sim, &g.pd));
    let vs = push(position_jobs(sim, &g.vs_pid));
    let mut sweep = Vec::new();
    for &scale in &STICTION_SCALES[1..] {
        let mut s = sim.clone();
        s.rig = s.rig.with_stiction_scale(scale);
        sweep.push((
            scale,
            push(position_jobs(&s, &g.pd)),
            push(position_jobs(&s, &g.vs_pid)),
        ));
    }
    // Tables 3 and 4: the constant runs, then the staircase.
    let device_servo = push(device_servo_jobs(sim, g));
    let constant = device_servo.start..device_servo.end - 1;
    let stair = device_servo.end - 1..device_servo.end;
    let lower = push(vec![
        torque_job(
            sim,
            g,
            &g.arc_over(&g.arc_pd),
            1,
            constant_spec(),
            TORQUE_RUN_S,
        ),
        torque_job(
            sim,
            g,
            &g.arc_over(&g.arc_vs_pid),
            1,
            constant_spec(),
            TORQUE_RUN_S,
        ),
    ]);
    let fine_sim = fine(sim, opts.fine_factor);
    let fine_pd = push(position_jobs(&fine_sim, &g.pd));
    let fine_vs = push(position_jobs(&fine_sim, &g.vs_pid));
    let fine_torque = push(vec![torque_job(
        &fine_sim,
        g,
        &g.arc,
        1,
        constant_spec(),
        TORQUE_RUN_S,
    )]);

    let simulated_time_s: f64 = jobs
        .iter()
        .map(|j| {
            (j.setup.duration_s + j.setup.settle_s) * j.setup.sim.rig.simulation.step_s.recip()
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
    let results = run_jobs_telling(&jobs, opts.threads, &tell("experiments"));
    let mut traces = Vec::with_capacity(results.len());
    for (r, job) in results.into_iter().zip(&jobs) {
        traces.push(r.map_err(|e| RunError::Job {
            job: job.describe(),
            source: Box::new(e),
        })?);
    }
    let take = |r: std::ops::Range<usize>| traces[r].to_vec();

    let pd_res = position_controller(&take(pd.clone()))?;
    let vs_res = position_controller(&take(vs.clone()))?;
    let mut friction_sweep = vec![FrictionRow {
        stiction_scale: 1.0,
        stiction_nm: sim.rig.effective_motor_friction().stiction_nm,
        pd_mean_error_deg: pd_res.mean_error_deg,
        vs_pid_mean_error_deg: vs_res.mean_error_deg,
        pd_mean_error_true_deg: pd_res.mean_error_true_deg,
        vs_pid_mean_error_true_deg: vs_res.mean_error_true_deg,
    }];
    for (scale, p, v) in &sweep {
        let pr = position_controller(&take(p.clone()))?;
        let vr = position_controller(&take(v.clone()))?;
        friction_sweep.push(FrictionRow {
            stiction_scale: *scale,
            stiction_nm: sim
                .rig
                .clone()
                .with_stiction_scale(*scale)
                .effective_motor_friction()
                .stiction_nm,
            pd_mean_error_deg: pr.mean_error_deg,
            vs_pid_mean_error_deg: vr.mean_error_deg,
            pd_mean_error_true_deg: pr.mean_error_true_deg,
            vs_pid_mean_error_true_deg: vr.mean_error_true_deg,
        });
    }

    let runs = constant
        .clone()
        .zip(TORQUE_SEEDS)
        .map(|(i, seed)| constant_hold(&traces[i], seed))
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

    let torque_staircase = staircase(&traces[stair.start])?;

    let torque_lower_loop = TorqueLowerLoop {
        device: constant_hold(&traces[constant.start], 1)?,
        pd: constant_hold(&traces[lower.start], 1)?,
        vs_pid: constant_hold(&traces[lower.start + 1], 1)?,
    };

    // Step independence: the same runs with a ten times finer physics step.
    let mut rows = Vec::new();
    let mut max_angle = 0.0_f64;
    let mut max_torque = 0.0_f64;
    for (name, coarse, finer) in [("PD", pd.clone(), fine_pd), ("VS-PID", vs.clone(), fine_vs)] {
        for ((c, f), d) in coarse.zip(finer).zip(POSITION_TARGETS_DEG) {
            let mean_deg = |i: usize| {
                let d = jobs[i].setup.duration_s;
                mean_true_over_hold(&traces[i], Quantity::Angle, d, POSITION_HOLD_S).map(deg)
            };
            let a = mean_deg(c)?;
            let b = mean_deg(f)?;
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
    let mean_nm = |i: usize| {
        let d = jobs[i].setup.duration_s;
        mean_true_over_hold(&traces[i], Quantity::Torque, d, TORQUE_HOLD_S)
    };
    let a = mean_nm(constant.start)?;
    let b = mean_nm(fine_torque.start)?;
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

    // The hold ripple and the other lower-loop strategy: runs that may stop
    // the drive without stopping the reproduction (a finding, reported).
    let ripple_jobs = hold_ripple_jobs(sim, g);
    let spread_jobs = hold_jobs(sim, g, &hold_spread_targets_deg(), &hold_spread_cases(sim));
    let other = other_strategy(sim);
    let mut extra: Vec<Job> = ripple_jobs.iter().map(|(_, _, j)| j.clone()).collect();
    extra.extend(spread_jobs.iter().map(|(_, _, j)| j.clone()));
    extra.extend(device_servo_jobs(&other, g));
    let extra_time_s: f64 = extra
        .iter()
        .map(|j| j.setup.duration_s + j.setup.settle_s)
        .sum();
    let extra_results = run_jobs_telling(
        &extra,
        opts.threads,
        &tell("hold ripple, hold spread and cascade"),
    );
    let mut hold_ripples = Vec::new();
    for ((name, mounted, job), r) in ripple_jobs.iter().zip(&extra_results) {
        match r {
            Ok(t) => hold_ripples.push(hold_ripple(name, *mounted, job, t).map_err(|e| {
                RunError::Job {
                    job: job.describe(),
                    source: Box::new(metric_err(e)),
                }
            })?),
            Err(e) => {
                return Err(RunError::Job {
                    job: job.describe(),
                    source: Box::new(RunError::Target(e.to_string())),
                });
            }
        }
    }
    let spread_runs = &extra_results[ripple_jobs.len()..ripple_jobs.len() + spread_jobs.len()];
    let hold_spreads = spread_jobs
        .chunks(HOLD_SPREAD_TARGETS)
        .zip(spread_runs.chunks(HOLD_SPREAD_TARGETS))
        .map(|(j, r)| hold_spread(j, r))
        .collect::<Result<Vec<_>, _>>()?;
    let main_runs: Vec<Result<Trace, RunError>> = constant
        .clone()
        .chain(stair.clone())
        .map(|i| Ok(traces[i].clone()))
        .collect();
    let precision_jobs = super::precision::jobs(sim, g);
    let precision_time_s: f64 = precision_jobs
        .iter()
        .map(|j| j.setup.duration_s + j.setup.settle_s)
        .sum();
    let precision_results = run_jobs_telling(&precision_jobs, opts.threads, &tell("precision"));
    let precision = super::precision::precision(sim, g, &precision_results, &traces[stair.start])?;
    let mut strategies = vec![
        strategy_result(sim.device.lower_loop, &main_runs),
        strategy_result(
            other.device.lower_loop,
            &extra_results[ripple_jobs.len() + spread_jobs.len()..],
        ),
    ];
    strategies.sort_by(|a, b| a.lower_loop_strategy.cmp(&b.lower_loop_strategy));

    let figures = Figures {
        position_pd: take(pd),
        position_vs_pid: take(vs),
        torque_constant: take(constant),
        staircase: traces[stair.start].clone(),
        lower_pd: traces[lower.start].clone(),
        lower_vs_pid: traces[lower.start + 1].clone(),
    };
    Ok((
        Reproduction {
            lower_loop_strategy: sim.device.lower_loop.as_str().to_string(),
            floors: floors(sim),
            hold_ripple: hold_ripples,
            hold_spread: hold_spreads,
            device_servo_strategies: strategies,
            position: PositionResults {
                pd: pd_res,
                vs_pid: vs_res,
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
