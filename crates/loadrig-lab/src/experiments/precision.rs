//! Torque loading's precision across the bench's range: Tables 3 and 4
//! (the ARC over the device servo, the rig's lower-loop strategy) on rigs
//! whose torsional stiffness sits at the ends of the ARC's parameter box
//! (θ1 = `theta1_min_nm_per_rad`, `theta1_max_nm_per_rad`: transducer and
//! coupling scaled together) and whose clutch rotor sits at the ends of
//! [`CLUTCH_ROTOR_INERTIA_RANGE_KG_M2`], everything else as the rig file
//! says.
//!
//! Besides the ±2 % band of the paper's settling times, every step's true
//! torque is also checked against an absolute band of
//! [`SETTLING_BAND_ABS_NM`]: 2 % of a 2.5 N·m step is 0.05 N·m, less than
//! the torque step a stick-slip of the motor side makes
//! ([`stick_slip_step_nm`]). Without the device's dither
//! (`ServoGains::dither_nm`) the loop hunts between such steps and a
//! staircase step may never enter either band; with it the motor keeps
//! sliding and the step is no longer a floor (docs/reproduction.md).

use loadrig_analysis::metrics::Span;
use loadrig_control::metrics::{self as signal, Band, StepSpec};
use loadrig_control::{ChainConfig, Quantity};
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;
use serde::Serialize;

use super::harness::{RunError, Trace};
use super::paper::{
    self, CLUTCH_ROTOR_INERTIA_RANGE_KG_M2, Job, STAIR_HOLD_S, STAIR_STEP_S, STAIRCASE_NM,
    TORQUE_RUN_S, TORQUE_SEEDS, TorqueHold, TraceSeries, constant_spec, stair_spec, torque_job,
};

/// Half-width of the absolute settling band, N·m.
pub const SETTLING_BAND_ABS_NM: f64 = 0.05;

/// The torque step one stick-slip of the motor side makes when the motor's
/// PD holds it (stiffness `kp`, N·m/rad at the reducer output) against a
/// shaft of stiffness `k`: the motor breaks away at its stiction, slides
/// against its Coulomb friction, and stops where the PD and the shaft
/// have taken up the difference, `(stiction − Coulomb)·k/(k + kp)`, N·m.
/// With the rig file's friction (0.3, 0.2 N·m), 1.5 kN·m/rad and the
/// shipped `kp = Kv·Kp` = 500 N·m/rad: 0.075 N·m. Overshoot of the slide
/// makes it up to twice that; a loop with integral action that holds a
/// stuck motor hunts between such steps, unless a dither keeps the motor
/// from sticking.
pub fn stick_slip_step_nm(sim: &SimConfig, kp_nm_per_rad: f64) -> f64 {
    let f = sim.rig.effective_motor_friction();
    let k = sim.rig.stiffness_nm_per_rad();
    (f.stiction_nm - f.coulomb_nm).max(0.0) * k / (k + kp_nm_per_rad)
}

/// One rig at an end of the range.
#[derive(Debug, Clone, Serialize)]
pub struct PrecisionRow {
    /// Which end: "stiffness θ1min", "stiffness θ1max", "clutch rotor
    /// 1e-3 kg·m²", ...
    pub case: String,
    /// Torsional stiffness of that rig (transducer and coupling), N·m/rad.
    pub stiffness_nm_per_rad: f64,
    /// Its clutch rotor's inertia, kg·m².
    pub clutch_rotor_inertia_kg_m2: f64,
    /// Table 3 on that rig (three seeds): the mean error, measured; None
    /// when a run stopped.
    pub constant_mean_error_nm: Option<f64>,
    /// The same against the true torque.
    pub constant_mean_error_true_nm: Option<f64>,
    /// The largest true RMS error over the seeds' holds.
    pub constant_rms_error_true_nm: Option<f64>,
    /// Table 4 on that rig (seed 1): the largest level error, measured.
    pub staircase_max_abs_error_nm: Option<f64>,
    /// The same against the true torque.
    pub staircase_max_abs_error_true_nm: Option<f64>,
    /// Slowest step into the ±2 % band (None: some step never settled).
    pub staircase_max_settling_time_s: Option<f64>,
    /// Slowest step into ±[`SETTLING_BAND_ABS_NM`] (None: some step never
    /// settled).
    pub staircase_max_settling_time_band_s: Option<f64>,
    /// The stick-slip torque step of that rig ([`stick_slip_step_nm`]).
    pub stick_slip_step_nm: f64,
    /// Why a run stopped, if one did.
    pub trip: Option<String>,
}

