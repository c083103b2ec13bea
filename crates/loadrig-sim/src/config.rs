//! A simulated rig's whole configuration: the physics ([`RigParams`]) and
//! the simulated STM32's firmware settings (`[device]` in the same TOML).

use std::path::Path;

use loadrig_device::{BoardConfig, DeviceConfig, LowerLoop, MotorConfig, TransducerCalibration};
use loadrig_proto::{FirmwareVersion, PROTOCOL_VERSION, ServoGains, capability};
use serde::{Deserialize, Serialize};

use crate::can::BusConfig;
use crate::ht04::DriverSettings;
use crate::params::{ParamError, RigParams};

/// The lower-loop strategy as written in the rig file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LowerLoopSetting {
    /// The HT04's own PD closes the loop on its rotor encoder; the STM32 sends p_des, v_des, kp, kd and t_ff.
    MotorPd,
    /// Position and velocity loops on the STM32 at the command rate; the motor is sent torque only.
    Cascade,
}

impl From<LowerLoopSetting> for LowerLoop {
    fn from(s: LowerLoopSetting) -> Self {
        match s {
            LowerLoopSetting::MotorPd => LowerLoop::MotorPd,
            LowerLoopSetting::Cascade => LowerLoop::Cascade,
        }
    }
}

impl LowerLoopSetting {
    /// The name as written in the rig file (`motor_pd` or `cascade`).
    pub fn as_str(self) -> &'static str {
        match self {
            LowerLoopSetting::MotorPd => "motor_pd",
            LowerLoopSetting::Cascade => "cascade",
        }
    }
}

/// The CAN bus as written in the rig file's `[can]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusSettings {
    /// Bit rate of the bus, bit/s.
    pub bit_rate_bps: u32,
    /// bxCAN transmit mailboxes of the STM32 (3 on the F103).
    pub tx_mailboxes: usize,
    /// Depth of the STM32's receive FIFO, frames (3 on the F103).
    pub rx_fifo_depth: usize,
}

impl From<BusSettings> for BusConfig {
    fn from(b: BusSettings) -> Self {
        BusConfig {
            bit_rate_bps: b.bit_rate_bps,
            tx_mailboxes: b.tx_mailboxes,
            rx_fifo_depth: b.rx_fifo_depth,
        }
    }
}

/// Firmware settings of the simulated STM32. Limits are at the reducer
/// output, SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceSettings {
    /// Identifier reported in the handshake (`0x4C52_0001`: "LR", unit 1).
    pub device_id: u32,
    /// Servo rate = the motor bus's command rate, Hz; a whole number of physics steps per tick.
    pub servo_rate_hz: u32,
    /// Default telemetry rate, Hz.
    pub telemetry_rate_hz: u16,
    /// Highest telemetry rate the host may ask for, Hz (what the UART carries).
    pub max_telemetry_rate_hz: u16,
    /// The drive is switched off when no valid host frame arrives for this long, ms.
    pub watchdog_ms: u16,
    /// A set point older than this is stale and the device holds the motor where it is, ms.
    pub setpoint_timeout_ms: u16,
    /// Torque command limit at the reducer output, N·m (±).
    pub torque_limit_nm: f32,
    /// Trip when the transducer reads beyond this, N·m (±, raw reading).
    pub torque_trip_nm: f32,
    /// The largest reading at rest a tare accepts.
    pub tare_max_nm: f32,
    /// Lower end of the allowed reducer-output angle, rad.
    pub angle_min_rad: f32,
    /// Upper end of the allowed reducer-output angle, rad.
    pub angle_max_rad: f32,
    /// Trip when the output angle leaves the allowed range by more than this, rad.
    pub angle_trip_margin_rad: f32,
    /// Output velocity limit, rad/s (±); the device trips at 1.5 times it.
    pub velocity_limit_rad_s: f32,
    /// Largest clutch set torque the device accepts, N·m.
    pub clutch_max_nm: f32,
    /// Bandwidth of the encoder tracking observers that estimate velocity, Hz (both poles at −2π·this).
    pub velocity_observer_hz: f32,
    /// `motor_pd` (the HT04's own PD) or `cascade` (loops on the STM32).
    pub lower_loop: LowerLoopSetting,
    /// A motor silent for more than this many servo ticks is a fault.
    pub motor_reply_timeout_ticks: u16,
    /// Motor angle units per reducer-output unit (1: the driver reports the
    /// output angle).
    pub motor_gear: f32,
    /// Defaults of the device's own lower loops (the host can change them with SetServoGains).
    pub servo_gains: ServoGainsToml,
}

