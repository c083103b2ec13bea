//! The CAN bus between the STM32 and the HT04, with each frame's real
//! transmission time.
//!
//! A frame's length on the wire is computed bit by bit: start of frame,
//! 11-bit identifier, RTR, IDE, r0, DLC, data and the CRC-15 are subject to
//! bit stuffing (a complement bit after five equal bits), then the CRC
//! delimiter, ACK slot and delimiter, end of frame (7) and the intermission
//! (3) follow unstuffed. At 1 Mbit/s an 8-byte command takes 111-135 µs and a
//! 6-byte reply 95-115 µs depending on its bits.
//!
//! The bus carries one frame at a time; waiting frames are arbitrated by
//! identifier (lowest first). The STM32's bxCAN has three transmit
//! mailboxes: a fourth frame queued before the bus has taken one is refused
//! ([`BusBusy`](loadrig_device::board::BusBusy)) and counted. Its receive
//! FIFO holds three frames; a reply arriving at a full FIFO is lost and
//! counted. Overload therefore shows as late and dropped frames.

use std::collections::VecDeque;

use loadrig_device::CanFrame;

/// Settings of the bus and the STM32's CAN controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusConfig {
    /// Bit rate of the bus, bit/s (1 Mbit/s on the rig).
    pub bit_rate_bps: u32,
    /// bxCAN transmit mailboxes of the STM32.
    pub tx_mailboxes: usize,
    /// Depth of the STM32's receive FIFO.
    pub rx_fifo_depth: usize,
}

/// Who sent a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// A frame from the STM32 to the HT04 (a command).
    ToMotor,
    /// A frame from the HT04 to the STM32 (a reply).
    FromMotor,
}

impl Direction {
    /// As recorded on `/sim/can`.
    pub fn as_str(self) -> &'static str {
        match self {
            Direction::ToMotor => "to_motor",
            Direction::FromMotor => "from_motor",
        }
    }
}

/// A frame as it left the bus (and as `/sim/can` records it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusFrame {
    /// End of its transmission (when the receiver has it), device clock, s.
    pub t_s: f64,
    /// When it was queued, s.
    pub queued_s: f64,
    /// Who sent it.
    pub direction: Direction,
    /// The frame itself (identifier and data).
    pub frame: CanFrame,
}

impl BusFrame {
    /// The data bytes as lowercase hex.
    pub fn data_hex(&self) -> String {
        self.frame
            .payload()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

/// Counters of the bus.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BusStats {
    /// Frames the STM32 sent to the motor that completed on the bus.
    pub frames_to_motor: u64,
    /// Replies from the motor that completed on the bus (including any then lost at a full FIFO).
    pub frames_from_motor: u64,
    /// Time the bus was busy, s.
    pub busy_s: f64,
    /// Frames the STM32's mailboxes refused.
    pub tx_refused: u64,
    /// Replies lost at a full receive FIFO.
    pub rx_overruns: u64,
    /// Longest time from queueing to the end of transmission, s.
    pub max_latency_s: f64,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    ready_s: f64,
    direction: Direction,
    frame: CanFrame,
}

/// The bus. Time only moves forward through [`CanBus::advance`].
#[derive(Debug, Clone)]
pub struct CanBus {
    cfg: BusConfig,
    bit_s: f64,
    pending: Vec<Pending>,
    in_flight: Option<(f64, Pending)>,
    idle_from_s: f64,
    /// Nothing happens on the bus before this instant (the end of the frame
    /// in flight, or the earliest a pending frame can start; never later
    /// than either), so that [`CanBus::advance`] can return at once before
    /// it.
    next_event_s: f64,
    stats: BusStats,
}

impl CanBus {
    /// An idle bus at time 0 with the given settings.
    pub fn new(cfg: BusConfig) -> Self {
        Self {
            bit_s: 1.0 / f64::from(cfg.bit_rate_bps.max(1)),
            cfg,
            pending: Vec::with_capacity(8),
            in_flight: None,
            idle_from_s: 0.0,
            next_event_s: f64::INFINITY,
            stats: BusStats::default(),
        }
    }

    /// The settings the bus was built with.
    pub fn config(&self) -> &BusConfig {
        &self.cfg
    }

    /// The bus's counters so far.
    pub fn stats(&self) -> BusStats {
        self.stats
    }

