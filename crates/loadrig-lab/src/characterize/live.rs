//! The sequence as a frame client of a live session ([`SessionIo`]): the
//! session's control thread hands it every frame and takes its commands
//! and set points; and [`run_on_session`], a whole characterization on a
//! session of its own (the CLI's `--sim` and `--port`), recorded by that
//! session to one file with the phase markers and the results attached.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, sync_channel};
use std::time::Duration;

use loadrig_proto::{Capabilities, Telemetry};
use loadrig_record::FileAttachment;
use loadrig_session::client::{ClientFrame, ClientTurn, FrameClient};
use loadrig_session::core::Reply;
use loadrig_session::ident::IdentStep;
use loadrig_session::{
    Command, CommandError, ControlMode, CoreCommand, Port, Session, SessionConfig,
};

use super::io::{IoError, RigIo};
use super::{Characterization, Options, Progress, characterize};

/// How long the sequence waits for the next frame before it calls the link
/// gone.
const FRAME_WAIT: Duration = Duration::from_millis(500);

/// A live session's frame client: the sequence's commands and set points
/// go to the session's control thread with its answer to each frame.
pub struct SessionIo {
    client: FrameClient,
    capabilities: Capabilities,
    abort: Arc<AtomicBool>,
    latest: Option<ClientFrame>,
    /// Commands for the next turn.
    commands: Vec<(CoreCommand, Reply)>,
    /// Commands awaiting their answer.
    pending: Vec<(&'static str, Receiver<Result<(), CommandError>>)>,
}

impl SessionIo {
    /// The sequence on `client` (from [`Session::attach_client`]), the
    /// device's `capabilities` from the session's handshake; `abort` stops
    /// it safely.
    pub fn new(client: FrameClient, capabilities: Capabilities, abort: Arc<AtomicBool>) -> Self {
        Self {
            client,
            capabilities,
            abort,
            latest: None,
            commands: Vec::new(),
            pending: Vec::new(),
        }
    }

    fn next(&mut self) -> Result<Telemetry, IoError> {
        match self.client.next_frame(FRAME_WAIT) {
            Ok(frame) => {
                let t = frame.telemetry;
                self.latest = Some(frame);
                Ok(t)
            }
            Err(RecvTimeoutError::Timeout) => Err(IoError::Rig(format!(
                "no telemetry from the session for {} ms: is the link up?",
                FRAME_WAIT.as_millis()
            ))),
            Err(RecvTimeoutError::Disconnected) => Err(IoError::Rig("the session ended".into())),
        }
    }

    /// A refusal that came with the device's answer.
    fn answers(&mut self) -> Result<(), IoError> {
        super::io::first_refusal(&mut self.pending)
    }
}

impl RigIo for SessionIo {
    fn connect(&mut self) -> Result<Capabilities, IoError> {
        self.next()?;
        Ok(self.capabilities)
    }

    fn command(&mut self, command: CoreCommand) -> Result<(), IoError> {
        let (tx, rx) = sync_channel(1);
        self.pending.push((command.name(), rx));
        self.commands.push((command, tx));
        Ok(())
    }

    fn frame(&mut self, step: Option<IdentStep>) -> Result<Telemetry, IoError> {
        let answers_seq = self.latest.as_ref().map_or(0, |f| f.telemetry.seq);
        self.client
            .answer(ClientTurn {
                answers_seq,
                commands: std::mem::take(&mut self.commands),
                step,
            })
            .map_err(|_| IoError::Rig("the session ended".into()))?;
        let t = self.next()?;
        self.answers()?;
        Ok(t)
    }

    fn identifying(&self) -> bool {
        self.latest.as_ref().is_some_and(|f| f.identifying)
    }

    fn last_error(&self) -> Option<String> {
        self.latest
            .as_ref()
            .and_then(|f| f.last_error.as_ref().map(|e| e.to_string()))
    }

