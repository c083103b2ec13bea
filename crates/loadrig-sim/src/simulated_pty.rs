//! The built-in simulated rig served in real time on a pseudo-terminal by
//! its own thread, with feeds of its ground truth and its CAN traffic.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::can::BusFrame;
use crate::config::SimConfig;
use crate::lockstep::SimRig;
use crate::physics::Truth;
use crate::pty::{Pty, ServeStats, serve_with};

/// The simulated rig's true state at the instant of one telemetry frame
/// (see [`SimulatedPty::take_truth_feed`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// `Telemetry::time_us` of the frame whose sensors were read at this state.
    pub device_time_us: u64,
    /// The true state then.
    pub truth: Truth,
}

/// Truth samples the feed holds when nobody reads it (about 8 s at 1 kHz);
/// later ones are dropped and counted.
pub const TRUTH_FEED_CAPACITY: usize = 8192;

/// CAN frames the feed holds when nobody reads it (about 8 s at 2 kHz,
/// two frames per tick); later ones are dropped and counted.
pub const CAN_FEED_CAPACITY: usize = 32768;

/// The serve thread's end of the truth and CAN feeds.
struct TruthTap {
    enabled: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    tx: SyncSender<TruthSample>,
    last_sent: u64,
    can_enabled: Arc<AtomicBool>,
    can_dropped: Arc<AtomicU64>,
    can_tx: SyncSender<BusFrame>,
}

impl TruthTap {
    fn after_tick(&mut self, rig: &mut SimRig) {
        // Drained whether or not anyone listens (the log would grow).
        let listening = self.can_enabled.load(Ordering::Relaxed);
        for f in rig.drain_can_log() {
            if listening {
                match self.can_tx.try_send(f) {
                    Ok(()) => {}
                    Err(TrySendError::Full(_)) => {
                        self.can_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(TrySendError::Disconnected(_)) => {
                        self.can_enabled.store(false, Ordering::Relaxed);
                        break;
                    }
                }
            }
        }
        let sent = rig.telemetry_sent();
        if sent == self.last_sent {
            return;
        }
        self.last_sent = sent;
        if !self.enabled.load(Ordering::Relaxed) {
            return;
        }
        let (Some(device_time_us), Some(truth)) =
            (rig.telemetry_time_us(), rig.truth_at_telemetry())
        else {
            return;
        };
        match self.tx.try_send(TruthSample {
            device_time_us,
            truth,
        }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
            // The reader is gone: stop feeding.
            Err(TrySendError::Disconnected(_)) => self.enabled.store(false, Ordering::Relaxed),
        }
    }
}

/// The simulated rig served in real time on a pseudo-terminal by its own
/// thread. Dropping it stops the thread and closes the pty (clients then
/// see a hang-up, as when a USB adapter is unplugged).
pub struct SimulatedPty {
    path: PathBuf,
    stop_serving: Arc<AtomicBool>,
    close: Arc<AtomicBool>,
    thread: Option<JoinHandle<io::Result<ServeStats>>>,
    truth_rx: Option<Receiver<TruthSample>>,
    truth_enabled: Arc<AtomicBool>,
    truth_dropped: Arc<AtomicU64>,
    can_rx: Option<Receiver<BusFrame>>,
    can_enabled: Arc<AtomicBool>,
    can_dropped: Arc<AtomicU64>,
}

/// Start the simulated rig with `config` and noise `seed` on a new pty.
/// Open [`SimulatedPty::path`] with
/// [`SerialTransport::open`](loadrig_link::SerialTransport::open) (any baud rate).
pub fn start_simulated_pty(config: SimConfig, seed: u64) -> io::Result<SimulatedPty> {
    let mut rig = SimRig::new(&config, seed).map_err(|e| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("the simulated rig's configuration is inconsistent: {e}"),
        )
    })?;
    let mut pty = Pty::open().map_err(|e| {
        io::Error::new(
            e.kind(),
            format!(
                "cannot create a pseudo-terminal for the simulated rig ({e}); is /dev/ptmx available and /dev/pts mounted?"
            ),
        )
    })?;
    let path = pty.path().to_path_buf();
    let stop_serving = Arc::new(AtomicBool::new(false));
    let close = Arc::new(AtomicBool::new(false));
    let (stop2, close2) = (stop_serving.clone(), close.clone());
    let truth_enabled = Arc::new(AtomicBool::new(false));
    let truth_dropped = Arc::new(AtomicU64::new(0));
    let (truth_tx, truth_rx) = sync_channel(TRUTH_FEED_CAPACITY);
    let can_enabled = Arc::new(AtomicBool::new(false));
    let can_dropped = Arc::new(AtomicU64::new(0));
    let (can_tx, can_rx) = sync_channel(CAN_FEED_CAPACITY);
    rig.log_can(true);
    let mut tap = TruthTap {
        enabled: truth_enabled.clone(),
        dropped: truth_dropped.clone(),
        tx: truth_tx,
        last_sent: 0,
        can_enabled: can_enabled.clone(),
        can_dropped: can_dropped.clone(),
        can_tx,
    };
    let thread = std::thread::Builder::new()
        .name("loadrig-sim-pty".into())
        .spawn(move || {
            // The simulated STM32 keeps its own time, as the real one does.
            let priority = loadrig_link::priority::raise_this_thread();
            tracing::info!("simulated rig thread: {priority}");
            let result = serve_with(&mut pty, &mut rig, &stop2, |rig| tap.after_tick(rig));
            if let Err(e) = &result {
                tracing::warn!("the simulated rig on {} stopped: {e}", pty.path().display());
            }
            // Silent but open until closed: a hung device, not an unplugged one.
            while !close2.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(1));
            }
            drop(pty);
            result
        })?;
    Ok(SimulatedPty {
        path,
        stop_serving,
        close,
        thread: Some(thread),
        truth_rx: Some(truth_rx),
        truth_enabled,
        truth_dropped,
        can_rx: Some(can_rx),
        can_enabled,
        can_dropped,
    })
}