/// Every row, with the band used.
#[derive(Debug, Clone, Serialize)]
pub struct Precision {
    /// [`SETTLING_BAND_ABS_NM`].
    pub settling_band_abs_nm: f64,
    /// The paper's staircase (the rig file's rig, seed 1): its slowest step
    /// into ±[`SETTLING_BAND_ABS_NM`], s (None: some step never settled).
    pub staircase_max_settling_time_band_s: Option<f64>,
    /// The stick-slip torque step of the rig file's rig, N·m.
    pub stick_slip_step_nm: f64,
    /// One row per end of the stiffness and clutch-rotor ranges.
    pub rows: Vec<PrecisionRow>,
}

/// The proportional stiffness the device's position loop holds the motor
/// with on this rig's lower-loop strategy, `Kv·Kp`, N·m/rad.
fn position_kp(sim: &SimConfig, g: &GainSets) -> f64 {
    let d = g.device_for(crate::builtin::device_loop(sim.device.lower_loop));
    d.pos_kp_per_s * d.vel_kp_nm_s_per_rad
}

/// The rigs at the ends of the ranges, named.
pub fn cases(sim: &SimConfig, arc: &ChainConfig) -> Vec<(String, SimConfig)> {
    let mut out = Vec::new();
    if let Some(u) = &arc.upper {
        for (name, theta1) in [
            ("stiffness θ1min", u.theta1_min_nm_per_rad),
            ("stiffness θ1max", u.theta1_max_nm_per_rad),
        ] {
            let mut s = sim.clone();
            let scale = theta1 / sim.rig.stiffness_nm_per_rad();
            s.rig.coupling.transducer_stiffness_nm_per_rad *= scale;
            s.rig.coupling.coupling_stiffness_nm_per_rad *= scale;
            out.push((name.to_string(), s));
        }
    }
    for j in CLUTCH_ROTOR_INERTIA_RANGE_KG_M2 {
        let mut s = sim.clone();
        s.rig.clutch.rotor_inertia_kg_m2 = j;
        out.push((format!("clutch rotor {j:.1e} kg·m²"), s));
    }
    out
}

/// Per case: the three constant runs, then the staircase.
fn case_jobs(sim: &SimConfig, g: &GainSets) -> Vec<Job> {
    let (stair, stair_s) = stair_spec();
    let mut jobs: Vec<Job> = TORQUE_SEEDS
        .iter()
        .map(|&seed| torque_job(sim, g, &g.arc, seed, constant_spec(), TORQUE_RUN_S))
        .collect();
    jobs.push(torque_job(sim, g, &g.arc, 1, stair, stair_s));
    jobs
}

/// Every job of [`precision`], in its order.
pub fn jobs(sim: &SimConfig, g: &GainSets) -> Vec<Job> {
    cases(sim, &g.arc)
        .iter()
        .flat_map(|(_, s)| case_jobs(s, g))
        .collect()
}

