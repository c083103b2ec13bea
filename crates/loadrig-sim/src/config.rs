//! A simulated rig's whole configuration: the physics ([`RigParams`]) and
//! the simulated STM32's firmware settings (`[device]` in the same TOML).

use std::path::Path;

use loadrig_device::DeviceConfig;
use loadrig_proto::{FirmwareVersion, PROTOCOL_VERSION, ServoGains, capability};
use serde::{Deserialize, Serialize};

use crate::params::{ParamError, RigParams};

/// Firmware settings of the simulated STM32. Limits are at the reducer
/// output, SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceSettings {
    pub device_id: u32,
    pub servo_rate_hz: u32,
    pub telemetry_rate_hz: u16,
    pub max_telemetry_rate_hz: u16,
    pub watchdog_ms: u16,
    pub setpoint_timeout_ms: u16,
    pub torque_limit_nm: f32,
    pub torque_trip_nm: f32,
    pub angle_min_rad: f32,
    pub angle_max_rad: f32,
    pub angle_trip_margin_rad: f32,
    pub velocity_limit_rad_s: f32,
    pub clutch_max_nm: f32,
    pub velocity_observer_hz: f32,
    pub servo_gains: ServoGainsToml,
}

/// The device's default lower-loop gains, as written in TOML.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoGainsToml {
    pub pos_kp_per_s: f32,
    pub vel_kp_nm_s_per_rad: f32,
    pub vel_ki_nm_per_rad: f32,
    pub inertia_ff_kg_m2: f32,
}

impl From<ServoGainsToml> for ServoGains {
    fn from(g: ServoGainsToml) -> Self {
        ServoGains {
            pos_kp_per_s: g.pos_kp_per_s,
            vel_kp_nm_s_per_rad: g.vel_kp_nm_s_per_rad,
            vel_ki_nm_per_rad: g.vel_ki_nm_per_rad,
            inertia_ff_kg_m2: g.inertia_ff_kg_m2,
        }
    }
}

/// Physics plus firmware settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    pub rig: RigParams,
    pub device: DeviceSettings,
    /// Protocol version the simulated device claims (tests of the version
    /// check change it; everything else leaves it at [`PROTOCOL_VERSION`]).
    pub protocol_version: u16,
}

/// Why a simulator configuration could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum SimConfigError {
    #[error(transparent)]
    Rig(#[from] ParamError),
    #[error("cannot read rig file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("rig file has no valid [device] table: {0}; see configs/rig/ht04.toml for every key")]
    Device(String),
}

#[derive(Deserialize)]
struct DeviceOnly {
    device: DeviceSettings,
}

impl SimConfig {
    /// The HT04 bench as described in `configs/rig/ht04.toml`.
    pub fn ht04() -> Self {
        Self::from_toml_str(RigParams::ht04_toml())
            .expect("configs/rig/ht04.toml is valid (checked by a test)")
    }

    /// Parse a rig file: the `[device]` table for the firmware, the rest
    /// for the physics.
    pub fn from_toml_str(text: &str) -> Result<Self, SimConfigError> {
        let mut table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| SimConfigError::Device(e.to_string()))?;
        let device_table = table
            .remove("device")
            .ok_or_else(|| SimConfigError::Device("the [device] table is missing".to_string()))?;
        let device = DeviceOnly {
            device: device_table
                .try_into()
                .map_err(|e: toml::de::Error| SimConfigError::Device(e.to_string()))?,
        }
        .device;
        let rig = RigParams::from_toml_str(text)?;
        Ok(Self {
            rig,
            device,
            protocol_version: PROTOCOL_VERSION,
        })
    }

    pub fn load(path: &Path) -> Result<Self, SimConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text)
    }

    /// The firmware configuration of the simulated device.
    pub fn device_config(&self, torque_constant_nm_per_a: f64) -> DeviceConfig {
        let d = &self.device;
        DeviceConfig {
            device_id: d.device_id,
            firmware: FirmwareVersion {
                major: 0,
                minor: 1,
                patch: 0,
            },
            protocol_version: self.protocol_version,
            servo_rate_hz: d.servo_rate_hz,
            telemetry_rate_hz: d.telemetry_rate_hz,
            max_telemetry_rate_hz: d.max_telemetry_rate_hz,
            watchdog_ms: d.watchdog_ms,
            setpoint_timeout_us: u32::from(d.setpoint_timeout_ms) * 1000,
            torque_limit_nm: d.torque_limit_nm,
            torque_trip_nm: d.torque_trip_nm,
            angle_min_rad: d.angle_min_rad,
            angle_max_rad: d.angle_max_rad,
            angle_trip_margin_rad: d.angle_trip_margin_rad,
            velocity_limit_rad_s: d.velocity_limit_rad_s,
            clutch_max_nm: d.clutch_max_nm,
            torque_constant_nm_per_a: torque_constant_nm_per_a as f32,
            velocity_observer_hz: d.velocity_observer_hz,
            default_gains: d.servo_gains.into(),
            flags: capability::SIMULATED
                | capability::TORQUE_SENSOR
                | capability::CLUTCH
                | capability::SERVO_LOOPS,
        }
    }
}
