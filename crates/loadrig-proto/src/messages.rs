//! Every message of the protocol, in both directions.
//!
//! SI units on the wire, `f32` for physical quantities. Field order here is
//! wire order (postcard encodes struct fields in declaration order), so
//! reordering fields or variants is a breaking change that needs a new
//! [`PROTOCOL_VERSION`](crate::PROTOCOL_VERSION).

use serde::{Deserialize, Serialize};

/// A frame sent by the host (PC) to the device (STM32 or simulated rig).
///
/// `seq` increments by one per frame sent (wrapping); the device acknowledges
/// commands by it, reports the last applied set point by it, and counts gaps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HostFrame {
    /// Frame number, +1 per frame the host sends (wrapping).
    pub seq: u32,
    /// The command or request the frame carries.
    pub msg: HostMsg,
}

/// Host to device.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum HostMsg {
    /// Handshake request. The device answers with [`DeviceMsg::HelloReply`]
    /// whatever the version; the host refuses a device whose protocol
    /// version differs from its own.
    Hello {
        /// The host's [`PROTOCOL_VERSION`](crate::PROTOCOL_VERSION).
        protocol_version: u16,
    },
    /// Enable the drive (only from `Disabled`; refused while a fault or an
    /// e-stop is latched).
    Enable,
    /// Disable the drive (zero current). Always accepted.
    Disable,
    /// Emergency stop: drive disabled at once, latched until `ClearFault`.
    EStop,
    /// Clear latched faults and the e-stop latch; the drive comes back
    /// `Disabled`, never enabled.
    ClearFault,
    /// Select what the set points mean. Accepted only while disabled.
    SetDriveMode(DriveMode),
    /// A set point for the current drive mode; its variant must match it.
    SetPoint(SetPoint),
    /// Gains of the device's own lower servo loops (position -> velocity -> current).
    SetServoGains(ServoGains),
    /// Telemetry rate in Hz (1..=capabilities.max_telemetry_rate_hz).
    SetTelemetryRate {
        /// Telemetry frames per second, Hz.
        rate_hz: u16,
    },
    /// Take the present torque reading as zero (only while disabled).
    TareTorque,
    /// Magnetic powder clutch: engage at this set torque, or uncouple.
    SetClutch {
        /// True to engage the clutch, false to uncouple it.
        engaged: bool,
        /// Set torque while engaged, N·m (0 ..= capabilities.clutch_max_nm).
        torque_nm: f32,
    },
    /// Feeds the watchdog; echoed back with the host's own timestamp so the
    /// host can measure the round trip.
    Heartbeat {
        /// Host clock when the heartbeat was sent, µs (the host's own epoch,
        /// for example since its link was opened).
        host_time_us: u64,
    },
    /// Make the motor's present position its zero (the MIT set-zero frame;
    /// only while disabled, sent out of motor mode).
    ZeroMotor,
}

/// What the set points command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DriveMode {
    /// Set points are torques at the reducer output; the device's current
    /// loop makes them.
    Torque,
    /// Set points are velocities of the reducer output; the device's
    /// velocity loop tracks them.
    Velocity,
    /// Set points are angles of the reducer output with velocity and
    /// acceleration feed-forward; the device's position loop tracks them.
    Position,
}

/// One set point. The variant must match the drive mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum SetPoint {
    /// For [`DriveMode::Torque`].
    Torque {
        /// Torque at the reducer output, N·m.
        torque_nm: f32,
    },
    /// For [`DriveMode::Velocity`].
    Velocity {
        /// Velocity of the reducer output, rad/s.
        velocity_rad_s: f32,
    },
    /// For [`DriveMode::Position`].
    Position {
        /// Angle of the reducer output, rad.
        angle_rad: f32,
        /// Velocity feed-forward, rad/s.
        velocity_rad_s: f32,
        /// Acceleration feed-forward, rad/s².
        accel_rad_s2: f32,
        /// Torque feed-forward at the reducer output, N·m: the load torque
        /// the station expects at `angle_rad` (torque loading: the ARC's
        /// model of the load), added to the motor's torque command so that
        /// the position loop needs no steady error to carry the load. 0 for
        /// position loading.
        torque_ff_nm: f32,
    },
}

