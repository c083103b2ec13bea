//! Frames: `COBS(postcard(message) ‖ CRC-32/ISO-HDLC, LSB first) ‖ 0x00`.

use core::marker::PhantomData;

use serde::{Serialize, de::DeserializeOwned};

use crate::cobs;

/// The frame check: CRC-32/ISO-HDLC (poly 0x04C11DB7 reflected, init and
/// xorout 0xFFFFFFFF; check value 0xCBF43926), appended least significant
/// byte first.
pub const CRC: crc::Crc<u32, CrcTable> = crc::Crc::<u32, CrcTable>::new(&crc::CRC_32_ISO_HDLC);

/// The CRC's lookup table: slice-by-16 (16 KiB) on the host, where the
/// lockstep harness frames thousands of messages per simulated second; one
/// 1 KiB table on the device, whose flash is 64 KiB. Both give the same
/// checksum.
#[cfg(feature = "std")]
pub type CrcTable = crc::Table<16>;
/// The CRC's lookup table on the device (no `std`): one 1 KiB table; see
/// the `std` build's `CrcTable` (slice-by-16, 16 KiB) for why they differ.
#[cfg(not(feature = "std"))]
pub type CrcTable = crc::Table<1>;

/// Bytes of CRC after the postcard payload.
pub const CRC_LEN: usize = 4;

/// Largest postcard payload of any message (CRC excluded). The largest
/// message, `DeviceMsg::HelloReply`, is at most 84 bytes with worst-case
/// varints (`DeviceMsg::Telemetry` 53; `tests/proto/sizes.rs` checks every
/// message); the rest is headroom.
pub const MAX_PAYLOAD_LEN: usize = 96;

/// Largest frame on the wire, delimiter included.
pub const MAX_FRAME_LEN: usize = cobs::max_encoded_len(MAX_PAYLOAD_LEN + CRC_LEN) + 1;

/// Largest COBS block (the bytes between two delimiters) a receiver keeps.
const MAX_BLOCK_LEN: usize = MAX_FRAME_LEN - 1;

/// Why a message could not be framed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The message does not fit in [`MAX_PAYLOAD_LEN`] bytes.
    #[error("message longer than the protocol's {MAX_PAYLOAD_LEN}-byte payload limit")]
    TooLong,
    /// The output buffer is shorter than the frame; use [`MAX_FRAME_LEN`].
    #[error("output buffer too small for the frame: give at least {MAX_FRAME_LEN} bytes")]
    BufferTooSmall,
}

/// Encode `msg` as one complete frame into `out` and return the frame,
/// trailing 0x00 included. A buffer of [`MAX_FRAME_LEN`] bytes always fits.
///
/// Only top-level messages ([`HostFrame`](crate::HostFrame),
/// [`DeviceMsg`](crate::DeviceMsg)) can be framed: a bare `HostMsg` or
/// `Telemetry` would not decode at the other end.
pub fn encode_frame<'a, M: WireMessage>(
    msg: &M,
    out: &'a mut [u8],
) -> Result<&'a [u8], EncodeError> {
    let mut raw = [0u8; MAX_PAYLOAD_LEN + CRC_LEN];
    let payload_len = postcard::to_slice(msg, &mut raw[..MAX_PAYLOAD_LEN])
        .map_err(|_| EncodeError::TooLong)?
        .len();
    let crc = CRC.checksum(&raw[..payload_len]);
    raw[payload_len..payload_len + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    let n = cobs::encode(&raw[..payload_len + CRC_LEN], out).ok_or(EncodeError::BufferTooSmall)?;
    if out.len() < n + 1 {
        return Err(EncodeError::BufferTooSmall);
    }
    out[n] = 0;
    Ok(&out[..n + 1])
}

/// Encode `msg` as one frame into a new `Vec` (host side).
#[cfg(feature = "std")]
pub fn encode_frame_vec<M: WireMessage>(msg: &M) -> Result<std::vec::Vec<u8>, EncodeError> {
    let mut buf = [0u8; MAX_FRAME_LEN];
    encode_frame(msg, &mut buf).map(|f| f.to_vec())
}

