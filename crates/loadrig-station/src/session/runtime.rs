//! The control thread: owns the link, the controller chain and the
//! recorder handle. Each telemetry frame drives one control step on this
//! thread (decode → controller → encode → write, no channel hop); commands
//! are taken between frames; state, live samples and events are published
//! without ever waiting for a reader.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, TryLockError};
use std::time::{Duration, Instant};

use loadrig_control::{
    Chain, ChainConfig, Controller, MotionLimits, PositionFeedback, Quantity, Reference, Target,
};
use loadrig_link::{
    Backoff, ConnectOptions, Link, LinkError, LinkStats, SerialTransport, Transport,
};
use loadrig_proto::{
    DeviceMsg, DriveState, HandshakeReply, HostMsg, SetPoint, Telemetry, capability, fault, status,
};
use loadrig_record::{GainChange, OperatorCommand, RecorderHandle, RecordingSummary};
use loadrig_sim::{SimulatedPty, TruthSample, start_simulated_pty};
use serde_json::json;

use super::command::{Command, CommandError, Envelope, reject_hint};
use super::config::{ControlMode, DEFAULT_BAUD, GainUpdate, Opener, Port, uses_device_servo};
use super::limits::RigLimits;
use super::records;
use super::reference::{SampleNote, TargetGen};
use super::state::{
    ClutchStatus, Counters, EventKind, Latest, LiveSample, RecordingStatus, SessionEvent,
    SessionState, Shared, Snapshot,
};
use crate::control_io;
use crate::experiments::gains::{GainSets, ServoGainsToml};

type Reply = SyncSender<Result<(), CommandError>>;

/// Telemetry older than this makes the link unhealthy for arming.
const HEALTHY_TELEMETRY_AGE: Duration = Duration::from_millis(100);
/// Arming is refused when more than this fraction of the frames from the
/// device failed to decode over the last second (or since the connect, if
/// that is shorter): a link that spoils frames fails its checks. A loaded
/// machine delays frames but spoils none; one flipped byte in a thousand
/// spoils about 4 % of the telemetry frames.
const HEALTHY_SPOILT_FRACTION: f64 = 0.1;
/// The window of that check.
const LINK_QUALITY_WINDOW: Duration = Duration::from_secs(1);
/// Link statistics for the snapshot are refreshed this often.
const LINK_REFRESH: Duration = Duration::from_millis(100);
/// `/link` records and the recording's size are updated this often.
const LINK_RECORD: Duration = Duration::from_secs(1);
/// A drive found enabled while the session is disarmed is disabled again
/// at most this often.
const DISABLE_RETRY: Duration = Duration::from_millis(50);
/// An e-stop the device has not confirmed (its telemetry does not show
/// state `EStop`) is sent again this often.
const ESTOP_RETRY: Duration = Duration::from_millis(20);
/// The longest the idle loop waits for a command.
const IDLE_WAIT: Duration = Duration::from_millis(10);
/// Metadata record of the simulated rig's counters (written when it stops):
/// `clock_slips`, `slipped_us` (time its clock fell behind the wall clock
/// when starved of CPU), `frames_dropped`, `bytes_in`, `bytes_out`, `pty`.
pub const SIMULATOR_METADATA: &str = "simulator";
/// An angle profile may start at most this far from the present target.
const PROFILE_START_TOLERANCE_RAD: f64 = 1e-3;

/// What the session reports when it ends.
#[derive(Debug, Clone)]
pub struct SessionReport {
    /// The finished recording (or why finishing it failed).
    pub recording: Option<Result<RecordingSummary, String>>,
    pub counters: Counters,
    pub last_error: Option<Arc<str>>,
    /// The link statistics of the last link.
    pub link: Option<LinkStats>,
}

/// The port to (re)connect to.
enum PortSlot {
    /// `usb`: what the port was when first opened, so that a reconnect
    /// finds the device again if it comes back under another name.
    Serial {
        path: String,
        baud: u32,
        usb: Option<loadrig_link::usb::UsbIdentity>,
    },
    Simulated {
        pty: SimulatedPty,
    },
    Opener {
        name: String,
        open: Opener,
    },
}

impl PortSlot {
    fn open(&mut self) -> Result<Box<dyn Transport>, LinkError> {
        match self {
            PortSlot::Serial { path, baud, usb } => {
                if let Some(id) = usb
                    && let Some(moved) =
                        loadrig_link::usb::relocate(path, id, &loadrig_link::usb::usb_ports())
                {
                    tracing::warn!("the device {id} is now {moved} (it was {path}): opening that");
                    *path = moved;
                }
                let transport = SerialTransport::open(path, *baud)?;
                if usb.is_none() {
                    *usb = loadrig_link::usb::identity_of(path);
                }
                Ok(Box::new(transport))
            }
            PortSlot::Simulated { pty } => Ok(Box::new(SerialTransport::open(
                &pty.path_str(),
                DEFAULT_BAUD,
            )?)),
            PortSlot::Opener { open, .. } => open(),
        }
    }

    fn describe(&self) -> String {
        match self {
            PortSlot::Serial { path, baud, .. } => format!("{path} at {baud} baud"),
            PortSlot::Simulated { pty } => format!("the simulated rig on {}", pty.path().display()),
            PortSlot::Opener { name, .. } => name.clone(),
        }
    }
}

struct ReconnectPlan {
    /// Failed attempts so far.
    failures: u32,
    next_at: Instant,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum PendingKind {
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
}

/// A command sent to the device and not yet acknowledged.
struct Pending {
    seq: u32,
    kind: PendingKind,
    command: &'static str,
    reply: Option<Reply>,
    deadline: Instant,
}

/// What the last control step did, for the snapshot.
#[derive(Clone, Copy)]
struct StepOut {
    target: Target,
    setpoint: SetPoint,
    seq: u32,
    note: SampleNote,
}

/// A recording being finished on a thread of its own: its size in bytes,
/// or why it failed.
type FinishingRecording = std::thread::JoinHandle<Result<u64, String>>;

/// How long the end of a session waits for a file being opened or finished
/// off the control thread before it gives up on it (and says so).
const FINISH_WAIT: Duration = Duration::from_secs(10);

/// A new recording's file being opened off the control thread.
struct OpeningRecording {
    reason: String,
    rx: Receiver<Result<RecorderHandle, String>>,
    /// The operator's NewRecording, answered once the file is in use.
    reply: Option<Reply>,
}

/// Everything the control thread owns.
pub(crate) struct Runtime {
    epoch: Instant,
    rx: Receiver<Envelope>,
    shared: Arc<Shared>,
    live_tx: Option<SyncSender<LiveSample>>,
    events_tx: SyncSender<SessionEvent>,
    recorder: Option<RecorderHandle>,
    recording_path: Arc<Path>,
    plan: super::RecordingPlan,
    /// Session time at which the present recording began, s.
    recording_started_s: f64,
    /// Recordings being finished off the control thread (after a switch to
    /// a new file).
    finishing: Vec<(Arc<Path>, FinishingRecording)>,
    /// The next file, while its thread opens it.
    opening: Option<OpeningRecording>,
    /// The device metadata of the last connect, for every new file.
    device_metadata: Option<std::collections::BTreeMap<String, String>>,

    connect_options: ConnectOptions,
    reconnect_handshake_timeout: Duration,
    backoff: Backoff,
    auto_reconnect: bool,
    angle_motion: MotionLimits,
    torque_slew_nm_per_s: f64,
    ack_timeout: Duration,
    gains: GainSets,
    rig_config_known: bool,

    link: Option<Link<Box<dyn Transport>>>,
    port: Option<PortSlot>,
    port_name: Option<Arc<str>>,
    truth_rx: Option<Receiver<TruthSample>>,
    can_rx: Option<Receiver<loadrig_sim::BusFrame>>,
    handshake: Option<HandshakeReply>,
    limits: Option<RigLimits>,
    reconnect: Option<ReconnectPlan>,
    connecting: bool,
    /// Answered when the device acknowledged the drive mode after a connect.
    connect_reply: Option<Reply>,
    /// Look at the faults of the first telemetry after a connect.
    check_faults: bool,

    mode: ControlMode,
    chain_config: ChainConfig,
    chain: Chain,
    servo_gains: ServoGainsToml,
    armed: bool,
    target: Option<TargetGen>,
    /// A target given while disarmed (SI), taken up at the next arm.
    pending_target: Option<f64>,
    prev_time_s: Option<f64>,
    latest: Option<Telemetry>,
    latest_at: Option<Instant>,
    latest_t_s: f64,
    last_step: Option<StepOut>,
    drive_mode_ok: bool,
    clutch_wanted: Option<(bool, f64)>,
    clutch: ClutchStatus,
    clutch_since: Option<Instant>,
    tared: bool,
    estop_latched: bool,
    /// When `EStop` was last sent (None: not since the latch).
    estop_sent_at: Option<Instant>,
    /// The device's telemetry shows state `EStop` since the latch.
    estop_confirmed: bool,
    /// Armed, but the device reports `SETPOINT_STALE`: it holds on its own.
    device_holding: bool,
    /// The device reports `LIMIT_CLAMPED` on the latest set point.
    device_clamping: bool,
    pending: Vec<Pending>,
    last_disable: Option<Instant>,
    clamping: bool,

