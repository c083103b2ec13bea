//! The host link's receive ring: a DMA channel writes every byte the USART
//! receives into a circular buffer; the servo tick hands over what arrived
//! since its last visit, from the channel's remaining-count register
//! (NDTR), and detects a ring that was overrun (written a whole lap ahead
//! of the reader) from the channel's half- and full-transfer flags.
//!
//! Detection: a flag says the DMA's write position passed that point (the
//! middle or the end of the ring). The path from the reader's position to
//! the present write position crosses at most one of them when the ring is
//! drained within half its length (11 ms at 921 600 baud: the tick drains
//! it every 0.5 ms). A flag set for a point that is not on the path means
//! the DMA went round once more: the bytes behind it were overwritten. A
//! point just ahead of the write position may have been passed since NDTR
//! was read; its flag is left for the next visit.

use core::ops::Range;

/// The half- and full-transfer flags of the channel (HTIF, TCIF).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RingFlags {
    /// HTIF: the DMA wrote the ring's middle byte.
    pub half: bool,
    /// TCIF: the DMA wrote the ring's last byte and wrapped.
    pub full: bool,
}

/// The DMA channel as the ring reads it.
pub trait RxDma {
    /// NDTR: transfers left before the channel wraps (counts down from the
    /// ring's length, reloaded on wrapping).
    fn remaining(&mut self) -> usize;
    /// HTIF and TCIF.
    fn flags(&mut self) -> RingFlags;
    /// Clear the flags set in `flags` (IFCR).
    fn clear(&mut self, flags: RingFlags);
}

/// Counters of the ring.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RxRingStats {
    /// Bytes handed over.
    pub bytes: u64,
    /// Visits that found the ring overrun (its bytes were dropped).
    pub overruns: u32,
}

/// Bytes a flag's point may lie ahead of the write position and still have
/// been passed since NDTR was read (a few bytes' time at 2 Mbaud is far
/// more than the reads take).
const RACE_MARGIN: usize = 8;

/// The reader's side of the ring.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RxRing {
    len: usize,
    read: usize,
    stats: RxRingStats,
}

impl RxRing {
    /// A ring of `len` bytes (even, at least 4 × `RACE_MARGIN`), the DMA
    /// started at its beginning.
    pub const fn new(len: usize) -> Self {
        assert!(len.is_multiple_of(2) && len >= 4 * RACE_MARGIN);
        Self {
            len,
            read: 0,
            stats: RxRingStats {
                bytes: 0,
                overruns: 0,
            },
        }
    }

    /// Counters since creation.
    pub fn stats(&self) -> RxRingStats {
        self.stats
    }

    /// Calls `f` with the index ranges of the bytes received since the last
    /// call, oldest first (two ranges when they wrap around the end). An
    /// overrun ring hands nothing over: its oldest bytes are gone and the
    /// rest would be stitched to them; the reader restarts at the write
    /// position (the host link's decoder resynchronises on the next frame
    /// delimiter).
    pub fn drain(&mut self, dma: &mut impl RxDma, mut f: impl FnMut(Range<usize>)) {
        let len = self.len;
        let remaining = dma.remaining().min(len);
        let write = (len - remaining) % len;
        let flags = dma.flags();
        let path = (write + len - self.read) % len;
        let half = len / 2;
        // A point at index p was passed on the way from read to write.
        let on_path = |p: usize| {
            let d = (p + len - self.read) % len;
            d != 0 && d <= path
        };
        let ahead = |p: usize| (p + len - write) % len;
        let mut clear = RingFlags::default();
        let mut overrun = false;
        for (set, p, slot) in [
            (flags.half, half, &mut clear.half),
            (flags.full, 0, &mut clear.full),
        ] {
            if !set {
                continue;
            }
            if on_path(p) {
                *slot = true;
            } else if ahead(p) > RACE_MARGIN {
                *slot = true;
                overrun = true;
            }
        }
        if clear.half || clear.full {
            dma.clear(clear);
        }
        if overrun {
            self.stats.overruns = self.stats.overruns.wrapping_add(1);
        } else if write >= self.read {
            if write > self.read {
                f(self.read..write);
            }
        } else {
            f(self.read..len);
            if write > 0 {
                f(0..write);
            }
        }
        if !overrun {
            self.stats.bytes += path as u64;
        }
        self.read = write;
    }
}
