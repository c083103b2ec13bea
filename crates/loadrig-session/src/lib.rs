//! The live session: the station's runtime over the serial link.
//!
//! One dedicated control thread (`loadrig-control`) owns the [`Link`], the
//! controller [`Chain`] and the recorder handle. Each telemetry frame drives
//! one control step on that thread: decode → `Chain::step` → encode → write,
//! with no channel hop; after a stall only the newest queued frame is
//! stepped on (the stale ones are recorded and counted).
//!
//! Everything else talks to it through [`Session`]:
//!
//! - commands ([`Command`]) over a std `mpsc` channel, taken between two
//!   frames (so every command, gains included, takes effect at a step
//!   boundary); [`Session::request`] also waits for the outcome (the
//!   device's acknowledgement where there is one);
//! - state: a [`Snapshot`] the control thread publishes with `try_lock`
//!   only, so a slow reader makes it skip a publication, never wait;
//! - live samples and events through bounded channels filled with
//!   `try_send` (drops counted in [`Counters`]).
//!
//! Safety rules it enforces: disarmed on connect and after any link loss;
//! arming needs a healthy link (and for torque loading the clutch engaged
//! and the transducer tared); the e-stop is taken from any state (sent at
//! once, latched in the session while the link is down and sent on the next
//! connect); targets and profiles are checked against the rig's limits from
//! the handshake before they may start; every set point is clamped into
//! them (counted, with an event). A lost link is recorded, disarms, and is
//! reconnected with [`Backoff`](loadrig_link::Backoff) (a new handshake; a
//! watchdog trip it caused is cleared, the drive stays disarmed until the
//! operator arms again).
//!
//! Every session is recorded to `logs/<timestamp>-<mode>.mcap` (see
//! [`RecordingConfig`]): telemetry, set points with their targets, operator
//! commands, gain changes, ARC internals, observer states, the lower loop,
//! link statistics (1 Hz), events, and on the built-in simulated rig its
//! ground truth (`/sim/truth`).
//!
//! [`Link`]: loadrig_link::Link
//! [`Chain`]: loadrig_control::Chain

pub mod client;
mod command;
mod config;
pub mod control_io;
pub mod core;
pub mod dirs;
pub mod gains;
pub mod ident;
mod limits;
pub mod records;
mod reference;
mod runtime;
mod state;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use loadrig_control::{Chain, ChainConfig};
use loadrig_record::{GainChange, Recorder, SessionMetadata, default_path};

pub use command::{Command, CommandError, CoreCommand};
pub use config::{
    ArcLower, BuiltInRig, ControlMode, DEFAULT_BAUD, GainUpdate, Opener, POSITION_LIMITS, Port,
    RecordingConfig, RigRecord, RunningRig, SessionConfig, TORQUE_SLEW_NM_PER_S,
};
pub use limits::RigLimits;
pub use records::fault_names;
pub use reference::ProfileStatus;
pub use runtime::{SIMULATOR_METADATA, SessionReport};
pub use state::{
    ClutchStatus, Counters, EventKind, Latest, LiveSample, RecordingStatus, SessionEvent,
    SessionState, Snapshot,
};

use command::Envelope;
use state::Shared;

use crate::gains::ServoGainsToml;

/// Why a session could not start or end cleanly.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The starting mode's chain cannot be built from its gains.
    #[error("the gains for {mode} are unusable: {message}; fix the gain files")]
    Gains {
        /// The mode, e.g. "torque-arc (lower: device)".
        mode: String,
        /// What is wrong with its gains.
        message: String,
    },
    /// The first recording could not be made.
    #[error("cannot record the session: {0}")]
    Recording(#[from] loadrig_record::RecordError),
    /// The control thread could not be spawned.
    #[error("cannot start the control thread: {0}")]
    Thread(std::io::Error),
    /// The control thread panicked (a bug), or had already been stopped:
    /// the panic's message, or "already stopped".
    #[error("the control thread panicked; the drive was left to the device's watchdog: {0}")]
    Panicked(String),
}

