//! What the paper's experiments are: their targets, times, seeds and
//! clutch settings, the paper's own numbers, and the targets over time.

use loadrig_control::{MotionLimits, MotionPlan, Reference, Target};
use loadrig_sim::{LowerLoopSetting, SimConfig};

use super::super::harness::RunError;
use loadrig_analysis::metrics;

pub use loadrig_session::{POSITION_LIMITS, TORQUE_SLEW_NM_PER_S};

/// Position steps of the paper's Table 2, degrees.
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
/// The hold spread's first target: position steps from 0 to 5°, 15°, ...,
/// 345° (35 targets), none of them a paper target (100, 200, 300°) or a
/// tuning target (50, 130, 170, 250, 330°). Where a position loop stops
/// within its dead zone depends on the approach, so one target cannot show
/// whether it holds within one encoder count.
pub const HOLD_SPREAD_FIRST_DEG: f64 = 5.0;
/// The step between two targets of the hold spread, degrees.
pub const HOLD_SPREAD_STEP_DEG: f64 = 10.0;
/// The number of targets of the hold spread.
pub const HOLD_SPREAD_TARGETS: usize = 35;

/// Rotor inertias of 20-35 N·m powder clutches in catalogues, the ends of
/// the range `configs/rig/ht04.toml` quotes for its 2e-3 kg·m² estimate:
/// the hold spread is also run at both, because the bench's own clutch has
/// not been measured.
pub const CLUTCH_ROTOR_INERTIA_RANGE_KG_M2: [f64; 2] = [1.0e-3, 1.3e-2];

/// Held-out seeds of the robustness check (the sweep uses 7-22, the
/// experiments 1-3): the first one.
pub const ROBUSTNESS_FIRST_SEED: u64 = 23;
/// How many held-out seeds the robustness check runs.
pub const ROBUSTNESS_SEEDS: u64 = 40;

/// Settling band: ±2 % of the step height.
pub const SETTLING_BAND: f64 = metrics::DEFAULT_SETTLING_BAND;

/// The hold spread's targets, degrees.
pub fn hold_spread_targets_deg() -> Vec<f64> {
    (0..HOLD_SPREAD_TARGETS)
        .map(|k| HOLD_SPREAD_FIRST_DEG + HOLD_SPREAD_STEP_DEG * k as f64)
        .collect()
}

/// The paper's numbers, printed beside ours.
pub mod paper_figures {
    /// Table 2: PD's absolute error at 100, 200 and 300°, degrees.
    pub const PD_ABS_ERROR_DEG: [f64; 3] = [8.330, 1.367, 3.984];
    /// Table 2: VS-PID's absolute error at 100, 200 and 300°, degrees.
    pub const VS_PID_ABS_ERROR_DEG: [f64; 3] = [0.244, 0.127, 0.322];
    /// Table 2: PD's mean absolute error, degrees.
    pub const PD_MEAN_DEG: f64 = 4.560;
    /// Table 2: VS-PID's mean absolute error, degrees.
    pub const VS_PID_MEAN_DEG: f64 = 0.231;
    /// Table 2: PD's relative error, %.
    pub const PD_RELATIVE_PCT: f64 = 1.267;
    /// Table 2: VS-PID's relative error, %.
    pub const VS_PID_RELATIVE_PCT: f64 = 0.064;
    /// Table 3: the torque measured in each of the three runs, N·m.
    pub const TORQUE_REAL_NM: [f64; 3] = [10.0, 10.01, 10.0];
    /// Table 3: the mean absolute error, N·m.
    pub const TORQUE_MEAN_ERROR_NM: f64 = 0.003;
    /// Table 3: the relative error, %.
    pub const TORQUE_RELATIVE_PCT: f64 = 0.013;
    /// Table 4: the largest error of the staircase, N·m.
    pub const STAIRCASE_MAX_ERROR_NM: f64 = 0.01;
}

/// How the target evolves in one run.
#[derive(Debug, Clone)]
pub enum TargetSpec {
    /// A position step from 0 along the trapezoidal profile.
    AngleStep {
        /// Where the step ends, rad.
        to_rad: f64,
    },
    /// Torque levels, each held for `step_s`, the change between two levels
    /// slew-limited to [`TORQUE_SLEW_NM_PER_S`] (from 0 N·m at t = 0).
    TorqueLevels {
        /// The levels in turn, N·m.
        levels_nm: Vec<f64>,
        /// Time at each level, s.
        step_s: f64,
    },
}

impl TargetSpec {
    /// The target at each time of the run.
    pub(crate) fn target_fn(&self) -> Result<Box<dyn Fn(f64) -> Target + Send>, RunError> {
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

/// Table 3's target: [`TORQUE_CONSTANT_NM`] for the whole run.
pub fn constant_spec() -> TargetSpec {
    TargetSpec::TorqueLevels {
        levels_nm: vec![TORQUE_CONSTANT_NM],
        step_s: TORQUE_RUN_S,
    }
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

/// The rig with a physics step `factor` times finer (the step-independence
/// check).
pub(crate) fn fine(sim: &SimConfig, factor: u32) -> SimConfig {
    let mut s = sim.clone();
    s.rig.simulation.step_s /= f64::from(factor);
    // The simulated driver runs its PD once per physics step.
    s.driver.loop_rate_hz *= factor;
    s
}
