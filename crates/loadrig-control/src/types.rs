//! The types every controller shares: what comes in, what goes out, the trait.

use serde::{Deserialize, Serialize};

use crate::chain::Internals;
use crate::reference::ProfileSample;

/// One sample of the rig's sensors, as the device reports it (SI units).
///
/// Angles and velocities are at the reducer output side: `motor_angle_rad` is
/// the motor encoder's angle divided by the reducer ratio (the paper's `q`),
/// `shaft_angle_rad` the loaded shaft's encoder (the paper's `x` in position
/// loading, `q_e` in torque loading).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Measurement {
    /// Device time of the sample.
    pub time_s: f64,
    /// Loaded-shaft angle from the shaft encoder.
    pub shaft_angle_rad: f64,
    /// Loaded-shaft velocity (the device's estimate).
    pub shaft_velocity_rad_s: f64,
    /// Reducer output angle from the motor encoder (motor angle / ratio).
    pub motor_angle_rad: f64,
    /// Reducer output velocity (the device's estimate).
    pub motor_velocity_rad_s: f64,
    /// Torque transducer reading, tared. Positive when the reducer output leads
    /// the loaded shaft (`T = k·(q − q_e) + d`, `k > 0`).
    pub torque_nm: f64,
}

/// What the operator (or a profile) asks for at this instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Target {
    /// Position loading: an angle of the loaded shaft (or of the reducer
    /// output, see [`crate::PositionFeedback`]) with its trajectory's velocity
    /// and acceleration (feed-forward; zero for a bare set point).
    Angle {
        /// Desired angle.
        angle_rad: f64,
        /// Desired angular velocity (feed-forward).
        velocity_rad_s: f64,
        /// Desired angular acceleration (feed-forward).
        accel_rad_s2: f64,
    },
    /// Torque loading: the desired transducer torque `T_d`.
    Torque {
        /// Desired torque.
        torque_nm: f64,
    },
}

impl Target {
    /// A bare angle set point (zero velocity and acceleration feed-forward).
    pub fn angle(angle_rad: f64) -> Self {
        Target::Angle {
            angle_rad,
            velocity_rad_s: 0.0,
            accel_rad_s2: 0.0,
        }
    }

    /// An angle target from a reference generator's sample (value in rad).
    pub fn from_angle_sample(sample: ProfileSample) -> Self {
        Target::Angle {
            angle_rad: sample.value,
            velocity_rad_s: sample.rate_per_s,
            accel_rad_s2: sample.accel_per_s2,
        }
    }

    /// A torque target.
    pub fn torque(torque_nm: f64) -> Self {
        Target::Torque { torque_nm }
    }

    /// True when every field is finite.
    pub fn is_finite(&self) -> bool {
        match *self {
            Target::Angle {
                angle_rad,
                velocity_rad_s,
                accel_rad_s2,
            } => angle_rad.is_finite() && velocity_rad_s.is_finite() && accel_rad_s2.is_finite(),
            Target::Torque { torque_nm } => torque_nm.is_finite(),
        }
    }
}

/// What a controller asks the drive for; matches the device's drive modes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum DriveCommand {
    /// A torque at the reducer output (device drive mode `Torque`).
    Torque {
        /// Torque command.
        torque_nm: f64,
    },
    /// A reducer-output angle for the device's own servo loop, with velocity and
    /// acceleration feed-forward (device drive mode `Position`).
    Position {
        /// Angle set point.
        angle_rad: f64,
        /// Velocity feed-forward.
        velocity_rad_s: f64,
        /// Acceleration feed-forward.
        accel_rad_s2: f64,
        /// Torque feed-forward at the reducer output, N·m (the load torque
        /// expected at `angle_rad`; 0 when there is none).
        torque_ff_nm: f64,
    },
}

impl DriveCommand {
    /// The drive mode this command needs.
    pub fn kind(&self) -> DriveKind {
        match self {
            DriveCommand::Torque { .. } => DriveKind::Torque,
            DriveCommand::Position { .. } => DriveKind::Position,
        }
    }