/// The handle on a running session. Dropping it ends the session as
/// [`Session::shutdown`] does (drive disabled, recording finished).
pub struct Session {
    tx: Sender<Envelope>,
    shared: Arc<Shared>,
    live: Option<Receiver<LiveSample>>,
    events: Option<Receiver<SessionEvent>>,
    thread: Option<JoinHandle<SessionReport>>,
}

impl Session {
    /// Start the control thread and the recording; not connected yet (send
    /// [`Command::Connect`]).
    pub fn start(config: SessionConfig) -> Result<Session, SessionError> {
        let chain_config = config.mode.chain_config(&config.gains);
        let chain = Chain::new(&chain_config).map_err(|e| SessionError::Gains {
            mode: config.mode.describe(),
            message: e.to_string(),
        })?;
        let epoch = Instant::now();
        let plan = RecordingPlan::of(&config);
        let recorder = if config.recording.from_connect {
            None
        } else {
            let recorder = plan.open(config.mode, &chain_config, &config.gains.device)?;
            recorder.record(GainChange {
                t_s: 0.0,
                controller: "chain".into(),
                gains: serde_json::to_value(chain_config).unwrap_or_default(),
            });
            if config::uses_device_servo(&chain_config) {
                recorder.record(GainChange {
                    t_s: 0.0,
                    controller: "device_servo".into(),
                    gains: serde_json::to_value(config.gains.device).unwrap_or_default(),
                });
            }
            Some(recorder)
        };

        let (tx, rx) = mpsc::channel();
        let (live_tx, live_rx) = if config.live_capacity > 0 {
            let (t, r) = mpsc::sync_channel(config.live_capacity);
            (Some(t), Some(r))
        } else {
            (None, None)
        };
        let (events_tx, events_rx) = mpsc::sync_channel(config.events_capacity.max(1));
        // No recording yet (from_connect): an empty path.
        let path_arc: Arc<Path> = recorder
            .as_ref()
            .map_or_else(|| Path::new("").into(), |r| r.path().into());
        let shared = Arc::new(Shared {
            snapshot: Mutex::new(Snapshot {
                t_s: 0.0,
                state: SessionState::Disconnected,
                mode: config.mode,
                chain_config,
                servo_gains: config.gains.device,
                port: None,
                handshake: None,
                limits: None,
                link: None,
                latest: None,
                estop_latched: false,
                estop_confirmed: false,
                device_holding: false,
                device_clamping: false,
                clutch: ClutchStatus::default(),
                tared: false,
                profile: None,
                recording: RecordingStatus {
                    path: path_arc.clone(),
                    size_bytes: 0,
                    duration_s: 0.0,
                    dropped_records: 0,
                    error: None,
                },
                last_error: None,
                control_failed: false,
                counters: Counters::default(),
                version: 0,
            }),
            estop: AtomicBool::new(false),
        });
        let runtime = runtime::Runtime::new(runtime::RuntimeParts {
            epoch,
            rx,
            shared: shared.clone(),
            live_tx,
            events_tx,
            recorder,
            recording_path: path_arc,
            plan,
            config,
            chain_config,
            chain,
        });
        let thread = std::thread::Builder::new()
            .name("loadrig-control".into())
            .spawn(move || runtime.run())
            .map_err(SessionError::Thread)?;
        Ok(Session {
            tx,
            shared,
            live: live_rx,
            events: Some(events_rx),
            thread: Some(thread),
        })
    }

    /// Queue a command; its outcome shows in the snapshot and the events.
    pub fn send(&self, command: impl Into<Command>) -> Result<(), CommandError> {
        self.tx
            .send(Envelope {
                command: command.into(),
                reply: None,
            })
            .map_err(|_| CommandError::Stopped)
    }

    /// Queue a command and wait up to `timeout` for its outcome (for
    /// commands the device acknowledges: until it did).
    pub fn request(
        &self,
        command: impl Into<Command>,
        timeout: Duration,
    ) -> Result<(), CommandError> {
        let (reply_tx, reply_rx) = mpsc::sync_channel(1);
        self.tx
            .send(Envelope {
                command: command.into(),
                reply: Some(reply_tx),
            })
            .map_err(|_| CommandError::Stopped)?;
        match reply_rx.recv_timeout(timeout) {
            Ok(result) => result,
            Err(RecvTimeoutError::Timeout) => Err(CommandError::Timeout {
                timeout_ms: timeout.as_millis() as u64,
            }),
            Err(RecvTimeoutError::Disconnected) => Err(CommandError::Stopped),
        }
    }

