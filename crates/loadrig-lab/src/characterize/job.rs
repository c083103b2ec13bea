//! The sequence on a thread of its own: progress and the result come back
//! over a channel, an abort is one flag. In lockstep the run is recorded
//! from its frames when it ends (finished, aborted or failed); live it is
//! the session's own recording (one file with the phase markers).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use loadrig_session::Port;
use loadrig_sim::SimConfig;

use super::io::LockstepIo;
use super::live::run_on_session;
use super::report::KnownRig;
use super::{Characterization, Options, Progress, characterize, record};

/// Where a job runs.
#[derive(Debug, Clone)]
pub enum JobRig {
    /// The simulated rig in virtual time.
    Lockstep {
        /// The rig.
        sim: Box<SimConfig>,
        /// The simulator's noise seed.
        seed: u64,
    },
    /// The simulated rig on a pseudo-terminal in real time.
    SimulatedPty {
        /// The rig.
        sim: Box<SimConfig>,
        /// The simulator's noise seed.
        seed: u64,
    },
    /// A serial port.
    Serial {
        /// The port's path (`/dev/ttyACM0`, `COM3`).
        path: String,
        /// Its baud rate.
        baud: u32,
    },
}

impl JobRig {
    /// The rig in words, for the window and the report.
    pub fn describe(&self) -> String {
        match self {
            JobRig::Lockstep { seed, .. } => {
                format!("the simulated rig in virtual time (seed {seed})")
            }
            JobRig::SimulatedPty { seed, .. } => {
                format!("the simulated rig in real time (seed {seed})")
            }
            JobRig::Serial { path, .. } => format!("the rig on {path}"),
        }
    }

    /// The rig file's values, where the rig is simulated.
    pub fn known(&self) -> Option<KnownRig> {
        match self {
            JobRig::Lockstep { sim, .. } | JobRig::SimulatedPty { sim, .. } => {
                Some(KnownRig::from_rig(&sim.rig))
            }
            JobRig::Serial { .. } => None,
        }
    }
}

/// What a job reports.
#[derive(Debug)]
pub enum JobUpdate {
    /// The sequence started a phase (or finished: phase "done").
    Progress(Progress),
    /// The run ended: its results and where it was recorded (or why not).
    Done {
        /// What it found (also when it stopped early).
        result: Box<Characterization>,
        /// The recording's path, or why it could not be written.
        recording: Result<PathBuf, String>,
    },
}

/// A running characterization.
pub struct Job {
    abort: Arc<AtomicBool>,
    rx: Receiver<JobUpdate>,
    thread: Option<JoinHandle<()>>,
    spawn_failed: bool,
    /// The rig the job runs on, in words ([`JobRig::describe`]).
    pub source: String,
    /// What the simulated rig's file says the values are (None on a bench).
    pub known: Option<KnownRig>,
}

impl Job {
    /// Start the sequence on `rig`; the recording goes to `log_dir` with
    /// `rig_toml` (the rig file's text) in its metadata.
    pub fn start(rig: JobRig, options: Options, log_dir: PathBuf, rig_toml: String) -> Job {
        let abort = Arc::new(AtomicBool::new(false));
        let (tx, rx) = channel();
        let source = rig.describe();
        let known = rig.known();
        let flag = abort.clone();
        let thread = std::thread::Builder::new()
            .name("characterize".into())
            .spawn(move || run(rig, &options, &flag, &tx, &log_dir, &rig_toml))
            .ok();
        Job {
            abort,
            rx,
            spawn_failed: thread.is_none(),
            thread,
            source,
            known,
        }
    }

    /// Run the sequence as the frame client `client` of a connected live
    /// session (the window's: see [`live::characterize_on`]), the device's
    /// `capabilities` from its handshake. Nothing is recorded here: the
    /// session records the run in its present file (the update's
    /// recording is an error saying so, for the caller to replace).
    ///
    /// [`live::characterize_on`]: super::live::characterize_on
    pub fn on_session(
        client: loadrig_session::client::FrameClient,
        capabilities: loadrig_proto::Capabilities,
        options: Options,
        source: String,
        known: Option<KnownRig>,
    ) -> Job {
        let abort = Arc::new(AtomicBool::new(false));
        let (tx, rx) = channel();
        let flag = abort.clone();
        let thread = std::thread::Builder::new()
            .name("characterize".into())
            .spawn(move || {
                // The client is gone before the result: the session takes
                // no more of its turns once the window hears of the end.
                let c = super::live::characterize_with(
                    client,
                    capabilities,
                    &options,
                    &flag,
                    &mut |p: Progress| {
                        let _ = tx.send(JobUpdate::Progress(p));
                    },
                );
                let _ = tx.send(JobUpdate::Done {
                    result: Box::new(c),
                    recording: Err("recorded by the live session".into()),
                });
            })
            .ok();
        Job {
            abort,
            rx,
            spawn_failed: thread.is_none(),
            thread,
            source,
            known,
        }
    }

