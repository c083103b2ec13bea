//! What `loadrig reproduce` reports ([`Reproduction`], serialized as its
//! JSON) and the traces behind the plots ([`Figures`]). Angles in degrees,
//! torques in N·m; a `_true` figure is the simulator's ground truth, the
//! others what the station measured.

use serde::Serialize;

use super::super::harness::Trace;

/// One position target.
#[derive(Debug, Clone, Serialize)]
pub struct PositionTarget {
    /// The target, degrees.
    pub target_deg: f64,
    /// |mean error| over the hold window, measured, degrees.
    pub abs_error_deg: f64,
    /// |mean error| over the hold window, true, degrees.
    pub abs_error_true_deg: f64,
    /// RMS error over the hold window, measured, degrees.
    pub rms_error_deg: f64,
    /// Settling time of the true angle (None: never settled), s.
    pub settling_time_s: Option<f64>,
    /// Overshoot of the true angle, % of the step.
    pub overshoot_pct: f64,
    /// 10-90 % rise time of the true angle, s.
    pub rise_time_s: Option<f64>,
    /// Largest |true motor torque| of the run, N·m.
    pub peak_torque_nm: f64,
}

/// One position controller over the three targets.
#[derive(Debug, Clone, Serialize)]
pub struct PositionController {
    /// One row per target of [`POSITION_TARGETS_DEG`](super::POSITION_TARGETS_DEG).
    pub per_target: Vec<PositionTarget>,
    /// Mean of the measured absolute errors, degrees.
    pub mean_error_deg: f64,
    /// Mean of the true absolute errors, degrees.
    pub mean_error_true_deg: f64,
    /// The measured mean error over the range (360°), %.
    pub relative_error_pct: f64,
}

/// One row of the friction sweep.
#[derive(Debug, Clone, Serialize)]
pub struct FrictionRow {
    /// The factor on the motor side's stiction and Coulomb friction.
    pub stiction_scale: f64,
    /// The motor side's stiction at that scale, N·m.
    pub stiction_nm: f64,
    /// PD's mean measured error, degrees.
    pub pd_mean_error_deg: f64,
    /// VS-PID's mean measured error, degrees.
    pub vs_pid_mean_error_deg: f64,
    /// PD's mean true error, degrees.
    pub pd_mean_error_true_deg: f64,
    /// VS-PID's mean true error, degrees.
    pub vs_pid_mean_error_true_deg: f64,
}

/// Table 2 and the friction sweep.
#[derive(Debug, Clone, Serialize)]
pub struct PositionResults {
    /// The conventional PD.
    pub pd: PositionController,
    /// The velocity-sensitive PID.
    pub vs_pid: PositionController,
    /// Beyond the paper: the friction-compensated loop
    /// (`loadrig_control::fc`) on the same runs.
    pub fc: PositionController,
    /// Both at each of [`STICTION_SCALES`](super::STICTION_SCALES).
    pub friction_sweep: Vec<FrictionRow>,
}

/// One torque hold (a constant run, or one staircase level).
#[derive(Debug, Clone, Serialize)]
pub struct TorqueHold {
    /// The run's seed.
    pub seed: u64,
    /// The level, N·m.
    pub target_nm: f64,
    /// Mean measured torque over the hold window.
    pub real_nm: f64,
    /// |target − mean measured torque| over the hold window, N·m.
    pub abs_error_nm: f64,
    /// Mean true transducer torque over the hold window, N·m.
    pub real_true_nm: f64,
    /// |target − mean true torque| over the hold window, N·m.
    pub abs_error_true_nm: f64,
    /// RMS of the measured error over the hold window, N·m.
    pub rms_error_nm: f64,
    /// RMS of the true error over the hold window, N·m.
    pub rms_error_true_nm: f64,
    /// Settling time of the true torque from the start of the ramp (None:
    /// never settled), s.
    pub settling_time_s: Option<f64>,
    /// Largest true excursion beyond the level, N·m.
    pub overshoot_true_nm: f64,
}

