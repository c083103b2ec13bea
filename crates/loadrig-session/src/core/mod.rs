//! The session core: every rule of the live session, with no thread, no
//! port, no file and no clock of its own.
//!
//! [`SessionCore::handle`] takes the present time and one [`Input`] (a
//! decoded device message, an operator command, the outcome of a connect
//! attempt, a tick) and acts through an [`Io`]: the frames it sends, the
//! records it writes, the events and live samples it publishes. The state
//! is one explicit `Phase`. The live station's control thread
//! (`runtime.rs`) owns the link, the recorder and the channels and feeds
//! the core with the wall clock; the lockstep harness
//! (`experiments/harness.rs`) feeds the same core with the device's clock;
//! the tests in `tests.rs` feed it with a clock advanced by hand.
//!
//! The effects go out through the `Io` sink as they happen rather than
//! as a returned list: a frame's sequence number is the link's, known only
//! once it is written (pending acknowledgements are keyed by it); a write
//! that fails is a lost link, handled within the same call before anything
//! else is sent; and a control step allocates nothing.
//!
//! The rules are split along their seams: `connection.rs` (connecting,
//! link loss, reconnecting), `safety.rs` (arming, e-stop, faults, the
//! recording gate), `targets.rs` (mode, gains, targets, profiles, clutch,
//! tare) and `step.rs` (the device's messages and the control step).

mod connection;
mod ident;
mod safety;
mod step;
mod targets;
#[cfg(test)]
mod tests;

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::sync::mpsc::SyncSender;
use std::time::{Duration, Instant};

use loadrig_control::{Chain, ChainConfig, MotionLimits, PositionFeedback, Target};
use loadrig_link::{Backoff, LinkError, LinkStats};
use loadrig_proto::{DeviceMsg, DriveState, HandshakeReply, HostMsg, SetPoint, Telemetry};
use loadrig_record::{FileAttachment, Record};

use super::command::{CommandError, CoreCommand};
use super::config::{ControlMode, uses_device_servo};
use super::limits::RigLimits;
use super::reference::{ExternalTarget, SampleNote, TargetGen};
use super::state::{
    ClutchStatus, Counters, EventKind, Latest, LiveSample, RecordingStatus, SessionEvent,
    SessionState, Snapshot,
};
use crate::gains::{GainSets, ServoGainsToml};

/// Where the answer to an operator's command goes.
pub type Reply = SyncSender<Result<(), CommandError>>;

/// Telemetry older than this makes the link unhealthy for arming.
pub(crate) const HEALTHY_TELEMETRY_AGE: Duration = Duration::from_millis(100);
/// Arming is refused when more than this fraction of the frames from the
/// device failed to decode over the last second (or since the connect, if
/// that is shorter): a link that spoils frames fails its checks. A loaded
/// machine delays frames but spoils none; one flipped byte in a thousand
/// spoils about 4 % of the telemetry frames.
pub(crate) const HEALTHY_SPOILT_FRACTION: f64 = 0.1;
/// The window of that check.
pub(crate) const LINK_QUALITY_WINDOW: Duration = Duration::from_secs(1);
/// Link statistics for the snapshot are refreshed this often.
pub(crate) const LINK_REFRESH: Duration = Duration::from_millis(100);
/// `/link` records are written this often.
pub(crate) const LINK_RECORD: Duration = Duration::from_secs(1);
/// A drive found enabled while the session is disarmed is disabled again
/// at most this often.
pub(crate) const DISABLE_RETRY: Duration = Duration::from_millis(50);
/// An e-stop the device has not confirmed (its telemetry does not show
/// state `EStop`) is sent again this often.
pub(crate) const ESTOP_RETRY: Duration = Duration::from_millis(20);
/// An angle profile may start at most this far from the present target.
pub(crate) const PROFILE_START_TOLERANCE_RAD: f64 = 1e-3;

/// The link: where the core's frames go.
pub trait LinkSink {
    /// Frame and write `msg`; its sequence number. An error is a lost link
    /// (the core handles it).
    fn send(&mut self, msg: HostMsg) -> Result<u32, LinkError>;
    /// The present link's statistics (None without a link).
    fn link_stats(&mut self) -> Option<LinkStats>;
    /// A set point went out for the telemetry frame being handled.
    fn setpoint_sent(&mut self) {}
}

