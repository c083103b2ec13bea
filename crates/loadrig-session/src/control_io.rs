//! The two conversions on the control path: device telemetry into the
//! controllers' [`Measurement`], and their [`DriveCommand`] into a wire
//! [`SetPoint`]. Shared by the lockstep experiments and the live session.

use loadrig_control::{DriveCommand, DriveKind, Measurement};
use loadrig_proto::{DriveMode, SetPoint, Telemetry};

/// Telemetry as the controllers see it (device time in seconds).
pub fn measurement(t: &Telemetry) -> Measurement {
    Measurement {
        time_s: t.time_us as f64 * 1e-6,
        shaft_angle_rad: f64::from(t.shaft_angle_rad),
        shaft_velocity_rad_s: f64::from(t.shaft_velocity_rad_s),
        motor_angle_rad: f64::from(t.motor_angle_rad),
        motor_velocity_rad_s: f64::from(t.motor_velocity_rad_s),
        torque_nm: f64::from(t.torque_nm),
    }
}

/// The wire set point for a controller's command.
pub fn setpoint(cmd: &DriveCommand) -> SetPoint {
    match *cmd {
        DriveCommand::Torque { torque_nm } => SetPoint::Torque {
            torque_nm: torque_nm as f32,
        },
        DriveCommand::Position {
            angle_rad,
            velocity_rad_s,
            accel_rad_s2,
            torque_ff_nm,
        } => SetPoint::Position {
            angle_rad: angle_rad as f32,
            velocity_rad_s: velocity_rad_s as f32,
            accel_rad_s2: accel_rad_s2 as f32,
            torque_ff_nm: torque_ff_nm as f32,
        },
    }
}

/// The device drive mode a controller needs.
pub fn drive_mode(kind: DriveKind) -> DriveMode {
    match kind {
        DriveKind::Torque => DriveMode::Torque,
        DriveKind::Position => DriveMode::Position,
    }
}