/// Why a frame was rejected. Each kind is counted in [`DecodeStats`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// A frame longer than [`MAX_FRAME_LEN`] bytes (delimiter included), that
    /// is more than `MAX_FRAME_LEN - 1` bytes without a 0x00; it was dropped
    /// up to the next 0x00.
    #[error(
        "frame longer than {MAX_FRAME_LEN} bytes: dropped up to the next delimiter (is the baud rate right?)"
    )]
    Oversize,
    /// The bytes between two delimiters are not valid COBS.
    #[error("bad COBS encoding: bytes were lost or corrupted on the line")]
    Cobs,
    /// The CRC does not match the payload.
    #[error("CRC mismatch: the frame was corrupted on the line")]
    Crc,
    /// The CRC matches but the message tag is not one this side knows
    /// (a newer or older protocol?).
    #[error("unknown message tag: the peer speaks another protocol version")]
    UnknownMessage,
    /// The CRC matches but the payload does not decode as a message
    /// (truncated, trailing bytes, or a field out of range).
    #[error("malformed message: the payload does not match the message layout")]
    Malformed,
}

/// Counts of decoded frames and of each kind of rejection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Frames that decoded to a message.
    pub frames_ok: u64,
    /// Bytes pushed, delimiters included.
    pub bytes: u64,
    /// [`DecodeError::Oversize`] rejections.
    pub oversize: u64,
    /// [`DecodeError::Cobs`] rejections.
    pub cobs: u64,
    /// [`DecodeError::Crc`] rejections (including blocks too short to hold a
    /// message and its CRC).
    pub crc: u64,
    /// [`DecodeError::UnknownMessage`] rejections.
    pub unknown: u64,
    /// [`DecodeError::Malformed`] rejections.
    pub malformed: u64,
}

impl DecodeStats {
    /// All rejected frames.
    pub fn errors(&self) -> u64 {
        self.oversize + self.cobs + self.crc + self.unknown + self.malformed
    }
}

/// Streaming decoder: feed bytes in any chunking, get messages out.
///
/// Holds one frame in a fixed buffer; never allocates, never panics.
/// After any error it resynchronises at the next 0x00. Empty blocks between
/// consecutive delimiters are ignored (a sender may send a 0x00 first to
/// flush a partial frame at the receiver).
pub struct Decoder<M> {
    buf: [u8; MAX_BLOCK_LEN],
    len: usize,
    overflowed: bool,
    stats: DecodeStats,
    _msg: PhantomData<fn() -> M>,
}

impl<M: WireMessage> Default for Decoder<M> {
    fn default() -> Self {
        Self::new()
    }
}