/// The recording: where the core's records go. The defaults record
/// nothing (a host without a recording implements none of it); the live
/// station arms only while [`RecordSink::recording`] holds.
pub trait RecordSink {
    /// Records are kept (false: the core does not build them).
    fn recording(&self) -> bool {
        false
    }
    /// A new recording file is being opened (arming waits for it).
    fn opening_recording(&self) -> bool {
        false
    }
    /// Keep one record.
    fn record(&mut self, _record: Record) {}
    /// Records the recorder dropped so far (for `/link`).
    fn dropped_records(&self) -> u64 {
        0
    }
    /// Add a metadata record.
    fn metadata(&mut self, _name: &str, _meta: BTreeMap<String, String>) {}
    /// Attach a file (a profile as started); the error says why not.
    fn attach(&mut self, _attachment: FileAttachment) -> Result<(), String> {
        Err("nothing is being recorded".into())
    }
    /// The mode changed: go on in a new file named by it (a session given
    /// one file keeps it: Ok). The error says why no new file was begun.
    fn split_recording(
        &mut self,
        _reason: &str,
        _mode: ControlMode,
        _chain: &ChainConfig,
        _servo: &ServoGainsToml,
    ) -> Result<(), String> {
        Ok(())
    }
}

/// What the core publishes: answers to commands, events, live samples.
pub trait PublishSink {
    /// Answer an operator's command. The live station holds the answers
    /// until it has published the state they lead to, so that whoever was
    /// answered sees it; the default answers at once.
    fn answer(&mut self, reply: Reply, result: Result<(), CommandError>) {
        let _ = reply.try_send(result);
    }
    /// Tell the window; false when the event was dropped (buffer full).
    fn event(&mut self, event: SessionEvent) -> bool;
    /// One control step for live plots; false when dropped.
    fn live(&mut self, sample: LiveSample) -> bool;
    /// Every telemetry frame handed to the core (the stale ones of a stall
    /// included, oldest first), for a client that must see all of them (a
    /// characterization's fits), unlike the live samples, which may be
    /// dropped. The default keeps none.
    fn frame(&mut self, _telemetry: &Telemetry) {}
}

/// What the core does to the world, through three sinks: the link, the
/// recording and what is published. The live station writes to its link,
/// its recorder and its channels; the lockstep harness to the simulated
/// rig (recording nothing); the tests to vectors.
pub trait Io: LinkSink + RecordSink + PublishSink {}

impl<T: LinkSink + RecordSink + PublishSink + ?Sized> Io for T {}

/// One thing that happened, for [`SessionCore::handle`].
pub enum Input<'a> {
    /// An operator's command (those about ports and files are the
    /// runtime's: see `runtime.rs`).
    Command(CoreCommand, Option<Reply>),
    /// A connect attempt starts (`port` as shown to people).
    Connecting {
        /// A reconnect after a loss, not the operator's connect.
        reconnect: bool,
        /// The port as shown to people.
        port: String,
    },
    /// The handshake succeeded.
    Connected(Connected),
    /// The connect attempt failed.
    ConnectFailed {
        /// Why it failed.
        error: &'a LinkError,
        /// It was a reconnect after a loss.
        reconnect: bool,
    },
    /// The link failed (lost, or the transport broke).
    LinkFailed(LinkError),
    /// The operator disconnected: the drive is disabled, the link closed.
    Disconnect {
        /// For the disconnect event, e.g. "disconnected by the operator".
        why: String,
    },
    /// The link was dropped without disabling the drive (fault injection).
    #[cfg(feature = "fault-injection")]
    Abandon,
    /// A message from the device other than telemetry.
    Device(DeviceMsg),
    /// The newest telemetry frame, and the ones that queued up before it
    /// (after a stall; recorded, not stepped on).
    Telemetry {
        /// The frame stepped on.
        newest: Telemetry,
        /// Older frames, oldest first (empty without a stall).
        stale: &'a [Telemetry],
        /// The target while armed, for a core configured to follow one
        /// (the lockstep harness's experiments); None otherwise.
        external: Option<ExternalTarget<'a>>,
    },
    /// The set point of an identification run for the latest telemetry
    /// frame (see [`CoreCommand::ArmIdentification`]): checked against the
    /// arming's maxima (a set point beyond them disarms, with the reason)
    /// and clamped into the handshake's limits, then sent. Nothing is sent
    /// while no identification is armed or arming.
    IdentSetPoint(crate::ident::IdentStep),
    /// The recording stopped (disk full, folder gone): the message.
    RecordingFailed(String),
    /// Nothing new: check timeouts, refresh the link's figures.
    Tick,
}

