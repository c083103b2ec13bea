//! The one composition used everywhere: optional ARC → observer → lower loop.
//!
//! * [`Target::Angle`] (position loading): the lower loop tracks the target on
//!   the loaded-shaft angle (the paper's `x`; or the reducer-output angle, see
//!   [`PositionFeedback`]). The ARC and the observer are idle.
//! * [`Target::Torque`] (torque loading): the ARC turns the torque error into
//!   `q_c`, the observer smooths it into `(q̂c, q̂̇c, q̂̈c)`, and the lower loop
//!   tracks that on the reducer-output (motor-side) angle.
//!
//! The lower loop is a [`Pd`], a [`VsPid`] or a [`FrictionComp`]
//! (→ [`DriveCommand::Torque`]) or
//! the device's own servo ([`DeviceServo`] → [`DriveCommand::Position`] with
//! velocity and acceleration feed-forward).
//!
//! The chain resets itself on its first step and whenever the target changes
//! kind (angle ↔ torque), from the measurement of that step.

use serde::{Deserialize, Serialize};

use crate::arc::{ArcConfig, ArcController, ArcInternals};
use crate::device::{DeviceServo, DeviceServoConfig};
use crate::error::{self, ConfigError};
use crate::fc::{FrictionComp, FrictionCompConfig};
use crate::observer::{DifferentialObserver, ObserverConfig, ObserverState};
use crate::pd::{Pd, PdConfig};
use crate::types::{
    Controller, DriveCommand, DriveKind, LoopFeedback, LoopReference, LowerInternals, Measurement,
    Target,
};
use crate::vspid::{VsPid, VsPidConfig};

/// Which angle the lower loop closes on for [`Target::Angle`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PositionFeedback {
    /// The loaded-shaft encoder (the paper's position loading). Default.
    #[default]
    Shaft,
    /// The reducer output (motor encoder / ratio).
    Motor,
}

/// The lower loop's settings: exactly one of the tables `[lower.pd]`,
/// `[lower.vs_pid]`, `[lower.friction_comp]`, `[lower.device]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LowerConfig {
    /// Conventional PD (eq. 15).
    Pd(PdConfig),
    /// Velocity-sensitive PID (eq. 16).
    VsPid(VsPidConfig),
    /// Friction-compensated PD (beyond the paper).
    FrictionComp(FrictionCompConfig),
    /// The device's own servo loop.
    Device(DeviceServoConfig),
}

impl LowerConfig {
    /// Check every field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        match self {
            LowerConfig::Pd(c) => c.validate(),
            LowerConfig::VsPid(c) => c.validate(),
            LowerConfig::FrictionComp(c) => c.validate(),
            LowerConfig::Device(c) => c.validate(),
        }
    }

    /// The drive mode this lower loop's commands need.
    pub fn drive_kind(&self) -> DriveKind {
        match self {
            LowerConfig::Pd(_) | LowerConfig::VsPid(_) | LowerConfig::FrictionComp(_) => {
                DriveKind::Torque
            }
            LowerConfig::Device(_) => DriveKind::Position,
        }
    }
}

fn default_max_dt_s() -> f64 {
    0.05
}

/// A whole controller's settings; this is the structure of a gain file
/// (`configs/gains/*.toml`):
///
/// ```toml
/// position_feedback = "shaft"   # optional: "shaft" (default) or "motor"
/// max_dt_s = 0.05               # optional: longer steps are clamped to this
///
/// [upper]                       # optional: the ARC (torque loading)
/// k1_per_s = 20.0
/// # ... see ArcConfig
///
/// [observer]                    # optional: defaults 100 rad/s, 1 ms, zero_order
/// bandwidth_rad_s = 150.0
/// sample_period_s = 0.001
///
/// [lower.vs_pid]                # exactly one of lower.pd, lower.vs_pid, lower.device
/// outer_kp_per_s = 30.0
/// # ... see VsPidConfig
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChainConfig {
    /// The ARC upper torque controller; without it, torque targets are refused
    /// (safe command, [`Status::target_mismatch`]).
    #[serde(default)]
    pub upper: Option<ArcConfig>,
    /// The differential observer between the ARC and the lower loop.
    #[serde(default)]
    pub observer: ObserverConfig,
    /// The lower position loop.
    pub lower: LowerConfig,
    /// The angle the lower loop closes on for angle targets.
    #[serde(default)]
    pub position_feedback: PositionFeedback,
    /// Longest step integrated; a longer `dt_s` (lost frames) is clamped to it
    /// and flagged. Default 0.05 s.
    #[serde(default = "default_max_dt_s")]
    pub max_dt_s: f64,
}