    /// Frames from the STM32 not yet on the wire (in its mailboxes).
    fn device_frames_waiting(&self) -> usize {
        self.pending
            .iter()
            .filter(|p| p.direction == Direction::ToMotor)
            .count()
    }

    /// The STM32 queues `frame` at `now_s`; refused when its mailboxes are
    /// full.
    pub fn transmit_from_device(&mut self, now_s: f64, frame: CanFrame) -> bool {
        if self.device_frames_waiting() >= self.cfg.tx_mailboxes {
            self.stats.tx_refused += 1;
            return false;
        }
        self.pending.push(Pending {
            ready_s: now_s,
            direction: Direction::ToMotor,
            frame,
        });
        self.next_event_s = self.next_event_s.min(now_s.max(self.idle_from_s));
        true
    }

    /// The motor queues its reply at `ready_s`.
    pub fn transmit_from_motor(&mut self, ready_s: f64, frame: CanFrame) {
        self.pending.push(Pending {
            ready_s,
            direction: Direction::FromMotor,
            frame,
        });
        self.next_event_s = self.next_event_s.min(ready_s.max(self.idle_from_s));
    }

    /// A reply was lost at the STM32's full receive FIFO.
    pub fn count_rx_overrun(&mut self) {
        self.stats.rx_overruns += 1;
    }

    /// Run the bus up to `until_s`; every frame whose transmission ends by
    /// then is passed to `deliver` in the order it ended. A frame delivered
    /// may queue another (a reply) through the bus handed back.
    #[inline]
    pub fn advance(&mut self, until_s: f64, deliver: impl FnMut(&mut CanBus, BusFrame)) {
        if self.next_event_s <= until_s {
            self.advance_events(until_s, deliver);
        }
    }

    fn advance_events(&mut self, until_s: f64, mut deliver: impl FnMut(&mut CanBus, BusFrame)) {
        loop {
            if let Some((end_s, p)) = self.in_flight {
                if end_s > until_s {
                    self.next_event_s = end_s;
                    return;
                }
                self.in_flight = None;
                self.idle_from_s = end_s;
                match p.direction {
                    Direction::ToMotor => self.stats.frames_to_motor += 1,
                    Direction::FromMotor => self.stats.frames_from_motor += 1,
                }
                self.stats.max_latency_s = self.stats.max_latency_s.max(end_s - p.ready_s);
                deliver(
                    self,
                    BusFrame {
                        t_s: end_s,
                        queued_s: p.ready_s,
                        direction: p.direction,
                        frame: p.frame,
                    },
                );
                continue;
            }
            // Idle: the next frame starts when the bus is free and a frame
            // is ready; among those ready then, the lowest id wins.
            let Some(earliest_s) = self.pending.iter().map(|p| p.ready_s).reduce(f64::min) else {
                self.next_event_s = f64::INFINITY;
                return;
            };
            let start_s = earliest_s.max(self.idle_from_s);
            if start_s > until_s {
                self.next_event_s = start_s;
                return;
            }
            let Some(i) = (0..self.pending.len())
                .filter(|&i| self.pending[i].ready_s <= start_s)
                .min_by_key(|&i| (self.pending[i].frame.id, i))
            else {
                self.next_event_s = start_s;
                return;
            };
            let p = self.pending.remove(i);
            let duration_s = f64::from(frame_bits(&p.frame)) * self.bit_s;
            self.stats.busy_s += duration_s;
            self.in_flight = Some((start_s + duration_s, p));
        }
    }
}

/// The STM32's receive FIFO.
#[derive(Debug, Clone)]
pub struct RxFifo {
    depth: usize,
    frames: VecDeque<CanFrame>,
}

impl RxFifo {
    /// An empty receive FIFO holding at most `depth` frames.
    pub fn new(depth: usize) -> Self {
        Self {
            depth,
            frames: VecDeque::with_capacity(depth),
        }
    }

    /// False (frame lost) when full.
    pub fn push(&mut self, frame: CanFrame) -> bool {
        if self.frames.len() >= self.depth {
            return false;
        }
        self.frames.push_back(frame);
        true
    }