/// A handshake that succeeded.
pub struct Connected {
    /// The device's reply.
    pub handshake: HandshakeReply,
    /// The link as shown to people.
    pub port: Arc<str>,
    /// A reconnect after a loss, not the operator's connect.
    pub reconnect: bool,
    /// Answers the operator's Connect once the device has acknowledged the
    /// drive mode.
    pub reply: Option<Reply>,
    /// Appended to the connect event (e.g. the control thread's
    /// scheduling).
    pub note: String,
}

/// Where the session is: one state instead of flags.
#[derive(Debug)]
pub(crate) enum Phase {
    /// No link, none being made.
    Disconnected,
    /// A connect attempt runs (`attempt`: Some(n) for reconnect attempt n).
    Connecting { attempt: Option<u32> },
    /// The link is up.
    Linked(Drive),
    /// The link was lost; reconnecting after `failures` failed attempts,
    /// the next at `next_at`.
    Retrying { failures: u32, next_at: Instant },
}

/// The drive while linked.
#[derive(Debug)]
pub(crate) enum Drive {
    Disarmed,
    /// `Enable` sent, not acknowledged yet.
    Arming,
    /// Under control, tracking the target.
    Armed(Box<TargetGen>),
    /// An identification run: the set points come from its client.
    Identifying(ident::IdentRun),
}

/// What the core is built with.
#[derive(Debug, Clone)]
pub struct CoreConfig {
    /// The controller at the start.
    pub mode: ControlMode,
    /// The gain sets of every mode.
    pub gains: GainSets,
    /// Waits between reconnect attempts.
    pub backoff: Backoff,
    /// Reconnect on its own after a link loss.
    pub auto_reconnect: bool,
    /// How angle targets are approached: rate and acceleration limits.
    pub angle_motion: MotionLimits,
    /// Slew limit of torque targets, N·m/s.
    pub torque_slew_nm_per_s: f64,
    /// How long the device may take to acknowledge a command.
    pub ack_timeout: Duration,
    /// Arming needs a working recording (the live station). The lockstep
    /// harness records nothing and says so with false.
    pub require_recording: bool,
    /// After a stall, step the controller once per missed frame (oldest
    /// first, their commands not sent) before the step on the newest,
    /// instead of one step with the whole gap (the live station's choice:
    /// see `examples/stall_policy.rs`).
    pub catch_up: bool,
    /// Once armed, follow the target given with each telemetry input
    /// (`external` of [`Input::Telemetry`]) instead of the operator's.
    pub external_target: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum PendingKind {
    DriveMode,
    /// The device servo gains sent: the session takes them when the device
    /// accepts them.
    ServoGains(ServoGainsToml),
    Clutch {
        engaged: bool,
        torque_nm: f64,
    },
    Tare,
    ZeroMotor,
    Arm,
    ClearFault,
    /// The Enable of an identification run.
    IdentArm,
    /// The drive mode of an identification run.
    IdentDriveMode,
}

/// A command sent to the device and not yet acknowledged.
pub(crate) struct Pending {
    pub seq: u32,
    pub kind: PendingKind,
    pub command: &'static str,
    pub reply: Option<Reply>,
    pub deadline: Instant,
}

/// What the last control step did, for the snapshot.
#[derive(Clone, Copy)]
pub(crate) struct StepOut {
    pub target: Target,
    pub setpoint: SetPoint,
    pub seq: u32,
    pub note: SampleNote,
}

/// The e-stop latch: set by the operator (or the device's own e-stop),
/// cleared only by an acknowledged ClearFault.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EStopLatch {
    /// When `EStop` was last sent (None: not since the latch).
    pub sent_at: Option<Instant>,
    /// The device's telemetry shows state `EStop` since the latch.
    pub confirmed: bool,
}