impl SimulatedPty {
    /// Path of the pty's slave side, for example `/dev/pts/3`.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The path as a string, for [`SerialTransport::open`](loadrig_link::SerialTransport::open).
    pub fn path_str(&self) -> String {
        self.path.to_string_lossy().into_owned()
    }

    /// The simulator's ground truth, one [`TruthSample`] per telemetry
    /// frame, from now on (the first call only; None after). The feed is
    /// bounded ([`TRUTH_FEED_CAPACITY`]): when the reader falls behind,
    /// samples are dropped and counted ([`SimulatedPty::truth_dropped`]),
    /// never delaying the simulation.
    pub fn take_truth_feed(&mut self) -> Option<Receiver<TruthSample>> {
        let rx = self.truth_rx.take()?;
        self.truth_enabled.store(true, Ordering::SeqCst);
        Some(rx)
    }

    /// Every frame on the simulated rig's motor bus, from now on (the first
    /// call only; None after). Bounded like the truth feed
    /// ([`CAN_FEED_CAPACITY`], [`SimulatedPty::can_dropped`]).
    pub fn take_can_feed(&mut self) -> Option<Receiver<BusFrame>> {
        let rx = self.can_rx.take()?;
        self.can_enabled.store(true, Ordering::SeqCst);
        Some(rx)
    }

    /// CAN frames dropped because the feed was full.
    pub fn can_dropped(&self) -> u64 {
        self.can_dropped.load(Ordering::Relaxed)
    }

    /// Truth samples dropped because the feed was full.
    pub fn truth_dropped(&self) -> u64 {
        self.truth_dropped.load(Ordering::Relaxed)
    }

    /// Stop the simulated device but keep the pty open: clients see
    /// silence (as with a hung firmware), not a hang-up. Nothing reads the
    /// pty any more, so a client's writes start to fail once its buffer is
    /// full (after some seconds of heartbeats).
    pub fn stop_serving(&self) {
        self.stop_serving.store(true, Ordering::SeqCst);
    }

    /// True while the device is being simulated.
    pub fn is_serving(&self) -> bool {
        !self.stop_serving.load(Ordering::SeqCst)
            && self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stop, close the pty and return the server's counters.
    pub fn close(mut self) -> io::Result<ServeStats> {
        self.shutdown()
            .unwrap_or_else(|| Err(io::Error::other("the simulated rig was already stopped")))
    }

    fn shutdown(&mut self) -> Option<io::Result<ServeStats>> {
        self.stop_serving.store(true, Ordering::SeqCst);
        self.close.store(true, Ordering::SeqCst);
        let thread = self.thread.take()?;
        Some(thread.join().unwrap_or_else(|_| {
            Err(io::Error::other(
                "the simulated rig's thread panicked; see the log above",
            ))
        }))
    }
}

impl Drop for SimulatedPty {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}
