//! The device configuration the device-core tests share.

use loadrig_device::mit::Limits;
use loadrig_device::{DeviceConfig, LowerLoop, MotorConfig};
use loadrig_proto::{FirmwareVersion, PROTOCOL_VERSION, ServoGains, capability};

pub fn config() -> DeviceConfig {
    DeviceConfig {
        device_id: 7,
        firmware: FirmwareVersion {
            major: 0,
            minor: 1,
            patch: 0,
        },
        protocol_version: PROTOCOL_VERSION,
        servo_rate_hz: 2000,
        telemetry_rate_hz: 1000,
        max_telemetry_rate_hz: 2000,
        watchdog_ms: 50,
        setpoint_timeout_us: 5_000,
        torque_limit_nm: 12.0,
        torque_trip_nm: 22.0,
        tare_max_nm: 1.0,
        angle_min_rad: -7.0,
        angle_max_rad: 14.0,
        angle_trip_margin_rad: 0.5,
        velocity_limit_rad_s: 20.0,
        clutch_max_nm: 25.0,
        torque_constant_nm_per_a: 0.6,
        velocity_observer_hz: 100.0,
        lower_loop: LowerLoop::Cascade,
        default_gains: ServoGains {
            pos_kp_per_s: 30.0,
            vel_kp_nm_s_per_rad: 0.5,
            vel_ki_nm_per_rad: 5.0,
            inertia_ff_kg_m2: 0.0,
            dither_nm: 0.0,
        },
        flags: capability::SIMULATED
            | capability::CLUTCH
            | capability::TORQUE_SENSOR
            | capability::SERVO_LOOPS,
    }
}

pub fn motor_config() -> MotorConfig {
    MotorConfig {
        motor_id: 1,
        limits: Limits::ht04(18.0),
        gear: 1.0,
        reply_timeout_ticks: 3,
    }
}
