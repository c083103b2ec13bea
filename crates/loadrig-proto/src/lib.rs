//! The loadrig wire protocol, shared unchanged by the STM32 firmware and the
//! host station.
//!
//! A frame on the wire is `COBS(postcard(message) ‖ CRC-32) ‖ 0x00`, with
//! CRC-32/ISO-HDLC over the postcard bytes, appended least significant byte
//! first. `docs/protocol.md` at the repository root is the specification a
//! firmware author implements from.
//!
//! `no_std` and allocation-free; the `std` feature adds `std::error::Error`
//! impls and `Vec` helpers for the host.
#![no_std]
#![forbid(unsafe_code)]

#[cfg(feature = "std")]
extern crate std;

pub mod cobs;
pub mod framing;
pub mod messages;

#[cfg(feature = "std")]
pub use framing::encode_frame_vec;
pub use framing::{
    CRC, CRC_LEN, DecodeError, DecodeStats, Decoder, EncodeError, MAX_FRAME_LEN, MAX_PAYLOAD_LEN,
    WireMessage, encode_frame,
};
pub use messages::*;

/// Version of this protocol. Bumped on every incompatible change to a
/// message or to the framing; host and device must agree exactly.
pub const PROTOCOL_VERSION: u16 = 5;

/// Default period after which the device disables its drive when no valid
/// host frame has arrived.
pub const DEFAULT_WATCHDOG_MS: u16 = 50;

/// Default telemetry rate.
pub const DEFAULT_TELEMETRY_RATE_HZ: u16 = 1000;
