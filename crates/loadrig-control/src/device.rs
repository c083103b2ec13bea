//! The pass-through lower loop: the device's own servo (position → velocity →
//! current, running on the STM32 at its servo rate) tracks the reference; the
//! PC only forwards the angle with velocity and acceleration feed-forward.

use serde::{Deserialize, Serialize};

use crate::error::{self, ConfigError};
use crate::types::{DriveCommand, LoopFeedback, LoopReference, LowerInternals};

fn yes() -> bool {
    true
}

/// Settings of the device pass-through (TOML table `[lower.device]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceServoConfig {
    /// Forward the reference velocity (default true).
    #[serde(default = "yes")]
    pub velocity_feed_forward: bool,
    /// Forward the reference acceleration (default true).
    #[serde(default = "yes")]
    pub accel_feed_forward: bool,
    /// Forward the reference's torque feed-forward (torque loading: the
    /// ARC's model of the load at the reference angle), so that the
    /// device's position loop carries the load without a steady position
    /// error (default true).
    #[serde(default = "yes")]
    pub torque_feed_forward: bool,
    /// Clamp the commanded angle to at least this (none by default; the device
    /// enforces its own limits whatever the PC sends).
    #[serde(default)]
    pub angle_min_rad: Option<f64>,
    /// Clamp the commanded angle to at most this.
    #[serde(default)]
    pub angle_max_rad: Option<f64>,
}

impl Default for DeviceServoConfig {
    fn default() -> Self {
        DeviceServoConfig {
            velocity_feed_forward: true,
            accel_feed_forward: true,
            torque_feed_forward: true,
            angle_min_rad: None,
            angle_max_rad: None,
        }
    }
}

impl DeviceServoConfig {
    /// Check every field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        match (self.angle_min_rad, self.angle_max_rad) {
            (Some(lo), Some(hi)) => error::range("angle_min_rad", lo, "angle_max_rad", hi)?,
            (Some(lo), None) => {
                error::finite("angle_min_rad", lo)?;
            }
            (None, Some(hi)) => {
                error::finite("angle_max_rad", hi)?;
            }
            (None, None) => {}
        }
        Ok(())
    }
}

/// The device pass-through. Output: a [`DriveCommand::Position`].
#[derive(Debug, Clone)]
pub struct DeviceServo {
    config: DeviceServoConfig,
    last: LowerInternals,
}

impl DeviceServo {
    /// A pass-through with these settings.
    pub fn new(config: DeviceServoConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(DeviceServo {
            config,
            last: LowerInternals::default(),
        })
    }

    /// The settings in use.
    pub fn config(&self) -> &DeviceServoConfig {
        &self.config
    }

    /// Change the settings.
    pub fn set_config(&mut self, config: DeviceServoConfig) -> Result<(), ConfigError> {
        config.validate()?;
        self.config = config;
        Ok(())
    }

    /// Nothing to forget but the last internals.
    pub fn reset(&mut self) {
        self.last = LowerInternals::default();
    }

    /// The command for this reference; `feedback` is only recorded.
    pub fn update(&mut self, reference: &LoopReference, feedback: &LoopFeedback) -> DriveCommand {
        let c = &self.config;
        let mut angle_rad = reference.angle_rad;
        let mut saturated = false;
        if let Some(hi) = c.angle_max_rad
            && angle_rad > hi
        {
            angle_rad = hi;
            saturated = true;
        }
        if let Some(lo) = c.angle_min_rad
            && angle_rad < lo
        {
            angle_rad = lo;
            saturated = true;
        }
        // A clamped angle holds still: no feed-forward pushing past the limit.
        let velocity_rad_s = if c.velocity_feed_forward && !saturated {
            reference.velocity_rad_s
        } else {
            0.0
        };
        let accel_rad_s2 = if c.accel_feed_forward && !saturated {
            reference.accel_rad_s2
        } else {
            0.0
        };
        // The load torque is not a push: it stays while the angle is clamped.
        let torque_ff_nm = if c.torque_feed_forward {
            reference.torque_ff_nm
        } else {
            0.0
        };
        self.last = LowerInternals {
            reference_angle_rad: reference.angle_rad,
            reference_velocity_rad_s: reference.velocity_rad_s,
            reference_accel_rad_s2: reference.accel_rad_s2,
            measured_angle_rad: feedback.angle_rad,
            measured_velocity_rad_s: feedback.velocity_rad_s,
            position_error_rad: reference.angle_rad - feedback.angle_rad,
            position_error_rate_rad_s: reference.velocity_rad_s - feedback.velocity_rad_s,
            saturated,
            ..LowerInternals::default()
        };
        DriveCommand::Position {
            angle_rad,
            velocity_rad_s,
            accel_rad_s2,
            torque_ff_nm,
        }
    }

    /// Internals of the last step.
    pub fn internals(&self) -> LowerInternals {
        self.last
    }
}
