//! What the rest of the station asks the control thread to do, and why it
//! may refuse.

use std::sync::mpsc::SyncSender;

use loadrig_control::ProfileDefinition;
use loadrig_proto::RejectReason;

use super::config::{ControlMode, GainUpdate, Port};

/// A command to the session's control thread. Every command is recorded
/// on `/commands`; the control thread takes them between two telemetry
/// frames, so each takes effect at a control-step boundary.
///
/// The session core takes [`Command::Core`]; the others are about ports,
/// files and the thread itself, and the runtime takes them. An operator's
/// [`CoreCommand`] converts into a `Command` (`CoreCommand::Arm.into()`),
/// so [`Session::send`](crate::Session::send) takes either.
#[derive(Debug)]
pub enum Command {
    /// One of the session core's commands.
    Core(CoreCommand),
    /// Open the port, shake hands, configure the device (drive mode, servo
    /// gains, clutch as last asked). The drive is disarmed after connecting.
    Connect(Port),
    /// Connect again to the last port (after `Disconnect` or a lost link).
    Reconnect,
    /// Disable the drive and close the link (no reconnect).
    Disconnect,
    /// Finish the present recording and go on in a new file (disarmed only;
    /// refused when the session was given one file to record to). A change
    /// of mode does this by itself.
    NewRecording,
    /// Stop the session (sent by `Session::shutdown` and its drop).
    Shutdown,
    /// Write one record from whoever drives the session (a test plan's
    /// marks on `/test`) to the present recording, as given; refused when
    /// nothing is being recorded.
    Record(Box<loadrig_record::Record>),
    /// Attach a file (a test plan as run) to the present recording; refused
    /// when nothing is being recorded.
    Attach(loadrig_record::FileAttachment),
    /// Hand every telemetry frame to a frame client and take its turns
    /// (see [`crate::client`]; [`Session::attach_client`](crate::Session::attach_client)
    /// sends it). One client at a time.
    AttachClient(crate::client::ClientEnds),
    /// Fault injection, for tests of the device's watchdog: drop the link
    /// at once without a word to the device (no Disable), as a crashed
    /// station would. The device keeps running; nothing reconnects until
    /// `Reconnect`.
    #[cfg(feature = "fault-injection")]
    AbandonLink,
    /// Fault injection: the control thread panics at this command, as a
    /// bug would (to test that it then e-stops the drive and says so).
    #[cfg(feature = "fault-injection")]
    InjectPanic,
}

/// What the session core does for an operator: the drive, the controller,
/// targets, profiles, gains, the clutch and the transducer.
#[derive(Debug)]
pub enum CoreCommand {
    /// Enable the drive and start controlling. Needs a healthy link, no
    /// latched fault or e-stop, and for torque modes the clutch engaged and
    /// the transducer tared.
    Arm,
    /// Arm an identification run (characterization): the drive enabled
    /// in the arming's drive mode, its set points given frame by frame
    /// ([`Input::IdentSetPoint`](crate::core::Input)) and checked against
    /// the arming's maxima, which are checked against the handshake first.
    /// Unlike `Arm` it needs neither the clutch engaged nor the transducer
    /// tared; it needs the clutch released in velocity mode, and an engaged
    /// clutch to hold more than 1.2 × the maximum torque. Answered once the
    /// device acknowledges the Enable; armed once its telemetry shows the
    /// drive enabled and the motor in motor mode. `Disarm` ends it.
    ArmIdentification(crate::ident::IdentArm),
    /// A note in the session's recording (an event of kind `note`), e.g.
    /// the characterization's phase as it starts.
    Note(String),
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
        /// The profile's name (its file's stem).
        name: String,
        /// Its segments.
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
    SetClutch {
        /// Engage (true) or release.
        engaged: bool,
        /// The clutch's set torque when engaged, N·m.
        torque_nm: f64,
    },
}

impl From<CoreCommand> for Command {
    fn from(c: CoreCommand) -> Self {
        Command::Core(c)
    }
}

impl Command {
    /// The name recorded on `/commands`.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Core(c) => c.name(),
            Command::Connect(_) => "connect",
            Command::Reconnect => "reconnect",
            Command::Disconnect => "disconnect",
            Command::NewRecording => "new_recording",
            Command::Shutdown => "shutdown",
            Command::Record(_) => "record",
            Command::Attach(_) => "attach",
            Command::AttachClient(_) => "attach_client",
            #[cfg(feature = "fault-injection")]
            Command::AbandonLink => "abandon_link",
            #[cfg(feature = "fault-injection")]
            Command::InjectPanic => "inject_panic",
        }
    }

    /// Its arguments as recorded on `/commands`.
    pub(crate) fn args(&self) -> serde_json::Value {
        match self {
            Command::Core(c) => c.args(),
            Command::Connect(port) => serde_json::json!({ "port": port.describe() }),
            _ => serde_json::json!({}),
        }
    }
}

