//! What the rest of the station asks the control thread to do, and why it
//! may refuse.

use std::sync::mpsc::SyncSender;

use loadrig_control::ProfileDefinition;
use loadrig_proto::RejectReason;

use super::config::{ControlMode, GainUpdate, Port};

/// A command to the session's control thread. Every command is recorded
/// on `/commands`; the control thread takes them between two telemetry
/// frames, so each takes effect at a control-step boundary.
#[derive(Debug)]
pub enum Command {
    /// Open the port, shake hands, configure the device (drive mode, servo
    /// gains, clutch as last asked). The drive is disarmed after connecting.
    Connect(Port),
    /// Connect again to the last port (after `Disconnect` or `AbandonLink`).
    Reconnect,
    /// Disable the drive and close the link (no reconnect).
    Disconnect,
    /// Enable the drive and start controlling. Needs a healthy link, no
    /// latched fault or e-stop, and for torque modes the clutch engaged and
    /// the transducer tared.
    Arm,
    /// Disable the drive; the target holds.
    Disarm,
    /// Emergency stop: sent at once, latched in the session (also while the
    /// link is down: sent again on the next connect) until `ClearFault`.
    EStop,
    /// Clear the device's latched faults and the session's e-stop latch.
    /// The drive stays disarmed.
    ClearFault,
    /// Change the controller (only while disarmed).
    SetMode(ControlMode),
    /// Angle target of the loaded shaft, degrees (position modes): approached
    /// along the session's motion limits. Checked against the rig's range.
    SetTargetDeg(f64),
    /// Torque target, N·m (torque mode): approached at the slew limit.
    /// Checked against the rig's torque limit.
    SetTargetTorqueNm(f64),
    /// Start a loaded profile now (armed only); checked against the rig's
    /// limits first, refused with the reason otherwise.
    StartProfile {
        name: String,
        definition: ProfileDefinition,
        /// The profile's file as text (what a file of `name` would hold),
        /// attached to the recording when the profile starts; empty for
        /// none.
        text: String,
    },
    /// Stop the profile; the target holds where it is.
    StopProfile,
    /// New gains, applied atomically at the next step boundary and recorded.
    SetGains(Box<GainUpdate>),
    /// Take the present torque reading as zero (disarmed only).
    Tare,
    /// Make the motor's present position its zero (disarmed only; the MIT
    /// set-zero frame).
    ZeroMotor,
    /// Engage the powder clutch at `torque_nm`, or release it.
    SetClutch { engaged: bool, torque_nm: f64 },
    /// For tests of the device's watchdog: drop the link at once without a
    /// word to the device (no Disable), as a crashed station would. The
    /// device keeps running; nothing reconnects until `Reconnect`.
    AbandonLink,
    /// Finish the present recording and go on in a new file (disarmed only;
    /// refused when the session was given one file to record to). A change
    /// of mode does this by itself.
    NewRecording,
    /// Stop the session (sent by `Session::shutdown` and its drop).
    Shutdown,
    /// Fault injection: the control thread panics at this command, as a
    /// bug would (to test that it then e-stops the drive and says so).
    InjectPanic,
}

impl Command {
    /// The name recorded on `/commands`.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Connect(_) => "connect",
            Command::Reconnect => "reconnect",
            Command::Disconnect => "disconnect",
            Command::Arm => "arm",
            Command::Disarm => "disarm",
            Command::EStop => "estop",
            Command::ClearFault => "clear_fault",
            Command::SetMode(_) => "set_mode",
            Command::SetTargetDeg(_) => "set_target_deg",
            Command::SetTargetTorqueNm(_) => "set_target_torque_nm",
            Command::StartProfile { .. } => "start_profile",
            Command::StopProfile => "stop_profile",
            Command::SetGains(_) => "set_gains",
            Command::Tare => "tare",
            Command::ZeroMotor => "zero_motor",
            Command::SetClutch { .. } => "set_clutch",
            Command::AbandonLink => "abandon_link",
            Command::NewRecording => "new_recording",
            Command::Shutdown => "shutdown",
            Command::InjectPanic => "inject_panic",
        }
    }
}

/// Why a command was refused or failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    #[error("cannot {command}: no device is connected; connect first")]
    NotConnected { command: &'static str },
    #[error("cannot {command} while the drive is armed: disarm first")]
    MustDisarm { command: &'static str },
    #[error("cannot {command}: the drive is not armed; arm it first")]
    NotArmed { command: &'static str },
    #[error(
        "the e-stop is latched: find out why it was pressed, then clear it (ClearFault) and arm again"
    )]
    EStopLatched,
    #[error("cannot arm: {reason}")]
    NotReady { reason: String },
    #[error("{0}")]
    OutOfLimits(String),
    #[error("the profile {name} cannot start: {reason}")]
    Profile { name: String, reason: String },
    #[error("the device refused {command}: {reason:?} ({hint})")]
    Rejected {
        command: &'static str,
        reason: RejectReason,
        hint: &'static str,
    },
    #[error(
        "the device did not answer {command} within {timeout_ms} ms: check the link (the session stays disarmed)"
    )]
    NoAnswer {
        command: &'static str,
        timeout_ms: u64,
    },
    #[error("the link was lost before the device answered {command}; it stays disarmed")]
    LinkLost { command: &'static str },
    #[error("cannot connect to {port}: {message}")]
    Connect { port: String, message: String },
    #[error("the gains cannot be applied: {0}")]
    Gains(String),
    #[error("{0}")]
    Invalid(String),
    #[error("the session has stopped: start a new one")]
    Stopped,
    #[error("no answer from the session's control thread within {timeout_ms} ms")]
    Timeout { timeout_ms: u64 },
}

/// What the device's refusal means for the operator.
pub(crate) fn reject_hint(reason: RejectReason) -> &'static str {
    match reason {
        RejectReason::NotEnabled => "the drive is not enabled",
        RejectReason::NotDisabled => "disarm first",
        RejectReason::FaultLatched => "a fault or the e-stop is latched: clear it first",
        RejectReason::WrongMode => {
            "the set point does not match the drive mode: set the mode again"
        }
        RejectReason::NotFinite => "a value was not a finite number",
        RejectReason::OutOfRange => "a value is outside what the device accepts",
        RejectReason::NoHandshake => "the device lost the handshake: reconnect",
        RejectReason::Unsupported => "the device has no such capability",
        RejectReason::MotorOffline => {
            "the motor does not answer on its CAN bus: check its power, CAN wiring and termination"
        }
    }
}

/// A command on its way to the control thread, with where to answer.
pub(crate) struct Envelope {
    pub command: Command,
    pub reply: Option<SyncSender<Result<(), CommandError>>>,
}