/// The device's default lower-loop gains, as written in TOML.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoGainsToml {
    /// Position-loop gain, 1/s (velocity set point per rad of position error).
    pub pos_kp_per_s: f32,
    /// Velocity-loop proportional gain, N·m·s/rad.
    pub vel_kp_nm_s_per_rad: f32,
    /// Velocity-loop integral gain, N·m/rad.
    pub vel_ki_nm_per_rad: f32,
    /// Inertia for the acceleration feed-forward, kg·m².
    pub inertia_ff_kg_m2: f32,
    /// Dither amplitude of the position loops, N·m (0, the default: off).
    #[serde(default)]
    pub dither_nm: f32,
}

impl From<ServoGainsToml> for ServoGains {
    fn from(g: ServoGainsToml) -> Self {
        ServoGains {
            pos_kp_per_s: g.pos_kp_per_s,
            vel_kp_nm_s_per_rad: g.vel_kp_nm_s_per_rad,
            vel_ki_nm_per_rad: g.vel_ki_nm_per_rad,
            inertia_ff_kg_m2: g.inertia_ff_kg_m2,
            dither_nm: g.dither_nm,
        }
    }
}

/// Physics plus firmware settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// The physics: inertias, friction, stiffness, clutch and sensors.
    pub rig: RigParams,
    /// The simulated STM32's firmware settings (`[device]`).
    pub device: DeviceSettings,
    /// The CAN bus between the STM32 and the HT04 (`[can]`).
    pub bus: BusSettings,
    /// The HT04 driver's settings (`[motor_driver]`).
    pub driver: DriverSettings,
    /// Protocol version the simulated device claims (tests of the version
    /// check change it; everything else leaves it at [`PROTOCOL_VERSION`]).
    pub protocol_version: u16,
}

/// Why a simulator configuration could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum SimConfigError {
    #[error(transparent)]
    /// The physics tables are invalid.
    Rig(#[from] ParamError),
    #[error("cannot read rig file {path}: {source}")]
    /// The rig file could not be read.
    Read {
        /// The file's path as given.
        path: String,
        /// The I/O error reading it.
        source: std::io::Error,
    },
    #[error("rig file has no valid [device] table: {0}; see configs/rig/ht04.toml for every key")]
    /// The `[device]`, `[can]` or `[motor_driver]` table is missing or invalid; the message says which key.
    Device(String),
}

fn take_table<T: serde::de::DeserializeOwned>(
    table: &mut toml::Table,
    name: &str,
) -> Result<T, SimConfigError> {
    let t = table
        .remove(name)
        .ok_or_else(|| SimConfigError::Device(format!("the [{name}] table is missing")))?;
    t.try_into()
        .map_err(|e: toml::de::Error| SimConfigError::Device(format!("[{name}]: {e}")))
}