impl SetPoint {
    /// The drive mode this set point belongs to.
    pub fn mode(&self) -> DriveMode {
        match self {
            SetPoint::Torque { .. } => DriveMode::Torque,
            SetPoint::Velocity { .. } => DriveMode::Velocity,
            SetPoint::Position { .. } => DriveMode::Position,
        }
    }

    /// True when every field is a finite number.
    pub fn is_finite(&self) -> bool {
        match *self {
            SetPoint::Torque { torque_nm } => torque_nm.is_finite(),
            SetPoint::Velocity { velocity_rad_s } => velocity_rad_s.is_finite(),
            SetPoint::Position {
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

/// Gains of the device's lower loops, all at the reducer output.
///
/// velocity_ref = velocity_ff + pos_kp_per_s * (angle_ref - angle)
/// torque_cmd   = inertia_ff_kg_m2 * accel_ff + vel_kp_nm_s_per_rad * e_v + vel_ki_nm_per_rad * ∫e_v dt
///                + dither_nm * (+1, −1, +1, … one sign per servo tick)
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ServoGains {
    /// Position loop gain, velocity reference per angle error, 1/s.
    pub pos_kp_per_s: f32,
    /// Velocity loop proportional gain, N·m·s/rad.
    pub vel_kp_nm_s_per_rad: f32,
    /// Velocity loop integral gain, N·m/rad (on the integrated velocity error).
    pub vel_ki_nm_per_rad: f32,
    /// Inertia the acceleration feed-forward is scaled by, kg·m².
    pub inertia_ff_kg_m2: f32,
    /// Amplitude of a square dither added to the motor torque by the
    /// position loops, N·m: its sign flips every servo tick (half the
    /// servo rate). It keeps the motor side sliding through its dry
    /// friction, so that the loop's integrator does not hunt between
    /// stick-slip steps around a held angle or torque. 0 turns it off; at
    /// most the device's torque limit.
    pub dither_nm: f32,
}

/// Device to host.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum DeviceMsg {
    /// Handshake reply.
    HelloReply(HandshakeReply),
    /// Periodic telemetry.
    Telemetry(Telemetry),
    /// The command of host frame `seq` was applied.
    Ack {
        /// `seq` of the host frame whose command was applied.
        seq: u32,
    },
    /// The command of host frame `seq` was refused.
    Reject {
        /// `seq` of the host frame whose command was refused.
        seq: u32,
        /// Why it was refused.
        reason: RejectReason,
    },
    /// A fault was raised (sent once per new fault; telemetry keeps the bits).
    Fault {
        /// Device clock when the fault was raised, µs since power-up.
        time_us: u64,
        /// All faults latched now, one bit per [`fault`] flag.
        faults: u16,
    },
    /// Answer to a heartbeat.
    HeartbeatEcho {
        /// `seq` of the host frame that carried the heartbeat.
        seq: u32,
        /// The heartbeat's `host_time_us`, returned unchanged, µs.
        host_time_us: u64,
    },
}

/// Firmware version, semantic-versioning style.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FirmwareVersion {
    /// Incremented on incompatible changes.
    pub major: u8,
    /// Incremented on compatible additions.
    pub minor: u8,
    /// Incremented on fixes.
    pub patch: u8,
}

/// Handshake reply: who the device is, what it can do, and how its board
/// has been since power-on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HandshakeReply {
    /// The device's [`PROTOCOL_VERSION`](crate::PROTOCOL_VERSION); the host
    /// refuses the device if it differs from its own.
    pub protocol_version: u16,
    /// Version of the firmware (or of the simulated rig).
    pub firmware: FirmwareVersion,
    /// Identifier of this device, as configured in its firmware.
    pub device_id: u32,
    /// What the device can do and the limits it enforces.
    pub capabilities: Capabilities,
    /// Reset cause and tick statistics since power-on.
    pub board: BoardHealth,
}

/// Why the board last started and what it counted before, kept in RAM that
/// survives a reset (not a power cycle). A host that sees a reset it did
/// not ask for can tell a watchdog reset after overrunning ticks from a
/// panic or a power dip. Sent with every handshake reply, so a `Hello`
/// reads the present figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct BoardHealth {
    /// Why this boot started.
    pub reset_cause: ResetCause,
    /// Boots since power-on, this one included.
    pub boots: u32,
    /// Of the resets since power-on, those by the independent watchdog
    /// (panics and faults end in one too).
    pub watchdog_resets: u32,
    /// Servo ticks that ran past their period, this boot.
    pub tick_overruns: u32,
    /// The same in the previous boot (the one the reset ended).
    pub tick_overruns_previous_boot: u32,
    /// Longest servo tick this boot, CPU cycles (72 per µs on the
    /// STM32F103, a period is 36 000 at 2 kHz); 0 when not measured (the
    /// simulated rig).
    pub tick_cycles_max: u32,
    /// The same in the previous boot.
    pub tick_cycles_max_previous_boot: u32,
}

