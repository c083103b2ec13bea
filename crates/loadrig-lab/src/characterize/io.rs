//! What the characterization sequence talks to: a rig that takes host
//! messages and returns telemetry frames, in lockstep or live.

use loadrig_proto::{Capabilities, HostMsg, Telemetry};
use loadrig_sim::{SimConfig, Truth};

use crate::experiments::harness::{LockstepHost, RunError};

/// Why the sequence stopped early.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The operator asked to stop.
    #[error("aborted by the operator")]
    Aborted,
    /// The rig did not answer, or not as a device of this protocol should (the message says what it did).
    #[error("the rig: {0}")]
    Rig(String),
}

/// A rig the sequence drives: one call per telemetry frame.
pub trait RigIo {
    /// Handshake; the device's capabilities (limits, clutch, rates).
    fn connect(&mut self) -> Result<Capabilities, IoError>;
    /// Send one message to the device.
    fn send(&mut self, msg: HostMsg) -> Result<(), IoError>;
    /// The next telemetry frame (an error when the rig is gone).
    fn next(&mut self) -> Result<Telemetry, IoError>;
    /// Whether the operator asked to stop (checked before every frame of
    /// the sequence; the shut-down after it still reads frames).
    fn aborted(&mut self) -> bool;
    /// What the simulator knows at the last frame (None on a real bench).
    fn truth(&self) -> Option<Truth> {
        None
    }
}

/// The simulated rig in virtual time.
pub struct LockstepIo {
    host: LockstepHost,
    /// Checked before every frame: an abort requested from elsewhere.
    abort: Option<Box<dyn FnMut() -> bool + Send>>,
}

impl LockstepIo {
    /// The simulated rig of `sim` with noise `seed`, in virtual time.
    pub fn new(sim: &SimConfig, seed: u64) -> Result<Self, RunError> {
        Ok(Self {
            host: LockstepHost::new(sim, seed)?,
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
}

impl RigIo for LockstepIo {
    fn connect(&mut self) -> Result<Capabilities, IoError> {
        self.host.send(HostMsg::Hello {
            protocol_version: loadrig_proto::PROTOCOL_VERSION,
        });
        for _ in 0..100 {
            self.next()?;
            if let Some(reply) = self.host.handshake_reply() {
                if reply.protocol_version != loadrig_proto::PROTOCOL_VERSION {
                    return Err(IoError::Rig(format!(
                        "the device speaks protocol {}, the station {}",
                        reply.protocol_version,
                        loadrig_proto::PROTOCOL_VERSION
                    )));
                }
                loadrig_link::check_capabilities(&reply.capabilities)
                    .map_err(|e| IoError::Rig(e.to_string()))?;
                return Ok(reply.capabilities);
            }
        }
        Err(IoError::Rig("no handshake reply in 100 ms".into()))
    }

    fn send(&mut self, msg: HostMsg) -> Result<(), IoError> {
        self.host.send(msg);
        Ok(())
    }

    fn aborted(&mut self) -> bool {
        self.abort.as_mut().is_some_and(|f| f())
    }

    fn next(&mut self) -> Result<Telemetry, IoError> {
        self.host
            .next_telemetry()
            .map_err(|e| IoError::Rig(e.to_string()))
    }

    fn truth(&self) -> Option<Truth> {
        let rig = self.host.rig();
        Some(rig.truth_at_telemetry().unwrap_or_else(|| rig.truth()))
    }
}

/// A live rig over the serial link (a bench, or the simulated rig on a
/// pty): the link's handshake, its heartbeat and its loss detection.
pub struct LinkIo<T: loadrig_link::Transport> {
    transport: Option<T>,
    link: Option<loadrig_link::Link<T>>,
    abort: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl<T: loadrig_link::Transport> LinkIo<T> {
    /// `abort`: set it (e.g. from Ctrl-C) to stop the sequence safely.
    pub fn new(transport: T, abort: std::sync::Arc<std::sync::atomic::AtomicBool>) -> Self {
        Self {
            transport: Some(transport),
            link: None,
            abort,
        }
    }

    fn link(&mut self) -> Result<&mut loadrig_link::Link<T>, IoError> {
        self.link
            .as_mut()
            .ok_or_else(|| IoError::Rig("not connected".into()))
    }
}

impl<T: loadrig_link::Transport> RigIo for LinkIo<T> {
    fn connect(&mut self) -> Result<Capabilities, IoError> {
        let transport = self
            .transport
            .take()
            .ok_or_else(|| IoError::Rig("already connected".into()))?;
        let (link, reply) =
            loadrig_link::Link::connect(transport, loadrig_link::ConnectOptions::default())
                .map_err(|e| IoError::Rig(e.to_string()))?;
        loadrig_link::check_capabilities(&reply.capabilities)
            .map_err(|e| IoError::Rig(e.to_string()))?;
        self.link = Some(link);
        Ok(reply.capabilities)
    }

    fn send(&mut self, msg: HostMsg) -> Result<(), IoError> {
        self.link()?
            .send(msg)
            .map(|_| ())
            .map_err(|e| IoError::Rig(e.to_string()))
    }

    fn aborted(&mut self) -> bool {
        self.abort.load(std::sync::atomic::Ordering::SeqCst)
    }

    fn next(&mut self) -> Result<Telemetry, IoError> {
        let link = self.link()?;
        loop {
            link.heartbeat_if_due(std::time::Instant::now())
                .map_err(|e| IoError::Rig(e.to_string()))?;
            match link.poll() {
                Ok(Some(loadrig_proto::DeviceMsg::Telemetry(t))) => return Ok(t),
                Ok(_) => {}
                Err(e) => return Err(IoError::Rig(e.to_string())),
            }
        }
    }
}
