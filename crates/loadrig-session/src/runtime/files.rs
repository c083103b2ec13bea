//! The session's recording files on the control thread: the present
//! one, the next being opened off the thread, the earlier ones being
//! finished off it.

use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::time::{Duration, Instant};

use loadrig_control::ChainConfig;
use loadrig_record::RecorderHandle;

use super::super::command::CommandError;
use super::super::config::ControlMode;
use super::super::core::{Input, Reply};
use super::super::state::EventKind;
use super::Runtime;
use crate::gains::ServoGainsToml;

/// A recording being finished on a thread of its own: its size in bytes,
/// or why it failed.
type FinishingRecording = std::thread::JoinHandle<Result<u64, String>>;

/// How long the end of a session waits for a file being opened or finished
/// off the control thread before it gives up on it (and says so).
const FINISH_WAIT: Duration = Duration::from_secs(10);

/// A new recording's file being opened off the control thread.
pub(super) struct OpeningRecording {
    reason: String,
    rx: Receiver<Result<RecorderHandle, String>>,
    /// The operator's NewRecording, answered once the file is in use.
    reply: Option<Reply>,
}

/// The files of the session: the present one, the next being opened, the
/// earlier ones being finished.
pub(super) struct Files {
    pub recorder: Option<RecorderHandle>,
    pub path: Arc<Path>,
    pub plan: super::super::RecordingPlan,
    /// Session time at which the present recording began, s.
    pub started_s: f64,
    pub size_bytes: u64,
    pub finishing: Vec<(Arc<Path>, FinishingRecording)>,
    pub opening: Option<OpeningRecording>,
}

impl Files {
    /// Open a new file named by the mode on a thread of its own (creating
    /// it syncs the folder: no disk work on the control thread); the
    /// present file goes on until it is open, and arming waits for it.
    pub(super) fn open_next(
        &mut self,
        reason: &str,
        mode: ControlMode,
        chain: &ChainConfig,
        servo: &ServoGainsToml,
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
        let (chain, servo) = (*chain, *servo);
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
}

impl Runtime {
    /// Take the new file once its thread has opened it (or report why it
    /// could not be); `wait` blocks up to [`FINISH_WAIT`] for it (at the
    /// end of the session).
    pub(super) fn poll_opening_recording(&mut self, wait: bool) {
        let Some(opening) = &self.files.opening else {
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
        let Some(opening) = self.files.opening.take() else {
            return;
        };
        let answer = match result {
            Ok(next) => {
                self.swap_recording(next, &opening.reason);
                Ok(())
            }
            Err(e) => {
                let e = CommandError::Invalid(format!("cannot start a new recording: {e}"));
                let message = format!("{e}; the recording goes on in the same file");
                self.with_core(None, |core, now, io| core.error(now, message, io));
                Err(e)
            }
        };
        if let Some(r) = opening.reply {
            self.answers.push((r, answer));
        }
    }

    /// Go on in `next`; the present file is finished off this thread.
    fn swap_recording(&mut self, next: RecorderHandle, reason: &str) {
        let next_path: Arc<Path> = next.path().into();
        let detail = format!(
            "this recording ends; it goes on in {} ({reason})",
            next_path.display()
        );
        self.with_core(None, |core, now, io| {
            core.event(now, EventKind::Recording, detail, io)
        });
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
                Ok(handle) => self.files.finishing.push((name, handle)),
                Err(e) => {
                    let message = format!(
                        "cannot finish the recording {} off the control thread ({e}); it is finished when the session ends",
                        previous_path.display()
                    );
                    self.with_core(None, |core, now, io| core.error(now, message, io));
                }
            }
        }
        let detail = format!(
            "recording ({reason}); the session's earlier part is in {}",
            previous_path.display()
        );
        self.with_core(None, |core, now, io| {
            core.event(now, EventKind::Recording, detail, io);
            core.record_file_start(now, io);
        });
        // Published before the command is answered: whoever asked sees the
        // new file's name at once.
        self.publish();
    }

    /// Make `next` the present file (its size, error and start reset); the
    /// previous file's path and handle (None before the first file).
    fn begin_file(&mut self, next: RecorderHandle) -> (Arc<Path>, Option<RecorderHandle>) {
        let previous_path = std::mem::replace(&mut self.files.path, next.path().into());
        let old = self.files.recorder.replace(next);
        self.files.size_bytes = 0;
        self.files.started_s = self.now_s();
        self.core.recording_started();
        (previous_path, old)
    }

    /// Begin the session's first file (a session that records from its
    /// first connect). A failure is the recording's error: it is shown, and
    /// arming is refused until a recording works.
    pub(super) fn first_recording(&mut self) {
        let opened = self.files.plan.open(
            self.core.mode(),
            self.core.chain_config(),
            &self.core.servo_gains(),
        );
        match opened {
            Ok(r) => {
                self.begin_file(r);
                let detail = format!("recording to {}", self.files.path.display());
                self.with_core(None, |core, now, io| {
                    core.record_file_start(now, io);
                    core.event(now, EventKind::Recording, detail, io);
                });
            }
            Err(e) => {
                let message = format!(
                    "cannot start the recording: {e}; fix the folder (or pick another with --log-dir) and connect again"
                );
                self.feed(Input::RecordingFailed(message));
            }
        }
        self.publish();
    }

    /// Join the recordings finished off this thread; report a failure.
    /// `wait` (the end of the session) waits up to [`FINISH_WAIT`] for the
    /// rest, then leaves them to finish on their own and says so.
    pub(super) fn reap_finished_recordings(&mut self, wait: bool) {
        if wait {
            let until = Instant::now() + FINISH_WAIT;
            while Instant::now() < until
                && self.files.finishing.iter().any(|(_, h)| !h.is_finished())
            {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let (done, busy): (Vec<_>, Vec<_>) = std::mem::take(&mut self.files.finishing)
            .into_iter()
            .partition(|(_, h)| h.is_finished());
        let mut errors = Vec::new();
        for (path, _) in &busy {
            if wait {
                errors.push(format!(
                    "the recording {} was still being finished after {} s; it goes on finishing on its own, but may be cut short if the program exits now",
                    path.display(),
                    FINISH_WAIT.as_secs()
                ));
            }
        }
        self.files.finishing = if wait { Vec::new() } else { busy };
        for (path, handle) in done {
            match handle.join() {
                Ok(Ok(bytes)) => {
                    tracing::info!("recording {} finished ({bytes} bytes)", path.display())
                }
                Ok(Err(e)) => errors.push(format!(
                    "finishing the recording {} failed: {e}",
                    path.display()
                )),
                Err(_) => errors.push(format!(
                    "the thread finishing the recording {} panicked; the file keeps what was flushed",
                    path.display()
                )),
            }
        }
        for message in errors {
            self.with_core(None, |core, now, io| core.error(now, message, io));
        }
    }
}
