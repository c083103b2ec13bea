//! What the control thread publishes. Nothing here can stall it: the
//! snapshot sits behind a mutex the control thread only ever `try_lock`s
//! (a reader holding it makes the control thread skip one publication, not
//! wait), the live samples and events go through bounded channels filled
//! with `try_send` (drops counted).

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use loadrig_control::{ChainConfig, Target};
use loadrig_link::LinkStats;
use loadrig_proto::{HandshakeReply, SetPoint, Telemetry};

use super::config::ControlMode;
use super::limits::RigLimits;
use super::reference::ProfileStatus;
use crate::gains::ServoGainsToml;

/// Where the session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionState {
    /// No link (not connected yet, or disconnected on purpose).
    Disconnected,
    /// Opening the port and shaking hands.
    Connecting,
    /// Link up; `armed` while the drive is enabled under control.
    Connected {
        /// The drive is enabled under control.
        armed: bool,
    },
    /// The link was just lost; a reconnect attempt follows shortly.
    LinkLost,
    /// Reconnecting after a loss (attempt 1, 2, ...).
    Reconnecting {
        /// The attempt under way, 1 for the first after the loss.
        attempt: u32,
    },
    /// Link up, but the device reports a latched fault or e-stop, or the
    /// session's e-stop is latched: nothing arms until `ClearFault`.
    Faulted,
}

impl SessionState {
    /// A short word for progress lines: `disconnected`, `armed`, ...
    pub fn label(&self) -> &'static str {
        match self {
            SessionState::Disconnected => "disconnected",
            SessionState::Connecting => "connecting",
            SessionState::Connected { armed: true } => "armed",
            SessionState::Connected { armed: false } => "disarmed",
            SessionState::LinkLost => "link-lost",
            SessionState::Reconnecting { .. } => "reconnecting",
            SessionState::Faulted => "faulted",
        }
    }

    /// `Connected { armed: true }`.
    pub fn is_armed(&self) -> bool {
        matches!(self, SessionState::Connected { armed: true })
    }
}

/// Counters of the control thread.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counters {
    /// Telemetry frames received.
    pub telemetry_frames: u64,
    /// Control steps run (one per fresh telemetry frame while armed).
    pub control_steps: u64,
    /// Telemetry frames skipped after a stall (recorded, not stepped on).
    pub stale_frames_skipped: u64,
    /// Set points sent.
    pub setpoints_sent: u64,
    /// Set points clamped into the rig's limits before sending.
    pub setpoints_clamped: u64,
    /// Links lost.
    pub link_losses: u64,
    /// Successful reconnects after a loss.
    pub reconnects: u64,
    /// Live samples dropped because the buffer was full.
    pub live_dropped: u64,
    /// Frames whose frame client's turn came too late (or not at all): no
    /// set point was sent for them.
    pub client_turns_late: u64,
    /// Events dropped because the event buffer was full.
    pub events_dropped: u64,
    /// Ground-truth samples of the simulated rig recorded.
    pub truth_samples: u64,
    /// Publications skipped because a reader held the snapshot.
    pub snapshots_skipped: u64,
    /// Set points the device refused (each one while armed disarms).
    pub setpoint_rejects: u64,
    /// `EStop` sent again because the device did not show it yet.
    pub estop_resends: u64,
    /// Times the device started holding on its own while armed.
    pub device_holds: u64,
}

/// The recording's progress.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingStatus {
    /// The present file; empty before a session that records from its
    /// first connect has opened one.
    pub path: Arc<Path>,
    /// On disk at the last check (once a second).
    pub size_bytes: u64,
    /// Session time recorded so far.
    pub duration_s: f64,
    /// Records the recorder dropped.
    pub dropped_records: u64,
    /// Why recording stopped, if it failed.
    pub error: Option<Arc<str>>,
}

/// The latest control step (or telemetry frame while disarmed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Latest {
    /// Session time of the frame, s.
    pub t_s: f64,
    /// The frame as the device sent it.
    pub telemetry: Telemetry,
    /// What the controller tracked (armed only).
    pub target: Option<Target>,
    /// The set point sent (armed only).
    pub setpoint: Option<SetPoint>,
    /// Target minus measured (shaft angle, or torque), armed only.
    pub error: Option<f64>,
}

/// The clutch as last acknowledged by the device.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ClutchStatus {
    /// Engaged (true) or released.
    pub engaged: bool,
    /// Its set torque, N·m (0 when released).
    pub torque_nm: f64,
    /// Seconds since it was engaged (None when released).
    pub engaged_for_s: Option<f64>,
}