    fn aborted(&mut self) -> bool {
        self.abort.load(Ordering::SeqCst)
    }
}

/// Run the sequence on a session that is connected: attach as its frame
/// client, characterize, detach. A session that refuses is a result
/// stopped before its first phase.
pub fn characterize_on(
    session: &Session,
    options: &Options,
    abort: &Arc<AtomicBool>,
    progress: &mut dyn FnMut(Progress),
) -> Characterization {
    let failed = |why: String| Characterization {
        stopped: Some(why),
        ..Characterization::default()
    };
    let Some(handshake) = session.snapshot().handshake else {
        return failed("the session is not connected to a device: connect first".into());
    };
    let client = match session.attach_client() {
        Ok(c) => c,
        Err(e) => return failed(format!("the session refused the characterization: {e}")),
    };
    let c = characterize_with(client, handshake.capabilities, options, abort, progress);
    let late = session.snapshot().counters.client_turns_late;
    if late > 0 {
        tracing::warn!(
            "{late} frames got no set point from the characterization in time (its turn came later than 3 ms); the device holds the drive on its own once its set point is 5 ms old"
        );
    }
    c
}

/// Run the sequence on `client` (see [`SessionIo::new`]) on a thread of
/// its own at the control thread's scheduling priority (the client's turn
/// is part of every control step: on a loaded machine a thread of normal
/// priority waits behind the others for milliseconds), reporting progress
/// on the caller's thread. The client is dropped when it ends: the session
/// takes no more turns.
pub fn characterize_with(
    client: FrameClient,
    capabilities: Capabilities,
    options: &Options,
    abort: &Arc<AtomicBool>,
    progress: &mut dyn FnMut(Progress),
) -> Characterization {
    let (tx, rx) = std::sync::mpsc::channel();
    let abort = abort.clone();
    std::thread::scope(|scope| {
        let worker = std::thread::Builder::new()
            .name("characterize-client".into())
            .spawn_scoped(scope, move || {
                let priority = loadrig_link::priority::raise_this_thread();
                tracing::info!("characterization's frame client: {priority}");
                let mut io = SessionIo::new(client, capabilities, abort);
                characterize(&mut io, options, &mut |p| {
                    let _ = tx.send(p);
                })
            });
        let worker = match worker {
            Ok(w) => w,
            Err(e) => {
                return Characterization {
                    stopped: Some(format!("the characterization thread cannot start: {e}")),
                    ..Characterization::default()
                };
            }
        };
        for p in rx {
            progress(p);
        }
        worker.join().unwrap_or_else(|_| Characterization {
            stopped: Some("the characterization thread failed (a bug)".into()),
            ..Characterization::default()
        })
    })
}

/// A whole characterization on a session of its own on `port`, recorded
/// by it to `<log_dir>/<time>-characterize.mcap` (one file: telemetry, set
/// points, the phase markers as `note` events, `rig_toml` in the metadata,
/// the results attached as `characterization.json`). The results and the
/// recording's path (or why there is none).
pub fn run_on_session(
    port: Port,
    options: &Options,
    abort: &Arc<AtomicBool>,
    progress: &mut dyn FnMut(Progress),
    log_dir: &Path,
    rig_toml: &str,
) -> (Characterization, Result<PathBuf, String>) {
    let failed = |why: String| {
        (
            Characterization {
                stopped: Some(why.clone()),
                ..Characterization::default()
            },
            Err(why),
        )
    };
    if let Err(e) = std::fs::create_dir_all(log_dir) {
        return failed(format!(
            "cannot create the log folder {}: {e}",
            log_dir.display()
        ));
    }
    let gains = options.gains;
    let mut config = SessionConfig::new(ControlMode::PositionPd, gains);
    config.rig_config_toml = rig_toml.to_string();
    config.recording.path = Some(loadrig_record::default_path(log_dir, "characterize"));
    config.auto_reconnect = false;
    let session = match Session::start(config) {
        Ok(s) => s,
        Err(e) => return failed(format!("the session cannot start: {e}")),
    };
    if let Err(e) = session.request(Command::Connect(port), Duration::from_secs(5)) {
        let _ = session.shutdown();
        return failed(format!("cannot connect: {e}"));
    }
    let c = characterize_on(&session, options, abort, progress);
    let json = serde_json::to_string_pretty(&c).unwrap_or_default();
    let attached = session.request(
        Command::Attach(FileAttachment {
            name: "characterization.json".into(),
            media_type: "application/json".into(),
            t_s: session.snapshot().t_s,
            data: json.into_bytes(),
        }),
        Duration::from_secs(2),
    );
    let recording = match session.shutdown() {
        Ok(report) => match report.recording {
            Some(Ok(summary)) => match attached {
                Ok(()) => Ok(summary.path),
                Err(e) => Err(format!(
                    "recorded to {}, but the results could not be attached: {e}",
                    summary.path.display()
                )),
            },
            Some(Err(e)) => Err(format!("the recording could not be finished: {e}")),
            None => Err("nothing was recorded".into()),
        },
        Err(e) => Err(format!("the session ended badly: {e}")),
    };
    (c, recording)
}