    /// Ask the sequence to stop (drive off, clutch released, results kept).
    pub fn abort(&self) {
        self.abort.store(true, Ordering::SeqCst);
    }

    /// What arrived since the last call (never blocks).
    pub fn poll(&mut self) -> Vec<JobUpdate> {
        let updates: Vec<JobUpdate> = self.rx.try_iter().collect();
        if updates.iter().any(|u| matches!(u, JobUpdate::Done { .. }))
            && let Some(t) = self.thread.take()
        {
            let _ = t.join();
        }
        updates
    }

    /// Whether the thread could not even start (then no update comes).
    pub fn failed_to_start(&self) -> bool {
        self.spawn_failed
    }
}

impl Drop for Job {
    fn drop(&mut self) {
        self.abort();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn run(
    rig: JobRig,
    options: &Options,
    abort: &Arc<AtomicBool>,
    tx: &Sender<JobUpdate>,
    log_dir: &std::path::Path,
    rig_toml: &str,
) {
    let (c, recorded) = rig.run(
        options,
        abort,
        &mut |p: Progress| {
            let _ = tx.send(JobUpdate::Progress(p));
        },
        log_dir,
        rig_toml,
    );
    let recording = recorded.unwrap_or_else(|| {
        serde_json::to_string_pretty(&c)
            .map_err(|e| e.to_string())
            .and_then(|json| record(&c, log_dir, rig_toml, &json))
    });
    let _ = tx.send(JobUpdate::Done {
        result: Box::new(c),
        recording,
    });
}

impl JobRig {
    /// Run the sequence here on this thread; `abort` stops it safely. A rig
    /// that cannot be opened is a result stopped before its first phase.
    /// Live (the simulated rig on a pty, a serial port) it runs on a session
    /// of its own, which records it to `log_dir` with `rig_toml`: then the
    /// second value is that recording (or why there is none); in lockstep
    /// it is None, and the caller records the run ([`record()`]).
    pub fn run(
        self,
        options: &Options,
        abort: &Arc<AtomicBool>,
        progress: &mut dyn FnMut(Progress),
        log_dir: &std::path::Path,
        rig_toml: &str,
    ) -> (Characterization, Option<Result<PathBuf, String>>) {
        let live = |port: Port, progress: &mut dyn FnMut(Progress)| {
            let (c, recording) = run_on_session(port, options, abort, progress, log_dir, rig_toml);
            (c, Some(recording))
        };
        match self {
            JobRig::Lockstep { sim, seed } => match LockstepIo::new(&sim, seed) {
                Ok(io) => {
                    let flag = abort.clone();
                    let mut io = io.with_abort(move || flag.load(Ordering::SeqCst));
                    (characterize(&mut io, options, progress), None)
                }
                Err(e) => (
                    Characterization {
                        stopped: Some(format!("the simulated rig cannot be built: {e}")),
                        ..Characterization::default()
                    },
                    None,
                ),
            },
            JobRig::SimulatedPty { sim, seed } => {
                live(crate::builtin::simulated_port(*sim, seed), progress)
            }
            JobRig::Serial { path, baud } => live(Port::Serial { path, baud }, progress),
        }
    }
}

/// Record `c` to a new `<time>-characterize.mcap` in `log_dir` (created if
/// missing), with `rig_toml` and the results `json` in its metadata.
pub fn record(
    c: &Characterization,
    log_dir: &std::path::Path,
    rig_toml: &str,
    json: &str,
) -> Result<PathBuf, String> {
    if c.frames.is_empty() {
        return Err("nothing to record: no frame was received".into());
    }
    std::fs::create_dir_all(log_dir)
        .map_err(|e| format!("cannot create the log folder {}: {e}", log_dir.display()))?;
    let path = loadrig_record::default_path(log_dir, "characterize");
    record::record_run(c, &path, rig_toml, json)
        .map(|s| s.path)
        .map_err(|e| format!("the run could not be recorded to {}: {e}", path.display()))
}