impl ChainConfig {
    /// Check every part.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Some(u) = &self.upper {
            u.validate()?;
        }
        self.observer.validate()?;
        self.lower.validate()?;
        error::positive("max_dt_s", self.max_dt_s)?;
        Ok(())
    }

    /// Parse and validate a gain file's text (host only).
    #[cfg(feature = "std")]
    pub fn from_toml_str(text: &str) -> Result<Self, error::ConfigFileError> {
        let config: ChainConfig = toml::from_str(text).map_err(|e| {
            let (line, column) = crate::profile_file::toml_position(text, &e);
            error::ConfigFileError::Toml {
                line,
                column,
                message: std::string::ToString::to_string(e.message()),
            }
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Read, parse and validate a gain file (host only).
    #[cfg(feature = "std")]
    pub fn from_toml_file(path: &std::path::Path) -> Result<Self, error::ConfigFileError> {
        let text = std::fs::read_to_string(path).map_err(|e| error::ConfigFileError::Io {
            path: std::format!("{}", path.display()),
            message: std::format!("{e}"),
        })?;
        Self::from_toml_str(&text)
    }
}

/// What the chain is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum ChainMode {
    /// No step since the last reset.
    #[default]
    Idle,
    /// Tracking an angle target.
    Angle,
    /// Tracking a torque target (ARC active).
    Torque,
}

/// Flags raised by the last step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Status {
    /// A needed input was NaN/infinite or `dt_s` was not positive: nothing was
    /// integrated and a safe command was sent (zero torque, or hold the last
    /// commanded angle).
    pub invalid_input: bool,
    /// A torque target arrived but the chain has no ARC: safe command sent.
    pub target_mismatch: bool,
    /// `dt_s` exceeded `max_dt_s` and was clamped.
    pub dt_clamped: bool,
    /// The lower loop's output (or angle) limit was active.
    pub output_saturated: bool,
    /// The ARC's `q_c` was clamped.
    pub reference_clamped: bool,
    /// The chain reset itself at this step (first step or mode change).
    pub was_reset: bool,
}

/// Everything plottable about the last step.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Internals {
    /// `Measurement::time_s` of the step.
    pub time_s: f64,
    /// What the chain was doing.
    pub mode: ChainMode,
    /// Flags of the step.
    pub status: Status,
    /// The ARC's terms (torque mode only).
    pub arc: Option<ArcInternals>,
    /// The observer's state ζ1..ζ3 (follows `q_c` in torque mode).
    pub observer: ObserverState,
    /// The lower loop's terms.
    pub lower: LowerInternals,
    /// The command sent.
    pub command: DriveCommand,
}

/// The lower loop in use.
#[derive(Debug, Clone)]
pub enum Lower {
    /// Conventional PD.
    Pd(Pd),
    /// Velocity-sensitive PID.
    VsPid(VsPid),
    /// Friction-compensated PD.
    FrictionComp(FrictionComp),
    /// Device pass-through.
    Device(DeviceServo),
}

