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
    pub bit_rate_bps: u32,
    /// bxCAN transmit mailboxes of the STM32.
    pub tx_mailboxes: usize,
    /// Depth of the STM32's receive FIFO.
    pub rx_fifo_depth: usize,
}

/// Who sent a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    ToMotor,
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

/// A frame as it left the bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusFrame {
    /// End of its transmission (when the receiver has it), s.
    pub t_s: f64,
    /// When it was queued, s.
    pub queued_s: f64,
    pub direction: Direction,
    pub frame: CanFrame,
}

/// Counters of the bus.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BusStats {
    pub frames_to_motor: u64,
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
    stats: BusStats,
}

impl CanBus {
    pub fn new(cfg: BusConfig) -> Self {
        Self {
            bit_s: 1.0 / f64::from(cfg.bit_rate_bps.max(1)),
            cfg,
            pending: Vec::with_capacity(8),
            in_flight: None,
            idle_from_s: 0.0,
            stats: BusStats::default(),
        }
    }

    pub fn config(&self) -> &BusConfig {
        &self.cfg
    }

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
        true
    }

    /// The motor queues its reply at `ready_s`.
    pub fn transmit_from_motor(&mut self, ready_s: f64, frame: CanFrame) {
        self.pending.push(Pending {
            ready_s,
            direction: Direction::FromMotor,
            frame,
        });
    }

    /// A reply was lost at the STM32's full receive FIFO.
    pub fn count_rx_overrun(&mut self) {
        self.stats.rx_overruns += 1;
    }

    /// Run the bus up to `until_s`; every frame whose transmission ends by
    /// then is passed to `deliver` in the order it ended. A frame delivered
    /// may queue another (a reply) through the bus handed back.
    pub fn advance(&mut self, until_s: f64, mut deliver: impl FnMut(&mut CanBus, BusFrame)) {
        loop {
            if let Some((end_s, p)) = self.in_flight {
                if end_s > until_s {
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
                return;
            };
            let start_s = earliest_s.max(self.idle_from_s);
            if start_s > until_s {
                return;
            }
            let Some(i) = (0..self.pending.len())
                .filter(|&i| self.pending[i].ready_s <= start_s)
                .min_by_key(|&i| (self.pending[i].frame.id, i))
            else {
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

    pub fn pop(&mut self) -> Option<CanFrame> {
        self.frames.pop_front()
    }
}

/// CRC-15/CAN of a bit sequence.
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

/// Bits a classic data frame with a standard identifier occupies on the
/// bus, stuff bits and the 3-bit intermission included.
pub fn frame_bits(frame: &CanFrame) -> u32 {
    let mut bits: heapless_bits::Bits = heapless_bits::Bits::new();
    bits.push(false); // SOF (dominant)
    for i in (0..11).rev() {
        bits.push((frame.id >> i) & 1 == 1);
    }
    bits.push(false); // RTR: data frame
    bits.push(false); // IDE: standard
    bits.push(false); // r0
    let len = frame.len.min(8);
    for i in (0..4).rev() {
        bits.push((len >> i) & 1 == 1);
    }
    for &byte in frame.payload() {
        for i in (0..8).rev() {
            bits.push((byte >> i) & 1 == 1);
        }
    }
    let crc = crc15(bits.as_slice());
    for i in (0..15).rev() {
        bits.push((crc >> i) & 1 == 1);
    }
    // Stuffing over SOF..CRC.
    let mut stuffed = 0u32;
    let mut run = 0u32;
    let mut last: Option<bool> = None;
    for &b in bits.as_slice() {
        if Some(b) == last {
            run += 1;
        } else {
            run = 1;
            last = Some(b);
        }
        if run == 5 {
            stuffed += 1;
            // The stuff bit is the complement and starts a new run.
            last = Some(!b);
            run = 1;
        }
    }
    // CRC delimiter, ACK slot, ACK delimiter, EOF, intermission.
    bits.len() as u32 + stuffed + 1 + 1 + 1 + 7 + 3
}

mod heapless_bits {
    /// The at most 98 stuffable bits of a classic standard frame.
    pub struct Bits {
        bits: [bool; 128],
        len: usize,
    }

    impl Bits {
        pub fn new() -> Self {
            Self {
                bits: [false; 128],
                len: 0,
            }
        }

        pub fn push(&mut self, b: bool) {
            if self.len < self.bits.len() {
                self.bits[self.len] = b;
                self.len += 1;
            }
        }

        pub fn len(&self) -> usize {
            self.len
        }

        pub fn as_slice(&self) -> &[bool] {
            &self.bits[..self.len]
        }
    }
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
