//! What the characterization sequence talks to: the session core, never
//! the device directly. Its commands are the core's ([`CoreCommand`]: the
//! identification's arming, the clutch, the tare, notes), its set points
//! go through [`Input::IdentSetPoint`] (checked there against the arming's
//! maxima), and every telemetry frame comes back through the core's
//! lossless frame sink. [`LockstepIo`] is the core on the simulated rig in
//! virtual time; [`SessionIo`] a live session's control thread.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, TryRecvError, sync_channel};
use std::time::{Duration, Instant};

use loadrig_control::Chain;
use loadrig_link::{LinkError, LinkStats};
use loadrig_proto::{Capabilities, HostMsg, PROTOCOL_VERSION, Telemetry};
use loadrig_session::core::{
    Connected, CoreConfig, Input, LinkSink, PublishSink, RecordSink, SessionCore,
};
use loadrig_session::ident::IdentStep;
use loadrig_session::{
    CommandError, ControlMode, CoreCommand, LiveSample, SessionConfig, SessionEvent,
};
use loadrig_sim::{SimConfig, Truth};

use crate::experiments::harness::LockstepHost;

pub use super::live::SessionIo;
use loadrig_session::gains::GainSets;

/// Why the sequence stopped early.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The operator asked to stop.
    #[error("aborted by the operator")]
    Aborted,
    /// The rig did not answer, or not as a device of this protocol should (the message says what it did).
    #[error("the rig: {0}")]
    Rig(String),
    /// The session refused one of the sequence's commands.
    #[error("the session refused {command}: {source}")]
    Refused {
        /// The command's name.
        command: &'static str,
        /// Why.
        source: CommandError,
    },
}

/// The session core as the sequence sees it: one call per telemetry frame.
pub trait RigIo {
    /// Connected to the device through the core; its capabilities (limits,
    /// clutch, rates).
    fn connect(&mut self) -> Result<Capabilities, IoError>;
    /// Hand one of the core's commands to it before the next frame's set
    /// point. A refusal given at once is an error here; one that comes with
    /// the device's answer is an error of a later [`RigIo::frame`].
    fn command(&mut self, command: CoreCommand) -> Result<(), IoError>;
    /// Hand the set point for the latest frame to the core (None: none),
    /// then the next telemetry frame.
    fn frame(&mut self, step: Option<IdentStep>) -> Result<Telemetry, IoError>;
    /// The core has an identification run armed (the device confirmed it).
    fn identifying(&self) -> bool;
    /// The last error the session reported (why it disarmed), if any.
    fn last_error(&self) -> Option<String>;
    /// Whether the operator asked to stop (checked before every frame of
    /// the sequence; the shut-down after it still reads frames).
    fn aborted(&mut self) -> bool;
    /// What the simulator knows at the last frame (None on a real bench).
    fn truth(&self) -> Option<Truth> {
        None
    }
}

/// The session core with the simulated rig in virtual time, on the
/// device's clock: the lockstep harness's link (`LockstepHost`), nothing
/// recorded by the core (the run is recorded from its frames).
pub struct LockstepIo {
    host: LockstepHost,
    core: SessionCore,
    epoch: Instant,
    now: Instant,
    /// Frames from the core's frame sink not yet taken.
    frames: Vec<Telemetry>,
    /// Commands awaiting the device's answer.
    pending: Vec<(&'static str, Receiver<Result<(), CommandError>>)>,
    /// Frames since the host last sent anything (a heartbeat goes out after
    /// 10, as the live link's does when it is idle).
    idle_frames: u32,
    seq_seen: u32,
    /// The sequence number of the last frame sent.
    last_seq: u32,
    /// Checked before every frame: an abort requested from elsewhere.
    abort: Option<Box<dyn FnMut() -> bool + Send>>,
}

/// The core's world in a lockstep characterization.
struct CoreIo<'a> {
    host: &'a mut LockstepHost,
    frames: &'a mut Vec<Telemetry>,
    last_seq: &'a mut u32,
}

impl LinkSink for CoreIo<'_> {
    fn send(&mut self, msg: HostMsg) -> Result<u32, LinkError> {
        *self.last_seq = self.host.send(msg);
        Ok(*self.last_seq)
    }

    fn link_stats(&mut self) -> Option<LinkStats> {
        None
    }
}

/// Recorded from the sequence's frames instead (`characterize::record`).
impl RecordSink for CoreIo<'_> {}

impl PublishSink for CoreIo<'_> {
    fn event(&mut self, event: SessionEvent) -> bool {
        tracing::debug!("characterize: {}: {}", event.kind.as_str(), event.detail);
        true
    }

    fn live(&mut self, _sample: LiveSample) -> bool {
        true
    }

    fn frame(&mut self, telemetry: &Telemetry) {
        self.frames.push(*telemetry);
    }
}

impl LockstepIo {
    /// The simulated rig of `sim` with noise `seed`, in virtual time.
    pub fn new(sim: &SimConfig, seed: u64) -> Result<Self, IoError> {
        let gains = GainSets::shipped()
            .map_err(|e| IoError::Rig(format!("the shipped gains do not load: {e}")))?;
        let session = SessionConfig::new(ControlMode::PositionPd, gains);
        let chain_config = session.mode.chain_config(&session.gains);
        let chain = Chain::new(&chain_config)
            .map_err(|e| IoError::Rig(format!("the session's controller: {e}")))?;
        let config = CoreConfig {
            mode: session.mode,
            gains: session.gains,
            backoff: session.backoff,
            auto_reconnect: false,
            angle_motion: session.angle_motion,
            torque_slew_nm_per_s: session.torque_slew_nm_per_s,
            ack_timeout: session.ack_timeout,
            require_recording: false,
            catch_up: false,
            external_target: false,
        };
        let epoch = Instant::now();
        Ok(Self {
            host: LockstepHost::new(sim, seed).map_err(|e| IoError::Rig(e.to_string()))?,
            core: SessionCore::new(epoch, config, chain_config, chain),
            epoch,
            now: epoch,
            frames: Vec::with_capacity(4),
            pending: Vec::new(),
            idle_frames: 0,
            seq_seen: 0,
            last_seq: 0,
            abort: None,
        })
    }

