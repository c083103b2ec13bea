//! The figures of runs: a [`Trace`] as [`loadrig_analysis::metrics`]'
//! series ([`TraceSeries`]), a level's hold and step figures
//! ([`level_figures`], the in-memory side of what `loadrig report` computes
//! from a recording), and from them each result of
//! [`results`](super::results). How each figure is defined:
//! `docs/reproduction.md`, "Metrics".

use std::f64::consts::PI;

use loadrig_analysis::metrics::{
    self, HoldFigures, HoldWindow, Level, LevelOptions, Series, Span, Step, StepFigures,
};
use loadrig_control::{ChainConfig, Quantity};
use loadrig_sim::{LowerLoopSetting, SimConfig};

use super::super::harness::{RunError, Trace};
use super::jobs::{HoldCase, Job};
use super::results::{
    Floors, HoldRipple, HoldSpread, PositionController, PositionTarget, StrategyResult, TorqueHold,
    TorqueStaircase,
};
use super::scenario::{
    POSITION_HOLD_S, POSITION_RUN_S, POSITION_TARGETS_DEG, SETTLING_BAND, STAIR_HOLD_S,
    STAIR_STEP_S, STAIRCASE_NM, TORQUE_CONSTANT_NM, TORQUE_HOLD_S, TORQUE_RUN_S, TORQUE_SEEDS,
    TargetSpec,
};

pub(crate) fn deg(rad: f64) -> f64 {
    rad * 180.0 / PI
}

pub(crate) fn metric_err(e: metrics::MetricsError) -> RunError {
    RunError::Target(format!("metric: {e}"))
}

/// A trace as the [`metrics`] module's series: what the station saw of one
/// quantity (the shaft encoder's angle, the transducer's torque, as
/// `loadrig report` reads them from a recording) and the simulator's ground
/// truth at the same instants, `(t_s, value)` in SI.
#[derive(Debug, Clone)]
pub struct TraceSeries {
    /// Angle or torque.
    pub quantity: Quantity,
    /// What the station measured.
    pub measured: Vec<(f64, f64)>,
    /// The simulator's ground truth.
    pub truth: Vec<(f64, f64)>,
}

impl TraceSeries {
    /// The series of `quantity` in `trace`.
    pub fn of(trace: &Trace, quantity: Quantity) -> Self {
        let pick = |f: fn(&crate::experiments::Sample) -> f64| -> Vec<(f64, f64)> {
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

    /// The measured series.
    pub fn measured(&self) -> Series<'_> {
        Series::new(self.quantity, &self.measured)
    }

    /// The true series.
    pub fn truth(&self) -> Series<'_> {
        Series::new(self.quantity, &self.truth)
    }
}

/// One level of a trace, measured and true (SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceLevelFigures {
    /// The hold window's figures, measured.
    pub hold: HoldFigures,
    /// The hold window's figures, true.
    pub hold_true: HoldFigures,
    /// The step's figures, measured (None when the level has no step).
    pub step: Option<StepFigures>,
    /// The step's figures, true.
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

/// Table 2's figures of one controller from its runs to
/// [`POSITION_TARGETS_DEG`], in that order.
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

/// Table 3's hold of one constant run.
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
pub(crate) fn mean_true_over_hold(
    trace: &Trace,
    quantity: Quantity,
    duration_s: f64,
    hold_s: f64,
) -> Result<f64, RunError> {
    let s = TraceSeries::of(trace, quantity);
    metrics::mean(s.truth(), run_hold(duration_s, hold_s)).map_err(metric_err)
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

/// Torque per radian of shaft error that a position loop's proportional
/// action gives at rest (None for a loop that is not on the PC).
pub fn proportional_stiffness_nm_per_rad(c: &ChainConfig) -> Option<f64> {
    match &c.lower {
        loadrig_control::LowerConfig::Pd(p) => Some(p.kp_nm_per_rad),
        loadrig_control::LowerConfig::VsPid(v) => Some(v.outer_kp_per_s * v.inner_kp_nm_s_per_rad),
        loadrig_control::LowerConfig::FrictionComp(f) => Some(f.kp_per_s * f.kv_nm_s_per_rad),
        loadrig_control::LowerConfig::Device(_) => None,
    }
}

/// How quiet the run of `job` holds its target over its last
/// [`POSITION_HOLD_S`], as a [`HoldRipple`] of `case` (an error names the job).
pub(crate) fn hold_ripple(
    case: &HoldCase,
    job: &Job,
    trace: &Trace,
) -> Result<HoldRipple, RunError> {
    hold_ripple_of(&case.controller, case.clutch_mounted, job, trace).map_err(|e| RunError::Job {
        job: job.describe(),
        source: Box::new(metric_err(e)),
    })
}

fn hold_ripple_of(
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

/// The spread's figures for one controller and clutch configuration from
/// its runs, in target order.
pub(crate) fn hold_spread(
    case: &HoldCase,
    runs: &[Result<Trace, RunError>],
) -> Result<HoldSpread, RunError> {
    let first = case
        .jobs
        .first()
        .ok_or_else(|| RunError::Target("no hold runs".into()))?;
    let mounted = case.clutch_mounted;
    let sim = &first.setup.sim;
    let friction = sim.rig.effective_motor_friction();
    let hold_nm = friction.stiction_nm + sim.rig.friction.shaft.stiction_nm;
    let count_rad = 2.0 * PI / f64::from(sim.rig.shaft.encoder_counts_per_rev);
    // What the loop leaves of the breakaway torque: all of it, or for the
    // friction-compensated loop what its feed-forward does not cover.
    let hold_nm = match &first.controller.lower {
        loadrig_control::LowerConfig::FrictionComp(f) => {
            (hold_nm - f.compensation * f.stiction_nm).max(0.0)
        }
        _ => hold_nm,
    };
    let dead_zone_counts = proportional_stiffness_nm_per_rad(&first.controller)
        .map_or(f64::NAN, |k| hold_nm / k / count_rad);
    // Each finished run's hold; the runs the device stopped are counted.
    let mut holds = Vec::with_capacity(case.jobs.len());
    let (mut trips, mut first_trip) = (0, None);
    for (job, r) in case.jobs.iter().zip(runs) {
        match r {
            Ok(t) => holds.push(hold_ripple(case, job, t)?),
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
        controller: case.controller.clone(),
        clutch_mounted: mounted,
        clutch_rotor_inertia_kg_m2: mounted.then_some(sim.rig.clutch.rotor_inertia_kg_m2),
        targets: case.jobs.len(),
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

/// Table 3 and 4 figures of the ARC over the device servo from its runs:
/// the constant runs in [`TORQUE_SEEDS`] order, and the staircase.
pub(crate) fn strategy_result(
    strategy: LowerLoopSetting,
    constant: Vec<Result<&Trace, &RunError>>,
    staircase_run: Result<&Trace, &RunError>,
) -> StrategyResult {
    let mut out = StrategyResult {
        lower_loop_strategy: strategy.as_str().to_string(),
        constant_mean_error_nm: None,
        constant_mean_error_true_nm: None,
        constant_rms_error_true_nm: None,
        staircase_max_abs_error_nm: None,
        staircase_max_abs_error_true_nm: None,
        trip: None,
    };
    let holds: Result<Vec<TorqueHold>, RunError> = constant
        .into_iter()
        .zip(TORQUE_SEEDS)
        .map(|(r, seed)| {
            r.map_err(|e| RunError::Target(format!("seed {seed}: {e}")))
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
    match staircase_run {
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
