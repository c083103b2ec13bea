//! The firmware's peripheral logic without registers: the rules the
//! STM32F103's board code follows on its bxCAN transmit mailboxes, its
//! USART receive ring and its ping-pong transmit buffers, behind the few
//! register accesses each needs. The firmware implements those on the
//! peripherals; the host tests (`tests/device/drivers.rs`) run them against
//! models of the peripherals (a bus that never acknowledges, bus-off, a
//! controller that never joined the bus, a ring fed faster than it is
//! drained, a DMA that finishes between the tick's steps).

pub mod can_tx;
pub mod rx_ring;
pub mod tx_handover;

pub use can_tx::{CanTx, CanTxRegs, CanTxStats, ControllerStatus, TxRefused};
pub use rx_ring::{RingFlags, RxDma, RxRing, RxRingStats};
pub use tx_handover::{Start, TxFiller, TxHandover};
