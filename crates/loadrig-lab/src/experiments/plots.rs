//! PNG figures in the spirit of the paper's figures 8-16, drawn with
//! plotters.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use loadrig_analysis::png_canvas::{Series, Style, xy_chart};

use super::paper::{Figures, POSITION_TARGETS_DEG};
use super::{Sample, Trace};

/// Why a figure could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw {path}: {message}")]
pub struct PlotError {
    /// The file.
    pub path: String,
    /// What went wrong.
    pub message: String,
}

fn line(label: &str, trace: &Trace, color: RGBColor, f: impl Fn(&Sample) -> f64) -> Series {
    Series {
        label: label.to_string(),
        points: trace.samples.iter().map(|s| (s.t_s, f(s))).collect(),
        color,
        style: Style::Line,
    }
}

fn chart(path: &Path, title: &str, y_desc: &str, lines: &[Series]) -> Result<PathBuf, PlotError> {
    xy_chart(
        path,
        (1000, 560),
        (title, "time (s)", y_desc),
        lines,
        SeriesLabelPosition::LowerRight,
    )
    .map_err(|message| PlotError {
        path: path.display().to_string(),
        message,
    })
}

const TARGET: RGBColor = RGBColor(0, 0, 0);
const PD: RGBColor = RGBColor(214, 39, 40);
const VS: RGBColor = RGBColor(31, 119, 180);
const DEV: RGBColor = RGBColor(44, 160, 44);

fn deg(rad: f64) -> f64 {
    rad.to_degrees()
}

/// Write every figure into `dir`; returns the files written.
pub fn write_all(dir: &Path, f: &Figures) -> Result<Vec<PathBuf>, PlotError> {
    std::fs::create_dir_all(dir).map_err(|e| PlotError {
        path: dir.display().to_string(),
        message: format!("{e}: choose a folder you can write to"),
    })?;
    let mut out = Vec::new();
    for (i, target) in POSITION_TARGETS_DEG.iter().enumerate() {
        let (pd, vs) = (&f.position_pd[i], &f.position_vs_pid[i]);
        out.push(chart(
            &dir.join(format!("fig{:02}_position_{target:.0}deg.png", 8 + i)),
            &format!("Position loading to {target:.0}° (clutch uncoupled)"),
            "angle (°)",
            &[
                line("TargetAngle", pd, TARGET, |s| match s.target {
                    loadrig_control::Target::Angle { angle_rad, .. } => deg(angle_rad),
                    loadrig_control::Target::Torque { .. } => f64::NAN,
                }),
                line("RealAngle_PID", pd, PD, |s| {
                    deg(f64::from(s.telemetry.shaft_angle_rad))
                }),
                line("RealAngle_PID_V", vs, VS, |s| {
                    deg(f64::from(s.telemetry.shaft_angle_rad))
                }),
            ],
        )?);
        let err = |s: &Sample| match s.target {
            loadrig_control::Target::Angle { angle_rad, .. } => {
                deg(angle_rad - f64::from(s.telemetry.shaft_angle_rad))
            }
            loadrig_control::Target::Torque { .. } => f64::NAN,
        };
        out.push(chart(
            &dir.join(format!(
                "fig{:02}b_position_error_{target:.0}deg.png",
                8 + i
            )),
            &format!("Tracking error, step to {target:.0}°"),
            "target − real angle (°)",
            &[
                line("Error_PID", pd, PD, err),
                line("Error_PID_V", vs, VS, err),
            ],
        )?);
    }
    let torque_target = |s: &Sample| match s.target {
        loadrig_control::Target::Torque { torque_nm } => torque_nm,
        loadrig_control::Target::Angle { .. } => f64::NAN,
    };
    let colors = [PD, VS, DEV];
    let labels = ["RealTorque_run1", "RealTorque_run2", "RealTorque_run3"];
    let mut lines = vec![line(
        "TargetTorque",
        &f.torque_constant[0],
        TARGET,
        torque_target,
    )];
    for (i, t) in f.torque_constant.iter().enumerate() {
        lines.push(line(labels[i], t, colors[i], |s| {
            f64::from(s.telemetry.torque_nm)
        }));
    }
    out.push(chart(
        &dir.join("fig11_torque_constant.png"),
        "Constant torque loading, ARC, three runs (measured)",
        "torque (N·m)",
        &lines,
    )?);
    out.push(chart(
        &dir.join("fig12_torque_staircase.png"),
        "Load adding and shedding, ARC",
        "torque (N·m)",
        &[
            line("TargetTorque", &f.staircase, TARGET, torque_target),
            line("RealTorque (measured)", &f.staircase, VS, |s| {
                f64::from(s.telemetry.torque_nm)
            }),
            line("RealTorque (true)", &f.staircase, PD, |s| {
                s.truth.transducer_torque_nm
            }),
        ],
    )?);
    out.push(chart(
        &dir.join("fig15_torque_lower_loop.png"),
        "ARC over PD vs over VS-PID lower loop (true torque)",
        "torque (N·m)",
        &[
            line("TargetTorque", &f.lower_pd, TARGET, torque_target),
            line("RealTorque_PID", &f.lower_pd, PD, |s| {
                s.truth.transducer_torque_nm
            }),
            line("RealTorque_PID_V", &f.lower_vs_pid, VS, |s| {
                s.truth.transducer_torque_nm
            }),
            line("RealTorque_device", &f.torque_constant[0], DEV, |s| {
                s.truth.transducer_torque_nm
            }),
        ],
    )?);
    out.push(chart(
        &dir.join("fig16_arc_theta.png"),
        "ARC parameter estimates, constant 10 N·m (run 1)",
        "θ̂1 / 100 (N·m/rad), θ̂2 (N·m)",
        &[
            line("theta1_hat/100", &f.torque_constant[0], PD, |s| {
                s.internals
                    .arc
                    .map_or(f64::NAN, |a| a.theta1_hat_nm_per_rad / 100.0)
            }),
            line("theta2_hat", &f.torque_constant[0], VS, |s| {
                s.internals.arc.map_or(f64::NAN, |a| a.theta2_hat_nm)
            }),
        ],
    )?);
    Ok(out)
}
