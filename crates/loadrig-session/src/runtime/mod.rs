//! The control thread: a thin owner of the link, the port, the recorder
//! and the channels around the [`SessionCore`], which holds every rule.
//! Each telemetry frame drives one control step on this thread (decode →
//! core → encode → write, no channel hop); commands are taken between
//! frames; state, live samples and events are published without ever
//! waiting for a reader. The core is fed the wall clock here.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, TryLockError};
use std::time::{Duration, Instant};

use loadrig_control::{Chain, ChainConfig};
use loadrig_link::{ConnectOptions, Link, LinkError, LinkStats, SerialTransport, Transport};
use loadrig_proto::{DeviceMsg, HostMsg, Telemetry};
use loadrig_record::{FileAttachment, Record, RecorderHandle, RecordingSummary};
use serde_json::json;

mod files;

use files::Files;

use super::command::{Command, CommandError, Envelope};
use super::config::{ControlMode, DEFAULT_BAUD, Opener, Port, RigRecord, RunningRig};
use super::core::{
    Connected, CoreConfig, Input, Io, LinkSink, PublishSink, RecordSink, Reply, SessionCore,
};
use super::state::{Counters, LiveSample, RecordingStatus, SessionEvent, Shared};
use crate::client::{CLIENT_TURN_WAIT, ClientEnds, ClientFrame};
use crate::gains::ServoGainsToml;

/// The longest the idle loop waits for a command.
const IDLE_WAIT: Duration = Duration::from_millis(10);
/// The recording's size on disk is looked up this often.
const SIZE_CHECK: Duration = Duration::from_secs(1);
/// Metadata record of the simulated rig's counters (written when it stops):
/// `clock_slips`, `slipped_us` (time its clock fell behind the wall clock
/// when starved of CPU), `frames_dropped`, `bytes_in`, `bytes_out`, `pty`.
pub const SIMULATOR_METADATA: &str = "simulator";

/// What the session reports when it ends.
#[derive(Debug, Clone)]
pub struct SessionReport {
    /// The finished recording (or why finishing it failed).
    pub recording: Option<Result<RecordingSummary, String>>,
    /// The control thread's counters at the end.
    pub counters: Counters,
    /// The last error or refusal, for people (None: there was none).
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
    BuiltIn {
        rig: Box<dyn RunningRig>,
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
            PortSlot::BuiltIn { rig } => Ok(Box::new(SerialTransport::open(
                &rig.path().to_string_lossy(),
                DEFAULT_BAUD,
            )?)),
            PortSlot::Opener { open, .. } => open(),
        }
    }

    fn describe(&self) -> String {
        match self {
            PortSlot::Serial { path, baud, .. } => format!("{path} at {baud} baud"),
            PortSlot::BuiltIn { rig } => format!("{} on {}", rig.describe(), rig.path().display()),
            PortSlot::Opener { name, .. } => name.clone(),
        }
    }
}

/// The core's world on the control thread.
struct LiveIo<'a> {
    link: &'a mut Option<Link<Box<dyn Transport>>>,
    files: &'a mut Files,
    events_tx: &'a SyncSender<SessionEvent>,
    live_tx: Option<&'a SyncSender<LiveSample>>,
    /// When the telemetry frame being handled was read.
    telemetry_at: Option<Instant>,
    /// Answers held until the state is published.
    answers: &'a mut Vec<Answer>,
    /// Frames for the attached frame client (None: none attached).
    client_frames: Option<&'a mut Vec<Telemetry>>,
}

/// An operator's command's answer, held until the state it leads to is
/// published.
type Answer = (Reply, Result<(), CommandError>);

impl LinkSink for LiveIo<'_> {
    fn send(&mut self, msg: HostMsg) -> Result<u32, LinkError> {
        match self.link.as_mut() {
            Some(link) => link.send(msg),
            None => Err(LinkError::Cancelled { attempts: 0 }),
        }
    }

    fn link_stats(&mut self) -> Option<LinkStats> {
        self.link.as_ref().map(|l| l.stats())
    }

    fn setpoint_sent(&mut self) {
        if let (Some(link), Some(at)) = (self.link.as_mut(), self.telemetry_at) {
            link.record_control_step(at.elapsed());
        }
    }
}