    counters: Counters,
    last_link_refresh: Instant,
    last_link_record: Instant,
    link_stats: Option<LinkStats>,
    /// (when, valid frames, decode errors) of the present link at each
    /// refresh, over the last [`LINK_QUALITY_WINDOW`] and one before.
    link_quality: VecDeque<(Instant, u64, u64)>,
    last_error: Option<Arc<str>>,
    recording_size_bytes: u64,
    recording_error: Option<Arc<str>>,
    version: u64,
    stale: Vec<Telemetry>,
    /// The control thread's scheduling (recorded at each connect).
    priority: loadrig_link::priority::Priority,
    stop: bool,
    /// The loop panicked (see [`Runtime::after_panic`]).
    control_failed: bool,
}

/// What [`Runtime::new`] is given by `Session::start`.
pub(crate) struct RuntimeParts {
    pub epoch: Instant,
    pub rx: Receiver<Envelope>,
    pub shared: Arc<Shared>,
    pub live_tx: Option<SyncSender<LiveSample>>,
    pub events_tx: SyncSender<SessionEvent>,
    /// None for a session that records from its first connect.
    pub recorder: Option<RecorderHandle>,
    /// Its path (empty without a recorder), as published at the start.
    pub recording_path: Arc<Path>,
    pub plan: super::RecordingPlan,
    pub config: super::SessionConfig,
    pub chain_config: ChainConfig,
    pub chain: Chain,
}

impl Runtime {
    pub(crate) fn new(p: RuntimeParts) -> Runtime {
        let c = p.config;
        let now = Instant::now();
        Runtime {
            epoch: p.epoch,
            rx: p.rx,
            shared: p.shared,
            live_tx: p.live_tx,
            events_tx: p.events_tx,
            recorder: p.recorder,
            recording_path: p.recording_path,
            plan: p.plan,
            recording_started_s: 0.0,
            finishing: Vec::new(),
            opening: None,
            device_metadata: None,
            connect_options: c.connect,
            reconnect_handshake_timeout: c.reconnect_handshake_timeout,
            backoff: c.backoff,
            auto_reconnect: c.auto_reconnect,
            angle_motion: c.angle_motion,
            torque_slew_nm_per_s: c.torque_slew_nm_per_s,
            ack_timeout: c.ack_timeout,
            gains: c.gains,
            rig_config_known: !c.rig_config_toml.is_empty(),
            link: None,
            port: None,
            port_name: None,
            truth_rx: None,
            can_rx: None,
            handshake: None,
            limits: None,
            reconnect: None,
            connecting: false,
            connect_reply: None,
            check_faults: false,
            mode: c.mode,
            chain_config: p.chain_config,
            chain: p.chain,
            servo_gains: c.gains.device,
            armed: false,
            target: None,
            pending_target: None,
            prev_time_s: None,
            latest: None,
            latest_at: None,
            latest_t_s: 0.0,
            last_step: None,
            drive_mode_ok: false,
            clutch_wanted: None,
            clutch: ClutchStatus::default(),
            clutch_since: None,
            tared: false,
            estop_latched: false,
            estop_sent_at: None,
            estop_confirmed: false,
            device_holding: false,
            device_clamping: false,
            pending: Vec::new(),
            last_disable: None,
            clamping: false,
            counters: Counters::default(),
            last_link_refresh: now,
            last_link_record: now,
            link_stats: None,
            link_quality: VecDeque::new(),
            last_error: None,
            recording_size_bytes: 0,
            recording_error: None,
            version: 0,
            stale: Vec::with_capacity(64),
            priority: loadrig_link::priority::Priority::Unchanged,
            stop: false,
            control_failed: false,
        }
    }

