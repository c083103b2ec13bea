//! Identification through the session core: the arming of a run whose set
//! points come from a client frame by frame (characterization), and one
//! frame's set point.
//!
//! The core checks the arming against the handshake's limits and the
//! clutch ([`CoreCommand::ArmIdentification`](crate::CoreCommand)), and
//! every set point against the arming's maxima before it is sent
//! ([`Input::IdentSetPoint`](crate::core::Input)).

use loadrig_proto::{DriveMode, SetPoint};

use crate::command::CommandError;
use crate::limits::RigLimits;

/// An identification run's arming: the device's drive mode and the maxima
/// that every set point of the run stays within.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentArm {
    /// The device's drive mode for the run (torque, velocity, or position
    /// for a closed loop run by the client).
    pub drive_mode: DriveMode,
    /// Largest torque a set point may command (a torque set point, or a
    /// position set point's feed-forward), N·m.
    pub max_torque_nm: f64,
    /// Largest velocity a velocity set point may command, rad/s.
    pub max_velocity_rad_s: f64,
}

/// One frame's set point of an identification run: `setpoint` with
/// `offset` added to what it commands (the torque, velocity or angle): a
/// multisine injected at a controller's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentStep {
    /// The set point before the offset.
    pub setpoint: SetPoint,
    /// Added to the commanded quantity (N·m, rad/s or rad).
    pub offset: f64,
}

impl IdentStep {
    /// `setpoint` as it is.
    pub fn new(setpoint: SetPoint) -> Self {
        Self {
            setpoint,
            offset: 0.0,
        }
    }

    /// `setpoint` with `offset` added to what it commands.
    pub fn with_offset(setpoint: SetPoint, offset: f64) -> Self {
        Self { setpoint, offset }
    }

    /// The set point with the offset added.
    pub fn applied(&self) -> SetPoint {
        let add = |v: f32| (f64::from(v) + self.offset) as f32;
        match self.setpoint {
            SetPoint::Torque { torque_nm } => SetPoint::Torque {
                torque_nm: add(torque_nm),
            },
            SetPoint::Velocity { velocity_rad_s } => SetPoint::Velocity {
                velocity_rad_s: add(velocity_rad_s),
            },
            SetPoint::Position {
                angle_rad,
                velocity_rad_s,
                accel_rad_s2,
                torque_ff_nm,
            } => SetPoint::Position {
                angle_rad: add(angle_rad),
                velocity_rad_s,
                accel_rad_s2,
                torque_ff_nm,
            },
        }
    }
}

/// A torque or velocity a little above a maximum still counts as within it
/// (the set points are `f32`).
const ROUNDING: f64 = 1e-5;

impl IdentArm {
    /// The maxima against the device's limits from the handshake: the
    /// torque within the device's limit and 25 % under its trip, the
    /// velocity within 80 % of its limit.
    pub(crate) fn check(&self, limits: &RigLimits) -> Result<(), CommandError> {
        let bad = |m: String| Err(CommandError::OutOfLimits(m));
        let t = self.max_torque_nm;
        if !(t.is_finite() && t > 0.0) {
            return bad(format!(
                "the identification's maximum torque must be positive (got {t} N·m)"
            ));
        }
        if t > limits.torque_limit_nm {
            return bad(format!(
                "the identification's maximum torque {t} N·m exceeds the device's torque limit {} N·m: lower it",
                limits.torque_limit_nm
            ));
        }
        if t * 1.25 > limits.torque_trip_nm {
            return bad(format!(
                "the identification's maximum torque {t} N·m leaves less than 25 % to the device's trip at {} N·m: lower it",
                limits.torque_trip_nm
            ));
        }
        let v = self.max_velocity_rad_s;
        if !(v.is_finite() && v > 0.0 && v <= 0.8 * limits.velocity_limit_rad_s) {
            return bad(format!(
                "the identification's maximum velocity must be positive and within 80 % of the device's limit {} rad/s (got {v} rad/s)",
                limits.velocity_limit_rad_s
            ));
        }
        Ok(())
    }

    /// Why `sp` may not be sent in this run (None: it may).
    pub(crate) fn refuse(&self, sp: &SetPoint) -> Option<String> {
        if !sp.is_finite() {
            return Some(format!("the set point {sp:?} is not finite"));
        }
        let torque_max = self.max_torque_nm + ROUNDING;
        match (*sp, self.drive_mode) {
            (SetPoint::Torque { torque_nm }, DriveMode::Torque) => {
                (f64::from(torque_nm).abs() > torque_max).then(|| {
                    format!(
                        "the torque set point {torque_nm} N·m exceeds the identification's maximum {} N·m",
                        self.max_torque_nm
                    )
                })
            }
            (SetPoint::Velocity { velocity_rad_s }, DriveMode::Velocity) => {
                (f64::from(velocity_rad_s).abs() > self.max_velocity_rad_s + ROUNDING).then(|| {
                    format!(
                        "the velocity set point {velocity_rad_s} rad/s exceeds the identification's maximum {} rad/s",
                        self.max_velocity_rad_s
                    )
                })
            }
            (SetPoint::Position { torque_ff_nm, .. }, DriveMode::Position) => {
                (f64::from(torque_ff_nm).abs() > torque_max).then(|| {
                    format!(
                        "the position set point's torque feed-forward {torque_ff_nm} N·m exceeds the identification's maximum {} N·m",
                        self.max_torque_nm
                    )
                })
            }
            (sp, mode) => Some(format!(
                "the set point {sp:?} does not fit the identification's drive mode {mode:?}"
            )),
        }
    }
}