    /// The oldest frame, or None when the FIFO is empty.
    pub fn pop(&mut self) -> Option<CanFrame> {
        self.frames.pop_front()
    }
}

/// CRC-15/CAN of a bit sequence (bit by bit; the reference for the
/// table-driven [`frame_bits`]).
#[cfg(test)]
fn crc15(bits: &[bool]) -> u16 {
    let mut crc: u16 = 0;
    for &b in bits {
        let next = b ^ ((crc >> 14) & 1 == 1);
        crc = (crc << 1) & 0x7FFF;
        if next {
            crc ^= 0x4599;
        }
    }
    crc
}

/// CRC-15/CAN over `count` bits of `value`, most significant first,
/// continuing from `crc`.
#[inline]
fn crc15_bits(mut crc: u16, value: u32, count: u32) -> u16 {
    for i in (0..count).rev() {
        let next = ((value >> i) & 1) as u16 ^ ((crc >> 14) & 1);
        crc = ((crc << 1) & 0x7FFF) ^ (0x4599 & 0u16.wrapping_sub(next));
    }
    crc
}

/// CRC-15/CAN byte table: the register after eight more bits.
static CRC15_TABLE: [u16; 256] = {
    let mut t = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc: u16 = (i as u16) << 7;
        let mut k = 0;
        while k < 8 {
            crc = if crc & 0x4000 != 0 {
                ((crc << 1) ^ 0x4599) & 0x7FFF
            } else {
                (crc << 1) & 0x7FFF
            };
            k += 1;
        }
        t[i] = crc;
        i += 1;
    }
    t
};

/// One stuffing step: the run state after bit `bit` from state `state`
/// (`b·4 + run − 1` for a run of 1-4 bits `b`, 8 before the first bit) and
/// whether a stuff bit follows it.
const fn stuff_step(state: u8, bit: u8) -> (u8, bool) {
    let (last, run) = if state == 8 {
        (2, 0)
    } else {
        (state / 4, state % 4 + 1)
    };
    let run = if bit == last { run + 1 } else { 1 };
    if run == 5 {
        // The complement is inserted and starts a run of its own.
        ((1 - bit) * 4, true)
    } else {
        (bit * 4 + run - 1, false)
    }
}

/// For each run state and input byte: stuff bits inserted (high nibble)
/// and the state after the byte (low nibble). Rows 9-15 are never reached;
/// they make any nibble a valid row, so the lookup needs no bounds check.
static STUFF_TABLE: [[u8; 256]; 16] = {
    let mut t = [[0u8; 256]; 16];
    let mut state = 0;
    while state < 9 {
        let mut byte = 0;
        while byte < 256 {
            let mut s = state as u8;
            let mut count = 0u8;
            let mut k = 8;
            while k > 0 {
                k -= 1;
                let (next, stuffed) = stuff_step(s, ((byte >> k) & 1) as u8);
                s = next;
                if stuffed {
                    count += 1;
                }
            }
            t[state][byte] = (count << 4) | s;
            byte += 1;
        }
        state += 1;
    }
    t
};

/// Stuff bits in the `n` bits of `v` (most significant first): after five
/// equal bits a complement bit is inserted, which starts the next run.
/// A byte at a time through [`STUFF_TABLE`].
#[inline]
fn stuff_bits(v: u128, n: u32) -> u32 {
    debug_assert!((1..=128).contains(&n));
    // Left-aligned, so that the bits are read as whole bytes from the top.
    let bytes = (v << (128 - n)).to_be_bytes();
    let whole = (n / 8) as usize;
    let mut stuffed = 0u32;
    let mut state = 8u8;
    for &byte in &bytes[..whole] {
        let e = STUFF_TABLE[usize::from(state & 0x0F)][usize::from(byte)];
        stuffed += u32::from(e >> 4);
        state = e & 0x0F;
    }
    if let Some(&last) = bytes.get(whole) {
        for k in 0..n % 8 {
            let (next, s) = stuff_step(state, (last >> (7 - k)) & 1);
            state = next;
            stuffed += u32::from(s);
        }
    }
    stuffed
}

/// The CRC-15 register after `zeros` more zero bytes, from register `crc`.
const fn crc15_after_zero_bytes(mut crc: u16, zeros: usize) -> u16 {
    let mut k = 0;
    while k < 8 * zeros {
        crc = if crc & 0x4000 != 0 {
            ((crc << 1) ^ 0x4599) & 0x7FFF
        } else {
            (crc << 1) & 0x7FFF
        };
        k += 1;
    }
    crc
}

