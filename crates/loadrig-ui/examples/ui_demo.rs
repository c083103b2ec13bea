//! The station window driven by a script, for screenshots and demos
//! (`scripts/screenshots.sh`):
//!
//!     cargo run --release -p loadrig-ui --example ui_demo -- operate   # position steps on the simulated rig
//!     cargo run --release -p loadrig-ui --example ui_demo -- torque    # the staircase profile, ARC over the device servo (LOADRIG_DEMO_LOWER=pd|vspid)
//!     cargo run --release -p loadrig-ui --example ui_demo -- review    # PD against VS-PID, recorded in lockstep
//!     cargo run --release -p loadrig-ui --example ui_demo -- idle      # connected and disarmed (CPU baseline)
//!
//! Recordings go to a temporary folder (`LOADRIG_DEMO_LOGS` to keep them).

use std::path::PathBuf;

use anyhow::Context as _;
use loadrig_lab::experiments::paper::{self, run_jobs};
use loadrig_lab::experiments::record_trace;
use loadrig_session::gains::GainSets;
use loadrig_session::{ArcLower, ControlMode, CoreCommand};
use loadrig_sim::SimConfig;
use loadrig_ui::panels::review::Slot;
use loadrig_ui::{AppOptions, RunOptions, StationApp, View};

fn logs_dir() -> anyhow::Result<PathBuf> {
    let dir = match std::env::var_os("LOADRIG_DEMO_LOGS") {
        Some(d) => PathBuf::from(d),
        None => std::env::temp_dir().join(format!("loadrig-demo-{}", std::process::id())),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

/// Two lockstep runs of the paper's 100° step, PD and VS-PID, as recordings.
fn lockstep_recordings(dir: &std::path::Path) -> anyhow::Result<(PathBuf, PathBuf)> {
    let gains = GainSets::shipped()?;
    let sim = SimConfig::ht04();
    let mut out = Vec::new();
    for (name, chain) in [("position-pd", gains.pd), ("position-vspid", gains.vs_pid)] {
        let jobs = paper::position_jobs(&sim, &chain);
        let job = jobs.into_iter().next().context("a position job")?;
        let trace = run_jobs(std::slice::from_ref(&job), 1)
            .pop()
            .context("a run")?
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let path = dir.join(format!("lockstep-{name}-100deg.mcap"));
        record_trace(&trace, &path, name)?;
        out.push(path);
    }
    let b = out.pop().context("two")?;
    let a = out.pop().context("two")?;
    Ok((a, b))
}

/// Send the angle typed in the operate panel, as its Go button does.
fn go_angle(a: &mut StationApp) {
    if let Some(command) = a.panels.operate.angle_command() {
        a.send(command);
    }
}

fn main() -> anyhow::Result<()> {
    let what = std::env::args().nth(1).unwrap_or_else(|| "operate".into());
    let logs = logs_dir()?;
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut app = AppOptions {
        logs_dir: logs.clone(),
        gains_dir: Some(repo.join("configs/gains")),
        presets_dir: logs.join("presets"),
        profiles_dir: repo.join("configs/profiles"),
        export_dir: logs.join("exports"),
        ..AppOptions::default()
    };
    let mut options = RunOptions::default();
    let hook: loadrig_ui::FrameHook = match what.as_str() {
        "idle" => {
            // Connected, disarmed: telemetry and plots only (CPU baseline).
            app.mode = ControlMode::PositionVsPid;
            Box::new(|_a: &mut StationApp, _t: f64| {})
        }
        "operate" => {
            app.mode = ControlMode::PositionVsPid;
            let mut step = 0;
            Box::new(move |a: &mut StationApp, t: f64| {
                let plan = [(1.5, 0), (2.0, 1), (6.0, 2), (10.0, 3)];
                while step < plan.len() && t >= plan[step].0 {
                    match plan[step].1 {
                        0 => a.send(CoreCommand::Arm),
                        1 => {
                            a.panels.operate.target_deg = "100".into();
                            go_angle(a);
                        }
                        2 => {
                            a.panels.operate.target_deg = "200".into();
                            go_angle(a);
                        }
                        _ => {
                            a.panels.operate.target_deg = "300".into();
                            go_angle(a);
                        }
                    }
                    step += 1;
                }
            })
        }
        "torque" => {
            app.mode = ControlMode::TorqueArc {
                lower: std::env::var("LOADRIG_DEMO_LOWER").map_or(ArcLower::Device, |l| {
                    match l.as_str() {
                        "pd" => ArcLower::Pd,
                        "vspid" => ArcLower::VsPid,
                        _ => ArcLower::Device,
                    }
                }),
            };
            let mut step = 0;
            Box::new(move |a: &mut StationApp, t: f64| {
                let plan = [1.0, 3.0, 3.5, 4.0];
                while step < plan.len() && t >= plan[step] {
                    match step {
                        0 => a.send(CoreCommand::SetClutch {
                            engaged: true,
                            torque_nm: 15.0,
                        }),
                        1 => a.send(CoreCommand::Tare),
                        2 => a.send(CoreCommand::Arm),
                        _ => {
                            if let Ok(definition) = a.panels.profile.editor.definition() {
                                let name = a.panels.profile.editor.name.clone();
                                let text = a.panels.profile.editor.to_toml().unwrap_or_default();
                                a.send(CoreCommand::StartProfile {
                                    name,
                                    definition,
                                    text,
                                });
                            }
                        }
                    }
                    step += 1;
                }
            })
        }
        "review" => {
            app.auto_connect = false;
            let (a_path, b_path) = lockstep_recordings(&logs)?;
            let mut done = false;
            Box::new(move |a: &mut StationApp, _t: f64| {
                if !done {
                    done = true;
                    a.view = View::Review;
                    a.panels.review.refresh();
                    a.panels.review.open(a_path.clone(), Slot::A);
                    a.panels.review.open(b_path.clone(), Slot::B);
                }
            })
        }
        other => anyhow::bail!("unknown demo {other:?}: use operate, torque, review or idle"),
    };
    options.app = app;
    loadrig_ui::run_app_with(options, Some(hook))
}