    /// The control thread's loop, until `Shutdown` (or every handle is gone).
    pub(crate) fn run(mut self) -> SessionReport {
        self.priority = loadrig_link::priority::raise_this_thread();
        tracing::info!("control thread: {}", self.priority);
        self.publish();
        loop {
            let turn = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.turn()));
            match turn {
                Ok(true) => break,
                Ok(false) => {}
                Err(payload) => {
                    self.after_panic(payload.as_ref());
                    break;
                }
            }
        }
        self.finish()
    }

    /// A panic in a turn of the loop (a bug): the drive is e-stopped over
    /// the link if there is one, the window is told, and the loop ends (the
    /// recording is finished as at a shutdown). Nothing after a panic is
    /// trusted to control the rig.
    fn after_panic(&mut self, payload: &(dyn std::any::Any + Send)) {
        let what = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic without a message".into());
        let stopped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            self.estop_latched = true;
            self.armed = false;
            self.target = None;
            self.link.is_some() && self.send(HostMsg::EStop).is_some()
        }))
        .unwrap_or(false);
        let message = format!(
            "the control thread failed ({what}) and stopped; {}; restart the station (the recording is finished)",
            if stopped {
                "it sent the device an e-stop"
            } else {
                "it could not send an e-stop: the device's watchdog disables the drive within its period; cut the motor's power if unsure"
            }
        );
        tracing::error!("{message}");
        self.control_failed = true;
        self.last_error = Some(message.as_str().into());
        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            self.event(EventKind::Error, message);
            self.publish();
        }));
    }

    /// One turn of the loop; true when the session is to stop.
    fn turn(&mut self) -> bool {
        {
            if self.link.is_some() {
                self.drain_commands();
            } else {
                self.wait_for_commands();
            }
            if self.shared.estop.swap(false, Ordering::SeqCst) {
                self.record_command("estop", json!({ "via": "Session::estop" }));
                self.do_estop("e-stop requested by the operator");
            }
            if self.stop {
                return true;
            }
            if self.link.is_some() {
                self.service_link();
            } else if self
                .reconnect
                .as_ref()
                .is_some_and(|p| Instant::now() >= p.next_at)
            {
                self.attempt_reconnect();
            }
            self.housekeeping();
            self.publish();
        }
        false
    }

    // ------------------------------------------------------------ time, output

    fn t_s(&self, at: Instant) -> f64 {
        at.saturating_duration_since(self.epoch).as_secs_f64()
    }

    fn now_s(&self) -> f64 {
        self.t_s(Instant::now())
    }

    fn event(&mut self, kind: EventKind, detail: String) {
        let at = Instant::now();
        let t_s = self.t_s(at);
        tracing::info!("{} at {t_s:.3} s: {detail}", kind.as_str());
        if let Some(r) = &self.recorder {
            r.record(loadrig_record::Event {
                t_s,
                kind: kind.as_str().into(),
                detail: detail.clone(),
            });
        }
        let e = SessionEvent {
            t_s,
            at,
            kind,
            detail,
        };
        if let Err(TrySendError::Full(_)) = self.events_tx.try_send(e) {
            self.counters.events_dropped += 1;
        }
    }

    fn error(&mut self, message: String) {
        self.last_error = Some(message.as_str().into());
        self.event(EventKind::Error, message);
    }

    fn record_command(&self, command: &str, args: serde_json::Value) {
        if let Some(r) = &self.recorder {
            r.record(OperatorCommand {
                t_s: self.now_s(),
                command: command.into(),
                args,
            });
        }
    }

    fn state(&self) -> SessionState {
        if self.link.is_some() {
            let device_faulted = self
                .latest
                .is_some_and(|t| matches!(t.state, DriveState::Fault | DriveState::EStop));
            if self.estop_latched || device_faulted {
                SessionState::Faulted
            } else {
                SessionState::Connected { armed: self.armed }
            }
        } else if let Some(plan) = &self.reconnect {
            if plan.failures == 0 && !self.connecting {
                SessionState::LinkLost
            } else {
                SessionState::Reconnecting {
                    attempt: plan.failures + 1,
                }
            }
        } else if self.connecting {
            SessionState::Connecting
        } else {
            SessionState::Disconnected
        }
    }

    /// Publish the snapshot if no reader holds it (never waits).
    fn publish(&mut self) {
        let snapshot = self.snapshot();
        match self.shared.snapshot.try_lock() {
            Ok(mut g) => *g = snapshot,
            Err(TryLockError::Poisoned(p)) => *p.into_inner() = snapshot,
            Err(TryLockError::WouldBlock) => self.counters.snapshots_skipped += 1,
        }
    }

    fn snapshot(&mut self) -> Snapshot {
        self.version += 1;
        let now = Instant::now();
        let latest = self.latest.map(|telemetry| {
            let step = self.last_step.filter(|_| self.armed);
            Latest {
                t_s: self.latest_t_s,
                telemetry,
                target: step.map(|s| s.target),
                setpoint: step.map(|s| s.setpoint),
                error: step.map(|s| self.error_of(&s.target, &telemetry)),
            }
        });
        Snapshot {
            t_s: self.t_s(now),
            state: self.state(),
            mode: self.mode,
            chain_config: self.chain_config,
            servo_gains: self.servo_gains,
            port: self.port_name.clone(),
            handshake: self.handshake,
            limits: self.limits,
            link: self.link_stats,
            latest,
            estop_latched: self.estop_latched,
            estop_confirmed: self.estop_latched && self.estop_confirmed,
            device_holding: self.device_holding,
            device_clamping: self.device_clamping,
            clutch: ClutchStatus {
                engaged_for_s: self
                    .clutch_since
                    .map(|s| now.saturating_duration_since(s).as_secs_f64()),
                ..self.clutch
            },
            tared: self.tared,
            profile: self.target.as_ref().and_then(|t| t.profile_status()),
            recording: RecordingStatus {
                path: self.recording_path.clone(),
                size_bytes: self.recording_size_bytes,
                duration_s: (self.now_s() - self.recording_started_s).max(0.0),
                dropped_records: self.recorder.as_ref().map_or(0, |r| r.dropped()),
                error: self.recording_error.clone(),
            },
            last_error: self.last_error.clone(),
            control_failed: self.control_failed,
            counters: self.counters,
            version: self.version,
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
        match self.chain_config.position_feedback {
            PositionFeedback::Shaft => f64::from(t.shaft_angle_rad),
            PositionFeedback::Motor => f64::from(t.motor_angle_rad),
        }
    }

    // ------------------------------------------------------------ commands

    fn drain_commands(&mut self) {
        loop {
            match self.rx.try_recv() {
                Ok(env) => self.handle(env),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    self.stop = true;
                    break;
                }
            }
            if self.stop {
                break;
            }
        }
    }

    fn wait_for_commands(&mut self) {
        let now = Instant::now();
        let wait = self
            .reconnect
            .as_ref()
            .map_or(IDLE_WAIT, |p| p.next_at.saturating_duration_since(now))
            .min(IDLE_WAIT);
        match self.rx.recv_timeout(wait) {
            Ok(env) => {
                self.handle(env);
                if !self.stop {
                    self.drain_commands();
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => self.stop = true,
        }
    }

    fn handle(&mut self, env: Envelope) {
        let Envelope { command, reply } = env;
        let name = command.name();
        let args = command_args(&command);
        self.record_command(name, args);
        let mut reply = reply;
        let result = self.execute(command, &mut reply);
        if let Err(e) = &result {
            self.error(format!("{name} refused: {e}"));
        }
        if let Some(r) = reply {
            let _ = r.try_send(result);
        }
    }

    /// Run one command. Commands that wait for the device's answer take
    /// `reply` with them; the others are answered by the caller.
    fn execute(&mut self, command: Command, reply: &mut Option<Reply>) -> Result<(), CommandError> {
        match command {
            Command::Connect(port) => self.connect(port, reply),
            Command::Reconnect => self.reconnect_now(reply),
            Command::Disconnect => {
                self.disconnect("disconnected by the operator");
                Ok(())
            }
            Command::Arm => self.arm(reply),
            Command::Disarm => {
                self.disarm("by the operator");
                Ok(())
            }
            Command::EStop => {
                self.do_estop("e-stop requested by the operator");
                Ok(())
            }
            Command::ClearFault => self.clear_fault(reply),
            Command::SetMode(mode) => self.set_mode(mode, reply),
            Command::SetTargetDeg(deg) => self.set_angle_target(deg.to_radians()),
            Command::SetTargetTorqueNm(t) => self.set_torque_target(t),
            Command::StartProfile {
                name,
                definition,
                text,
            } => self.start_profile(name, &definition, text),
            Command::StopProfile => {
                if let Some(name) = self.target.as_mut().and_then(|t| t.stop_profile()) {
                    self.event(
                        EventKind::ProfileStop,
                        format!("{name}: stopped by the operator; the target holds"),
                    );
                }
                Ok(())
            }
            Command::SetGains(update) => self.set_gains(*update, reply),
            Command::Tare => self.tare(reply),
            Command::ZeroMotor => {
                self.require_disarmed("zero_motor")?;
                self.require_link("zero_motor")?;
                self.send_pending(
                    HostMsg::ZeroMotor,
                    PendingKind::ZeroMotor,
                    "zero_motor",
                    reply.take(),
                )
            }
            Command::SetClutch { engaged, torque_nm } => self.set_clutch(engaged, torque_nm, reply),
            Command::AbandonLink => {
                self.abandon_link();
                Ok(())
            }
            Command::NewRecording => {
                self.require_disarmed("start a new recording")?;
                self.new_recording("asked for by the operator", reply)
            }
            Command::Shutdown => {
                self.stop = true;
                Ok(())
            }
            Command::InjectPanic => panic!("fault injection: InjectPanic"),
        }
    }

    /// Send `msg`; a failure is a lost link (handled here), giving None.
    fn send(&mut self, msg: HostMsg) -> Option<u32> {
        let link = self.link.as_mut()?;
        match link.send(msg) {
            Ok(seq) => Some(seq),
            Err(e) => {
                self.link_lost(e);
                None
            }
        }
    }

    /// Send a command whose acknowledgement is awaited.
    fn send_pending(
        &mut self,
        msg: HostMsg,
        kind: PendingKind,
        command: &'static str,
        reply: Option<Reply>,
    ) -> Result<(), CommandError> {
        match self.send(msg) {
            Some(seq) => {
                self.pending.push(Pending {
                    seq,
                    kind,
                    command,
                    reply,
                    deadline: Instant::now() + self.ack_timeout,
                });
                Ok(())
            }
            None => {
                if let Some(r) = reply {
                    let _ = r.try_send(Err(CommandError::LinkLost { command }));
                }
                Err(CommandError::LinkLost { command })
            }
        }
    }

    fn require_link(&self, command: &'static str) -> Result<(), CommandError> {
        if self.link.is_some() {
            Ok(())
        } else {
            Err(CommandError::NotConnected { command })
        }
    }

    fn require_disarmed(&self, command: &'static str) -> Result<(), CommandError> {
        if self.armed || self.arming() {
            Err(CommandError::MustDisarm { command })
        } else {
            Ok(())
        }
    }

    fn arming(&self) -> bool {
        self.pending.iter().any(|p| p.kind == PendingKind::Arm)
    }

    fn has_capability(&self, flag: u16) -> bool {
        self.handshake
            .is_some_and(|h| h.capabilities.flags & flag != 0)
    }

    // ------------------------------------------------------------ connecting

    /// Connect; the reply comes once the device acknowledged the drive mode.
    fn connect(&mut self, port: Port, reply: &mut Option<Reply>) -> Result<(), CommandError> {
        if self.link.is_some() {
            return Err(CommandError::Invalid(format!(
                "already connected to {}: disconnect first",
                self.port_name.as_deref().unwrap_or("a device")
            )));
        }
        let shown = port.describe();
        if self.recorder.is_none() && self.plan.config.from_connect {
            self.first_recording();
        }
        self.reconnect = None;
        self.truth_rx = None;
        self.can_rx = None;
        let slot = match port {
            Port::Serial { path, baud } => PortSlot::Serial {
                path,
                baud,
                usb: None,
            },
            Port::Opener { name, open } => PortSlot::Opener { name, open },
            Port::Simulated { config, seed } => {
                let rig_toml = config.rig.to_toml_string();
                let mut pty =
                    start_simulated_pty(*config, seed).map_err(|e| CommandError::Connect {
                        port: shown.clone(),
                        message: e.to_string(),
                    })?;
                self.truth_rx = pty.take_truth_feed();
                self.can_rx = pty.take_can_feed();
                if !self.rig_config_known
                    && let Some(r) = &self.recorder
                {
                    let meta = [
                        ("format".to_string(), "toml".to_string()),
                        ("text".to_string(), rig_toml),
                    ]
                    .into();
                    let _ = r.try_write_metadata(loadrig_record::metadata_names::RIG_CONFIG, meta);
                    self.rig_config_known = true;
                }
                PortSlot::Simulated { pty }
            }
        };
        self.port = Some(slot);
        self.connect_reply = reply.take();
        match self.connect_now(false) {
            Ok(()) => Ok(()),
            Err(e) => {
                *reply = self.connect_reply.take();
                // Nothing to reconnect to: a refused first connect needs a person.
                self.close_port();
                Err(CommandError::Connect {
                    port: shown,
                    message: e.to_string(),
                })
            }
        }
    }

    fn reconnect_now(&mut self, reply: &mut Option<Reply>) -> Result<(), CommandError> {
        if self.link.is_some() {
            return Ok(());
        }
        let Some(port) = &self.port else {
            return Err(CommandError::Invalid(
                "no port to reconnect to: connect first".into(),
            ));
        };
        let shown = port.describe();
        self.reconnect = None;
        self.connect_reply = reply.take();
        self.connect_now(false).map_err(|e| {
            *reply = self.connect_reply.take();
            CommandError::Connect {
                port: shown,
                message: e.to_string(),
            }
        })
    }

    /// Open the port and shake hands (blocks up to the handshake timeout).
    fn connect_now(&mut self, is_reconnect: bool) -> Result<(), LinkError> {
        self.connecting = true;
        self.publish();
        let mut options = self.connect_options;
        if is_reconnect {
            options.handshake_timeout = self.reconnect_handshake_timeout;
        }
        // An e-stop asked for meanwhile (Session::estop sets the flag from
        // any thread) goes to the device at once, not after the handshake.
        let estop = &self.shared.estop;
        let result = match self.port.as_mut() {
            Some(port) => port.open().and_then(|transport| {
                Link::connect_watching_estop(transport, options, Some(estop))
            }),
            None => Err(LinkError::Cancelled { attempts: 0 }),
        };
        self.connecting = false;
        let (link, reply) = result?;
        self.on_connected(link, reply, is_reconnect);
        Ok(())
    }

    fn on_connected(
        &mut self,
        link: Link<Box<dyn Transport>>,
        reply: HandshakeReply,
        is_reconnect: bool,
    ) {
        let described = link.describe().to_string();
        self.port_name = Some(described.as_str().into());
        self.link = Some(link);
        self.link_quality.clear();
        self.handshake = Some(reply);
        self.limits = Some(RigLimits::from_capabilities(&reply.capabilities));
        self.bound_arc_to_rig();
        self.reconnect = None;
        self.drive_mode_ok = false;
        self.tared = false;
        self.check_faults = true;
        self.latest = None;
        self.latest_at = None;
        self.prev_time_s = None;
        self.clutch = ClutchStatus::default();
        self.clutch_since = None;
        if is_reconnect {
            self.counters.reconnects += 1;
        }
        let f = reply.firmware;
        self.event(
            EventKind::Connect,
            format!(
                "device {:#010x}, firmware {}.{}.{}, protocol {}, telemetry {} Hz, on {described}{}; control thread {}",
                reply.device_id,
                f.major,
                f.minor,
                f.patch,
                reply.protocol_version,
                reply.capabilities.telemetry_rate_hz,
                if is_reconnect {
                    " (reconnected; the drive stays disarmed)"
                } else {
                    ""
                },
                self.priority
            ),
        );
        let handshake = serde_json::to_string(&reply).unwrap_or_default();
        let meta: std::collections::BTreeMap<String, String> = [
            ("format".to_string(), "json".to_string()),
            ("handshake".to_string(), handshake),
            ("port".to_string(), described),
        ]
        .into();
        if let Some(r) = &self.recorder {
            let _ = r.try_write_metadata(loadrig_record::metadata_names::DEVICE, meta.clone());
        }
        self.device_metadata = Some(meta);
        if self.estop_latched && self.send(HostMsg::EStop).is_some() {
            self.estop_sent_at = Some(Instant::now());
        }
        let reply = self.connect_reply.take();
        self.configure_device(reply);
    }

    /// Drive mode, servo gains and clutch as the session wants them.
    fn configure_device(&mut self, reply: Option<Reply>) {
        let mode = control_io::drive_mode(self.chain.drive_kind());
        let _ = self.send_pending(
            HostMsg::SetDriveMode(mode),
            PendingKind::DriveMode,
            "set_mode",
            reply,
        );
        if uses_device_servo(&self.chain_config) && self.has_capability(capability::SERVO_LOOPS) {
            let _ = self.send_pending(
                HostMsg::SetServoGains(self.servo_gains.to_wire()),
                PendingKind::ServoGains(self.servo_gains),
                "set_gains",
                None,
            );
        }
        if let Some((engaged, torque_nm)) = self.clutch_wanted
            && self.has_capability(capability::CLUTCH)
        {
            let _ = self.send_pending(
                HostMsg::SetClutch {
                    engaged,
                    torque_nm: torque_nm as f32,
                },
                PendingKind::Clutch { engaged, torque_nm },
                "set_clutch",
                None,
            );
        }
    }

    fn attempt_reconnect(&mut self) {
        let attempt = self.reconnect.as_ref().map_or(1, |p| p.failures + 1);
        let port = self
            .port
            .as_ref()
            .map_or_else(|| "the port".to_string(), PortSlot::describe);
        self.event(
            EventKind::Reconnecting,
            format!("attempt {attempt} to reconnect to {port}"),
        );
        if let Err(e) = self.connect_now(true) {
            let transient = e.is_transient();
            self.last_error = Some(e.to_string().into());
            if let Some(plan) = self.reconnect.as_mut() {
                plan.failures += 1;
                plan.next_at = Instant::now() + self.backoff.delay(plan.failures);
            }
            if !transient {
                self.reconnect = None;
                self.error(format!(
                    "reconnecting gave up: {e}; connect again when it is fixed"
                ));
            }
        }
    }

    /// The link failed: record it, disarm, and plan the reconnect.
    fn link_lost(&mut self, err: LinkError) {
        let Some(mut link) = self.link.take() else {
            return;
        };
        self.counters.link_losses += 1;
        self.event(EventKind::LinkLoss, err.to_string());
        let stats = link.stats();
        self.link_stats = Some(stats);
        self.record_link(&stats);
        let was_armed = self.armed || self.arming();
        self.armed = false;
        if let Some(name) = self.target.as_mut().and_then(|t| t.stop_profile()) {
            self.event(
                EventKind::ProfileStop,
                format!("{name}: stopped, link lost"),
            );
        }
        self.target = None;
        self.fail_pending(|command| CommandError::LinkLost { command });
        if was_armed {
            self.event(
                EventKind::Disarm,
                "link lost: the session disarmed (the device's watchdog disables the drive)".into(),
            );
        }
        if matches!(err, LinkError::Lost { .. }) {
            // The port may still take bytes: ask for the drive off anyway.
            let _ = link.send(HostMsg::Disable);
        }
        drop(link);
        self.tared = false;
        self.drive_mode_ok = false;
        self.clutch_since = None;
        self.latest_at = None;
        if self.auto_reconnect && self.port.is_some() && err.is_transient() {
            self.reconnect = Some(ReconnectPlan {
                failures: 0,
                next_at: Instant::now() + self.backoff.delay(1),
            });
        }
        self.publish();
    }

    fn fail_pending(&mut self, error: impl Fn(&'static str) -> CommandError) {
        for p in std::mem::take(&mut self.pending) {
            if let Some(r) = p.reply {
                let _ = r.try_send(Err(error(p.command)));
            }
        }
    }

    /// Drop the port; a simulated rig is stopped and its counters recorded.
    fn close_port(&mut self) {
        self.truth_rx = None;
        self.can_rx = None;
        if let Some(PortSlot::Simulated { pty }) = self.port.take() {
            let path = pty.path().display().to_string();
            let truth_dropped = pty.truth_dropped();
            match pty.close() {
                Ok(stats) => {
                    if let Some(r) = &self.recorder {
                        let meta = [
                            ("pty".to_string(), path),
                            ("bytes_in".to_string(), stats.bytes_in.to_string()),
                            ("bytes_out".to_string(), stats.bytes_out.to_string()),
                            (
                                "frames_dropped".to_string(),
                                stats.frames_dropped.to_string(),
                            ),
                            ("clock_slips".to_string(), stats.slips.to_string()),
                            ("slipped_us".to_string(), stats.slipped_us.to_string()),
                            ("truth_dropped".to_string(), truth_dropped.to_string()),
                        ]
                        .into();
                        let _ = r.try_write_metadata(SIMULATOR_METADATA, meta);
                    }
                }
                Err(e) => tracing::warn!("the simulated rig on {path} stopped badly: {e}"),
            }
        }
    }

    fn disconnect(&mut self, why: &str) {
        if self.link.is_some() {
            self.send(HostMsg::Disable);
        }
        if let Some(link) = self.link.take() {
            let stats = link.stats();
            self.link_stats = Some(stats);
            self.record_link(&stats);
        }
        self.clear_control();
        self.close_port();
        self.reconnect = None;
        self.event(EventKind::Disconnect, why.to_string());
    }

    fn abandon_link(&mut self) {
        if self.link.take().is_some() {
            self.clear_control();
            self.reconnect = None;
            self.event(
                EventKind::Disconnect,
                "link abandoned without disabling the drive (test hook): the device's watchdog must disable it".into(),
            );
        }
    }

    /// Disarmed, no target, nothing pending.
    fn clear_control(&mut self) {
        self.armed = false;
        if let Some(name) = self.target.as_mut().and_then(|t| t.stop_profile()) {
            self.event(EventKind::ProfileStop, format!("{name}: stopped"));
        }
        self.target = None;
        self.fail_pending(|command| CommandError::LinkLost { command });
        self.latest_at = None;
    }

    // ------------------------------------------------------------ arming, safety

    fn arm(&mut self, reply: &mut Option<Reply>) -> Result<(), CommandError> {
        if self.armed {
            return Ok(());
        }
        if self.arming() {
            return Err(CommandError::Invalid(
                "already arming: wait for the device's answer".into(),
            ));
        }
        if self.estop_latched {
            return Err(CommandError::EStopLatched);
        }
        if let Some(e) = &self.recording_error {
            return Err(CommandError::NotReady {
                reason: format!("the session is not being recorded ({e})"),
            });
        }
        if self.recorder.is_none() {
            return Err(CommandError::NotReady {
                reason: "nothing is being recorded yet: connect first".into(),
            });
        }
        if self.opening.is_some() {
            return Err(CommandError::NotReady {
                reason: "a new recording is being opened: arm again in a moment".into(),
            });
        }
        self.require_link("arm")?;
        let age = self
            .latest_at
            .map(|at| at.elapsed())
            .ok_or_else(|| CommandError::NotReady {
                reason: "no telemetry from the device yet: wait for the link to settle".into(),
            })?;
        if age > HEALTHY_TELEMETRY_AGE {
            return Err(CommandError::NotReady {
                reason: format!(
                    "no telemetry for {} ms: the link is not healthy, check it",
                    age.as_millis()
                ),
            });
        }
        self.check_link_quality()?;
        let Some(t) = self.latest else {
            return Err(CommandError::NotConnected { command: "arm" });
        };
        match t.state {
            DriveState::Fault | DriveState::EStop => {
                return Err(CommandError::NotReady {
                    reason: format!(
                        "the device reports a latched fault ({}): clear it (ClearFault) when it is safe",
                        records::fault_names(t.faults)
                    ),
                });
            }
            DriveState::Enabled | DriveState::Disabled => {}
        }
        if !self.drive_mode_ok {
            return Err(CommandError::NotReady {
                reason: "the device has not acknowledged the drive mode yet: wait a moment, or set the mode again".into(),
            });
        }
        if self.mode.is_torque() {
            if !(self.clutch.engaged && t.status & status::CLUTCH_ENGAGED != 0) {
                return Err(CommandError::NotReady {
                    reason: "torque loading needs the clutch engaged (SetClutch), and about 1.5 s for it to excite".into(),
                });
            }
            if !self.tared {
                return Err(CommandError::NotReady {
                    reason:
                        "torque loading needs the transducer tared at rest (Tare) after connecting"
                            .into(),
                });
            }
        }
        self.send_pending(HostMsg::Enable, PendingKind::Arm, "arm", reply.take())
    }

    /// Refuse to arm on a link that spoilt more than
    /// [`HEALTHY_SPOILT_FRACTION`] of its frames over the last second.
    fn check_link_quality(&self) -> Result<(), CommandError> {
        let Some(link) = &self.link else {
            return Err(CommandError::NotConnected { command: "arm" });
        };
        let now = link.stats();
        let (ok_then, bad_then) = self
            .link_quality
            .front()
            .map(|&(_, ok, bad)| (ok, bad))
            .unwrap_or((0, 0));
        let ok = now.rx_frames.saturating_sub(ok_then);
        let bad = now.decode_errors().saturating_sub(bad_then);
        let total = ok + bad;
        if total > 0 && bad as f64 > HEALTHY_SPOILT_FRACTION * total as f64 {
            return Err(CommandError::NotReady {
                reason: format!(
                    "{bad} of the last {total} frames from the device were spoilt (CRC {}, COBS {}, other {} since connecting): the link is not healthy; check the cable, its shielding and the baud rate",
                    now.crc_errors, now.cobs_errors, now.other_decode_errors
                ),
            });
        }
        Ok(())
    }

    /// The device acknowledged Enable: start controlling.
    fn armed_now(&mut self) {
        let Some(t) = self.latest else {
            self.send(HostMsg::Disable);
            return;
        };
        let m = control_io::measurement(&t);
        self.chain.reset(&m);
        let quantity = self.mode.quantity();
        let present = match quantity {
            Quantity::Angle => self.angle_feedback(&t),
            Quantity::Torque => f64::from(t.torque_nm),
        };
        let mut target = TargetGen::hold(quantity, present, self.torque_slew_nm_per_s);
        let pending = self.pending_target.take();
        let what = match (quantity, pending) {
            (Quantity::Angle, Some(to)) => match target.move_to(to, &self.angle_motion) {
                Ok(()) => format!("moving to {:.2}°", to.to_degrees()),
                Err(e) => format!("holding {:.2}° ({e})", present.to_degrees()),
            },
            (Quantity::Angle, None) => format!("holding {:.2}°", present.to_degrees()),
            (Quantity::Torque, v) => {
                let v = v.unwrap_or(0.0);
                target.set_hold(v);
                format!("torque target {v:.3} N·m")
            }
        };
        self.target = Some(target);
        self.armed = true;
        self.clamping = false;
        self.event(EventKind::Arm, format!("{}: {what}", self.mode.describe()));
    }

    fn disarm(&mut self, why: &str) {
        let was = self.armed || self.arming();
        let arming: Vec<Pending> = {
            let (arm, rest) = std::mem::take(&mut self.pending)
                .into_iter()
                .partition(|p| p.kind == PendingKind::Arm);
            self.pending = rest;
            arm
        };
        for p in arming {
            if let Some(r) = p.reply {
                let _ = r.try_send(Err(CommandError::NotReady {
                    reason: "disarmed before the device acknowledged".into(),
                }));
            }
        }
        self.armed = false;
        if self.link.is_some() {
            self.send(HostMsg::Disable);
        }
        if let Some(name) = self.target.as_mut().and_then(|t| t.stop_profile()) {
            self.event(EventKind::ProfileStop, format!("{name}: stopped, disarmed"));
        }
        self.target = None;
        if was {
            self.event(EventKind::Disarm, why.to_string());
        }
    }

    fn do_estop(&mut self, why: &str) {
        self.estop_latched = true;
        self.estop_confirmed = false;
        let sent = self.link.is_some() && self.send(HostMsg::EStop).is_some();
        self.estop_sent_at = sent.then(Instant::now);
        // An Enable or a ClearFault still unanswered is void: a late ack
        // of either must not arm the drive or undo this latch.
        let arming: Vec<Pending> = std::mem::take(&mut self.pending)
            .into_iter()
            .filter_map(|p| {
                if matches!(p.kind, PendingKind::Arm | PendingKind::ClearFault) {
                    if let Some(r) = p.reply {
                        let _ = r.try_send(Err(CommandError::EStopLatched));
                    }
                    None
                } else {
                    Some(p)
                }
            })
            .collect();
        self.pending = arming;
        self.armed = false;
        if let Some(name) = self.target.as_mut().and_then(|t| t.stop_profile()) {
            self.event(
                EventKind::ProfileStop,
                format!("{name}: stopped by the e-stop"),
            );
        }
        self.target = None;
        let detail = if sent {
            format!("{why}: sent to the device, latched until ClearFault")
        } else {
            format!("{why}: latched in the session (no link); sent on the next connect")
        };
        self.event(EventKind::EStop, detail);
        self.publish();
    }

    /// While the session's e-stop is latched, the device must show it: until
    /// its telemetry says `EStop`, send it again every [`ESTOP_RETRY`].
    fn confirm_estop(&mut self, t: &Telemetry) {
        if !self.estop_latched {
            return;
        }
        if t.state == DriveState::EStop {
            if !self.estop_confirmed {
                self.estop_confirmed = true;
                self.event(
                    EventKind::EStop,
                    "the device confirms the e-stop (state EStop, drive off)".into(),
                );
            }
            return;
        }
        self.estop_confirmed = false;
        if self
            .estop_sent_at
            .is_none_or(|at| at.elapsed() >= ESTOP_RETRY)
            && self.send(HostMsg::EStop).is_some()
        {
            if self.estop_sent_at.is_some() {
                self.counters.estop_resends += 1;
            }
            self.estop_sent_at = Some(Instant::now());
        }
    }

    /// The device's own account of the set points: holding on its own
    /// (`SETPOINT_STALE`) or clamping them (`LIMIT_CLAMPED`). Shown in the
    /// snapshot, and an event when either starts.
    fn watch_device_status(&mut self, t: &Telemetry) {
        let holding = self.armed && t.status & status::SETPOINT_STALE != 0;
        if holding && !self.device_holding {
            self.counters.device_holds += 1;
            self.event(
                EventKind::Error,
                "the device holds the drive on its own: its set points are late (SETPOINT_STALE); the controller is not in charge until they arrive again".into(),
            );
        }
        self.device_holding = holding;
        let clamping = self.armed && t.status & status::LIMIT_CLAMPED != 0;
        if clamping && !self.device_clamping {
            self.event(
                EventKind::Clamp,
                "the device clamped a set point into its own limits (LIMIT_CLAMPED): the station's and the device's limits differ".into(),
            );
        }
        self.device_clamping = clamping;
    }

    fn clear_fault(&mut self, reply: &mut Option<Reply>) -> Result<(), CommandError> {
        self.require_disarmed("clear faults")?;
        self.require_link("clear faults")?;
        if self
            .latest
            .is_some_and(|t| t.status & status::HANDSHAKE_DONE == 0)
        {
            // The device dropped the handshake (its watchdog tripped while
            // the link stayed up): shake hands again first, or it refuses
            // the ClearFault with NoHandshake. Frames are taken in order.
            self.send(HostMsg::Hello {
                protocol_version: loadrig_proto::PROTOCOL_VERSION,
            });
        }
        self.send_pending(
            HostMsg::ClearFault,
            PendingKind::ClearFault,
            "clear_fault",
            reply.take(),
        )
    }

    /// The drive left the enabled state while armed.
    fn drive_lost(&mut self, t: &Telemetry) {
        self.armed = false;
        if let Some(name) = self.target.as_mut().and_then(|g| g.stop_profile()) {
            self.event(
                EventKind::ProfileStop,
                format!("{name}: stopped, drive lost"),
            );
        }
        self.target = None;
        match t.state {
            DriveState::Fault | DriveState::EStop => {
                let detail = format!(
                    "the device disabled the drive: state {:?}, faults {}; disarmed (clear the fault when it is safe)",
                    t.state,
                    records::fault_names(t.faults)
                );
                self.last_error = Some(detail.as_str().into());
                self.event(EventKind::Fault, detail);
            }
            _ => self.event(
                EventKind::Disarm,
                format!("the device reported the drive {:?}; disarmed", t.state),
            ),
        }
    }

    /// The first telemetry after a connect: a watchdog trip left by the
    /// link loss is cleared (the drive stays disarmed); anything else
    /// waits for the operator.
    fn after_connect_faults(&mut self, t: &Telemetry) {
        if t.faults == 0 {
            return;
        }
        if t.faults == fault::WATCHDOG && !self.estop_latched {
            // Not cleared here: the operator decides, having seen it.
            self.event(
                EventKind::Fault,
                "the device's watchdog disabled the drive while the link was down: clear the fault (ClearFault) when it is safe, then arm again".into(),
            );
        } else {
            self.event(
                EventKind::Fault,
                format!(
                    "the device reports a latched fault ({}), state {:?}: clear it (ClearFault) when it is safe",
                    records::fault_names(t.faults),
                    t.state
                ),
            );
        }
    }

    // ------------------------------------------------------------ settings

    fn set_mode(
        &mut self,
        mode: ControlMode,
        reply: &mut Option<Reply>,
    ) -> Result<(), CommandError> {
        self.require_disarmed("change the mode")?;
        let config = mode.chain_config(&self.gains);
        let chain = Chain::new(&config).map_err(|e| CommandError::Gains(e.to_string()))?;
        let quantity_changed = mode.quantity() != self.mode.quantity();
        let previous = self.mode;
        self.mode = mode;
        self.chain_config = config;
        self.chain = chain;
        if quantity_changed {
            self.pending_target = None;
        }
        self.drive_mode_ok = false;
        let changed = mode != previous;
        self.event(EventKind::Mode, mode.describe());
        self.record_gains();
        if changed
            && self.plan.config.path.is_none()
            && let Err(e) = self.new_recording(
                &format!("the mode changed to {}", mode.describe()),
                &mut None,
            )
        {
            self.error(format!("{e}; the recording goes on in the same file"));
        }
        if self.link.is_some() {
            self.configure_device(reply.take());
        }
        Ok(())
    }

    /// Open a new file named by the present mode, with the gains and the
    /// device's handshake of the last connect as its metadata, on a thread
    /// of its own (creating it syncs the folder: no disk work on this one);
    /// the present file goes on until it is open (see
    /// [`Runtime::poll_opening_recording`]), and arming waits for it.
    /// `reply`, if any, is taken and answered once the new file is in use.
    fn new_recording(
        &mut self,
        reason: &str,
        reply: &mut Option<Reply>,
    ) -> Result<(), CommandError> {
        if let Some(path) = &self.plan.config.path {
            return Err(CommandError::Invalid(format!(
                "this session records to the one file {} it was given: start a new session for a new recording",
                path.display()
            )));
        }
        if self.opening.is_some() {
            return Err(CommandError::NotReady {
                reason: "a new recording is being opened: try again in a moment".into(),
            });
        }
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let plan = self.plan.clone();
        let (mode, chain, servo) = (self.mode, self.chain_config, self.servo_gains);
        let delay = self.plan.config.open_delay;
        std::thread::Builder::new()
            .name("loadrig-open-recording".into())
            .spawn(move || {
                loadrig_record::normal_scheduling();
                std::thread::sleep(delay);
                let _ = tx.send(plan.open(mode, &chain, &servo).map_err(|e| e.to_string()));
            })
            .map_err(|e| {
                CommandError::Invalid(format!("cannot start a new recording: no thread ({e})"))
            })?;
        self.opening = Some(OpeningRecording {
            reason: reason.to_string(),
            rx,
            reply: reply.take(),
        });
        Ok(())
    }

    /// Take the new file once its thread has opened it (or report why it
    /// could not be); `wait` blocks up to [`FINISH_WAIT`] for it (at the
    /// end of the session).
    fn poll_opening_recording(&mut self, wait: bool) {
        let Some(opening) = &self.opening else {
            return;
        };
        let stopped = || Err("its thread stopped".to_string());
        let result = if wait {
            match opening.rx.recv_timeout(FINISH_WAIT) {
                Ok(r) => r,
                Err(RecvTimeoutError::Timeout) => Err(format!(
                    "the new file was not open after {} s",
                    FINISH_WAIT.as_secs()
                )),
                Err(RecvTimeoutError::Disconnected) => stopped(),
            }
        } else {
            match opening.rx.try_recv() {
                Ok(r) => r,
                Err(TryRecvError::Empty) => return,
                Err(TryRecvError::Disconnected) => stopped(),
            }
        };
        let Some(opening) = self.opening.take() else {
            return;
        };
        let answer = match result {
            Ok(next) => {
                self.swap_recording(next, &opening.reason);
                Ok(())
            }
            Err(e) => {
                let e = CommandError::Invalid(format!("cannot start a new recording: {e}"));
                self.error(format!("{e}; the recording goes on in the same file"));
                Err(e)
            }
        };
        if let Some(r) = opening.reply {
            let _ = r.try_send(answer);
        }
    }

    /// Go on in `next`; the present file is finished off this thread.
    fn swap_recording(&mut self, next: RecorderHandle, reason: &str) {
        let next_path: Arc<Path> = next.path().into();
        self.event(
            EventKind::Recording,
            format!(
                "this recording ends; it goes on in {} ({reason})",
                next_path.display()
            ),
        );
        let (previous_path, old) = self.begin_file(next);
        if let Some(old) = old {
            let name = previous_path.clone();
            let finishing = std::thread::Builder::new()
                .name("loadrig-finish-recording".into())
                .spawn(move || {
                    loadrig_record::normal_scheduling();
                    old.finish()
                        .map(|s| s.file_size_bytes)
                        .map_err(|e| e.to_string())
                });
            match finishing {
                Ok(handle) => self.finishing.push((name, handle)),
                Err(e) => self.error(format!(
                    "cannot finish the recording {} off the control thread ({e}); it is finished when the session ends",
                    previous_path.display()
                )),
            }
        }
        self.event(
            EventKind::Recording,
            format!(
                "recording ({reason}); the session's earlier part is in {}",
                previous_path.display()
            ),
        );
        self.record_file_start();
        // Published before the command is answered: whoever asked sees the
        // new file's name at once.
        self.publish();
    }

    /// Make `next` the present file (its size, error and start reset); the
    /// previous file's path and handle (None before the first file).
    fn begin_file(&mut self, next: RecorderHandle) -> (Arc<Path>, Option<RecorderHandle>) {
        let previous_path = std::mem::replace(&mut self.recording_path, next.path().into());
        let old = self.recorder.replace(next);
        self.recording_size_bytes = 0;
        self.recording_error = None;
        self.recording_started_s = self.now_s();
        (previous_path, old)
    }

    /// What every file holds from its start: the gains in force, and the
    /// device's handshake of the last connect (if there was one).
    fn record_file_start(&self) {
        self.record_gains();
        if let (Some(r), Some(meta)) = (&self.recorder, &self.device_metadata) {
            let _ = r.try_write_metadata(loadrig_record::metadata_names::DEVICE, meta.clone());
        }
    }

    /// Begin the session's first file (a session that records from its
    /// first connect). A failure is the recording's error: it is shown, and
    /// arming is refused until a recording works.
    fn first_recording(&mut self) {
        match self
            .plan
            .open(self.mode, &self.chain_config, &self.servo_gains)
        {
            Ok(r) => {
                self.begin_file(r);
                self.record_file_start();
                self.event(
                    EventKind::Recording,
                    format!("recording to {}", self.recording_path.display()),
                );
            }
            Err(e) => {
                let message = format!(
                    "cannot start the recording: {e}; fix the folder (or pick another with --log-dir) and connect again"
                );
                self.recording_error = Some(message.as_str().into());
                self.error(message);
            }
        }
        self.publish();
    }

    /// Join the recordings finished off this thread; report a failure.
    /// `wait` (the end of the session) waits up to [`FINISH_WAIT`] for the
    /// rest, then leaves them to finish on their own and says so.
    fn reap_finished_recordings(&mut self, wait: bool) {
        if wait {
            let until = Instant::now() + FINISH_WAIT;
            while Instant::now() < until && self.finishing.iter().any(|(_, h)| !h.is_finished()) {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let (done, busy): (Vec<_>, Vec<_>) = std::mem::take(&mut self.finishing)
            .into_iter()
            .partition(|(_, h)| h.is_finished());
        for (path, _) in &busy {
            if wait {
                self.error(format!(
                    "the recording {} was still being finished after {} s; it goes on finishing on its own, but may be cut short if the program exits now",
                    path.display(),
                    FINISH_WAIT.as_secs()
                ));
            }
        }
        self.finishing = if wait { Vec::new() } else { busy };
        for (path, handle) in done {
            match handle.join() {
                Ok(Ok(bytes)) => {
                    tracing::info!("recording {} finished ({bytes} bytes)", path.display())
                }
                Ok(Err(e)) => self.error(format!(
                    "finishing the recording {} failed: {e}",
                    path.display()
                )),
                Err(_) => self.error(format!(
                    "the thread finishing the recording {} panicked; the file keeps what was flushed",
                    path.display()
                )),
            }
        }
    }

    fn record_gains(&self) {
        if let Some(r) = &self.recorder {
            let t_s = self.now_s();
            r.record(GainChange {
                t_s,
                controller: "chain".into(),
                gains: serde_json::to_value(self.chain_config).unwrap_or_default(),
            });
            if uses_device_servo(&self.chain_config) {
                r.record(GainChange {
                    t_s,
                    controller: "device_servo".into(),
                    gains: serde_json::to_value(self.servo_gains).unwrap_or_default(),
                });
            }
        }
    }

    fn set_angle_target(&mut self, angle_rad: f64) -> Result<(), CommandError> {
        if self.mode.is_torque() {
            return Err(CommandError::Invalid(format!(
                "the session runs {}: give a torque target (N·m), or change to a position mode",
                self.mode.describe()
            )));
        }
        let limits = self.limits.ok_or(CommandError::Invalid(
            "connect first: targets are checked against the rig's limits from its handshake".into(),
        ))?;
        limits.check_angle_target(angle_rad)?;
        let motion = self.angle_motion;
        match self.target.as_mut() {
            Some(target) if self.armed => {
                let stopped = target.stop_profile();
                target
                    .move_to(angle_rad, &motion)
                    .map_err(CommandError::Invalid)?;
                if let Some(name) = stopped {
                    self.event(
                        EventKind::ProfileStop,
                        format!("{name}: replaced by a target"),
                    );
                }
            }
            _ => self.pending_target = Some(angle_rad),
        }
        Ok(())
    }

    fn set_torque_target(&mut self, torque_nm: f64) -> Result<(), CommandError> {
        if !self.mode.is_torque() {
            return Err(CommandError::Invalid(format!(
                "the session runs {}: give an angle target (degrees), or change to torque-arc",
                self.mode.describe()
            )));
        }
        let limits = self.limits.ok_or(CommandError::Invalid(
            "connect first: targets are checked against the rig's limits from its handshake".into(),
        ))?;
        limits.check_torque_target(torque_nm)?;
        match self.target.as_mut() {
            Some(target) if self.armed => {
                let stopped = target.stop_profile();
                target.set_hold(torque_nm);
                if let Some(name) = stopped {
                    self.event(
                        EventKind::ProfileStop,
                        format!("{name}: replaced by a target"),
                    );
                }
            }
            _ => self.pending_target = Some(torque_nm),
        }
        Ok(())
    }

    fn start_profile(
        &mut self,
        name: String,
        definition: &loadrig_control::ProfileDefinition,
        text: String,
    ) -> Result<(), CommandError> {
        let refuse = |reason: String| CommandError::Profile {
            name: name.clone(),
            reason,
        };
        if !self.armed {
            return Err(CommandError::NotArmed {
                command: "start a profile",
            });
        }
        let limits = self
            .limits
            .ok_or_else(|| refuse("no handshake limits: connect first".into()))?;
        let quantity = self.mode.quantity();
        let plimits =
            limits.profile_limits(quantity, &self.angle_motion, self.torque_slew_nm_per_s);
        let Some(target) = self.target.as_mut() else {
            return Err(CommandError::NotArmed {
                command: "start a profile",
            });
        };
        let present = target.value();
        let profile: loadrig_control::Profile = definition
            .build(present, &plimits)
            .map_err(|e| refuse(e.to_string()))?;
        if quantity == Quantity::Angle
            && (profile.start_value() - present).abs() > PROFILE_START_TOLERANCE_RAD
        {
            return Err(refuse(format!(
                "it starts at {:.2}° but the target is at {:.2}°: move there first (SetTargetDeg) or leave `start` out of the file",
                profile.start_value().to_degrees(),
                present.to_degrees()
            )));
        }
        let replaced = target.stop_profile();
        let (segments, duration_s) = (profile.len(), profile.duration_s());
        let name: Arc<str> = name.as_str().into();
        target.start_profile(Box::new(profile), name.clone());
        if let Some(old) = replaced {
            self.event(EventKind::ProfileStop, format!("{old}: replaced by {name}"));
        }
        self.event(
            EventKind::ProfileStart,
            format!(
                "{name}: {} profile, {segments} segments, {duration_s:.3} s",
                quantity.name()
            ),
        );
        if !text.is_empty()
            && let Some(r) = &self.recorder
        {
            let csv = name.to_ascii_lowercase().ends_with(".csv");
            let attached = r.try_attach(loadrig_record::FileAttachment {
                name: format!("profile {name}"),
                media_type: if csv {
                    "text/csv".into()
                } else {
                    loadrig_record::TOML_MEDIA_TYPE.into()
                },
                t_s: self.now_s(),
                data: text.into_bytes(),
            });
            if let Err(e) = attached {
                tracing::warn!("the profile {name} was not attached to the recording: {e}");
            }
        }
        Ok(())
    }

    fn set_gains(
        &mut self,
        update: GainUpdate,
        reply: &mut Option<Reply>,
    ) -> Result<(), CommandError> {
        if let Some(config) = update.chain {
            config
                .validate()
                .map_err(|e| CommandError::Gains(e.to_string()))?;
            let kind_changes = config.lower.drive_kind() != self.chain.drive_kind();
            if kind_changes && (self.armed || self.arming()) {
                return Err(CommandError::MustDisarm {
                    command: "change the lower loop's drive mode",
                });
            }
            self.chain
                .retune(&config)
                .map_err(|e| CommandError::Gains(e.to_string()))?;
            self.chain_config = config;
            self.mode.store_chain_config(&mut self.gains, config);
            self.bound_arc_to_rig();
            if let Some(r) = &self.recorder {
                r.record(GainChange {
                    t_s: self.now_s(),
                    controller: "chain".into(),
                    gains: serde_json::to_value(config).unwrap_or_default(),
                });
            }
            self.event(EventKind::Gains, "controller gains changed".into());
            if kind_changes && self.link.is_some() {
                self.drive_mode_ok = false;
                let mode = control_io::drive_mode(self.chain.drive_kind());
                self.send_pending(
                    HostMsg::SetDriveMode(mode),
                    PendingKind::DriveMode,
                    "set_gains",
                    None,
                )?;
            }
        }
        if let Some(servo) = update.device_servo {
            if self.link.is_some() {
                // Taken (shown, recorded) when the device accepts them.
                return self.send_pending(
                    HostMsg::SetServoGains(servo.to_wire()),
                    PendingKind::ServoGains(servo),
                    "set_gains",
                    reply.take(),
                );
            }
            self.take_servo_gains(
                servo,
                "device servo gains changed (sent at the next connect)",
            );
        }
        Ok(())
    }

    /// The ARC's position command `q_c` may not leave the rig's angle range
    /// (from the handshake): where the set point would be clamped anyway,
    /// the ARC's own clamp stops its integration and adaptation
    /// (anti-windup) instead of letting them run on against a clamp it
    /// does not see. Narrower bounds in the gains are kept.
    fn bound_arc_to_rig(&mut self) {
        let (Some(limits), Some(mut arc)) = (self.limits, self.chain_config.upper) else {
            return;
        };
        let lo = arc
            .q_c_min_rad
            .map_or(limits.angle_min_rad, |q| q.max(limits.angle_min_rad));
        let hi = arc
            .q_c_max_rad
            .map_or(limits.angle_max_rad, |q| q.min(limits.angle_max_rad));
        if arc.q_c_min_rad == Some(lo) && arc.q_c_max_rad == Some(hi) {
            return;
        }
        arc.q_c_min_rad = Some(lo);
        arc.q_c_max_rad = Some(hi);
        let config = ChainConfig {
            upper: Some(arc),
            ..self.chain_config
        };
        match self.chain.retune(&config) {
            Ok(()) => self.chain_config = config,
            Err(e) => self.error(format!(
                "cannot bound the ARC's q_c to the rig's angle range [{lo}, {hi}] rad: {e}"
            )),
        }
    }

    /// The device servo gains the session now runs with: shown, recorded.
    fn take_servo_gains(&mut self, servo: ServoGainsToml, what: &str) {
        self.servo_gains = servo;
        if let Some(r) = &self.recorder {
            r.record(GainChange {
                t_s: self.now_s(),
                controller: "device_servo".into(),
                gains: serde_json::to_value(servo).unwrap_or_default(),
            });
        }
        self.event(EventKind::Gains, what.to_string());
    }

    fn tare(&mut self, reply: &mut Option<Reply>) -> Result<(), CommandError> {
        self.require_disarmed("tare")?;
        self.require_link("tare")?;
        self.send_pending(HostMsg::TareTorque, PendingKind::Tare, "tare", reply.take())
    }

    fn set_clutch(
        &mut self,
        engaged: bool,
        torque_nm: f64,
        reply: &mut Option<Reply>,
    ) -> Result<(), CommandError> {
        let max = self.limits.map_or(f64::INFINITY, |l| l.clutch_max_nm);
        if !torque_nm.is_finite() || torque_nm < 0.0 || torque_nm > max {
            return Err(CommandError::OutOfLimits(format!(
                "the clutch torque {torque_nm} N·m is outside [0, {max}] N·m (the clutch's rating from the handshake): choose one inside"
            )));
        }
        if !engaged && self.mode.is_torque() && (self.armed || self.arming()) {
            return Err(CommandError::MustDisarm {
                command: "release the clutch under torque loading",
            });
        }
        self.clutch_wanted = Some((engaged, torque_nm));
        if self.link.is_none() {
            // Applied at the next connect.
            return Ok(());
        }
        self.send_pending(
            HostMsg::SetClutch {
                engaged,
                torque_nm: torque_nm as f32,
            },
            PendingKind::Clutch { engaged, torque_nm },
            "set_clutch",
            reply.take(),
        )
    }

    // ------------------------------------------------------------ the link

    fn service_link(&mut self) {
        let polled = match self.link.as_mut() {
            Some(link) => link.poll(),
            None => return,
        };
        match polled {
            Ok(Some(DeviceMsg::Telemetry(first))) => {
                let at = Instant::now();
                let mut newest = first;
                self.stale.clear();
                // After a stall the link holds a backlog: step on the newest only.
                loop {
                    let Some(link) = self.link.as_mut() else {
                        return;
                    };
                    if link.pending() == 0 {
                        break;
                    }
                    match link.poll() {
                        Ok(Some(DeviceMsg::Telemetry(t))) => {
                            self.stale.push(newest);
                            newest = t;
                        }
                        Ok(Some(other)) => self.on_device_msg(other),
                        Ok(None) => break,
                        Err(e) => {
                            self.link_lost(e);
                            return;
                        }
                    }
                }
                self.on_telemetry(newest, at);
            }
            Ok(Some(other)) => self.on_device_msg(other),
            Ok(None) => {}
            Err(e) => {
                self.link_lost(e);
                return;
            }
        }
        if let Some(link) = self.link.as_mut()
            && let Err(e) = link.heartbeat_if_due(Instant::now())
        {
            self.link_lost(e);
        }
    }

    fn on_device_msg(&mut self, msg: DeviceMsg) {
        match msg {
            DeviceMsg::Ack { seq } => self.resolve(seq, Ok(())),
            DeviceMsg::Reject { seq, reason } => {
                if let Some(p) = self.pending.iter().find(|p| p.seq == seq) {
                    let command = p.command;
                    self.resolve(
                        seq,
                        Err(CommandError::Rejected {
                            command,
                            reason,
                            hint: reject_hint(reason),
                        }),
                    );
                } else {
                    // Not a command awaiting an answer: a set point (or a
                    // heartbeat). While armed the device is then not
                    // following the controller: disarm, say why.
                    self.counters.setpoint_rejects += 1;
                    if self.armed {
                        let detail = format!(
                            "the device refused set point #{seq} ({reason:?}: {}); disarmed",
                            reject_hint(reason)
                        );
                        self.last_error = Some(detail.as_str().into());
                        self.disarm(&detail);
                    }
                }
            }
            DeviceMsg::Fault { faults, .. } => {
                self.event(
                    EventKind::Fault,
                    format!(
                        "the device raised a fault: {}",
                        records::fault_names(faults)
                    ),
                );
            }
            DeviceMsg::Telemetry(t) => self.on_telemetry(t, Instant::now()),
            DeviceMsg::HelloReply(_) | DeviceMsg::HeartbeatEcho { .. } => {}
        }
    }

    fn resolve(&mut self, seq: u32, result: Result<(), CommandError>) {
        let Some(index) = self.pending.iter().position(|p| p.seq == seq) else {
            return;
        };
        let p = self.pending.remove(index);
        match (&result, p.kind) {
            (Ok(()), PendingKind::Arm) => self.armed_now(),
            (Ok(()), PendingKind::DriveMode) => self.drive_mode_ok = true,
            (Ok(()), PendingKind::ServoGains(g)) => {
                if g != self.servo_gains {
                    self.take_servo_gains(g, "device servo gains changed (accepted by the device)");
                }
            }
            (Ok(()), PendingKind::Clutch { engaged, torque_nm }) => {
                self.clutch.engaged = engaged;
                self.clutch.torque_nm = if engaged { torque_nm } else { 0.0 };
                self.clutch_since = engaged.then(Instant::now);
                self.event(
                    EventKind::Clutch,
                    if engaged {
                        format!("clutch engaged at {torque_nm:.2} N·m")
                    } else {
                        "clutch released".into()
                    },
                );
            }
            (Ok(()), PendingKind::Tare) => {
                self.tared = true;
                let reading = self.latest.map_or(f64::NAN, |t| f64::from(t.torque_nm));
                self.event(
                    EventKind::Tare,
                    format!("transducer tared (reading before: {reading:.4} N·m)"),
                );
            }
            (Ok(()), PendingKind::ZeroMotor) => {
                let before = self
                    .latest
                    .map_or(f64::NAN, |t| f64::from(t.motor_angle_rad));
                self.event(
                    EventKind::Tare,
                    format!(
                        "motor zeroed at its present position (reported angle before: {:.2}°)",
                        before.to_degrees()
                    ),
                );
            }
            (Ok(()), PendingKind::ClearFault) => {
                self.estop_latched = false;
                self.estop_confirmed = false;
                self.estop_sent_at = None;
                self.event(
                    EventKind::FaultCleared,
                    "faults and e-stop cleared; the drive stays disarmed".into(),
                );
            }
            (Err(e), _) => {
                let message = e.to_string();
                self.error(message);
            }
        }
        if let Some(r) = p.reply {
            let _ = r.try_send(result);
        }
    }

    /// One telemetry frame: the control step first, then the bookkeeping.
    fn on_telemetry(&mut self, t: Telemetry, at: Instant) {
        let t_s = self.t_s(at);
        let stale = self.stale.len() as u64;
        self.counters.telemetry_frames += 1 + stale;
        self.counters.stale_frames_skipped += stale;
        if std::mem::take(&mut self.check_faults) {
            self.after_connect_faults(&t);
        }
        if self.armed && t.state != DriveState::Enabled {
            self.drive_lost(&t);
        }
        if !self.armed
            && !self.arming()
            && t.state == DriveState::Enabled
            && self
                .last_disable
                .is_none_or(|d| d.elapsed() >= DISABLE_RETRY)
        {
            // Enabled without the session's consent (a late ack, a
            // reconnect within the watchdog period): off.
            self.last_disable = Some(Instant::now());
            self.send(HostMsg::Disable);
        }
        if t.faults & fault::ESTOP != 0 && !self.estop_latched {
            self.estop_latched = true;
            self.event(
                EventKind::EStop,
                "the device reports its e-stop latched: clear it (ClearFault) when it is safe"
                    .into(),
            );
        }
        self.confirm_estop(&t);
        self.watch_device_status(&t);

        let m = control_io::measurement(&t);
        let dt_s = self.prev_time_s.map_or(1e-3, |p| m.time_s - p).max(1e-6);
        self.prev_time_s = Some(m.time_s);
        let mut step = None;
        let sampled = if self.armed && self.link.is_some() {
            self.target.as_mut().map(|g| g.sample(m.time_s, dt_s))
        } else {
            None
        };
        if let Some((target, note)) = sampled {
            let command = self.chain.step(&m, &target, dt_s);
            let setpoint = control_io::setpoint(&command);
            if !setpoint.is_finite() {
                self.send(HostMsg::Disable);
                self.armed = false;
                self.target = None;
                let detail =
                    "the controller produced a non-finite set point: disarmed, nothing sent"
                        .to_string();
                self.last_error = Some(detail.as_str().into());
                self.event(EventKind::Fault, detail);
            } else {
                let (setpoint, clamped) = match &self.limits {
                    Some(l) => l.clamp(setpoint),
                    None => (setpoint, false),
                };
                if let Some(seq) = self.send(HostMsg::SetPoint(setpoint)) {
                    if let Some(link) = self.link.as_mut() {
                        link.record_control_step(at.elapsed());
                    }
                    self.counters.control_steps += 1;
                    self.counters.setpoints_sent += 1;
                    if clamped {
                        self.counters.setpoints_clamped += 1;
                        if !self.clamping {
                            self.event(
                                EventKind::Clamp,
                                format!(
                                    "set point {setpoint:?} clamped into the rig's limits (counted; one event per run of clamped steps)"
                                ),
                            );
                        }
                    }
                    self.clamping = clamped;
                    step = Some(StepOut {
                        target,
                        setpoint,
                        seq,
                        note,
                    });
                }
            }
        }

        // The set point is out: record, publish.
        self.latest = Some(t);
        self.latest_at = Some(at);
        self.latest_t_s = t_s;
        self.last_step = step;
        if let Some(r) = &self.recorder {
            for s in &self.stale {
                r.record(records::telemetry(t_s, s));
            }
            r.record(records::telemetry(t_s, &t));
        }
        self.record_truth(t_s, &t);
        if let Some(s) = step {
            let sent_t_s = self.now_s();
            let internals = self.chain.internals();
            if let Some(r) = &self.recorder {
                r.record(records::setpoint(sent_t_s, s.seq, &s.setpoint, &s.target));
                if let Some(a) = records::arc(t_s, &internals) {
                    r.record(a);
                }
                if let Some(o) = records::observer(t_s, &internals) {
                    r.record(o);
                }
                r.record(records::lower_loop(
                    t_s,
                    &self.chain_config.lower,
                    &internals,
                ));
            }
            if s.note == SampleNote::ProfileFinished {
                self.event(
                    EventKind::ProfileStop,
                    "the profile finished; its end value holds".into(),
                );
            }
        }
        if let Some(tx) = &self.live_tx {
            let sample = LiveSample {
                t_s,
                device_time_us: t.time_us,
                armed: self.armed,
                shaft_angle_rad: f64::from(t.shaft_angle_rad),
                motor_angle_rad: f64::from(t.motor_angle_rad),
                shaft_velocity_rad_s: f64::from(t.shaft_velocity_rad_s),
                torque_nm: f64::from(t.torque_nm),
                target: step.map(|s| s.target),
                setpoint: step.map(|s| s.setpoint),
                internals: step.map(|_| self.chain.internals()),
            };
            if let Err(TrySendError::Full(_)) = tx.try_send(sample) {
                self.counters.live_dropped += 1;
            }
        }
    }

    /// Record the simulator's truth that came in with this frame.
    fn record_truth(&mut self, t_s: f64, t: &Telemetry) {
        let Some(rx) = &self.truth_rx else {
            return;
        };
        let mut n = 0;
        while let Ok(sample) = rx.try_recv() {
            let lag_s = (t.time_us as f64 - sample.device_time_us as f64) * 1e-6;
            if let Some(r) = &self.recorder {
                r.record(records::sim_truth(t_s - lag_s, &sample));
            }
            n += 1;
        }
        self.counters.truth_samples += n;
        if let Some(rx) = &self.can_rx {
            while let Ok(frame) = rx.try_recv() {
                let lag_s = t.time_us as f64 * 1e-6 - frame.t_s;
                if let Some(r) = &self.recorder {
                    r.record(records::sim_can(t_s - lag_s, &frame));
                }
            }
        }
    }

    fn record_link(&self, stats: &LinkStats) {
        if let Some(r) = &self.recorder {
            r.record(records::link(self.now_s(), stats, r.dropped()));
        }
    }

    // ------------------------------------------------------------ periodic

    fn housekeeping(&mut self) {
        if self.opening.is_some() {
            self.poll_opening_recording(false);
        }
        if !self.finishing.is_empty() {
            self.reap_finished_recordings(false);
        }
        let now = Instant::now();
        if self.pending.iter().any(|p| p.deadline <= now) {
            let (late, rest): (Vec<Pending>, Vec<Pending>) = std::mem::take(&mut self.pending)
                .into_iter()
                .partition(|p| p.deadline <= now);
            self.pending = rest;
            let timeout_ms = self.ack_timeout.as_millis() as u64;
            for p in late {
                let e = CommandError::NoAnswer {
                    command: p.command,
                    timeout_ms,
                };
                self.error(e.to_string());
                if let Some(r) = p.reply {
                    let _ = r.try_send(Err(e));
                }
            }
        }
        if now.saturating_duration_since(self.last_link_refresh) >= LINK_REFRESH {
            self.last_link_refresh = now;
            if let Some(link) = &self.link {
                let stats = link.stats();
                self.link_stats = Some(stats);
                self.link_quality
                    .push_back((now, stats.rx_frames, stats.decode_errors()));
                while self.link_quality.len() > 1
                    && self.link_quality[1].0 + LINK_QUALITY_WINDOW <= now
                {
                    self.link_quality.pop_front();
                }
            }
        }
        if now.saturating_duration_since(self.last_link_record) >= LINK_RECORD {
            self.last_link_record = now;
            if let Some(stats) = self.link.as_ref().map(|l| l.stats()) {
                self.record_link(&stats);
            }
            if let Ok(m) = std::fs::metadata(&self.recording_path) {
                self.recording_size_bytes = m.len();
            }
        }
        self.check_recording();
    }

    /// A recording that failed (disk full, folder gone, file too large) is
    /// reported at once, and the drive is not left armed without one: the
    /// session disarms, and refuses to arm until a new recording works.
    fn check_recording(&mut self) {
        if self.recording_error.is_some() {
            return;
        }
        let Some(e) = self.recorder.as_ref().and_then(|r| r.error()) else {
            return;
        };
        let message = format!(
            "recording stopped: {e}; nothing more is recorded: free space or fix the folder, then start a new recording (New recording) before arming"
        );
        self.recording_error = Some(message.as_str().into());
        self.error(message.clone());
        if self.armed || self.arming() {
            self.disarm(&format!(
                "disarmed: the drive may not run unrecorded ({message})"
            ));
        }
    }

    fn finish(mut self) -> SessionReport {
        if self.link.is_some() {
            self.disarm("the session ended");
            if let Some(link) = self.link.take() {
                let stats = link.stats();
                self.link_stats = Some(stats);
                self.record_link(&stats);
            }
            self.event(EventKind::Disconnect, "the session ended".into());
        }
        self.clear_control();
        self.close_port();
        self.reconnect = None;
        self.poll_opening_recording(true);
        self.reap_finished_recordings(true);
        let recording = self
            .recorder
            .take()
            .map(|r| r.finish().map_err(|e| e.to_string()));
        if let Some(Ok(summary)) = &recording {
            self.recording_size_bytes = summary.file_size_bytes;
        }
        self.publish();
        SessionReport {
            recording,
            counters: self.counters,
            last_error: self.last_error.clone(),
            link: self.link_stats,
        }
    }
}

/// A command's arguments as recorded on `/commands`.
fn command_args(c: &Command) -> serde_json::Value {
    match c {
        Command::Connect(port) => json!({ "port": port.describe() }),
        Command::SetMode(mode) => json!({ "mode": mode.describe() }),
        Command::NewRecording => json!({}),
        Command::SetTargetDeg(deg) => json!({ "angle_deg": deg }),
        Command::SetTargetTorqueNm(t) => json!({ "torque_nm": t }),
        Command::StartProfile {
            name, definition, ..
        } => json!({
            "name": name,
            "segments": definition.segments.len(),
            "quantity": definition.quantity.map(|q| q.name()),
        }),
        Command::SetGains(u) => json!({
            "chain": u.chain.and_then(|c| serde_json::to_value(c).ok()),
            "device_servo": u.device_servo.and_then(|g| serde_json::to_value(g).ok()),
        }),
        Command::SetClutch { engaged, torque_nm } => {
            json!({ "engaged": engaged, "torque_nm": torque_nm })
        }
        _ => json!({}),
    }
}