/// `CRC15_AT[d][b]`: the CRC-15 (from 0) of byte `b` followed by `d` zero
/// bytes. The CRC is linear, so a message's CRC is the XOR of its bytes'
/// entries at their distance from the end: independent lookups instead of a
/// chain of dependent ones.
static CRC15_AT: [[u16; 256]; 9] = {
    let mut t = [[0u16; 256]; 9];
    let mut d = 0;
    while d < 9 {
        let mut b = 0;
        while b < 256 {
            // One byte into a zero register is the byte table's entry.
            t[d][b] = crc15_after_zero_bytes(crc15_after_zero_bytes((b as u16) << 7, 1), d);
            b += 1;
        }
        d += 1;
    }
    t
};

/// `CRC15_SHIFT_HI[d][h]` / `CRC15_SHIFT_LO[d][l]`: register `h << 8 | l`
/// after `d` zero bytes, as the XOR of its two halves' images.
static CRC15_SHIFT_HI: [[u16; 128]; 9] = {
    let mut t = [[0u16; 128]; 9];
    let mut d = 0;
    while d < 9 {
        let mut h = 0;
        while h < 128 {
            t[d][h] = crc15_after_zero_bytes((h as u16) << 8, d);
            h += 1;
        }
        d += 1;
    }
    t
};
static CRC15_SHIFT_LO: [[u16; 256]; 9] = {
    let mut t = [[0u16; 256]; 9];
    let mut d = 0;
    while d < 9 {
        let mut l = 0;
        while l < 256 {
            t[d][l] = crc15_after_zero_bytes(l as u16, d);
            l += 1;
        }
        d += 1;
    }
    t
};

/// Bits a classic data frame with a standard identifier occupies on the
/// bus, stuff bits and the 3-bit intermission included.
pub fn frame_bits(frame: &CanFrame) -> u32 {
    let len = usize::from(frame.len.min(8));
    // SOF (0), 11-bit id, RTR, IDE, r0 (all 0), DLC: 19 bits.
    let header = (u32::from(frame.id & 0x7FF) << 7) | len as u32;
    // Its top 3 bits bit by bit, then two whole bytes through the table,
    // then carried over the data's length in zero bytes.
    let mut crc = crc15_bits(0, header >> 16, 3);
    for byte in [(header >> 8) as u8, header as u8] {
        crc = ((crc << 8) & 0x7FFF) ^ CRC15_TABLE[usize::from(((crc >> 7) as u8) ^ byte)];
    }
    crc = CRC15_SHIFT_HI[len][usize::from(crc >> 8)] ^ CRC15_SHIFT_LO[len][usize::from(crc & 0xFF)];
    let mut v: u128 = u128::from(header);
    for (k, &byte) in frame.payload().iter().enumerate() {
        crc ^= CRC15_AT[len - 1 - k][usize::from(byte)];
        v = (v << 8) | u128::from(byte);
    }
    v = (v << 15) | u128::from(crc);
    let n = 19 + 8 * len as u32 + 15;
    // CRC delimiter, ACK slot, ACK delimiter, EOF, intermission.
    n + stuff_bits(v, n) + 1 + 1 + 1 + 7 + 3
}