    /// True when every field is finite.
    pub fn is_finite(&self) -> bool {
        match *self {
            DriveCommand::Torque { torque_nm } => torque_nm.is_finite(),
            DriveCommand::Position {
                angle_rad,
                velocity_rad_s,
                accel_rad_s2,
                torque_ff_nm,
            } => {
                angle_rad.is_finite()
                    && velocity_rad_s.is_finite()
                    && accel_rad_s2.is_finite()
                    && torque_ff_nm.is_finite()
            }
        }
    }
}

impl Default for DriveCommand {
    fn default() -> Self {
        DriveCommand::Torque { torque_nm: 0.0 }
    }
}

/// The device drive mode a controller's commands need (set it before enabling).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DriveKind {
    /// [`DriveCommand::Torque`].
    Torque,
    /// [`DriveCommand::Position`].
    Position,
}

/// The one controller contract, driven identically by the station, the
/// lockstep simulator and the tests.
///
/// Call [`reset`](Controller::reset) with the present measurement before the
/// first step (a [`crate::Chain`] also resets itself on its first step), then
/// [`step`](Controller::step) once per telemetry sample. `step` never panics:
/// non-finite inputs produce a safe command and a status flag in
/// [`internals`](Controller::internals).
pub trait Controller {
    /// One control step: `dt_s` is the time since the previous step.
    fn step(&mut self, measurement: &Measurement, target: &Target, dt_s: f64) -> DriveCommand;
    /// Forget all history and start bumplessly from this measurement.
    fn reset(&mut self, measurement: &Measurement);
    /// Everything plottable about the last step.
    fn internals(&self) -> Internals;
    /// The drive mode this controller's commands need.
    fn drive_kind(&self) -> DriveKind;
}

/// The reference a lower position loop tracks at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopReference {
    /// Reference angle.
    pub angle_rad: f64,
    /// Reference velocity (feed-forward).
    pub velocity_rad_s: f64,
    /// Reference acceleration (feed-forward).
    pub accel_rad_s2: f64,
    /// Load torque expected at the reference angle, N·m (torque loading:
    /// the ARC's model of the load; 0 for position loading). Only the
    /// device pass-through forwards it.
    pub torque_ff_nm: f64,
}

/// The measured angle and velocity a lower position loop closes on.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopFeedback {
    /// Measured angle.
    pub angle_rad: f64,
    /// Measured velocity.
    pub velocity_rad_s: f64,
}

/// The lower loop's internals after a step, for plotting and recording.
///
/// Terms that a loop does not have are zero (the PD has no integrator, the
/// device pass-through has no terms at all: its command is in
/// [`Internals::command`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LowerInternals {
    /// Reference angle tracked.
    pub reference_angle_rad: f64,
    /// Reference velocity (feed-forward).
    pub reference_velocity_rad_s: f64,
    /// Reference acceleration (feed-forward).
    pub reference_accel_rad_s2: f64,
    /// Measured angle the loop closes on.
    pub measured_angle_rad: f64,
    /// Measured velocity the loop uses (after its low-pass filter, if any).
    pub measured_velocity_rad_s: f64,
    /// Position error `e_p = reference − measured`.
    pub position_error_rad: f64,
    /// Derivative of the position error used by the loop (filtered).
    pub position_error_rate_rad_s: f64,
    /// VS-PID: the outer loop's velocity reference `v_d`; PD: zero.
    pub velocity_reference_rad_s: f64,
    /// VS-PID: the velocity error `e_v = v_d − v`; PD: zero.
    pub velocity_error_rad_s: f64,
    /// Proportional term of the torque output.
    pub p_term_nm: f64,
    /// Integral term of the torque output (VS-PID only).
    pub i_term_nm: f64,
    /// Derivative term of the torque output.
    pub d_term_nm: f64,
    /// Acceleration feed-forward term (VS-PID only).
    pub ff_term_nm: f64,
    /// Torque before the output limit.
    pub unclamped_output_nm: f64,
    /// Torque after the output limit.
    pub output_nm: f64,
    /// The output limit (or the angle limit of the pass-through) was active.
    pub saturated: bool,
}