impl RecordSink for LiveIo<'_> {
    fn recording(&self) -> bool {
        self.files.recorder.is_some()
    }

    fn opening_recording(&self) -> bool {
        self.files.opening.is_some()
    }

    fn record(&mut self, record: Record) {
        if let Some(r) = &self.files.recorder {
            r.record(record);
        }
    }

    fn dropped_records(&self) -> u64 {
        self.files.recorder.as_ref().map_or(0, |r| r.dropped())
    }

    fn metadata(&mut self, name: &str, meta: BTreeMap<String, String>) {
        if let Some(r) = &self.files.recorder {
            let _ = r.try_write_metadata(name, meta);
        }
    }

    fn attach(&mut self, attachment: FileAttachment) -> Result<(), String> {
        match &self.files.recorder {
            Some(r) => r.try_attach(attachment).map_err(|e| e.to_string()),
            None => Err("nothing is being recorded".into()),
        }
    }

    fn split_recording(
        &mut self,
        reason: &str,
        mode: ControlMode,
        chain: &ChainConfig,
        servo: &ServoGainsToml,
    ) -> Result<(), String> {
        if self.files.plan.config.path.is_some() {
            return Ok(());
        }
        self.files
            .open_next(reason, mode, chain, servo, &mut None)
            .map_err(|e| e.to_string())
    }
}

impl PublishSink for LiveIo<'_> {
    fn answer(&mut self, reply: Reply, result: Result<(), CommandError>) {
        self.answers.push((reply, result));
    }

    fn event(&mut self, event: SessionEvent) -> bool {
        !matches!(self.events_tx.try_send(event), Err(TrySendError::Full(_)))
    }

    fn live(&mut self, sample: LiveSample) -> bool {
        match self.live_tx {
            Some(tx) => !matches!(tx.try_send(sample), Err(TrySendError::Full(_))),
            None => true,
        }
    }

    fn frame(&mut self, telemetry: &Telemetry) {
        if let Some(frames) = self.client_frames.as_mut() {
            frames.push(*telemetry);
        }
    }
}