impl<M: WireMessage> Decoder<M> {
    /// An empty decoder, all counters at 0.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_BLOCK_LEN],
            len: 0,
            overflowed: false,
            stats: DecodeStats {
                frames_ok: 0,
                bytes: 0,
                oversize: 0,
                cobs: 0,
                crc: 0,
                unknown: 0,
                malformed: 0,
            },
            _msg: PhantomData,
        }
    }

    /// Counters since creation.
    pub fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    /// Push one byte; returns a result when the byte completes a frame.
    pub fn push(&mut self, byte: u8) -> Option<Result<M, DecodeError>> {
        self.stats.bytes += 1;
        if byte != 0 {
            if self.len < self.buf.len() {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflowed = true;
            }
            return None;
        }
        let len = core::mem::replace(&mut self.len, 0);
        if core::mem::replace(&mut self.overflowed, false) {
            self.stats.oversize += 1;
            return Some(Err(DecodeError::Oversize));
        }
        if len == 0 {
            return None;
        }
        let result = Self::decode_block(&mut self.buf[..len]);
        match &result {
            Ok(_) => self.stats.frames_ok += 1,
            Err(DecodeError::Oversize) => self.stats.oversize += 1,
            Err(DecodeError::Cobs) => self.stats.cobs += 1,
            Err(DecodeError::Crc) => self.stats.crc += 1,
            Err(DecodeError::UnknownMessage) => self.stats.unknown += 1,
            Err(DecodeError::Malformed) => self.stats.malformed += 1,
        }
        Some(result)
    }

    /// Push a chunk of bytes, calling `on_frame` for each completed frame.
    pub fn feed(&mut self, mut bytes: &[u8], mut on_frame: impl FnMut(Result<M, DecodeError>)) {
        while let Some(r) = self.pull(&mut bytes) {
            on_frame(r);
        }
    }

    /// Consume `bytes` up to and including the first delimiter that ends a
    /// frame, and return that frame; `None` when the bytes ran out first
    /// (everything was consumed). The same as [`Decoder::push`] on each byte,
    /// but runs between delimiters are copied in one go.
    pub fn pull(&mut self, bytes: &mut &[u8]) -> Option<Result<M, DecodeError>> {
        while !bytes.is_empty() {
            let run = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
            let (block, rest) = bytes.split_at(run);
            self.stats.bytes += block.len() as u64;
            let room = self.buf.len() - self.len;
            let take = block.len().min(room);
            self.buf[self.len..self.len + take].copy_from_slice(&block[..take]);
            self.len += take;
            if take < block.len() {
                self.overflowed = true;
            }
            let Some((_, after)) = rest.split_first() else {
                *bytes = rest;
                return None;
            };
            *bytes = after;
            if let Some(r) = self.push(0) {
                return Some(r);
            }
        }
        None
    }

    fn decode_block(block: &mut [u8]) -> Result<M, DecodeError> {
        let n = cobs::decode_in_place(block).map_err(|_| DecodeError::Cobs)?;
        if n < CRC_LEN + 1 {
            // Too short to hold a message and its CRC: the CRC cannot match.
            return Err(DecodeError::Crc);
        }
        let (payload, crc_bytes) = block[..n].split_at(n - CRC_LEN);
        let mut crc_le = [0u8; CRC_LEN];
        crc_le.copy_from_slice(crc_bytes);
        if CRC.checksum(payload) != u32::from_le_bytes(crc_le) {
            return Err(DecodeError::Crc);
        }
        match postcard::take_from_bytes::<M>(payload) {
            Ok((msg, [])) => Ok(msg),
            Ok(_) => Err(DecodeError::Malformed),
            Err(_) if M::has_unknown_tag(payload) => Err(DecodeError::UnknownMessage),
            Err(_) => Err(DecodeError::Malformed),
        }
    }
}

/// A top-level message of one direction: knows where its enum tag sits so
/// the decoder can tell an unknown message from a malformed one.
pub trait WireMessage: Serialize + DeserializeOwned {
    /// Number of variants of the top-level message enum.
    const VARIANTS: u32;
    /// Number of leading varints before the message tag.
    const VARINTS_BEFORE_TAG: usize;

    /// True when the payload's tag is not a known variant.
    fn has_unknown_tag(payload: &[u8]) -> bool {
        let mut rest = payload;
        for _ in 0..Self::VARINTS_BEFORE_TAG {
            match read_varint_u32(rest) {
                Some((_, r)) => rest = r,
                None => return false,
            }
        }
        matches!(read_varint_u32(rest), Some((tag, _)) if tag >= Self::VARIANTS)
    }
}

/// Read one postcard (LEB128) varint of at most 32 bits; `None` when the
/// bytes end first or the value does not fit in a `u32` (postcard rejects
/// those too).
pub fn read_varint_u32(bytes: &[u8]) -> Option<(u32, &[u8])> {
    let mut value: u32 = 0;
    for (i, &b) in bytes.iter().enumerate().take(5) {
        // The fifth byte holds bits 28..32: anything above 0x0F overflows.
        if i == 4 && b > 0x0F {
            return None;
        }
        value |= u32::from(b & 0x7F) << (7 * i);
        if b & 0x80 == 0 {
            return Some((value, bytes.get(i + 1..)?));
        }
    }
    None
}