/// Every rule of the session.
pub struct SessionCore {
    epoch: Instant,
    config: CoreConfig,
    phase: Phase,
    link: LinkFacts,
    control: Control,
    device: DeviceReports,
    rig: RigState,
    requests: Requests,
    health: Health,
}

/// What the device said at the last connect.
#[derive(Default)]
struct LinkFacts {
    port_name: Option<Arc<str>>,
    handshake: Option<HandshakeReply>,
    limits: Option<RigLimits>,
    /// The device metadata of the last connect, for every new file.
    device_metadata: Option<BTreeMap<String, String>>,
    /// Look at the faults of the first telemetry after a connect.
    check_faults: bool,
}

/// The controller: its mode and gains, its chain, and its run.
struct Control {
    mode: ControlMode,
    chain_config: ChainConfig,
    chain: Chain,
    servo_gains: ServoGainsToml,
    /// A target given while disarmed (SI), taken up at the next arm.
    pending_target: Option<f64>,
    prev_time_s: Option<f64>,
    last_step: Option<StepOut>,
    /// The chain failed (its output was not finite): disarmed, said once.
    control_failed: bool,
    /// The last set point sent was clamped into the rig's limits (one
    /// event per run of clamped steps).
    clamping: bool,
}

/// The device's latest telemetry and what its status bits say.
#[derive(Default)]
struct DeviceReports {
    latest: Option<Telemetry>,
    latest_at: Option<Instant>,
    latest_t_s: f64,
    drive_mode_ok: bool,
    /// Armed, but the device reports `SETPOINT_STALE`: it holds on its own.
    device_holding: bool,
    /// The device reports `LIMIT_CLAMPED` on the latest set point.
    device_clamping: bool,
}

/// What the operator set on the rig: the clutch, the tare, the e-stop.
#[derive(Default)]
struct RigState {
    clutch_wanted: Option<(bool, f64)>,
    clutch: ClutchStatus,
    clutch_since: Option<Instant>,
    tared: bool,
    estop: Option<EStopLatch>,
}

/// Requests to the device awaiting their reply.
#[derive(Default)]
struct Requests {
    pending: Vec<Pending>,
    last_disable: Option<Instant>,
}

/// The link's and the recording's health, for the snapshot.
#[derive(Default)]
struct Health {
    counters: Counters,
    last_link_refresh: Option<Instant>,
    last_link_record: Option<Instant>,
    link_stats: Option<LinkStats>,
    /// (when, valid frames, decode errors) of the present link at each
    /// refresh, over the last [`LINK_QUALITY_WINDOW`] and one before.
    link_quality: VecDeque<(Instant, u64, u64)>,
    last_error: Option<Arc<str>>,
    /// Why recording stopped, if it did (until a new file is in use).
    recording_error: Option<Arc<str>>,
    version: u64,
}

impl SessionCore {
    /// A disconnected session running `chain` (built from `chain_config`).
    pub fn new(
        epoch: Instant,
        config: CoreConfig,
        chain_config: ChainConfig,
        chain: Chain,
    ) -> SessionCore {
        SessionCore {
            epoch,
            phase: Phase::Disconnected,
            link: LinkFacts::default(),
            control: Control {
                mode: config.mode,
                chain_config,
                chain,
                servo_gains: config.gains.device,
                pending_target: None,
                prev_time_s: None,
                last_step: None,
                control_failed: false,
                clamping: false,
            },
            device: DeviceReports::default(),
            rig: RigState::default(),
            requests: Requests::default(),
            health: Health::default(),
            config,
        }
    }

    /// Act on `input` at `now`.
    pub fn handle(&mut self, now: Instant, input: Input<'_>, io: &mut dyn Io) {
        match input {
            Input::Command(command, reply) => self.command(now, command, reply, io),
            Input::Connecting { reconnect, port } => self.connecting(now, reconnect, &port, io),
            Input::Connected(c) => self.connected(now, c, io),
            Input::ConnectFailed { error, reconnect } => {
                self.connect_failed(now, error, reconnect, io)
            }
            Input::LinkFailed(error) => self.link_lost(now, error, io),
            Input::Disconnect { why } => self.disconnect(now, &why, io),
            #[cfg(feature = "fault-injection")]
            Input::Abandon => self.abandon(now, io),
            Input::Device(msg) => self.on_device_msg(now, msg, io),
            Input::Telemetry {
                newest,
                stale,
                external,
            } => self.on_telemetry(now, newest, stale, external, io),
            Input::IdentSetPoint(step) => self.ident_setpoint(now, step, io),
            Input::RecordingFailed(message) => self.recording_failed(now, message, io),
            Input::Tick => self.tick(now, io),
        }
    }