/// Everything a display needs, as of the last publication.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Session time of this publication, s.
    pub t_s: f64,
    /// Where the session is.
    pub state: SessionState,
    /// The controller selected (running while armed).
    pub mode: ControlMode,
    /// The chain the session runs, with every live gain change.
    pub chain_config: ChainConfig,
    /// The device servo gains the session sends (with every live change).
    pub servo_gains: ServoGainsToml,
    /// The transport, e.g. `serial port /dev/pts/3 at 921600 baud`.
    pub port: Option<Arc<str>>,
    /// The device's handshake reply (last connect).
    pub handshake: Option<HandshakeReply>,
    /// The rig's limits from the handshake.
    pub limits: Option<RigLimits>,
    /// Link statistics (refreshed ten times a second).
    pub link: Option<LinkStats>,
    /// The latest frame and step (None before the first telemetry).
    pub latest: Option<Latest>,
    /// The session's e-stop latch.
    pub estop_latched: bool,
    /// The device's telemetry shows the e-stop (state `EStop`) since the
    /// latch; until then the session sends it again every 20 ms.
    pub estop_confirmed: bool,
    /// Armed, but the device holds the drive on its own: the set points are
    /// late (`SETPOINT_STALE`).
    pub device_holding: bool,
    /// Armed, and the device clamps the set points into its own limits
    /// (`LIMIT_CLAMPED`).
    pub device_clamping: bool,
    /// The clutch as the device last acknowledged it.
    pub clutch: ClutchStatus,
    /// The transducer was tared since the last connect.
    pub tared: bool,
    /// The profile running (None: none).
    pub profile: Option<ProfileStatus>,
    /// The present recording's progress, or why it failed.
    pub recording: RecordingStatus,
    /// The last error or refusal, for people.
    pub last_error: Option<Arc<str>>,
    /// The control thread failed (a bug): it e-stopped the drive if it
    /// could and no longer runs; nothing the window sends is acted on.
    pub control_failed: bool,
    /// The control thread's counters so far.
    pub counters: Counters,
    /// +1 per publication.
    pub version: u64,
}

/// One telemetry frame and the control step it drove (for live plots, and
/// for the lockstep harness's traces): the frame as the device sent it,
/// not a copy of some of its fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveSample {
    /// Session time, s.
    pub t_s: f64,
    /// The drive was armed at this frame.
    pub armed: bool,
    /// The frame as the device sent it.
    pub telemetry: Telemetry,
    /// What the controller tracked (armed only).
    pub target: Option<Target>,
    /// The set point sent (armed only).
    pub setpoint: Option<SetPoint>,
    /// The controller's internals of this step (armed only): ARC θ̂, e1,
    /// q_c, the observer's state, the lower loop's terms (for live plots).
    pub internals: Option<loadrig_control::Internals>,
}

/// Kinds of [`SessionEvent`] (also the `kind` recorded on `/events`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    /// A handshake succeeded (connect or reconnect).
    Connect,
    /// The link was closed on purpose (by the operator, at the session's
    /// end, or abandoned by fault injection).
    Disconnect,
    /// The device acknowledged the enable: the drive is under control.
    Arm,
    /// The drive was disabled (asked for, or forced by a loss or the device).
    Disarm,
    /// The e-stop was pressed, confirmed by the device, or reported latched
    /// by it.
    EStop,
    /// The device reported a fault, or the controller produced an unusable
    /// set point.
    Fault,
    /// The device's faults and the e-stop latch were cleared.
    FaultCleared,
    /// The link was lost.
    LinkLoss,
    /// A reconnect attempt starts.
    Reconnecting,
    /// A profile started.
    ProfileStart,
    /// A profile finished, was stopped or replaced, or was cut short (a
    /// disarm, a lost link).
    ProfileStop,
    /// The controller was set (`SetMode`).
    Mode,
    /// Gains changed.
    Gains,
    /// Set points began to be clamped into the limits (by the station or
    /// the device).
    Clamp,
    /// The transducer was tared, or the motor's position made its zero.
    Tare,
    /// The device acknowledged a clutch change.
    Clutch,
    /// A recording file began, or the recording went on in a new one.
    Recording,
    /// An error or a refusal, for people (also the device holding the drive
    /// on its own).
    Error,
    /// A note from whoever drives the session (a characterization's phase).
    Note,
}

impl EventKind {
    /// Its name, as recorded on `/events`: `connect`, `link_loss`, ...
    pub fn as_str(self) -> &'static str {
        match self {
            EventKind::Connect => "connect",
            EventKind::Disconnect => "disconnect",
            EventKind::Arm => "arm",
            EventKind::Disarm => "disarm",
            EventKind::EStop => "estop",
            EventKind::Fault => "fault",
            EventKind::FaultCleared => "fault_cleared",
            EventKind::LinkLoss => "link_loss",
            EventKind::Reconnecting => "reconnecting",
            EventKind::ProfileStart => "profile_start",
            EventKind::ProfileStop => "profile_stop",
            EventKind::Mode => "mode",
            EventKind::Gains => "gains",
            EventKind::Clamp => "clamp",
            EventKind::Tare => "tare",
            EventKind::Clutch => "clutch",
            EventKind::Recording => "recording",
            EventKind::Error => "error",
            EventKind::Note => "note",
        }
    }
}

/// Something that happened, as it happened.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionEvent {
    /// Session time, s.
    pub t_s: f64,
    /// When the control thread noticed it.
    pub at: Instant,
    /// What kind of thing.
    pub kind: EventKind,
    /// What happened, for people.
    pub detail: String,
}

/// Shared between the control thread and the handles.
#[derive(Debug)]
pub(crate) struct Shared {
    pub snapshot: Mutex<Snapshot>,
    /// Set by `Session::estop` from any thread; the control thread acts on
    /// it at its next loop turn even before the command arrives.
    pub estop: AtomicBool,
}
