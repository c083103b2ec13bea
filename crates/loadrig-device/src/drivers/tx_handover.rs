//! The host link's transmit side: two buffers, ping-pong, between the
//! servo tick (which packs the core's frames into a free buffer) and the
//! DMA channel's transfer-complete interrupt (which starts the other
//! buffer when one is out, so that back-to-back frames leave without a
//! gap).
//!
//! [`TxHandover`] is the state both contexts share (the firmware keeps it
//! in a critical-section mutex); [`TxFiller`] is what the tick keeps
//! between its visits: a frame taken from the core that did not fit the
//! buffer it was filling.

/// Which buffer the DMA is to start, with how many bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Start {
    /// Index of the buffer, 0 or 1.
    pub buffer: usize,
    /// Bytes to send from its start (at least 1).
    pub len: u16,
}

/// The two buffers' state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TxHandover {
    /// Bytes waiting in each buffer; 0 = free (or being filled).
    len: [u16; 2],
    /// The buffer the DMA reads.
    sending: Option<usize>,
}

impl TxHandover {
    /// Both buffers free, the DMA idle.
    pub const fn new() -> Self {
        Self {
            len: [0; 2],
            sending: None,
        }
    }

    /// A buffer neither being sent nor waiting to be: the tick may fill it.
    pub fn free(&self) -> Option<usize> {
        (0..2).find(|&i| self.len[i] == 0 && self.sending != Some(i))
    }

    /// The tick filled `buffer` (from [`TxHandover::free`]) with `len`
    /// bytes; returns the transfer to start when the DMA is idle.
    pub fn filled(&mut self, buffer: usize, len: u16) -> Option<Start> {
        if buffer > 1 || len == 0 || self.sending == Some(buffer) {
            return None;
        }
        self.len[buffer] = len;
        if self.sending.is_none() {
            self.sending = Some(buffer);
            return Some(Start { buffer, len });
        }
        None
    }

    /// The DMA's buffer is out (transfer complete or error): returns the
    /// other buffer's transfer when it is waiting.
    pub fn sent(&mut self) -> Option<Start> {
        let done = self.sending.take()?;
        self.len[done] = 0;
        let next = 1 - done;
        if self.len[next] > 0 {
            self.sending = Some(next);
            return Some(Start {
                buffer: next,
                len: self.len[next],
            });
        }
        None
    }

    /// The buffer the DMA reads.
    pub fn sending(&self) -> Option<usize> {
        self.sending
    }
}

/// The tick's side: packs frames into a buffer, keeping one that does not
/// fit for the next buffer. `N` is the largest frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TxFiller<const N: usize> {
    carry: [u8; N],
    carry_len: usize,
}

impl<const N: usize> Default for TxFiller<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> TxFiller<N> {
    /// Nothing carried over.
    pub const fn new() -> Self {
        Self {
            carry: [0; N],
            carry_len: 0,
        }
    }

    /// A frame is carried over to the next buffer.
    pub fn carrying(&self) -> bool {
        self.carry_len > 0
    }

    /// Fills `buf` (at least `N` bytes) with the carried frame, then frames
    /// from `next_frame` (which writes one into the scratch it is given and
    /// returns its length) while they fit; returns the bytes written. The
    /// first frame that does not fit is kept for the next call.
    pub fn fill(
        &mut self,
        buf: &mut [u8],
        mut next_frame: impl FnMut(&mut [u8; N]) -> Option<usize>,
    ) -> usize {
        let mut n = 0;
        if self.carry_len > 0 {
            if self.carry_len > buf.len() {
                return 0;
            }
            buf[..self.carry_len].copy_from_slice(&self.carry[..self.carry_len]);
            n = self.carry_len;
            self.carry_len = 0;
        }
        while let Some(len) = next_frame(&mut self.carry) {
            let len = len.min(N);
            if n + len > buf.len() {
                self.carry_len = len;
                break;
            }
            buf[n..n + len].copy_from_slice(&self.carry[..len]);
            n += len;
        }
        n
    }
}