/// Table 3: the constant 10 N·m over three seeds.
#[derive(Debug, Clone, Serialize)]
pub struct TorqueConstant {
    /// One hold per seed of [`TORQUE_SEEDS`](super::TORQUE_SEEDS).
    pub runs: Vec<TorqueHold>,
    /// Mean of the measured absolute errors, N·m.
    pub mean_error_nm: f64,
    /// Mean of the true absolute errors, N·m.
    pub mean_error_true_nm: f64,
    /// The measured mean error over the range (25 N·m), %.
    pub relative_error_pct: f64,
}

/// Table 4: load adding and shedding.
#[derive(Debug, Clone, Serialize)]
pub struct TorqueStaircase {
    /// One hold per level of [`STAIRCASE_NM`](super::STAIRCASE_NM).
    pub steps: Vec<TorqueHold>,
    /// Largest measured absolute error, N·m.
    pub max_abs_error_nm: f64,
    /// Largest true absolute error, N·m.
    pub max_abs_error_true_nm: f64,
    /// Longest true settling time (None: a level never settled), s.
    pub max_settling_time_s: Option<f64>,
    /// Largest true overshoot, N·m.
    pub max_overshoot_true_nm: f64,
}

/// Figure 15: the constant 10 N·m with the ARC over each lower loop.
#[derive(Debug, Clone, Serialize)]
pub struct TorqueLowerLoop {
    /// Over the device's servo (seed 1 of Table 3).
    pub device: TorqueHold,
    /// Over PD on the PC.
    pub pd: TorqueHold,
    /// Over VS-PID on the PC.
    pub vs_pid: TorqueHold,
}

/// One run of the step-independence check at both physics steps.
#[derive(Debug, Clone, Serialize)]
pub struct StepCheckRow {
    /// Which run ("PD 100°", "ARC 10 N·m", ...).
    pub experiment: String,
    /// Mean true angle over the hold, default step (position runs), degrees.
    pub angle_default_deg: Option<f64>,
    /// The same with the finer step, degrees.
    pub angle_fine_deg: Option<f64>,
    /// Mean true torque over the hold, default step (torque runs), N·m.
    pub torque_default_nm: Option<f64>,
    /// The same with the finer step, N·m.
    pub torque_fine_nm: Option<f64>,
}

