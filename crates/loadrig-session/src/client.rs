//! A frame client: whoever drives an identification run through a live
//! session frame by frame (characterization). The control thread hands it
//! every telemetry frame the core was handed (never dropped, unlike the
//! live samples) with the core's state after it, and waits briefly for its
//! turn: the core's commands and the set point for that frame, which go to
//! the core before the next frame. [`Session::attach_client`] makes one.
//!
//! [`Session::attach_client`]: crate::Session::attach_client

use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, SyncSender, channel, sync_channel};
use std::time::Duration;

use loadrig_proto::Telemetry;

use crate::command::{CommandError, CoreCommand};
use crate::core::Reply;
use crate::ident::IdentStep;

/// How long the control thread waits for the client's turn after handing it
/// a frame. A turn that comes later answers nothing (its set point is not
/// sent; the device holds on its own after its set-point timeout).
pub const CLIENT_TURN_WAIT: Duration = Duration::from_millis(3);

/// One telemetry frame for the client, with the core's state after it.
#[derive(Debug, Clone)]
pub struct ClientFrame {
    /// The frame.
    pub telemetry: Telemetry,
    /// The core has an identification run armed (confirmed by the device).
    pub identifying: bool,
    /// The last error the session reported (why it disarmed), if any.
    pub last_error: Option<Arc<str>>,
}

/// The client's answer to one frame.
#[derive(Debug)]
pub struct ClientTurn {
    /// The frame it answers (its `Telemetry::seq`).
    pub answers_seq: u32,
    /// The core's commands, in order, each with where its answer goes.
    pub commands: Vec<(CoreCommand, Reply)>,
    /// The set point for that frame (None: none).
    pub step: Option<IdentStep>,
}

/// The client's end: frames in, turns out. Dropping it detaches the client
/// (an identification run still armed is then disarmed).
#[derive(Debug)]
pub struct FrameClient {
    frames: Receiver<ClientFrame>,
    turns: SyncSender<ClientTurn>,
}

/// The control thread's end.
#[derive(Debug)]
pub struct ClientEnds {
    pub(crate) frames: Sender<ClientFrame>,
    pub(crate) turns: Receiver<ClientTurn>,
}

/// A client and the control thread's end of it.
pub(crate) fn pair() -> (FrameClient, ClientEnds) {
    let (frames_tx, frames_rx) = channel();
    let (turns_tx, turns_rx) = sync_channel(64);
    (
        FrameClient {
            frames: frames_rx,
            turns: turns_tx,
        },
        ClientEnds {
            frames: frames_tx,
            turns: turns_rx,
        },
    )
}

impl FrameClient {
    /// The next frame, waiting at most `timeout`.
    pub fn next_frame(&self, timeout: Duration) -> Result<ClientFrame, RecvTimeoutError> {
        self.frames.recv_timeout(timeout)
    }

    /// Answer a frame.
    pub fn answer(&self, turn: ClientTurn) -> Result<(), CommandError> {
        self.turns.send(turn).map_err(|_| CommandError::Stopped)
    }
}
