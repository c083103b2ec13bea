//! The host's link to the device (the STM32 or the simulated rig).
//!
//! - [`Transport`]: a synchronous byte pipe with a short (~1 ms) read
//!   timeout: [`SerialTransport`] (a serial port or the simulated rig's
//!   pty), [`PtyTransport`] (the master side of a [`pty::Pty`]) and
//!   [`InProcessTransport`] (an in-memory pipe pair; `loadrig_sim` runs the
//!   simulated rig behind one, and on a pty).
//! - [`list_ports`]: the ports to offer, the built-in simulated rig first.
//! - [`Link`]: handshake and version check, sequence numbers, heartbeats
//!   for the device's watchdog, link-loss detection and [`LinkStats`].
//! - [`Reconnector`]: retries an opener with exponential backoff.
//! - [`Corruptor`] and [`CorruptingTransport`]: seeded fault injection
//!   (bit flips, dropped and duplicated bytes, delays, stalls) for tests
//!   and `loadrig relay`.
//! - [`priority`]: real-time scheduling for the threads that keep time.
//!
//! Everything is synchronous and meant for one dedicated thread: the
//! control loop reads a telemetry frame with [`Link::poll`], computes, and
//! writes its set point with [`Link::send`], with no channel hop between.
//!
//! ```no_run
//! use std::time::Instant;
//! use loadrig_link::*;
//! use loadrig_proto::DeviceMsg;
//!
//! let transport = SerialTransport::open("/dev/ttyACM0", 921_600)?;
//! let (mut link, reply) = Link::connect(transport, ConnectOptions::default())?;
//! println!("telemetry at {} Hz", reply.capabilities.telemetry_rate_hz);
//! loop {
//!     if let Some(DeviceMsg::Telemetry(t)) = link.poll()? {
//!         let _ = t; // control step, then link.send(HostMsg::SetPoint(..))?
//!     }
//!     link.heartbeat_if_due(Instant::now())?;
//! }
//! # Ok::<(), LinkError>(())
//! ```
// Unsafe only in `priority` (two scheduling system calls) and `pty`
// (opening a pseudo-terminal, polling it).
#![deny(unsafe_code)]

mod corrupt;
mod error;
mod inprocess;
mod link;
mod ports;
#[allow(unsafe_code)]
pub mod priority;
#[allow(unsafe_code)]
pub mod pty;
mod reconnect;
mod stats;
mod transport;
pub mod usb;

pub use corrupt::{
    CorruptingTransport, Corruption, CorruptionCounters, CorruptionHandle, Corruptor, Direction,
    InvalidCorruption, MAX_HELD_BYTES, RelayCounters, Stall, StallBytes,
};
pub use error::LinkError;
pub use inprocess::{DeviceEnd, InProcessTransport, Injector, PIPE_CAPACITY};
pub use link::{ConnectOptions, Link, check_capabilities};
pub use ports::{PortEntry, list_ports};
pub use reconnect::{Attempt, Backoff, Reconnector, Retry};
pub use stats::{
    LinkStats, RateMeter, SAMPLE_RING_LEN, SampleRing, SampleSummary, percentile_sorted,
};
pub use transport::{
    DEFAULT_READ_TIMEOUT, DEFAULT_WRITE_TIMEOUT, PtyTransport, SerialTransport, Transport,
};

#[cfg(test)]
mod tests {
    /// The control loop moves its link to a dedicated thread.
    #[test]
    fn links_and_transports_are_send() {
        fn send<T: Send>() {}
        send::<super::Link<super::SerialTransport>>();
        send::<super::Link<super::InProcessTransport>>();
        send::<super::Link<Box<dyn super::Transport>>>();
        send::<super::LinkError>();
    }
}