    // ------------------------------------------------------------ queries

    #[cfg(test)]
    pub(crate) fn phase(&self) -> &Phase {
        &self.phase
    }

    /// The link is up (the runtime holds a link exactly while this is true).
    pub(crate) fn is_linked(&self) -> bool {
        matches!(self.phase, Phase::Linked(_))
    }

    /// The drive is enabled and under control (acknowledged, not only asked).
    pub fn is_armed(&self) -> bool {
        matches!(self.phase, Phase::Linked(Drive::Armed(_)))
    }

    pub(crate) fn is_arming(&self) -> bool {
        matches!(self.phase, Phase::Linked(Drive::Arming))
    }

    /// Armed or arming (an identification run included): the drive is, or
    /// is about to be, enabled.
    pub(crate) fn drive_wanted(&self) -> bool {
        matches!(
            self.phase,
            Phase::Linked(Drive::Armed(_) | Drive::Arming | Drive::Identifying(_))
        )
    }

    /// The reconnect attempt is due.
    pub(crate) fn reconnect_due(&self, now: Instant) -> bool {
        matches!(self.phase, Phase::Retrying { next_at, .. } if now >= next_at)
    }

    /// When the next reconnect attempt is due (None: none planned).
    pub(crate) fn reconnect_at(&self) -> Option<Instant> {
        match self.phase {
            Phase::Retrying { next_at, .. } => Some(next_at),
            _ => None,
        }
    }

    /// Reconnect attempt number of the next attempt.
    pub(crate) fn next_attempt(&self) -> u32 {
        match self.phase {
            Phase::Retrying { failures, .. } => failures + 1,
            _ => 1,
        }
    }

    pub(crate) fn mode(&self) -> ControlMode {
        self.control.mode
    }

    pub(crate) fn chain_config(&self) -> &ChainConfig {
        &self.control.chain_config
    }

    pub(crate) fn servo_gains(&self) -> ServoGainsToml {
        self.control.servo_gains
    }

    pub(crate) fn counters(&self) -> Counters {
        self.health.counters
    }

    pub(crate) fn counters_mut(&mut self) -> &mut Counters {
        &mut self.health.counters
    }

    /// The last error the session reported (a refusal, why it disarmed).
    pub fn last_error(&self) -> Option<Arc<str>> {
        self.health.last_error.clone()
    }

    pub(crate) fn link_stats(&self) -> Option<LinkStats> {
        self.health.link_stats
    }

    #[cfg(test)]
    pub(crate) fn estop_latched(&self) -> bool {
        self.rig.estop.is_some()
    }

    /// A new file is in use: its predecessor's error no longer holds.
    pub(crate) fn recording_started(&mut self) {
        self.health.recording_error = None;
    }

    /// Recording stopped (and no new file is in use yet).
    pub(crate) fn recording_failed_already(&self) -> bool {
        self.health.recording_error.is_some()
    }

    /// The present profile target's value (SI), armed only.
    fn target_mut(&mut self) -> Option<&mut TargetGen> {
        match &mut self.phase {
            Phase::Linked(Drive::Armed(t)) => Some(t),
            _ => None,
        }
    }

    fn target(&self) -> Option<&TargetGen> {
        match &self.phase {
            Phase::Linked(Drive::Armed(t)) => Some(t),
            _ => None,
        }
    }

    // ------------------------------------------------------------ time, output

    pub(crate) fn t_s(&self, at: Instant) -> f64 {
        at.saturating_duration_since(self.epoch).as_secs_f64()
    }

    pub(crate) fn event(&mut self, now: Instant, kind: EventKind, detail: String, io: &mut dyn Io) {
        let t_s = self.t_s(now);
        tracing::info!("{} at {t_s:.3} s: {detail}", kind.as_str());
        if io.recording() {
            io.record(
                loadrig_record::Event {
                    t_s,
                    kind: kind.as_str().into(),
                    detail: detail.clone(),
                }
                .into(),
            );
        }
        let delivered = io.event(SessionEvent {
            t_s,
            at: now,
            kind,
            detail,
        });
        if !delivered {
            self.health.counters.events_dropped += 1;
        }
    }

