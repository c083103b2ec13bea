//! The firmware's settings: the `[device]` table of `configs/rig/ht04.toml`
//! as constants (the F103 has no file system), the board's conversions and
//! the clock/peripheral numbers the hardware layer derives from them.
//!
//! Keep these in step with `configs/rig/ht04.toml` and with
//! `loadrig-sim`'s `SimConfig::device_config`, which builds the same
//! `DeviceConfig` for the simulated rig (its only difference: the
//! `SIMULATED` capability flag).

use loadrig_device::{
    BoardConfig, DeviceConfig, LowerLoop, MotorConfig, TransducerCalibration, mit::Limits,
};
use loadrig_proto::{FirmwareVersion, PROTOCOL_VERSION, ServoGains, capability};

// ---------------------------------------------------------------- clocks

/// External crystal (Blue Pill and most F103C8 boards: 8 MHz). bxCAN at
/// 1 Mbit/s needs a crystal; the HSI's ±1 % is outside CAN's tolerance.
pub const HSE_HZ: u32 = 8_000_000;
/// PLL ×9: SYSCLK = HCLK = PCLK2 = 72 MHz.
pub const SYSCLK_HZ: u32 = 72_000_000;
/// APB1 at its 36 MHz maximum (bxCAN, TIM2-4 run at 2 × PCLK1 = 72 MHz).
pub const PCLK1_HZ: u32 = 36_000_000;
/// ADC clock: PCLK2 / 6 = 12 MHz (14 MHz maximum).
pub const ADCCLK_HZ: u32 = 12_000_000;

// ---------------------------------------------------------------- host link

/// USART1 to the host's USB-UART bridge. BRR = 72 MHz / baud, rounded down:
/// 921 600 → BRR 78 → 923 077 baud (+0.16 %); 2 000 000 → BRR 36, exact.
#[cfg(not(feature = "baud-2m"))]
pub const HOST_BAUD: u32 = 921_600;
#[cfg(feature = "baud-2m")]
pub const HOST_BAUD: u32 = 2_000_000;

/// The most telemetry the link carries with room left for replies:
/// a telemetry frame is ~56 bytes (10 bits each on the wire), i.e.
/// 1 kHz = 560 kbit/s = 61 % of 921 600 baud; 2 kHz = 56 % of 2 Mbaud.
#[cfg(not(feature = "baud-2m"))]
pub const MAX_TELEMETRY_RATE_HZ: u16 = 1000;
#[cfg(feature = "baud-2m")]
pub const MAX_TELEMETRY_RATE_HZ: u16 = 2000;

// ---------------------------------------------------------------- servo

/// Servo tick = motor command rate (`servo_rate_hz`): one command + reply
/// exchange on the HT04's 1 Mbit/s bus is ~206-250 µs (shared/hardware.md),
/// so 2 kHz (500 µs) loads the bus to ~45 %.
pub const SERVO_RATE_HZ: u32 = 2000;

/// The HT04's CAN id (`[motor_driver] motor_id`; its commands go to this
/// standard id, its replies come on the master id 0, `reply_id`).
pub const MOTOR_ID: u8 = 1;
/// Torque range the HT04's driver is configured with (T_MAX, ±N·m).
pub const MOTOR_T_MAX_NM: f32 = 18.0;

/// Encoder counts per shaft turn after the timer's ×4 (SE58T20, 12 bit).
pub const ENCODER_COUNTS_PER_REV: u32 = 4096;

/// DYN-207 range (±N·m) over the ADC's full 12-bit span after the
/// conditioning stage (0-3.3 V, mid-code = 0 N·m).
pub const TRANSDUCER_RANGE_NM: f32 = 20.0;
pub const ADC_BITS: u32 = 12;

/// Clutch set-torque PWM frequency (RC-filtered to 0-3.3 V, or into the
/// clutch controller's PWM input). 72 MHz / 20 kHz = 3600 steps.
pub const CLUTCH_PWM_HZ: u32 = 20_000;

/// Independent watchdog: LSI ~40 kHz (30-60 kHz), so 67-133 ms in practice.
pub const IWDG_TIMEOUT_MS: u32 = 100;

/// The device core's settings, as `SimConfig::device_config` builds them
/// from `configs/rig/ht04.toml` `[device]` (the telemetry ceiling follows
/// the baud rate here, see above).
pub fn device_config() -> DeviceConfig {
    DeviceConfig {
        // "LR" 0x4C52, unit 1.
        device_id: 0x4C52_0001,
        firmware: FirmwareVersion {
            major: 0,
            minor: 1,
            patch: 0,
        },
        protocol_version: PROTOCOL_VERSION,
        servo_rate_hz: SERVO_RATE_HZ,
        telemetry_rate_hz: 1000,
        max_telemetry_rate_hz: MAX_TELEMETRY_RATE_HZ,
        watchdog_ms: 50,
        setpoint_timeout_us: 5_000,
        torque_limit_nm: 18.0,
        torque_trip_nm: 19.5,
        // Tare at most 1 N·m (5 % of the DYN-207's range): more at rest is a
        // load on the shaft, not the zero offset (stated assumption).
        tare_max_nm: 1.0,
        angle_min_rad: -12.566_371,
        angle_max_rad: 12.566_371,
        angle_trip_margin_rad: 0.2,
        velocity_limit_rad_s: 25.0,
        clutch_max_nm: 25.0,
        // Output side: Kt 0.075 N·m/A × 6:1 ([motor], [reducer]).
        torque_constant_nm_per_a: 0.45,
        velocity_observer_hz: 150.0,
        lower_loop: LowerLoop::MotorPd,
        default_gains: ServoGains {
            pos_kp_per_s: 60.0,
            vel_kp_nm_s_per_rad: 1.0,
            vel_ki_nm_per_rad: 40.0,
            inertia_ff_kg_m2: 0.0046,
            // Off until the station sends its gains (configs/gains/device.toml).
            dither_nm: 0.0,
        },
        flags: capability::TORQUE_SENSOR | capability::CLUTCH | capability::SERVO_LOOPS,
    }
}

/// The board's conversions around the core.
pub fn board_config() -> BoardConfig {
    BoardConfig {
        motor: MotorConfig {
            motor_id: MOTOR_ID,
            // `[motor_driver]`: P ±95.5, V ±45, KP 0-500, KD 0-5, T ±18.
            limits: Limits::ht04(MOTOR_T_MAX_NM),
            // `[device] motor_gear`: whether the HT04 reports rotor or output
            // angle is not known; 1 = output side. Check on the bench.
            gear: 1.0,
            // `[device] motor_reply_timeout_ticks`: 1.5 ms at 2 kHz.
            reply_timeout_ticks: 3,
        },
        transducer: TransducerCalibration::full_scale(TRANSDUCER_RANGE_NM, ADC_BITS),
        encoder_counts_per_rev: ENCODER_COUNTS_PER_REV,
        encoder_inverted: false,
    }
}