impl BoardHealth {
    /// A board powered on just now, nothing counted.
    pub const POWER_ON: BoardHealth = BoardHealth {
        reset_cause: ResetCause::PowerOn,
        boots: 1,
        watchdog_resets: 0,
        tick_overruns: 0,
        tick_overruns_previous_boot: 0,
        tick_cycles_max: 0,
        tick_cycles_max_previous_boot: 0,
    };
}

impl Default for BoardHealth {
    fn default() -> Self {
        Self::POWER_ON
    }
}

/// Why the board started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ResetCause {
    /// Power-on (or brown-out): nothing was kept.
    PowerOn,
    /// The reset pin (button, debug probe).
    Pin,
    /// The independent watchdog: the servo tick stopped (overrunning ticks,
    /// a hang, a stack overflow's lockup).
    Watchdog,
    /// A software reset request.
    Software,
    /// A low-power-mode reset.
    LowPower,
    /// The panic handler stopped the board (safe stop), the watchdog reset it.
    Panic,
    /// The HardFault handler stopped the board, the watchdog reset it.
    HardFault,
    /// An interrupt without a handler stopped the board, the watchdog reset it.
    UnexpectedInterrupt,
    /// None of the reset flags was set.
    Unknown,
}

/// What the device can do and the limits it enforces whatever the host sends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Capabilities {
    /// Present telemetry rate.
    pub telemetry_rate_hz: u16,
    /// Highest telemetry rate the device accepts.
    pub max_telemetry_rate_hz: u16,
    /// Rate of the device's lower servo loops.
    pub servo_rate_hz: u32,
    /// The drive is disabled when no valid host frame arrives for this long.
    pub watchdog_ms: u16,
    /// Torque command limit at the reducer output.
    pub torque_limit_nm: f32,
    /// Measured torque beyond this raises `OVER_TORQUE`.
    pub torque_trip_nm: f32,
    /// Allowed range of the reducer output angle.
    pub angle_min_rad: f32,
    /// Upper end of the allowed reducer output angle (see `angle_min_rad`).
    pub angle_max_rad: f32,
    /// Velocity limit of the reducer output.
    pub velocity_limit_rad_s: f32,
    /// Highest clutch set torque.
    pub clutch_max_nm: f32,
    /// One bit per [`capability`] flag.
    pub flags: u16,
}

/// Bits of [`Capabilities::flags`].
pub mod capability {
    /// The device is the simulated rig, not hardware.
    pub const SIMULATED: u16 = 1 << 0;
    /// A torque transducer is fitted.
    pub const TORQUE_SENSOR: u16 = 1 << 1;
    /// A controllable powder clutch is fitted.
    pub const CLUTCH: u16 = 1 << 2;
    /// The device's own position/velocity servo loops are available.
    pub const SERVO_LOOPS: u16 = 1 << 3;
}

/// State of the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DriveState {
    /// The drive applies no current; the state after power-up and `ClearFault`.
    Disabled,
    /// The drive follows the set points of the present drive mode.
    Enabled,
    /// A fault is latched; the drive is off until `ClearFault`.
    Fault,
    /// The e-stop is latched; the drive is off until `ClearFault`.
    EStop,
}

