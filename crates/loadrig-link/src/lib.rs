//! The host's link to the device (the STM32 or the simulated rig).
//!
//! - [`Transport`]: a synchronous byte pipe with a short (~1 ms) read
//!   timeout: [`SerialTransport`] (a serial port or the simulated rig's
//!   pty) and [`InProcessTransport`] (an in-memory pipe pair, or the
//!   simulated rig on its own thread without a pty).
//! - [`list_ports`]: the ports to offer, the built-in simulated rig first;
//!   [`start_simulated_pty`] starts that rig on a pseudo-terminal.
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
// Unsafe only in `priority` (two scheduling system calls).
#![deny(unsafe_code)]

mod corrupt;
mod error;
mod inprocess;
mod link;
mod ports;
#[allow(unsafe_code)]
pub mod priority;
mod reconnect;
mod stats;
mod transport;
pub mod usb;

pub use corrupt::{
    CorruptingTransport, Corruption, CorruptionCounters, CorruptionHandle, Corruptor, Direction,
    InvalidCorruption, MAX_HELD_BYTES, RelayCounters, Stall, StallBytes,
};
pub use error::LinkError;
pub use inprocess::{InProcessTransport, Injector, PIPE_CAPACITY, SimControl, SimCounters};
pub use link::{ConnectOptions, Link, check_capabilities};
pub use ports::{
    CAN_FEED_CAPACITY, PortEntry, SimulatedPty, TRUTH_FEED_CAPACITY, TruthSample, list_ports,
    start_simulated_pty,
};
pub use reconnect::{Attempt, Backoff, Reconnector, Retry};
pub use stats::{
    LinkStats, RateMeter, SAMPLE_RING_LEN, SampleRing, SampleSummary, percentile_sorted,
};
pub use transport::{
    DEFAULT_READ_TIMEOUT, DEFAULT_WRITE_TIMEOUT, PtyTransport, SerialTransport, Transport,
};

/// Re-exported so that users need not depend on `loadrig-sim` for these.
pub use loadrig_sim::{BusFrame, ServeStats, SimConfig, Truth};

#[cfg(test)]
mod tests {
    /// The control loop moves its link to a dedicated thread.
    #[test]
    fn links_and_transports_are_send() {
        fn send<T: Send>() {}
        send::<super::Link<super::SerialTransport>>();
        send::<super::Link<super::InProcessTransport>>();
        send::<super::Link<Box<dyn super::Transport>>>();
        send::<super::SimulatedPty>();
        send::<super::LinkError>();
    }
}