/// The slowest step of a staircase run into ±`band_nm` of its level, on
/// the true torque; None when a step never settles.
pub fn staircase_settling_band_s(trace: &Trace, band_nm: f64) -> Result<Option<f64>, RunError> {
    let s = TraceSeries::of(trace, Quantity::Torque);
    let mut slowest = Some(0.0_f64);
    for (i, &level) in STAIRCASE_NM.iter().enumerate() {
        let from = if i == 0 { 0.0 } else { STAIRCASE_NM[i - 1] };
        if from == level {
            continue;
        }
        let start_s = i as f64 * STAIR_STEP_S;
        let m = signal::step_metrics(
            s.truth().within(Span::new(start_s, start_s + STAIR_STEP_S)),
            &StepSpec {
                start_time_s: start_s,
                initial_value: from,
                final_value: level,
                band: Band::Absolute(band_nm),
                steady_window_s: STAIR_HOLD_S,
            },
        )
        .map_err(|e| RunError::Target(format!("metric: {e}")))?;
        slowest = match (slowest, m.settling_time_s) {
            (Some(a), Some(b)) => Some(a.max(b)),
            _ => None,
        };
    }
    Ok(slowest)
}

fn row(
    case: &str,
    sim: &SimConfig,
    g: &GainSets,
    runs: &[Result<Trace, RunError>],
) -> Result<PrecisionRow, RunError> {
    let mut r = PrecisionRow {
        case: case.to_string(),
        stiffness_nm_per_rad: sim.rig.stiffness_nm_per_rad(),
        clutch_rotor_inertia_kg_m2: sim.rig.clutch.rotor_inertia_kg_m2,
        constant_mean_error_nm: None,
        constant_mean_error_true_nm: None,
        constant_rms_error_true_nm: None,
        staircase_max_abs_error_nm: None,
        staircase_max_abs_error_true_nm: None,
        staircase_max_settling_time_s: None,
        staircase_max_settling_time_band_s: None,
        stick_slip_step_nm: stick_slip_step_nm(sim, position_kp(sim, g)),
        trip: None,
    };
    let (constant, stair) = runs.split_at(runs.len() - 1);
    let mut holds: Vec<TorqueHold> = Vec::new();
    for (run, &seed) in constant.iter().zip(&TORQUE_SEEDS) {
        match run {
            Ok(t) => holds.push(paper::constant_hold(t, seed)?),
            Err(e) => {
                r.trip = Some(format!("constant, seed {seed}: {e}"));
                return Ok(r);
            }
        }
    }
    let n = holds.len() as f64;
    r.constant_mean_error_nm = Some(holds.iter().map(|h| h.abs_error_nm).sum::<f64>() / n);
    r.constant_mean_error_true_nm =
        Some(holds.iter().map(|h| h.abs_error_true_nm).sum::<f64>() / n);
    r.constant_rms_error_true_nm = Some(
        holds
            .iter()
            .map(|h| h.rms_error_true_nm)
            .fold(0.0, f64::max),
    );
    match &stair[0] {
        Ok(t) => {
            let s = paper::staircase(t)?;
            r.staircase_max_abs_error_nm = Some(s.max_abs_error_nm);
            r.staircase_max_abs_error_true_nm = Some(s.max_abs_error_true_nm);
            r.staircase_max_settling_time_s = s.max_settling_time_s;
            r.staircase_max_settling_time_band_s =
                staircase_settling_band_s(t, SETTLING_BAND_ABS_NM)?;
        }
        Err(e) => r.trip = Some(format!("staircase, seed 1: {e}")),
    }
    Ok(r)
}

/// The rows from the results of [`jobs`] (same order) and the paper's own
/// staircase run on the rig file's rig.
pub fn precision(
    sim: &SimConfig,
    g: &GainSets,
    results: &[Result<Trace, RunError>],
    staircase: &Trace,
) -> Result<Precision, RunError> {
    let cases = cases(sim, &g.arc);
    let per_case = TORQUE_SEEDS.len() + 1;
    let rows = cases
        .iter()
        .zip(results.chunks(per_case))
        .map(|((name, s), runs)| row(name, s, g, runs))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Precision {
        settling_band_abs_nm: SETTLING_BAND_ABS_NM,
        staircase_max_settling_time_band_s: staircase_settling_band_s(
            staircase,
            SETTLING_BAND_ABS_NM,
        )?,
        stick_slip_step_nm: stick_slip_step_nm(sim, position_kp(sim, g)),
        rows,
    })
}