impl CoreCommand {
    /// The name recorded on `/commands`.
    pub fn name(&self) -> &'static str {
        match self {
            CoreCommand::Arm => "arm",
            CoreCommand::ArmIdentification(_) => "arm_identification",
            CoreCommand::Note(_) => "note",
            CoreCommand::Disarm => "disarm",
            CoreCommand::EStop => "estop",
            CoreCommand::ClearFault => "clear_fault",
            CoreCommand::SetMode(_) => "set_mode",
            CoreCommand::SetTargetDeg(_) => "set_target_deg",
            CoreCommand::SetTargetTorqueNm(_) => "set_target_torque_nm",
            CoreCommand::StartProfile { .. } => "start_profile",
            CoreCommand::StopProfile => "stop_profile",
            CoreCommand::SetGains(_) => "set_gains",
            CoreCommand::Tare => "tare",
            CoreCommand::ZeroMotor => "zero_motor",
            CoreCommand::SetClutch { .. } => "set_clutch",
        }
    }

    /// Its arguments as recorded on `/commands`.
    pub(crate) fn args(&self) -> serde_json::Value {
        use serde_json::json;
        match self {
            CoreCommand::SetMode(mode) => json!({ "mode": mode.describe() }),
            CoreCommand::SetTargetDeg(deg) => json!({ "angle_deg": deg }),
            CoreCommand::SetTargetTorqueNm(t) => json!({ "torque_nm": t }),
            CoreCommand::StartProfile {
                name, definition, ..
            } => json!({
                "name": name,
                "segments": definition.segments.len(),
                "quantity": definition.quantity.map(|q| q.name()),
            }),
            CoreCommand::SetGains(u) => json!({
                "chain": u.chain.and_then(|c| serde_json::to_value(c).ok()),
                "device_servo": u.device_servo.and_then(|g| serde_json::to_value(g).ok()),
            }),
            CoreCommand::SetClutch { engaged, torque_nm } => {
                json!({ "engaged": engaged, "torque_nm": torque_nm })
            }
            CoreCommand::ArmIdentification(a) => json!({
                "drive_mode": format!("{:?}", a.drive_mode),
                "max_torque_nm": a.max_torque_nm,
                "max_velocity_rad_s": a.max_velocity_rad_s,
            }),
            CoreCommand::Note(text) => json!({ "text": text }),
            _ => json!({}),
        }
    }
}

/// Why a command was refused or failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// The command needs a link and there is none.
    #[error("cannot {command}: no device is connected; connect first")]
    NotConnected {
        /// What was asked, in words, e.g. "arm".
        command: &'static str,
    },
    /// The command is only taken while disarmed.
    #[error("cannot {command} while the drive is armed: disarm first")]
    MustDisarm {
        /// What was asked, in words, e.g. "change the lower loop's drive mode".
        command: &'static str,
    },
    /// The command is only taken while armed.
    #[error("cannot {command}: the drive is not armed; arm it first")]
    NotArmed {
        /// What was asked, in words, e.g. "start a profile".
        command: &'static str,
    },
    /// Arming refused: the session's e-stop latch is set.
    #[error(
        "the e-stop is latched: find out why it was pressed, then clear it (ClearFault) and arm again"
    )]
    EStopLatched,
    /// Arming (or a new recording) refused: a precondition is not met yet.
    #[error("cannot arm: {reason}")]
    NotReady {
        /// The unmet condition, for people (stale telemetry, a spoilt link,
        /// the clutch not engaged, the transducer not tared, no recording).
        reason: String,
    },
    /// A target outside the rig's limits from the handshake, or not finite:
    /// the message says which and the range.
    #[error("{0}")]
    OutOfLimits(String),
    /// A profile refused before it started.
    #[error("the profile {name} cannot start: {reason}")]
    Profile {
        /// The profile's name.
        name: String,
        /// Why: beyond the rig's limits, no handshake yet, ...
        reason: String,
    },
    /// The device answered the command with a `Reject`.
    #[error("the device refused {command}: {reason:?} ({hint})")]
    Rejected {
        /// The command refused, e.g. "arm".
        command: &'static str,
        /// The device's reason.
        reason: RejectReason,
        /// What the reason means for the operator.
        hint: &'static str,
    },
    /// The device did not acknowledge the command in time.
    #[error(
        "the device did not answer {command} within {timeout_ms} ms: check the link (the session stays disarmed)"
    )]
    NoAnswer {
        /// The command unanswered.
        command: &'static str,
        /// The acknowledgement timeout, ms.
        timeout_ms: u64,
    },
    /// The link was lost (or could not send) before the device answered.
    #[error("the link was lost before the device answered {command}; it stays disarmed")]
    LinkLost {
        /// The command unanswered.
        command: &'static str,
    },
    /// A connect or reconnect failed.
    #[error("cannot connect to {port}: {message}")]
    Connect {
        /// The port as shown to people.
        port: String,
        /// Why: the link's error, or why the built-in rig did not start.
        message: String,
    },
    /// The new gains (or the new mode's) do not validate or cannot be
    /// applied: the message.
    #[error("the gains cannot be applied: {0}")]
    Gains(String),
    /// The command makes no sense in this state (a torque target in a
    /// position mode, already connected, ...): the message says what to do.
    #[error("{0}")]
    Invalid(String),
    /// The control thread has ended: nothing is taken any more.
    #[error("the session has stopped: start a new one")]
    Stopped,
    /// [`Session::request`](crate::Session::request) waited in vain.
    #[error("no answer from the session's control thread within {timeout_ms} ms")]
    Timeout {
        /// How long it waited, ms.
        timeout_ms: u64,
    },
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
