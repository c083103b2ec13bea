//! What-if from a recording: the recorded session's scenario (its mode, its
//! targets while armed, its clutch, its rig file) run again in lockstep on
//! the simulated rig with other gains.
//!
//! What a recording does not hold is said in [`Scenario::notes`]: the
//! simulator's noise seed (given, default 1), the profile's feed-forward
//! (the angle target's velocity is re-derived from the recorded targets,
//! its acceleration is zero), the host's stalls (the replay's host is
//! prompt). For a recording of the real bench the rig must be given (the
//! one `loadrig characterize` identified): the recording's own rig file
//! describes a model, not that bench.

use loadrig_control::Target;
use loadrig_record::Recording;
use loadrig_sim::SimConfig;

use super::harness::{RunError, RunSetup, Trace, run};
use super::paper::{CLUTCH_HOLD_NM, CLUTCH_SETTLE_S};
use loadrig_session::ControlMode;
use loadrig_session::gains::GainSets;

/// Why a recording cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The recording does not hold a scenario the replay can run (the message says what is missing).
    #[error("{0}")]
    Scenario(String),
    /// The replay's run failed.
    #[error(transparent)]
    Run(#[from] RunError),
}

/// A recorded session's scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The recorded control mode.
    pub mode: ControlMode,
    /// The rig the replay runs on.
    pub sim: SimConfig,
    /// Where the rig came from (the recording, or a file given).
    pub rig_source: String,
    /// Whether the recording is of the simulated rig (it has `/sim/truth`).
    pub recorded_simulated: bool,
    /// The clutch's torque while armed (None: released).
    pub clutch_nm: Option<f64>,
    /// Recorded targets, time since arming.
    pub targets: Vec<(f64, Target)>,
    /// How long the recording was armed, s.
    pub duration_s: f64,
    /// What the replay cannot take from the recording.
    pub notes: Vec<String>,
}

fn err(m: impl Into<String>) -> ReplayError {
    ReplayError::Scenario(m.into())
}