impl Lower {
    /// Build from settings.
    pub fn new(config: &LowerConfig) -> Result<Self, ConfigError> {
        Ok(match config {
            LowerConfig::Pd(c) => Lower::Pd(Pd::new(*c)?),
            LowerConfig::VsPid(c) => Lower::VsPid(VsPid::new(*c)?),
            LowerConfig::FrictionComp(c) => Lower::FrictionComp(FrictionComp::new(*c)?),
            LowerConfig::Device(c) => Lower::Device(DeviceServo::new(*c)?),
        })
    }

    /// The drive mode of its commands.
    pub fn drive_kind(&self) -> DriveKind {
        match self {
            Lower::Pd(_) | Lower::VsPid(_) | Lower::FrictionComp(_) => DriveKind::Torque,
            Lower::Device(_) => DriveKind::Position,
        }
    }

    /// Start bumplessly.
    pub fn reset(&mut self, reference: &LoopReference, feedback: &LoopFeedback) {
        match self {
            Lower::Pd(c) => c.reset(reference, feedback),
            Lower::VsPid(c) => c.reset(reference, feedback),
            Lower::FrictionComp(c) => c.reset(reference, feedback),
            Lower::Device(c) => c.reset(),
        }
    }

    /// One step.
    pub fn update(
        &mut self,
        reference: &LoopReference,
        feedback: &LoopFeedback,
        dt_s: f64,
    ) -> DriveCommand {
        match self {
            Lower::Pd(c) => DriveCommand::Torque {
                torque_nm: c.update(reference, feedback, dt_s),
            },
            Lower::VsPid(c) => DriveCommand::Torque {
                torque_nm: c.update(reference, feedback, dt_s),
            },
            Lower::FrictionComp(c) => DriveCommand::Torque {
                torque_nm: c.update(reference, feedback, dt_s),
            },
            Lower::Device(c) => c.update(reference, feedback),
        }
    }

    /// Internals of the last step.
    pub fn internals(&self) -> LowerInternals {
        match self {
            Lower::Pd(c) => c.internals(),
            Lower::VsPid(c) => c.internals(),
            Lower::FrictionComp(c) => c.internals(),
            Lower::Device(c) => c.internals(),
        }
    }

    fn retune(&mut self, config: &LowerConfig) -> Result<bool, ConfigError> {
        match (self, config) {
            (Lower::Pd(c), LowerConfig::Pd(n)) => c.set_config(*n).map(|_| false),
            (Lower::VsPid(c), LowerConfig::VsPid(n)) => c.set_config(*n).map(|_| false),
            (Lower::FrictionComp(c), LowerConfig::FrictionComp(n)) => {
                c.set_config(*n).map(|_| false)
            }
            (Lower::Device(c), LowerConfig::Device(n)) => c.set_config(*n).map(|_| false),
            (this, n) => {
                *this = Lower::new(n)?;
                Ok(true)
            }
        }
    }
}

/// The controller chain; implements [`Controller`].
#[derive(Debug, Clone)]
pub struct Chain {
    config: ChainConfig,
    upper: Option<ArcController>,
    observer: DifferentialObserver,
    lower: Lower,
    mode: ChainMode,
    needs_reset: bool,
    last_angle_command_rad: Option<f64>,
    internals: Internals,
}