/// The runs again with a finer physics step: how much the figures depend
/// on the step.
#[derive(Debug, Clone, Serialize)]
pub struct PhysicsStepCheck {
    /// The divisor of the physics step.
    pub fine_factor: u32,
    /// The rig file's physics step, s.
    pub default_step_s: f64,
    /// One shaft encoder count, degrees.
    pub encoder_count_deg: f64,
    /// Largest difference of the angle rows, degrees.
    pub max_angle_diff_deg: f64,
    /// Largest difference of the torque rows, N·m.
    pub max_torque_diff_nm: f64,
    /// One row per run.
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
    /// "PD" or "VS-PID".
    pub controller: String,
    /// The clutch mounted (released: its rotor rides on the shaft, as on
    /// the live rig) or not (the paper's position tests).
    pub clutch_mounted: bool,
    /// The target, degrees.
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
/// ([`hold_spread_targets_deg`](super::hold_spread_targets_deg)) in one
/// clutch configuration.
#[derive(Debug, Clone, Serialize)]
pub struct HoldSpread {
    /// "PD" or "VS-PID".
    pub controller: String,
    /// The clutch mounted (released) or not.
    pub clutch_mounted: bool,
    /// The clutch rotor's inertia on the shaft (None when not mounted).
    pub clutch_rotor_inertia_kg_m2: Option<f64>,
    /// Runs (one per target).
    pub targets: usize,
    /// Runs the device stopped (not counted below).
    pub trips: usize,
    /// The first stopped run's job and reason.
    pub first_trip: Option<String>,
    /// Targets where the true shaft strayed more than one encoder count from
    /// the target in the last second.
    pub targets_over_one_count: usize,
    /// Median of each run's largest deviation, counts.
    pub shaft_median_dev_counts: f64,
    /// Largest of each run's largest deviation, counts.
    pub shaft_max_dev_counts: f64,
    /// The target of the largest deviation.
    pub worst_target_deg: f64,
    /// Largest torque ripple (RMS about the mean) of any run, measured.
    pub torque_rms_max_nm: f64,
    /// Largest torque ripple of any run, true.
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
    /// The same, true.
    pub constant_mean_error_true_nm: Option<f64>,
    /// Mean of the runs' true RMS errors.
    pub constant_rms_error_true_nm: Option<f64>,
    /// Table 4: the staircase's largest hold error.
    pub staircase_max_abs_error_nm: Option<f64>,
    /// The same, true.
    pub staircase_max_abs_error_true_nm: Option<f64>,
    /// Why a run stopped, if one did.
    pub trip: Option<String>,
}

/// Drive trips of the experiments over seeds that neither the experiments
/// nor the gain sweep used, with a prompt host and with the host stalls
/// measured on a development machine: whether a loop rings up (where the
/// teeth meet after a hold at 0 N·m, or after a late set point) depends on
/// the noise and the stalls, so one run per experiment cannot show it.
#[derive(Debug, Clone, Serialize)]
pub struct Robustness {
    /// The first held-out seed.
    pub first_seed: u64,
    /// How many seeds each row ran.
    pub seeds: u64,
    /// One row per controller, experiment and host.
    pub rows: Vec<RobustnessRow>,
}

/// One controller on one experiment over [`Robustness::seeds`] seeds.
#[derive(Debug, Clone, Serialize)]
pub struct RobustnessRow {
    /// The controller ("ARC / device servo", "PD", ...).
    pub controller: String,
    /// The experiment ("constant 10 N·m", "staircase", ...).
    pub experiment: String,
    /// The host stalled now and then as measured
    /// ([`HostStalls::measured`](crate::experiments::HostStalls::measured)),
    /// or answered every frame at once.
    pub host_stalls: bool,
    /// Runs made.
    pub runs: usize,
    /// Runs the device stopped (over-torque, or any other fault).
    pub trips: usize,
    /// Why the first stopped run stopped, with its seed.
    pub first_trip: Option<String>,
}

/// Everything `loadrig reproduce` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Reproduction {
    /// Where the rig lies outside the range the gains were validated on
    /// (`configs/gains/validated.toml`); empty: inside.
    pub rig_warnings: Vec<String>,
    /// The device's lower-loop strategy of every result below that runs
    /// over the device servo (the rig file's `[device] lower_loop`).
    pub lower_loop_strategy: String,
    /// The resolution floors of the rig.
    pub floors: Floors,
    /// Position controllers holding a target, per clutch configuration.
    pub hold_ripple: Vec<HoldRipple>,
    /// The same over the spread of targets.
    pub hold_spread: Vec<HoldSpread>,
    /// The ARC over the device servo with each lower-loop strategy.
    pub device_servo_strategies: Vec<StrategyResult>,
    /// Table 2 and the friction sweep.
    pub position: PositionResults,
    /// Table 3.
    pub torque_constant: TorqueConstant,
    /// Table 4.
    pub torque_staircase: TorqueStaircase,
    /// Figure 15.
    pub torque_lower_loop: TorqueLowerLoop,
    /// The step-independence check.
    pub physics_step_check: PhysicsStepCheck,
    /// The robustness check over held-out seeds.
    pub robustness: Robustness,
    /// Tables 3 and 4 at the ends of the stiffness and clutch-rotor ranges.
    pub precision: crate::experiments::precision::Precision,
    /// Wall time of the whole reproduction, s.
    pub wall_time_s: f64,
    /// Rig time of every run, s; a run of the step-independence check
    /// counts `fine_factor` times (its cost in physics steps).
    pub simulated_time_s: f64,
}

/// The traces behind the figures.
pub struct Figures {
    /// PD's position runs, in target order.
    pub position_pd: Vec<Trace>,
    /// VS-PID's position runs, in target order.
    pub position_vs_pid: Vec<Trace>,
    /// Table 3's runs, in seed order.
    pub torque_constant: Vec<Trace>,
    /// Table 4's run.
    pub staircase: Trace,
    /// Figure 15: the ARC over PD.
    pub lower_pd: Trace,
    /// Figure 15: the ARC over VS-PID.
    pub lower_vs_pid: Trace,
}