    /// Attach a frame client (a characterization): from now on it is handed
    /// every telemetry frame and answers each with the core's commands and
    /// a set point (see [`client`]). Refused while another is attached.
    pub fn attach_client(&self) -> Result<client::FrameClient, CommandError> {
        let (client, ends) = client::pair();
        self.request(Command::AttachClient(ends), Duration::from_secs(2))?;
        Ok(client)
    }

    /// Emergency stop from any thread: the control thread acts on it at its
    /// next turn (within about a millisecond while connected), ahead of any
    /// queued command.
    /// False when the control thread no longer runs (it failed, or the
    /// session ended): then nothing could be sent, and the caller must say
    /// so rather than report the drive stopped.
    pub fn estop(&self) -> bool {
        self.shared.estop.store(true, Ordering::SeqCst);
        self.is_running()
    }

    /// The control thread still runs.
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// The latest published state (blocks only the caller, and only while
    /// the control thread copies a new snapshot in).
    pub fn snapshot(&self) -> Snapshot {
        self.shared
            .snapshot
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// The live samples (once; None after). Bounded: when nobody reads,
    /// samples are dropped and counted.
    pub fn take_live(&mut self) -> Option<Receiver<LiveSample>> {
        self.live.take()
    }

    /// The events as they happen (once; None after). Bounded like the live samples.
    pub fn take_events(&mut self) -> Option<Receiver<SessionEvent>> {
        self.events.take()
    }

    /// The present recording's file (a new one begins at each change of
    /// mode and on [`Command::NewRecording`], unless the session was given
    /// one file); empty before the first connect of a session that records
    /// from connect.
    pub fn recording_path(&self) -> PathBuf {
        self.snapshot().recording.path.to_path_buf()
    }

    /// Disable the drive, close the link, finish the recording, stop the
    /// thread.
    pub fn shutdown(mut self) -> Result<SessionReport, SessionError> {
        self.stop_thread()
            .unwrap_or(Err(SessionError::Panicked("already stopped".into())))
    }

    fn stop_thread(&mut self) -> Option<Result<SessionReport, SessionError>> {
        let thread = self.thread.take()?;
        let _ = self.tx.send(Envelope {
            command: Command::Shutdown,
            reply: None,
        });
        Some(thread.join().map_err(|p| {
            let message = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            SessionError::Panicked(message)
        }))
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        let _ = self.stop_thread();
    }
}

/// `<log_dir>/<timestamp>-<mode>.mcap`, or `...-<mode>-2.mcap` and so on
/// when a session of the same mode started in the same second.
/// How the session's recordings are made: the first at start, a new one at
/// each change of mode and on `Command::NewRecording` (unless one file was
/// asked for).
#[derive(Debug, Clone)]
pub(crate) struct RecordingPlan {
    pub config: RecordingConfig,
    pub rig_config_toml: String,
    pub extra: std::collections::BTreeMap<String, std::collections::BTreeMap<String, String>>,
}

impl RecordingPlan {
    pub(crate) fn of(config: &SessionConfig) -> Self {
        RecordingPlan {
            config: config.recording.clone(),
            rig_config_toml: config.rig_config_toml.clone(),
            extra: config.extra_metadata.clone(),
        }
    }