impl Chain {
    /// Build a chain; validates the whole configuration first.
    pub fn new(config: &ChainConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Chain {
            config: *config,
            upper: config.upper.map(ArcController::new).transpose()?,
            observer: DifferentialObserver::new(config.observer)?,
            lower: Lower::new(&config.lower)?,
            mode: ChainMode::Idle,
            needs_reset: true,
            last_angle_command_rad: None,
            internals: Internals::default(),
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &ChainConfig {
        &self.config
    }

    /// Change gains live. Parts whose kind is unchanged keep their state
    /// (integrators, θ̂, e1, observer state); a part that appears or changes
    /// kind starts fresh and the chain resets at its next step.
    pub fn retune(&mut self, config: &ChainConfig) -> Result<(), ConfigError> {
        config.validate()?;
        match (&mut self.upper, config.upper) {
            (Some(arc), Some(c)) => arc.set_config(c)?,
            (slot, Some(c)) => {
                *slot = Some(ArcController::new(c)?);
                self.needs_reset = true;
            }
            (slot, None) => *slot = None,
        }
        self.observer.set_config(config.observer)?;
        if self.lower.retune(&config.lower)? {
            self.needs_reset = true;
        }
        self.config = *config;
        Ok(())
    }

    /// The ARC, if configured.
    pub fn upper(&self) -> Option<&ArcController> {
        self.upper.as_ref()
    }

    /// The observer.
    pub fn observer(&self) -> &DifferentialObserver {
        &self.observer
    }

    /// The lower loop.
    pub fn lower(&self) -> &Lower {
        &self.lower
    }

    /// What the chain is doing.
    pub fn mode(&self) -> ChainMode {
        self.mode
    }

    fn angle_feedback(&self, m: &Measurement) -> LoopFeedback {
        match self.config.position_feedback {
            PositionFeedback::Shaft => LoopFeedback {
                angle_rad: m.shaft_angle_rad,
                velocity_rad_s: m.shaft_velocity_rad_s,
            },
            PositionFeedback::Motor => LoopFeedback {
                angle_rad: m.motor_angle_rad,
                velocity_rad_s: m.motor_velocity_rad_s,
            },
        }
    }

    fn motor_feedback(m: &Measurement) -> LoopFeedback {
        LoopFeedback {
            angle_rad: m.motor_angle_rad,
            velocity_rad_s: m.motor_velocity_rad_s,
        }
    }

    fn inputs_valid(&self, m: &Measurement, target: &Target, dt_s: f64) -> bool {
        if !dt_s.is_finite() || dt_s <= 0.0 || !target.is_finite() {
            return false;
        }
        match target {
            Target::Angle { .. } => {
                let fb = self.angle_feedback(m);
                fb.angle_rad.is_finite() && fb.velocity_rad_s.is_finite()
            }
            Target::Torque { .. } => {
                m.torque_nm.is_finite()
                    && m.motor_angle_rad.is_finite()
                    && m.motor_velocity_rad_s.is_finite()
            }
        }
    }

    fn safe_command(&self, m: &Measurement) -> DriveCommand {
        match self.lower.drive_kind() {
            DriveKind::Torque => DriveCommand::Torque { torque_nm: 0.0 },
            DriveKind::Position => {
                let angle_rad = self
                    .last_angle_command_rad
                    .or(Some(m.motor_angle_rad).filter(|a| a.is_finite()))
                    .unwrap_or(0.0);
                DriveCommand::Position {
                    angle_rad,
                    velocity_rad_s: 0.0,
                    accel_rad_s2: 0.0,
                    torque_ff_nm: 0.0,
                }
            }
        }
    }

    fn reset_for(&mut self, mode: ChainMode, m: &Measurement, target: &Target) {
        if let Some(arc) = &mut self.upper {
            arc.reset(m.torque_nm, m.motor_angle_rad);
        }
        if m.motor_angle_rad.is_finite() {
            self.observer.reset(m.motor_angle_rad);
        }
        match (mode, target) {
            (
                ChainMode::Angle,
                Target::Angle {
                    angle_rad,
                    velocity_rad_s,
                    accel_rad_s2,
                },
            ) => {
                let reference = LoopReference {
                    angle_rad: *angle_rad,
                    velocity_rad_s: *velocity_rad_s,
                    accel_rad_s2: *accel_rad_s2,
                    torque_ff_nm: 0.0,
                };
                let feedback = self.angle_feedback(m);
                self.lower.reset(&reference, &feedback);
            }
            _ => {
                let feedback = Self::motor_feedback(m);
                let reference = LoopReference {
                    angle_rad: feedback.angle_rad,
                    ..LoopReference::default()
                };
                self.lower.reset(&reference, &feedback);
            }
        }
        self.mode = mode;
        self.needs_reset = false;
    }

    fn finish(&mut self, m: &Measurement, status: Status, command: DriveCommand) -> DriveCommand {
        if let DriveCommand::Position { angle_rad, .. } = command {
            self.last_angle_command_rad = Some(angle_rad);
        }
        let lower = self.lower.internals();
        let arc = match (self.mode, &self.upper) {
            (ChainMode::Torque, Some(arc)) => Some(arc.internals()),
            _ => None,
        };
        let status = Status {
            output_saturated: status.output_saturated || lower.saturated,
            reference_clamped: arc.is_some_and(|a| a.saturated),
            ..status
        };
        self.internals = Internals {
            time_s: m.time_s,
            mode: self.mode,
            status,
            arc,
            observer: self.observer.state(),
            lower,
            command,
        };
        command
    }
}

impl Controller for Chain {
    fn step(&mut self, m: &Measurement, target: &Target, dt_s: f64) -> DriveCommand {
        let mut status = Status::default();
        if !self.inputs_valid(m, target, dt_s) {
            status.invalid_input = true;
            let command = self.safe_command(m);
            return self.finish(m, status, command);
        }
        let dt_s = if dt_s > self.config.max_dt_s {
            status.dt_clamped = true;
            self.config.max_dt_s
        } else {
            dt_s
        };
        let mode = match target {
            Target::Angle { .. } => ChainMode::Angle,
            Target::Torque { .. } => ChainMode::Torque,
        };
        if self.needs_reset || mode != self.mode {
            self.reset_for(mode, m, target);
            status.was_reset = true;
        }
        let command = match *target {
            Target::Angle {
                angle_rad,
                velocity_rad_s,
                accel_rad_s2,
            } => {
                let reference = LoopReference {
                    angle_rad,
                    velocity_rad_s,
                    accel_rad_s2,
                    torque_ff_nm: 0.0,
                };
                let feedback = self.angle_feedback(m);
                if let Lower::FrictionComp(c) = &mut self.lower {
                    c.set_drive_velocity(m.motor_velocity_rad_s);
                }
                self.lower.update(&reference, &feedback, dt_s)
            }
            Target::Torque { torque_nm } => match &mut self.upper {
                None => {
                    status.target_mismatch = true;
                    self.safe_command(m)
                }
                Some(arc) => {
                    let q_c = arc.step(m.torque_nm, torque_nm, dt_s);
                    let s = self.observer.step(q_c, dt_s);
                    let reference = LoopReference {
                        angle_rad: s.angle_rad,
                        velocity_rad_s: s.velocity_rad_s,
                        accel_rad_s2: s.accel_rad_s2,
                        // The load the ARC's model expects where the
                        // observer puts the motor.
                        torque_ff_nm: arc.model_torque_nm(s.angle_rad),
                    };
                    let feedback = Self::motor_feedback(m);
                    self.lower.update(&reference, &feedback, dt_s)
                }
            },
        };
        self.finish(m, status, command)
    }

    fn reset(&mut self, m: &Measurement) {
        if let Some(arc) = &mut self.upper {
            arc.reset(m.torque_nm, m.motor_angle_rad);
        }
        if m.motor_angle_rad.is_finite() {
            self.observer.reset(m.motor_angle_rad);
        }
        let feedback = Self::motor_feedback(m);
        let reference = LoopReference {
            angle_rad: feedback.angle_rad,
            ..LoopReference::default()
        };
        self.lower.reset(&reference, &feedback);
        self.mode = ChainMode::Idle;
        self.needs_reset = true;
        self.last_angle_command_rad = None;
        self.internals = Internals {
            time_s: m.time_s,
            observer: self.observer.state(),
            ..Internals::default()
        };
    }

    fn internals(&self) -> Internals {
        self.internals
    }

    fn drive_kind(&self) -> DriveKind {
        self.lower.drive_kind()
    }
}
