//! The gain sweep behind `configs/gains/*.toml` (`loadrig tune`):
//! coordinate descent over each controller's main gains on tuning
//! scenarios that are not the paper's experiments, so that the reproduced
//! figures are not what the gains were fitted to. The scenarios and costs:
//! `docs/reproduction.md`, "The sweep".

use loadrig_sim::SimConfig;

use super::harness::{HostStalls, RunError, Trace};
use super::paper::{
    Job, TargetSpec, TraceSeries, position_figures, position_jobs, run_jobs, torque_hold,
    torque_job,
};
use loadrig_analysis::metrics;
use loadrig_control::{LowerConfig, Quantity};
use loadrig_session::gains::GainSets;

/// What to tune.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tunable {
    /// The conventional PD (position).
    Pd,
    /// The velocity-sensitive PID (position).
    VsPid,
    /// The friction-compensated position loop (beyond the paper).
    Fc,
    /// The ARC with the observer over the device servo (torque).
    Arc,
    /// The device servo alone under the ARC (ARC gains fixed): for the
    /// other lower-loop strategy, whose servo gains are separate.
    Device,
    /// PD as the ARC's lower loop (ARC gains fixed).
    ArcPd,
    /// VS-PID as the ARC's lower loop (ARC gains fixed).
    ArcVsPid,
}