/// The scenario of `rec`'s first armed span. `rig`: the rig to replay on
/// (with where it came from), needed for a recording of a real bench.
pub fn scenario(
    rec: &Recording,
    rig: Option<(SimConfig, String)>,
) -> Result<Scenario, ReplayError> {
    let meta = rec
        .session_metadata()
        .map_err(|e| err(format!("the recording's metadata cannot be read: {e}")))?;
    // "torque-arc (lower: device)" in the controller record, else the mode.
    let described = rec
        .metadata
        .get("controller")
        .and_then(|c| c.get("mode"))
        .cloned()
        .unwrap_or_else(|| meta.mode.clone());
    let (name, lower) = match described.split_once(" (lower: ") {
        Some((n, l)) => (n.to_string(), Some(l.trim_end_matches(')').to_string())),
        None => (described.clone(), None),
    };
    let mode = ControlMode::parse(&name, lower.as_deref()).map_err(|e| {
        err(format!(
            "the recording's mode `{described}` cannot be replayed ({e}); only position-pd, position-vspid, position-fc and torque-arc sessions can"
        ))
    })?;
    let recorded_simulated = !rec.sim_truth.is_empty();
    let (sim, rig_source) = match rig {
        Some(r) => r,
        None if recorded_simulated && !meta.rig_config_toml.is_empty() => (
            SimConfig::from_toml_str(&meta.rig_config_toml)
                .map_err(|e| err(format!("the recording's rig file does not load: {e}")))?,
            "the rig file recorded with the session".into(),
        ),
        None if recorded_simulated => {
            return Err(err(
                "the recording holds no rig file: give the rig to replay on (--rig, or the rig file field in review)",
            ));
        }
        None => {
            return Err(err(
                "this is a recording of a real bench (no /sim/truth): give the rig to replay on with --rig (the fragment `loadrig characterize` wrote for that bench)",
            ));
        }
    };
    let mut t_arm = None;
    let mut t_disarm = None;
    for e in &rec.events {
        match e.value.kind.as_str() {
            "arm" if t_arm.is_none() => t_arm = Some(e.value.t_s),
            "disarm" | "estop" | "fault" | "link_loss" if t_arm.is_some() && t_disarm.is_none() => {
                t_disarm = Some(e.value.t_s)
            }
            _ => {}
        }
    }
    let t0 = t_arm.ok_or_else(|| err("the recording never armed the drive: nothing to replay"))?;
    let t1 = t_disarm
        .or_else(|| rec.telemetry.last().map(|t| t.value.t_s))
        .unwrap_or(t0);
    let mut raw: Vec<(f64, Option<f64>, Option<f64>)> = rec
        .setpoints
        .iter()
        .map(|s| &s.value)
        .filter(|s| s.t_s >= t0 && s.t_s <= t1)
        .map(|s| (s.t_s - t0, s.target_angle_rad, s.target_torque_nm))
        .collect();
    raw.retain(|r| r.1.is_some() || r.2.is_some());
    if raw.len() < 2 {
        return Err(err("the armed span has no recorded targets (/setpoint)"));
    }
    let mut targets = Vec::with_capacity(raw.len());
    for i in 0..raw.len() {
        let (t, angle, torque) = raw[i];
        let target = match (angle, torque) {
            (_, Some(torque_nm)) if mode.is_torque() => Target::Torque { torque_nm },
            (Some(angle_rad), _) => {
                // The profile's velocity from the recorded targets (central
                // difference); its acceleration is not recorded.
                let (a, b) = (raw[i.saturating_sub(1)], raw[(i + 1).min(raw.len() - 1)]);
                let v = match (a.1, b.1) {
                    (Some(x0), Some(x1)) if b.0 > a.0 => (x1 - x0) / (b.0 - a.0),
                    _ => 0.0,
                };
                Target::Angle {
                    angle_rad,
                    velocity_rad_s: v,
                    accel_rad_s2: 0.0,
                }
            }
            _ => continue,
        };
        targets.push((t, target));
    }
    // The clutch as the operator last set it before arming.
    let clutch_nm = rec
        .commands
        .iter()
        .map(|c| &c.value)
        .rfind(|c| c.command == "set_clutch" && c.t_s <= t0)
        .and_then(|c| {
            let engaged = c.args.get("engaged").and_then(|v| v.as_bool())?;
            let nm = c.args.get("torque_nm").and_then(|v| v.as_f64())?;
            engaged.then_some(nm)
        });
    let mut notes = vec![
        format!("replayed on {rig_source}"),
        "the host is prompt (no stalls); the noise seed is the replay's own".to_string(),
    ];
    // No clutch command recorded (e.g. a lockstep run): the telemetry says
    // whether the clutch was engaged at arming, not at what torque.
    let engaged_at_arm = rec
        .telemetry
        .iter()
        .map(|t| &t.value)
        .find(|t| t.t_s >= t0)
        .is_some_and(|t| t.status & loadrig_proto::status::CLUTCH_ENGAGED != 0);
    let clutch_nm = match clutch_nm {
        None if engaged_at_arm => {
            notes.push(format!(
                "the clutch was engaged but its torque is not recorded: {CLUTCH_HOLD_NM} N·m assumed"
            ));
            Some(CLUTCH_HOLD_NM)
        }
        c => c,
    };
    if !mode.is_torque() {
        notes.push(
            "angle targets: velocity feed-forward re-derived from the recorded targets, acceleration feed-forward zero (not recorded)"
                .into(),
        );
    }
    if !recorded_simulated {
        notes.push("the recording is of a real bench: the rig is the one given, e.g. identified by `loadrig characterize`".into());
    }
    Ok(Scenario {
        mode,
        sim,
        rig_source,
        recorded_simulated,
        clutch_nm,
        targets,
        duration_s: (t1 - t0).max(0.001),
        notes,
    })
}