    pub(crate) fn error(&mut self, now: Instant, message: String, io: &mut dyn Io) {
        self.health.last_error = Some(message.as_str().into());
        self.event(now, EventKind::Error, message, io);
    }

    pub(crate) fn record_command(
        &self,
        now: Instant,
        command: &str,
        args: serde_json::Value,
        io: &mut dyn Io,
    ) {
        if io.recording() {
            io.record(
                loadrig_record::OperatorCommand {
                    t_s: self.t_s(now),
                    command: command.into(),
                    args,
                }
                .into(),
            );
        }
    }

    /// Send `msg`; a failure is a lost link (handled here), giving None.
    pub(crate) fn send(&mut self, now: Instant, msg: HostMsg, io: &mut dyn Io) -> Option<u32> {
        if !self.is_linked() {
            return None;
        }
        match io.send(msg) {
            Ok(seq) => Some(seq),
            Err(e) => {
                self.link_lost(now, e, io);
                None
            }
        }
    }

    /// Send a command whose acknowledgement is awaited.
    pub(crate) fn send_pending(
        &mut self,
        now: Instant,
        msg: HostMsg,
        kind: PendingKind,
        command: &'static str,
        reply: Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<u32, CommandError> {
        match self.send(now, msg, io) {
            Some(seq) => {
                self.requests.pending.push(Pending {
                    seq,
                    kind,
                    command,
                    reply,
                    deadline: now + self.config.ack_timeout,
                });
                Ok(seq)
            }
            None => {
                if let Some(r) = reply {
                    io.answer(r, Err(CommandError::LinkLost { command }));
                }
                Err(CommandError::LinkLost { command })
            }
        }
    }

    pub(crate) fn require_link(&self, command: &'static str) -> Result<(), CommandError> {
        if self.is_linked() {
            Ok(())
        } else {
            Err(CommandError::NotConnected { command })
        }
    }

    pub(crate) fn require_disarmed(&self, command: &'static str) -> Result<(), CommandError> {
        if self.drive_wanted() {
            Err(CommandError::MustDisarm { command })
        } else {
            Ok(())
        }
    }

    fn has_capability(&self, flag: u16) -> bool {
        self.link
            .handshake
            .is_some_and(|h| h.capabilities.flags & flag != 0)
    }

    /// The state people see.
    pub(crate) fn state(&self) -> SessionState {
        match &self.phase {
            Phase::Linked(drive) => {
                let device_faulted = self
                    .device
                    .latest
                    .is_some_and(|t| matches!(t.state, DriveState::Fault | DriveState::EStop));
                if self.rig.estop.is_some() || device_faulted {
                    SessionState::Faulted
                } else {
                    SessionState::Connected {
                        armed: matches!(drive, Drive::Armed(_))
                            || matches!(drive, Drive::Identifying(r) if r.confirmed),
                    }
                }
            }
            Phase::Retrying { failures: 0, .. } => SessionState::LinkLost,
            Phase::Retrying { failures, .. } => SessionState::Reconnecting {
                attempt: failures + 1,
            },
            Phase::Connecting { attempt: Some(n) } => SessionState::Reconnecting { attempt: *n },
            Phase::Connecting { attempt: None } => SessionState::Connecting,
            Phase::Disconnected => SessionState::Disconnected,
        }
    }

    /// Everything a display needs; `recording` is the runtime's (it owns
    /// the file).
    pub(crate) fn snapshot(&mut self, now: Instant, recording: RecordingStatus) -> Snapshot {
        self.health.version += 1;
        let armed = self.is_armed();
        let latest = self.device.latest.map(|telemetry| {
            let step = self.control.last_step.filter(|_| armed);
            Latest {
                t_s: self.device.latest_t_s,
                telemetry,
                target: step.map(|s| s.target),
                setpoint: step.map(|s| s.setpoint),
                error: step.map(|s| self.error_of(&s.target, &telemetry)),
            }
        });
        Snapshot {
            t_s: self.t_s(now),
            state: self.state(),
            mode: self.control.mode,
            chain_config: self.control.chain_config,
            servo_gains: self.control.servo_gains,
            port: self.link.port_name.clone(),
            handshake: self.link.handshake,
            limits: self.link.limits,
            link: self.health.link_stats,
            latest,
            estop_latched: self.rig.estop.is_some(),
            estop_confirmed: self.rig.estop.is_some_and(|e| e.confirmed),
            device_holding: self.device.device_holding,
            device_clamping: self.device.device_clamping,
            clutch: ClutchStatus {
                engaged_for_s: self
                    .rig
                    .clutch_since
                    .map(|s| now.saturating_duration_since(s).as_secs_f64()),
                ..self.rig.clutch
            },
            tared: self.rig.tared,
            profile: self.target().and_then(|t| t.profile_status()),
            recording: RecordingStatus {
                error: self.health.recording_error.clone(),
                ..recording
            },
            last_error: self.health.last_error.clone(),
            control_failed: self.control.control_failed,
            counters: self.health.counters,
            version: self.health.version,
        }
    }

    /// Target minus measured, in the target's unit.
    fn error_of(&self, target: &Target, t: &Telemetry) -> f64 {
        match *target {
            Target::Angle { angle_rad, .. } => angle_rad - self.angle_feedback(t),
            Target::Torque { torque_nm } => torque_nm - f64::from(t.torque_nm),
        }
    }

    fn angle_feedback(&self, t: &Telemetry) -> f64 {
        match self.control.chain_config.position_feedback {
            PositionFeedback::Shaft => f64::from(t.shaft_angle_rad),
            PositionFeedback::Motor => f64::from(t.motor_angle_rad),
        }
    }

    // ------------------------------------------------------------ commands

    fn command(
        &mut self,
        now: Instant,
        command: CoreCommand,
        reply: Option<Reply>,
        io: &mut dyn Io,
    ) {
        let name = command.name();
        self.record_command(now, name, command.args(), io);
        let mut reply = reply;
        let result = self.execute(now, command, &mut reply, io);
        if let Err(e) = &result {
            self.error(now, format!("{name} refused: {e}"), io);
        }
        if let Some(r) = reply {
            io.answer(r, result);
        }
    }

    /// Run one command. Commands that wait for the device's answer take
    /// `reply` with them; the others are answered by the caller.
    fn execute(
        &mut self,
        now: Instant,
        command: CoreCommand,
        reply: &mut Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        match command {
            CoreCommand::Arm => self.arm(now, reply, io),
            CoreCommand::ArmIdentification(arm) => self.arm_identification(now, arm, reply, io),
            CoreCommand::Note(text) => {
                self.event(now, EventKind::Note, text, io);
                Ok(())
            }
            CoreCommand::Disarm => {
                self.disarm(now, "by the operator", io);
                Ok(())
            }
            CoreCommand::EStop => {
                self.do_estop(now, "e-stop requested by the operator", io);
                Ok(())
            }
            CoreCommand::ClearFault => self.clear_fault(now, reply, io),
            CoreCommand::SetMode(mode) => self.set_mode(now, mode, reply, io),
            CoreCommand::SetTargetDeg(deg) => self.set_angle_target(now, deg.to_radians(), io),
            CoreCommand::SetTargetTorqueNm(t) => self.set_torque_target(now, t, io),
            CoreCommand::StartProfile {
                name,
                definition,
                text,
            } => self.start_profile(now, name, &definition, text, io),
            CoreCommand::StopProfile => {
                if let Some(name) = self.target_mut().and_then(|t| t.stop_profile()) {
                    self.event(
                        now,
                        EventKind::ProfileStop,
                        format!("{name}: stopped by the operator; the target holds"),
                        io,
                    );
                }
                Ok(())
            }
            CoreCommand::SetGains(update) => self.set_gains(now, *update, reply, io),
            CoreCommand::Tare => self.tare(now, reply, io),
            CoreCommand::ZeroMotor => {
                self.require_disarmed("zero_motor")?;
                self.require_link("zero_motor")?;
                self.send_pending(
                    now,
                    HostMsg::ZeroMotor,
                    PendingKind::ZeroMotor,
                    "zero_motor",
                    reply.take(),
                    io,
                )
                .map(|_| ())
            }
            CoreCommand::SetClutch { engaged, torque_nm } => {
                self.set_clutch(now, engaged, torque_nm, reply, io)
            }
        }
    }

    // ------------------------------------------------------------ periodic

    /// Acknowledgements that did not come, and the link's figures.
    fn tick(&mut self, now: Instant, io: &mut dyn Io) {
        if self.requests.pending.iter().any(|p| p.deadline <= now) {
            let (late, rest): (Vec<Pending>, Vec<Pending>) =
                std::mem::take(&mut self.requests.pending)
                    .into_iter()
                    .partition(|p| p.deadline <= now);
            self.requests.pending = rest;
            let timeout_ms = self.config.ack_timeout.as_millis() as u64;
            for p in late {
                if p.kind == PendingKind::Arm && self.is_arming() {
                    self.phase = Phase::Linked(Drive::Disarmed);
                }
                if p.kind == PendingKind::IdentArm {
                    self.ident_failed(now, "the device did not acknowledge the Enable", io);
                }
                let e = CommandError::NoAnswer {
                    command: p.command,
                    timeout_ms,
                };
                self.error(now, e.to_string(), io);
                if let Some(r) = p.reply {
                    io.answer(r, Err(e));
                }
            }
        }
        let refresh = due(&mut self.health.last_link_refresh, now, LINK_REFRESH);
        let record = due(&mut self.health.last_link_record, now, LINK_RECORD);
        // The statistics are read once, and only when one of the two is due.
        if (refresh || record)
            && self.is_linked()
            && let Some(stats) = io.link_stats()
        {
            if refresh {
                self.health.link_stats = Some(stats);
                self.health
                    .link_quality
                    .push_back((now, stats.rx_frames, stats.decode_errors()));
                while self.health.link_quality.len() > 1
                    && self.health.link_quality[1].0 + LINK_QUALITY_WINDOW <= now
                {
                    self.health.link_quality.pop_front();
                }
            }
            if record {
                self.record_link(now, &stats, io);
            }
        }
    }

    pub(crate) fn record_link(&self, now: Instant, stats: &LinkStats, io: &mut dyn Io) {
        if io.recording() {
            io.record(super::records::link(self.t_s(now), stats, io.dropped_records()).into());
        }
    }

    /// The gains in force, recorded.
    pub(crate) fn record_gains(&self, now: Instant, io: &mut dyn Io) {
        self.record_gain_change(now, "chain", &self.control.chain_config, io);
        if uses_device_servo(&self.control.chain_config) {
            self.record_gain_change(now, "device_servo", &self.control.servo_gains, io);
        }
    }

    /// One `/gains` record: `controller`'s gains now in force.
    pub(crate) fn record_gain_change(
        &self,
        now: Instant,
        controller: &str,
        gains: &impl serde::Serialize,
        io: &mut dyn Io,
    ) {
        if io.recording() {
            io.record(
                loadrig_record::GainChange {
                    t_s: self.t_s(now),
                    controller: controller.into(),
                    gains: serde_json::to_value(gains).unwrap_or_default(),
                }
                .into(),
            );
        }
    }

    /// What every new file holds from its start: the gains in force, and
    /// the device's handshake of the last connect (if there was one).
    pub(crate) fn record_file_start(&self, now: Instant, io: &mut dyn Io) {
        self.record_gains(now, io);
        if let Some(meta) = &self.link.device_metadata {
            io.metadata(loadrig_record::metadata_names::DEVICE, meta.clone());
        }
    }

    /// The control thread failed: latch the e-stop and try to send it.
    /// True when it went out.
    pub(crate) fn after_panic(&mut self, _now: Instant, io: &mut dyn Io) -> bool {
        self.rig.estop = Some(EStopLatch {
            sent_at: None,
            confirmed: false,
        });
        if let Phase::Linked(drive) = &mut self.phase {
            *drive = Drive::Disarmed;
        }
        self.control.control_failed = true;
        self.is_linked() && io.send(HostMsg::EStop).is_ok()
    }
}

/// True (and `last` set to `now`) when `period` has passed since `last`.
fn due(last: &mut Option<Instant>, now: Instant, period: Duration) -> bool {
    let due = last.is_none_or(|at| now.saturating_duration_since(at) >= period);
    if due {
        *last = Some(now);
    }
    due
}