/// Periodic telemetry. Angles and velocities at the reducer output side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    /// Device clock, microseconds since power-up.
    pub time_us: u64,
    /// Telemetry sequence number, +1 per telemetry frame (wrapping).
    pub seq: u32,
    /// Reducer output angle from the motor's own encoder (motor angle / ratio).
    pub motor_angle_rad: f32,
    /// Loaded-shaft angle from the shaft encoder.
    pub shaft_angle_rad: f32,
    /// Reducer output velocity (device's estimate).
    pub motor_velocity_rad_s: f32,
    /// Loaded-shaft velocity (device's estimate from the shaft encoder).
    pub shaft_velocity_rad_s: f32,
    /// Torque transducer reading, tared.
    pub torque_nm: f32,
    /// Motor phase current (q axis).
    pub current_a: f32,
    /// State of the drive at `time_us`.
    pub state: DriveState,
    /// Drive mode the set points are taken in.
    pub mode: DriveMode,
    /// One bit per [`fault`] flag.
    pub faults: u16,
    /// One bit per [`status`] flag.
    pub status: u16,
    /// `seq` of the last set point the device applied.
    pub last_setpoint_seq: u32,
}

/// Bits of [`Telemetry::faults`] and [`DeviceMsg::Fault`].
pub mod fault {
    /// No valid host frame arrived within the watchdog period.
    pub const WATCHDOG: u16 = 1 << 0;
    /// The measured torque exceeded the trip level.
    pub const OVER_TORQUE: u16 = 1 << 1;
    /// The reducer output left its allowed angle range.
    pub const ANGLE_LIMIT: u16 = 1 << 2;
    /// The reducer output exceeded its velocity limit.
    pub const OVER_VELOCITY: u16 = 1 << 3;
    /// The e-stop was pressed (host command or device button).
    pub const ESTOP: u16 = 1 << 4;
    /// The motor stopped answering on its bus (no reply for more than a few
    /// command periods) or its frames could not be sent.
    pub const MOTOR_COMM: u16 = 1 << 5;
    /// A sensor reading or a command the device computed was not a finite
    /// number; the reading was not taken and nothing was sent to the motor
    /// but its exit frame.
    pub const NOT_FINITE: u16 = 1 << 6;
}

/// Bits of [`Telemetry::status`].
pub mod status {
    /// The last set point was beyond a limit and was clamped.
    pub const LIMIT_CLAMPED: u16 = 1 << 0;
    /// The handshake has completed since power-up or the last watchdog trip.
    pub const HANDSHAKE_DONE: u16 = 1 << 1;
    /// The clutch is engaged.
    pub const CLUTCH_ENGAGED: u16 = 1 << 2;
    /// No set point for longer than the device's set-point timeout while
    /// enabled: the device holds the motor where it was (its own position
    /// loop) until the next set point, instead of keeping a stale command.
    pub const SETPOINT_STALE: u16 = 1 << 3;
    /// The motor's driver is in motor mode: it answered the device's enter
    /// frame and has not answered an exit frame since (the device repeats
    /// both until answered).
    pub const MOTOR_MODE: u16 = 1 << 4;
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RejectReason {
    /// The command needs the drive enabled.
    NotEnabled,
    /// The command needs the drive disabled.
    NotDisabled,
    /// A fault or the e-stop is latched; send `ClearFault` first.
    FaultLatched,
    /// The set point's variant does not match the drive mode.
    WrongMode,
    /// A value is NaN or infinite.
    NotFinite,
    /// A value is outside what the device accepts (for example a telemetry
    /// rate of 0 or a negative clutch torque).
    OutOfRange,
    /// No handshake yet: send `Hello` first.
    NoHandshake,
    /// The device has no such capability (for example no clutch).
    Unsupported,
    /// The motor has not answered on its bus yet (or has stopped): the
    /// drive cannot be enabled without knowing where the motor is.
    MotorOffline,
}

impl crate::framing::WireMessage for HostFrame {
    const VARIANTS: u32 = 13;
    const VARINTS_BEFORE_TAG: usize = 1;
}

impl crate::framing::WireMessage for DeviceMsg {
    const VARIANTS: u32 = 6;
    const VARINTS_BEFORE_TAG: usize = 0;
}