    /// One file: `config.path`, or `<log_dir>/<timestamp>-<mode>.mcap`.
    pub(crate) fn open(
        &self,
        mode: ControlMode,
        chain: &ChainConfig,
        servo: &ServoGainsToml,
    ) -> Result<loadrig_record::RecorderHandle, loadrig_record::RecordError> {
        let mut meta = SessionMetadata::new(mode.name());
        meta.start_time = SystemTime::now();
        meta.software_version = format!("loadrig {}", env!("CARGO_PKG_VERSION"));
        meta.rig_config_toml = self.rig_config_toml.clone();
        meta.gains_text = gains_toml(chain, servo);
        meta.gains_format = "toml".into();
        meta.extra = self.extra.clone();
        meta.extra.insert(
            "controller".into(),
            [("mode".to_string(), mode.describe())].into(),
        );
        match &self.config.path {
            Some(path) => Recorder::create(path, self.config.options.clone(), meta),
            None => create_default(&self.config, mode, meta),
        }
    }
}

fn create_default(
    config: &RecordingConfig,
    mode: ControlMode,
    meta: SessionMetadata,
) -> Result<loadrig_record::RecorderHandle, loadrig_record::RecordError> {
    let first = default_path(&config.log_dir, mode.name());
    let mut n = 1;
    loop {
        let path = if n == 1 {
            first.clone()
        } else {
            let stem = first
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            first.with_file_name(format!("{stem}-{n}.mcap"))
        };
        match Recorder::create(&path, config.options.clone(), meta.clone()) {
            Err(loadrig_record::RecordError::Create { source, .. })
                if source.kind() == std::io::ErrorKind::AlreadyExists && n < 100 =>
            {
                n += 1;
            }
            other => return other,
        }
    }
}

/// The gains at the start, as recorded in the metadata.
fn gains_toml(chain: &ChainConfig, servo: &ServoGainsToml) -> String {
    let mut table = toml::Table::new();
    if let Ok(toml::Value::Table(t)) = toml::Value::try_from(chain) {
        table.insert("chain".into(), toml::Value::Table(t));
    }
    if config::uses_device_servo(chain)
        && let Ok(v) = toml::Value::try_from(servo)
    {
        table.insert("device_servo".into(), v);
    }
    toml::to_string(&table).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gains::GainSets;
    use loadrig_control::LowerConfig;

    #[test]
    fn the_handle_and_the_runtime_cross_threads() {
        fn send<T: Send>() {}
        send::<Session>();
        send::<Snapshot>();
        send::<SessionEvent>();
        send::<LiveSample>();
    }

    #[test]
    fn gains_of_every_mode_serialize_to_toml() {
        let gains = GainSets::shipped().expect("shipped gains");
        for mode in [
            ControlMode::PositionPd,
            ControlMode::PositionVsPid,
            ControlMode::TorqueArc {
                lower: ArcLower::Device,
            },
            ControlMode::TorqueArc {
                lower: ArcLower::Pd,
            },
            ControlMode::TorqueArc {
                lower: ArcLower::VsPid,
            },
        ] {
            let text = gains_toml(&mode.chain_config(&gains), &gains.device);
            assert!(text.contains("[chain.lower"), "{mode}: {text}");
            let parsed: toml::Table = text.parse().expect("valid toml");
            assert!(parsed.contains_key("chain"));
        }
    }

    /// A position-PD session recording into a temporary folder, not
    /// connected (the commands under test need no device).
    fn position_session_without_a_device() -> (tempfile::TempDir, GainSets, Session) {
        let dir = tempfile::tempdir().expect("temp dir");
        let gains = GainSets::shipped().expect("gains");
        let mut config = SessionConfig::new(ControlMode::PositionPd, gains);
        config.recording.log_dir = dir.path().to_path_buf();
        config.recording.options.sync_to_disk = false;
        let session = Session::start(config).expect("start");
        (dir, gains, session)
    }

    /// Gains changed live survive leaving the mode and coming back, in the
    /// session and in what it publishes (no device needed: both are
    /// disarmed-state commands).
    #[test]
    fn live_gain_changes_survive_a_mode_change() {
        let (_dir, gains, session) = position_session_without_a_device();
        let wait = Duration::from_secs(5);
        let kp = |c: &ChainConfig| match c.lower {
            LowerConfig::Pd(p) => p.kp_nm_per_rad,
            _ => f64::NAN,
        };
        let mut retuned = gains.pd;
        if let LowerConfig::Pd(p) = &mut retuned.lower {
            p.kp_nm_per_rad *= 0.5;
        }
        let published = |want: ControlMode| {
            let t0 = std::time::Instant::now();
            loop {
                let s = session.snapshot();
                if s.mode == want || t0.elapsed() > wait {
                    return s;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        session
            .request(
                CoreCommand::SetGains(Box::new(GainUpdate {
                    chain: Some(retuned),
                    device_servo: None,
                })),
                wait,
            )
            .expect("gains");
        session
            .request(CoreCommand::SetMode(ControlMode::PositionVsPid), wait)
            .expect("to VS-PID");
        assert_eq!(
            published(ControlMode::PositionVsPid).chain_config,
            gains.vs_pid
        );
        session
            .request(CoreCommand::SetMode(ControlMode::PositionPd), wait)
            .expect("back to PD");
        let back = published(ControlMode::PositionPd);
        assert_eq!(kp(&back.chain_config), kp(&retuned));
        assert_ne!(kp(&back.chain_config), kp(&gains.pd));
        session.request(Command::Shutdown, wait).ok();
    }

    /// A change of mode, and `NewRecording`, finish the file and go on in a
    /// new one named by the mode; every file is finished and readable, and
    /// each says where the session went on. With one file given, one file.
    #[test]
    fn recordings_split_at_a_mode_change_and_on_request() {
        let (dir, gains, session) = position_session_without_a_device();
        let wait = Duration::from_secs(5);
        let first = session.recording_path();
        session
            .request(CoreCommand::SetMode(ControlMode::PositionVsPid), wait)
            .expect("to VS-PID");
        // The new file is opened off the control thread: it takes over a
        // moment after the mode change is answered.
        let t0 = std::time::Instant::now();
        while session.recording_path() == first && t0.elapsed() < wait {
            std::thread::sleep(Duration::from_millis(2));
        }
        let second = session.recording_path();
        session
            .request(Command::NewRecording, wait)
            .expect("a new recording");
        let third = session.recording_path();
        session.shutdown().expect("a clean end");
        assert_ne!(first, second);
        assert_ne!(second, third);
        assert!(first.to_string_lossy().contains("position-pd"), "{first:?}");
        assert!(
            second.to_string_lossy().contains("position-vspid"),
            "{second:?}"
        );
        let mut files: Vec<_> = std::fs::read_dir(dir.path())
            .expect("the folder")
            .filter_map(Result::ok)
            .map(|e| e.path())
            .collect();
        files.sort();
        assert_eq!(files.len(), 3, "{files:?}");
        for (path, next) in [
            (&first, Some(&second)),
            (&second, Some(&third)),
            (&third, None),
        ] {
            let r = loadrig_record::Recording::open(path).expect("readable");
            assert!(r.status.summary_present, "{path:?} was finished");
            assert!(!r.gains.is_empty(), "{path:?} has the gains at its start");
            if let Some(next) = next {
                let name = next.display().to_string();
                assert!(
                    r.events
                        .iter()
                        .any(|e| e.value.kind == "recording" && e.value.detail.contains(&name)),
                    "{path:?} names {name}"
                );
            }
        }

        let one = dir.path().join("one.mcap");
        let mut config = SessionConfig::new(ControlMode::PositionPd, gains);
        config.recording.path = Some(one.clone());
        config.recording.options.sync_to_disk = false;
        let session = Session::start(config).expect("start");
        session
            .request(CoreCommand::SetMode(ControlMode::PositionVsPid), wait)
            .expect("to VS-PID");
        assert_eq!(session.recording_path(), one);
        let refused = session.request(Command::NewRecording, wait);
        assert!(
            matches!(&refused, Err(CommandError::Invalid(m)) if m.contains("one file")),
            "{refused:?}"
        );
        session.shutdown().expect("a clean end");
        assert_eq!(std::fs::read_dir(dir.path()).expect("folder").count(), 4);
    }

    #[test]
    fn modes_parse_from_the_command_line_words() {
        assert_eq!(
            ControlMode::parse("torque-arc", Some("vspid")),
            Ok(ControlMode::TorqueArc {
                lower: ArcLower::VsPid
            })
        );
        assert_eq!(
            ControlMode::parse("torque-arc", None),
            Ok(ControlMode::TorqueArc {
                lower: ArcLower::Device
            })
        );
        assert_eq!(
            ControlMode::parse("position-pd", None),
            Ok(ControlMode::PositionPd)
        );
        assert!(ControlMode::parse("position-pd", Some("pd")).is_err());
        assert!(ControlMode::parse("speed", None).is_err());
    }

    /// A whole session against the in-process simulated rig (no pty):
    /// connect, settle the clutch, tare, arm, a torque step, e-stop, clear.
    #[test]
    fn a_torque_session_in_process() {
        let dir = tempfile::tempdir().expect("temp dir");
        let gains = GainSets::shipped().expect("gains");
        let mut config = SessionConfig::new(
            ControlMode::TorqueArc {
                lower: ArcLower::Device,
            },
            gains,
        );
        config.recording.log_dir = dir.path().to_path_buf();
        config.recording.options.sync_to_disk = false;
        // Tolerate a loaded test machine: this test is not about loss.
        config.connect.min_loss_timeout = Duration::from_secs(2);
        let mut session = Session::start(config).expect("start");
        let events = session.take_events().expect("events");
        let open: Opener = Box::new(|| {
            let t = loadrig_sim::in_process_transport(loadrig_sim::SimConfig::ht04(), 3)?;
            Ok(Box::new(t) as Box<dyn loadrig_link::Transport>)
        });
        let wait = Duration::from_secs(5);
        session
            .request(
                Command::Connect(Port::Opener {
                    name: "in-process rig".into(),
                    open,
                }),
                wait,
            )
            .expect("connect");
        // Refused before the clutch and tare.
        let e = session.request(CoreCommand::Arm, wait).unwrap_err();
        assert!(matches!(e, CommandError::NotReady { .. }), "{e}");
        session
            .request(
                CoreCommand::SetClutch {
                    engaged: true,
                    torque_nm: 15.0,
                },
                wait,
            )
            .expect("clutch");
        std::thread::sleep(Duration::from_millis(600));
        session.request(CoreCommand::Tare, wait).expect("tare");
        // A target beyond the rig's limit is refused with the limit.
        let e = session
            .request(CoreCommand::SetTargetTorqueNm(40.0), wait)
            .unwrap_err();
        assert!(e.to_string().contains("±18.000 N·m"), "{e}");
        session.request(CoreCommand::Arm, wait).expect("arm");
        session
            .request(CoreCommand::SetTargetTorqueNm(3.0), wait)
            .expect("target");
        std::thread::sleep(Duration::from_millis(800));
        let s = session.snapshot();
        assert_eq!(s.state, SessionState::Connected { armed: true });
        let latest = s.latest.expect("telemetry");
        assert!(
            (f64::from(latest.telemetry.torque_nm) - 3.0).abs() < 0.5,
            "{latest:?}"
        );
        session.estop();
        std::thread::sleep(Duration::from_millis(100));
        let s = session.snapshot();
        assert_eq!(s.state, SessionState::Faulted);
        assert!(s.estop_latched);
        assert_eq!(
            session.request(CoreCommand::Arm, wait).unwrap_err(),
            CommandError::EStopLatched
        );
        session
            .request(CoreCommand::ClearFault, wait)
            .expect("clear");
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(
            session.snapshot().state,
            SessionState::Connected { armed: false }
        );
        let report = session.shutdown().expect("shutdown");
        let summary = report.recording.expect("recorded").expect("finished");
        let kinds: Vec<EventKind> = events.try_iter().map(|e| e.kind).collect();
        for k in [
            EventKind::Connect,
            EventKind::Clutch,
            EventKind::Tare,
            EventKind::Arm,
            EventKind::EStop,
            EventKind::FaultCleared,
        ] {
            assert!(kinds.contains(&k), "{k:?} in {kinds:?}");
        }
        let r = loadrig_record::Recording::open(&summary.path).expect("open");
        assert!(r.is_complete(), "{:?}", r.status);
        assert!(r.telemetry.len() > 1000);
        assert!(!r.arc.is_empty() && !r.observer.is_empty() && !r.lower_loop.is_empty());
        assert!(
            r.setpoints
                .iter()
                .all(|s| s.value.target_torque_nm.is_some())
        );
        assert!(!r.commands.is_empty() && !r.gains.is_empty() && !r.link.is_empty());
        assert!(r.metadata["device"]["handshake"].contains("protocol_version"));
    }
}

/// The README's examples, compiled as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
