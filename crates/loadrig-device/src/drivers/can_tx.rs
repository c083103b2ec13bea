//! The send and abort rules of the STM32's bxCAN transmit side, over the
//! few register reads and writes they need ([`CanTxRegs`]), so that the
//! host can test them against a model of the controller.
//!
//! Every frame to the motor has the same id, and one goes out per servo
//! tick at the tick's start. A frame still in a mailbox a period later
//! never got out (no node acknowledging, bus-off, a bus held by
//! higher-priority traffic): it is stale and worth nothing, so its abort is
//! *requested* (TSR.ABRQx) and this tick's frame is refused; the next tick
//! finds the mailbox free. Nothing here waits for the controller: an abort
//! completes when the frame in transmission ends, and a controller that
//! never synchronised with the bus (MSR.INAK: the bus held dominant, a
//! transceiver without supply) would never complete it.

use crate::board::CanFrame;

/// What the controller says about itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControllerStatus {
    /// MSR.INAK or MSR.SLAK: in initialisation or sleep mode, not on the
    /// bus (where it stays when it never sees 11 recessive bits).
    pub offline: bool,
    /// ESR.BOFF: bus-off, recovering by itself after 128 × 11 recessive
    /// bits (automatic bus-off management).
    pub bus_off: bool,
}

/// The registers the rules read and write.
pub trait CanTxRegs {
    /// MSR and ESR.
    fn status(&mut self) -> ControllerStatus;
    /// Bit i set: mailbox i holds a frame not sent yet (TSR.TMEi clear).
    fn pending(&mut self) -> u8;
    /// Request the abort of the mailboxes in `mask` (TSR.ABRQi); returns at
    /// once.
    fn request_abort(&mut self, mask: u8);
    /// Put `frame` into a mailbox and request its transmission. Called only
    /// when no mailbox is pending.
    fn load(&mut self, frame: &CanFrame);
}

/// Why a frame was not queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TxRefused {
    /// The controller is not on the bus (init or sleep mode).
    Offline,
    /// The controller is bus-off.
    BusOff,
    /// The previous frame is still in a mailbox: its abort was requested.
    Stale,
}

/// Counters of the transmit side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CanTxStats {
    /// Frames loaded into a mailbox.
    pub queued: u32,
    /// Frames refused with [`TxRefused::Offline`].
    pub offline: u32,
    /// Frames refused with [`TxRefused::BusOff`].
    pub bus_off: u32,
    /// Frames refused with [`TxRefused::Stale`].
    pub stale: u32,
    /// Mailboxes whose abort was requested.
    pub aborts_requested: u32,
}

/// The rules, with their counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CanTx {
    stats: CanTxStats,
}

/// The three transmit mailboxes of bxCAN.
const ALL_MAILBOXES: u8 = 0b111;

impl CanTx {
    /// The rules with all counters at 0.
    pub const fn new() -> Self {
        Self {
            stats: CanTxStats {
                queued: 0,
                offline: 0,
                bus_off: 0,
                stale: 0,
                aborts_requested: 0,
            },
        }
    }

    /// Counters since creation.
    pub fn stats(&self) -> CanTxStats {
        self.stats
    }

    /// Queue `frame`, or say why not. Bounded: a few register accesses.
    pub fn transmit(
        &mut self,
        regs: &mut impl CanTxRegs,
        frame: &CanFrame,
    ) -> Result<(), TxRefused> {
        let status = regs.status();
        if status.offline {
            // Not on the bus: nothing was sent, nothing can be aborted.
            self.stats.offline = self.stats.offline.wrapping_add(1);
            return Err(TxRefused::Offline);
        }
        let pending = regs.pending() & ALL_MAILBOXES;
        if pending != 0 {
            regs.request_abort(pending);
            self.stats.aborts_requested = self
                .stats
                .aborts_requested
                .wrapping_add(pending.count_ones());
        }
        if status.bus_off {
            self.stats.bus_off = self.stats.bus_off.wrapping_add(1);
            return Err(TxRefused::BusOff);
        }
        if pending != 0 {
            self.stats.stale = self.stats.stale.wrapping_add(1);
            return Err(TxRefused::Stale);
        }
        regs.load(frame);
        self.stats.queued = self.stats.queued.wrapping_add(1);
        Ok(())
    }
}
