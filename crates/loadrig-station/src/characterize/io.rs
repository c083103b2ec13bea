//! What the characterization sequence talks to: a rig that takes host
//! messages and returns telemetry frames, in lockstep or live.

use loadrig_proto::{Capabilities, HostMsg, Telemetry};
use loadrig_sim::{SimConfig, Truth};

use crate::experiments::harness::{LockstepHost, RunError};

/// Why the sequence stopped early.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    #[error("aborted by the operator")]
    Aborted,
    #[error("the rig: {0}")]
    Rig(String),
}

/// A rig the sequence drives: one call per telemetry frame.
pub trait RigIo {
    /// Handshake; the device's capabilities (limits, clutch, rates).
    fn connect(&mut self) -> Result<Capabilities, IoError>;
    fn send(&mut self, msg: HostMsg) -> Result<(), IoError>;
    /// The next telemetry frame (an error when the operator aborted or the
    /// rig is gone).
    fn next(&mut self) -> Result<Telemetry, IoError>;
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
    pub fn new(sim: &SimConfig, seed: u64) -> Result<Self, RunError> {
        Ok(Self {
            host: LockstepHost::new(sim, seed)?,
            abort: None,
        })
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

    fn next(&mut self) -> Result<Telemetry, IoError> {
        if let Some(f) = self.abort.as_mut()
            && f()
        {
            return Err(IoError::Aborted);
        }
        self.host
            .next_telemetry()
            .map_err(|e| IoError::Rig(e.to_string()))
    }

    fn truth(&self) -> Option<Truth> {
        let rig = self.host.rig();
        Some(rig.truth_at_telemetry().unwrap_or_else(|| rig.truth()))
    }
}
