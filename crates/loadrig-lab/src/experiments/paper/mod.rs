//! The paper's section 5 experiments and their figures (`loadrig
//! reproduce`).
//!
//! Every experiment is a list of [`Job`]s (a rig, a controller, a target
//! over time) run in lockstep, on a few worker threads; the figures come
//! from [`loadrig_analysis::metrics`], the pipeline `loadrig report` runs
//! on recordings. What is run and how each figure is defined:
//! `docs/reproduction.md`.
//!
//! [`scenario`]: the experiments' constants and targets; [`jobs`]: the
//! runs and the pool that runs them; [`measure`]: the figures of runs;
//! [`results`]: what is reported; [`robustness`]: the check over held-out
//! seeds; [`reproduce`](mod@reproduce): all of it in order.

pub mod jobs;
pub mod measure;
pub mod reproduce;
pub mod results;
pub mod robustness;
pub mod scenario;

pub use jobs::{Job, position_jobs, run_jobs, run_jobs_telling, torque_job};
pub use measure::{
    TraceLevelFigures, TraceSeries, floors, level_figures, position_controller,
    proportional_stiffness_nm_per_rad, torque_hold,
};
pub(crate) use measure::{constant_hold, position_figures, staircase};
pub use reproduce::{Options, Progress, ProgressFn, reproduce};
pub use results::{
    Figures, Floors, FrictionRow, HoldRipple, HoldSpread, PhysicsStepCheck, PositionController,
    PositionResults, PositionTarget, Reproduction, Robustness, RobustnessRow, StepCheckRow,
    StrategyResult, TorqueConstant, TorqueHold, TorqueLowerLoop, TorqueStaircase,
};
pub use scenario::*;