impl Tunable {
    /// Every one, with its command-line name.
    pub const ALL: [(Tunable, &'static str); 7] = [
        (Tunable::Pd, "pd"),
        (Tunable::VsPid, "vs-pid"),
        (Tunable::Fc, "fc"),
        (Tunable::Arc, "arc"),
        (Tunable::Device, "device"),
        (Tunable::ArcPd, "arc-pd"),
        (Tunable::ArcVsPid, "arc-vs-pid"),
    ];

    /// The one of this command-line name.
    pub fn from_name(name: &str) -> Option<Tunable> {
        Tunable::ALL
            .iter()
            .find(|(_, n)| *n == name)
            .map(|(t, _)| *t)
    }
}

/// One tunable gain: how to read it and write it in a gain set.
pub struct Param {
    /// The gain's name in the log and the gain file.
    pub name: &'static str,
    /// Read it from a gain set.
    pub get: fn(&GainSets) -> f64,
    /// Write it into a gain set.
    pub set: fn(&mut GainSets, f64),
}

macro_rules! lower_param {
    ($name:literal, $set:ident, $variant:ident, $field:ident) => {
        Param {
            name: $name,
            get: |g| match g.$set.lower {
                LowerConfig::$variant(c) => c.$field,
                _ => f64::NAN,
            },
            set: |g, v| {
                if let LowerConfig::$variant(c) = &mut g.$set.lower {
                    c.$field = v;
                }
            },
        }
    };
}

macro_rules! arc_param {
    ($name:literal, $field:ident) => {
        Param {
            name: $name,
            get: |g| g.arc.upper.map_or(f64::NAN, |u| u.$field),
            set: |g, v| {
                if let Some(u) = &mut g.arc.upper {
                    u.$field = v;
                }
            },
        }
    };
}

macro_rules! dev_param {
    ($name:literal, $field:ident) => {
        Param {
            name: $name,
            get: |g| g.device.$field,
            set: |g, v| g.device.$field = v,
        }
    };
}

fn pd_params() -> Vec<Param> {
    vec![
        lower_param!("pd.kp_nm_per_rad", pd, Pd, kp_nm_per_rad),
        lower_param!("pd.kd_nm_s_per_rad", pd, Pd, kd_nm_s_per_rad),
    ]
}

fn vs_params() -> Vec<Param> {
    vec![
        lower_param!("vs_pid.outer_kp_per_s", vs_pid, VsPid, outer_kp_per_s),
        lower_param!(
            "vs_pid.inner_kp_nm_s_per_rad",
            vs_pid,
            VsPid,
            inner_kp_nm_s_per_rad
        ),
        lower_param!(
            "vs_pid.inner_ki_nm_per_rad",
            vs_pid,
            VsPid,
            inner_ki_nm_per_rad
        ),
        lower_param!(
            "vs_pid.derivative_cutoff_hz",
            vs_pid,
            VsPid,
            derivative_cutoff_hz
        ),
        lower_param!("vs_pid.outer_kd", vs_pid, VsPid, outer_kd),
        lower_param!(
            "vs_pid.inner_kd_nm_s2_per_rad",
            vs_pid,
            VsPid,
            inner_kd_nm_s2_per_rad
        ),
    ]
}

fn fc_params() -> Vec<Param> {
    vec![
        lower_param!("fc.kp_per_s", fc, FrictionComp, kp_per_s),
        lower_param!(
            "fc.approach_velocity_rad_s",
            fc,
            FrictionComp,
            approach_velocity_rad_s
        ),
        lower_param!("fc.kv_nm_s_per_rad", fc, FrictionComp, kv_nm_s_per_rad),
        lower_param!("fc.ki_nm_per_rad", fc, FrictionComp, ki_nm_per_rad),
        lower_param!("fc.compensation", fc, FrictionComp, compensation),
    ]
}

fn arc_pd_params() -> Vec<Param> {
    vec![
        lower_param!("arc_pd.kp_nm_per_rad", arc_pd, Pd, kp_nm_per_rad),
        lower_param!("arc_pd.kd_nm_s_per_rad", arc_pd, Pd, kd_nm_s_per_rad),
    ]
}

fn arc_vs_params() -> Vec<Param> {
    vec![
        lower_param!(
            "arc_vs_pid.outer_kp_per_s",
            arc_vs_pid,
            VsPid,
            outer_kp_per_s
        ),
        lower_param!(
            "arc_vs_pid.inner_kp_nm_s_per_rad",
            arc_vs_pid,
            VsPid,
            inner_kp_nm_s_per_rad
        ),
        lower_param!(
            "arc_vs_pid.inner_ki_nm_per_rad",
            arc_vs_pid,
            VsPid,
            inner_ki_nm_per_rad
        ),
    ]
}

fn arc_params() -> Vec<Param> {
    vec![
        arc_param!("arc.k1_per_s", k1_per_s),
        arc_param!("arc.epsilon1_nm2_s", epsilon1_nm2_s),
        arc_param!("arc.gamma1_per_rad2_s2", gamma1_per_rad2_s2),
        arc_param!("arc.gamma2_per_s2", gamma2_per_s2),
        Param {
            name: "observer.bandwidth_rad_s",
            get: |g| g.arc.observer.bandwidth_rad_s,
            set: |g, v| g.arc.observer.bandwidth_rad_s = v,
        },
        dev_param!("device.pos_kp_per_s", pos_kp_per_s),
        dev_param!("device.vel_kp_nm_s_per_rad", vel_kp_nm_s_per_rad),
        dev_param!("device.vel_ki_nm_per_rad", vel_ki_nm_per_rad),
    ]
}

fn device_params() -> Vec<Param> {
    vec![
        dev_param!("device.pos_kp_per_s", pos_kp_per_s),
        dev_param!("device.vel_kp_nm_s_per_rad", vel_kp_nm_s_per_rad),
        dev_param!("device.vel_ki_nm_per_rad", vel_ki_nm_per_rad),
    ]
}

/// The gains of a tunable.
pub fn params(t: Tunable) -> Vec<Param> {
    match t {
        Tunable::Pd => pd_params(),
        Tunable::VsPid => vs_params(),
        Tunable::Fc => fc_params(),
        Tunable::Arc => arc_params(),
        Tunable::Device => device_params(),
        Tunable::ArcPd => arc_pd_params(),
        Tunable::ArcVsPid => arc_vs_params(),
    }
}

const TUNE_TARGETS_DEG: [f64; 5] = [50.0, 130.0, 170.0, 250.0, 330.0];
const TUNE_LEVELS_NM: [f64; 5] = [0.0, 4.0, 9.0, 6.0, 2.0];
const TUNE_STEP_S: f64 = 1.5;
const TUNE_SEED: u64 = 7;
/// The friction-compensated loop's scenario: the clutch mounted with these
/// rotor inertias (beside not mounted), the bench's range and the rig's
/// estimate, kg·m².
/// The friction-compensated loop's targets: the others' five and five
/// more, none of them a paper or hold-spread target (its one-count goal
/// depends on where each target falls on the encoder's counts).
const TUNE_FC_TARGETS_DEG: [f64; 10] = [
    50.0, 130.0, 170.0, 250.0, 330.0, 20.0, 90.0, 110.0, 210.0, 290.0,
];
const TUNE_FC_CLUTCH_ROTORS_KG_M2: [f64; 3] = [0.2e-3, 2.0e-3, 1.3e-2];
/// PD's and VS-PID's scenario: the clutch mounted with these rotor
/// inertias (beside not mounted), kg·m²: the ends of the bench's range,
/// the rig's estimate, and one between each (1e-3: where the VS-PID tuned
/// at the rig's estimate alone chattered most, 0.61 N·m RMS; 5e-3) — the
/// loop must be quiet over the whole range, and it is the inertia that
/// moves its resonances.
const TUNE_POSITION_CLUTCH_ROTORS_KG_M2: [f64; 5] = [0.2e-3, 1.0e-3, 2.0e-3, 5.0e-3, 1.3e-2];
/// The friction-compensated loop's cost per shaft-encoder count by which
/// the true shaft strays beyond one count of its target while holding:
/// its goal is one count.
const ONE_COUNT_COST_DEG_PER_COUNT: f64 = 0.5;
/// Noise seeds of the torque scenario: 7, 8, ... (16 runs per candidate).
pub const TUNE_TORQUE_SEED_FIRST: u64 = 7;
/// How many noise seeds the torque scenario runs per candidate.
pub const TUNE_TORQUE_SEED_COUNT: usize = 16;

fn torque_seed(i: usize) -> u64 {
    TUNE_TORQUE_SEED_FIRST + (i % TUNE_TORQUE_SEED_COUNT) as u64
}

fn jobs(t: Tunable, sim: &SimConfig, g: &GainSets) -> Vec<Job> {
    match t {
        Tunable::Pd | Tunable::VsPid => {
            let c = if t == Tunable::Pd { &g.pd } else { &g.vs_pid };
            // Where a stick-slip loop comes to rest depends on the target
            // (encoder counts, friction), so the sweep uses five of them.
            // Each target with the clutch not mounted (the paper's tests)
            // and mounted, released (the live rig), with the clutch rotors
            // of TUNE_POSITION_CLUTCH_ROTORS_KG_M2: operators hold targets
            // in all of them, and the loop must be quiet in all of them.
            let template = position_jobs(sim, c).swap_remove(0);
            let mut clutches = vec![(false, sim.rig.clutch.rotor_inertia_kg_m2)];
            clutches.extend(TUNE_POSITION_CLUTCH_ROTORS_KG_M2.iter().map(|&j| (true, j)));
            clutches
                .into_iter()
                .flat_map(|(mounted, inertia_kg_m2)| {
                    let template = template.clone();
                    TUNE_TARGETS_DEG.iter().map(move |d| {
                        let mut j = template.clone();
                        j.setup.seed = TUNE_SEED;
                        j.setup.sim.rig.clutch.mounted = mounted;
                        j.setup.sim.rig.clutch.rotor_inertia_kg_m2 = inertia_kg_m2;
                        j.target = TargetSpec::AngleStep {
                            to_rad: d.to_radians(),
                        };
                        j
                    })
                })
                .collect()
        }
        Tunable::Fc => {
            // The tuning targets with the clutch not mounted and mounted
            // (released) at the rig's rotor inertia and at both ends of the
            // bench's range (TUNE_FC_CLUTCH_ROTORS_KG_M2): the loop must hold
            // within one count with any of them.
            let template = position_jobs(sim, &g.fc).swap_remove(0);
            let mut clutches = vec![(false, sim.rig.clutch.rotor_inertia_kg_m2)];
            clutches.extend(TUNE_FC_CLUTCH_ROTORS_KG_M2.iter().map(|&j| (true, j)));
            clutches
                .into_iter()
                .flat_map(|(mounted, inertia_kg_m2)| {
                    let template = template.clone();
                    TUNE_FC_TARGETS_DEG.iter().map(move |d| {
                        let mut j = template.clone();
                        j.setup.seed = TUNE_SEED;
                        j.setup.sim.rig.clutch.mounted = mounted;
                        j.setup.sim.rig.clutch.rotor_inertia_kg_m2 = inertia_kg_m2;
                        j.target = TargetSpec::AngleStep {
                            to_rad: d.to_radians(),
                        };
                        j
                    })
                })
                .collect()
        }
        Tunable::Arc | Tunable::Device | Tunable::ArcPd | Tunable::ArcVsPid => {
            // The sweep tunes `device` (the caller puts the gains of the
            // rig's strategy there, see `GainSets::swap_device`): run with
            // it whichever strategy the rig has.
            let mut g = *g;
            g.device_cascade = g.device;
            let g = &g;
            let controller = match t {
                Tunable::ArcPd => g.arc_over(&g.arc_pd),
                Tunable::ArcVsPid => g.arc_over(&g.arc_vs_pid),
                _ => g.arc,
            };
            (0..TUNE_TORQUE_SEED_COUNT)
                .map(torque_seed)
                .map(|seed| {
                    let mut j = torque_job(
                        sim,
                        g,
                        &controller,
                        seed,
                        TargetSpec::TorqueLevels {
                            levels_nm: TUNE_LEVELS_NM.to_vec(),
                            step_s: TUNE_STEP_S,
                        },
                        TUNE_STEP_S * TUNE_LEVELS_NM.len() as f64,
                    );
                    j.setup.host_stalls = Some(HostStalls::measured(seed));
                    j
                })
                .collect()
        }
    }
}

/// The position cost and, for the friction-compensated loop, what the
/// shaft strays beyond one count.
fn fc_cost(trace: &Trace, target_rad: f64, count_rad: f64) -> Result<f64, RunError> {
    let f = position_figures(trace, target_rad)?;
    let angle = TraceSeries::of(trace, Quantity::Angle);
    let dev_counts = metrics::max_deviation(angle.truth(), target_rad, f.hold.window.span)
        .map_err(|e| RunError::Target(e.to_string()))?
        / count_rad;
    Ok(position_cost(trace, target_rad)?
        + ONE_COUNT_COST_DEG_PER_COUNT * (dev_counts - 1.0).max(0.0))
}

fn position_cost(trace: &Trace, target_rad: f64) -> Result<f64, RunError> {
    // The figures `loadrig reproduce` reports for a position run.
    let f = position_figures(trace, target_rad)?;
    let step = f.stepped_true()?;
    // Torque ripple while holding (true transducer torque, RMS about its
    // mean, over the same hold window): chatter across the backlash shows
    // here and nowhere else.
    let torque = TraceSeries::of(trace, Quantity::Torque);
    let ripple_nm = metrics::ripple_rms(torque.truth(), f.hold.window.span)
        .map_err(|e| RunError::Target(e.to_string()))?;
    Ok(
        (f.hold_true.abs_error + f.hold.rms_error + 0.2 * step.overshoot).to_degrees()
            + 0.2 * step.settling_time_s.unwrap_or(5.0)
            + RIPPLE_COST_DEG_PER_NM * ripple_nm,
    )
}

/// Weight of the hold's torque ripple in the position cost: 0.05 N·m RMS
/// (the goal) costs as much as 0.5° of error.
const RIPPLE_COST_DEG_PER_NM: f64 = 10.0;

fn torque_cost(trace: &Trace, seed: u64) -> Result<f64, RunError> {
    let mut cost = 0.0;
    for (i, &level) in TUNE_LEVELS_NM.iter().enumerate() {
        let from = if i == 0 { 0.0 } else { TUNE_LEVELS_NM[i - 1] };
        let start = i as f64 * TUNE_STEP_S;
        let h = torque_hold(trace, seed, start, start + TUNE_STEP_S, 0.5, from, level)?;
        cost += h.abs_error_true_nm
            + h.rms_error_true_nm
            + h.overshoot_true_nm
            + 0.2 * h.settling_time_s.unwrap_or(TUNE_STEP_S);
    }
    Ok(cost / TUNE_LEVELS_NM.len() as f64)
}

/// Cost of a run the device stopped: far above any run that finishes, so
/// that a candidate with fewer stopped runs always wins, yet finite, so
/// that the descent can walk out of a start where some runs stop.
const TRIP_COST: f64 = 100.0;

/// Cost of one candidate: the mean over its runs.
fn costs(t: Tunable, sim: &SimConfig, candidates: &[GainSets], threads: usize) -> Vec<f64> {
    let per = jobs(t, sim, &candidates[0]).len();
    let all: Vec<Job> = candidates.iter().flat_map(|g| jobs(t, sim, g)).collect();
    let results = run_jobs(&all, threads);
    results
        .chunks(per)
        .map(|rs| {
            let mut total = 0.0;
            for (i, r) in rs.iter().enumerate() {
                let c = match (t, r) {
                    (_, Err(_)) => TRIP_COST,
                    (
                        Tunable::Arc | Tunable::Device | Tunable::ArcPd | Tunable::ArcVsPid,
                        Ok(tr),
                    ) => torque_cost(tr, torque_seed(i)).unwrap_or(f64::INFINITY),
                    (Tunable::Fc, Ok(tr)) => fc_cost(
                        tr,
                        TUNE_FC_TARGETS_DEG[i % TUNE_FC_TARGETS_DEG.len()].to_radians(),
                        2.0 * std::f64::consts::PI
                            / f64::from(sim.rig.shaft.encoder_counts_per_rev),
                    )
                    .unwrap_or(f64::INFINITY),
                    (_, Ok(tr)) => position_cost(
                        tr,
                        TUNE_TARGETS_DEG[i % TUNE_TARGETS_DEG.len()].to_radians(),
                    )
                    .unwrap_or(f64::INFINITY),
                };
                total += c;
            }
            total / per as f64
        })
        .collect()
}

/// With the motor's own PD as the device's lower loop, the device sends
/// `kp = Kv·Kp` and `kd = Kv`: gains beyond the driver's KP and KD ranges
/// would be clamped to their ends, so the sweep does not go there.
fn within_motor_ranges(sim: &SimConfig, g: &GainSets) -> bool {
    if sim.device.lower_loop != loadrig_sim::LowerLoopSetting::MotorPd {
        return true;
    }
    let d = &g.device;
    let gear2 = f64::from(sim.device.motor_gear).powi(2);
    let kp = d.vel_kp_nm_s_per_rad * d.pos_kp_per_s / gear2;
    let kd = d.vel_kp_nm_s_per_rad / gear2;
    kp <= f64::from(sim.driver.kp_max_nm_per_rad) && kd <= f64::from(sim.driver.kd_max_nm_s_per_rad)
}

/// One line of the sweep's log.
#[derive(Debug, Clone)]
pub struct Step {
    /// The pass (0-based; later passes try finer multiples).
    pub pass: usize,
    /// The gain tried.
    pub param: &'static str,
    /// Its value.
    pub value: f64,
    /// The scenario's cost with it.
    pub cost: f64,
}

/// Coordinate descent from `start`; returns the best gains and the log.
pub fn tune(
    t: Tunable,
    sim: &SimConfig,
    start: &GainSets,
    passes: usize,
    threads: usize,
    progress: &mut dyn FnMut(Progress<'_>),
) -> (GainSets, f64, Vec<Step>) {
    let ps = params(t);
    let mut best = *start;
    let mut best_cost = costs(t, sim, &[best], threads)[0];
    progress(Progress::Start {
        cost: best_cost,
        params: ps.len(),
        passes,
    });
    let mut log = Vec::new();
    for pass in 0..passes {
        let factors: &[f64] = if pass < 2 {
            &[0.5, 0.707, 1.414, 2.0]
        } else {
            &[0.84, 1.19]
        };
        for p in &ps {
            let v0 = (p.get)(&best);
            let candidates: Vec<GainSets> = factors
                .iter()
                .map(|f| {
                    let mut g = best;
                    (p.set)(&mut g, v0 * f);
                    g
                })
                .filter(|g| {
                    [g.pd, g.vs_pid, g.fc, g.arc, g.arc_pd, g.arc_vs_pid]
                        .iter()
                        .all(|c| c.validate().is_ok())
                        && within_motor_ranges(sim, g)
                })
                .collect();
            if candidates.is_empty() {
                continue;
            }
            let cs = costs(t, sim, &candidates, threads);
            for (g, c) in candidates.iter().zip(cs) {
                if c < best_cost {
                    best_cost = c;
                    best = *g;
                }
            }
            let step = Step {
                pass,
                param: p.name,
                value: (p.get)(&best),
                cost: best_cost,
            };
            progress(Progress::Step(&step));
            log.push(step);
        }
    }
    (best, best_cost, log)
}

/// What [`tune`] reports while it runs.
#[derive(Debug, Clone, Copy)]
pub enum Progress<'a> {
    /// The start set's cost, before any candidate.
    Start {
        /// The start set's cost.
        cost: f64,
        /// Gains swept per pass.
        params: usize,
        /// Passes.
        passes: usize,
    },
    /// One parameter swept: the best value and cost so far.
    Step(&'a Step),
}