    /// The simulated rig (for tests: its device's state, its truth).
    pub fn rig(&self) -> &loadrig_sim::SimRig {
        self.host.rig()
    }

    /// Abort when `f` returns true (checked once per frame).
    pub fn with_abort(mut self, f: impl FnMut() -> bool + Send + 'static) -> Self {
        self.abort = Some(Box::new(f));
        self
    }

    fn feed(&mut self, input: Input<'_>) {
        let mut io = CoreIo {
            host: &mut self.host,
            frames: &mut self.frames,
            last_seq: &mut self.last_seq,
        };
        self.core.handle(self.now, input, &mut io);
    }

    /// The next frame from the rig, its messages and the frame handed to
    /// the core.
    fn receive(&mut self) -> Result<Telemetry, IoError> {
        let t = self
            .host
            .next_telemetry()
            .map_err(|e| IoError::Rig(e.to_string()))?;
        self.now = self.epoch + Duration::from_micros(t.time_us);
        for m in self.host.replies() {
            self.feed(Input::Device(m));
        }
        self.feed(Input::Telemetry {
            newest: t,
            stale: &[],
            external: None,
        });
        self.feed(Input::Tick);
        Ok(t)
    }

    /// A refusal that came with the device's answer.
    fn answers(&mut self) -> Result<(), IoError> {
        first_refusal(&mut self.pending)
    }
}

impl RigIo for LockstepIo {
    fn connect(&mut self) -> Result<Capabilities, IoError> {
        self.last_seq = self.host.send(HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        });
        for _ in 0..100 {
            let t = self
                .host
                .next_telemetry()
                .map_err(|e| IoError::Rig(e.to_string()))?;
            self.now = self.epoch + Duration::from_micros(t.time_us);
            if let Some(reply) = self.host.handshake_reply().copied() {
                if reply.protocol_version != PROTOCOL_VERSION {
                    return Err(IoError::Rig(format!(
                        "the device speaks protocol {}, the station {}",
                        reply.protocol_version, PROTOCOL_VERSION
                    )));
                }
                loadrig_link::check_capabilities(&reply.capabilities)
                    .map_err(|e| IoError::Rig(e.to_string()))?;
                self.feed(Input::Connected(Connected {
                    handshake: reply,
                    port: Arc::from("the lockstep rig"),
                    reconnect: false,
                    reply: None,
                    note: String::new(),
                }));
                return Ok(reply.capabilities);
            }
        }
        Err(IoError::Rig("no handshake reply in 100 ms".into()))
    }

    fn command(&mut self, command: CoreCommand) -> Result<(), IoError> {
        let name = command.name();
        let (tx, rx) = sync_channel(1);
        self.feed(Input::Command(command, Some(tx)));
        match rx.try_recv() {
            Ok(Ok(())) => Ok(()),
            Ok(Err(source)) => Err(IoError::Refused {
                command: name,
                source,
            }),
            Err(_) => {
                self.pending.push((name, rx));
                Ok(())
            }
        }
    }

    fn frame(&mut self, step: Option<IdentStep>) -> Result<Telemetry, IoError> {
        if let Some(step) = step {
            self.feed(Input::IdentSetPoint(step));
        }
        if self.last_seq == self.seq_seen {
            self.idle_frames += 1;
        } else {
            self.idle_frames = 0;
            self.seq_seen = self.last_seq;
        }
        if self.idle_frames >= 10 {
            // The link's own heartbeat, as the live link sends it when idle.
            let host_time_us = self.frames.last().map_or(0, |t| t.time_us);
            self.last_seq = self.host.send(HostMsg::Heartbeat { host_time_us });
            self.seq_seen = self.last_seq;
            self.idle_frames = 0;
        }
        self.frames.clear();
        self.receive()?;
        self.answers()?;
        // Through the core's frame sink: every frame it was handed.
        self.frames
            .last()
            .copied()
            .ok_or_else(|| IoError::Rig("the core passed on no frame".into()))
    }

    fn identifying(&self) -> bool {
        self.core.is_identifying()
    }

    fn last_error(&self) -> Option<String> {
        self.core.last_error().map(|e| e.to_string())
    }

    fn aborted(&mut self) -> bool {
        self.abort.as_mut().is_some_and(|f| f())
    }

    fn truth(&self) -> Option<Truth> {
        let rig = self.host.rig();
        Some(rig.truth_at_telemetry().unwrap_or_else(|| rig.truth()))
    }
}

/// Drops the answered commands of `pending` (named, with the channel of
/// their reply) and returns the first refusal among them.
pub(super) fn first_refusal(
    pending: &mut Vec<(&'static str, Receiver<Result<(), CommandError>>)>,
) -> Result<(), IoError> {
    let mut refused = None;
    pending.retain(|(command, rx)| match rx.try_recv() {
        Ok(Ok(())) | Err(TryRecvError::Disconnected) => false,
        Ok(Err(source)) => {
            refused.get_or_insert(IoError::Refused { command, source });
            false
        }
        Err(TryRecvError::Empty) => true,
    });
    refused.map_or(Ok(()), Err)
}