/// Run `sc` with `gains` in lockstep (noise `seed`).
pub fn replay(sc: &Scenario, gains: &GainSets, seed: u64) -> Result<Trace, ReplayError> {
    let config = sc.mode.chain_config(gains);
    let setup = RunSetup {
        sim: sc.sim.clone(),
        seed,
        clutch_nm: sc.clutch_nm,
        settle_s: if sc.clutch_nm.is_some() {
            CLUTCH_SETTLE_S
        } else {
            0.1
        },
        duration_s: sc.duration_s,
        servo_gains: Some(
            gains
                .device_for(crate::builtin::device_loop(sc.sim.device.lower_loop))
                .to_wire(),
        ),
        host_stalls: None,
    };
    let targets = &sc.targets;
    let first = targets[0].1;
    let target = |t_s: f64| {
        // The last recorded target at or before t (zero-order hold).
        let i = targets.partition_point(|(t, _)| *t <= t_s);
        if i == 0 { first } else { targets[i - 1].1 }
    };
    Ok(run(&setup, &config, target)?)
}

/// What [`replay_to_file`] did.
#[derive(Debug, Clone)]
pub struct Replayed {
    /// What was replayed.
    pub scenario: Scenario,
    /// The replay's recording.
    pub path: std::path::PathBuf,
}

/// Replay the recording at `recording` with the gain files in `gains_dir`
/// (on `rig` if given: a rig file or fragment), record the replay to `out`
/// (default `<name>-replay.mcap` beside the original) with what it was in
/// its metadata (`replay`: of, gains, rig, seed, notes).
pub fn replay_to_file(
    recording: &std::path::Path,
    gains_dir: &std::path::Path,
    rig: Option<&std::path::Path>,
    seed: u64,
    out: Option<&std::path::Path>,
) -> Result<Replayed, String> {
    let rec = Recording::open(recording)
        .map_err(|e| format!("cannot read the recording {}: {e}", recording.display()))?;
    replay_recording(&rec, gains_dir, rig, seed, out)
}

/// [`replay_to_file`] of a recording already read (`rec.path` names it).
pub fn replay_recording(
    rec: &Recording,
    gains_dir: &std::path::Path,
    rig: Option<&std::path::Path>,
    seed: u64,
    out: Option<&std::path::Path>,
) -> Result<Replayed, String> {
    let recording = rec.path.as_path();
    let rig = match rig {
        Some(p) => Some((
            SimConfig::load(p).map_err(|e| format!("cannot use rig file {}: {e}", p.display()))?,
            format!("the rig file {}", p.display()),
        )),
        None => None,
    };
    let sc = scenario(rec, rig).map_err(|e| e.to_string())?;
    let gains = GainSets::load_dir(gains_dir).map_err(|e| e.to_string())?;
    let trace = replay(&sc, &gains, seed).map_err(|e| format!("the replay failed: {e}"))?;
    let path = match out {
        Some(p) => p.to_path_buf(),
        None => {
            let stem = recording
                .file_stem()
                .map_or("recording".into(), |s| s.to_string_lossy().into_owned());
            recording.with_file_name(format!("{stem}-replay.mcap"))
        }
    };
    if path == recording {
        return Err("the replay would overwrite the recording itself: choose another file".into());
    }
    let mut meta = loadrig_record::SessionMetadata::new(sc.mode.name());
    meta.software_version = concat!("loadrig ", env!("CARGO_PKG_VERSION"), " (replay)").into();
    meta.rig_config_toml = sc.sim.rig.to_toml_string();
    meta.extra.insert(
        "controller".into(),
        [("mode".to_string(), sc.mode.describe())].into(),
    );
    meta.extra.insert(
        "replay".into(),
        [
            ("of".to_string(), recording.display().to_string()),
            ("gains".to_string(), gains_dir.display().to_string()),
            ("rig".to_string(), sc.rig_source.clone()),
            ("seed".to_string(), seed.to_string()),
            ("notes".to_string(), sc.notes.join("; ")),
        ]
        .into(),
    );
    super::record_trace_with(
        &trace,
        &path,
        meta,
        loadrig_record::RecorderOptions::default(),
    )
    .map_err(|e| format!("cannot write the replay to {}: {e}", path.display()))?;
    Ok(Replayed { scenario: sc, path })
}