/// Everything the control thread owns.
pub(crate) struct Runtime {
    epoch: Instant,
    rx: Receiver<Envelope>,
    shared: Arc<Shared>,
    live_tx: Option<SyncSender<LiveSample>>,
    events_tx: SyncSender<SessionEvent>,
    files: Files,
    core: SessionCore,
    connect_options: ConnectOptions,
    reconnect_handshake_timeout: Duration,
    rig_config_known: bool,
    link: Option<Link<Box<dyn Transport>>>,
    port: Option<PortSlot>,
    /// Telemetry that queued up behind the newest after a stall (kept, so
    /// that the loop does not allocate per frame).
    stale: Vec<Telemetry>,
    /// Answers to operator commands, sent once the state is published.
    answers: Vec<Answer>,
    last_size_check: Instant,
    /// The control thread's scheduling (recorded at each connect).
    priority: loadrig_link::priority::Priority,
    stop: bool,
    /// The attached frame client (a characterization), if any.
    client: Option<ClientEnds>,
    /// Frames for it, gathered while the core handles them.
    client_frames: Vec<Telemetry>,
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
        let core_config = CoreConfig {
            mode: c.mode,
            gains: c.gains,
            backoff: c.backoff,
            auto_reconnect: c.auto_reconnect,
            angle_motion: c.angle_motion,
            torque_slew_nm_per_s: c.torque_slew_nm_per_s,
            ack_timeout: c.ack_timeout,
            require_recording: true,
            catch_up: false,
            external_target: false,
        };
        let core = SessionCore::new(p.epoch, core_config, p.chain_config, p.chain);
        Runtime {
            epoch: p.epoch,
            rx: p.rx,
            shared: p.shared,
            live_tx: p.live_tx,
            events_tx: p.events_tx,
            files: Files {
                recorder: p.recorder,
                path: p.recording_path,
                plan: p.plan,
                started_s: 0.0,
                size_bytes: 0,
                finishing: Vec::new(),
                opening: None,
            },
            core,
            connect_options: c.connect,
            reconnect_handshake_timeout: c.reconnect_handshake_timeout,
            rig_config_known: !c.rig_config_toml.is_empty(),
            link: None,
            port: None,
            stale: Vec::with_capacity(64),
            answers: Vec::new(),
            last_size_check: Instant::now(),
            priority: loadrig_link::priority::Priority::Unchanged,
            stop: false,
            client: None,
            client_frames: Vec::with_capacity(64),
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

    /// Run `f` on the core with the present time and this thread's world,
    /// then hold the link and the recording gate to what the core decided.
    fn with_core<R>(
        &mut self,
        telemetry_at: Option<Instant>,
        f: impl FnOnce(&mut SessionCore, Instant, &mut dyn Io) -> R,
    ) -> R {
        let now = telemetry_at.unwrap_or_else(Instant::now);
        let mut io = LiveIo {
            link: &mut self.link,
            files: &mut self.files,
            events_tx: &self.events_tx,
            live_tx: self.live_tx.as_ref(),
            telemetry_at,
            answers: &mut self.answers,
            client_frames: self.client.is_some().then_some(&mut self.client_frames),
        };
        let out = f(&mut self.core, now, &mut io);
        if !self.core.is_linked() && self.link.is_some() {
            // The core left the link (lost, disconnected, abandoned).
            self.link = None;
        }
        out
    }

    fn feed(&mut self, input: Input<'_>) {
        self.with_core(None, |core, now, io| core.handle(now, input, io));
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
            self.with_core(None, |core, now, io| core.after_panic(now, io))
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
        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            self.with_core(None, |core, now, io| core.error(now, message, io));
            self.publish();
        }));
    }

    /// One turn of the loop; true when the session is to stop.
    fn turn(&mut self) -> bool {
        if self.link.is_some() {
            self.drain_commands();
        } else {
            self.wait_for_commands();
        }
        if self.shared.estop.swap(false, Ordering::SeqCst) {
            self.with_core(None, |core, now, io| {
                core.record_command(now, "estop", json!({ "via": "Session::estop" }), io);
                core.do_estop(now, "e-stop requested by the operator", io);
            });
        }
        if self.stop {
            return true;
        }
        if self.link.is_some() {
            self.service_link();
        } else if self.core.reconnect_due(Instant::now()) {
            self.attempt_reconnect();
        }
        self.housekeeping();
        self.publish();
        false
    }

    fn now_s(&self) -> f64 {
        Instant::now()
            .saturating_duration_since(self.epoch)
            .as_secs_f64()
    }

    /// Publish the snapshot if no reader holds it (never waits).
    fn publish(&mut self) {
        let now = Instant::now();
        let recording = RecordingStatus {
            path: self.files.path.clone(),
            size_bytes: self.files.size_bytes,
            duration_s: (self.core.t_s(now) - self.files.started_s).max(0.0),
            dropped_records: self.files.recorder.as_ref().map_or(0, |r| r.dropped()),
            error: None,
        };
        let snapshot = self.core.snapshot(now, recording);
        match self.shared.snapshot.try_lock() {
            Ok(mut g) => *g = snapshot,
            Err(TryLockError::Poisoned(p)) => *p.into_inner() = snapshot,
            Err(TryLockError::WouldBlock) => self.core.counters_mut().snapshots_skipped += 1,
        }
        // The state is out: whoever is answered now sees what it led to.
        for (reply, result) in self.answers.drain(..) {
            let _ = reply.try_send(result);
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
            .core
            .reconnect_at()
            .map_or(IDLE_WAIT, |at| at.saturating_duration_since(now))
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

    /// The commands about ports, files and the thread itself are taken
    /// here; every other goes to the core.
    fn handle(&mut self, env: Envelope) {
        let Envelope { command, reply } = env;
        let mut reply = reply;
        let name = command.name();
        if !matches!(
            command,
            Command::Core(_) | Command::Record(_) | Command::Attach(_) | Command::AttachClient(_)
        ) {
            let args = command.args();
            self.with_core(None, |core, now, io| {
                core.record_command(now, name, args, io)
            });
        }
        let result = match command {
            Command::Core(c) => {
                self.feed(Input::Command(c, reply));
                return;
            }
            Command::Connect(port) => self.connect(port, &mut reply),
            Command::Reconnect => self.reconnect_now(&mut reply),
            Command::Disconnect => {
                self.disconnect("disconnected by the operator");
                Ok(())
            }
            #[cfg(feature = "fault-injection")]
            Command::AbandonLink => {
                self.feed(Input::Abandon);
                Ok(())
            }
            Command::NewRecording => self.new_recording(&mut reply),
            Command::Shutdown => {
                self.stop = true;
                Ok(())
            }
            Command::Record(record) => match &self.files.recorder {
                Some(r) => r
                    .try_record(*record)
                    .map_err(|e| CommandError::Invalid(format!("cannot record: {e}"))),
                None => Err(CommandError::Invalid(
                    "nothing is being recorded: connect first".into(),
                )),
            },
            Command::Attach(file) => match &self.files.recorder {
                Some(r) => r
                    .try_attach(file)
                    .map_err(|e| CommandError::Invalid(format!("cannot attach: {e}"))),
                None => Err(CommandError::Invalid(
                    "nothing is being recorded: connect first".into(),
                )),
            },
            Command::AttachClient(ends) => {
                if self.client.is_some() {
                    Err(CommandError::Invalid(
                        "a frame client (a characterization) is attached already: one at a time"
                            .into(),
                    ))
                } else {
                    self.client = Some(ends);
                    Ok(())
                }
            }
            #[cfg(feature = "fault-injection")]
            Command::InjectPanic => panic!("fault injection: InjectPanic"),
        };
        if let Err(e) = &result {
            let message = format!("{name} refused: {e}");
            self.with_core(None, |core, now, io| core.error(now, message, io));
        }
        if let Some(r) = reply {
            self.answers.push((r, result));
        }
    }

    fn new_recording(&mut self, reply: &mut Option<Reply>) -> Result<(), CommandError> {
        self.core.require_disarmed("start a new recording")?;
        let (mode, chain, servo) = (
            self.core.mode(),
            *self.core.chain_config(),
            self.core.servo_gains(),
        );
        self.files
            .open_next("asked for by the operator", mode, &chain, &servo, reply)
    }

    // ------------------------------------------------------------ connecting

    /// Connect; the reply comes once the device acknowledged the drive mode.
    fn connect(&mut self, port: Port, reply: &mut Option<Reply>) -> Result<(), CommandError> {
        if self.core.is_linked() {
            return Err(CommandError::Invalid(format!(
                "already connected to {}: disconnect first",
                self.link.as_ref().map_or("a device", |l| l.describe())
            )));
        }
        let shown = port.describe();
        if self.files.recorder.is_none() && self.files.plan.config.from_connect {
            self.first_recording();
        }
        let slot = match port {
            Port::Serial { path, baud } => PortSlot::Serial {
                path,
                baud,
                usb: None,
            },
            Port::Opener { name, open } => PortSlot::Opener { name, open },
            Port::BuiltIn(rig) => {
                let rig_toml = rig.config_toml();
                let rig = rig.start().map_err(|message| CommandError::Connect {
                    port: shown.clone(),
                    message,
                })?;
                if !self.rig_config_known
                    && let Some(r) = &self.files.recorder
                {
                    let meta = [
                        ("format".to_string(), "toml".to_string()),
                        ("text".to_string(), rig_toml),
                    ]
                    .into();
                    let _ = r.try_write_metadata(loadrig_record::metadata_names::RIG_CONFIG, meta);
                    self.rig_config_known = true;
                }
                PortSlot::BuiltIn { rig }
            }
        };
        self.port = Some(slot);
        match self.connect_now(false, reply.take()) {
            Ok(()) => Ok(()),
            Err((e, r)) => {
                *reply = r;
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
        if self.core.is_linked() {
            return Ok(());
        }
        let Some(port) = &self.port else {
            return Err(CommandError::Invalid(
                "no port to reconnect to: connect first".into(),
            ));
        };
        let shown = port.describe();
        self.connect_now(false, reply.take()).map_err(|(e, r)| {
            *reply = r;
            CommandError::Connect {
                port: shown,
                message: e.to_string(),
            }
        })
    }

    /// Open the port and shake hands (blocks up to the handshake timeout).
    /// On failure, the error and the reply not yet answered.
    fn connect_now(
        &mut self,
        reconnect: bool,
        reply: Option<Reply>,
    ) -> Result<(), (LinkError, Option<Reply>)> {
        let port = self
            .port
            .as_ref()
            .map_or_else(|| "the port".to_string(), PortSlot::describe);
        self.feed(Input::Connecting { reconnect, port });
        self.publish();
        let mut options = self.connect_options;
        if reconnect {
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
        match result {
            Ok((link, handshake)) => {
                let port: Arc<str> = link.describe().into();
                self.link = Some(link);
                let note = format!("; control thread {}", self.priority);
                self.feed(Input::Connected(Connected {
                    handshake,
                    port,
                    reconnect,
                    reply,
                    note,
                }));
                Ok(())
            }
            Err(error) => {
                self.feed(Input::ConnectFailed {
                    error: &error,
                    reconnect,
                });
                Err((error, reply))
            }
        }
    }

    fn attempt_reconnect(&mut self) {
        let _ = self.connect_now(true, None);
    }

    /// Drop the port; a simulated rig is stopped and its counters recorded.
    fn close_port(&mut self) {
        if let Some(PortSlot::BuiltIn { rig }) = self.port.take() {
            let shown = format!("{} on {}", rig.describe(), rig.path().display());
            match rig.close() {
                Ok(meta) => {
                    if let Some(r) = &self.files.recorder {
                        let _ = r.try_write_metadata(SIMULATOR_METADATA, meta);
                    }
                }
                Err(e) => tracing::warn!("{shown} stopped badly: {e}"),
            }
        }
    }

    fn disconnect(&mut self, why: &str) {
        self.feed(Input::Disconnect {
            why: why.to_string(),
        });
        self.close_port();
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
                let mut stale = std::mem::take(&mut self.stale);
                stale.clear();
                // After a stall the link holds a backlog: step on the newest only.
                let mut failed = None;
                while let Some(link) = self.link.as_mut() {
                    if link.pending() == 0 {
                        break;
                    }
                    match link.poll() {
                        Ok(Some(DeviceMsg::Telemetry(t))) => {
                            stale.push(newest);
                            newest = t;
                        }
                        Ok(Some(other)) => self.feed(Input::Device(other)),
                        Ok(None) => break,
                        Err(e) => {
                            failed = Some(e);
                            break;
                        }
                    }
                }
                if let Some(e) = failed {
                    self.stale = stale;
                    self.feed(Input::LinkFailed(e));
                    return;
                }
                if self.link.is_some() {
                    self.with_core(Some(at), |core, now, io| {
                        core.handle(
                            now,
                            Input::Telemetry {
                                newest,
                                stale: &stale,
                                external: None,
                            },
                            io,
                        )
                    });
                    self.record_truth(&newest);
                    self.client_turn(at, newest.seq);
                }
                self.stale = stale;
            }
            Ok(Some(other)) => self.feed(Input::Device(other)),
            Ok(None) => {}
            Err(e) => {
                self.feed(Input::LinkFailed(e));
                return;
            }
        }
        if let Some(link) = self.link.as_mut()
            && let Err(e) = link.heartbeat_if_due(Instant::now())
        {
            self.feed(Input::LinkFailed(e));
        }
    }

    /// Hand the frames to the frame client, if one is attached, and take
    /// its turn for the newest (`seq`), waiting at most
    /// [`CLIENT_TURN_WAIT`]: its commands, then its set point.
    fn client_turn(&mut self, at: Instant, seq: u32) {
        let Some(client) = &self.client else {
            return;
        };
        let identifying = self.core.is_identifying();
        let last_error = self.core.last_error();
        let mut gone = false;
        for t in self.client_frames.drain(..) {
            gone |= client
                .frames
                .send(ClientFrame {
                    telemetry: t,
                    identifying,
                    last_error: last_error.clone(),
                })
                .is_err();
        }
        let deadline = at + CLIENT_TURN_WAIT;
        while !gone {
            let Some(client) = &self.client else {
                return;
            };
            let wait = deadline.saturating_duration_since(Instant::now());
            match client.turns.recv_timeout(wait) {
                Ok(turn) => {
                    for (command, reply) in turn.commands {
                        self.feed(Input::Command(command, Some(reply)));
                    }
                    if turn.answers_seq == seq {
                        if let Some(step) = turn.step {
                            self.with_core(Some(at), |core, now, io| {
                                core.handle(now, Input::IdentSetPoint(step), io)
                            });
                        }
                        return;
                    }
                    // A late turn (an older frame's): its set point is stale.
                }
                Err(RecvTimeoutError::Timeout) => {
                    self.core.counters_mut().client_turns_late += 1;
                    return;
                }
                Err(RecvTimeoutError::Disconnected) => gone = true,
            }
        }
        self.client = None;
        if self.core.in_ident_run() {
            self.with_core(None, |core, now, io| {
                core.disarm(now, "the characterization's client went away", io)
            });
        }
    }

    /// Record the simulator's truth and CAN frames that came in with this
    /// frame.
    fn record_truth(&mut self, t: &Telemetry) {
        let Some(PortSlot::BuiltIn { rig }) = self.port.as_mut() else {
            return;
        };
        let t_s = self.core.t_s(Instant::now());
        let device_s = t.time_us as f64 * 1e-6;
        let recorder = self.files.recorder.as_ref();
        let mut n = 0;
        // Each record comes stamped with the device's clock: put it on the
        // session's, as far before this frame as it was on the device.
        rig.drain(&mut |record| match record {
            RigRecord::Truth(mut truth) => {
                truth.t_s = t_s - (device_s - truth.device_time_us as f64 * 1e-6);
                n += 1;
                if let Some(r) = recorder {
                    r.record(truth);
                }
            }
            RigRecord::Can(mut frame) => {
                frame.t_s = t_s - (device_s - frame.t_s);
                if let Some(r) = recorder {
                    r.record(frame);
                }
            }
        });
        self.core.counters_mut().truth_samples += n;
    }

    // ------------------------------------------------------------ periodic

    fn housekeeping(&mut self) {
        if self.files.opening.is_some() {
            self.poll_opening_recording(false);
        }
        if !self.files.finishing.is_empty() {
            self.reap_finished_recordings(false);
        }
        self.feed(Input::Tick);
        let now = Instant::now();
        if now.saturating_duration_since(self.last_size_check) >= SIZE_CHECK {
            self.last_size_check = now;
            if let Ok(m) = std::fs::metadata(&self.files.path) {
                self.files.size_bytes = m.len();
            }
        }
        self.check_recording();
    }

    /// A recording that failed (disk full, folder gone, file too large) is
    /// handed to the core, which reports it and disarms.
    fn check_recording(&mut self) {
        if self.core.recording_failed_already() {
            return;
        }
        let Some(e) = self
            .files
            .recorder
            .as_ref()
            .and_then(|r| r.error().map(str::to_string))
        else {
            return;
        };
        let message = format!(
            "recording stopped: {e}; nothing more is recorded: free space or fix the folder, then start a new recording (New recording) before arming"
        );
        self.feed(Input::RecordingFailed(message));
    }

    fn finish(mut self) -> SessionReport {
        if self.link.is_some() {
            self.with_core(None, |core, now, io| {
                core.disarm(now, "the session ended", io)
            });
            self.disconnect("the session ended");
        }
        self.close_port();
        self.poll_opening_recording(true);
        self.reap_finished_recordings(true);
        let recording = self
            .files
            .recorder
            .take()
            .map(|r| r.finish().map_err(|e| e.to_string()));
        if let Some(Ok(summary)) = &recording {
            self.files.size_bytes = summary.file_size_bytes;
        }
        self.publish();
        SessionReport {
            recording,
            counters: self.core.counters(),
            last_error: self.core.last_error(),
            link: self.core.link_stats(),
        }
    }
}