/// Lay `top` over `base`: tables merge key by key, anything else replaces.
fn overlay(base: &mut toml::Table, top: toml::Table) {
    for (k, v) in top {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => overlay(b, t),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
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
        let device: DeviceSettings = take_table(&mut table, "device")?;
        let bus: BusSettings = take_table(&mut table, "can")?;
        let driver: DriverSettings = take_table(&mut table, "motor_driver")?;
        let rig = RigParams::from_toml_str(text)?;
        let cfg = Self {
            rig,
            device,
            bus,
            driver,
            protocol_version: PROTOCOL_VERSION,
        };
        cfg.driver
            .limits()
            .validate()
            .map_err(|e| SimConfigError::Device(format!("[motor_driver]: {e}")))?;
        Ok(cfg)
    }

    /// Load a rig file. A file with a top-level `extends = "…"` is a
    /// fragment (what `loadrig characterize` writes): its tables are laid
    /// over the base it names (`"ht04"` for the built-in
    /// `configs/rig/ht04.toml`, or a path relative to the fragment), key by
    /// key, and the result is checked like any rig file.
    pub fn load(path: &Path) -> Result<Self, SimConfigError> {
        Self::from_toml_str(&Self::resolve(path, 0)?)
    }

    /// The text of `path` with any `extends` chain resolved.
    fn resolve(path: &Path, depth: usize) -> Result<String, SimConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            SimConfigError::Device(format!("{}: {e}", path.display()))
        })?;
        let Some(base) = table.remove("extends") else {
            return Ok(text);
        };
        let Some(base) = base.as_str() else {
            return Err(SimConfigError::Device(format!(
                "{}: `extends` must be a string: \"ht04\" or the path of a rig file",
                path.display()
            )));
        };
        if depth >= 4 {
            return Err(SimConfigError::Device(format!(
                "{}: more than 4 levels of `extends`; is a fragment extending itself?",
                path.display()
            )));
        }
        let base_text = if base == "ht04" {
            RigParams::ht04_toml().to_string()
        } else {
            let p = path.parent().unwrap_or(Path::new(".")).join(base);
            Self::resolve(&p, depth + 1)?
        };
        let mut merged: toml::Table = base_text
            .parse()
            .map_err(|e: toml::de::Error| SimConfigError::Device(format!("{base}: {e}")))?;
        overlay(&mut merged, table);
        toml::to_string(&merged).map_err(|e| SimConfigError::Device(e.to_string()))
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
            tare_max_nm: d.tare_max_nm,
            angle_min_rad: d.angle_min_rad,
            angle_max_rad: d.angle_max_rad,
            angle_trip_margin_rad: d.angle_trip_margin_rad,
            velocity_limit_rad_s: d.velocity_limit_rad_s,
            clutch_max_nm: d.clutch_max_nm,
            torque_constant_nm_per_a: torque_constant_nm_per_a as f32,
            velocity_observer_hz: d.velocity_observer_hz,
            lower_loop: d.lower_loop.into(),
            default_gains: d.servo_gains.into(),
            flags: capability::SIMULATED
                | capability::TORQUE_SENSOR
                | capability::CLUTCH
                | capability::SERVO_LOOPS,
        }
    }

    /// The board side of the simulated STM32: the motor on its bus, the
    /// transducer's ADC, the shaft encoder's timer.
    pub fn board_config(&self) -> BoardConfig {
        let ts = &self.rig.torque_sensor;
        BoardConfig {
            motor: MotorConfig {
                motor_id: self.driver.motor_id,
                limits: self.driver.limits(),
                gear: self.device.motor_gear,
                reply_timeout_ticks: self.device.motor_reply_timeout_ticks,
            },
            transducer: TransducerCalibration::full_scale(ts.range_nm as f32, ts.adc_bits),
            encoder_counts_per_rev: self.rig.shaft.encoder_counts_per_rev,
            encoder_inverted: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).expect("write");
        p
    }

    #[test]
    fn a_fragment_overlays_its_base_key_by_key() {
        let dir = std::env::temp_dir().join(format!("loadrig-extends-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        write(&dir, "base.toml", RigParams::ht04_toml());
        write(
            &dir,
            "mid.toml",
            "extends = \"base.toml\"\n[reducer]\nbacklash_rad = 0.004\n",
        );
        let top = write(
            &dir,
            "top.toml",
            "extends = \"mid.toml\"\n[device]\nwatchdog_ms = 40\n",
        );
        let cfg = SimConfig::load(&top).expect("chain loads");
        let ht04 = SimConfig::ht04();
        assert_eq!(cfg.rig.reducer.backlash_rad, 0.004);
        assert_eq!(cfg.rig.reducer.ratio, ht04.rig.reducer.ratio);
        assert_eq!(cfg.device.watchdog_ms, 40);
        assert_eq!(cfg.device.servo_rate_hz, ht04.device.servo_rate_hz);
        let builtin = write(
            &dir,
            "b.toml",
            "extends = \"ht04\"\n[shaft]\ninertia_kg_m2 = 2e-4\n",
        );
        assert_eq!(
            SimConfig::load(&builtin)
                .expect("loads")
                .rig
                .shaft
                .inertia_kg_m2,
            2e-4
        );

        let bad = write(&dir, "bad.toml", "extends = 5\n");
        assert!(
            SimConfig::load(&bad)
                .unwrap_err()
                .to_string()
                .contains("must be a string")
        );
        let missing = write(&dir, "missing.toml", "extends = \"nope.toml\"\n");
        assert!(matches!(
            SimConfig::load(&missing),
            Err(SimConfigError::Read { .. })
        ));
        let looped = write(&dir, "loop.toml", "extends = \"loop.toml\"\n");
        assert!(
            SimConfig::load(&looped)
                .unwrap_err()
                .to_string()
                .contains("levels")
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
