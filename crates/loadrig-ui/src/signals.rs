//! The signals the station plots, live and in review, in one layout: both
//! fill a [`History`] with these columns (display units: degrees, N·m).

use crate::history::History;

/// Column of each signal in a [`History`] made by [`new_history`].
pub mod col {
    /// Target angle, degrees (NaN without an angle target).
    pub const TARGET_ANGLE: usize = 0;
    /// Shaft angle, degrees.
    pub const SHAFT_ANGLE: usize = 1;
    /// Target torque, N·m (NaN without a torque target).
    pub const TARGET_TORQUE: usize = 2;
    /// Measured torque, N·m.
    pub const TORQUE: usize = 3;
    /// Target angle minus shaft angle, degrees.
    pub const ANGLE_ERROR: usize = 4;
    /// Target torque minus measured torque, N·m.
    pub const TORQUE_ERROR: usize = 5;
    /// ARC's θ1 estimate, N·m/rad.
    pub const THETA1: usize = 6;
    /// ARC's θ2 estimate, N·m.
    pub const THETA2: usize = 7;
    /// ARC's tracking error e1, N·m·s.
    pub const E1: usize = 8;
    /// The observer's input q_c, degrees.
    pub const Q_C: usize = 9;
    /// The observer's output ζ1, degrees.
    pub const ZETA1: usize = 10;
    /// Motor angle, degrees.
    pub const MOTOR_ANGLE: usize = 11;
    /// Shaft velocity, degrees per second.
    pub const SHAFT_VELOCITY: usize = 12;
    /// Number of columns.
    pub const COUNT: usize = 13;
}

/// Column names (CSV headers), with their units.
pub const NAMES: [&str; col::COUNT] = [
    "target_angle_deg",
    "shaft_angle_deg",
    "target_torque_nm",
    "torque_nm",
    "angle_error_deg",
    "torque_error_nm",
    "theta1_hat_nm_per_rad",
    "theta2_hat_nm",
    "e1_nm_s",
    "q_c_deg",
    "observer_zeta1_deg",
    "motor_angle_deg",
    "shaft_velocity_deg_s",
];

/// A history with the station's signal layout.
pub fn new_history(capacity: usize) -> History {
    History::new(&NAMES, capacity)
}

/// One row of the layout, SI units in, display units out.
#[derive(Debug, Clone, Copy, Default)]
pub struct Row {
    /// Target angle, rad; `None` when the target is a torque or there is none.
    pub target_angle_rad: Option<f64>,
    /// Shaft angle, rad.
    pub shaft_angle_rad: f64,
    /// Target torque, N·m; `None` when the target is an angle or there is none.
    pub target_torque_nm: Option<f64>,
    /// Measured torque, N·m.
    pub torque_nm: f64,
    /// ARC's θ1 estimate, N·m/rad; `None` without ARC state.
    pub theta1_hat: Option<f64>,
    /// ARC's θ2 estimate, N·m; `None` without ARC state.
    pub theta2_hat: Option<f64>,
    /// ARC's tracking error e1, N·m·s; `None` without ARC state.
    pub e1: Option<f64>,
    /// The observer's input q_c, rad; `None` without it.
    pub q_c_rad: Option<f64>,
    /// The observer's output ζ1, rad; `None` outside torque mode or without it.
    pub zeta1_rad: Option<f64>,
    /// Motor angle, rad.
    pub motor_angle_rad: f64,
    /// Shaft velocity, rad/s.
    pub shaft_velocity_rad_s: f64,
}

impl Row {
    /// The history's values for this row.
    pub fn values(&self) -> [f32; col::COUNT] {
        let o = |v: Option<f64>| v.map_or(f32::NAN, |v| v as f32);
        let deg = |v: Option<f64>| v.map_or(f32::NAN, |v| v.to_degrees() as f32);
        let mut out = [f32::NAN; col::COUNT];
        out[col::TARGET_ANGLE] = deg(self.target_angle_rad);
        out[col::SHAFT_ANGLE] = self.shaft_angle_rad.to_degrees() as f32;
        out[col::TARGET_TORQUE] = o(self.target_torque_nm);
        out[col::TORQUE] = self.torque_nm as f32;
        out[col::ANGLE_ERROR] = deg(self.target_angle_rad.map(|t| t - self.shaft_angle_rad));
        out[col::TORQUE_ERROR] = o(self.target_torque_nm.map(|t| t - self.torque_nm));
        out[col::THETA1] = o(self.theta1_hat);
        out[col::THETA2] = o(self.theta2_hat);
        out[col::E1] = o(self.e1);
        out[col::Q_C] = deg(self.q_c_rad);
        out[col::ZETA1] = deg(self.zeta1_rad);
        out[col::MOTOR_ANGLE] = self.motor_angle_rad.to_degrees() as f32;
        out[col::SHAFT_VELOCITY] = self.shaft_velocity_rad_s.to_degrees() as f32;
        out
    }
}

/// The paper's legend for the shaft angle under a controller (its
/// figures: TargetAngle, RealAngle_PID for the conventional PD,
/// RealAngle_PID_V for the velocity-sensitive PID).
pub fn real_angle_legend(mode_name: &str) -> &'static str {
    match mode_name {
        "position-pd" => "RealAngle_PID",
        "position-vspid" => "RealAngle_PID_V",
        _ => "RealAngle",
    }
}

/// What one plot shows: a title, a unit and columns with legends.
#[derive(Debug, Clone, Copy)]
pub struct PlotDef {
    /// Key of the plot, unique among [`PLOTS`] (part of its egui id).
    pub id: &'static str,
    /// Heading shown above the plot.
    pub title: &'static str,
    /// Y-axis unit as displayed (`°`, `N·m`, …).
    pub unit: &'static str,
    /// (column, legend; `None` = the real-angle legend of the mode).
    pub lines: &'static [(usize, Option<&'static str>)],
}

/// The station's plots, top to bottom.
pub const PLOTS: &[PlotDef] = &[
    PlotDef {
        id: "angle",
        title: "Angle",
        unit: "°",
        lines: &[
            (col::TARGET_ANGLE, Some("TargetAngle")),
            (col::SHAFT_ANGLE, None),
        ],
    },
    PlotDef {
        id: "torque",
        title: "Torque",
        unit: "N·m",
        lines: &[
            (col::TARGET_TORQUE, Some("TargetTorque")),
            (col::TORQUE, Some("RealTorque")),
        ],
    },
    PlotDef {
        id: "error",
        title: "Tracking error",
        unit: "° | N·m",
        lines: &[
            (col::ANGLE_ERROR, Some("AngleError (°)")),
            (col::TORQUE_ERROR, Some("TorqueError (N·m)")),
        ],
    },
    PlotDef {
        id: "arc_theta1",
        title: "ARC θ1 est.",
        unit: "N·m/rad",
        lines: &[(col::THETA1, Some("θ1 est."))],
    },
    PlotDef {
        id: "arc_theta2",
        title: "ARC θ2 est., e1",
        unit: "N·m | N·m·s",
        lines: &[
            (col::THETA2, Some("θ2 est. (N·m)")),
            (col::E1, Some("e1 (N·m·s)")),
        ],
    },
    PlotDef {
        id: "observer",
        title: "Observer",
        unit: "°",
        lines: &[(col::Q_C, Some("q_c (in)")), (col::ZETA1, Some("ζ1 (out)"))],
    },
];