/// The same count bit by bit, for the tests.
#[cfg(test)]
fn frame_bits_reference(frame: &CanFrame) -> u32 {
    let mut bits = Vec::with_capacity(128);
    bits.push(false);
    for i in (0..11).rev() {
        bits.push((frame.id >> i) & 1 == 1);
    }
    bits.extend([false, false, false]);
    let len = frame.len.min(8);
    for i in (0..4).rev() {
        bits.push((len >> i) & 1 == 1);
    }
    for &byte in frame.payload() {
        for i in (0..8).rev() {
            bits.push((byte >> i) & 1 == 1);
        }
    }
    let crc = crc15(&bits);
    for i in (0..15).rev() {
        bits.push((crc >> i) & 1 == 1);
    }
    let mut stuffed = 0u32;
    let mut run = 0u32;
    let mut last: Option<bool> = None;
    for &b in &bits {
        if Some(b) == last {
            run += 1;
        } else {
            run = 1;
            last = Some(b);
        }
        if run == 5 {
            stuffed += 1;
            last = Some(!b);
            run = 1;
        }
    }
    bits.len() as u32 + stuffed + 13
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_lengths_are_within_the_classic_bounds() {
        // 8 data bytes: 111 bits unstuffed (with 3 IFS), at most 24 stuff bits.
        for data in [
            [0u8; 8],
            [0xFF; 8],
            [0x55; 8],
            [0x7F, 0xFF, 0x7F, 0xF0, 0, 0, 7, 0xFF],
        ] {
            let n = frame_bits(&CanFrame::new(1, &data));
            assert!((111..=135).contains(&n), "{n} bits for {data:x?}");
        }
        // All-zero data stuffs heavily; alternating bits barely.
        let zeros = frame_bits(&CanFrame::new(1, &[0u8; 8]));
        let alternating = frame_bits(&CanFrame::new(1, &[0x55; 8]));
        assert!(zeros > alternating + 10, "{zeros} vs {alternating}");
        let reply = frame_bits(&CanFrame::new(0, &[1, 0x7F, 0xFF, 0x7F, 0xF7, 0xFF]));
        assert!((95..=115).contains(&reply), "{reply}");
    }

    #[test]
    fn the_fast_frame_length_equals_the_bit_by_bit_one() {
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for k in 0..20_000u32 {
            // xorshift: varied ids, lengths and data, runs of equal bits too.
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let len = (x % 9) as usize;
            let mut data = x.to_le_bytes();
            if k % 3 == 0 {
                data = [0; 8];
            } else if k % 5 == 0 {
                data = [0xFF; 8];
            } else if k % 7 == 0 {
                // Runs of every length across byte edges and stuff bits.
                const RUNS: [u8; 8] = [0x00, 0xFF, 0x0F, 0xF0, 0x1F, 0xE0, 0x83, 0x7C];
                for (i, d) in data.iter_mut().enumerate() {
                    *d = RUNS[((x >> (3 * i)) & 7) as usize];
                }
            }
            let f = CanFrame::new((x >> 40) as u16 & 0x7FF, &data[..len]);
            assert_eq!(frame_bits(&f), frame_bits_reference(&f), "{f:?}");
        }
    }

    #[test]
    fn crc15_of_a_known_frame() {
        // The CRC register is zero for an empty sequence and changes with
        // every bit: a single dominant bit leaves 0, a recessive one the
        // polynomial.
        assert_eq!(crc15(&[]), 0);
        assert_eq!(crc15(&[false]), 0);
        assert_eq!(crc15(&[true]), 0x4599);
    }

    #[test]
    fn frames_queue_behind_each_other_and_overload_is_refused() {
        let mut bus = CanBus::new(BusConfig {
            bit_rate_bps: 1_000_000,
            tx_mailboxes: 3,
            rx_fifo_depth: 3,
        });
        let f = CanFrame::new(1, &[0x55; 8]);
        for _ in 0..3 {
            assert!(bus.transmit_from_device(0.0, f));
        }
        assert!(
            !bus.transmit_from_device(0.0, f),
            "a fourth frame finds no mailbox"
        );
        let mut ends = Vec::new();
        bus.advance(1.0, |_, bf| ends.push(bf.t_s));
        assert_eq!(ends.len(), 3);
        let one_s = f64::from(frame_bits(&f)) * 1e-6;
        for (k, t) in ends.iter().enumerate() {
            assert!((t - (k as f64 + 1.0) * one_s).abs() < 1e-12, "{ends:?}");
        }
        assert_eq!(bus.stats().tx_refused, 1);
        assert!((bus.stats().max_latency_s - 3.0 * one_s).abs() < 1e-12);
    }

    #[test]
    fn replies_win_arbitration_over_commands() {
        let mut bus = CanBus::new(BusConfig {
            bit_rate_bps: 1_000_000,
            tx_mailboxes: 3,
            rx_fifo_depth: 3,
        });
        // A long frame occupies the bus; a command (id 1) and a reply
        // (id 0) become ready meanwhile: the reply goes first.
        bus.transmit_from_device(0.0, CanFrame::new(5, &[0; 8]));
        bus.transmit_from_device(10e-6, CanFrame::new(1, &[0; 8]));
        bus.transmit_from_motor(20e-6, CanFrame::new(0, &[1, 2, 3, 4, 5, 6]));
        let mut order = Vec::new();
        bus.advance(1.0, |_, bf| order.push(bf.frame.id));
        assert_eq!(order, vec![5, 0, 1]);
    }
}
